"""Studies: one file names the data and settings of the whole chain, one command reruns it.

A study runs the pipeline's commands in order, each as a content-addressed stage
(:mod:`mrba_tune.study.stages`), all writing into one output folder (``reports/<name>/`` by
default)::

    identify  -> model.yaml, identification.html/.pdf
    validate  -> validation.json, validation.html/.pdf
    simulate  -> metrics_paper.json (paper gains and the PID baseline), simulation.html/.pdf
    tune      -> gains.yaml, gains_pid.yaml, gains.tuning.json, tuning.html/.pdf
    evaluate  -> metrics_tuned.json: the tuned gains on the held-out walks, evaluation.html/.pdf
    export    -> gains_ros2.yaml (ROS 2 parameter file)
    report    -> study.html/.pdf (the whole study, rebuilt from the files above)

Each stage calls the library function its command calls (``mrba-tune identify`` runs
:func:`mrba_tune.ident.stage.identify_stage`, and so on), so a study and a hand-run chain give
the same files. A stage reruns only when its settings or the
content of one of its input files changed; a rerun of an unchanged study recomputes nothing. An
interrupted run resumes at the stage that did not finish.

Paths in the study file are relative to the study file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import secrets
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrba_tune import checks
from mrba_tune.data.trajectories import HEADING_MODES, TRAJECTORY_EXTENSIONS
from mrba_tune.errors import BadInputError, ConfigError, closest_match
from mrba_tune.study.stages import StageOutcome, StageRunner

_TOP_KEYS = (
    "name",
    "description",
    "output",
    "drive",
    "walking",
    "robot",
    "arm",
    "simulation",
    "tuning",
    "export",
    "conditions",
)
_DRIVE_KEYS = (
    "estimation",
    "validation",
    "structure",
    "fix",
    "map",
    "counts_per_rev",
    "time_unit",
)
_WALKING_KEYS = (
    "training",
    "holdout",
    "sample_rate_hz",
    "pelvis_joint",
    "pelvis_markers",
    "length_unit",
    "start",
    "heading",
)
_SIMULATION_KEYS = ("substeps", "ideal_sensors", "start", "observer_input", "saturation_budget")
_EXPORT_KEYS = ("node", "layout")
# The extensions the readers take (mrba_tune.data.logs, mrba_tune.data.trajectories), checked at
# load so a
# wrong file is refused before anything is written.
_LOG_SUFFIXES = (".csv", ".txt", ".parquet", ".pq")
_TRAJECTORY_SUFFIXES = TRAJECTORY_EXTENSIONS
_ROS_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# Files a study writes into its output folder; a study input there would be overwritten.
OUTPUT_NAMES = (
    "settings.yaml",
    "tuning.yaml",
    "model.yaml",
    "validation.json",
    "metrics_paper.json",
    "metrics_tuned.json",
    "gains.yaml",
    "gains_pid.yaml",
    "gains.tuning.json",
    "gains_ros2.yaml",
    "simulation_paper.json.gz",
    "simulation_tuned.json.gz",
    "conditions.json",
    "study.html",
    "study.pdf",
)
LOCK_NAME = ".mrba-tune.lock"


@dataclass(frozen=True)
class Study:
    """A validated study file; every path is absolute."""

    name: str
    path: Path
    output: Path
    estimation_logs: tuple[Path, ...]
    validation_logs: tuple[Path, ...]
    structure: str = "first-order"
    fix: tuple[tuple[str, float], ...] = ()
    column_map: tuple[tuple[str, str], ...] = ()
    counts_per_rev: int = 4096
    time_unit: str = "s"
    training: tuple[Path, ...] = ()
    holdout: tuple[Path, ...] = ()
    robot: dict[str, Any] = field(default_factory=dict)
    arm: dict[str, Any] = field(default_factory=dict)
    simulation: dict[str, Any] = field(default_factory=dict)
    tuning: dict[str, Any] = field(default_factory=dict)
    export_node: str = "mrba_user_following"
    export_layout: str = "nested"
    description: str = ""
    # Flags for reading the walks (walking.pelvis_joint, pelvis_markers, length_unit, heading).
    trajectory_flags: tuple[str, ...] = ()
    # The one-change-at-a-time table (mrba-tune conditions): walks that start stepping in
    # place and walks that begin mid-stride; empty: no conditions stage.
    conditions_stepping: tuple[Path, ...] = ()
    conditions_mid_stride: tuple[Path, ...] = ()
    # walking.start: how the tuner starts on each walk, (walk file, start) of the walks not at
    # the global start (simulation.start, else rest)
    walk_starts: tuple[tuple[Path, str], ...] = ()

    @property
    def tune_starts(self) -> dict[str, str]:
        """Each training and held-out walk's start in the tuner (file -> ``rest`` or
        ``walking``): ``walking.start``'s per walk, else the global ``simulation.start``
        (which ``walking.start: walking`` sets), else rest."""
        chosen = self.simulation.get("start") or "rest"
        starts = dict.fromkeys([str(p) for p in (*self.training, *self.holdout)], chosen)
        starts.update({str(path): start for path, start in self.walk_starts})
        return starts

    @property
    def trajectory_options(self) -> dict[str, Any]:
        """The keywords of :func:`mrba_tune.data.trajectories.load_trajectory` the walking
        section sets (``pelvis_joint``, ``markers``, ``length_unit_m``, ``heading``), as plain
        data."""
        from mrba_tune.data.trajectories import parse_length_unit

        flags = dict(zip(self.trajectory_flags[::2], self.trajectory_flags[1::2], strict=True))
        options: dict[str, Any] = {}
        if "--pelvis-joint" in flags:
            options["pelvis_joint"] = flags["--pelvis-joint"]
        if "--pelvis-markers" in flags:
            options["markers"] = flags["--pelvis-markers"].split(",")
        if "--length-unit" in flags:
            options["length_unit_m"] = parse_length_unit(flags["--length-unit"])
        if "--heading" in flags:
            options["heading"] = flags["--heading"]
        return options


def _trajectory_flags(walking: dict[str, Any], where: str) -> tuple[str, ...]:
    """``walking`` overrides for motion capture as simulate/tune flags, checked here."""
    from mrba_tune.data.trajectories import parse_length_unit

    flags: list[str] = []
    joint = walking.get("pelvis_joint")
    if joint is not None:
        if not isinstance(joint, str) or not joint.strip():
            raise ConfigError(f"{where}: walking.pelvis_joint: expected a joint name")
        flags += ["--pelvis-joint", joint]
    markers = walking.get("pelvis_markers")
    if markers is not None:
        if (
            not isinstance(markers, list)
            or len(markers) not in (3, 4)
            or not all(isinstance(m, str) and m and "," not in m for m in markers)
        ):
            raise ConfigError(
                f"{where}: walking.pelvis_markers: expected a list of 4 waist marker names "
                "(left/right anterior, left/right posterior) or 3 (left/right anterior, sacral)"
            )
        flags += ["--pelvis-markers", ",".join(markers)]
    unit = walking.get("length_unit")
    if unit is not None:
        try:
            parse_length_unit(unit)
        except ValueError as error:
            raise ConfigError(f"{where}: walking.length_unit: {error}") from None
        flags += ["--length-unit", str(unit)]
    heading = walking.get("heading")
    if heading is not None:
        if heading not in HEADING_MODES:
            raise ConfigError(
                f"{where}: walking.heading: {heading!r} unknown"
                f"{closest_match(str(heading), HEADING_MODES)}; use one of {list(HEADING_MODES)}"
            )
        flags += ["--heading", heading]
    return tuple(flags)


def _mapping(value: Any, where: str) -> dict[str, Any]:
    return checks.mapping(value, where, none_is_empty=True)


def _paths(
    value: Any, base: Path, where: str, required: bool, suffixes: Sequence[str], what: str
) -> tuple[Path, ...]:
    if value is None:
        value = []
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(f"{where}: expected a list of file paths")
    if required and not value:
        raise ConfigError(f"{where}: needs at least one file")
    paths = tuple((base / v).resolve() for v in value)
    for given, path in zip(value, paths, strict=True):
        if path.suffix.lower() not in suffixes:
            raise ConfigError(
                f"{where}: '{given}' has extension '{path.suffix}', not a {what} "
                f"({', '.join(suffixes)}); check the path"
            )
        if not path.is_file():
            raise ConfigError(f"{where}: data file '{given}' not found (looked for {path})")
    return paths


def _walk_starts(
    value: Any, base: Path, walks: Sequence[Path], simulation: dict[str, Any], where: str
) -> tuple[tuple[Path, str], ...]:
    """``walking.start``: one start for every walk (it then sets ``simulation.start`` too) or a
    mapping FILE -> start (files relative to the study, each a training or held-out walk)."""
    from mrba_tune.plant.settings import START_MODES

    here = f"{where}: walking.start"
    if value is None:
        return ()
    if isinstance(value, str):
        checks.choice(value, START_MODES, here)
        given = simulation.get("start")
        if given is not None and given != value:
            raise ConfigError(
                f"{here}: {value!r} but simulation.start is {given!r}; give the start once"
            )
        simulation["start"] = value
        return ()
    mapping = _mapping(value, here)
    out = []
    for name, start in mapping.items():
        path = (base / str(name)).resolve()
        if path not in walks:
            raise ConfigError(
                f"{here}: '{name}' is none of the training or held-out walks (looked for "
                f"{path}); name a file of walking.training or walking.holdout"
            )
        out.append((path, checks.choice(start, START_MODES, f"{here}.{name}")))
    return tuple(out)


def _refuse_non_finite(value: Any, where: str) -> None:
    """Refuse NaN and infinity anywhere in a section (``.nan`` is valid YAML, not a setting)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{where}: {value} is not a finite number; give a number")
    if isinstance(value, dict):
        for key, item in value.items():
            _refuse_non_finite(item, f"{where}.{key}")
    elif isinstance(value, list):
        for index, item in enumerate(value):
            _refuse_non_finite(item, f"{where}[{index}]")


