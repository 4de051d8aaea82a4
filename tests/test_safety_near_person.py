"""Safety near the person: the protected distance, the controlled stop, the degraded mode.

Known truth: the filter's definition (v_r x <= 0 inside the protected distance, the law's
command unchanged outside it), the ramp's (each of v_r, w_r falls by a_max h a sample, never
changes sign, rest after ceil(|u_0| / (a_max h)) samples), the degraded mode's (d_hat held at
+-D_HAT_LIMIT_M_S, the limits halved, the stop after CLAMP_PERSISTENCE_S and not a sample
before), and the runtime Controller for the simulators (the same stop at the same sample, the
same commands).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.control.controller import (
    CLAMP_PERSISTENCE_S,
    D_HAT_LIMIT_M_S,
    DEGRADED_SPEED_FACTOR,
    Controller,
    ControllerParameters,
    controller_step,
    initial_state,
    limit_command,
    linearising_command,
    protect_distance,
    stop_ramp,
)
from mrba_tune.control.gains import GainSet, paper_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.sim.closed_loop import SERIES, SimulationResult, simulate, simulate_batch
from mrba_tune.sim.metrics import run_metrics

RATE_HZ = 200.0
H = 1.0 / RATE_HZ
MODEL = nominal_motor_model()
IDEAL_DRIVE = RobotConfig(drive=DRIVE_PRESETS["ideal"])


def with_limits(gains: GainSet, **limits: float) -> GainSet:
    return dataclasses.replace(gains, limits=dataclasses.replace(gains.limits, **limits))


# --------------------------------------------------------------------------------------------
# The protected distance
# --------------------------------------------------------------------------------------------


def test_the_protected_distance_defaults_from_the_set_point() -> None:
    # The set-point distance |(0.5, 0)| = 0.5 m less 0.1 m (gains.default_min_distance).
    assert paper_gains().limits.min_distance_m == pytest.approx(0.4)
    parameters = ControllerParameters.from_gains([paper_gains()])
    assert parameters.min_distance_m is not None
    assert parameters.min_distance_m[0] == pytest.approx(0.4)


def test_the_issue_s_pose_closes_unfiltered_and_not_filtered() -> None:
    # Hand computation at (0.30, 0.30) m with d_hat = 0, K = sqrt(200) = 14.142 1/s:
    # v = -K e = (2.8284, -4.2426) m/s; u = M^-1 v = (-v_x - (y/x) v_y, -v_y / x)
    # = (-2.8284 + 4.2426, 14.142) = (1.4142 m/s, 14.142 rad/s): closing at v_r x / |p| > 0.
    gains = with_limits(paper_gains(), min_distance_m=0.45)
    parameters = ControllerParameters.from_gains([gains])
    pose = np.array([[0.30, 0.30]])
    raw = linearising_command(
        -parameters.k * (pose - parameters.setpoint_m), pose[:, 0], pose[:, 1]
    )
    np.testing.assert_allclose(raw[0], [math.sqrt(2.0), 10 * math.sqrt(2.0)], rtol=1e-12)
    output = controller_step(initial_state(pose, parameters), pose, parameters)
    # filtered: v_r = 0, w_r = 14.142 scaled into w_max = 3 rad/s (one factor for both)
    np.testing.assert_allclose(output.command[0], [0.0, 3.0], atol=1e-12)
    assert output.protected is not None and bool(output.protected[0])
    # the same pose outside a smaller protected distance (0.40 m < |p| = 0.424 m) is not touched
    outside = ControllerParameters.from_gains([with_limits(paper_gains(), min_distance_m=0.40)])
    free = controller_step(initial_state(pose, outside), pose, outside)
    expected, _ = limit_command(raw, outside.max_linear_speed_m_s, outside.max_angular_speed_rad_s)
    np.testing.assert_allclose(free.command, expected, rtol=1e-12)
    assert free.protected is not None and not bool(free.protected[0])
    assert free.command[0, 0] > 0.2  # the law closes there: the filter is what stops it


POSES = st.tuples(st.floats(0.15, 0.9), st.floats(-0.6, 0.6))
D_HATS = st.tuples(
    st.floats(-D_HAT_LIMIT_M_S, D_HAT_LIMIT_M_S), st.floats(-D_HAT_LIMIT_M_S, D_HAT_LIMIT_M_S)
)
LIMITS = st.fixed_dictionaries(
    {
        "max_linear_speed_m_s": st.floats(0.1, 2.0),
        "max_angular_speed_rad_s": st.floats(0.1, 3.0),
        "min_distance_m": st.floats(0.35, 0.49),
    }
)


@settings(max_examples=300, deadline=None)
@given(
    pose=POSES, d_hat=D_HATS, limits=LIMITS, observer_input=st.sampled_from(["command", "applied"])
)
def test_controller_step_never_closes_inside_the_protected_distance(
    pose: tuple[float, float],
    d_hat: tuple[float, float],
    limits: dict[str, float],
    observer_input: str,
) -> None:
    gains = with_limits(paper_gains(observer_input=observer_input), **limits)
    parameters = ControllerParameters.from_gains([gains])
    measured = np.array([pose])
    state = initial_state(measured, parameters, d_hat=np.array([d_hat]))
    output = controller_step(state, measured, parameters)
    x_m, y_m = pose
    # what the law asks before the filter and the limits (the known truth outside)
    raw = linearising_command(
        -parameters.k * (measured - parameters.setpoint_m) - np.array([d_hat]),
        measured[:, 0],
        measured[:, 1],
    )
    filtered, acted = protect_distance(raw, measured, parameters.min_distance_m)
    expected, _ = limit_command(
        filtered, parameters.max_linear_speed_m_s, parameters.max_angular_speed_rad_s
    )
    np.testing.assert_allclose(output.command, expected, rtol=1e-12, atol=1e-15)
    inside = math.hypot(x_m, y_m) < limits["min_distance_m"]
    if inside:
        assert output.command[0, 0] * x_m <= 0.0
        assert bool(acted[0]) == (raw[0, 0] > 0.0)
    else:
        np.testing.assert_array_equal(filtered, raw)  # outside: the law's command untouched
        assert not bool(acted[0])


@settings(max_examples=200, deadline=None)
@given(pose=POSES, d_hat=D_HATS, limits=LIMITS)
def test_the_runtime_controller_never_closes_inside_the_protected_distance(
    pose: tuple[float, float], d_hat: tuple[float, float], limits: dict[str, float]
) -> None:
    controller = Controller(with_limits(paper_gains(), **limits))
    controller.initialise(pose[0], pose[1], d_hat)
    v_r, w_r = controller.step_pose(pose[0], pose[1], t_s=0.0)
    if math.hypot(*pose) < limits["min_distance_m"]:
        assert v_r * pose[0] <= 0.0
    assert abs(v_r) <= limits["max_linear_speed_m_s"] * (1 + 1e-12)
    assert abs(w_r) <= limits["max_angular_speed_rad_s"] * (1 + 1e-12)


# --------------------------------------------------------------------------------------------
# The controlled stop
# --------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    command=st.tuples(st.floats(-2.0, 2.0), st.floats(-3.0, 3.0)),
    deceleration=st.tuples(st.floats(0.5, 3.0), st.floats(1.0, 6.0)),
)
def test_the_stop_ramp_is_bounded_monotone_and_reaches_rest_in_time(
    command: tuple[float, float], deceleration: tuple[float, float]
) -> None:
    gains = with_limits(
        paper_gains(),
        max_linear_deceleration_m_s2=deceleration[0],
        max_angular_deceleration_rad_s2=deceleration[1],
    )
    controller = Controller(gains)
    controller.initialise(0.5, 0.0, command=command)  # the base is executing `command`
    limit = np.array(deceleration) * H
    previous = np.array(command)
    sent = []
    needed = float(np.max(np.abs(command) / np.array(deceleration)))
    for k in range(math.ceil(needed / H) + 20):
        # a non-finite reading at sample 0 latches the stop; later samples are good readings
        reading = (math.nan, 0.0) if k == 0 else (0.5, 0.0)
        now = np.array(controller.step_pose(*reading, t_s=k * H))
        sent.append(now)
        assert np.all(np.abs(now) <= np.abs(previous) + 1e-15)  # never grows
        # falls by exactly a_max h a sample until rest (float rounding aside)
        np.testing.assert_allclose(
            np.abs(previous) - np.abs(now), np.minimum(limit, np.abs(previous)), atol=1e-12
        )
        assert np.all(now * np.array(command) >= 0.0)  # never changes sign
        previous = now
    reason = controller.last_stop_reason
    assert reason is not None and reason.kind == "non_finite" and reason.sample == 0
    assert reason.at_rest and reason.rest_sample is not None
    rest = reason.rest_sample
    assert np.all(np.array(sent[rest:]) == 0.0) and (rest == 0 or np.any(sent[rest - 1] != 0.0))
    # at rest within |u_0| / a_max + h, and not earlier than the deceleration allows
    assert rest * H <= needed + H + 1e-12
    assert rest * H >= needed - H - 1e-12
    assert reason.rest_t_s == pytest.approx(rest * H)


def test_a_stop_while_following_ramps_instead_of_stepping() -> None:
    # Following at 1 m/s (at the set-point, d_hat = 1 m/s: v_r = d_hat_x = 1 m/s): the issue's
    # step to zero becomes 1 m/s^2 x 5 ms = 5 mm/s less a sample, at rest after 200 samples.
    controller = Controller(paper_gains())
    controller.initialise(0.5, 0.0, d_hat_m_s=(1.0, 0.0), command=(1.0, 0.0))
    assert controller.step_pose(0.5, 0.0, t_s=0.0) == pytest.approx((1.0, 0.0), abs=1e-12)
    commands = [controller.step_pose(0.5, 0.0, t_s=0.0)]  # the same timestamp: stalled
    commands += [controller.step_pose(0.5, 0.0, t_s=0.001 * k) for k in range(1, 300)]
    v = np.array([c[0] for c in commands])
    np.testing.assert_allclose(v[:10], 1.0 - 0.005 * np.arange(1, 11), atol=1e-12)
    reason = controller.last_stop_reason
    assert reason is not None and reason.kind == "stalled" and reason.sample == 1
    assert reason.rest_sample == 1 + 199 and reason.rest_t_s == pytest.approx(0.199)
    assert np.all(v[199:] == 0.0) and v[198] > 0
    controller.reset()
    assert not controller.stopped and controller.step_pose(0.5, 0.0) == (0.0, 0.0)


def test_stop_ramp_function() -> None:
    command = np.array([[1.0, -0.004], [-0.002, 0.0]])
    out = stop_ramp(command, np.array([[1.0, 2.0], [1.0, 2.0]]), H)
    np.testing.assert_allclose(out, [[0.995, 0.0], [0.0, 0.0]], atol=1e-15)
    assert np.all(np.sign(out) * np.sign(command) >= 0)


# --------------------------------------------------------------------------------------------
# The degraded mode
# --------------------------------------------------------------------------------------------

PERSISTENCE = math.ceil(CLAMP_PERSISTENCE_S * RATE_HZ)  # 100 samples at 200 Hz


def wound_up_readings(k: int) -> tuple[float, float]:
    # 25 cm behind the set-point and (nearly) still: the 'command' LESO believes the base
    # closes at K e = 3.5 m/s and attributes it to the person, beyond the 3 m/s clamp; the
    # reading alternates by 0.1 mm so it is never a frozen sensor.
    return 0.75 + 1e-4 * (k % 2), 0.0


def test_the_degraded_mode_holds_d_hat_halves_the_limits_and_stops_after_the_persistence() -> None:
    gains = paper_gains()  # the 'command' input, no anti-windup: it winds up
    controller = Controller(gains)
    assert PERSISTENCE == 100
    commands, d_hats, degraded = [], [], []
    for k in range(PERSISTENCE + 400):
        commands.append(controller.step_pose(*wound_up_readings(k), t_s=k * H))
        if controller.state is not None and not controller.stopped:
            d_hats.append(float(controller.state.d_hat[0, 0]))
            degraded.append(controller.degraded)
    reason = controller.last_stop_reason
    assert reason is not None and reason.kind == "d_hat_clamped"
    first_clamp = next(i for i, d in enumerate(d_hats) if d == D_HAT_LIMIT_M_S)
    # held exactly at the clamp from the first clamped update to the stop
    assert all(d == D_HAT_LIMIT_M_S for d in d_hats[first_clamp:])
    assert max(d_hats) == D_HAT_LIMIT_M_S
    # the stop comes on the 100th consecutive clamped sample, not one earlier
    assert reason.sample == first_clamp + PERSISTENCE - 1
    v = np.array([c[0] for c in commands])
    limit = gains.limits.max_linear_speed_m_s
    assert np.all(v[: first_clamp + 1] == pytest.approx(limit))  # full limits before
    degraded_part = v[first_clamp + 1 : reason.sample]
    assert degraded_part.size == PERSISTENCE - 2
    np.testing.assert_allclose(degraded_part, DEGRADED_SPEED_FACTOR * limit, rtol=1e-12)
    # then the controlled stop from 1 m/s at 1 m/s^2: 200 samples
    assert reason.rest_sample == reason.sample + 199
    np.testing.assert_allclose(v[reason.sample : reason.sample + 3], [0.995, 0.99, 0.985])


def test_leaving_the_clamp_restores_the_limits() -> None:
    controller = Controller(paper_gains())
    for k in range(60):  # into the clamp, well short of the persistence time
        controller.step_pose(*wound_up_readings(k), t_s=k * H)
    assert controller.degraded and not controller.stopped
    # the person at the set-point again: the LESO leaves the clamp
    restored = None
    for k in range(60, 400):
        controller.step_pose(0.5 + 1e-4 * (k % 2), 0.0, t_s=k * H)
        if not controller.degraded:
            restored = k
            break
    assert restored is not None and not controller.stopped
    parameters = controller.parameters
    state = controller.state
    assert state is not None and state.clamp_samples is not None
    assert int(state.clamp_samples[0]) == 0
    # the law asking K e = 3.5 m/s (d_hat aside) gets the full 2 m/s limit again, not 1 m/s
    state = dataclasses.replace(state, d_hat=np.zeros((1, 2)))
    output = controller_step(state, np.array([[0.75, 0.0]]), parameters)
    assert output.degraded is not None and not bool(output.degraded[0])
    assert abs(output.command[0, 0]) == pytest.approx(parameters.max_linear_speed_m_s[0])


# --------------------------------------------------------------------------------------------
# The simulators stop where the runtime controller stops
# --------------------------------------------------------------------------------------------


def steady_walk(speed_m_s: float, duration_s: float) -> HumanTrajectory:
    t = np.arange(0.0, duration_s, H)
    x = speed_m_s * t
    return HumanTrajectory("steady", t, x, 0 * t, 0 * t, RATE_HZ, 0.0)


def replay(result: SimulationResult, gains: GainSet) -> tuple[Controller, np.ndarray]:
    """The runtime Controller fed the simulator's measured poses, one sample at a time."""
    controller = Controller(gains)
    commands = []
    for k in range(result.samples):
        x_m, y_m = result.measured_pose[k, :2]
        if k == 0:
            controller.initialise(float(x_m), float(y_m))
        commands.append(controller.step_pose(float(x_m), float(y_m)))
    return controller, np.array(commands)


