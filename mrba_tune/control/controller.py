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
    v_r   <- min(v_r, 0)  while |p_m| < min_distance_m                (the protected distance)
    u     scaled by s = min(1, f v_max / |v_r|, f w_max / |w_r|)   (the limits, direction kept;
          f = DEGRADED_SPEED_FACTOR while d_hat sits at its clamp, else 1)
    LESO  x_hat += h (v_o + d_hat) - l_1 e_obs,  d_hat -= l_2 e_obs,  e_obs = x_hat - x_m,
          then |d_hat| clamped to D_HAT_LIMIT_M_S per axis

with per-step observer gains (l_1, l_2) = (beta_1, beta_2) in the discrete form and
(h beta_1, h beta_2) in the continuous form (forward Euler of the paper's equations read
literally; see :mod:`mrba_tune.control.gains`). What the observer is fed as v_o is the gain set's
``observer_input``:

- ``applied``: v_o = M(x_m) u[k - n_d], the command after the limits, delayed by the
  computation delay n_d the controller knows (the base is executing u[k - n_d] now). It shows
  the speed limits but not the drive: on a lagging drive, or one whose voltage sits at the
  battery limit, the base has not done what it was given, the difference lands in d_hat and
  the feed-forward fights it (it winds up through the voltage limit);
- ``command``: v_o = v, the unclipped v computed at this step (the paper's eq. 14 read
  literally; blind to the speed limits, the drive and the delay);
- ``measured``: v_o = M(x_m) (v, w) of the base as measured by the wheel encoders over the
  last sample (what the base did; needs the base velocity every sample);
