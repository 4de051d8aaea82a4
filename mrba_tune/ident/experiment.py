"""Optimal input design: a voltage schedule that identifies the wheel-motor model best.

From a prior model (a guess, a datasheet, or a first identification) this module optimises a
piecewise-constant voltage schedule for the information the output-error fit
(:mod:`mrba_tune.ident.fit`) will have, under the robot's limits.

Information. The fit's Gauss-Newton covariance is ``sigma^2 (J^T J)^-1``, where ``J`` holds the
derivatives of the simulated speed with respect to the free parameters. The same ``J`` is
computed here before any log exists: the schedule is rolled out through the structure's exact
step (:mod:`mrba_tune.ident.structures`, the CasADi expression the fit differentiates) with the
forward-sensitivity recursion of the fit, and the Fisher information is
``F = sum_k S_k^T S_k / sigma^2`` with ``sigma`` the prior's speed RMSE (or ``noise``). The
predicted standard errors are ``sqrt(diag(F^-1))``. The per-log initial speed that the fit also
estimates is left out: the schedule starts from rest, where it is known.

Criteria. D-optimal maximises ``log det F`` (the volume of the confidence ellipsoid; invariant to
the parameters' units); A-optimal minimises ``trace(F_rel^-1)``, the sum of the squared
*relative* standard errors (``F_rel = diag(theta) F diag(theta)``, so that a parameter in kg m^2
and one in N m weigh alike).

Limits. The voltage bound holds by construction (box bounds, then a clip). The predicted speed
``|w| <= max_speed (1 - margin)`` and, for a floor run, each wheel's net rolled distance
``|theta r| <= max_travel (1 - margin)`` (a linear axis: its position) enter the optimisation as
a quadratic penalty and are then enforced by scaling the schedule down until the prior model's
simulation keeps them. The margin is ``margin`` plus twice the prior's relative standard error
of the top-speed gain ``input_gain / viscous_friction`` (first-order propagation from the model
file's standard errors), so a prior that is not the truth still keeps the real robot inside
the bounds.

Coulomb friction and the torque offset enter the drive as ``-tau_c sgn(w) - tau_0``: only runs in
both directions separate them, so the information (and the design) needs zero-speed crossings;
the design counts them and warns when a channel has fewer than :data:`MIN_CROSSINGS`.

Optimiser: L-BFGS-B on the segment levels; the gradient of the criterion is one reverse sweep of
CasADi's algorithmic differentiation through the rollout (``d log det F / du = tr(F^-1 dF/du)``
with ``F^-1`` held as a constant), started from a seeded random binary sequence.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError, NumericalError, closest_match
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.ident.structures.base import SHARED_SECTION

__all__ = [
    "BASELINES",
    "CRITERIA",
    "ExperimentDesign",
    "ScheduleEvaluation",
    "BASELINE_KINDS",
    "baseline_schedule",
    "design_experiment",
    "predicted_errors",
    "free_parameters",
    "schedule_columns",
    "schedule_log",
]

#: Design criteria: ``d`` (log det of the information), ``a`` (trace of the relative inverse).
CRITERIA = ("d", "a")
#: Hand-made schedules the design is compared with (:mod:`mrba_tune.ident.synthetic`'s signals).
BASELINES = ("prbs", "chirp", "steps")
#: Every hand-made schedule :func:`baseline_schedule` makes (``mixed``: the shipped logs' mix).
BASELINE_KINDS = (*BASELINES, "mixed")
#: Fewest zero-speed crossings a channel needs to separate Coulomb friction from the offset.
MIN_CROSSINGS = 4
#: Default speed noise [rad/s or m/s] when the prior has no fit RMSE (the synthetic logs' noise).
DEFAULT_NOISE = 0.05
#: Optimiser iterations, the penalty weights it moves between, and its step (in units of the
#: voltage bound).
ITERATIONS = 300
PENALTY_ROUNDS = (1e1, 1e4)
ADAM_STEP = 0.02
#: Default segment length as a fraction of the prior's mechanical time constant.
HOLD_FRACTION = 0.2


# ---------------------------------------------------------------------------------------------
# Results
@dataclass(frozen=True)
class ScheduleEvaluation:
    """What a schedule gives on the prior model: information, predicted errors, response.

    Attributes
    ----------
    label : str
        ``designed`` or a baseline's name.
    parameter_names : tuple of str
        Qualified free parameters (``left.inertia``, ``coupling.yaw_inertia``), in the order of
        the information matrix.
    information : tuple of tuple of float
        Fisher information ``F`` [1/unit_i/unit_j], square in ``parameter_names`` order.
    stderr : dict
        Predicted standard error of each free parameter [its unit].
    relative_stderr : dict
        ``stderr / |value|`` [-].
    max_abs_correlation : float
        Largest ``|correlation|`` between two free parameters of ``F^-1`` [-].
    log_det : float
        ``log det F_rel`` (relative parameters) [-].
    peak_speed : tuple of float
        Largest ``|w|`` per channel on the prior model [rad/s or m/s].
    peak_travel_m : tuple of float
        Largest net rolled distance ``|theta r|`` (linear axis: ``|x|``) per channel [m].
    zero_crossings : tuple of int
        Zero-speed crossings per channel.
    amplitude_scale : float
        Factor the schedule was scaled by to keep the limits (1: not scaled).
    """

    label: str
    parameter_names: tuple[str, ...]
    information: tuple[tuple[float, ...], ...]
    stderr: dict[str, float]
    relative_stderr: dict[str, float]
    max_abs_correlation: float
    log_det: float
    peak_speed: tuple[float, ...]
    peak_travel_m: tuple[float, ...]
    zero_crossings: tuple[int, ...]
    amplitude_scale: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["parameter_names"] = list(self.parameter_names)
        data["information"] = [list(r) for r in self.information]
        data["peak_speed"] = list(self.peak_speed)
        data["peak_travel_m"] = list(self.peak_travel_m)
        data["zero_crossings"] = list(self.zero_crossings)
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ScheduleEvaluation:
        return cls(
            label=str(data["label"]),
            parameter_names=tuple(data["parameter_names"]),
            information=tuple(tuple(float(x) for x in r) for r in data["information"]),
            stderr={k: float(v) for k, v in data["stderr"].items()},
            relative_stderr={k: float(v) for k, v in data["relative_stderr"].items()},
            max_abs_correlation=float(data["max_abs_correlation"]),
            log_det=float(data["log_det"]),
            peak_speed=tuple(float(x) for x in data["peak_speed"]),
            peak_travel_m=tuple(float(x) for x in data["peak_travel_m"]),
            zero_crossings=tuple(int(x) for x in data["zero_crossings"]),
            amplitude_scale=float(data.get("amplitude_scale", 1.0)),
        )


@dataclass(frozen=True)
class ExperimentDesign:
    """A designed experiment: the schedule, its predicted response and errors, the baselines.

    Arrays follow the package convention: time along axis 0, channels along axis 1.

    Attributes
    ----------
    time_s : ndarray (N,)
        Sample times from 0 [s].
    voltage_V : ndarray (N, C)
        The schedule, held over each sample [V]; ``|voltage_V| <= max_voltage_V``.
    predicted_speed : ndarray (N, C)
        The prior model's speed under the schedule [rad/s or m/s].
    predicted_travel_m : ndarray (N, C)
        Net rolled distance ``theta r`` per wheel (linear axis: position) [m].
    channel_names : tuple of str
        ``left, right`` or ``axis``.
    criterion : str
        ``d`` or ``a``.
    hold_s : float
        Length of each constant-voltage segment [s].
    limits : dict
        ``max_voltage_V``, ``max_speed``, ``max_travel_m`` (None: no travel bound), ``margin``
        (total fraction kept free), ``speed_limit`` and ``travel_limit_m`` (the bounds used).
    noise : float
        Speed noise standard deviation the information assumes [rad/s or m/s].
    designed : ScheduleEvaluation
        The designed schedule on the prior model.
    baselines : dict
        Name -> :class:`ScheduleEvaluation` of a hand-made schedule (PRBS, chirp, steps) of the
        same duration and voltage bound, scaled into the same speed and travel bounds.
    structure, axis : str
        The prior model's structure and axis kind.
    speed_unit : str
        ``rad/s`` or ``m/s``.
    warnings : tuple of str
        E.g. too few zero crossings.
    """

    time_s: NDArray[np.float64]
    voltage_V: NDArray[np.float64]
    predicted_speed: NDArray[np.float64]
    predicted_travel_m: NDArray[np.float64]
    channel_names: tuple[str, ...]
    criterion: str
    hold_s: float
    limits: dict[str, Any]
    noise: float
    designed: ScheduleEvaluation
    baselines: dict[str, ScheduleEvaluation]
    structure: str
    axis: str = "rotary"
    speed_unit: str = "rad/s"
    warnings: tuple[str, ...] = ()
    seed: int = 0
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        """Length of the schedule: samples x sample time [s]."""
        return float(self.time_s.size / self.sample_rate_hz)

    @property
    def sample_rate_hz(self) -> float:
        """Rate of the schedule [Hz]."""
        return float(1.0 / np.median(np.diff(self.time_s)))

    def columns(self) -> dict[str, NDArray[np.float64]]:
        """The schedule's drive-log columns (``voltage_left``, ``voltage_right`` or ``voltage``)."""
        return schedule_columns(self.voltage_V, self.channel_names)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": "mrba-tune/experiment-design/1",
            "time_s": self.time_s.tolist(),
            "voltage_V": self.voltage_V.tolist(),
            "predicted_speed": self.predicted_speed.tolist(),
            "predicted_travel_m": self.predicted_travel_m.tolist(),
            "channel_names": list(self.channel_names),
            "criterion": self.criterion,
            "hold_s": self.hold_s,
            "limits": dict(self.limits),
            "noise": self.noise,
            "designed": self.designed.to_dict(),
            "baselines": {k: v.to_dict() for k, v in self.baselines.items()},
            "structure": self.structure,
            "axis": self.axis,
            "speed_unit": self.speed_unit,
            "warnings": list(self.warnings),
            "seed": self.seed,
            "details": dict(self.details),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ExperimentDesign:
        def matrix(key: str) -> NDArray[np.float64]:
            return np.asarray(data[key], dtype=float).reshape(len(data["time_s"]), -1)

        return cls(
            time_s=np.asarray(data["time_s"], dtype=float),
            voltage_V=matrix("voltage_V"),
            predicted_speed=matrix("predicted_speed"),
            predicted_travel_m=matrix("predicted_travel_m"),
            channel_names=tuple(data["channel_names"]),
            criterion=str(data["criterion"]),
            hold_s=float(data["hold_s"]),
            limits=dict(data["limits"]),
            noise=float(data["noise"]),
            designed=ScheduleEvaluation.from_dict(data["designed"]),
            baselines={
                k: ScheduleEvaluation.from_dict(v) for k, v in data.get("baselines", {}).items()
            },
            structure=str(data["structure"]),
            axis=str(data.get("axis", "rotary")),
            speed_unit=str(data.get("speed_unit", "rad/s")),
            warnings=tuple(data.get("warnings", ())),
            seed=int(data.get("seed", 0)),
            details=dict(data.get("details", {})),
        )

    def describe(self) -> str:
        """A text table: predicted standard errors of the design and the baselines."""
        labels = ["designed", *self.baselines]
        evaluations = [self.designed, *self.baselines.values()]
        width = max(len(n) for n in self.designed.parameter_names) + 2
        lines = [
            f"{self.criterion.upper()}-optimal schedule: {self.duration_s:g} s "
            f"at {self.sample_rate_hz:g} Hz, {self.hold_s:g} s segments, |V| <= "
            f"{self.limits['max_voltage_V']:g} V, |speed| <= {self.limits['speed_limit']:.4g} "
            f"{self.speed_unit} (bound {self.limits['max_speed']:g} less a "
            f"{100 * self.limits['margin']:.1f} % margin)"
            + (
                f", travel <= {self.limits['travel_limit_m']:.4g} m"
                if self.limits.get("travel_limit_m") is not None
                else ""
            ),
            f"predicted relative standard errors [%] (speed noise {self.noise:.3g} "
            f"{self.speed_unit}; baselines: same duration and bounds):",
            "parameter".ljust(width) + "".join(f"{label:>11}" for label in labels),
        ]
        for name in self.designed.parameter_names:
            row = name.ljust(width)
            for evaluation in evaluations:
                row += f"{100 * evaluation.relative_stderr[name]:>11.3g}"
            lines.append(row)
        lines.append(
            "max |corr|".ljust(width)
            + "".join(f"{e.max_abs_correlation:>11.3f}" for e in evaluations)
        )
        lines.append(
            "peak speed".ljust(width) + "".join(f"{max(e.peak_speed):>11.3g}" for e in evaluations)
        )
        lines.append(
            "crossings".ljust(width) + "".join(f"{min(e.zero_crossings):>11d}" for e in evaluations)
        )
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def schedule_columns(
    voltage_V: NDArray[np.float64], channel_names: Sequence[str]
) -> dict[str, NDArray[np.float64]]:
    """Drive-log voltage columns of a schedule of shape (N, C): ``voltage_<ch>`` or ``voltage``."""
    if tuple(channel_names) == ("axis",):
        return {"voltage": np.asarray(voltage_V[:, 0], dtype=float)}
    return {
        f"voltage_{c}": np.asarray(voltage_V[:, k], dtype=float)
        for k, c in enumerate(channel_names)
    }


