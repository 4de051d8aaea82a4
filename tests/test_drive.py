"""The drive model: presets, settings, the speed loop's response and the step fit."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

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
