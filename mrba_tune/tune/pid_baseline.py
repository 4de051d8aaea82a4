"""The PID baseline's tuning procedure (the paper compares against a PID but gives no gains).

Procedure (documented so that the comparison can be repeated and judged):

1. Structure: the PID of :mod:`mrba_tune.control.controller` on the feedback-linearised axes (same
   linearisation as the proposed controller, no disturbance feed-forward), with the same gains
   on both axes, a fixed small derivative gain ``kd`` (default 0.02 s) and a fixed derivative
   filter (20 Hz). Anti-windup by conditional integration.
2. Grid: ``kp`` over :data:`DEFAULT_KP_GRID` (1 to 35 1/s, roughly logarithmic) times ``ki``
   over :data:`DEFAULT_KI_GRID` (0 to 80 1/s^2): 77 gain sets.
3. Every gain set is simulated on every training trajectory with the exact batched simulator
   (:func:`mrba_tune.sim.closed_loop.simulate_batch`: quantised sensors, identified wheels,
   saturation, the robot's computation delay).
4. Objective: the mean square tracking error e_x^2 + e_y^2 after the walking onset, pooled over
   all training samples (the quantity Table 1 summarises).
5. Admissible: stable on every trajectory, with a wheel voltage saturated during at most
   ``max_saturation_fraction`` (default 10 %) of the simulated time. Some saturation has to be
   allowed: the shipped recordings begin mid-walk and the generated scenario accelerates
   harder than the base can, so every useful controller saturates at times (the paper's gains
   11-17 % of the time on the shipped set), and a strict "never" picks the weakest gains
   (kp = 4, ki = 0, mean |e_x| 15 cm there). 10 % holds the PID to no stricter rule than the
   controller it is compared with. The
   admissible gain set with the lowest objective wins. If none is admissible, the stable one
   with the least saturation time wins (ties by the objective), and the result says so.

This is a fair but simple baseline: the same data, objective, simulator and limits as the
proposed controller, on a coarse grid (the CasADi tuner in :mod:`mrba_tune.tune.tuning` optimises
both controllers further).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mrba_tune.control.gains import ControllerLimits, GainSet, PidGains
from mrba_tune.errors import BadInputError, NumericalError
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.plant.arm import ArmGeometry
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim.closed_loop import DEFAULT_SUBSTEPS, TrajectoryLike, simulate_batch

DEFAULT_KP_GRID = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 11.0, 15.0, 20.0, 27.0, 35.0)
DEFAULT_KI_GRID = (0.0, 2.0, 5.0, 10.0, 20.0, 40.0, 80.0)
DEFAULT_KD_S = 0.02
DEFAULT_DERIVATIVE_FILTER_HZ = 20.0


@dataclass(frozen=True)
class BaselineCandidate:
    """One grid point and how it did on the training trajectories."""

    kp: float
    ki: float
    mean_square_error_cm2: float | None  # None when unstable
    stable: bool
    saturation_s: float
    clipped_s: float

    def admissible(self, simulated_s: float, max_saturation_fraction: float) -> bool:
        return self.stable and self.saturation_s <= max_saturation_fraction * simulated_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "kp": self.kp,
            "ki": self.ki,
            "mean_square_error_cm2": self.mean_square_error_cm2,
            "stable": self.stable,
            "saturation_s": self.saturation_s,
            "clipped_s": self.clipped_s,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BaselineCandidate:
        return cls(
            float(data["kp"]),
            float(data["ki"]),
            None if data["mean_square_error_cm2"] is None else float(data["mean_square_error_cm2"]),
            bool(data["stable"]),
            float(data["saturation_s"]),
            float(data["clipped_s"]),
        )


@dataclass(frozen=True)
class BaselineResult:
    """The chosen PID gain set, the whole grid, and whether the choice met every constraint."""

    gains: GainSet
    candidates: tuple[BaselineCandidate, ...]
    admissible: bool
    trajectories: tuple[str, ...]
    note: str

    def to_dict(self) -> dict[str, Any]:
        pid = self.gains.pid
        assert pid is not None  # the baseline always has PID gains
        return {
            "kp": list(pid.kp),
            "ki": list(pid.ki),
            "kd": list(pid.kd),
            "derivative_filter_hz": pid.derivative_filter_hz,
            "admissible": self.admissible,
            "trajectories": list(self.trajectories),
            "note": self.note,
            "candidates": [c.to_dict() for c in self.candidates],
        }


def pid_gain_set(
    kp: float,
    ki: float,
    kd: float = DEFAULT_KD_S,
    derivative_filter_hz: float = DEFAULT_DERIVATIVE_FILTER_HZ,
    *,
    sample_rate_hz: float = 200.0,
    setpoint_x_m: float = 0.5,
    setpoint_y_m: float = 0.0,
    limits: ControllerLimits | None = None,
) -> GainSet:
    """A PID gain set with the same gains on both axes."""
    return GainSet(
        controller="pid",
        sample_rate_hz=sample_rate_hz,
        setpoint_x_m=setpoint_x_m,
        setpoint_y_m=setpoint_y_m,
        pid=PidGains((kp, kp), (ki, ki), (kd, kd), derivative_filter_hz),
        limits=limits if limits is not None else ControllerLimits(),
        provenance={"procedure": "mrba_tune.tune.pid_baseline grid search"},
    )


def tune_pid_baseline(
    trajectories: Sequence[TrajectoryLike],
    model: MotorModel,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    *,
    kp_grid: Sequence[float] = DEFAULT_KP_GRID,
    ki_grid: Sequence[float] = DEFAULT_KI_GRID,
    kd: float = DEFAULT_KD_S,
    derivative_filter_hz: float = DEFAULT_DERIVATIVE_FILTER_HZ,
    setpoint_x_m: float = 0.5,
    setpoint_y_m: float = 0.0,
    limits: ControllerLimits | None = None,
    ideal_sensors: bool = False,
    substeps: int = DEFAULT_SUBSTEPS,
    start: str = "rest",
    max_saturation_fraction: float = 0.10,
    chunk_size: int = 20,
    progress: Callable[[int], None] | None = None,
) -> BaselineResult:
    """Run the documented grid search (module docstring) and return the chosen PID gains.

    ``ideal_sensors``, ``substeps`` and ``start`` are passed to the simulator (use the same as
    for the runs the baseline is compared with). ``progress`` is called with the number of gain
    sets finished after each chunk.

    Raises
    ------
    NumericalError
        If no gain set of the grid is stable on every training trajectory.
    """
    robot = robot if robot is not None else RobotConfig()
    if not trajectories:
        raise BadInputError("PID baseline: no training trajectories")
    grid = [(float(kp), float(ki)) for kp in kp_grid for ki in ki_grid]
    if not grid:
        raise BadInputError("PID baseline: empty gain grid")
    gain_sets = [
        pid_gain_set(
            kp,
            ki,
            kd,
            derivative_filter_hz,
            sample_rate_hz=robot.controller_rate_hz,
            setpoint_x_m=setpoint_x_m,
            setpoint_y_m=setpoint_y_m,
            limits=limits,
        )
        for kp, ki in grid
    ]
    h = 1.0 / robot.controller_rate_hz
    candidates: list[BaselineCandidate] = []
    for first in range(0, len(gain_sets), chunk_size):
        chunk = gain_sets[first : first + chunk_size]
        batch = simulate_batch(
            trajectories,
            model,
            chunk,
            robot,
            arm,
            ideal_sensors=ideal_sensors,
            substeps=substeps,
            start=start,
            record=("error_m", "voltage_saturated", "command_clipped"),
        )
        for (kp, ki), runs in zip(grid[first : first + chunk_size], batch.runs, strict=True):
            stable = all(run.stable for run in runs)
            squares = [
                np.sum(run.error_m[run.time_s >= run.walking_onset_s - 1e-12] ** 2, axis=1)
                for run in runs
            ]
            pooled = np.concatenate(squares) * 1e4
            mse = float(np.mean(pooled)) if stable and pooled.size else None
            saturation = sum(
                float(np.count_nonzero(np.any(run.voltage_saturated, axis=1))) * h for run in runs
            )
            clipped = sum(float(np.count_nonzero(run.command_clipped)) * h for run in runs)
            candidates.append(BaselineCandidate(kp, ki, mse, stable, saturation, clipped))
        if progress is not None:
            progress(len(chunk))
    simulated_s = sum((t.time_s.size) * h for t in trajectories)
    admissible = [
        c
        for c in candidates
        if c.admissible(simulated_s, max_saturation_fraction)
        and c.mean_square_error_cm2 is not None
    ]
    if admissible:
        best = min(admissible, key=lambda c: _finite_or_inf(c.mean_square_error_cm2))
        note = (
            f"kp = {best.kp:g} 1/s, ki = {best.ki:g} 1/s^2: lowest mean square error after onset "
            f"among {len(admissible)} of {len(candidates)} grid points that are stable and "
            f"saturate at most {100 * max_saturation_fraction:g} % of the time "
            f"({best.saturation_s:.2f} s of {simulated_s:.1f} s)"
        )
    else:
        stable_ones = [c for c in candidates if c.stable and c.mean_square_error_cm2 is not None]
        if not stable_ones:
            raise NumericalError(
                "PID baseline: no grid point is stable on every training trajectory; widen the "
                "grid or check the motor model"
            )
        best = min(
            stable_ones,
            key=lambda c: (c.saturation_s + c.clipped_s, _finite_or_inf(c.mean_square_error_cm2)),
        )
        note = (
            f"kp = {best.kp:g} 1/s, ki = {best.ki:g} 1/s^2: no grid point saturates less than "
            f"{100 * max_saturation_fraction:g} % of the time; "
            f"chosen for the least saturation and clipping ({best.saturation_s:.2f} s, "
            f"{best.clipped_s:.2f} s), then the error"
        )
    chosen = pid_gain_set(
        best.kp,
        best.ki,
        kd,
        derivative_filter_hz,
        sample_rate_hz=robot.controller_rate_hz,
        setpoint_x_m=setpoint_x_m,
        setpoint_y_m=setpoint_y_m,
        limits=limits,
    )
    return BaselineResult(
        chosen,
        tuple(candidates),
        bool(admissible),
        tuple(str(getattr(t, "name", "")) for t in trajectories),
        note,
    )


def _finite_or_inf(value: float | None) -> float:
    return math.inf if value is None else float(value)