def test_a_frozen_arm_reading_stops_the_simulator_and_the_controller_at_the_same_sample() -> None:
    # An ideal drive behind a person walking steadily at 0.3 m/s: the base matches the walk,
    # the relative pose settles and the quantised arm reading stops changing while the base is
    # commanded to move: the runtime monitor's frozen-sensor stop (20 samples).
    gains = paper_gains(observer_input="applied")
    walk = steady_walk(0.3, 6.0)
    runs = {
        engine: simulate(walk, MODEL, gains, IDEAL_DRIVE, engine=engine)
        for engine in ("compiled", "reference")
    }
    result = runs["compiled"]
    assert not result.stable and "repeated_reading" in result.stop_reason, result.stop_reason
    controller, commands = replay(result, gains)
    reason = controller.last_stop_reason
    assert reason is not None and reason.kind == "repeated_reading"
    began = result.stop_began_s
    assert began is not None and reason.sample == round(began * RATE_HZ)
    # the run ends when the command is at rest, and it is the runtime's rest sample
    assert reason.rest_sample == result.samples - 1
    np.testing.assert_allclose(result.command, commands, atol=1e-12)
    assert result.at_rest_s == pytest.approx(reason.rest_sample * H)
    np.testing.assert_array_equal(result.stopping, np.arange(result.samples) >= reason.sample)
    # the reference per-step loop (the Controller object in the loop) agrees
    reference = runs["reference"]
    assert reference.stop_reason == result.stop_reason
    np.testing.assert_allclose(reference.robot_pose_world, result.robot_pose_world, atol=1e-12)
    metrics = run_metrics(result)
    assert metrics.stop_began_s == pytest.approx(began)
    assert metrics.at_rest_s == pytest.approx(reason.rest_sample * H)


