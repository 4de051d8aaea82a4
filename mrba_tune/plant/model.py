"""The one plant: the base with its identified wheels, the motor driver's speed loop, the arm and
the controller timing, built once from (model, robot, arm).

Every consumer reads this one description: the per-step and batched simulators
(:mod:`mrba_tune.sim.closed_loop`), the CasADi loop for tuning (:mod:`mrba_tune.sim.casadi_loop`)
and the linear analysis (:mod:`mrba_tune.control.stability`). A setting that changes the simulation
therefore changes tuning and analysis too.

One controller sample of the base, with the wheel-speed references held (arrays with a leading
batch axis B; wheels are ``[left, right]``)::

    repeat periods_per_sample times (one drive period T_d each; mrba_tune.plant.drive):
        speed estimate from the wheel encoders (or exact), optional low-pass
        V = PI + feed-forward, saturated at the battery, held over T_d
        ``substeps`` exact first-order wheel steps; the unicycle moves with the exact mean
        wheel speed of each step at its midpoint heading; wheel angles integrate the same mean
    ideal drive: the wheels run at their references over the whole sample (exact arc)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError
from mrba_tune.ident.motor_model import MotorModel, first_order_step
from mrba_tune.plant.arm import ArmGeometry
from mrba_tune.plant.drive import DriveModel, drive_pi_gains
from mrba_tune.plant.robot import RobotConfig

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Plant integration substeps per drive period (per controller sample for the ideal drive when
#: a caller asks for midpoint steps; the ideal arc is exact anyway).
DEFAULT_SUBSTEPS = 1
# The Coulomb term of the drive's feed-forward acts only above this reference [rad/s]: a
# rounding-level reference (1e-15) of a robot at rest must not switch a full tau_c / k_u on.
FEEDFORWARD_DEADBAND_RAD_S = 1e-9


@dataclass(frozen=True)
class Plant:
    """Fixed numbers of the loop's plant. Wheel arrays have shape (2,) (left, right)."""

    sample_period_s: float
    wheel_radius_m: float
    track_width_m: float
    battery_voltage_V: float
    counts_per_rev: int
    inertia: Array
    input_gain: Array
    viscous_friction: Array
    coulomb_friction: Array
    torque_offset: Array
    drive: DriveModel
    drive_kp_V_s_rad: Array
    drive_ki_V_rad: Array
    periods_per_sample: int
    delay_samples: int
    arm: ArmGeometry = field(default_factory=ArmGeometry)
    substeps: int = DEFAULT_SUBSTEPS

    @property
    def drive_period_s(self) -> float:
        return self.sample_period_s / self.periods_per_sample

    @property
    def drive_filter_memory(self) -> float:
        return self.drive.filter_memory()

    @property
    def controller_rate_hz(self) -> float:
        return 1.0 / self.sample_period_s

    @classmethod
    def build(
        cls,
        model: MotorModel,
        robot: RobotConfig,
        arm: ArmGeometry | None = None,
        *,
        delay_samples: int | None = None,
        substeps: int = DEFAULT_SUBSTEPS,
        drive: DriveModel | None = None,
    ) -> Plant:
        """Check the robot configuration and the identified model, and combine them.

        ``delay_samples`` and ``drive`` override the robot's (for sweeps over them).
        """
        checks = {
            "wheel_radius_m": robot.wheel_radius_m,
            "track_width_m": robot.track_width_m,
            "battery_voltage_V": robot.battery_voltage_V,
            "controller_rate_hz": robot.controller_rate_hz,
            "wheel_encoder_counts_per_rev": robot.wheel_encoder_counts_per_rev,
        }
        for name, value in checks.items():
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ConfigError(f"robot configuration: {name} must be > 0, found {value!r}")
        n_d = robot.delay_samples if delay_samples is None else delay_samples
        if isinstance(n_d, bool) or not isinstance(n_d, (int, np.integer)) or n_d < 0:
            raise ConfigError(f"delay_samples must be an integer >= 0, found {n_d!r}")
        if (
            isinstance(substeps, bool)
            or not isinstance(substeps, (int, np.integer))
            or substeps < 1
        ):
            raise ConfigError(f"substeps must be an integer >= 1, found {substeps!r}")
        p = model.wheel_parameters()
        for name in ("inertia", "input_gain", "viscous_friction"):
            if not np.all(np.isfinite(p[name]) & (p[name] > 0)):
                raise ConfigError(
                    f"motor model: {name} must be > 0 for both wheels, found {p[name].tolist()}"
                )
        for name in ("coulomb_friction", "torque_offset"):
            if not np.all(np.isfinite(p[name])):
                raise ConfigError(f"motor model: {name} must be finite, found {p[name].tolist()}")
        if np.any(p["coulomb_friction"] < 0):
            raise ConfigError("motor model: coulomb_friction must be >= 0")
        chosen = robot.drive if drive is None else drive
        kp, ki = drive_pi_gains(
            p["inertia"], p["input_gain"], p["viscous_friction"], chosen.bandwidth_rad_s
        )
        return cls(
            sample_period_s=1.0 / robot.controller_rate_hz,
            wheel_radius_m=float(robot.wheel_radius_m),
            track_width_m=float(robot.track_width_m),
            battery_voltage_V=float(robot.battery_voltage_V),
            counts_per_rev=int(robot.wheel_encoder_counts_per_rev),
            inertia=p["inertia"],
            input_gain=p["input_gain"],
            viscous_friction=p["viscous_friction"],
            coulomb_friction=p["coulomb_friction"],
            torque_offset=p["torque_offset"],
            drive=chosen,
            drive_kp_V_s_rad=kp,
            drive_ki_V_rad=ki,
            periods_per_sample=chosen.periods_per_sample(robot.controller_rate_hz),
            delay_samples=int(n_d),
            arm=arm if arm is not None else ArmGeometry(),
            substeps=int(substeps),
        )

    def with_changes(
        self, *, drive: DriveModel | None = None, delay_samples: int | None = None
    ) -> Plant:
        """The same plant with another drive and/or delay (PI redesigned for the drive)."""
        import dataclasses

        chosen = self.drive if drive is None else drive
        kp, ki = drive_pi_gains(
            self.inertia, self.input_gain, self.viscous_friction, chosen.bandwidth_rad_s
        )
        return dataclasses.replace(
            self,
            drive=chosen,
            drive_kp_V_s_rad=kp,
            drive_ki_V_rad=ki,
            periods_per_sample=chosen.periods_per_sample(self.controller_rate_hz),
            delay_samples=self.delay_samples if delay_samples is None else int(delay_samples),
        )


