"""Linearised stability of the user-following loop on the one plant: observer poles, closed-loop
poles, the largest computation delay that stays stable, the robustness map over drive bandwidth
x delay x observer input, and the safety check a gain set must pass.

What "stable" means here. The loop is linearised; it is stable when the spectral radius (the
largest |z| of its closed-loop map) is below 1, whatever its distance from 1: 0.9976 is stable
(its slowest mode decays by a factor e in about 2 s at 200 Hz), 1.0001 is not. "With margin"
means spectral radius <= 1 - margin. The linear verdict says nothing about what happens when a
limit binds: voltage saturation of the drives, the controller's speed limits and the d_hat clamp
are outside it. A loop that is linearly stable can still lose the person when the drives
saturate and the observer, fed a v the base never executed, winds up: that is saturation
wind-up, a large-signal effect, not linear instability, and only the nonlinear simulation
(:mod:`mrba_tune.sim.closed_loop`) shows it.

The model, per axis. Feedback linearisation turns the loop into two single-input axes (x, y),
``x' = v + d``, with v = M(x) u and u = (v_r, w_r). About the set-point, with the *same wheel on
both sides*, the drive's speed loop filters v_r and w_r alike, so it filters v_x and v_y alike
and the axes decouple. The two wheels of an identified model are not exactly equal; each is put
on both sides in turn (:func:`single_wheel_plants`) and the worst result counts. The human
input d is exogenous (d = 0) and the set-point offset is affine: neither changes stability.
One controller sample of an axis, in the order of :func:`mrba_tune.sim.closed_loop.simulate`::

    v[k]      = -k x[k] - d_hat[k]            proposed law (k = sqrt(q / r)), or the PID law
    v_o[k]    = what the LESO is fed (``observer_input``):
                  applied:  v[k - n]           the command the base executes now (the default)
                  command:  v[k]               the v the law computed (the paper's eq. 14 read
                                               literally; ignores the delay)
                  measured: (x[k] - x[k-1]) / h  the base velocity from the wheel encoders over
                                               the last sample (ideal drive: v[k - n - 1])
    observer  (e_o = x_hat - x):
      discrete:    x_hat[k+1] = x_hat + h (v_o + d_hat) - beta_1 e_o
                   d_hat[k+1] = d_hat - beta_2 e_o
      continuous:  x_hat[k+1] = x_hat + h (v_o + d_hat - beta_1 e_o)
                   d_hat[k+1] = d_hat - h beta_2 e_o
    delay     v_applied[k] = v[k - n]         n = delay_samples: a shift register of n states
    plant     ideal drive:  x[k+1] = x[k] + h v_applied[k]
              speed loop:   x[k+1] = x[k] + (displacement of the drive over the sample)

The speed loop (:class:`LinearDrive`) mirrors :func:`mrba_tune.plant.model.advance_sample` in its
linear
regime: ``periods_per_sample`` drive ticks of period T_d per controller sample, the wheel-speed
reference w_ref = v_applied held over the sample (the wheel radius scales reference and response
alike and cancels)::

    w_est     = w (exact)  or  s_last / T_d (difference: the angle over the last drive period)
    w_f       = a w_f + (1 - a) w_est  with a = exp(-2 pi f_c T_d)  (only with a speed filter)
    V         = kp (w_ref - w_f) + ki I (+ (b / k_u) w_ref with feed-forward)
    I        += T_d (w_ref - w_f)
    J w' = k_u V - b w over T_d with V held (exact zero-order-hold step): w, s_last updated

Dropped by the linearisation: encoder quantisation, voltage saturation (and with it the
conditional integration), Coulomb friction and the torque offset (constant or sign-dependent;
the feed-forward cancels them in steady state), the controller's speed limits and the d_hat
clamp. The drive PI cancels the wheel's mechanical pole b / J, so a loop with a speed-loop drive
keeps a hidden mode near exp(-h b / J) (0.98 for J / b = 0.25 s at 200 Hz) that no controller
gain moves: it is stable and decays with the wheel's own time constant.

PID law (per axis, the baseline; anti-windup is inactive in the linear regime)::

    D[k]   = alpha D[k-1] + (1 - alpha) (e[k] - e[k-1]) / h,   alpha = exp(-2 pi f_c h)
    v[k]   = -(kp e[k] + ki I[k] + kd D[k]),                    I[k+1] = I[k] + h e[k]

Assumptions that are the toolkit's, not the paper's. The paper gives the controller (eqs. 3-14)
and a kinematic base; it describes no motor driver, no computation delay and no speed limits.
Everything else here is ours and is named so: the drive model and its presets
(:mod:`mrba_tune.plant.drive`: ``ideal`` is the paper's kinematic base, the others are speed loops
whose rate, bandwidth, speed estimate and filter are our choices), the computation delay n (the
paper has none: n = 0), the observer input (``command`` is the paper read literally;
``applied`` and ``measured`` are variants the toolkit adds once limits and delay exist), the
identical-wheel decoupling above, and the discrete reading of the observer gains (the paper's
numbers read as per-step gains; ``continuous`` is its equations read literally).

Check values (tested): the paper's gains, discrete form, LESO fed the computed v, ideal actuator:
spectral radius 0.9293, 0.9305, 0.9798 at 0, 1, 2 samples of delay; 1.0324 at 3.

The matrix builders return plain numpy arrays; :func:`closed_loop_matrix_casadi` and
:func:`pid_closed_loop_matrix_casadi` build the same matrices with CasADi entries (symbolic k and
beta; the drive's part numeric) for the tuner. The gain-set functions (:func:`spectral_radius`,
:func:`max_stable_delay`, :func:`check_gains`, :func:`robustness_map`) take the
:class:`~mrba_tune.plant.model.Plant` the simulators use; without a plant the actuator is ideal.

The spectral radius is the stability verdict only: with a speed-loop drive the wheel's mode pins
it near exp(-h b / J). How far a loop is from instability is measured by the loop margins
(:func:`loop_margins`: disk, gain, phase and delay margins at the plant input, and the peak gain
from the person's velocity to the error; :mod:`mrba_tune.control.margins`), which
:func:`check_gains` holds to documented floors.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import NDArray

from mrba_tune.control.kinds import OBSERVER_FORMS, OBSERVER_INPUTS, controller_kind

if TYPE_CHECKING:
    from mrba_tune.control.gains import GainSet
    from mrba_tune.control.margins import AxisMargins, LoopMargins
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.arm import ArmGeometry
    from mrba_tune.plant.drive import DriveModel
    from mrba_tune.plant.drive_table import SpeedStep
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig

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
    reading is reported for comparison (the paper's numbers read as continuous-time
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
    >>> from mrba_tune.control.gains import paper_gains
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
# The drive: the wheel-speed loop of one wheel over one controller sample, linearised
# --------------------------------------------------------------------------------------------


def zoh_coefficients(
    inertia: float, input_gain: float, viscous_friction: float, period_s: float
) -> tuple[float, float, float, float]:
    """(a, g, c1, c2) of the exact step of ``J w' = k_u V - b w`` with V held over ``period_s``.

    ``w[j+1] = a w[j] + g V[j]`` and the angle travelled over the step ``c1 w[j] + c2 V[j]``.
    """
    h = float(period_s)
    rate = float(viscous_friction) / float(inertia)  # b / J [1/s]
    drive = float(input_gain) / float(inertia)  # k_u / J [rad/(s^2 V)]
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


@dataclass(frozen=True)
class LinearDrive:
    """The drive's speed loop of one wheel over one controller sample, as a linear map.

    With the wheel-speed reference ``w_ref`` held over the sample (module docstring)::

        z[k+1]        = state_matrix z[k] + input_vector w_ref[k]
        displacement  = output_vector . z[k] + feedthrough w_ref[k]     (angle over the sample)

    ``names`` are the components of z: ``wheel_speed`` [rad/s], ``wheel_angle_step`` (angle over
    the last drive period [rad]; only for the ``difference`` speed estimate), ``speed_filter``
    [rad/s] (only with a speed filter) and ``drive_integral`` [rad]. Built by composing the
    ``periods_per_sample`` drive ticks of :func:`mrba_tune.plant.model.advance_sample` without
    saturation, quantisation, Coulomb friction and torque offset (constant or sign-dependent:
    they drop out of the linearisation, and the feed-forward cancels them in steady state).
    """

    names: tuple[str, ...]
    state_matrix: NDArray[np.float64]
    input_vector: NDArray[np.float64]
    output_vector: NDArray[np.float64]
    feedthrough: float

    @classmethod
    def from_plant(cls, plant: Plant, wheel: int = 0) -> LinearDrive:
        """The linear drive of wheel ``wheel`` (0 left, 1 right) of a speed-loop plant."""
        if plant.drive.ideal:
            raise ValueError("the ideal drive has no speed loop to linearise")
        drive = plant.drive
        period = plant.drive_period_s
        memory = plant.drive_filter_memory
        difference = drive.speed_estimate == "difference"
        names = ["wheel_speed"]
        if difference:
            names.append("wheel_angle_step")
        if memory > 0.0:
            names.append("speed_filter")
        names.append("drive_integral")
        m = len(names)
        index = {name: i for i, name in enumerate(names)}

        def unit(name: str) -> NDArray[np.float64]:
            row = np.zeros(m + 1)
            row[m if name == "w_ref" else index[name]] = 1.0
            return row

        inertia = float(plant.inertia[wheel])
        input_gain = float(plant.input_gain[wheel])
        viscous = float(plant.viscous_friction[wheel])
        kp, ki = float(plant.drive_kp_V_s_rad[wheel]), float(plant.drive_ki_V_rad[wheel])
        a, g, c1, c2 = zoh_coefficients(inertia, input_gain, viscous, period)
        # One drive tick as rows over [z, w_ref].
        estimate = unit("wheel_angle_step") / period if difference else unit("wheel_speed")
        used = (
            memory * unit("speed_filter") + (1.0 - memory) * estimate if memory > 0.0 else estimate
        )
        error = unit("w_ref") - used
        voltage = kp * error + ki * unit("drive_integral")
        if drive.feedforward:
            voltage = voltage + (viscous / input_gain) * unit("w_ref")
        step = c1 * unit("wheel_speed") + c2 * voltage
        following = {
            "wheel_speed": a * unit("wheel_speed") + g * voltage,
            "wheel_angle_step": step,
            "speed_filter": used,
            "drive_integral": unit("drive_integral") + period * error,
        }
        tick = np.array([following[name] for name in names])
        f, b_tick = tick[:, :m], tick[:, m]
        c_tick, d_tick = step[:m], float(step[m])
        state_matrix, input_vector = np.eye(m), np.zeros(m)
        output_vector, feedthrough = np.zeros(m), 0.0
        for _ in range(plant.periods_per_sample):
            output_vector = output_vector + c_tick @ state_matrix
            feedthrough += float(c_tick @ input_vector) + d_tick
            state_matrix, input_vector = f @ state_matrix, f @ input_vector + b_tick
        return cls(tuple(names), state_matrix, input_vector, output_vector, float(feedthrough))


def single_wheel_plants(plant: Plant) -> tuple[Plant, ...]:
    """One plant per distinct wheel, with that wheel on both sides (left first).

    The linear analysis assumes identical wheels, so that the two feedback-linearised axes
    decouple; a plant with two different wheels is analysed once with each wheel on both sides
    and the worst result counts. A plant whose wheels are equal gives itself alone.
    """
    arrays = (
        "inertia",
        "input_gain",
        "viscous_friction",
        "coulomb_friction",
        "torque_offset",
        "drive_kp_V_s_rad",
        "drive_ki_V_rad",
    )
    linear = ("inertia", "input_gain", "viscous_friction", "drive_kp_V_s_rad", "drive_ki_V_rad")
    if all(np.asarray(getattr(plant, n))[0] == np.asarray(getattr(plant, n))[-1] for n in linear):
        return (plant,)  # Coulomb friction and offset do not enter the linear loop
    plants = []
    for w in (0, 1):
        same: dict[str, Any] = {
            n: np.full(2, float(np.asarray(getattr(plant, n))[w])) for n in arrays
        }
        plants.append(dataclasses.replace(plant, **same))
    return tuple(plants)


def actuators_from_model(
    model: MotorModel, robot: RobotConfig, arm: ArmGeometry | None = None
) -> tuple[Plant, ...]:
    """Deprecated: ``single_wheel_plants(Plant.build(model, robot, arm))``.

    Kept so that callers written for the former per-wheel actuator description keep working:
    every function here that took an ``actuator`` takes a :class:`~mrba_tune.plant.model.Plant`.
    """
    from mrba_tune.plant.model import Plant

    return single_wheel_plants(Plant.build(model, robot, arm))


#: Deprecated alias: the actuator description is the one :class:`~mrba_tune.plant.model.Plant`.
ActuatorModel: TypeAlias = "Plant"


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


def _check_observer_input(observer_input: str) -> None:
    if observer_input not in OBSERVER_INPUTS:
        raise ValueError(
            f"unknown observer input {observer_input!r}; expected one of {list(OBSERVER_INPUTS)}"
        )


def _linear_drive(plant: Plant | None, period_s: float, wheel: int) -> LinearDrive | None:
    """The drive of ``wheel`` (None for no plant or the ideal drive); the periods must agree."""
    if plant is None:
        return None
    if abs(plant.sample_period_s - period_s) > 1e-9 * period_s:
        raise ValueError(
            f"the plant's controller period {plant.sample_period_s} s differs from the loop's "
            f"{period_s} s"
        )
    if plant.drive.ideal:
        return None
    return LinearDrive.from_plant(plant, wheel)


def closed_loop_state_names(
    delay_samples: int,
    plant: Plant | None = None,
    controller: str = "proposed",
    *,
    observer_input: str = "applied",
    wheel: int = 0,
) -> tuple[str, ...]:
    """Names of the state components, in the order of the rows of the closed-loop matrix.

    ``x`` (tracking error), then ``x_hat, d_hat`` (proposed) or ``integral, derivative,
    e_previous`` (PID), ``v_delayed_1 .. v_delayed_n`` (v[k-1] .. v[k-n]), ``x_previous`` (x[k-1];
    only for the ``measured`` observer input of the proposed law), then the drive's states
    (:class:`LinearDrive`; none for the ideal drive).
    """
    core = (
        ["x", "x_hat", "d_hat"]
        if controller == "proposed"
        else ["x", "integral", "derivative", "e_previous"]
    )
    measured = controller == "proposed" and observer_input == "measured"
    predicted = controller == "proposed" and observer_input == "predicted"
    extra = ["x_previous"] if measured else ["v_predicted"] if predicted else []
    drive = None if plant is None or plant.drive.ideal else LinearDrive.from_plant(plant, wheel)
    return tuple(core + _delay_names(delay_samples) + extra + list(drive.names if drive else ()))


#: Entries of the rows that are not states (``_assemble`` reads only the state names): the
#: command the plant receives, v[k - n], as a combination of the states, and the column through
#: which a signal at the plant input enters the state update.
_PLANT_INPUT = "plant input"
_PLANT_INPUT_COLUMN = "plant input column"


def _apply_delay_and_plant(
    state: dict[str, _Linear],
    v: _Linear,
    delay_samples: int,
    period_s: float,
    drive: LinearDrive | None,
) -> tuple[dict[str, _Linear], _Linear]:
    """Next values of the delay line, the drive and the plant, and the applied v[k - n]."""
    h = period_s
    following: dict[str, _Linear] = {}
    applied = v if delay_samples == 0 else state[f"v_delayed_{delay_samples}"]
    following[_PLANT_INPUT] = applied  # not a state: read by plant_input_loop, skipped by _assemble
    for j in range(delay_samples, 0, -1):
        following[f"v_delayed_{j}"] = v if j == 1 else state[f"v_delayed_{j - 1}"]
    if drive is None:
        following["x"] = state["x"] + h * applied
        following[_PLANT_INPUT_COLUMN] = _column(state, {"x": h})
        return following, applied

    def combination(row: NDArray[np.float64], extra: float) -> _Linear:
        total = applied * float(extra)
        for name, coefficient in zip(drive.names, row, strict=True):
            if coefficient != 0.0:
                total = total + state[name] * float(coefficient)
        return total

    for i, name in enumerate(drive.names):
        following[name] = combination(drive.state_matrix[i], drive.input_vector[i])
    following["x"] = state["x"] + combination(drive.output_vector, drive.feedthrough)
    column = {name: float(drive.input_vector[i]) for i, name in enumerate(drive.names)}
    following[_PLANT_INPUT_COLUMN] = _column(state, {**column, "x": float(drive.feedthrough)})
    return following, applied


def _column(state: dict[str, _Linear], entries: dict[str, float]) -> _Linear:
    """A column over the state rows, as a _Linear {row index: coefficient}."""
    return _Linear({next(iter(state[name].terms)): value for name, value in entries.items()})


def _proposed_rows(
    k: Any,
    beta_1: Any,
    beta_2: Any,
    form: str,
    period_s: float,
    delay_samples: int,
    plant: Plant | None,
    observer_input: str,
    wheel: int,
) -> tuple[tuple[str, ...], dict[str, _Linear]]:
    _check_form(form)
    _check_delay(delay_samples)
    _check_observer_input(observer_input)
    h = period_s
    drive = _linear_drive(plant, h, wheel)
    names = closed_loop_state_names(
        delay_samples, plant, "proposed", observer_input=observer_input, wheel=wheel
    )
    s = _states(names)
    v = -(k * s["x"]) - s["d_hat"]
    e_obs = s["x_hat"] - s["x"]
    following, applied = _apply_delay_and_plant(s, v, delay_samples, h, drive)
    if observer_input == "applied":
        v_o = applied
    elif observer_input == "command":
        v_o = v
    elif observer_input == "predicted":
        # the drive model's lag (mrba_tune.control.controller.predicted_base_velocity)
        from mrba_tune.plant.drive import prediction_lag

        memory, mean = prediction_lag(None if plant is None else plant.drive, h)
        gap = s["v_predicted"] - applied
        v_o = applied + gap * mean
        following["v_predicted"] = applied + gap * memory
    else:  # measured: the base's displacement over the last sample / h
        v_o = (s["x"] - s["x_previous"]) * (1.0 / h)
        following["x_previous"] = s["x"]
    if form == "discrete":
        following["x_hat"] = s["x_hat"] + h * (v_o + s["d_hat"]) - beta_1 * e_obs
        following["d_hat"] = s["d_hat"] - beta_2 * e_obs
    else:
        following["x_hat"] = s["x_hat"] + h * (v_o + s["d_hat"] - beta_1 * e_obs)
        following["d_hat"] = s["d_hat"] - (h * beta_2) * e_obs
    return names, following


def _pid_rows(
    kp: Any,
    ki: Any,
    kd: Any,
    derivative_filter_hz: float,
    period_s: float,
    delay_samples: int,
    plant: Plant | None,
    wheel: int,
) -> tuple[tuple[str, ...], dict[str, _Linear]]:
    _check_delay(delay_samples)
    h = period_s
    drive = _linear_drive(plant, h, wheel)
    names = closed_loop_state_names(delay_samples, plant, "pid", wheel=wheel)
    s = _states(names)
    alpha = math.exp(-2.0 * math.pi * derivative_filter_hz * h)
    e = s["x"]
    derivative = alpha * s["derivative"] + ((1.0 - alpha) / h) * (e - s["e_previous"])
    v = -(kp * e + ki * s["integral"] + kd * derivative)
    following, _ = _apply_delay_and_plant(s, v, delay_samples, h, drive)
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
    plant: Plant | None = None,
    *,
    observer_input: str = "applied",
    wheel: int = 0,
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
        Controller period h [s]; must equal ``plant.sample_period_s`` when a plant is given.
    delay_samples : int
        Computation delay n >= 0 in samples (the plant's own ``delay_samples`` is not used here:
        the delay is always this argument).
    plant : Plant, optional
        The plant whose drive (speed loop of wheel ``wheel``) to include; None or the ideal
        drive: the kinematic base ``x[k+1] = x[k] + h v[k - n]``.
    observer_input : {"applied", "command", "measured", "predicted"}
        What the LESO is fed (module docstring); give the gain set's ``observer_input``.
    wheel : int
        Which wheel's parameters (0 left, 1 right) stand for both wheels.

    Returns
    -------
    ndarray, shape (m, m)
        State order :func:`closed_loop_state_names`.
    """
    names, following = _proposed_rows(
        float(k),
        float(beta_pair[0]),
        float(beta_pair[1]),
        form,
        float(period_s),
        int(delay_samples),
        plant,
        observer_input,
        wheel,
    )
    return np.asarray(_assemble(names, following, 0.0, np.array), dtype=float)


