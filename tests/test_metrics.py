"""Metrics: hand-computed values, invariance to the world frame, no NaN for short runs."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from mrba_tune.control.gains import paper_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.errors import ConfigError
from mrba_tune.plant.robot import nominal_motor_model
from mrba_tune.sim.closed_loop import SERIES, SimulationResult, simulate_batch
from mrba_tune.sim.metrics import (
    SCHEMA,
    MetricsReport,
    metrics_report,
    reduction_percent,
    run_metrics,
    summarise,
)

RATE_HZ = 200.0


def synthetic_result(error_m: np.ndarray, onset_s: float, **series: np.ndarray) -> SimulationResult:
    """A result with the given error series and zeros elsewhere."""
    n = error_m.shape[0]
    values = {name: np.zeros((n, *shape)) for name, shape in SERIES.items()}
    values["time_s"] = np.arange(n) / RATE_HZ
    values["error_m"] = error_m
    values.update(series)
    for name in ("travel_limit", "command_clipped", "voltage_saturated"):
        values[name] = values[name].astype(bool)
    return SimulationResult(
        trajectory="synthetic",
        controller="proposed",
        sample_rate_hz=RATE_HZ,
        walking_onset_s=onset_s,
        delay_samples=0,
        ideal_sensors=True,
        stable=True,
        stop_reason="",
        human_path_m=1.5,
        trajectory_duration_s=(n - 1) / RATE_HZ,
        **values,
    )


def test_hand_computed_error_metrics() -> None:
    # 4 samples before the onset (ignored), then e_x = 1, -2, 3, -4 cm and e_y = 0.5 cm.
    error = np.zeros((8, 2))
    error[:4] = 1.0  # huge error before walking starts must not count
    error[4:, 0] = [0.01, -0.02, 0.03, -0.04]
    error[4:, 1] = 0.005
    metrics = run_metrics(synthetic_result(error, onset_s=4 / RATE_HZ))
    assert metrics.samples_after_onset == 4
    assert metrics.mean_abs_ex_cm == pytest.approx(2.5)
    assert metrics.max_abs_ex_cm == pytest.approx(4.0)
    assert metrics.rms_ex_cm == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4))
    assert metrics.p95_abs_ex_cm == pytest.approx(3.85)  # linear interpolation 3 + 0.85 (4 - 3)
    assert metrics.mean_abs_ey_cm == pytest.approx(0.5)
    assert metrics.rms_error_cm == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4 + 0.25))
    assert metrics.duration_s == pytest.approx(8 / RATE_HZ)


def test_hand_computed_effort_motion_and_events() -> None:
    n = 6
    velocity = np.zeros((n, 2))
    velocity[:, 0] = [0.0, 0.01, 0.03, 0.06, 0.06, 0.06]  # m/s at 200 Hz
    limit = np.array([False, True, True, False, True, False])
    saturated = np.zeros((n, 2), dtype=bool)
    saturated[2, 1] = saturated[3, 0] = saturated[3, 1] = True
    voltage = np.full((n, 2), 3.0)
    metrics = run_metrics(
        synthetic_result(
            np.zeros((n, 2)),
            0.0,
            robot_velocity=velocity,
            travel_limit=limit,
            voltage_saturated=saturated,
            voltage_V=voltage,
            d_hat_m_s=np.full((n, 2), 0.1),
            disturbance_m_s=np.full((n, 2), 0.4),
        )
    )
    # accelerations 0, 2, 4, 6, 0, 0 m/s^2; jerks 0, 400, 400, 400, -1200, 0 m/s^3
    assert metrics.max_abs_linear_acceleration_m_s2 == pytest.approx(6.0)
    assert metrics.rms_linear_acceleration_m_s2 == pytest.approx(math.sqrt((4 + 16 + 36) / 6))
    assert metrics.max_abs_linear_jerk_m_s3 == pytest.approx(1200.0)
    assert metrics.travel_limit_events == 2
    assert metrics.travel_limit_s == pytest.approx(3 / RATE_HZ)
    assert metrics.voltage_saturation_s == pytest.approx(2 / RATE_HZ)
    assert metrics.voltage_saturation_fraction == pytest.approx(2 / 6)
    assert metrics.rms_voltage_V == pytest.approx(3.0)
    assert metrics.rms_observer_error_x_m_s == pytest.approx(0.3)


def test_no_sample_after_onset_gives_none_not_nan() -> None:
    result = dataclasses.replace(synthetic_result(np.zeros((5, 2)), onset_s=10.0), stable=False)
    metrics = run_metrics(result)
    assert metrics.mean_abs_ex_cm is None and metrics.p95_abs_ey_cm is None
    text = json.dumps(metrics_report([result]).to_dict(), allow_nan=False)
    assert '"mean_abs_ex_cm": null' in text


def test_summary_pools_samples_and_takes_the_maximum() -> None:
    a = synthetic_result(np.array([[0.01, 0.0], [0.01, 0.0]]), 0.0)
    b = synthetic_result(np.array([[0.04, 0.02], [0.04, 0.0], [0.04, 0.0], [0.04, 0.0]]), 0.0)
    summary = summarise([a, b])["proposed"]
    assert summary["mean_abs_ex_cm"] == pytest.approx((2 * 1 + 4 * 4) / 6)
    assert summary["max_abs_ey_cm"] == pytest.approx(2.0)
    assert summary["runs"] == 2 and summary["all_stable"]


def test_metrics_report_round_trip() -> None:
    result = synthetic_result(np.full((4, 2), 0.01), 0.0)
    report = metrics_report([result], comparison=[dataclasses.replace(result, controller="pid")])
    data = json.loads(json.dumps(report.to_dict()))
    assert data["schema"] == SCHEMA
    again = MetricsReport.from_dict(data)
    assert again == report
    assert set(again.summary) == {"proposed", "pid"}


def test_reduction_percent_as_in_the_paper() -> None:
    assert reduction_percent(1.79, 0.28) == pytest.approx(84.36, abs=0.01)
    assert reduction_percent(3.43, 0.50) == pytest.approx(85.42, abs=0.01)
    assert reduction_percent(0.0, 0.1) is None and reduction_percent(None, 1.0) is None


def _walk(origin: tuple[float, float], rotation: float) -> HumanTrajectory:
    t = np.arange(0.0, 2.0, 1 / RATE_HZ)
    ramp = np.clip((t - 0.4) / 0.6, 0, 1)
    forward = np.cumsum(0.7 * ramp) / RATE_HZ
    lateral = 0.03 * np.sin(2 * math.pi * 0.9 * t) * ramp
    heading = 0.3 * forward + 0.06 * np.sin(2 * math.pi * 0.9 * t)
    c, s = math.cos(rotation), math.sin(rotation)
    x = origin[0] + c * forward - s * lateral
    y = origin[1] + s * forward + c * lateral
    return HumanTrajectory("walk", t, x, y, heading + rotation, RATE_HZ, 0.4)


@settings(max_examples=5, deadline=None, phases=[Phase.generate])
@given(
    st.floats(-50.0, 50.0),
    st.floats(-50.0, 50.0),
    st.floats(-math.pi, math.pi),
)
def test_metrics_are_invariant_to_moving_the_walk_in_the_world(
    dx: float, dy: float, rotation: float
) -> None:
    model = nominal_motor_model()
    walks = [_walk((0.0, 0.0), 0.0), _walk((dx, dy), rotation)]
    runs = simulate_batch(walks, model, [paper_gains()], ideal_sensors=True).runs[0]
    first, moved = (run_metrics(r).to_dict() for r in runs)
    for key, value in first.items():
        if isinstance(value, float):
            assert moved[key] == pytest.approx(value, rel=1e-6, abs=1e-8), key
        else:
            assert moved[key] == value, key


# ---- what a run was: kept, saturated or stopped -------------------------------------------


def _saturating(samples: int, voltage_at_battery: int, limit_binding: int) -> SimulationResult:
    """A run of ``samples`` whose first ``voltage_at_battery`` samples have one wheel at the
    battery and whose last ``limit_binding`` samples had the speed limit scale the command."""
    saturated = np.zeros((samples, 2), dtype=bool)
    saturated[:voltage_at_battery, 1] = True
    clipped = np.zeros(samples, dtype=bool)
    clipped[samples - limit_binding :] = True
    return synthetic_result(
        np.zeros((samples, 2)), 0.0, voltage_saturated=saturated, command_clipped=clipped
    )


@pytest.mark.parametrize(
    ("voltage", "limit", "budget", "status"),
    [
        (0, 0, 0.10, "kept"),
        (2, 0, 0.10, "kept"),  # 10 % is within a 10 % budget
        (3, 0, 0.10, "saturated"),  # 15 %
        (0, 2, 0.10, "kept"),
        (0, 3, 0.10, "saturated"),  # the speed limit alone
        (3, 3, 0.20, "kept"),  # 15 % each, within a 20 % budget
        (5, 0, 0.20, "saturated"),  # 25 %
        (1, 0, 0.0, "saturated"),  # a zero budget: one sample is too many
    ],
)
def test_status_from_hand_counted_saturation(
    voltage: int, limit: int, budget: float, status: str
) -> None:
    metrics = run_metrics(_saturating(20, voltage, limit), budget)
    assert metrics.voltage_saturation_fraction == pytest.approx(voltage / 20)
    assert metrics.limit_active_fraction == pytest.approx(limit / 20)
    assert metrics.status == status and metrics.saturation_budget == budget
    assert metrics.stable  # the old key stays: it ran to the end


def test_default_budget_is_ten_percent_on_both_sides() -> None:
    # 10 % of a 100-sample run is kept, 11 % is not (the default budget, not a parameter)
    assert run_metrics(_saturating(100, 10, 0)).status == "kept"
    assert run_metrics(_saturating(100, 11, 0)).status == "saturated"
    assert run_metrics(_saturating(100, 0, 11)).status == "saturated"


def test_a_stopped_run_is_stopped_whatever_its_saturation() -> None:
    run = dataclasses.replace(_saturating(20, 0, 0), stable=False, stop_reason="x below min_x")
    metrics = run_metrics(run)
    assert metrics.status == "stopped" and metrics.stop_reason == "x below min_x"


def test_summary_counts_and_names_each_status() -> None:
    kept = dataclasses.replace(_saturating(20, 1, 0), trajectory="walk_a")
    saturated = dataclasses.replace(_saturating(20, 8, 0), trajectory="walk_b")
    stopped = dataclasses.replace(
        _saturating(20, 0, 0), trajectory="walk_c", stable=False, stop_reason="d_hat clamp"
    )
    summary = summarise([kept, saturated, stopped])["proposed"]
    assert (summary["kept_runs"], summary["saturated_runs"], summary["stopped_runs"]) == (1, 1, 1)
    assert summary["saturated_trajectories"] == ["walk_b"]
    assert summary["stopped_trajectories"] == ["walk_c"]
    from mrba_tune.sim.metrics import status_counts

    assert status_counts(summary) == (
        "1 kept, 1 saturated (walk_b), 1 stopped (walk_c) of 3 runs (saturation budget 10 %)"
    )
    # with a 40 % budget the 8-sample run (40 %) is kept
    loose = summarise([kept, saturated, stopped], 0.4)["proposed"]
    assert (loose["kept_runs"], loose["saturated_runs"]) == (2, 0)


def test_status_round_trips_and_old_files_get_one() -> None:
    report = metrics_report([_saturating(20, 8, 0)])
    data = json.loads(json.dumps(report.to_dict()))
    run = data["runs"][0]
    assert run["status"] == "saturated" and run["limit_active_fraction"] == 0.0
    assert MetricsReport.from_dict(data) == report
    for key in ("status", "limit_active_fraction", "saturation_budget"):
        del run[key]  # a file written before runs had a status
    assert MetricsReport.from_dict(data).runs[0].status == "saturated"
    run["voltage_saturation_fraction"] = 0.05
    assert MetricsReport.from_dict(data).runs[0].status == "kept"
    run["status"] = "fine"
    with pytest.raises(ConfigError, match="status 'fine' unknown"):
        MetricsReport.from_dict(data)


@pytest.mark.parametrize("budget", [-0.1, 1.5, math.nan, True])
def test_budget_outside_zero_to_one_is_refused(budget: float) -> None:
    with pytest.raises(ConfigError, match="saturation budget"):
        run_metrics(_saturating(20, 0, 0), budget)


def test_a_walking_start_has_no_acceleration_before_its_first_sample() -> None:
    # steady at 1 m/s, then +0.01 m/s: from rest the first sample is a 200 m/s^2 jump
    velocity = np.zeros((4, 2))
    velocity[:, 0] = [1.0, 1.0, 1.01, 1.01]
    result = synthetic_result(np.zeros((4, 2)), 0.0, robot_velocity=velocity)
    assert run_metrics(result).max_abs_linear_acceleration_m_s2 == pytest.approx(200.0)
    walking = run_metrics(result, start="walking")
    assert walking.max_abs_linear_acceleration_m_s2 == pytest.approx(2.0)
    assert walking.max_abs_linear_jerk_m_s3 == pytest.approx(400.0)  # 0, 0, 2, 0 m/s^2
