"""The CasADi loop against the exact simulator (ideal sensors, no Coulomb friction; each drive
kind, observer input and delay, with and without the limits binding) and against finite
differences of the exact simulator's objective."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from mrba_tune.control.controller import D_HAT_LIMIT_M_S
from mrba_tune.control.gains import (
    OBSERVER_INPUTS,
    ControllerLimits,
    GainSet,
    PidGains,
    paper_gains,
)
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.errors import ConfigError
from mrba_tune.ident.motor_model import ChannelModel, MotorModel, Parameter
from mrba_tune.plant.arm import ArmGeometry
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim.casadi_loop import (
    OUTPUT_INDEX,
    LoopPlant,
    Smoothing,
    build_rollout,
    initial_state,
    pad_trajectories,
    rollout_numeric,
    smooth_clip,
)
from mrba_tune.sim.closed_loop import simulate, simulate_batch
from mrba_tune.tuner.tuning import (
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


def loop_for(
    model: MotorModel,
    robot: RobotConfig,
    gains: GainSet,
    controller: str = "proposed",
    config: TuningConfig | None = None,
    arm: ArmGeometry | None = None,
) -> LoopPlant:
    """The tuner's smooth loop on the one plant of (model, robot, arm)."""
    plant = Plant.build(model, robot, arm, substeps=(config or TuningConfig()).substeps)
    return loop_plant(plant, gains, controller, config or TuningConfig())


# Smoothing widths far below every number of the loop: the smooth substitutes then equal the
# exact operations except within ~1e-7 (relative) of a limit, see test_rollout_equals_...
SHARP = Smoothing(saturation_width=1e-7, coulomb_speed_rad_s=1e-7, min_x_width_m=1e-7)


def _compare(
    robot: RobotConfig, gains: GainSet, controller: str, theta: np.ndarray, walk: HumanTrajectory
) -> tuple[np.ndarray, object]:
    model = reference_model()
    config = TuningConfig(smoothing=SHARP)
    loop = loop_for(model, robot, gains, controller, config)
    run = simulate_batch([walk], model, [gains], robot, ideal_sensors=True, record="full")
    return rollout_numeric(loop, theta, pose(walk)), run.runs[0][0]


@pytest.mark.parametrize("drive", ["ideal", "default", "pi-200hz"])
@pytest.mark.parametrize("delay_samples", [0, 2])
@pytest.mark.parametrize("observer_input", OBSERVER_INPUTS)
@pytest.mark.parametrize("limits_bind", [False, True])
def test_rollout_equals_exact_simulator_with_ideal_sensors(
    drive: str, delay_samples: int, observer_input: str, limits_bind: bool
) -> None:
    """The CasADi loop against closed_loop.simulate_batch (ideal sensors, no Coulomb friction).

    Without limits binding both compute the same arithmetic in another order: agreement to
    round-off (1e-12 m over a 2.5 s walk, measured <= 3e-15). With the speed limits binding (over
    half of the samples; a fifth when the LESO fed the unclipped command winds up and the exact run
    stops at the d_hat clamp, compared up to there) and (speed-loop drives) the 7 V battery
    saturating 16-22 % of the time, the smooth substitutes differ from clip/min by at most
    ln(2) * 1e-7 of a limit, and only within 1e-7 of it: a command error <= 3e-8 m/s for one
    sample, i.e. < 1e-9 m of position; measured <= 2e-15.
    """
    gains = dataclasses.replace(
        paper_gains(observer_input=observer_input), q=(50.0, 50.0), beta=(0.3, 10.0, 0.3, 10.0)
    )
    robot = RobotConfig(delay_samples=delay_samples, drive=DRIVE_PRESETS[drive])
    if limits_bind:
        gains = dataclasses.replace(
            gains, limits=ControllerLimits(max_linear_speed_m_s=0.45, max_angular_speed_rad_s=0.3)
        )
        robot = dataclasses.replace(robot, battery_voltage_V=7.0)
    out, run = _compare(robot, gains, "proposed", np.array([*gains.k, *gains.beta]), gentle_walk())
    n = _before_degraded(run)
    if observer_input == "command" and limits_bind:
        # the LESO fed the unclipped command winds up to the d_hat clamp. The exact run used to
        # stop there; it now degrades (limits halved), which the smooth loop does not model
        # (casadi_loop's docstring): compared up to the first degraded sample, where it stopped.
        assert run.degraded.any() and n > 250
    else:
        assert run.stable and not run.degraded.any()
    out = out[:n]
    clipped = float(np.mean(run.command_clipped[:n]))
    saturated = float(np.mean(np.any(run.voltage_saturated[:n], axis=1)))
    if limits_bind:
        assert clipped > 0.2 and (drive == "ideal" or saturated > 0.1)
    else:
        assert clipped == 0.0 and saturated == 0.0
    tolerance = 1e-9 if limits_bind else 1e-12
    error = out[:, [OUTPUT_INDEX["error_x_m"], OUTPUT_INDEX["error_y_m"]]]
    assert np.max(np.abs(run.error_m[:n])) > 1e-3  # the walk does excite the loop
    np.testing.assert_allclose(error, run.error_m[:n], rtol=0, atol=tolerance)
    d_hat = out[:, [OUTPUT_INDEX["d_hat_x_m_s"], OUTPUT_INDEX["d_hat_y_m_s"]]]
    np.testing.assert_allclose(d_hat, run.d_hat_m_s[:n], rtol=0, atol=100 * tolerance)
    voltage = out[:, [OUTPUT_INDEX["voltage_left_V"], OUTPUT_INDEX["voltage_right_V"]]]
    np.testing.assert_allclose(voltage, run.voltage_V[:n], rtol=0, atol=1e4 * tolerance)
    command = out[
        :, [OUTPUT_INDEX["linear_speed_command_m_s"], OUTPUT_INDEX["angular_speed_command_rad_s"]]
    ]
    np.testing.assert_allclose(command, run.applied_command[:n], rtol=0, atol=100 * tolerance)


