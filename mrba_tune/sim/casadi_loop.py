"""The user-following closed loop as a CasADi expression graph, for exact gradients in tuning.

This is the loop of :mod:`mrba_tune.sim.closed_loop` on the one plant
(:class:`mrba_tune.plant.model.Plant`)
with ideal sensors (no encoder quantisation, the arm returns the true pose), written once for a
single controller sample and unrolled over a trajectory with ``mapaccum`` and over a trajectory
set with ``map``. Gradients are exact (algorithmic differentiation through the whole rollout).

One controller sample, in the order of :func:`mrba_tune.control.controller.controller_step` and
:func:`mrba_tune.plant.model.advance_sample`::

    true relative pose (paper eq. 1); ideal sensors: measured = true
    v = -K e - d_hat (or the PID law);  u = M(x)^-1 v
    u scaled by one factor s = 1 / smooth_max(1, |v_r| / v_max, |w_r| / w_max)
    LESO fed v_o:  applied  M(x_m) u[k - n_d] (the oldest entry of the command history; u[k]
                            when n_d = 0)
                   command  v (unclipped)
                   measured M(x_m) (v, w) of the base from the wheel-angle increment of the last
                            sample / h
    d_hat clamped (smoothly) to +-D_HAT_LIMIT_M_S;  history shifted, u[k] appended
    the base executes u[k - n_d]:
      ideal drive: wheels at their references over the sample (exact arc); voltage reported =
                   steady voltage
      speed loop:  periods_per_sample drive ticks of T_d, each: speed estimate (exact wheel
                   speed, or the unquantised encoder difference = mean wheel speed over the last
                   tick), optional low-pass, PI + feed-forward, smooth saturation at the battery
                   (only if drive.saturation) with smooth conditional integration, then
                   ``substeps`` wheel steps of T_d / substeps

Only the non-smooth parts of the exact loop are replaced, and only where they are non-smooth
(``width`` below is a :class:`Smoothing` width):

- saturation ``clip(u, -L, L)`` -> ``u - softplus_w(u - L) + softplus_w(-L - u)``, which differs
  from the clip by less than ``w exp(-distance / w)`` away from the limits (``w`` is
  ``saturation_width`` times the limit); the same for the d_hat clamp (the exact simulator
  stops a run whose d_hat sits at the clamp for ``CLAMP_PERSISTENCE_S``, as the runtime
  controller stops the base, and the tuner scores it as stopped; the smooth loop holds d_hat
  there and goes on, which keeps the rollout bounded);
- the limit scaling ``min(1, v_max / |v_r|, w_max / |w_r|)`` -> ``1 / smooth_max(...)`` with
  ``smooth_max(a, b) = b + softplus_w(a - b)`` (width ``saturation_width``);
- ``sgn(w)`` (Coulomb friction, inverse-model feed-forward) -> ``tanh(w / coulomb_speed_rad_s)``;
- conditional integration (integrate only while not saturated / not limited) -> the integrator
  input times ``1 - sigma``, a logistic function of how far the unsaturated value lies beyond
  the limit (``sigma`` < 1e-7 at the limit itself, 1/2 four widths beyond it);
- the exact first-order wheel step (:func:`mrba_tune.ident.motor_model.first_order_step`,
non-smooth at
  zero speed because of sticking) -> the exponential step of the linear part with the smooth
  Coulomb torque held at its value at the start of each substep. Without Coulomb friction this is
  the exact step, bit for bit in exact arithmetic;
- feedback linearisation divides by x: ``max(x_m, min_x_m)`` becomes a softplus maximum (the
  exact controller refuses to act below ``min_x_m`` and stops the base);
- the protected distance ``v_r <- min(v_r, 0)`` while ``|p| < min_distance_m``
  (:func:`mrba_tune.control.controller.protect_distance`) ->
  ``v_r - sigma((r_min - |p|) / w_r) softplus_w(v_r)``, ``w_r`` the ``protected_width_m``
  width (2 mm) and ``w`` ``saturation_width`` times ``v_max``. How close:
  ``softplus_w(v) - max(v, 0)`` lies in ``(0, w ln 2]``, so where sigma = 1 the smooth v_r is
  at most ``w ln 2`` below the exact one (14 mm/s at the defaults, 0.01 x 2 m/s; the gap
  decays as ``w exp(-|v_r| / w)`` away from v_r = 0); sigma is above 0.98 from 8 mm inside
  the protected distance and below 0.02 from 8 mm outside it (2e-22 at the default set-point,
  0.1 m outside, so the loop there is the unfiltered one to round-off). Inside those 16 mm the
  filter fades in (the exact filter switches at |p| = r_min), so the smooth loop may close on
  the person at a fraction of v_r there; the tuner's candidates are then checked on the exact
  simulator. ``tests/test_safety_near_person.py`` checks the smooth filter against the exact
  one at sharp widths.

Not modelled here (say so): the controlled stop (a smooth rollout never stops; the exact
simulator follows a stopped run to rest and the tuner scores it as stopped) and the degraded
mode's speed scaling at the d_hat clamp (the smooth clamp below holds d_hat there and goes on).

Symbols keep the paper's meaning (``k_x``, ``k_y``, ``beta_1..beta_4``, ``d_hat``).

Gain vector (``theta``, natural units): proposed controller ``[k_x, k_y, beta_1, beta_2, beta_3,
beta_4]``; PID ``[kp_x, kp_y, ki_x, ki_y, kd_x, kd_y]``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.control.gains import OBSERVER_INPUTS, GainSet
from mrba_tune.control.kinds import PID_GAIN_NAMES as PID_GAIN_NAMES
from mrba_tune.control.kinds import PROPOSED_GAIN_NAMES as PROPOSED_GAIN_NAMES
from mrba_tune.control.kinds import check_observer_form, controller_kind
from mrba_tune.errors import ConfigError
from mrba_tune.plant.model import Plant

#: Derivative filter cut-off of a PID gain set that does not give one [Hz].
DEFAULT_DERIVATIVE_FILTER_HZ = 20.0

# Rows of the per-step output matrix of a rollout.
OUTPUT_NAMES = (
    "error_x_m",  # true x - x_d at t_k
    "error_y_m",  # true y - y_d at t_k
    "relative_x_m",  # true x at t_k
    "relative_y_m",  # true y at t_k
    "voltage_left_V",  # mean applied voltage over [t_k, t_k+1) (steady voltage: ideal drive)
    "voltage_right_V",
    "linear_jerk_m_s3",  # backward second difference of the robot's speed at t_k
    "angular_jerk_rad_s3",
    "linear_speed_command_m_s",  # command the base executes over [t_k, t_k+1) (after the delay)
    "angular_speed_command_rad_s",
    "voltage_excess_V2",  # mean over the drive ticks of sum_wheels max(|V_raw| - V_limit, 0)^2
    "arm_travel_excess",  # sum of squared excursions of the arm encoders beyond travel [m^2, rad^2]
    "d_hat_x_m_s",  # LESO disturbance estimate used at t_k
    "d_hat_y_m_s",
)
OUTPUT_INDEX = {name: i for i, name in enumerate(OUTPUT_NAMES)}


@dataclass(frozen=True)
class Smoothing:
    """Widths of the smooth substitutes (see the module docstring)."""

    saturation_width: float = 0.01  # fraction of each limit
    coulomb_speed_rad_s: float = 0.05
    min_x_width_m: float = 0.005
    # the protected distance's fade-in: narrow, so that at the set-point (0.1 m outside by
    # default) the filter's weight sigma(-50) ~ 2e-22 leaves the loop untouched
    protected_width_m: float = 0.002

    def __post_init__(self) -> None:
        for name in (
            "saturation_width",
            "coulomb_speed_rad_s",
            "min_x_width_m",
            "protected_width_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"smoothing: '{name}' must be a positive number, found {value}")


@dataclass(frozen=True)
class LoopPlant:
    """The one plant (:class:`mrba_tune.plant.model.Plant`) plus what the loop takes from a gain set
    (set-point, limits, observer form and input, PID filter) and the smoothing widths.

    Build it with :meth:`from_plant`; the wheels, the drive (its PI design, rate, estimate,
    filter, feed-forward, saturation), the delay, the substeps and the arm are the plant's.
    """

    plant: Plant
    setpoint_x_m: float
    setpoint_y_m: float
    max_linear_speed_m_s: float
    max_angular_speed_rad_s: float
    min_x_m: float
    observer_form: str = "discrete"
    observer_input: str = "applied"
    controller: str = "proposed"
    derivative_filter_hz: float = DEFAULT_DERIVATIVE_FILTER_HZ
    voltage_limit_fraction: float = 1.0  # of the battery voltage, for the voltage excess output
    smoothing: Smoothing = Smoothing()
    # the LESO's anti-windup and the 'predicted' input's drive lag (ControllerParameters)
    anti_windup: str = "none"
    prediction_memory: float = 0.0
    prediction_mean: float = 0.0
    # the protected distance [m] (0: none)
    min_distance_m: float = 0.0

    def __post_init__(self) -> None:
        controller_kind(self.controller, "loop")
        check_observer_form(self.observer_form, "loop: observer form")
        if self.observer_input not in OBSERVER_INPUTS:
            raise ConfigError(
                f"observer input must be one of {list(OBSERVER_INPUTS)}, found "
                f"{self.observer_input!r}"
            )

    @classmethod
    def from_plant(
        cls,
        plant: Plant,
        gains: GainSet,
        controller: str | None = None,
        *,
        observer_input: str | None = None,
        smoothing: Smoothing | None = None,
        voltage_limit_fraction: float = 1.0,
    ) -> LoopPlant:
        """The loop of ``gains`` (its set-point, limits, observer form, input and anti-windup)
        on ``plant``. The ``predicted`` input's drive model is the gains' recorded drive, else
        the plant's (as :class:`mrba_tune.control.controller.ControllerParameters`).

        ``controller`` and ``observer_input`` override the gain set's.
        """
        from mrba_tune.plant.drive import prediction_lag

        memory, mean = prediction_lag(
            gains.drive if gains.drive is not None else plant.drive, plant.sample_period_s
        )
        if not math.isclose(gains.sample_rate_hz, plant.controller_rate_hz, rel_tol=1e-9):
            raise ConfigError(
                f"gain set is for {gains.sample_rate_hz} Hz but the plant's controller runs at "
                f"{plant.controller_rate_hz} Hz"
            )
        return cls(
            plant=plant,
            setpoint_x_m=float(gains.setpoint_x_m),
            setpoint_y_m=float(gains.setpoint_y_m),
            max_linear_speed_m_s=float(gains.limits.max_linear_speed_m_s),
            max_angular_speed_rad_s=float(gains.limits.max_angular_speed_rad_s),
            min_x_m=float(gains.limits.min_x_m),
            observer_form=gains.observer_form,
            observer_input=observer_input or gains.observer_input,
            controller=controller or gains.controller,
            derivative_filter_hz=(
                gains.pid.derivative_filter_hz if gains.pid else DEFAULT_DERIVATIVE_FILTER_HZ
            ),
            voltage_limit_fraction=float(voltage_limit_fraction),
            smoothing=smoothing if smoothing is not None else Smoothing(),
            anti_windup=gains.anti_windup,
            prediction_memory=memory,
            prediction_mean=mean,
            min_distance_m=float(gains.limits.min_distance_m or 0.0),
        )

    @property
    def sample_period_s(self) -> float:
        return self.plant.sample_period_s

    @property
    def battery_voltage_V(self) -> float:
        return self.plant.battery_voltage_V

    @property
    def track_width_m(self) -> float:
        return self.plant.track_width_m

    @property
    def delay_samples(self) -> int:
        return self.plant.delay_samples

    @property
    def substeps(self) -> int:
        return self.plant.substeps

    @property
    def gain_names(self) -> tuple[str, ...]:
        return controller_kind(self.controller).gain_names

    @property
    def state_size(self) -> int:
        return len(state_layout(self.delay_samples))

    def replace(self, **changes: Any) -> LoopPlant:
        """A copy with some fields changed (e.g. ``controller='pid'``)."""
        return dataclasses.replace(self, **changes)

    def with_plant(self, **changes: Any) -> LoopPlant:
        """A copy on ``plant.with_changes(**changes)`` (another drive or delay)."""
        return dataclasses.replace(self, plant=self.plant.with_changes(**changes))


def state_layout(delay_samples: int) -> tuple[str, ...]:
    """Names of the loop state's entries, in order."""
    names = [
        "robot_x_m",
        "robot_y_m",
        "robot_heading_rad",
        "wheel_speed_left_rad_s",
        "wheel_speed_right_rad_s",
        "last_tick_speed_left_rad_s",  # mean wheel speed over the last drive tick
        "last_tick_speed_right_rad_s",  # (the unquantised encoder difference / T_d)
        "speed_filter_left_rad_s",
        "speed_filter_right_rad_s",
        "drive_integral_left",
        "drive_integral_right",
        "measured_speed_left_rad_s",  # wheel-angle increment of the last sample / h
        "measured_speed_right_rad_s",
        "x_hat",
        "y_hat",
        "d_hat_x",
        "d_hat_y",
        "pid_integral_x",
        "pid_integral_y",
        "pid_derivative_x",
        "pid_derivative_y",
        "previous_error_x",
        "previous_error_y",
        "previous_linear_speed",
        "previous_angular_speed",
        "previous_linear_acceleration",
        "previous_angular_acceleration",
        "predicted_linear_speed",  # the 'predicted' input's drive model at t_k
        "predicted_angular_speed",
        "drive_saturation",  # smooth 0-1: a wheel voltage at the battery limit last sample
    ]
    for i in range(delay_samples):  # oldest first, as ControllerState.command_history
        names += [f"history_linear_{i}", f"history_angular_{i}"]
    return tuple(names)