def closed_loop_matrix_casadi(
    k: Any,
    beta_pair: tuple[Any, Any],
    form: str,
    period_s: float,
    delay_samples: int = 0,
    plant: Plant | None = None,
    *,
    observer_input: str = "applied",
    wheel: int = 0,
) -> Any:
    """:func:`closed_loop_matrix` with CasADi ``SX``/``MX`` k and beta: a symbolic (m, m) matrix.

    The drive's part is numeric (it does not depend on the controller's gains). For the tuner:
    build one matrix per plant of :func:`single_wheel_plants` (the worst wheel counts), with the
    gain set's ``observer_input``.
    """
    import casadi

    names, following = _proposed_rows(
        k,
        beta_pair[0],
        beta_pair[1],
        form,
        float(period_s),
        int(delay_samples),
        plant,
        observer_input,
        wheel,
    )
    return _assemble(names, following, 0.0, lambda rows: casadi.blockcat(rows))


def pid_closed_loop_matrix(
    kp: float,
    ki: float,
    kd: float,
    derivative_filter_hz: float,
    period_s: float,
    delay_samples: int = 0,
    plant: Plant | None = None,
    *,
    wheel: int = 0,
) -> NDArray[np.float64]:
    """The closed-loop map of one axis under the PID baseline (module docstring), shape (m, m).

    Arguments as :func:`closed_loop_matrix`; state order
    ``closed_loop_state_names(n, plant, "pid")``.
    """
    names, following = _pid_rows(
        float(kp),
        float(ki),
        float(kd),
        float(derivative_filter_hz),
        float(period_s),
        int(delay_samples),
        plant,
        wheel,
    )
    return np.asarray(_assemble(names, following, 0.0, np.array), dtype=float)


