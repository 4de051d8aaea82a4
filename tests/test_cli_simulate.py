"""``mrba-tune simulate``: files written, exit codes for bad input, unstable runs reported."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mrba_tune.cli import main
from mrba_tune.control.gains import GainSet, paper_gains, save_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.errors import ConfigError
from mrba_tune.plant.robot import nominal_motor_model

RATE_HZ = 200.0


def safe_gains(**changes: object) -> GainSet:
    """Gains that pass the safety check's margin floors on the default drive with the shipped
    wheels (a tuned set: the paper's gains miss the disk-margin floor there, 0.199 < 0.536);
    the LESO fed the applied command."""

    tuned = dataclasses.replace(
        paper_gains(observer_input="applied"),
        q=(5.3295120798973965**2, 39.99999939327589**2),
        beta=(0.7869386425825413, 30.963621359482634, 0.09169421770026509, 0.4203914779831804),
    )
    return dataclasses.replace(tuned, **changes)  # type: ignore[arg-type]


def write_walk(path: Path, duration_s: float = 1.6, speed_m_s: float = 0.6) -> Path:
    t = np.arange(0.0, duration_s, 1 / RATE_HZ)
    ramp = np.clip((t - 0.3) / 0.5, 0, 1)
    x = np.cumsum(speed_m_s * ramp) / RATE_HZ
    y = 0.02 * np.sin(2 * math.pi * 0.9 * t) * ramp
    HumanTrajectory(path.stem, t, x, y, 0.05 * np.sin(2 * math.pi * 0.9 * t), RATE_HZ, 0.3).to_csv(
        path
    )
    return path


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, Path]:
    model = tmp_path / "model.yaml"
    nominal_motor_model().save(model)
    return {"model": model, "walk": write_walk(tmp_path / "walk.csv", 1.2), "dir": tmp_path}


def test_simulate_writes_metrics_and_report(files: dict[str, Path]) -> None:
    out, report = files["dir"] / "metrics.json", files["dir"] / "report"
    other = write_walk(files["dir"] / "other.csv", 1.1, speed_m_s=0.4)
    code = main(
        [
            "simulate",
            "--model",
            str(files["model"]),
            "--trajectory",
            str(files["walk"]),
            str(other),
            "--out",
            str(out),
            "--report",
            str(report),
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert data["schema"] == "mrba-tune/metrics/1"
    run, _ = data["runs"]
    assert run["controller"] == "proposed" and run["trajectory"] == "walk"
    # Known by construction of the walk: 1.2 s at 200 Hz (240 samples), and the pelvis path is
    # the ramped 0.6 m/s forward motion (0.3 s still, 0.5 s ramp, then steady), 0.6 * (1.2 -
    # 0.3 - 0.25) = 0.39 m, plus the 2 cm lateral sway (within the light smoothing's tolerance).
    assert run["duration_s"] == pytest.approx(240 / RATE_HZ)
    assert run["human_path_m"] == pytest.approx(0.39, abs=0.02)
    assert 0.0 < run["mean_abs_ex_cm"] <= run["max_abs_ex_cm"] < 5.0
    assert run["stable"] is True
    assert data["comparison_runs"][0]["controller"] == "pid"
    assert set(data["summary"]) == {"proposed", "pid"}
    assert data["provenance"]["model_sha256"]
    # leave-one-out: each walk's PID was tuned on the other walk, and the file says so
    baseline = data["provenance"]["pid_baseline"]
    assert baseline["method"] == "leave-one-out"
    assert [(w["trajectory"], w["tuned_on"], w["in_sample"]) for w in baseline["per_walk"]] == [
        ("walk", ["other"], False),
        ("other", ["walk"], False),
    ]
    html = (report / "simulation.html").read_text()
    assert 'id="table-1"' in html and 'id="fig5-walk"' in html and 'id="fig6-walk"' in html
    assert 'id="pid-tuned-on"' in html and "training numbers" not in html
    assert "never on the walk it is reported on" in html
    assert (report / "simulation.pdf").stat().st_size > 1000


def test_simulate_with_a_gain_file_and_no_comparison(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    gains = files["dir"] / "gains.yaml"
    # the LESO fed the applied command: safe on the default drive the model is checked with
    save_gains(safe_gains(), gains)
    code = main(
        [
            "simulate",
            "--model",
            str(files["model"]),
            "--trajectory",
            str(files["walk"]),
            "--gains",
            str(gains),
            "--no-compare",
            "--ideal-sensors",
        ]
    )
    assert code == 0
    data = json.loads(capsys.readouterr().out)
    assert "comparison_runs" not in data and len(data["runs"]) == 1
    assert data["provenance"]["gains_sha256"] and data["provenance"]["ideal_sensors"] is True


def test_unstable_run_is_reported_with_exit_code_zero(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    walk = write_walk(files["dir"] / "long.csv", duration_s=4.0, speed_m_s=0.8)
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(walk)]
    code = main([*argv, "--no-compare", "--delay-samples", "3", "--ideal-sensors"])
    assert code == 0
    (run,) = json.loads(capsys.readouterr().out)["runs"]
    # Three samples of delay on the default drive: the paper's gains fed the computed v enter a
    # limit cycle; d_hat reaches its clamp and the run stops there, as the runtime would.
    assert run["stable"] is False and "d_hat reached its clamp" in run["stop_reason"]


def test_unknown_controller_is_a_usage_error(files: dict[str, Path]) -> None:
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--controller", "lqg"]) == 2


def test_gain_file_for_another_controller_is_refused(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    gains = files["dir"] / "gains.yaml"
    save_gains(safe_gains(), gains)
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--gains", str(gains), "--controller", "pid"]) == 3
    assert "'pid' was asked for" in capsys.readouterr().err


def test_setpoint_out_of_reach_is_bad_input(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    gains = files["dir"] / "far.yaml"
    with pytest.raises(ConfigError, match="outside the arm's reachable workspace"):
        save_gains(paper_gains(setpoint_x_m=1.1), gains)
    assert not gains.exists()
    save_gains(safe_gains(), gains)
    gains.write_text(gains.read_text().replace("x_m: 0.5", "x_m: 1.1"))  # a hand edit
    out = files["dir"] / "metrics.json"
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--gains", str(gains), "--no-compare", "--out", str(out)]) == 3
    assert "outside the arm's reachable workspace" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("problem", ["nan", "short", "missing-model"])
def test_bad_inputs_exit_3(files: dict[str, Path], problem: str) -> None:
    walk = files["walk"]
    model = files["model"]
    if problem == "nan":
        lines = walk.read_text().splitlines()
        lines[5] = "0.02,nan,0.0,0.0"
        walk.write_text("\n".join(lines) + "\n")
    elif problem == "short":
        walk.write_text("time,x,y,heading\n0.0,0,0,0\n0.005,0,0,0\n")
    else:
        model = files["dir"] / "absent.yaml"
    assert main(["simulate", "--model", str(model), "--trajectory", str(walk)]) == 3


def test_unknown_controller_in_a_gain_file_exits_3(files: dict[str, Path]) -> None:
    gains = files["dir"] / "gains.yaml"
    save_gains(paper_gains(), gains)
    gains.write_text(gains.read_text().replace("controller: proposed", "controller: lqg"))
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--gains", str(gains)]) == 3


def test_table_1_rows_follow_the_papers_layout() -> None:
    from mrba_tune.report.simulation import table_1_rows
    from mrba_tune.sim.closed_loop import SimulationStudy, simulate
    from mrba_tune.sim.metrics import summarise
    from mrba_tune.tuner.pid_baseline import pid_gain_set

    t = np.arange(0.0, 1.2, 1 / RATE_HZ)
    walk = HumanTrajectory("w", t, np.clip(t - 0.2, 0, None) * 0.6, 0 * t, 0 * t, RATE_HZ, 0.2)
    model = nominal_motor_model()
    proposed = simulate(walk, model, paper_gains())
    pid = simulate(walk, model, pid_gain_set(3.0, 1.0))
    study = SimulationStudy("proposed", paper_gains(), "paper gains", (proposed,), None, "", (pid,))
    rows = table_1_rows(study)
    summary = summarise([proposed, pid])
    assert [row[0] for row in rows] == ["Avg.", "Max."]
    assert rows[0][1] == f"{summary['pid']['mean_abs_ex_cm']:.2f}"
    assert rows[1][4] == f"{summary['proposed']['max_abs_ey_cm']:.2f}"
    pid_ex, proposed_ex = summary["pid"]["mean_abs_ex_cm"], summary["proposed"]["mean_abs_ex_cm"]
    assert rows[0][5] == f"{100 * (pid_ex - proposed_ex) / pid_ex:.1f} %"
    assert rows[0][7] == "1.79 / 0.28" and rows[1][8] == "9.16 / 1.73"


def test_one_walk_without_pid_training_is_refused_with_the_fix(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main(argv) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "--pid-training" in err and "--pid-gains" in err and str(files["walk"]) in err
    # --controller pid without gains needs a baseline too
    assert main([*argv, "--controller", "pid", "--no-compare"]) == 3


def test_pid_training_and_pid_gains(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from mrba_tune.tuner.pid_baseline import pid_gain_set

    training = write_walk(files["dir"] / "training.csv", 1.1, speed_m_s=0.5)
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--pid-training", str(training), "--ideal-sensors"]) == 0
    data = json.loads(capsys.readouterr().out)
    baseline = data["provenance"]["pid_baseline"]
    assert baseline["method"] == "training walks" and baseline["trajectories"] == ["training"]
    assert baseline["per_walk"] == [
        {**baseline["per_walk"][0], "trajectory": "walk", "tuned_on": ["training"]}
    ]
    assert baseline["per_walk"][0]["in_sample"] is False
    # the reported walk as its own training walk: allowed, but marked in-sample
    assert main([*argv, "--pid-training", str(files["walk"]), "--ideal-sensors"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["provenance"]["pid_baseline"]["per_walk"][0]["in_sample"] is True
    # a PID gain file: no tuning, its gains on every walk
    pid_file = files["dir"] / "pid.yaml"
    save_gains(pid_gain_set(20.0, 40.0), pid_file)
    assert main([*argv, "--pid-gains", str(pid_file), "--ideal-sensors"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert "pid_baseline" not in data["provenance"] and data["provenance"]["pid_gains_sha256"]
    assert data["comparison_runs"][0]["controller"] == "pid"
    proposed = files["dir"] / "proposed.yaml"
    save_gains(safe_gains(), proposed)
    assert main([*argv, "--pid-gains", str(proposed)]) == 3
    assert "needs a PID gain set" in capsys.readouterr().err
    both = [*argv, "--pid-gains", str(pid_file), "--pid-training", str(training)]
    assert main(both) == 2


def test_the_summary_says_when_errors_stop_with_a_stopped_run() -> None:
    from types import SimpleNamespace

    from mrba_tune.plant.drive import DRIVE_PRESETS
    from mrba_tune.sim.stage import SimulateStageResult

    row = {"mean_abs_ex_cm": 0.08, "mean_abs_ey_cm": 0.06, "max_abs_ex_cm": 1.7}
    summary = {
        "pid": {**row, "max_abs_ey_cm": 1.4, "stable_runs": 1, "runs": 1},
        "proposed": {**row, "max_abs_ey_cm": 1.4, "stable_runs": 0, "runs": 1},
    }
    study = SimpleNamespace(
        gains_source="paper gains",
        controller="proposed",
        observer_input="command",
        comparison_source="PID",
        delay_samples=0,
    )
    done = SimulateStageResult(
        study,  # type: ignore[arg-type]
        SimpleNamespace(summary=summary),  # type: ignore[arg-type]
        SimpleNamespace(drive=DRIVE_PRESETS["default"]),  # type: ignore[arg-type]
        "rest",
        (),
        None,
        None,
        None,
    )
    pid_line, proposed_line = done.summary_lines[1:]
    assert pid_line.endswith("1/1 runs stable")
    assert proposed_line.endswith(
        "0/1 runs stable (errors only up to where the stopped runs stopped: not comparable)"
    )


def test_the_summary_names_the_saturated_runs_not_just_stable() -> None:
    from types import SimpleNamespace

    from mrba_tune.plant.drive import DRIVE_PRESETS
    from mrba_tune.sim.stage import SimulateStageResult

    row = {"mean_abs_ex_cm": 0.08, "mean_abs_ey_cm": 0.06, "max_abs_ex_cm": 1.7}
    counts = {"kept_runs": 1, "saturated_runs": 2, "stopped_runs": 0, "stable_runs": 3}
    summary = {
        "proposed": {
            **row,
            **counts,
            "max_abs_ey_cm": 1.4,
            "runs": 3,
            "saturated_trajectories": ["walk_b", "walk_c"],
            "stopped_trajectories": [],
            "saturation_budget": 0.1,
        }
    }
    study = SimpleNamespace(
        gains_source="paper gains",
        controller="proposed",
        observer_input="command",
        comparison_source="none",
        delay_samples=0,
    )
    done = SimulateStageResult(
        study,  # type: ignore[arg-type]
        SimpleNamespace(summary=summary),  # type: ignore[arg-type]
        SimpleNamespace(drive=DRIVE_PRESETS["default"]),  # type: ignore[arg-type]
        "walking",
        (),
    )
    line = done.summary_lines[1]
    assert line.endswith(
        "1 kept, 2 saturated (walk_b, walk_c), 0 stopped of 3 runs (saturation budget 10 %)"
    )
    assert "stable" not in line


def test_a_stable_run_that_lives_in_saturation_is_saturated_not_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The shipped Kinetics Toolkit walk from a walking start with the paper's gains on the
    default 24 V drive runs to the end ("stable": true) with the voltage at the battery about a
    fifth of the time: saturated against the 10 % budget, kept against a 25 % one; the summary,
    the metrics file and the report page say so."""
    root = Path(__file__).resolve().parents[1]
    model = root / "datasets/drive/synthetic/reference_wheels.yaml"
    walk = root / "datasets/walking/kineticstoolkit_c3d/walk.c3d"
    out, report = tmp_path / "metrics.json", tmp_path / "report"
    argv = ["simulate", "--model", str(model), "--trajectory", str(walk), "--no-compare"]
    argv += ["--start", "walking", "--out", str(out)]
    assert main([*argv, "--report", str(report)]) == 0
    err = capsys.readouterr().err
    (run,) = json.loads(out.read_text())["runs"]
    assert run["stable"] is True and run["status"] == "saturated"
    assert 0.12 < run["voltage_saturation_fraction"] < 0.3
    assert run["limit_active_fraction"] is not None
    assert "0 kept, 1 saturated (walk), 0 stopped of 1 runs (saturation budget 10 %)" in err
    page = (report / "simulation.html").read_text(encoding="utf-8")
    assert "SATURATED" in page and "1 of 1 runs are saturated (budget 10 %)" in page
    assert main([*argv, "--saturation-budget", "0.25"]) == 0
    assert "1 kept, 0 saturated, 0 stopped of 1 runs (saturation budget 25 %)" in (
        capsys.readouterr().err
    )
    assert json.loads(out.read_text())["runs"][0]["status"] == "kept"
    assert main([*argv, "--saturation-budget", "1.5"]) == 3
    error = capsys.readouterr().err
    assert "--saturation-budget" in error and "[0, 1]" in error and "Traceback" not in error
