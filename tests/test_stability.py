"""Linearised stability on the one plant: observer poles (DESIGN.md check values), the paper's
closed-loop check values from a matrix written out here from the paper's equations, the delayed
integrator's closed-form delay margin, the drive loop against a per-sample model written out here
and against the plant's own ``advance_sample``, the linear verdict against the nonlinear
simulation, the robustness map and check_gains.

Where the expected values come from: ``_paper_matrix`` (the paper's eqs. in a few lines of numpy),
``HandLoop`` (the loop of one axis as a scalar per-sample recursion written from the docstrings of
mrba_tune.plant.drive and mrba_tune.control.controller, turned into a matrix by stepping unit
vectors), the
Jury bound ``a < 2 sin(pi / (2 (2 n + 1)))`` of ``z^(n+1) - z^n + a``, and the nonlinear
simulator. None of them calls the builders under test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.control.gains import ControllerLimits, GainSet, PidGains, paper_gains
from mrba_tune.control.stability import (
    MAP_KEYS,
    MAP_MARGIN_KEYS,
    LinearDrive,
    ObserverAnalysis,
    SafetyReport,
    actuators_from_model,
    analyse_gains,
    axis_closed_loop_matrix,
    bandwidth_to_beta,
    check_gains,
    closed_loop_matrix,
    closed_loop_matrix_casadi,
    closed_loop_poles,
    closed_loop_state_names,
    loop_margins,
    map_drive,
    max_stable_delay,
    observer_error_matrix,
    observer_poles,
    pid_closed_loop_matrix,
    pid_closed_loop_matrix_casadi,
    robustness_map,
    single_wheel_plants,
    spectral_radius,
    zoh_coefficients,
)
from mrba_tune.errors import ConfigError
from mrba_tune.ident.motor_model import first_order_step
from mrba_tune.plant.drive import DRIVE_PRESETS, DriveModel
from mrba_tune.plant.model import Plant, advance_sample, initial_drive_state
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model

H = 1.0 / 200.0
K_PAPER = math.sqrt(200.0)
BETA_PAPER = (1.0, 200.0 / 3.0)
#: The nominal wheel (robot.NOMINAL_WHEEL_PARAMETERS) without Coulomb friction: linear.
MODEL = nominal_motor_model(coulomb_friction=0.0)
J, K_U, B = 0.5, 0.925, 2.0


def plant_with(drive: str | DriveModel, delay: int = 0, model: object = MODEL) -> Plant:
    chosen = DRIVE_PRESETS[drive] if isinstance(drive, str) else drive
    return Plant.build(model, RobotConfig(drive=chosen), delay_samples=delay)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# Independent models written out in this file
# --------------------------------------------------------------------------------------------


def _paper_matrix(delay: int, observer_input: str = "command") -> np.ndarray:
    """The paper's loop on one axis (eqs. 3-14, discrete per-step LESO gains), ideal actuator,
    state [x, x_hat, d_hat, v[k-1], ..., v[k-n]], written entry by entry."""
    k, (b1, b2), h, n = K_PAPER, BETA_PAPER, H, delay
    m = 3 + n
    a = np.zeros((m, m))
    v = np.zeros(m)  # v = -k x - d_hat as a row
    v[0], v[2] = -k, -1.0
    applied = v if n == 0 else np.eye(m)[2 + n]
    fed = v if observer_input == "command" else applied
    a[0] = np.eye(m)[0] + h * applied  # x' = x + h v[k - n]
    # x_hat' = x_hat + h (v_o + d_hat) - b1 (x_hat - x);  d_hat' = d_hat - b2 (x_hat - x)
    a[1] = np.eye(m)[1] + h * (fed + np.eye(m)[2]) - b1 * (np.eye(m)[1] - np.eye(m)[0])
    a[2] = np.eye(m)[2] - b2 * (np.eye(m)[1] - np.eye(m)[0])
    if n:
        a[3] = v
        for j in range(4, 3 + n):
            a[j, j - 1] = 1.0
    return a


def _radius(matrix: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


@dataclass(frozen=True)
class HandDrive:
    """The wheel-speed loop as drive.py's docstring states it (one wheel, SI units)."""

    rate_hz: float
    bandwidth_rad_s: float
    exact: bool
    filter_hz: float
    feedforward: bool = True
    inertia: float = J
    input_gain: float = K_U
    viscous: float = B

    @property
    def ticks(self) -> int:
        return round(self.rate_hz / 200.0)


