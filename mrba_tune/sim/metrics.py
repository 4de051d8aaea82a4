"""Metrics of closed-loop runs, per run and aggregated (the metrics file, ``mrba-tune/metrics/1``).

Tracking errors use the TRUE relative pose, e = (x - x_d, y - y_d), over the samples at or after
the walking onset, in centimetres, as in the paper's Table 1. Everything else (control effort,
voltage saturation, acceleration and jerk, observer error, arm travel-limit events) is over the
whole run, because a saturating drive or a jerk while the user stands still matters as much as
one while walking.

- control effort: RMS of the applied voltages (both wheels) and of the commanded (v_r, w_r);
- acceleration and jerk of the base ("graceful"): backward first and second differences of the
  base speed (v, w) at t_k computed from the wheel speeds, starting from rest (a run started
  ``walking`` starts in steady motion: its first speed, no acceleration before it);
- observer error: RMS of d_hat - d, with d the true human velocity in the robot frame;
- safety near the person (:mod:`mrba_tune.control.controller`): the fraction of samples at
  which the protected-distance filter changed the command (``protected_distance_fraction``),
  the time and fraction in the degraded mode (d_hat at its clamp, limits scaled down), and for
  a run the controller stopped, when its controlled stop began and when the command was at
  rest (``stop_began_s``, ``at_rest_s``; None otherwise).

A value that cannot be computed (no sample after the onset, in a run that stopped early) is
``None`` (JSON null), never NaN.

Each run says what happened (``status``), over all its samples:

- ``stopped``: the run ended early (the controller stopped the base or the run diverged);
  ``stop_reason`` says why;
- ``saturated``: it ran to the end, but the wheel voltage sat at the battery limit
  (``voltage_saturation_fraction``) or the controller's speed limit scaled the command
  (``limit_active_fraction``) for more than the saturation budget of its samples (10 % unless
  the settings' ``simulation.saturation_budget`` says otherwise): it was dragged, not followed;
- ``kept``: it ran to the end within the budget.

``stable`` (it ran to the end) stays for old readers; it is never the headline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError, reject_unknown_keys
from mrba_tune.plant.settings import SATURATION_BUDGET, check_saturation_budget
from mrba_tune.sim.closed_loop import SimulationResult

SCHEMA = "mrba-tune/metrics/1"
CM_PER_M = 100.0

STATUS_KEPT = "kept"
STATUS_SATURATED = "saturated"
STATUS_STOPPED = "stopped"
#: The run statuses, in the order a summary counts them.
RUN_STATUSES = (STATUS_KEPT, STATUS_SATURATED, STATUS_STOPPED)

Array = NDArray[np.float64]


_LATER_KEYS = (
    "protected_distance_fraction",
    "degraded_s",
    "degraded_fraction",
    "stop_began_s",
    "at_rest_s",
)


@dataclass(frozen=True)
class RunMetrics:
    """Metrics of one run (one trajectory, one controller). Units in the names."""

    trajectory: str
    controller: str
    stable: bool
    stop_reason: str
    duration_s: float  # simulated time
    human_path_m: float
    samples_after_onset: int
    mean_abs_ex_cm: float | None
    mean_abs_ey_cm: float | None
    max_abs_ex_cm: float | None
    max_abs_ey_cm: float | None
    rms_ex_cm: float | None
    rms_ey_cm: float | None
    p95_abs_ex_cm: float | None
    p95_abs_ey_cm: float | None
    rms_error_cm: float | None  # sqrt(mean(e_x^2 + e_y^2))
    rms_voltage_V: float | None
    rms_linear_command_m_s: float | None
    rms_angular_command_rad_s: float | None
    voltage_saturation_s: float
    voltage_saturation_fraction: float | None
    rms_linear_acceleration_m_s2: float | None
    max_abs_linear_acceleration_m_s2: float | None
    rms_linear_jerk_m_s3: float | None
    max_abs_linear_jerk_m_s3: float | None
    rms_angular_acceleration_rad_s2: float | None
    rms_angular_jerk_rad_s3: float | None
    rms_observer_error_x_m_s: float | None
    rms_observer_error_y_m_s: float | None
    travel_limit_events: int  # times an arm encoder reached a travel limit
    travel_limit_s: float
    # what happened (module docstring): kept, saturated or stopped
    status: str = STATUS_KEPT
    limit_active_fraction: float | None = None  # samples whose command the speed limit scaled
    saturation_budget: float = SATURATION_BUDGET
    # (added with the protected distance and the controlled stop; optional when read)
    protected_distance_fraction: float | None = None
    degraded_s: float = 0.0
    degraded_fraction: float | None = None
    stop_began_s: float | None = None
    at_rest_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "metrics run") -> RunMetrics:
        """The run from its JSON (unknown keys refused with the closest match); a file written
        before runs had a status gets one from its stop and its voltage saturation (the speed
        limit's share was not recorded: null)."""
        optional = ("status", "limit_active_fraction", "saturation_budget", *_LATER_KEYS)
        names = [f.name for f in fields(cls)]
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping, found {type(data).__name__}")
        reject_unknown_keys(data, names, where)
        missing = [n for n in names if n not in data and n not in optional]
        if missing:
            raise ConfigError(f"{where}: keys {missing} missing")
        values = {n: data[n] for n in names if n in data}
        if "status" not in data:
            values["status"] = run_status(
                bool(data["stable"]),
                data["voltage_saturation_fraction"],
                data.get("limit_active_fraction"),
                data.get("saturation_budget", SATURATION_BUDGET),
            )
        elif data["status"] not in RUN_STATUSES:
            raise ConfigError(
                f"{where}: status {data['status']!r} unknown; expected one of {list(RUN_STATUSES)}"
            )
        return cls(**values)


@dataclass(frozen=True)
class MetricsReport:
    """The metrics file: one entry a run and a summary per controller."""

    runs: tuple[RunMetrics, ...]
    summary: dict[str, dict[str, Any]] = field(default_factory=dict)
    comparison_runs: tuple[RunMetrics, ...] = ()
    provenance: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "schema": SCHEMA,
            "runs": [run.to_dict() for run in self.runs],
            "summary": self.summary,
        }
        if self.comparison_runs:
            out["comparison_runs"] = [run.to_dict() for run in self.comparison_runs]
        if self.provenance:
            out["provenance"] = self.provenance
        return out

    @classmethod
    def from_dict(cls, data: Any) -> MetricsReport:
        """The inverse of :meth:`to_dict`.

        Refused (:class:`ConfigError`, one line): another schema, a key no metrics file has
        (with the closest match), and NaN or infinity anywhere: the writer stores a value that
        cannot be computed as null, so a non-finite number is an edit or another tool's file.
        """
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            raise ConfigError(f"metrics: expected schema {SCHEMA!r}")
        reject_unknown_keys(data, _REPORT_KEYS, "metrics")
        where = non_finite_number(data)
        if where is not None:
            raise ConfigError(
                f"metrics: {where} is not a finite number; a metrics file stores a value that "
                "cannot be computed as null: rerun 'mrba-tune simulate' or correct the value"
            )
        for key in ("runs", "comparison_runs"):
            if not isinstance(data.get(key, []), list):
                raise ConfigError(f"metrics: '{key}' must be a list of runs")
        return cls(
            tuple(
                RunMetrics.from_dict(r, f"metrics: runs[{i}]")
                for i, r in enumerate(data.get("runs", []))
            ),
            dict(data.get("summary", {})),
            tuple(
                RunMetrics.from_dict(r, f"metrics: comparison_runs[{i}]")
                for i, r in enumerate(data.get("comparison_runs", []))
            ),
            dict(data.get("provenance", {})),
        )


