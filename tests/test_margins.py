"""Loop margins at the plant input against independent calculations.

Hand-derived single-axis loops (ideal actuator, h = 1 / 200 s):

- Proportional law on the integrator: v = -kp e, x[k+1] = x[k] + h (u + d), so
  ``L(z) = kp h / (z - 1)``. With z = e^{j theta}, |z - 1| = 2 sin(theta / 2) and
  arg(z - 1) = (pi + theta) / 2: the gain crossover is theta_c = 2 asin(kp h / 2), the phase
  margin pi / 2 - theta_c / 2, the delay margin (pi / 2 - theta_c / 2) / theta_c samples, and L
  is real and negative only at theta = pi, where L = -kp h / 2: gain margin 2 / (kp h).
- The paper's law with the discrete LESO fed the computed v. Since v + d_hat = -k x, the LESO
  gives x_hat = (b1 - h k) / (z - 1 + b1) x and d_hat = b2 (z - 1 + h k) / ((z - 1)(z - 1 + b1)) x,
  so ``L(z) = h / (z - 1) [k + b2 (z - 1 + h k) / ((z - 1)(z - 1 + b1))]`` and 1 + L = 0 is the
  characteristic polynomial of ``tests/test_cli_analyse.py``. The margins of this L are
  computed here by a separate numpy sweep (not the module's code), and the peak gain of
  d -> e = h / (z - 1) / (1 + L) likewise, and by python-control's ``norm(sys, p='inf')``.
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.control.gains import paper_gains
from mrba_tune.control.margins import (
    DISK_MARGIN_FLOOR,
    LoopMargins,
    margins_of_loop,
)
from mrba_tune.control.stability import (
    axis_closed_loop_matrix,
    check_gains,
    closed_loop_state_space,
    loop_margins,
    plant_input_loop,
    single_wheel_plants,
    spectral_radius,
)
from mrba_tune.ident.synthetic import reference_model
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig

H = 1.0 / 200.0
K = math.sqrt(200.0)
B1, B2 = 1.0, 200.0 / 3.0


def plant_with(drive: str) -> Plant:
    return Plant.build(reference_model(), RobotConfig(drive=DRIVE_PRESETS[drive]))


def paper_loop(theta: np.ndarray) -> np.ndarray:
    """The hand-derived L(e^{j theta}) of the paper's law (module docstring)."""
    z = np.exp(1j * theta)
    return H / (z - 1) * (K + B2 * (z - 1 + H * K) / ((z - 1) * (z - 1 + B1)))


def sweep_margins(loop: np.ndarray, theta: np.ndarray) -> dict[str, float]:
    """Margins of a sampled L by linear interpolation on a very dense grid (the oracle)."""
    magnitude = np.abs(loop)
    i = int(np.flatnonzero(np.diff(np.sign(magnitude - 1.0)))[0])
    f = (1.0 - magnitude[i]) / (magnitude[i + 1] - magnitude[i])
    crossover = theta[i] + f * (theta[i + 1] - theta[i])
    value = loop[i] + f * (loop[i + 1] - loop[i])
    phase = math.pi + math.atan2(value.imag, value.real)
    j = int(np.flatnonzero(np.diff(np.sign(loop.imag)) != 0)[-1])
    g = -loop.imag[j] / (loop.imag[j + 1] - loop.imag[j])
    real = loop.real[j] + g * (loop.real[j + 1] - loop.real[j])
    sensitivity = 1.0 / (1.0 + loop)
    return {
        "phase_margin_deg": math.degrees(phase),
        "gain_margin_db": -20.0 * math.log10(-real),
        "delay_margin_samples": phase / crossover,
        "disk_margin": 1.0 / float(np.max(np.abs(sensitivity - 0.5))),
        "crossover": crossover,
    }