@dataclass(frozen=True)
class HandLoop:
    """One axis of the loop as a scalar per-sample recursion. State layout (fixed, unused entries
    stay 0): [x, x_hat, d_hat, v[k-n] .. v[k-1], x_prev, w, s_last, w_f, I]."""

    k: float
    beta: tuple[float, float]
    delay: int
    observer_input: str
    drive: HandDrive | None = None
    form: str = "discrete"

    @property
    def size(self) -> int:
        return 3 + self.delay + 5

    def step(self, s: list[float]) -> list[float]:
        n = self.delay
        x, x_hat, d_hat = s[0], s[1], s[2]
        history = list(s[3 : 3 + n])  # oldest first
        x_prev, w, s_last, w_f, integral = s[3 + n :]
        v = -self.k * x - d_hat
        applied = history[0] if n else v
        history = [*history[1:], v] if n else []
        if self.observer_input == "applied":
            v_o = applied
        elif self.observer_input == "command":
            v_o = v
        else:
            v_o = (x - x_prev) / H
        e = x_hat - x
        if self.form == "discrete":
            x_hat_next = x_hat + H * (v_o + d_hat) - self.beta[0] * e
            d_hat_next = d_hat - self.beta[1] * e
        else:
            x_hat_next = x_hat + H * (v_o + d_hat - self.beta[0] * e)
            d_hat_next = d_hat - H * self.beta[1] * e
        if self.drive is None:  # no drive states (they stay 0: eigenvalues 0)
            x_next = x + H * applied
            w = s_last = w_f = integral = 0.0
        else:
            d = self.drive
            period = 1.0 / d.rate_hz
            kp = d.bandwidth_rad_s * d.inertia / d.input_gain
            ki = kp * d.viscous / d.inertia
            memory = math.exp(-2 * math.pi * d.filter_hz * period) if d.filter_hz else 0.0
            decay = math.exp(-d.viscous / d.inertia * period)
            x_next = x
            for _ in range(d.ticks):
                estimate = w if d.exact else s_last / period
                w_f = memory * w_f + (1 - memory) * estimate if memory else estimate
                error = applied - w_f
                voltage = kp * error + ki * integral
                if d.feedforward:
                    voltage += d.viscous / d.input_gain * applied
                integral += period * error
                w_inf = d.input_gain * voltage / d.viscous
                s_last = w_inf * period + (w - w_inf) * (1 - decay) * d.inertia / d.viscous
                w = w_inf + (w - w_inf) * decay
                x_next += s_last
        return [x_next, x_hat_next, d_hat_next, *history, x, w, s_last, w_f, integral]

    def matrix(self) -> np.ndarray:
        columns = [self.step(list(np.eye(self.size)[i])) for i in range(self.size)]
        return np.array(columns).T

    def radius(self) -> float:
        return _radius(self.matrix())


def hand_paper(
    delay: int, observer_input: str = "command", drive: HandDrive | None = None
) -> float:
    return HandLoop(K_PAPER, BETA_PAPER, delay, observer_input, drive).radius()


def hand_max_delay(observer_input: str, drive: HandDrive | None, limit: int = 40) -> int:
    for n in range(limit + 1):
        if hand_paper(n, observer_input, drive) >= 1.0:
            return n - 1
    return limit


HAND_DRIVES = {
    "paper": HandDrive(1000.0, 200.0, exact=True, filter_hz=0.0),
    "default": HandDrive(1000.0, 60.0, exact=False, filter_hz=50.0),
    "pi-200hz": HandDrive(200.0, 30.0, exact=False, filter_hz=0.0),
}


# --------------------------------------------------------------------------------------------
# Observer poles (DESIGN.md)
# --------------------------------------------------------------------------------------------


def test_discrete_reading_of_the_paper_gains_has_the_design_check_values() -> None:
    reading = observer_poles(paper_gains()).reading("x", "discrete")
    # z^2 - z + 1/3 = 0: z = 1/2 +/- j/(2 sqrt 3) = 0.5 +/- 0.2887j, |z| = 1/sqrt 3
    expected_z = [complex(0.5, -0.5 / math.sqrt(3)), complex(0.5, 0.5 / math.sqrt(3))]
    np.testing.assert_allclose(reading.z_poles, expected_z, rtol=0, atol=1e-12)
    assert round(reading.z_poles[1].imag, 4) == 0.2887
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
    # s^2 + s + 200/3 = 0: s = -0.5 +/- j sqrt(200/3 - 1/4) = -0.5 +/- 8.150j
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
    # w * w and w**2 may differ in the last bit: compare to rounding.
    assert (beta_1, beta_2) == pytest.approx((2 * bandwidth, bandwidth**2), rel=1e-15)
    np.testing.assert_allclose(np.roots([1, beta_1, beta_2]), [-bandwidth] * 2, rtol=1e-6)


