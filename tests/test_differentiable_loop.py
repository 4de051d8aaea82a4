"""The CasADi loop against the exact simulator (ideal sensors, no Coulomb friction, no saturation)
and against finite differences of the exact simulator's objective."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mrba_tune.closed_loop import simulate, simulate_batch
from mrba_tune.differentiable_loop import (
    OUTPUT_INDEX,
    Smoothing,
    build_rollout,
    initial_state,
    pad_trajectories,
    rollout_numeric,
    smooth_clip,
)
from mrba_tune.errors import ConfigError
from mrba_tune.gains import PidGains, paper_gains
from mrba_tune.motor_model import ChannelModel, MotorModel, Parameter
from mrba_tune.robot import RobotConfig
from mrba_tune.trajectories import HumanTrajectory
from mrba_tune.tuning import (
    TuningConfig,
    build_objective,
    exact_cost_terms,
    loop_plant,
    variable_map,
)

RATE_HZ = 200.0


def reference_model(coulomb_friction: float = 0.0) -> MotorModel:
    """A 24 V wheelchair wheel: top speed ~1.8 m/s at r = 0.17 m, time constant 0.25 s."""

    def channel() -> ChannelModel:
        return ChannelModel(
            {
                "inertia": Parameter(1.5, unit="kg m^2"),
                "input_gain": Parameter(2.8, unit="N m/V"),
                "viscous_friction": Parameter(6.0, unit="N m s/rad"),
                "coulomb_friction": Parameter(coulomb_friction, unit="N m"),
                "torque_offset": Parameter(0.0, unit="N m"),
            }
        )

    return MotorModel("first-order", RATE_HZ, {"left": channel(), "right": channel()})


def gentle_walk(duration_s: float = 2.5, name: str = "gentle") -> HumanTrajectory:
    """Smooth start, forward walking at 0.6 m/s with lateral sway and pelvis yaw (no limit hit)."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    ramp = np.clip(t - 0.5, 0.0, 1.0)
    ramp = ramp * ramp * (3 - 2 * ramp)
    x = np.cumsum(0.6 * ramp) / RATE_HZ
    y = 0.02 * np.sin(2 * np.pi * 0.9 * t) * ramp
    heading = 0.1 * np.sin(np.pi * t)
    return HumanTrajectory(name, t, x, y, heading, RATE_HZ, 0.5)


def pose(trajectory: HumanTrajectory) -> np.ndarray:
    return np.column_stack([trajectory.x_m, trajectory.y_m, trajectory.heading_rad])


@pytest.mark.parametrize("delay_samples", [0, 1])
@pytest.mark.parametrize("controller", ["proposed", "pid"])
def test_rollout_equals_exact_simulator_with_ideal_sensors(
    controller: str, delay_samples: int
) -> None:
    model = reference_model()
    robot = RobotConfig(delay_samples=delay_samples)
    gains = paper_gains()
    if delay_samples:  # the paper's fast observer saturates the drive with a delay
        gains = dataclasses.replace(gains, beta=(0.1, 2.0, 0.1, 2.0))
    if controller == "pid":
        gains = dataclasses.replace(
            gains, controller="pid", pid=PidGains(kp=(9.0, 7.0), ki=(3.0, 2.0), kd=(0.02, 0.01))
        )
        theta = np.array([9.0, 7.0, 3.0, 2.0, 0.02, 0.01])
    else:
        theta = np.array([*gains.k, *gains.beta])
    trajectory = gentle_walk()
    plant = loop_plant(model, robot, gains, controller, TuningConfig())
    run = simulate(trajectory, model, gains, robot, ideal_sensors=True)
    assert run.stable and not np.any(run.voltage_saturated) and not np.any(run.command_clipped)
    out = rollout_numeric(plant, theta, pose(trajectory))
    error = out[:, [OUTPUT_INDEX["error_x_m"], OUTPUT_INDEX["error_y_m"]]]
    voltage = out[:, [OUTPUT_INDEX["voltage_left_V"], OUTPUT_INDEX["voltage_right_V"]]]
    assert np.max(np.abs(run.error_m)) > 1e-4  # the walk does excite the loop
    np.testing.assert_allclose(error, run.error_m, rtol=0, atol=1e-12)
    np.testing.assert_allclose(voltage, run.voltage_V, rtol=0, atol=1e-9)
    command = out[
        :, [OUTPUT_INDEX["linear_speed_command_m_s"], OUTPUT_INDEX["angular_speed_command_rad_s"]]
    ]
    np.testing.assert_allclose(command, run.applied_command, rtol=0, atol=1e-11)