def _check_simulation(section: dict[str, Any], where: str) -> None:
    from mrba_tune.control.gains import OBSERVER_INPUTS

    checks.check_keys(section, _SIMULATION_KEYS, where)
    checks.integer(section.get("substeps", 1), f"{where}.substeps", minimum=1)
    checks.boolean(section.get("ideal_sensors", False), f"{where}.ideal_sensors")
    checks.choice(section.get("start", "rest"), ("rest", "walking"), f"{where}.start")
    checks.choice(
        section.get("observer_input", "applied"), OBSERVER_INPUTS, f"{where}.observer_input"
    )
    if "saturation_budget" in section:
        from mrba_tune.plant.settings import check_saturation_budget

        check_saturation_budget(section["saturation_budget"], f"{where}.saturation_budget")


def _check_export(section: dict[str, Any], where: str) -> None:
    checks.check_keys(section, _EXPORT_KEYS, where)
    node = section.get("node", "mrba_user_following")
    if not isinstance(node, str) or not _ROS_NAME.match(node):
        raise ConfigError(
            f"{where}.node: expected a ROS 2 node name (letters, digits, _), found {node!r}"
        )
    checks.choice(section.get("layout", "nested"), ("nested", "flat"), f"{where}.layout")


def load_study(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None) -> Study:
    """Read and validate a study file; unknown keys and missing data files are errors.

    Everything is checked here, before a run writes anything: keys, types, ranges and finite
    numbers of every section (the robot, arm and tuning sections with the same checks as the
    commands that read them), the data files (present, with an extension their reader takes),
    and the output folder (a folder, writable, holding no study input it would overwrite).
    """
    from mrba_tune.data.logs import TIME_UNITS
    from mrba_tune.fileio import check_output_path, read_yaml
    from mrba_tune.ident.motor_model import STRUCTURES
    from mrba_tune.plant.settings import settings_from_dict

    study_path = Path(path).resolve()
    where = str(path)
    data = _mapping(read_yaml(path), where)
    checks.check_keys(data, _TOP_KEYS, where)
    for key, value in data.items():
        _refuse_non_finite(value, f"{where}: {key}")
    base = study_path.parent
    name = data.get("name", study_path.stem)
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ConfigError(f"{where}: name: expected a folder-safe string, found {name!r}")
    description = checks.text(data.get("description", ""), f"{where}: description", empty=True)

    drive = _mapping(data.get("drive"), f"{where}: drive")
    checks.check_keys(drive, _DRIVE_KEYS, f"{where}: drive")
    fix = _mapping(drive.get("fix"), f"{where}: drive.fix")
    for key, value in fix.items():
        checks.number(value, f"{where}: drive.fix.{key}")
    column_map = _mapping(drive.get("map"), f"{where}: drive.map")
    for key, value in column_map.items():
        if not isinstance(key, str) or not isinstance(value, str) or not value:
            raise ConfigError(f"{where}: drive.map.{key}: expected a column name, found {value!r}")
    structure = checks.choice(
        drive.get("structure", "first-order"), STRUCTURES, f"{where}: drive.structure"
    )
    counts = checks.integer(
        drive.get("counts_per_rev", 4096), f"{where}: drive.counts_per_rev", minimum=1
    )
    time_unit = checks.choice(drive.get("time_unit", "s"), TIME_UNITS, f"{where}: drive.time_unit")

    walking = _mapping(data.get("walking"), f"{where}: walking")
    checks.check_keys(walking, _WALKING_KEYS, f"{where}: walking")
    robot = _mapping(data.get("robot"), f"{where}: robot")
    arm = _mapping(data.get("arm"), f"{where}: arm")
    settings_from_dict({"robot": robot, "arm": arm}, where)
    simulation = _mapping(data.get("simulation"), f"{where}: simulation")
    _check_simulation(simulation, f"{where}: simulation")
    tuning = _mapping(data.get("tuning"), f"{where}: tuning")
    _check_tuning(tuning, f"{where}: tuning")
    export = _mapping(data.get("export"), f"{where}: export")
    _check_export(export, f"{where}: export")

    logs = (_LOG_SUFFIXES, "drive log")
    walks = (_TRAJECTORY_SUFFIXES, "trajectory")
    estimation = _paths(drive.get("estimation"), base, f"{where}: drive.estimation", True, *logs)
    validation = _paths(drive.get("validation"), base, f"{where}: drive.validation", True, *logs)
    training = _paths(walking.get("training"), base, f"{where}: walking.training", True, *walks)
    holdout = _paths(walking.get("holdout"), base, f"{where}: walking.holdout", False, *walks)
    if set(training) & set(holdout):
        raise ConfigError(f"{where}: walking: a trajectory is both in training and holdout")
    walk_starts = _walk_starts(walking.get("start"), base, (*training, *holdout), simulation, where)
    conditions = _mapping(data.get("conditions"), f"{where}: conditions")
    checks.check_keys(conditions, ("stepping", "mid_stride"), f"{where}: conditions")
    stepping = _paths(
        conditions.get("stepping"), base, f"{where}: conditions.stepping", False, *walks
    )
    mid_stride = _paths(
        conditions.get("mid_stride"), base, f"{where}: conditions.mid_stride", False, *walks
    )
    if mid_stride and not stepping:
        raise ConfigError(
            f"{where}: conditions: 'mid_stride' walks need 'stepping' walks too (the paper's "
            "conditions row runs on walks that start stepping in place)"
        )
    _check_drive_headers(where, estimation, validation, column_map, structure, fix)
    given_output = data.get("output", f"reports/{name}")
    if output is None and (not isinstance(given_output, str) or not given_output):
        raise ConfigError(f"{where}: output: expected a folder path, found {given_output!r}")
    out = Path(output) if output is not None else Path(given_output)
    if output is None and "output" in data:
        out = base / out
    out = out.resolve()
    check_output_path(out, "folder", "output folder")
    for source in (
        study_path,
        *estimation,
        *validation,
        *training,
        *holdout,
        *stepping,
        *mid_stride,
    ):
        if source.parent == out and source.name in OUTPUT_NAMES:
            raise ConfigError(
                f"{where}: the output folder {out} holds the study input {source.name}, which "
                "the run would overwrite; choose another output folder"
            )
    return Study(
        name=name,
        path=study_path,
        output=out,
        estimation_logs=estimation,
        validation_logs=validation,
        structure=structure,
        fix=tuple((str(k), float(v)) for k, v in fix.items()),
        column_map=tuple((str(k), str(v)) for k, v in column_map.items()),
        counts_per_rev=counts,
        time_unit=time_unit,
        training=training,
        holdout=holdout,
        trajectory_flags=_trajectory_flags(walking, where),
        conditions_stepping=stepping,
        conditions_mid_stride=mid_stride,
        walk_starts=walk_starts,
        robot=robot,
        arm=arm,
        simulation=simulation,
        tuning=tuning,
        export_node=str(export.get("node", "mrba_user_following")),
        export_layout=str(export.get("layout", "nested")),
        description=description,
    )


