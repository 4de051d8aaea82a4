"""Identification of the wheel-motor model from drive logs by output-error least squares.

Output error: the model is simulated on the measured voltage (at the log's own time stamps, with
the voltage held over each sample) and its speed, or for position/counts logs its angle, is
compared with the measurement. :func:`identify` minimises the sum of squared differences over all
experiments with :func:`scipy.optimize.least_squares` (trust-region reflective, bounds):

- **Shared parameters, per-experiment initial state.** The model parameters are common to every
  log; each log gets its own initial speed (and initial angle for position logs).
- **Exact Jacobian** (default ``jacobian="sensitivity"``): the forward sensitivity recursion
  S[k+1] = (df/dx) S[k] + df/dp of the discrete step map, with df/dx and df/dp from CasADi's
  algorithmic differentiation of the exact step, evaluated over the rollout by
  ``Function.mapaccum``. ``jacobian="finite-difference"`` (scipy's 2-point scheme) is kept for
  the benchmark only.
- **Initialiser**: an equation-error estimate (:func:`equation_error_estimate`): linear least
  squares of the inverse model on zero-phase-filtered speed, its derivative and voltage.
- **Multi-start**: the equation-error start plus ``starts - 1`` seeded random starts (each
  positive parameter multiplied by a log-uniform factor in [1/3, 3]); the lowest cost wins.
- **Robust loss**: ``loss="soft_l1"`` or ``"huber"`` (scipy), scaled by the residual MAD.

Identifiability: from voltage and speed alone only ratios are identifiable (all torques and
inertias scale together). If no scale-carrying parameter is fixed to a non-zero value, the
first-order structures fix ``input_gain = 1`` (a voltage-normalised model: torques then read as
volt-equivalents) and say so in the result, the model file and the CLI output; give
``--fix input_gain=VALUE`` (or any other known parameter) for physical units. The coupled
structure needs ``base_mass`` (weigh the base) and one torque scale (e.g. ``input_gain``) fixed:
voltage and speed give the wheels' 2x2 mass matrix only up to a common factor, and the base mass
alone does not set it (wheel and yaw inertia absorb it); it refuses to run without both.

Uncertainty: Gauss-Newton covariance sigma^2 (J^T J)^-1 with sigma^2 = SSE / (N - p) over the
free variables (parameters and initial states); standard errors, 95% intervals (Student t) and
the correlation matrix are reported. Warnings are raised for a poorly identified parameter
(95% half-width larger than its magnitude), |correlation| > 0.99, a singular J^T J, and
coloured residuals (the intervals are then optimistic).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.data.logs import DriveLog, zero_phase_derivative
from mrba_tune.errors import ConfigError, NumericalError, closest_match
from mrba_tune.ident.motor_model import (
    ChannelModel,
    MotorModel,
    Parameter,
    channel_parameter_units,
)
from mrba_tune.ident.structures import get_structure
from mrba_tune.ident.structures.base import SHARED_SECTION

if TYPE_CHECKING:
    from matplotlib.axes import Axes

JACOBIANS = ("sensitivity", "finite-difference")
LOSSES = ("linear", "soft_l1", "huber")
CORRELATION_WARNING = 0.99

_LOWER_BOUND = {
    "inertia": 1e-9,
    "viscous_friction": 1e-9,
    "coulomb_friction": 0.0,
    "dead_zone": 0.0,
    "base_mass": 1e-9,
    "yaw_inertia": 1e-9,
}


# ---------------------------------------------------------------------------------------------
# Results
@dataclass(frozen=True)
class ParameterEstimate:
    """One identified parameter: value, standard error and 95% interval (SI units)."""

    value: float
    stderr: float
    lower_95: float
    upper_95: float
    unit: str
    fixed: bool

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ParameterEstimate:
        return cls(
            float(data["value"]),
            float(data["stderr"]),
            float(data["lower_95"]),
            float(data["upper_95"]),
            str(data["unit"]),
            bool(data["fixed"]),
        )


@dataclass(frozen=True)
class FitResult:
    """Everything :func:`identify` found, as plain data (round-trips through ``to_dict``).

    ``parameters`` maps an owner (channel name, or ``coupling``) to its parameters.
    ``covariance_names`` are qualified ``owner.parameter`` names of the free parameters;
    ``covariance`` and ``correlation`` are square in that order. ``fit`` maps a channel to
    free-run fit % and RMSE of speed on the estimation logs (initial state estimated).
    """

    structure: str
    sample_rate_hz: float
    channel_names: tuple[str, ...]
    parameters: dict[str, dict[str, ParameterEstimate]]
    covariance_names: tuple[str, ...]
    covariance: tuple[tuple[float, ...], ...]
    correlation: tuple[tuple[float, ...], ...]
    initial_states: tuple[dict[str, float], ...]
    fit: dict[str, dict[str, float]]
    residual_sigma: float
    cost: float
    samples: int
    free_variables: int
    jacobian: str
    loss: str
    starts: int
    start_costs: tuple[float, ...]
    measured: str
    scale: dict[str, Any]
    logs: tuple[dict[str, Any], ...]
    coupling_geometry: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    axis: str = "rotary"
    #: Residual evaluations of every start of every channel group (scipy's ``nfev``, summed).
    nfev: int = 0
    #: Whether the best start of every channel group met a convergence test (scipy's).
    success: bool = True
    #: scipy's termination message of the best start, per channel group.
    message: str = ""

    def value(self, owner: str, name: str) -> float:
        """The estimate of parameter ``name`` of ``owner`` (a channel, or ``coupling``)."""
        return self.parameters[owner][name].value

    @property
    def x(self) -> NDArray[np.float64]:
        """The free parameters' estimates, in the order of :attr:`covariance_names` (scipy's
        ``OptimizeResult.x``, without the per-log initial states)."""
        values = []
        for qualified in self.covariance_names:
            owner, name = qualified.split(".", 1)
            values.append(self.parameters[owner][name].value)
        return np.array(values, dtype=float)

    @property
    def model(self) -> MotorModel:
        """The identified model (:meth:`to_motor_model`)."""
        return self.to_motor_model()

    def plot(self, ax: Axes | None = None) -> Axes:
        """Each free parameter's 95 % interval, relative to its estimate [%].

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw (default: a new figure's).

        Returns
        -------
        matplotlib Axes
            ``ax``; a wide interval is a poorly identifiable parameter.
        """
        from mrba_tune.report.plots import plot_parameter_intervals

        return plot_parameter_intervals(self, ax)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": "mrba-tune/fit-result/1",
            "structure": self.structure,
            "axis": self.axis,
            "sample_rate_hz": self.sample_rate_hz,
            "channel_names": list(self.channel_names),
            "parameters": {
                owner: {k: v.to_dict() for k, v in params.items()}
                for owner, params in self.parameters.items()
            },
            "covariance_names": list(self.covariance_names),
            "covariance": [list(r) for r in self.covariance],
            "correlation": [list(r) for r in self.correlation],
            "initial_states": [dict(s) for s in self.initial_states],
            "fit": {k: dict(v) for k, v in self.fit.items()},
            "residual_sigma": self.residual_sigma,
            "cost": self.cost,
            "samples": self.samples,
            "free_variables": self.free_variables,
            "jacobian": self.jacobian,
            "loss": self.loss,
            "starts": self.starts,
            "start_costs": list(self.start_costs),
            "measured": self.measured,
            "scale": dict(self.scale),
            "logs": [dict(x) for x in self.logs],
            "coupling_geometry": dict(self.coupling_geometry),
            "warnings": list(self.warnings),
            "nfev": self.nfev,
            "success": self.success,
            "message": self.message,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FitResult:
        return cls(
            structure=str(data["structure"]),
            sample_rate_hz=float(data["sample_rate_hz"]),
            channel_names=tuple(data["channel_names"]),
            parameters={
                owner: {k: ParameterEstimate.from_dict(v) for k, v in params.items()}
                for owner, params in data["parameters"].items()
            },
            covariance_names=tuple(data["covariance_names"]),
            covariance=tuple(tuple(float(x) for x in r) for r in data["covariance"]),
            correlation=tuple(tuple(float(x) for x in r) for r in data["correlation"]),
            initial_states=tuple(
                {k: float(v) for k, v in s.items()} for s in data["initial_states"]
            ),
            fit={k: {a: float(b) for a, b in v.items()} for k, v in data["fit"].items()},
            residual_sigma=float(data["residual_sigma"]),
            cost=float(data["cost"]),
            samples=int(data["samples"]),
            free_variables=int(data["free_variables"]),
            jacobian=str(data["jacobian"]),
            loss=str(data["loss"]),
            starts=int(data["starts"]),
            start_costs=tuple(float(x) for x in data["start_costs"]),
            measured=str(data["measured"]),
            scale=dict(data["scale"]),
            logs=tuple(dict(x) for x in data["logs"]),
            coupling_geometry={k: float(v) for k, v in data.get("coupling_geometry", {}).items()},
            warnings=tuple(data.get("warnings", ())),
            axis=str(data.get("axis", "rotary")),
            nfev=int(data.get("nfev", 0)),
            success=bool(data.get("success", True)),
            message=str(data.get("message", "")),
        )

    def to_motor_model(self) -> MotorModel:
        """The model file content: values, stderr, units, fixed flags, covariance, fit."""
        channels: dict[str, ChannelModel] = {}
        index = {n: k for k, n in enumerate(self.covariance_names)}
        cov = np.array(self.covariance) if self.covariance else np.zeros((0, 0))
        for name in self.channel_names:
            params = self.parameters[name]
            free = [p for p, e in params.items() if not e.fixed and f"{name}.{p}" in index]
            rows = [index[f"{name}.{p}"] for p in free]
            block = cov[np.ix_(rows, rows)] if rows else np.zeros((0, 0))
            channels[name] = ChannelModel(
                parameters={
                    p: Parameter(e.value, 0.0 if e.fixed else e.stderr, e.unit, e.fixed)
                    for p, e in params.items()
                },
                fit=dict(self.fit.get(name, {})),
                covariance_names=tuple(free),
                covariance=tuple(tuple(float(x) for x in r) for r in block),
            )
        extra: dict[str, Any] = {
            "identification": {
                "scale": dict(self.scale),
                "method": f"output error on {self.measured}, scipy least_squares (trf), "
                f"{self.jacobian} Jacobian, loss {self.loss}, {self.starts} starts",
                "residual_sigma": self.residual_sigma,
                "samples": self.samples,
                "logs": [dict(x) for x in self.logs],
                "warnings": list(self.warnings),
            }
        }
        if get_structure(self.structure).shared_parameters:
            extra[SHARED_SECTION] = {
                "wheel_radius_m": self.coupling_geometry["wheel_radius_m"],
                "track_width_m": self.coupling_geometry["track_width_m"],
                "parameters": {
                    p: Parameter(e.value, 0.0 if e.fixed else e.stderr, e.unit, e.fixed).to_dict()
                    for p, e in self.parameters[SHARED_SECTION].items()
                },
                "covariance": {
                    "names": list(self.covariance_names),
                    "matrix": [list(r) for r in self.covariance],
                },
            }
        return MotorModel(self.structure, self.sample_rate_hz, channels, extra, self.axis)


# ---------------------------------------------------------------------------------------------
# Model structure as a parameterised discrete step
def qualified_units(
    structure: str, channel_names: Sequence[str], axis: str = "rotary"
) -> dict[str, str]:
    """``owner.parameter`` -> unit for every parameter of ``structure`` on these channels."""
    units = channel_parameter_units(structure, axis)
    out = {f"{c}.{p}": u for c in channel_names for p, u in units.items()}
    shared = get_structure(structure).shared_parameters
    out.update({f"{SHARED_SECTION}.{p}": u for p, u in shared.items()})
    return out


def _groups(structure: str, channel_names: Sequence[str]) -> list[tuple[str, ...]]:
    """Channels fitted together: first-order wheels are independent, coupled wheels are not."""
    return get_structure(structure).fit_groups(channel_names)


def _step_expression(
    structure: str,
    channels: Sequence[str],
    speed: Any,
    voltage: Any,
    dt: Any,
    values: Mapping[str, Any],
    geometry: Mapping[str, float],
) -> Any:
    def of(owner: str) -> dict[str, Any]:
        prefix = f"{owner}."
        return {k[len(prefix) :]: v for k, v in values.items() if k.startswith(prefix)}

    shared = {**of(SHARED_SECTION), **geometry}
    spec = get_structure(structure)
    return spec.step_symbolic(speed, voltage, dt, [of(c) for c in channels], shared)


#: Samples per call of a rollout block: one (compiled) function of a fixed length serves logs
#: of any length, chained block by block (the padding at the end is discarded).
ROLLOUT_BLOCK = 256

# Compiled rollout blocks by generated function: the same structure is compiled once a process
# (and its shared library once a machine, :func:`mrba_tune.sim.casadi_loop.compile_function`).
_BLOCKS: dict[tuple[str, str], Any] = {}


@dataclass(frozen=True)
class _Rollout:
    """CasADi functions simulating one channel group, with or without sensitivities."""

    names: tuple[str, ...]
    channels: tuple[str, ...]
    position: bool
    step: Any  # (x, V, dt, p) -> x_next
    augmented: Any  # ([x; vec S], V, dt, p) -> [x_next; vec S_next]
    compiler: str | None = "auto"
    cache: dict[str, Any] = field(default_factory=dict)

    def _block(self, kind: str) -> Any:
        """The ``ROLLOUT_BLOCK``-step rollout of ``kind`` ("step" or "augmented")."""
        if kind not in self.cache:
            import casadi as ca

            from mrba_tune.sim.casadi_loop import compile_function

            base = self.step if kind == "step" else self.augmented
            mapped = base.mapaccum("steps", ROLLOUT_BLOCK)
            x0 = ca.MX.sym("x0", base.size1_in(0))
            voltage = ca.MX.sym("voltage", base.size1_in(1), ROLLOUT_BLOCK)
            dt = ca.MX.sym("dt", 1, ROLLOUT_BLOCK)
            p = ca.MX.sym("p", base.size1_in(3))
            rolled = ca.Function(
                f"mrba_ident_{kind}",
                [x0, voltage, dt, p],
                [mapped(x0, voltage, dt, ca.repmat(p, 1, ROLLOUT_BLOCK))],
            )
            key = (rolled.serialize(), str(self.compiler))
            if key not in _BLOCKS:
                _BLOCKS[key] = compile_function(rolled, self.compiler).function
            self.cache[kind] = _BLOCKS[key]
        return self.cache[kind]

    def _roll(
        self,
        kind: str,
        start: NDArray[np.float64],
        voltage: NDArray[np.float64],
        dt: NDArray[np.float64],
        p: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """States after each of the ``dt.size`` steps, (size of start, steps).

        The block function reads and writes numpy memory in place (CasADi's zero-copy
        buffers; CasADi is column-major, so a (rows, samples) block is a C-order (samples,
        rows) array).
        """
        block = self._block(kind)
        steps = dt.shape[1]
        padded = steps + (-steps) % ROLLOUT_BLOCK
        inputs = np.zeros((padded, voltage.shape[0]))
        inputs[:steps] = voltage.T
        steps_s = np.zeros(padded)
        steps_s[:steps] = dt[0]
        out = np.empty((padded, start.size))
        state = np.array(start, dtype=float)
        parameters = np.array(p, dtype=float)
        buffer, evaluate = block.buffer()
        buffer.set_arg(3, parameters.data)
        for b in range(0, padded, ROLLOUT_BLOCK):
            piece = slice(b, b + ROLLOUT_BLOCK)
            buffer.set_arg(0, state.data)
            buffer.set_arg(1, inputs[piece].data)
            buffer.set_arg(2, steps_s[piece].data)
            buffer.set_res(0, out[piece].data)
            evaluate()
            state = out[b + ROLLOUT_BLOCK - 1].copy()
        return out[:steps].T

    @property
    def states(self) -> int:
        return len(self.channels) * (2 if self.position else 1)

    def _inputs(
        self, log: DriveLog, parameter_values: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        columns = [log.channel_names.index(c) for c in self.channels]
        voltage = np.ascontiguousarray(log.voltage_V[:-1, columns].T, dtype=float)
        dt = np.diff(log.time_s)[None, :]
        return voltage, dt, np.asarray(parameter_values, dtype=float)

    def simulate(
        self, log: DriveLog, parameter_values: NDArray[np.float64], x0: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """States of shape (N, states): speeds, then angles for position logs."""
        voltage, dt, p = self._inputs(log, parameter_values)
        out = self._roll("step", np.asarray(x0, dtype=float), voltage, dt, p).T
        return np.vstack([x0[None, :], out])

    def simulate_with_sensitivity(
        self, log: DriveLog, parameter_values: NDArray[np.float64], x0: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """States (N, nx) and their derivatives (N, nx, nx + n_parameters) w.r.t. [x0; p]."""
        nx, nz = self.states, self.states + len(self.names)
        voltage, dt, p = self._inputs(log, parameter_values)
        sensitivity0 = np.hstack([np.eye(nx), np.zeros((nx, len(self.names)))])
        start = np.concatenate([x0, sensitivity0.ravel(order="F")])
        out = np.vstack([start[None, :], self._roll("augmented", start, voltage, dt, p).T])
        states = out[:, :nx]
        sens = out[:, nx:].reshape(log.samples, nz, nx).transpose(0, 2, 1)
        return states, sens


def _build_rollout(
    structure: str,
    channels: tuple[str, ...],
    names: tuple[str, ...],
    position: bool,
    geometry: Mapping[str, float],
) -> _Rollout:
    import casadi as ca

    nc = len(channels)
    nx = nc * (2 if position else 1)
    x = ca.SX.sym("x", nx)
    voltage = ca.SX.sym("V", nc)
    dt = ca.SX.sym("dt")
    p = ca.SX.sym("p", len(names))
    values = {n: p[k] for k, n in enumerate(names)}
    speed = x[:nc]
    speed_next = _step_expression(structure, channels, speed, voltage, dt, values, geometry)
    if position:
        # Trapezoidal angle: third-order local error, e.g. 1e-9 rad a sample at 200 Hz.
        angle_next = x[nc:] + dt * (speed + speed_next) / 2
        x_next = ca.vertcat(speed_next, angle_next)
    else:
        x_next = speed_next
    step = ca.Function("step", [x, voltage, dt, p], [x_next])
    nz = nx + len(names)
    s = ca.SX.sym("S", nx, nz)
    a = ca.jacobian(x_next, x)
    b = ca.jacobian(x_next, p)
    s_next = a @ s + ca.horzcat(ca.SX.zeros(nx, nx), b)
    augmented = ca.Function(
        "augmented",
        [ca.vertcat(x, ca.vec(s)), voltage, dt, p],
        [ca.vertcat(x_next, ca.vec(s_next))],
    )
    return _Rollout(names, channels, position, step, augmented)


# ---------------------------------------------------------------------------------------------
# Equation-error initialiser
def equation_error_estimate(
    logs: Sequence[DriveLog],
    channel: str,
    fixed: Mapping[str, float],
    units: Mapping[str, str],
) -> dict[str, float]:
    """Inverse-model linear least squares for one first-order channel.

    ``J w' + b w + tau_c sgn(w) + tau_0 - k_u V = 0`` on the zero-phase low-pass filtered
    speed, its zero-phase derivative and the equally filtered voltage; fixed parameters move to
    the right-hand side. The dead-zone (if any) starts at 0. Filtering both sides with the same
    zero-phase filter keeps the regression consistent without time shift; the estimate is biased
    by noise and sticking, which is why it only initialises the output-error fit.
    """
    from scipy.signal import butter, filtfilt

    regressors: dict[str, list[NDArray[np.float64]]] = {n: [] for n in units if n != "dead_zone"}
    for log in logs:
        index = log.channel_names.index(channel)
        speed = log.speed_rad_s()[:, index]
        b, a = butter(2, 0.1)
        speed_f = filtfilt(b, a, speed)
        voltage_f = filtfilt(b, a, log.voltage_V[:, index])
        acceleration = zero_phase_derivative(log.time_s, speed_f[:, None])[:, 0]
        regressors["inertia"].append(acceleration)
        regressors["input_gain"].append(-voltage_f)
        regressors["viscous_friction"].append(speed_f)
        regressors["coulomb_friction"].append(np.tanh(speed_f / (0.02 * np.std(speed_f) + 1e-12)))
        regressors["torque_offset"].append(np.ones_like(speed_f))
    columns = {n: np.concatenate(v) for n, v in regressors.items()}
    rhs = np.zeros_like(columns["inertia"])
    free = []
    for n, column in columns.items():
        if n in fixed:
            rhs -= fixed[n] * column
        else:
            free.append(n)
    matrix = np.column_stack([columns[n] for n in free])
    solution, *_ = np.linalg.lstsq(matrix, rhs, rcond=None)
    estimate = {n: float(v) for n, v in zip(free, solution, strict=False)}
    estimate.update({n: float(v) for n, v in fixed.items() if n in units})
    # Keep the start inside the bounds; the output-error fit moves it from there.
    scale = max(abs(estimate.get("inertia", 1.0)), 1e-6)
    for n, lower in _LOWER_BOUND.items():
        if n in estimate and n not in fixed and estimate[n] <= lower:
            estimate[n] = max(lower, 1e-3 * scale) if n != "coulomb_friction" else 0.0
    if "dead_zone" in units and "dead_zone" not in fixed:
        estimate["dead_zone"] = 0.0
    return estimate


# ---------------------------------------------------------------------------------------------
# The fit
def parse_fixes(
    fixes: Mapping[str, float], structure: str, channel_names: Sequence[str]
) -> dict[str, float]:
    """Expand ``NAME`` / ``CHANNEL.NAME`` fixes to qualified names; unknown names are errors."""
    units = qualified_units(structure, channel_names)
    plain = sorted({q.split(".", 1)[1] for q in units})
    out: dict[str, float] = {}
    for name, value in fixes.items():
        if not np.isfinite(value):
            raise ConfigError(f"--fix {name}={value}: the value must be a finite number")
        if name in units:
            out[name] = float(value)
        elif name in plain:
            for q in units:
                if q.split(".", 1)[1] == name:
                    out[q] = float(value)
        else:
            raise ConfigError(
                f"--fix: unknown parameter '{name}' for the {structure} structure"
                f"{closest_match(name, plain + sorted(units))}; parameters are {plain} "
                f"(or CHANNEL.NAME with channels {list(channel_names)})"
            )
        lower = _LOWER_BOUND.get(name.split(".")[-1])
        if lower is not None and value < lower:
            raise ConfigError(f"--fix {name}={value}: must be >= {lower}")
    return out


def _scale_decision(
    structure: str, channel_names: Sequence[str], fixed: dict[str, float], axis: str = "rotary"
) -> dict[str, Any]:
    """Make the scale explicit: which fixed parameter sets the units (adds the default fix)."""
    return get_structure(structure).scale_decision(channel_names, fixed, axis)


def _student_t(dof: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, max(dof, 1)))


def residual_autocorrelation(residual: NDArray[np.float64], lags: int) -> NDArray[np.float64]:
    """Normalised autocorrelation of a residual for lags 1..``lags`` (biased estimator).

    ``sum_t e(t) e(t + k) / sum_t e(t)^2`` for every lag at once by FFT (zero-padded to at
    least twice the length, so the circular correlation equals the linear one).
    """
    e = np.asarray(residual, dtype=float) - float(np.mean(residual))
    denominator = float(e @ e)
    if denominator == 0.0:
        return np.zeros(lags)
    return lagged_products(e, e, lags)[1 : lags + 1] / denominator


def lagged_products(
    a: NDArray[np.float64], b: NDArray[np.float64], lags: int
) -> NDArray[np.float64]:
    """``sum_t a(t + k) b(t)`` for k = 0..``lags`` (equal lengths), by FFT."""
    from scipy.fft import irfft, next_fast_len, rfft

    n = a.size
    size = next_fast_len(2 * n)
    product = rfft(a, size) * np.conj(rfft(b, size))
    return np.asarray(irfft(product, size)[: lags + 1], dtype=float)


def identify(
    logs: Sequence[DriveLog],
    structure: str = "first-order",
    fixes: Mapping[str, float] | None = None,
    jacobian: str = "sensitivity",
    loss: str = "linear",
    starts: int = 3,
    seed: int = 0,
    wheel_radius_m: float | None = None,
    track_width_m: float | None = None,
    progress: Callable[[str], None] | None = None,
    axis: str = "rotary",
) -> FitResult:
    """Fit a model structure to one or more drive logs (one log = one experiment).

    Parameters
    ----------
    logs : sequence of DriveLog
        Experiments with the same channels; all velocity or all position measurements.
    structure : str
        A registered structure (:mod:`mrba_tune.ident.structures`): ``first-order`` (default),
        ``first-order-dead-zone`` or ``coupled``.
    fixes : mapping
        ``NAME`` (every channel) or ``CHANNEL.NAME`` -> value in SI units; fixed parameters are
        not estimated. See the module docstring for the default scale fix.
    jacobian : {"sensitivity", "finite-difference"}
        Exact forward-sensitivity Jacobian (default) or scipy's finite differences.
    loss : {"linear", "soft_l1", "huber"}
        Least-squares loss; robust losses use the MAD of the first start's residual as scale.
    starts : int
        Number of starts (the equation-error start plus seeded random starts).
    seed : int
        Seed of the random starts.
    wheel_radius_m, track_width_m : float, optional
        Geometry of the coupled structure (default :class:`mrba_tune.plant.robot.RobotConfig`).
    axis : {"rotary", "linear"}
        What the logs measure: wheel angles [rad] and speeds [rad/s], or the position [m] and
        speed [m/s] of a linear axis. The fit is the same; the parameter units are kg m^2, N m/V,
        N m s/rad, N m, N m or kg, N/V, N s/m, N, N.

    Returns
    -------
    FitResult

    Raises
    ------
    ConfigError
        Unknown structure, fix name, jacobian or loss; coupled without ``base_mass`` fixed.
    NumericalError
        The optimiser failed or produced non-finite values.
    """
    from mrba_tune.plant.robot import RobotConfig

    if not logs:
        raise ConfigError("identify: no drive log given")
    if jacobian not in JACOBIANS:
        raise ConfigError(f"unknown jacobian '{jacobian}'{closest_match(jacobian, JACOBIANS)}")
    if loss not in LOSSES:
        raise ConfigError(f"unknown loss '{loss}'{closest_match(loss, LOSSES)}; use {LOSSES}")
    if starts < 1:
        raise ConfigError(f"starts must be >= 1, got {starts}")
    channel_names = logs[0].channel_names
    units = qualified_units(structure, channel_names, axis)  # raises on unknown structure/axis
    if axis == "linear":
        counted = [log.path for log in logs if log.source_kind == "counts"]
        if counted:
            raise ConfigError(
                f"{counted[0]}: encoder counts are converted with counts per revolution, which "
                "a linear axis does not have; log the position in metres (position column)"
            )
    if get_structure(structure).couples_channels and set(channel_names) != {"left", "right"}:
        raise ConfigError(
            f"{logs[0].path}: the {structure} structure needs left and right channels, "
            f"found {list(channel_names)}"
        )
    measured = {log.measured for log in logs}
    if len(measured) > 1:
        raise ConfigError(
            f"{logs[0].path}: some logs measure velocity and others position; fit them separately"
        )
    position = measured == {"position"}
    fixed = parse_fixes(fixes or {}, structure, channel_names)
    scale = _scale_decision(structure, channel_names, fixed, axis)
    config = RobotConfig()
    for label, value in (("wheel radius", wheel_radius_m), ("track width", track_width_m)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{label} must be a positive number of metres, got {value}")
    geometry = {
        "wheel_radius_m": float(wheel_radius_m or config.wheel_radius_m),
        "track_width_m": float(track_width_m or config.track_width_m),
    }
    values: dict[str, float] = {}
    covariance_names: list[str] = []
    covariance_blocks: list[NDArray[np.float64]] = []
    initial_states: list[dict[str, float]] = [{} for _ in logs]
    warnings: list[str] = [w for log in logs for w in log.warnings]
    sse_total, samples_total, free_total = 0.0, 0, 0
    start_costs: list[float] = []
    fits: dict[str, dict[str, float]] = {}
    evaluations, successes, messages = 0, [], []
    from threadpoolctl import threadpool_limits

    for group in _groups(structure, channel_names):
        names = tuple(q for q in units if q.split(".")[0] in (*group, SHARED_SECTION))
        rollout = _build_rollout(structure, group, names, position, geometry)
        start = _initial_values(logs, structure, group, names, fixed, geometry)
        # The least-squares algebra is on tall, thin matrices (samples x ~10): more BLAS threads
        # only fight over the cores (4x slower on two busy cores) without speeding it up.
        with threadpool_limits(limits=1, user_api="blas"):
            result = _fit_group(
                logs, rollout, names, fixed, start, jacobian, loss, starts, seed, progress
            )
        values.update(result["values"])
        covariance_names += result["free"]
        covariance_blocks.append(result["covariance"])
        for k, state in enumerate(result["initial_states"]):
            initial_states[k].update(state)
        sse_total += result["sse"]
        samples_total += result["samples"]
        free_total += result["free_variables"]
        start_costs += result["start_costs"]
        warnings += result["warnings"]
        fits.update(result["fit"])
        evaluations += result["nfev"]
        successes.append(result["success"])
        messages.append(result["message"])
    size = sum(b.shape[0] for b in covariance_blocks)
    covariance = np.zeros((size, size))
    offset = 0
    for block in covariance_blocks:
        n = block.shape[0]
        covariance[offset : offset + n, offset : offset + n] = block
        offset += n
    stderr = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        correlation = covariance / np.outer(stderr, stderr)
    correlation = np.where(np.isfinite(correlation), correlation, 0.0)
    t95 = _student_t(samples_total - free_total)
    parameters: dict[str, dict[str, ParameterEstimate]] = {}
    for q, unit in units.items():
        owner, name = q.split(".", 1)
        value = values[q]
        if q in fixed:
            estimate = ParameterEstimate(value, 0.0, value, value, unit, True)
        else:
            s = float(stderr[covariance_names.index(q)])
            estimate = ParameterEstimate(value, s, value - t95 * s, value + t95 * s, unit, False)
            if t95 * s > abs(value):
                warnings.append(
                    f"{q} is poorly identifiable: {value:.4g} +/- {t95 * s:.2g} {unit} (95%); "
                    "excite the drive more or fix it"
                )
        parameters.setdefault(owner, {})[name] = estimate
    for i in range(len(covariance_names)):
        for j in range(i + 1, len(covariance_names)):
            if abs(correlation[i, j]) > CORRELATION_WARNING:
                warnings.append(
                    f"{covariance_names[i]} and {covariance_names[j]} are correlated "
                    f"({correlation[i, j]:+.4f}): only a combination of them is identifiable "
                    "from these logs"
                )
    rates = [log.sample_rate_hz for log in logs]
    return FitResult(
        structure=structure,
        sample_rate_hz=float(np.round(np.median(rates), 6)),
        channel_names=tuple(channel_names),
        parameters=parameters,
        covariance_names=tuple(covariance_names),
        covariance=tuple(tuple(float(x) for x in r) for r in covariance),
        correlation=tuple(tuple(float(x) for x in r) for r in correlation),
        initial_states=tuple(initial_states),
        fit=fits,
        residual_sigma=float(np.sqrt(sse_total / max(samples_total - free_total, 1))),
        cost=float(sse_total / 2),
        samples=samples_total,
        free_variables=free_total,
        jacobian=jacobian,
        loss=loss,
        starts=starts,
        start_costs=tuple(start_costs),
        measured="position" if position else "velocity",
        scale=scale,
        logs=tuple(log.summary() for log in logs),
        coupling_geometry=geometry if get_structure(structure).needs_geometry else {},
        warnings=tuple(dict.fromkeys(warnings)),
        axis=axis,
        nfev=evaluations,
        success=all(successes),
        message="; ".join(messages),
    )


def _initial_values(
    logs: Sequence[DriveLog],
    structure: str,
    group: tuple[str, ...],
    names: tuple[str, ...],
    fixed: Mapping[str, float],
    geometry: Mapping[str, float],
) -> dict[str, float]:
    def estimate(
        channel: str, local_fixed: Mapping[str, float], units: Mapping[str, str]
    ) -> dict[str, float]:
        return equation_error_estimate(logs, channel, local_fixed, units)

    start = get_structure(structure).initial_values(group, fixed, geometry, estimate)
    start.update({q: v for q, v in fixed.items() if q in names})
    return {q: start[q] for q in names}


def _fit_group(
    logs: Sequence[DriveLog],
    rollout: _Rollout,
    names: tuple[str, ...],
    fixed: Mapping[str, float],
    start: Mapping[str, float],
    jacobian: str,
    loss: str,
    starts: int,
    seed: int,
    progress: Callable[[str], None] | None,
) -> dict[str, Any]:
    from scipy.optimize import least_squares

    free = [q for q in names if q not in fixed]
    free_index = [names.index(q) for q in free]
    nc = len(rollout.channels)
    nx = rollout.states
    columns = [[log.channel_names.index(c) for c in rollout.channels] for log in logs]
    measurements = [log.measurement[:, cols] for log, cols in zip(logs, columns, strict=False)]
    # Initial state per experiment: measured speed (and angle) at the first sample.
    x0_start = []
    for log, cols in zip(logs, columns, strict=False):
        speed0 = log.speed_rad_s()[0, cols]
        x0 = np.concatenate([speed0, log.measurement[0, cols]]) if rollout.position else speed0
        x0_start.append(x0)
    n_free = len(free)

    def unpack(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
        p = np.array([start[q] for q in names], dtype=float)
        p[free_index] = z[:n_free]
        states = [z[n_free + k * nx : n_free + (k + 1) * nx] for k in range(len(logs))]
        return p, states

    def outputs(states: NDArray[np.float64]) -> NDArray[np.float64]:
        return states[:, nc:] if rollout.position else states[:, :nc]

    # The residual and the Jacobian at one z come from one rollout with sensitivities: scipy
    # asks for the Jacobian at the point whose residual it has just evaluated.
    last: dict[str, Any] = {}

    def evaluate(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        key = np.asarray(z, dtype=float).tobytes()
        if last.get("key") == key:
            return last["residual"], last["jacobian"]
        p, x0s = unpack(z)
        parts = []
        total = n_free + nx * len(logs)
        jacobian = np.zeros((sum(meas.size for meas in measurements), total))
        row = 0
        for k, (log, meas, x0) in enumerate(zip(logs, measurements, x0s, strict=False)):
            states, sens = rollout.simulate_with_sensitivity(log, p, x0)
            parts.append((outputs(states) - meas).ravel())
            rows = sens[:, nc:, :] if rollout.position else sens[:, :nc, :]
            block = jacobian[row : row + meas.size].reshape(log.samples, rows.shape[1], total)
            block[:, :, :n_free] = rows[:, :, nx + np.array(free_index, dtype=int)]
            block[:, :, n_free + k * nx : n_free + (k + 1) * nx] = rows[:, :, :nx]
            row += meas.size
        r = np.concatenate(parts)
        last.update(key=key, residual=np.where(np.isfinite(r), r, 1e6), jacobian=jacobian)
        return last["residual"], last["jacobian"]

    def residual(z: NDArray[np.float64]) -> NDArray[np.float64]:
        if jacobian != "sensitivity":
            p, x0s = unpack(z)
            parts = []
            for log, meas, x0 in zip(logs, measurements, x0s, strict=False):
                sim = outputs(rollout.simulate(log, p, x0))
                parts.append((sim - meas).ravel())
            r = np.concatenate(parts)
            return np.where(np.isfinite(r), r, 1e6)
        return evaluate(z)[0].copy()

    def jac(z: NDArray[np.float64]) -> NDArray[np.float64]:
        return evaluate(z)[1].copy()

    lower = np.array(
        [_LOWER_BOUND.get(q.split(".")[-1], -np.inf) for q in free] + [-np.inf] * nx * len(logs)
    )
    upper = np.full_like(lower, np.inf)
    z_start = np.concatenate([[start[q] for q in free], *x0_start])
    z_start = np.clip(z_start, lower, upper)
    rng = np.random.default_rng(seed)
    candidates = [z_start]
    for _ in range(starts - 1):
        z = z_start.copy()
        for k, q in enumerate(free):
            base = q.split(".")[-1]
            if base in _LOWER_BOUND and base not in ("coulomb_friction", "dead_zone"):
                z[k] *= float(np.exp(rng.uniform(-np.log(3.0), np.log(3.0))))
            else:
                z[k] *= float(rng.uniform(0.3, 3.0))
        candidates.append(np.maximum(z, lower))
    f_scale = 1.0
    if loss != "linear":
        r0 = residual(z_start)
        f_scale = float(1.4826 * np.median(np.abs(r0 - np.median(r0)))) or 1.0
    best = None
    costs = []
    evaluations = 0
    for k, z0 in enumerate(candidates):
        if progress is not None:
            progress(f"channels {'+'.join(rollout.channels)}: start {k + 1}/{len(candidates)}")
        try:
            solution = least_squares(
                residual,
                z0,
                jac=jac if jacobian == "sensitivity" else "2-point",
                bounds=(lower, upper),
                method="trf",
                x_scale="jac",
                loss=loss,
                f_scale=f_scale,
                max_nfev=200,
            )
        except (ValueError, np.linalg.LinAlgError) as error:
            costs.append(float("inf"))
            last_error = error
            continue
        costs.append(float(solution.cost))
        evaluations += int(solution.nfev)
        if np.isfinite(solution.cost) and (best is None or solution.cost < best.cost):
            best = solution
    if best is None:
        raise NumericalError(
            f"{logs[0].path}: the fit failed from every start ({last_error}); check the logs"
        )
    p, x0s = unpack(best.x)
    r = residual(best.x)
    jmat = jac(best.x) if jacobian == "sensitivity" else best.jac
    samples = r.size
    dof = max(samples - best.x.size, 1)
    sse = float(r @ r)
    sigma2 = sse / dof
    warnings: list[str] = []
    information = jmat.T @ jmat
    # Condition of the column-scaled information (a correlation-like matrix), so that parameters
    # of very different magnitude (1e-4 kg m^2 next to an angle in rad) do not look singular.
    diagonal = np.sqrt(np.maximum(np.diag(information), 1e-300))
    condition = np.linalg.cond(information / np.outer(diagonal, diagonal))
    if not np.isfinite(condition) or condition > 1e14:
        warnings.append(
            f"channels {'+'.join(rollout.channels)}: J^T J is singular (condition "
            f"{condition:.2g}); the covariance is a pseudo-inverse and some parameters are "
            "not identifiable from these logs"
        )
    full_cov = sigma2 * np.linalg.pinv(information)
    cov = full_cov[:n_free, :n_free]
    # Coloured residuals make sigma^2 (J^T J)^-1 optimistic: say so.
    lags = 25
    band = 2.576 / np.sqrt(max(samples // max(nc * len(logs), 1), 1))
    coloured = []
    for log, meas, x0 in zip(logs, measurements, x0s, strict=False):
        sim = outputs(rollout.simulate(log, p, x0))
        for c in range(nc):
            rho = residual_autocorrelation(meas[:, c] - sim[:, c], lags)
            if np.sum(np.abs(rho) > band) > 2:
                coloured.append(f"{log.path}:{rollout.channels[c]}")
    if coloured:
        warnings.append(
            "residuals are coloured (autocorrelation outside the 99% band) in "
            f"{', '.join(coloured)}: the 95% intervals are optimistic"
        )
    fit: dict[str, dict[str, float]] = {}
    speeds_meas: dict[str, list[NDArray[np.float64]]] = {c: [] for c in rollout.channels}
    speeds_sim: dict[str, list[NDArray[np.float64]]] = {c: [] for c in rollout.channels}
    for log, cols, x0 in zip(logs, columns, x0s, strict=False):
        states = rollout.simulate(log, p, x0)
        speed_meas = log.speed_rad_s()[:, cols]
        for c, channel in enumerate(rollout.channels):
            speeds_meas[channel].append(speed_meas[:, c])
            speeds_sim[channel].append(states[:, c])
    for channel in rollout.channels:
        y = np.concatenate(speeds_meas[channel])
        y_hat = np.concatenate(speeds_sim[channel])
        if not np.ptp(y) > 0.0:
            # A speed that never changes (an all-zero log) carries no dynamics: any inertia fits.
            files = ", ".join(str(log.path) for log in logs)
            raise NumericalError(
                f"{files}: channel {channel}: the measured speed is constant ({float(y[0]):g}) "
                "in every log, so no model is identifiable from them (the fit would be "
                "arbitrary); record a log in which the voltage steps and the wheel moves"
            )
        fit[channel] = {
            "fit_percent": fit_percent(y, y_hat),
            "rmse": float(np.sqrt(np.mean((y - y_hat) ** 2))),
            "samples": int(y.size),
        }
    state_names = [f"speed_{c}" for c in rollout.channels]
    if rollout.position:
        state_names += [f"angle_{c}" for c in rollout.channels]
    return {
        "values": dict(zip(names, map(float, p), strict=False)),
        "free": free,
        "covariance": cov,
        "initial_states": [dict(zip(state_names, map(float, x0), strict=False)) for x0 in x0s],
        "sse": sse,
        "samples": samples,
        "free_variables": int(best.x.size),
        "start_costs": costs,
        "warnings": warnings,
        "fit": fit,
        "nfev": evaluations,
        "success": bool(best.success),
        "message": f"channels {'+'.join(rollout.channels)}: {best.message}",
    }


def fit_percent(measured: NDArray[np.float64], estimated: NDArray[np.float64]) -> float:
    """MATLAB ``compare`` fit: 100 (1 - ||y - y_hat|| / ||y - mean(y)||) [%]."""
    y = np.asarray(measured, dtype=float)
    spread = float(np.linalg.norm(y - y.mean()))
    if spread == 0.0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y - np.asarray(estimated)) / spread))


def identify_logs(
    paths: Sequence[Any],
    structure: str = "first-order",
    fixes: Mapping[str, float] | None = None,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    topics: Mapping[str, str] | None = None,
    **options: Any,
) -> tuple[FitResult, list[DriveLog]]:
    """Read drive logs and :func:`identify` them; errors name the first log file.

    A path may be a ROS 2 bag (:mod:`mrba_tune.data.ros_bag`); ``topics`` then names its voltage
    and motion topics. ``options`` are passed to :func:`identify` (jacobian, loss, starts,
    seed, geometry, progress, axis). Returns the fit and the logs it was made from.
    """
    from mrba_tune.data.ros_bag import read_drive_sources
    from mrba_tune.ident.motor_model import STRUCTURES

    note = ""
    if options.get("axis") is None:
        options["axis"], note = declared_axis(column_map or {})

    where = str(paths[0]) if paths else "identify"
    if structure not in STRUCTURES:
        raise ConfigError(
            f"{where}: unknown --model '{structure}'{closest_match(structure, STRUCTURES)}; "
            f"known structures are {list(STRUCTURES)}"
        )
    logs = read_drive_sources(paths, column_map, counts_per_rev, battery_voltage_V, topics)
    try:
        parse_fixes(fixes or {}, structure, logs[0].channel_names)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
    try:
        fit = identify(logs, structure, fixes, **options)
    except ConfigError as error:
        message = str(error)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from None
    if note:
        fit = dataclasses.replace(fit, warnings=(*fit.warnings, note))
    return fit, logs


#: Unit words at the end of a column name that declare the axis kind (``x_m``, ``v [m/s]``).
_LINEAR_UNIT = re.compile(r"(?:^|[_\s\[(])m(?:_s|/s)?[\])]?$")
_ROTARY_UNIT = re.compile(r"(?:^|[_\s\[(])rad(?:_s|/s)?[\])]?$")


def declared_axis(column_map: Mapping[str, str]) -> tuple[str, str]:
    """Axis kind declared by the mapped motion columns' unit suffixes, and a note saying so.

    ``--map position=x_m`` or ``--map velocity="speed [m/s]"`` declare a linear axis;
    ``..._rad``, ``[rad/s]`` a rotary one; no unit word: rotary (the drive-log default).
    """
    kinds = {}
    for name, column in column_map.items():
        if name.split("_")[0] not in ("velocity", "position"):
            continue
        if _LINEAR_UNIT.search(column.strip()):
            kinds[column] = "linear"
        elif _ROTARY_UNIT.search(column.strip()):
            kinds[column] = "rotary"
    found = set(kinds.values())
    if len(found) > 1:
        raise ConfigError(
            f"the mapped columns declare both kinds of axis ({kinds}); give --axis rotary or "
            "--axis linear"
        )
    if found == {"linear"}:
        columns = ", ".join(sorted(kinds))
        return "linear", (
            f"axis taken as linear from the unit in the column name ({columns}); --axis rotary "
            "overrides"
        )
    return "rotary", ""


def describe_fit(fit: FitResult) -> str:
    """A short text summary: parameters with 95% intervals, fit %, scale note and warnings."""
    from mrba_tune.ident.motor_model import SIGNAL_UNITS

    signals = SIGNAL_UNITS.get(fit.axis, SIGNAL_UNITS["rotary"])
    output_unit = signals["position" if fit.measured == "position" else "speed"]
    lines = [
        f"structure {fit.structure}, {fit.axis} axis ({signals['position_name']} in "
        f"{signals['position']}, speed in {signals['speed']}), {len(fit.logs)} log(s), "
        f"{fit.samples} residuals, output error on {fit.measured}, residual sigma "
        f"{fit.residual_sigma:.4g} {output_unit}",
        f"scale: {fit.scale.get('note', '')}",
    ]
    for owner, params in fit.parameters.items():
        for name, e in params.items():
            if e.fixed:
                lines.append(f"  {owner}.{name} = {e.value:.6g} {e.unit} (fixed)")
            else:
                lines.append(
                    f"  {owner}.{name} = {e.value:.6g} {e.unit}  stderr {e.stderr:.3g}  "
                    f"95% [{e.lower_95:.6g}, {e.upper_95:.6g}]"
                )
    for channel, values in fit.fit.items():
        lines.append(
            f"  {channel}: free-run speed fit {values['fit_percent']:.2f}% on the estimation logs "
            "(initial state estimated)"
        )
    lines += [f"warning: {w}" for w in fit.warnings]
    return "\n".join(lines)
