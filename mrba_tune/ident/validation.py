"""Validation of an identified wheel-motor model on held-out drive logs.

For every log and channel :func:`validate` reports, always with the horizon and the initial state
named next to the number:

- **Free-run fit %** (MATLAB ``compare``: 100 (1 - ||y - y_hat|| / ||y - mean(y)||)) of the wheel
  speed: the model is simulated over the whole log on the measured voltage; its initial state
  is estimated by least squares on that log with the parameters fixed (as ``compare`` does by
  default).
- **k-step-ahead fit %**: for every sample t the model is restarted at t - k from the measured
  speed at t - k (for position logs the zero-phase derivative of the position) and simulated k
  samples on the measured voltage. Default k = 20 samples (0.1 s at 200 Hz).
- **Residual tests** (MATLAB ``resid``): the normalised autocorrelation for lags 1..25 and the
  cross-correlation with the input voltage for lags 0..25 (voltage leading the residual), each
  against the 99% band +/- 2.576 / sqrt(N). The residual is, for velocity logs, the free-run
  speed residual; for position logs, the one-step-ahead prediction error of the position (from
  the measured position one sample earlier plus the model's free-run motion over the sample)
  divided by the sample time: a speed residual. The free-run position residual integrates every
  small speed error, so its autocorrelation is near 1 at every lag even for the true model; the
  differenced one is white apart from lag 1 (-1/2 for white position noise, so the whiteness
  test of position logs starts at lag 2). The residual used is named in ``residual_output``.
With 25 or 26 lags a white residual crosses a 99%
  band at one lag fairly often (22% of the time), so a test passes when at most ``allowed`` lags
  lie outside, ``allowed`` being the smallest count a white residual exceeds with probability
  below 1% (binomial; 2 for 25 or 26 lags).

For position and counts logs the measured speed used for the fit % and the k-step restart is the
zero-phase derivative of the position (:func:`mrba_tune.data.logs.zero_phase_derivative`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.data.logs import DriveLog
from mrba_tune.errors import ConfigError
from mrba_tune.ident.fit import (
    _build_rollout,
    _groups,
    fit_percent,
    lagged_products,
    qualified_units,
    residual_autocorrelation,
)
from mrba_tune.ident.motor_model import MotorModel

LAGS = 25
BAND_Z_99 = 2.5758293035489004
DEFAULT_HORIZON_SAMPLES = 20


@dataclass(frozen=True)
class CorrelationTest:
    """One residual correlation test against its 99% band."""

    name: str
    lags: tuple[int, ...]
    values: tuple[float, ...]
    band: float
    outside: int
    allowed: int
    passed: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "lags": list(self.lags),
            "values": list(self.values),
            "band": self.band,
            "outside": self.outside,
            "allowed": self.allowed,
            "passed": self.passed,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CorrelationTest:
        return cls(
            str(data["name"]),
            tuple(int(x) for x in data["lags"]),
            tuple(float(x) for x in data["values"]),
            float(data["band"]),
            int(data["outside"]),
            int(data["allowed"]),
            bool(data["passed"]),
        )


@dataclass(frozen=True)
class ChannelValidation:
    """Validation numbers of one channel on one log."""

    log: str
    channel: str
    samples: int
    fit_percent_free_run: float
    fit_percent_k_step: float
    horizon_samples: int
    horizon_s: float
    rmse_free_run: float
    initial_speed_rad_s: float
    initial_state: str
    residual_output: str
    whiteness: CorrelationTest
    cross_correlation: CorrelationTest

    @property
    def passed(self) -> bool:
        return self.whiteness.passed and self.cross_correlation.passed

    def to_dict(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        # A fit % is undefined (NaN) on a log whose speed is constant: JSON gets null.
        for key, value in out.items():
            if isinstance(value, float) and not np.isfinite(value):
                out[key] = None
        out["whiteness"] = self.whiteness.to_dict()
        out["cross_correlation"] = self.cross_correlation.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ChannelValidation:
        values: dict[str, Any] = {k: (float("nan") if v is None else v) for k, v in data.items()}
        values["whiteness"] = CorrelationTest.from_dict(data["whiteness"])
        values["cross_correlation"] = CorrelationTest.from_dict(data["cross_correlation"])
        return cls(**values)


@dataclass(frozen=True)
class ValidationTrace:
    """Time series for the Fig. 4-like plot of one log; arrays of shape (N,) or (N, C).

    ``residual`` (optional, (N, C)) is the residual the residual tests ran on, in the unit
    ``residual_output`` names (for the residual plots); ``None`` when not recorded.
    """

    log: str
    channel_names: tuple[str, ...]
    time_s: NDArray[np.float64]
    voltage_V: NDArray[np.float64]
    measured_speed_rad_s: NDArray[np.float64]
    simulated_speed_rad_s: NDArray[np.float64]
    predicted_speed_rad_s: NDArray[np.float64]  # k-step; NaN for the first k samples
    residual: NDArray[np.float64] | None = None
    residual_output: str = ""

    def to_dict(self) -> dict[str, Any]:
        def listed(a: NDArray[np.float64]) -> Any:
            return [[None if not np.isfinite(x) else float(x) for x in row] for row in a]

        out: dict[str, Any] = {
            "log": self.log,
            "channel_names": list(self.channel_names),
            "time_s": [float(x) for x in self.time_s],
            "voltage_V": listed(self.voltage_V),
            "measured_speed_rad_s": listed(self.measured_speed_rad_s),
            "simulated_speed_rad_s": listed(self.simulated_speed_rad_s),
            "predicted_speed_rad_s": listed(self.predicted_speed_rad_s),
        }
        if self.residual is not None:
            out["residual"] = listed(self.residual)
            out["residual_output"] = self.residual_output
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ValidationTrace:
        def array(key: str) -> NDArray[np.float64]:
            return np.array(
                [[np.nan if x is None else float(x) for x in row] for row in data[key]], dtype=float
            )

        return cls(
            str(data["log"]),
            tuple(data["channel_names"]),
            np.array(data["time_s"], dtype=float),
            array("voltage_V"),
            array("measured_speed_rad_s"),
            array("simulated_speed_rad_s"),
            array("predicted_speed_rad_s"),
            array("residual") if "residual" in data else None,
            str(data.get("residual_output", "")),
        )


@dataclass(frozen=True)
class ValidationResult:
    """Validation of one model on one or more held-out logs.

    ``traces`` hold the time series for the figures; they are left out of the validation JSON
    (``to_dict(include_traces=False)``) and are then ``()`` after ``from_dict``.
    """

    structure: str
    channels: tuple[ChannelValidation, ...]
    lags: int
    notes: tuple[str, ...]
    traces: tuple[ValidationTrace, ...] = ()

    @property
    def passed(self) -> bool:
        """True when every channel of every log passed both residual tests."""
        return all(c.passed for c in self.channels)

    def plot(self, ax: Any = None) -> Any:
        """Measured and free-run simulated speed over time, every log and channel (Fig. 4).

        Parameters
        ----------
        ax : matplotlib Axes, optional
            Where to draw (default: a new figure's).

        Returns
        -------
        matplotlib Axes
            ``ax``. Needs the traces (kept by :func:`validate`; dropped by ``to_dict``).
        """
        from mrba_tune.report.plots import plot_validation

        return plot_validation(self, ax)

    def to_dict(self, include_traces: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "schema": "mrba-tune/validation/1",
            "structure": self.structure,
            "passed": self.passed,
            "lags": self.lags,
            "channels": [c.to_dict() for c in self.channels],
            "notes": list(self.notes),
        }
        if include_traces:
            out["traces"] = [t.to_dict() for t in self.traces]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ValidationResult:
        return cls(
            str(data["structure"]),
            tuple(ChannelValidation.from_dict(c) for c in data["channels"]),
            int(data["lags"]),
            tuple(data.get("notes", ())),
            tuple(ValidationTrace.from_dict(t) for t in data.get("traces", ())),
        )


def allowed_outside(lags: int, level: float = 0.01, false_alarm: float = 0.01) -> int:
    """Smallest m such that a white residual has more than m of ``lags`` outside with p < 1%."""
    from scipy.stats import binom

    m = 0
    while binom.sf(m, lags, level) >= false_alarm:
        m += 1
    return m


def cross_correlation(
    residual: NDArray[np.float64], inputs: NDArray[np.float64], lags: int
) -> NDArray[np.float64]:
    """Normalised cross-correlation r_eu(k) = sum e(t) u(t - k) for k = 0..lags (by FFT)."""
    e = residual - residual.mean()
    u = inputs - inputs.mean()
    denominator = float(np.sqrt((e @ e) * (u @ u)))
    if denominator == 0.0:
        return np.zeros(lags + 1)
    return lagged_products(e, u, lags) / denominator


def _test(
    name: str, lags: NDArray[np.int64], values: NDArray[np.float64], n: int
) -> CorrelationTest:
    band = BAND_Z_99 / np.sqrt(n)
    outside = int(np.sum(np.abs(values) > band))
    allowed = allowed_outside(len(values))
    return CorrelationTest(
        name,
        tuple(int(x) for x in lags),
        tuple(float(x) for x in values),
        float(band),
        outside,
        allowed,
        outside <= allowed,
    )


def model_parameter_vector(model: MotorModel, names: Sequence[str]) -> NDArray[np.float64]:
    """Values of qualified ``owner.parameter`` names from a model file."""
    values = []
    for q in names:
        owner, name = q.split(".", 1)
        if owner == "coupling":
            values.append(float(model.extra["coupling"]["parameters"][name]["value"]))
        else:
            if name not in model.channels[owner].parameters:
                raise ConfigError(f"motor model: channel '{owner}' has no parameter '{name}'")
            values.append(model.channels[owner].value(name))
    return np.array(values, dtype=float)


def _model_channels(model: MotorModel, log: DriveLog) -> dict[str, str]:
    """Log channel -> model channel ('axis' models serve any single channel)."""
    mapping = {}
    for c in log.channel_names:
        if c in model.channels:
            mapping[c] = c
        elif "axis" in model.channels and len(log.channel_names) == 1:
            mapping[c] = "axis"
        else:
            raise ConfigError(
                f"{log.path}: channel '{c}' is not in the motor model (channels "
                f"{list(model.channels)}); validate a model on logs of the same drive"
            )
    return mapping


def validate(
    model: MotorModel,
    logs: Sequence[DriveLog],
    horizon_samples: int = DEFAULT_HORIZON_SAMPLES,
    lags: int = LAGS,
) -> ValidationResult:
    """Validate ``model`` on held-out ``logs`` (module docstring for every choice made).

    Parameters
    ----------
    model : MotorModel
    logs : sequence of DriveLog
    horizon_samples : int
        k of the k-step-ahead prediction (default 20).
    lags : int
        Largest lag of the residual tests (default 25).

    Returns
    -------
    ValidationResult
    """
    if horizon_samples < 1:
        raise ConfigError(f"horizon must be >= 1 sample, got {horizon_samples}")
    geometry = {}
    if model.structure_spec.needs_geometry:
        values = model.coupling_values()
        geometry = {k: values[k] for k in ("wheel_radius_m", "track_width_m")}
    results: list[ChannelValidation] = []
    traces: list[ValidationTrace] = []
    notes = [
        f"free run: whole log, initial state estimated by least squares with the parameters "
        f"fixed; k-step: restart from the measured speed {horizon_samples} samples earlier",
        f"residual tests: lags 1..{lags} (autocorrelation) and 0..{lags} (voltage leading), "
        "99% band, pass when at most the binomially allowed number of lags lie outside",
    ]
    units = model.units
    for log in logs:
        if model.axis == "linear" and log.source_kind == "counts":
            raise ConfigError(
                f"{log.path}: encoder counts are converted with counts per revolution, which a "
                "linear axis does not have; log the position in metres (position column)"
            )
        if log.samples <= horizon_samples + lags + 1:
            raise ConfigError(
                f"{log.path}: {log.samples} samples is too short to validate with horizon "
                f"{horizon_samples} and {lags} lags"
            )
        mapping = _model_channels(model, log)
        model_names = tuple(mapping[c] for c in log.channel_names)
        measured_speed = log.speed_rad_s()
        simulated = np.zeros_like(measured_speed)
        predicted = np.full_like(measured_speed, np.nan)
        tested = np.full_like(measured_speed, np.nan)  # the residual the tests run on
        position = log.measured == "position"
        for group in _groups(model.structure, model_names):
            cols = [model_names.index(c) for c in group]
            names = tuple(
                q
                for q in qualified_units(model.structure, group)
                if q.split(".", 1)[1] in model.channels[group[0]].parameters
                or q.startswith("coupling.")
            )
            p = model_parameter_vector(model, names)
            rollout = _build_rollout(model.structure, group, names, position, geometry)
            view = _relabel(log, cols, group)
            nc = len(group)
            speed0 = measured_speed[0, cols]
            x0 = np.concatenate([speed0, log.measurement[0, cols]]) if position else speed0
            meas = log.measurement[:, cols]

            x0 = _estimate_initial_state(rollout, view, p, meas, x0)
            states = rollout.simulate(view, p, x0)
            simulated[:, cols] = states[:, :nc]
            speed_rollout = (
                _build_rollout(model.structure, group, names, False, geometry)
                if position
                else rollout
            )
            predicted[:, cols] = _k_step(
                speed_rollout, view, p, measured_speed[:, cols], horizon_samples
            )
            if position:
                residual, test_voltage = _position_residual(log, states[:, nc:] - meas)
                residual_voltage = test_voltage[:, cols]
                first_lag = 2
                tested[1:, cols] = residual  # sample 0 has no one-step-ahead prediction
            else:
                residual, residual_voltage = states[:, :nc] - meas, log.voltage_V[:, cols]
                first_lag = 1
                tested[:, cols] = residual
            for k, _channel in enumerate(group):
                column = cols[k]
                e = residual[:, k]
                y = measured_speed[:, column]
                ahead = slice(horizon_samples, None)
                white = _test(
                    "autocorrelation",
                    np.arange(first_lag, lags + 1),
                    residual_autocorrelation(e, lags)[first_lag - 1 :],
                    e.size,
                )
                cross = _test(
                    "cross-correlation with voltage",
                    np.arange(0, lags + 1),
                    cross_correlation(e, residual_voltage[:, k], lags),
                    e.size,
                )
                results.append(
                    ChannelValidation(
                        log=log.path,
                        channel=log.channel_names[column],
                        samples=log.samples,
                        fit_percent_free_run=fit_percent(y, simulated[:, column]),
                        fit_percent_k_step=fit_percent(y[ahead], predicted[ahead, column]),
                        horizon_samples=horizon_samples,
                        horizon_s=horizon_samples * log.sample_time_s,
                        rmse_free_run=float(np.sqrt(np.mean((y - simulated[:, column]) ** 2))),
                        initial_speed_rad_s=float(x0[k]),
                        initial_state="estimated by least squares (parameters fixed)",
                        residual_output=(
                            f"one-step-ahead {units['position_name']} prediction error / h "
                            f"[{units['speed']}]"
                            if position
                            else f"{units['speed_name']} [{units['speed']}]"
                        ),
                        whiteness=white,
                        cross_correlation=cross,
                    )
                )
        traces.append(
            ValidationTrace(
                log.path,
                log.channel_names,
                log.time_s,
                log.voltage_V,
                measured_speed,
                simulated,
                predicted,
                tested,
                (
                    f"one-step-ahead {units['position_name']} prediction error / h "
                    f"[{units['speed']}]"
                    if position
                    else f"{units['speed_name']} [{units['speed']}]"
                ),
            )
        )
        notes += list(log.warnings)
        if position:
            notes.append(
                f"{log.path}: position log; measured speed is the zero-phase derivative of the "
                f"position; residual tests use the one-step-ahead {units['position_name']} "
                "prediction error (measured previous position plus the model's motion over the "
                f"sample) divided by the sample time, a speed residual [{units['speed']}]; "
                "whiteness from lag 2, since differencing white position noise gives lag 1 "
                "an autocorrelation of -1/2 (the free-run position residual integrates every "
                "small speed error and is never white)"
            )
    return ValidationResult(model.structure, tuple(results), lags, tuple(notes), tuple(traces))


def _position_residual(
    log: DriveLog, angle_residual: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Speed residual of a position log and the voltage aligned with it, shapes (N - 1, C).

    ``e[t] = ((y[t] - y[t-1]) - (y_sim[t] - y_sim[t-1])) / h``: the error of predicting the
    position at t from the measured position at t - 1 and the model's motion over the sample
    (the one-step-ahead prediction error), divided by the sample time h. For a right model and
    white position noise it is the differenced noise: lag 1 autocorrelation -1/2, zero beyond.
    """
    dt = np.diff(log.time_s)[:, None]
    return np.diff(angle_residual, axis=0) / dt, log.voltage_V[1:]


def _estimate_initial_state(
    rollout: Any,
    log: DriveLog,
    p: NDArray[np.float64],
    measured: NDArray[np.float64],
    x0: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Least-squares initial state of one log with the parameters held fixed."""
    from scipy.optimize import least_squares

    nc, nx = len(rollout.channels), rollout.states

    def residual(z: NDArray[np.float64]) -> NDArray[np.float64]:
        states = rollout.simulate(log, p, z)
        out = states[:, nc:] if rollout.position else states[:, :nc]
        return np.asarray((out - measured).ravel())

    def jacobian(z: NDArray[np.float64]) -> NDArray[np.float64]:
        _, sens = rollout.simulate_with_sensitivity(log, p, z)
        rows = sens[:, nc:, :nx] if rollout.position else sens[:, :nc, :nx]
        return np.asarray(rows.reshape(-1, nx))

    return np.asarray(least_squares(residual, x0, jac=jacobian, method="lm").x)


def _relabel(log: DriveLog, cols: list[int], names: tuple[str, ...]) -> DriveLog:
    """The log restricted to ``cols``, with the model's channel names."""
    return DriveLog(
        log.path,
        log.time_s,
        log.voltage_V[:, cols],
        log.measurement[:, cols],
        log.measured,
        names,
        log.source_kind,
        log.counts_per_rev,
        log.warnings,
    )


def _k_step(
    rollout: Any,
    log: DriveLog,
    p: NDArray[np.float64],
    measured_speed: NDArray[np.float64],
    horizon: int,
) -> NDArray[np.float64]:
    """k-step-ahead speed prediction restarted from the measured speed (NaN for t < k)."""
    n = log.samples
    starts = n - horizon
    mapped = rollout.step.map(starts)
    state = measured_speed[:starts].T.copy()  # (nc, starts)
    dt = np.diff(log.time_s)
    for j in range(horizon):
        state = np.asarray(
            mapped(state, log.voltage_V[j : j + starts].T, dt[j : j + starts][None, :], p)
        )
    out = np.full((n, measured_speed.shape[1]), np.nan)
    out[horizon:] = state.T
    return out


def validate_logs(
    model_path: Any,
    paths: Sequence[Any],
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    horizon_samples: int = DEFAULT_HORIZON_SAMPLES,
    topics: Mapping[str, str] | None = None,
) -> tuple[MotorModel, ValidationResult]:
    """Load a model file and held-out logs (files, or ROS 2 bags with ``topics``); validate."""
    from mrba_tune.data.ros_bag import read_drive_sources

    model = MotorModel.load(model_path)
    logs = read_drive_sources(paths, column_map, counts_per_rev, battery_voltage_V, topics)
    return model, validate(model, logs, horizon_samples)


def describe_validation(result: ValidationResult) -> str:
    """A short text summary, one line a channel, horizon and initial state stated."""
    lines = []
    for c in result.channels:
        lines.append(
            f"{c.log} {c.channel}: fit {c.fit_percent_free_run:.2f}% free run (initial state "
            f"{c.initial_state}), {c.fit_percent_k_step:.2f}% {c.horizon_samples}-step ahead "
            f"({c.horizon_s:.3g} s, restarted from the measured speed); whiteness "
            f"{'pass' if c.whiteness.passed else 'FAIL'} ({c.whiteness.outside}/"
            f"{len(c.whiteness.lags)} lags outside), cross-correlation "
            f"{'pass' if c.cross_correlation.passed else 'FAIL'} ({c.cross_correlation.outside}/"
            f"{len(c.cross_correlation.lags)})"
        )
    return "\n".join(lines)
