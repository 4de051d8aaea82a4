"""The user-following controller: feedback linearisation, the two LESOs, the LQR law with
disturbance feed-forward, and the PID baseline; and the runtime class :class:`Controller`.

Symbols keep the paper's meaning (section 3): e = (x - x_d, y - y_d) the tracking error, v the
input of the linearised axes (x' = v_x + d_x, y' = v_y + d_y), d_hat the LESO estimate of the
human velocity terms d, K = diag(k_x, k_y), beta_1..beta_4 the observer gains.

One controller step, at sample k, on the measured relative pose (x_m, y_m)::

    e     = (x_m - x_d, y_m - y_d)
    v     = -K e - d_hat                              (proposed)
    v     = -(kp e + ki integral(e) + kd de/dt_f)     (PID baseline, no feed-forward)
    u     = (v_r, w_r) = (-v_x - (y_m / x_m) v_y, -v_y / x_m)      (u = M(x)^-1 v)
    u     scaled by s = min(1, v_max / |v_r|, w_max / |w_r|)       (the limits, direction kept)
    LESO  x_hat += h (v_o + d_hat) - l_1 e_obs,  d_hat -= l_2 e_obs,  e_obs = x_hat - x_m,
          then |d_hat| clamped to D_HAT_LIMIT_M_S per axis

with per-step observer gains (l_1, l_2) = (beta_1, beta_2) in the discrete form and
(h beta_1, h beta_2) in the continuous form (forward Euler of the paper's equations read
literally; see :mod:`mrba_tune.gains`). What the observer is fed as v_o is the gain set's
``observer_input``:

- ``applied`` (default): v_o = M(x_m) u[k - n_d], the command after the limits, delayed by the
  computation delay n_d the controller knows (the base is executing u[k - n_d] now). Under
  saturation the LESO then sees what the base was given and cannot wind up;
- ``command``: v_o = v, the unclipped v computed at this step (the paper's eq. 14 read
  literally; it winds up when a limit binds and ignores the delay);
- ``measured``: v_o = M(x_m) (v, w) of the base as measured by the wheel encoders.

Why the limits scale u instead of clipping v_r and w_r separately: M(x) (s u) = s v, so the
linearised axes keep the direction the law asked for; clipping one component alone can reverse
x' (at (0.3, 0.3) m it makes the base drive towards a person already inside the set-point).
The PID derivative is the first-order low-pass (pole exp(-2 pi f_c h), f_c =
derivative_filter_hz) of the backward difference of e; its integrator integrates h e only in
steps where the command was not limited (anti-windup by conditional integration).

Everything here is plain numpy on arrays with a leading batch axis B, so the per-step
simulator, the batched simulator and the robot run the same arithmetic: what is simulated is
what runs. Nothing here imports more than numpy (``design_lqr_gain`` imports python-control
inside the function, for design only).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.arm import ArmGeometry, forward_kinematics
from mrba_tune.errors import BadInputError, ConfigError
from mrba_tune.gains import OBSERVER_FORMS, OBSERVER_INPUTS, GainSet

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CONTROLLERS = ("proposed", "pid")
#: |d_hat| per axis is clamped to this [m/s]: a walking person's pelvis moves well below it, so
#: a larger estimate is wind-up or a fault, never a human velocity to chase.
D_HAT_LIMIT_M_S = 3.0


def design_lqr_gain(q: Sequence[float], r: Sequence[float]) -> Array:
    """K = R^-1 B^T P of the decoupled error dynamics e' = v (A = 0, B = I), via ``control.lqr``.

    Parameters
    ----------
    q, r : length-2 sequences
        Diagonals of Q and R (positive).

    Returns
    -------
    (2, 2) array
        The LQR gain; diagonal with entries sqrt(q_i / r_i).
    """
    import control

    gain, _, _ = control.lqr(np.zeros((2, 2)), np.eye(2), np.diag(q), np.diag(r))
    return np.asarray(gain, dtype=float)


def observer_step_gains(
    beta: Sequence[float], form: str, sample_period_s: float
) -> tuple[Array, Array]:
    """Per-step LESO gains (l_1 per axis, l_2 per axis), each of shape (2,).

    ``beta`` is (beta_1, beta_2, beta_3, beta_4): beta_1, beta_2 on x and beta_3, beta_4 on y.
    """
    if form not in OBSERVER_FORMS:
        raise ConfigError(f"observer form {form!r} unknown; expected one of {OBSERVER_FORMS}")
    scale = 1.0 if form == "discrete" else sample_period_s
    b = np.asarray(beta, dtype=float)
    return scale * np.array([b[0], b[2]]), scale * np.array([b[1], b[3]])


@dataclass(frozen=True)
class ControllerParameters:
    """Gains of B controllers stacked along a leading batch axis (arrays of shape (B, ...)).

    Built from gain sets with :meth:`from_gains`. Proposed and PID controllers may be mixed in one
    batch; ``is_pid`` selects the law row by row.
    """

    sample_period_s: float
    is_pid: BoolArray  # (B,)
    setpoint_m: Array  # (B, 2) (x_d, y_d)
    k: Array  # (B, 2) (k_x, k_y)
    observer_position_gain: Array  # (B, 2) per-step l_1 (x, y)
    observer_disturbance_gain: Array  # (B, 2) per-step l_2 (x, y)
    kp: Array  # (B, 2)
    ki: Array  # (B, 2)
    kd: Array  # (B, 2)
    derivative_memory: Array  # (B, 1) exp(-2 pi f_c h) of the derivative filter
    max_linear_speed_m_s: Array  # (B,)
    max_angular_speed_rad_s: Array  # (B,)
    min_x_m: Array  # (B,)
    observer_input: NDArray[np.int64]  # (B,) index into OBSERVER_INPUTS
    delay_samples: int = 0  # n_d the 'applied' observer input is delayed by

    @property
    def batch_size(self) -> int:
        return int(self.is_pid.shape[0])

    @classmethod
    def from_gains(
        cls,
        gain_sets: Sequence[GainSet],
        *,
        observer_input: str | None = None,
        delay_samples: int | None = None,
    ) -> ControllerParameters:
        """Stack gain sets (all at the same sample rate and delay) into batch parameters.

        ``observer_input`` and ``delay_samples`` override the gain sets' own (a study of the
        variants, or a simulation with another delay than the one the gains were made for).
        """
        if not gain_sets:
            raise ConfigError("no gain sets given")
        rates = {float(g.sample_rate_hz) for g in gain_sets}
        if len(rates) != 1:
            raise ConfigError(f"gain sets have different sample rates {sorted(rates)}; use one")
        rate = rates.pop()
        if not (math.isfinite(rate) and rate > 0):
            raise ConfigError(f"gain set sample_rate_hz must be > 0, found {rate}")
        if observer_input is not None and observer_input not in OBSERVER_INPUTS:
            raise ConfigError(
                f"observer input {observer_input!r} unknown; expected one of "
                f"{list(OBSERVER_INPUTS)}"
            )
        delays = {int(g.delay_samples) for g in gain_sets} if delay_samples is None else set()
        if len(delays) > 1:
            raise ConfigError(f"gain sets are for different delays {sorted(delays)}; use one")
        n_d = int(delay_samples) if delay_samples is not None else delays.pop()
        if n_d < 0:
            raise ConfigError(f"delay_samples must be >= 0, found {n_d}")
        inputs = []
        for g in gain_sets:
            chosen = observer_input or g.observer_input
            if chosen not in OBSERVER_INPUTS:
                raise ConfigError(
                    f"observer input {chosen!r} unknown; expected one of {list(OBSERVER_INPUTS)}"
                )
            inputs.append(OBSERVER_INPUTS.index(chosen))
        h = 1.0 / rate
        rows = [_parameter_row(g, h) for g in gain_sets]

        def stack(i: int) -> Array:
            return np.array([row[i] for row in rows], dtype=float)

        return cls(
            sample_period_s=h,
            is_pid=np.array([g.controller == "pid" for g in gain_sets]),
            setpoint_m=stack(0),
            k=stack(1),
            observer_position_gain=stack(2),
            observer_disturbance_gain=stack(3),
            kp=stack(4),
            ki=stack(5),
            kd=stack(6),
            derivative_memory=stack(7)[:, None],
            max_linear_speed_m_s=stack(8),
            max_angular_speed_rad_s=stack(9),
            min_x_m=stack(10),
            observer_input=np.array(inputs, dtype=np.int64),
            delay_samples=n_d,
        )


def _parameter_row(gains: GainSet, h: float) -> tuple[object, ...]:
    if gains.controller not in CONTROLLERS:
        raise ConfigError(
            f"controller {gains.controller!r} unknown; expected one of {list(CONTROLLERS)}"
        )
    l1, l2 = observer_step_gains(gains.beta, gains.observer_form, h)
    if gains.controller == "pid":
        if gains.pid is None:
            raise ConfigError("controller 'pid' needs PID gains (section 'pid')")
        kp, ki, kd = gains.pid.kp, gains.pid.ki, gains.pid.kd
        cutoff = gains.pid.derivative_filter_hz
        if not (math.isfinite(cutoff) and cutoff > 0):
            raise ConfigError(f"pid.derivative_filter_hz must be > 0, found {cutoff}")
        memory = math.exp(-2.0 * math.pi * cutoff * h)
    else:
        kp = ki = kd = (0.0, 0.0)
        memory = 0.0
    limits = gains.limits
    values: list[Any] = [
        (gains.setpoint_x_m, gains.setpoint_y_m),
        gains.k,
        tuple(l1),
        tuple(l2),
        kp,
        ki,
        kd,
        memory,
        limits.max_linear_speed_m_s,
        limits.max_angular_speed_rad_s,
        limits.min_x_m,
    ]
    if not np.all(np.isfinite(np.hstack([np.ravel(np.asarray(v, dtype=float)) for v in values]))):
        raise ConfigError("gain set has a non-finite value")
    if limits.min_x_m <= 0 or limits.max_linear_speed_m_s <= 0:
        raise ConfigError("gain set limits: min_x_m and max_linear_speed_m_s must be > 0")
    if limits.max_angular_speed_rad_s <= 0:
        raise ConfigError("gain set limits: max_angular_speed_rad_s must be > 0")
    return tuple(values)


@dataclass(frozen=True)
class ControllerState:
    """Internal state of B controllers, arrays of shape (B, 2) (x, y axes)."""

    x_hat: Array  # LESO estimate of the relative position [m]
    d_hat: Array  # LESO estimate of the human velocity terms [m/s]
    integral: Array  # PID integral of e [m s]
    derivative: Array  # PID filtered de/dt [m/s]
    previous_error: Array  # e of the previous step [m]
    # (B, n_d, 2) the last n_d commands (v_r, w_r) sent, oldest first: what the base executes
    # now is the oldest (the 'applied' observer input).
    command_history: Array


@dataclass(frozen=True)
class ControllerOutput:
    """One step of B controllers.

    ``command`` (B, 2) is (v_r [m/s], w_r [rad/s]) after the limits; ``linear_input`` (B, 2) the
    v of the linearised axes; ``clipped`` (B,) true where a limit was active; ``refused`` (B,)
    true where x_m < min_x_m (the command is then zero).
    """

    state: ControllerState
    command: Array
    linear_input: Array
    clipped: BoolArray
    refused: BoolArray
    observer_input: Array  # (B, 2) the v_o the LESO was fed
    d_hat_clamped: BoolArray  # (B,) the d_hat clamp was active


def initial_state(
    measured_m: Array,
    parameters: ControllerParameters,
    d_hat: Array | None = None,
    integral: Array | None = None,
    command: Array | None = None,
) -> ControllerState:
    """Observer at the measured position (B, 2); d_hat and the PID integral at 0 unless given
    (B, 2 each, e.g. to start while the user already walks); the PID derivative at 0; the
    command history full of ``command`` (B, 2; default zero: the base at rest)."""
    position = np.asarray(measured_m, dtype=float)
    zeros = np.zeros_like(position)
    held = zeros if command is None else np.asarray(command, dtype=float)
    return ControllerState(
        x_hat=position.copy(),
        d_hat=zeros.copy() if d_hat is None else np.asarray(d_hat, dtype=float).copy(),
        integral=zeros.copy() if integral is None else np.asarray(integral, dtype=float).copy(),
        derivative=zeros.copy(),
        previous_error=position - parameters.setpoint_m,
        command_history=np.repeat(held[:, None, :], parameters.delay_samples, axis=1),
    )


def linearising_command(linear_input: Array, x_m: Array, y_m: Array) -> Array:
    """u = M(x)^-1 v: (v_r, w_r) = (-v_x - (y/x) v_y, -v_y / x), shapes (B, 2), (B,), (B,)."""
    v_x, v_y = linear_input[:, 0], linear_input[:, 1]
    return np.stack([-v_x - (y_m / x_m) * v_y, -v_y / x_m], axis=-1)


def observer_update(
    x_hat: Array,
    d_hat: Array,
    measured_m: Array,
    linear_input: Array,
    position_gain: Array,
    disturbance_gain: Array,
    sample_period_s: float,
) -> tuple[Array, Array]:
    """One LESO step on both axes: returns (x_hat, d_hat) at the next sample, shapes (B, 2)."""
    error = x_hat - measured_m
    return (
        x_hat + sample_period_s * (linear_input + d_hat) - position_gain * error,
        d_hat - disturbance_gain * error,
    )


def limit_command(
    command: Array, max_linear_speed_m_s: Array, max_angular_speed_rad_s: Array
) -> tuple[Array, BoolArray]:
    """Scale (v_r, w_r) of shape (B, 2) into the limits, both by one factor
    s = min(1, v_max / |v_r|, w_max / |w_r|), so M(x) u keeps its direction (module docstring).
    Also return where a limit was active (B,)."""
    limit = np.stack([max_linear_speed_m_s, max_angular_speed_rad_s], axis=-1)
    magnitude = np.abs(command)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ratios = np.where(magnitude > limit, limit / magnitude, 1.0)
    scale = np.min(ratios, axis=-1)
    return command * scale[:, None], np.asarray(scale < 1.0)


def observer_input_from_base_velocity(base_velocity: Array, x_m: Array, y_m: Array) -> Array:
    """v = M(x) u of a measured base velocity u = (v [m/s], w [rad/s]) (B, 2): the linearised
    input the base actually applied, v = (-v + y w, -x w)."""
    v, w = base_velocity[:, 0], base_velocity[:, 1]
    return np.stack([-v + y_m * w, -x_m * w], axis=-1)


def controller_step(
    state: ControllerState,
    measured_m: Array,
    parameters: ControllerParameters,
    base_velocity: Array | None = None,
) -> ControllerOutput:
    """One sample of B controllers on the measured relative position ``measured_m`` (B, 2).

    ``base_velocity`` (B, 2), the base's (v [m/s], w [rad/s]) from its wheel encoders, is
    needed by rows whose observer input is ``measured``. Rows whose x_m is below ``min_x_m``
    (or not finite) are refused: zero command, state kept (the zero command enters the
    history: it is what the base is given).
    """
    h = parameters.sample_period_s
    x_m, y_m = measured_m[:, 0], measured_m[:, 1]
    refused = ~(x_m >= parameters.min_x_m) | ~np.isfinite(y_m)
    safe = np.where(refused[:, None], parameters.setpoint_m, measured_m)
    error = safe - parameters.setpoint_m
    derivative = (
        parameters.derivative_memory * state.derivative
        + (1.0 - parameters.derivative_memory) * (error - state.previous_error) / h
    )
    proposed = -parameters.k * error - state.d_hat
    pid = -(parameters.kp * error + parameters.ki * state.integral + parameters.kd * derivative)
    linear_input = np.where(parameters.is_pid[:, None], pid, proposed)
    raw = linearising_command(linear_input, safe[:, 0], safe[:, 1])
    command, clipped = limit_command(
        raw, parameters.max_linear_speed_m_s, parameters.max_angular_speed_rad_s
    )
    command = np.where(refused[:, None], 0.0, command)
    mode = parameters.observer_input
    executing = state.command_history[:, 0] if parameters.delay_samples > 0 else command
    observer_input = np.where(
        (mode == 1)[:, None],
        linear_input,
        observer_input_from_base_velocity(executing, safe[:, 0], safe[:, 1]),
    )
    if np.any(mode == 2):
        if base_velocity is None:
            raise ConfigError("observer input 'measured' needs the measured base velocity")
        observer_input = np.where(
            (mode == 2)[:, None],
            observer_input_from_base_velocity(base_velocity, safe[:, 0], safe[:, 1]),
            observer_input,
        )
    x_hat, d_hat = observer_update(
        state.x_hat,
        state.d_hat,
        safe,
        observer_input,
        parameters.observer_position_gain,
        parameters.observer_disturbance_gain,
        h,
    )
    bounded = np.clip(d_hat, -D_HAT_LIMIT_M_S, D_HAT_LIMIT_M_S)
    d_hat_clamped = np.any(bounded != d_hat, axis=-1)
    integral = np.where(clipped[:, None], state.integral, state.integral + h * error)
    keep = refused[:, None]
    history = (
        np.concatenate([state.command_history[:, 1:], command[:, None, :]], axis=1)
        if parameters.delay_samples > 0
        else state.command_history
    )
    next_state = ControllerState(
        x_hat=np.where(keep, state.x_hat, x_hat),
        d_hat=np.where(keep, state.d_hat, bounded),
        integral=np.where(keep, state.integral, integral),
        derivative=np.where(keep, state.derivative, derivative),
        previous_error=np.where(keep, state.previous_error, error),
        command_history=history,
    )
    return ControllerOutput(
        next_state,
        command,
        linear_input,
        clipped & ~refused,
        refused,
        observer_input,
        d_hat_clamped & ~refused,
    )


class Controller:
    """The runtime controller the robot runs: one gain set, stepped once a sample.

    Examples
    --------
    >>> from mrba_tune.gains import paper_gains
    >>> controller = Controller.from_gains(paper_gains())
    >>> v_r, w_r = controller.step((0.52, 0.0))
    >>> round(v_r, 4), round(w_r, 4)
    (0.2828, 0.0)
    """

    def __init__(
        self,
        gains: GainSet,
        arm: ArmGeometry | None = None,
        *,
        observer_input: str | None = None,
        delay_samples: int | None = None,
    ) -> None:
        self.gains = gains
        self.arm = arm if arm is not None else ArmGeometry()
        self.parameters = ControllerParameters.from_gains(
            [gains], observer_input=observer_input, delay_samples=delay_samples
        )
        self.state: ControllerState | None = None
        self.last_output: ControllerOutput | None = None

    @classmethod
    def from_gains(cls, gains: GainSet, arm: ArmGeometry | None = None) -> Controller:
        """A controller for ``gains`` (validated); the observer starts at the first reading."""
        return cls(gains, arm)

    @classmethod
    def from_gain_file(
        cls, path: str | os.PathLike[str], arm: ArmGeometry | None = None
    ) -> Controller:
        """Load and validate a gain file (schema, ranges, checksum), then build the controller."""
        from mrba_tune.gains import load_gains

        return cls(load_gains(path), arm)

    @property
    def sample_period_s(self) -> float:
        return self.parameters.sample_period_s

    def reset(self) -> None:
        """Forget the observer and PID state; the next reading re-initialises them."""
        self.state = None
        self.last_output = None

    def initialise(
        self,
        x_m: float,
        y_m: float,
        d_hat_m_s: Sequence[float] = (0.0, 0.0),
        integral_m_s: Sequence[float] = (0.0, 0.0),
        command: Sequence[float] = (0.0, 0.0),
    ) -> None:
        """Start the observer at (x_m, y_m) with the given d_hat and PID integral.

        Without this call the first :meth:`step` starts with d_hat = 0 and the integral at 0.
        """
        values = np.array([x_m, y_m, *d_hat_m_s, *integral_m_s, *command], dtype=float)
        if values.shape != (8,) or not np.all(np.isfinite(values)):
            raise BadInputError(f"controller initial state must be 8 finite numbers: {values}")
        self.state = initial_state(
            values[None, :2],
            self.parameters,
            values[None, 2:4],
            values[None, 4:6],
            values[None, 6:8],
        )
        self.last_output = None

    def step(self, reading: Sequence[float] | Array) -> tuple[float, float]:
        """One sample: four arm encoders (d_L, d_R, theta_L, theta_R) or a pose (x_m, y_m) in,
        (v_r [m/s], w_r [rad/s]) out.

        Raises
        ------
        BadInputError
            If the reading has the wrong length, is not finite, the arm encoders are
            inconsistent (faulty sensor), or x_m is below ``limits.min_x_m``: the base must stop.
        """
        values = np.asarray(reading, dtype=float).reshape(-1)
        if values.shape == (4,):
            return self.step_encoders(values)
        if values.shape == (2,):
            return self.step_pose(float(values[0]), float(values[1]))
        raise BadInputError(
            f"controller reading must be 4 arm encoders or (x_m, y_m); found {values.shape[0]} "
            "values"
        )

    def step_encoders(self, encoders: Sequence[float] | Array) -> tuple[float, float]:
        """One sample from the four arm encoders (d_L, d_R, theta_L, theta_R) [m, m, rad, rad]."""
        values = np.asarray(encoders, dtype=float).reshape(4)
        if not np.all(np.isfinite(values)):
            raise BadInputError(f"arm encoder reading is not finite: {values.tolist()}")
        reading = forward_kinematics(values, self.arm)
        if bool(reading.faulty):
            raise BadInputError(
                f"arm encoders inconsistent: residual {float(reading.residual_m):.4f} m exceeds "
                f"{self.arm.residual_threshold_m} m (faulty sensor?); stop the base"
            )
        return self.step_pose(float(reading.pose[0]), float(reading.pose[1]))

    def step_pose(
        self, x_m: float, y_m: float, base_velocity: Sequence[float] | None = None
    ) -> tuple[float, float]:
        """One sample from the measured relative position (x_m, y_m) [m].

        ``base_velocity`` (v [m/s], w [rad/s]) measured by the wheel encoders, if given, is
        what the observer is fed instead of the computed command (see :func:`controller_step`).
        """
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise BadInputError(f"measured position ({x_m}, {y_m}) is not finite")
        min_x = self.gains.limits.min_x_m
        if x_m < min_x:
            raise BadInputError(
                f"measured x = {x_m:.3f} m is below min_x_m = {min_x} m: feedback linearisation "
                "is not safe this close; stop the base"
            )
        measured = np.array([[x_m, y_m]])
        velocity = None
        if base_velocity is not None:
            velocity = np.asarray(base_velocity, dtype=float).reshape(1, 2)
            if not np.all(np.isfinite(velocity)):
                raise BadInputError(f"base velocity {velocity[0].tolist()} is not finite")
        state = self.state if self.state is not None else initial_state(measured, self.parameters)
        output = controller_step(state, measured, self.parameters, velocity)
        self.state = output.state
        self.last_output = output
        return float(output.command[0, 0]), float(output.command[0, 1])
