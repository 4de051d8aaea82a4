"""Linearised stability: observer poles (DESIGN.md check values), the closed-loop matrix against a
hand-written per-step recursion, the bandwidth parameterisation, delay margins and check_gains."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.gains import ControllerLimits, GainSet, PidGains, paper_gains
from mrba_tune.motor_model import first_order_step
from mrba_tune.stability import (
    ActuatorModel,
    ObserverAnalysis,
    SafetyReport,
    axis_closed_loop_matrix,
    bandwidth_to_beta,
    check_gains,
    closed_loop_matrix,
    closed_loop_matrix_casadi,
    closed_loop_poles,
    closed_loop_state_names,
    max_stable_delay,
    observer_error_matrix,
    observer_poles,
    pid_closed_loop_matrix,
    spectral_radius,
)

H = 1.0 / 200.0
WHEEL = ActuatorModel.from_wheel(0.5, 1.0, 0.5, 30.0)


def test_discrete_reading_of_the_paper_gains_has_the_design_check_values() -> None:
    reading = observer_poles(paper_gains()).reading("x", "discrete")
    # z^2 - z + 1/3 = 0: z = 1/2 +/- j/(2 sqrt 3), |z| = 1/sqrt 3
    expected_z = [complex(0.5, -0.5 / math.sqrt(3)), complex(0.5, 0.5 / math.sqrt(3))]
    np.testing.assert_allclose(reading.z_poles, expected_z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(reading.z_poles), 0.5774, atol=5e-5)
    assert reading.spectral_radius == pytest.approx(1 / math.sqrt(3), abs=1e-12)
    # s = 200 ln z = -100 ln 3 +/- j 200 pi/6 = -109.9 +/- 104.7j, damping 0.72
    np.testing.assert_allclose(
        reading.s_poles,
        [
            complex(-100 * math.log(3), -200 * math.pi / 6),
            complex(-100 * math.log(3), 200 * math.pi / 6),
        ],
        atol=1e-9,
    )
    assert round(reading.s_poles[0].real, 1) == -109.9
    assert round(abs(reading.s_poles[0].imag), 1) == 104.7
    assert round(reading.damping, 2) == 0.72


def test_continuous_reading_of_the_paper_gains_has_the_design_check_values() -> None:
    analysis = observer_poles(paper_gains())
    reading = analysis.reading("y", "continuous")
    imaginary = math.sqrt(200 / 3 - 0.25)
    np.testing.assert_allclose(
        reading.s_poles, [complex(-0.5, -imaginary), complex(-0.5, imaginary)], atol=1e-12
    )
    assert round(imaginary, 3) == 8.150
    assert reading.damping == pytest.approx(0.5 / math.sqrt(200 / 3), rel=1e-12)
    assert round(reading.damping, 3) == 0.061
    # The Euler implementation at 200 Hz: z = 1 + h s to first order, |z| just below 1.
    assert 0.99 < reading.spectral_radius < 1.0
    # The gain set's own form (discrete) is the active one.
    assert analysis.form == "discrete"
    assert analysis.spectral_radius == pytest.approx(1 / math.sqrt(3))


def test_observer_analysis_round_trips_through_a_dict() -> None:
    analysis = observer_poles(paper_gains())
    assert ObserverAnalysis.from_dict(analysis.to_dict()) == analysis


@settings(max_examples=50, deadline=None)
@given(st.floats(min_value=1.0, max_value=400.0), st.sampled_from([100.0, 200.0, 1000.0]))
def test_bandwidth_parameterisation_places_both_poles_at_one_frequency(
    bandwidth: float, rate: float
) -> None:
    h = 1.0 / rate
    beta_1, beta_2 = bandwidth_to_beta(bandwidth, "discrete", h)
    z = np.linalg.eigvals(observer_error_matrix(beta_1, beta_2, "discrete", h))
    # A double pole is ill-conditioned: eigenvalues split by ~sqrt(eps); compare the polynomial.
    np.testing.assert_allclose(np.poly(z).real, np.poly([math.exp(-bandwidth * h)] * 2), atol=1e-12)
    beta_1, beta_2 = bandwidth_to_beta(bandwidth, "continuous", h)
    assert (beta_1, beta_2) == (2 * bandwidth, bandwidth**2)
    np.testing.assert_allclose(np.roots([1, beta_1, beta_2]), [-bandwidth] * 2, rtol=1e-6)


def test_bandwidth_rejects_an_unknown_form() -> None:
    with pytest.raises(ValueError, match="unknown observer form 'euler'"):
        bandwidth_to_beta(10.0, "euler", H)


def test_without_delay_the_poles_separate_into_tracking_and_observer_poles() -> None:
    # Separation principle: 1 - h k and the observer's own poles.
    poles = closed_loop_poles(paper_gains(), 0)
    k = math.sqrt(200.0)
    expected = sorted(
        [1 - H * k, complex(0.5, 0.5 / math.sqrt(3)), complex(0.5, -0.5 / math.sqrt(3))],
        key=lambda p: (-abs(p), complex(p).imag),
    )
    np.testing.assert_allclose(poles[:3], expected, atol=1e-12)
    np.testing.assert_allclose(poles[3:], expected, atol=1e-12)


def _simulate_proposed(
    k: float,
    beta: tuple[float, float],
    form: str,
    delay: int,
    actuator: ActuatorModel | None,
    initial: dict[str, float],
    steps: int,
) -> list[float]:
    """The loop of the module docstring written out step by step, independent of the builder."""
    x, x_hat, d_hat = initial["x"], initial["x_hat"], initial["d_hat"]
    history = [0.0] * delay
    wheel, angle_step, integral = 0.0, 0.0, 0.0
    xs = []
    for _ in range(steps):
        xs.append(x)
        v = -k * x - d_hat
        history.append(v)
        applied = history.pop(0) if delay else history.pop()
        e = x_hat - x
        if form == "discrete":
            x_hat, d_hat = x_hat + H * (v + d_hat) - beta[0] * e, d_hat - beta[1] * e
        else:
            x_hat, d_hat = x_hat + H * (v + d_hat - beta[0] * e), d_hat - H * beta[1] * e
        if actuator is None:
            x = x + H * applied
            continue
        error = applied - angle_step / H
        voltage = actuator.drive_kp_V_s_rad * error + actuator.drive_ki_V_rad * integral
        voltage += actuator.viscous_friction / actuator.input_gain * applied
        integral += H * error
        new_wheel = float(
            first_order_step(
                wheel,
                voltage,
                H,
                actuator.inertia,
                actuator.input_gain,
                actuator.viscous_friction,
                0.0,
                0.0,
            )
        )
        # Angle travelled: integral of the exponential approach within the sample.
        rate = actuator.viscous_friction / actuator.inertia
        target = actuator.input_gain * voltage / actuator.viscous_friction
        angle_step = target * H + (wheel - target) * (1 - math.exp(-rate * H)) / rate
        wheel = new_wheel
        x = x + angle_step
    return xs


@pytest.mark.parametrize("form", ["discrete", "continuous"])
@pytest.mark.parametrize("delay", [0, 1, 3])
@pytest.mark.parametrize("actuator", [None, WHEEL])
def test_closed_loop_matrix_reproduces_the_per_step_loop(
    form: str, delay: int, actuator: ActuatorModel | None
) -> None:
    k, beta = 9.0, (0.8, 40.0)
    matrix = closed_loop_matrix(k, beta, form, H, delay, actuator)
    names = closed_loop_state_names(delay, actuator is not None)
    assert matrix.shape == (len(names), len(names))
    initial = {"x": 0.03, "x_hat": 0.01, "d_hat": -0.2}
    state = np.array([initial.get(name, 0.0) for name in names])
    expected = _simulate_proposed(k, beta, form, delay, actuator, initial, 200)
    got = []
    for _ in range(200):
        got.append(state[0])
        state = matrix @ state
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)


def test_pid_matrix_reproduces_the_per_step_pid_loop() -> None:
    kp, ki, kd, cutoff, delay = 6.0, 4.0, 0.3, 15.0, 2
    matrix = pid_closed_loop_matrix(kp, ki, kd, cutoff, H, delay)
    alpha = math.exp(-2 * math.pi * cutoff * H)
    x, integral, derivative, previous = 0.05, 0.0, 0.0, 0.05
    history = [0.0] * delay
    state = np.zeros(matrix.shape[0])
    state[[0, 3]] = x
    for _ in range(300):
        assert state[0] == pytest.approx(x, abs=1e-12)
        derivative = alpha * derivative + (1 - alpha) * (x - previous) / H
        v = -(kp * x + ki * integral + kd * derivative)
        integral += H * x
        previous = x
        history.append(v)
        x = x + H * history.pop(0)
        state = matrix @ state


def test_zoh_coefficients_match_the_exact_wheel_step_and_its_integral() -> None:
    from scipy.integrate import solve_ivp

    unit = ActuatorModel(0.4, 1.3, 0.9, 0.0, 0.0)
    a, g, c1, c2 = unit.zoh_coefficients(0.01)
    w0, voltage = 2.0, 3.0
    exact = float(first_order_step(w0, voltage, 0.01, 0.4, 1.3, 0.9, 0.0, 0.0))
    assert a * w0 + g * voltage == pytest.approx(exact, rel=1e-12)
    solution = solve_ivp(
        lambda _t, y: [(1.3 * voltage - 0.9 * y[0]) / 0.4, y[0]],
        (0, 0.01),
        [w0, 0.0],
        rtol=1e-12,
        atol=1e-14,
    )
    assert c1 * w0 + c2 * voltage == pytest.approx(solution.y[1, -1], rel=1e-9)
    # No viscous friction: a pure integrator, and the small-x series joins smoothly.
    assert ActuatorModel(0.4, 1.3, 0.0, 0, 0).zoh_coefficients(0.01) == pytest.approx(
        (1.0, 1.3 / 0.4 * 0.01, 0.01, 1.3 / 0.4 * 0.01**2 / 2), rel=1e-12
    )
    np.testing.assert_allclose(
        ActuatorModel(0.4, 1.3, 1e-9, 0, 0).zoh_coefficients(0.01),
        ActuatorModel(0.4, 1.3, 0.0, 0, 0).zoh_coefficients(0.01),
        rtol=1e-8,
    )


def test_casadi_matrix_equals_the_numpy_matrix() -> None:
    import casadi

    k, b1, b2 = casadi.SX.sym("k"), casadi.SX.sym("b1"), casadi.SX.sym("b2")
    symbolic = closed_loop_matrix_casadi(k, (b1, b2), "discrete", H, 2, WHEEL)
    evaluate = casadi.Function("A", [k, b1, b2], [symbolic])
    np.testing.assert_allclose(
        np.array(evaluate(12.0, 0.9, 50.0)),
        closed_loop_matrix(12.0, (0.9, 50.0), "discrete", H, 2, WHEEL),
        rtol=0,
        atol=1e-15,
    )


def test_max_stable_delay_is_the_edge_of_stability() -> None:
    gains = paper_gains()
    for actuator in (None, WHEEL):
        limit = max_stable_delay(gains, actuator)
        assert 0 <= limit < 50
        assert all(spectral_radius(gains, n, actuator) < 1 for n in range(limit + 1))
        assert spectral_radius(gains, limit + 1, actuator) >= 1
    # For the paper's (fast, discrete) observer the wheel-speed loop's lag removes delay margin.
    assert max_stable_delay(gains, WHEEL) <= max_stable_delay(gains)


def test_max_stable_delay_reports_minus_one_and_the_limit() -> None:
    # k h = 2.5 > 2: the pole 1 - h k = -1.5 leaves the unit circle without any delay.
    unstable = replace(paper_gains(), q=(250000.0, 250000.0))
    assert spectral_radius(unstable) > 1 and max_stable_delay(unstable) == -1
    # A slow loop (k = 1, observer poles at -2 rad/s) tolerates long delays.
    beta = bandwidth_to_beta(2.0, "continuous", H)
    slow = replace(paper_gains(), observer_form="continuous", q=(1.0, 1.0), beta=beta + beta)
    assert max_stable_delay(slow, limit=5) == 5


def test_paper_gains_pass_the_safety_check_with_an_ideal_actuator() -> None:
    report = check_gains(paper_gains())
    assert report.passed, report.summary()
    assert report.summary() == "passed"
    assert report.spectral_radius == pytest.approx(1 - H * math.sqrt(200))
    assert report.max_stable_delay == max_stable_delay(paper_gains())
    assert SafetyReport.from_dict(report.to_dict()) == report


def test_safety_check_refuses_a_delay_the_loop_cannot_take() -> None:
    limit = max_stable_delay(paper_gains())
    report = check_gains(paper_gains(), delay_samples=limit)
    assert not report.passed
    assert [c.name for c in report.failures] == ["delay_robustness"]
    assert "unstable" in report.summary()


def test_safety_check_with_the_wheel_speed_loop() -> None:
    report = check_gains(paper_gains(), actuator=[WHEEL, WHEEL])
    assert report.actuator_included
    assert report.actuator_spectral_radius == pytest.approx(
        spectral_radius(paper_gains(), 0, WHEEL)
    )
    assert report.actuator_max_stable_delay == max_stable_delay(paper_gains(), WHEEL)
    assert SafetyReport.from_dict(report.to_dict()) == report


def test_safety_check_refuses_the_lightly_damped_continuous_reading() -> None:
    report = check_gains(replace(paper_gains(), observer_form="continuous"))
    assert not report.passed
    assert "observer" in [c.name for c in report.failures]
    assert "damping 0.061" in report.summary()


@pytest.mark.parametrize(
    ("change", "name"),
    [
        ({"q": (-1.0, 200.0)}, "lqr_gain"),
        ({"beta": (1.0, 0.0, 1.0, 66.0)}, "observer"),
        ({"limits": ControllerLimits(min_x_m=0.6)}, "limits"),
        ({"limits": ControllerLimits(max_linear_speed_m_s=math.nan)}, "limits"),
        ({"sample_rate_hz": 0.0}, "sample_rate"),
        ({"q": (1e6, 1e6)}, "closed_loop"),
    ],
)
def test_safety_check_names_each_failure(change: dict[str, object], name: str) -> None:
    report = check_gains(replace(paper_gains(), **change))  # type: ignore[arg-type]
    assert not report.passed
    assert name in [c.name for c in report.failures]


def test_pid_gain_sets_are_analysed_with_the_pid_loop() -> None:
    pid = PidGains(kp=(8.0, 8.0), ki=(20.0, 20.0), kd=(0.1, 0.1), derivative_filter_hz=20.0)
    gains = GainSet(controller="pid", pid=pid)
    matrix = axis_closed_loop_matrix(gains, "y", 1)
    np.testing.assert_array_equal(matrix, pid_closed_loop_matrix(8.0, 20.0, 0.1, 20.0, H, 1))
    assert check_gains(gains).passed
    # A slow integral (zero at ki / kp = 0.25 rad/s) leaves a mode slower than the margin.
    slow = GainSet(controller="pid", pid=replace(pid, ki=(2.0, 2.0)))
    assert [c.name for c in check_gains(slow).failures] == ["closed_loop"]
    bad = GainSet(controller="pid", pid=replace(pid, kd=(-1.0, 0.1)))
    assert [c.name for c in check_gains(bad).failures] == ["pid_gains"]


def test_casadi_pid_matrix_equals_the_numpy_matrix() -> None:
    import casadi

    from mrba_tune.stability import pid_closed_loop_matrix_casadi

    kp, ki, kd = casadi.SX.sym("kp"), casadi.SX.sym("ki"), casadi.SX.sym("kd")
    symbolic = pid_closed_loop_matrix_casadi(kp, ki, kd, 20.0, H, 1, WHEEL)
    evaluate = casadi.Function("A", [kp, ki, kd], [symbolic])
    np.testing.assert_allclose(
        np.array(evaluate(8.0, 20.0, 0.1)),
        pid_closed_loop_matrix(8.0, 20.0, 0.1, 20.0, H, 1, WHEEL),
        rtol=0,
        atol=1e-15,
    )