- ``predicted``: v_o = M(x_m) p, with p the mean base velocity over the sample that a model of
  the drive predicts for the commands actually sent: a first-order lag at the drive's speed-loop
  bandwidth w_b (the gain file's ``actuator.drive``), exact for the held command,
  p+ = u + a (p - u), mean = u + c (p - u), a = exp(-w_b h), c = (1 - a) / (w_b h)
  (:func:`predicted_base_velocity`; the ideal drive gives ``applied``).

Anti-windup (``observer.anti_windup: conditional``): conditional integration, the classic cure
for integrator windup (K. J. Astrom and L. Rundqwist, "Integrator windup and how to avoid
it", American Control Conference 1989; Astrom and Hagglund, *Advanced PID Control*, ISA 2006,
section 3.5), applied to the LESO's integrating state d_hat: on a sample where a limit binds
that the observer input does not show, d_hat is held (x_hat still moves). ``command`` does not
show the speed limits; ``applied``, ``command`` and ``predicted`` do not show the drive's
voltage limit, which the drive reports (``drive_saturated``); ``measured`` shows both, so it
never holds. ``none`` integrates always (the paper).

Why the limits scale u instead of clipping v_r and w_r separately: M(x) (s u) = s v, so the
linearised axes keep the direction the law asked for; clipping one component alone can reverse
x' (at (0.3, 0.3) m it makes the base drive towards a person already inside the set-point).
The PID derivative is the first-order low-pass (pole exp(-2 pi f_c h), f_c =
derivative_filter_hz) of the backward difference of e; its integrator integrates h e only in
steps where the command was not limited (anti-windup by conditional integration).

The protected distance (``limits.min_distance_m``, a safety filter after the law and before
the limits). With the person ahead of the base (x > 0; the controller refuses x < min_x_m > 0)
the base's own motion changes the distance |p| = sqrt(x^2 + y^2) at
d|p|/dt = -v_r x / |p|, whatever w_r: w_r only rotates the frame about the base, which leaves
|p| unchanged. The person's own motion adds (p . d) / |p|, which the base cannot change. The
filter keeps the base's own contribution non-negative while |p_m| < min_distance_m: the
barrier condition of a control barrier function on h(p) = |p| - r_min is
dh/dt >= -alpha(h), and we take the strictest member of the family for the base's part
(alpha = 0 inside the protected distance: the base never reduces the distance there), i.e.
v_r x <= 0. The smallest change to (v_r, w_r) in the Euclidean norm that satisfies it is the
projection onto that half-space: v_r <- min(v_r, 0), w_r unchanged (a constraint on v_r alone,
so no weighting between the axes is involved). It deliberately does not use d_hat to permit
closing (a person walking away would let the base close while still keeping the distance):
next to the person an estimate that may be wound up is not trusted. The limits' common scaling
afterwards multiplies v_r by s > 0, so v_r <= 0 survives it. ``ControllerOutput.protected``
says where the filter changed the command (the simulators record it as
``protected_distance_active`` and the metrics report the fraction of samples per run).

Degrade before stopping. When an update would take |d_hat| beyond its clamp
(:data:`D_HAT_LIMIT_M_S`) on an axis, d_hat is held at the clamp there (no further
integration in that direction) and the controller keeps following with the clamped estimate
and its speed limits scaled by :data:`DEGRADED_SPEED_FACTOR` (``ControllerState.clamp_samples``
counts the consecutive samples at the clamp; the next sample's limits are scaled while it is
positive). Only if the clamp persists for :data:`CLAMP_PERSISTENCE_S` does the runtime
controller latch the stop ``d_hat_clamped`` (``ControllerOutput.clamp_expired``); leaving the
clamp (an update that stays within it) restores the limits at once.

The controlled stop (:class:`Controller`; the simulators model the same ramp,
:func:`stop_ramp`): on a latched stop the command does not step to zero. Each of v_r and w_r
decreases in magnitude by ``a_max h`` per sample (``limits.max_linear_deceleration_m_s2`` and
``limits.max_angular_deceleration_rad_s2``), never changing sign, from the last command sent;
from |u_0| it is at rest after ceil(|u_0| / (a_max h)) samples (within |u_0| / a_max + h), then
holds zero until :meth:`Controller.reset`. :class:`StopReason` records when the stop began and
when the command was at rest. Stop category 1 of IEC 60204-1 (a controlled stop, then power
removed) as ISO 13482 asks of personal-care robots.

Everything here is plain numpy on arrays with a leading batch axis B, so the per-step
simulator, the batched simulator and the robot run the same arithmetic: what is simulated is
what runs. Nothing here imports more than numpy (``design_lqr_gain`` imports python-control
inside the function, for design only).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.control.gains import OBSERVER_INPUTS, GainSet
from mrba_tune.control.kinds import ANTI_WINDUP_MODES, OBSERVER_FORMS, controller_kind
from mrba_tune.control.kinds import CONTROLLERS as CONTROLLERS
from mrba_tune.errors import BadInputError, ConfigError
from mrba_tune.plant.arm import ArmGeometry, forward_kinematics, inverse_kinematics
from mrba_tune.plant.drive import DriveModel, prediction_lag

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: |d_hat| per axis is clamped to this [m/s]: a walking person's pelvis moves well below it, so
#: a larger estimate is wind-up or a fault, never a human velocity to chase.
D_HAT_LIMIT_M_S = 3.0
#: While d_hat sits at its clamp the speed limits are scaled by this factor (the degraded mode,
#: module docstring): a clamped estimate is not a measurement, so the base follows it slower.
#: One half is the factor a wheelchair's "reduced speed" mode typically applies; it halves the
#: kinetic energy the controlled stop must remove to a quarter if the clamp persists.
DEGRADED_SPEED_FACTOR = 0.5
#: d_hat may sit at its clamp this long [s] before the stop is latched (100 samples at 200 Hz).
#: Why 0.5 s: one step of a walking person (a stride of about 1 s at 1 Hz, two steps) is where a
#: transient wind-up (a heel strike, a turn, the start of a walk) comes and goes; a clamp that
#: outlasts a whole step is not gait. Meanwhile the degraded limits hold the base to 1 m/s
#: (half the default 2 m/s, about a person's walking speed), and the controlled stop that
#: follows takes at most 1 s from there at the default 1 m/s^2.
CLAMP_PERSISTENCE_S = 0.5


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
    # The drive model of the 'predicted' input: the base velocity follows the executed command
    # through a first-order lag at the drive's bandwidth w_b: memory a = exp(-w_b h), and the
    # mean over a sample of the lag's response to a held input, c = (1 - a) / (w_b h). (B,) each;
    # 0 and 0 for the ideal drive (the base does what it is told: 'predicted' = 'applied').
    prediction_memory: Array | None = None
    prediction_mean: Array | None = None
    # (B,) conditional integration of d_hat (anti-windup, module docstring); None: all off.
    anti_windup: BoolArray | None = None
    # (B,) the protected distance |p| [m] (module docstring); None: no protected distance.
    min_distance_m: Array | None = None
    # (B, 2) the controlled stop's decelerations (linear [m/s^2], angular [rad/s^2]); None: the
    # gain file defaults.
    max_deceleration: Array | None = None

    @property
    def batch_size(self) -> int:
        return int(self.is_pid.shape[0])

    @property
    def clamp_persistence_samples(self) -> int:
        """Samples d_hat may sit at its clamp before the stop: ceil(CLAMP_PERSISTENCE_S / h)."""
        return max(1, math.ceil(CLAMP_PERSISTENCE_S / self.sample_period_s - 1e-9))

    @property
    def deceleration(self) -> Array:
        """(B, 2) decelerations of the controlled stop (the defaults when not given)."""
        if self.max_deceleration is not None:
            return self.max_deceleration
        from mrba_tune.control.gains import (
            DEFAULT_ANGULAR_DECELERATION_RAD_S2,
            DEFAULT_LINEAR_DECELERATION_M_S2,
        )

        row = [DEFAULT_LINEAR_DECELERATION_M_S2, DEFAULT_ANGULAR_DECELERATION_RAD_S2]
        return np.tile(np.array(row, dtype=float), (self.batch_size, 1))

    @classmethod
    def from_gains(
        cls,
        gain_sets: Sequence[GainSet],
        *,
        observer_input: str | None = None,
        delay_samples: int | None = None,
        drive: DriveModel | None = None,
        anti_windup: str | None = None,
    ) -> ControllerParameters:
        """Stack gain sets (all at the same sample rate and delay) into batch parameters.

        ``observer_input``, ``delay_samples`` and ``anti_windup`` override the gain sets' own (a
        study of the variants, or a simulation with another delay than the one the gains were
        made for). ``drive`` is the drive model the ``predicted`` observer input uses when a
        gain set records none (a gain file's ``actuator.drive`` wins: the controller predicts
        with the drive it was designed for, whatever the simulated plant is).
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
        if anti_windup is not None and anti_windup not in ANTI_WINDUP_MODES:
            raise ConfigError(
                f"anti-windup {anti_windup!r} unknown; expected one of {list(ANTI_WINDUP_MODES)}"
            )
        h = 1.0 / rate
        rows = [_parameter_row(g, h) for g in gain_sets]
        lags = [prediction_lag(g.drive if g.drive is not None else drive, h) for g in gain_sets]

        def stack(i: int) -> Array:
            return np.array([row[i] for row in rows], dtype=float)

        return cls(
            sample_period_s=h,
            # the PID law row by row: the kinds without the LESO (mrba_tune.control.kinds)
            is_pid=np.array([not controller_kind(g.controller).uses_observer for g in gain_sets]),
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
            prediction_memory=np.array([lag[0] for lag in lags], dtype=float),
            prediction_mean=np.array([lag[1] for lag in lags], dtype=float),
            anti_windup=np.array(
                [(anti_windup or g.anti_windup) == "conditional" for g in gain_sets], dtype=bool
            ),
            min_distance_m=stack(11),
            max_deceleration=np.column_stack([stack(12), stack(13)]),
        )


def _parameter_row(gains: GainSet, h: float) -> tuple[object, ...]:
    kind = controller_kind(gains.controller, "gain set")
    l1, l2 = observer_step_gains(gains.beta, gains.observer_form, h)
    if not kind.uses_observer:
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
        limits.min_distance_m if limits.min_distance_m is not None else 0.0,
        limits.max_linear_deceleration_m_s2,
        limits.max_angular_deceleration_rad_s2,
    ]
    if not np.all(np.isfinite(np.hstack([np.ravel(np.asarray(v, dtype=float)) for v in values]))):
        raise ConfigError("gain set has a non-finite value")
    if limits.min_x_m <= 0 or limits.max_linear_speed_m_s <= 0:
        raise ConfigError("gain set limits: min_x_m and max_linear_speed_m_s must be > 0")
    if limits.max_angular_speed_rad_s <= 0:
        raise ConfigError("gain set limits: max_angular_speed_rad_s must be > 0")
    if limits.max_linear_deceleration_m_s2 <= 0 or limits.max_angular_deceleration_rad_s2 <= 0:
        raise ConfigError(
            "gain set limits: max_linear_deceleration_m_s2 and max_angular_deceleration_rad_s2 "
            "must be > 0"
        )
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
    # (B, 2) the drive model's base velocity (v [m/s], w [rad/s]) at this sample ('predicted').
    predicted_velocity: Array | None = None
    # (B,) consecutive samples whose d_hat update ended at the clamp (the degraded mode while
    # positive; the stop once it reaches clamp_persistence_samples). None: 0.
    clamp_samples: NDArray[np.int64] | None = None


@dataclass(frozen=True)
class ControllerOutput:
    """One step of B controllers.

    ``command`` (B, 2) is (v_r [m/s], w_r [rad/s]) after the limits; ``linear_input`` (B, 2) the
    v of the linearised axes; ``clipped`` (B,) true where a limit was active; ``refused`` (B,)
    true where x_m < min_x_m (the command is then zero). ``protected`` (B,): the protected
    distance filter changed v_r; ``degraded`` (B,): the speed limits were scaled by
    :data:`DEGRADED_SPEED_FACTOR` (d_hat at its clamp); ``clamp_expired`` (B,): d_hat has sat
    at its clamp for :data:`CLAMP_PERSISTENCE_S` (the runtime controller stops there).
    """

    state: ControllerState
    command: Array
    linear_input: Array
    clipped: BoolArray
    refused: BoolArray
    observer_input: Array  # (B, 2) the v_o the LESO was fed
    d_hat_clamped: BoolArray  # (B,) the d_hat clamp was active
    protected: BoolArray | None = None
    degraded: BoolArray | None = None
    clamp_expired: BoolArray | None = None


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
        predicted_velocity=held.copy(),
        clamp_samples=np.zeros(position.shape[0], dtype=np.int64),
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


def protect_distance(
    command: Array, measured_m: Array, min_distance_m: Array | None
) -> tuple[Array, BoolArray]:
    """The protected-distance filter (module docstring): v_r <- min(v_r, 0) where the person,
    ahead (x > 0), is closer than ``min_distance_m`` (|p| < r_min); w_r unchanged.

    ``command`` (B, 2) is (v_r, w_r), ``measured_m`` (B, 2) the measured (x, y). Returns the
    filtered command and where it changed v_r (B,).
    """
    if min_distance_m is None:
        return command, np.zeros(command.shape[0], dtype=bool)
    x_m, y_m = measured_m[:, 0], measured_m[:, 1]
    inside = (x_m > 0.0) & (np.hypot(x_m, y_m) < min_distance_m)
    acted = inside & (command[:, 0] > 0.0)
    linear = np.where(acted, 0.0, command[:, 0])
    return np.stack([linear, command[:, 1]], axis=-1), np.asarray(acted)


def stop_ramp(command: Array, deceleration: Array, sample_period_s: float) -> Array:
    """The next command of a controlled stop (B, 2) from the last one sent (B, 2): each of
    v_r and w_r decreases in magnitude by ``deceleration * h`` (B, 2), never changing sign."""
    step = deceleration * sample_period_s
    return np.sign(command) * np.maximum(np.abs(command) - step, 0.0)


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
    # limit / magnitude * magnitude can round 1 ULP above the limit: clamp exactly, which
    # moves the binding component by that ULP and keeps every sign.
    scaled = np.clip(command * scale[:, None], -limit, limit)
    return scaled, np.asarray(scale < 1.0)


def observer_input_from_base_velocity(base_velocity: Array, x_m: Array, y_m: Array) -> Array:
    """v = M(x) u of a measured base velocity u = (v [m/s], w [rad/s]) (B, 2): the linearised
    input the base actually applied, v = (-v + y w, -x w)."""
    v, w = base_velocity[:, 0], base_velocity[:, 1]
    return np.stack([-v + y_m * w, -x_m * w], axis=-1)


def predicted_base_velocity(
    state: ControllerState, executing: Array, parameters: ControllerParameters
) -> tuple[Array, Array]:
    """The ``predicted`` observer input's drive model, both (B, 2) as (v [m/s], w [rad/s]):
    the mean base velocity over [t_k, t_k+1) while the base executes ``executing``, and the
    base velocity at t_k+1. A first-order lag at the drive's bandwidth (exact for a held
    input): p+ = u + a (p - u), mean = u + c (p - u); the ideal drive gives u for both."""
    previous = state.predicted_velocity
    if previous is None or parameters.prediction_memory is None:
        return executing, executing
    memory = parameters.prediction_memory[:, None]
    mean = memory if parameters.prediction_mean is None else parameters.prediction_mean[:, None]
    gap = previous - executing
    return executing + mean * gap, executing + memory * gap


def controller_step(
    state: ControllerState,
    measured_m: Array,
    parameters: ControllerParameters,
    base_velocity: Array | None = None,
    drive_saturated: BoolArray | None = None,
) -> ControllerOutput:
    """One sample of B controllers on the measured relative position ``measured_m`` (B, 2).

    ``base_velocity`` (B, 2), the base's (v [m/s], w [rad/s]) from its wheel encoders, is
    needed by rows whose observer input is ``measured``. ``drive_saturated`` (B,) is the
    drive's report that a wheel voltage sat at the battery limit over the last sample (the
    anti-windup's second condition; default: not saturated). Rows whose x_m is below
    ``min_x_m`` (or not finite) are refused: zero command, state kept (the zero command enters
    the history: it is what the base is given).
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
    raw, protected = protect_distance(raw, safe, parameters.min_distance_m)
    # the degraded mode: d_hat sat at its clamp at the last update (module docstring)
    clamp_count = (
        np.zeros(refused.shape, dtype=np.int64)
        if state.clamp_samples is None
        else np.asarray(state.clamp_samples, dtype=np.int64)
    )
    degraded = clamp_count > 0
    factor = np.where(degraded, DEGRADED_SPEED_FACTOR, 1.0)
    command, clipped = limit_command(
        raw,
        parameters.max_linear_speed_m_s * factor,
        parameters.max_angular_speed_rad_s * factor,
    )
    command = np.where(refused[:, None], 0.0, command)
    mode = parameters.observer_input
    executing = state.command_history[:, 0] if parameters.delay_samples > 0 else command
    predicted, predicted_next = predicted_base_velocity(state, executing, parameters)
    observer_input = np.where(
        (mode == 1)[:, None],
        linear_input,
        observer_input_from_base_velocity(
            np.where((mode == 3)[:, None], predicted, executing), safe[:, 0], safe[:, 1]
        ),
    )
    if base_velocity is None and np.any((mode == 2) & ~parameters.is_pid):
        # (a PID row's LESO runs unused: it may go without the base velocity)
        raise ConfigError("observer input 'measured' needs the measured base velocity")
    if base_velocity is not None and np.any(mode == 2):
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
    # Anti-windup (conditional integration): d_hat is not integrated on a sample where a limit
    # binds that the LESO's input does not show (module docstring).
    saturated = (
        np.zeros(mode.shape, dtype=bool)
        if drive_saturated is None
        else np.asarray(drive_saturated, dtype=bool)
    )
    windup = ((mode == 1) & clipped) | ((mode != 2) & saturated)
    if parameters.anti_windup is not None:
        d_hat = np.where((parameters.anti_windup & windup)[:, None], state.d_hat, d_hat)
    # the clamp holds d_hat at +-D_HAT_LIMIT_M_S (no further integration beyond it)
    bounded = np.clip(d_hat, -D_HAT_LIMIT_M_S, D_HAT_LIMIT_M_S)
    d_hat_clamped = np.any(bounded != d_hat, axis=-1)
    next_clamp_count = np.where(d_hat_clamped, clamp_count + 1, 0)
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
        predicted_velocity=predicted_next,
        clamp_samples=np.where(refused, clamp_count, next_clamp_count),
    )
    return ControllerOutput(
        next_state,
        command,
        linear_input,
        clipped & ~refused,
        refused,
        observer_input,
        d_hat_clamped & ~refused,
        protected & ~refused,
        degraded & ~refused,
        (next_clamp_count >= parameters.clamp_persistence_samples) & ~refused,
    )


