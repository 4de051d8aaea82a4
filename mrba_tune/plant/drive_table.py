"""The drive table: how the wheel-speed loop answers a step of its reference, with and without
the static feed-forward, at several bandwidths.

The drive's PI cancels the wheel's mechanical pole (kp = bandwidth J / k_u, ki = kp b / J, see
:mod:`mrba_tune.plant.drive`): alone it gives the first-order answer bandwidth / (s + bandwidth).
The static feed-forward ``(b w_ref + tau_c sgn(w_ref) + tau_0) / k_u`` adds, for the linear part,

    w / w_ref = bandwidth / (s + bandwidth) + b s / ((J s + b)(s + bandwidth))

whose second term is a bump that decays with the wheel's own time constant J / b (0.25 s for
the reference wheels): the feed-forward makes the speed overshoot and puts the wheel's slow mode
into the response (``feedforward: true|false`` of a drive). The table measures it on the plant's
own simulator (:func:`mrba_tune.plant.model.advance_sample`, one call per drive period, one
sub-step, no voltage limit, exact encoder angles), so friction and the speed estimate count as
in a run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mrba_tune.plant.model import Plant, advance_sample, initial_drive_state

__all__ = ["DEFAULT_TABLE_BANDWIDTHS_RAD_S", "SpeedStep", "drive_table", "speed_steps"]

#: Bandwidths of the drive table [rad/s]: the ``paper`` preset's, the ``default`` preset's and
#: the ``pi-200hz`` preset's.
DEFAULT_TABLE_BANDWIDTHS_RAD_S = (200.0, 60.0, 30.0)
#: Wheel-speed step of the table [rad/s] (from rest), and how long it is followed [s].
DEFAULT_STEP_RAD_S = 5.0
DEFAULT_STEP_DURATION_S = 1.0


@dataclass(frozen=True)
class SpeedStep:
    """One drive's answer to a step of its wheel-speed reference (worst wheel).

    ``overshoot_percent``: 100 (max w - w_ref) / w_ref (the PI's integral brings w to w_ref);
    ``peak_time_ms``: when the maximum is reached (None: no overshoot); ``settling_time_ms``:
    when the speed last leaves +/- 2 % of w_ref (the wheel's slow tail shows here).
    """

    bandwidth_rad_s: float
    feedforward: bool
    rate_hz: float
    speed_estimate: str
    step_rad_s: float
    overshoot_percent: float
    peak_time_ms: float | None
    settling_time_ms: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def speed_steps(
    plant: Plant,
    bandwidths: Sequence[float],
    step_rad_s: float = DEFAULT_STEP_RAD_S,
    duration_s: float = DEFAULT_STEP_DURATION_S,
) -> tuple[SpeedStep, ...]:
    """Simulate a step of both wheels' reference from rest on ``plant``'s speed loop, once per
    bandwidth (the PI redesigned for each; the batch runs along the first array axis).

    Raises ``ValueError`` for the ideal drive (it has no speed loop).
    """
    from mrba_tune.plant.drive import drive_pi_gains

    if plant.drive.ideal:
        raise ValueError("the ideal drive has no speed loop to step")
    drive = dataclasses.replace(plant.drive, saturation=False)
    period = plant.drive_period_s
    values = np.asarray(bandwidths, dtype=float)[:, None]
    designs = [
        drive_pi_gains(plant.inertia, plant.input_gain, plant.viscous_friction, float(value))
        for value in values[:, 0]
    ]
    kp = np.stack([one[0] for one in designs])
    ki = np.stack([one[1] for one in designs])
    ticks = dataclasses.replace(
        plant.with_changes(drive=drive),
        sample_period_s=period,
        periods_per_sample=1,
        substeps=1,
        drive_kp_V_s_rad=kp,
        drive_ki_V_rad=ki,
    )
    count = values.shape[0]
    steps = int(round(duration_s / period))
    pose = np.zeros((count, 3))
    state = initial_drive_state(np.zeros((count, 2)), ticks)
    reference = np.full((count, 2), float(step_rad_s))
    speeds = np.empty((steps, count, 2))
    for j in range(steps):
        outcome = advance_sample(pose, state, reference, ticks, quantised=False)
        pose, state = outcome.pose, outcome.state
        speeds[j] = state.wheel_speed
    time_ms = 1000.0 * period * np.arange(1, steps + 1)
    final = float(step_rad_s)
    rows = []
    for row, bandwidth in enumerate(values[:, 0]):
        overshoot, peak, settle = [], [], []
        for wheel in range(2):
            speed = speeds[:, row, wheel]
            best = int(np.argmax(speed))
            overshoot.append(100.0 * (float(speed[best]) - final) / final)
            peak.append(float(time_ms[best]))
            outside = np.flatnonzero(np.abs(speed - final) > 0.02 * abs(final))
            last = int(outside[-1]) + 1 if outside.size else 0
            settle.append(float(time_ms[min(last, steps - 1)]))
        worst = int(np.argmax(overshoot))
        rows.append(
            SpeedStep(
                bandwidth_rad_s=float(bandwidth),
                feedforward=bool(drive.feedforward),
                rate_hz=float(drive.rate_hz),
                speed_estimate=str(drive.speed_estimate),
                step_rad_s=final,
                overshoot_percent=max(overshoot[worst], 0.0),
                peak_time_ms=peak[worst] if overshoot[worst] > 0.0 else None,
                settling_time_ms=max(settle),
            )
        )
    return tuple(rows)


def drive_table(
    plant: Plant,
    bandwidths: Sequence[float] = DEFAULT_TABLE_BANDWIDTHS_RAD_S,
    step_rad_s: float = DEFAULT_STEP_RAD_S,
) -> tuple[SpeedStep, ...]:
    """:func:`speed_steps` at each bandwidth, with and then without feed-forward, ordered
    bandwidth-major (with first).

    The drive's other settings are the plant's (the ``default`` preset's when the plant's drive
    is ideal).
    """
    from mrba_tune.plant.drive import DRIVE_PRESETS

    base = DRIVE_PRESETS["default"] if plant.drive.ideal else plant.drive
    runs = {
        feedforward: speed_steps(
            plant.with_changes(drive=dataclasses.replace(base, feedforward=feedforward)),
            bandwidths,
            step_rad_s,
        )
        for feedforward in (True, False)
    }
    return tuple(runs[ff][i] for i in range(len(bandwidths)) for ff in (True, False))
