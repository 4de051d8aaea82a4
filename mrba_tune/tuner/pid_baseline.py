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

6. Held out (what ``simulate`` reports): :func:`held_out_pid_baseline` never tunes the PID of
   a walk on that walk: by default leave-one-out (each walk's PID is the choice on the other
   walks; the grid is simulated once and pooled per choice), or once on a training set; a
   reported walk that is also a training walk is marked in-sample. :func:`simulation_baseline`
   picks what :func:`mrba_tune.sim.closed_loop.run_simulation_study` needs.

This is a fair but simple baseline: the same data, objective, simulator and limits as the
proposed controller, on a coarse grid (the CasADi tuner in :mod:`mrba_tune.tuner.tuning` optimises
both controllers further).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from mrba_tune.control.gains import ControllerLimits, GainSet, PidGains
from mrba_tune.errors import BadInputError, ConfigError, NumericalError
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.plant.arm import ArmGeometry
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.plant.settings import SATURATION_BUDGET
from mrba_tune.sim.closed_loop import (
    DEFAULT_SUBSTEPS,
    PidBaseline,
    TrajectoryLike,
    simulate_batch,
)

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
        provenance={"procedure": "mrba_tune.tuner.pid_baseline grid search"},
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
    max_saturation_fraction: float = SATURATION_BUDGET,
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
    grid = _GridRun.run(
        trajectories,
        model,
        robot,
        arm,
        kp_grid=kp_grid,
        ki_grid=ki_grid,
        kd=kd,
        derivative_filter_hz=derivative_filter_hz,
        setpoint_x_m=setpoint_x_m,
        setpoint_y_m=setpoint_y_m,
        limits=limits,
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
        chunk_size=chunk_size,
        progress=progress,
    )
    return grid.select(range(len(trajectories)), max_saturation_fraction)


@dataclass(frozen=True)
class _WalkOutcome:
    """One grid point on one walk: what the selection pools over the training walks."""

    sum_square_cm2: float
    samples: int
    stable: bool
    saturation_s: float
    clipped_s: float


@dataclass(frozen=True)
class _GridRun:
    """Every grid point simulated on every walk once; any subset of walks can then be chosen."""

    grid: tuple[tuple[float, float], ...]
    outcomes: tuple[tuple[_WalkOutcome, ...], ...]  # [grid point][walk]
    names: tuple[str, ...]
    simulated_s: tuple[float, ...]  # per walk
    make_gains: Callable[[float, float], GainSet]

    @classmethod
    def run(
        cls,
        trajectories: Sequence[TrajectoryLike],
        model: MotorModel,
        robot: RobotConfig | None,
        arm: ArmGeometry | None,
        *,
        kp_grid: Sequence[float],
        ki_grid: Sequence[float],
        kd: float,
        derivative_filter_hz: float,
        setpoint_x_m: float,
        setpoint_y_m: float,
        limits: ControllerLimits | None,
        ideal_sensors: bool,
        substeps: int,
        start: str,
        chunk_size: int,
        progress: Callable[[int], None] | None,
    ) -> _GridRun:
        robot = robot if robot is not None else RobotConfig()
        if not trajectories:
            raise BadInputError("PID baseline: no training trajectories")
        grid = tuple((float(kp), float(ki)) for kp in kp_grid for ki in ki_grid)
        if not grid:
            raise BadInputError("PID baseline: empty gain grid")
        rate_hz = robot.controller_rate_hz

        def make_gains(kp: float, ki: float) -> GainSet:
            return pid_gain_set(
                kp,
                ki,
                kd,
                derivative_filter_hz,
                sample_rate_hz=rate_hz,
                setpoint_x_m=setpoint_x_m,
                setpoint_y_m=setpoint_y_m,
                limits=limits,
            )

        gain_sets = [make_gains(kp, ki) for kp, ki in grid]
        h = 1.0 / rate_hz
        outcomes: list[tuple[_WalkOutcome, ...]] = []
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
            for runs in batch.runs:
                row = []
                for run in runs:
                    after = run.error_m[run.time_s >= run.walking_onset_s - 1e-12]
                    row.append(
                        _WalkOutcome(
                            float(np.sum(after**2)) * 1e4,
                            int(after.shape[0]),
                            bool(run.stable),
                            float(np.count_nonzero(np.any(run.voltage_saturated, axis=1))) * h,
                            float(np.count_nonzero(run.command_clipped)) * h,
                        )
                    )
                outcomes.append(tuple(row))
            if progress is not None:
                progress(len(chunk))
        return cls(
            grid,
            tuple(outcomes),
            tuple(str(getattr(t, "name", "")) for t in trajectories),
            tuple(t.time_s.size * h for t in trajectories),
            make_gains,
        )

    def select(self, walks: Iterable[int], max_saturation_fraction: float) -> BaselineResult:
        """The documented choice (module docstring, steps 4 and 5) pooled over ``walks``."""
        chosen_walks = list(walks)
        candidates: list[BaselineCandidate] = []
        for (kp, ki), row in zip(self.grid, self.outcomes, strict=True):
            picked = [row[w] for w in chosen_walks]
            stable = all(o.stable for o in picked)
            samples = sum(o.samples for o in picked)
            mse = sum(o.sum_square_cm2 for o in picked) / samples if stable and samples else None
            saturation = sum(o.saturation_s for o in picked)
            clipped = sum(o.clipped_s for o in picked)
            candidates.append(BaselineCandidate(kp, ki, mse, stable, saturation, clipped))
        simulated_s = sum(self.simulated_s[w] for w in chosen_walks)
        admissible = [
            c
            for c in candidates
            if c.admissible(simulated_s, max_saturation_fraction)
            and c.mean_square_error_cm2 is not None
        ]
        if admissible:
            best = min(admissible, key=lambda c: _finite_or_inf(c.mean_square_error_cm2))
            note = (
                f"kp = {best.kp:g} 1/s, ki = {best.ki:g} 1/s^2: lowest mean square error after "
                f"onset among {len(admissible)} of {len(candidates)} grid points that are stable "
                f"and saturate at most {100 * max_saturation_fraction:g} % of the time "
                f"({best.saturation_s:.2f} s of {simulated_s:.1f} s)"
            )
        else:
            stable_ones = [
                c for c in candidates if c.stable and c.mean_square_error_cm2 is not None
            ]
            if not stable_ones:
                raise NumericalError(
                    "PID baseline: no grid point is stable on every training trajectory; widen "
                    "the grid or check the motor model"
                )
            best = min(
                stable_ones,
                key=lambda c: (
                    c.saturation_s + c.clipped_s,
                    _finite_or_inf(c.mean_square_error_cm2),
                ),
            )
            note = (
                f"kp = {best.kp:g} 1/s, ki = {best.ki:g} 1/s^2: no grid point saturates less "
                f"than {100 * max_saturation_fraction:g} % of the time; "
                f"chosen for the least saturation and clipping ({best.saturation_s:.2f} s, "
                f"{best.clipped_s:.2f} s), then the error"
            )
        return BaselineResult(
            self.make_gains(best.kp, best.ki),
            tuple(candidates),
            bool(admissible),
            tuple(self.names[w] for w in chosen_walks),
            note,
        )