# --------------------------------------------------------------------------------------------
# Kinematics of the base
# --------------------------------------------------------------------------------------------


def wheel_references(command: Array, plant: Plant) -> Array:
    """Wheel-speed references (B, 2) [rad/s] for (v_r, w_r) (B, 2)."""
    half = 0.5 * plant.track_width_m
    v, w = command[:, 0], command[:, 1]
    return np.stack([(v - w * half), (v + w * half)], axis=-1) / plant.wheel_radius_m


def base_velocity(wheel_speed_rad_s: Array, plant: Plant) -> Array:
    """(v [m/s], w [rad/s]) of the base (B, 2) from wheel speeds (B, 2)."""
    left, right = wheel_speed_rad_s[:, 0], wheel_speed_rad_s[:, 1]
    r = plant.wheel_radius_m
    return np.stack([r * (left + right) / 2.0, r * (right - left) / plant.track_width_m], axis=-1)


def encoder_counts(wheel_angle_rad: Array, plant: Plant) -> Array:
    """Whole encoder counts (as floats) of the wheel angles: floor(angle cpr / 2 pi)."""
    return np.floor(wheel_angle_rad * (plant.counts_per_rev / (2.0 * math.pi)))


def encoder_angle(wheel_angle_rad: Array, plant: Plant, quantised: bool) -> Array:
    """The wheel angle as the encoder reports it [rad] (whole counts when ``quantised``)."""
    if not quantised:
        return wheel_angle_rad
    return encoder_counts(wheel_angle_rad, plant) * (2.0 * math.pi / plant.counts_per_rev)


