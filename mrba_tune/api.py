"""The functions a notebook calls: objects in, objects out, nothing written unless asked.

Each accepts what a notebook holds (a pandas DataFrame, a file path, an identification
result) where the stage below it wants one kind of object, and runs the same checks the
command line runs. ``import mrba_tune as mt`` reaches them as ``mt.identify`` and so on (see
:mod:`mrba_tune`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mrba_tune.control.gains import GainSet
    from mrba_tune.control.stability import StabilityAnalysis
    from mrba_tune.data.logs import DriveLog
    from mrba_tune.data.trajectories import HumanTrajectory
    from mrba_tune.ident.experiment import ExperimentDesign
    from mrba_tune.ident.fit import FitResult
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.ident.validation import ValidationResult
    from mrba_tune.plant.arm import ArmGeometry
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.sim.closed_loop import SimulationStudy
    from mrba_tune.tuner.stage import TuningOutcome

__all__ = [
    "analyse",
    "design_experiment",
    "identify",
    "load_model",
    "paper_gains",
    "save_model",
    "simulate",
    "tune",
    "validate",
]

PathLike = str | os.PathLike[str]


def _read_logs(
    logs: Sequence[Any],
    column_map: Mapping[str, str] | None,
    counts_per_rev: int,
    battery_voltage_V: float,
    time_unit: str,
) -> list[DriveLog]:
    """Drive logs from DataFrames, files or DriveLogs, each with the file checks."""
    from mrba_tune.data.logs import read_drive_log
    from mrba_tune.errors import LogFormatError

    if isinstance(logs, (str, os.PathLike)) or hasattr(logs, "columns"):
        raise LogFormatError("give the drive logs as a list (one log = one experiment)")
    if not logs:
        raise LogFormatError("no drive log given; pass at least one DataFrame or file")
    several = len(logs) > 1
    return [
        read_drive_log(
            log,
            column_map,
            counts_per_rev,
            battery_voltage_V,
            time_unit,
            name=f"DataFrame {index}" if several else "DataFrame",
        )
        for index, log in enumerate(logs, start=1)
    ]


def _model(model: Any) -> MotorModel:
    """A MotorModel from a model, an identification result or a model file."""
    from mrba_tune.ident.motor_model import MotorModel

    if isinstance(model, (str, os.PathLike)):
        return MotorModel.load(model)
    if hasattr(model, "to_motor_model"):
        return model.to_motor_model()
    if not isinstance(model, MotorModel):
        from mrba_tune.errors import BadInputError

        raise BadInputError(
            f"expected a motor model, an identification result or a model file, not "
            f"{type(model).__name__}"
        )
    return model


def identify(
    logs: Sequence[Any],
    structure: str = "first-order",
    *,
    fix: Mapping[str, float] | None = None,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    time_unit: str = "s",
    loss: str = "linear",
    starts: int = 3,
    seed: int = 0,
    axis: str | None = None,
    wheel_radius_m: float | None = None,
    track_width_m: float | None = None,
) -> FitResult:
    """Identify a wheel-motor model from drive logs (output-error least squares).

    Parameters
    ----------
    logs : list of DataFrame, path or DriveLog
        One experiment each, with the drive-log columns (``time``, ``voltage_left``,
        ``velocity_left``, ...); DataFrames and files get the same load checks.
    structure : str
        ``first-order`` (default), ``first-order-dead-zone`` or ``coupled``.
    fix : mapping, optional
        Fixed parameters [SI], ``NAME`` (every channel) or ``CHANNEL.NAME``, e.g.
        ``{"input_gain": 1.2}``; voltage and speed identify only ratios, so fix one.
    column_map : mapping, optional
        Logical column -> column in the logs, e.g. ``{"voltage": "vir"}``.
    counts_per_rev : int
        Encoder counts per revolution of ``counts`` columns (how the logs are read, as in
        :func:`mrba_tune.data.logs.read_drive_log`).
    battery_voltage_V : float
        Voltages beyond +/- this value are flagged in the logs' warnings.
    time_unit : str
        Unit of the logs' time column: ``s``, ``ms``, ``us`` or ``ns``.
    loss : str
        Least-squares loss: ``linear``, ``soft_l1`` or ``huber``.
    starts : int
        Number of starts (the equation-error start plus seeded random starts).
    seed : int
        Seed of the random starts.
    axis : str, optional
        ``rotary`` or ``linear`` (default None: from the columns).
    wheel_radius_m : float, optional
        Wheel radius of the coupled structure [m] (default: the robot's).
    track_width_m : float, optional
        Track width of the coupled structure [m] (default: the robot's).

    Returns
    -------
    FitResult
        Estimates with 95 % intervals, covariance and fit; scipy-like ``x``, ``success``,
        ``message``, ``nfev``, ``cost``; ``.model`` is the :class:`MotorModel`, ``.plot()``
        draws the intervals. Pass it wherever a model is wanted.

    Examples
    --------
    >>> import mrba_tune as mt                                  # doctest: +SKIP
    >>> fit = mt.identify([mt.read_drive_log(df)], fix={"input_gain": 1.2})  # doctest: +SKIP
    """
    from mrba_tune.ident.fit import identify_logs

    checked = _read_logs(logs, column_map, counts_per_rev, battery_voltage_V, time_unit)
    fit, _ = identify_logs(
        checked,
        structure=structure,
        fixes=dict(fix or {}),
        column_map=dict(column_map or {}),
        counts_per_rev=counts_per_rev,
        battery_voltage_V=battery_voltage_V,
        loss=loss,
        starts=starts,
        seed=seed,
        axis=axis,
        wheel_radius_m=wheel_radius_m,
        track_width_m=track_width_m,
    )
    return fit


def design_experiment(
    model: Any,
    duration_s: float,
    *,
    max_voltage_V: float,
    max_speed: float,
    max_travel_m: float | None = None,
    rate_hz: float | None = None,
    criterion: str = "d",
    hold_s: float | None = None,
    margin: float = 0.1,
    noise: float | None = None,
    fix: Sequence[str] | None = None,
    seed: int = 0,
    out: PathLike | None = None,
) -> ExperimentDesign:
    """Design an identification experiment: an optimal voltage schedule for a prior model.

    Parameters
    ----------
    model : MotorModel, FitResult or path
        The prior (a first identification makes the design sequential).
    duration_s : float
        Length of the experiment [s].
    max_voltage_V, max_speed, max_travel_m
        Voltage bound [V], predicted speed bound [rad/s; m/s for a linear axis], optional bound
        on each wheel's net rolled distance [m].
    rate_hz, criterion, hold_s, margin, noise, fix, seed
        As :func:`mrba_tune.ident.experiment.design_experiment` (``fix``: the parameters the
        fit will fix; default input_gain, and base_mass for coupled).
    out : path, optional
        Schedule CSV to write (``time``, ``voltage_left``, ``voltage_right`` or ``voltage``).

    Returns
    -------
    ExperimentDesign
        ``voltage_V`` (N, C), ``predicted_speed``, the predicted standard errors
        (``designed.stderr``) and those of a PRBS, a chirp and steps (``baselines``).

    Examples
    --------
    >>> design = mt.design_experiment(fit, 60.0, max_voltage_V=20, max_speed=8)  # doctest: +SKIP
    """
    from mrba_tune.ident.experiment_stage import design_experiment_stage

    return design_experiment_stage(
        model,
        duration_s=duration_s,
        max_voltage_V=max_voltage_V,
        max_speed=max_speed,
        max_travel_m=max_travel_m,
        rate_hz=rate_hz,
        criterion=criterion,
        hold_s=hold_s,
        margin=margin,
        noise=noise,
        fixed=fix,
        seed=seed,
        out=out,
    ).design


def save_model(model: Any, path: PathLike) -> Path:
    """Write the motor model file (YAML, ``mrba-tune/motor-model/1``) atomically.

    Parameters
    ----------
    model : MotorModel or FitResult
        The model, or the identification it came from.
    path : path
        The file to write.

    Returns
    -------
    Path
        ``path``.
    """
    _model(model).save(path)
    return Path(path)


def load_model(path: PathLike) -> MotorModel:
    """Read and check a motor model file.

    Parameters
    ----------
    path : path
        A ``mrba-tune/motor-model/1`` YAML file.

    Returns
    -------
    MotorModel
        The model (``.to_state_space(channel)`` for python-control).
    """
    from mrba_tune.ident.motor_model import MotorModel

    return MotorModel.load(path)


def validate(
    model: Any,
    logs: Sequence[Any],
    *,
    horizon_samples: int = 20,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    time_unit: str = "s",
) -> ValidationResult:
    """Validate a model on held-out drive logs: fit %, k-step fit %, residual tests.

    Parameters
    ----------
    model : MotorModel, FitResult or path
        The model to validate.
    logs : list of DataFrame, path or DriveLog
        Held-out logs at the model's sample rate (within 2 %).
    horizon_samples : int
        k of the k-step-ahead prediction.
    column_map, counts_per_rev, battery_voltage_V, time_unit
        How the logs are read (:func:`mrba_tune.data.logs.read_drive_log`).

    Returns
    -------
    ValidationResult
        Per log and channel; ``passed`` is the verdict, ``.plot()`` draws Fig. 4.
    """
    from mrba_tune.ident.stage import check_sample_rates
    from mrba_tune.ident.validation import validate as validate_model

    motor = _model(model)
    checked = _read_logs(logs, column_map, counts_per_rev, battery_voltage_V, time_unit)
    check_sample_rates(motor.sample_rate_hz, "given", checked)
    return validate_model(motor, checked, horizon_samples)


def _trajectories(walks: Sequence[Any], rate_hz: float) -> list[HumanTrajectory]:
    from mrba_tune.data.trajectories import load_trajectory

    if isinstance(walks, (str, os.PathLike)) or not isinstance(walks, Sequence):
        from mrba_tune.errors import BadInputError

        raise BadInputError("give the walks as a list of trajectories or files")
    return [
        load_trajectory(os.fspath(w), sample_rate_hz=rate_hz)
        if isinstance(w, (str, os.PathLike))
        else w
        for w in walks
    ]


def _robot_and_arm(
    settings: PathLike | None, robot: RobotConfig | None, arm: ArmGeometry | None
) -> tuple[RobotConfig, ArmGeometry, Any]:
    from mrba_tune.plant.settings import load_settings_file

    chosen = load_settings_file(settings)
    return (
        robot if robot is not None else chosen.robot,
        arm if arm is not None else chosen.arm,
        chosen.simulation,
    )


def simulate(
    model: Any,
    trajectories: Sequence[Any],
    gains: GainSet | None = None,
    *,
    controller: str | None = None,
    compare: bool = False,
    settings: PathLike | None = None,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    delay_samples: int | None = None,
    start: str | None = None,
    observer_input: str | None = None,
    ideal_sensors: bool = False,
    substeps: int = 1,
    pid_training: Sequence[Any] = (),
    pid_gains: GainSet | None = None,
    engine: str = "compiled",
) -> SimulationStudy:
    """Simulate the closed loop on walks, as ``mrba-tune simulate`` does.

    Parameters
    ----------
    model : MotorModel, FitResult or path
        The identified wheels.
    trajectories : list of HumanTrajectory or path
        The walks (files are read at the controller rate).
    gains : GainSet, optional
        The gains (default: the paper's; with ``controller="pid"`` the PID baseline procedure).
    controller : str, optional
        ``proposed`` or ``pid`` (default: the gains', else proposed).
    compare : bool
        Also simulate the other controller (the PID baseline next to the proposed one).
    settings : path, optional
        A settings file (``robot``, ``arm``, ``simulation``); ``robot`` and ``arm`` override it.
    robot : RobotConfig, optional
        The base (:class:`~mrba_tune.plant.robot.RobotConfig`).
    arm : ArmGeometry, optional
        The arm (:class:`~mrba_tune.plant.arm.ArmGeometry`).
    delay_samples : int, optional
        Computation delay [controller samples], as ``--delay-samples``.
    start : str, optional
        ``rest`` or ``walking``, as ``--start``.
    observer_input : str, optional
        ``applied``, ``command`` or ``measured``, as ``--observer-input``.
    ideal_sensors : bool
        No encoder quantisation, as ``--ideal-sensors``.
    substeps : int
        Plant integration substeps a drive period, as ``--substeps``.
    pid_training : list of HumanTrajectory or path
        Walks the PID baseline is tuned on (never the reported ones; default leave-one-out
        over ``trajectories``, which needs two walks or more).
    pid_gains : GainSet, optional
        PID gains to compare with instead of tuning them.
    engine : {"compiled", "reference"}
        The simulator's loop.

    Returns
    -------
    SimulationStudy
        ``results`` (one :class:`SimulationResult` per walk), ``comparison``; ``.plot()``
        draws the tracking errors; :func:`mrba_tune.sim.metrics.summarise` gives Table 1.
    """
    from mrba_tune.sim.closed_loop import run_simulation_study
    from mrba_tune.tuner.pid_baseline import simulation_baseline

    robot, arm, simulation = _robot_and_arm(settings, robot, arm)
    rate_hz = gains.sample_rate_hz if gains is not None else robot.controller_rate_hz
    walks = _trajectories(trajectories, rate_hz)
    motor = _model(model)
    start = start or simulation.start or "rest"
    baseline = simulation_baseline(
        walks,
        motor,
        robot,
        arm,
        gains=gains,
        controller=controller,
        compare=compare,
        training=_trajectories(pid_training, rate_hz) if pid_training else None,
        pid_gains=pid_gains,
        delay_samples=delay_samples,
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
    )
    return run_simulation_study(
        walks,
        motor,
        gains=gains,
        controller=controller,
        compare=compare,
        pid_baseline=baseline,
        robot=robot,
        arm=arm,
        delay_samples=delay_samples,
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
        observer_input=observer_input or simulation.observer_input,
        engine=engine,
    )


def tune(
    model: Any,
    trajectories: Sequence[Any],
    holdout: Sequence[Any] = (),
    *,
    config: Mapping[str, Any] | PathLike | None = None,
    settings: PathLike | None = None,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    observer_input: str | None = None,
    budget: int | None = None,
    seed: int | None = None,
    progress: bool = False,
    start: str | Mapping[str, str] | None = None,
) -> TuningOutcome:
    """Tune Q, R and the observer gains (and a PID for comparison) on walks.

    Parameters
    ----------
    model : MotorModel, FitResult or path
        The identified wheels.
    trajectories : list of HumanTrajectory or path
        Training walks (at least one), with distinct names.
    holdout : list of HumanTrajectory or path
        Held-out walks, with names distinct from the training walks'.
    config : mapping or path, optional
        Tuning settings (a study's ``tuning`` section: ``sweep``, ``optimiser``, ...).
    settings : path, optional
        A settings file; ``robot``, ``arm`` and ``observer_input`` override it.
    robot : RobotConfig, optional
        The base the gains are tuned and checked on.
    arm : ArmGeometry, optional
        The arm the gains are tuned and checked on.
    observer_input : str, optional
        What the tuned gains' LESO is fed (``applied``, ``command`` or ``measured``).
    budget : int, optional
        IPOPT iterations per start.
    seed : int, optional
        The seed of the sweep.
    progress : bool
        Progress lines on stderr.
    start : str or mapping, optional
        How the loop starts on every walk, training and held-out: ``rest`` or ``walking``
        (steady following of a person already walking: recordings that begin mid-stride), or a
        mapping walk name -> start (unnamed walks at rest). Default: the settings'
        ``simulation.start``, else ``rest``. The result's ``starts`` records each walk's.

    Returns
    -------
    TuningOutcome
        ``gains`` and ``pid_gains`` (write them with :func:`mrba_tune.control.gains.save_gains`),
        ``status``, ``success``, ``message``, ``result`` (the tuning JSON's content); ``.plot()``
        draws the optimiser history.
    """
    from mrba_tune.tuner.stage import tune_gains

    robot, arm, simulation = _robot_and_arm(settings, robot, arm)
    rate_hz = robot.controller_rate_hz
    return tune_gains(
        _model(model),
        _trajectories(trajectories, rate_hz),
        _trajectories(holdout, rate_hz),
        config=config,
        robot=robot,
        arm=arm,
        observer_input=observer_input or simulation.observer_input,
        budget=budget,
        seed=seed,
        progress=progress,
        start=start if start is not None else simulation.start,
        saturation_budget=simulation.saturation_budget,
    )


def paper_gains(
    setpoint_x_m: float = 0.5, setpoint_y_m: float = 0.0, observer_input: str = "command"
) -> GainSet:
    """The paper's gains: Q = diag(200, 200), R = I, beta = (1, 200/3, 1, 200/3) at 200 Hz.

    Parameters
    ----------
    setpoint_x_m : float
        The wanted pelvis position in the robot frame, x (ahead of the base, > 0) [m].
    setpoint_y_m : float
        The wanted pelvis position in the robot frame, y (lateral) [m].
    observer_input : str
        What the LESO is fed: ``command`` (the paper read literally; default), ``applied``
        (the toolkit's default reading) or ``measured``.

    Returns
    -------
    GainSet
        Discrete observer form, no computation delay, no actuator recorded.
    """
    from mrba_tune.control.gains import paper_gains as gains_of_the_paper

    return gains_of_the_paper(setpoint_x_m, setpoint_y_m, observer_input)


def analyse(
    gains: GainSet,
    model: Any = None,
    *,
    settings: PathLike | None = None,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    observer_input: str | None = None,
) -> StabilityAnalysis:
    """The linear analysis of a gain set on the plant, as ``mrba-tune analyse`` prints it.

    Parameters
    ----------
    gains : GainSet
        The gains.
    model : MotorModel, FitResult or path, optional
        The wheels (default: the reference wheels of the synthetic drive logs).
    settings : path, optional
        A settings file; ``robot``, ``arm`` and ``observer_input`` override it.
    robot : RobotConfig, optional
        The base.
    arm : ArmGeometry, optional
        The arm.
    observer_input : str, optional
        The LESO's input (``applied``, ``command`` or ``measured``).

    Returns
    -------
    StabilityAnalysis
        Observer poles, spectral radii, largest stable delay, safety check, robustness map.
    """
    import dataclasses

    from mrba_tune.control.stability import analyse_gains
    from mrba_tune.plant.model import Plant

    robot, arm, simulation = _robot_and_arm(settings, robot, arm)
    if model is None:
        from mrba_tune.ident.synthetic import reference_model

        wheels = reference_model()
    else:
        wheels = _model(model)
    if gains.sample_rate_hz != robot.controller_rate_hz:
        robot = dataclasses.replace(robot, controller_rate_hz=float(gains.sample_rate_hz))
    plant = Plant.build(wheels, robot, arm)
    return analyse_gains(gains, plant, observer_input=observer_input or simulation.observer_input)