def test_bandwidth_rejects_an_unknown_form() -> None:
    with pytest.raises(ValueError, match="unknown observer form 'euler'"):
        bandwidth_to_beta(10.0, "euler", H)


# --------------------------------------------------------------------------------------------
# The paper's check values, ideal actuator
# --------------------------------------------------------------------------------------------


def test_the_paper_check_values_from_the_paper_equations_written_out() -> None:
    # Issue 10's check values: paper gains, discrete form, LESO fed the computed v, ideal
    # actuator: 0.9293, 0.9305, 0.9798 at 0, 1, 2 samples of delay.
    hand = [_radius(_paper_matrix(n)) for n in range(4)]
    assert [round(r, 4) for r in hand[:3]] == [0.9293, 0.9305, 0.9798]
    assert hand[3] > 1.0  # 1.0324: unstable from 3 samples on
    gains = paper_gains()
    assert gains.observer_input == "command"
    for n in range(4):
        assert spectral_radius(gains, n) == pytest.approx(hand[n], abs=1e-12)
    # Without delay the poles separate: 1 - h k and the observer's 0.5 +/- 0.2887j.
    assert hand[0] == pytest.approx(1 - H * K_PAPER, abs=1e-12)
    # The scalar recursion agrees with the entry-by-entry matrix.
    assert hand_paper(2) == pytest.approx(hand[2], abs=1e-12)


def test_max_stable_delay_of_the_paper_gains_ideal_actuator() -> None:
    # From the written-out matrix: stable at 0, 1, 2 (0.9798), unstable at 3 (1.0324).
    expected = max(n for n in range(4) if all(_radius(_paper_matrix(m)) < 1 for m in range(n + 1)))
    assert expected == 2
    assert max_stable_delay(paper_gains()) == 2
    assert max_stable_delay(paper_gains(), limit=1) == 1


def test_the_applied_input_separates_observer_and_delayed_integrator() -> None:
    # With v_o = v[k - n] the observer error obeys its own dynamics, so the poles are the
    # observer's (|z| = 1/sqrt 3) and the roots of z^(n+1) - z^n + h k (Jury: stable iff
    # h k < 2 sin(pi / (2 (2 n + 1)))). For h k = 0.0707 that allows n = 21, not 22.
    gains = paper_gains(observer_input="applied")
    a = H * K_PAPER
    for n in (0, 1, 3, 8):
        roots = np.roots([1.0, -1.0] + [0.0] * (n - 1) + [a]) if n else np.array([1 - a])
        expected = max(1 / math.sqrt(3), float(np.max(np.abs(roots))))
        assert spectral_radius(gains, n) == pytest.approx(expected, abs=1e-9)
    jury = max(n for n in range(60) if a < 2 * math.sin(math.pi / (2 * (2 * n + 1))))
    assert jury == 21
    assert max_stable_delay(gains) == jury


def test_max_stable_delay_reports_minus_one_and_the_limit() -> None:
    # k h = 2.5 > 2: the pole 1 - h k = -1.5 leaves the unit circle without any delay.
    unstable = replace(paper_gains(), q=(250000.0, 250000.0))
    assert spectral_radius(unstable) == pytest.approx(1.5, abs=1e-12)
    assert max_stable_delay(unstable) == -1
    # A slow loop (k = 1, observer poles at -2 rad/s) tolerates long delays.
    beta = bandwidth_to_beta(2.0, "continuous", H)
    slow = replace(paper_gains(), observer_form="continuous", q=(1.0, 1.0), beta=beta + beta)
    assert max_stable_delay(slow, limit=5) == 5


# --------------------------------------------------------------------------------------------
# The loop on the plant: builders against the written-out recursion and the plant itself
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("drive", ["ideal", "paper", "default", "pi-200hz"])
@pytest.mark.parametrize("observer_input", ["applied", "command", "measured"])
@pytest.mark.parametrize("delay", [0, 2])
def test_the_spectral_radius_equals_the_written_out_loop(
    drive: str, observer_input: str, delay: int
) -> None:
    hand = hand_paper(delay, observer_input, HAND_DRIVES.get(drive))
    gains = paper_gains(observer_input=observer_input)
    assert spectral_radius(gains, delay, plant_with(drive)) == pytest.approx(hand, abs=1e-9)


