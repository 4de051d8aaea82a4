"""The user-following closed loop as a CasADi expression graph, for exact gradients in tuning.

This is the loop of :mod:`mrba_tune.closed_loop` (COMMON.md, "The closed-loop specification")
with ideal sensors (no encoder quantisation, the arm returns the true pose), written once for a
single controller step and unrolled over a trajectory with ``mapaccum`` and over a trajectory set
with ``map``. Gradients are exact (algorithmic differentiation through the whole rollout).

Only the non-smooth parts of the exact loop are replaced, and only where they are non-smooth:

- saturation ``clip(u, -L, L)`` -> ``u - softplus_s(u - L) + softplus_s(-L - u)``, which differs
  from the clip by less than ``width * exp(-distance / width)`` away from the limits (``width``
  is ``saturation_width`` times the limit);
- ``sgn(w)`` (Coulomb friction, inverse-model feed-forward) -> ``tanh(w / coulomb_speed_rad_s)``;
- conditional-integration anti-windup (integrate only while not saturated) -> the integrator
  input is multiplied by ``1 - sigma``, a logistic function of how far the unsaturated command
  lies beyond the limit (``sigma`` < 1e-8 when the command is one ``saturation_width`` inside);
- the exact first-order wheel step (:func:`mrba_tune.motor_model.first_order_step`, non-smooth at
  zero speed because of sticking) -> the exponential step of the linear part with the smooth
  Coulomb torque held at its value at the start of each substep. Without Coulomb friction this is
  the exact step, bit for bit in exact arithmetic;
- feedback linearisation divides by x: ``max(x_m, min_x_m)`` becomes a softplus maximum.

Symbols keep the paper's meaning (``k_x``, ``k_y``, ``beta_1..beta_4``, ``d_hat``).

Gain vector (``theta``, natural units): proposed controller ``[k_x, k_y, beta_1, beta_2, beta_3,
beta_4]``; PID ``[kp_x, kp_y, ki_x, ki_y, kd_x, kd_y]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import ConfigError

PROPOSED_GAIN_NAMES = ("k_x", "k_y", "beta_1", "beta_2", "beta_3", "beta_4")
PID_GAIN_NAMES = ("kp_x", "kp_y", "ki_x", "ki_y", "kd_x", "kd_y")

# Rows of the per-step output matrix of a rollout.
OUTPUT_NAMES = (
    "error_x_m",  # true x - x_d at t_k
    "error_y_m",  # true y - y_d at t_k
    "relative_x_m",  # true x at t_k
    "relative_y_m",  # true y at t_k
    "voltage_left_V",  # applied (saturated) voltage over [t_k, t_k+1)
    "voltage_right_V",
    "linear_jerk_m_s3",  # backward second difference of the robot's speed at t_k
    "angular_jerk_rad_s3",
    "linear_speed_command_m_s",  # command applied over [t_k, t_k+1) (after the delay)
    "angular_speed_command_rad_s",
    "unsaturated_voltage_left_V",  # before the clip (for the voltage constraint)
    "unsaturated_voltage_right_V",
    "arm_travel_excess",  # sum of squared excursions of the arm encoders beyond travel [m^2, rad^2]
)
OUTPUT_INDEX = {name: i for i, name in enumerate(OUTPUT_NAMES)}


@dataclass(frozen=True)
class Smoothing:
    """Widths of the smooth substitutes (see the module docstring)."""

    saturation_width: float = 0.01  # fraction of each limit
    coulomb_speed_rad_s: float = 0.05
    min_x_width_m: float = 0.005

    def __post_init__(self) -> None:
        for name in ("saturation_width", "coulomb_speed_rad_s", "min_x_width_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"smoothing: '{name}' must be a positive number, found {value}")


@dataclass(frozen=True)
class LoopPlant:
    """Every fixed number of the loop: robot, identified wheels, drive loop, limits, set-point.

    Wheel arrays are (left, right), shape (2,), in the first-order model's units.
    """

    sample_period_s: float
    wheel_radius_m: float
    track_width_m: float
    battery_voltage_V: float
    inertia: tuple[float, float]
    input_gain: tuple[float, float]
    viscous_friction: tuple[float, float]
    coulomb_friction: tuple[float, float]
    torque_offset: tuple[float, float]
    drive_kp_V_s_rad: tuple[float, float]
    drive_ki_V_rad: tuple[float, float]
    drive_feedforward: bool
    setpoint_x_m: float
    setpoint_y_m: float
    max_linear_speed_m_s: float
    max_angular_speed_rad_s: float
    min_x_m: float
    delay_samples: int = 0
    substeps: int = 4
    observer_form: str = "discrete"
    controller: str = "proposed"
    derivative_filter_hz: float = 20.0
    smoothing: Smoothing = Smoothing()
    # Arm geometry for the reach measure (mrba_tune.arm.ArmGeometry defaults).
    arm_joint_spacing_m: float = 0.60
    arm_belt_width_m: float = 0.36
    arm_slider_range_m: tuple[float, float] = (0.25, 0.85)
    arm_angle_range_rad: tuple[float, float] = (-1.1, 1.1)

    def __post_init__(self) -> None:
        if self.controller not in ("proposed", "pid"):
            raise ConfigError(f"controller must be 'proposed' or 'pid', found {self.controller!r}")
        if self.observer_form not in ("discrete", "continuous"):
            raise ConfigError(
                f"observer form must be 'discrete' or 'continuous', found {self.observer_form!r}"
            )
        if self.delay_samples < 0 or self.substeps < 1:
            raise ConfigError("delay_samples must be >= 0 and substeps >= 1")

    @property
    def gain_names(self) -> tuple[str, ...]:
        return PROPOSED_GAIN_NAMES if self.controller == "proposed" else PID_GAIN_NAMES

    @property
    def state_size(self) -> int:
        return len(_state_layout(self.delay_samples))

    def replace(self, **changes: Any) -> LoopPlant:
        """A copy with some fields changed (e.g. ``controller='pid'``, ``delay_samples=2``)."""
        import dataclasses

        return dataclasses.replace(self, **changes)


def _state_layout(delay_samples: int) -> tuple[str, ...]:
    names = [
        "robot_x_m",
        "robot_y_m",
        "robot_heading_rad",
        "wheel_speed_left_rad_s",
        "wheel_speed_right_rad_s",
        "measured_speed_left_rad_s",  # wheel-angle increment of the last sample / h
        "measured_speed_right_rad_s",
        "drive_integral_left",
        "drive_integral_right",
        "x_hat",
        "y_hat",
        "d_hat_x",
        "d_hat_y",
        "pid_integral_x",
        "pid_integral_y",
        "pid_derivative_x",
        "pid_derivative_y",
        "previous_error_x",
        "previous_error_y",
        "previous_linear_speed",
        "previous_angular_speed",
        "previous_linear_acceleration",
        "previous_angular_acceleration",
    ]
    for i in range(delay_samples):
        names += [f"delayed_linear_{i}", f"delayed_angular_{i}"]
    return tuple(names)


def _softplus(z: Any, width: float) -> Any:
    """width * log(1 + exp(z / width)), evaluated without overflow."""
    import casadi as ca

    s = z / width
    return width * (ca.fmax(s, 0) + ca.log1p(ca.exp(-ca.fabs(s))))


def smooth_clip(u: Any, limit: float, width: float) -> Any:
    """Smooth ``clip(u, -limit, limit)``: identity to within ``width exp(-d/width)`` inside."""
    return u - _softplus(u - limit, width) + _softplus(-limit - u, width)


def _sigmoid(z: Any) -> Any:
    import casadi as ca

    return 0.5 * (1 + ca.tanh(0.5 * z))


def initial_state(plant: LoopPlant, human_pose: NDArray[np.float64]) -> NDArray[np.float64]:
    """The loop's initial state for a trajectory whose first pose is ``human_pose`` (3,).

    The robot is placed so the human is exactly at the set-point with the robot heading equal to
    the human heading; wheels at rest; observer x_hat = measured pose, d_hat = 0; integrators 0.
    """
    x_h, y_h, heading = (float(v) for v in human_pose[:3])
    c, s = math.cos(heading), math.sin(heading)
    x_d, y_d = plant.setpoint_x_m, plant.setpoint_y_m
    state = np.zeros(plant.state_size)
    state[0] = x_h - (c * x_d - s * y_d)
    state[1] = y_h - (s * x_d + c * y_d)
    state[2] = heading
    state[9] = x_d
    state[10] = y_d
    state[17] = 0.0  # previous error = initial error = 0
    return state


def build_step(plant: LoopPlant) -> Any:
    """One controller step as a CasADi ``Function (state, human_pose, theta) -> (state+, out)``.

    ``human_pose`` is (x_h, y_h, heading_h) at t_k [m, m, rad]; ``out`` has the rows of
    :data:`OUTPUT_NAMES`.
    """
    import casadi as ca

    h = plant.sample_period_s
    sm = plant.smoothing
    n_d = plant.delay_samples
    nx = plant.state_size
    state = ca.SX.sym("state", nx)
    human = ca.SX.sym("human_pose", 3)
    theta = ca.SX.sym("theta", 6)

    x_r, y_r, th_r = state[0], state[1], state[2]
    wheel = [state[3], state[4]]
    measured_wheel = [state[5], state[6]]
    drive_integral = [state[7], state[8]]
    x_hat, y_hat, d_hat_x, d_hat_y = state[9], state[10], state[11], state[12]
    pid_int = [state[13], state[14]]
    pid_der = [state[15], state[16]]
    previous_error = [state[17], state[18]]
    previous_speed = [state[19], state[20]]
    previous_acc = [state[21], state[22]]
    delayed = [state[23 + i] for i in range(2 * n_d)]

    # 1-2. true relative pose (paper eq. 1); ideal sensors: measured = true.
    dx_w, dy_w = human[0] - x_r, human[1] - y_r
    x = ca.cos(th_r) * dx_w + ca.sin(th_r) * dy_w
    y = -ca.sin(th_r) * dx_w + ca.cos(th_r) * dy_w
    e_x = x - plant.setpoint_x_m
    e_y = y - plant.setpoint_y_m
    # reach: the arm's inverse kinematics (mrba_tune.arm) and the encoders' travel excess
    relative_heading = human[2] - th_r
    half_belt = plant.arm_belt_width_m / 2
    half_joint = plant.arm_joint_spacing_m / 2
    offset_x = -half_belt * ca.sin(relative_heading)
    offset_y = half_belt * ca.cos(relative_heading)
    sliders = [
        (x + offset_x, y + offset_y - half_joint),
        (x - offset_x, y - offset_y + half_joint),
    ]
    travel_excess = ca.SX(0)
    for sx, sy in sliders:
        distance = ca.sqrt(sx**2 + sy**2)
        angle = ca.atan2(sy, sx)
        for value, (low, high) in (
            (distance, plant.arm_slider_range_m),
            (angle, plant.arm_angle_range_rad),
        ):
            travel_excess += ca.fmax(value - high, 0) ** 2 + ca.fmax(low - value, 0) ** 2
    # feedback linearisation divides by x; the runtime refuses x below min_x_m
    x_safe = plant.min_x_m + _softplus(x - plant.min_x_m, sm.min_x_width_m)

    # 3. controller on the measured pose
    new_pid_int = pid_int
    new_pid_der = pid_der
    new_obs = [x_hat, y_hat, d_hat_x, d_hat_y]
    if plant.controller == "proposed":
        k_x, k_y, beta_1, beta_2, beta_3, beta_4 = (theta[i] for i in range(6))
        v_x = -k_x * e_x - d_hat_x
        v_y = -k_y * e_y - d_hat_y
        obs_err_x = x_hat - x
        obs_err_y = y_hat - y
        if plant.observer_form == "discrete":
            new_obs = [
                x_hat + h * (v_x + d_hat_x) - beta_1 * obs_err_x,
                y_hat + h * (v_y + d_hat_y) - beta_3 * obs_err_y,
                d_hat_x - beta_2 * obs_err_x,
                d_hat_y - beta_4 * obs_err_y,
            ]
        else:
            new_obs = [
                x_hat + h * (v_x + d_hat_x - beta_1 * obs_err_x),
                y_hat + h * (v_y + d_hat_y - beta_3 * obs_err_y),
                d_hat_x - h * beta_2 * obs_err_x,
                d_hat_y - h * beta_4 * obs_err_y,
            ]
    else:
        kp = [theta[0], theta[1]]
        ki = [theta[2], theta[3]]
        kd = [theta[4], theta[5]]
        # first-order low-pass with pole exp(-2 pi f_c h) (mrba_tune.controller)
        alpha = math.exp(-2.0 * math.pi * plant.derivative_filter_hz * h)
        errors = [e_x, e_y]
        new_pid_der = [
            alpha * pid_der[i] + (1 - alpha) * (errors[i] - previous_error[i]) / h for i in range(2)
        ]
        v_pid = [
            -(kp[i] * errors[i] + ki[i] * pid_int[i] + kd[i] * new_pid_der[i]) for i in range(2)
        ]
        v_x, v_y = v_pid
    v_r_raw = -v_x - (y / x_safe) * v_y
    w_r_raw = -v_y / x_safe
    width_v = sm.saturation_width * plant.max_linear_speed_m_s
    width_w = sm.saturation_width * plant.max_angular_speed_rad_s
    v_r = smooth_clip(v_r_raw, plant.max_linear_speed_m_s, width_v)
    w_r = smooth_clip(w_r_raw, plant.max_angular_speed_rad_s, width_w)
    if plant.controller == "pid":
        # conditional integration: freeze the integrator while a command saturates
        saturated = _sigmoid(
            (ca.fabs(v_r_raw) - plant.max_linear_speed_m_s) / width_v * 4 - 16
        ) + _sigmoid((ca.fabs(w_r_raw) - plant.max_angular_speed_rad_s) / width_w * 4 - 16)
        gate = 1 - ca.fmin(saturated, 1)
        new_pid_int = [pid_int[i] + h * gate * [e_x, e_y][i] for i in range(2)]

    # 4. computation delay: apply the command computed n_d steps earlier (zero before)
    if n_d > 0:
        applied_v, applied_w = delayed[2 * (n_d - 1)], delayed[2 * (n_d - 1) + 1]
        new_delayed = [v_r, w_r] + delayed[: 2 * (n_d - 1)]
    else:
        applied_v, applied_w = v_r, w_r
        new_delayed = []

    # 5. wheel references
    half_track = plant.track_width_m / 2
    w_ref = [
        (applied_v - applied_w * half_track) / plant.wheel_radius_m,
        (applied_v + applied_w * half_track) / plant.wheel_radius_m,
    ]

    # 7. drive PI per wheel with feed-forward, saturation, conditional integration
    v_bat = plant.battery_voltage_V
    width_V = sm.saturation_width * v_bat
    eps_c = sm.coulomb_speed_rad_s
    voltage = []
    voltage_raw = []
    new_drive_integral = []
    for i in range(2):
        speed_error = w_ref[i] - measured_wheel[i]
        command = (
            plant.drive_kp_V_s_rad[i] * speed_error + plant.drive_ki_V_rad[i] * (drive_integral[i])
        )
        if plant.drive_feedforward:
            command += (
                plant.viscous_friction[i] * w_ref[i]
                + plant.coulomb_friction[i] * ca.tanh(w_ref[i] / eps_c)
                + plant.torque_offset[i]
            ) / plant.input_gain[i]
        voltage_raw.append(command)
        voltage.append(smooth_clip(command, v_bat, width_V))
        saturated = _sigmoid((ca.fabs(command) - v_bat) / width_V * 4 - 16)
        new_drive_integral.append(drive_integral[i] + h * (1 - saturated) * speed_error)

    # 8. plant over [t_k, t_k+1): exponential wheel step per substep, midpoint unicycle
    dt = h / plant.substeps
    w = list(wheel)
    angle_increment = [ca.SX(0), ca.SX(0)]
    px, py, pth = x_r, y_r, th_r
    for _ in range(plant.substeps):
        average = []
        for i in range(2):
            rate = plant.viscous_friction[i] / plant.inertia[i]
            drive = (
                plant.input_gain[i] * voltage[i]
                - plant.torque_offset[i]
                - plant.coulomb_friction[i] * ca.tanh(w[i] / eps_c)
            ) / plant.inertia[i]
            target = drive / rate
            decay = math.exp(-rate * dt)
            mean_factor = (1 - decay) / (rate * dt)
            average.append(target + (w[i] - target) * mean_factor)
            w[i] = target + (w[i] - target) * decay
            angle_increment[i] = angle_increment[i] + average[i] * dt
        v_sub = plant.wheel_radius_m * (average[0] + average[1]) / 2
        w_sub = plant.wheel_radius_m * (average[1] - average[0]) / plant.track_width_m
        mid = pth + w_sub * dt / 2
        px = px + v_sub * dt * ca.cos(mid)
        py = py + v_sub * dt * ca.sin(mid)
        pth = pth + w_sub * dt

    # graceful-motion measures: robot speed at t_k from the wheel speeds at t_k
    speed = [
        plant.wheel_radius_m * (wheel[0] + wheel[1]) / 2,
        plant.wheel_radius_m * (wheel[1] - wheel[0]) / plant.track_width_m,
    ]
    acceleration = [(speed[i] - previous_speed[i]) / h for i in range(2)]
    jerk = [(acceleration[i] - previous_acc[i]) / h for i in range(2)]

    next_state = ca.vertcat(
        px,
        py,
        pth,
        w[0],
        w[1],
        angle_increment[0] / h,
        angle_increment[1] / h,
        new_drive_integral[0],
        new_drive_integral[1],
        *new_obs,
        *new_pid_int,
        *new_pid_der,
        e_x,
        e_y,
        speed[0],
        speed[1],
        acceleration[0],
        acceleration[1],
        *new_delayed,
    )
    out = ca.vertcat(
        e_x,
        e_y,
        x,
        y,
        voltage[0],
        voltage[1],
        jerk[0],
        jerk[1],
        applied_v,
        applied_w,
        voltage_raw[0],
        voltage_raw[1],
        travel_excess,
    )
    return ca.Function("loop_step", [state, human, theta], [next_state, out])


@dataclass(frozen=True)
class PaddedTrajectories:
    """A trajectory set on one time grid, padded to a common length.

    ``human`` (M, N, 3) world pelvis pose; ``mask`` (M, N) 1 after walking onset and before the
    end of each trajectory, else 0; ``initial`` (M, nx) initial loop states; ``lengths`` (M,).
    Padding repeats the last pose (the human stands still), so padded steps stay finite.
    """

    names: tuple[str, ...]
    human: NDArray[np.float64]
    mask: NDArray[np.float64]
    initial: NDArray[np.float64]
    lengths: NDArray[np.int64]

    @property
    def steps(self) -> int:
        return int(self.human.shape[1])


def pad_trajectories(
    plant: LoopPlant,
    names: list[str],
    poses: list[NDArray[np.float64]],
    onset_indices: list[int],
) -> PaddedTrajectories:
    """Stack trajectories of shape (N_i, 3) on one grid; see :class:`PaddedTrajectories`."""
    if not poses:
        raise ConfigError("the trajectory set is empty")
    n_max = max(len(p) for p in poses)
    human = np.zeros((len(poses), n_max, 3))
    mask = np.zeros((len(poses), n_max))
    initial = np.zeros((len(poses), plant.state_size))
    for m, (pose, onset) in enumerate(zip(poses, onset_indices, strict=True)):
        n = len(pose)
        human[m, :n] = pose[:, :3]
        human[m, n:] = pose[-1, :3]
        mask[m, onset:n] = 1.0
        initial[m] = initial_state(plant, pose[0])
    lengths = np.array([len(p) for p in poses], dtype=np.int64)
    return PaddedTrajectories(tuple(names), human, mask, initial, lengths)


def build_rollout(plant: LoopPlant, steps: int) -> Any:
    """``Function (initial (nx,), human (3, N), theta (6,)) -> outputs (n_out, N)`` over N steps."""
    import casadi as ca

    step = build_step(plant)
    accumulated = step.mapaccum("loop_rollout_steps", steps)
    x0 = ca.MX.sym("initial", plant.state_size)
    human = ca.MX.sym("human", 3, steps)
    theta = ca.MX.sym("theta", 6)
    _, outputs = accumulated(x0, human, ca.repmat(theta, 1, steps))
    return ca.Function("loop_rollout", [x0, human, theta], [outputs])


def rollout_numeric(
    plant: LoopPlant, theta: NDArray[np.float64], human: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Evaluate the smooth loop on one trajectory ``human`` (N, 3); outputs (N, n_out)."""
    rollout = build_rollout(plant, len(human))
    out = rollout(initial_state(plant, human[0]), human.T, np.asarray(theta, dtype=float))
    return np.asarray(out).T
