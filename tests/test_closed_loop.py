"""The closed loop: per-step against batched, known-truth behaviour, instability, bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mrba_tune.control.controller import D_HAT_LIMIT_M_S
from mrba_tune.control.gains import GainSet, PidGains, paper_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.errors import BadInputError, ConfigError
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.sim.closed_loop import (
    SERIES,
    SimulationResult,
    relative_pose,
    simulate,
    simulate_batch,
)

RATE_HZ = 200.0
MODEL = nominal_motor_model()
# The first release's drive (PI at 200 Hz on a one-sample encoder difference, 30 rad/s): the
# slowest preset, on which the delay cases below go unstable.
SLOW_DRIVE = RobotConfig(drive=DRIVE_PRESETS["pi-200hz"])


def walk(
    name: str,
    duration_s: float,
    speed_m_s: float = 0.8,
    sway_m: float = 0.03,
    turn_rad_s: float = 0.0,
    onset_s: float = 0.5,
    stop_s: float | None = None,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> HumanTrajectory:
    """A synthetic pelvis: stand, ramp up to ``speed_m_s`` along a curve, sway at 0.9 Hz."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    end = stop_s if stop_s is not None else duration_s + 1.0
    ramp = np.clip((t - onset_s) / 0.8, 0.0, 1.0) * np.clip((end - t) / 0.8 + 1.0, 0.0, 1.0)
    heading_path = np.cumsum(turn_rad_s * ramp) / RATE_HZ + origin[2]
    step_x = np.cumsum(speed_m_s * ramp * np.cos(heading_path)) / RATE_HZ
    step_y = np.cumsum(speed_m_s * ramp * np.sin(heading_path)) / RATE_HZ
    sway = sway_m * np.sin(2 * math.pi * 0.9 * t) * ramp
    x = origin[0] + step_x - sway * np.sin(heading_path)
    y = origin[1] + step_y + sway * np.cos(heading_path)
    heading = heading_path + 0.08 * np.sin(2 * math.pi * 0.9 * t)
    return HumanTrajectory(name, t, x, y, heading, RATE_HZ, onset_s)


def pid() -> GainSet:
    return GainSet(
        controller="pid",
        pid=PidGains(kp=(4.0, 4.0), ki=(2.0, 2.0), kd=(0.05, 0.05), derivative_filter_hz=20.0),
    )


def slower_proposed() -> GainSet:
    return dataclasses.replace(paper_gains(), q=(25.0, 36.0), beta=(0.3, 2.0, 0.3, 2.0))


def continuous_form() -> GainSet:
    return dataclasses.replace(paper_gains(), observer_form="continuous")


def assert_same_run(a: SimulationResult, b: SimulationResult, tolerance: float) -> None:
    assert (a.stable, a.stop_reason, a.samples) == (b.stable, b.stop_reason, b.samples)
    for name in SERIES:
        np.testing.assert_allclose(
            getattr(a, name).astype(float), getattr(b, name).astype(float), atol=tolerance, rtol=0
        )


@pytest.mark.parametrize(
    ("delay_samples", "substeps", "gain_count", "observer_input", "drive"),
    [
        (0, 1, 4, "command", "default"),
        (1, 2, 2, "applied", "ideal"),
        (2, 2, 2, "applied", "paper"),
        (1, 1, 2, "measured", "pi-200hz"),
        (2, 1, 2, "applied", "default"),
    ],
)
def test_batched_loop_agrees_with_the_per_step_loop(
    delay_samples: int, substeps: int, gain_count: int, observer_input: str, drive: str
) -> None:
    trajectories = [
        walk("straight", 1.0),
        walk("turning", 1.2, speed_m_s=0.6, turn_rad_s=0.5, onset_s=0.3),
        walk("slow", 0.8, speed_m_s=0.3, sway_m=0.05, onset_s=0.2),
    ]
    gain_sets = [pid(), paper_gains(), slower_proposed(), continuous_form()][:gain_count]
    options = {
        "delay_samples": delay_samples,
        "substeps": substeps,
        "observer_input": observer_input,
    }
    robot = RobotConfig(drive=DRIVE_PRESETS[drive])
    batch = simulate_batch(trajectories, MODEL, gain_sets, robot, record="full", **options)
    assert len(batch.runs) == gain_count and len(batch.runs[0]) == 3
    for g, gains in enumerate(gain_sets):
        for t, trajectory in enumerate(trajectories):
            single = simulate(trajectory, MODEL, gains, robot, **options)  # type: ignore[arg-type]
            assert single.samples == trajectory.time_s.size
            assert_same_run(batch.runs[g][t], single, 1e-9)