def pid_closed_loop_matrix_casadi(
    kp: Any,
    ki: Any,
    kd: Any,
    derivative_filter_hz: float,
    period_s: float,
    delay_samples: int = 0,
    plant: Plant | None = None,
    *,
    wheel: int = 0,
) -> Any:
    """:func:`pid_closed_loop_matrix` with CasADi kp, ki, kd (the filter cut-off stays numeric)."""
    import casadi

    names, following = _pid_rows(
        kp, ki, kd, float(derivative_filter_hz), float(period_s), int(delay_samples), plant, wheel
    )
    return _assemble(names, following, 0.0, lambda rows: casadi.blockcat(rows))


# --------------------------------------------------------------------------------------------
# A gain set's loop: poles, spectral radius, delay margin
# --------------------------------------------------------------------------------------------


def _loop_settings(
    gains: GainSet, delay_samples: int | None, plant: Plant | None, observer_input: str | None
) -> tuple[int, str, tuple[Plant | None, ...]]:
    """(delay, observer input, plants to analyse) with the defaults of the module docstring."""
    from mrba_tune.errors import ConfigError

    if plant is not None:
        period = 1.0 / gains.sample_rate_hz
        if abs(plant.sample_period_s - period) > 1e-9 * period:
            raise ConfigError(
                f"the gains are for {gains.sample_rate_hz} Hz but the plant's controller runs at "
                f"{plant.controller_rate_hz} Hz; use one rate"
            )
    if delay_samples is None:
        delay = plant.delay_samples if plant is not None else int(gains.delay_samples)
    else:
        delay = int(delay_samples)
    chosen = gains.observer_input if observer_input is None else observer_input
    if chosen not in OBSERVER_INPUTS:
        raise ConfigError(
            f"observer input {chosen!r} unknown; expected one of {list(OBSERVER_INPUTS)}"
        )
    plants: tuple[Plant | None, ...] = (
        (None,) if plant is None or plant.drive.ideal else single_wheel_plants(plant)
    )
    return delay, chosen, plants