def steady_voltage(wheel_speed_rad_s: Array, plant: Plant) -> Array:
    """Voltage that holds the wheels at a constant speed (B, 2): (b w + tau_c sgn w + tau_0) / k_u,
    with sgn taken as 0 for |w| <= :data:`FEEDFORWARD_DEADBAND_RAD_S`."""
    sign = np.where(
        np.abs(wheel_speed_rad_s) > FEEDFORWARD_DEADBAND_RAD_S, np.sign(wheel_speed_rad_s), 0.0
    )
    return (
        plant.viscous_friction * wheel_speed_rad_s
        + plant.coulomb_friction * sign
        + plant.torque_offset
    ) / plant.input_gain


# --------------------------------------------------------------------------------------------
# The drive and the wheels over one controller sample
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DriveState:
    """State of the wheels and of the drive's speed loop, arrays (B, 2)."""

    wheel_speed: Array  # true wheel speed [rad/s]
    wheel_angle: Array  # true wheel angle [rad]
    encoder_angle: Array  # angle the drive read at its last tick [rad]
    speed_filter: Array  # filtered speed estimate [rad/s]
    integral: Array  # PI integral of the speed error [rad]

    def where(self, keep: BoolArray, other: DriveState) -> DriveState:
        """Rows where ``keep`` (B,) from self, the others from ``other``."""
        k = keep[:, None]
        return DriveState(
            np.where(k, self.wheel_speed, other.wheel_speed),
            np.where(k, self.wheel_angle, other.wheel_angle),
            np.where(k, self.encoder_angle, other.encoder_angle),
            np.where(k, self.speed_filter, other.speed_filter),
            np.where(k, self.integral, other.integral),
        )


def initial_drive_state(wheel_speed_rad_s: Array, plant: Plant) -> DriveState:
    """Wheels turning at ``wheel_speed_rad_s`` (B, 2) in steady state (zeros: at rest).

    The drive's last reading is one drive period back along the same speed, its filter at the
    speed, and its integral at the steady voltage's share not covered by the feed-forward.
    """
    speed = np.asarray(wheel_speed_rad_s, dtype=float)
    angle = np.zeros_like(speed)
    if plant.drive.ideal or plant.drive.feedforward:
        integral = np.zeros_like(speed)
    else:
        integral = steady_voltage(speed, plant) / plant.drive_ki_V_rad
    return DriveState(speed, angle, angle - speed * plant.drive_period_s, speed.copy(), integral)


def drive_voltage(
    reference_rad_s: Array, estimate_rad_s: Array, integral: Array, plant: Plant
) -> tuple[Array, BoolArray, Array]:
    """One drive tick: PI with feed-forward, saturation and conditional integration.

    Returns the voltages (B, 2) [V], the saturation flags (B, 2) and the next integral (B, 2).
    """
    speed_error = reference_rad_s - estimate_rad_s
    raw = plant.drive_kp_V_s_rad * speed_error + plant.drive_ki_V_rad * integral
    if plant.drive.feedforward:
        raw = raw + steady_voltage(reference_rad_s, plant)
    if not plant.drive.saturation:
        return raw, np.zeros(raw.shape, dtype=bool), integral + plant.drive_period_s * speed_error
    limit = plant.battery_voltage_V
    voltage = np.clip(raw, -limit, limit)
    saturated = np.abs(raw) > limit
    next_integral = np.where(saturated, integral, integral + plant.drive_period_s * speed_error)
    return voltage, saturated, next_integral