_REPORT_KEYS = ("schema", "runs", "summary", "comparison_runs", "provenance")


def non_finite_number(data: Any, where: str = "") -> str | None:
    """The location (``runs[0].mean_abs_ex_cm``) of the first NaN or infinity in ``data``."""
    stack: list[tuple[Any, str]] = [(data, where)]
    while stack:
        value, at = stack.pop()
        if isinstance(value, float) and not math.isfinite(value):
            return at or "the value"
        if isinstance(value, dict):
            stack.extend(
                (item, f"{at}.{key}" if at else str(key)) for key, item in reversed(value.items())
            )
        elif isinstance(value, list):
            stack.extend((item, f"{at}[{i}]") for i, item in reversed(list(enumerate(value))))
    return None


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def _rms(values: Array) -> float | None:
    return _finite(float(np.sqrt(np.mean(np.square(values))))) if values.size else None


def _mean(values: Array) -> float | None:
    return _finite(float(np.mean(values))) if values.size else None


def _max(values: Array) -> float | None:
    return _finite(float(np.max(values))) if values.size else None


def _p95(values: Array) -> float | None:
    return _finite(float(np.percentile(values, 95.0))) if values.size else None


def _onset_errors_cm(result: SimulationResult) -> Array:
    after = result.time_s >= result.walking_onset_s - 1e-12
    return np.asarray(result.error_m[after] * CM_PER_M)


def _differences(values: Array, h: float, start: str = "rest") -> tuple[Array, Array]:
    """Backward first and second differences of (N, 2) values from rest (``start="rest"``)
    or from steady motion at the first value (``"walking"``)."""
    before = values[:1] if start == "walking" and len(values) else np.zeros((1, values.shape[1]))
    speed = np.vstack([before, values])
    acceleration = np.diff(speed, axis=0) / h
    padded = np.vstack([np.zeros((1, values.shape[1])), acceleration])
    return acceleration, np.diff(padded, axis=0) / h