def axis_closed_loop_matrix(
    gains: GainSet,
    axis: str,
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
    wheel: int = 0,
) -> NDArray[np.float64]:
    """The closed-loop matrix of axis 'x' or 'y' of a gain set (proposed or PID).

    Defaults: the delay is the plant's (the gain set's without a plant), the observer input the
    gain set's; without a plant the actuator is ideal. ``wheel`` picks the wheel that stands for
    both (see :func:`single_wheel_plants`).
    """
    names, following = _axis_rows(gains, axis, delay_samples, plant, observer_input, wheel)
    return np.asarray(_assemble(names, following, 0.0, np.array), dtype=float)


def _axis_rows(
    gains: GainSet,
    axis: str,
    delay_samples: int | None,
    plant: Plant | None,
    observer_input: str | None,
    wheel: int,
) -> tuple[tuple[str, ...], dict[str, _Linear]]:
    """The state names and rows of one axis of a gain set (proposed or PID)."""
    delay, chosen, _ = _loop_settings(gains, delay_samples, plant, observer_input)
    index = AXES.index(axis)
    period = 1.0 / gains.sample_rate_hz
    if gains.controller == "pid":
        if gains.pid is None:
            raise ValueError("controller 'pid' needs PID gains")
        pid = gains.pid
        return _pid_rows(
            float(pid.kp[index]),
            float(pid.ki[index]),
            float(pid.kd[index]),
            float(pid.derivative_filter_hz),
            period,
            delay,
            plant,
            wheel,
        )
    return _proposed_rows(
        float(gains.k[index]),
        float(gains.beta[2 * index]),
        float(gains.beta[2 * index + 1]),
        gains.observer_form,
        period,
        delay,
        plant,
        chosen,
        wheel,
    )