# ---------------------------------------------------------------------------------------------
# The prior model as the fit sees it
def _default_fixes(model: MotorModel) -> dict[str, float]:
    """The fit's default scale fix: ``input_gain`` (and ``base_mass`` for coupled) at the prior."""
    fixes = {f"{c}.input_gain": model.channels[c].value("input_gain") for c in model.channel_names}
    if model.structure_spec.shared_parameters:
        fixes[f"{SHARED_SECTION}.base_mass"] = model.shared_values()["base_mass"]
    return fixes


def free_parameters(model: MotorModel, fixed: Sequence[str] | None = None) -> tuple[str, ...]:
    """Qualified parameters the fit will estimate: all but the ``fixed`` ones.

    Parameters
    ----------
    model : MotorModel
        The prior.
    fixed : sequence of str, optional
        ``NAME`` (every channel) or ``CHANNEL.NAME`` the fit will fix (``--fix``). Default: the
        fit's own scale choice, ``input_gain`` (and ``base_mass`` for ``coupled``).

    Raises
    ------
    ConfigError
        An unknown name, or nothing left to estimate.
    """
    from mrba_tune.ident.fit import qualified_units

    units = qualified_units(model.structure, model.channel_names, model.axis)
    if fixed is None:
        chosen = set(_default_fixes(model))
    else:
        plain = sorted({q.split(".", 1)[1] for q in units})
        chosen = set()
        for name in fixed:
            if name in units:
                chosen.add(name)
            elif name in plain:
                chosen.update(q for q in units if q.split(".", 1)[1] == name)
            else:
                raise ConfigError(
                    f"--fix: unknown parameter '{name}' for the {model.structure} structure"
                    f"{closest_match(name, plain + sorted(units))}; parameters are {plain}"
                )
    free = tuple(q for q in units if q not in chosen)
    if not free:
        raise ConfigError("--fix: every parameter is fixed, so there is nothing to design for")
    return free


