"""Outputs never overwrite inputs, are all checked before any work, and fail in one line.

Every command's output flags and side files are compared with its inputs by resolved path and
by (st_dev, st_ino), so a symbolic or hard link to an input is caught; a refused command never
starts (its ``run`` is replaced by one that fails the test) and writes nothing.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from mrba_tune import fileio
from mrba_tune.cli import main
from mrba_tune.errors import ConfigError
from mrba_tune.fileio import atomic_open, write_text_atomic

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"


def _error_line(capsys: pytest.CaptureFixture[str], argv: list[str], code: int = 3) -> str:
    capsys.readouterr()
    returned = main(argv)
    error = capsys.readouterr().err
    assert "internal error" not in error and "Traceback" not in error, error
    assert returned == code, f"exit {returned}: {error}"
    lines = error.strip().splitlines()
    assert len(lines) == 1, error
    return lines[0]


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, Path]:
    """Copies of one input of each kind, in a folder of their own."""
    from mrba_tune.control.gains import paper_gains, save_gains

    folder = tmp_path / "inputs"
    folder.mkdir()
    found = {
        "log": folder / "log.csv",
        "model": folder / "model.yaml",
        "walk": folder / "walk.csv",
        "study": folder / "study.yaml",
        "gains": folder / "gains.yaml",
        "settings": folder / "settings.yaml",
    }
    shutil.copy(DATA / "drive/synthetic/validation_1.csv", found["log"])
    shutil.copy(DATA / "drive/synthetic/reference_wheels.yaml", found["model"])
    shutil.copy(DATA / "walking/generated/scenario_30s_seed1.csv", found["walk"])
    shutil.copy(ROOT / "studies/paper.yaml", found["study"])
    shutil.copy(ROOT / "studies/settings/paper.yaml", found["settings"])
    # a gain file that records a real actuator (the v3 load rule): the paper drive at
    # 300 rad/s, where the paper's gains pass the margin floors
    from dataclasses import replace as _replace

    from mrba_tune.ident.synthetic import reference_model as _reference
    from mrba_tune.plant.drive import DRIVE_PRESETS as _DRIVES
    from mrba_tune.plant.model import Plant as _Plant
    from mrba_tune.plant.robot import RobotConfig as _Robot

    fast = _replace(_DRIVES["paper"], bandwidth_rad_s=300.0)
    save_gains(
        paper_gains(), found["gains"], actuator=_Plant.build(_reference(), _Robot(drive=fast))
    )
    return found


# command -> (argv with {names}, the output flag, the input the output is pointed at)
_CASES: dict[str, tuple[list[str], str, str]] = {
    "identify": (["identify", "{log}"], "--out", "log"),
    "validate": (["validate", "{model}", "{log}"], "--out", "log"),
    "validate-model": (["validate", "{model}", "{log}"], "--out", "model"),
    "simulate-walk": (
        ["simulate", "--model", "{model}", "--trajectory", "{walk}"],
        "--out",
        "walk",
    ),
    "simulate-model": (
        ["simulate", "--model", "{model}", "--trajectory", "{walk}"],
        "--out",
        "model",
    ),
    "simulate-series": (
        ["simulate", "--model", "{model}", "--trajectory", "{walk}", "--gains", "{gains}"],
        "--series",
        "gains",
    ),
    "simulate-settings": (
        ["simulate", "--model", "{model}", "--trajectory", "{walk}", "--settings", "{settings}"],
        "--out",
        "settings",
    ),
    "tune": (["tune", "--model", "{model}", "--trajectory", "{walk}"], "--out", "model"),
    "analyse": (["analyse", "{gains}"], "--json", "gains"),
    "export": (["export", "{gains}", "--format", "ros2"], "--out", "gains"),
    "export-model": (
        ["export", "{gains}", "--format", "ros2", "--model", "{model}"],
        "--out",
        "model",
    ),
    "fit-drive": (["fit-drive", "{log}"], "--json", "log"),
    "conditions": (
        ["conditions", "--model", "{model}", "--pid", "{gains}", "--stepping", "{walk}"],
        "--json",
        "walk",
    ),
}


def _never_run(monkeypatch: pytest.MonkeyPatch, command: str) -> None:
    module = importlib.import_module(f"mrba_tune.cli.{command.replace('-', '_')}")

    def never(args: Any) -> int:
        raise AssertionError(f"'{command}' started although an output is one of its inputs")

    monkeypatch.setattr(module, "run", never)


@pytest.mark.parametrize("link", ["same path", "symbolic link", "hard link"])
@pytest.mark.parametrize("case", sorted(_CASES))
def test_an_output_that_is_an_input_is_refused_before_any_work(
    tmp_path: Path,
    files: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    case: str,
    link: str,
) -> None:
    template, flag, victim = _CASES[case]
    argv = [word.format(**{k: str(v) for k, v in files.items()}) for word in template]
    _never_run(monkeypatch, argv[0])
    source = files[victim]
    before = source.read_bytes()
    if link == "same path":
        # Spelt differently from the input: a relative path through a detour.
        monkeypatch.chdir(tmp_path)
        target = Path("inputs") / ".." / "inputs" / source.name
    elif link == "symbolic link":
        target = tmp_path / ("link" + source.suffix)
        target.symlink_to(source)
    else:
        target = tmp_path / ("hard" + source.suffix)
        os.link(source, target)
    line = _error_line(capsys, [*argv, flag, str(target)])
    assert str(target) in line and str(source) in line, line
    assert "would overwrite the input" in line
    assert source.read_bytes() == before


def test_report_refuses_a_folder_that_holds_an_input_page_and_a_page_as_its_out(
    tmp_path: Path,
    files: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _never_run(monkeypatch, "report")
    line = _error_line(capsys, ["report", str(files["gains"]), "--out", str(files["gains"])])
    assert "is a file, but a folder is expected" in line
    page = tmp_path / "pages" / "gains.html"
    page.parent.mkdir()
    page.write_text("<html></html>")
    line = _error_line(
        capsys, ["report", str(files["gains"]), str(page), "--out", str(page.parent)]
    )
    assert str(page) in line and "is the folder of the input" in line


def test_two_outputs_of_one_command_may_not_be_the_same_file(
    tmp_path: Path,
    files: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _never_run(monkeypatch, "simulate")
    out = tmp_path / "metrics.json"
    argv = ["simulate", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    line = _error_line(capsys, [*argv, "--out", str(out), "--series", str(out)])
    assert "--series is also the --out" in line


def test_tune_refuses_a_folder_where_the_pid_gain_file_goes_before_tuning(
    tmp_path: Path,
    files: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The issue's case: ``d/gains_pid.yaml`` a folder; nothing is tuned or written."""
    import mrba_tune.tuner.tuning as tuning

    def never(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("tuning started although a side output is unusable")

    monkeypatch.setattr(tuning, "run_tuning", never)
    folder = tmp_path / "d"
    (folder / "gains_pid.yaml").mkdir(parents=True)
    argv = ["tune", "--model", str(files["model"]), "--trajectory", str(files["walk"])]
    line = _error_line(capsys, [*argv, "--out", str(folder / "gains.yaml")])
    assert str(folder / "gains_pid.yaml") in line and "is a folder" in line
    assert sorted(p.name for p in folder.iterdir()) == ["gains_pid.yaml"]
    # The tuning JSON beside it, and the library call (the study's and notebooks' way in).
    (folder / "gains_pid.yaml").rmdir()
    (folder / "gains.tuning.json").mkdir()
    line = _error_line(capsys, [*argv, "--out", str(folder / "gains.yaml")])
    assert "gains.tuning.json: tuning JSON (beside --out) is a folder" in line
    from mrba_tune.tuner.stage import tune_stage

    with pytest.raises(ConfigError, match="gains.tuning.json: tuning JSON is a folder"):
        tune_stage(files["model"], [files["walk"]], out=folder / "gains.yaml")
    with pytest.raises(ConfigError, match="is the input"):
        tune_stage(files["model"], [files["walk"]], out=files["walk"])
    assert sorted(p.name for p in folder.iterdir()) == ["gains.tuning.json"]


def test_tune_writes_the_deployable_gain_file_last_and_removes_the_rest_on_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A failure while writing the outputs leaves no gain file and no half set."""
    from mrba_tune.control import gains as gain_module
    from mrba_tune.tuner import stage

    order: list[str] = []
    real_save = gain_module.save_gains

    def failing_save(gains: Any, path: Any, **kwargs: Any) -> Any:
        order.append(Path(path).name)
        if Path(path).name == "g.yaml":
            raise ConfigError(f"{path}: the disk is full")
        return real_save(gains, path, **kwargs)

    monkeypatch.setattr(gain_module, "save_gains", failing_save)
    written = _fake_tuning_outputs(tmp_path, monkeypatch, stage)
    assert order == ["g_pid.yaml", "g.yaml"]
    assert written == []


def _fake_tuning_outputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, stage: Any) -> list:
    """Run tune_stage's writing with a real paper-gains result, tuning replaced by it."""
    import mrba_tune.tuner.tuning as tuning
    from mrba_tune.control.gains import paper_gains

    class Result:
        def to_dict(self) -> dict[str, Any]:
            return {"schema": "fake"}

    class Job:
        result = Result()

    monkeypatch.setattr(tuning, "run_tuning", lambda *a, **k: Job())
    monkeypatch.setattr(
        stage, "_checked_gains", lambda job, name: (paper_gains(), paper_gains(), {})
    )
    model = tmp_path / "m.yaml"
    shutil.copy(DATA / "drive/synthetic/reference_wheels.yaml", model)
    walk = tmp_path / "w.csv"
    shutil.copy(DATA / "walking/generated/scenario_30s_seed1.csv", walk)
    out = tmp_path / "out"
    with pytest.raises(ConfigError, match="the disk is full"):
        stage.tune_stage(model, [walk], out=out / "g.yaml")
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


# ------------------------------------------------------------------------------------------------
# Path problems that used to be "internal error" (exit 1)
# ------------------------------------------------------------------------------------------------


def test_an_out_symlink_loop_is_one_line_exit_3(
    tmp_path: Path, files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    loop = tmp_path / "loop.yaml"
    loop.symlink_to(loop)
    argv = ["export", str(files["gains"]), "--format", "ros2", "--out", str(loop)]
    line = _error_line(capsys, argv)
    assert str(loop) in line and "symbolic link loop" in line
    pair = tmp_path / "a.yaml"
    pair.symlink_to(tmp_path / "b.yaml")
    (tmp_path / "b.yaml").symlink_to(pair)
    line = _error_line(capsys, [*argv[:-1], str(pair)])
    assert "symbolic link loop" in line
    # The writer itself, reached without the command line's check, says the same.
    with pytest.raises(ConfigError, match="symbolic link loop"):
        write_text_atomic(loop, "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.yaml", "b.yaml", "inputs", "loop.yaml"]


@pytest.mark.parametrize("length", [300, 250, 240])
def test_a_file_name_too_long_is_one_line_exit_3(
    tmp_path: Path, files: dict[str, Path], capsys: pytest.CaptureFixture[str], length: int
) -> None:
    """300 bytes is over the file system's 255; 240 leaves no room for the temporary."""
    out = tmp_path / ("g" * (length - 5) + ".yaml")
    argv = ["export", str(files["gains"]), "--format", "ros2", "--out", str(out)]
    line = _error_line(capsys, argv)
    assert f"file name is {length} bytes" in line and "shorten it" in line
    folder = tmp_path / ("d" * 300) / "r.yaml"
    line = _error_line(capsys, [*argv[:-1], str(folder)])
    assert "folder name of 300 bytes" in line


def test_a_name_just_short_enough_is_written(tmp_path: Path, files: dict[str, Path]) -> None:
    # The temporary ".NAME.<pid>.<12 hex>.tmp" adds at most 1 + 1 + 10 + 1 + 12 + 4 = 29 bytes.
    limit = os.pathconf(tmp_path, "PC_NAME_MAX") - 29
    out = tmp_path / ("g" * (limit - 5) + ".yaml")
    assert main(["export", str(files["gains"]), "--format", "ros2", "--out", str(out)]) == 0
    assert out.is_file() and len(out.name) == limit
    longer = tmp_path / ("g" * (limit - 4) + ".yaml")
    assert main(["export", str(files["gains"]), "--format", "ros2", "--out", str(longer)]) == 3


def _full_disk(monkeypatch: pytest.MonkeyPatch) -> None:
    """Temporaries that write to /dev/full: every write fails with ENOSPC, as on a full disk."""
    import mrba_tune.fileio as fileio

    real = fileio._create_temporary

    def on_full_disk(target: Path) -> tuple[int, str]:
        fd, name = real(target)
        os.close(fd)
        return os.open("/dev/full", os.O_WRONLY), name

    monkeypatch.setattr(fileio, "_create_temporary", on_full_disk)


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("command", ["export", "validate"])
def test_a_full_disk_is_one_line_exit_3_and_leaves_nothing(
    tmp_path: Path,
    files: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
) -> None:
    _full_disk(monkeypatch)
    out_folder = tmp_path / "out"
    out_folder.mkdir()
    out = out_folder / "result.yaml"
    argv = {
        "export": ["export", str(files["gains"]), "--format", "ros2", "--out", str(out)],
        "validate": ["validate", str(files["model"]), str(files["log"]), "--out", str(out)],
    }[command]
    line = _error_line(capsys, argv)
    assert str(out) in line and "the disk is full" in line and "nothing was replaced" in line
    assert list(out_folder.iterdir()) == []


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_a_full_disk_on_a_large_write_keeps_the_one_line_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """More than the buffer: the close after the failed write fails again, and is not shown."""
    _full_disk(monkeypatch)
    with pytest.raises(ConfigError, match="the disk is full"):
        write_text_atomic(tmp_path / "big.txt", "x" * (1 << 20))
    with pytest.raises(ConfigError, match="the disk is full"), atomic_open(tmp_path / "b") as out:
        out.write("small")  # fails only at the flush
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------------
# Temporaries a kill -9 left
# ------------------------------------------------------------------------------------------------


def _killed_writer(target: Path) -> Path:
    """Start a process that writes ``target`` atomically, kill -9 it mid-write; its temporary."""
    script = (
        "import sys, time\n"
        "from mrba_tune.fileio import atomic_open\n"
        "with atomic_open(sys.argv[1]) as handle:\n"
        "    handle.write('half a file'); handle.flush()\n"
        "    print('writing', flush=True)\n"
        "    time.sleep(60)\n"
    )
    process = subprocess.Popen(
        [sys.executable, "-c", script, str(target)], stdout=subprocess.PIPE, text=True
    )
    assert process.stdout is not None
    assert process.stdout.readline().strip() == "writing"
    process.kill()
    process.wait(timeout=10)
    left = [p for p in target.parent.iterdir() if p.name.startswith(f".{target.name}.")]
    assert len(left) == 1, left
    assert left[0].name.endswith(".tmp") and f".{process.pid}." in left[0].name
    return left[0]


def test_a_killed_export_leaves_a_temporary_the_next_export_removes(
    tmp_path: Path, files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "robot.yaml"
    stale = _killed_writer(out)
    assert main(["export", str(files["gains"]), "--format", "ros2", "--out", str(out)]) == 0
    assert not stale.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inputs", "robot.yaml"]


def test_stale_siblings_are_only_those_of_dead_writers_of_that_file(tmp_path: Path) -> None:
    target = tmp_path / "gains.yaml"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    names = {
        "dead": f".gains.yaml.{dead.pid}.0123456789ab.tmp",
        "live": f".gains.yaml.{os.getppid()}.0123456789ab.tmp",  # the test runner's parent
        "own": f".gains.yaml.{os.getpid()}.0123456789ab.tmp",
        "legacy": ".gains.yaml.0123456789ab.tmp",  # a version without the pid
        "mkstemp": ".gains.yaml.k2j_x9q1.tmp",
        "other file": f".gains.yaml.1.{dead.pid}.0123456789ab.tmp",
        "not ours": ".gains.yaml.notes.tmp",
    }
    for name in names.values():
        (tmp_path / name).write_text("x")
    removed = {p.name for p in fileio.remove_stale_siblings(target)}
    assert removed == {names["dead"], names["legacy"], names["mkstemp"]}
    kept = {p.name for p in tmp_path.iterdir()}
    assert kept == {names[k] for k in ("live", "own", "other file", "not ours")}


def test_check_outputs_compares_resolved_paths_and_inodes(tmp_path: Path) -> None:
    source = tmp_path / "in.csv"
    source.write_text("x")
    assert fileio.check_outputs([(tmp_path / "out.csv", "file", "--out")], [source]) == [
        tmp_path / "out.csv"
    ]
    with pytest.raises(ConfigError, match=r"out.csv: --out is a link to the input .*in.csv"):
        os.link(source, tmp_path / "out.csv")
        fileio.check_outputs([(tmp_path / "out.csv", "file", "--out")], [source])
    # An input that does not exist (yet) cannot be overwritten; a missing output is fine.
    assert fileio.check_outputs([(tmp_path / "new.csv", "file", "")], [tmp_path / "gone.csv"])


def test_the_study_cleanup_knows_temporaries_named_with_a_process_id(tmp_path: Path) -> None:
    """remove_stale_temporaries (the study's, under its lock) matches the new names too."""
    from mrba_tune.fileio import remove_stale_temporaries

    (tmp_path / f".model.yaml.{os.getpid()}.0123456789ab.tmp").write_text("x")
    assert len(remove_stale_temporaries(tmp_path)) == 1


def test_a_report_folder_may_be_an_input_folder_but_not_hold_an_input_page(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    assert fileio.check_outputs([(bag, "folder", "--report")], [bag, bag / "metadata.yaml"])
    (bag / "identification.pdf").write_text("x")
    with pytest.raises(ConfigError, match=r"--report is the folder of the input .*\.pdf"):
        fileio.check_outputs([(bag, "folder", "--report")], [bag / "identification.pdf"])


def test_only_an_accepted_edit_re_signs_a_gain_file_in_place(
    tmp_path: Path, files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """The one in-place rewrite a user asks for by name; ROS 2 over the gain file is refused."""
    gains = files["gains"]
    line = _error_line(capsys, ["export", str(gains), "--format", "ros2", "--out", str(gains)])
    assert "would overwrite the input" in line
    argv = ["export", str(gains), "--format", "gains", "--out", str(gains)]
    assert "would overwrite the input" in _error_line(capsys, argv)
    assert main([*argv, "--accept-edits"]) == 0
    line = _error_line(
        capsys,
        ["export", str(gains), "--format", "gains", "--accept-edits"]
        + ["--model", str(files["model"]), "--out", str(files["model"])],
    )
    assert "would overwrite the input" in line
