"""A person stepping back towards the robot: the runtime controller in the closed loop.

The walk is the shipped ``scenario_backward_37s_seed3.csv`` (stepping in place, then backward
steps at up to 0.24 m/s, straight walking, backward steps at up to 0.33 m/s, always facing
forward). The closed loop is simulated on the default robot, and the pose readings it fed the
controller are replayed into a fresh runtime :class:`Controller`, which must give the same
commands and stop where the loop stopped. What is asserted about x (the person's distance ahead
of the base): it never falls below the controller's ``min_x_m`` while the base is being driven;
where the run stops, the stop names its reason.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mrba_tune.control.controller import Controller
from mrba_tune.control.gains import GainSet, paper_gains
from mrba_tune.data.trajectories import HumanTrajectory, load_trajectory
from mrba_tune.plant.robot import nominal_motor_model
from mrba_tune.sim.closed_loop import SimulationResult, simulate

WALK = (
    Path(__file__).resolve().parents[1]
    / "datasets"
    / "walking"
    / "generated"
    / "scenario_backward_37s_seed3.csv"
)
MODEL = nominal_motor_model()
RATE_HZ = 200.0
#: The two backward-stepping parts of the walk [s] (PROVENANCE.md).
BACKWARD_PARTS_S = ((10.0, 19.0), (28.0, 37.0))


@pytest.fixture(scope="module")
def walk() -> HumanTrajectory:
    return load_trajectory(WALK, sample_rate_hz=RATE_HZ)


def first_backward_part(walk: HumanTrajectory) -> HumanTrajectory:
    """9-19 s of the walk, restarted at 0: one second stepping in place, then backward steps."""
    keep = (walk.time_s >= 9.0 - 1e-9) & (walk.time_s <= 19.0 + 1e-9)
    t = walk.time_s[keep] - 9.0
    x, y, heading = walk.x_m[keep], walk.y_m[keep], walk.heading_rad[keep]
    return HumanTrajectory("backward", t, x, y, heading, RATE_HZ, 0.0)


def limited(max_linear_speed_m_s: float, min_x_m: float) -> GainSet:
    gains = paper_gains(observer_input="applied")
    limits = dataclasses.replace(
        gains.limits, max_linear_speed_m_s=max_linear_speed_m_s, min_x_m=min_x_m
    )
    return dataclasses.replace(gains, limits=limits)


def replay(result: SimulationResult, gains: GainSet) -> tuple[Controller, np.ndarray]:
    """Feed the loop's pose readings to a fresh runtime controller; its commands, one a row."""
    controller = Controller.from_gains(gains)
    pose = result.measured_pose
    controller.initialise(float(pose[0, 0]), float(pose[0, 1]))
    commands = [
        controller.step_pose(float(x), float(y), base_velocity=velocity.tolist())
        for (x, y, _), velocity in zip(pose, result.robot_velocity, strict=True)
    ]
    return controller, np.array(commands)


def test_the_base_backs_away_from_a_person_stepping_back_and_keeps_its_distance(walk):
    gains = paper_gains(observer_input="applied")
    result = simulate(walk, MODEL, gains)
    assert result.stable and result.stop_reason == ""
    assert result.samples == walk.time_s.size  # the whole walk, no stop
    x = result.relative_pose[:, 0]
    for start_s, end_s in BACKWARD_PARTS_S:
        part = (result.time_s >= start_s) & (result.time_s < end_s)
        # The person steps towards the base: x dips below the 0.5 m set-point, by < 1 cm.
        assert 0.49 < np.min(x[part]) < gains.setpoint_x_m
    assert np.min(x) > 0.49 > gains.limits.min_x_m
    # ... because the base reverses, as fast as the person steps back (0.33 m/s at most).
    person = walk.velocity_m_s()
    person_forward = (
        np.cos(walk.heading_rad) * person[:, 0] + np.sin(walk.heading_rad) * person[:, 1]
    )
    assert np.min(person_forward) == pytest.approx(-0.331, abs=2e-3)
    assert -0.45 < np.min(result.robot_velocity[:, 0]) < -0.3
    # The runtime controller, fed the same readings, sends the same commands and never stops.
    controller, commands = replay(result, gains)
    assert not controller.stopped
    np.testing.assert_allclose(commands, result.command, rtol=0, atol=1e-12)


def test_a_base_too_slow_to_back_away_stops_at_min_x_and_says_so(walk):
    """Base limited to 0.1 m/s, min_x_m 0.35 m: the controller stops at x = 0.35 m, and the stop
    is a controlled one (the retreat ramps down at the deceleration limit, never reversing)."""
    gains = limited(max_linear_speed_m_s=0.1, min_x_m=0.35)
    result = simulate(first_backward_part(walk), MODEL, gains, engine="reference")
    assert not result.stable
    assert "min_x_m = 0.35 m" in result.stop_reason
    began = result.stop_began_s
    assert began == pytest.approx(2.445)
    driven = result.time_s < began - 1e-9
    measured_x = result.measured_pose[:, 0]
    # Every sample the base was driven on is at or beyond min_x_m.
    assert np.all(measured_x[driven] >= 0.35)
    # The base was backing away at its limit when the stop began; from then the command ramps
    # towards rest by at most max_linear_deceleration_m_s2 h a sample and never changes sign.
    v = result.command[~driven, 0]
    assert result.command[driven][-1, 0] == pytest.approx(-0.1)
    step = gains.limits.max_linear_deceleration_m_s2 / RATE_HZ
    assert np.all(v <= 0.0) and np.all(np.diff(np.abs(v)) <= 1e-12)
    assert np.all(np.abs(np.diff(v)) <= step + 1e-12)
    # The runtime controller agrees sample for sample.
    controller, commands = replay(result, gains)
    np.testing.assert_allclose(commands, result.command, rtol=0, atol=1e-12)
    assert controller.last_stop_reason is not None
    assert controller.last_stop_reason.kind == "below_min_x"
    assert "below min_x_m = 0.35 m" in controller.last_stop_reason.message


def test_a_person_closer_than_min_x_only_ever_meets_a_stopping_base(walk):
    """Base limited to 0.05 m/s: the arm runs out of workspace first, and the base stops.

    The runtime controller stops at t = 5.955 s ('out_of_workspace'); the person keeps stepping
    back and is closer than ``min_x_m`` = 0.15 m only after the stop began, towards a base whose
    command ramps to rest and then stands still.
    """
    gains = limited(max_linear_speed_m_s=0.05, min_x_m=0.15)
    result = simulate(first_backward_part(walk), MODEL, gains)
    assert not result.stable
    controller, commands = replay(result, gains)
    np.testing.assert_allclose(commands, result.command, rtol=0, atol=1e-12)
    reason = controller.last_stop_reason
    assert reason is not None and reason.kind == "out_of_workspace"
    assert "outside the arm's workspace" in reason.message
    assert result.time_s[reason.sample] == pytest.approx(5.955)
    stopped = np.arange(result.samples) >= reason.sample
    # While driven, the person was never closer than min_x_m (read or true) ...
    assert np.min(result.relative_pose[~stopped, 0]) > gains.limits.min_x_m
    assert np.min(result.measured_pose[~stopped, 0]) > gains.limits.min_x_m
    # ... and from the stop on the command only ramps towards rest (never away from it).
    magnitude = np.abs(result.command[stopped])
    assert np.all(np.diff(magnitude, axis=0) <= 1e-12)
    closer = result.relative_pose[:, 0] < gains.limits.min_x_m
    assert np.all(stopped[closer])