def test_the_paper_gains_pass_or_fail_with_each_drive() -> None:
    # Values from the written-out loop on the nominal wheel (J = 0.5, k_u = 0.925, b = 2).
    command = {
        name: [hand_paper(n, "command", d) for n in range(3)] for name, d in HAND_DRIVES.items()
    }
    # pi-200hz, the first release's 30 rad/s loop: 0.9976 at 0 delay (stable), 1.0269 at 1.
    assert [round(r, 4) for r in command["pi-200hz"][:2]] == [0.9976, 1.0269]
    # default (1 kHz, 60 rad/s, filtered difference): stable at 0 only; paper drive: 0 and 1.
    assert [round(r, 4) for r in command["default"][:2]] == [0.9814, 1.0133]
    assert [round(r, 4) for r in command["paper"]] == [0.9805, 0.9805, 1.0207]
    expected_delay = {"ideal": 2, "paper": 1, "default": 0, "pi-200hz": 0}
    for name, n in expected_delay.items():
        assert hand_max_delay("command", HAND_DRIVES.get(name), limit=4) == n
        assert max_stable_delay(paper_gains(), plant_with(name), limit=4) == n
        report = check_gains(paper_gains(), 0, plant_with(name))
        # The gain-file check also needs one extra sample of delay (ideal and paper have it) and
        # the margin floors: the paper drive misses the disk-margin floor (0.50 < 0.536).
        assert report.passed == (name == "ideal"), (name, report.summary())
        if name == "paper":
            assert [c.name for c in report.failures] == ["disk_margin"]
            assert 0.45 < report.failures[0].value < 0.536  # type: ignore[operator]
    # With the 100 rad/s version of the 200 Hz loop one sample of delay is tolerated.
    faster = replace(HAND_DRIVES["pi-200hz"], bandwidth_rad_s=100.0)
    assert hand_max_delay("command", faster, limit=4) == 1
    plant = plant_with(replace(DRIVE_PRESETS["pi-200hz"], bandwidth_rad_s=100.0))
    assert max_stable_delay(paper_gains(), plant, limit=4) == 1


def _advance_sample_run(
    drive: DriveModel, observer_input: str, delay: int, steps: int, form: str = "discrete"
) -> list[float]:
    """The loop of one axis with the plant's own advance_sample as the base (straight line,
    both wheels on the same reference, no saturation, exact encoders), the controller and LESO
    written out."""
    plant = plant_with(replace(drive, saturation=False), delay)
    r = plant.wheel_radius_m
    k, (b1, b2) = 9.0, (0.8, 40.0)
    x, x_hat, d_hat, x_prev = 0.03, 0.01, -0.2, 0.03
    history = [0.0] * delay
    pose = np.zeros((1, 3))
    state = initial_drive_state(np.zeros((1, 2)), plant)
    xs = []
    for _ in range(steps):
        xs.append(x)
        v = -k * x - d_hat
        history.append(v)
        applied = history.pop(0)
        v_o = {"applied": applied, "command": v, "measured": (x - x_prev) / H}[observer_input]
        e = x_hat - x
        if form == "discrete":
            x_hat, d_hat = x_hat + H * (v_o + d_hat) - b1 * e, d_hat - b2 * e
        else:
            x_hat, d_hat = x_hat + H * (v_o + d_hat - b1 * e), d_hat - H * b2 * e
        outcome = advance_sample(pose, state, np.full((1, 2), applied / r), plant, False)
        x_prev, x = x, x + float(outcome.pose[0, 0] - pose[0, 0])
        pose, state = outcome.pose, outcome.state
    return xs


@pytest.mark.parametrize(
    ("drive", "observer_input", "delay", "form"),
    [
        ("ideal", "applied", 1, "discrete"),
        ("ideal", "measured", 0, "continuous"),
        ("paper", "command", 2, "discrete"),
        ("default", "applied", 2, "discrete"),
        ("default", "measured", 1, "continuous"),
        ("pi-200hz", "command", 0, "discrete"),
        ("pi-200hz", "measured", 3, "discrete"),
    ],
)
def test_the_matrix_mirrors_the_plant_advance_sample(
    drive: str, observer_input: str, delay: int, form: str
) -> None:
    model = DRIVE_PRESETS[drive]
    plant = plant_with(model, delay)
    matrix = closed_loop_matrix(
        9.0, (0.8, 40.0), form, H, delay, plant, observer_input=observer_input
    )
    names = closed_loop_state_names(delay, plant, observer_input=observer_input)
    assert matrix.shape == (len(names), len(names))
    initial = {"x": 0.03, "x_hat": 0.01, "d_hat": -0.2, "x_previous": 0.03}
    state = np.array([initial.get(name, 0.0) for name in names])
    got = []
    for _ in range(150):
        got.append(state[0])
        state = matrix @ state
    expected = _advance_sample_run(model, observer_input, delay, 150, form)
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-12)