def held_out_pid_baseline(
    reported: Sequence[TrajectoryLike],
    model: MotorModel,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    *,
    training: Sequence[TrajectoryLike] | None = None,
    kp_grid: Sequence[float] = DEFAULT_KP_GRID,
    ki_grid: Sequence[float] = DEFAULT_KI_GRID,
    setpoint_x_m: float = 0.5,
    setpoint_y_m: float = 0.0,
    limits: ControllerLimits | None = None,
    ideal_sensors: bool = False,
    substeps: int = DEFAULT_SUBSTEPS,
    start: str = "rest",
    max_saturation_fraction: float = SATURATION_BUDGET,
    progress: Callable[[int], None] | None = None,
) -> PidBaseline:
    """The PID baseline for the walks in ``reported``, tuned on walks that are not reported.

    With ``training``: the procedure (module docstring) runs once on those walks and its gains
    serve every reported walk. Without it: leave-one-out, the PID of reported walk i is the
    procedure's choice on the other reported walks (the grid is simulated once on all walks and
    pooled per choice, so this costs one grid run). A reported walk that is also a training walk
    (the same samples) is marked in-sample in :attr:`PidBaseline.in_sample`. ``robot``
    carries the delay the runs use; ``progress`` is called with the number of gain sets done.

    Raises
    ------
    BadInputError
        Leave-one-out with fewer than two walks (give ``training`` or a PID gain set).
    NumericalError
        If no grid point is stable on the training walks of some reported walk.
    """
    if not reported:
        raise BadInputError("PID baseline: no trajectories to report")
    options: dict[str, Any] = dict(
        kp_grid=kp_grid,
        ki_grid=ki_grid,
        kd=DEFAULT_KD_S,
        derivative_filter_hz=DEFAULT_DERIVATIVE_FILTER_HZ,
        setpoint_x_m=setpoint_x_m,
        setpoint_y_m=setpoint_y_m,
        limits=limits,
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
        chunk_size=20,
        progress=progress,
    )
    names = tuple(str(getattr(t, "name", "")) for t in reported)
    if training is not None:
        if not training:
            raise BadInputError("PID baseline: the training set is empty")
        grid = _GridRun.run(training, model, robot, arm, **options)
        result = grid.select(range(len(training)), max_saturation_fraction)
        in_sample = tuple(any(_same_walk(r, t) for t in training) for r in reported)
        return PidBaseline(
            gains=(result.gains,),
            trained_on=(result.trajectories,) * len(reported),
            in_sample=in_sample,
            source="PID baseline procedure (mrba_tune.tuner.pid_baseline) on the training walks "
            + ", ".join(result.trajectories),
            record={
                **result.to_dict(),
                "method": "training walks",
                "per_walk": _per_walk(names, (result,) * len(reported), in_sample),
            },
        )
    if len(reported) < 2:
        raise BadInputError(
            f"PID baseline: only one walk ({names[0]}) and no other walks to tune the PID on; "
            "give training walks or a PID gain set"
        )
    grid = _GridRun.run(reported, model, robot, arm, **options)
    results = tuple(
        grid.select([j for j in range(len(reported)) if j != i], max_saturation_fraction)
        for i in range(len(reported))
    )
    in_sample = tuple(
        any(_same_walk(reported[i], reported[j]) for j in range(len(reported)) if j != i)
        for i in range(len(reported))
    )
    return PidBaseline(
        gains=tuple(r.gains for r in results),
        trained_on=tuple(r.trajectories for r in results),
        in_sample=in_sample,
        source="PID baseline procedure (mrba_tune.tuner.pid_baseline), leave-one-out: each "
        "walk's PID tuned on the other walks",
        record={
            "method": "leave-one-out",
            "note": "each walk's PID is the procedure's choice on the other walks",
            "per_walk": _per_walk(names, results, in_sample),
        },
    )