def plant_input_loop(
    gains: GainSet,
    axis: str = "x",
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
    wheel: int = 0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    """The closed loop of one axis with a signal added at the plant input, for loop margins.

    Returns ``(A, b, c, names)``: A is :func:`axis_closed_loop_matrix`, b (m,) the column
    through which a signal w added to the command the plant receives (the wheel-speed
    reference, or the base velocity of the ideal drive) enters the state update, and c (m,) that
    command, v[k - n], as a function of the state. With ``u = c s + w`` the plant's input,
    ``s[k+1] = A s[k] + b w[k]``: the loop broken at the plant input is
    ``L(z) = -c (z I - A + b c^T)^-1 b`` (:mod:`mrba_tune.control.margins`). The controller's
    own copy of v[k - n] (the ``applied`` observer input) stays inside the loop: w is a
    disturbance the controller does not know of. ``names`` as :func:`closed_loop_state_names`;
    defaults as :func:`axis_closed_loop_matrix`.
    """
    names, following = _axis_rows(gains, axis, delay_samples, plant, observer_input, wheel)
    a = np.asarray(_assemble(names, following, 0.0, np.array), dtype=float)
    size = len(names)
    b, c = np.zeros(size), np.zeros(size)
    for index, coefficient in following[_PLANT_INPUT_COLUMN].terms.items():
        b[index] = float(coefficient)
    for index, coefficient in following[_PLANT_INPUT].terms.items():
        c[index] = float(coefficient)
    return a, b, c, names


def closed_loop_state_space(
    gains: GainSet,
    axis: str = "x",
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
    wheel: int = 0,
) -> Any:
    """The linearised closed loop of one axis as a discrete python-control ``StateSpace``.

    ``s[k+1] = A s[k] + B d[k]``, ``e[k] = C s[k]``: A is :func:`axis_closed_loop_matrix` (its
    eigenvalues are the axis's poles of :func:`closed_loop_poles`), the input is the human's
    velocity d along the axis in the robot frame [m/s] (held over the sample; it enters the
    tracking error as ``x' = v + d``, so B = h on the ``x`` row), the output the tracking error
    e = x [m]; D = 0; ``dt`` = h = 1 / ``gains.sample_rate_hz``. States are named as
    :func:`closed_loop_state_names`. Use it with python-control's ``step_response``,
    ``bode_plot``, ``dcgain``. The proposed law rejects a constant d (DC gain 0). A PID without
    integral action settles at e = d / kp; its unused integrator stays a pole at z = 1 (so
    ``dcgain``, which inverts I - A, returns nan there; read the step response's end instead).
    Defaults as :func:`axis_closed_loop_matrix`.

    Examples
    --------
    >>> import control
    >>> from mrba_tune.tuner.pid_baseline import pid_gain_set
    >>> system = closed_loop_state_space(pid_gain_set(4.0, 0.0, 0.0), "x")
    >>> response = control.step_response(system, 4.0)  # d = 1 m/s from t = 0
    >>> round(float(response.outputs[-1]), 6)  # e -> d / kp = 0.25 m
    0.25
    """
    import control

    delay, chosen, _ = _loop_settings(gains, delay_samples, plant, observer_input)
    if axis not in AXES:
        raise ValueError(f"axis {axis!r} unknown; expected one of {list(AXES)}")
    a = axis_closed_loop_matrix(gains, axis, delay, plant, observer_input=chosen, wheel=wheel)
    names = closed_loop_state_names(
        delay, plant, gains.controller, observer_input=chosen, wheel=wheel
    )
    period = 1.0 / gains.sample_rate_hz
    x_row = names.index("x")
    b = np.zeros((a.shape[0], 1))
    b[x_row, 0] = period
    c = np.zeros((1, a.shape[0]))
    c[0, x_row] = 1.0
    return control.ss(
        a,
        b,
        c,
        np.zeros((1, 1)),
        period,
        states=list(names),
        inputs=[f"d_{axis}"],
        outputs=[f"e_{axis}"],
        name=f"closed loop {axis} ({gains.controller})",
    )


def closed_loop_state_spaces(
    gains: GainSet,
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
    wheel: int = 0,
) -> dict[str, Any]:
    """:func:`closed_loop_state_space` of both axes: ``{"x": StateSpace, "y": StateSpace}``."""
    return {
        axis: closed_loop_state_space(
            gains, axis, delay_samples, plant, observer_input=observer_input, wheel=wheel
        )
        for axis in AXES
    }


def closed_loop_poles(
    gains: GainSet,
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
) -> NDArray[np.complex128]:
    """Closed-loop z-plane poles: for each plant of :func:`single_wheel_plants` (one without a
    plant or with the ideal drive), the x axis's m poles, then y's, each sorted by decreasing
    magnitude. Defaults as :func:`axis_closed_loop_matrix`."""
    delay, chosen, plants = _loop_settings(gains, delay_samples, plant, observer_input)
    return np.concatenate(
        [
            _sorted_poles(
                np.linalg.eigvals(
                    axis_closed_loop_matrix(gains, axis, delay, one, observer_input=chosen)
                )
            )
            for one in plants
            for axis in AXES
        ]
    )


def spectral_radius(
    gains: GainSet,
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
) -> float:
    """Largest closed-loop |z| over both axes and both wheels; the loop is stable iff it is < 1.

    Parameters
    ----------
    gains : GainSet
    delay_samples : int, optional
        Computation delay [samples]; default the plant's, or the gain set's without a plant.
    plant : Plant, optional
        The plant whose drive to include (:class:`~mrba_tune.plant.model.Plant`); None: the ideal
        actuator (the base follows v[k - n] exactly).
    observer_input : {"applied", "command", "measured", "predicted"}, optional
        Default: the gain set's ``observer_input``.

    Examples
    --------
    >>> from mrba_tune.control.gains import paper_gains
    >>> [round(spectral_radius(paper_gains(), n), 4) for n in (0, 1, 2)]
    [0.9293, 0.9305, 0.9798]
    """
    return float(
        np.max(
            np.abs(closed_loop_poles(gains, delay_samples, plant, observer_input=observer_input))
        )
    )


def max_stable_delay(
    gains: GainSet,
    plant: Plant | None = None,
    limit: int = DEFAULT_DELAY_LIMIT,
    *,
    observer_input: str | None = None,
) -> int:
    """The largest n <= ``limit`` such that every delay 0..n samples gives a stable loop.

    Returns -1 if the loop is unstable without delay, and ``limit`` if it is stable up to the
    limit (then the true value is at least ``limit``). The plant's own delay is not used: the
    delay is what is searched.

    Examples
    --------
    >>> from mrba_tune.control.gains import paper_gains
    >>> max_stable_delay(paper_gains())
    2
    """
    for delay in range(limit + 1):
        if spectral_radius(gains, delay, plant, observer_input=observer_input) >= 1.0:
            return delay - 1
    return limit


def delay_sweep(
    gains: GainSet,
    delays: Sequence[int],
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
) -> tuple[float, ...]:
    """Spectral radius for each delay in ``delays`` (for a report table or plot)."""
    return tuple(
        spectral_radius(gains, int(delay), plant, observer_input=observer_input) for delay in delays
    )


def axis_margins(
    gains: GainSet,
    axis: str = "x",
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
    wheel: int = 0,
) -> AxisMargins:
    """Loop margins of one axis on one plant (one wheel on both sides): the loop of
    :func:`plant_input_loop` broken at the plant input, the peak gain on the channel of
    :func:`closed_loop_state_space` (:mod:`mrba_tune.control.margins`). Defaults as
    :func:`axis_closed_loop_matrix`."""
    from mrba_tune.control.margins import margins_of_loop

    delay, chosen, _ = _loop_settings(gains, delay_samples, plant, observer_input)
    a, b, c, names = plant_input_loop(gains, axis, delay, plant, observer_input=chosen, wheel=wheel)
    x_row = names.index("x")  # d enters and e is read as in closed_loop_state_space
    disturbance, error = np.zeros(len(names)), np.zeros(len(names))
    disturbance[x_row] = 1.0 / gains.sample_rate_hz
    error[x_row] = 1.0
    return margins_of_loop(
        a, b, c, 1.0 / gains.sample_rate_hz, disturbance=disturbance, error=error, axis=axis
    )


def loop_margins(
    gains: GainSet,
    delay_samples: int | None = None,
    plant: Plant | None = None,
    *,
    observer_input: str | None = None,
) -> LoopMargins:
    """Loop margins of both axes of a gain set on a plant, worst over its wheels
    (:mod:`mrba_tune.control.margins`): the certificate beside the spectral radius.

    Parameters
    ----------
    gains : GainSet
    delay_samples : int, optional
        The computation delay the controller runs with [samples]; default the plant's, or the
        gain set's without a plant. The delay margin is the extra delay beyond it.
    plant : Plant, optional
        The plant whose drive to include; None or the ideal drive: the ideal actuator.
    observer_input : {"applied", "command", "measured"}, optional
        Default: the gain set's ``observer_input``.

    Examples
    --------
    >>> from mrba_tune.control.gains import paper_gains
    >>> margins = loop_margins(paper_gains(), 0)
    >>> margins.stable, margins.summary()["max_extra_delay_samples"]
    (True, 2)
    """
    from mrba_tune.control.margins import LoopMargins, worst_over_wheels

    delay, chosen, plants = _loop_settings(gains, delay_samples, plant, observer_input)
    per_axis = tuple(
        worst_over_wheels(
            axis,
            [axis_margins(gains, axis, delay, one, observer_input=chosen) for one in plants],
        )
        for axis in AXES
    )
    label = "ideal (kinematic base)" if plant is None else plant.drive.label()
    return LoopMargins(delay, float(gains.sample_rate_hz), label, chosen, per_axis)


# --------------------------------------------------------------------------------------------
# The robustness map and the analysis of one gain set
# --------------------------------------------------------------------------------------------

#: Drive bandwidths of the robustness map [rad/s]; None is the ideal actuator.
DEFAULT_MAP_BANDWIDTHS_RAD_S: tuple[float | None, ...] = (
    None,
    10.0,
    20.0,
    30.0,
    60.0,
    100.0,
    200.0,
)
#: Computation delays of the robustness map [samples].
DEFAULT_MAP_DELAYS: tuple[int, ...] = (0, 1, 2, 3)
#: Keys of one entry of the robustness map, in this order (an outside check relies on them).
MAP_KEYS = ("drive_bandwidth_rad_s", "delay_samples", "observer_input", "spectral_radius", "stable")
#: Keys that follow :data:`MAP_KEYS` in an entry: the loop margins of the entry's loop (worst
#: axis and wheel, :func:`loop_margins`; 0 and null on an unstable loop).
MAP_MARGIN_KEYS = (
    "disk_margin",
    "gain_margin_db",
    "phase_margin_deg",
    "delay_margin_samples",
    "peak_gain_s",
)


def map_drive(plant: Plant, bandwidth_rad_s: float | None) -> DriveModel:
    """The drive of one column of the robustness map: the ideal drive for None, else the plant's
    speed loop (the ``default`` preset's when the plant's drive is ideal) with that bandwidth."""
    from mrba_tune.plant.drive import DRIVE_PRESETS

    if bandwidth_rad_s is None:
        return DRIVE_PRESETS["ideal"]
    base = DRIVE_PRESETS["default"] if plant.drive.ideal else plant.drive
    return dataclasses.replace(
        base,
        bandwidth_rad_s=float(bandwidth_rad_s),
        preset=f"{base.preset} at {float(bandwidth_rad_s):g} rad/s",
    )


def robustness_map(
    gains: GainSet,
    plant: Plant,
    bandwidths: Sequence[float | None] = DEFAULT_MAP_BANDWIDTHS_RAD_S,
    delays: Sequence[int] = DEFAULT_MAP_DELAYS,
    inputs: Sequence[str] = OBSERVER_INPUTS,
    *,
    margins: bool = True,
) -> list[dict[str, Any]]:
    """Spectral radius of the linearised loop over drive bandwidth x delay x observer input.

    Each entry is ``{"drive_bandwidth_rad_s": float or None (the ideal actuator),
    "delay_samples": int, "observer_input": str, "spectral_radius": float, "stable": bool}``
    (:data:`MAP_KEYS`), then (``margins`` True) the loop margins of :data:`MAP_MARGIN_KEYS`
    (:func:`loop_margins` of the entry's loop), bandwidth-major, then delay, then input. The
    drive of a column is :func:`map_drive` (the plant's speed-loop settings, the PI redesigned
    for the bandwidth). For PID gains the observer input changes nothing (rows are still given,
    equal).
    """
    for name in inputs:
        _check_observer_input(name)
    rows: list[dict[str, Any]] = []
    for bandwidth in bandwidths:
        column = plant.with_changes(drive=map_drive(plant, bandwidth))
        for delay in delays:
            for name in inputs:
                radius = spectral_radius(gains, int(delay), column, observer_input=name)
                entry: dict[str, Any] = {
                    "drive_bandwidth_rad_s": None if bandwidth is None else float(bandwidth),
                    "delay_samples": int(delay),
                    "observer_input": str(name),
                    "spectral_radius": radius,
                    "stable": bool(radius < 1.0),
                }
                if margins:
                    found = loop_margins(gains, int(delay), column, observer_input=name)
                    entry.update({key: found.worst(key) for key in MAP_MARGIN_KEYS})
                rows.append(entry)
    return rows


ANALYSIS_SCHEMA = "mrba-tune/analysis/1"


@dataclass(frozen=True)
class StabilityAnalysis:
    """The linear analysis of one gain set on one plant (what ``mrba-tune analyse`` reports).

    ``spectral_radius`` and ``max_stable_delay`` are those of the loop with the plant's drive
    at the plant's delay and the chosen observer input; the ``*_ideal`` figures the same with the
    ideal actuator. ``map`` is :func:`robustness_map`; ``safety`` the gain-file check
    (:func:`check_gains`) on this plant. ``observer`` is None for PID gains.
    """

    gains: GainSet
    observer_input: str
    delay_samples: int
    drive: DriveModel
    observer: ObserverAnalysis | None
    spectral_radius: float
    max_stable_delay: int
    spectral_radius_ideal: float
    max_stable_delay_ideal: int
    map: tuple[dict[str, Any], ...]
    safety: SafetyReport
    delay_limit: int = DEFAULT_DELAY_LIMIT
    #: Loop margins with the plant's drive and delay (:func:`loop_margins`), and the same with
    #: the ideal actuator; None only for an analysis built without them.
    margins: LoopMargins | None = None
    margins_ideal: LoopMargins | None = None
    #: The drive table (:func:`mrba_tune.plant.drive_table.drive_table`): speed-step overshoot
    #: with and without feed-forward at 200 / 60 / 30 rad/s on the plant's wheels.
    drive_table: tuple[SpeedStep, ...] = ()

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": ANALYSIS_SCHEMA,
            "gains": self.gains.to_dict(),
            "observer_input": self.observer_input,
            "delay_samples": self.delay_samples,
            "drive": self.drive.to_dict(),
            "observer_poles": None if self.observer is None else self.observer.to_dict(),
            "spectral_radius": self.spectral_radius,
            "stable": self.stable,
            "max_stable_delay": self.max_stable_delay,
            "spectral_radius_ideal": self.spectral_radius_ideal,
            "max_stable_delay_ideal": self.max_stable_delay_ideal,
            "delay_limit": self.delay_limit,
            "map": [dict(row) for row in self.map],
            "safety": self.safety.to_dict(),
            "margins": None if self.margins is None else self.margins.to_dict(),
            "margins_ideal": None if self.margins_ideal is None else self.margins_ideal.to_dict(),
            "drive_table": [row.to_dict() for row in self.drive_table],
        }