def test_the_linear_drive_has_the_states_its_settings_need() -> None:
    assert LinearDrive.from_plant(plant_with("paper")).names == ("wheel_speed", "drive_integral")
    assert LinearDrive.from_plant(plant_with("default")).names == (
        "wheel_speed",
        "wheel_angle_step",
        "speed_filter",
        "drive_integral",
    )
    with pytest.raises(ValueError, match="ideal drive"):
        LinearDrive.from_plant(plant_with("ideal"))
    # Steady state: a constant reference held, the wheel ends at the reference (integral action).
    drive = LinearDrive.from_plant(plant_with("default"))
    m = len(drive.names)
    steady = np.linalg.solve(np.eye(m) - drive.state_matrix, drive.input_vector)
    assert steady[0] == pytest.approx(1.0, abs=1e-9)
    assert float(drive.output_vector @ steady + drive.feedthrough) == pytest.approx(H, abs=1e-12)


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

    a, g, c1, c2 = zoh_coefficients(0.4, 1.3, 0.9, 0.01)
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
    assert zoh_coefficients(0.4, 1.3, 0.0, 0.01) == pytest.approx(
        (1.0, 1.3 / 0.4 * 0.01, 0.01, 1.3 / 0.4 * 0.01**2 / 2), rel=1e-12
    )
    np.testing.assert_allclose(
        zoh_coefficients(0.4, 1.3, 1e-9, 0.01), zoh_coefficients(0.4, 1.3, 0.0, 0.01), rtol=1e-8
    )


@pytest.mark.parametrize("observer_input", ["applied", "command", "measured"])
def test_casadi_matrix_equals_the_numpy_matrix(observer_input: str) -> None:
    import casadi

    plant = plant_with("default")
    k, b1, b2 = casadi.SX.sym("k"), casadi.SX.sym("b1"), casadi.SX.sym("b2")
    symbolic = closed_loop_matrix_casadi(
        k, (b1, b2), "discrete", H, 2, plant, observer_input=observer_input
    )
    evaluate = casadi.Function("A", [k, b1, b2], [symbolic])
    np.testing.assert_allclose(
        np.array(evaluate(12.0, 0.9, 50.0)),
        closed_loop_matrix(
            12.0, (0.9, 50.0), "discrete", H, 2, plant, observer_input=observer_input
        ),
        rtol=0,
        atol=1e-15,
    )


def test_casadi_pid_matrix_equals_the_numpy_matrix() -> None:
    import casadi

    plant = plant_with("pi-200hz")
    kp, ki, kd = casadi.SX.sym("kp"), casadi.SX.sym("ki"), casadi.SX.sym("kd")
    symbolic = pid_closed_loop_matrix_casadi(kp, ki, kd, 20.0, H, 1, plant)
    evaluate = casadi.Function("A", [kp, ki, kd], [symbolic])
    np.testing.assert_allclose(
        np.array(evaluate(8.0, 20.0, 0.1)),
        pid_closed_loop_matrix(8.0, 20.0, 0.1, 20.0, H, 1, plant),
        rtol=0,
        atol=1e-15,
    )


def test_different_wheels_are_each_analysed_on_both_sides() -> None:
    from mrba_tune.ident.motor_model import MotorModel

    # The right wheel alone (J = 0.25) makes the 200 Hz loop unstable; the left (J = 0.5) not.
    left, right = nominal_motor_model(inertia=0.5), nominal_motor_model(inertia=0.25)
    model = MotorModel(
        "first-order", 200.0, {"left": left.channels["left"], "right": right.channels["left"]}
    )
    plant = plant_with("pi-200hz", model=model)
    singles = single_wheel_plants(plant)
    assert [float(p.inertia[0]) for p in singles] == [0.5, 0.25]
    assert all(p.inertia[0] == p.inertia[1] for p in singles)
    light = replace(HAND_DRIVES["pi-200hz"], inertia=0.25)
    assert hand_paper(0, "command", HAND_DRIVES["pi-200hz"]) < 1 < hand_paper(0, "command", light)
    assert spectral_radius(paper_gains(), 0, plant) == pytest.approx(
        hand_paper(0, "command", light), abs=1e-9
    )
    assert max_stable_delay(paper_gains(), plant) == -1
    same = plant_with("default")
    assert len(single_wheel_plants(same)) == 1 and single_wheel_plants(same)[0] is same
    # The deprecated wrapper gives the same per-wheel plants.
    assert [float(p.inertia[0]) for p in actuators_from_model(model, RobotConfig())] == [0.5, 0.25]