def test_batched_loop_agrees_when_a_row_goes_unstable() -> None:
    trajectories = [walk("long", 2.5), walk("short", 1.0)]
    gain_sets = [dataclasses.replace(paper_gains(), q=(900.0, 900.0)), slower_proposed()]
    batch = simulate_batch(
        trajectories, MODEL, gain_sets, SLOW_DRIVE, delay_samples=5, record="full"
    )
    assert not batch.runs[0][0].stable and batch.runs[1][0].stable
    for g, gains in enumerate(gain_sets):
        for t, trajectory in enumerate(trajectories):
            single = simulate(trajectory, MODEL, gains, SLOW_DRIVE, delay_samples=5)
            assert_same_run(batch.runs[g][t], single, 1e-9)


def test_batch_metrics_mode_records_the_metric_series_only() -> None:
    trajectory = walk("short", 1.2)
    full = simulate(trajectory, MODEL, paper_gains())
    light = simulate_batch([trajectory], MODEL, [paper_gains()]).runs[0][0]
    np.testing.assert_allclose(light.error_m, full.error_m, atol=1e-9, rtol=0)
    assert light.robot_pose_world.shape == (0, 3)


def test_standing_still_with_ideal_sensors_is_exactly_at_rest() -> None:
    t = np.arange(0.0, 1.5, 1 / RATE_HZ)
    still = HumanTrajectory("still", t, 0 * t + 2.0, 0 * t - 1.0, 0 * t + 0.7, RATE_HZ, 10.0)
    result = simulate(still, MODEL, paper_gains(), ideal_sensors=True)
    assert result.stable
    np.testing.assert_allclose(result.error_m, 0.0, atol=1e-12)
    np.testing.assert_array_equal(result.wheel_speed_rad_s, 0.0)
    # rounding-level references do not switch the Coulomb feed-forward on
    assert np.max(np.abs(result.voltage_V)) < 1e-9
    # the robot stands exactly x_d behind the person, facing the same way
    np.testing.assert_allclose(
        result.robot_pose_world[0], [2.0 - 0.5 * math.cos(0.7), -1.0 - 0.5 * math.sin(0.7), 0.7]
    )


def test_constant_walk_is_followed_without_steady_error() -> None:
    # No Coulomb friction and ideal sensors: the loop is linear after the ramp; both laws have
    # integral action (LESO or ki), so the error returns to zero while walking at 0.6 m/s.
    model = nominal_motor_model(coulomb_friction=0.0)
    trajectory = walk("steady", 12.0, speed_m_s=0.6, sway_m=0.0, onset_s=0.2)
    proposed, baseline = (
        row[0]
        for row in simulate_batch(
            [trajectory], model, [paper_gains(), pid()], ideal_sensors=True
        ).runs
    )
    for result in (proposed, baseline):
        assert result.stable
        assert np.max(np.abs(result.error_m[-200:])) < 1e-3
        assert np.max(np.abs(result.error_m[-200:])) < 0.1 * np.max(np.abs(result.error_m))
        np.testing.assert_allclose(result.robot_velocity[-1], [0.6, 0.0], atol=1e-3)
    np.testing.assert_allclose(proposed.disturbance_m_s[-1], [0.6, 0.0], atol=1e-9)
    np.testing.assert_allclose(proposed.d_hat_m_s[-1], proposed.disturbance_m_s[-1], atol=1e-3)


