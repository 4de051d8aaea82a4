"""The control law's laws: limits keep the direction, the observer inputs, the d_hat clamp."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.control.controller import (
    D_HAT_LIMIT_M_S,
    ControllerParameters,
    controller_step,
    initial_state,
    limit_command,
)
from mrba_tune.control.gains import ControllerLimits, paper_gains

H = 1.0 / 200.0


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(0.16, 0.49),
    y=st.floats(-0.4, 0.4, allow_subnormal=False),
    k=st.floats(0.5, 40.0),
    v_max=st.floats(0.05, 2.0),
    w_max=st.floats(0.05, 3.0),
)
def test_limits_never_drive_the_base_towards_a_user_inside_the_setpoint(
    x: float, y: float, k: float, v_max: float, w_max: float
) -> None:
    # With d_hat = 0 and the user inside the set-point (x < x_d = 0.5), the law asks for
    # x' = v_x = -k e_x > 0. The base's contribution to x' is -v_r + y w_r (paper eq. 2);
    # whatever limit binds, it must not be negative (the base must not close in on the user).
    limits = ControllerLimits(max_linear_speed_m_s=v_max, max_angular_speed_rad_s=w_max)
    gains = dataclasses.replace(paper_gains(), q=(k * k, k * k), limits=limits)
    parameters = ControllerParameters.from_gains([gains])
    measured = np.array([[x, y]])
    output = controller_step(initial_state(measured, parameters), measured, parameters)
    v_r, w_r = output.command[0]
    assert abs(v_r) <= v_max * (1 + 1e-12) and abs(w_r) <= w_max * (1 + 1e-12)
    assert -v_r + y * w_r >= 0.0
    # and the command is the law's own, scaled by one factor in (0, 1]
    raw_v = k * (x - 0.5) + (y / x) * k * y
    raw_w = k * y / x
    # ... after the protected-distance filter (added after this test was written: inside
    # limits.min_distance_m, 0.4 m by default here, a closing v_r > 0 becomes 0)
    assert gains.limits.min_distance_m == pytest.approx(0.4)
    if np.hypot(x, y) < gains.limits.min_distance_m and raw_v > 0:
        raw_v = 0.0
    scale = min(
        1.0, v_max / abs(raw_v) if raw_v else np.inf, w_max / abs(raw_w) if raw_w else np.inf
    )
    np.testing.assert_allclose([v_r, w_r], [scale * raw_v, scale * raw_w], rtol=1e-9, atol=1e-15)


def test_clipping_each_component_alone_would_reverse_the_base() -> None:
    # The example, by hand: user at (0.3, 0.3) m, set-point (0.5, 0), k = sqrt(200).
    # v = -K e = (2.828, -4.243); u = M^-1 v: v_r = -v_x - (y/x) v_y = 1.414, w_r = 14.142.
    # Clipping w_r alone to 3 rad/s gives x' = -1.414 + 0.3 * 3 = -0.514 m/s (towards the user);
    # scaling both by 3 / 14.142 keeps x' = 0.212 * 2.828 = 0.600 m/s > 0.
    command = np.array([[1.0 * 2**0.5, 10.0 * 2**0.5]])
    clipped_separately = -command[0, 0] + 0.3 * 3.0
    assert clipped_separately == pytest.approx(-0.5142, abs=1e-4)
    scaled, active = limit_command(command, np.array([2.0]), np.array([3.0]))
    assert active[0]
    assert -scaled[0, 0] + 0.3 * scaled[0, 1] == pytest.approx(3.0 / (10 * 2**0.5) * 2 * 2**0.5)


def test_limit_command_leaves_commands_inside_the_limits_alone() -> None:
    command = np.array([[0.3, -0.4], [0.0, 0.0], [-2.0, 3.0]])
    scaled, active = limit_command(command, np.full(3, 2.0), np.full(3, 3.0))
    np.testing.assert_array_equal(scaled, command)
    assert not active.any()


def test_applied_observer_input_is_the_delayed_limited_command() -> None:
    # Two samples of delay: the LESO at step k is fed M(x_m) u[k - 2], computed here by hand.
    gains = paper_gains(observer_input="applied")
    parameters = ControllerParameters.from_gains([gains], delay_samples=2)
    state = initial_state(np.array([[0.5, 0.0]]), parameters)
    readings = [(0.52, 0.01), (0.53, 0.0), (0.51, -0.02), (0.5, 0.01)]
    commands = []
    for k, (x, y) in enumerate(readings):
        output = controller_step(state, np.array([[x, y]]), parameters)
        executing = commands[k - 2] if k >= 2 else np.zeros(2)
        v_r, w_r = executing
        np.testing.assert_allclose(output.observer_input[0], [-v_r + y * w_r, -x * w_r], atol=1e-15)
        # the LESO step, by hand (discrete form, beta_1 = 1, beta_2 = 200 / 3)
        error = state.x_hat[0] - np.array([x, y])
        expected_x_hat = state.x_hat[0] + H * (output.observer_input[0] + state.d_hat[0]) - error
        np.testing.assert_allclose(output.state.x_hat[0], expected_x_hat, atol=1e-15)
        commands.append(output.command[0])
        state = output.state
    # with no delay and no limit binding, applied equals the computed v exactly
    undelayed = ControllerParameters.from_gains([gains])
    output = controller_step(
        initial_state(np.array([[0.5, 0.0]]), undelayed), np.array([[0.51, 0.01]]), undelayed
    )
    np.testing.assert_allclose(output.observer_input, output.linear_input, atol=1e-15)


def test_d_hat_is_clamped_and_reported() -> None:
    parameters = ControllerParameters.from_gains([paper_gains()])
    state = dataclasses.replace(
        initial_state(np.array([[0.5, 0.0]]), parameters), d_hat=np.array([[2.99, 0.0]])
    )
    # the person is 10 cm further than the observer thought: d_hat_x rises by 200/3 * 0.1
    output = controller_step(state, np.array([[0.6, 0.0]]), parameters)
    assert output.d_hat_clamped[0]
    assert output.state.d_hat[0, 0] == D_HAT_LIMIT_M_S


def test_measured_observer_input_needs_the_base_velocity() -> None:
    from mrba_tune.errors import ConfigError

    parameters = ControllerParameters.from_gains([paper_gains()], observer_input="measured")
    with pytest.raises(ConfigError, match="measured base velocity"):
        controller_step(
            initial_state(np.array([[0.5, 0.0]]), parameters), np.array([[0.5, 0.0]]), parameters
        )
