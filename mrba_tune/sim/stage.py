"""The simulate and conditions stages: files in, files out, a result object back.

What ``mrba-tune simulate`` / ``mrba-tune conditions`` and the study's simulate, evaluate and
conditions stages call (:mod:`mrba_tune.study.pipeline`): load the model, gains, settings and
walks, run the closed loop, write the metrics JSON, the time series and the report page.
Nothing is printed here; the result says what was done, and the caller prints it.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.sim.closed_loop import SimulationStudy
    from mrba_tune.sim.conditions import ConditionRow
    from mrba_tune.sim.metrics import MetricsReport

__all__ = [
    "ConditionsStageResult",
    "SimulateStageResult",
    "conditions_stage",
    "simulate_stage",
]

PathLike = str | os.PathLike[str]


def _cm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"


@dataclass(frozen=True)
class SimulateStageResult:
    """What :func:`simulate_stage` did.

    Attributes
    ----------
    study : SimulationStudy
        Every run (and the comparison controller's).
    metrics : MetricsReport
        The metrics file's content (``payload`` is its JSON).
    robot : RobotConfig
        The robot simulated (drive, delay).
    start : str
        ``rest`` or ``walking``.
    notes : tuple of str
        What the trajectory readers decided (unit, pelvis, trimming), ``PATH: note``.
    out_path, series_path : Path or None
        The metrics JSON and the time series written (None: not written).
    report : tuple of Path or None
        (HTML, PDF) of the simulation page, if one was asked for.
    """

    study: SimulationStudy
    metrics: MetricsReport
    robot: RobotConfig
    start: str
    notes: tuple[str, ...] = ()
    out_path: Path | None = None
    series_path: Path | None = None
    report: tuple[Path, Path] | None = None

    @property
    def payload(self) -> dict[str, Any]:
        """The metrics JSON (``mrba-tune/metrics/1``)."""
        return self.metrics.to_dict()

    @property
    def summary_lines(self) -> list[str]:
        """What was simulated, then one line of Table 1 numbers per controller."""
        study = self.study
        lines = [
            f"simulated: {study.gains_source or 'gains'} ({study.controller}), LESO fed "
            f"'{study.observer_input}'; comparison: {study.comparison_source or 'none'}; drive "
            f"{self.robot.drive.label()}; delay {study.delay_samples} sample(s); start "
            f"{self.start}"
        ]
        for controller, summary in self.metrics.summary.items():
            lines.append(
                f"{controller}: mean |e_x| {_cm(summary['mean_abs_ex_cm'])}, |e_y| "
                f"{_cm(summary['mean_abs_ey_cm'])}; max |e_x| {_cm(summary['max_abs_ex_cm'])}, "
                f"|e_y| {_cm(summary['max_abs_ey_cm'])} cm; "
                f"{summary['stable_runs']}/{summary['runs']} runs stable"
                + (
                    ""
                    if summary["stable_runs"] == summary["runs"]
                    else " (errors only up to where the stopped runs stopped: not comparable)"
                )
            )
        return lines


def simulate_stage(
    model: PathLike,
    trajectories: Sequence[PathLike],
    *,
    gains: PathLike | None = None,
    controller: str | None = None,
    settings: PathLike | None = None,
    drive: str | None = None,
    delay_samples: int | None = None,
    substeps: int = 1,
    ideal_sensors: bool = False,
    compare: bool = True,
    start: str | None = None,
    observer_input: str | None = None,
    trajectory_options: Mapping[str, Any] | None = None,
    out: PathLike | None = None,
    series: PathLike | None = None,
    report_dir: PathLike | None = None,
    command: str = "",
    announce: Callable[[str], None] | None = None,
    progress: Any = None,
    pid_training: Sequence[PathLike] = (),
    pid_gains: PathLike | None = None,
    engine: str = "compiled",
    force: bool = False,
    reason: str | None = None,
) -> SimulateStageResult:
    """Simulate the closed loop on walks from files; write metrics, series and report page.

    Parameters
    ----------
    model : path
        Motor model file.
    trajectories : sequence of path
        Human trajectories (CSV, C3D, BVH, TRC).
    gains : path, optional
        Gain file (default: the paper's gains; with ``controller="pid"`` the PID baseline).
    controller : str, optional
        ``proposed`` or ``pid`` (default: the gain file's, else proposed).
    settings : path, optional
        Settings file (``robot``, ``arm``, ``simulation`` sections).
    drive : str, optional
        Drive preset overriding the settings' ``robot.drive``.
    delay_samples, substeps, ideal_sensors, compare, start, observer_input
        As the flags of ``mrba-tune simulate`` (``start`` and ``observer_input`` default to the
        settings' ``simulation`` section).
    trajectory_options : mapping, optional
        Keywords of :func:`mrba_tune.data.trajectories.load_trajectory` (pelvis joint or
        markers, length unit).
    out, series : path, optional
        Metrics JSON and time-series file (``.json.gz``) to write.
    report_dir : path, optional
        Folder for ``simulation.html`` and ``simulation.pdf``.
    command : str
        The command line recorded in the provenance.
    announce : callable, optional
        Called with each reader note as the walks are read.
    progress : optional
        A :class:`mrba_tune.progress.Progress` (``phase(text, total)``, ``update(n)``): the
        PID baseline grid and the trajectories.
    pid_training : sequence of path
        Walks to tune the PID baseline on (not reported). Without them (and without
        ``pid_gains``) the baseline is leave-one-out: each reported walk's PID is tuned on the
        other walks; one walk alone is refused.
    pid_gains : path, optional
        A PID gain file to compare with instead of tuning one.
    engine : {"compiled", "reference"}
        The simulator's loop (:func:`mrba_tune.sim.closed_loop.simulate`).
    force, reason
        Load gain files that record no real actuator (:func:`mrba_tune.control.gains.load_gains`;
        ``model`` is given to it as the actuator, so only needed where it cannot be).

    Returns
    -------
    SimulateStageResult
        The study, its metrics and what was written.
    """
    from mrba_tune import __version__
    from mrba_tune.control.gains import load_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.fileio import sha256_file, write_json_atomic
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.drive import drive_from_setting
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.sim.closed_loop import engine_used, run_simulation_study
    from mrba_tune.sim.metrics import metrics_report

    loaded_model = MotorModel.load(model)
    load_options: dict[str, Any] = {"actuator": loaded_model, "force": force, "reason": reason}
    loaded_gains = load_gains(gains, **load_options) if gains else None
    chosen = load_settings_file(settings)
    robot, arm = chosen.robot, chosen.arm
    if drive:
        robot = dataclasses.replace(robot, drive=drive_from_setting(drive, "--drive"))
    start = start or chosen.simulation.start or "rest"
    observer_input = observer_input or chosen.simulation.observer_input
    rate_hz = loaded_gains.sample_rate_hz if loaded_gains is not None else robot.controller_rate_hz
    options = dict(trajectory_options or {})
    walks = [
        load_trajectory(os.fspath(path), sample_rate_hz=rate_hz, **options) for path in trajectories
    ]
    notes = []
    for path, walk in zip(trajectories, walks, strict=True):
        for note in walk.notes:  # what the reader decided: unit, pelvis, trimming, ...
            notes.append(f"{path}: {note}")
            if announce is not None:
                announce(notes[-1])
    chosen_controller = controller or (
        loaded_gains.controller if loaded_gains is not None else "proposed"
    )
    need_baseline = (chosen_controller == "pid" and loaded_gains is None) or (
        chosen_controller == "proposed" and compare
    )
    loaded_model.wheel_parameters()  # refuse a model that cannot drive the wheels before tuning
    baseline = None
    if need_baseline:  # (checked here, so no PID flag is asked for when none is needed)
        baseline = _pid_baseline(
            trajectories,
            walks,
            loaded_model,
            robot,
            arm,
            loaded_gains,
            controller=controller,
            compare=compare,
            pid_training=pid_training,
            pid_gains=pid_gains,
            load_options=load_options,
            trajectory_options=options,
            delay_samples=delay_samples,
            ideal_sensors=ideal_sensors,
            substeps=substeps,
            start=start,
            progress=progress,
        )
    if progress is not None:
        progress.phase(f"{len(walks)} trajectories")
    study = run_simulation_study(
        walks,
        loaded_model,
        gains=loaded_gains,
        gains_source=f"gain file {gains}" if gains else "",
        controller=controller,
        compare=compare,
        pid_baseline=baseline,
        robot=robot,
        arm=arm,
        delay_samples=delay_samples,
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
        observer_input=observer_input,
        progress=progress,
        engine=engine,
    )
    provenance: dict[str, Any] = {
        "toolkit_version": __version__,
        "command": command,
        "model": str(model),
        "model_sha256": sha256_file(model),
        "gains": str(gains) if gains else study.gains_source,
        "trajectories": {str(path): sha256_file(path) for path in trajectories},
        "controller": study.controller,
        "comparison": study.comparison_source,
        "delay_samples": study.delay_samples,
        "ideal_sensors": study.ideal_sensors,
        "start": start,
        "observer_input": study.observer_input,
        "engine": engine_used(engine),
        "drive": robot.drive.to_dict(),
        "settings": None if settings is None else str(settings),
    }
    if settings:
        provenance["settings_sha256"] = sha256_file(settings)
    if gains:
        provenance["gains_sha256"] = sha256_file(gains)
    if pid_gains:
        provenance["pid_gains"] = str(pid_gains)
        provenance["pid_gains_sha256"] = sha256_file(pid_gains)
    if pid_training:
        provenance["pid_training"] = {str(path): sha256_file(path) for path in pid_training}
    if study.baseline is not None:
        provenance["pid_baseline"] = study.baseline
    metrics = metrics_report(study.results, study.comparison, provenance)
    report = None
    if report_dir:
        from mrba_tune.report.simulation import simulation_report

        inputs: dict[str, object] = {
            "motor model": str(model),
            "trajectory": [str(path) for path in trajectories],
        }
        if gains:
            inputs["gain file"] = str(gains)
        if pid_gains:
            inputs["PID gain file"] = str(pid_gains)
        if pid_training:
            inputs["PID training walk"] = [str(path) for path in pid_training]
        report = simulation_report(study, inputs, command)
    out_path = series_path = None
    if out:
        write_json_atomic(out, metrics.to_dict())
        out_path = Path(out)
    if series:
        from mrba_tune.report.study import write_simulation_series

        references: dict[str, object] = {
            k: provenance[k] for k in ("model_sha256", "gains_sha256") if k in provenance
        }
        write_simulation_series(series, study, references, figures_only=True)
        series_path = Path(series)
    pages = None
    if report is not None and report_dir:
        pages = report.write(report_dir, "simulation")
    return SimulateStageResult(
        study, metrics, robot, start, tuple(notes), out_path, series_path, pages
    )


def _pid_baseline(
    paths: Sequence[PathLike],
    walks: Sequence[Any],
    model: Any,
    robot: Any,
    arm: Any,
    gains: Any,
    *,
    controller: str | None,
    compare: bool,
    pid_training: Sequence[PathLike],
    pid_gains: PathLike | None,
    load_options: Mapping[str, Any],
    trajectory_options: Mapping[str, Any],
    delay_samples: int | None,
    ideal_sensors: bool,
    substeps: int,
    start: str,
    progress: Any,
) -> Any:
    """The PID baseline: from ``pid_gains``, tuned on ``pid_training``, or leave-one-out."""
    from mrba_tune.control.gains import load_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.errors import ConfigError
    from mrba_tune.tuner.pid_baseline import DEFAULT_KI_GRID, DEFAULT_KP_GRID, simulation_baseline

    if pid_gains and pid_training:
        raise ConfigError(
            f"{pid_gains}: give either PID gains or PID training walks, not both "
            "(--pid-gains or --pid-training)"
        )
    pid = load_gains(pid_gains, **load_options) if pid_gains else None
    training = None
    if pid_training:
        rate_hz = gains.sample_rate_hz if gains is not None else robot.controller_rate_hz
        training = [
            load_trajectory(os.fspath(path), sample_rate_hz=rate_hz, **trajectory_options)
            for path in pid_training
        ]
    elif pid is None and len(walks) < 2:
        raise ConfigError(
            f"{paths[0]}: one walk, so no other walk to tune the PID baseline on; "
            "give --pid-training WALK... (walks not reported), --pid-gains GAINS.yaml, or "
            "--no-compare"
        )
    if pid is None and progress is not None:
        how = "on the --pid-training walks" if training else "leave-one-out"
        progress.phase(f"PID baseline grid ({how})", len(DEFAULT_KP_GRID) * len(DEFAULT_KI_GRID))
    return simulation_baseline(
        list(walks),
        model,
        robot,
        arm,
        gains=gains,
        controller=controller,
        compare=compare,
        training=training,
        pid_gains=pid,
        pid_source=f"PID gain file {pid_gains}" if pid_gains else "",
        delay_samples=delay_samples,
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
        progress=None if progress is None else progress.update,
    )


@dataclass(frozen=True)
class ConditionsStageResult:
    """What :func:`conditions_stage` did.

    Attributes
    ----------
    rows : tuple of ConditionRow
        One row per condition and controller.
    pid_label : str
        How the PID rows are labelled.
    pid_source : str
        Where the PID gains came from.
    json_path : Path or None
        The rows' JSON written (None: not written).
    """

    rows: tuple[ConditionRow, ...]
    pid_label: str
    pid_source: str
    json_path: Path | None = None

    @property
    def markdown(self) -> str:
        """The README's conditions table (Markdown)."""
        from mrba_tune.sim.conditions import condition_markdown

        return condition_markdown(list(self.rows), self.pid_label)

    def to_dict(self) -> dict[str, Any]:
        """The rows' JSON (``mrba-tune/conditions/1``)."""
        return {
            "schema": "mrba-tune/conditions/1",
            "pid_label": self.pid_label,
            "pid_source": self.pid_source,
            "rows": [row.to_dict() for row in self.rows],
        }


def conditions_stage(
    model: PathLike,
    stepping: Sequence[PathLike],
    *,
    mid_stride: Sequence[PathLike] = (),
    pid_training: Sequence[PathLike] = (),
    pid: PathLike | None = None,
    settings: PathLike | None = None,
    json_path: PathLike | None = None,
    progress: Callable[[str], None] | None = None,
    force: bool = False,
    reason: str | None = None,
) -> ConditionsStageResult:
    """The paper's conditions, then one change at a time, for the paper's gains and a PID.

    Parameters
    ----------
    model : path
        Motor model file.
    stepping : sequence of path
        Walks that start stepping in place (the paper's scenario).
    mid_stride : sequence of path
        Walks that begin mid-stride.
    pid_training : sequence of path
        Walks the PID baseline procedure is tuned on, per row (when ``pid`` is not given).
    pid : path, optional
        A PID gain file used in every row.
    settings : path, optional
        Robot and arm settings.
    json_path : path, optional
        Where to write the rows (JSON).
    progress : callable, optional
        Called with each condition's name as it starts.

    Returns
    -------
    ConditionsStageResult
        The rows and what was written.
    """
    from mrba_tune.control.gains import load_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.sim.conditions import condition_table

    loaded = MotorModel.load(model)
    chosen = load_settings_file(settings)
    rate = chosen.robot.controller_rate_hz

    def load(paths: Sequence[PathLike]) -> list[Any]:
        return [load_trajectory(os.fspath(path), sample_rate_hz=rate) for path in paths]

    rows = condition_table(
        loaded,
        load(stepping),
        load(mid_stride),
        load(pid_training),
        chosen.robot,
        chosen.arm,
        pid=load_gains(pid, actuator=loaded, force=force, reason=reason) if pid else None,
        progress=progress,
    )
    pid_label = f"PID ({Path(pid).name})" if pid else "PID baseline"
    pid_source = str(pid) if pid else "baseline procedure, tuned per row on --pid-training"
    done = ConditionsStageResult(tuple(rows), pid_label, pid_source)
    if json_path:
        write_json_atomic(json_path, done.to_dict())
        done = dataclasses.replace(done, json_path=Path(json_path))
    return done