_INDEX = {name: i for i, name in enumerate(state_layout(0))}


def _softplus(z: Any, width: float) -> Any:
    """width * log(1 + exp(z / width)), evaluated without overflow."""
    import casadi as ca

    s = z / width
    return width * (ca.fmax(s, 0) + ca.log1p(ca.exp(-ca.fabs(s))))


def smooth_clip(u: Any, limit: float, width: float) -> Any:
    """Smooth ``clip(u, -limit, limit)``: identity to within ``width exp(-d/width)`` inside."""
    return u - _softplus(u - limit, width) + _softplus(-limit - u, width)


def smooth_max(a: Any, b: Any, width: float) -> Any:
    """Smooth ``max(a, b)``: ``b + softplus_width(a - b)`` (at most ``width ln 2`` above it)."""
    return b + _softplus(a - b, width)


def _sigmoid(z: Any) -> Any:
    import casadi as ca

    return 0.5 * (1 + ca.tanh(0.5 * z))


def _beyond(excess: Any, width: float) -> Any:
    """Smooth indicator of ``excess > 0`` for the conditional integrations (module docstring)."""
    return _sigmoid(excess / width * 4 - 16)


def _sinc_half(turn: Any) -> Any:
    """sin(turn / 2) / (turn / 2) by its series (turns per step are far below 0.1 rad)."""
    x2 = (turn / 2) ** 2
    return 1 - x2 / 6 + x2 * x2 / 120 - x2 * x2 * x2 / 5040


