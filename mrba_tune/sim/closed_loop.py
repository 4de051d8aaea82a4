"""The high-fidelity user-following closed loop: the closed-loop specification, in code.

A recorded human pelvis trajectory drives the coupled human-robot system::

    human pose (world) --eq. 1--> true relative pose --arm: IK, stops, quantisation, FK-->
    measured (x_m, y_m) --controller (mrba_tune.control.controller)--> (v_r, w_r), clipped
    --computation delay n_d--> wheel references --drive PI + feed-forward, saturated at the
    battery--> voltages (held over the sample) --identified wheel model--> wheel speeds
    --unicycle--> robot pose;  wheel angles --floor--> encoder counts --> measured wheel speeds

Time grid t_k = k h, h = 1 / controller_rate_hz. At t_0 the robot is placed so the human is
exactly at the set-point, with the robot heading equal to the human heading; wheels at rest;
the observer starts at the measured pose with d_hat = 0; all integrators at 0.

Two implementations of the same loop:

- :func:`simulate`: a plain per-step loop over one trajectory and one gain set, in the order of
  the specification, with the runtime :class:`mrba_tune.control.controller.Controller` in the loop;
- :func:`simulate_batch`: the same loop vectorised over many (gain set, trajectory) pairs at
  once (trajectories of different length are padded and masked), for tuning;
  :func:`simulate_pairs` runs chosen pairs only (each walk with its own gain set).

Both call the same arm, controller and plant functions (the one
:class:`mrba_tune.plant.model.Plant`,
built from (model, robot, arm), and :func:`mrba_tune.plant.model.advance_sample`); a test shows they
agree. Both run, by default (``engine="compiled"``), as one scalar loop compiled with numba
(:mod:`mrba_tune.sim.compiled`: the same arithmetic in the same order, 500-2,000 times faster);
``engine="reference"`` runs the numpy code of this module, which the compiled loop is tested
against (``tests/test_compiled_loop.py``: positions to 1e-12 m on every shipped walk).

Plant details (decided here, matched by :mod:`mrba_tune.sim.casadi_loop`): the motor
driver's speed loop runs at its own rate (:mod:`mrba_tune.plant.drive`, ``robot.drive``), each drive
period split into ``substeps``; wheel speeds advance by the exact first-order step
(:func:`mrba_tune.ident.motor_model.first_order_step`); the mean wheel speed over a step is the
exact
integral of the first-order solution (trapezoid when the speed crosses or sticks at zero under
Coulomb friction); the robot pose follows the unicycle on the exact arc; wheel angles integrate
the same mean. The ``ideal`` drive makes the base follow (v_r, w_r) exactly. Ideal sensors: the
arm returns the true pose and the measured wheel speed is the exact wheel-angle increment of
the last sample over h.

Runs that go unstable stop early and are reported (``stable=False`` with a reason), never as a
crash or NaN. The simulator's own guard ends a run at once: the position error leaving the
arm's reach by far (``divergence_error_m``) or non-finite states. The controller's stops are
modelled as the runtime controller makes them (:mod:`mrba_tune.control.controller`): the
person closer than ``min_x_m``, d_hat at its clamp
(:data:`mrba_tune.control.controller.D_HAT_LIMIT_M_S`) for
:data:`~mrba_tune.control.controller.CLAMP_PERSISTENCE_S` (before that the controller follows
in the degraded mode, its speed limits scaled down), and in the per-step simulator every check
of the runtime monitor (a frozen arm reading, a pose outside the workspace, ...). A stopped run
continues (the person keeps walking, the base decelerates on the controlled stop's ramp) until
the command is at rest, so its errors are measured to rest; the series ``stopping`` marks the
ramp, ``degraded`` the degraded mode and ``protected_distance_active`` the samples where the
protected-distance filter changed the command. "Unstable" here is the nonlinear outcome; a
linearly unstable loop usually ends at the clamp in a limit cycle bounded by the limits, and a
linearly stable loop can still wind up under saturation. :mod:`mrba_tune.control.stability` gives
the
linear verdict; keep the two apart.

Assumptions that are the toolkit's, not the paper's (each an option, defaults in brackets):

- the drive (``robot.drive``, [``default``]: 60 rad/s speed loop at 1 kHz on an encoder
  difference, 24 V); the paper's conditions are the ``paper`` preset;
- ``delay_samples`` [``robot.delay_samples`` = 0]: computation delay; the controller knows it
  (the ``applied`` observer input is delayed by the same amount);
- ``observer_input`` [the gain set's; the paper's gains: ``command``]: what the LESO is fed;
- ``start`` [``rest``]: ``walking`` begins in steady following of a user who already walks
  (recordings that start mid-walk);
- limits scale (v_r, w_r) by one factor (:func:`mrba_tune.control.controller.limit_command`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mrba_tune.control.controller import (
    CLAMP_PERSISTENCE_S,
    D_HAT_LIMIT_M_S,
    DEGRADED_SPEED_FACTOR,
    STOP_KINDS,
    Controller,
    ControllerParameters,
    ControllerState,
    controller_step,
    initial_state,
    limit_command,
    stop_ramp,
)
from mrba_tune.control.gains import OBSERVER_INPUTS, GainSet
from mrba_tune.errors import BadInputError, ConfigError, closest_match
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.plant.arm import ArmGeometry, in_workspace, measure
from mrba_tune.plant.model import (
    DEFAULT_SUBSTEPS,
    DriveState,
    Plant,
    advance_sample,
    base_velocity,
    encoder_counts,
    initial_drive_state,
    wheel_references,
)
from mrba_tune.plant.robot import RobotConfig

Array = NDArray[np.float64]

# A position error this large [m] means the person has left the arm's reach by far.
DEFAULT_DIVERGENCE_ERROR_M = 0.5


class TrajectoryLike(Protocol):
    """What the loop needs of a human trajectory (a ``trajectories.HumanTrajectory``)."""

    @property
    def name(self) -> str: ...
    @property
    def time_s(self) -> Array: ...
    @property
    def x_m(self) -> Array: ...
    @property
    def y_m(self) -> Array: ...
    @property
    def heading_rad(self) -> Array: ...
    @property
    def sample_rate_hz(self) -> float: ...
    @property
    def walking_onset_s(self) -> float: ...
    def velocity_m_s(self) -> Array: ...


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------

# Time series of a run: name -> trailing shape (after the time axis).
SERIES: dict[str, tuple[int, ...]] = {
    "time_s": (),
    "human_pose_world": (3,),  # (x_h [m], y_h [m], heading_h [rad])
    "robot_pose_world": (3,),  # (x_r [m], y_r [m], heading_r [rad]) at t_k
    "relative_pose": (3,),  # true (x, y, theta) of the human in the robot frame
    "measured_pose": (3,),  # what the arm reports
    "arm_residual_m": (),  # consistency residual |S_L - S_R| - W
    "travel_limit": (),  # an arm encoder beyond its travel limit (bool)
    "error_m": (2,),  # true (e_x, e_y) = (x - x_d, y - y_d)
    "linear_input": (2,),  # v of the linearised axes [m/s]
    "command": (2,),  # (v_r [m/s], w_r [rad/s]) computed at t_k, after the limits
    "command_clipped": (),  # a command limit was active (bool)
    "applied_command": (2,),  # command applied over [t_k, t_k+1) (after the delay)
    "wheel_reference_rad_s": (2,),  # (left, right)
    "wheel_speed_rad_s": (2,),  # true wheel speeds at t_k
    "measured_wheel_speed_rad_s": (2,),  # from the wheel encoders
    "voltage_V": (2,),  # applied over [t_k, t_k+1), saturated
    "voltage_saturated": (2,),  # bool
    "robot_velocity": (2,),  # (v [m/s], w [rad/s]) of the base at t_k, from the wheel speeds
    "x_hat_m": (2,),  # LESO position estimate used at t_k
    "d_hat_m_s": (2,),  # LESO disturbance estimate used at t_k
    "disturbance_m_s": (2,),  # true d: human velocity in the robot frame at t_k
    # the protected-distance filter changed v_r at t_k (bool; mrba_tune.control.controller)
    "protected_distance_active": (),
    # the speed limits were scaled down: d_hat at its clamp (bool; the degraded mode)
    "degraded": (),
    # the command at t_k is the controlled stop's ramp (bool)
    "stopping": (),
}
BOOLEAN_SERIES = (
    "travel_limit",
    "command_clipped",
    "voltage_saturated",
    "protected_distance_active",
    "degraded",
    "stopping",
)
# Series added after results were first saved: absent from an older result dict, read as empty.
_LATER_SERIES = ("protected_distance_active", "degraded", "stopping")
# The series the metrics need; a batch run records only these unless asked for all.
METRIC_SERIES = (
    "time_s",
    "error_m",
    "command",
    "voltage_V",
    "voltage_saturated",
    "robot_velocity",
    "d_hat_m_s",
    "disturbance_m_s",
    "travel_limit",
    "command_clipped",
    "protected_distance_active",
    "degraded",
    "stopping",
)


@dataclass(frozen=True)
class SimulationResult:
    """One closed-loop run: settings, outcome, and time series (time along axis 0).

    Series that were not recorded (a batch run in metrics mode) have length 0.
    ``stable`` is False when the run stopped early; ``stop_reason`` says why and the series end
    at the last valid sample.
    """

    trajectory: str
    controller: str
    sample_rate_hz: float
    walking_onset_s: float
    delay_samples: int
    ideal_sensors: bool
    stable: bool
    stop_reason: str
    human_path_m: float
    trajectory_duration_s: float
    time_s: Array
    human_pose_world: Array
    robot_pose_world: Array
    relative_pose: Array
    measured_pose: Array
    arm_residual_m: Array
    travel_limit: NDArray[np.bool_]
    error_m: Array
    linear_input: Array
    command: Array
    command_clipped: NDArray[np.bool_]
    applied_command: Array
    wheel_reference_rad_s: Array
    wheel_speed_rad_s: Array
    measured_wheel_speed_rad_s: Array
    voltage_V: Array
    voltage_saturated: NDArray[np.bool_]
    robot_velocity: Array
    x_hat_m: Array
    d_hat_m_s: Array
    disturbance_m_s: Array
    protected_distance_active: NDArray[np.bool_]
    degraded: NDArray[np.bool_]
    stopping: NDArray[np.bool_]

    @property
    def samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def stop_began_s(self) -> float | None:
        """When the controller's controlled stop began [s] (None: it did not stop)."""
        began = np.flatnonzero(self.stopping)
        return float(self.time_s[began[0]]) if began.size else None

    @property
    def at_rest_s(self) -> float | None:
        """When the controlled stop's command reached rest [s]: the run's last sample (None:
        no stop, or a run that ended before the command was at rest)."""
        if not self.stopping.size or not bool(self.stopping[-1]):
            return None
        if self.command.size and np.any(self.command[-1] != 0.0):
            return None
        return float(self.time_s[-1])

    def to_dict(self) -> dict[str, Any]:
        """Plain types (lists), inverse of :meth:`from_dict`."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimulationResult:
        values: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in data and f.name in _LATER_SERIES:
                values[f.name] = np.zeros(0, dtype=bool)
                continue
            if f.name not in data:
                raise ConfigError(f"simulation result: key '{f.name}' missing")
            value = data[f.name]
            if f.name in SERIES:
                dtype = bool if f.name in BOOLEAN_SERIES else float
                array = np.asarray(value, dtype=dtype)
                values[f.name] = array.reshape((-1, *SERIES[f.name]))
            else:
                values[f.name] = value
        return cls(**values)

    def plot(self, ax: Any = None) -> Any:
        """The tracking errors e_x, e_y [cm] over time, the walking onset marked.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw (default: a new figure's).

        Returns
        -------
        matplotlib Axes
            ``ax``.
        """
        from mrba_tune.report.plots import plot_tracking_errors

        return plot_tracking_errors([self], ax)


# --------------------------------------------------------------------------------------------
# Plant pieces shared by both implementations (arrays with a leading batch axis B)
# --------------------------------------------------------------------------------------------


def relative_pose(human_world: Array, robot_world: Array) -> Array:
    """Paper eq. 1: pose of the human in the robot frame, (B, 3) from two (B, 3) world poses.

    theta = heading_h - heading_r is wrapped to [-pi, pi).
    """
    dx = human_world[:, 0] - robot_world[:, 0]
    dy = human_world[:, 1] - robot_world[:, 1]
    c, s = np.cos(robot_world[:, 2]), np.sin(robot_world[:, 2])
    theta = np.mod(human_world[:, 2] - robot_world[:, 2] + math.pi, 2.0 * math.pi) - math.pi
    return np.stack([c * dx + s * dy, -s * dx + c * dy, theta], axis=-1)


def initial_robot_pose(human_world: Array, setpoint_m: Array) -> Array:
    """Robot pose (B, 3) putting the human (B, 3) exactly at the set-point (B, 2), same heading."""
    c, s = np.cos(human_world[:, 2]), np.sin(human_world[:, 2])
    x_d, y_d = setpoint_m[:, 0], setpoint_m[:, 1]
    return np.stack(
        [
            human_world[:, 0] - (c * x_d - s * y_d),
            human_world[:, 1] - (s * x_d + c * y_d),
            human_world[:, 2],
        ],
        axis=-1,
    )


def robot_frame_velocity(velocity_world: Array, robot_heading_rad: Array) -> Array:
    """A world-frame velocity (B, 2) expressed in the robot frame (B, 2): the true d."""
    c, s = np.cos(robot_heading_rad), np.sin(robot_heading_rad)
    vx, vy = velocity_world[:, 0], velocity_world[:, 1]
    return np.stack([c * vx + s * vy, -s * vx + c * vy], axis=-1)


# --------------------------------------------------------------------------------------------
# Input checks shared by both implementations
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Human:
    """A trajectory checked and laid out as arrays: pose (N, 3), velocity (N, 2)."""

    name: str
    pose: Array
    velocity: Array
    walking_onset_s: float
    human_path_m: float


def _check_trajectory(trajectory: TrajectoryLike, rate_hz: float) -> _Human:
    name = getattr(trajectory, "name", "trajectory")
    try:
        pose = np.column_stack(
            [
                np.asarray(trajectory.x_m, dtype=float),
                np.asarray(trajectory.y_m, dtype=float),
                np.asarray(trajectory.heading_rad, dtype=float),
            ]
        )
    except (TypeError, ValueError) as error:
        raise BadInputError(f"trajectory {name}: cannot read x, y, heading ({error})") from None
    if pose.shape[0] < 2:
        raise BadInputError(f"trajectory {name}: needs at least 2 samples, found {pose.shape[0]}")
    if not np.all(np.isfinite(pose)):
        raise BadInputError(f"trajectory {name}: x, y or heading has NaN or infinite samples")
    sample_rate = float(trajectory.sample_rate_hz)
    if not math.isclose(sample_rate, rate_hz, rel_tol=1e-9):
        raise BadInputError(
            f"trajectory {name}: sampled at {sample_rate} Hz but the controller runs at "
            f"{rate_hz} Hz; load it with sample_rate_hz={rate_hz}"
        )
    velocity = np.asarray(trajectory.velocity_m_s(), dtype=float)
    onset = float(trajectory.walking_onset_s)
    if not math.isfinite(onset):
        raise BadInputError(f"trajectory {name}: walking onset is not finite")
    return _Human(str(name), pose, velocity, onset, _path_length(trajectory, pose))


def _path_length(trajectory: TrajectoryLike, pose: Array) -> float:
    try:
        from mrba_tune.data.trajectories import HumanTrajectory
    except ImportError:  # pragma: no cover - the trajectories module ships with the package
        return float(np.sum(np.hypot(np.diff(pose[:, 0]), np.diff(pose[:, 1]))))
    if isinstance(trajectory, HumanTrajectory):
        x, y = np.ascontiguousarray(pose[:, 0]), np.ascontiguousarray(pose[:, 1])
        return _smoothed_path_length(x.tobytes(), y.tobytes(), float(trajectory.sample_rate_hz))
    return float(np.sum(np.hypot(np.diff(pose[:, 0]), np.diff(pose[:, 1]))))


@lru_cache(maxsize=32)
def _smoothed_path_length(x: bytes, y: bytes, sample_rate_hz: float) -> float:
    """``path_length_m`` of a walk, remembered by content: a tuning run simulates the same walks
    thousands of times and the smoothing filter costs more than a compiled run of them."""
    from mrba_tune.data.trajectories import HumanTrajectory, path_length_m

    x_m, y_m = np.frombuffer(x), np.frombuffer(y)
    zeros = np.zeros_like(x_m)
    walk = HumanTrajectory("walk", zeros, x_m, y_m, zeros, sample_rate_hz, 0.0)
    return path_length_m(walk)


def _check_setup(
    gain_sets: Sequence[GainSet],
    robot: RobotConfig,
    arm: ArmGeometry,
    delay_samples: int,
    substeps: int,
    divergence_error_m: float,
    start: str = "rest",
    observer_input: str | None = None,
) -> None:
    if observer_input is not None and observer_input not in OBSERVER_INPUTS:
        raise ConfigError(
            f"observer_input {observer_input!r} unknown"
            f"{closest_match(observer_input, OBSERVER_INPUTS)}; expected one of "
            f"{list(OBSERVER_INPUTS)}"
        )
    if start not in START_MODES:
        raise ConfigError(
            f"start {start!r} unknown{closest_match(start, START_MODES)}; expected one of "
            f"{list(START_MODES)}"
        )
    for gains in gain_sets:
        if not math.isclose(float(gains.sample_rate_hz), robot.controller_rate_hz, rel_tol=1e-9):
            raise ConfigError(
                f"gain set is for {gains.sample_rate_hz} Hz but the robot's controller runs at "
                f"{robot.controller_rate_hz} Hz"
            )
        setpoint = np.array([[gains.setpoint_x_m, gains.setpoint_y_m, 0.0]])
        if not bool(in_workspace(setpoint, arm)[0]):
            raise BadInputError(
                f"set-point ({gains.setpoint_x_m}, {gains.setpoint_y_m}) m is outside the arm's "
                "workspace: the person would be out of the arm's reach at the start; choose a "
                "set-point within the slider and angle travel"
            )
        if gains.setpoint_x_m < gains.limits.min_x_m:
            raise BadInputError(
                f"set-point x = {gains.setpoint_x_m} m is below the controller's min_x_m "
                f"= {gains.limits.min_x_m} m"
            )
    if not isinstance(delay_samples, (int, np.integer)) or delay_samples < 0:
        raise ConfigError(f"delay_samples must be an integer >= 0, found {delay_samples!r}")
    if not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ConfigError(f"substeps must be an integer >= 1, found {substeps!r}")
    if not (math.isfinite(divergence_error_m) and divergence_error_m > 0):
        raise ConfigError(f"divergence_error_m must be > 0, found {divergence_error_m}")


def _diverged(relative: Array, setpoint_m: Array, threshold_m: float) -> NDArray[np.bool_]:
    error = relative[:, :2] - setpoint_m
    finite = np.all(np.isfinite(relative), axis=-1)
    with np.errstate(invalid="ignore", over="ignore"):
        large = np.hypot(error[:, 0], error[:, 1]) > threshold_m
    return np.asarray(~finite | large)


def _divergence_reason(error_norm_m: float, threshold_m: float, time_s: float) -> str:
    if not math.isfinite(error_norm_m):
        return f"state not finite at t = {time_s:.3f} s"
    return (
        f"position error {error_norm_m:.3f} m exceeds {threshold_m} m at t = {time_s:.3f} s: "
        "the person left the arm's reach"
    )


START_MODES = ("rest", "walking")


def _clamp_reason(time_s: float) -> str:
    return (
        f"d_hat reached its clamp ({D_HAT_LIMIT_M_S} m/s) and sat there for "
        f"{CLAMP_PERSISTENCE_S} s (degraded mode, speed limits x{DEGRADED_SPEED_FACTOR}) until "
        f"t = {time_s:.3f} s: observer wind-up or a limit cycle"
    )


def _controller_stop_reason(
    kind: str, quoted: float, min_x_m: float, began_s: float, rest_s: float | None
) -> str:
    """The stop reason of a run the controller stopped (in a controlled stop), ``quoted`` the
    number the reason quotes (x_m for ``below_min_x``)."""
    if kind == "below_min_x":
        cause = _too_close_reason(quoted, min_x_m, began_s)
    elif kind == "d_hat_clamped":
        cause = _clamp_reason(began_s)
    else:
        cause = f"the runtime controller stopped ({kind}) at t = {began_s:.3f} s"
    rest = (
        f"at rest at t = {rest_s:.3f} s"
        if rest_s is not None
        else "the walk ended before the command was at rest"
    )
    return f"{cause}; controlled stop from t = {began_s:.3f} s, {rest}"


def _diverged_while_stopping(
    divergence: str, kind: str, quoted: float, min_x_m: float, began_s: float
) -> str:
    """A run that left the arm's reach (or went non-finite) during a controlled stop: both."""
    if not kind:
        return divergence
    cause = _controller_stop_reason(kind, quoted, min_x_m, began_s, None).split("; ")[0]
    return f"{divergence}, during the controlled stop from t = {began_s:.3f} s after: {cause}"


ENGINES = ("compiled", "reference")


@lru_cache(maxsize=1)
def _compiled_loop() -> Any:
    """The compiled loop module, or None (said once) when numba cannot be imported."""
    try:
        from mrba_tune.sim import compiled
    except Exception as error:  # numba missing or broken: any import failure
        warnings.warn(
            f"the compiled closed loop is not available ({type(error).__name__}: {error}); "
            "using the reference (numpy) loop, about 400x slower",
            RuntimeWarning,
            stacklevel=3,
        )
        return None
    return compiled


def _engine(engine: str) -> Any:
    """The compiled loop module for ``engine="compiled"`` (None: use the reference loop)."""
    if engine not in ENGINES:
        raise ConfigError(
            f"engine {engine!r} unknown{closest_match(engine, ENGINES)}; expected one of "
            f"{list(ENGINES)}"
        )
    return _compiled_loop() if engine == "compiled" else None


def engine_used(engine: str) -> str:
    """The loop that ``engine`` runs on this installation: ``compiled`` falls back to
    ``reference`` when numba cannot be imported."""
    return "compiled" if _engine(engine) is not None else "reference"


def _too_close_reason(x_m: float, min_x_m: float, time_s: float) -> str:
    return (
        f"person at x = {x_m:.3f} m, closer than min_x_m = {min_x_m} m at t = {time_s:.3f} s: "
        "the controller refuses to act"
    )


def _compiled_reason(outcome: Array, h: float, min_x_m: float, divergence_error_m: float) -> str:
    """The stop reason of a compiled run (its outcome row), worded as the reference loop
    words it."""
    from mrba_tune.sim import compiled

    done, code, quoted = int(outcome[0]), int(outcome[1]), float(outcome[2])
    began, kind = int(outcome[3]), int(outcome[4])
    if code == compiled.STOP_DIVERGED:
        divergence = _divergence_reason(quoted, divergence_error_m, done * h)
        if began < 0:
            return divergence
        return _diverged_while_stopping(
            divergence, STOP_KINDS[kind], float(outcome[5]), min_x_m, began * h
        )
    if code in (compiled.STOP_CONTROLLER, compiled.STOP_CONTROLLER_MOVING):
        # at rest on the last recorded sample, unless the walk ran out first
        rest = (done - 1) * h if code == compiled.STOP_CONTROLLER else None
        return _controller_stop_reason(STOP_KINDS[kind], quoted, min_x_m, began * h, rest)
    return ""


@dataclass(frozen=True)
class _Start:
    """Initial wheel, drive and controller state of B rows (arrays (B, 2))."""

    drive: DriveState
    previous_angle: Array  # wheel angle one controller sample back (the encoder speed at t_0)
    d_hat: Array
    integral: Array
    command: Array  # what the delay line holds before the first computed command


def _start_state(
    human_pose: Array,
    human_velocity: Array,
    parameters: ControllerParameters,
    plant: Plant,
    start: str,
) -> _Start:
    """The specification's start at rest, or a start in steady following of a walking user.

    ``walking``: the base already moves so that the relative pose stays at the set-point under
    the user's initial velocity d_0 (robot frame): w_0 = d_y / x_d, v_0 = d_x + y_d w_0 (scaled
    into the limits); wheels at those speeds with the drive in steady state, the LESO converged
    (d_hat = d_0), the PID integrator holding v = -d_0 (ki I = d_0), and the delay line (the
    plant's and the controller's history) full of the steady command. For recordings that
    begin mid-walk.
    """
    rows = human_pose.shape[0]
    zeros = np.zeros((rows, 2))
    if start == "rest":
        return _Start(initial_drive_state(zeros, plant), zeros, zeros, zeros, zeros)
    d0 = robot_frame_velocity(human_velocity, human_pose[:, 2])
    x_d, y_d = parameters.setpoint_m[:, 0], parameters.setpoint_m[:, 1]
    angular = d0[:, 1] / x_d
    command, _ = limit_command(
        np.stack([d0[:, 0] + y_d * angular, angular], axis=-1),
        parameters.max_linear_speed_m_s,
        parameters.max_angular_speed_rad_s,
    )
    wheel = wheel_references(command, plant)
    with np.errstate(divide="ignore", invalid="ignore"):
        integral = np.where(
            parameters.is_pid[:, None] & (parameters.ki > 0), d0 / parameters.ki, 0.0
        )
    return _Start(
        initial_drive_state(wheel, plant), -wheel * plant.sample_period_s, d0, integral, command
    )


def _measured_wheel_speed(
    angle: Array, previous_angle: Array, plant: Plant, quantised: bool
) -> Array:
    """Wheel speeds (B, 2) the follower computes from its encoders over the last sample."""
    h = plant.sample_period_s
    if quantised:
        counts = encoder_counts(angle, plant) - encoder_counts(previous_angle, plant)
        return counts * (2.0 * math.pi / (plant.counts_per_rev * h))
    return (angle - previous_angle) / h


# --------------------------------------------------------------------------------------------
# The per-step loop
# --------------------------------------------------------------------------------------------


def simulate(
    trajectory: TrajectoryLike,
    model: MotorModel,
    gains: GainSet,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    *,
    ideal_sensors: bool = False,
    quantise_arm: bool | None = None,
    quantise_wheel_encoders: bool | None = None,
    delay_samples: int | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    divergence_error_m: float = DEFAULT_DIVERGENCE_ERROR_M,
    start: str = "rest",
    observer_input: str | None = None,
    engine: str = "compiled",
) -> SimulationResult:
    """Simulate one trajectory with one gain set, one controller sample at a time.

    Parameters
    ----------
    trajectory : HumanTrajectory
        Pelvis pose in the world frame at the controller rate.
    model : MotorModel
        The identified wheel model (left and right, or one axis for both).
    gains : GainSet
        Controller gains; the runtime :class:`~mrba_tune.control.controller.Controller` runs them.
    robot : RobotConfig, optional
        Base geometry, battery, encoders, drive loop and timing (defaults: ``RobotConfig()``).
    arm : ArmGeometry, optional
        Arm geometry and encoders (defaults: ``ArmGeometry()``).
    ideal_sensors : bool
        No quantisation anywhere: the arm returns the true pose, the measured wheel speed is the
        exact wheel-angle increment over h. Default for ``quantise_arm`` and
        ``quantise_wheel_encoders``.
    delay_samples : int, optional
        Computation delay n_d [samples] (default: ``robot.delay_samples``).
    substeps : int
        Plant integration substeps per sample.
    divergence_error_m : float
        Position error [m] beyond which the run is declared unstable and stops.
    start : {"rest", "walking"}
        "rest" (the specification): wheels at rest, d_hat = 0, integrators 0. "walking": the
        robot already follows a user who walks at the trajectory's initial velocity (for
        recordings that begin mid-walk; see ``_start_state``).
    observer_input : {"applied", "command", "measured", "predicted"}, optional
        Overrides the gain set's ``observer_input`` (what the LESO is fed,
        :mod:`mrba_tune.control.controller`); the controller's history is delayed by the same
        ``delay_samples`` as the plant (the delay is known to the controller). Formerly: the v
        computed at this step (the paper and the specification), or
        the v the base applied as measured by its wheel encoders (no observer wind-up when the
        drives saturate).
    engine : {"compiled", "reference"}
        ``compiled`` (default): the loop compiled with numba (:mod:`mrba_tune.sim.compiled`; the
        reference loop when numba cannot be imported, said once); ``reference``: this module's
        numpy loop around the runtime ``Controller``. Both give the same results (tested to
        1e-12 m).

    Returns
    -------
    SimulationResult

    Raises
    ------
    BadInputError
        Non-finite or too short trajectory, wrong sample rate, set-point outside the arm.
    ConfigError
        Inconsistent robot, model or gain settings.
    """
    robot = robot if robot is not None else RobotConfig()
    arm = arm if arm is not None else ArmGeometry()
    n_d = robot.delay_samples if delay_samples is None else delay_samples
    _check_setup([gains], robot, arm, n_d, substeps, divergence_error_m, start, observer_input)
    quantise_pose = (not ideal_sensors) if quantise_arm is None else quantise_arm
    quantise_wheels = (
        (not ideal_sensors) if quantise_wheel_encoders is None else quantise_wheel_encoders
    )
    plant = Plant.build(model, robot, arm, delay_samples=n_d, substeps=substeps)
    human = _check_trajectory(trajectory, robot.controller_rate_hz)
    controller = Controller(
        gains, arm, observer_input=observer_input, delay_samples=n_d, drive=robot.drive
    )
    setpoint = np.array([[gains.setpoint_x_m, gains.setpoint_y_m]])
    h = plant.sample_period_s
    steps = human.pose.shape[0]
    record = {name: np.zeros((steps, *shape)) for name, shape in SERIES.items()}

    robot_pose = initial_robot_pose(human.pose[:1], setpoint)
    begin = _start_state(human.pose[:1], human.velocity[:1], controller.parameters, plant, start)
    loop = _engine(engine)
    if loop is not None:
        series, outcome = loop.run_rows(
            [(human.pose, human.velocity)],
            [0],
            loop.pack_plant(plant, divergence_error_m),
            loop.pack_flags(
                plant,
                quantise_pose=quantise_pose,
                quantise_wheels=quantise_wheels,
                ideal_sensors=ideal_sensors,
                monitor=True,
                repeated_reading_limit=controller.repeated_reading_limit,
            ),
            loop.pack_gains(controller.parameters),
            loop.pack_start(robot_pose, begin),
            tuple(SERIES),
            loop.monitor_arrays(arm),
            parallel=False,
        )
        reason = _compiled_reason(outcome[0], h, gains.limits.min_x_m, divergence_error_m)
        return _result(
            human, gains.controller, robot.controller_rate_hz, n_d, ideal_sensors, reason, series[0]
        )
    drive = begin.drive
    previous_angle = begin.previous_angle
    computed: list[Array] = []
    stop_reason = ""
    done = steps
    # what the drive reports to the controller: a wheel voltage at the battery limit over the
    # last sample (the LESO's anti-windup, mrba_tune.control.controller)
    drive_saturated = False
    stop_x_m: float | None = None  # x_m at the sample the controller stopped
    with np.errstate(all="ignore"):
        for k in range(steps):
            time_s = k * h
            # 1. true relative pose (paper eq. 1)
            human_pose = human.pose[k : k + 1]
            true_pose = relative_pose(human_pose, robot_pose)
            if bool(_diverged(true_pose, setpoint, divergence_error_m)[0]):
                norm = float(np.hypot(*(true_pose[0, :2] - setpoint[0])))
                stop_reason, done = _divergence_reason(norm, divergence_error_m, time_s), k
                stop = controller.last_stop_reason
                if stop is not None:
                    stop_reason = _diverged_while_stopping(
                        stop_reason,
                        stop.kind,
                        stop_x_m or 0.0,
                        gains.limits.min_x_m,
                        stop.sample * h,
                    )
                break
            # 2. the arm: IK -> stops -> quantised encoders -> FK
            reading, at_limit = measure(true_pose, arm, quantised=quantise_pose)
            measured = reading.pose if not ideal_sensors else true_pose
            x_m, y_m = float(measured[0, 0]), float(measured[0, 1])
            # (x_m below min_x_m: the runtime controller stops the base, in a controlled stop)
            # 6. measured wheel speeds from the wheel encoders (known at t_k, used in 3)
            measured_speed = _measured_wheel_speed(
                drive.wheel_angle, previous_angle, plant, quantise_wheels
            )
            # 3. the controller (observer state and command history inside)
            if k == 0:
                controller.initialise(x_m, y_m, begin.d_hat[0], begin.integral[0], begin.command[0])
            estimate = controller.state
            controller.step_pose(
                x_m,
                y_m,
                base_velocity(measured_speed, plant)[0].tolist(),
                drive_saturated=drive_saturated,
            )
            output = controller.last_output
            assert output is not None and estimate is not None  # set by initialise, step_pose
            stop = controller.last_stop_reason
            if stop is not None and stop_x_m is None:
                stop_x_m = x_m
            # 4. computation delay
            computed.append(output.command)
            applied = computed[k - n_d] if k >= n_d else begin.command
            # 5. wheel references; 7.-8. the drive and the wheels over [t_k, t_k+1)
            reference = wheel_references(applied, plant)
            outcome = advance_sample(robot_pose, drive, reference, plant, quantise_wheels)
            row = {
                "time_s": time_s,
                "human_pose_world": human_pose[0],
                "robot_pose_world": robot_pose[0],
                "relative_pose": true_pose[0],
                "measured_pose": np.append(measured[0, :2], reading.pose[0, 2]),
                "arm_residual_m": reading.residual_m[0],
                "travel_limit": at_limit[0],
                "error_m": true_pose[0, :2] - setpoint[0],
                "linear_input": output.linear_input[0],
                "command": output.command[0],
                "command_clipped": output.clipped[0],
                "applied_command": applied[0],
                "wheel_reference_rad_s": reference[0],
                "wheel_speed_rad_s": drive.wheel_speed[0],
                "measured_wheel_speed_rad_s": measured_speed[0],
                "voltage_V": outcome.voltage_V[0],
                "voltage_saturated": outcome.saturated[0],
                "robot_velocity": base_velocity(drive.wheel_speed, plant)[0],
                "x_hat_m": estimate.x_hat[0],
                "d_hat_m_s": estimate.d_hat[0],
                "disturbance_m_s": robot_frame_velocity(
                    human.velocity[k : k + 1], robot_pose[:, 2]
                )[0],
                "protected_distance_active": _flag(output.protected),
                "degraded": _flag(output.degraded),
                "stopping": stop is not None,
            }
            for name, value in row.items():
                record[name][k] = value
            if stop is not None and stop.at_rest:
                # a run the controller stopped ends when the command is at rest
                stop_reason, done = (
                    _controller_stop_reason(
                        stop.kind, stop_x_m or 0.0, gains.limits.min_x_m, stop.sample * h, time_s
                    ),
                    k + 1,
                )
                break
            previous_angle = drive.wheel_angle
            robot_pose, drive = outcome.pose, outcome.state
            drive_saturated = bool(np.any(outcome.saturated[0]))
    stop = controller.last_stop_reason
    if not stop_reason and stop is not None:
        stop_reason = _controller_stop_reason(
            stop.kind, stop_x_m or 0.0, gains.limits.min_x_m, stop.sample * h, None
        )
    return _result(
        human,
        gains.controller,
        robot.controller_rate_hz,
        n_d,
        ideal_sensors,
        stop_reason,
        {name: values[:done] for name, values in record.items()},
    )


def _flags(values: Any, default: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """An optional (B,) boolean output of the controller (``default`` when absent)."""
    return default if values is None else np.asarray(values, dtype=bool)


def _row_mask(mask: NDArray[np.bool_], value: Array) -> NDArray[np.bool_]:
    """The (B, 1) row mask shaped to broadcast against a state field of any rank."""
    return mask.reshape((mask.shape[0],) + (1,) * (np.ndim(value) - 1))


def _flag(values: Any) -> bool:
    """Row 0 of an optional (1,) boolean output of the controller (False when absent)."""
    return bool(values[0]) if values is not None else False


def _result(
    human: _Human,
    controller: str,
    rate_hz: float,
    delay_samples: int,
    ideal_sensors: bool,
    stop_reason: str,
    series: dict[str, Array],
) -> SimulationResult:
    values: dict[str, Any] = {}
    for name, shape in SERIES.items():
        array = series.get(name, np.zeros((0, *shape)))
        values[name] = array.astype(bool) if name in BOOLEAN_SERIES else array
    return SimulationResult(
        trajectory=human.name,
        controller=controller,
        sample_rate_hz=float(rate_hz),
        walking_onset_s=human.walking_onset_s,
        delay_samples=int(delay_samples),
        ideal_sensors=bool(ideal_sensors),
        stable=not stop_reason,
        stop_reason=stop_reason,
        human_path_m=float(human.human_path_m),
        trajectory_duration_s=float((human.pose.shape[0] - 1) / rate_hz),
        **values,
    )


# --------------------------------------------------------------------------------------------
# The batched loop
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BatchSimulationResult:
    """Results of a batch: ``runs[g][t]`` is gain set g on trajectory t."""

    runs: tuple[tuple[SimulationResult, ...], ...]

    @property
    def stable(self) -> NDArray[np.bool_]:
        """(G, T) stability flags."""
        return np.array([[run.stable for run in row] for row in self.runs])

    def to_dict(self) -> dict[str, Any]:
        return {"runs": [[run.to_dict() for run in row] for row in self.runs]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BatchSimulationResult:
        return cls(
            tuple(tuple(SimulationResult.from_dict(run) for run in row) for row in data["runs"])
        )


def simulate_batch(
    trajectories: Sequence[TrajectoryLike],
    model: MotorModel,
    gain_sets: Sequence[GainSet],
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    *,
    ideal_sensors: bool = False,
    quantise_arm: bool | None = None,
    quantise_wheel_encoders: bool | None = None,
    delay_samples: int | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    divergence_error_m: float = DEFAULT_DIVERGENCE_ERROR_M,
    start: str = "rest",
    observer_input: str | None = None,
    record: str | Sequence[str] = "metrics",
    engine: str = "compiled",
    parallel: bool = True,
) -> BatchSimulationResult:
    """Simulate every gain set on every trajectory at once (numpy, vectorised over the pairs).

    Same loop and options as :func:`simulate`; the batch axis has G x T rows (gain-major).
    Trajectories of different length are padded with their last sample and masked: a row stops
    at its trajectory's end or when it goes unstable, and its state is frozen from then on.

    Parameters
    ----------
    record : "metrics", "full" or a sequence of series names
        "metrics" records only the series the metrics need (memory: 17 numbers a row-step);
        "full" records every series of :class:`SimulationResult`; a sequence records those
        series (names of :data:`SERIES`; ``time_s`` is always recorded).
    engine : {"compiled", "reference"}
        As in :func:`simulate`: the compiled loop (default) runs the rows one by one (across
        cores with ``parallel``), the reference loop vectorises over them with numpy.
    parallel : bool
        Compiled engine only: spread the rows over numba's threads (``NUMBA_NUM_THREADS``).

    Returns
    -------
    BatchSimulationResult
    """
    n_traj = len(trajectories)
    rows = [(g, t) for g in range(len(gain_sets)) for t in range(n_traj)]
    results = simulate_pairs(
        trajectories,
        model,
        gain_sets,
        rows,
        robot,
        arm,
        ideal_sensors=ideal_sensors,
        quantise_arm=quantise_arm,
        quantise_wheel_encoders=quantise_wheel_encoders,
        delay_samples=delay_samples,
        substeps=substeps,
        divergence_error_m=divergence_error_m,
        start=start,
        observer_input=observer_input,
        record=record,
        engine=engine,
        parallel=parallel,
    )
    return BatchSimulationResult(
        tuple(tuple(results[g * n_traj : (g + 1) * n_traj]) for g in range(len(gain_sets)))
    )


def simulate_pairs(
    trajectories: Sequence[TrajectoryLike],
    model: MotorModel,
    gain_sets: Sequence[GainSet],
    pairs: Sequence[tuple[int, int]],
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    *,
    ideal_sensors: bool = False,
    quantise_arm: bool | None = None,
    quantise_wheel_encoders: bool | None = None,
    delay_samples: int | None = None,
    substeps: int = DEFAULT_SUBSTEPS,
    divergence_error_m: float = DEFAULT_DIVERGENCE_ERROR_M,
    start: str = "rest",
    observer_input: str | None = None,
    record: str | Sequence[str] = "metrics",
    engine: str = "compiled",
    parallel: bool = True,
) -> list[SimulationResult]:
    """Simulate the chosen (gain set index, trajectory index) ``pairs`` in one batch.

    :func:`simulate_batch` with the rows chosen: e.g. each walk with its own gain set. Returns
    one result a pair, in the order of ``pairs``. ``engine`` and ``parallel`` as in
    :func:`simulate_batch`.
    """
    if isinstance(record, str):
        if record not in ("metrics", "full"):
            raise ConfigError(f"record must be 'metrics' or 'full', found {record!r}")
        names = tuple(SERIES) if record == "full" else METRIC_SERIES
    else:
        unknown = [name for name in record if name not in SERIES]
        if unknown:
            raise ConfigError(
                f"record: unknown series {unknown}{closest_match(unknown[0], SERIES)}"
            )
        names = ("time_s", *(name for name in record if name != "time_s"))
    if not trajectories:
        raise BadInputError("no trajectories given")
    if not pairs:
        raise BadInputError("no gain sets given")
    for g, t in pairs:
        if not (0 <= g < len(gain_sets) and 0 <= t < len(trajectories)):
            raise ConfigError(f"pair ({g}, {t}) names no gain set and trajectory")
    robot = robot if robot is not None else RobotConfig()
    arm = arm if arm is not None else ArmGeometry()
    n_d = robot.delay_samples if delay_samples is None else delay_samples
    _check_setup(
        list(gain_sets), robot, arm, n_d, substeps, divergence_error_m, start, observer_input
    )
    quantise_pose = (not ideal_sensors) if quantise_arm is None else quantise_arm
    quantise_wheels = (
        (not ideal_sensors) if quantise_wheel_encoders is None else quantise_wheel_encoders
    )
    plant = Plant.build(model, robot, arm, delay_samples=n_d, substeps=substeps)
    humans = [_check_trajectory(t, robot.controller_rate_hz) for t in trajectories]
    batch = len(pairs)
    parameters = ControllerParameters.from_gains(
        [gain_sets[g] for g, _ in pairs],
        observer_input=observer_input,
        delay_samples=n_d,
        drive=robot.drive,
    )
    loop = _engine(engine)
    if loop is not None:
        first_pose = np.array([humans[t].pose[0] for _, t in pairs])
        first_velocity = np.array([humans[t].velocity[0] for _, t in pairs])
        robot_pose = initial_robot_pose(first_pose, parameters.setpoint_m)
        begin = _start_state(first_pose, first_velocity, parameters, plant, start)
        rows_series, outcome = loop.run_rows(
            [(human.pose, human.velocity) for human in humans],
            [t for _, t in pairs],
            loop.pack_plant(plant, divergence_error_m),
            loop.pack_flags(
                plant,
                quantise_pose=quantise_pose,
                quantise_wheels=quantise_wheels,
                ideal_sensors=ideal_sensors,
                monitor=False,
                repeated_reading_limit=1,
            ),
            loop.pack_gains(parameters),
            loop.pack_start(robot_pose, begin),
            names,
            loop.monitor_arrays(arm),
            parallel=parallel,
        )
        compiled_results = []
        for row, (g, t) in enumerate(pairs):
            reason = _compiled_reason(
                outcome[row],
                plant.sample_period_s,
                parameters.min_x_m[row],
                divergence_error_m,
            )
            compiled_results.append(
                _result(
                    humans[t],
                    gain_sets[g].controller,
                    robot.controller_rate_hz,
                    n_d,
                    ideal_sensors,
                    reason,
                    rows_series[row],
                )
            )
        return compiled_results
    lengths = np.array([humans[t].pose.shape[0] for _, t in pairs])
    steps = int(lengths.max())
    human_pose = np.zeros((steps, batch, 3))
    human_velocity = np.zeros((steps, batch, 2))
    for row, (_, t) in enumerate(pairs):
        human, n = humans[t], humans[t].pose.shape[0]
        human_pose[:n, row] = human.pose
        human_pose[n:, row] = human.pose[-1]
        human_velocity[:n, row] = human.velocity
    setpoint = parameters.setpoint_m
    h = plant.sample_period_s
    series = {name: np.zeros((steps, batch, *SERIES[name])) for name in names}

    robot_pose = initial_robot_pose(human_pose[0], setpoint)
    begin = _start_state(human_pose[0], human_velocity[0], parameters, plant, start)
    drive = begin.drive
    previous_angle = begin.previous_angle
    state: ControllerState | None = None
    computed: list[Array] = []
    running = np.ones(batch, dtype=bool)
    done = lengths.copy()
    reasons = [""] * batch
    drive_saturated = np.zeros(batch, dtype=bool)  # as in simulate
    # the controlled stop (as the runtime controller's): the rows stopping, the sample and the
    # kind of their stop, the number its reason quotes, and the last command sent
    stopping = np.zeros(batch, dtype=bool)
    began = np.zeros(batch, dtype=np.int64)
    kinds = [""] * batch
    quoted = np.zeros(batch)
    sent = begin.command.copy()
    deceleration = parameters.deceleration
    with np.errstate(all="ignore"):
        for k in range(steps):
            time_s = k * h
            running &= k < lengths
            true_pose = relative_pose(human_pose[k], robot_pose)
            diverged = running & _diverged(true_pose, setpoint, divergence_error_m)
            for row in np.flatnonzero(diverged).tolist():
                norm = float(np.hypot(*(true_pose[row, :2] - setpoint[row])))
                reasons[row] = _diverged_while_stopping(
                    _divergence_reason(norm, divergence_error_m, time_s),
                    kinds[row],
                    quoted[row],
                    parameters.min_x_m[row],
                    began[row] * h,
                )
            reading, at_limit = measure(true_pose, arm, quantised=quantise_pose)
            measured = reading.pose if not ideal_sensors else true_pose
            done[diverged] = k
            running &= ~diverged
            if not running.any():
                break
            # x_m below min_x_m: the runtime controller stops the base (a controlled stop)
            too_close = running & ~stopping & ~(measured[:, 0] >= parameters.min_x_m)
            estimate = (
                state
                if state is not None
                else initial_state(
                    measured[:, :2], parameters, begin.d_hat, begin.integral, begin.command
                )
            )
            measured_speed = _measured_wheel_speed(
                drive.wheel_angle, previous_angle, plant, quantise_wheels
            )
            output = controller_step(
                estimate,
                measured[:, :2],
                parameters,
                base_velocity(measured_speed, plant),
                drive_saturated,
            )
            assert output.clamp_expired is not None
            expired = running & ~stopping & ~too_close & output.clamp_expired
            for row in np.flatnonzero(too_close | expired).tolist():
                kinds[row] = "below_min_x" if too_close[row] else "d_hat_clamped"
                quoted[row] = measured[row, 0]
            new_stops = too_close | expired
            began[new_stops] = k
            stopping |= new_stops
            # a stopping row sends the ramp and keeps its controller state, as the runtime does
            ramp = stop_ramp(sent, deceleration, h)
            command = np.where(stopping[:, None], ramp, output.command)
            sent = np.where(running[:, None], command, sent)
            quiet = np.zeros(batch, dtype=bool)
            protected = np.where(stopping, False, _flags(output.protected, quiet))
            degraded = np.where(stopping, False, _flags(output.degraded, quiet))
            linear_input = np.where(stopping[:, None], 0.0, output.linear_input)
            clipped = np.where(stopping, False, output.clipped)
            computed.append(command)
            applied = computed[k - n_d] if k >= n_d else begin.command
            reference = wheel_references(applied, plant)
            outcome = advance_sample(robot_pose, drive, reference, plant, quantise_wheels)
            values = {
                "time_s": np.full(batch, time_s),
                "human_pose_world": human_pose[k],
                "robot_pose_world": robot_pose,
                "relative_pose": true_pose,
                "measured_pose": np.column_stack([measured[:, :2], reading.pose[:, 2]]),
                "arm_residual_m": reading.residual_m,
                "travel_limit": at_limit,
                "error_m": true_pose[:, :2] - setpoint,
                "linear_input": linear_input,
                "command": command,
                "command_clipped": clipped,
                "applied_command": applied,
                "wheel_reference_rad_s": reference,
                "wheel_speed_rad_s": drive.wheel_speed,
                "measured_wheel_speed_rad_s": measured_speed,
                "voltage_V": outcome.voltage_V,
                "voltage_saturated": outcome.saturated,
                "robot_velocity": base_velocity(drive.wheel_speed, plant),
                "x_hat_m": estimate.x_hat,
                "d_hat_m_s": estimate.d_hat,
                "disturbance_m_s": robot_frame_velocity(human_velocity[k], robot_pose[:, 2]),
                "protected_distance_active": protected,
                "degraded": degraded,
                "stopping": stopping.copy(),
            }
            for name in names:
                series[name][k] = values[name]
            # a run the controller stopped ends when the command is at rest
            rested = running & stopping & np.all(command == 0.0, axis=-1)
            for row in np.flatnonzero(rested).tolist():
                reasons[row] = _controller_stop_reason(
                    kinds[row], quoted[row], parameters.min_x_m[row], began[row] * h, time_s
                )
            done[rested] = k + 1
            running &= ~rested
            # Rows that have stopped keep their (finite) state from here on.
            keep = running[:, None]
            robot_pose = np.where(keep, outcome.pose, robot_pose)
            previous_angle = np.where(keep, drive.wheel_angle, previous_angle)
            drive = outcome.state.where(running, drive)
            drive_saturated = np.any(outcome.saturated, axis=-1)
            advance = keep & ~stopping[:, None]
            state = ControllerState(
                *(
                    np.where(
                        _row_mask(advance, getattr(output.state, f.name)),
                        getattr(output.state, f.name),
                        getattr(estimate, f.name),
                    )
                    for f in fields(ControllerState)
                )
            )
    for row in np.flatnonzero(stopping).tolist():
        if not reasons[row]:  # (the walk ended during the controlled stop)
            reasons[row] = _controller_stop_reason(
                kinds[row], quoted[row], parameters.min_x_m[row], began[row] * h, None
            )
    results = []
    for row, (g, t) in enumerate(pairs):
        n = int(done[row])
        results.append(
            _result(
                humans[t],
                gain_sets[g].controller,
                robot.controller_rate_hz,
                n_d,
                ideal_sensors,
                reasons[row],
                {name: values[:n, row] for name, values in series.items()},
            )
        )
    return results


# --------------------------------------------------------------------------------------------
# A simulation study: the chosen controller, and the other one for comparison (Table 1)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PidBaseline:
    """The PID gains a simulation study compares with, and the walks they were tuned on.

    Built by the caller (:func:`mrba_tune.tuner.pid_baseline.held_out_pid_baseline`, or one
    gain set from a file), so that the runs reported are not the runs the PID was tuned on.

    Attributes
    ----------
    gains : tuple of GainSet
        One PID gain set for every reported walk (in their order), or a single one for all.
    trained_on : tuple of tuple of str
        For each reported walk, the names of the walks its PID was tuned on; empty for gains
        given from a file.
    in_sample : tuple of bool
        For each reported walk, whether it is among the walks its PID was tuned on (then its
        PID numbers are training numbers); empty for gains given from a file.
    source : str
        Where the gains came from, for reports.
    record : dict or None
        The tuning record (grid, notes, per-walk choice) for the metrics file.
    """

    gains: tuple[GainSet, ...]
    trained_on: tuple[tuple[str, ...], ...] = ()
    in_sample: tuple[bool, ...] = ()
    source: str = ""
    record: dict[str, Any] | None = None

    def gains_for(self, walks: int) -> tuple[GainSet, ...]:
        """One gain set a walk, checked against the number of walks reported."""
        if not self.gains:
            raise ConfigError("PID baseline: no gain set")
        if any(g.controller != "pid" for g in self.gains):
            raise ConfigError(f"{self.source or 'PID baseline'}: the gain set is not a PID")
        if len(self.gains) == 1:
            return self.gains * walks
        if len(self.gains) != walks:
            raise ConfigError(
                f"PID baseline: {len(self.gains)} gain sets for {walks} walks; give one a walk "
                "or one for all"
            )
        return self.gains


@dataclass(frozen=True)
class SimulationStudy:
    """Runs of the chosen controller and, optionally, of the comparison controller.

    ``results[i]`` and ``comparison[i]`` are on the same trajectory. ``gains_source`` and
    ``comparison_source`` say where each gain set came from (a file, the paper, the baseline
    procedure); ``baseline`` is the baseline procedure's record when it was run. When the PID
    differs from walk to walk (leave-one-out), ``pid_gains[i]`` is the PID of walk i and
    ``gains`` or ``comparison_gains`` (whichever is the PID) is the first walk's.
    ``pid_tuned_on[i]`` names the walks the PID of walk i was tuned on and ``pid_in_sample[i]``
    says whether walk i is one of them (empty when the PID came from a file or was not run).
    """

    controller: str
    gains: GainSet
    gains_source: str
    results: tuple[SimulationResult, ...]
    comparison_gains: GainSet | None = None
    comparison_source: str = ""
    comparison: tuple[SimulationResult, ...] = ()
    baseline: dict[str, Any] | None = None
    delay_samples: int = 0
    ideal_sensors: bool = False
    battery_voltage_V: float = 24.0
    start: str = "rest"
    observer_input: str = "applied"
    pid_gains: tuple[GainSet, ...] = ()
    pid_tuned_on: tuple[tuple[str, ...], ...] = ()
    pid_in_sample: tuple[bool, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "gains": self.gains.to_dict(),
            "gains_source": self.gains_source,
            "results": [r.to_dict() for r in self.results],
            "comparison_gains": None
            if self.comparison_gains is None
            else self.comparison_gains.to_dict(),
            "comparison_source": self.comparison_source,
            "comparison": [r.to_dict() for r in self.comparison],
            "baseline": self.baseline,
            "delay_samples": self.delay_samples,
            "ideal_sensors": self.ideal_sensors,
            "battery_voltage_V": self.battery_voltage_V,
            "start": self.start,
            "observer_input": self.observer_input,
            "pid_gains": [g.to_dict() for g in self.pid_gains],
            "pid_tuned_on": [list(names) for names in self.pid_tuned_on],
            "pid_in_sample": list(self.pid_in_sample),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimulationStudy:
        other = data.get("comparison_gains")
        return cls(
            controller=str(data["controller"]),
            gains=GainSet.from_dict(data["gains"]),
            gains_source=str(data["gains_source"]),
            results=tuple(SimulationResult.from_dict(r) for r in data["results"]),
            comparison_gains=None if other is None else GainSet.from_dict(other),
            comparison_source=str(data.get("comparison_source", "")),
            comparison=tuple(SimulationResult.from_dict(r) for r in data.get("comparison", [])),
            baseline=data.get("baseline"),
            delay_samples=int(data.get("delay_samples", 0)),
            ideal_sensors=bool(data.get("ideal_sensors", False)),
            battery_voltage_V=float(data.get("battery_voltage_V", 24.0)),
            start=str(data.get("start", "rest")),
            observer_input=str(data.get("observer_input", "applied")),
            pid_gains=tuple(GainSet.from_dict(g) for g in data.get("pid_gains", [])),
            pid_tuned_on=tuple(
                tuple(str(n) for n in names) for names in data.get("pid_tuned_on", [])
            ),
            pid_in_sample=tuple(bool(b) for b in data.get("pid_in_sample", [])),
        )

    def plot(self, ax: Any = None) -> Any:
        """The tracking errors e_x, e_y [cm] over time of every run of the chosen controller.

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw (default: a new figure's).

        Returns
        -------
        matplotlib Axes
            ``ax``.
        """
        from mrba_tune.report.plots import plot_tracking_errors

        return plot_tracking_errors(self.results, ax)


def run_simulation_study(
    trajectories: Sequence[TrajectoryLike],
    model: MotorModel,
    *,
    gains: GainSet | None = None,
    gains_source: str = "",
    controller: str | None = None,
    compare: bool = True,
    pid_baseline: PidBaseline | None = None,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    delay_samples: int | None = None,
    ideal_sensors: bool = False,
    substeps: int = DEFAULT_SUBSTEPS,
    start: str = "rest",
    observer_input: str | None = None,
    progress: Any = None,
    engine: str = "compiled",
) -> SimulationStudy:
    """Simulate every trajectory with the chosen controller (and the other one to compare).

    Gains: ``gains`` if given (its controller must match ``controller`` if both are given);
    otherwise the paper's gains for ``proposed`` and ``pid_baseline`` for ``pid``. With
    ``compare``, the other controller is simulated too: ``pid_baseline`` next to a proposed
    controller, the paper's gains next to a PID. ``pid_baseline`` is needed whenever a PID
    baseline is simulated; build it with
    :func:`mrba_tune.tuner.pid_baseline.held_out_pid_baseline` (tuned on walks that are not
    reported: leave-one-out or a training set) or from a PID gain file. This function never
    tunes.

    ``progress`` (optional) has ``update(n)``: called once the trajectories are done.
    ``engine`` as in :func:`simulate`.
    """
    from mrba_tune.control.gains import paper_gains

    robot = robot if robot is not None else RobotConfig()
    if not trajectories:
        raise BadInputError("no trajectories given")
    if controller is not None and controller not in ("proposed", "pid"):
        raise ConfigError(
            f"controller {controller!r} unknown{closest_match(controller, ('proposed', 'pid'))}; "
            "expected 'proposed' or 'pid'"
        )
    if gains is not None and controller is not None and gains.controller != controller:
        raise ConfigError(
            f"{gains_source or 'gain file'}: gains are for controller '{gains.controller}' but "
            f"'{controller}' was asked for"
        )
    chosen = controller or (gains.controller if gains is not None else "proposed")
    n_d = robot.delay_samples if delay_samples is None else delay_samples
    setpoint = (gains.setpoint_x_m, gains.setpoint_y_m) if gains is not None else (0.5, 0.0)
    need_baseline = (chosen == "pid" and gains is None) or (chosen == "proposed" and compare)
    baseline_gains: tuple[GainSet, ...] = ()
    if need_baseline:
        if pid_baseline is None:
            raise ConfigError(
                "a PID baseline is simulated but none was given: tune it on other walks "
                "(mrba_tune.tuner.pid_baseline.held_out_pid_baseline) or give PID gains"
            )
        baseline_gains = pid_baseline.gains_for(len(trajectories))
    paper = paper_gains(*setpoint)
    baseline_source = pid_baseline.source if pid_baseline is not None else ""
    per_walk_main: tuple[GainSet, ...]
    if gains is None:
        per_walk_main = (paper,) * len(trajectories) if chosen == "proposed" else baseline_gains
        gains_source = "paper gains" if chosen == "proposed" else baseline_source
    else:
        per_walk_main = (gains,) * len(trajectories)
    per_walk_other: tuple[GainSet, ...] = ()
    other_source = ""
    if compare:
        per_walk_other = baseline_gains if chosen == "proposed" else (paper,) * len(trajectories)
        other_source = baseline_source if chosen == "proposed" else "paper gains"
    # One batch for every (gain set, trajectory) pair: the loop is vectorised over the rows.
    distinct: list[GainSet] = []
    pairs: list[tuple[int, int]] = []
    for per_walk in (per_walk_main, per_walk_other):
        for t, gain_set in enumerate(per_walk):
            if gain_set not in distinct:
                distinct.append(gain_set)
            pairs.append((distinct.index(gain_set), t))
    runs = simulate_pairs(
        list(trajectories),
        model,
        distinct,
        pairs,
        robot,
        arm,
        ideal_sensors=ideal_sensors,
        delay_samples=n_d,
        substeps=substeps,
        start=start,
        observer_input=observer_input,
        record="full",
        engine=engine,
    )
    results = runs[: len(trajectories)]
    comparison = runs[len(trajectories) :]
    if progress is not None:
        progress.update(len(trajectories))
    pid_used = baseline_gains if need_baseline else ()
    varies = any(g != pid_used[0] for g in pid_used)
    tuned_on: tuple[tuple[str, ...], ...] = ()
    in_sample: tuple[bool, ...] = ()
    if pid_baseline is not None and need_baseline and pid_baseline.trained_on:
        tuned_on, in_sample = pid_baseline.trained_on, pid_baseline.in_sample
        if len(tuned_on) == 1:
            tuned_on = tuned_on * len(trajectories)
        if len(in_sample) == 1:
            in_sample = in_sample * len(trajectories)
    main = per_walk_main[0]
    return SimulationStudy(
        controller=chosen,
        gains=main,
        gains_source=gains_source,
        results=tuple(results),
        comparison_gains=per_walk_other[0] if per_walk_other else None,
        comparison_source=other_source,
        comparison=tuple(comparison),
        baseline=pid_baseline.record if pid_baseline is not None and need_baseline else None,
        delay_samples=int(n_d),
        ideal_sensors=bool(ideal_sensors),
        battery_voltage_V=float(robot.battery_voltage_V),
        start=start,
        observer_input=observer_input or main.observer_input,
        pid_gains=tuple(pid_used) if varies else (),
        pid_tuned_on=tuned_on,
        pid_in_sample=in_sample,
    )
