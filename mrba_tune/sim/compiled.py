"""The closed loop of :mod:`mrba_tune.sim.closed_loop` as one scalar loop compiled with numba.

The same arithmetic, in the same order, as the reference implementation (the numpy code of
:mod:`mrba_tune.sim.closed_loop`, :mod:`mrba_tune.plant.model`, :mod:`mrba_tune.plant.arm`,
:mod:`mrba_tune.control.controller` and
:func:`mrba_tune.ident.motor_model.first_order_step`), written for one walk and one gain set at
a time, so a controller sample costs a few hundred floating-point operations instead of a few
hundred numpy calls. ``tests/test_compiled_loop.py`` checks that both agree to 1e-12 m.

- :func:`run_walk` runs one (gain set, walk) pair; with the ``monitor`` flag it also runs the
  runtime controller's fault monitor (:class:`mrba_tune.control.controller.Controller`: the
  repeated-reading, workspace and non-finite checks that latch the controlled stop) as
  :func:`~mrba_tune.sim.closed_loop.simulate` does through the ``Controller`` object. Both
  engines run the protected-distance filter, the degraded mode at the d_hat clamp and the
  controlled stop's ramp, and follow a run the controller stopped until its command is at
  rest;
- :func:`run_batch_serial` and :func:`run_batch_parallel` run many pairs, one row after the
  other or across numba's threads, as :func:`~mrba_tune.sim.closed_loop.simulate_batch` (no
  runtime monitor, as in the reference batch). Rows are independent, so both give the same
  numbers; batches under :data:`PARALLEL_MIN_STEPS` steps run serial.

The Python side: :mod:`mrba_tune.sim.closed_loop` does the same checks and set-up for both
engines, then :func:`pack_plant`, :func:`pack_flags`, :func:`pack_gains`, :func:`pack_start` and
:func:`monitor_arrays` lay the plant, gains and start out as flat arrays, :func:`run_rows` runs
the loop and cuts the recorded series, and ``closed_loop`` builds the same
:class:`~mrba_tune.sim.closed_loop.SimulationResult` and stop reasons from them.

This module imports numba at its top; :mod:`mrba_tune.sim.closed_loop` imports it on first use
(``import mrba_tune`` stays cheap) and falls back to the reference loop, saying so once, when
that import fails. The compiled functions are cached on disk (``cache=True``: in
``__pycache__`` next to this module or, when that folder is read-only, in numba's user cache
folder); the first run after an install or an edit compiles them (15-25 s on a busy 2-core
machine).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit, prange, set_parallel_chunksize
from numpy.typing import NDArray

from mrba_tune.control.controller import (
    CLAMP_PERSISTENCE_S,
    D_HAT_LIMIT_M_S,
    DEGRADED_SPEED_FACTOR,
    MOVING_ANGULAR_SPEED_RAD_S,
    MOVING_SPEED_M_S,
    STOP_KINDS,
)
from mrba_tune.plant.model import FEEDFORWARD_DEADBAND_RAD_S

Array = NDArray[np.float64]

# Layout of the packed plant array (floats) and of the flags (integers) the loop reads.
PLANT_FIELDS = (
    "h",
    "wheel_radius",
    "track_width",
    "battery",
    "counts_per_rev",
    "inertia_l",
    "inertia_r",
    "input_gain_l",
    "input_gain_r",
    "viscous_l",
    "viscous_r",
    "coulomb_l",
    "coulomb_r",
    "offset_l",
    "offset_r",
    "kp_l",
    "kp_r",
    "ki_l",
    "ki_r",
    "drive_period",
    "substep_dt",
    "filter_memory",
    "divergence_error",
    # arm geometry
    "joint_spacing",
    "belt_width",
    "lower_0",
    "lower_1",
    "lower_2",
    "lower_3",
    "upper_0",
    "upper_1",
    "upper_2",
    "upper_3",
    "resolution_0",
    "resolution_1",
    "resolution_2",
    "resolution_3",
)
FLAG_FIELDS = (
    "periods_per_sample",
    "substeps",
    "ideal_drive",
    "exact_estimate",
    "feedforward",
    "saturation",
    "quantise_pose",
    "quantise_wheels",
    "ideal_sensors",
    "delay_samples",
    "monitor",
    "repeated_reading_limit",
)
# Per-row controller parameters (floats); observer input index and is_pid as floats too.
GAIN_FIELDS = (
    "setpoint_x",
    "setpoint_y",
    "k_x",
    "k_y",
    "l1_x",
    "l1_y",
    "l2_x",
    "l2_y",
    "kp_x",
    "kp_y",
    "ki_x",
    "ki_y",
    "kd_x",
    "kd_y",
    "derivative_memory",
    "max_linear",
    "max_angular",
    "min_x",
    "is_pid",
    "observer_input",
    "prediction_memory",
    "prediction_mean",
    "anti_windup",
    "min_distance",
    "deceleration_linear",
    "deceleration_angular",
)
# Per-row start state: robot pose (3), drive (speed 2, angle 2, encoder 2, filter 2,
# integral 2), previous wheel angle (2), d_hat (2), PID integral (2), held command (2).
START_SIZE = 21
# The runtime monitor's workspace check: the bounds (4 lower, 4 upper) for the heading guess
# (turn 0) and for the heading grid (turn pi / 360), and the grid itself.
MONITOR_BOUNDS = 16

# Stop codes the loop returns (and the number it returns with them). STOP_DIVERGED ends a run at
# once (the simulator's guard); STOP_CONTROLLER is the runtime controller's stop, a controlled
# stop the run follows to rest, with the kind (an index into controller.STOP_KINDS), the sample
# it began at and the number its reason quotes (x_m for below_min_x).
STOP_NONE, STOP_DIVERGED, STOP_CONTROLLER = 0, 1, 4
STOP_CONTROLLER_MOVING = 5  # the controller's stop, the walk ended before the command was at rest
KIND_NON_FINITE = STOP_KINDS.index("non_finite")
KIND_REPEATED = STOP_KINDS.index("repeated_reading")
KIND_WORKSPACE = STOP_KINDS.index("out_of_workspace")
KIND_BELOW_MIN_X = STOP_KINDS.index("below_min_x")
KIND_CLAMP = STOP_KINDS.index("d_hat_clamped")
# Columns of a row's outcome: samples recorded, stop code, quoted number, stop sample, kind,
# and the number the controller's stop quotes (kept when the run then diverges).
OUTCOME_SIZE = 6

# Series -> (first column, width) in the loop's output; the order of closed_loop.SERIES.
SERIES_WIDTHS = {
    "time_s": 1,
    "human_pose_world": 3,
    "robot_pose_world": 3,
    "relative_pose": 3,
    "measured_pose": 3,
    "arm_residual_m": 1,
    "travel_limit": 1,
    "error_m": 2,
    "linear_input": 2,
    "command": 2,
    "command_clipped": 1,
    "applied_command": 2,
    "wheel_reference_rad_s": 2,
    "wheel_speed_rad_s": 2,
    "measured_wheel_speed_rad_s": 2,
    "voltage_V": 2,
    "voltage_saturated": 2,
    "robot_velocity": 2,
    "x_hat_m": 2,
    "d_hat_m_s": 2,
    "disturbance_m_s": 2,
    "protected_distance_active": 1,
    "degraded": 1,
    "stopping": 1,
}
SERIES_ORDER = tuple(SERIES_WIDTHS)


def column_layout(names: Sequence[str]) -> tuple[NDArray[np.int64], dict[str, tuple[int, int]]]:
    """Columns of the recorded series: (start column per series of SERIES_ORDER or -1, and
    name -> (start, width) of the recorded ones)."""
    starts = np.full(len(SERIES_ORDER), -1, dtype=np.int64)
    where: dict[str, tuple[int, int]] = {}
    column = 0
    for index, name in enumerate(SERIES_ORDER):
        if name in names:
            starts[index] = column
            where[name] = (column, SERIES_WIDTHS[name])
            column += SERIES_WIDTHS[name]
    return starts, where


# --------------------------------------------------------------------------------------------
# The compiled loop (built on first use)
# --------------------------------------------------------------------------------------------

TWO_PI = 2.0 * math.pi
_PARALLEL = threading.Lock()
# Rows a thread takes at a time in the parallel batch: small chunks, not one block a thread, so a
# thread that other processes slow down takes fewer rows.
PARALLEL_CHUNK = 2
# Below this many steps in a batch the serial loop is faster: waking the threads costs
# milliseconds on a busy machine (measured: 2 rows x 2,401 steps take 3 ms serial, 16 ms parallel).
PARALLEL_MIN_STEPS = 100_000
HALF_PI = math.pi / 2
# The loop reads these module constants (frozen into the compiled code).
_D_HAT_LIMIT = float(D_HAT_LIMIT_M_S)
_DEADBAND = float(FEEDFORWARD_DEADBAND_RAD_S)
_MOVING_SPEED = float(MOVING_SPEED_M_S)
_MOVING_ANGULAR = float(MOVING_ANGULAR_SPEED_RAD_S)
_DEGRADED = float(DEGRADED_SPEED_FACTOR)
_CLAMP_PERSISTENCE = float(CLAMP_PERSISTENCE_S)


# --------------------------------------------------------------------------------------------
# The compiled loop
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def sign(x: float) -> float:  # np.sign: 0 at 0, NaN at NaN
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x * 0.0 if x != x else 0.0


@njit(cache=True)
def maximum(a: float, b: float) -> float:  # np.maximum: NaN propagates
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@njit(cache=True)
def clip(x: float, low: float, high: float) -> float:  # np.clip
    return min(max(x, low), high) if x == x else x


@njit(cache=True)
def fmod_python(a: float, b: float) -> float:  # np.mod (sign of the divisor)
    m = np.fmod(a, b)
    if m != 0.0:
        if (b < 0.0) != (m < 0.0):
            m += b
    else:
        m = math.copysign(0.0, b)
    return m


@njit(cache=True)
def sinc(x: float) -> float:  # np.sinc
    y = math.pi * (1.0e-20 if x == 0.0 else x)
    return math.sin(y) / y


@njit(cache=True)
def first_order_step(w, voltage, dt, inertia, input_gain, viscous, coulomb_friction, offset, decay):
    """:func:`mrba_tune.ident.motor_model.first_order_step` of one wheel, with its
    ``exp(-rate dt)`` computed once by the caller (the same number every step)."""
    v = sign(voltage) * maximum(abs(voltage) - 0.0, 0.0)  # dead_zone_voltage(V, 0)
    drive = (input_gain * v - offset) / inertia
    coulomb = coulomb_friction / inertia
    rate = viscous / inertia
    restart_sign = sign(drive) if abs(drive) > coulomb else 0.0
    moving_sign = sign(w) if w != 0.0 else restart_sign
    target = (drive - coulomb * moving_sign) / rate
    free = target + (w - target) * decay
    crosses = (moving_sign != 0.0) and (moving_sign * target < 0.0)
    crosses = crosses and (moving_sign * free < 0.0)
    if moving_sign == 0.0:
        return 0.0
    if not crosses:
        return free
    if restart_sign == 0.0:
        return 0.0
    ratio = (w - target) / -target
    time_to_zero = math.log(maximum(ratio, 1.0)) / rate
    remaining = clip(dt - time_to_zero, 0.0, dt)
    restart_target = (drive - coulomb * restart_sign) / rate
    return restart_target * (1.0 - math.exp(-rate * remaining))


@njit(cache=True)
def mean_speed(start, end, voltage, dt, inertia, input_gain, viscous, coulomb, offset):
    s = sign(start)
    fixed = (coulomb == 0.0) or ((s != 0.0) and (sign(end) == s))
    if not fixed:
        return 0.5 * (start + end)
    torque = (input_gain * voltage - offset - coulomb * s) * dt
    return (torque - inertia * (end - start)) / (viscous * dt)


@njit(cache=True)
def steady_voltage(speed, viscous, coulomb, offset, input_gain):
    s = sign(speed) if abs(speed) > _DEADBAND else 0.0
    return (viscous * speed + coulomb * s + offset) / input_gain


@njit(cache=True)
def inverse_kinematics(x, y, theta, joint_spacing, belt_width, out):
    half_belt = 0.5 * belt_width
    half_joint = 0.5 * joint_spacing
    offset_x = -half_belt * math.sin(theta)
    offset_y = half_belt * math.cos(theta)
    left_x = x + offset_x
    left_y = y + offset_y - half_joint
    right_x = x - offset_x
    right_y = y - offset_y + half_joint
    out[0] = math.hypot(left_x, left_y)
    out[1] = math.hypot(right_x, right_y)
    out[2] = math.atan2(left_y, left_x)
    out[3] = math.atan2(right_y, right_x)


@njit(cache=True)
def reachable(x, y, heading, bounds, offset, joint_spacing, belt_width, encoders):
    inverse_kinematics(x, y, heading, joint_spacing, belt_width, encoders)
    if not (abs(encoders[2]) < HALF_PI and abs(encoders[3]) < HALF_PI):
        return False
    for i in range(4):
        if not (encoders[i] >= bounds[offset + i] and encoders[i] <= bounds[offset + 4 + i]):
            return False
    return True


@njit(cache=True)
def move(pose, mean_l, mean_r, dt, wheel_radius, track_width):
    linear = wheel_radius * (mean_l + mean_r) / 2.0
    angular = wheel_radius * (mean_r - mean_l) / track_width
    turn = angular * dt
    chord = linear * dt * sinc(turn / TWO_PI)
    midpoint = pose[2] + turn / 2.0
    pose[0] = pose[0] + chord * math.cos(midpoint)
    pose[1] = pose[1] + chord * math.sin(midpoint)
    pose[2] = pose[2] + turn


@njit(cache=True)
def run_walk(
    human_pose,
    human_velocity,
    steps,
    plant,
    flags,
    gains,
    start,
    columns,
    monitor_bounds,
    heading_grid,
    out,
):
    """One walk; returns (samples recorded, stop code, the number the reason quotes, the
    sample the controller's stop began at, its kind)."""
    h = plant[0]
    wheel_radius, track_width, battery = plant[1], plant[2], plant[3]
    counts_per_rev = plant[4]
    inertia = plant[5:7]
    input_gain = plant[7:9]
    viscous = plant[9:11]
    coulomb = plant[11:13]
    offset = plant[13:15]
    drive_kp = plant[15:17]
    drive_ki = plant[17:19]
    period, dt, memory = plant[19], plant[20], plant[21]
    divergence_error = plant[22]
    joint_spacing, belt_width = plant[23], plant[24]
    lower = plant[25:29]
    upper = plant[29:33]
    resolution = plant[33:37]
    periods_per_sample, substeps = flags[0], flags[1]
    ideal_drive, exact = flags[2] != 0, flags[3] != 0
    feedforward, saturation = flags[4] != 0, flags[5] != 0
    quantise_pose, quantise_wheels = flags[6] != 0, flags[7] != 0
    ideal_sensors = flags[8] != 0
    n_d = flags[9]
    monitor = flags[10] != 0
    repeated_limit = flags[11]
    x_d, y_d = gains[0], gains[1]
    k_x, k_y = gains[2], gains[3]
    l1_x, l1_y, l2_x, l2_y = gains[4], gains[5], gains[6], gains[7]
    kp_x, kp_y, ki_x, ki_y, kd_x, kd_y = (
        gains[8],
        gains[9],
        gains[10],
        gains[11],
        gains[12],
        gains[13],
    )
    derivative_memory = gains[14]
    max_linear, max_angular, min_x = gains[15], gains[16], gains[17]
    is_pid = gains[18] != 0.0
    mode = int(gains[19])
    prediction_memory, prediction_mean = gains[20], gains[21]
    anti_windup = gains[22] != 0.0
    min_distance = gains[23]
    deceleration_v, deceleration_w = gains[24], gains[25]
    persistence = max(1, math.ceil(_CLAMP_PERSISTENCE / h - 1e-9))
    # exp(-(b / J) dt) of each wheel, as first_order_step computes it
    decay = np.empty(2)
    for i in range(2):
        decay[i] = math.exp(-(viscous[i] / inertia[i]) * dt)
    count_scale = counts_per_rev / TWO_PI
    count_angle = TWO_PI / counts_per_rev
    speed_scale = TWO_PI / (counts_per_rev * h)

    robot = start[0:3].copy()
    speed = start[3:5].copy()
    angle = start[5:7].copy()
    last = start[7:9].copy()
    filtered = start[9:11].copy()
    drive_integral = start[11:13].copy()
    previous_angle = start[13:15].copy()
    held_v, held_w = start[19], start[20]
    # the 'predicted' input's drive model (controller.predicted_base_velocity)
    predicted_v, predicted_w = held_v, held_w
    # the drive's report of the last sample (a wheel voltage at the battery limit)
    drive_saturated = False
    # controller state (set at k = 0 from the first measurement)
    x_hat_x = x_hat_y = 0.0
    d_hat_x, d_hat_y = start[15], start[16]
    integral_x, integral_y = start[17], start[18]
    derivative_x = derivative_y = 0.0
    previous_error_x = previous_error_y = 0.0
    history = np.empty((max(n_d, 1), 2))
    for i in range(n_d):
        history[i, 0] = held_v
        history[i, 1] = held_w
    # the plant's delay line: the last n_d + 1 computed commands
    line = np.empty((n_d + 1, 2))
    encoders = np.empty(4)
    held = np.empty(4)
    probe = np.empty(4)
    voltage = np.empty(2)
    voltage_sum = np.empty(2)
    saturated = np.zeros(2, dtype=np.bool_)
    reference = np.empty(2)
    next_pose = np.empty(3)
    wheel = np.empty(2)
    wheel_angle = np.empty(2)
    reading = np.empty(2)
    filt = np.empty(2)
    integ = np.empty(2)
    # the runtime monitor
    stopped = False
    moving = False
    repeats = 0
    have_last = False
    last_x = last_y = 0.0
    heading_guess = 0.0
    # the controlled stop: the last command sent, the stop's sample and kind; the degraded mode
    sent_v, sent_w = held_v, held_w
    began = -1
    kind = -1
    clamp_count = 0
    stop_quoted = 0.0

    done = steps
    code = STOP_NONE
    quoted = 0.0
    for k in range(steps):
        time_s = k * h
        # 1. true relative pose (eq. 1)
        hx, hy, hth = human_pose[k, 0], human_pose[k, 1], human_pose[k, 2]
        dx = hx - robot[0]
        dy = hy - robot[1]
        c, s = math.cos(robot[2]), math.sin(robot[2])
        theta = fmod_python(hth - robot[2] + math.pi, TWO_PI) - math.pi
        rel_x = c * dx + s * dy
        rel_y = -s * dx + c * dy
        error_x, error_y = rel_x - x_d, rel_y - y_d
        norm = math.hypot(error_x, error_y)
        finite = math.isfinite(rel_x) and math.isfinite(rel_y) and math.isfinite(theta)
        if not finite or norm > divergence_error:
            done, code, stop_quoted, quoted = k, STOP_DIVERGED, quoted, norm
            break
        # 2. the arm: IK -> stops -> quantised encoders -> FK
        inverse_kinematics(rel_x, rel_y, theta, joint_spacing, belt_width, encoders)
        at_limit = False
        for i in range(4):
            if encoders[i] < lower[i] or encoders[i] > upper[i]:
                at_limit = True
            held[i] = clip(encoders[i], lower[i], upper[i])
            if quantise_pose:
                held[i] = np.rint(held[i] / resolution[i]) * resolution[i]
        half = 0.5 * joint_spacing
        left_x = held[0] * math.cos(held[2])
        left_y = half + held[0] * math.sin(held[2])
        right_x = held[1] * math.cos(held[3])
        right_y = -half + held[1] * math.sin(held[3])
        reading_x = 0.5 * (left_x + right_x)
        reading_y = 0.5 * (left_y + right_y)
        chord_x = left_x - right_x
        chord_y = left_y - right_y
        reading_theta = math.atan2(-chord_x, chord_y)
        residual = math.hypot(chord_x, chord_y) - belt_width
        if ideal_sensors:
            x_m, y_m = rel_x, rel_y
        else:
            x_m, y_m = reading_x, reading_y
        # 6. measured wheel speeds from the wheel encoders (known at t_k)
        if quantise_wheels:
            measured_l = (
                np.floor(angle[0] * count_scale) - np.floor(previous_angle[0] * count_scale)
            ) * speed_scale
            measured_r = (
                np.floor(angle[1] * count_scale) - np.floor(previous_angle[1] * count_scale)
            ) * speed_scale
        else:
            measured_l = (angle[0] - previous_angle[0]) / h
            measured_r = (angle[1] - previous_angle[1]) / h
        base_v = wheel_radius * (measured_l + measured_r) / 2.0
        base_w = wheel_radius * (measured_r - measured_l) / track_width
        # 3. the controller
        if k == 0:
            x_hat_x, x_hat_y = x_m, y_m
            previous_error_x, previous_error_y = x_m - x_d, y_m - y_d
        estimate_x_hat_x, estimate_x_hat_y = x_hat_x, x_hat_y
        estimate_d_hat_x, estimate_d_hat_y = d_hat_x, d_hat_y
        latched = stopped
        if monitor and not latched:
            # the runtime controller's checks before a step (Controller.step_pose, t_s None)
            if not (math.isfinite(x_m) and math.isfinite(y_m)):
                latched, kind = True, KIND_NON_FINITE
            else:
                same = have_last and x_m == last_x and y_m == last_y
                repeats = repeats + 1 if same and moving else 0
                have_last, last_x, last_y = True, x_m, y_m
                if repeats >= repeated_limit:
                    latched, kind = True, KIND_REPEATED
            if not latched:
                ok = reachable(
                    x_m, y_m, heading_guess, monitor_bounds, 0, joint_spacing, belt_width, probe
                )
                if not ok:
                    for j in range(heading_grid.shape[0]):
                        if reachable(
                            x_m,
                            y_m,
                            heading_grid[j],
                            monitor_bounds,
                            8,
                            joint_spacing,
                            belt_width,
                            probe,
                        ):
                            ok = True
                            heading_guess = heading_grid[j]
                            break
                if not ok:
                    latched, kind = True, KIND_WORKSPACE
        # x_m below min_x_m: the runtime controller stops (Controller._advance)
        if not latched and not x_m >= min_x:
            latched, kind, quoted = True, KIND_BELOW_MIN_X, x_m
        if monitor and not latched and not (math.isfinite(base_v) and math.isfinite(base_w)):
            latched, kind = True, KIND_NON_FINITE
        clipped = False
        protected = False
        degraded = False
        if not latched:
            degraded = clamp_count > 0
            factor = _DEGRADED if degraded else 1.0
            error_mx, error_my = x_m - x_d, y_m - y_d
            next_derivative_x = (
                derivative_memory * derivative_x
                + (1.0 - derivative_memory) * (error_mx - previous_error_x) / h
            )
            next_derivative_y = (
                derivative_memory * derivative_y
                + (1.0 - derivative_memory) * (error_my - previous_error_y) / h
            )
            if is_pid:
                linear_x = -(kp_x * error_mx + ki_x * integral_x + kd_x * next_derivative_x)
                linear_y = -(kp_y * error_my + ki_y * integral_y + kd_y * next_derivative_y)
            else:
                linear_x = -k_x * error_mx - d_hat_x
                linear_y = -k_y * error_my - d_hat_y
            raw_v = -linear_x - (y_m / x_m) * linear_y
            raw_w = -linear_y / x_m
            # the protected distance (controller.protect_distance)
            if x_m > 0.0 and math.hypot(x_m, y_m) < min_distance and raw_v > 0.0:
                raw_v = 0.0
                protected = True
            limit_v = max_linear * factor
            limit_w = max_angular * factor
            ratio_v = limit_v / abs(raw_v) if abs(raw_v) > limit_v else 1.0
            ratio_w = limit_w / abs(raw_w) if abs(raw_w) > limit_w else 1.0
            scale = min(ratio_v, ratio_w)
            command_v, command_w = raw_v * scale, raw_w * scale
            clipped = scale < 1.0
            if n_d > 0:
                executing_v, executing_w = history[0, 0], history[0, 1]
            else:
                executing_v, executing_w = command_v, command_w
            gap_v, gap_w = predicted_v - executing_v, predicted_w - executing_w
            next_predicted_v = executing_v + prediction_memory * gap_v
            next_predicted_w = executing_w + prediction_memory * gap_w
            if mode == 1:
                input_x, input_y = linear_x, linear_y
            elif mode == 2:
                input_x, input_y = -base_v + y_m * base_w, -x_m * base_w
            else:
                if mode == 3:
                    executing_v = executing_v + prediction_mean * gap_v
                    executing_w = executing_w + prediction_mean * gap_w
                input_x = -executing_v + y_m * executing_w
                input_y = -x_m * executing_w
            observer_error_x = x_hat_x - x_m
            observer_error_y = x_hat_y - y_m
            new_x_hat_x = x_hat_x + h * (input_x + d_hat_x) - l1_x * observer_error_x
            new_x_hat_y = x_hat_y + h * (input_y + d_hat_y) - l1_y * observer_error_y
            new_d_hat_x = d_hat_x - l2_x * observer_error_x
            new_d_hat_y = d_hat_y - l2_y * observer_error_y
            # anti-windup: conditional integration (controller.controller_step)
            windup = (mode == 1 and clipped) or (mode != 2 and drive_saturated)
            if anti_windup and windup:
                new_d_hat_x, new_d_hat_y = d_hat_x, d_hat_y
            bounded_x = clip(new_d_hat_x, -_D_HAT_LIMIT, _D_HAT_LIMIT)
            bounded_y = clip(new_d_hat_y, -_D_HAT_LIMIT, _D_HAT_LIMIT)
            clamped = (bounded_x != new_d_hat_x) or (bounded_y != new_d_hat_y)
            next_clamp_count = clamp_count + 1 if clamped else 0
            if next_clamp_count >= persistence:
                # the clamp persisted: the runtime controller stops, its state kept
                latched, kind, quoted = True, KIND_CLAMP, time_s
            else:
                clamp_count = next_clamp_count
                x_hat_x, x_hat_y = new_x_hat_x, new_x_hat_y
                d_hat_x, d_hat_y = bounded_x, bounded_y
                if not clipped:
                    integral_x = integral_x + h * error_mx
                    integral_y = integral_y + h * error_my
                derivative_x, derivative_y = next_derivative_x, next_derivative_y
                previous_error_x, previous_error_y = error_mx, error_my
                predicted_v, predicted_w = next_predicted_v, next_predicted_w
                if n_d > 0:
                    for i in range(n_d - 1):
                        history[i, 0] = history[i + 1, 0]
                        history[i, 1] = history[i + 1, 1]
                    history[n_d - 1, 0] = command_v
                    history[n_d - 1, 1] = command_w
                moving = abs(command_v) >= _MOVING_SPEED or abs(command_w) >= _MOVING_ANGULAR
        if latched:
            # the controlled stop (controller.stop_ramp) from the last command sent
            if not stopped:
                began = k
            stopped = True
            moving = False
            linear_x = linear_y = 0.0
            clipped = protected = degraded = False
            command_v = sign(sent_v) * maximum(abs(sent_v) - deceleration_v * h, 0.0)
            command_w = sign(sent_w) * maximum(abs(sent_w) - deceleration_w * h, 0.0)
        sent_v, sent_w = command_v, command_w
        # 4. computation delay
        line[k % (n_d + 1), 0] = command_v
        line[k % (n_d + 1), 1] = command_w
        if k >= n_d:
            applied_v = line[(k - n_d) % (n_d + 1), 0]
            applied_w = line[(k - n_d) % (n_d + 1), 1]
        else:
            applied_v, applied_w = held_v, held_w
        # 5. wheel references; 7.-8. the drive and the wheels over [t_k, t_k+1)
        half_track = 0.5 * track_width
        reference[0] = (applied_v - applied_w * half_track) / wheel_radius
        reference[1] = (applied_v + applied_w * half_track) / wheel_radius
        speed_0_l, speed_0_r = speed[0], speed[1]
        next_pose[0], next_pose[1], next_pose[2] = robot[0], robot[1], robot[2]
        new_speed_l, new_speed_r = speed[0], speed[1]
        new_angle_l, new_angle_r = angle[0], angle[1]
        new_last_l, new_last_r = last[0], last[1]
        new_filter_l, new_filter_r = filtered[0], filtered[1]
        new_integral_l, new_integral_r = drive_integral[0], drive_integral[1]
        if ideal_drive:
            for i in range(2):
                voltage_sum[i] = steady_voltage(
                    reference[i], viscous[i], coulomb[i], offset[i], input_gain[i]
                )
                saturated[i] = abs(voltage_sum[i]) > battery
            move(next_pose, reference[0], reference[1], h, wheel_radius, track_width)
            new_speed_l, new_speed_r = reference[0], reference[1]
            new_angle_l = angle[0] + reference[0] * h
            new_angle_r = angle[1] + reference[1] * h
            new_last_l, new_last_r = new_angle_l, new_angle_r
            new_filter_l, new_filter_r = reference[0], reference[1]
            mean_voltage_l, mean_voltage_r = voltage_sum[0], voltage_sum[1]
        else:
            wheel[0], wheel[1] = speed[0], speed[1]
            wheel_angle[0], wheel_angle[1] = angle[0], angle[1]
            reading[0], reading[1] = last[0], last[1]
            filt[0], filt[1] = filtered[0], filtered[1]
            integ[0], integ[1] = drive_integral[0], drive_integral[1]
            voltage_sum[0] = voltage_sum[1] = 0.0
            saturated[0] = saturated[1] = False
            for _ in range(periods_per_sample):
                for i in range(2):
                    if exact:
                        estimate = wheel[i]
                    else:
                        if quantise_wheels:
                            value = np.floor(wheel_angle[i] * count_scale) * count_angle
                        else:
                            value = wheel_angle[i]
                        estimate = (value - reading[i]) / period
                        reading[i] = value
                    if memory == 0.0:
                        filt[i] = estimate
                    else:
                        filt[i] = memory * filt[i] + (1.0 - memory) * estimate
                    speed_error = reference[i] - filt[i]
                    raw = drive_kp[i] * speed_error + drive_ki[i] * integ[i]
                    if feedforward:
                        raw = raw + steady_voltage(
                            reference[i], viscous[i], coulomb[i], offset[i], input_gain[i]
                        )
                    if not saturation:
                        voltage[i] = raw
                        integ[i] = integ[i] + period * speed_error
                    else:
                        voltage[i] = clip(raw, -battery, battery)
                        if abs(raw) > battery:
                            saturated[i] = True
                        else:
                            integ[i] = integ[i] + period * speed_error
                    voltage_sum[i] = voltage_sum[i] + voltage[i]
                for _ in range(substeps):
                    end_l = first_order_step(
                        wheel[0],
                        voltage[0],
                        dt,
                        inertia[0],
                        input_gain[0],
                        viscous[0],
                        coulomb[0],
                        offset[0],
                        decay[0],
                    )
                    end_r = first_order_step(
                        wheel[1],
                        voltage[1],
                        dt,
                        inertia[1],
                        input_gain[1],
                        viscous[1],
                        coulomb[1],
                        offset[1],
                        decay[1],
                    )
                    mean_l = mean_speed(
                        wheel[0],
                        end_l,
                        voltage[0],
                        dt,
                        inertia[0],
                        input_gain[0],
                        viscous[0],
                        coulomb[0],
                        offset[0],
                    )
                    mean_r = mean_speed(
                        wheel[1],
                        end_r,
                        voltage[1],
                        dt,
                        inertia[1],
                        input_gain[1],
                        viscous[1],
                        coulomb[1],
                        offset[1],
                    )
                    move(next_pose, mean_l, mean_r, dt, wheel_radius, track_width)
                    wheel_angle[0] = wheel_angle[0] + mean_l * dt
                    wheel_angle[1] = wheel_angle[1] + mean_r * dt
                    wheel[0], wheel[1] = end_l, end_r
            if exact:
                reading[0], reading[1] = wheel_angle[0], wheel_angle[1]
            new_speed_l, new_speed_r = wheel[0], wheel[1]
            new_angle_l, new_angle_r = wheel_angle[0], wheel_angle[1]
            new_last_l, new_last_r = reading[0], reading[1]
            new_filter_l, new_filter_r = filt[0], filt[1]
            new_integral_l, new_integral_r = integ[0], integ[1]
            mean_voltage_l = voltage_sum[0] / periods_per_sample
            mean_voltage_r = voltage_sum[1] / periods_per_sample
        # record the sample
        row = out[k]
        column = columns[0]
        if column >= 0:
            row[column] = time_s
        column = columns[1]
        if column >= 0:
            row[column], row[column + 1], row[column + 2] = hx, hy, hth
        column = columns[2]
        if column >= 0:
            row[column], row[column + 1], row[column + 2] = robot[0], robot[1], robot[2]
        column = columns[3]
        if column >= 0:
            row[column], row[column + 1], row[column + 2] = rel_x, rel_y, theta
        column = columns[4]
        if column >= 0:
            row[column], row[column + 1], row[column + 2] = x_m, y_m, reading_theta
        column = columns[5]
        if column >= 0:
            row[column] = residual
        column = columns[6]
        if column >= 0:
            row[column] = 1.0 if at_limit else 0.0
        column = columns[7]
        if column >= 0:
            row[column], row[column + 1] = error_x, error_y
        column = columns[8]
        if column >= 0:
            row[column], row[column + 1] = linear_x, linear_y
        column = columns[9]
        if column >= 0:
            row[column], row[column + 1] = command_v, command_w
        column = columns[10]
        if column >= 0:
            row[column] = 1.0 if clipped else 0.0
        column = columns[11]
        if column >= 0:
            row[column], row[column + 1] = applied_v, applied_w
        column = columns[12]
        if column >= 0:
            row[column], row[column + 1] = reference[0], reference[1]
        column = columns[13]
        if column >= 0:
            row[column], row[column + 1] = speed_0_l, speed_0_r
        column = columns[14]
        if column >= 0:
            row[column], row[column + 1] = measured_l, measured_r
        column = columns[15]
        if column >= 0:
            row[column], row[column + 1] = mean_voltage_l, mean_voltage_r
        column = columns[16]
        if column >= 0:
            row[column] = 1.0 if saturated[0] else 0.0
            row[column + 1] = 1.0 if saturated[1] else 0.0
        column = columns[17]
        if column >= 0:
            row[column] = wheel_radius * (speed_0_l + speed_0_r) / 2.0
            row[column + 1] = wheel_radius * (speed_0_r - speed_0_l) / track_width
        column = columns[18]
        if column >= 0:
            row[column], row[column + 1] = estimate_x_hat_x, estimate_x_hat_y
        column = columns[19]
        if column >= 0:
            row[column], row[column + 1] = estimate_d_hat_x, estimate_d_hat_y
        column = columns[20]
        if column >= 0:
            vx, vy = human_velocity[k, 0], human_velocity[k, 1]
            row[column] = c * vx + s * vy
            row[column + 1] = -s * vx + c * vy
        column = columns[21]
        if column >= 0:
            row[column] = 1.0 if protected else 0.0
        column = columns[22]
        if column >= 0:
            row[column] = 1.0 if degraded else 0.0
        column = columns[23]
        if column >= 0:
            row[column] = 1.0 if stopped else 0.0
        if stopped and command_v == 0.0 and command_w == 0.0:
            # a run the controller stopped ends when the command is at rest
            done, code = k + 1, STOP_CONTROLLER
            break
        previous_angle[0], previous_angle[1] = angle[0], angle[1]
        drive_saturated = saturated[0] or saturated[1]
        robot[0], robot[1], robot[2] = next_pose[0], next_pose[1], next_pose[2]
        speed[0], speed[1] = new_speed_l, new_speed_r
        angle[0], angle[1] = new_angle_l, new_angle_r
        last[0], last[1] = new_last_l, new_last_r
        filtered[0], filtered[1] = new_filter_l, new_filter_r
        drive_integral[0], drive_integral[1] = new_integral_l, new_integral_r
    if stopped and code == STOP_NONE:
        code = STOP_CONTROLLER_MOVING
    return done, code, quoted, began, kind, stop_quoted


@njit(cache=True)
def run_batch_serial(
    poses,
    velocities,
    offsets,
    lengths,
    walk_of_row,
    plant,
    flags,
    gains,
    starts,
    columns,
    monitor_bounds,
    heading_grid,
    out,
    result,
):
    """Rows (gain set, walk) one after the other; ``result[row]`` = (done, code, quoted)."""
    for row in range(gains.shape[0]):
        walk = walk_of_row[row]
        first, steps = offsets[walk], lengths[walk]
        done, code, quoted, began, kind, stop_quoted = run_walk(
            poses[first : first + steps],
            velocities[first : first + steps],
            steps,
            plant,
            flags,
            gains[row],
            starts[row],
            columns,
            monitor_bounds,
            heading_grid,
            out[row],
        )
        result[row, 0], result[row, 1], result[row, 2] = done, code, quoted
        result[row, 3], result[row, 4], result[row, 5] = began, kind, stop_quoted


@njit(cache=True, parallel=True)
def run_batch_parallel(
    poses,
    velocities,
    offsets,
    lengths,
    walk_of_row,
    plant,
    flags,
    gains,
    starts,
    columns,
    monitor_bounds,
    heading_grid,
    out,
    result,
):
    """As :func:`run_batch_serial`, rows spread over numba's threads (in chunks of
    :data:`PARALLEL_CHUNK` rows, set by the caller)."""
    for row in prange(gains.shape[0]):
        walk = walk_of_row[row]
        first, steps = offsets[walk], lengths[walk]
        done, code, quoted, began, kind, stop_quoted = run_walk(
            poses[first : first + steps],
            velocities[first : first + steps],
            steps,
            plant,
            flags,
            gains[row],
            starts[row],
            columns,
            monitor_bounds,
            heading_grid,
            out[row],
        )
        result[row, 0], result[row, 1], result[row, 2] = done, code, quoted
        result[row, 3], result[row, 4], result[row, 5] = began, kind, stop_quoted


# --------------------------------------------------------------------------------------------
# Packing the plant, the gains and the start, and running rows
# --------------------------------------------------------------------------------------------


def pack_plant(plant: Any, divergence_error_m: float) -> Array:
    """The :class:`~mrba_tune.plant.model.Plant` as the flat array the loop reads
    (:data:`PLANT_FIELDS`)."""
    arm = plant.arm
    values = [
        plant.sample_period_s,
        plant.wheel_radius_m,
        plant.track_width_m,
        plant.battery_voltage_V,
        float(plant.counts_per_rev),
        *np.asarray(plant.inertia, dtype=float),
        *np.asarray(plant.input_gain, dtype=float),
        *np.asarray(plant.viscous_friction, dtype=float),
        *np.asarray(plant.coulomb_friction, dtype=float),
        *np.asarray(plant.torque_offset, dtype=float),
        *np.asarray(plant.drive_kp_V_s_rad, dtype=float),
        *np.asarray(plant.drive_ki_V_rad, dtype=float),
        plant.drive_period_s,
        plant.drive_period_s / plant.substeps,
        plant.drive_filter_memory,
        float(divergence_error_m),
        arm.joint_spacing_m,
        arm.belt_width_m,
        *arm.lower_limits,
        *arm.upper_limits,
        *arm.encoder_resolution,
    ]
    packed = np.array(values, dtype=float)
    assert packed.shape == (len(PLANT_FIELDS),)
    return packed


def pack_flags(
    plant: Any,
    *,
    quantise_pose: bool,
    quantise_wheels: bool,
    ideal_sensors: bool,
    monitor: bool,
    repeated_reading_limit: int,
) -> NDArray[np.int64]:
    """Integer settings of the loop (:data:`FLAG_FIELDS`)."""
    drive = plant.drive
    return np.array(
        [
            plant.periods_per_sample,
            plant.substeps,
            drive.ideal,
            drive.speed_estimate == "exact",
            drive.feedforward,
            drive.saturation,
            quantise_pose,
            quantise_wheels,
            ideal_sensors,
            plant.delay_samples,
            monitor,
            repeated_reading_limit,
        ],
        dtype=np.int64,
    )


def pack_gains(parameters: Any) -> Array:
    """(B, len(GAIN_FIELDS)) rows of :class:`~mrba_tune.control.controller.ControllerParameters`."""
    p = parameters
    return np.column_stack(
        [
            p.setpoint_m,
            p.k,
            p.observer_position_gain,
            p.observer_disturbance_gain,
            p.kp,
            p.ki,
            p.kd,
            p.derivative_memory[:, 0],
            p.max_linear_speed_m_s,
            p.max_angular_speed_rad_s,
            p.min_x_m,
            p.is_pid.astype(float),
            p.observer_input.astype(float),
            _row(p.prediction_memory, p.batch_size, 0.0),
            _row(p.prediction_mean, p.batch_size, 0.0),
            _row(p.anti_windup, p.batch_size, 0.0),
            _row(p.min_distance_m, p.batch_size, 0.0),
            p.deceleration,
        ]
    ).astype(float)


def _row(values: Any, size: int, default: float) -> Array:
    """A per-row parameter that may be None (the controller's default then applies)."""
    return np.full(size, default) if values is None else np.asarray(values, dtype=float)


def pack_start(robot_pose: Array, begin: Any) -> Array:
    """(B, START_SIZE) start rows: robot pose, drive state, previous wheel angle, d_hat, PID
    integral and the held command (``closed_loop._Start``)."""
    drive = begin.drive
    return np.column_stack(
        [
            robot_pose,
            drive.wheel_speed,
            drive.wheel_angle,
            drive.encoder_angle,
            drive.speed_filter,
            drive.integral,
            begin.previous_angle,
            begin.d_hat,
            begin.integral,
            begin.command,
        ]
    ).astype(float)


def monitor_arrays(arm: Any) -> tuple[Array, Array]:
    """Bounds of the runtime controller's workspace check (``Controller._reachable``): lower and
    upper encoder bounds for the heading guess (turn 0) then for the heading grid (turn pi / N),
    and the grid of N headings."""
    from mrba_tune.control.controller import _WORKSPACE_HEADINGS, TRAVEL_TOLERANCE_COUNTS

    bounds = []
    for turn in (0.0, math.pi / _WORKSPACE_HEADINGS):
        slider_slack = 0.5 * arm.belt_width_m * turn + arm.residual_threshold_m
        angle_slack = slider_slack / max(arm.min_slider_m - slider_slack, 1e-3)
        slack = TRAVEL_TOLERANCE_COUNTS * arm.encoder_resolution + np.array(
            [slider_slack, slider_slack, angle_slack, angle_slack]
        )
        bounds.extend([arm.lower_limits - slack, arm.upper_limits + slack])
    grid = np.linspace(-math.pi, math.pi, _WORKSPACE_HEADINGS, endpoint=False)
    return np.concatenate(bounds), grid


def run_rows(
    walks: Sequence[tuple[Array, Array]],
    walk_of_row: Sequence[int],
    plant: Array,
    flags: NDArray[np.int64],
    gains: Array,
    starts: Array,
    names: Sequence[str],
    monitor: tuple[Array, Array],
    parallel: bool,
) -> tuple[list[dict[str, Array]], NDArray[np.float64]]:
    """Run rows (gain row i on walk ``walk_of_row[i]``; walks are (pose (N, 3), velocity
    (N, 2))); returns per row the recorded series cut at the last valid sample, and
    (B, OUTCOME_SIZE) = (samples recorded, stop code, quoted number, stop sample, kind, the
    number the controller's stop quotes)."""
    lengths = np.array([pose.shape[0] for pose, _ in walks], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    poses = np.ascontiguousarray(np.concatenate([pose for pose, _ in walks]), dtype=float)
    velocities = np.ascontiguousarray(np.concatenate([v for _, v in walks]), dtype=float)
    rows_walk = np.asarray(walk_of_row, dtype=np.int64)
    columns, where = column_layout(names)
    width = sum(w for _, w in where.values())
    out = np.empty((len(rows_walk), int(lengths.max()), width))
    result = np.zeros((len(rows_walk), OUTCOME_SIZE))
    # numba's default (workqueue) threading layer aborts the process when two threads launch
    # parallel work at once (a threaded Dask worker, say): only one caller at a time runs the
    # parallel loop, the others the serial one (same results, tested).
    work = int(lengths[rows_walk].sum())
    parallel_now = (
        parallel
        and len(rows_walk) > 1
        and work >= PARALLEL_MIN_STEPS
        and _PARALLEL.acquire(blocking=False)
    )
    previous = set_parallel_chunksize(PARALLEL_CHUNK) if parallel_now else 0
    try:
        runner = run_batch_parallel if parallel_now else run_batch_serial
        runner(
            poses,
            velocities,
            offsets,
            lengths,
            rows_walk,
            np.ascontiguousarray(plant, dtype=float),
            np.ascontiguousarray(flags, dtype=np.int64),
            np.ascontiguousarray(gains, dtype=float),
            np.ascontiguousarray(starts, dtype=float),
            columns,
            np.ascontiguousarray(monitor[0], dtype=float),
            np.ascontiguousarray(monitor[1], dtype=float),
            out,
            result,
        )
    finally:
        if parallel_now:
            set_parallel_chunksize(previous)
            _PARALLEL.release()
    series = []
    for row in range(len(rows_walk)):
        n = int(result[row, 0])
        series.append(
            {
                name: out[row, :n, c] if w == 1 else out[row, :n, c : c + w]
                for name, (c, w) in where.items()
            }
        )
    return series, result