def _exact_objectives(zs, vmap, model, robot, base, trajectories, config, plant) -> np.ndarray:
    """Mean objective of each scaled point in ``zs`` on the exact (batched) simulator."""
    gain_sets = [vmap.gain_set(vmap.natural(z), base, {}) for z in zs]
    batch = simulate_batch(trajectories, model, gain_sets, robot, ideal_sensors=True)
    values = []
    for runs in batch.runs:
        total = 0.0
        for trajectory, run in zip(trajectories, runs, strict=True):
            terms, stable = exact_cost_terms(run, trajectory.walking_onset_s, plant)
            assert stable and not np.any(run.voltage_saturated)
            total += (
                config.tracking_weight * terms["tracking_cm2"]
                + config.effort_weight * terms["effort"]
                + config.jerk_weight * terms["jerk"]
            )
        values.append(total / len(trajectories))
    return np.array(values)


@pytest.mark.parametrize(
    "natural",
    [
        {
            "k_x": 14.1421,
            "k_y": 14.1421,
            "observer_bandwidth_x_rad_s": 60.0,
            "observer_bandwidth_y_rad_s": 60.0,
        },
        {
            "k_x": 6.0,
            "k_y": 20.0,
            "observer_bandwidth_x_rad_s": 25.0,
            "observer_bandwidth_y_rad_s": 90.0,
        },
        {
            "k_x": 25.0,
            "k_y": 8.0,
            "observer_bandwidth_x_rad_s": 110.0,
            "observer_bandwidth_y_rad_s": 15.0,
        },
    ],
)
def test_objective_and_gradient_match_exact_simulator_and_finite_differences(
    natural: dict[str, float],
) -> None:
    model = reference_model()
    robot = RobotConfig()
    base = paper_gains()
    config = TuningConfig(jerk_weight=1e-5)
    plant = loop_plant(model, robot, base, "proposed", config)
    trajectories = [gentle_walk(1.5, "a"), gentle_walk(1.8, "b")]
    padded = pad_trajectories(plant, ["a", "b"], [pose(t) for t in trajectories], [100, 100])
    vmap = variable_map(config, "proposed", base)
    objective = build_objective(vmap, plant, config, padded)
    z = vmap.scaled(natural)
    value, gradient = (np.asarray(v).ravel() for v in objective.mean_cost_gradient(z))
    step = 1e-5
    shifted = [z] + [
        z + sign * step * np.eye(vmap.size)[i] for i in range(vmap.size) for sign in (1, -1)
    ]
    exact = _exact_objectives(shifted, vmap, model, robot, base, trajectories, config, plant)
    assert value[0] == pytest.approx(exact[0], rel=1e-9)
    for i in range(vmap.size):
        central = (exact[1 + 2 * i] - exact[2 + 2 * i]) / (2 * step)
        scale = max(abs(central), 1e-3 * np.max(np.abs(gradient)))
        assert abs(gradient[i] - central) / scale < 1e-4, (i, gradient[i], central)


