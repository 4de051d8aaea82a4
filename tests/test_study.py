"""Studies: the whole chain from one file, cached stages, resume after a kill, bad study files.

One small study (one 60 s drive log, two short walks, a tiny tuning budget) runs once per module;
variants copy its output folder and change one thing, so each test shows exactly which stages
rerun.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from mrba_tune.cli import main
from mrba_tune.fileio import dump_yaml
from mrba_tune.study import load_study, run_study

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
STAGES = ("identify", "validate", "simulate", "tune", "evaluate", "export", "report")

TINY_TUNING: dict[str, Any] = {
    "sweep": {"sweep_points": 24, "workers": 1},
    "optimiser": {"starts": 1, "max_iterations": 3},
    "evaluation": {"folds": 0, "robustness_samples": 1, "delays": [0]},
    "seed": 1,
}


def _study_text(folder: Path, name: str, drive_log: Path, tuning: dict[str, Any]) -> Path:
    walk = folder / "walk_12s.csv"
    if not walk.exists():
        from mrba_tune.gait import generate_scenario

        generate_scenario(
            ("stepping_in_place", "straight", "turning"), duration_s=12.0, seed=3
        ).to_csv(walk)
    study = {
        "name": name,
        "output": f"out_{name}",
        "drive": {
            "estimation": [os.path.relpath(drive_log, folder)],
            "validation": [os.path.relpath(DATA / "drive/synthetic/validation_1.csv", folder)],
            "fix": {"left.input_gain": 1.42, "right.input_gain": 1.38},
        },
        "walking": {
            "training": ["walk_12s.csv"],
            "holdout": [os.path.relpath(DATA / "walking/kineticstoolkit_c3d/walk.c3d", folder)],
        },
        "robot": {"delay_samples": 0},
        "tuning": tuning,
        "export": {"node": "mrba_test"},
    }
    path = folder / f"{name}.yaml"
    path.write_text(dump_yaml(study), encoding="utf-8")
    return path


def _reused(outcomes: Any) -> dict[str, bool]:
    return {o.name: o.reused for o in outcomes}


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The base study, run once: (folder, output folder)."""
    folder = tmp_path_factory.mktemp("study")
    log = folder / "drive.csv"
    lines = (DATA / "drive/synthetic/estimation_1.csv").read_text(encoding="utf-8").splitlines()
    log.write_text("\n".join(lines[:6001]) + "\n", encoding="utf-8")  # the first 30 s
    path = _study_text(folder, "base", log, TINY_TUNING)
    result = run_study(load_study(path), announce=lambda line: None)
    assert [o.name for o in result.outcomes] == list(STAGES)
    assert not any(o.reused for o in result.outcomes)
    return folder, result.output


def _variant(base: tuple[Path, Path], name: str, log: Path, tuning: dict[str, Any]) -> Path:
    folder, out = base
    shutil.copytree(out, folder / f"out_{name}")
    return _study_text(folder, name, log, tuning)


def test_study_writes_every_stage_output(base: tuple[Path, Path]) -> None:
    from mrba_tune.gains import load_gains

    _, out = base
    for name in ("model.yaml", "validation.json", "metrics_paper.json", "gains.yaml"):
        assert (out / name).is_file(), name
    for name in ("gains_pid.yaml", "metrics_tuned.json", "gains_ros2.yaml", "study.html"):
        assert (out / name).is_file(), name
    assert load_gains(out / "gains.yaml").controller == "proposed"
    assert "<table" in (out / "study.html").read_text(encoding="utf-8")


def test_second_run_reuses_every_stage(base: tuple[Path, Path]) -> None:
    folder, _ = base
    result = run_study(load_study(folder / "base.yaml"), announce=lambda line: None)
    assert all(_reused(result.outcomes).values())


def test_changed_tuning_weight_reruns_tuning_and_what_follows(base: tuple[Path, Path]) -> None:
    folder, _ = base
    tuning = {**TINY_TUNING, "objective": {"effort_weight": 0.2}}
    path = _variant(base, "weight", folder / "drive.csv", tuning)
    reused = _reused(run_study(load_study(path), announce=lambda line: None).outcomes)
    assert reused == {
        "identify": True,
        "validate": True,
        "simulate": True,
        "tune": False,
        "evaluate": False,
        "export": False,
        "report": False,
    }


def test_changed_drive_log_reruns_identification_and_everything_after(
    base: tuple[Path, Path],
) -> None:
    folder, _ = base
    lines = (folder / "drive.csv").read_text(encoding="utf-8").splitlines()
    changed = folder / "drive_changed.csv"
    changed.write_text("\n".join(lines[:4001]) + "\n", encoding="utf-8")  # the first 20 s
    path = _variant(base, "drive", changed, TINY_TUNING)
    reused = _reused(run_study(load_study(path), announce=lambda line: None).outcomes)
    assert reused == dict.fromkeys(STAGES, False)


def test_killed_run_resumes_at_the_stage_it_was_in(base: tuple[Path, Path]) -> None:
    folder, _ = base
    path = _study_text(folder, "killed", folder / "drive.csv", TINY_TUNING)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        [sys.executable, "-m", "mrba_tune", "study", str(path)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    assert process.stderr is not None
    for line in process.stderr:
        if line.startswith("[2/7] validate ..."):
            process.send_signal(signal.SIGKILL)
            break
    process.wait(timeout=60)
    out = folder / "out_killed"
    assert (out / "model.yaml").is_file()
    assert not (out / "validation.json").exists()
    result = run_study(load_study(path), announce=lambda line: None)
    assert _reused(result.outcomes) == {name: name == "identify" for name in STAGES}
    assert (out / "study.html").is_file()
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"tunning": {}}, "unknown key 'tunning' (did you mean 'tuning'?)"),
        ({"drive": {"estimation": ["missing.csv"]}}, "data file 'missing.csv' not found"),
        ({"robot": {"delay_samples": "one"}}, "robot.delay_samples: expected int"),
        ({"tuning": {"objective": {"effort_weigth": 1.0}}}, "did you mean 'effort_weight'"),
    ],
)
def test_bad_study_files_exit_3_naming_the_key_or_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: dict[str, Any], message: str
) -> None:
    log = tmp_path / "drive.csv"
    shutil.copy(DATA / "drive/synthetic/validation_1.csv", log)
    path = _study_text(tmp_path, "bad", log, {})
    import yaml

    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    for key, value in edit.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict) and key != "tunning":
            data[key].update(value)
        else:
            data[key] = value
    path.write_text(dump_yaml(data), encoding="utf-8")
    assert main(["study", str(path)]) == 3
    error = capsys.readouterr().err
    assert message in error and str(path) in error
    assert len(error.strip().splitlines()) == 1
    assert not (tmp_path / "out_bad").exists()
