"""``mrba-tune tune``: bad input exits 3, an optimiser that runs out of budget exits 4 and keeps
the best stable point, clearly marked; the outputs are complete and readable."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from test_differentiable_loop import gentle_walk, reference_model

from mrba_tune.cli import main
from mrba_tune.fileio import sha256_file
from mrba_tune.gains import load_gains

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


def test_budget_exhausted_exits_4_and_keeps_the_best_stable_point_marked(
    files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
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
    )
    code = main(args)
    captured = capsys.readouterr()
    assert code == 4, captured.err
    assert "best stable point" in captured.err and "failed-best-stable-kept" in captured.err
    out = tmp_path / "out"
    gains = load_gains(out / "gains.yaml")
    assert gains.controller == "proposed"
    assert gains.provenance["tuning_status"] == "failed-best-stable-kept"
    assert "holdout_metrics" in gains.provenance and "objective" in gains.provenance
    assert load_gains(out / "gains_pid.yaml").controller == "pid"
    tuning = json.loads((out / "gains.tuning.json").read_text())
    assert tuning["status"] == "failed-best-stable-kept"
    assert {r["set"] for r in tuning["per_trajectory"]} == {"training", "holdout"}
    assert len(tuning["sweep"]["proposed"]["points"]) == 2
    page = (tmp_path / "report" / "tuning.html").read_text(encoding="utf-8")
    assert "Provenance" in page
    assert sha256_file(out / "gains.yaml") in page  # the report names the gain file it describes
    assert "holdout/tuned" in captured.out