def backwards_walk() -> HumanTrajectory:
    # The person steps back towards the base at 0.6 m/s and sideways at 0.4 m/s for 0.5 s,
    # then walks on; the base (0.3 m/s, 0.5 rad/s limits) cannot give way fast enough.
    t = np.arange(0.0, 3.0, H)
    knots = [0.0, 0.3, 0.8, 1.3, 1.8, 3.0]
    speed = np.interp(t, knots, [0.0, 0.0, -0.6, -0.6, 0.6, 0.6])
    lateral = np.interp(t, knots, [0.0, 0.0, 0.4, 0.4, 0.0, 0.0])
    x = np.concatenate([[0.0], np.cumsum(speed[:-1]) * H])
    y = np.concatenate([[0.0], np.cumsum(lateral[:-1]) * H])
    return HumanTrajectory("backwards", t, x, y, 0 * t, RATE_HZ, 0.3)


def assert_same(a: SimulationResult, b: SimulationResult) -> None:
    assert (a.stable, a.stop_reason, a.samples) == (b.stable, b.stop_reason, b.samples)
    for name in SERIES:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if x.dtype == bool:
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, atol=1e-8, rtol=0, err_msg=name)
    np.testing.assert_allclose(a.robot_pose_world, b.robot_pose_world, atol=1e-12, rtol=0)