def _check_drive_headers(
    where: str,
    estimation: Sequence[Path],
    validation: Sequence[Path],
    column_map: dict[str, Any],
    structure: str,
    fix: dict[str, Any],
) -> None:
    """Check the drive logs' headers (not their samples) and the fixed parameters' names.

    Headers give the channels, so a log without a complete channel, logs of different drives,
    or a ``drive.fix`` entry naming no parameter of the structure fail at load, not at stage 1.
    """
    from mrba_tune.data.logs import log_channels
    from mrba_tune.ident.fit import parse_fixes

    try:
        channels = [log_channels(path, column_map) for path in (*estimation, *validation)]
    except BadInputError as error:  # a LogFormatError names the log; say which study, too
        raise ConfigError(f"{where}: drive: {error}") from None
    for path, found in zip((*estimation, *validation), channels, strict=True):
        if found != channels[0]:
            raise ConfigError(
                f"{where}: drive: {path} has channels {list(found)} but {estimation[0]} has "
                f"{list(channels[0])}; estimation and validation logs come from one drive"
            )
    try:
        parse_fixes(fix, structure, channels[0])
    except ConfigError as error:
        raise ConfigError(f"{where}: drive.fix: {error}") from None


def _check_tuning(section: dict[str, Any], where: str) -> None:
    from mrba_tune.tuner.tuning import TuningConfig

    TuningConfig.from_dict(section, where)