def _value(model: MotorModel, qualified: str) -> float:
    owner, name = qualified.split(".", 1)
    if owner == SHARED_SECTION:
        return float(model.shared_values()[name])
    return model.channels[owner].value(name)


def _stderr(model: MotorModel, qualified: str) -> float:
    owner, name = qualified.split(".", 1)
    if owner == SHARED_SECTION:
        return 0.0
    return float(model.channels[owner].parameters[name].stderr)


def _scales(model: MotorModel, names: Sequence[str], max_voltage_V: float) -> NDArray[np.float64]:
    """|value| per parameter for relative errors; a prior of (near) zero, where a relative error
    means nothing, uses 1 % of the channel's drive torque at the voltage bound (1 % of the bound
    for a dead-zone)."""
    out = []
    for q in names:
        owner = q.split(".", 1)[0]
        value = abs(_value(model, q))
        if owner == SHARED_SECTION:
            out.append(value or 1.0)
            continue
        reference = 0.01 * abs(model.channels[owner].value("input_gain")) * max_voltage_V
        if q.endswith(".dead_zone"):
            reference = 0.01 * max_voltage_V
        out.append(value if value > 1e-6 * reference else reference)
    return np.array(out)


def prior_margin(model: MotorModel) -> float:
    """Twice the prior's largest relative standard error of ``input_gain / viscous_friction``."""
    worst = 0.0
    for channel in model.channel_names:
        params = model.channels[channel].parameters
        gain, viscous = params["input_gain"], params["viscous_friction"]
        relative = np.hypot(
            gain.stderr / max(abs(gain.value), 1e-300),
            viscous.stderr / max(abs(viscous.value), 1e-300),
        )
        worst = max(worst, float(relative))
    return 2.0 * worst


# ---------------------------------------------------------------------------------------------
# Rollout of a schedule with sensitivities (the fit's step and recursion)
def _geometry(model: MotorModel, wheel_radius_m: float | None) -> dict[str, float]:
    from mrba_tune.plant.robot import RobotConfig

    config = RobotConfig()
    geometry = {"wheel_radius_m": config.wheel_radius_m, "track_width_m": config.track_width_m}
    if model.structure_spec.needs_geometry:
        shared = model.shared_values()
        geometry = {k: shared[k] for k in geometry}
    if wheel_radius_m is not None:
        geometry["wheel_radius_m"] = float(wheel_radius_m)
    return geometry