def test_compiled_and_reference_agree_with_the_filter_active() -> None:
    gains = with_limits(
        paper_gains(observer_input="applied"),
        min_distance_m=0.47,
        max_linear_speed_m_s=0.3,
        max_angular_speed_rad_s=0.5,
    )
    walk = backwards_walk()
    compiled = simulate(walk, MODEL, gains, engine="compiled")
    reference = simulate(walk, MODEL, gains, engine="reference")
    assert_same(compiled, reference)
    assert compiled.protected_distance_active.sum() > 5
    # inside the protected distance the base never closes on the person
    x, y = compiled.measured_pose[:, 0], compiled.measured_pose[:, 1]
    inside = np.hypot(x, y) < 0.47
    assert inside.sum() > 5 and np.all(compiled.command[inside, 0] <= 0.0)
    batch = [
        simulate_batch([walk], MODEL, [gains], record="full", engine=engine).runs[0][0]
        for engine in ("compiled", "reference")
    ]
    assert_same(*batch)
    fraction = run_metrics(compiled).protected_distance_fraction
    assert fraction == pytest.approx(compiled.protected_distance_active.mean())
    assert fraction is not None and 0 < fraction < 0.5


def test_compiled_and_reference_agree_through_the_degraded_mode_and_the_ramp() -> None:
    # The 'command' input behind a walker it cannot keep up with (0.6 m/s against a 0.5 m/s
    # speed limit): d_hat winds up to the clamp, the run degrades, then stops after 0.5 s and
    # ramps to rest.
    gains = with_limits(paper_gains(), max_linear_speed_m_s=0.5)
    walk = steady_walk(0.6, 4.0)
    runs = [
        simulate(walk, MODEL, gains, delay_samples=1, engine=engine)
        for engine in ("compiled", "reference")
    ]
    assert_same(*runs)
    result = runs[0]
    assert "d_hat reached its clamp" in result.stop_reason, result.stop_reason
    assert result.degraded.sum() >= PERSISTENCE - 2
    assert result.stopping.sum() > 1 and result.at_rest_s is not None
    batches = [
        simulate_batch([walk], MODEL, [gains], delay_samples=1, record="full", engine=engine).runs[
            0
        ][0]
        for engine in ("compiled", "reference")
    ]
    assert_same(*batches)
    assert_same(batches[0], result)
    # the ramp in the simulated command: never faster than the deceleration limit
    stopping = np.flatnonzero(result.stopping)
    steps = np.abs(np.diff(result.command[stopping[0] - 1 :, 0]))
    assert np.all(steps <= gains.limits.max_linear_deceleration_m_s2 * H + 1e-12)