@dataclass(frozen=True)
class StudyResult:
    """What a study run did and where its files are."""

    name: str
    output: Path
    outcomes: tuple[StageOutcome, ...]
    warnings: tuple[str, ...] = ()
    run_id: str = ""

    @property
    def report_html(self) -> Path:
        return self.output / "study.html"

    @property
    def report_pdf(self) -> Path:
        return self.output / "study.pdf"

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "output": str(self.output),
            "outcomes": [o.to_dict() for o in self.outcomes],
            "warnings": list(self.warnings),
            "run_id": self.run_id,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StudyResult:
        return cls(
            str(data["name"]),
            Path(data["output"]),
            tuple(StageOutcome.from_dict(o) for o in data["outcomes"]),
            tuple(str(w) for w in data.get("warnings", ())),
            str(data.get("run_id", "")),
        )


@dataclass(frozen=True)
class RunLock:
    """The lock a run holds on its output folder (the lock file's content)."""

    path: Path
    run_id: str
    pid: int
    host: str
    started: str
    taken_over: str = ""  # the stale lock this run replaced, described; empty if none


def _describe_owner(content: dict[str, Any]) -> str:
    return (
        f"pid {content.get('pid', '?')} on host {content.get('host', '?')}, started "
        f"{content.get('started', '?')}, run {content.get('run_id', '?')}"
    )


