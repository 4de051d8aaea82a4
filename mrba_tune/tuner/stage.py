"""The tune stage: tune both controllers, check the gains, write the gain files and the report.

What ``mrba-tune tune`` and the study's tune stage call (:func:`tune_stage`, files in and
out), and what a notebook calls (:func:`tune_gains`, objects in and out). Both return a
:class:`TuningOutcome` whose :attr:`~TuningOutcome.status` says how the optimiser ended:
``converged``, ``budget-exhausted`` (the best stable point kept: an outcome, not a failure) or
``failed-best-stable-kept`` (:attr:`~TuningOutcome.failed`: the gains are still the best stable
point, but the caller should say so and exit with code 4). Nothing is printed here.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from matplotlib.axes import Axes

    from mrba_tune.control.gains import GainSet
    from mrba_tune.tuner.tuning import TuningJob, TuningResult

__all__ = ["TuningOutcome", "status_line", "summary_lines", "tune_gains", "tune_stage"]

PathLike = str | os.PathLike[str]


@dataclass(frozen=True)
class TuningOutcome:
    """A finished tuning: the result, the two gain sets and what was written.

    Attributes
    ----------
    result : TuningResult
        Sweep, optimiser history, per-walk results, cross-validation, robustness.
    gains : GainSet
        The tuned proposed controller, with the actuator it was checked against (wheels,
        drive, delay) and its provenance; ready for :func:`mrba_tune.control.gains.save_gains`.
    pid_gains : GainSet
        The tuned PID, likewise.
    gains_path, pid_path, json_path : Path or None
        The gain files and the tuning JSON written (None: not written).
    report_dir : Path or None
        Where the report page went.
    """

    result: TuningResult
    gains: GainSet
    pid_gains: GainSet
    gains_path: Path | None = None
    pid_path: Path | None = None
    json_path: Path | None = None
    report_dir: Path | None = None

    @property
    def status(self) -> str:
        """``converged``, ``budget-exhausted`` or ``failed-best-stable-kept``."""
        return self.result.status

    @property
    def message(self) -> str:
        """The optimiser's own words (IPOPT return statuses)."""
        return self.result.message

    @property
    def success(self) -> bool:
        """True when the optimiser converged (scipy's ``OptimizeResult.success``)."""
        from mrba_tune.tuner.tuning import STATUS_CONVERGED

        return self.result.status == STATUS_CONVERGED

    @property
    def failed(self) -> bool:
        """True when the optimiser failed other than by its budget (exit code 4)."""
        from mrba_tune.tuner.tuning import STATUS_FAILED

        return self.result.status == STATUS_FAILED

    @property
    def failure(self) -> str:
        """The one-line message a failed run is reported with ('' when it did not fail)."""
        if not self.failed:
            return ""
        where = self.gains_path if self.gains_path is not None else "the returned gains"
        return (
            f"the optimiser did not converge ({self.message}); the best stable point found "
            f"was kept in {where}, marked tuning_status: {self.status}"
        )

    @property
    def summary_lines(self) -> list[str]:
        """One line per (set, controller) of the summary, then the status line."""
        return [*summary_lines(self.result.summary), status_line(self.status, self.message)]

    def to_dict(self) -> dict[str, Any]:
        """Plain data: the tuning JSON and both gain sets."""
        return {
            "result": self.result.to_dict(),
            "gains": self.gains.to_dict(),
            "pid_gains": self.pid_gains.to_dict(),
            "paths": {
                name: None if path is None else str(path)
                for name, path in (
                    ("gains", self.gains_path),
                    ("pid_gains", self.pid_path),
                    ("json", self.json_path),
                    ("report", self.report_dir),
                )
            },
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TuningOutcome:
        """The inverse of :meth:`to_dict`."""
        from mrba_tune.control.gains import GainSet
        from mrba_tune.tuner.tuning import TuningResult

        paths = {k: None if v is None else Path(v) for k, v in data.get("paths", {}).items()}
        return cls(
            TuningResult.from_dict(data["result"]),
            GainSet.from_dict(data["gains"]),
            GainSet.from_dict(data["pid_gains"]),
            paths.get("gains"),
            paths.get("pid_gains"),
            paths.get("json"),
            paths.get("report"),
        )

    def plot(self, ax: Axes | None = None) -> Axes:
        """The optimiser's objective over its iterations, one line per start and controller.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw (default: a new figure's).

        Returns
        -------
        matplotlib Axes
            ``ax``, with the objective [cm^2 + weighted terms] over IPOPT iterations.
        """
        from mrba_tune.report.plots import plot_tuning_history

        return plot_tuning_history(self.result.history, ax)


def _objective(value: float | None) -> str:
    """An objective for printing: None (some walk went unstable: no finite cost) reads
    ``unstable``."""
    return "unstable" if value is None else f"{value:.4g}"


def _centimetres(value: float) -> str:
    return f"{value:.3f} cm" if value == value else "n/a"  # NaN: nothing was measured


def summary_lines(summary: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One line per (set, controller) of a tuning summary.

    Parameters
    ----------
    summary : mapping
        :attr:`TuningResult.summary`: ``set/controller`` -> objective and Table 1 metrics.

    Returns
    -------
    list of str
        An unstable objective reads ``unstable``, never ``None``.
    """
    lines = []
    for key, row in summary.items():
        stable = "" if row.get("all_stable", 1.0) else "  (not every walk stable)"
        lines.append(
            f"{key:20s} objective {_objective(row['objective'])}  "
            f"mean |e_x| {_centimetres(row['mean_abs_ex_cm'])}, "
            f"|e_y| {_centimetres(row['mean_abs_ey_cm'])}  "
            f"max |e_x| {_centimetres(row['max_abs_ex_cm'])}, "
            f"|e_y| {_centimetres(row['max_abs_ey_cm'])}{stable}"
        )
    return lines


def status_line(status: str, message: str) -> str:
    """The outcome of a tuning in words.

    Parameters
    ----------
    status, message : str
        :attr:`TuningResult.status` and :attr:`TuningResult.message`.

    Returns
    -------
    str
        ``status: ...`` with what it means for the gains.
    """
    from mrba_tune.tuner.tuning import STATUS_BUDGET, STATUS_CONVERGED

    if status == STATUS_CONVERGED:
        return f"status: {status} ({message})"
    if status == STATUS_BUDGET:
        return (
            f"status: {status}: IPOPT used the iteration budget without converging ({message}); "
            "the best stable point found was kept"
        )
    return f"status: {status} ({message})"


def _checked_gains(
    job: TuningJob, json_name: str, files: bool = True
) -> tuple[GainSet, GainSet, dict[str, Any]]:
    """Both tuned gain sets with the actuator they were checked against and their provenance
    (hashing the input files when ``files``), and the safety arguments of
    :func:`mrba_tune.control.gains.save_gains`."""
    from mrba_tune.control.gains import WheelParameters

    analysis = job.linear_analysis()
    # The gain files record the actuator they were checked against (drive, delay, wheels), so
    # loading and export recompute the same check from the file alone.
    context = {
        "wheels": WheelParameters.from_plant(analysis.plant),
        "drive": job.robot.drive,
        "delay_samples": job.robot.delay_samples,
    }
    if files:
        provenance = {c: job.provenance(c, json_name) for c in ("proposed", "pid")}
    else:
        provenance = {c: _memory_provenance(job.result, c) for c in ("proposed", "pid")}
    tuned = dataclasses.replace(job.tuned, provenance=provenance["proposed"], **context)
    tuned_pid = dataclasses.replace(job.tuned_pid, provenance=provenance["pid"], **context)
    return tuned, tuned_pid, analysis.safety_arguments()


def _refuse_walking_start(start: str | None, where: str) -> None:
    if start not in (None, "rest"):
        from mrba_tune.errors import ConfigError

        raise ConfigError(
            f"{where}: simulation.start {start!r}: the tuner's loop starts at rest; remove the "
            "key (or set it to rest) to tune"
        )


def tune_stage(
    model: PathLike,
    trajectories: Sequence[PathLike],
    holdout: Sequence[PathLike] = (),
    *,
    config: PathLike | Mapping[str, Any] | None = None,
    settings: PathLike | None = None,
    budget: int | None = None,
    seed: int | None = None,
    scheduler: str | None = None,
    progress: bool = False,
    trajectory_options: Mapping[str, Any] | None = None,
    out: PathLike = "tuned_gains.yaml",
    report_dir: PathLike | None = None,
    command: str = "",
    compiler: str | None = "auto",
) -> TuningOutcome:
    """Tune from files; write ``out``, ``<stem>_pid.yaml``, ``<stem>.tuning.json``, the report.

    Parameters
    ----------
    model : path
        Motor model file.
    trajectories, holdout : sequences of path
        Training and held-out walks (disjoint).
    config : path or mapping, optional
        Tuning settings (a study's ``tuning`` section, or a YAML file holding it).
    settings : path, optional
        Settings file: ``robot`` (drive, delay), ``arm``, ``simulation.observer_input``.
    budget, seed, scheduler, progress
        IPOPT iterations per start, the seed, a Dask scheduler, progress lines on stderr.
    trajectory_options : mapping, optional
        Keywords of :func:`mrba_tune.data.trajectories.load_trajectory`.
    out : path
        The gain file; the PID's and the tuning JSON are written next to it.
    report_dir : path, optional
        Folder for the tuning report page.
    command : str
        The command line recorded in the report's provenance.
    compiler : str, optional
        C compiler for the tuning objective: ``"auto"`` (the first found), a name or path, or
        ``"none"`` for CasADi's interpreter (same gains, slower).

    Returns
    -------
    TuningOutcome
        With :attr:`~TuningOutcome.status`; a failed optimiser still writes the best stable
        point (:attr:`~TuningOutcome.failed` says so). Gains that fail the safety check raise
        :class:`~mrba_tune.errors.UnsafeGainsError` and nothing is written.
    """
    from mrba_tune.control.gains import prepare_gains, save_gains
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.tuner.tuning import run_tuning

    chosen = load_settings_file(settings)
    _refuse_walking_start(chosen.simulation.start, str(settings))
    job = run_tuning(
        str(model),
        [str(p) for p in trajectories],
        [str(p) for p in holdout],
        config=str(config) if isinstance(config, (str, os.PathLike)) else dict(config or {}),
        budget=budget,
        seed=seed,
        scheduler=scheduler,
        progress=progress,
        robot=chosen.robot,
        trajectory_options=dict(trajectory_options or {}),
        arm=chosen.arm,
        observer_input=chosen.simulation.observer_input,
        compiler=compiler,
    )
    gains_path = Path(out)
    json_path = gains_path.with_name(gains_path.stem + ".tuning.json")
    pid_path = gains_path.with_name(gains_path.stem + "_pid" + gains_path.suffix)
    tuned, tuned_pid, safety = _checked_gains(job, json_path.name)
    safety = {**safety, "arm": chosen.arm}  # the arm the set-point must be reachable with
    # Check both before writing either, so no half set of outputs is left behind.
    prepare_gains(tuned, str(gains_path), **safety)
    prepare_gains(tuned_pid, str(pid_path), **safety)
    write_json_atomic(json_path, job.result.to_dict())
    written = save_gains(tuned, gains_path, **safety)
    written_pid = save_gains(tuned_pid, pid_path, **safety)
    if report_dir:
        from mrba_tune.report.provenance import add_provenance
        from mrba_tune.report.tuning import tuning_report

        report = tuning_report(job.result)
        inputs: dict[str, Any] = {
            "motor model": str(model),
            "training": [str(p) for p in trajectories],
        }
        if holdout:
            inputs["held-out"] = [str(p) for p in holdout]
        if isinstance(config, (str, os.PathLike)):
            inputs["tuning settings"] = str(config)
        if settings:
            inputs["robot settings"] = str(settings)
        inputs["gain file"] = str(gains_path)
        inputs["PID gain file"] = str(pid_path)
        add_provenance(report, command=command, inputs=inputs)
        report.write(Path(report_dir), "tuning")
    return TuningOutcome(
        job.result,
        written,
        written_pid,
        gains_path,
        pid_path,
        json_path,
        None if not report_dir else Path(report_dir),
    )


def tune_gains(
    model: Any,
    trajectories: Sequence[Any],
    holdout: Sequence[Any] = (),
    *,
    config: Mapping[str, Any] | PathLike | None = None,
    robot: Any = None,
    arm: Any = None,
    observer_input: str | None = None,
    budget: int | None = None,
    seed: int | None = None,
    progress: bool = False,
) -> TuningOutcome:
    """Tune both controllers on walks in memory (nothing is written).

    Parameters
    ----------
    model : MotorModel or FitResult
        The identified wheels.
    trajectories, holdout : sequences of HumanTrajectory
        Training walks (at least one) and held-out walks, with distinct names.
    config : mapping or path, optional
        Tuning settings (a study's ``tuning`` section: ``sweep``, ``optimiser``, ...).
    robot, arm : optional
        :class:`~mrba_tune.plant.robot.RobotConfig` and
        :class:`~mrba_tune.plant.arm.ArmGeometry` (default: the built-in robot and arm).
    observer_input : str, optional
        What the tuned LESO is fed (default: ``applied``).
    budget, seed : int, optional
        IPOPT iterations per start, and the seed of the sweep.
    progress : bool
        Progress lines on stderr.

    Returns
    -------
    TuningOutcome
        The tuned gain sets carry the actuator they were checked against; write them with
        :func:`mrba_tune.control.gains.save_gains`.
    """
    from mrba_tune.errors import ConfigError
    from mrba_tune.fileio import read_yaml
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.tuner.tuning import TuningConfig, TuningJob, tune

    if isinstance(config, (str, os.PathLike)):
        parsed = TuningConfig.from_dict(read_yaml(config), where=str(config))
    else:
        parsed = TuningConfig.from_dict(dict(config or {}))
    if budget is not None:
        parsed = parsed.with_budget(budget)
    if seed is not None:
        parsed = dataclasses.replace(parsed, seed=int(seed))
    if not trajectories:
        raise ConfigError("tune: the training set is empty; give at least one trajectory")
    names = [t.name for t in trajectories]
    clash = sorted(set(names) & {t.name for t in holdout})
    if clash:
        raise ConfigError(f"tune: {clash[0]!r} is both a training and a held-out walk")
    motor = model.to_motor_model() if hasattr(model, "to_motor_model") else model
    robot = robot if robot is not None else RobotConfig()
    result, tuned, tuned_pid = tune(
        motor,
        list(trajectories),
        list(holdout),
        parsed,
        robot,
        progress=progress,
        arm=arm,
        observer_input=observer_input,
    )
    job = TuningJob(result, tuned, tuned_pid, motor, robot, "", (), (), arm)
    tuned, tuned_pid, _ = _checked_gains(job, "", files=False)
    return TuningOutcome(result, tuned, tuned_pid)


def _memory_provenance(result: TuningResult, controller: str) -> dict[str, Any]:
    """The provenance of gains tuned on objects in memory: no input files to hash."""
    from mrba_tune.control.gains import make_provenance

    label = "tuned" if controller == "proposed" else "tuned_pid"
    training = result.summary.get(f"training/{label}", {})
    return make_provenance(
        objective={
            "definition": result.config["objective"],
            "training_value": training.get("objective"),
            "training_metrics": training,
        },
        holdout_metrics=result.summary.get(f"holdout/{label}"),
        extra={
            "tuning_status": result.status,
            "tuning_message": result.message,
            "paper_holdout_metrics": result.summary.get("holdout/paper"),
        },
    )
