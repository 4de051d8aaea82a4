"""Studies: one file names the data and settings of the whole chain, one command reruns it.

A study runs the pipeline's commands in order, each as a content-addressed stage
(:mod:`mrba_tune.stages`), all writing into one output folder (``reports/<name>/`` by default)::

    identify  -> model.yaml, identification.html/.pdf
    validate  -> validation.json, validation.html/.pdf
    simulate  -> metrics_paper.json (paper gains and the PID baseline), simulation.html/.pdf
    tune      -> gains.yaml, gains_pid.yaml, gains.tuning.json, tuning.html/.pdf
    evaluate  -> metrics_tuned.json: the tuned gains on the held-out walks, evaluation.html/.pdf
    export    -> gains_ros2.yaml (ROS 2 parameter file)
    report    -> study.html/.pdf (the whole study, rebuilt from the files above)

Each stage is exactly the command a user would type (``mrba-tune identify ...`` and so on), so a
study and a hand-run chain give the same files. A stage reruns only when its settings or the
content of one of its input files changed; a rerun of an unchanged study recomputes nothing. An
interrupted run resumes at the stage that did not finish.

Paths in the study file are relative to the study file.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mrba_tune.errors import ConfigError, reject_unknown_keys
from mrba_tune.stages import StageOutcome, StageRunner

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
)
_DRIVE_KEYS = ("estimation", "validation", "structure", "fix", "map", "counts_per_rev")
_WALKING_KEYS = (
    "training",
    "holdout",
    "sample_rate_hz",
    "pelvis_joint",
    "pelvis_markers",
    "length_unit",
)
_SIMULATION_KEYS = ("substeps", "ideal_sensors", "start")
_EXPORT_KEYS = ("node", "layout")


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
    training: tuple[Path, ...] = ()
    holdout: tuple[Path, ...] = ()
    robot: dict[str, Any] = field(default_factory=dict)
    arm: dict[str, Any] = field(default_factory=dict)
    simulation: dict[str, Any] = field(default_factory=dict)
    tuning: dict[str, Any] = field(default_factory=dict)
    export_node: str = "mrba_user_following"
    export_layout: str = "nested"
    description: str = ""
    # Flags for reading the walks (walking.pelvis_joint, pelvis_markers, length_unit).
    trajectory_flags: tuple[str, ...] = ()


def _trajectory_flags(walking: dict[str, Any], where: str) -> tuple[str, ...]:
    """``walking`` overrides for motion capture as simulate/tune flags, checked here."""
    from mrba_tune.trajectories import parse_length_unit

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
    return tuple(flags)


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: expected a mapping, found {type(value).__name__}")
    return value


def _paths(value: Any, base: Path, where: str, required: bool) -> tuple[Path, ...]:
    if value is None:
        value = []
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: expected a list of file paths")
    if required and not value:
        raise ConfigError(f"{where}: needs at least one file")
    paths = tuple((base / v).resolve() for v in value)
    for given, path in zip(value, paths, strict=True):
        if not path.is_file():
            raise ConfigError(f"{where}: data file '{given}' not found (looked for {path})")
    return paths


def load_study(path: str | os.PathLike[str], output: str | os.PathLike[str] | None = None) -> Study:
    """Read and validate a study file; unknown keys and missing data files are errors."""
    from mrba_tune.fileio import read_yaml
    from mrba_tune.settings import settings_from_dict

    study_path = Path(path).resolve()
    where = str(path)
    data = _mapping(read_yaml(path), where)
    reject_unknown_keys(data, _TOP_KEYS, where)
    base = study_path.parent
    name = data.get("name", study_path.stem)
    if not isinstance(name, str) or not name or "/" in name:
        raise ConfigError(f"{where}: name: expected a folder-safe string, found {name!r}")

    drive = _mapping(data.get("drive"), f"{where}: drive")
    reject_unknown_keys(drive, _DRIVE_KEYS, f"{where}: drive")
    fix = _mapping(drive.get("fix"), f"{where}: drive.fix")
    for key, value in fix.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ConfigError(f"{where}: drive.fix.{key}: expected a number, found {value!r}")
    column_map = _mapping(drive.get("map"), f"{where}: drive.map")
    structure = drive.get("structure", "first-order")
    if not isinstance(structure, str):
        raise ConfigError(f"{where}: drive.structure: expected a name, found {structure!r}")
    counts = drive.get("counts_per_rev", 4096)
    if not isinstance(counts, int) or isinstance(counts, bool) or counts <= 0:
        raise ConfigError(f"{where}: drive.counts_per_rev: expected a positive integer")

    walking = _mapping(data.get("walking"), f"{where}: walking")
    reject_unknown_keys(walking, _WALKING_KEYS, f"{where}: walking")
    robot = _mapping(data.get("robot"), f"{where}: robot")
    arm = _mapping(data.get("arm"), f"{where}: arm")
    settings_from_dict({"robot": robot, "arm": arm}, where)
    simulation = _mapping(data.get("simulation"), f"{where}: simulation")
    reject_unknown_keys(simulation, _SIMULATION_KEYS, f"{where}: simulation")
    tuning = _mapping(data.get("tuning"), f"{where}: tuning")
    _check_tuning(tuning, f"{where}: tuning")
    export = _mapping(data.get("export"), f"{where}: export")
    reject_unknown_keys(export, _EXPORT_KEYS, f"{where}: export")

    training = _paths(walking.get("training"), base, f"{where}: walking.training", True)
    holdout = _paths(walking.get("holdout"), base, f"{where}: walking.holdout", False)
    if set(training) & set(holdout):
        raise ConfigError(f"{where}: walking: a trajectory is both in training and holdout")
    out = Path(output) if output is not None else Path(data.get("output", f"reports/{name}"))
    if output is None and "output" in data:
        out = base / out
    return Study(
        name=name,
        path=study_path,
        output=out.resolve(),
        estimation_logs=_paths(drive.get("estimation"), base, f"{where}: drive.estimation", True),
        validation_logs=_paths(drive.get("validation"), base, f"{where}: drive.validation", True),
        structure=structure,
        fix=tuple((str(k), float(v)) for k, v in fix.items()),
        column_map=tuple((str(k), str(v)) for k, v in column_map.items()),
        counts_per_rev=counts,
        training=training,
        holdout=holdout,
        trajectory_flags=_trajectory_flags(walking, where),
        robot=robot,
        arm=arm,
        simulation=simulation,
        tuning=tuning,
        export_node=str(export.get("node", "mrba_user_following")),
        export_layout=str(export.get("layout", "nested")),
        description=str(data.get("description", "")),
    )


def _check_tuning(section: dict[str, Any], where: str) -> None:
    from mrba_tune.tuning import TuningConfig

    TuningConfig.from_dict(section, where)


def _run_command(argv: Sequence[str], warnings: list[str]) -> None:
    """Run one ``mrba-tune`` command in-process; its errors propagate as exceptions.

    A tuning run that did not converge still writes its gain files, marked
    ``failed-best-stable-kept``: the study records the warning, goes on with those files, and
    exits with code 4 at the end.
    """
    from mrba_tune.cli import build_parser
    from mrba_tune.errors import NumericalError

    args = build_parser().parse_args(list(argv))
    try:
        code = int(args._run(args))
    except NumericalError as error:
        if argv[0] != "tune" or "best stable point found was kept" not in str(error):
            raise
        warnings.append(str(error))
        return
    if code != 0:
        raise ConfigError(f"stage command 'mrba-tune {' '.join(argv)}' exited with {code}")


@dataclass(frozen=True)
class StudyResult:
    """What a study run did and where its files are."""

    name: str
    output: Path
    outcomes: tuple[StageOutcome, ...]
    warnings: tuple[str, ...] = ()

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
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StudyResult:
        return cls(
            str(data["name"]),
            Path(data["output"]),
            tuple(StageOutcome.from_dict(o) for o in data["outcomes"]),
            tuple(str(w) for w in data.get("warnings", ())),
        )


def run_study(
    study: Study, announce: Callable[[str], None] = lambda line: print(line, file=sys.stderr)
) -> StudyResult:
    """Run every stage of ``study`` in order, reusing the unchanged ones."""
    from mrba_tune.fileio import dump_yaml

    out = study.output
    out.mkdir(parents=True, exist_ok=True)
    runner = StageRunner(out / ".stages")
    model, validation = out / "model.yaml", out / "validation.json"
    metrics_paper, metrics_tuned = out / "metrics_paper.json", out / "metrics_tuned.json"
    gains, gains_pid = out / "gains.yaml", out / "gains_pid.yaml"
    tuning_json, ros2 = out / "gains.tuning.json", out / "gains_ros2.yaml"
    settings_file = out / "settings.yaml"
    tuning_file = out / "tuning.yaml"
    trajectories = [*study.training, *study.holdout]
    evaluation_set = list(study.holdout) or list(study.training)

    # The robot, arm and tuning sections become files the commands read, so they are hashed
    # like any other input and a change reruns exactly the stages that read them.
    write_if_changed(settings_file, dump_yaml({"robot": study.robot, "arm": study.arm}))
    write_if_changed(tuning_file, dump_yaml(study.tuning))
    settings_flags = ["--settings", str(settings_file)]
    sim_flags: list[str] = []
    if "substeps" in study.simulation:
        sim_flags += ["--substeps", str(study.simulation["substeps"])]
    if study.simulation.get("ideal_sensors"):
        sim_flags.append("--ideal-sensors")
    if "start" in study.simulation:
        sim_flags += ["--start", str(study.simulation["start"])]
    sim_flags += list(study.trajectory_flags)

    identify = ["identify", *map(str, study.estimation_logs), "--model", study.structure]
    for name, value in study.fix:
        identify += ["--fix", f"{name}={value!r}"]
    for name, column in study.column_map:
        identify += ["--map", f"{name}={column}"]
    identify += ["--counts-per-rev", str(study.counts_per_rev), "--out", str(model)]
    identify += ["--report", str(out)]
    validate = ["validate", str(model), *map(str, study.validation_logs)]
    validate += ["--out", str(validation), "--report", str(out)]
    simulate = ["simulate", "--model", str(model), "--trajectory", *map(str, trajectories)]
    simulate += ["--out", str(metrics_paper), "--report", str(out), *sim_flags, *settings_flags]
    tune = ["tune", "--model", str(model), "--trajectory", *map(str, study.training)]
    if study.holdout:
        tune += ["--holdout", *map(str, study.holdout)]
    tune += ["--config", str(tuning_file), "--out", str(gains), "--report", str(out)]
    tune += [*settings_flags, *study.trajectory_flags]
    evaluate = ["simulate", "--model", str(model), "--gains", str(gains)]
    evaluate += ["--trajectory", *map(str, evaluation_set), "--out", str(metrics_tuned)]
    evaluate += ["--no-compare"]
    evaluate += [*sim_flags, *settings_flags]
    export = ["export", str(gains), "--format", "ros2", "--node", study.export_node]
    export += ["--layout", study.export_layout, "--model", str(model), "--out", str(ros2)]

    stages: list[tuple[str, list[str], list[Path], list[Path], Callable[[], None]]] = []

    warnings: list[str] = []

    def command(argv: list[str]) -> Callable[[], None]:
        return lambda: _run_command(argv, warnings)

    def add(name: str, argv: list[str], inputs: list[Path], outputs: list[Path]) -> None:
        stages.append((name, argv, inputs, outputs, command(argv)))

    add("identify", identify, list(study.estimation_logs), [model, out / "identification.html"])
    add("validate", validate, [model, *study.validation_logs], [validation])
    add("simulate", simulate, [model, settings_file, *trajectories], [metrics_paper])
    add(
        "tune",
        tune,
        [model, settings_file, tuning_file, *trajectories],
        [gains, gains_pid, tuning_json],
    )
    add("evaluate", evaluate, [model, settings_file, gains, *evaluation_set], [metrics_tuned])
    add("export", export, [model, gains], [ros2])

    def report() -> None:
        from mrba_tune.study_report import write_study_report

        write_study_report(
            out,
            "study",
            model=model,
            validation=[validation],
            metrics=[metrics_paper, metrics_tuned],
            logs=[*study.estimation_logs, *study.validation_logs],
            trajectories=trajectories,
            tuning=tuning_json,
            gains=[gains, gains_pid],
            study=study.path,
        )

    report_inputs = [model, validation, metrics_paper, metrics_tuned, tuning_json, gains]
    report_inputs += [gains_pid, study.path, *study.estimation_logs, *study.validation_logs]
    report_inputs += trajectories
    stages.append(
        ("report", ["report"], report_inputs, [out / "study.html", out / "study.pdf"], report)
    )

    for index, (name, argv, inputs, outputs, compute) in enumerate(stages, start=1):
        # Paths inside the settings are made relative so a moved output folder keeps its cache.
        settings = [_relative(a, out) for a in argv]
        announce(f"[{index}/{len(stages)}] {name} ...")
        outcome = runner.run(name, settings, inputs, outputs, compute)
        verdict = "reused (inputs unchanged)" if outcome.reused else f"{outcome.seconds:.1f} s"
        announce(f"[{index}/{len(stages)}] {name}: {verdict}")
    # A non-converged tuning is remembered across reruns: the tuning JSON keeps its status.
    status = _tuning_status(tuning_json)
    if status not in (None, "converged") and not warnings:
        warnings.append(f"{tuning_json}: tuning status {status} (the best stable point was kept)")
    return StudyResult(study.name, out, tuple(runner.outcomes), tuple(warnings))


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
    ]
    names = {"pid": "PID baseline", "proposed": "paper gains"}
    files = (("all walks", "metrics_paper.json", names), ("held-out", "metrics_tuned.json", None))
    for where, filename, labels in files:
        path = result.output / filename
        if not path.exists():
            continue
        for key, row in read_json(path).get("summary", {}).items():
            if not isinstance(row, dict) or "mean_abs_ex_cm" not in row:
                continue
            values = [row.get(k) for k in ("mean_abs_ex_cm", "mean_abs_ey_cm")]
            values += [row.get(k) for k in ("max_abs_ex_cm", "max_abs_ey_cm")]
            cells = "".join(
                f"{v:11.2f}" if isinstance(v, (int, float)) else f"{'-':>11}" for v in values
            )
            label = f"{labels[key] if labels else 'tuned ' + key}, {where}"
            lines.append(f"{label[:40]:40s} {cells}")
    return "\n".join(lines)