def _pid_alive(pid: Any) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    return True


@contextlib.contextmanager
def output_lock(folder: Path, study: str = "") -> Iterator[RunLock]:
    """Hold ``folder/.mrba-tune.lock`` for the duration of a run.

    The lock file records the owner's pid, host, start time and run id. It is held with an
    exclusive ``flock``, which the kernel releases when the owner dies, even by SIGKILL: a lock
    file whose flock is free is stale. A stale lock from this host is taken over (the caller
    warns); one from another host is refused, because its pid cannot be checked from here.
    A second run into a folder whose lock is held fails with :class:`ConfigError` naming the
    lock and its owner. The file is removed when the run ends.
    """
    import fcntl

    path = folder / LOCK_NAME
    host = socket.gethostname()
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        except OSError as error:
            raise ConfigError(
                f"{path}: cannot open the output folder's lock file ({error.strerror}); remove "
                "whatever is in its place"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            content = _read_lock(fd)
            os.close(fd)
            raise ConfigError(
                f"{path}: the output folder is in use by another run ({_describe_owner(content)}); "
                "wait for it to finish or choose another output folder"
            ) from None
        # The previous owner may have removed the file between our open and our flock: then
        # we hold a lock on a deleted file and must start again on the new one.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    owned = False
    try:
        previous = _read_lock(fd)
        taken_over = ""
        if previous:
            if previous.get("host", host) != host:
                raise ConfigError(
                    f"{path}: locked by a run on host {previous.get('host')!r} "
                    f"({_describe_owner(previous)}), which cannot be checked from here; if "
                    "that run is over, delete the lock file"
                )
            state = "still running, but not" if _pid_alive(previous.get("pid")) else "no longer"
            taken_over = (
                f"{path}: took over a stale lock ({_describe_owner(previous)}; that process is "
                f"{state} holding it): the run ended without finishing"
            )
        started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        stamp = started.replace("-", "").replace(":", "")
        lock = RunLock(
            path,
            f"{stamp}-{os.getpid()}-{secrets.token_hex(3)}",
            os.getpid(),
            host,
            started,
            taken_over,
        )
        record = {
            "pid": lock.pid,
            "host": host,
            "started": started,
            "run_id": lock.run_id,
            "study": study,
        }
        owned = True
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(record, sort_keys=True) + "\n").encode("utf-8"), 0)
        os.fsync(fd)
        yield lock
    finally:
        # Remove before unlocking, so no one can lock the old file after we let go of it. A
        # lock this run refused to take over (another host's) is left as it is.
        if owned:
            with contextlib.suppress(FileNotFoundError):
                if os.path.samestat(os.fstat(fd), os.stat(path)):
                    os.unlink(path)
        os.close(fd)


def _read_lock(fd: int) -> dict[str, Any]:
    try:
        size = os.fstat(fd).st_size
        content = json.loads(os.pread(fd, min(size, 1 << 16), 0).decode("utf-8")) if size else {}
    except (OSError, ValueError):
        return {"note": "unreadable lock file"}
    return content if isinstance(content, dict) else {"note": "unreadable lock file"}