@dataclass
class _Group:
    """One fit group (channels fitted together) and its CasADi information function."""

    channels: tuple[str, ...]
    columns: tuple[int, ...]
    names: tuple[str, ...]  # every parameter of the group, in the fit's order
    free: tuple[str, ...]  # the free ones
    values: NDArray[np.float64]
    scales: NDArray[np.float64]
    function: Any = None  # (u, p, scales, W, rho, limits) -> F_rel, penalty, gradient, states
    rollout: Any = None  # the fit's sample-by-sample rollout (predicted errors of any schedule)


def _groups(model: MotorModel, free: Sequence[str]) -> list[_Group]:
    from mrba_tune.ident.fit import qualified_units

    units = qualified_units(model.structure, model.channel_names, model.axis)
    groups = []
    for group in model.structure_spec.fit_groups(model.channel_names):
        names = tuple(q for q in units if q.split(".")[0] in (*group, SHARED_SECTION))
        group_free = tuple(q for q in names if q in free)
        values = np.array([_value(model, q) for q in names])
        groups.append(
            _Group(
                group,
                tuple(model.channel_names.index(c) for c in group),
                names,
                group_free,
                values,
                np.ones(len(group_free)),
            )
        )
    return groups


def _build_function(
    model: MotorModel,
    group: _Group,
    samples: int,
    segment_of_sample: NDArray[np.int_],
    segments: int,
    dt_s: float,
    noise: float,
    wheel_radius_m: float,
) -> Any:
    """CasADi function of the segment levels: relative information, penalty, their gradient."""
    import casadi as ca

    from mrba_tune.ident.fit import _build_rollout

    geometry = _geometry(model, wheel_radius_m)
    rollout = _build_rollout(model.structure, group.channels, group.names, True, geometry)
    nc = len(group.channels)
    nx = 2 * nc
    n_all = len(group.names)
    steps = samples - 1
    mapped = rollout.augmented.mapaccum("steps", steps)
    levels = ca.MX.sym("levels", nc, segments)
    # Segment levels -> sample voltages: a constant 0/1 matrix (segments x steps).
    pattern = ca.Sparsity.triplet(
        segments, steps, [int(s) for s in segment_of_sample[:steps]], list(range(steps))
    )
    voltage = ca.mtimes(levels, ca.DM(pattern, np.ones(steps)))
    p = ca.MX.sym("p", n_all)
    start = np.zeros(nx + nx * (nx + n_all))
    states = mapped(ca.DM(start), voltage, ca.DM(np.full((1, steps), dt_s)), ca.repmat(p, 1, steps))
    free_index = [group.names.index(q) for q in group.free]
    blocks = []
    for c in range(nc):
        rows = [nx + (nx + j) * nx + c for j in free_index]
        blocks.append(states[rows, :])
    scales = ca.MX.sym("scales", len(free_index))
    information: Any = 0
    for block in blocks:
        scaled = ca.diag(scales) @ block
        information = information + ca.mtimes(scaled, scaled.T)
    information = information / noise**2
    weight = ca.MX.sym("W", len(free_index), len(free_index))
    rho = ca.MX.sym("rho")
    limits = ca.MX.sym("limits", 2)  # speed limit, travel limit (inf: none) [rad] or [m]
    speed = states[:nc, :]
    angle = states[nc:nx, :]
    # Squared relative excess over the limits, summed over the samples.
    excess_speed = ca.fmax(speed**2 / limits[0] ** 2 - 1.0, 0.0)
    excess_travel = ca.fmax(angle**2 / limits[1] ** 2 - 1.0, 0.0)
    penalty = ca.sum2(ca.sum1(excess_speed**2)) + ca.sum2(ca.sum1(excess_travel**2))
    objective = ca.trace(ca.mtimes(weight, information)) + rho * penalty
    gradient = ca.gradient(objective, levels)
    function = ca.Function(
        "mrba_experiment_information",
        [levels, p, scales, weight, rho, limits],
        [information, penalty, gradient],
    )
    # Compiled once per problem shape and machine (the fit's compiler and cache).
    from mrba_tune.sim.casadi_loop import compile_function

    return compile_function(function, "auto").function