# --------------------------------------------------------------------------------------------
# The runtime controller: one gain set on the robot, with the fault monitor that stops the base
# --------------------------------------------------------------------------------------------

#: A sample later than this many sample periods after the previous one is a stalled stream.
STALL_GAP_SAMPLES = 3.0
# Timestamps in seconds since the epoch carry float rounding of ~0.2 us: a gap of exactly three
# periods must not trip the check by it.
_TIMESTAMP_JITTER_S = 1e-6
#: The arm reading may stay bit-identical this long [s] while the base is commanded to move;
#: one sample more is a frozen sensor (N = ceil(0.1 s x rate) = 20 samples at 200 Hz). Why 0.1 s:
#: a live arm reading is never bit-identical that long while the base moves relative to the
#: person. The sliders read 15.3 um a count and the angles 1.5 mrad, a walking pelvis moves
#: centimetres relative to the base within a stride, and a commanded 0.01 m/s moves a still
#: person by 1 mm (65 slider counts) in 0.1 s. Blind for 0.1 s at the 2 m/s ceiling the base
#: travels 0.2 m, within the 0.26 m of slider travel left at the set-point.
REPEATED_READING_LIMIT_S = 0.1
#: The command counts as moving (for the repeated-reading check) above these [m/s, rad/s];
#: below them a still person and a still base legitimately read the same counts.
MOVING_SPEED_M_S = 0.01
MOVING_ANGULAR_SPEED_RAD_S = 0.02
#: Encoder readings may lie this many counts outside the arm's travel (rounding to whole counts
#: at a mechanical stop) before the reading counts as out of travel.
TRAVEL_TOLERANCE_COUNTS = 1.0
#: Headings tried when a pose reading comes without one (the workspace test of a position).
_WORKSPACE_HEADINGS = 360