@pytest.mark.parametrize("drive", ["ideal", "default"])
@pytest.mark.parametrize("delay_samples", [0, 1])
def test_pid_rollout_equals_exact_simulator(drive: str, delay_samples: int) -> None:
    gains = dataclasses.replace(
        paper_gains(),
        controller="pid",
        pid=PidGains(kp=(9.0, 7.0), ki=(3.0, 2.0), kd=(0.02, 0.01)),
        limits=ControllerLimits(max_linear_speed_m_s=0.45, max_angular_speed_rad_s=0.3),
    )
    robot = RobotConfig(delay_samples=delay_samples, drive=DRIVE_PRESETS[drive])
    theta = np.array([9.0, 7.0, 3.0, 2.0, 0.02, 0.01])
    out, run = _compare(robot, gains, "pid", theta, gentle_walk())
    assert run.stable and np.mean(run.command_clipped) > 0.3  # the anti-windup is exercised
    error = out[:, [OUTPUT_INDEX["error_x_m"], OUTPUT_INDEX["error_y_m"]]]
    np.testing.assert_allclose(error, run.error_m, rtol=0, atol=1e-9)


def _before_degraded(run: Any) -> int:
    """Samples of an exact run before its degraded mode (d_hat at its clamp) began."""
    degraded = np.flatnonzero(run.degraded)
    return int(degraded[0]) if degraded.size else run.samples


def test_d_hat_clamp_matches_the_exact_controller() -> None:
    """The LESO fed the unclipped command winds up against a 3 V battery until d_hat reaches its
    clamp: the exact run degrades there (it used to stop there; both hold d_hat at the clamp,
    only the exact controller then halves its limits); the smooth loop agrees up to that
    sample and its next d_hat is held at the clamp, as the exact one's is."""
    gains = paper_gains(observer_input="command")
    robot = RobotConfig(drive=DRIVE_PRESETS["default"], battery_voltage_V=3.0)
    out, run = _compare(robot, gains, "proposed", np.array([*gains.k, *gains.beta]), gentle_walk())
    n = _before_degraded(run)
    assert run.degraded.any() and n < len(gentle_walk().x_m)
    d_hat = out[:, [OUTPUT_INDEX["d_hat_x_m_s"], OUTPUT_INDEX["d_hat_y_m_s"]]]
    np.testing.assert_allclose(d_hat[:n], run.d_hat_m_s[:n], rtol=0, atol=1e-6)
    assert np.max(np.abs(run.d_hat_m_s[:n])) < D_HAT_LIMIT_M_S
    assert np.max(np.abs(run.d_hat_m_s[n])) == D_HAT_LIMIT_M_S
    assert np.max(np.abs(d_hat[n])) == pytest.approx(D_HAT_LIMIT_M_S, abs=1e-6)
    assert np.max(np.abs(d_hat)) <= D_HAT_LIMIT_M_S  # held there for the rest of the walk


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
    plant = loop_for(model, robot, base, "proposed", config)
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
    plant = loop_for(model, RobotConfig(), base, "proposed", config)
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
    plant = loop_for(reference_model(), RobotConfig(), paper_gains(0.55, 0.05))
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
    plant = loop_for(model, robot, gains)
    run = simulate(trajectory, model, gains, robot, ideal_sensors=True)
    out = rollout_numeric(plant, np.array([*gains.k, *gains.beta]), pose(trajectory))
    error = out[:, [OUTPUT_INDEX["error_x_m"], OUTPUT_INDEX["error_y_m"]]]
    # the smooth substitute differs near zero wheel speed only: sub-millimetre differences
    assert np.max(np.abs(error - run.error_m)) < 1e-3


def test_build_rollout_shapes() -> None:
    plant = loop_for(reference_model(), RobotConfig(), paper_gains())
    rollout = build_rollout(plant, 7)
    out = rollout(np.zeros(plant.state_size) + 0.5, np.zeros((3, 7)), np.ones(6))
    assert out.shape == (len(OUTPUT_INDEX), 7)


@pytest.mark.parametrize("field_name", ["saturation_width", "coulomb_speed_rad_s", "min_x_width_m"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_smoothing_widths_must_be_positive(field_name: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field_name):
        Smoothing(**{field_name: value})


def test_plant_rejects_unknown_controller_and_observer_form() -> None:
    plant = loop_for(reference_model(), RobotConfig(), paper_gains())
    with pytest.raises(ConfigError, match="controller"):
        plant.replace(controller="lqg")
    with pytest.raises(ConfigError, match="observer form"):
        plant.replace(observer_form="hybrid")
    with pytest.raises(ConfigError, match="empty"):
        pad_trajectories(plant, [], [], [])
