"""The drive table: speed-step overshoot of the wheel-speed loop with and without the static
feed-forward, against the closed form of the linear loop.

With the pole-zero-cancelling PI (kp = bandwidth J / k_u, ki = kp b / J) the loop alone is
bandwidth / (s + bandwidth); the feed-forward b w_ref / k_u adds b s / ((J s + b)(s + bandwidth)).
A unit step then gives, with a = b / J and w = bandwidth,

    y(t) = 1 - exp(-w t) + a / (w - a) (exp(-a t) - exp(-w t))

whose largest excess over 1 is the overshoot (Coulomb friction and the torque offset are
cancelled by the rest of the feed-forward once the wheel turns).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mrba_tune.errors import ConfigError
from mrba_tune.ident.synthetic import reference_model
from mrba_tune.plant.drive import DRIVE_PRESETS, drive_from_setting
from mrba_tune.plant.drive_table import drive_table, speed_steps
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig


def closed_form(bandwidth: float, rate: float) -> tuple[float, float]:
    """(overshoot [%], time of the peak [ms]) of y(t) (module docstring)."""
    t = np.linspace(0.0, 2.0, 400_001)
    y = (
        1
        - np.exp(-bandwidth * t)
        + rate / (bandwidth - rate) * (np.exp(-rate * t) - np.exp(-bandwidth * t))
    )
    return 100.0 * float(np.max(y) - 1.0), 1000.0 * float(t[np.argmax(y)])


def test_the_paper_drive_table_matches_the_closed_form_and_the_issue() -> None:
    wheels = reference_model()
    plant = Plant.build(wheels, RobotConfig(drive=DRIVE_PRESETS["paper"]))
    rows = drive_table(plant)
    assert [(r.bandwidth_rad_s, r.feedforward) for r in rows] == [
        (200.0, True),
        (200.0, False),
        (60.0, True),
        (60.0, False),
        (30.0, True),
        (30.0, False),
    ]
    parameters = wheels.wheel_parameters()
    rates = parameters["viscous_friction"] / parameters["inertia"]  # b / J per wheel [1/s]
    for row in rows:
        if row.feedforward:
            hand, peak_ms = max(closed_form(row.bandwidth_rad_s, a) for a in rates)
            # The 1 kHz zero-order hold against the continuous closed form (within 0.1 point).
            assert row.overshoot_percent == pytest.approx(hand, abs=0.1), row
            assert row.peak_time_ms == pytest.approx(peak_ms, rel=0.15), row  # a flat peak
        else:
            assert row.overshoot_percent < 0.01 and row.peak_time_ms is None
    # The issue's figures: 1.7 / 4.6 / 7.2 % at 200 / 60 / 30 rad/s with the feed-forward.
    with_ff = [round(r.overshoot_percent, 1) for r in rows if r.feedforward]
    assert with_ff[0] == 1.7 and with_ff[1] == 4.6 and 7.2 <= with_ff[2] <= 7.3
    # The tail: with the feed-forward the 30 rad/s loop settles (2 %) after about 0.5 s, without
    # it after about 4 time constants 1 / 30 s.
    slow_ff, slow = rows[4], rows[5]
    assert 400.0 < slow_ff.settling_time_ms < 600.0
    assert 100.0 < slow.settling_time_ms < 160.0


def test_one_batch_equals_single_runs() -> None:
    plant = Plant.build(reference_model(), RobotConfig(drive=DRIVE_PRESETS["default"]))
    batch = speed_steps(plant, (60.0, 30.0), duration_s=0.3)
    single = speed_steps(
        plant.with_changes(drive=replace(plant.drive, bandwidth_rad_s=30.0)),
        (30.0,),
        duration_s=0.3,
    )
    assert batch[1] == single[0]
    with pytest.raises(ValueError, match="ideal drive"):
        speed_steps(plant.with_changes(drive=DRIVE_PRESETS["ideal"]), (60.0,))


def test_feedforward_is_a_drive_option_of_the_settings() -> None:
    drive = drive_from_setting({"preset": "paper", "feedforward": False})
    assert drive.feedforward is False and drive.bandwidth_rad_s == 200.0
    assert drive_from_setting({"feedforward": True}).feedforward is True
    with pytest.raises(ConfigError, match="feedforward") as caught:
        drive_from_setting({"feedforward": "yes"}, "robot.drive")
    assert "\n" not in str(caught.value)