def test_proportional_law_on_the_integrator_matches_the_closed_form() -> None:
    kp = 4.0
    # The loop written out: x[k+1] = x + h (u + d), u = -kp x + w (the PID baseline keeps an
    # unused integrator at z = 1, which the stability verdict counts as not stable).
    found = margins_of_loop(
        np.array([[1.0 - H * kp]]),
        np.array([H]),
        np.array([-kp]),
        H,
        disturbance=np.array([H]),
        error=np.array([1.0]),
    )
    crossover = 2.0 * math.asin(kp * H / 2.0)
    phase = math.pi / 2.0 - crossover / 2.0
    assert found.phase_margin_deg == pytest.approx(math.degrees(phase), abs=1e-6)
    assert found.crossover_frequency_rad_s == pytest.approx(crossover / H, rel=1e-8)
    assert found.delay_margin_samples == pytest.approx(phase / crossover, rel=1e-8)
    assert found.delay_margin_ms == pytest.approx(1000 * H * phase / crossover, rel=1e-8)
    assert found.gain_margin_db == pytest.approx(20 * math.log10(2.0 / (kp * H)), abs=1e-9)
    assert found.gain_margin_low_db is None  # no crossing with |L| > 1
    # S = (z - 1) / (z - 1 + kp h): |S - 1/2| peaks at Nyquist, (2 + kp h) / (2 (2 - kp h)).
    assert found.disk_margin == pytest.approx(2 * (2 - kp * H) / (2 + kp * H), rel=1e-9)
    # A delay of n samples gives poles of z^(n+1) - z^n + kp h: the margin is the first unstable n.
    whole = found.max_extra_delay_samples
    assert whole == math.ceil(phase / crossover) - 1
    radii = [
        float(np.max(np.abs(np.roots([1.0, -1.0] + [0.0] * (n - 1) + [kp * H]))))
        for n in (whole, whole + 1)
    ]
    assert radii[0] < 1.0 < radii[1]


def test_the_paper_loop_matches_a_separate_numpy_sweep() -> None:
    theta = np.linspace(1e-4, math.pi, 400_001)
    oracle = sweep_margins(paper_loop(theta), theta)
    found = loop_margins(paper_gains(), 0)  # ideal actuator, LESO fed the computed v
    for axis in found.axes:
        assert axis.phase_margin_deg == pytest.approx(oracle["phase_margin_deg"], abs=1e-3)
        assert axis.gain_margin_db == pytest.approx(oracle["gain_margin_db"], abs=1e-4)
        assert axis.delay_margin_samples == pytest.approx(oracle["delay_margin_samples"], rel=1e-5)
        assert axis.disk_margin == pytest.approx(oracle["disk_margin"], rel=1e-6)
        assert axis.crossover_frequency_rad_s == pytest.approx(oracle["crossover"] / H, rel=1e-6)
    # Check values: 51.6 deg, 9.6 dB, 2.30 samples (11.5 ms), disk 0.813.
    assert round(oracle["phase_margin_deg"], 1) == 51.6
    assert round(oracle["gain_margin_db"], 1) == 9.6
    assert round(oracle["delay_margin_samples"], 2) == 2.30
    assert round(oracle["disk_margin"], 3) == 0.813
    # The paper read literally does not know its delay: the delay margin at n samples of
    # computation delay is the one at 0 minus n, and the whole-sample margin is the spectral
    # radius's largest stable delay (2: 0.9798 at 2, 1.0324 at 3).
    for n in (1, 2):
        later = loop_margins(paper_gains(), n).summary()["delay_margin_samples"]
        assert later == pytest.approx(oracle["delay_margin_samples"] - n, abs=1e-6)
    assert found.summary()["max_extra_delay_samples"] == 2


def test_the_peak_gain_is_the_h_infinity_norm_of_the_channel() -> None:
    theta = np.linspace(1e-5, math.pi, 400_001)
    z = np.exp(1j * theta)
    channel = H / (z - 1) / (1.0 + paper_loop(theta))
    found = loop_margins(paper_gains(), 0).summary()["peak_gain_s"]
    assert found == pytest.approx(float(np.max(np.abs(channel))), rel=1e-6)
    ideal = closed_loop_state_space(paper_gains(), "x", 0)
    assert found == pytest.approx(float(control.norm(ideal, p="inf")), rel=1e-6)
    # With a drive the loop has poles at z = 0, which python-control's norm refuses without
    # Slycot: check against its own frequency response on a dense grid instead.
    omega = np.linspace(0.01, math.pi / H, 50_001)
    for plant, observer_input, delay in (
        (plant_with("default"), "applied", 0),
        (plant_with("paper"), "measured", 1),
        (plant_with("pi-200hz"), "command", 0),
    ):
        gains = paper_gains(observer_input=observer_input)
        sweep = max(  # the worst wheel, each on both sides
            float(np.max(np.abs(control.frequency_response(system, omega).complex)))
            for system in (
                closed_loop_state_space(gains, "x", delay, one)
                for one in single_wheel_plants(plant)
            )
        )
        axis = loop_margins(gains, delay, plant).axes[0]
        assert axis.peak_gain_s is not None
        assert sweep * (1 - 1e-9) <= axis.peak_gain_s <= sweep * (1 + 1e-4), observer_input