def run_status(
    stable: bool,
    voltage_saturation_fraction: float | None,
    limit_active_fraction: float | None,
    saturation_budget: float = SATURATION_BUDGET,
) -> str:
    """``stopped``, ``saturated`` or ``kept`` (module docstring).

    Parameters
    ----------
    stable : bool
        The run went to the end (False: it stopped).
    voltage_saturation_fraction, limit_active_fraction : float or None
        Shares of the run's samples with the voltage at the battery limit and with the speed
        limit scaling the command (None: unknown, counts as 0).
    saturation_budget : float
        The largest share within which the run is ``kept`` (a share equal to it is kept).

    Returns
    -------
    str
        One of :data:`RUN_STATUSES`.
    """
    if not stable:
        return STATUS_STOPPED
    worst = max(voltage_saturation_fraction or 0.0, limit_active_fraction or 0.0)
    return STATUS_SATURATED if worst > saturation_budget else STATUS_KEPT


def run_metrics(
    result: SimulationResult, saturation_budget: float = SATURATION_BUDGET, start: str = "rest"
) -> RunMetrics:
    """All metrics of one run (see the module docstring for definitions).

    ``saturation_budget`` (a fraction in [0, 1]) decides ``kept`` against ``saturated``;
    ``start`` (``rest`` or ``walking``) is how the run began (the base's acceleration before
    its first sample).
    """
    saturation_budget = check_saturation_budget(saturation_budget, "saturation budget")
    h = 1.0 / result.sample_rate_hz
    error = _onset_errors_cm(result)
    abs_error = np.abs(error)
    samples = result.samples
    acceleration, jerk = _differences(result.robot_velocity, h, start)
    observer_error = result.d_hat_m_s - result.disturbance_m_s
    saturated = np.any(result.voltage_saturated, axis=-1)
    limit = result.travel_limit.astype(bool)
    events = int(np.count_nonzero(limit[1:] & ~limit[:-1]) + (1 if limit[:1].any() else 0))
    voltage_fraction = _mean(saturated.astype(float))
    limit_fraction = _mean(np.asarray(result.command_clipped, dtype=float).reshape(-1))
    return RunMetrics(
        trajectory=result.trajectory,
        controller=result.controller,
        stable=bool(result.stable),
        stop_reason=result.stop_reason,
        duration_s=samples * h,
        human_path_m=float(result.human_path_m),
        samples_after_onset=int(error.shape[0]),
        mean_abs_ex_cm=_mean(abs_error[:, 0]),
        mean_abs_ey_cm=_mean(abs_error[:, 1]),
        max_abs_ex_cm=_max(abs_error[:, 0]),
        max_abs_ey_cm=_max(abs_error[:, 1]),
        rms_ex_cm=_rms(error[:, 0]),
        rms_ey_cm=_rms(error[:, 1]),
        p95_abs_ex_cm=_p95(abs_error[:, 0]),
        p95_abs_ey_cm=_p95(abs_error[:, 1]),
        rms_error_cm=_finite(float(np.sqrt(np.mean(np.sum(error**2, axis=1)))))
        if error.size
        else None,
        rms_voltage_V=_rms(result.voltage_V),
        rms_linear_command_m_s=_rms(result.command[:, 0]),
        rms_angular_command_rad_s=_rms(result.command[:, 1]),
        voltage_saturation_s=float(np.count_nonzero(saturated) * h),
        voltage_saturation_fraction=voltage_fraction,
        rms_linear_acceleration_m_s2=_rms(acceleration[:, 0]),
        max_abs_linear_acceleration_m_s2=_max(np.abs(acceleration[:, 0])),
        rms_linear_jerk_m_s3=_rms(jerk[:, 0]),
        max_abs_linear_jerk_m_s3=_max(np.abs(jerk[:, 0])),
        rms_angular_acceleration_rad_s2=_rms(acceleration[:, 1]),
        rms_angular_jerk_rad_s3=_rms(jerk[:, 1]),
        rms_observer_error_x_m_s=_rms(observer_error[:, 0]),
        rms_observer_error_y_m_s=_rms(observer_error[:, 1]),
        travel_limit_events=events,
        travel_limit_s=float(np.count_nonzero(limit) * h),
        status=run_status(bool(result.stable), voltage_fraction, limit_fraction, saturation_budget),
        limit_active_fraction=limit_fraction,
        saturation_budget=saturation_budget,
        protected_distance_fraction=_mean(result.protected_distance_active.astype(float)),
        degraded_s=float(np.count_nonzero(result.degraded) * h),
        degraded_fraction=_mean(result.degraded.astype(float)),
        stop_began_s=result.stop_began_s,
        at_rest_s=result.at_rest_s,
    )