def analyse_gains(
    gains: GainSet,
    plant: Plant,
    *,
    observer_input: str | None = None,
    bandwidths: Sequence[float | None] = DEFAULT_MAP_BANDWIDTHS_RAD_S,
    delays: Sequence[int] = DEFAULT_MAP_DELAYS,
    inputs: Sequence[str] = OBSERVER_INPUTS,
    delay_limit: int = DEFAULT_DELAY_LIMIT,
) -> StabilityAnalysis:
    """Observer poles, spectral radius, largest stable delay and loop margins on ``plant`` (its
    drive and delay), the same with the ideal actuator, the robustness map, the gain-file check
    and the drive table."""
    from mrba_tune.plant.drive_table import drive_table

    delay, chosen, _ = _loop_settings(gains, None, plant, observer_input)
    ideal = plant.with_changes(drive=map_drive(plant, None))
    return StabilityAnalysis(
        gains=gains,
        observer_input=chosen,
        delay_samples=delay,
        drive=plant.drive,
        observer=observer_poles(gains) if controller_kind(gains.controller).uses_observer else None,
        spectral_radius=spectral_radius(gains, delay, plant, observer_input=chosen),
        max_stable_delay=max_stable_delay(gains, plant, delay_limit, observer_input=chosen),
        spectral_radius_ideal=spectral_radius(gains, delay, ideal, observer_input=chosen),
        max_stable_delay_ideal=max_stable_delay(gains, ideal, delay_limit, observer_input=chosen),
        map=tuple(robustness_map(gains, plant, bandwidths, delays, inputs)),
        safety=check_gains(gains, delay, plant, observer_input=chosen, delay_limit=delay_limit),
        delay_limit=int(delay_limit),
        margins=loop_margins(gains, delay, plant, observer_input=chosen),
        margins_ideal=loop_margins(gains, delay, None, observer_input=chosen),
        drive_table=drive_table(plant),
    )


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
    observer_input: str | None = None  # what the LESO was taken to be fed
    #: Loop margins of the checked loop (:func:`mrba_tune.control.margins.loop_margins`, the
    #: worst plant by disk margin), as its ``to_dict``; None when the loop could not be built.
    margins: dict[str, Any] | None = None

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
            "observer_input": self.observer_input,
            "margins": self.margins,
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
            observer_input=None
            if data.get("observer_input") is None
            else str(data["observer_input"]),
            margins=None if data.get("margins") is None else dict(data["margins"]),
        )