def test_the_loop_break_recloses_to_the_closed_loop_and_its_delay_margin() -> None:
    """The extra delay at the plant input, built as a shift register on the broken loop: the
    whole-sample delay margin is where its spectral radius crosses 1."""
    for plant, observer_input in ((None, "applied"), (plant_with("default"), "applied")):
        gains = paper_gains(observer_input=observer_input)
        a, b, c, _ = plant_input_loop(gains, "x", 0, plant)
        np.testing.assert_array_equal(a, axis_closed_loop_matrix(gains, "x", 0, plant))
        open_loop = a - np.outer(b, c)

        def radius_with(
            extra: int, open_loop: np.ndarray = open_loop, b: np.ndarray = b, c: np.ndarray = c
        ) -> float:
            m = open_loop.shape[0]
            if extra == 0:
                return float(np.max(np.abs(np.linalg.eigvals(open_loop + np.outer(b, c)))))
            size = m + extra
            big = np.zeros((size, size))
            big[:m, :m] = open_loop
            big[:m, size - 1] = b  # the plant gets the oldest register entry
            big[m, :m] = c  # the register takes the command
            for j in range(1, extra):
                big[m + j, m + j - 1] = 1.0
            return float(np.max(np.abs(np.linalg.eigvals(big))))

        whole = loop_margins(gains, 0, plant).axes[0].max_extra_delay_samples
        assert whole is not None
        assert all(radius_with(n) < 1.0 for n in range(whole + 1))
        assert radius_with(whole + 1) > 1.0


def test_margins_tell_the_drives_apart_where_the_spectral_radius_cannot() -> None:
    gains = paper_gains(observer_input="applied")
    paper, default = plant_with("paper"), plant_with("default")
    radii = [spectral_radius(gains, 0, one) for one in (paper, default)]
    assert abs(radii[0] - radii[1]) < 0.002  # both pinned by the wheel mode near 0.98
    disks = [loop_margins(gains, 0, one).summary()["disk_margin"] for one in (paper, default)]
    assert disks[0] > 2 * disks[1]  # 0.50 against 0.20
    assert 0.45 < disks[0] < 0.55 and 0.15 < disks[1] < 0.25


def test_an_unstable_loop_has_no_margins() -> None:
    found = loop_margins(paper_gains(), 3)  # 1.0324 at 3 samples
    assert not found.stable
    summary = found.summary()
    assert summary["disk_margin"] == 0.0 and summary["peak_gain_s"] is None
    assert summary["max_extra_delay_samples"] == -1


def test_margins_round_trip_and_sit_in_the_safety_report() -> None:
    found = loop_margins(paper_gains(), 0, plant_with("default"))
    assert LoopMargins.from_dict(found.to_dict()) == found
    report = check_gains(paper_gains(), 0, plant_with("default"))
    assert report.margins == found.to_dict()
    names = [c.name for c in report.failures]
    assert {"disk_margin", "gain_margin", "phase_margin", "delay_margin"} <= set(names)


@settings(max_examples=25, deadline=None)
@given(kp=st.floats(0.5, 150.0))
def test_disk_margin_bounds_the_classical_margins(kp: float) -> None:
    """The disk's gain and phase ranges lie inside the classical margins (both are true
    distances to -1; the disk asks for gain and phase at once)."""
    axis = margins_of_loop(np.array([[1.0 - H * kp]]), np.array([H]), np.array([-kp]), H)
    assert axis.disk_gain_margin_db <= axis.gain_margin_db + 1e-9  # type: ignore[operator]
    assert axis.disk_phase_margin_deg <= axis.phase_margin_deg + 1e-9  # type: ignore[operator]
    assert 0.0 < axis.disk_margin <= 2.0
    # |S - 1/2| >= |S| - 1/2, so alpha <= 1 / (Ms - 1/2) with Ms = max |S|.
    assert axis.sensitivity_peak is not None
    assert axis.disk_margin <= 1.0 / (axis.sensitivity_peak - 0.5) + 1e-9


def test_the_loop_is_marginal_at_its_gain_margin() -> None:
    """Scaling the fed-back signal by the gain margin puts the loop on the stability boundary."""
    gains = paper_gains(observer_input="command")
    a, b, c, _ = plant_input_loop(gains, "x", 0, None)
    axis = margins_of_loop(a, b, c, H)
    factor = 10 ** (axis.gain_margin_db / 20)  # type: ignore[operator]
    open_loop = a - np.outer(b, c)
    for scale, stable in ((0.999 * factor, True), (1.001 * factor, False)):
        radius = float(np.max(np.abs(np.linalg.eigvals(open_loop + scale * np.outer(b, c)))))
        assert (radius < 1.0) == stable, scale


def test_the_disk_margin_floor_is_the_30_degree_disk() -> None:
    assert math.degrees(2 * math.atan(DISK_MARGIN_FLOOR / 2)) == pytest.approx(30.0)
    assert 20 * math.log10((2 + DISK_MARGIN_FLOOR) / (2 - DISK_MARGIN_FLOOR)) == pytest.approx(
        4.77, abs=0.01
    )
