"""The robot's base: wheel geometry, battery, wheel encoders, the drive's wheel-speed loop and
controller timing. Configuration only; the loop that uses it is :mod:`mrba_tune.closed_loop`.

Defaults describe a 24 V powered wheelchair base like the paper's MRBA (4096-count wheel
encoders, 200 Hz controller).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mrba_tune.motor_model import MotorModel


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
    # Wheel-speed loop of the motor driver (PI with anti-windup at the controller rate).
    drive_bandwidth_rad_s: float = 30.0
    drive_feedforward: bool = True  # add the identified model's steady-state voltage


@dataclass(frozen=True)
class DrivePiGains:
    """Per-wheel PI gains of the wheel-speed loop: V = kp (w_ref - w) + ki int(w_ref - w) dt."""

    kp_V_s_rad: float
    ki_V_rad: float


def drive_pi_gains(
    inertia: float, input_gain: float, viscous_friction: float, bandwidth_rad_s: float
) -> DrivePiGains:
    """PI by pole-zero cancellation of the first-order wheel ``k_u / (J s + b)``.

    The integral time J/b cancels the mechanical pole and kp = bandwidth J / k_u leaves a
    first-order closed loop with the requested bandwidth (continuous-time design).
    """
    kp = bandwidth_rad_s * inertia / input_gain
    return DrivePiGains(kp_V_s_rad=kp, ki_V_rad=kp * viscous_friction / inertia)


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
    """A two-wheel :class:`~mrba_tune.motor_model.MotorModel` from the nominal parameters.

    Keyword arguments replace nominal values (same for both wheels), e.g.
    ``nominal_motor_model(coulomb_friction=0.0)``.
    """
    from mrba_tune.errors import ConfigError
    from mrba_tune.motor_model import FIRST_ORDER_PARAMETERS, ChannelModel, MotorModel, Parameter

    unknown = set(changes) - set(NOMINAL_WHEEL_PARAMETERS)
    if unknown:
        raise ConfigError(f"unknown wheel parameter(s) {sorted(unknown)}")
    values = {**NOMINAL_WHEEL_PARAMETERS, **changes}
    channel = ChannelModel(
        {name: Parameter(values[name], 0.0, unit) for name, unit in FIRST_ORDER_PARAMETERS.items()}
    )
    return MotorModel("first-order", 200.0, {"left": channel, "right": channel})
