"""The robot's base: wheel geometry, battery, wheel encoders, the drive's wheel-speed loop and
controller timing. Configuration only; the loop that uses it is :mod:`mrba_tune.sim.closed_loop`.

Defaults describe a 24 V powered wheelchair base like the paper's MRBA (4096-count wheel
encoders, 200 Hz controller).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mrba_tune.errors import ConfigError
from mrba_tune.plant.drive import DEFAULT_DRIVE, DriveModel

if TYPE_CHECKING:
    from mrba_tune.ident.motor_model import MotorModel

#: Hard ceilings on the speed limits a gain file may set [m/s, rad/s]. A powered wheelchair base
#: like the MRBA's tops out near 1.8 m/s (10.6 rad/s wheels at 24 V); a follower that may command
#: more than 2 m/s or 3 rad/s behind a person with poor balance is refused, whatever its file says.
MAX_LINEAR_SPEED_CEILING_M_S = 2.0
MAX_ANGULAR_SPEED_CEILING_RAD_S = 3.0
#: The slowest and fastest follower rates accepted [Hz]. The paper runs at 200 Hz; below 10 Hz a
#: walking person (steps at about 2 Hz, pelvis sway at about 1 Hz) is sampled too coarsely to
#: follow, and above 2 kHz no arm encoder bus or base controller of this class runs.
MIN_CONTROLLER_RATE_HZ = 10.0
MAX_CONTROLLER_RATE_HZ = 2000.0
#: The largest computation delay accepted [controller samples]: 50 samples are 0.25 s at 200 Hz,
#: far beyond any loop that can still follow a person (the paper's gains tolerate a few
#: samples); the stability analysis and the simulators hold a buffer of this length.
MAX_DELAY_SAMPLES = 50


@dataclass(frozen=True)
class RobotConfig:
    """Base geometry, limits and timing. SI units."""

    wheel_radius_m: float = 0.17
    track_width_m: float = 0.56
    battery_voltage_V: float = 24.0
    wheel_encoder_counts_per_rev: int = 4096
    controller_rate_hz: float = 200.0
    # Computation delay between sampling the arm and applying the command, in controller samples.
    delay_samples: int = 0
    # The motor driver's wheel-speed loop (mrba_tune.plant.drive: presets ideal, paper, default,
    # ...).
    drive: DriveModel = DEFAULT_DRIVE

    def __post_init__(self) -> None:
        check_controller_rate(self.controller_rate_hz, "robot.controller_rate_hz")
        check_delay_samples(self.delay_samples, "robot.delay_samples")
        if isinstance(self.drive, DriveModel):
            try:
                self.drive.periods_per_sample(float(self.controller_rate_hz))
            except ConfigError as error:
                raise ConfigError(f"robot.drive: {error}") from None


def check_controller_rate(value: Any, where: str) -> float:
    """A follower rate within [:data:`MIN_CONTROLLER_RATE_HZ`, :data:`MAX_CONTROLLER_RATE_HZ`]
    (:class:`~mrba_tune.errors.ConfigError` naming ``where`` otherwise)."""
    from mrba_tune import checks

    rate = checks.number(value, where, above=0.0)
    if not MIN_CONTROLLER_RATE_HZ <= rate <= MAX_CONTROLLER_RATE_HZ:
        raise ConfigError(
            f"{where} = {rate:g} Hz is outside the documented range {MIN_CONTROLLER_RATE_HZ:g}-"
            f"{MAX_CONTROLLER_RATE_HZ:g} Hz of a follower's rate (the paper's is 200 Hz)"
        )
    return rate


def check_delay_samples(value: Any, where: str) -> int:
    """A computation delay in 0..:data:`MAX_DELAY_SAMPLES` samples (``ConfigError`` otherwise)."""
    from mrba_tune import checks

    delay = checks.integer(value, where, minimum=0)
    if delay > MAX_DELAY_SAMPLES:
        raise ConfigError(
            f"{where} = {checks.shown(delay)} is above the documented maximum "
            f"{MAX_DELAY_SAMPLES} samples "
            "(0.25 s at 200 Hz, beyond any loop that can still follow a person)"
        )
    return delay


# Nominal first-order wheel of a 24 V powered-wheelchair base (per wheel, at the wheel shaft):
# top speed about 1.8 m/s (10.6 rad/s at r = 0.17 m) at 24 V, mechanical time constant
# J / b = 0.25 s. For examples and tests; a real robot uses its identified model file.
NOMINAL_WHEEL_PARAMETERS: dict[str, float] = {
    "inertia": 0.5,  # kg m^2
    "input_gain": 0.925,  # N m/V
    "viscous_friction": 2.0,  # N m s/rad
    "coulomb_friction": 1.0,  # N m
    "torque_offset": 0.0,  # N m
}


def nominal_motor_model(**changes: float) -> MotorModel:
    """A two-wheel :class:`~mrba_tune.ident.motor_model.MotorModel` from the nominal parameters.

    Keyword arguments replace nominal values (same for both wheels), e.g.
    ``nominal_motor_model(coulomb_friction=0.0)``.
    """
    from mrba_tune.errors import ConfigError
    from mrba_tune.ident.motor_model import (
        FIRST_ORDER_PARAMETERS,
        ChannelModel,
        MotorModel,
        Parameter,
    )

    unknown = set(changes) - set(NOMINAL_WHEEL_PARAMETERS)
    if unknown:
        raise ConfigError(f"unknown wheel parameter(s) {sorted(unknown)}")
    values = {**NOMINAL_WHEEL_PARAMETERS, **changes}
    channel = ChannelModel(
        {name: Parameter(values[name], 0.0, unit) for name, unit in FIRST_ORDER_PARAMETERS.items()}
    )
    return MotorModel("first-order", 200.0, {"left": channel, "right": channel})