def test_relative_pose_is_paper_equation_one() -> None:
    human = np.array([[1.0, 2.0, 0.5]])
    robot = np.array([[0.2, 1.5, 0.3]])
    c, s = math.cos(0.3), math.sin(0.3)
    expected = [c * 0.8 + s * 0.5, -s * 0.8 + c * 0.5, 0.2]
    np.testing.assert_allclose(relative_pose(human, robot)[0], expected)


@pytest.mark.parametrize("delay_samples", [0, 2])
def test_delay_shifts_the_applied_command(delay_samples: int) -> None:
    result = simulate(walk("w", 1.2), MODEL, pid(), delay_samples=delay_samples)
    n = delay_samples
    np.testing.assert_array_equal(result.applied_command[:n], 0.0)
    np.testing.assert_array_equal(result.applied_command[n:], result.command[: result.samples - n])


def test_unstable_run_stops_early_and_is_reported() -> None:
    trajectory = walk("w", 4.0)
    result = simulate(
        trajectory, MODEL, paper_gains(), SLOW_DRIVE, delay_samples=2, ideal_sensors=True
    )
    assert not result.stable
    assert "d_hat reached its clamp" in result.stop_reason
    assert 0 < result.samples < trajectory.time_s.size
    for name in SERIES:
        assert np.all(np.isfinite(getattr(result, name).astype(float)))


def test_person_too_close_is_reported_not_raised() -> None:
    # A person walking backwards into the robot faster than it can reverse.
    # (accelerating at 2 m/s^2, so the LESO tracks the person without overshooting its clamp)
    t = np.arange(0.0, 1.5, 1 / RATE_HZ)
    x = -(np.clip(t - 0.2, 0, None) ** 2)
    trajectory = HumanTrajectory("backwards", t, x, 0 * t, 0 * t, RATE_HZ, 0.2)
    gains = paper_gains(observer_input="applied")
    limits = dataclasses.replace(gains.limits, max_linear_speed_m_s=0.3)
    gains = dataclasses.replace(gains, limits=limits)
    # Since the controlled stop a run no longer ends where the controller stops: the controller
    # stops the base (a ramp at 1 m/s^2) and the person, still walking into it, then leaves
    # the arm's reach, which ends the run at once; the reason says both. The batch (no runtime
    # monitor) stops at min_x_m; the per-step simulator runs the runtime controller, whose
    # workspace check trips first (x = 0.15 m is outside the default arm's reach).
    batch = simulate_batch([trajectory], MODEL, [gains], record="full").runs[0][0]
    per_step = simulate(trajectory, MODEL, gains)
    assert not batch.stable and "closer than min_x_m" in batch.stop_reason
    assert not per_step.stable and "(out_of_workspace)" in per_step.stop_reason
    for result in (batch, per_step):
        assert "left the arm's reach" in result.stop_reason
        assert "during the controlled stop" in result.stop_reason
        began = result.stop_began_s
        assert began is not None and result.at_rest_s is None
        stopping = result.time_s >= began - 1e-12
        np.testing.assert_array_equal(result.stopping, stopping)
        assert np.all(np.abs(np.diff(result.command[stopping, 0])) <= 1.0 / RATE_HZ + 1e-12)
    assert batch.measured_pose[batch.stopping, 0][0] < 0.15


