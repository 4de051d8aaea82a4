"""Linearised stability of the user-following loop: observer poles, closed-loop poles, the
largest computation delay that stays stable, and the safety check a gain set must pass.

Feedback linearisation decouples the loop into two single-input axes (x and y) that are
identical in structure (DESIGN.md; linearised about the set-point with identical wheels, the
wheel-speed loop acts on v_x and v_y alike). Each axis is analysed at the controller period
``h = 1 / sample_rate_hz`` as one linear discrete-time map ``s[k+1] = A s[k]``. The loop, per
sample, in the order of the closed-loop specification (COMMON.md)::

    e[k]      = x[k]                          tracking error (the set-point offset is affine
                                              and does not change stability)
    v[k]      = -k e[k] - d_hat[k]            proposed law (k = sqrt(q / r)), or the PID law
    observer  (fed the v computed at this step, e_o = x_hat - x):
      discrete:    x_hat[k+1] = x_hat + h (v + d_hat) - beta_1 e_o
                   d_hat[k+1] = d_hat - beta_2 e_o
      continuous:  x_hat[k+1] = x_hat + h (v + d_hat - beta_1 e_o)
                   d_hat[k+1] = d_hat - h beta_2 e_o
    delay     v_applied[k] = v[k - n]         n = delay_samples (a shift register of n states)
    plant     x[k+1] = x[k] + h v_applied[k]  feedback-linearised integrator (d = 0: the human
                                              input is an exogenous signal, not a state)

With the actuator (:class:`ActuatorModel`) the applied velocity is not ``v_applied`` but the
output of the drive's wheel-speed loop, with ``w_ref[k] = v_applied[k]`` (the wheel radius scales
reference and response alike and cancels)::

    w_meas[k] = s[k] / h                      encoder speed: backward difference of the angle,
                                              s[k] = angle travelled over [t_k-1, t_k)
    V[k]      = kp (w_ref - w_meas) + ki I[k] (+ (b / k_u) w_ref with feed-forward)
    I[k+1]    = I[k] + h (w_ref[k] - w_meas[k])
    J w' = k_u V - b w over [t_k, t_k+1) with V held (exact zero-order-hold solution):
    w[k+1]    = a w[k] + g V[k],   s[k+1] = c1 w[k] + c2 V[k],   x[k+1] = x[k] + s[k+1]

PID law (per axis, the baseline; anti-windup is inactive in the linear regime)::

    D[k]   = alpha D[k-1] + (1 - alpha) (e[k] - e[k-1]) / h,   alpha = exp(-2 pi f_c h)
    v[k]   = -(kp e[k] + ki I[k] + kd D[k]),                    I[k+1] = I[k] + h e[k]

The matrix builders return plain numpy arrays; :func:`closed_loop_matrix_casadi` builds the same
matrix with CasADi ``SX`` entries (symbolic k and beta) for the tuner.

Stability means spectral radius < 1; "with margin" means spectral radius <= 1 - margin.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from mrba_tune.gains import GainSet
    from mrba_tune.motor_model import MotorModel
    from mrba_tune.robot import RobotConfig

OBSERVER_FORMS = ("discrete", "continuous")
AXES = ("x", "y")

#: Default stability margin: spectral radius <= 1 - margin. At 200 Hz, 0.005 means the slowest
#: mode decays at least at 1.0 1/s (time constant <= 1 s).
DEFAULT_MARGIN = 0.005
#: The loop must also stay stable with this many samples of delay beyond the nominal one, so a
#: late sample (timing jitter, a slow cycle) cannot destabilise it.
DEFAULT_EXTRA_DELAY_SAMPLES = 1
DEFAULT_DELAY_LIMIT = 50
#: Margin required of the loop that includes the wheel-speed loop. The drive PI cancels the
#: wheel's mechanical pole b / J, which leaves a slow mode near exp(-h b / J) that no controller
#: gain can move; so this margin only excludes a near-marginal loop (decay >= 0.1 1/s at 200 Hz).
DEFAULT_ACTUATOR_MARGIN = 0.0005


# --------------------------------------------------------------------------------------------
# Observer poles and the bandwidth parameterisation
# --------------------------------------------------------------------------------------------


def observer_error_matrix(
    beta_1: float, beta_2: float, form: str, period_s: float
) -> NDArray[np.float64]:
    """Estimation-error dynamics ``[e, e_d][k+1] = M [e, e_d][k]`` of one LESO, shape (2, 2).

    ``e = x_hat - x`` and ``e_d = d_hat - d`` for a constant human input d. Discrete form:
    ``[[1 - beta_1, h], [-beta_2, 1]]``; continuous form (forward Euler):
    ``[[1 - h beta_1, h], [-h beta_2, 1]]``.
    """
    _check_form(form)
    h = float(period_s)
    if form == "discrete":
        return np.array([[1.0 - beta_1, h], [-beta_2, 1.0]])
    return np.array([[1.0 - h * beta_1, h], [-h * beta_2, 1.0]])


def bandwidth_to_beta(bandwidth_rad_s: float, form: str, period_s: float) -> tuple[float, float]:
    """Observer gains (beta_1, beta_2) that put both observer poles at one frequency w_o.

    Continuous form (Gao): both roots of s^2 + beta_1 s + beta_2 at s = -w_o, so
    ``beta_1 = 2 w_o``, ``beta_2 = w_o^2``. Discrete form: both eigenvalues of
    ``[[1 - beta_1, h], [-beta_2, 1]]`` at ``p = exp(-w_o h)``; matching the characteristic
    polynomial ``z^2 - (2 - beta_1) z + (1 - beta_1 + h beta_2)`` with ``(z - p)^2`` gives
    ``beta_1 = 2 (1 - p)`` and ``beta_2 = (1 - p)^2 / h``.

    Parameters
    ----------
    bandwidth_rad_s : float
        w_o [rad/s], > 0.
    form : {"discrete", "continuous"}
    period_s : float
        Controller period h [s] (used by the discrete form only).
    """
    _check_form(form)
    w_o = float(bandwidth_rad_s)
    if form == "continuous":
        return (2.0 * w_o, w_o * w_o)
    one_minus_p = -math.expm1(-w_o * period_s)
    return (2.0 * one_minus_p, one_minus_p * one_minus_p / period_s)


@dataclass(frozen=True)
class ObserverPoles:
    """Poles of one LESO (one axis) under one reading of its gains.

    ``z_poles`` are the eigenvalues of the error dynamics as implemented at the controller rate.
    ``s_poles`` are the s-plane poles: for the discrete reading the equivalents ``ln(z) / h``;
    for the continuous reading the roots of ``s^2 + beta_1 s + beta_2`` (the ODE read literally).
    ``damping`` and ``natural_frequency_rad_s`` are the smallest damping ratio over the s poles and
    the largest |s|.
    """

    axis: str
    form: str
    beta_1: float
    beta_2: float
    z_poles: tuple[complex, ...]
    s_poles: tuple[complex, ...]
    damping: float
    natural_frequency_rad_s: float
    spectral_radius: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "axis": self.axis,
            "form": self.form,
            "beta_1": self.beta_1,
            "beta_2": self.beta_2,
            "z_poles": [[p.real, p.imag] for p in self.z_poles],
            "s_poles": [[p.real, p.imag] for p in self.s_poles],
            "damping": self.damping,
            "natural_frequency_rad_s": self.natural_frequency_rad_s,
            "spectral_radius": self.spectral_radius,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObserverPoles:
        return cls(
            axis=str(data["axis"]),
            form=str(data["form"]),
            beta_1=float(data["beta_1"]),
            beta_2=float(data["beta_2"]),
            z_poles=tuple(complex(re, im) for re, im in data["z_poles"]),
            s_poles=tuple(complex(re, im) for re, im in data["s_poles"]),
            damping=float(data["damping"]),
            natural_frequency_rad_s=float(data["natural_frequency_rad_s"]),
            spectral_radius=float(data["spectral_radius"]),
        )


def observer_pole_analysis(
    beta_1: float, beta_2: float, form: str, period_s: float, axis: str = "x"
) -> ObserverPoles:
    """Observer poles of one axis under one reading (see :class:`ObserverPoles`)."""
    z_poles = _sorted_poles(
        np.linalg.eigvals(observer_error_matrix(beta_1, beta_2, form, period_s))
    )
    if form == "discrete":
        s_poles = _sorted_poles(np.log(z_poles.astype(complex)) / period_s)
    else:
        s_poles = _sorted_poles(np.roots([1.0, beta_1, beta_2]).astype(complex))
    magnitudes = np.abs(s_poles)
    dampings = np.where(
        magnitudes > 0.0, -s_poles.real / np.where(magnitudes > 0, magnitudes, 1), 0
    )
    return ObserverPoles(
        axis=axis,
        form=form,
        beta_1=float(beta_1),
        beta_2=float(beta_2),
        z_poles=tuple(complex(p) for p in z_poles),
        s_poles=tuple(complex(p) for p in s_poles),
        damping=float(np.min(dampings)),
        natural_frequency_rad_s=float(np.max(magnitudes)),
        spectral_radius=float(np.max(np.abs(z_poles))),
    )


@dataclass(frozen=True)
class ObserverAnalysis:
    """Observer poles of both axes under both readings of the gains.

    ``form`` is the reading the gain set declares (the one the controller runs); the other
    reading is reported for comparison (DESIGN.md: the paper's numbers read as continuous-time
    gains give damping 0.06).
    """

    form: str
    sample_rate_hz: float
    readings: tuple[ObserverPoles, ...]

    def reading(self, axis: str, form: str | None = None) -> ObserverPoles:
        """The poles of ``axis`` ('x' or 'y') under ``form`` (default: the gain set's form)."""
        wanted = self.form if form is None else form
        for entry in self.readings:
            if entry.axis == axis and entry.form == wanted:
                return entry
        raise KeyError(f"no observer reading for axis {axis!r}, form {wanted!r}")

    @property
    def active(self) -> tuple[ObserverPoles, ObserverPoles]:
        """(x, y) poles under the gain set's own form."""
        return (self.reading("x"), self.reading("y"))

    @property
    def spectral_radius(self) -> float:
        """Largest |z| over both axes under the gain set's own form."""
        return max(entry.spectral_radius for entry in self.active)

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "form": self.form,
            "sample_rate_hz": self.sample_rate_hz,
            "readings": [entry.to_dict() for entry in self.readings],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObserverAnalysis:
        return cls(
            form=str(data["form"]),
            sample_rate_hz=float(data["sample_rate_hz"]),
            readings=tuple(ObserverPoles.from_dict(entry) for entry in data["readings"]),
        )


def observer_poles(gains: GainSet) -> ObserverAnalysis:
    """Observer poles of a gain set: axes x (beta_1, beta_2) and y (beta_3, beta_4), both forms.

    Examples
    --------
    >>> from mrba_tune.gains import paper_gains
    >>> analysis = observer_poles(paper_gains())
    >>> [round(abs(p), 4) for p in analysis.reading("x").z_poles]
    [0.5774, 0.5774]
    >>> round(analysis.reading("x", "continuous").damping, 3)
    0.061
    """
    period = 1.0 / gains.sample_rate_hz
    pairs = {"x": gains.beta[0:2], "y": gains.beta[2:4]}
    readings = tuple(
        observer_pole_analysis(pairs[axis][0], pairs[axis][1], form, period, axis)
        for axis in AXES
        for form in OBSERVER_FORMS
    )
    return ObserverAnalysis(gains.observer_form, float(gains.sample_rate_hz), readings)


# --------------------------------------------------------------------------------------------
# The actuator: the drive's wheel-speed PI loop on the first-order wheel
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ActuatorModel:
    """Linear part of one wheel and its drive PI loop (SI units).

    The wheel is ``inertia w' = input_gain V - viscous_friction w`` (Coulomb friction and the
    torque offset are constant or sign-dependent and drop out of the linearisation; the
    feed-forward cancels them in steady state). The drive PI is
    ``V = kp (w_ref - w_meas) + ki int(w_ref - w_meas) dt [+ (b / k_u) w_ref]`` with
    ``b = viscous_friction`` and ``k_u = input_gain``.
    """

    inertia: float
    input_gain: float
    viscous_friction: float
    drive_kp_V_s_rad: float
    drive_ki_V_rad: float
    feedforward: bool = True

    def zoh_coefficients(self, period_s: float) -> tuple[float, float, float, float]:
        """(a, g, c1, c2) of the exact held-voltage step over one period h.

        ``w[k+1] = a w[k] + g V[k]`` and the angle travelled ``s[k+1] = c1 w[k] + c2 V[k]``.
        """
        h = float(period_s)
        rate = self.viscous_friction / self.inertia  # b / J [1/s]
        drive = self.input_gain / self.inertia  # k_u / J [rad/(s^2 V)]
        x = rate * h
        if x == 0.0:
            return (1.0, drive * h, h, drive * h * h / 2.0)
        one_minus_a = -math.expm1(-x)
        # (x - (1 - exp(-x))) / x^2, by its series where the subtraction would cancel.
        excess = 0.5 - x / 6.0 + x * x / 24.0 if x < 1e-4 else (x - one_minus_a) / (x * x)
        return (
            1.0 - one_minus_a,
            drive * one_minus_a / rate,
            one_minus_a / rate,
            drive * h * h * excess,
        )

    @classmethod
    def from_wheel(
        cls,
        inertia: float,
        input_gain: float,
        viscous_friction: float,
        drive_bandwidth_rad_s: float,
        feedforward: bool = True,
    ) -> ActuatorModel:
        """The wheel plus the drive PI designed by :func:`mrba_tune.robot.drive_pi_gains`."""
        from mrba_tune.drive import drive_pi_gains

        kp, ki = drive_pi_gains(inertia, input_gain, viscous_friction, drive_bandwidth_rad_s)
        return cls(
            float(inertia),
            float(input_gain),
            float(viscous_friction),
            float(kp),
            float(ki),
            bool(feedforward),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "inertia": self.inertia,
            "input_gain": self.input_gain,
            "viscous_friction": self.viscous_friction,
            "drive_kp_V_s_rad": self.drive_kp_V_s_rad,
            "drive_ki_V_rad": self.drive_ki_V_rad,
            "feedforward": self.feedforward,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ActuatorModel:
        return cls(
            float(data["inertia"]),
            float(data["input_gain"]),
            float(data["viscous_friction"]),
            float(data["drive_kp_V_s_rad"]),
            float(data["drive_ki_V_rad"]),
            bool(data["feedforward"]),
        )


def actuators_from_model(model: MotorModel, robot: RobotConfig) -> tuple[ActuatorModel, ...]:
    """One :class:`ActuatorModel` per wheel channel of a motor model, with the robot's drive PI.

    The loop is checked against every wheel (the worst one decides).
    """
    return tuple(
        ActuatorModel.from_wheel(
            channel.value("inertia"),
            channel.value("input_gain"),
            channel.value("viscous_friction"),
            robot.drive.bandwidth_rad_s,
            robot.drive.feedforward,
        )
        for channel in model.channels.values()
    )


# --------------------------------------------------------------------------------------------
# The closed-loop matrix of one axis
# --------------------------------------------------------------------------------------------


class _Linear:
    """A linear combination of state components: {state index: coefficient}.

    Coefficients may be floats or CasADi expressions, so one description of the loop builds both
    the numeric and the symbolic matrix.
    """

    def __init__(self, terms: dict[int, Any] | None = None) -> None:
        self.terms: dict[int, Any] = dict(terms or {})

    def __add__(self, other: _Linear) -> _Linear:
        terms = dict(self.terms)
        for index, coefficient in other.terms.items():
            terms[index] = terms[index] + coefficient if index in terms else coefficient
        return _Linear(terms)

    def __neg__(self) -> _Linear:
        return _Linear({index: -c for index, c in self.terms.items()})

    def __sub__(self, other: _Linear) -> _Linear:
        return self + (-other)

    def __mul__(self, scalar: Any) -> _Linear:
        return _Linear({index: c * scalar for index, c in self.terms.items()})

    __rmul__ = __mul__


def _states(names: Sequence[str]) -> dict[str, _Linear]:
    return {name: _Linear({index: 1.0}) for index, name in enumerate(names)}


def _delay_names(delay_samples: int) -> list[str]:
    return [f"v_delayed_{j}" for j in range(1, delay_samples + 1)]


_ACTUATOR_NAMES = ["wheel_speed", "wheel_angle_step", "drive_integral"]


def _apply_delay_and_plant(
    state: dict[str, _Linear],
    v: _Linear,
    delay_samples: int,
    period_s: float,
    actuator: ActuatorModel | None,
) -> dict[str, _Linear]:
    """Next values of the delay line, the actuator and the plant (see the module docstring)."""
    h = period_s
    following: dict[str, _Linear] = {}
    applied = v if delay_samples == 0 else state[f"v_delayed_{delay_samples}"]
    for j in range(delay_samples, 0, -1):
        following[f"v_delayed_{j}"] = v if j == 1 else state[f"v_delayed_{j - 1}"]
    if actuator is None:
        following["x"] = state["x"] + h * applied
        return following
    a, g, c1, c2 = actuator.zoh_coefficients(h)
    w_ref = applied
    speed_error = w_ref - state["wheel_angle_step"] * (1.0 / h)
    voltage = (
        actuator.drive_kp_V_s_rad * speed_error + actuator.drive_ki_V_rad * state["drive_integral"]
    )
    if actuator.feedforward:
        voltage = voltage + (actuator.viscous_friction / actuator.input_gain) * w_ref
    following["drive_integral"] = state["drive_integral"] + h * speed_error
    following["wheel_speed"] = a * state["wheel_speed"] + g * voltage
    step = c1 * state["wheel_speed"] + c2 * voltage
    following["wheel_angle_step"] = step
    following["x"] = state["x"] + step
    return following


def closed_loop_state_names(
    delay_samples: int, actuator: bool = False, controller: str = "proposed"
) -> tuple[str, ...]:
    """Names of the state components, in the order of the rows of the closed-loop matrix."""
    core = (
        ["x", "x_hat", "d_hat"]
        if controller == "proposed"
        else ["x", "integral", "derivative", "e_previous"]
    )
    return tuple(core + _delay_names(delay_samples) + (_ACTUATOR_NAMES if actuator else []))


def _proposed_rows(
    k: Any,
    beta_1: Any,
    beta_2: Any,
    form: str,
    period_s: float,
    delay_samples: int,
    actuator: ActuatorModel | None,
) -> tuple[tuple[str, ...], dict[str, _Linear]]:
    _check_form(form)
    _check_delay(delay_samples)
    names = closed_loop_state_names(delay_samples, actuator is not None, "proposed")
    s = _states(names)
    h = period_s
    v = -(k * s["x"]) - s["d_hat"]
    e_obs = s["x_hat"] - s["x"]
    following = _apply_delay_and_plant(s, v, delay_samples, h, actuator)
    if form == "discrete":
        following["x_hat"] = s["x_hat"] + h * (v + s["d_hat"]) - beta_1 * e_obs
        following["d_hat"] = s["d_hat"] - beta_2 * e_obs
    else:
        following["x_hat"] = s["x_hat"] + h * (v + s["d_hat"] - beta_1 * e_obs)
        following["d_hat"] = s["d_hat"] - (h * beta_2) * e_obs
    return names, following


def _pid_rows(
    kp: Any,
    ki: Any,
    kd: Any,
    derivative_filter_hz: float,
    period_s: float,
    delay_samples: int,
    actuator: ActuatorModel | None,
) -> tuple[tuple[str, ...], dict[str, _Linear]]:
    _check_delay(delay_samples)
    names = closed_loop_state_names(delay_samples, actuator is not None, "pid")
    s = _states(names)
    h = period_s
    alpha = math.exp(-2.0 * math.pi * derivative_filter_hz * h)
    e = s["x"]
    derivative = alpha * s["derivative"] + ((1.0 - alpha) / h) * (e - s["e_previous"])
    v = -(kp * e + ki * s["integral"] + kd * derivative)
    following = _apply_delay_and_plant(s, v, delay_samples, h, actuator)
    following["integral"] = s["integral"] + h * e
    following["derivative"] = derivative
    following["e_previous"] = e
    return names, following


def _assemble(
    names: tuple[str, ...], following: dict[str, _Linear], zero: Any, build: Callable[..., Any]
) -> Any:
    size = len(names)
    rows = []
    for name in names:
        row = [zero] * size
        for index, coefficient in following[name].terms.items():
            row[index] = coefficient
        rows.append(row)
    return build(rows)


def closed_loop_matrix(
    k: float,
    beta_pair: tuple[float, float],
    form: str,
    period_s: float,
    delay_samples: int = 0,
    actuator: ActuatorModel | None = None,
) -> NDArray[np.float64]:
    """The closed-loop map ``s[k+1] = A s[k]`` of one axis under the proposed law.

    Parameters
    ----------
    k : float
        LQR gain of the axis, k = sqrt(q / r) [1/s].
    beta_pair : (float, float)
        (beta_1, beta_2) of the axis's LESO, in the units of ``form``.
    form : {"discrete", "continuous"}
        Reading of the observer gains (module docstring).
    period_s : float
        Controller period h [s].
    delay_samples : int
        Computation delay n >= 0 in samples.
    actuator : ActuatorModel, optional
        Include the drive's wheel-speed loop and the wheel's lag.

    Returns
    -------
    ndarray, shape (m, m)
        m = 3 + n (+ 3 with the actuator); state order :func:`closed_loop_state_names`.
    """
    names, following = _proposed_rows(
        float(k),
        float(beta_pair[0]),
        float(beta_pair[1]),
        form,
        float(period_s),
        int(delay_samples),
        actuator,
    )
    return np.asarray(_assemble(names, following, 0.0, np.array), dtype=float)


def closed_loop_matrix_casadi(
    k: Any,
    beta_pair: tuple[Any, Any],
    form: str,
    period_s: float,
    delay_samples: int = 0,
    actuator: ActuatorModel | None = None,
) -> Any:
    """:func:`closed_loop_matrix` with CasADi ``SX``/``MX`` k and beta: a symbolic (m, m) matrix."""
    import casadi

    names, following = _proposed_rows(
        k, beta_pair[0], beta_pair[1], form, float(period_s), int(delay_samples), actuator
    )
    return _assemble(names, following, 0.0, lambda rows: casadi.blockcat(rows))


def pid_closed_loop_matrix(
    kp: float,
    ki: float,
    kd: float,
    derivative_filter_hz: float,
    period_s: float,
    delay_samples: int = 0,
    actuator: ActuatorModel | None = None,
) -> NDArray[np.float64]:
    """The closed-loop map of one axis under the PID baseline (module docstring), shape (m, m).

    m = 4 + n (+ 3 with the actuator); state order ``closed_loop_state_names(n, ..., "pid")``.
    """
    names, following = _pid_rows(
        float(kp),
        float(ki),
        float(kd),
        float(derivative_filter_hz),
        float(period_s),
        int(delay_samples),
        actuator,
    )
    return np.asarray(_assemble(names, following, 0.0, np.array), dtype=float)


def pid_closed_loop_matrix_casadi(
    kp: Any,
    ki: Any,
    kd: Any,
    derivative_filter_hz: float,
    period_s: float,
    delay_samples: int = 0,
    actuator: ActuatorModel | None = None,
) -> Any:
    """:func:`pid_closed_loop_matrix` with CasADi kp, ki, kd (the filter cut-off stays numeric)."""
    import casadi

    names, following = _pid_rows(
        kp, ki, kd, float(derivative_filter_hz), float(period_s), int(delay_samples), actuator
    )
    return _assemble(names, following, 0.0, lambda rows: casadi.blockcat(rows))


def axis_closed_loop_matrix(
    gains: GainSet, axis: str, delay_samples: int = 0, actuator: ActuatorModel | None = None
) -> NDArray[np.float64]:
    """The closed-loop matrix of axis 'x' or 'y' of a gain set (proposed or PID)."""
    index = AXES.index(axis)
    period = 1.0 / gains.sample_rate_hz
    if gains.controller == "pid":
        if gains.pid is None:
            raise ValueError("controller 'pid' needs PID gains")
        pid = gains.pid
        return pid_closed_loop_matrix(
            pid.kp[index],
            pid.ki[index],
            pid.kd[index],
            pid.derivative_filter_hz,
            period,
            delay_samples,
            actuator,
        )
    beta_pair = (gains.beta[2 * index], gains.beta[2 * index + 1])
    return closed_loop_matrix(
        gains.k[index], beta_pair, gains.observer_form, period, delay_samples, actuator
    )


def closed_loop_poles(
    gains: GainSet, delay_samples: int = 0, actuator: ActuatorModel | None = None
) -> NDArray[np.complex128]:
    """Closed-loop z-plane poles of both axes, shape (2 m,): the x axis's m poles, then y's.

    Each axis's poles are sorted by decreasing magnitude.
    """
    return np.concatenate(
        [
            _sorted_poles(
                np.linalg.eigvals(axis_closed_loop_matrix(gains, axis, delay_samples, actuator))
            )
            for axis in AXES
        ]
    )


def spectral_radius(
    gains: GainSet, delay_samples: int = 0, actuator: ActuatorModel | None = None
) -> float:
    """Largest closed-loop |z| over both axes; the loop is stable iff it is < 1."""
    return float(np.max(np.abs(closed_loop_poles(gains, delay_samples, actuator))))


def max_stable_delay(
    gains: GainSet, actuator: ActuatorModel | None = None, limit: int = DEFAULT_DELAY_LIMIT
) -> int:
    """The largest n <= ``limit`` such that every delay 0..n samples gives a stable loop.

    Returns -1 if the loop is unstable without delay, and ``limit`` if it is stable up to the
    limit (then the true value is at least ``limit``).
    """
    for delay in range(limit + 1):
        if spectral_radius(gains, delay, actuator) >= 1.0:
            return delay - 1
    return limit


def delay_sweep(
    gains: GainSet, delays: Sequence[int], actuator: ActuatorModel | None = None
) -> tuple[float, ...]:
    """Spectral radius for each delay in ``delays`` (for a report table or plot)."""
    return tuple(spectral_radius(gains, int(delay), actuator) for delay in delays)


# --------------------------------------------------------------------------------------------
# The safety check
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SafetyCheck:
    """One named check: its value, the threshold it is held to, and a sentence for the user."""

    name: str
    passed: bool
    message: str
    value: float | None = None
    threshold: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "passed": self.passed,
            "message": self.message,
            "value": self.value,
            "threshold": self.threshold,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SafetyCheck:
        return cls(
            str(data["name"]),
            bool(data["passed"]),
            str(data["message"]),
            None if data.get("value") is None else float(data["value"]),
            None if data.get("threshold") is None else float(data["threshold"]),
        )


@dataclass(frozen=True)
class SafetyReport:
    """The outcome of :func:`check_gains`: every check, and the loop figures behind them.

    ``spectral_radius`` and ``max_stable_delay`` are those of the loop with the ideal actuator
    at the nominal delay; ``actuator_spectral_radius`` and ``actuator_max_stable_delay`` the
    worst over the wheel-speed loops checked (None when none was given, or when the gains were
    too malformed to build the loop).
    """

    passed: bool
    controller: str
    delay_samples: int
    margin: float
    extra_delay_samples: int
    actuator_included: bool
    spectral_radius: float | None
    max_stable_delay: int | None
    observer_spectral_radius: float | None
    checks: tuple[SafetyCheck, ...] = field(default_factory=tuple)
    actuator_margin: float = DEFAULT_ACTUATOR_MARGIN
    actuator_spectral_radius: float | None = None
    actuator_max_stable_delay: int | None = None

    @property
    def failures(self) -> tuple[SafetyCheck, ...]:
        return tuple(check for check in self.checks if not check.passed)

    def summary(self) -> str:
        """One line: 'passed' or the failed checks' messages joined by '; '."""
        if self.passed:
            return "passed"
        return "; ".join(check.message for check in self.failures)

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": self.passed,
            "controller": self.controller,
            "delay_samples": self.delay_samples,
            "margin": self.margin,
            "extra_delay_samples": self.extra_delay_samples,
            "actuator_included": self.actuator_included,
            "spectral_radius": self.spectral_radius,
            "max_stable_delay": self.max_stable_delay,
            "observer_spectral_radius": self.observer_spectral_radius,
            "checks": [check.to_dict() for check in self.checks],
            "actuator_margin": self.actuator_margin,
            "actuator_spectral_radius": self.actuator_spectral_radius,
            "actuator_max_stable_delay": self.actuator_max_stable_delay,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SafetyReport:
        def optional_float(value: Any) -> float | None:
            return None if value is None else float(value)

        return cls(
            passed=bool(data["passed"]),
            controller=str(data["controller"]),
            delay_samples=int(data["delay_samples"]),
            margin=float(data["margin"]),
            extra_delay_samples=int(data["extra_delay_samples"]),
            actuator_included=bool(data["actuator_included"]),
            spectral_radius=optional_float(data["spectral_radius"]),
            max_stable_delay=None
            if data["max_stable_delay"] is None
            else int(data["max_stable_delay"]),
            observer_spectral_radius=optional_float(data["observer_spectral_radius"]),
            checks=tuple(SafetyCheck.from_dict(entry) for entry in data["checks"]),
            actuator_margin=float(data["actuator_margin"]),
            actuator_spectral_radius=optional_float(data["actuator_spectral_radius"]),
            actuator_max_stable_delay=None
            if data["actuator_max_stable_delay"] is None
            else int(data["actuator_max_stable_delay"]),
        )


def _finite_positive(value: Any) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


def check_gains(
    gains: GainSet,
    delay_samples: int = 0,
    actuator: ActuatorModel | Sequence[ActuatorModel] | None = None,
    margin: float = DEFAULT_MARGIN,
    actuator_margin: float = DEFAULT_ACTUATOR_MARGIN,
    extra_delay_samples: int = DEFAULT_EXTRA_DELAY_SAMPLES,
    delay_limit: int = DEFAULT_DELAY_LIMIT,
) -> SafetyReport:
    """Check that a gain set is safe to run: the checks the export and the gain file enforce.

    Checks, each reported by name:

    - ``sample_rate``: the rate is positive and finite;
    - ``lqr_gain``: k_x, k_y positive and finite (proposed controller);
    - ``limits``: speed limits positive and finite; 0 < min_x_m < setpoint x;
    - ``observer``: LESO error dynamics of the declared form have spectral radius
      <= 1 - margin on both axes (proposed controller);
    - ``closed_loop``: the linearised loop with the ideal actuator at ``delay_samples`` has
      spectral radius <= 1 - margin;
    - ``closed_loop_actuator`` (when actuators are given): the loop including each wheel-speed
      loop has spectral radius <= 1 - actuator_margin (see :data:`DEFAULT_ACTUATOR_MARGIN`);
    - ``delay_robustness``: the loop (with the actuators if given) is still stable
      (radius < 1) with ``delay_samples + extra_delay_samples`` samples of delay.

    Parameters
    ----------
    gains : GainSet
    delay_samples : int
        Nominal computation delay [samples] of the robot the gains are for.
    actuator : ActuatorModel or sequence of them, optional
        Wheel-speed loops to include (one per wheel); the worst decides.
    margin : float
        Required stability margin: spectral radius <= 1 - margin.
    actuator_margin : float
        Required margin of the loop including the wheel-speed loop.
    extra_delay_samples : int
        Extra delay the loop must tolerate.
    delay_limit : int
        Search limit of :func:`max_stable_delay`.
    """
    checks: list[SafetyCheck] = []
    if actuator is None:
        actuators: tuple[ActuatorModel | None, ...] = (None,)
    elif isinstance(actuator, ActuatorModel):
        actuators = (actuator,)
    else:
        actuators = tuple(actuator) or (None,)

    rate_ok = _finite_positive(gains.sample_rate_hz)
    checks.append(
        SafetyCheck(
            "sample_rate",
            rate_ok,
            "sample rate is positive and finite"
            if rate_ok
            else f"sample_rate_hz must be positive and finite, found {gains.sample_rate_hz!r}",
        )
    )
    structure_ok = rate_ok
    if gains.controller == "proposed":
        try:
            k_values = gains.k
            k_ok = all(_finite_positive(value) for value in k_values)
        except (ValueError, TypeError, ZeroDivisionError):
            k_values, k_ok = (math.nan, math.nan), False
        checks.append(
            SafetyCheck(
                "lqr_gain",
                k_ok,
                "K is positive and finite"
                if k_ok
                else f"K = {k_values} must be positive and finite (check Q and R)",
            )
        )
        betas_ok = all(_finite_positive(value) for value in gains.beta)
        structure_ok = structure_ok and k_ok and betas_ok and gains.observer_form in OBSERVER_FORMS
        if not betas_ok:
            checks.append(
                SafetyCheck(
                    "observer", False, f"observer gains {gains.beta} must be positive and finite"
                )
            )
    else:
        pid = gains.pid
        pid_ok = (
            pid is not None
            and all(
                isinstance(value, (int, float)) and math.isfinite(value) and value >= 0
                for value in (*pid.kp, *pid.ki, *pid.kd)
            )
            and _finite_positive(pid.derivative_filter_hz)
        )
        checks.append(
            SafetyCheck(
                "pid_gains",
                bool(pid_ok),
                "PID gains are finite and non-negative"
                if pid_ok
                else "PID gains must be present, finite and non-negative, with a positive filter",
            )
        )
        structure_ok = structure_ok and bool(pid_ok)

    limits = gains.limits
    limits_ok = (
        _finite_positive(limits.max_linear_speed_m_s)
        and _finite_positive(limits.max_angular_speed_rad_s)
        and _finite_positive(limits.min_x_m)
        and isinstance(gains.setpoint_x_m, (int, float))
        and limits.min_x_m < gains.setpoint_x_m
    )
    checks.append(
        SafetyCheck(
            "limits",
            bool(limits_ok),
            "limits are positive and finite, min_x_m below the set-point"
            if limits_ok
            else (
                "limits must be positive and finite with min_x_m < setpoint x_m; found "
                f"max_linear_speed_m_s={limits.max_linear_speed_m_s!r}, "
                f"max_angular_speed_rad_s={limits.max_angular_speed_rad_s!r}, "
                f"min_x_m={limits.min_x_m!r}, setpoint x_m={gains.setpoint_x_m!r}"
            ),
        )
    )

    radius: float | None = None
    worst_delay: int | None = None
    actuator_radius: float | None = None
    actuator_delay: int | None = None
    has_actuator = actuators[0] is not None
    observer_radius: float | None = None
    bound = 1.0 - margin
    if structure_ok:
        if gains.controller == "proposed":
            analysis = observer_poles(gains)
            observer_radius = analysis.spectral_radius
            observer_ok = observer_radius <= bound
            checks.append(
                SafetyCheck(
                    "observer",
                    observer_ok,
                    f"observer ({gains.observer_form} form) spectral radius "
                    f"{observer_radius:.4f} {'<=' if observer_ok else '>'} {bound:.4f} "
                    f"(damping {min(p.damping for p in analysis.active):.3f})",
                    observer_radius,
                    bound,
                )
            )
        radius = spectral_radius(gains, delay_samples)
        loop_ok = radius <= bound
        checks.append(
            SafetyCheck(
                "closed_loop",
                loop_ok,
                f"closed-loop spectral radius {radius:.4f} {'<=' if loop_ok else '>'} "
                f"{bound:.4f} at {delay_samples} samples of delay (ideal actuator)",
                radius,
                bound,
            )
        )
        worst_delay = max_stable_delay(gains, None, delay_limit)
        if has_actuator:
            actuator_bound = 1.0 - actuator_margin
            actuator_radius = max(spectral_radius(gains, delay_samples, unit) for unit in actuators)
            actuator_ok = actuator_radius <= actuator_bound
            checks.append(
                SafetyCheck(
                    "closed_loop_actuator",
                    actuator_ok,
                    f"closed-loop spectral radius with the wheel-speed loop {actuator_radius:.4f} "
                    f"{'<=' if actuator_ok else '>'} {actuator_bound:.4f} at {delay_samples} "
                    "samples of delay",
                    actuator_radius,
                    actuator_bound,
                )
            )
            actuator_delay = min(max_stable_delay(gains, unit, delay_limit) for unit in actuators)
        late = delay_samples + extra_delay_samples
        late_radius = max(spectral_radius(gains, late, unit) for unit in actuators)
        late_ok = late_radius < 1.0
        checks.append(
            SafetyCheck(
                "delay_robustness",
                late_ok,
                f"with {late} samples of delay "
                f"({'with the wheel-speed loop' if has_actuator else 'ideal actuator'}) the "
                f"spectral radius is {late_radius:.4f} "
                f"({'stable' if late_ok else 'unstable'}; required < 1)",
                late_radius,
                1.0,
            )
        )

    return SafetyReport(
        passed=all(check.passed for check in checks),
        controller=gains.controller,
        delay_samples=int(delay_samples),
        margin=float(margin),
        extra_delay_samples=int(extra_delay_samples),
        actuator_included=has_actuator,
        actuator_margin=float(actuator_margin),
        spectral_radius=radius,
        max_stable_delay=worst_delay,
        actuator_spectral_radius=actuator_radius,
        actuator_max_stable_delay=actuator_delay,
        observer_spectral_radius=observer_radius,
        checks=tuple(checks),
    )


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _check_form(form: str) -> None:
    if form not in OBSERVER_FORMS:
        raise ValueError(f"unknown observer form {form!r}; expected one of {list(OBSERVER_FORMS)}")


def _check_delay(delay_samples: int) -> None:
    if delay_samples < 0:
        raise ValueError(f"delay_samples must be >= 0, found {delay_samples}")


def _sorted_poles(poles: NDArray[Any]) -> NDArray[np.complex128]:
    """Poles by decreasing magnitude, then increasing imaginary part (a stable, total order)."""
    poles = np.asarray(poles, dtype=complex)
    order = np.lexsort((poles.imag, -np.abs(poles)))
    return poles[order]