#: Why the runtime controller stopped (:attr:`StopReason.kind`).
STOP_KINDS = (
    "stalled",  # t_s not increasing, or not finite
    "sample_gap",  # more than STALL_GAP_SAMPLES sample periods since the previous sample
    "timestamp_missing",  # no t_s after earlier samples had one
    "repeated_reading",  # the identical arm reading for too long while moving
    "non_finite",  # a reading or base velocity with NaN or infinity
    "out_of_travel",  # an arm encoder outside its travel
    "out_of_workspace",  # a pose the arm cannot reach
    "arm_fault",  # the four arm encoders disagree (faulty sensor)
    "below_min_x",  # x below limits.min_x_m: feedback linearisation divides by x
    "base_velocity_missing",  # observer input 'measured' without the base velocity
    "d_hat_clamped",  # d_hat sat at D_HAT_LIMIT_M_S for CLAMP_PERSISTENCE_S
)


@dataclass(frozen=True)
class StopReason:
    """Why :class:`Controller` stopped: ``kind`` (one of :data:`STOP_KINDS`), a sentence for
    the log, the index of the sample that tripped it, where the controlled stop began (0 = the
    first since construction or :meth:`Controller.reset`) and its timestamp (None when the
    sample had none); ``rest_sample`` and ``rest_t_s`` the sample (and its timestamp) whose
    command was the first at rest, (0, 0) (None while the base still decelerates)."""

    kind: str
    message: str
    sample: int
    t_s: float | None = None
    rest_sample: int | None = None
    rest_t_s: float | None = None

    @property
    def at_rest(self) -> bool:
        """True once the controlled stop has brought the command to (0, 0)."""
        return self.rest_sample is not None

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}"


