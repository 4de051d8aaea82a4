"""Closed-loop simulation speed: the compiled loop against the reference numpy loop and against
python-control, measured in the same run.

Figures are controller steps a second (one step = one trajectory sample of one gain set) on a
seeded 12 s gait scenario (2,401 steps) with the reference wheel model, the default drive
(1 kHz speed loop, 5 drive ticks a step) and quantised sensors. Wall-clock figures are the best
of a few repetitions; the CPU-time figure (``time.process_time``, summed over threads) says what
one core delivers when other processes share the machine. Goals (issue 12): per-step
``simulate`` >= 1,000,000 steps/s; the batched loop at batch 256 >= 3,000,000 steps/s on both
cores; ours >= 100x python-control's ``input_output_response`` on the same loop.

The python-control peer is what a user would pick to simulate this loop with it: the linearised
closed loop of both axes (:func:`mrba_tune.control.stability.axis_closed_loop_matrix` with the
drive, the same gains and delay; the human velocity enters the tracking error as in the
linearisation, ``x[k+1] += h d[k]``) as a discrete-time state-space system, driven by the walk's
velocity; ``input_output_response`` and ``forced_response`` on it. It is a much smaller model
(7 states an axis, no arm, no quantisation, no saturation, one update a step instead of five
drive ticks), so the ratio is conservative.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

REPEATS = 5


def _best(run: Callable[[], Any], repeats: int = REPEATS) -> tuple[float, float]:
    """(best wall time, its CPU time) [s] over ``repeats`` runs."""
    best = (float("inf"), float("inf"))
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        run()
        elapsed = (time.perf_counter() - wall, time.process_time() - cpu)
        best = min(best, elapsed)
    return best


def _walks() -> tuple[Any, Any]:
    from mrba_tune.data.gait import generate_scenario

    long_walk = generate_scenario(["straight"], duration_s=12.0, seed=11)
    first = slice(0, 401)  # its first 2 s
    short_walk = dataclasses.replace(
        long_walk,
        time_s=long_walk.time_s[first],
        x_m=long_walk.x_m[first],
        y_m=long_walk.y_m[first],
        heading_rad=long_walk.heading_rad[first],
    )
    return long_walk, short_walk


def _python_control_system(gains: Any, plant: Any) -> Any:
    import control
    import scipy.linalg

    from mrba_tune.control.stability import axis_closed_loop_matrix

    a_x = axis_closed_loop_matrix(gains, "x", plant=plant)
    a_y = axis_closed_loop_matrix(gains, "y", plant=plant)
    m = a_x.shape[0]
    h = plant.sample_period_s
    b = np.zeros((2 * m, 2))
    b[0, 0] = b[m, 1] = h
    c = np.zeros((2, 2 * m))
    c[0, 0] = c[1, m] = 1.0
    return control.ss(scipy.linalg.block_diag(a_x, a_y), b, c, np.zeros((2, 2)), dt=h)


def _nonlinear_system(gains: Any, plant: Any, human: Any) -> tuple[Any, Any]:
    """The full nonlinear loop as python-control's discrete-time ``NonlinearIOSystem``, one
    controller sample per update, written with the toolkit's own numpy functions (what a user
    would write to simulate this loop with python-control): state = robot pose, drive, previous
    wheel angles, LESO and PID state; input = the human pose; output = the tracking error.
    Quantised sensors, no computation delay (the bench's setting). Returns (system, x0)."""
    import control

    from mrba_tune.control.controller import (
        ControllerParameters,
        ControllerState,
        controller_step,
        initial_state,
    )
    from mrba_tune.plant.arm import measure
    from mrba_tune.plant.model import (
        DriveState,
        advance_sample,
        base_velocity,
        initial_drive_state,
        wheel_references,
    )
    from mrba_tune.sim.closed_loop import (
        _measured_wheel_speed,
        initial_robot_pose,
        relative_pose,
    )

    parameters = ControllerParameters.from_gains([gains], delay_samples=0)
    setpoint = parameters.setpoint_m

    def unpack(x: Any) -> tuple[Any, DriveState, Any, ControllerState]:
        rows = np.asarray(x, dtype=float).reshape(1, -1)
        pose = rows[:, 0:3]
        drive = DriveState(*(rows[:, 3 + 2 * i : 5 + 2 * i] for i in range(5)))
        previous = rows[:, 13:15]
        state = ControllerState(
            *(rows[:, 15 + 2 * i : 17 + 2 * i] for i in range(5)), np.zeros((1, 0, 2))
        )
        return pose, drive, previous, state

    def pack(pose: Any, drive: DriveState, previous: Any, state: ControllerState) -> Any:
        parts = [pose, *(getattr(drive, f) for f in DriveState.__dataclass_fields__), previous]
        parts += [getattr(state, f) for f in list(ControllerState.__dataclass_fields__)[:5]]
        return np.concatenate([np.ravel(p) for p in parts])

    def update(t: float, x: Any, u: Any, params: Any) -> Any:
        pose, drive, previous, state = unpack(x)
        true_pose = relative_pose(np.asarray(u, dtype=float).reshape(1, 3), pose)
        reading, _ = measure(true_pose, plant.arm, quantised=True)
        speed = _measured_wheel_speed(drive.wheel_angle, previous, plant, True)
        output = controller_step(
            state, reading.pose[:, :2], parameters, base_velocity(speed, plant)
        )
        outcome = advance_sample(pose, drive, wheel_references(output.command, plant), plant, True)
        return pack(outcome.pose, outcome.state, drive.wheel_angle, output.state)

    def error(t: float, x: Any, u: Any, params: Any) -> Any:
        pose = np.asarray(x, dtype=float)[None, :3]
        return (relative_pose(np.asarray(u, dtype=float).reshape(1, 3), pose)[:, :2] - setpoint)[0]

    first = np.array([[human.x_m[0], human.y_m[0], human.heading_rad[0]]])
    pose = initial_robot_pose(first, setpoint)
    reading, _ = measure(relative_pose(first, pose), plant.arm, quantised=True)
    zeros = np.zeros((1, 2))
    x0 = pack(
        pose,
        initial_drive_state(zeros, plant),
        zeros,
        initial_state(reading.pose[:, :2], parameters),
    )
    system = control.nlsys(
        update, error, inputs=3, outputs=2, states=x0.size, dt=plant.sample_period_s
    )
    return system, x0


def run() -> list[dict[str, str]]:
    import control

    from mrba_tune.control.gains import paper_gains
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.sim.closed_loop import engine_used, simulate, simulate_batch

    model = MotorModel.load("datasets/drive/synthetic/reference_wheels.yaml")
    robot = RobotConfig()
    walk, short = _walks()
    gains = paper_gains(observer_input="applied")
    steps, short_steps = walk.time_s.size, short.time_s.size
    rows: list[dict[str, str]] = []
    engine = engine_used("compiled")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

    simulate(walk, model, gains, robot)  # compile or load the cache
    wall, cpu = _best(lambda: simulate(walk, model, gains, robot))
    per_step = steps / wall
    reference_wall, _ = _best(
        lambda: simulate(walk, model, gains, robot, engine="reference"), repeats=1
    )
    reference = steps / reference_wall
    rows.append(
        {
            "figure": f"per-step simulate ({engine}), quantised sensors, 12 s walk",
            "value": f"{per_step:,.0f}",
            "unit": "steps/s",
            "note": f"CPU {steps / cpu:,.0f} steps/s; {wall * 1e3:.2f} ms a run; "
            f"{per_step / reference:,.0f}x the reference loop; goal >= 1,000,000",
        }
    )
    short_wall, _ = _best(lambda: simulate(short, model, gains, robot))
    rows.append(
        {
            "figure": f"per-step simulate ({engine}), 2 s walk (set-up share)",
            "value": f"{short_steps / short_wall:,.0f}",
            "unit": "steps/s",
            "note": f"{short_wall * 1e3:.2f} ms a run of {short_steps} steps",
        }
    )
    rows.append(
        {
            "figure": "per-step simulate (reference numpy loop), same walk",
            "value": f"{reference:,.0f}",
            "unit": "steps/s",
            "note": f"{reference_wall:.2f} s a run",
        }
    )

    batch = 256
    gain_sets = [dataclasses.replace(gains, q=(100.0 + i, 100.0 + i)) for i in range(batch)]
    threads = _numba_threads()
    for parallel in (True, False):
        simulate_batch([walk], model, gain_sets[:2], robot, parallel=parallel)
        wall_b, cpu_b = _best(
            lambda parallel=parallel: simulate_batch(
                [walk], model, gain_sets, robot, parallel=parallel
            ),
            repeats=3,
        )
        rate = batch * steps / wall_b
        label = f"parallel, {threads} threads" if parallel else "serial"
        rows.append(
            {
                "figure": f"batched loop ({engine}, {label}), batch {batch}, 12 s walk",
                "value": f"{rate:,.0f}",
                "unit": "steps/s",
                "note": f"CPU {batch * steps / cpu_b:,.0f} steps/s per core-second; "
                f"load average {load:.1f}"
                + ("; goal >= 3,000,000 on both cores" if parallel else ""),
            }
        )
    reference_batch, _ = _best(
        lambda: simulate_batch([short], model, gain_sets, robot, engine="reference"), repeats=1
    )
    rows.append(
        {
            "figure": f"batched loop (reference numpy), batch {batch}, 2 s walk",
            "value": f"{batch * short_steps / reference_batch:,.0f}",
            "unit": "steps/s",
            "note": "",
        }
    )

    plant = Plant.build(model, robot)
    system = _python_control_system(gains, plant)
    times = np.arange(steps) * plant.sample_period_s
    inputs = walk.velocity_m_s().T
    pc_wall, _ = _best(lambda: control.input_output_response(system, times, inputs), repeats=2)
    forced_wall, _ = _best(lambda: control.forced_response(system, times, inputs), repeats=2)
    rows.append(
        {
            "figure": "python-control input_output_response, linearised loop, 12 s walk",
            "value": f"{steps / pc_wall:,.0f}",
            "unit": "steps/s",
            "note": f"ours (per-step simulate) {per_step * pc_wall / steps:,.0f}x faster "
            f"(goal >= 100x); control {control.__version__}, {system.nstates} states",
        }
    )
    nonlinear, x0 = _nonlinear_system(gains, plant, walk)
    human = np.vstack([walk.x_m, walk.y_m, walk.heading_rad])
    started = time.perf_counter()
    response = control.input_output_response(nonlinear, times, human, x0)
    nonlinear_wall = time.perf_counter() - started
    ours = simulate_batch([walk], model, [gains], robot, record="full").runs[0][0]
    agreement = float(np.max(np.abs(response.outputs.T[: ours.samples] - ours.error_m)))
    rows.append(
        {
            "figure": "python-control input_output_response, the full nonlinear loop",
            "value": f"{steps / nonlinear_wall:,.0f}",
            "unit": "steps/s",
            "note": f"ours {per_step * nonlinear_wall / steps:,.0f}x faster; its error agrees "
            f"with ours to {agreement:.1e} m",
        }
    )
    rows.append(
        {
            "figure": "python-control forced_response, same linear system",
            "value": f"{steps / forced_wall:,.0f}",
            "unit": "steps/s",
            "note": f"ours {per_step * forced_wall / steps:,.1f}x faster",
        }
    )
    return rows


def _numba_threads() -> int:
    try:
        import numba
    except ImportError:
        return 1
    return int(numba.get_num_threads())


if __name__ == "__main__":
    for row in run():
        print(row)