def test_padding_and_mask_make_a_short_trajectory_count_only_its_own_steps() -> None:
    model = reference_model()
    base = paper_gains()
    config = TuningConfig()
    plant = loop_plant(model, RobotConfig(), base, "proposed", config)
    # same length bucket (within 25 %), so the short one is padded and masked
    short, long = gentle_walk(2.1, "short"), gentle_walk(2.5, "long")
    vmap = variable_map(config, "proposed", base)
    z = vmap.scaled(vmap.fixed)
    alone = build_objective(
        vmap, plant, config, pad_trajectories(plant, ["s"], [pose(short)], [100])
    )
    both = build_objective(
        vmap,
        plant,
        config,
        pad_trajectories(plant, ["s", "l"], [pose(short), pose(long)], [100, 100]),
    )
    cost_alone = float(np.asarray(alone.cost(z)).ravel()[0])
    cost_padded = float(np.asarray(both.cost(z)).ravel()[0])
    assert cost_padded == pytest.approx(cost_alone, rel=1e-12)


def test_initial_state_puts_the_human_at_the_setpoint() -> None:
    plant = loop_plant(
        reference_model(), RobotConfig(), paper_gains(0.55, 0.05), "proposed", TuningConfig()
    )
    human = np.array([1.0, -2.0, 0.7])
    state = initial_state(plant, human)
    c, s = math.cos(state[2]), math.sin(state[2])
    dx, dy = human[0] - state[0], human[1] - state[1]
    assert c * dx + s * dy == pytest.approx(0.55)
    assert -s * dx + c * dy == pytest.approx(0.05)
    assert state[2] == pytest.approx(0.7)


def test_smooth_clip_is_identity_inside_and_saturates_outside() -> None:
    import casadi as ca

    u = ca.SX.sym("u")
    f = ca.Function("f", [u], [smooth_clip(u, 24.0, 0.24)])
    assert float(f(20.0)) == pytest.approx(20.0, abs=1e-6)
    assert float(f(-21.0)) == pytest.approx(-21.0, abs=1e-4)
    assert float(f(100.0)) == pytest.approx(24.0, abs=1e-9)
    assert float(f(-100.0)) == pytest.approx(-24.0, abs=1e-9)


def test_coulomb_smoothing_stays_close_to_the_exact_sticking_model() -> None:
    model = reference_model(coulomb_friction=1.0)
    robot = RobotConfig()
    gains = paper_gains()
    trajectory = gentle_walk()
    plant = loop_plant(model, robot, gains, "proposed", TuningConfig())
    run = simulate(trajectory, model, gains, robot, ideal_sensors=True)
    out = rollout_numeric(plant, np.array([*gains.k, *gains.beta]), pose(trajectory))
    error = out[:, [OUTPUT_INDEX["error_x_m"], OUTPUT_INDEX["error_y_m"]]]
    # the smooth substitute differs near zero wheel speed only: sub-millimetre differences
    assert np.max(np.abs(error - run.error_m)) < 1e-3


def test_build_rollout_shapes() -> None:
    plant = loop_plant(reference_model(), RobotConfig(), paper_gains(), "proposed", TuningConfig())
    rollout = build_rollout(plant, 7)
    out = rollout(np.zeros(plant.state_size) + 0.5, np.zeros((3, 7)), np.ones(6))
    assert out.shape == (len(OUTPUT_INDEX), 7)


@pytest.mark.parametrize("field_name", ["saturation_width", "coulomb_speed_rad_s", "min_x_width_m"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_smoothing_widths_must_be_positive(field_name: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field_name):
        Smoothing(**{field_name: value})


def test_plant_rejects_unknown_controller_and_observer_form() -> None:
    plant = loop_plant(reference_model(), RobotConfig(), paper_gains(), "proposed", TuningConfig())
    with pytest.raises(ConfigError, match="controller"):
        plant.replace(controller="lqg")
    with pytest.raises(ConfigError, match="observer form"):
        plant.replace(observer_form="hybrid")
    with pytest.raises(ConfigError, match="empty"):
        pad_trajectories(plant, [], [], [])
