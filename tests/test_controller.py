"""Control law, observers, PID baseline and the runtime controller, on hand-computed truth."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st

from mrba_tune.control.controller import (
    Controller,
    ControllerParameters,
    StopReason,
    controller_step,
    design_lqr_gain,
    initial_state,
    linearising_command,
    observer_step_gains,
    stop_ramp,
)
from mrba_tune.control.gains import (
    ControllerLimits,
    ForcedGainsWarning,
    GainFileChecksumError,
    GainSet,
    PidGains,
    lqr_gain,
    paper_gains,
    save_gains,
)
from mrba_tune.errors import BadInputError, ConfigError, UnsafeGainsError
from mrba_tune.plant.arm import (
    ArmGeometry,
    clip_to_travel,
    forward_kinematics,
    in_workspace,
    inverse_kinematics,
    quantise,
)

H = 1.0 / 200.0


def pid_gains(**changes: object) -> GainSet:
    pid = PidGains(kp=(3.0, 4.0), ki=(1.0, 2.0), kd=(0.1, 0.2), derivative_filter_hz=20.0)
    return dataclasses.replace(GainSet(controller="pid", pid=pid), **changes)  # type: ignore[arg-type]


def test_lqr_gain_of_the_paper() -> None:
    gain = design_lqr_gain([200.0, 200.0], [1.0, 1.0])
    np.testing.assert_allclose(gain, np.diag([14.1421, 14.1421]), atol=5e-5)
    assert gain[0, 0] == pytest.approx(lqr_gain(200.0, 1.0), rel=1e-9)
    assert paper_gains().k == pytest.approx((14.142135623730951,) * 2, rel=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.floats(1e-2, 1e4), st.floats(1e-2, 1e2), st.floats(1e-2, 1e4), st.floats(1e-2, 1e2))
def test_lqr_gain_is_sqrt_q_over_r(q_x: float, r_x: float, q_y: float, r_y: float) -> None:
    gain = design_lqr_gain([q_x, q_y], [r_x, r_y])
    np.testing.assert_allclose(
        np.diag(gain), [math.sqrt(q_x / r_x), math.sqrt(q_y / r_y)], rtol=1e-6
    )
    assert abs(gain[0, 1]) < 1e-9 and abs(gain[1, 0]) < 1e-9


@settings(max_examples=50, deadline=None)
@given(st.floats(0.2, 1.0), st.floats(-0.3, 0.3), st.floats(-2, 2), st.floats(-2, 2))
def test_feedback_linearisation_inverts_m(x: float, y: float, v_x: float, v_y: float) -> None:
    u = linearising_command(np.array([[v_x, v_y]]), np.array([x]), np.array([y]))[0]
    m = np.array([[-1.0, y], [0.0, -x]])  # x' = M(x) u + d (paper eq. 6)
    np.testing.assert_allclose(m @ u, [v_x, v_y], atol=1e-12)


def test_proposed_law_matches_the_papers_explicit_form() -> None:
    gains = paper_gains()
    parameters = ControllerParameters.from_gains([gains])
    measured = np.array([[0.53, 0.04]])
    state = initial_state(measured, parameters)
    state = dataclasses.replace(state, d_hat=np.array([[0.3, -0.1]]))
    output = controller_step(state, measured, parameters)
    k_x, k_y = gains.k
    e_x, e_y = 0.03, 0.04
    expected_v = (0.04 / 0.53) * (k_y * e_y - 0.1) + k_x * e_x + 0.3
    expected_w = (1 / 0.53) * (k_y * e_y - 0.1)
    np.testing.assert_allclose(output.command[0], [expected_v, expected_w], rtol=1e-12)


def test_observer_step_gains_of_both_forms() -> None:
    l1, l2 = observer_step_gains((1.0, 200 / 3, 2.0, 50.0), "discrete", H)
    np.testing.assert_allclose(l1, [1.0, 2.0])
    np.testing.assert_allclose(l2, [200 / 3, 50.0])
    l1, l2 = observer_step_gains((1.0, 200 / 3, 2.0, 50.0), "continuous", H)
    np.testing.assert_allclose(l1, [H, 2 * H])
    np.testing.assert_allclose(l2, [H * 200 / 3, H * 50.0])
    with pytest.raises(ConfigError, match="observer form"):
        observer_step_gains((1, 1, 1, 1), "euler", H)


@pytest.mark.parametrize(
    ("form", "poles"),
    [
        ("discrete", [0.5 + 0.2887j, 0.5 - 0.2887j]),
        # continuous reading s = -0.5 +/- 8.150j, forward Euler z = 1 + h s
        ("continuous", [1 + H * (-0.5 + 8.150j), 1 + H * (-0.5 - 8.150j)]),
    ],
)
def test_observer_error_decays_with_the_design_poles(form: str, poles: list[complex]) -> None:
    # Plant x[k+1] = x[k] + h (v[k] + d) with a constant unknown d: the estimation error
    # (x_hat - x, d_hat - d) must follow the matrix [[1 - l1, h], [-l2, 1]] exactly.
    gains = dataclasses.replace(paper_gains(), observer_form=form)
    parameters = ControllerParameters.from_gains([gains])
    d = np.array([[0.4, -0.2]])
    x = np.array([[0.5, 0.0]])
    state = initial_state(x, parameters)
    l1, l2 = observer_step_gains(gains.beta, form, H)
    matrix = np.array([[1 - l1[0], H], [-l2[0], 1.0]])
    np.testing.assert_allclose(
        np.sort_complex(np.linalg.eigvals(matrix)), np.sort_complex(poles), atol=1e-3
    )
    error = np.array([0.0, -0.4])
    for _ in range(40):
        output = controller_step(state, x, parameters)
        x = x + H * (output.linear_input + d)
        state = output.state
        error = matrix @ error
        np.testing.assert_allclose(
            [state.x_hat[0, 0] - x[0, 0], state.d_hat[0, 0] - d[0, 0]], error, atol=1e-12
        )
    if form == "discrete":  # |z| = 0.577: converged after 40 steps
        assert state.d_hat[0] == pytest.approx(d[0], abs=1e-8)


def test_pid_law_integrator_and_filtered_derivative() -> None:
    gains = pid_gains()
    parameters = ControllerParameters.from_gains([gains])
    x = np.array([[0.5, 0.0]])
    state = initial_state(x, parameters)
    alpha = math.exp(-2 * math.pi * 20.0 * H)
    # a step of the error from 0 to (0.01, 0.02): kick filtered by (1 - alpha) / h
    measured = np.array([[0.51, 0.02]])
    output = controller_step(state, measured, parameters)
    error = np.array([0.01, 0.02])
    derivative = (1 - alpha) * error / H
    expected = -(np.array([3.0, 4.0]) * error + np.array([0.1, 0.2]) * derivative)
    np.testing.assert_allclose(output.linear_input[0], expected, rtol=1e-12)
    np.testing.assert_allclose(output.state.integral[0], H * error)
    # second step at the same error: derivative decays by alpha, integral grows
    second = controller_step(output.state, measured, parameters)
    expected = -(
        np.array([3.0, 4.0]) * error
        + np.array([1.0, 2.0]) * H * error
        + np.array([0.1, 0.2]) * alpha * derivative
    )
    np.testing.assert_allclose(second.linear_input[0], expected, rtol=1e-12)


def test_pid_anti_windup_freezes_the_integrator_while_clipped() -> None:
    limits = ControllerLimits(max_linear_speed_m_s=0.1, max_angular_speed_rad_s=0.1)
    parameters = ControllerParameters.from_gains([pid_gains(limits=limits)])
    measured = np.array([[0.7, 0.1]])  # large error: command beyond the limits
    state = initial_state(measured, parameters)
    for _ in range(10):
        output = controller_step(state, measured, parameters)
        assert bool(output.clipped[0])
        assert np.all(np.abs(output.command[0]) <= [0.1, 0.1])
        state = output.state
    np.testing.assert_array_equal(state.integral, 0.0)


def test_batch_rows_equal_single_rows() -> None:
    gain_sets = [
        paper_gains(),
        pid_gains(),
        dataclasses.replace(paper_gains(), observer_form="continuous"),
    ]
    batch = ControllerParameters.from_gains(gain_sets)
    rng = np.random.default_rng(3)
    measured = np.column_stack([0.5 + 0.05 * rng.standard_normal(3), 0.05 * rng.standard_normal(3)])
    state = initial_state(measured, batch)
    singles = [ControllerParameters.from_gains([g]) for g in gain_sets]
    single_states = [initial_state(measured[i : i + 1], p) for i, p in enumerate(singles)]
    for _ in range(20):
        measured = measured + 0.002 * rng.standard_normal(measured.shape)
        output = controller_step(state, measured, batch)
        state = output.state
        for i, p in enumerate(singles):
            single = controller_step(single_states[i], measured[i : i + 1], p)
            single_states[i] = single.state
            np.testing.assert_array_equal(single.command[0], output.command[i])


def test_runtime_controller_encoders_and_pose_agree() -> None:
    arm = ArmGeometry()
    by_pose = Controller.from_gains(paper_gains(), arm)
    by_encoders = Controller.from_gains(paper_gains(), arm)
    for x, y in [(0.52, 0.01), (0.53, 0.02), (0.51, -0.01)]:
        encoders = inverse_kinematics(np.array([x, y, 0.1]), arm)
        np.testing.assert_allclose(by_encoders.step(encoders), by_pose.step((x, y)), atol=1e-12)
    by_pose.reset()
    assert by_pose.state is None


def test_runtime_controller_enforces_limits() -> None:
    controller = Controller.from_gains(paper_gains())
    v_r, w_r = controller.step((0.8, 0.25))  # 30 cm ahead and 25 cm aside: large command
    # By hand: e = (0.3, 0.25), v = -k e with k = sqrt(200); u = M(x)^-1 v gives
    # v_r = k e_x + (y / x) k e_y = 4.2426 + 1.1049 = 5.3475 m/s, w_r = k e_y / x = 4.4194 rad/s.
    # Both are scaled by one factor, min(2 / 5.3475, 3 / 4.4194) = 0.37400, so the direction of
    # (v_r, w_r) is kept and the linear limit binds.
    k = 200.0**0.5
    raw_v, raw_w = k * 0.3 + (0.25 / 0.8) * k * 0.25, k * 0.25 / 0.8
    scale = min(2.0 / raw_v, 3.0 / raw_w)
    assert v_r == pytest.approx(2.0) and v_r == pytest.approx(scale * raw_v)
    assert w_r == pytest.approx(scale * raw_w) and w_r == pytest.approx(1.652892561983471)


@pytest.mark.parametrize(
    ("gains", "message"),
    [
        (GainSet(controller="lqr"), "controller 'lqr' unknown"),
        (GainSet(controller="pid"), "needs PID gains"),
        (GainSet(observer_form="implicit"), "observer form"),
        (GainSet(sample_rate_hz=0.0), "sample_rate_hz must be > 0"),
        (GainSet(beta=(1.0, float("nan"), 1.0, 1.0)), "non-finite"),
        (GainSet(limits=ControllerLimits(min_x_m=0.0)), "min_x_m"),
        (GainSet(limits=ControllerLimits(max_angular_speed_rad_s=-1.0)), "max_angular"),
    ],
)
def test_invalid_gain_sets_are_refused(gains: GainSet, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        Controller.from_gains(gains)


def test_mixed_sample_rates_are_refused() -> None:
    with pytest.raises(ConfigError, match="different sample rates"):
        ControllerParameters.from_gains([paper_gains(), GainSet(sample_rate_hz=100.0)])


def test_runtime_controller_from_gain_file_steps_like_the_gain_set(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from mrba_tune.control.gains import save_gains

    path = tmp_path / "gains.yaml"
    written = save_gains(paper_gains(observer_input="applied"), path, actuator=_nominal_plant())
    from_file = Controller.from_gain_file(path)
    direct = Controller.from_gains(written)
    for reading in [(0.52, 0.01), (0.5, 0.03), (0.49, -0.02)]:
        assert from_file.step(reading) == direct.step(reading)
    # A hand edit (a valid value, so only the checksum can catch it) is the checksum error.
    edited = path.read_text().replace("max_linear_speed_m_s: 2.0", "max_linear_speed_m_s: 1.9")
    path.write_text(edited)
    with pytest.raises(GainFileChecksumError, match=r"checksum mismatch \(stored sha256:"):
        Controller.from_gain_file(path)


def test_observer_fed_the_measured_base_velocity() -> None:
    controller = Controller.from_gains(paper_gains(observer_input="measured"))
    controller.initialise(0.5, 0.02, (0.1, -0.05))
    sent = controller.step_pose(0.52, 0.02, base_velocity=(0.3, 0.1))
    state = controller.state
    assert state is not None
    # v = M(x) u = (-v + y w, -x w) of the measured base velocity, not the computed command
    v_observed = np.array([-0.3 + 0.02 * 0.1, -0.52 * 0.1])
    error = np.array([0.5 - 0.52, 0.0])
    expected_x_hat = np.array([0.5, 0.02]) + H * (v_observed + [0.1, -0.05]) - 1.0 * error
    np.testing.assert_allclose(state.x_hat[0], expected_x_hat, rtol=1e-12)
    np.testing.assert_allclose(state.d_hat[0], np.array([0.1, -0.05]) - (200 / 3) * error)
    with pytest.raises(BadInputError, match="8 finite numbers"):
        controller.initialise(0.5, math.nan)
    # a non-finite base velocity is a runtime fault: the stop, not an exception. The stop is
    # controlled (it used to step to zero): each component of the last command sent falls by
    # a_max h towards zero.
    ramp = stop_ramp(np.array([sent]), controller.parameters.deceleration, H)[0]
    assert controller.step_pose(0.5, 0.0, base_velocity=(math.inf, 0.0)) == tuple(ramp)
    assert abs(ramp[0]) == pytest.approx(max(abs(sent[0]) - 1.0 * H, 0.0))
    assert abs(ramp[1]) == pytest.approx(max(abs(sent[1]) - 2.0 * H, 0.0))
    assert _reason(controller).kind == "non_finite"


# --- the runtime controller fails safe ---------------------------------------------------------


def _reason(controller: Controller) -> StopReason:
    reason = controller.last_stop_reason
    assert reason is not None, "the controller did not stop"
    return reason


def _walk(samples: int, seed: int = 0) -> list[tuple[float, float]]:
    """A few pose readings near the set-point, different every sample (open loop: short)."""
    rng = np.random.default_rng(seed)
    steps = 0.0003 * rng.standard_normal((samples, 2))
    return [(0.5 + x, 0.01 + y) for x, y in np.cumsum(steps, axis=0)]


def _follow(controller: Controller, samples: int, timed: bool = True) -> list[tuple[float, float]]:
    """Close the loop on a kinematic base (the paper's eq. 2, written out here): the person
    walks at 0.3 m/s with a 1 Hz surge and a 0.5 Hz sway in the robot frame, the relative pose
    moves by x' = d_x - v_r + y w_r, y' = d_y - x w_r. Returns the readings fed."""
    x, y = 0.5, 0.0
    readings = []
    for k in range(samples):
        t = k * H
        readings.append((x, y))
        v_r, w_r = controller.step_pose(x, y, t_s=t if timed else None)
        d_x = 0.3 + 0.05 * math.sin(2 * math.pi * t)
        d_y = 0.03 * math.sin(math.pi * t)
        x, y = x + H * (d_x - v_r + y * w_r), y + H * (d_y - x * w_r)
    return readings


@pytest.mark.parametrize(
    ("gains", "delay"),
    [(paper_gains(), 0), (paper_gains(observer_input="applied"), 2), (pid_gains(), 1)],
)
def test_normal_operation_matches_controller_step_exactly(gains: GainSet, delay: int) -> None:
    runtime = Controller(gains, delay_samples=delay)
    readings = _follow(runtime, 600)
    assert not runtime.stopped and runtime.last_stop_reason is None
    # The same readings through controller_step and through a fresh runtime controller.
    controller = Controller(gains, delay_samples=delay)
    parameters = ControllerParameters.from_gains([gains], delay_samples=delay)
    state = initial_state(np.array([readings[0]]), parameters)
    for k, (x, y) in enumerate(readings):
        output = controller_step(state, np.array([[x, y]]), parameters)
        state = output.state
        assert controller.step_pose(x, y, t_s=1000.0 + k * H) == (
            float(output.command[0, 0]),
            float(output.command[0, 1]),
        )
    assert not controller.stopped
    assert abs(state.d_hat[0, 0]) < 1.0 or gains.controller == "pid"  # follows, no wind-up
    assert controller.state is not None
    np.testing.assert_array_equal(controller.state.d_hat, state.d_hat)
    np.testing.assert_array_equal(controller.state.command_history, state.command_history)


def test_a_stalled_sample_stream_stops_the_base_until_reset() -> None:
    controller = Controller.from_gains(paper_gains())
    first = controller.step_pose(0.52, 0.0, t_s=10.0)
    assert first[0] == pytest.approx(math.sqrt(200.0) * 0.02) and first[1] == 0.0
    # the same timestamp: the stop, controlled (it used to step to zero): 1 m/s^2 x 5 ms less
    stopping = controller.step_pose(0.52, 0.001, t_s=10.0)
    assert stopping == (pytest.approx(first[0] - 0.005), 0.0)
    reason = _reason(controller)
    assert (reason.kind, reason.sample, reason.t_s) == ("stalled", 1, 10.0)
    assert "does not increase" in reason.message and not reason.at_rest
    output = controller.last_output
    assert output is not None and bool(output.refused[0])
    np.testing.assert_array_equal(output.command, [stopping])
    # Latched: good samples keep the base stopping (the ramp goes on to zero and holds), and
    # the first reason is kept. 0.2828 m/s at 5 mm/s a sample: at rest at sample 57.
    commands = [controller.step_pose(0.53, 0.0, t_s=10.0 + k * H) for k in range(1, 80)]
    v = np.array([c[0] for c in commands])
    np.testing.assert_allclose(np.diff(v[v > 0]), -0.005, atol=1e-12)
    assert np.all(v[55:] == 0.0) and v[54] > 0.0  # v[i] is sample i + 2
    reason = _reason(controller)
    assert (reason.kind, reason.sample, reason.rest_sample) == ("stalled", 1, 57)
    assert reason.rest_t_s == pytest.approx(10.0 + 56 * H)
    controller.reset()
    fresh = Controller.from_gains(paper_gains())
    assert controller.step_pose(0.53, 0.0, t_s=20.0) == fresh.step_pose(0.53, 0.0, t_s=20.0)
    assert not controller.stopped


@pytest.mark.parametrize(
    ("times", "kind", "message"),
    [
        ([0.0, H, H / 2], "stalled", "does not increase"),
        ([0.0, H, 2 * H, 5 * H + 1e-5], "sample_gap", "more than 3 sample periods"),
        ([0.0, math.nan], "stalled", "t_s = nan is not finite"),
        ([0.0, H, None], "timestamp_missing", "no timestamp"),
    ],
)
def test_each_timestamp_fault_has_its_reason(
    times: list[float | None], kind: str, message: str
) -> None:
    controller = Controller.from_gains(paper_gains())
    readings = zip(_walk(len(times)), times, strict=True)
    commands = [controller.step_pose(x, y, t_s=t) for (x, y), t in readings]
    assert all(command != (0.0, 0.0) for command in commands[:-1])
    # the controlled stop's first command (a step to zero before the controlled stop)
    ramp = stop_ramp(np.array([commands[-2]]), controller.parameters.deceleration, H)[0]
    assert commands[-1] == tuple(ramp)
    reason = _reason(controller)
    assert (reason.kind, reason.sample) == (kind, len(times) - 1)
    assert message in reason.message


def test_a_gap_of_exactly_three_periods_and_no_timestamps_at_all_are_accepted() -> None:
    controller = Controller.from_gains(paper_gains())
    for k, (x, y) in zip([0, 1, 4, 7], _walk(4), strict=True):  # gaps of 1, 3 and 3 periods
        controller.step_pose(x, y, t_s=k / 200.0)
    untimed = Controller.from_gains(paper_gains())
    _follow(untimed, 400, timed=False)
    assert not controller.stopped and not untimed.stopped


def test_a_repeated_reading_while_moving_stops_after_the_limit() -> None:
    controller = Controller.from_gains(paper_gains(observer_input="applied"))
    assert controller.repeated_reading_limit == 20  # ceil(0.1 s x 200 Hz)
    # 2 cm behind the set-point, frozen: the law commands the base to move, and faster every
    # sample, since the observer reads the unchanged position as a person walking away.
    commands = [controller.step_pose(0.52, 0.0, t_s=k * H) for k in range(21)]
    assert commands[0][0] == pytest.approx(math.sqrt(200.0) * 0.02)  # k e by hand
    assert all(b[0] > a[0] >= 0.01 for a, b in zip(commands[1:19], commands[2:20], strict=True))
    # the controlled stop from the last command (it used to step to zero)
    assert commands[20] == (pytest.approx(commands[19][0] - 1.0 * H), 0.0)
    reason = _reason(controller)
    assert (reason.kind, reason.sample) == ("repeated_reading", 20)
    assert "has not changed for 21 samples" in reason.message
    # A still person at the set-point reads the same counts while the command is zero: no stop.
    still = Controller.from_gains(paper_gains())
    assert {still.step_pose(0.5, 0.0, t_s=k * H) for k in range(200)} == {(0.0, 0.0)}
    assert not still.stopped
    # The same for encoder readings.
    encoders = inverse_kinematics(np.array([0.52, 0.0, 0.0]), ArmGeometry())
    frozen = Controller.from_gains(paper_gains(observer_input="applied"))
    for k in range(21):
        frozen.step_encoders(encoders, t_s=k * H)
    assert _reason(frozen).kind == "repeated_reading"


def test_out_of_travel_and_inconsistent_arm_readings_stop_the_base() -> None:
    arm = ArmGeometry()
    count = arm.slider_resolution_m
    good = inverse_kinematics(np.array([0.5, 0.0, 0.0]), arm)
    beyond = good.copy()
    beyond[0] = arm.max_slider_m + 1.5 * count
    controller = Controller.from_gains(paper_gains(), arm)
    assert controller.step_encoders(beyond) == (0.0, 0.0)
    reason = _reason(controller)
    assert reason.kind == "out_of_travel" and "d_L = 0.8500" in reason.message
    angle = good.copy()
    angle[3] = arm.max_angle_rad + 0.01
    assert Controller.from_gains(paper_gains(), arm).step_encoders(angle) == (0.0, 0.0)
    faulty = good.copy()
    faulty[2] += 0.08  # one arm angle off by 80 mrad: the sliders no longer span the belt
    broken = Controller.from_gains(paper_gains(), arm)
    assert broken.step(faulty) == (0.0, 0.0)
    assert _reason(broken).kind == "arm_fault" and "faulty sensor" in _reason(broken).message


def test_a_pose_outside_the_arm_workspace_stops_the_base() -> None:
    arm = ArmGeometry()
    # 1.2 m ahead: the sliders (0.25-0.85 m) cannot reach it at any heading.
    far = Controller.from_gains(paper_gains(), arm)
    assert far.step_pose(1.2, 0.0) == (0.0, 0.0)
    assert _reason(far).kind == "out_of_workspace"
    # 0.8 m to the side at x = 0.3 m: beyond the arm at any heading.
    aside = Controller.from_gains(paper_gains(), arm)
    assert aside.step_pose(0.3, 0.8) == (0.0, 0.0)
    assert _reason(aside).kind == "out_of_workspace"
    # 30 cm ahead, 50 cm to the left: reachable only turned towards the arm (heading about
    # 0.09-0.9 rad), so with the heading given the pose itself is tested.
    assert not bool(in_workspace(np.array([0.3, 0.5, -0.3]), arm))
    assert bool(in_workspace(np.array([0.3, 0.5, 0.5]), arm))
    for heading, stops in [(None, False), (0.5, False), (-0.3, True)]:
        controller = Controller.from_gains(paper_gains(), arm)
        controller.step_pose(0.3, 0.5, heading_rad=heading)
        assert controller.stopped == stops
    assert _reason(controller).kind == "out_of_workspace"
    assert "heading -0.300 rad" in _reason(controller).message


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(0.2, 1.1),
    y=st.floats(-0.6, 0.6),
    heading=st.floats(-1.0, 1.0),
    quantised=st.booleans(),
)
# held at the far stop with a 4 mm belt residual (accepted): its pose is 0.3 mm out of reach
@example(x=1.0625, y=0.0, heading=0.5625, quantised=False)
def test_what_the_arm_reports_at_its_stops_is_never_out_of_travel(
    x: float, y: float, heading: float, quantised: bool
) -> None:
    # A person beyond the arm's travel: the arm reports its encoders held at the stops (rounded
    # to whole counts), as mrba_tune.plant.arm.measure models it. Those encoders are within travel;
    # if they are inconsistent (the sliders no longer span the belt) that is an arm fault. The
    # pose check never refuses a reading that the encoder checks accept.
    arm = ArmGeometry()
    held = clip_to_travel(inverse_kinematics(np.array([x, y, heading]), arm), arm)
    if quantised:
        held = quantise(held, arm)
    reading = forward_kinematics(held, arm)
    by_encoders = Controller.from_gains(paper_gains(), arm)
    by_encoders.step_encoders(held)
    by_pose = Controller.from_gains(paper_gains(), arm)
    by_pose.step_pose(float(reading.pose[0]), float(reading.pose[1]))
    reason = by_encoders.last_stop_reason
    assert reason is None or reason.kind in ("arm_fault", "below_min_x"), reason
    assert (reason is None) == (not bool(reading.faulty) and reading.pose[0] >= 0.15)
    if reason is None:
        assert by_pose.last_stop_reason is None, by_pose.last_stop_reason


def test_a_non_finite_reading_stops_the_base() -> None:
    for reading in [(math.nan, 0.0), (0.5, math.inf), (0.5, 0.3, math.nan, -0.2)]:
        controller = Controller.from_gains(paper_gains())
        assert controller.step(reading) == (0.0, 0.0)
        assert _reason(controller).kind == "non_finite"


def test_d_hat_at_its_clamp_degrades_then_stops_the_base() -> None:
    # The clamp used to stop the base at once; it now degrades first (the controller module's
    # "Degrade before stopping"; tests/test_safety_near_person.py covers the persistence).
    controller = Controller.from_gains(paper_gains())
    controller.initialise(0.5, 0.0, (2.95, 0.0))
    # By hand: e_obs = x_hat - x = 0.5 - 0.6 = -0.1, d_hat = 2.95 + (200 / 3) 0.1 = 9.62 > 3:
    # held at 3. The command is the law's: v = -k e - d_hat = -sqrt(200) 0.1 - 2.95 on x,
    # u = -v = 4.36 m/s, in the 2 m/s limit.
    assert controller.step_pose(0.6, 0.0, t_s=0.0) == (2.0, 0.0)
    assert not controller.stopped and controller.degraded
    output = controller.last_output
    assert output is not None and bool(output.d_hat_clamped[0])
    assert output.linear_input[0, 0] == pytest.approx(-math.sqrt(200.0) * 0.1 - 2.95)
    assert controller.state is not None and controller.state.d_hat[0, 0] == 3.0
    # the person stays there: the clamp persists 0.5 s (100 samples), the limits halved
    commands = [controller.step_pose(0.6 + 1e-4 * (k % 2), 0.0, t_s=k * H) for k in range(1, 99)]
    assert set(commands) == {(1.0, 0.0)} and not controller.stopped
    assert controller.step_pose(0.6, 0.0, t_s=99 * H) == (0.995, 0.0)  # the controlled stop
    reason = _reason(controller)
    assert reason.kind == "d_hat_clamped" and "3.0 m/s" in reason.message
    assert reason.sample == 99
    # One step below the clamp runs: 2.95 + (200 / 3) 0.0006 = 2.99 < 3.
    below = Controller.from_gains(paper_gains())
    below.initialise(0.5, 0.0, (2.95, 0.0))
    assert below.step_pose(0.5006, 0.0, t_s=0.0) != (0.0, 0.0) and not below.stopped


def test_x_below_min_x_and_a_missing_base_velocity_stop_the_base() -> None:
    # An arm with short sliders, so that x = 0.15 m is inside its workspace.
    controller = Controller.from_gains(paper_gains(), ArmGeometry(min_slider_m=0.05))
    sent = controller.step((0.15, 0.0))
    assert sent != (0.0, 0.0)  # exactly at the limit acts
    # the controlled stop from the command sent (it used to step to zero)
    ramp = stop_ramp(np.array([sent]), controller.parameters.deceleration, H)[0]
    assert controller.step((0.149, 0.0)) == tuple(ramp)
    assert _reason(controller).kind == "below_min_x"
    measured = Controller.from_gains(paper_gains(observer_input="measured"))
    assert measured.step_pose(0.52, 0.0) == (0.0, 0.0)
    assert _reason(measured).kind == "base_velocity_missing"


def test_programming_errors_still_raise() -> None:
    controller = Controller.from_gains(paper_gains())
    with pytest.raises(BadInputError, match="4 arm encoders or"):
        controller.step((0.5, 0.0, 0.0))
    with pytest.raises(BadInputError, match="must be numbers"):
        controller.step(("0.5", "x"))  # type: ignore[arg-type]
    with pytest.raises(BadInputError, match="timestamp t_s must be a real number"):
        controller.step_pose(0.5, 0.0, t_s="1.0")  # type: ignore[arg-type]
    with pytest.raises(BadInputError, match=r"base velocity must be \(v"):
        controller.step_pose(0.5, 0.0, (1.0,))
    assert not controller.stopped


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=150, deadline=None)
@given(
    samples=st.lists(
        st.tuples(finite_or_not, finite_or_not, st.one_of(st.none(), finite_or_not)),
        min_size=1,
        max_size=12,
    ),
    encoders=st.booleans(),
)
# Found by Hypothesis: a pose near the float range overflowed the arm's inverse kinematics.
@example(samples=[(1.3e308, 1.3e308, None)], encoders=False)
def test_the_runtime_controller_never_raises_on_any_numbers(
    samples: list[tuple[float, float, float | None]], encoders: bool
) -> None:
    controller = Controller.from_gains(paper_gains())
    for a, b, t_s in samples:
        if encoders:
            command = controller.step_encoders((0.51, 0.51, a, b), t_s=t_s)
        else:
            command = controller.step_pose(a, b, t_s=t_s)
        v_r, w_r = command
        assert math.isfinite(v_r) and math.isfinite(w_r)
        assert abs(v_r) <= 2.0 + 1e-12 and abs(w_r) <= 3.0 + 1e-12
        if controller.stopped:
            assert command == (0.0, 0.0)


# --- from_gain_file refuses a file whose claims, limits or keys are wrong ---------------------


def _nominal_plant() -> Any:
    """The nominal wheels behind the paper drive at 300 rad/s: a real actuator for the files to
    record, on which the paper's gains pass the margin floors (on the default drive they miss
    every floor, disk margin 0.199 < 0.536)."""
    from dataclasses import replace

    from mrba_tune.plant.drive import DRIVE_PRESETS
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig, nominal_motor_model

    fast = replace(DRIVE_PRESETS["paper"], bandwidth_rad_s=300.0)
    return Plant.build(nominal_motor_model(), RobotConfig(drive=fast))


def _resign(path: Path, content: dict[str, Any]) -> Path:
    """Re-sign ``content`` by hand: SHA-256 of its key-sorted compact JSON (no checksum key)."""
    body = {key: value for key, value in content.items() if key != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    content["checksum"] = "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


@pytest.mark.parametrize(
    ("edit", "error", "field"),
    [
        (lambda c: c["safety"].update(spectral_radius=0.5), ConfigError, "safety.spectral_radius"),
        (lambda c: c["safety"].update(max_stable_delay=9), ConfigError, "safety.max_stable_delay"),
        (
            lambda c: c["limits"].update(max_linear_speed_m_s=2.2),
            ConfigError,
            "limits.max_linear_speed_m_s",
        ),
        (
            lambda c: c["limits"].update(max_angular_speed_rad_s=4.0),
            ConfigError,
            "limits.max_angular_speed_rad_s",
        ),
        # claims passed at a delay the gains do not survive
        (
            lambda c: (
                c["actuator"].update(delay_samples=20),  # the 'applied' input tolerates 19
                c["safety"].update(delay_samples=20),
            ),
            UnsafeGainsError,
            "safety.passed",
        ),
    ],
)
def test_from_gain_file_refuses_re_signed_claims_and_limits(
    tmp_path: Path, edit: Any, error: type[Exception], field: str
) -> None:
    path = tmp_path / "gains.yaml"
    save_gains(paper_gains(observer_input="applied"), path, actuator=_nominal_plant())
    content = yaml.safe_load(path.read_text())
    edit(content)
    with pytest.raises(error, match=re.escape(field)) as caught:
        Controller.from_gain_file(_resign(path, content))
    assert not isinstance(caught.value, GainFileChecksumError)
    assert "\n" not in str(caught.value)


def test_from_gain_file_refuses_a_duplicated_key_and_forced_gains(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    save_gains(paper_gains(observer_input="applied"), path, actuator=_nominal_plant())
    text = path.read_text()
    path.write_text(text.replace("  min_x_m: 0.15\n", "  min_x_m: 0.15\n  min_x_m: 0.05\n"))
    with pytest.raises(ConfigError, match="duplicated key 'limits.min_x_m' at line"):
        Controller.from_gain_file(path)
    unsafe = dataclasses.replace(paper_gains(), observer_form="continuous")
    save_gains(unsafe, path, force=True, reason="bench", actuator=_nominal_plant())
    with pytest.raises(UnsafeGainsError, match="safety.forced: .*allow_forced=True"):
        Controller.from_gain_file(path)
    with pytest.warns(ForcedGainsWarning):
        assert Controller.from_gain_file(path, allow_forced=True).gains.observer_form == (
            "continuous"
        )