def test_the_plant_must_run_at_the_gains_rate() -> None:
    plant = Plant.build(MODEL, RobotConfig(controller_rate_hz=100.0, drive=DRIVE_PRESETS["paper"]))
    with pytest.raises(ConfigError, match="200.0 Hz but the plant's controller runs at 100.0 Hz"):
        spectral_radius(paper_gains(), 0, plant)
    with pytest.raises(ValueError, match="controller period"):
        closed_loop_matrix(K_PAPER, BETA_PAPER, "discrete", H, 0, plant)
    with pytest.raises(ConfigError, match="observer input 'aplied' unknown"):
        spectral_radius(paper_gains(), 0, observer_input="aplied")


def test_the_plant_delay_is_the_default_delay() -> None:
    plant = plant_with("ideal", delay=2)
    assert spectral_radius(paper_gains(), plant=plant) == pytest.approx(
        _radius(_paper_matrix(2)), abs=1e-12
    )
    delayed = replace(paper_gains(), delay_samples=1)
    assert spectral_radius(delayed) == pytest.approx(_radius(_paper_matrix(1)), abs=1e-12)


# --------------------------------------------------------------------------------------------
# The linear verdict against the nonlinear simulation
# --------------------------------------------------------------------------------------------


def test_linear_verdict_and_nonlinear_simulation_agree_on_stability() -> None:
    # A 5 mm nudge of a standing person; no voltage limit, limits far away, no Coulomb friction,
    # exact sensors: the simulated loop is linear until the error is large, so an unstable
    # linear loop grows the error well past the nudge and a stable one decays it to nothing.
    from mrba_tune.data.trajectories import HumanTrajectory
    from mrba_tune.sim.closed_loop import simulate_batch

    t = np.arange(0.0, 2.0, H)
    nudge = 0.005 * np.clip((t - 0.1) / 0.2, 0.0, 1.0)
    trajectory = HumanTrajectory("nudge", t, nudge, 0 * t, 0 * t, 200.0, 0.1)
    limits = ControllerLimits(max_linear_speed_m_s=50.0, max_angular_speed_rad_s=50.0)
    inputs = ("applied", "command", "measured")
    gain_sets = [replace(paper_gains(observer_input=o), limits=limits) for o in inputs]
    verdicts = {True: 0, False: 0}
    for bandwidth, delay in ((None, 3), (20.0, 1), (60.0, 1), (200.0, 2)):
        drive = (
            DRIVE_PRESETS["ideal"]
            if bandwidth is None
            else replace(DRIVE_PRESETS["default"], bandwidth_rad_s=bandwidth, saturation=False)
        )
        robot = RobotConfig(drive=drive, delay_samples=delay)
        plant = Plant.build(MODEL, robot)
        runs = simulate_batch(
            [trajectory], MODEL, gain_sets, robot, ideal_sensors=True, record=("error_m",)
        ).runs
        for gains, (result,) in zip(gain_sets, runs, strict=True):
            linear = spectral_radius(gains, delay, plant) < 1.0
            end = float(np.max(np.abs(result.error_m[-100:])))  # the last 0.5 s
            case = (bandwidth, delay, gains.observer_input, end)
            if linear:
                assert result.stable and end < 1e-4, case
            else:
                assert not result.stable or end > 0.02, case
            verdicts[linear] += 1
    assert verdicts[True] >= 5 and verdicts[False] >= 5  # both verdicts are exercised


# --------------------------------------------------------------------------------------------
# The robustness map and the analysis
# --------------------------------------------------------------------------------------------


def test_robustness_map_entries_and_values() -> None:
    plant = plant_with("pi-200hz")
    rows = robustness_map(
        paper_gains(), plant, (None, 30.0, 100.0), (0, 1, 2), ("command", "applied")
    )
    assert len(rows) == 3 * 3 * 2
    assert all(tuple(row) == MAP_KEYS + MAP_MARGIN_KEYS for row in rows)
    # The margins of an entry are those of its loop; an unstable entry has none.
    entry = next(r for r in rows if r["drive_bandwidth_rad_s"] is None and r["delay_samples"] == 1)
    assert entry["disk_margin"] == loop_margins(
        paper_gains(observer_input=entry["observer_input"]), 1
    ).worst("disk_margin")
    unstable = [r for r in rows if not r["stable"]]
    assert unstable and all(r["disk_margin"] == 0.0 and r["peak_gain_s"] is None for r in unstable)
    table = {(r["drive_bandwidth_rad_s"], r["delay_samples"], r["observer_input"]): r for r in rows}
    ideal = [table[(None, n, "command")]["spectral_radius"] for n in range(3)]
    np.testing.assert_allclose(ideal, [_radius(_paper_matrix(n)) for n in range(3)], atol=1e-12)
    # The 30 rad/s column is the settings' 200 Hz loop itself: 0.9976 stable, 1.0269 unstable.
    assert table[(30.0, 0, "command")]["spectral_radius"] == pytest.approx(
        hand_paper(0, "command", HAND_DRIVES["pi-200hz"]), abs=1e-9
    )
    assert table[(30.0, 0, "command")]["stable"] is True
    assert table[(30.0, 1, "command")]["stable"] is False
    faster = replace(HAND_DRIVES["pi-200hz"], bandwidth_rad_s=100.0)
    assert table[(100.0, 1, "applied")]["spectral_radius"] == pytest.approx(
        hand_paper(1, "applied", faster), abs=1e-9
    )
    assert all(row["stable"] == (row["spectral_radius"] < 1) for row in rows)


