"""``mrba-tune tune``: bad input exits 3; an optimiser that runs out of the budget it was given
exits 0 and keeps the best stable point, clearly marked; the outputs are complete and readable;
the settings' arm and drive reach the tuner's evaluation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from test_differentiable_loop import gentle_walk, reference_model

from mrba_tune.cli import main
from mrba_tune.control.gains import load_gains
from mrba_tune.fileio import sha256_file

SMALL = {
    "variables": {
        "bounds": {
            "k_x": [11.0, 25.0],
            "k_y": [11.0, 25.0],
            "observer_bandwidth_x_rad_s": [15.0, 50.0],
            "observer_bandwidth_y_rad_s": [15.0, 50.0],
            "kp_x": [5.0, 12.0],
            "kp_y": [5.0, 12.0],
            "ki_x": [15.0, 30.0],
            "ki_y": [15.0, 30.0],
            "kd_x": [0.005, 0.05],
            "kd_y": [0.005, 0.05],
        }
    },
    "sweep": {"sweep_points": 2, "workers": 1},
    "optimiser": {"starts": 1, "max_iterations": 2},
    "evaluation": {"folds": 0, "robustness_samples": 0, "delays": [0]},
}


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, Path]:
    model = tmp_path / "model.yaml"
    reference_model().save(model)
    out = {"model": model}
    for name, duration in (("a", 1.4), ("b", 1.6), ("c", 1.5)):
        path = tmp_path / f"{name}.csv"
        gentle_walk(duration, name).to_csv(path)
        out[name] = path
    config = tmp_path / "tuning.yaml"
    config.write_text(yaml.safe_dump(SMALL))
    out["config"] = config
    return out


def arguments(files: dict[str, Path], tmp_path: Path, *extra: str) -> list[str]:
    return [
        "tune",
        "--model",
        str(files["model"]),
        "--trajectory",
        str(files["a"]),
        str(files["b"]),
        "--out",
        str(tmp_path / "out" / "gains.yaml"),
        "--no-progress",
        *extra,
    ]


@pytest.mark.parametrize(
    ("config", "message"),
    [
        ({"objective": {"trackingweight": 1.0}}, "did you mean 'tracking_weight'"),
        ({"variables": {"bounds": {"k_x": [20.0, 10.0]}}}, "lower bound"),
        ({"objective": {"effort_weight": 0.0}}, "effort_weight"),
        ({"objective": {"tracking_weight": -2.0}}, "tracking_weight"),
    ],
)
def test_bad_config_exits_3_and_writes_nothing(
    files: dict[str, Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    config: dict,
    message: str,
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(config))
    assert main(arguments(files, tmp_path, "--config", str(bad))) == 3
    error = capsys.readouterr().err
    assert message in error and str(bad) in error and "Traceback" not in error
    assert not (tmp_path / "out").exists()


def test_holdout_equal_to_training_exits_3(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = arguments(files, tmp_path, "--holdout", str(files["b"]), str(files["a"]))
    assert main(args) == 3
    assert "same files" in capsys.readouterr().err
    args = arguments(files, tmp_path, "--holdout", str(files["a"]), str(files["c"]))
    assert main(args) == 3
    assert "both as --trajectory and --holdout" in capsys.readouterr().err


def test_tune_start_walking_end_to_end_records_every_walks_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``tune --start walking`` on walks that begin mid-stride: both controllers tuned and
    every walk (training and held-out) evaluated from steady following; the tuning JSON, the
    gain files' provenance and the report say so, with every held-out walk's status."""
    from test_tuning_start import mid_stride

    model = tmp_path / "model.yaml"
    reference_model().save(model)
    paths = {}
    for name, duration, speed in (("a", 1.4, 0.9), ("b", 1.6, 0.7), ("c", 1.5, 0.8)):
        paths[name] = tmp_path / f"{name}.csv"
        mid_stride(duration, name, speed).to_csv(paths[name])
    config = tmp_path / "tuning.yaml"
    config.write_text(yaml.safe_dump(SMALL))
    out = tmp_path / "out"
    code = main(
        [
            "tune",
            "--model",
            str(model),
            "--trajectory",
            str(paths["a"]),
            str(paths["b"]),
            "--holdout",
            str(paths["c"]),
            "--start",
            "walking",
            "--config",
            str(config),
            "--out",
            str(out / "gains.yaml"),
            "--report",
            str(tmp_path / "report"),
            "--no-progress",
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    tuning = json.loads((out / "gains.tuning.json").read_text())
    assert tuning["starts"] == {"a": "walking", "b": "walking", "c": "walking"}
    assert tuning["saturation_budget"] == 0.1
    rows = tuning["per_trajectory"]
    assert rows and all(r["start"] == "walking" for r in rows)
    assert all(r["status"] in ("kept", "saturated", "stopped") for r in rows)
    held = {r["controller"]: r for r in rows if r["set"] == "holdout"}
    assert set(held) == {"paper", "tuned", "tuned_pid"} and held["tuned"]["trajectory"] == "c"
    for label in ("tuned", "tuned_pid"):
        summary = tuning["summary"][f"holdout/{label}"]
        assert summary["kept_runs"] + summary["saturated_runs"] + summary["stopped_runs"] == 1
    expected = {str(paths[n]): "walking" for n in ("a", "b", "c")}
    for name, label in (("gains.yaml", "tuned"), ("gains_pid.yaml", "tuned_pid")):
        provenance = load_gains(out / name).provenance
        assert provenance["walk_starts"] == expected
        assert provenance["holdout_status"] == {"c": held[label]["status"]}
        assert provenance["saturation_budget"] == 0.1
    page = (tmp_path / "report" / "tuning.html").read_text(encoding="utf-8")
    assert "tuning-walk-status" in page and "walking" in page
    assert "walks: " in captured.out  # the summary counts kept / saturated / stopped walks


def test_a_start_for_a_file_that_is_no_walk_exits_3_naming_it(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mrba_tune.errors import ConfigError
    from mrba_tune.tuner.tuning import run_tuning

    with pytest.raises(ConfigError, match="is none of the walks given") as error:
        run_tuning(
            str(files["model"]),
            [str(files["a"]), str(files["b"])],
            config=SMALL,
            start={str(tmp_path / "other.csv"): "walking"},
        )
    assert "other.csv" in str(error.value)
    settings = tmp_path / "walkng.yaml"
    settings.write_text(yaml.safe_dump({"simulation": {"start": "walkng"}}))
    assert main(arguments(files, tmp_path, "--settings", str(settings))) == 3
    assert "did you mean 'walking'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_bad_budget_and_seed_exit_3(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(arguments(files, tmp_path, "--budget", "0")) == 3
    assert "--budget" in capsys.readouterr().err
    assert main(arguments(files, tmp_path, "--seed", "-1")) == 3
    assert "--seed" in capsys.readouterr().err


def test_missing_trajectory_file_exits_3(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = arguments(files, tmp_path)
    args[args.index(str(files["b"]))] = str(tmp_path / "missing.csv")
    assert main(args) == 3
    assert "missing.csv" in capsys.readouterr().err


def test_budget_exhausted_exits_0_and_keeps_the_best_stable_point_marked(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--budget 2: IPOPT stops at the budget the user asked for; that is an outcome, not a
    failure: exit 0, the best stable point kept, the status in the files and the output, and
    one line per phase on stderr (not a terminal here: no carriage returns)."""
    args = arguments(
        files,
        tmp_path,
        "--config",
        str(files["config"]),
        "--holdout",
        str(files["c"]),
        "--report",
        str(tmp_path / "report"),
        "--seed",
        "3",
        "--budget",
        "2",
    )
    args.remove("--no-progress")
    code = main(args)
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "status: budget-exhausted" in captured.out and "best stable point" in captured.out
    assert "None" not in captured.out
    out = tmp_path / "out"
    gains = load_gains(out / "gains.yaml")
    assert gains.controller == "proposed"
    assert gains.provenance["tuning_status"] == "budget-exhausted"
    assert "holdout_metrics" in gains.provenance and "objective" in gains.provenance
    assert load_gains(out / "gains_pid.yaml").controller == "pid"
    tuning = json.loads((out / "gains.tuning.json").read_text())
    assert tuning["status"] == "budget-exhausted"
    assert all(
        h["return_status"] == "Maximum_Iterations_Exceeded" and h["iterations"] == 2
        for c in ("proposed", "pid")
        for h in tuning["history"][c]
    )
    assert {r["set"] for r in tuning["per_trajectory"]} == {"training", "holdout"}
    assert len(tuning["sweep"]["proposed"]["points"]) == 2
    page = (tmp_path / "report" / "tuning.html").read_text(encoding="utf-8")
    assert "Provenance" in page
    assert sha256_file(out / "gains.yaml") in page  # the report names the gain file it describes
    assert "holdout/tuned" in captured.out
    # progress off a terminal: one line per phase, after the sweep too
    assert "\r" not in captured.err
    for phase in (
        "tune: proposed: sweep of 2 gain sets",
        "tune: proposed: IPOPT from 1 start(s), at most 2 iterations each",
        "tune: pid: IPOPT",
        "tune: exact evaluation",
        "tune: robustness",
        "tune: done in",
    ):
        assert phase in captured.err, phase


def test_summary_lines_say_unstable_instead_of_none() -> None:
    from mrba_tune.cli.tune import summary_lines

    row = {
        "objective": None,
        "mean_abs_ex_cm": 12.0,
        "mean_abs_ey_cm": 1.5,
        "max_abs_ex_cm": 49.0,
        "max_abs_ey_cm": 3.25,
        "all_stable": 0.0,
    }
    (line,) = summary_lines({"holdout/paper": row})
    assert "objective unstable" in line and "None" not in line
    assert "mean |e_x| 12.000 cm" in line and "(not every walk stable)" in line
    (line,) = summary_lines({"training/tuned": {**row, "objective": 3.7182, "all_stable": 1.0}})
    assert "objective 3.718 " in line and "not every" not in line


def test_settings_arm_and_drive_change_what_tune_computes(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The exact evaluation inside ``tune`` of a fixed gain set (the paper's) follows the
    settings' ``arm`` and ``robot.drive``, and equals closed_loop.simulate_batch run with the
    same settings and the tuner's cost."""
    from mrba_tune.control.gains import paper_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.sim.closed_loop import simulate_batch
    from mrba_tune.tuner.tuning import TuningConfig, exact_cost_terms, loop_plant

    tiny = {**SMALL, "sweep": {"sweep_points": 1, "workers": 1}}
    tiny["optimiser"] = {"starts": 1, "max_iterations": 1}
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(tiny))
    variants = {
        "defaults": {},
        "arm": {"arm": {"joint_spacing_m": 0.5, "belt_width_m": 0.3}},
        # (On the pi-200hz drive this box's one sweep point misses the margin floors.)
        "drive": {"robot": {"drive": "paper"}},
    }
    walk = load_trajectory(files["a"], sample_rate_hz=200.0)
    costs = {}
    for name, content in variants.items():
        settings = tmp_path / f"{name}.yaml"
        settings.write_text(yaml.safe_dump(content))
        out = tmp_path / name / "gains.yaml"
        args = ["tune", "--model", str(files["model"]), "--trajectory", str(files["a"])]
        args += ["--config", str(config), "--settings", str(settings), "--out", str(out)]
        assert main([*args, "--no-progress"]) == 0, capsys.readouterr().err
        tuning = json.loads(out.with_name("gains.tuning.json").read_text())
        (row,) = [r for r in tuning["per_trajectory"] if r["controller"] == "paper"]
        loaded = load_settings_file(settings)
        run = simulate_batch(
            [walk], reference_model(), [paper_gains()], loaded.robot, loaded.arm
        ).runs[0][0]
        weights = TuningConfig()
        plant = Plant.build(reference_model(), loaded.robot, loaded.arm)
        loop = loop_plant(plant, paper_gains(), "proposed", weights)
        terms, stable = exact_cost_terms(run, walk.walking_onset_s, loop)
        expected = (
            weights.tracking_weight * terms["tracking_cm2"]
            + weights.effort_weight * terms["effort"]
            + weights.jerk_weight * terms["jerk"]
        )
        assert stable and row["cost"] == pytest.approx(expected, rel=1e-12), name
        costs[name] = row["cost"]
    assert costs["arm"] != pytest.approx(costs["defaults"], rel=1e-6)
    assert costs["drive"] != pytest.approx(costs["defaults"], rel=1e-3)