def _move(pose: tuple[Any, Any, Any], linear: Any, angular: Any, dt: float) -> tuple[Any, ...]:
    """Unicycle over dt on the exact arc, as :func:`mrba_tune.plant.model._move`."""
    import casadi as ca

    turn = angular * dt
    chord = linear * dt * _sinc_half(turn)
    midpoint = pose[2] + turn / 2
    return (pose[0] + chord * ca.cos(midpoint), pose[1] + chord * ca.sin(midpoint), pose[2] + turn)


def initial_state(loop: LoopPlant, human_pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """The loop's initial state for a trajectory whose first pose is ``human_pose`` (3,).

    The start at rest of :mod:`mrba_tune.sim.closed_loop`: the robot placed so the human is exactly
    at
    the set-point with the robot heading equal to the human heading; wheels at rest with the
    drive in steady state (:func:`mrba_tune.plant.model.initial_drive_state`); observer x_hat = the
    measured pose, d_hat = 0; integrators 0; the command history full of zeros.
    """
    from mrba_tune.plant.model import steady_voltage

    plant = loop.plant
    x_h, y_h, heading = (float(v) for v in human_pose[:3])
    c, s = math.cos(heading), math.sin(heading)
    x_d, y_d = loop.setpoint_x_m, loop.setpoint_y_m
    state = np.zeros(loop.state_size)
    state[_INDEX["robot_x_m"]] = x_h - (c * x_d - s * y_d)
    state[_INDEX["robot_y_m"]] = y_h - (s * x_d + c * y_d)
    state[_INDEX["robot_heading_rad"]] = heading
    if not (plant.drive.ideal or plant.drive.feedforward):
        integral = steady_voltage(np.zeros((1, 2)), plant)[0] / plant.drive_ki_V_rad
        state[_INDEX["drive_integral_left"]] = integral[0]
        state[_INDEX["drive_integral_right"]] = integral[1]
    state[_INDEX["x_hat"]] = x_d
    state[_INDEX["y_hat"]] = y_d
    return state


def build_step(loop: LoopPlant) -> Any:
    """One controller sample as a CasADi ``Function (state, human_pose, theta) -> (state+, out)``.

    ``human_pose`` is (x_h, y_h, heading_h) at t_k [m, m, rad]; ``out`` has the rows of
    :data:`OUTPUT_NAMES`.
    """
    import casadi as ca

    from mrba_tune.control.controller import D_HAT_LIMIT_M_S

    plant = loop.plant
    h = plant.sample_period_s
    sm = loop.smoothing
    n_d = plant.delay_samples
    state = ca.SX.sym("state", loop.state_size)
    human = ca.SX.sym("human_pose", 3)
    theta = ca.SX.sym("theta", 6)

    def at(name: str) -> Any:
        return state[_INDEX[name]]

    def pair(pattern: str) -> list[Any]:
        return [state[_INDEX[pattern.replace("*", side)]] for side in ("left", "right")]

    x_r, y_r, th_r = at("robot_x_m"), at("robot_y_m"), at("robot_heading_rad")
    wheel = pair("wheel_speed_*_rad_s")
    last_tick = pair("last_tick_speed_*_rad_s")
    speed_filter = pair("speed_filter_*_rad_s")
    drive_integral = pair("drive_integral_*")
    measured_wheel = pair("measured_speed_*_rad_s")
    x_hat, y_hat, d_hat_x, d_hat_y = at("x_hat"), at("y_hat"), at("d_hat_x"), at("d_hat_y")
    pid_int = [at("pid_integral_x"), at("pid_integral_y")]
    pid_der = [at("pid_derivative_x"), at("pid_derivative_y")]
    previous_error = [at("previous_error_x"), at("previous_error_y")]
    previous_speed = [at("previous_linear_speed"), at("previous_angular_speed")]
    previous_acc = [at("previous_linear_acceleration"), at("previous_angular_acceleration")]
    predicted = [at("predicted_linear_speed"), at("predicted_angular_speed")]
    drive_saturation = at("drive_saturation")
    base = len(_INDEX)
    history = [(state[base + 2 * i], state[base + 2 * i + 1]) for i in range(n_d)]

    # 1-2. true relative pose (paper eq. 1); ideal sensors: measured = true.
    dx_w, dy_w = human[0] - x_r, human[1] - y_r
    x = ca.cos(th_r) * dx_w + ca.sin(th_r) * dy_w
    y = -ca.sin(th_r) * dx_w + ca.cos(th_r) * dy_w
    e_x = x - loop.setpoint_x_m
    e_y = y - loop.setpoint_y_m
    travel_excess = _travel_excess(x, y, human[2] - th_r, plant)
    # feedback linearisation divides by x; the runtime refuses x below min_x_m
    x_safe = loop.min_x_m + _softplus(x - loop.min_x_m, sm.min_x_width_m)

    # 3. the control law
    new_pid_int, new_pid_der = pid_int, pid_der
    if loop.controller == "proposed":
        k_x, k_y = theta[0], theta[1]
        v_x = -k_x * e_x - d_hat_x
        v_y = -k_y * e_y - d_hat_y
    else:
        kp, ki, kd = [theta[0], theta[1]], [theta[2], theta[3]], [theta[4], theta[5]]
        # first-order low-pass with pole exp(-2 pi f_c h) (mrba_tune.control.controller)
        alpha = math.exp(-2.0 * math.pi * loop.derivative_filter_hz * h)
        errors = [e_x, e_y]
        new_pid_der = [
            alpha * pid_der[i] + (1 - alpha) * (errors[i] - previous_error[i]) / h for i in range(2)
        ]
        v_x, v_y = (
            -(kp[i] * errors[i] + ki[i] * pid_int[i] + kd[i] * new_pid_der[i]) for i in range(2)
        )
    v_r_raw = -v_x - (y / x_safe) * v_y
    w_r_raw = -v_y / x_safe
    if loop.min_distance_m > 0:
        # the protected distance (mrba_tune.control.controller.protect_distance), smooth:
        # v_r - sigma((r_min - r) / w_r) softplus_w(v_r) (module docstring)
        distance = ca.sqrt(x * x + y * y)
        inside = _sigmoid((loop.min_distance_m - distance) / sm.protected_width_m)
        v_r_raw = v_r_raw - inside * _softplus(
            v_r_raw, sm.saturation_width * loop.max_linear_speed_m_s
        )
    # the limits scale (v_r, w_r) by one factor (mrba_tune.control.controller.limit_command)
    ratio = smooth_max(
        ca.fabs(v_r_raw) / loop.max_linear_speed_m_s,
        ca.fabs(w_r_raw) / loop.max_angular_speed_rad_s,
        sm.saturation_width,
    )
    scale = 1 / smooth_max(ratio, 1.0, sm.saturation_width)
    v_r, w_r = scale * v_r_raw, scale * w_r_raw
    if loop.controller == "pid":
        # conditional integration: freeze the integrator while the command is limited
        gate = 1 - _beyond(ratio - 1, sm.saturation_width)
        new_pid_int = [pid_int[i] + h * gate * [e_x, e_y][i] for i in range(2)]

    # the command the base executes now: the oldest of the history (u[k] itself when n_d = 0)
    applied_v, applied_w = history[0] if n_d > 0 else (v_r, w_r)
    new_history = [*history[1:], (v_r, w_r)] if n_d > 0 else []

    # the 'predicted' input's drive model (mrba_tune.control.controller.predicted_base_velocity)
    gap = [predicted[0] - applied_v, predicted[1] - applied_w]
    new_predicted = [
        applied_v + loop.prediction_memory * gap[0],
        applied_w + loop.prediction_memory * gap[1],
    ]
    # LESO, fed v_o by the observer input, then the d_hat clamp
    new_obs = [x_hat, y_hat, d_hat_x, d_hat_y]
    if loop.controller == "proposed":
        beta_1, beta_2, beta_3, beta_4 = theta[2], theta[3], theta[4], theta[5]
        if loop.observer_input == "command":
            v_o = [v_x, v_y]
        else:
            if loop.observer_input == "applied":
                base_v, base_w = applied_v, applied_w
            elif loop.observer_input == "predicted":
                base_v = applied_v + loop.prediction_mean * gap[0]
                base_w = applied_w + loop.prediction_mean * gap[1]
            else:
                r = plant.wheel_radius_m
                base_v = r * (measured_wheel[0] + measured_wheel[1]) / 2
                base_w = r * (measured_wheel[1] - measured_wheel[0]) / plant.track_width_m
            v_o = [-base_v + y * base_w, -x * base_w]  # M(x_m) (v, w)
        obs_err_x = x_hat - x
        obs_err_y = y_hat - y
        scale_obs = 1.0 if loop.observer_form == "discrete" else h
        d_limit = D_HAT_LIMIT_M_S
        # anti-windup, conditional integration (controller.controller_step): a smooth 0-1 gate
        hold: Any = 0.0
        if loop.anti_windup == "conditional":
            limited = _beyond(ratio - 1, sm.saturation_width)
            if loop.observer_input == "command":
                hold = 1 - (1 - limited) * (1 - drive_saturation)
            elif loop.observer_input != "measured":
                hold = drive_saturation
        gate_obs = 1 - hold
        new_obs = [
            x_hat + h * (v_o[0] + d_hat_x) - scale_obs * beta_1 * obs_err_x,
            y_hat + h * (v_o[1] + d_hat_y) - scale_obs * beta_3 * obs_err_y,
            smooth_clip(
                d_hat_x - gate_obs * scale_obs * beta_2 * obs_err_x,
                d_limit,
                sm.saturation_width * d_limit,
            ),
            smooth_clip(
                d_hat_y - gate_obs * scale_obs * beta_4 * obs_err_y,
                d_limit,
                sm.saturation_width * d_limit,
            ),
        ]

    # 5. wheel references of the executed command
    half_track = plant.track_width_m / 2
    w_ref = [
        (applied_v - applied_w * half_track) / plant.wheel_radius_m,
        (applied_v + applied_w * half_track) / plant.wheel_radius_m,
    ]
    # 7-8. the drive and the wheels over [t_k, t_k+1)
    sample = _advance_sample(
        loop, (x_r, y_r, th_r), wheel, last_tick, speed_filter, drive_integral, w_ref
    )
    (px, py, pth), w, tick_speed, filtered, new_drive_integral, voltage, excess, increment = sample[
        :8
    ]
    new_drive_saturation = sample[8]

    # graceful-motion measures: robot speed at t_k from the wheel speeds at t_k
    speed = [
        plant.wheel_radius_m * (wheel[0] + wheel[1]) / 2,
        plant.wheel_radius_m * (wheel[1] - wheel[0]) / plant.track_width_m,
    ]
    acceleration = [(speed[i] - previous_speed[i]) / h for i in range(2)]
    jerk = [(acceleration[i] - previous_acc[i]) / h for i in range(2)]

    next_state = ca.vertcat(
        px,
        py,
        pth,
        w[0],
        w[1],
        tick_speed[0],
        tick_speed[1],
        filtered[0],
        filtered[1],
        new_drive_integral[0],
        new_drive_integral[1],
        increment[0] / h,
        increment[1] / h,
        *new_obs,
        *new_pid_int,
        *new_pid_der,
        e_x,
        e_y,
        speed[0],
        speed[1],
        acceleration[0],
        acceleration[1],
        new_predicted[0],
        new_predicted[1],
        new_drive_saturation,
        *[value for entry in new_history for value in entry],
    )
    out = ca.vertcat(
        e_x,
        e_y,
        x,
        y,
        voltage[0],
        voltage[1],
        jerk[0],
        jerk[1],
        applied_v,
        applied_w,
        excess,
        travel_excess,
        d_hat_x,
        d_hat_y,
    )
    return ca.Function("loop_step", [state, human, theta], [next_state, out])


def _travel_excess(x: Any, y: Any, relative_heading: Any, plant: Plant) -> Any:
    """Sum of squared excursions of the four arm encoders beyond their travel (arm IK)."""
    import casadi as ca

    arm = plant.arm
    half_belt = arm.belt_width_m / 2
    half_joint = arm.joint_spacing_m / 2
    offset_x = -half_belt * ca.sin(relative_heading)
    offset_y = half_belt * ca.cos(relative_heading)
    sliders = [
        (x + offset_x, y + offset_y - half_joint),
        (x - offset_x, y - offset_y + half_joint),
    ]
    excess = ca.SX(0)
    for sx, sy in sliders:
        distance = ca.sqrt(sx**2 + sy**2)
        angle = ca.atan2(sy, sx)
        for value, low, high in (
            (distance, arm.min_slider_m, arm.max_slider_m),
            (angle, arm.min_angle_rad, arm.max_angle_rad),
        ):
            excess += ca.fmax(value - high, 0) ** 2 + ca.fmax(low - value, 0) ** 2
    return excess


def _advance_sample(
    loop: LoopPlant,
    pose: tuple[Any, Any, Any],
    wheel: list[Any],
    last_tick: list[Any],
    speed_filter: list[Any],
    drive_integral: list[Any],
    w_ref: list[Any],
) -> tuple[Any, ...]:
    """The smooth :func:`mrba_tune.plant.model.advance_sample` (module docstring).

    Returns (pose, wheel speeds, last tick's mean speeds, filter, drive integral, mean voltages,
    voltage excess, wheel-angle increments over the sample).
    """
    import casadi as ca

    plant = loop.plant
    sm = loop.smoothing
    h = plant.sample_period_s
    eps_c = sm.coulomb_speed_rad_s
    r, track = plant.wheel_radius_m, plant.track_width_m
    limit = loop.voltage_limit_fraction * plant.battery_voltage_V

    def steady(i: int, speed: Any) -> Any:
        return (
            plant.viscous_friction[i] * speed
            + plant.coulomb_friction[i] * ca.tanh(speed / eps_c)
            + plant.torque_offset[i]
        ) / plant.input_gain[i]

    def excess_of(raw: list[Any]) -> Any:
        return sum(ca.fmax(ca.fabs(raw[i]) - limit, 0) ** 2 for i in range(2))

    width_V = sm.saturation_width * plant.battery_voltage_V

    def saturation_of(raw: list[Any]) -> Any:
        """Smooth 0-1 indicator that a wheel's voltage exceeds the battery (the drive's report)."""
        free = 1 - _beyond(ca.fabs(raw[0]) - plant.battery_voltage_V, width_V)
        return 1 - free * (1 - _beyond(ca.fabs(raw[1]) - plant.battery_voltage_V, width_V))

    if plant.drive.ideal:
        voltage = [steady(i, w_ref[i]) for i in range(2)]
        moved = _move(pose, r * (w_ref[0] + w_ref[1]) / 2, r * (w_ref[1] - w_ref[0]) / track, h)
        increment = [w_ref[i] * h for i in range(2)]
        return (
            moved,
            list(w_ref),
            list(w_ref),
            list(w_ref),
            list(drive_integral),
            voltage,
            excess_of(voltage),
            increment,
            saturation_of(voltage),
        )
    period = plant.drive_period_s
    dt = period / plant.substeps
    memory = plant.drive_filter_memory
    exact = plant.drive.speed_estimate == "exact"
    battery = plant.battery_voltage_V
    w, tick, filtered = list(wheel), list(last_tick), list(speed_filter)
    integral = list(drive_integral)
    voltage_sum = [ca.SX(0), ca.SX(0)]
    excess_sum = ca.SX(0)
    increment = [ca.SX(0), ca.SX(0)]
    unsaturated: Any = ca.SX(1)
    for _ in range(plant.periods_per_sample):
        voltages = []
        raw_voltages = []
        for i in range(2):
            estimate = w[i] if exact else tick[i]
            if memory != 0.0:
                filtered[i] = memory * filtered[i] + (1 - memory) * estimate
            else:
                filtered[i] = estimate
            speed_error = w_ref[i] - filtered[i]
            value = plant.drive_kp_V_s_rad[i] * speed_error + plant.drive_ki_V_rad[i] * integral[i]
            if plant.drive.feedforward:
                value = value + steady(i, w_ref[i])
            raw_voltages.append(value)
            if plant.drive.saturation:
                voltages.append(smooth_clip(value, battery, width_V))
                gate = 1 - _beyond(ca.fabs(value) - battery, width_V)
                integral[i] = integral[i] + period * gate * speed_error
            else:
                voltages.append(value)
                integral[i] = integral[i] + period * speed_error
            voltage_sum[i] = voltage_sum[i] + voltages[i]
        excess_sum = excess_sum + excess_of(raw_voltages)
        if plant.drive.saturation:
            unsaturated = unsaturated * (1 - saturation_of(raw_voltages))
        tick_angle = [ca.SX(0), ca.SX(0)]
        for _ in range(plant.substeps):
            mean = []
            for i in range(2):
                rate = plant.viscous_friction[i] / plant.inertia[i]
                drive = (
                    plant.input_gain[i] * voltages[i]
                    - plant.torque_offset[i]
                    - plant.coulomb_friction[i] * ca.tanh(w[i] / eps_c)
                ) / plant.inertia[i]
                target = drive / rate
                decay = math.exp(-rate * dt)
                mean_factor = -math.expm1(-rate * dt) / (rate * dt)
                mean.append(target + (w[i] - target) * mean_factor)
                w[i] = target + (w[i] - target) * decay
                tick_angle[i] = tick_angle[i] + mean[i] * dt
            pose = _move(pose, r * (mean[0] + mean[1]) / 2, r * (mean[1] - mean[0]) / track, dt)
        for i in range(2):
            tick[i] = tick_angle[i] / period
            increment[i] = increment[i] + tick_angle[i]
    ticks = plant.periods_per_sample
    return (
        pose,
        w,
        tick,
        filtered,
        integral,
        [voltage_sum[i] / ticks for i in range(2)],
        excess_sum / ticks,
        increment,
        1 - unsaturated,
    )


@dataclass(frozen=True)
class PaddedTrajectories:
    """A trajectory set on one time grid, padded to a common length.

    ``human`` (M, N, 3) world pelvis pose; ``mask`` (M, N) 1 after walking onset and before the
    end of each trajectory, else 0; ``initial`` (M, nx) initial loop states; ``lengths`` (M,).
    Padding repeats the last pose (the human stands still), so padded steps stay finite.
    """

    names: tuple[str, ...]
    human: NDArray[np.float64]
    mask: NDArray[np.float64]
    initial: NDArray[np.float64]
    lengths: NDArray[np.int64]

    @property
    def steps(self) -> int:
        return int(self.human.shape[1])


def pad_trajectories(
    loop: LoopPlant,
    names: list[str],
    poses: list[NDArray[np.float64]],
    onset_indices: list[int],
) -> PaddedTrajectories:
    """Stack trajectories of shape (N_i, 3) on one grid; see :class:`PaddedTrajectories`."""
    if not poses:
        raise ConfigError("the trajectory set is empty")
    n_max = max(len(p) for p in poses)
    human = np.zeros((len(poses), n_max, 3))
    mask = np.zeros((len(poses), n_max))
    initial = np.zeros((len(poses), loop.state_size))
    for m, (pose, onset) in enumerate(zip(poses, onset_indices, strict=True)):
        n = len(pose)
        human[m, :n] = pose[:, :3]
        human[m, n:] = pose[-1, :3]
        mask[m, onset:n] = 1.0
        initial[m] = initial_state(loop, pose[0])
    lengths = np.array([len(p) for p in poses], dtype=np.int64)
    return PaddedTrajectories(tuple(names), human, mask, initial, lengths)


def build_rollout(loop: LoopPlant, steps: int) -> Any:
    """``Function (initial (nx,), human (3, N), theta (6,)) -> outputs (n_out, N)`` over N steps."""
    import casadi as ca

    step = build_step(loop)
    accumulated = step.mapaccum("loop_rollout_steps", steps)
    x0 = ca.MX.sym("initial", loop.state_size)
    human = ca.MX.sym("human", 3, steps)
    theta = ca.MX.sym("theta", 6)
    _, outputs = accumulated(x0, human, ca.repmat(theta, 1, steps))
    return ca.Function("loop_rollout", [x0, human, theta], [outputs])


def rollout_numeric(
    loop: LoopPlant, theta: NDArray[np.float64], human: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Evaluate the smooth loop on one trajectory ``human`` (N, 3); outputs (N, n_out)."""
    rollout = build_rollout(loop, len(human))
    out = rollout(initial_state(loop, human[0]), human.T, np.asarray(theta, dtype=float))
    return np.asarray(out).T


# --------------------------------------------------------------------------------------------
# Compiling a CasADi function with the C compiler (cached shared library), or not
# --------------------------------------------------------------------------------------------

#: ``compiler`` value that never compiles (the CasADi interpreter evaluates the function).
NO_COMPILER = "none"
# no fused multiply-add contraction: the same rounding as the interpreter on every CPU
_OPTIMISATION_FLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")


@dataclass(frozen=True)
class Evaluator:
    """A CasADi function ready to call and how it is evaluated.

    ``backend`` is ``"compiled"`` (a shared library built by ``compiler`` from CasADi's generated
    C, cached by content hash in :func:`cache_folder`) or ``"interpreted"`` (CasADi's
    expression-graph virtual machine); ``detail`` says which compiler and library, or why not.
    """

    function: Any
    backend: str
    detail: str


def cache_folder() -> Any:
    """The user cache folder of compiled tuning functions (``$XDG_CACHE_HOME/mrba_tune``, on
    macOS ``~/Library/Caches/mrba_tune``, on Windows ``%LOCALAPPDATA%\\mrba_tune\\cache``)."""
    import os
    import sys
    from pathlib import Path

    if sys.platform == "win32":
        root = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
        return root / "mrba_tune" / "cache"
    if sys.platform == "darwin":
        return Path.home() / "Library" / "Caches" / "mrba_tune"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mrba_tune"


def find_c_compiler(compiler: str | None = "auto") -> str | None:
    """Path of the C compiler to use: ``"auto"`` tries ``$CC``, gcc, cc, clang; ``"none"`` (or
    None) never compiles; any other value is a compiler name or path (None if not found)."""
    import os
    import shutil

    if compiler is None or compiler == NO_COMPILER:
        return None
    if compiler != "auto":
        return shutil.which(compiler)
    for name in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if name and (found := shutil.which(name)):
            return found
    return None


def compile_function(function: Any, compiler: str | None = "auto") -> Evaluator:
    """``function`` compiled to a shared library with the C compiler, or interpreted if none.

    The library is cached by the SHA-256 of the generated C source, the compiler and its flags,
    so one problem shape is compiled once per machine; a failed compilation falls back to the
    interpreter (and says why in ``detail``).
    """
    import hashlib
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    import casadi as ca

    cc = find_c_compiler(compiler)
    if cc is None:
        if compiler in (None, NO_COMPILER):
            reason = "compilation off"
        elif compiler == "auto":
            reason = "no C compiler found"
        else:
            reason = f"C compiler {compiler!r} not found"
        return Evaluator(function, "interpreted", f"CasADi interpreter ({reason})")
    name = function.name()
    suffix = ".dll" if sys.platform == "win32" else ".so"
    try:
        with tempfile.TemporaryDirectory(prefix="mrba_tune_codegen_") as scratch:
            generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            generator.add(function)
            generator.generate(scratch + os.sep)
            source = (Path(scratch) / f"{name}.c").read_bytes()
        identity = [source, cc.encode(), " ".join(_OPTIMISATION_FLAGS).encode()]
        identity.append(str(getattr(ca, "__version__", "")).encode())  # CasADi that loads it
        digest = hashlib.sha256(b"\0".join(identity)).hexdigest()[:20]
        folder = cache_folder()
        library = folder / f"{name}_{digest}{suffix}"
        cached = library.exists()
        if not cached:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder, prefix=".build_") as build:
                c_file = Path(build) / f"{name}.c"
                c_file.write_bytes(source)
                target = Path(build) / f"{name}{suffix}"
                subprocess.run(
                    [cc, *_OPTIMISATION_FLAGS, str(c_file), "-o", str(target), "-lm"],
                    check=True,
                    capture_output=True,
                    timeout=600,
                )
                os.replace(target, library)  # atomic: a half-written library is never loaded
        evaluator = ca.external(name, str(library))
    except (OSError, subprocess.SubprocessError, RuntimeError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error)
        return Evaluator(
            function, "interpreted", f"CasADi interpreter (compilation failed: {first_line})"
        )
    how = "cached" if cached else "built"
    return Evaluator(evaluator, "compiled", f"{Path(cc).name} {_OPTIMISATION_FLAGS[0]}, {how}")