# ---------------------------------------------------------------------------------------------
# Evaluation of a schedule on the prior
def _simulate(
    model: MotorModel, voltage_V: NDArray[np.float64], dt_s: float, radius_m: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Speed and travel (N, C) of the prior from rest (the structure's exact numpy step)."""
    n, nc = voltage_V.shape
    spec, shared = model.structure_spec, model.shared_values()
    names = model.channel_names
    params = {
        k: np.array(
            [
                model.channels[c].value(k) if k in model.channels[c].parameters else 0.0
                for c in names
            ]
        )
        for k in model.structure_spec.channel_parameter_units(model.axis)
    }
    params.setdefault("dead_zone", np.zeros(nc))
    speed = np.zeros((n, nc))
    angle = np.zeros((n, nc))
    w = np.zeros(nc)
    theta = np.zeros(nc)
    for k in range(n - 1):
        w_next = spec.step(w, voltage_V[k], dt_s, params, shared)
        theta = theta + dt_s * (w + w_next) / 2
        w = w_next
        speed[k + 1] = w
        angle[k + 1] = theta
    travel = angle * (radius_m if model.axis == "rotary" else 1.0)
    return speed, travel


def _zero_crossings(speed: NDArray[np.float64], floor: float) -> tuple[int, ...]:
    """Sign changes of each channel's speed, ignoring |w| below ``floor``."""
    out = []
    for c in range(speed.shape[1]):
        w = speed[:, c]
        signs = np.sign(w[np.abs(w) > floor])
        out.append(int(np.count_nonzero(np.diff(signs) != 0)))
    return tuple(out)


def _relative_errors(
    information_rel: NDArray[np.float64],
) -> tuple[NDArray[np.float64], float, float]:
    """Relative stderrs, max |correlation| and log det of a relative information matrix."""
    sign, log_det = np.linalg.slogdet(information_rel)
    if sign <= 0 or not np.isfinite(log_det):
        n = information_rel.shape[0]
        return np.full(n, np.inf), 1.0, -np.inf
    covariance = np.linalg.inv(information_rel)
    relative = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    correlation = covariance / np.outer(relative, relative)
    off = correlation[~np.eye(len(relative), dtype=bool)]
    return relative, float(np.max(np.abs(off))) if off.size else 0.0, float(log_det)


class _Problem:
    """The design problem on one prior: schedule grid, fit groups, their functions."""

    def __init__(
        self,
        model: MotorModel,
        free: Sequence[str],
        samples: int,
        dt_s: float,
        hold_samples: int,
        max_voltage_V: float,
        noise: float,
        radius_m: float,
    ) -> None:
        self.model = model
        self.samples = samples
        self.dt_s = dt_s
        self.radius_m = radius_m
        self.segment_of_sample = np.arange(samples) // hold_samples
        self.segments = int(self.segment_of_sample[-1]) + 1
        self.noise = noise
        self.groups = _groups(model, free)
        self.free = tuple(q for g in self.groups for q in g.free)
        for group in self.groups:
            group.scales = _scales(model, group.free, max_voltage_V)

    def build_functions(self) -> None:
        """The CasADi information functions of the segment levels (for the optimiser)."""
        for group in self.groups:
            group.function = _build_function(
                self.model,
                group,
                self.samples,
                self.segment_of_sample,
                self.segments,
                self.dt_s,
                self.noise,
                self.radius_m,
            )

    def information_of_voltage(self, voltage_V: NDArray[np.float64]) -> NDArray[np.float64]:
        """Relative information of a sample-by-sample schedule (N, C), block-diagonal by group."""
        total = len(self.free)
        out = np.zeros((total, total))
        offset = 0
        for group in self.groups:
            info = _sample_information(self, group, voltage_V)
            n = info.shape[0]
            out[offset : offset + n, offset : offset + n] = info
            offset += n
        return out

    def evaluate(
        self, label: str, voltage_V: NDArray[np.float64], amplitude_scale: float = 1.0
    ) -> ScheduleEvaluation:
        information_rel = self.information_of_voltage(voltage_V)
        relative, correlation, log_det = _relative_errors(information_rel)
        scales = np.concatenate([g.scales for g in self.groups])
        values = np.concatenate([[_value(self.model, q) for q in g.free] for g in self.groups])
        stderr = relative * scales
        information = information_rel / np.outer(scales, scales)
        speed, travel = _simulate(self.model, voltage_V, self.dt_s, self.radius_m)
        floor = 0.01 * max(float(np.max(np.abs(speed))), 1e-12)
        relative_to_value = stderr / np.maximum(np.abs(values), 1e-300)
        return ScheduleEvaluation(
            label=label,
            parameter_names=self.free,
            information=tuple(tuple(float(x) for x in r) for r in information),
            stderr=dict(zip(self.free, map(float, stderr), strict=True)),
            relative_stderr=dict(zip(self.free, map(float, relative_to_value), strict=True)),
            max_abs_correlation=correlation,
            log_det=log_det,
            peak_speed=tuple(float(x) for x in np.max(np.abs(speed), axis=0)),
            peak_travel_m=tuple(float(x) for x in np.max(np.abs(travel), axis=0)),
            zero_crossings=_zero_crossings(speed, floor),
            amplitude_scale=float(amplitude_scale),
        )


def _sample_information(
    problem: _Problem, group: _Group, voltage_V: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Relative information of a sample-rate schedule for one group (the fit's rollout)."""
    from mrba_tune.data.logs import DriveLog
    from mrba_tune.ident.fit import _build_rollout

    if group.rollout is None:
        geometry = _geometry(problem.model, problem.radius_m)
        group.rollout = _build_rollout(
            problem.model.structure, group.channels, group.names, False, geometry
        )
    nc = len(group.channels)

    time_s = np.arange(voltage_V.shape[0], dtype=float) * problem.dt_s
    log = DriveLog(
        "schedule",
        time_s,
        np.asarray(voltage_V[:, group.columns], dtype=float),
        np.zeros((time_s.size, nc)),
        "velocity",
        group.channels,
        "velocity",
    )
    _, sens = group.rollout.simulate_with_sensitivity(log, group.values, np.zeros(nc))
    free_index = [nc + group.names.index(q) for q in group.free]
    information = np.zeros((len(free_index), len(free_index)))
    for c in range(nc):
        block = sens[:, c, free_index] * group.scales[None, :]
        information += block.T @ block
    return information / problem.noise**2


# ---------------------------------------------------------------------------------------------
# Limits
def fit_to_limits(
    problem: _Problem,
    voltage_V: NDArray[np.float64],
    speed_limit: float,
    travel_limit_m: float | None,
) -> tuple[NDArray[np.float64], float]:
    """``voltage_V`` scaled down (one factor) until the prior keeps the speed and travel limits.

    Returns the scaled schedule and the factor. Raises :class:`NumericalError` if no factor
    above 1e-3 keeps them.
    """
    factor = 1.0
    for _ in range(40):
        scaled = voltage_V * factor
        speed, travel = _simulate(problem.model, scaled, problem.dt_s, problem.radius_m)
        ratios = [float(np.max(np.abs(speed))) / speed_limit]
        if travel_limit_m is not None:
            ratios.append(float(np.max(np.abs(travel))) / travel_limit_m)
        worst = max(ratios)
        if worst <= 1.0:
            return scaled, factor
        # Speeds grow at most linearly with the voltage above the friction: shrink a bit more.
        factor *= min(0.98, 0.995 / worst)
        if factor < 1e-3:
            break
    raise NumericalError(
        "the schedule cannot be kept inside the speed and travel bounds on the prior model "
        "(scaled to 0.1 % of its voltage); raise --max-speed or --max-travel"
    )


# ---------------------------------------------------------------------------------------------
# The design
def _check_positive(flag: str, value: float | None, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if value is None or not np.isfinite(value) or value <= 0:
        raise ConfigError(
            f"{flag} must be a positive finite number, got {value}; give e.g. {flag} 1"
        )


def baseline_schedule(
    kind: str, time_s: NDArray[np.float64], channels: int, max_voltage_V: float, seed: int = 0
) -> NDArray[np.float64]:
    """A hand-made schedule (N, C) of the shipped synthetic logs' signals at full amplitude.

    ``prbs``: +/- ``max_voltage_V`` on a 0.3 s clock; ``chirp``: logarithmic 0.05-5 Hz of
    amplitude ``max_voltage_V``; ``steps``: levels held 1.5-4 s, both signs, with rests;
    ``mixed``: a quarter each of steps, PRBS, chirp and ramps, as in the shipped logs
    (:mod:`mrba_tune.ident.synthetic`). Each channel gets its own draw (seeded).
    """
    from mrba_tune.ident import synthetic

    rng = np.random.default_rng(seed)
    columns = []
    for _ in range(channels):
        if kind == "prbs":
            columns.append(synthetic.prbs(rng, time_s, max_voltage_V, 0.3))
        elif kind == "chirp":
            columns.append(synthetic.chirp(time_s, max_voltage_V, 0.05, 5.0))
        elif kind == "steps":
            columns.append(synthetic.steps(rng, time_s, max_voltage_V))
        elif kind == "mixed":
            columns.append(synthetic.excitation(rng, time_s, "mixed", max_voltage_V))
        else:
            raise ConfigError(
                f"unknown baseline '{kind}'{closest_match(kind, BASELINE_KINDS)}; use "
                f"{list(BASELINE_KINDS)}"
            )
    return np.clip(np.column_stack(columns), -max_voltage_V, max_voltage_V)


def _criterion(
    information_rel: NDArray[np.float64], criterion: str
) -> tuple[float, NDArray[np.float64]]:
    """Value to minimise and the constant weight W with d value = tr(W dF) at ``F``.

    D: ``-log det F``, W = ``-F^-1``. A: ``log trace(F^-1)`` (the log keeps the step size
    meaningful across orders of magnitude), W = ``-F^-2 / trace(F^-1)``.
    """
    n = information_rel.shape[0]
    info = 0.5 * (information_rel + information_rel.T)
    sign, log_det = np.linalg.slogdet(info)
    if sign <= 0 or not np.isfinite(log_det):
        # A singular start (a parameter the schedule does not excite): regularise to move on.
        info = info + (1e-9 * abs(np.trace(info)) / max(n, 1) + 1e-12) * np.eye(n)
        sign, log_det = np.linalg.slogdet(info)
    inverse = np.linalg.inv(info)
    if criterion == "d":
        return -float(log_det), np.asarray(-inverse, dtype=float)
    trace = float(np.trace(inverse))
    return float(np.log(trace)), np.asarray(-(inverse @ inverse) / trace, dtype=float)


def _optimise(
    group: _Group,
    levels: NDArray[np.float64],
    criterion: str,
    max_voltage_V: float,
    limits: tuple[float, float],
    iterations: int,
    progress: Callable[[str], object] | None,
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Projected Adam on the segment levels (in units of ``max_voltage_V``).

    The exact step has kinks where a wheel starts, stops or crosses zero inside a sample, so the
    information jumps there and a line search (L-BFGS-B) stops at the first jump; normalised
    steps of a set length (shrinking linearly to a tenth of :data:`ADAM_STEP`) walk over them.
    The penalty weight rises geometrically from :data:`PENALTY_ROUNDS`'s first to its last value
    over the first half; the best iterate that keeps the speed and travel limits (penalty below
    1e-9) is returned.
    """
    nf = len(group.free)
    zero = np.zeros((nf, nf))
    # Optimise against a limit 2 % inside the bound so that the final scaling is small.
    inner = [0.98 * limits[0], 0.98 * limits[1]]
    x = np.clip(np.asarray(levels, dtype=float), -1.0, 1.0)
    first = np.full(x.shape, 0.0)
    second = np.full(x.shape, 0.0)
    beta_1, beta_2, rate = 0.9, 0.999, ADAM_STEP
    best_x, best_value = x.copy(), np.inf
    low, high = np.log(PENALTY_ROUNDS[0]), np.log(PENALTY_ROUNDS[-1])
    value = np.inf
    for k in range(1, iterations + 1):
        rho = float(np.exp(low + (high - low) * min(1.0, 2.0 * k / iterations)))
        scaled = x * max_voltage_V
        out = group.function(scaled, group.values, group.scales, zero, 0.0, inner)
        value, weight = _criterion(np.array(out[0]), criterion)
        penalty = float(out[1])
        if penalty < 1e-9 and value < best_value:
            best_x, best_value = x.copy(), value
        out = group.function(scaled, group.values, group.scales, weight, rho, inner)
        gradient = np.array(out[2]) * max_voltage_V
        first = beta_1 * first + (1 - beta_1) * gradient
        second = beta_2 * second + (1 - beta_2) * gradient**2
        step = (first / (1 - beta_1**k)) / (np.sqrt(second / (1 - beta_2**k)) + 1e-12)
        # The step shrinks linearly to a tenth: large moves first, then refinement.
        x = np.clip(x - rate * (1.0 - 0.9 * k / iterations) * step, -1.0, 1.0)
        if progress is not None and (k % max(iterations // 5, 1) == 0 or k == iterations):
            progress(
                f"channels {'+'.join(group.channels)}: iteration {k}/{iterations}, criterion "
                f"{value:.5g}, best within the limits {best_value:.5g}"
            )
    if not np.isfinite(best_value):
        best_x = x  # never inside the limits: the final scaling brings it there
    record = {
        "channels": list(group.channels),
        "iterations": iterations,
        "criterion_value": float(best_value if np.isfinite(best_value) else value),
    }
    return best_x, record


def design_experiment(
    model: MotorModel,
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
    fixed: Sequence[str] | None = None,
    wheel_radius_m: float | None = None,
    seed: int = 0,
    iterations: int = ITERATIONS,
    baselines: Sequence[str] = BASELINES,
    progress: Callable[[str], object] | None = None,
) -> ExperimentDesign:
    """Optimise a voltage schedule for the identification of ``model`` (module docstring).

    Parameters
    ----------
    model : MotorModel
        The prior (any registered structure, one axis or two wheels).
    duration_s : float
        Length of the experiment [s].
    max_voltage_V : float
        Voltage bound: ``|V| <= max_voltage_V`` at every sample [V].
    max_speed : float
        Speed bound on the prior's predicted speed, before the margin [rad/s, m/s for linear].
    max_travel_m : float, optional
        Bound on each wheel's net rolled distance ``|theta r|`` (linear axis: ``|x|``) [m].
    rate_hz : float, optional
        Sample rate of the schedule (default: the model's).
    criterion : {"d", "a"}
        D-optimal (log det) or A-optimal (sum of squared relative standard errors).
    hold_s : float, optional
        Length of each constant segment (default: the prior's mechanical time constant, at
        least 2 samples).
    margin : float
        Fraction of the speed and travel bounds kept free, before the prior's own uncertainty
        is added (:func:`prior_margin`); in [0, 0.9).
    noise : float, optional
        Speed noise standard deviation [rad/s or m/s] (default: the prior's fit RMSE, else
        :data:`DEFAULT_NOISE`).
    fixed : sequence of str, optional
        Parameters the fit will fix (default: its scale choice; :func:`free_parameters`).
    wheel_radius_m : float, optional
        Wheel radius for the travel (default: the model's coupling section, else 0.17 m).
    seed : int
        Seed of the start and of the baselines' random draws.
    iterations : int
        Optimiser iterations per penalty round.
    baselines : sequence of str
        Hand-made schedules to compare with (:data:`BASELINES`).
    progress : callable, optional
        Called with a short message per optimisation round.

    Returns
    -------
    ExperimentDesign

    Raises
    ------
    ConfigError
        A bound that is not a positive number, an unknown criterion or parameter, a prior that
        does not move at ``max_voltage_V``.
    NumericalError
        The information is singular for every schedule tried, or the bounds cannot be kept.
    """
    if criterion not in CRITERIA:
        raise ConfigError(
            f"--criterion: unknown criterion '{criterion}'"
            f"{closest_match(str(criterion), CRITERIA)}; use d (log det) or a (trace of the "
            "inverse)"
        )
    _check_positive("--duration", duration_s)
    _check_positive("--max-voltage", max_voltage_V)
    _check_positive("--max-speed", max_speed)
    _check_positive("--max-travel", max_travel_m, allow_none=True)
    _check_positive("--rate", rate_hz, allow_none=True)
    _check_positive("--hold", hold_s, allow_none=True)
    _check_positive("--noise", noise, allow_none=True)
    _check_positive("--wheel-radius", wheel_radius_m, allow_none=True)
    if not (np.isfinite(margin) and 0.0 <= margin < 0.9):
        raise ConfigError(f"--margin must be in [0, 0.9), got {margin}; give e.g. --margin 0.1")
    if iterations < 1:
        raise ConfigError(f"iterations must be >= 1, got {iterations}")
    rate = float(rate_hz or model.sample_rate_hz)
    dt_s = 1.0 / rate
    samples = int(round(duration_s * rate))
    if samples < 20:
        raise ConfigError(
            f"--duration {duration_s:g} s at {rate:g} Hz gives {samples} samples; give at least "
            f"{20 / rate:g} s"
        )
    time_s = np.arange(samples, dtype=float) * dt_s
    spec = model.structure_spec
    inertia = spec.straight_line_inertia(
        np.array([model.channels[c].value("inertia") for c in model.channel_names]),
        model.shared_values(),
    )
    viscous = np.array([model.channels[c].value("viscous_friction") for c in model.channel_names])
    time_constant_s = float(np.max(inertia / viscous))
    hold = float(hold_s) if hold_s is not None else HOLD_FRACTION * time_constant_s
    hold_samples = int(np.clip(round(hold * rate), 2, max(samples // 8, 2)))
    # A prior that cannot overcome its own friction at the bound gives no information.
    for c in model.channel_names:
        ch = model.channels[c]
        dead = ch.value("dead_zone") if "dead_zone" in ch.parameters else 0.0
        drive = ch.value("input_gain") * max(max_voltage_V - dead, 0.0)
        resist = ch.value("coulomb_friction") + abs(ch.value("torque_offset"))
        if drive <= resist:
            raise ConfigError(
                f"the prior model's {c} channel does not move at --max-voltage "
                f"{max_voltage_V:g} V (drive {drive:.3g} <= friction and offset {resist:.3g}); "
                "raise --max-voltage or check the prior"
            )
    fit_rmse = [float(model.channels[c].fit.get("rmse", 0.0) or 0.0) for c in model.channel_names]
    sigma = float(noise) if noise is not None else (max(fit_rmse) or DEFAULT_NOISE)
    radius = _geometry(model, wheel_radius_m)["wheel_radius_m"]
    total_margin = min(margin + prior_margin(model), 0.9)
    speed_limit = max_speed * (1.0 - total_margin)
    travel_limit = None if max_travel_m is None else max_travel_m * (1.0 - total_margin)
    angle_limit = (
        np.inf
        if travel_limit is None
        else travel_limit / (radius if model.axis == "rotary" else 1.0)
    )
    free = free_parameters(model, fixed)
    problem = _Problem(model, free, samples, dt_s, hold_samples, max_voltage_V, sigma, radius)
    problem.build_functions()
    nc = len(model.channel_names)
    rng = np.random.default_rng(seed)
    # Start: a random binary sequence on the segment grid, inside the speed bound.
    start_levels = rng.choice([-1.0, 1.0], size=(problem.segments, nc)) * 0.6 * max_voltage_V
    start_voltage = start_levels[problem.segment_of_sample]
    start_voltage, _ = fit_to_limits(problem, start_voltage, speed_limit, travel_limit)
    levels_all = start_voltage[np.arange(problem.segments) * hold_samples] / max_voltage_V
    details: dict[str, Any] = {"time_constant_s": time_constant_s, "optimiser": []}
    for group in problem.groups:
        cols = list(group.columns)
        shape = (len(cols), problem.segments)
        x0 = levels_all[:, cols].T.copy()
        best, record = _optimise(
            group, x0, criterion, max_voltage_V, (speed_limit, angle_limit), iterations, progress
        )
        details["optimiser"].append(record)
        levels_all[:, cols] = best.reshape(shape).T
    voltage = np.clip(
        levels_all[problem.segment_of_sample] * max_voltage_V, -max_voltage_V, max_voltage_V
    )
    voltage, scale = fit_to_limits(problem, voltage, speed_limit, travel_limit)
    voltage = np.clip(np.round(voltage, 3), -max_voltage_V, max_voltage_V)
    designed = problem.evaluate("designed", voltage, scale)
    if not np.isfinite(designed.log_det):
        raise NumericalError(
            "the Fisher information of the designed schedule is singular: some free parameter "
            "does not affect the predicted speed; fix it with --fix NAME"
        )
    speed, travel = _simulate(model, voltage, dt_s, radius)
    compared = {}
    for k, kind in enumerate(baselines):
        raw = baseline_schedule(kind, time_s, nc, max_voltage_V, seed + 1 + k)
        scaled, factor = fit_to_limits(problem, raw, speed_limit, travel_limit)
        compared[kind] = problem.evaluate(kind, np.round(scaled, 3), factor)
    warnings = []
    free_names = {q.split(".", 1)[1] for q in free}
    if free_names & {"coulomb_friction", "torque_offset"}:
        for c, crossings in zip(model.channel_names, designed.zero_crossings, strict=True):
            if crossings < MIN_CROSSINGS:
                warnings.append(
                    f"{c}: the predicted speed crosses zero {crossings} times (fewer than "
                    f"{MIN_CROSSINGS}): Coulomb friction and the offset are hard to separate"
                )
    return ExperimentDesign(
        time_s=time_s,
        voltage_V=voltage,
        predicted_speed=speed,
        predicted_travel_m=travel,
        channel_names=model.channel_names,
        criterion=criterion,
        hold_s=hold_samples * dt_s,
        limits={
            "max_voltage_V": float(max_voltage_V),
            "max_speed": float(max_speed),
            "max_travel_m": None if max_travel_m is None else float(max_travel_m),
            "margin": float(total_margin),
            "speed_limit": float(speed_limit),
            "travel_limit_m": None if travel_limit is None else float(travel_limit),
        },
        noise=sigma,
        designed=designed,
        baselines=compared,
        structure=model.structure,
        axis=model.axis,
        speed_unit="m/s" if model.axis == "linear" else "rad/s",
        warnings=tuple(warnings),
        seed=seed,
        details=details,
    )


def predicted_errors(
    model: MotorModel,
    voltage_V: NDArray[np.float64],
    rate_hz: float,
    *,
    noise: float = DEFAULT_NOISE,
    fixed: Sequence[str] | None = None,
    max_voltage_V: float | None = None,
    wheel_radius_m: float | None = None,
    label: str = "schedule",
) -> ScheduleEvaluation:
    """Information and predicted standard errors of any schedule (N, C) on ``model``.

    The schedule starts from rest at ``rate_hz``; ``fixed`` as in :func:`free_parameters`;
    ``max_voltage_V`` (default: the schedule's peak) only sets the scale of a parameter whose
    prior is zero.
    """
    voltage = np.asarray(voltage_V, dtype=float)
    if voltage.ndim != 2 or voltage.shape[1] != len(model.channel_names):
        raise ConfigError(
            f"the schedule has shape {voltage.shape}; expected (samples, "
            f"{len(model.channel_names)}) for channels {list(model.channel_names)}"
        )
    peak = float(max_voltage_V or np.max(np.abs(voltage)) or 1.0)
    radius = _geometry(model, wheel_radius_m)["wheel_radius_m"]
    problem = _Problem(
        model,
        free_parameters(model, fixed),
        voltage.shape[0],
        1.0 / rate_hz,
        1,
        peak,
        noise,
        radius,
    )
    return problem.evaluate(label, voltage)


def schedule_log(
    model: MotorModel,
    time_s: NDArray[np.float64],
    voltage_V: NDArray[np.float64],
    noise: float,
    seed: int,
    label: str = "schedule",
) -> Any:
    """A synthetic velocity log of ``model`` (the truth) replaying a schedule (N, C).

    The truth is simulated with :func:`mrba_tune.ident.synthetic.simulate_truth` from rest, one
    step a sample as in the shipped velocity logs (the first-order step of a held voltage is
    exact; the coupled structure's trapezoidal step is within 5e-5 relative at 200 Hz); white
    Gaussian noise of ``noise`` [rad/s or m/s] is added
    to the speed. Returns a :class:`~mrba_tune.data.logs.DriveLog` for
    :func:`mrba_tune.ident.fit.identify`.
    """
    from mrba_tune.ident.synthetic import SyntheticLog, simulate_truth, to_drive_log

    rng = np.random.default_rng(seed)
    voltage = np.asarray(voltage_V, dtype=float)
    speed, _ = simulate_truth(np.asarray(time_s, dtype=float), voltage, model, substeps=1)
    names = model.channel_names
    columns = schedule_columns(voltage, names)
    for k, c in enumerate(names):
        key = "velocity" if names == ("axis",) else f"velocity_{c}"
        columns[key] = speed[:, k] + noise * rng.standard_normal(time_s.size)
    return to_drive_log(SyntheticLog(np.asarray(time_s, dtype=float), columns, speed), label)
