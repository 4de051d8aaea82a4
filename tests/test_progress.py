"""Progress off a terminal: plain lines on a pipe, one a phase and one a ~10 % step, no ``\\r``."""

from __future__ import annotations

import io
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from mrba_tune.progress import Progress

# make-drive-logs with two short logs (the shipped set takes minutes), stderr a pipe
MAKE_SHORT_LOGS = """
import sys
import mrba_tune.ident.synthetic as synthetic
synthetic.DATASET = (
    ("estimation.csv", "axis", 3.0, 200.0, ("steps",), "velocity"),
    ("validation.csv", "axis", 2.0, 200.0, ("mixed",), "velocity"),
)
from mrba_tune.cli import main
sys.exit(main(["make-drive-logs", "--out", sys.argv[1]]))
"""


def _run(argv: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *argv], capture_output=True, text=True, timeout=300, check=False
    )


def test_a_counted_phase_off_a_terminal_prints_a_line_per_tenth() -> None:
    stream = io.StringIO()  # not a terminal
    with Progress("demo", stream) as progress:
        progress.phase("grid", 77)
        for _ in range(4):
            progress.update(20)  # 20, 40, 60, 77 (capped) of 77
    lines = stream.getvalue().splitlines()
    assert lines == [
        "demo: grid",
        "demo: grid: 20 % (20/77)",
        "demo: grid: 50 % (40/77)",
        "demo: grid: 70 % (60/77)",
        "demo: grid: 100 % (77/77)",
    ]
    quiet = io.StringIO()
    with Progress("demo", quiet, quiet=True) as progress:
        progress.phase("grid", 10)
        progress.update(10)
    assert quiet.getvalue() == ""


def test_make_drive_logs_and_identify_print_plain_lines_on_a_pipe(tmp_path: Path) -> None:
    made = _run(["-c", MAKE_SHORT_LOGS, str(tmp_path)])
    assert made.returncode == 0, made.stderr
    assert "\r" not in made.stderr
    lines = made.stderr.splitlines()
    assert "make-drive-logs: writing 2 synthetic drive logs" in lines
    assert "make-drive-logs: writing 2 synthetic drive logs: 50 % (1/2)" in lines
    assert "make-drive-logs: writing 2 synthetic drive logs: 100 % (2/2)" in lines
    log = tmp_path / "estimation.csv"
    fitted = _run(["-m", "mrba_tune", "identify", str(log), "--out", str(tmp_path / "m.yaml")])
    assert fitted.returncode == 0, fitted.stderr
    assert "\r" not in fitted.stderr
    lines = fitted.stderr.splitlines()
    assert lines[0].startswith("identify: channels axis: start 1/")
    # --quiet: the same fit with no progress line, the summary and the file still written
    quiet = _run(
        ["-m", "mrba_tune", "identify", str(log), "--out", str(tmp_path / "q.yaml"), "--quiet"]
    )
    assert quiet.returncode == 0, quiet.stderr
    assert not [line for line in quiet.stderr.splitlines() if line.startswith("identify:")]
    assert f"model written to {tmp_path / 'q.yaml'}" in quiet.stderr
    assert (tmp_path / "q.yaml").read_text() == (tmp_path / "m.yaml").read_text()


def test_simulate_pid_grid_prints_plain_lines_on_a_pipe(tmp_path: Path) -> None:
    from mrba_tune.data.trajectories import HumanTrajectory
    from mrba_tune.plant.robot import nominal_motor_model

    model = tmp_path / "model.yaml"
    nominal_motor_model().save(model)
    walks = []
    for name, speed in (("a", 0.6), ("b", 0.4)):
        t = np.arange(0.0, 1.1, 1 / 200)
        x = np.cumsum(speed * np.clip((t - 0.3) / 0.5, 0, 1)) / 200
        y = 0.02 * np.sin(2 * math.pi * 0.9 * t)
        HumanTrajectory(name, t, x, y, 0 * t, 200.0, 0.3).to_csv(tmp_path / f"{name}.csv")
        walks.append(str(tmp_path / f"{name}.csv"))
    argv = ["-m", "mrba_tune", "simulate", "--model", str(model), "--trajectory", *walks]
    done = _run([*argv, "--out", str(tmp_path / "metrics.json")])
    assert done.returncode == 0, done.stderr
    assert "\r" not in done.stderr
    lines = done.stderr.splitlines()
    grid = [line for line in lines if line.startswith("simulate: PID baseline grid")]
    assert grid[0] == "simulate: PID baseline grid (leave-one-out)"
    assert grid[-1] == "simulate: PID baseline grid (leave-one-out): 100 % (77/77)"
    assert 3 <= len(grid) <= 11