def test_linear_analysis_and_simulation_agree_on_stability() -> None:
    # Without Coulomb friction and with ideal sensors the loop is linear until it saturates, so
    # stability.py's spectral radius must predict the nonlinear simulation: bounded, unsaturated
    # and settling below 1, leaving the arm's reach above 1.
    from mrba_tune.control.stability import actuators_from_model, bandwidth_to_beta, spectral_radius

    model = nominal_motor_model(coulomb_friction=0.0)
    robot = SLOW_DRIVE
    actuator = actuators_from_model(model, robot)[0]
    trajectory = walk("w", 5.0, stop_s=3.0)
    beta_1, beta_2 = bandwidth_to_beta(30.0, "discrete", 1.0 / RATE_HZ)

    def bandwidth_gains(k: float) -> GainSet:
        return dataclasses.replace(
            paper_gains(), q=(k * k, k * k), beta=(beta_1, beta_2, beta_1, beta_2)
        )

    cases = {
        0: [(paper_gains(), True)],
        1: [(paper_gains(), False)],
        2: [(paper_gains(), False)],
        5: [(bandwidth_gains(4.0), True), (bandwidth_gains(8.0), True)],
        8: [(bandwidth_gains(8.0), False)],
    }
    for delay, pairs in cases.items():
        gain_sets = [gains for gains, _ in pairs]
        runs = simulate_batch(
            [trajectory], model, gain_sets, robot, ideal_sensors=True, delay_samples=delay
        ).runs
        for (gains, expected), (result,) in zip(pairs, runs, strict=True):
            assert (spectral_radius(gains, delay, actuator) < 1.0) == expected, (gains.q, delay)
            assert result.stable == expected, (gains.q, delay, result.stop_reason)
            if expected:
                assert np.max(np.abs(result.error_m)) < 0.05
                assert not result.voltage_saturated.any()
                assert np.max(np.abs(result.error_m[-50:])) < 0.5 * np.max(np.abs(result.error_m))


def test_result_round_trip() -> None:
    result = simulate(walk("w", 1.1), MODEL, paper_gains())
    again = SimulationResult.from_dict(result.to_dict())
    assert_same_run(again, result, 0.0)
    assert again.travel_limit.dtype == bool and again.human_pose_world.shape == (result.samples, 3)


def test_bad_trajectories_are_refused() -> None:
    t = np.arange(0.0, 1.5, 1 / RATE_HZ)
    x = 0 * t
    x[10] = math.nan
    with pytest.raises(BadInputError, match="NaN"):
        simulate(HumanTrajectory("nan", t, x, 0 * t, 0 * t, RATE_HZ, 0.0), MODEL, paper_gains())
    with pytest.raises(BadInputError, match="at least 2 samples"):
        simulate(
            HumanTrajectory("one", t[:1], t[:1], t[:1], t[:1], RATE_HZ, 0.0), MODEL, paper_gains()
        )
    with pytest.raises(BadInputError, match="sample_rate_hz=200.0"):
        simulate(HumanTrajectory("slow", t, 0 * t, 0 * t, 0 * t, 100.0, 0.0), MODEL, paper_gains())


