"""The drive model: presets, settings, the speed loop's response and the step fit."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.cli import main
from mrba_tune.errors import ConfigError
from mrba_tune.plant.drive import (
    DRIVE_PRESETS,
    DriveModel,
    drive_from_setting,
    fit_speed_step,
    step_response,
)
from mrba_tune.plant.model import Plant, advance_sample, initial_drive_state
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.plant.settings import load_settings_file


def test_presets_and_settings() -> None:
    assert set(DRIVE_PRESETS) == {"ideal", "paper", "default", "pi-200hz"}
    assert drive_from_setting("paper") is DRIVE_PRESETS["paper"]
    custom = drive_from_setting({"preset": "default", "bandwidth_rad_s": 80})
    assert custom.bandwidth_rad_s == 80.0 and custom.rate_hz == 1000.0
    assert custom.preset == "default (modified)"
    with pytest.raises(ConfigError, match="closest|did you mean|paper"):
        drive_from_setting("papr")
    with pytest.raises(ConfigError, match="bandwith"):
        drive_from_setting({"bandwith_rad_s": 80.0})
    with pytest.raises(ConfigError, match="finite"):
        drive_from_setting({"bandwidth_rad_s": math.nan})
    with pytest.raises(ConfigError, match="feedforward: expected true or false, found int 1"):
        drive_from_setting({"feedforward": 1})
    with pytest.raises(ConfigError, match="whole multiple"):
        DriveModel(rate_hz=1100.0).periods_per_sample(200.0)


def test_settings_file_selects_the_drive(tmp_path: Path) -> None:
    path = tmp_path / "settings.yaml"
    path.write_text("robot:\n  drive: {preset: paper, saturation: true}\n")
    settings = load_settings_file(path)
    assert settings.robot.drive == dataclasses.replace(
        DRIVE_PRESETS["paper"], saturation=True, preset="paper (modified)"
    )
    path.write_text("robot:\n  controller_rate_hz: .nan\n")
    with pytest.raises(ConfigError, match="finite"):
        load_settings_file(path)


def test_speed_loop_without_feedforward_is_the_designed_first_order_lag() -> None:
    # Pole-zero cancellation, exact speed estimate, no feed-forward and a fast drive rate: the
    # closed speed loop is bandwidth / (s + bandwidth) (continuous design), so a unit step of
    # the reference reaches 1 - exp(-bandwidth t). Coulomb friction off (it is not linear).
    drive = DriveModel(
        rate_hz=10000.0,
        bandwidth_rad_s=40.0,
        speed_estimate="exact",
        speed_filter_hz=0.0,
        feedforward=False,
        saturation=False,
        preset="custom",
    )
    model = nominal_motor_model(coulomb_friction=0.0)
    plant = Plant.build(model, RobotConfig(drive=drive), substeps=1)
    state = initial_drive_state(np.zeros((1, 2)), plant)
    pose = np.zeros((1, 3))
    reference = np.ones((1, 2))
    speeds = []
    for _ in range(40):
        outcome = advance_sample(pose, state, reference, plant, quantised=False)
        pose, state = outcome.pose, outcome.state
        speeds.append(state.wheel_speed[0, 0])
    t = np.arange(1, 41) / 200.0
    np.testing.assert_allclose(speeds, 1.0 - np.exp(-40.0 * t), atol=5e-3)


def test_ideal_drive_follows_the_command_exactly() -> None:
    plant = Plant.build(nominal_motor_model(), RobotConfig(drive=DRIVE_PRESETS["ideal"]))
    state = initial_drive_state(np.zeros((1, 2)), plant)
    # v = 1 m/s, w = 0.5 rad/s for one sample: wheel speeds (v -+ w D/2) / r, an exact arc.
    v, w, r, half = 1.0, 0.5, plant.wheel_radius_m, plant.track_width_m / 2
    reference = np.array([[(v - w * half) / r, (v + w * half) / r]])
    outcome = advance_sample(np.zeros((1, 3)), state, reference, plant, quantised=True)
    h = plant.sample_period_s
    expected = [v / w * math.sin(w * h), v / w * (1 - math.cos(w * h)), w * h]
    np.testing.assert_allclose(outcome.pose[0], expected, atol=1e-15)
    np.testing.assert_allclose(outcome.state.wheel_speed, reference)


@pytest.mark.parametrize(("order", "bandwidth", "damping"), [(1, 35.0, None), (2, 60.0, 0.6)])
def test_step_fit_recovers_a_chosen_loop(
    order: int, bandwidth: float, damping: float | None
) -> None:
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 0.5, 1e-3)
    reference = np.where(t >= 0.1, 5.0, 1.0)
    truth = 1.0 + step_response(t - 0.1, order, bandwidth, damping or 0.0, 0.004, 4.0)
    truth[t < 0.1] = 1.0
    measured = truth + rng.normal(0.0, 0.02, t.size)
    fit = fit_speed_step(t, reference, measured, order=order)
    assert fit.bandwidth_rad_s == pytest.approx(bandwidth, rel=0.03)
    assert fit.delay_s == pytest.approx(0.004, abs=1e-3)
    assert fit.gain == pytest.approx(1.0, abs=0.01)
    if damping is not None:
        assert fit.damping == pytest.approx(damping, rel=0.05)


def test_fit_drive_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t = np.arange(0.0, 0.4, 1e-3)
    reference = np.where(t >= 0.05, 2.0, 0.0)
    speed = np.where(t >= 0.05, 2.0 * (1 - np.exp(-50.0 * (t - 0.05))), 0.0)
    log = tmp_path / "step.csv"
    lines = ["time,reference,velocity"] + [
        f"{a},{b},{c}" for a, b, c in zip(t, reference, speed, strict=True)
    ]
    log.write_text("\n".join(lines) + "\n")
    assert main(["fit-drive", str(log)]) == 0
    assert "bandwidth 50.00 rad/s" in capsys.readouterr().err
    log.write_text("time,ref,velocity\n0,0,0\n")
    assert main(["fit-drive", str(log)]) == 3
    assert "column(s) ['reference'] missing" in capsys.readouterr().err


# ---- the battery clamp of the drive's PI, alone -------------------------------------------


def _hand_pi_plant(feedforward: bool = False) -> Plant:
    """The nominal plant with the PI gains set by hand: kp = 2 V s/rad, ki = 10 V/rad."""
    from mrba_tune.plant.model import Plant

    drive = DriveModel(feedforward=feedforward, preset="custom")
    plant = Plant.build(nominal_motor_model(), RobotConfig(battery_voltage_V=24.0, drive=drive))
    return dataclasses.replace(
        plant, drive_kp_V_s_rad=np.array([2.0, 2.0]), drive_ki_V_rad=np.array([10.0, 10.0])
    )


def test_battery_clamp_on_a_hand_computed_tick() -> None:
    from mrba_tune.plant.model import drive_voltage

    plant = _hand_pi_plant()
    period = plant.drive_period_s
    # left: 2 * (20 - 5) + 10 * 0.5 = 35 V asked, right: -35 V asked; the battery gives 24 V
    # and the integral is held; a second row asks 2 * 1 + 10 * 0.1 = 3 V and -3 V: given as asked
    reference = np.array([[20.0, -20.0], [6.0, -6.0]])
    estimate = np.array([[5.0, -5.0], [5.0, -5.0]])
    integral = np.array([[0.5, -0.5], [0.1, -0.1]])
    voltage, saturated, next_integral = drive_voltage(reference, estimate, integral, plant)
    np.testing.assert_allclose(voltage, [[24.0, -24.0], [3.0, -3.0]], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(saturated, [[True, True], [False, False]])
    np.testing.assert_allclose(
        next_integral, [[0.5, -0.5], [0.1 + period, -0.1 - period]], rtol=0, atol=1e-15
    )
    # exactly at the battery: not beyond it, so not saturated, and the integral advances
    voltage, saturated, _ = drive_voltage(
        np.array([[12.0, 0.0]]), np.zeros((1, 2)), np.zeros((1, 2)), plant
    )
    assert voltage[0, 0] == pytest.approx(24.0) and not saturated.any()


def test_without_saturation_the_pi_is_not_clamped() -> None:
    from mrba_tune.plant.model import drive_voltage

    plant = _hand_pi_plant()
    plant = dataclasses.replace(plant, drive=dataclasses.replace(plant.drive, saturation=False))
    voltage, saturated, _ = drive_voltage(
        np.array([[20.0, 0.0]]), np.array([[5.0, 0.0]]), np.array([[0.5, 0.0]]), plant
    )
    assert voltage[0, 0] == pytest.approx(35.0) and not saturated.any()


@given(
    st.lists(st.floats(-500.0, 500.0), min_size=6, max_size=6),
    st.booleans(),
)
@settings(max_examples=200, deadline=None)
def test_applied_voltage_never_exceeds_the_battery(values: list[float], feedforward: bool) -> None:
    from mrba_tune.plant.model import drive_voltage, steady_voltage

    plant = _hand_pi_plant(feedforward)
    reference = np.array([values[0:2]])
    estimate = np.array([values[2:4]])
    integral = np.array([values[4:6]]) / 10.0
    voltage, saturated, _ = drive_voltage(reference, estimate, integral, plant)
    asked = 2.0 * (reference - estimate) + 10.0 * integral
    if feedforward:
        asked = asked + steady_voltage(reference, plant)
    assert np.all(np.abs(voltage) <= 24.0)
    # the voltage is what the PI asks while it can be given, the battery's (same sign) beyond
    expected = np.where(np.abs(asked) > 24.0, 24.0 * np.sign(asked), asked)
    np.testing.assert_allclose(voltage, expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(saturated, np.abs(asked) > 24.0)


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_each_loop_holds_the_battery_voltage_when_the_pi_asks_for_more(engine: str) -> None:
    # a person speeding up to 1 m/s in 0.5 s, a 6 V battery: the drive's PI asks for more than
    # the battery has until the person leaves the robot behind (the run diverges, as it must)
    from mrba_tune.control.gains import paper_gains
    from mrba_tune.data.trajectories import HumanTrajectory
    from mrba_tune.sim.closed_loop import simulate

    rate = 200.0
    time_s = np.arange(400) / rate
    zeros = np.zeros_like(time_s)
    x_m = 0.6 + np.cumsum(np.minimum(time_s / 0.5, 1.0)) / rate
    walk = HumanTrajectory("speeding up", time_s, x_m, zeros, zeros, rate, 0.0)
    robot = RobotConfig(battery_voltage_V=6.0, drive=DRIVE_PRESETS["default"])
    run = simulate(
        walk, nominal_motor_model(), paper_gains(), robot, engine=engine, observer_input="measured"
    )
    magnitude = np.abs(run.voltage_V)
    assert run.samples > 100 and np.all(run.voltage_saturated.any(axis=1)[5:])
    assert np.all(magnitude <= 6.0 + 1e-12)  # never beyond the battery ...
    # ... and at it: the PI asked for more on every drive tick of most samples
    assert np.count_nonzero(np.abs(magnitude - 6.0) < 1e-9) >= 0.9 * magnitude.size
