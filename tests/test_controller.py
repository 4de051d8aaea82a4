"""Control law, observers, PID baseline and the runtime controller, on hand-computed truth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.arm import ArmGeometry, inverse_kinematics
from mrba_tune.controller import (
    Controller,
    ControllerParameters,
    controller_step,
    design_lqr_gain,
    initial_state,
    linearising_command,
    observer_step_gains,
)
from mrba_tune.errors import BadInputError, ConfigError
from mrba_tune.gains import ControllerLimits, GainSet, PidGains, lqr_gain, paper_gains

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


def test_runtime_controller_refusals() -> None:
    controller = Controller.from_gains(paper_gains())
    with pytest.raises(BadInputError, match="below min_x_m"):
        controller.step((0.149, 0.0))
    controller.step((0.15, 0.0))  # exactly at the limit is allowed
    with pytest.raises(BadInputError, match="not finite"):
        controller.step((float("nan"), 0.0))
    with pytest.raises(BadInputError, match="4 arm encoders or"):
        controller.step((0.5, 0.0, 0.0))
    encoders = inverse_kinematics(np.array([0.5, 0.0, 0.0]), controller.arm)
    encoders[2] += 0.08
    with pytest.raises(BadInputError, match="faulty sensor"):
        controller.step(encoders)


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
    from mrba_tune.gains import save_gains

    path = tmp_path / "gains.yaml"
    written = save_gains(paper_gains(), path)
    from_file = Controller.from_gain_file(path)
    direct = Controller.from_gains(written)
    for reading in [(0.52, 0.01), (0.5, 0.03), (0.49, -0.02)]:
        assert from_file.step(reading) == direct.step(reading)
    path.write_text(path.read_text().replace("200.0", "201.0", 1))
    with pytest.raises(ConfigError):
        Controller.from_gain_file(path)


def test_observer_fed_the_measured_base_velocity() -> None:
    controller = Controller.from_gains(paper_gains(observer_input="measured"))
    controller.initialise(0.5, 0.02, (0.1, -0.05))
    controller.step_pose(0.52, 0.02, base_velocity=(0.3, 0.1))
    state = controller.state
    assert state is not None
    # v = M(x) u = (-v + y w, -x w) of the measured base velocity, not the computed command
    v_observed = np.array([-0.3 + 0.02 * 0.1, -0.52 * 0.1])
    error = np.array([0.5 - 0.52, 0.0])
    expected_x_hat = np.array([0.5, 0.02]) + H * (v_observed + [0.1, -0.05]) - 1.0 * error
    np.testing.assert_allclose(state.x_hat[0], expected_x_hat, rtol=1e-12)
    np.testing.assert_allclose(state.d_hat[0], np.array([0.1, -0.05]) - (200 / 3) * error)
    with pytest.raises(BadInputError, match="not finite"):
        controller.step_pose(0.5, 0.0, base_velocity=(math.inf, 0.0))
    with pytest.raises(BadInputError, match="8 finite numbers"):
        controller.initialise(0.5, math.nan)
