"""``mrba-tune simulate``: files written, exit codes for bad input, unstable runs reported."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mrba_tune.cli import main
from mrba_tune.control.gains import paper_gains, save_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.plant.robot import nominal_motor_model

RATE_HZ = 200.0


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
    code = main(
        [
            "simulate",
            "--model",
            str(files["model"]),
            "--trajectory",
            str(files["walk"]),
            "--out",
            str(out),
            "--report",
            str(report),
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert data["schema"] == "mrba-tune/metrics/1"
    (run,) = data["runs"]
    assert run["controller"] == "proposed" and run["trajectory"] == "walk"
    # Known by construction of the walk: 1.2 s at 200 Hz (240 samples), and the pelvis path is
    # the ramped 0.6 m/s forward motion (0.3 s still, 0.5 s ramp, then steady), 0.6 * (1.2 -
    # 0.3 - 0.25) = 0.39 m, plus the 2 cm lateral sway (within the light smoothing's tolerance).
    assert run["duration_s"] == pytest.approx(240 / RATE_HZ)
    assert run["human_path_m"] == pytest.approx(0.39, abs=0.02)
    # a single run: the pooled summary is the run's own numbers
    for key in ("mean_abs_ex_cm", "max_abs_ey_cm", "rms_error_cm"):
        assert data["summary"]["proposed"][key] == pytest.approx(run[key], rel=1e-12)
    assert 0.0 < run["mean_abs_ex_cm"] <= run["max_abs_ex_cm"] < 5.0
    assert run["stable"] is True
    assert data["comparison_runs"][0]["controller"] == "pid"
    assert set(data["summary"]) == {"proposed", "pid"}
    assert data["provenance"]["model_sha256"] and "pid_baseline" in data["provenance"]
    html = (report / "simulation.html").read_text()
    assert 'id="table-1"' in html and 'id="fig5-walk"' in html and 'id="fig6-walk"' in html
    assert (report / "simulation.pdf").stat().st_size > 1000


def test_simulate_with_a_gain_file_and_no_comparison(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    gains = files["dir"] / "gains.yaml"
    save_gains(dataclasses.replace(paper_gains(), q=(100.0, 100.0)), gains)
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
    save_gains(paper_gains(), gains)
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--gains", str(gains), "--controller", "pid"]) == 3
    assert "'pid' was asked for" in capsys.readouterr().err


def test_setpoint_out_of_reach_is_bad_input(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    gains = files["dir"] / "far.yaml"
    save_gains(paper_gains(setpoint_x_m=1.1), gains)
    out = files["dir"] / "metrics.json"
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    assert main([*argv, "--gains", str(gains), "--no-compare", "--out", str(out)]) == 3
    assert "outside the arm's workspace" in capsys.readouterr().err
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
    from mrba_tune.tune.pid_baseline import pid_gain_set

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