def _finite_positive(value: Any) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


def _plants_for_check(
    plant: Plant | Sequence[Plant] | None, actuator: Plant | Sequence[Plant] | None
) -> tuple[Plant, ...]:
    chosen = plant if plant is not None else actuator
    if chosen is None:
        return ()
    from mrba_tune.plant.model import Plant

    if isinstance(chosen, Plant):
        return (chosen,)
    return tuple(chosen)


def check_gains(
    gains: GainSet,
    delay_samples: int | None = None,
    plant: Plant | Sequence[Plant] | None = None,
    margin: float = DEFAULT_MARGIN,
    actuator_margin: float = DEFAULT_ACTUATOR_MARGIN,
    extra_delay_samples: int = DEFAULT_EXTRA_DELAY_SAMPLES,
    delay_limit: int = DEFAULT_DELAY_LIMIT,
    *,
    observer_input: str | None = None,
    actuator: Plant | Sequence[Plant] | None = None,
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
    - ``closed_loop_actuator`` (when a plant with a speed-loop drive is given): the loop with
      the plant's drive (worst wheel) has spectral radius <= 1 - actuator_margin (see
      :data:`DEFAULT_ACTUATOR_MARGIN`);
    - ``delay_robustness``: the loop (with the drive if given) is still stable (radius < 1)
      with ``delay_samples + extra_delay_samples`` samples of delay.
    - ``disk_margin``, ``gain_margin``, ``phase_margin``, ``delay_margin``: the margins of the
      loop broken at the plant input (:mod:`mrba_tune.control.margins`, with the drive if given,
      else the ideal actuator, at ``delay_samples``; worst axis and wheel) against the floors of
      :data:`mrba_tune.control.margins.MARGIN_FLOORS`: disk margin >= 0.536, gain margin
      >= 6 dB (and a low-side one <= -6 dB), phase margin >= 30 deg, and a delay margin of more
      than ``extra_delay_samples`` samples of delay the controller does not know of. The spectral
      radius checks above are the stability verdict; these say how far from instability.

    Parameters
    ----------
    gains : GainSet
    delay_samples : int, optional
        Nominal computation delay [samples] of the robot the gains are for; default the
        (first) plant's, or the gain set's ``delay_samples`` without a plant.
    plant : Plant or sequence of Plants, optional
        The plant(s) whose drive to include; the worst wheel of each decides. A plant with the
        ideal drive adds no check.
    margin : float
        Required stability margin: spectral radius <= 1 - margin.
    actuator_margin : float
        Required margin of the loop including the drive.
    extra_delay_samples : int
        Extra delay the loop must tolerate.
    delay_limit : int
        Search limit of :func:`max_stable_delay`.
    observer_input : {"applied", "command", "measured", "predicted"}, optional
        What the LESO is fed; default the gain set's ``observer_input``.
    actuator : Plant or sequence of Plants, optional
        Deprecated name of ``plant`` (used when ``plant`` is None).
    """
    plants = _plants_for_check(plant, actuator)
    drives = tuple(one for one in plants if not one.drive.ideal)
    if delay_samples is None:
        delay_samples = plants[0].delay_samples if plants else int(gains.delay_samples)
    chosen_input = gains.observer_input if observer_input is None else observer_input
    _check_observer_input(chosen_input)
    checks: list[SafetyCheck] = []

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
    if controller_kind(gains.controller).uses_observer:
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
    has_actuator = bool(drives)
    observer_radius: float | None = None
    bound = 1.0 - margin
    if structure_ok:

        def radius_at(delay: int, one: Plant | None) -> float:
            return spectral_radius(gains, delay, one, observer_input=chosen_input)

        if controller_kind(gains.controller).uses_observer:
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
        radius = radius_at(delay_samples, None)
        loop_ok = radius <= bound
        checks.append(
            SafetyCheck(
                "closed_loop",
                loop_ok,
                f"closed-loop spectral radius {radius:.4f} {'<=' if loop_ok else '>'} "
                f"{bound:.4f} at {_samples(delay_samples)} of delay (ideal actuator, observer fed "
                f"{chosen_input!r})",
                radius,
                bound,
            )
        )
        worst_delay = max_stable_delay(gains, None, delay_limit, observer_input=chosen_input)
        if has_actuator:
            actuator_bound = 1.0 - actuator_margin
            actuator_radius = max(radius_at(delay_samples, one) for one in drives)
            actuator_ok = actuator_radius <= actuator_bound
            checks.append(
                SafetyCheck(
                    "closed_loop_actuator",
                    actuator_ok,
                    f"closed-loop spectral radius with the wheel-speed loop "
                    f"{actuator_radius:.4f} {'<=' if actuator_ok else '>'} {actuator_bound:.4f} "
                    f"at {_samples(delay_samples)} of delay ({drives[0].drive.label()})",
                    actuator_radius,
                    actuator_bound,
                )
            )
            actuator_delay = min(
                max_stable_delay(gains, one, delay_limit, observer_input=chosen_input)
                for one in drives
            )
        late = delay_samples + extra_delay_samples
        late_radius = max(radius_at(late, one) for one in (drives or (None,)))
        late_ok = late_radius < 1.0
        checks.append(
            SafetyCheck(
                "delay_robustness",
                late_ok,
                f"with {_samples(late)} of delay "
                f"({'with the wheel-speed loop' if has_actuator else 'ideal actuator'}) the "
                f"spectral radius is {late_radius:.4f} "
                f"({'stable' if late_ok else 'unstable'}; required < 1)",
                late_radius,
                1.0,
            )
        )

        margins_record = _margin_checks(
            gains, delay_samples, drives, chosen_input, extra_delay_samples, checks
        )
    else:
        margins_record = None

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
        observer_input=chosen_input,
        margins=None if margins_record is None else margins_record.to_dict(),
    )


def _margin_checks(
    gains: GainSet,
    delay_samples: int,
    drives: Sequence[Plant],
    observer_input: str,
    extra_delay_samples: int,
    checks: list[SafetyCheck],
) -> Any:
    """Append the margin checks (see :func:`check_gains`); return the worst plant's margins."""
    from mrba_tune.control.margins import (
        DELAY_MARGIN_FLOOR_SAMPLES,
        DISK_MARGIN_FLOOR,
        GAIN_MARGIN_FLOOR_DB,
        PHASE_MARGIN_FLOOR_DEG,
    )

    found = [
        loop_margins(gains, delay_samples, one, observer_input=observer_input)
        for one in (tuple(drives) or (None,))
    ]
    worst = min(found, key=lambda one: one.worst("disk_margin") or 0.0)
    where = (
        f"at {_samples(delay_samples)} of delay, "
        f"{'with the wheel-speed loop' if drives else 'ideal actuator'}"
    )

    def worst_of(name: str) -> float | None:
        values = [one.worst(name) for one in found]
        known = [v for v in values if v is not None]
        return min(known) if known else None

    disk = worst_of("disk_margin") or 0.0
    disk_ok = disk >= DISK_MARGIN_FLOOR
    checks.append(
        SafetyCheck(
            "disk_margin",
            disk_ok,
            f"disk margin {disk:.3f} {'>=' if disk_ok else '<'} {DISK_MARGIN_FLOOR:.3f} at the "
            f"plant input ({where})",
            disk,
            DISK_MARGIN_FLOOR,
        )
    )
    stable = all(one.stable for one in found)
    upper = worst_of("gain_margin_db") if stable else 0.0
    lows = [axis.gain_margin_low_db for one in found for axis in one.axes if stable]
    low = max((v for v in lows if v is not None), default=None)
    gain_ok = (upper is None or upper >= GAIN_MARGIN_FLOOR_DB) and (
        low is None or low <= -GAIN_MARGIN_FLOOR_DB
    )
    shown = "no limit" if upper is None else f"{upper:.1f} dB"
    checks.append(
        SafetyCheck(
            "gain_margin",
            bool(gain_ok),
            f"gain margin {shown}"
            + ("" if low is None else f" (low side {low:.1f} dB)")
            + f" {'meets' if gain_ok else 'below'} the {GAIN_MARGIN_FLOOR_DB:g} dB floor ({where})",
            upper,
            GAIN_MARGIN_FLOOR_DB,
        )
    )
    phase = worst_of("phase_margin_deg") if stable else 0.0
    phase_ok = phase is None or phase >= PHASE_MARGIN_FLOOR_DEG
    checks.append(
        SafetyCheck(
            "phase_margin",
            phase_ok,
            f"phase margin {'no limit' if phase is None else f'{phase:.1f} deg'} "
            f"{'>=' if phase_ok else '<'} {PHASE_MARGIN_FLOOR_DEG:g} deg ({where})",
            phase,
            PHASE_MARGIN_FLOOR_DEG,
        )
    )
    floor = max(float(extra_delay_samples), DELAY_MARGIN_FLOOR_SAMPLES)
    delay = worst_of("delay_margin_samples") if stable else 0.0
    delay_ok = delay is None or delay > floor
    period_ms = 1000.0 / float(gains.sample_rate_hz)
    checks.append(
        SafetyCheck(
            "delay_margin",
            delay_ok,
            "delay margin "
            + ("no limit" if delay is None else f"{delay:.2f} samples ({delay * period_ms:.1f} ms)")
            + f" {'>' if delay_ok else '<='} {floor:g} sample(s) of delay the controller does not "
            f"know of ({where})",
            delay,
            floor,
        )
    )
    return worst


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _check_form(form: str) -> None:
    if form not in OBSERVER_FORMS:
        raise ValueError(f"unknown observer form {form!r}; expected one of {list(OBSERVER_FORMS)}")


def _samples(count: int) -> str:
    return f"{count} sample" if count == 1 else f"{count} samples"


def _check_delay(delay_samples: int) -> None:
    if delay_samples < 0:
        raise ValueError(f"delay_samples must be >= 0, found {delay_samples}")


def _sorted_poles(poles: NDArray[Any]) -> NDArray[np.complex128]:
    """Poles by decreasing magnitude, then increasing imaginary part (a stable, total order)."""
    poles = np.asarray(poles, dtype=complex)
    order = np.lexsort((poles.imag, -np.abs(poles)))
    return poles[order]