def summarise(
    results: Sequence[SimulationResult],
    saturation_budget: float = SATURATION_BUDGET,
    start: str = "rest",
) -> dict[str, dict[str, Any]]:
    """Aggregate metrics per controller over all its runs.

    Errors are pooled over every sample after onset of every run (so a long trial weighs more,
    as when the paper pools its recording); maxima are over all runs. ``kept_runs``,
    ``saturated_runs`` and ``stopped_runs`` count the runs of each status, and
    ``saturated_trajectories`` / ``stopped_trajectories`` name them.
    """
    summary: dict[str, dict[str, Any]] = {}
    for controller in sorted({r.controller for r in results}):
        runs = [r for r in results if r.controller == controller]
        errors = np.vstack([_onset_errors_cm(r) for r in runs] + [np.zeros((0, 2))])
        abs_error = np.abs(errors)
        per_run = [run_metrics(r, saturation_budget, start) for r in runs]
        summary[controller] = {
            "runs": len(runs),
            "kept_runs": sum(1 for m in per_run if m.status == STATUS_KEPT),
            "saturated_runs": sum(1 for m in per_run if m.status == STATUS_SATURATED),
            "stopped_runs": sum(1 for m in per_run if m.status == STATUS_STOPPED),
            "saturated_trajectories": [
                m.trajectory for m in per_run if m.status == STATUS_SATURATED
            ],
            "stopped_trajectories": [m.trajectory for m in per_run if m.status == STATUS_STOPPED],
            "saturation_budget": float(saturation_budget),
            "stable_runs": sum(1 for r in runs if r.stable),
            "all_stable": all(r.stable for r in runs),
            "mean_abs_ex_cm": _mean(abs_error[:, 0]),
            "mean_abs_ey_cm": _mean(abs_error[:, 1]),
            "max_abs_ex_cm": _max(abs_error[:, 0]),
            "max_abs_ey_cm": _max(abs_error[:, 1]),
            "rms_ex_cm": _rms(errors[:, 0]),
            "rms_ey_cm": _rms(errors[:, 1]),
            "p95_abs_ex_cm": _p95(abs_error[:, 0]),
            "p95_abs_ey_cm": _p95(abs_error[:, 1]),
            "rms_error_cm": _finite(float(np.sqrt(np.mean(np.sum(errors**2, axis=1)))))
            if errors.size
            else None,
            "duration_s": float(sum(m.duration_s for m in per_run)),
            "human_path_m": float(sum(m.human_path_m for m in per_run)),
            "voltage_saturation_s": float(sum(m.voltage_saturation_s for m in per_run)),
            "travel_limit_events": int(sum(m.travel_limit_events for m in per_run)),
        }
    return summary


def metrics_report(
    results: Sequence[SimulationResult],
    comparison: Sequence[SimulationResult] = (),
    provenance: dict[str, Any] | None = None,
    saturation_budget: float = SATURATION_BUDGET,
    start: str = "rest",
) -> MetricsReport:
    """The metrics file content for ``results`` (and optional comparison runs); each run's
    status is judged against ``saturation_budget``; ``start`` is how the runs began."""
    return MetricsReport(
        tuple(run_metrics(r, saturation_budget, start) for r in results),
        summarise(list(results) + list(comparison), saturation_budget, start),
        tuple(run_metrics(r, saturation_budget, start) for r in comparison),
        dict(provenance or {}),
    )


def status_counts(summary: dict[str, Any]) -> str:
    """``3 kept, 1 saturated (walk_b), 0 stopped of 4 runs`` from a controller's summary; a
    summary written before runs had a status says ``N/M runs stable`` instead."""
    if "kept_runs" not in summary:
        return f"{summary.get('stable_runs')}/{summary.get('runs')} runs stable"
    parts = [f"{summary['kept_runs']} kept"]
    for status in (STATUS_SATURATED, STATUS_STOPPED):
        count = summary[f"{status}_runs"]
        names = summary.get(f"{status}_trajectories") or []
        parts.append(f"{count} {status}" + (f" ({', '.join(names)})" if names else ""))
    budget = summary.get("saturation_budget", SATURATION_BUDGET)
    return ", ".join(parts) + f" of {summary['runs']} runs (saturation budget {100 * budget:.0f} %)"


def reduction_percent(baseline: float | None, improved: float | None) -> float | None:
    """100 (baseline - improved) / baseline as in the paper's Table 1; None if undefined."""
    if baseline is None or improved is None or baseline <= 0:
        return None
    return 100.0 * (baseline - improved) / baseline