def test_the_smooth_loop_s_filter_is_the_exact_one_at_sharp_widths() -> None:
    # The CasADi loop's smooth filter v_r - sigma((r_min - r) / w) softplus_w(v_r) with widths
    # far below the loop's numbers equals the exact filter (known truth: the exact simulator,
    # ideal sensors and drive, no Coulomb friction); without it the rollout is visibly another.
    from mrba_tune.plant.model import Plant
    from mrba_tune.sim.casadi_loop import OUTPUT_INDEX, LoopPlant, Smoothing, rollout_numeric

    gains = with_limits(
        paper_gains(observer_input="applied"),
        min_distance_m=0.47,
        max_linear_speed_m_s=0.3,
        max_angular_speed_rad_s=0.5,
    )
    model = nominal_motor_model(coulomb_friction=0.0)
    walk = backwards_walk()
    exact = simulate_batch(
        [walk], model, [gains], IDEAL_DRIVE, ideal_sensors=True, record="full"
    ).runs[0][0]
    assert exact.stable and exact.protected_distance_active.sum() > 5
    sharp = Smoothing(
        saturation_width=1e-7, coulomb_speed_rad_s=1e-7, min_x_width_m=1e-7, protected_width_m=1e-7
    )
    loop = LoopPlant.from_plant(Plant.build(model, IDEAL_DRIVE), gains, smoothing=sharp)
    human = np.column_stack([walk.x_m, walk.y_m, walk.heading_rad])
    columns = [OUTPUT_INDEX["error_x_m"], OUTPUT_INDEX["error_y_m"]]
    smooth = rollout_numeric(loop, np.array([*gains.k, *gains.beta]), human)[:, columns]
    np.testing.assert_allclose(smooth, exact.error_m, atol=1e-5)
    unfiltered = rollout_numeric(
        loop.replace(min_distance_m=0.0), np.array([*gains.k, *gains.beta]), human
    )[:, columns]
    assert np.max(np.abs(unfiltered - exact.error_m)) > 1e-3