@pytest.mark.parametrize(
    ("gains", "error", "message"),
    [
        (paper_gains(setpoint_x_m=1.2), BadInputError, "outside the arm's workspace"),
        (paper_gains(setpoint_y_m=0.8), BadInputError, "outside the arm's workspace"),
        (GainSet(controller="lqg"), ConfigError, "controller 'lqg' unknown"),
        (GainSet(sample_rate_hz=100.0), ConfigError, "100.0 Hz"),
    ],
)
def test_bad_settings_are_refused(gains: GainSet, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        simulate(walk("w", 1.1), MODEL, gains)
    with pytest.raises(error, match=message):
        simulate_batch([walk("w", 1.1)], MODEL, [gains])


def test_bad_options_are_refused() -> None:
    with pytest.raises(ConfigError, match="delay_samples"):
        simulate(walk("w", 1.1), MODEL, paper_gains(), delay_samples=-1)
    with pytest.raises(ConfigError, match="substeps"):
        simulate(walk("w", 1.1), MODEL, paper_gains(), substeps=0)
    with pytest.raises(ConfigError, match="record"):
        simulate_batch([walk("w", 1.1)], MODEL, [paper_gains()], record="all")
    with pytest.raises(ConfigError, match="viscous_friction"):
        simulate(walk("w", 1.1), nominal_motor_model(viscous_friction=0.0), paper_gains())


@pytest.mark.parametrize("gains", [paper_gains(), pid()], ids=["proposed", "pid"])
def test_walking_start_is_steady_following(gains: GainSet) -> None:
    # A user who walks at 0.6 m/s from the first sample: with start="walking" the loop begins
    # in steady following, so the error stays at rounding level; from rest it grows to cm.
    t = np.arange(0.0, 1.5, 1 / RATE_HZ)
    trajectory = HumanTrajectory("midwalk", t, 0.6 * t, 0 * t, 0 * t, RATE_HZ, 0.0)
    model = nominal_motor_model(coulomb_friction=0.0)
    options = {"ideal_sensors": True, "delay_samples": 1}
    moving = simulate(trajectory, model, gains, start="walking", **options)  # type: ignore[arg-type]
    resting = simulate(trajectory, model, gains, **options)  # type: ignore[arg-type]
    assert np.max(np.abs(moving.error_m)) < 1e-9
    assert np.max(np.abs(resting.error_m)) > 0.01
    np.testing.assert_allclose(moving.wheel_speed_rad_s[0], [0.6 / 0.17] * 2)
    batch = simulate_batch([trajectory], model, [gains], start="walking", record="full", **options)
    assert_same_run(batch.runs[0][0], moving, 1e-9)
    with pytest.raises(ConfigError, match="did you mean 'walking'"):
        simulate(trajectory, model, gains, start="walkin")


def test_pid_baseline_procedure_picks_the_best_admissible_grid_point() -> None:
    from mrba_tune.sim.metrics import run_metrics
    from mrba_tune.tuner.pid_baseline import pid_gain_set, tune_pid_baseline

    trajectories = [walk("a", 1.2), walk("b", 1.0, speed_m_s=0.4, turn_rad_s=0.4, onset_s=0.2)]
    result = tune_pid_baseline(trajectories, MODEL, kp_grid=(2.0, 6.0), ki_grid=(0.0, 5.0))
    assert len(result.candidates) == 4 and result.admissible
    # recompute the objective of every grid point with the per-step loop
    scores = {}
    for kp in (2.0, 6.0):
        for ki in (0.0, 5.0):
            runs = [simulate(t, MODEL, pid_gain_set(kp, ki)) for t in trajectories]
            errors = np.vstack([r.error_m[r.time_s >= r.walking_onset_s] for r in runs])
            scores[(kp, ki)] = float(np.mean(np.sum(errors**2, axis=1))) * 1e4
            assert all(run_metrics(r).voltage_saturation_s == 0.0 for r in runs)
    for candidate in result.candidates:
        assert candidate.mean_square_error_cm2 == pytest.approx(
            scores[(candidate.kp, candidate.ki)]
        )
    best = min(scores, key=scores.__getitem__)
    assert result.gains.pid is not None and result.gains.pid.kp == (best[0], best[0])
    assert result.gains.pid.ki == (best[1], best[1])


def test_pid_baseline_refuses_a_grid_without_a_stable_point() -> None:
    from mrba_tune.errors import NumericalError
    from mrba_tune.tuner.pid_baseline import tune_pid_baseline

    with pytest.raises(NumericalError, match="no grid point is stable"):
        # negative proportional gain: positive feedback, the person leaves the arm's reach
        tune_pid_baseline([walk("a", 2.0)], MODEL, kp_grid=(-5.0,), ki_grid=(0.0,))


def test_simulation_study_round_trip() -> None:
    from mrba_tune.sim.closed_loop import SimulationStudy

    trajectory = walk("w", 1.0)
    study = SimulationStudy(
        "proposed",
        paper_gains(),
        "paper gains",
        (simulate(trajectory, MODEL, paper_gains()),),
        pid(),
        "hand-picked PID",
        (simulate(trajectory, MODEL, pid()),),
        {"note": "none"},
        delay_samples=0,
        start="rest",
    )
    again = SimulationStudy.from_dict(study.to_dict())
    assert again.gains == study.gains and again.comparison_gains == study.comparison_gains
    assert_same_run(again.comparison[0], study.comparison[0], 0.0)
    assert (again.baseline, again.start, again.gains_source) == (
        study.baseline,
        "rest",
        "paper gains",
    )


def test_observer_fed_the_measured_velocity_does_not_wind_up() -> None:
    # The user walks at 2.2 m/s, faster than the base's top speed (about 1.8 m/s): the drives
    # saturate. Fed the computed v, the LESO attributes the missing speed to the user and d_hat
    # winds up to its clamp; fed the applied command (3 m/s, within the controller's limit) it
    # cannot see the drive's voltage limit either and also reaches the clamp; fed the base
    # velocity from the wheel encoders it keeps estimating the user.
    t = np.arange(0.0, 1.0, 1 / RATE_HZ)
    trajectory = HumanTrajectory("fast", t, 2.2 * t, 0 * t, 0 * t, RATE_HZ, 0.0)
    model = nominal_motor_model()
    limits = dataclasses.replace(paper_gains().limits, max_linear_speed_m_s=3.0)
    gains = dataclasses.replace(paper_gains(), limits=limits)
    runs = {
        source: simulate(trajectory, model, gains, start="walking", observer_input=source)
        for source in ("command", "applied", "measured")
    }
    assert runs["measured"].voltage_saturated[50:].all()
    # d_hat winds up to its clamp and is held there. The runtime controller used to stop the
    # base at the clamp (and this test expected that stop); it now degrades (the speed limits
    # halved) and stops only if the clamp persists 0.5 s, but a person walking at 2.2 m/s
    # leaves the arm's reach first: the run still ends, by the simulator's guard.
    for wound_up in (runs["command"], runs["applied"]):
        assert not wound_up.stable and "left the arm's reach" in wound_up.stop_reason
        assert wound_up.d_hat_m_s[:, 0].max() == D_HAT_LIMIT_M_S
        assert wound_up.degraded.sum() > 20
    assert runs["measured"].stable
    np.testing.assert_allclose(runs["measured"].d_hat_m_s[-50:, 0], 2.2, atol=0.1)
    with pytest.raises(ConfigError, match="observer_input"):
        simulate(trajectory, model, gains, observer_input="apply")


def test_applied_observer_input_does_not_wind_up_on_the_controller_limit() -> None:
    # Same walk, the controller's limit (2 m/s) binds before the drive's. Fed the unclipped v the
    # LESO winds up to its clamp; fed the applied (limited) command it stays near the user's
    # speed: it is off only by what the drive fails to deliver of the 2 m/s (about 0.2 m/s).
    t = np.arange(0.0, 1.0, 1 / RATE_HZ)
    trajectory = HumanTrajectory("fast", t, 2.2 * t, 0 * t, 0 * t, RATE_HZ, 0.0)
    model = nominal_motor_model()
    command = simulate(trajectory, model, paper_gains(), start="walking")
    applied = simulate(trajectory, model, paper_gains(observer_input="applied"), start="walking")
    # (the wound-up run degrades at the clamp, then loses the person: it used to stop there)
    assert not command.stable and "left the arm's reach" in command.stop_reason
    assert command.d_hat_m_s[:, 0].max() == D_HAT_LIMIT_M_S and command.degraded.any()
    assert applied.stable and abs(applied.d_hat_m_s[-1, 0] - 2.2) < 0.2
    assert applied.command_clipped[50:].all()


def test_pid_baseline_saturation_budget_boundary() -> None:
    from mrba_tune.tuner.pid_baseline import BaselineCandidate

    at_budget = BaselineCandidate(4.0, 2.0, 1.0, True, saturation_s=1.0, clipped_s=0.0)
    assert at_budget.admissible(simulated_s=10.0, max_saturation_fraction=0.1)
    assert not at_budget.admissible(simulated_s=10.0, max_saturation_fraction=0.099)
    unstable = BaselineCandidate(4.0, 2.0, None, False, saturation_s=0.0, clipped_s=0.0)
    assert not unstable.admissible(simulated_s=10.0, max_saturation_fraction=0.1)
    assert BaselineCandidate.from_dict(at_budget.to_dict()) == at_budget