def test_map_columns_keep_the_settings_speed_loop() -> None:
    default = map_drive(plant_with("default"), 30.0)
    assert (default.rate_hz, default.speed_filter_hz, default.bandwidth_rad_s) == (
        1000.0,
        50.0,
        30.0,
    )
    assert map_drive(plant_with("default"), None).ideal
    # An ideal settings drive takes the default preset's speed loop for the bandwidth columns.
    from_ideal = map_drive(plant_with("ideal"), 100.0)
    assert (from_ideal.kind, from_ideal.rate_hz, from_ideal.bandwidth_rad_s) == (
        "speed-loop",
        1000.0,
        100.0,
    )


def test_analyse_gains_on_the_paper_drive() -> None:
    analysis = analyse_gains(
        paper_gains(), plant_with("paper"), bandwidths=(None, 200.0), delays=(0, 1)
    )
    assert analysis.observer_input == "command"
    assert analysis.spectral_radius == pytest.approx(
        hand_paper(0, "command", HAND_DRIVES["paper"]), abs=1e-9
    )
    assert analysis.max_stable_delay == 1
    assert analysis.spectral_radius_ideal == pytest.approx(_radius(_paper_matrix(0)), abs=1e-12)
    assert analysis.max_stable_delay_ideal == 2
    assert [c.name for c in analysis.safety.failures] == ["disk_margin"]  # 0.50 < 0.536
    assert analysis.margins is not None and analysis.margins_ideal is not None
    assert analysis.margins.worst("disk_margin") < analysis.margins_ideal.worst("disk_margin")  # type: ignore[operator]
    content = analysis.to_dict()
    assert content["margins"]["disk_margin"] == analysis.margins.worst("disk_margin")
    assert content["schema"] == "mrba-tune/analysis/1"
    assert len(content["map"]) == 2 * 2 * 4  # drives x delays x observer inputs
    assert content["observer_poles"]["form"] == "discrete"


# --------------------------------------------------------------------------------------------
# The safety check
# --------------------------------------------------------------------------------------------


def test_paper_gains_pass_the_safety_check_with_an_ideal_actuator() -> None:
    report = check_gains(paper_gains())
    assert report.passed, report.summary()
    assert report.summary() == "passed"
    assert report.spectral_radius == pytest.approx(1 - H * K_PAPER, abs=1e-12)
    assert report.max_stable_delay == 2  # the written-out matrix: 0.9798 at 2, 1.0324 at 3
    assert report.observer_spectral_radius == pytest.approx(1 / math.sqrt(3), abs=1e-12)
    assert report.observer_input == "command"
    assert not report.actuator_included
    assert SafetyReport.from_dict(report.to_dict()) == report


def test_safety_check_refuses_a_delay_the_loop_cannot_take() -> None:
    # Stable at 2 samples, but the check also asks for one extra: 3 is unstable (1.0324).
    report = check_gains(paper_gains(), delay_samples=2)
    assert not report.passed
    margins = ["disk_margin", "gain_margin", "phase_margin", "delay_margin"]
    assert [c.name for c in report.failures] == ["delay_robustness", *margins]
    late = report.failures[0].value
    assert late == pytest.approx(_radius(_paper_matrix(3)), abs=1e-12)
    assert "unstable" in report.summary()
    # At 1 sample the loop takes one more (radius 0.9798 at 2) but misses the margin floors:
    # phase margin 29.2 deg, gain margin 4.3 dB, disk 0.383; its delay margin 1.30 > 1 passes.
    one = check_gains(paper_gains(), delay_samples=1)
    assert [c.name for c in one.failures] == margins[:3]