def run_study(
    study: Study,
    announce: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
    report_command: str | None = None,
) -> StudyResult:
    """Run every stage of ``study`` in order, reusing the unchanged ones.

    ``report_command`` is the ``mrba-tune study ...`` line the study report's provenance shows.

    The output folder is locked for the run (:func:`output_lock`): a second run into it is
    refused. Temporary files a killed run left behind are removed first, and every stage record
    names the run that wrote its outputs.
    """
    from mrba_tune.fileio import check_output_path, remove_stale_temporaries

    out = study.output
    check_output_path(out, "folder", "output folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"{out}: cannot create the output folder ({error.strerror})") from None
    with output_lock(out, str(study.path)) as lock:
        if lock.taken_over:
            announce(f"mrba-tune study: warning: {lock.taken_over}")
        removed = remove_stale_temporaries(out) + remove_stale_temporaries(out / ".stages")
        if removed:
            announce(
                f"removed {len(removed)} temporary file(s) an interrupted run left in {out}: "
                + ", ".join(p.name for p in removed)
            )
        return _run_stages(study, lock.run_id, announce, report_command)


def _run_stages(
    study: Study,
    run_id: str,
    announce: Callable[[str], None],
    report_command: str | None = None,
) -> StudyResult:
    from mrba_tune.export.ros2 import export_gains
    from mrba_tune.fileio import dump_yaml
    from mrba_tune.ident.stage import identify_stage, validate_stage
    from mrba_tune.report.provenance import command_line
    from mrba_tune.sim.stage import conditions_stage, simulate_stage
    from mrba_tune.tuner.stage import tune_stage

    out = study.output
    runner = StageRunner(out / ".stages", run_id=run_id)
    model, validation = out / "model.yaml", out / "validation.json"
    metrics_paper, metrics_tuned = out / "metrics_paper.json", out / "metrics_tuned.json"
    gains, gains_pid = out / "gains.yaml", out / "gains_pid.yaml"
    tuning_json, ros2 = out / "gains.tuning.json", out / "gains_ros2.yaml"
    series_paper, series_tuned = out / "simulation_paper.json.gz", out / "simulation_tuned.json.gz"
    conditions_json = out / "conditions.json"
    settings_file = out / "settings.yaml"
    tuning_file = out / "tuning.yaml"
    trajectories = [*study.training, *study.holdout]
    evaluation_set = list(study.holdout) or list(study.training)
    # The stage pages record the command that ran the study.
    command = report_command if report_command is not None else command_line()

    # The robot, arm and tuning sections become files the stages read, so they are hashed
    # like any other input and a change reruns exactly the stages that read them.
    settings_content: dict[str, Any] = {"robot": study.robot, "arm": study.arm}
    if "saturation_budget" in study.simulation:  # the stages read it from the settings file
        settings_content["simulation"] = {
            "saturation_budget": study.simulation["saturation_budget"]
        }
    write_if_changed(settings_file, dump_yaml(settings_content))
    write_if_changed(tuning_file, dump_yaml(study.tuning))
    reading = {
        "column_map": dict(study.column_map),
        "counts_per_rev": study.counts_per_rev,
        "time_unit": study.time_unit,
    }
    loop = {
        "settings": str(settings_file),
        "substeps": int(study.simulation.get("substeps", 1)),
        "ideal_sensors": bool(study.simulation.get("ideal_sensors", False)),
        "start": study.simulation.get("start"),
        "observer_input": study.simulation.get("observer_input"),
        "trajectory_options": study.trajectory_options,
    }
    # Each stage: name, the keyword arguments of its library call (its cache settings: plain
    # data), its input and output files, and the call.
    stages: list[tuple[str, dict[str, Any], list[Path], list[Path], Callable[[], None]]] = []
    warnings: list[str] = []

    def identify(**arguments: Any) -> None:
        announce(identify_stage(**arguments).summary)

    def validate(**arguments: Any) -> None:
        announce(validate_stage(**arguments).summary)

    def simulate(**arguments: Any) -> None:
        done = simulate_stage(**arguments, command=command, announce=announce)
        for line in done.summary_lines:
            announce(line)

    def tune(**arguments: Any) -> None:
        done = tune_stage(**arguments, progress=not _quiet(), command=command)
        for line in done.summary_lines:
            announce(line)
        if done.failed:
            # The best stable point was kept and written: the study goes on with those files
            # and exits with code 4 at the end.
            warnings.append(done.failure)

    def export(**arguments: Any) -> None:
        done = export_gains(**arguments)
        announce(f"wrote {done.out_path} ({done.format}; safety check: {done.safety_summary})")

    def conditions(**arguments: Any) -> None:
        done = conditions_stage(**arguments, progress=lambda name: announce(f"conditions: {name}"))
        announce(done.markdown)

    def add(
        name: str,
        call: Callable[..., None],
        arguments: dict[str, Any],
        inputs: list[Path],
        outputs: list[Path],
    ) -> None:
        stages.append((name, arguments, inputs, outputs, lambda: call(**arguments)))

    add(
        "identify",
        identify,
        {
            "logs": [str(p) for p in study.estimation_logs],
            "structure": study.structure,
            "fixes": dict(study.fix),
            **reading,
            "out": str(model),
            "report_dir": str(out),
        },
        list(study.estimation_logs),
        [model, out / "identification.html"],
    )
    add(
        "validate",
        validate,
        {
            "model": str(model),
            "logs": [str(p) for p in study.validation_logs],
            **reading,
            "traces": True,
            "out": str(validation),
            "report_dir": str(out),
        },
        [model, *study.validation_logs],
        [validation],
    )
    add(
        "simulate",
        simulate,
        {
            "model": str(model),
            "trajectories": [str(p) for p in trajectories],
            **loop,
            # No other walk to hold out: the PID's numbers are in-sample, and say so.
            "pid_training": [str(p) for p in trajectories] if len(trajectories) < 2 else [],
            "out": str(metrics_paper),
            "series": str(series_paper),
            "report_dir": str(out),
        },
        [model, settings_file, *trajectories],
        [metrics_paper, series_paper],
    )
    add(
        "tune",
        tune,
        {
            "model": str(model),
            "trajectories": [str(p) for p in study.training],
            "holdout": [str(p) for p in study.holdout],
            "config": str(tuning_file),
            "settings": str(settings_file),
            "trajectory_options": study.trajectory_options,
            "out": str(gains),
            "report_dir": str(out),
            "start": study.tune_starts,
        },
        [model, settings_file, tuning_file, *trajectories],
        [gains, gains_pid, tuning_json],
    )
    add(
        "evaluate",
        simulate,
        {
            "model": str(model),
            "trajectories": [str(p) for p in evaluation_set],
            "gains": str(gains),
            **loop,
            # the tuned file's own observer input (the tuner chose it): simulation.observer_input
            # is the paper's gains' reading
            "observer_input": None,
            "compare": False,
            "out": str(metrics_tuned),
            "series": str(series_tuned),
        },
        [model, settings_file, gains, *evaluation_set],
        [metrics_tuned, series_tuned],
    )
    add(
        "export",
        export,
        {
            "gains_path": str(gains),
            "out_path": str(ros2),
            "format": "ros2",
            "node_name": study.export_node,
            "layout": study.export_layout,
            "model_path": str(model),
        },
        [model, gains],
        [ros2],
    )
    if study.conditions_stepping:
        # The paper's gains and the study's tuned PID (fixed in every row, like the paper's
        # gains) under the paper's conditions, then one change at a time.
        walks = [*study.conditions_stepping, *study.conditions_mid_stride]
        add(
            "conditions",
            conditions,
            {
                "model": str(model),
                "stepping": [str(p) for p in study.conditions_stepping],
                "mid_stride": [str(p) for p in study.conditions_mid_stride],
                "pid": str(gains_pid),
                "settings": str(settings_file),
                "json_path": str(conditions_json),
                # Only when set, so studies that set none keep their stage hashes.
                **(
                    {"trajectory_options": study.trajectory_options}
                    if study.trajectory_options
                    else {}
                ),
            },
            [model, settings_file, gains_pid, *walks],
            [conditions_json],
        )

    def report() -> None:
        from mrba_tune.report.study import write_study_report

        write_study_report(
            out,
            "study",
            model=model,
            validation=[validation],
            metrics=[metrics_paper, metrics_tuned],
            simulations=[series_paper, series_tuned],
            conditions=conditions_json if study.conditions_stepping else None,
            logs=[*study.estimation_logs, *study.validation_logs],
            trajectories=trajectories,
            tuning=tuning_json,
            gains=[gains, gains_pid],
            study=study.path,
            command=report_command,
        )

    report_inputs = [model, validation, metrics_paper, metrics_tuned, tuning_json, gains]
    report_inputs += [series_paper, series_tuned]
    if study.conditions_stepping:
        report_inputs.append(conditions_json)
    report_inputs += [gains_pid, study.path, *study.estimation_logs, *study.validation_logs]
    report_inputs += trajectories
    stages.append(("report", {}, report_inputs, [out / "study.html", out / "study.pdf"], report))

    for index, (name, arguments, inputs, outputs, compute) in enumerate(stages, start=1):
        # Paths inside the settings are made relative so a moved output folder keeps its cache.
        settings = _relative_settings(arguments, out)
        announce(f"[{index}/{len(stages)}] {name} ...")
        outcome = runner.run(name, settings, inputs, outputs, compute)
        verdict = "reused (inputs unchanged)" if outcome.reused else f"{outcome.seconds:.1f} s"
        announce(f"[{index}/{len(stages)}] {name}: {verdict}")
    # A non-converged tuning is remembered across reruns: the tuning JSON keeps its status.
    status = _tuning_status(tuning_json)
    # "budget-exhausted" is the study's own iteration budget used up: an outcome, not a failure.
    if status not in (None, "converged", "budget-exhausted") and not warnings:
        warnings.append(f"{tuning_json}: tuning status {status} (the best stable point was kept)")
    return StudyResult(study.name, out, tuple(runner.outcomes), tuple(warnings), run_id)


def _tuning_status(path: Path) -> str | None:
    from mrba_tune.fileio import read_json

    if not path.exists():
        return None
    status = read_json(path).get("status")
    return str(status) if status is not None else None


def _relative(argument: str, out: Path) -> str:
    try:
        return os.path.relpath(argument, out) if os.path.isabs(argument) else argument
    except ValueError:
        return argument


def _relative_settings(value: Any, out: Path) -> Any:
    """``value`` with every absolute path in it made relative to ``out`` (lists, mappings)."""
    if isinstance(value, str):
        return _relative(value, out)
    if isinstance(value, (list, tuple)):
        return [_relative_settings(item, out) for item in value]
    if isinstance(value, dict):
        return {key: _relative_settings(item, out) for key, item in value.items()}
    return value


def write_if_changed(path: Path, text: str) -> None:
    """Write ``text`` atomically unless the file already holds exactly it."""
    from mrba_tune.fileio import write_text_atomic

    if path.exists() and path.read_text(encoding="utf-8") == text:
        return
    write_text_atomic(path, text)


def table_1_summary(result: StudyResult) -> str:
    """The paper's Table 1 (mean and max |e_x|, |e_y| after walking onset, cm) for the study.

    Rows: PID baseline and paper gains on all walks (``metrics_paper.json``) and the tuned gains
    on the held-out walks (``metrics_tuned.json``); errors pooled over every sample after onset.
    """
    from mrba_tune.fileio import read_json

    lines = [
        "Table 1 (errors after walking onset, cm)   mean|e_x|  mean|e_y|   max|e_x|   max|e_y|"
        "  runs"
    ]
    names = {"pid": "PID baseline", "proposed": "paper gains"}
    files = (("all walks", "metrics_paper.json", names), ("held-out", "metrics_tuned.json", None))
    for where, filename, labels in files:
        path = result.output / filename
        if not path.exists():
            continue
        content = read_json(path)
        method = (content.get("provenance", {}).get("pid_baseline") or {}).get("method")
        for key, row in content.get("summary", {}).items():
            if not isinstance(row, dict) or "mean_abs_ex_cm" not in row:
                continue
            values = [row.get(k) for k in ("mean_abs_ex_cm", "mean_abs_ey_cm")]
            values += [row.get(k) for k in ("max_abs_ex_cm", "max_abs_ey_cm")]
            cells = "".join(
                f"{v:11.2f}" if isinstance(v, (int, float)) else f"{'-':>11}" for v in values
            )
            label = f"{labels[key] if labels else 'tuned ' + key}, {where}"
            if key == "pid" and labels and method:  # how the PID was kept off the walks shown
                label = f"PID baseline ({method}), {where}"
            stable, runs = row.get("stable_runs"), row.get("runs")
            if "kept_runs" in row:  # what the runs were: kept, saturated (named), stopped
                note = f"  {row['kept_runs']}/{runs} kept"
                if row.get("saturated_runs"):
                    walks = ", ".join(row.get("saturated_trajectories") or [])
                    note += f", {row['saturated_runs']} SATURATED ({walks})"
                if row.get("stopped_runs"):
                    note += f", {row['stopped_runs']} stopped (errors up to where runs stopped)"
            else:  # a metrics file written before runs had a status
                note = f"  {stable}/{runs}"
                if stable != runs:
                    note += " (errors up to where runs stopped)"
            lines.append(f"{label[:40]:40s} {cells}{note}")
    return "\n".join(lines)


def _quiet() -> bool:
    """The command line's ``--quiet`` (no progress lines from the stages)."""
    from mrba_tune import progress

    return progress.QUIET