class Controller:
    """The runtime controller the robot runs: one gain set, stepped once a sample.

    The robot-side entry points are :meth:`from_gain_file` and :meth:`step_pose` (or
    :meth:`step_encoders` with the four arm encoders), called once a sample with the sample's
    timestamp ``t_s`` [s].

    Fail-safe behaviour: a runtime fault never raises (a robot loop must not crash on a bad
    sample). It latches the stop and brings the base to rest in a controlled stop (module
    docstring: each of v_r and w_r ramps to zero at the gain file's deceleration limits, from
    the last command sent, never changing sign), and every later sample returns
    ``(0.0, 0.0)`` until :meth:`reset`; :attr:`last_stop_reason` says why and when the stop
    began and the command was at rest (:class:`StopReason`). The faults
    (:data:`STOP_KINDS`): a stalled sample stream (``t_s`` not increasing or not finite, or
    more than :data:`STALL_GAP_SAMPLES` sample periods after the previous sample, or missing
    after earlier samples had one), the identical arm reading
    for more than ``ceil(REPEATED_READING_LIMIT_S x rate)`` samples while the command moves the
    base, a non-finite reading, arm encoders outside their travel (by more than
    :data:`TRAVEL_TOLERANCE_COUNTS`) or inconsistent with each other, a pose outside the arm's
    workspace (:func:`mrba_tune.plant.arm.in_workspace`), x below ``limits.min_x_m``, the
    ``measured`` observer input without a base velocity, and d_hat at its clamp
    (:data:`D_HAT_LIMIT_M_S`) for :data:`CLAMP_PERSISTENCE_S` (before that the controller
    follows in the degraded mode: :attr:`degraded`). On a stop the controller state is not
    advanced. Without
    timestamps (``t_s=None`` throughout, as the simulators call it) the stream checks are off.

    Programming errors still raise :class:`~mrba_tune.errors.BadInputError`: a reading of the
    wrong length, values that are not numbers, a timestamp that is not a real number, a bad
    :meth:`initialise`. They are deterministic, so they show on the first sample of a bench
    test, where an exception is the clearest report.

    Parameters
    ----------
    gains : GainSet
        The gains (validated); on the robot, load them with :meth:`from_gain_file`.
    arm : ArmGeometry, optional
        The arm's geometry (default: the built-in arm).
    observer_input : str, optional
        Overrides the gains' ``observer.input`` (``applied``, ``command``, ``measured``,
        ``predicted``).
    delay_samples : int, optional
        Overrides the gains' computation delay [samples].
    anti_windup : {"conditional", "none"}, optional
        Overrides the gains' ``observer.anti_windup``.
    drive : DriveModel, optional
        The drive model of the ``predicted`` input when the gains record none (the gains'
        ``actuator.drive`` wins; neither: the ideal drive, and ``predicted`` = ``applied``).

    Examples
    --------
    >>> from mrba_tune.control.gains import paper_gains
    >>> controller = Controller.from_gains(paper_gains())
    >>> v_r, w_r = controller.step_pose(0.52, 0.0, t_s=0.0)
    >>> round(v_r, 4), round(w_r, 4)
    (0.2828, 0.0)
    >>> controller.step_pose(0.52, 0.0, t_s=0.0)  # the same timestamp again: stalled
    (0.2778, 0.0)
    >>> controller.last_stop_reason.kind, controller.last_stop_reason.at_rest
    ('stalled', False)
    """

    def __init__(
        self,
        gains: GainSet,
        arm: ArmGeometry | None = None,
        *,
        observer_input: str | None = None,
        delay_samples: int | None = None,
        anti_windup: str | None = None,
        drive: DriveModel | None = None,
    ) -> None:
        self.gains = gains
        self.arm = arm if arm is not None else ArmGeometry()
        self.parameters = ControllerParameters.from_gains(
            [gains],
            observer_input=observer_input,
            delay_samples=delay_samples,
            anti_windup=anti_windup,
            drive=drive,
        )
        #: Samples of an unchanged arm reading tolerated while moving (see the class docstring).
        self.repeated_reading_limit = max(
            1, math.ceil(REPEATED_READING_LIMIT_S / self.parameters.sample_period_s - 1e-9)
        )
        self.state: ControllerState | None = None
        self.last_output: ControllerOutput | None = None
        self._stop: StopReason | None = None
        self._sample = 0
        self._timed = False
        self._last_t_s: float | None = None
        self._last_reading: tuple[float, ...] | None = None
        self._repeats = 0
        self._moving = False
        self._heading_guess = 0.0
        # the last command sent (the controlled stop ramps from it)
        self._sent = np.zeros((1, 2))

    @classmethod
    def from_gains(cls, gains: GainSet, arm: ArmGeometry | None = None) -> Controller:
        """A controller for ``gains`` (validated); the observer starts at the first reading."""
        return cls(gains, arm)

    @classmethod
    def from_gain_file(
        cls,
        path: str | os.PathLike[str],
        arm: ArmGeometry | None = None,
        *,
        allow_forced: bool = False,
        actuator: Any = None,
        force: bool = False,
        reason: str | None = None,
    ) -> Controller:
        """Load a gain file, recompute its safety check, then build the controller.

        :func:`mrba_tune.control.gains.load_gains` validates the file (schema, keys, ranges, the
        speed
        ceilings, duplicated keys, the checksum) and recomputes the safety check from the gains
        and the actuator the file records, with the margin floor: a file whose safety claims
        differ from the recomputation is refused (``ConfigError``, exit code 3), one that
        claims to pass but fails (``UnsafeGainsError``, exit code 4). Gains that were forced
        past the check are refused too (``UnsafeGainsError``) unless ``allow_forced``.

        ``actuator``, ``force`` and ``reason`` are :func:`~mrba_tune.control.gains.load_gains`'s:
        a file that records no real drive and wheels (or a version 1 or 2 file) loads only with
        the robot's actual actuator, or forced with a reason. ``arm`` defaults to the geometry
        the gain file records.
        """
        import warnings

        from mrba_tune.control.gains import ForcedGainsWarning, load_gains
        from mrba_tune.errors import UnsafeGainsError

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            gains = load_gains(path, actuator=actuator, force=force, reason=reason)
        if gains.safety.forced and not allow_forced:
            raise UnsafeGainsError(
                f"{path}: safety.forced: these gains failed the safety check and were written "
                f"with --force (reason: {gains.safety.reason!r}); the runtime controller refuses "
                "them unless from_gain_file(..., allow_forced=True)"
            )
        for item in caught:
            if not issubclass(item.category, ForcedGainsWarning) or allow_forced:
                warnings.warn_explicit(item.message, item.category, item.filename, item.lineno)
        return cls(gains, arm if arm is not None else gains.arm)

    @property
    def sample_period_s(self) -> float:
        return self.parameters.sample_period_s

    @property
    def stopped(self) -> bool:
        """True while a stop is latched (until :meth:`reset`)."""
        return self._stop is not None

    @property
    def last_stop_reason(self) -> StopReason | None:
        """Why the controller stopped (None while it runs)."""
        return self._stop

    @property
    def degraded(self) -> bool:
        """True while d_hat sits at its clamp: the next sample's speed limits are scaled by
        :data:`DEGRADED_SPEED_FACTOR` (module docstring)."""
        count = None if self.state is None else self.state.clamp_samples
        return bool(count is not None and int(count[0]) > 0 and self._stop is None)

    def reset(self) -> None:
        """Clear a latched stop and forget the observer and PID state, the timestamps and the
        repeated-reading count; the next reading re-initialises them."""
        self.state = None
        self.last_output = None
        self._stop = None
        self._sample = 0
        self._timed = False
        self._last_t_s = None
        self._last_reading = None
        self._repeats = 0
        self._moving = False
        self._sent = np.zeros((1, 2))

    def initialise(
        self,
        x_m: float,
        y_m: float,
        d_hat_m_s: Sequence[float] = (0.0, 0.0),
        integral_m_s: Sequence[float] = (0.0, 0.0),
        command: Sequence[float] = (0.0, 0.0),
    ) -> None:
        """Start the observer at (x_m, y_m) with the given d_hat and PID integral, and the
        command history full of ``command`` (v_r, w_r).

        Without this call the first :meth:`step` starts with d_hat = 0 and the integral at 0.
        A set-up call, not a sample: bad values raise :class:`BadInputError`, and a latched
        stop stays latched.
        """
        try:
            values = np.array([x_m, y_m, *d_hat_m_s, *integral_m_s, *command], dtype=float)
        except (TypeError, ValueError):
            raise BadInputError("controller initial state must be 8 finite numbers") from None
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
        if self._stop is None:
            self._sent = values[None, 6:8].copy()  # the base is executing it

    def step(
        self, reading: Sequence[float] | Array, *, t_s: float | None = None
    ) -> tuple[float, float]:
        """One sample: four arm encoders (d_L, d_R, theta_L, theta_R) or a pose (x_m, y_m) in,
        (v_r [m/s], w_r [rad/s]) out; see :meth:`step_encoders` and :meth:`step_pose`.

        Raises
        ------
        BadInputError
            Only for programming errors: the reading is not 4 or 2 numbers.
        """
        values = _numbers(reading, "controller reading")
        if values.shape == (4,):
            return self.step_encoders(values, t_s=t_s)
        if values.shape == (2,):
            return self.step_pose(float(values[0]), float(values[1]), t_s=t_s)
        raise BadInputError(
            f"controller reading must be 4 arm encoders or (x_m, y_m); found {values.shape[0]} "
            "values"
        )

    def step_encoders(
        self,
        encoders: Sequence[float] | Array,
        base_velocity: Sequence[float] | None = None,
        *,
        t_s: float | None = None,
        drive_saturated: bool = False,
    ) -> tuple[float, float]:
        """One sample from the four arm encoders (d_L, d_R, theta_L, theta_R) [m, m, rad, rad].

        Checks the encoders against the arm's travel (:class:`~mrba_tune.plant.arm.ArmGeometry`
        slider and angle ranges) and against each other (the belt-width residual), then steps
        on the pose they give. ``base_velocity``, ``t_s`` and ``drive_saturated`` as in
        :meth:`step_pose`.
        """
        values = _numbers(encoders, "arm encoder reading")
        if values.shape != (4,):
            raise BadInputError(f"arm encoder reading must be 4 numbers, found {values.size}")
        velocity = _optional_pair(base_velocity)
        stop = self._check_stream(t_s, values)
        if stop is None:
            stop = self._check_encoders(values)
        if stop is not None:
            return self._stop_with(*stop, t_s=t_s)
        reading = forward_kinematics(values, self.arm)
        x_m, y_m = float(reading.pose[0]), float(reading.pose[1])
        return self._advance(x_m, y_m, velocity, t_s, _flag(drive_saturated))

    def step_pose(
        self,
        x_m: float,
        y_m: float,
        base_velocity: Sequence[float] | None = None,
        *,
        t_s: float | None = None,
        heading_rad: float | None = None,
        drive_saturated: bool = False,
    ) -> tuple[float, float]:
        """One sample from the measured relative position (x_m, y_m) [m] of the person.

        Parameters
        ----------
        x_m, y_m : float
            The measured position of the HRI centre in the robot frame [m].
        base_velocity : (v [m/s], w [rad/s]), optional
            The base velocity measured by the wheel encoders over the last sample: what the
            ``measured`` observer input is fed (required for it; ignored by the others).
        t_s : float, optional
            The sample's timestamp [s], strictly increasing from sample to sample. Give it on
            the robot: without it the stalled-stream checks cannot run.
        heading_rad : float, optional
            The measured heading of the HRI centre [rad], if known: the workspace check then
            tests the pose; without it, whether any heading makes the position reachable.
        drive_saturated : bool
            The motor drive's report that a wheel voltage sat at the battery limit during the
            last sample (most drives expose a voltage- or current-limit flag). The LESO's
            anti-windup holds d_hat on such samples (module docstring); pass it on the robot.

        Returns
        -------
        (v_r [m/s], w_r [rad/s])
            The command; on a latched stop the controlled stop's ramp, then ``(0.0, 0.0)``
            (class docstring).
        """
        position = _numbers((x_m, y_m), "measured position")
        heading = None if heading_rad is None else float(_numbers((heading_rad,), "heading")[0])
        velocity = _optional_pair(base_velocity)
        key = (*position.tolist(), *(() if heading is None else (heading,)))
        stop = self._check_stream(t_s, np.array(key))
        if stop is None:
            stop = self._check_pose(float(position[0]), float(position[1]), heading)
        if stop is not None:
            return self._stop_with(*stop, t_s=t_s)
        return self._advance(
            float(position[0]), float(position[1]), velocity, t_s, _flag(drive_saturated)
        )

    # -- the fault monitor ----------------------------------------------------------------------

    def _check_stream(self, t_s: float | None, reading: Array) -> tuple[str, str] | None:
        """Timestamp and repeated-reading checks (and the latched stop)."""
        if self._stop is not None:
            return self._stop.kind, f"stopped since sample {self._stop.sample}: {self._stop}"
        if t_s is None:
            if self._timed:
                return "timestamp_missing", "no timestamp t_s after earlier samples had one"
        else:
            if isinstance(t_s, bool) or not isinstance(t_s, (int, float, np.integer, np.floating)):
                raise BadInputError(f"timestamp t_s must be a real number [s], found {t_s!r}")
            now, previous = float(t_s), self._last_t_s
            self._timed, self._last_t_s = True, now
            if not math.isfinite(now):
                return "stalled", f"timestamp t_s = {now} is not finite"
            if previous is not None:
                step = now - previous
                if not step > 0:
                    return (
                        "stalled",
                        f"timestamp t_s = {now!r} s does not increase (previous {previous!r} s)",
                    )
                if step > STALL_GAP_SAMPLES * self.sample_period_s + _TIMESTAMP_JITTER_S:
                    return (
                        "sample_gap",
                        f"{step:.4f} s since the previous sample, more than "
                        f"{STALL_GAP_SAMPLES:g} sample periods ({self.sample_period_s:g} s)",
                    )
        if not np.all(np.isfinite(reading)):
            return "non_finite", f"reading {reading.tolist()} is not finite"
        key = tuple(reading.tolist())
        self._repeats = self._repeats + 1 if key == self._last_reading and self._moving else 0
        self._last_reading = key
        if self._repeats >= self.repeated_reading_limit:
            return (
                "repeated_reading",
                f"the arm reading {list(key)} has not changed for {self._repeats + 1} samples "
                "while the base was commanded to move (frozen sensor?)",
            )
        return None

    def _check_encoders(self, encoders: Array) -> tuple[str, str] | None:
        arm = self.arm
        slack = TRAVEL_TOLERANCE_COUNTS * arm.encoder_resolution
        outside = (encoders < arm.lower_limits - slack) | (encoders > arm.upper_limits + slack)
        if np.any(outside):
            names = ("d_L", "d_R", "theta_L", "theta_R")
            index = int(np.flatnonzero(outside)[0])
            return (
                "out_of_travel",
                f"arm encoder {names[index]} = {encoders[index]:.4f} is outside its travel "
                f"[{arm.lower_limits[index]:g}, {arm.upper_limits[index]:g}]",
            )
        reading = forward_kinematics(encoders, arm)
        if bool(reading.faulty):
            return (
                "arm_fault",
                f"arm encoders inconsistent: residual {float(reading.residual_m):.4f} m exceeds "
                f"{arm.residual_threshold_m} m (faulty sensor?)",
            )
        return None

    def _check_pose(self, x_m: float, y_m: float, heading: float | None) -> tuple[str, str] | None:
        if heading is not None:
            reachable = self._reachable(x_m, y_m, np.array([heading]), 0.0) is not None
        else:
            # The heading that last made a position reachable usually does again (one IK); else
            # every heading on a 1-degree grid, with the limits widened by the grid's spacing.
            reachable = self._reachable(x_m, y_m, np.array([self._heading_guess]), 0.0) is not None
            if not reachable:
                grid = np.linspace(-math.pi, math.pi, _WORKSPACE_HEADINGS, endpoint=False)
                found = self._reachable(x_m, y_m, grid, math.pi / _WORKSPACE_HEADINGS)
                reachable = found is not None
                if found is not None:
                    self._heading_guess = float(grid[found])
        if reachable:
            return None
        shown = "" if heading is None else f", heading {heading:.3f} rad"
        return (
            "out_of_workspace",
            f"pose reading ({x_m:.4f}, {y_m:.4f}) m{shown} is outside the arm's workspace",
        )

    def _reachable(self, x_m: float, y_m: float, headings: Array, turn: float) -> int | None:
        """Index of a heading at which the arm reaches (x_m, y_m), within one count and the
        residual threshold of its travel and ``turn`` [rad] of the heading; None if none."""
        arm = self.arm
        poses = np.column_stack(
            [np.full(headings.size, x_m), np.full(headings.size, y_m), headings]
        )
        encoders = inverse_kinematics(poses, arm)
        # A heading within `turn` of a reachable one moves a slider point by <= (W / 2) turn, and
        # a pose from encoders the consistency check accepts (belt residual up to its threshold)
        # puts the sliders up to that threshold off; the limits widened by both (and one count)
        # never reject a position the arm can report.
        slider_slack = 0.5 * arm.belt_width_m * turn + arm.residual_threshold_m
        angle_slack = slider_slack / max(arm.min_slider_m - slider_slack, 1e-3)
        slack = TRAVEL_TOLERANCE_COUNTS * arm.encoder_resolution + np.array(
            [slider_slack, slider_slack, angle_slack, angle_slack]
        )
        ahead = np.all(np.abs(encoders[:, 2:]) < math.pi / 2, axis=-1)
        within = np.all(
            (encoders >= arm.lower_limits - slack) & (encoders <= arm.upper_limits + slack), axis=-1
        )
        hits = np.flatnonzero(ahead & within)
        return int(hits[0]) if hits.size else None

    def _advance(
        self,
        x_m: float,
        y_m: float,
        velocity: Array | None,
        t_s: float | None,
        drive_saturated: bool = False,
    ) -> tuple[float, float]:
        """Checks that need the position, then one :func:`controller_step`."""
        min_x = self.gains.limits.min_x_m
        if not x_m >= min_x:
            return self._stop_with(
                "below_min_x",
                f"measured x = {x_m:.3f} m is below min_x_m = {min_x} m: feedback "
                "linearisation is not safe this close",
                t_s=t_s,
            )
        if velocity is not None and not np.all(np.isfinite(velocity)):
            return self._stop_with(
                "non_finite", f"base velocity {velocity[0].tolist()} is not finite", t_s=t_s
            )
        measured_input = OBSERVER_INPUTS[
            int(self.parameters.observer_input[0])
        ] == "measured" and not bool(self.parameters.is_pid[0])
        if velocity is None and measured_input:
            return self._stop_with(
                "base_velocity_missing",
                "observer input 'measured' needs the base velocity (base_velocity=(v, w))",
                t_s=t_s,
            )
        measured = np.array([[x_m, y_m]])
        state = self.state if self.state is not None else initial_state(measured, self.parameters)
        output = controller_step(
            state, measured, self.parameters, velocity, np.array([drive_saturated])
        )
        if output.clamp_expired is not None and bool(output.clamp_expired[0]):
            self.state = state
            return self._stop_with(
                "d_hat_clamped",
                f"the disturbance estimate sat at its clamp of {D_HAT_LIMIT_M_S} m/s for "
                f"{CLAMP_PERSISTENCE_S} s (observer wind-up or a fault, not a walking person)",
                t_s=t_s,
                clamped=True,
            )
        self.state = output.state
        self.last_output = output
        self._sample += 1
        self._sent = output.command.copy()
        v_r, w_r = float(output.command[0, 0]), float(output.command[0, 1])
        self._moving = abs(v_r) >= MOVING_SPEED_M_S or abs(w_r) >= MOVING_ANGULAR_SPEED_RAD_S
        return v_r, w_r

    def _stop_with(
        self, kind: str, message: str, *, t_s: float | None, clamped: bool = False
    ) -> tuple[float, float]:
        """Latch the stop (the first reason is kept) and send the next command of the
        controlled stop (:func:`stop_ramp` from the last command sent); record the sample at
        which the command is at rest."""
        stamp = None if t_s is None or isinstance(t_s, bool) else float(t_s)
        if self._stop is None:
            self._stop = StopReason(kind, message, self._sample, stamp)
        command = stop_ramp(self._sent, self.parameters.deceleration, self.sample_period_s)
        if self._stop.rest_sample is None and not np.any(command):
            self._stop = replace(self._stop, rest_sample=self._sample, rest_t_s=stamp)
        state = self.state
        if state is None:
            state = initial_state(self.parameters.setpoint_m.copy(), self.parameters)
        zeros = np.zeros((1, 2))
        no = np.zeros(1, dtype=bool)
        self.last_output = ControllerOutput(
            state,
            command,
            zeros.copy(),
            no,
            np.ones(1, dtype=bool),
            zeros.copy(),
            np.array([clamped]),
            no.copy(),
            no.copy(),
            np.array([clamped]),
        )
        self._sample += 1
        self._moving = False
        self._sent = command
        return float(command[0, 0]), float(command[0, 1])


def _numbers(values: Any, what: str) -> Array:
    """``values`` as a flat float array; anything that is not numbers is a programming error."""
    if isinstance(values, (str, bytes)):
        raise BadInputError(f"{what} must be numbers, found {values!r}")
    try:
        return np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise BadInputError(f"{what} must be numbers, found {values!r}") from None


def _flag(value: Any) -> bool:
    """A boolean flag of the robot's loop (numpy booleans accepted); anything else is a
    programming error."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise BadInputError(f"drive_saturated must be True or False, found {value!r}")


def _optional_pair(values: Sequence[float] | None) -> Array | None:
    if values is None:
        return None
    pair = _numbers(values, "base velocity")
    if pair.shape != (2,):
        raise BadInputError(f"base velocity must be (v [m/s], w [rad/s]), found {pair.size} values")
    return pair.reshape(1, 2)