def test_safety_check_with_the_drive() -> None:
    plant = plant_with("pi-200hz")
    report = check_gains(paper_gains(), plant=plant)
    assert report.actuator_included
    hand = HAND_DRIVES["pi-200hz"]
    assert report.actuator_spectral_radius == pytest.approx(
        hand_paper(0, "command", hand), abs=1e-9
    )
    assert round(report.actuator_spectral_radius, 4) == 0.9976
    assert report.actuator_max_stable_delay == 0  # 1.0269 at one sample
    margins = ["disk_margin", "gain_margin", "phase_margin", "delay_margin"]
    assert [c.name for c in report.failures] == ["delay_robustness", *margins]
    assert report.failures[0].value == pytest.approx(hand_paper(1, "command", hand), abs=1e-9)
    assert SafetyReport.from_dict(report.to_dict()) == report
    # The former keyword and a sequence of plants (one per wheel) give the same report.
    assert check_gains(paper_gains(), actuator=[plant, plant]) == report
    # A plant with the ideal drive adds no drive check.
    assert not check_gains(paper_gains(), plant=plant_with("ideal")).actuator_included
    # The applied input tolerates what the command input cannot on the paper drive.
    # (Both miss the margin floors: an extra delay the controller does not know of is what
    # the margins measure.)
    applied = check_gains(paper_gains(observer_input="applied"), 3, plant_with("paper"))
    assert {c.name for c in applied.failures} <= set(margins), applied.summary()
    command = check_gains(paper_gains(), 3, plant_with("paper"))
    assert "delay_robustness" in [c.name for c in command.failures]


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
    # Both axes, one plant: 2 x (4 + 1) poles.
    assert closed_loop_poles(gains, 1).shape == (10,)


# --------------------------------------------------------------------------------------------
# The closed loop as a python-control StateSpace
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("delay", [0, 2])
def test_closed_loop_state_space_poles_are_the_stability_eigenvalues(delay: int) -> None:
    from mrba_tune.control.stability import closed_loop_state_space

    gains = paper_gains()
    poles = closed_loop_poles(gains, delay)
    size = poles.size // 2
    for index, axis in enumerate(("x", "y")):
        system = closed_loop_state_space(gains, axis, delay)
        assert system.dt == pytest.approx(1 / 200.0) and system.ninputs == system.noutputs == 1
        mine = np.sort_complex(np.asarray(system.poles()))
        expected = np.sort_complex(poles[index * size : (index + 1) * size])
        np.testing.assert_allclose(mine, expected, atol=1e-12)


def test_closed_loop_state_space_with_a_speed_loop_drive_has_the_drive_poles() -> None:
    from mrba_tune.control.stability import closed_loop_state_space
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig, nominal_motor_model

    plant = Plant.build(nominal_motor_model(), RobotConfig())
    assert not plant.drive.ideal
    gains = paper_gains()
    system = closed_loop_state_space(gains, "x", 0, plant)
    poles = closed_loop_poles(gains, 0, plant)
    np.testing.assert_allclose(
        np.sort_complex(np.asarray(system.poles())),
        np.sort_complex(poles[: system.nstates]),
        atol=1e-10,
    )


def test_closed_loop_state_space_step_response_of_a_p_controller() -> None:
    # Ideal actuator, no delay, PID with kp only: e[k+1] = e[k] + h (d - kp e[k]), so a unit step
    # of the human's velocity gives e[k] = (1 - (1 - h kp)^k) / kp, settling at 1 / kp.
    import control

    from mrba_tune.control.stability import closed_loop_state_space
    from mrba_tune.tuner.pid_baseline import pid_gain_set

    kp, h = 4.0, 1 / 200.0
    system = closed_loop_state_space(pid_gain_set(kp, 0.0, 0.0), "y", 0)
    time_s = np.arange(0, 400) * h
    response = control.step_response(system, time_s)
    k = np.arange(400)
    np.testing.assert_allclose(
        np.ravel(response.outputs), (1 - (1 - h * kp) ** k) / kp, rtol=1e-10, atol=1e-14
    )


def test_closed_loop_state_space_of_the_proposed_law_rejects_a_constant_disturbance() -> None:
    # Steady state of the LESO loop under a constant d: d_hat = d, v = -d, so e = 0 (DC gain 0).
    from mrba_tune.control.stability import closed_loop_state_spaces

    systems = closed_loop_state_spaces(paper_gains(), 1)
    for system in systems.values():
        assert abs(float(system.dcgain())) < 1e-9
    with pytest.raises(ValueError, match="axis 'z' unknown"):
        from mrba_tune.control.stability import closed_loop_state_space

        closed_loop_state_space(paper_gains(), "z")