def _mean_speed(start: Array, end: Array, voltage: Array, dt: float, plant: Plant) -> Array:
    """Mean wheel speed over a step of the first-order model, from its end points.

    From the ODE, the integral of w over the step is
    ((k_u V - tau_0 - tau_c s) dt - J (w_end - w_start)) / b while the sign s of w stays fixed;
    when the speed crosses or sticks at zero under Coulomb friction, the trapezoid is used.
    """
    sign = np.sign(start)
    fixed_sign = (plant.coulomb_friction == 0.0) | ((sign != 0.0) & (np.sign(end) == sign))
    torque = (plant.input_gain * voltage - plant.torque_offset - plant.coulomb_friction * sign) * dt
    exact = (torque - plant.inertia * (end - start)) / (plant.viscous_friction * dt)
    return np.where(fixed_sign, exact, 0.5 * (start + end))


def _move(pose: Array, mean_wheel_speed: Array, dt: float, plant: Plant) -> Array:
    """Unicycle over dt at the wheels' mean speed, on the exact arc."""
    r, track = plant.wheel_radius_m, plant.track_width_m
    linear = r * (mean_wheel_speed[:, 0] + mean_wheel_speed[:, 1]) / 2.0
    angular = r * (mean_wheel_speed[:, 1] - mean_wheel_speed[:, 0]) / track
    turn = angular * dt
    chord = linear * dt * np.sinc(turn / (2.0 * math.pi))  # sin(turn/2) / (turn/2)
    midpoint = pose[:, 2] + turn / 2.0
    return np.stack(
        [
            pose[:, 0] + chord * np.cos(midpoint),
            pose[:, 1] + chord * np.sin(midpoint),
            pose[:, 2] + turn,
        ],
        axis=-1,
    )


@dataclass(frozen=True)
class SampleOutcome:
    """The plant after one controller sample."""

    pose: Array  # robot pose (B, 3) at the next sample
    state: DriveState
    voltage_V: Array  # mean voltage over the sample (B, 2)
    saturated: BoolArray  # a drive tick of the sample saturated (B, 2)


def advance_sample(
    pose: Array, state: DriveState, reference_rad_s: Array, plant: Plant, quantised: bool
) -> SampleOutcome:
    """Advance the base over one controller sample with the wheel references held (module
    docstring). ``quantised``: the drive reads whole encoder counts."""
    if plant.drive.ideal:
        speed = np.asarray(reference_rad_s, dtype=float)
        h = plant.sample_period_s
        voltage = steady_voltage(speed, plant)
        angle = state.wheel_angle + speed * h
        return SampleOutcome(
            _move(pose, speed, h, plant),
            DriveState(speed, angle, angle, speed, state.integral),
            voltage,
            np.abs(voltage) > plant.battery_voltage_V,
        )
    period = plant.drive_period_s
    dt = period / plant.substeps
    memory = plant.drive_filter_memory
    exact = plant.drive.speed_estimate == "exact"
    speed, angle, last = state.wheel_speed, state.wheel_angle, state.encoder_angle
    filtered, integral = state.speed_filter, state.integral
    voltage_sum = np.zeros_like(speed)
    saturated_any = np.zeros(speed.shape, dtype=bool)
    for _ in range(plant.periods_per_sample):
        if exact:
            estimate = speed
        else:
            reading = encoder_angle(angle, plant, quantised)
            estimate = (reading - last) / period
            last = reading
        filtered = estimate if memory == 0.0 else memory * filtered + (1.0 - memory) * estimate
        voltage, saturated, integral = drive_voltage(reference_rad_s, filtered, integral, plant)
        voltage_sum = voltage_sum + voltage
        saturated_any |= saturated
        for _ in range(plant.substeps):
            end = first_order_step(
                speed,
                voltage,
                dt,
                plant.inertia,
                plant.input_gain,
                plant.viscous_friction,
                plant.coulomb_friction,
                plant.torque_offset,
            )
            mean = _mean_speed(speed, end, voltage, dt, plant)
            pose = _move(pose, mean, dt, plant)
            angle = angle + mean * dt
            speed = end
    if exact:
        last = angle
    return SampleOutcome(
        pose,
        DriveState(speed, angle, last, filtered, integral),
        voltage_sum / plant.periods_per_sample,
        saturated_any,
    )