def simulation_baseline(
    trajectories: Sequence[TrajectoryLike],
    model: MotorModel,
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    *,
    gains: GainSet | None = None,
    controller: str | None = None,
    compare: bool = True,
    training: Sequence[TrajectoryLike] | None = None,
    pid_gains: GainSet | None = None,
    pid_source: str = "",
    delay_samples: int | None = None,
    ideal_sensors: bool = False,
    substeps: int = DEFAULT_SUBSTEPS,
    start: str = "rest",
    kp_grid: Sequence[float] = DEFAULT_KP_GRID,
    ki_grid: Sequence[float] = DEFAULT_KI_GRID,
    progress: Callable[[int], None] | None = None,
) -> PidBaseline | None:
    """The ``pid_baseline`` that :func:`~mrba_tune.sim.closed_loop.run_simulation_study` needs.

    Same ``gains``, ``controller`` and ``compare`` as the study: None when no PID baseline is
    simulated (a proposed controller without comparison, or a PID gain set given as
    ``gains``). Otherwise ``pid_gains`` if given (``pid_source`` names them), else
    :func:`held_out_pid_baseline` on ``training`` or leave-one-out, with the study's set-point,
    delay and simulation options.
    """
    chosen = controller or (gains.controller if gains is not None else "proposed")
    if not ((chosen == "pid" and gains is None) or (chosen == "proposed" and compare)):
        return None
    if pid_gains is not None:
        if pid_gains.controller != "pid":
            raise ConfigError(
                f"{pid_source or 'PID baseline'}: needs a PID gain set, found controller "
                f"'{pid_gains.controller}'"
            )
        return PidBaseline((pid_gains,), source=pid_source or "given PID gains")
    robot = robot if robot is not None else RobotConfig()
    if delay_samples is not None:
        robot = replace(robot, delay_samples=delay_samples)
    setpoint = (gains.setpoint_x_m, gains.setpoint_y_m) if gains is not None else (0.5, 0.0)
    return held_out_pid_baseline(
        trajectories,
        model,
        robot,
        arm,
        training=training,
        setpoint_x_m=setpoint[0],
        setpoint_y_m=setpoint[1],
        ideal_sensors=ideal_sensors,
        substeps=substeps,
        start=start,
        kp_grid=kp_grid,
        ki_grid=ki_grid,
        progress=progress,
    )


def _per_walk(
    names: Sequence[str], results: Sequence[BaselineResult], in_sample: Sequence[bool]
) -> list[dict[str, Any]]:
    out = []
    for name, result, inside in zip(names, results, in_sample, strict=True):
        pid = result.gains.pid
        assert pid is not None  # the baseline always has PID gains
        out.append(
            {
                "trajectory": name,
                "tuned_on": list(result.trajectories),
                "in_sample": bool(inside),
                "kp": pid.kp[0],
                "ki": pid.ki[0],
                "admissible": result.admissible,
                "note": result.note,
            }
        )
    return out


def _same_walk(a: TrajectoryLike, b: TrajectoryLike) -> bool:
    """The same recording: the same samples, whatever the name (a copy is the same walk)."""
    if a is b:
        return True
    return all(
        np.array_equal(np.asarray(getattr(a, n)), np.asarray(getattr(b, n)))
        for n in ("time_s", "x_m", "y_m", "heading_rad")
    )


def _finite_or_inf(value: float | None) -> float:
    return math.inf if value is None else float(value)
