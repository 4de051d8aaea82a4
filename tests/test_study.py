"""Studies: the whole chain from one file, cached stages, resume after a kill, bad study files.

One small study (one 60 s drive log, two short walks, a tiny tuning budget) runs once per module;
variants copy its output folder and change one thing, so each test shows exactly which stages
rerun.
"""

from __future__ import annotations

import json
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
from mrba_tune.study.pipeline import load_study, run_study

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
        from mrba_tune.data.gait import generate_scenario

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
    from mrba_tune.control.gains import load_gains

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


def test_a_failed_tuning_is_a_warning_read_from_the_result_status(
    base: tuple[Path, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The study reads the tuning's status from the stage's result (no message matching): a
    failed optimiser leaves its gain files in place, the later stages run, and the run ends
    with the warning (exit code 4 from the command)."""
    import dataclasses

    import mrba_tune.tuner.stage as tune_stage_module

    real = tune_stage_module.tune_stage

    def failing(*args: Any, **kwargs: Any) -> Any:
        done = real(*args, **kwargs)
        failed = dataclasses.replace(done.result, status="failed-best-stable-kept")
        return dataclasses.replace(done, result=failed)

    monkeypatch.setattr(tune_stage_module, "tune_stage", failing)
    folder, _ = base
    tuning = {**TINY_TUNING, "objective": {"effort_weight": 0.3}}
    path = _variant(base, "failed", folder / "drive.csv", tuning)
    result = run_study(load_study(path), announce=lambda line: None)
    assert [o.name for o in result.outcomes] == list(STAGES)
    (warning,) = result.warnings
    assert "best stable point found was kept in" in warning
    assert warning.endswith("marked tuning_status: failed-best-stable-kept")
    assert (result.output / "gains_ros2.yaml").is_file()  # the stages after tune ran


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
        (
            {"robot": {"delay_samples": "one"}},
            "robot.delay_samples: expected an integer, found str 'one'",
        ),
        ({"tuning": {"objective": {"effort_weigth": 1.0}}}, "did you mean 'effort_weight'"),
        (
            {"robot": {"controller_rate_hz": float("nan")}},
            "robot.controller_rate_hz: nan is not a finite number",
        ),
        ({"tuning": {"seed": float("inf")}}, "tuning.seed: inf is not a finite number"),
        (
            {"walking": {"training": ["../elsewhere/walk.json"]}},
            "'../elsewhere/walk.json' has extension '.json', not a trajectory",
        ),
        (
            {"drive": {"validation": ["../../etc/hosts"]}},
            "'../../etc/hosts' has extension '', not a drive log",
        ),
        ({"drive": {"structure": "second-order"}}, "drive.structure 'second-order' is unknown"),
        (
            {"drive": {"fix": {"left.inertia_gain": 1.0}}},
            "drive.fix: --fix: unknown parameter 'left.inertia_gain'",
        ),
        ({"drive": {"validation": ["walk_12s.csv"]}}, "walk_12s.csv: no drive channel found"),
        (
            {"drive": {"time_unit": "minutes"}},
            "drive.time_unit 'minutes' is unknown; expected one of",
        ),
        ({"simulation": {"substeps": 0}}, "simulation.substeps: must be >= 1, found 0"),
        ({"export": {"node": "my node"}}, "export.node: expected a ROS 2 node name"),
        ({"output": "bad.yaml"}, "bad.yaml: output folder is a file"),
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
    before = sorted(tmp_path.rglob("*"))
    assert main(["study", str(path)]) == 3
    error = capsys.readouterr().err
    assert message in error and str(path) in error
    assert len(error.strip().splitlines()) == 1
    assert not (tmp_path / "out_bad").exists()
    assert sorted(tmp_path.rglob("*")) == before  # no settings.yaml, tuning.yaml or anything


def test_output_folder_that_is_a_file_or_holds_an_input_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "drive.csv"
    shutil.copy(DATA / "drive/synthetic/validation_1.csv", log)
    path = _study_text(tmp_path, "bad", log, {})
    (tmp_path / "out_bad").write_text("a file where the output folder goes")
    assert main(["study", str(path)]) == 3
    assert "out_bad: output folder is a file, but a folder is expected" in capsys.readouterr().err
    # An output folder that holds a study input it would overwrite (here: model.yaml).
    (tmp_path / "out_bad").unlink()
    (tmp_path / "out_bad").mkdir()
    shutil.copy(log, tmp_path / "out_bad" / "model.yaml")
    import yaml

    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    data["walking"]["holdout"] = ["out_bad/model.yaml"]
    path.write_text(dump_yaml(data), encoding="utf-8")
    assert main(["study", str(path)]) == 3
    error = capsys.readouterr().err
    assert "extension '.yaml', not a trajectory" in error  # the extension check comes first


def test_a_duplicated_key_in_a_study_file_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "drive.csv"
    shutil.copy(DATA / "drive/synthetic/validation_1.csv", log)
    path = _study_text(tmp_path, "bad", log, {})
    path.write_text(path.read_text(encoding="utf-8") + "robot: {delay_samples: 1}\n")
    assert main(["study", str(path)]) == 3
    error = capsys.readouterr().err
    assert f"{path}: duplicated key 'robot'" in error
    assert not (tmp_path / "out_bad").exists()


# ------------------------------------------------------------------------------------------------
# Concurrency: one run an output folder; stage records bound to their run
# ------------------------------------------------------------------------------------------------


def test_stage_records_bind_each_output_to_the_run_that_wrote_it(base: tuple[Path, Path]) -> None:
    from mrba_tune.fileio import read_json, sha256_file

    _, out = base
    records = {name: read_json(out / ".stages" / f"{name}.json") for name in STAGES}
    run_ids = {record["run_id"] for record in records.values()}
    assert len(run_ids) == 1 and run_ids != {""}  # one fresh run wrote every stage
    export = records["export"]
    assert export["from"]["gains.yaml"] == {"stage": "tune", "run_id": records["tune"]["run_id"]}
    assert export["inputs"]["gains.yaml"] == records["tune"]["outputs"]["gains.yaml"]
    assert export["inputs"]["gains.yaml"] == sha256_file(out / "gains.yaml")
    assert records["identify"]["from"] == {}
    assert not (out / ".mrba-tune.lock").exists()  # released at the end of the run


def test_a_second_run_into_a_locked_folder_exits_3_naming_the_lock(
    base: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    from mrba_tune.study.pipeline import output_lock

    folder, _ = base
    path = _variant(base, "locked", folder / "drive.csv", TINY_TUNING)
    out = folder / "out_locked"
    (out / "settings.yaml").unlink()
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    with output_lock(out, "the first run") as lock:
        assert main(["study", str(path)]) == 3
        assert (out / ".mrba-tune.lock").is_file()
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1
    assert f"{out / '.mrba-tune.lock'}: the output folder is in use by another run" in error
    assert f"pid {os.getpid()} on host " in error and lock.run_id in error
    assert not (out / "settings.yaml").exists()  # refused before writing anything
    after = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    assert after == before


def test_a_lock_left_by_another_host_is_refused(
    base: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    folder, _ = base
    path = _variant(base, "otherhost", folder / "drive.csv", TINY_TUNING)
    lock = folder / "out_otherhost" / ".mrba-tune.lock"
    lock.write_text(json.dumps({"pid": 1, "host": "robot-07", "started": "2026-12-15T08:00:00Z"}))
    assert main(["study", str(path)]) == 3
    error = capsys.readouterr().err
    assert f"{lock}: locked by a run on host 'robot-07'" in error and "delete the lock" in error
    assert json.loads(lock.read_text())["host"] == "robot-07"  # left for its owner


def test_a_stale_lock_of_a_dead_process_is_taken_over_with_a_warning(
    base: tuple[Path, Path],
) -> None:
    import json
    import socket

    folder, out = base
    copy = folder / "out_stale"
    shutil.copytree(out, copy)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock = copy / ".mrba-tune.lock"
    owner = {"pid": dead.pid, "host": socket.gethostname(), "started": "2026-12-15T08:00:00Z"}
    lock.write_text(json.dumps(owner))
    lines: list[str] = []
    study = load_study(folder / "base.yaml", output=copy)
    result = run_study(study, announce=lines.append)
    assert all(_reused(result.outcomes).values())
    warning = [line for line in lines if "took over a stale lock" in line]
    assert len(warning) == 1 and f"pid {dead.pid} on host {owner['host']}" in warning[0]
    assert not lock.exists()


_PAUSE_WHILE_WRITING = """
import contextlib, os, sys, time
import mrba_tune.fileio as fileio

real = fileio.atomic_open

@contextlib.contextmanager
def paused(path, mode="w"):
    with real(path, mode) as handle:
        yield handle
        if os.path.basename(path) == sys.argv[2]:
            handle.flush()  # the temporary file holds the data; the rename has not happened
            print("PAUSED", file=sys.stderr, flush=True)
            time.sleep(120)

fileio.atomic_open = paused
from mrba_tune.cli import main
sys.exit(main(["study", sys.argv[1], "--out", sys.argv[3]]))
"""


def test_sigkill_while_a_stage_writes_resumes_consistently(
    base: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """Kill a study inside the export stage's atomic write, then resume it.

    A copy of the base output folder has every stage cached but a hand-edited gains_ros2.yaml,
    so only the export reruns. The subprocess is SIGKILLed while its temporary gains_ros2.yaml
    is written but not yet renamed, holding the folder's lock.
    """
    folder, base_out = base
    out = folder / "out_killmid"
    shutil.copytree(base_out, out)
    (out / "gains_ros2.yaml").write_text("edited by hand\n", encoding="utf-8")
    path = folder / "base.yaml"
    process = subprocess.Popen(
        [sys.executable, "-c", _PAUSE_WHILE_WRITING, str(path), "gains_ros2.yaml", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert process.stderr is not None
    try:
        for line in process.stderr:
            if line.startswith("PAUSED"):
                break
        temporaries = list(out.glob(".gains_ros2.yaml.*.tmp"))
        expected = (base_out / "gains_ros2.yaml").read_text(encoding="utf-8")
        assert len(temporaries) == 1 and temporaries[0].read_text(encoding="utf-8") == expected
        # A second run while the first one is inside a stage: refused, naming the lock.
        assert main(["study", str(path), "--out", str(out)]) == 3
        error = capsys.readouterr().err
        assert ".mrba-tune.lock: the output folder is in use" in error
        assert f"pid {process.pid} on host" in error
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=60)
    # Killed inside the write: the old file is whole, the stage has no record, the lock remains.
    assert (out / "gains_ros2.yaml").read_text(encoding="utf-8") == "edited by hand\n"
    assert not (out / ".stages" / "export.json").exists()
    assert (out / ".mrba-tune.lock").is_file()
    lines: list[str] = []
    result = run_study(load_study(path, output=out), announce=lines.append)
    assert _reused(result.outcomes) == {name: name != "export" for name in STAGES}
    assert (out / "gains_ros2.yaml").read_text(encoding="utf-8") == expected
    assert any(f"pid {process.pid} on host" in line and "stale lock" in line for line in lines)
    assert any("removed 1 temporary file(s)" in line for line in lines)
    assert not list(out.glob(".*.tmp")) and not list((out / ".stages").glob(".*.tmp"))
    assert not (out / ".mrba-tune.lock").exists()


def test_output_lock_records_its_owner_and_refuses_a_second_holder(tmp_path: Path) -> None:
    import json
    import socket

    from mrba_tune.errors import ConfigError
    from mrba_tune.study.pipeline import output_lock

    path = tmp_path / ".mrba-tune.lock"
    with output_lock(tmp_path, "s.yaml") as lock:
        assert json.loads(path.read_text()) == {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": lock.started,
            "run_id": lock.run_id,
            "study": "s.yaml",
        }
        assert lock.taken_over == ""
        with (
            pytest.raises(ConfigError, match=rf"{path}: the output folder is in use"),
            output_lock(tmp_path),
        ):
            pass
        assert path.is_file()  # the refused attempt leaves the owner's lock alone
    assert not path.exists()


def test_a_lock_held_by_another_process_is_refused_then_taken_over_after_sigkill(
    tmp_path: Path,
) -> None:
    from mrba_tune.errors import ConfigError
    from mrba_tune.study.pipeline import output_lock

    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time, pathlib\n"
            "from mrba_tune.study.pipeline import output_lock\n"
            "with output_lock(pathlib.Path(sys.argv[1])):\n"
            "    print('HELD', flush=True)\n"
            "    time.sleep(120)\n",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None
    try:
        assert holder.stdout.readline().strip() == "HELD"
        with (
            pytest.raises(ConfigError, match=rf"in use by another run \(pid {holder.pid} on"),
            output_lock(tmp_path),
        ):
            pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=60)
    with output_lock(tmp_path) as lock:
        assert f"pid {holder.pid} on host" in lock.taken_over
        assert "that process is no longer holding it" in lock.taken_over


def test_table_1_names_how_the_pid_was_kept_off_the_walks_it_reports(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from mrba_tune.study.pipeline import table_1_summary

    row = {
        "mean_abs_ex_cm": 1.234,
        "mean_abs_ey_cm": 0.5,
        "max_abs_ex_cm": 3.0,
        "max_abs_ey_cm": 2.0,
        "stable_runs": 2,
        "runs": 3,
    }
    content = {
        "summary": {"pid": row, "proposed": {**row, "stable_runs": 3}},
        "provenance": {"pid_baseline": {"method": "leave-one-out"}},
    }
    (tmp_path / "metrics_paper.json").write_text(json.dumps(content))
    lines = table_1_summary(SimpleNamespace(output=tmp_path)).splitlines()  # type: ignore[arg-type]
    assert lines[1].startswith("PID baseline (leave-one-out), all walks")
    assert (
        "       1.23       0.50       3.00       2.00  2/3 (errors up to where runs stopped)"
        in (lines[1])
    )
    assert lines[2].startswith("paper gains, all walks") and lines[2].endswith("  3/3")


def test_walking_start_is_global_or_per_walk_and_checked(tmp_path: Path) -> None:
    import yaml

    from mrba_tune.errors import ConfigError

    log = tmp_path / "drive.csv"
    shutil.copy(DATA / "drive/synthetic/validation_1.csv", log)
    path = _study_text(tmp_path, "starts", log, {})
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    walk = (tmp_path / "walk_12s.csv").resolve()
    holdout = (tmp_path / data["walking"]["holdout"][0]).resolve()

    def load(start: Any, simulation: dict[str, Any] | None = None) -> Any:
        data["walking"]["start"] = start
        data["simulation"] = simulation or {}
        path.write_text(dump_yaml(data), encoding="utf-8")
        return load_study(path)

    per_walk = load({data["walking"]["holdout"][0]: "walking"})
    assert per_walk.tune_starts == {str(walk): "rest", str(holdout): "walking"}
    everywhere = load("walking")
    assert everywhere.tune_starts == {str(walk): "walking", str(holdout): "walking"}
    assert everywhere.simulation["start"] == "walking"  # the simulate stages start so too
    assert load({"walk_12s.csv": "rest"}, {"start": "walking"}).tune_starts == {
        str(walk): "rest",
        str(holdout): "walking",
    }
    with pytest.raises(ConfigError, match=r"walking\.start: 'other\.csv' is none of the"):
        load({"other.csv": "walking"})
    with pytest.raises(ConfigError, match="did you mean 'walking'"):
        load({"walk_12s.csv": "walkng"})
    with pytest.raises(ConfigError, match="but simulation.start is 'rest'; give the start once"):
        load("walking", {"start": "rest"})
