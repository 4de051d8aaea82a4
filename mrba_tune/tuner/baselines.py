"""The tuner's objective on the exact (compiled) simulator, and the black-box optimisers a user
would try instead of the tuner: the baselines the benchmark compares it with.

:func:`exact_objective` builds the objective :func:`mrba_tune.tuner.tuning.tune` scores its
candidates with (the configured weights of tracking, effort and jerk, per walk from
:func:`mrba_tune.tuner.tuning.exact_cost_terms`, aggregated by
:func:`mrba_tune.tuner.tuning.aggregate`) as a function of the tuner's scaled variables (logs of
the natural gains, within the configured bounds), on the exact closed loop
(:func:`mrba_tune.sim.closed_loop.simulate_batch`, compiled). A point is infeasible, and costs
``penalty``, when it lies outside the bounds, a run goes unstable, or it fails the tuner's
linear constraints (those IPOPT enforces, :meth:`LinearAnalysis.constraints`: the spectral radius
with the ideal actuator at the nominal delay within the stability margin, with the drive within
the actuator margin, and with the drive at one sample more below 1; the gain file's full safety
check, 30-70 times dearer, is :meth:`ExactObjective.passes_safety_check`, for the result). Many
points are
evaluated in one batch (:meth:`ExactObjective.many`), which is how differential evolution runs
(``vectorized=True``).

:func:`nelder_mead` and :func:`differential_evolution` run scipy's optimisers on it with a budget
of objective evaluations, and report the cost reached, the time and the evaluations used.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.control.gains import GainSet, paper_gains
from mrba_tune.tuner.tuning import (
    EvaluationSetup,
    LinearAnalysis,
    TuningConfig,
    VariableMap,
    aggregate,
    evaluate_exact,
    linear_analysis,
    loop_plant,
    variable_map,
)

Array = NDArray[np.float64]

#: The cost of an infeasible point (outside the bounds, unstable, or failing the linear check).
PENALTY = 1e6


@dataclass(frozen=True)
class ExactObjective:
    """The tuner's exact objective of one controller over the scaled variables ``z``."""

    setup: EvaluationSetup
    vmap: VariableMap
    base: GainSet
    analysis: LinearAnalysis
    radius: float
    actuator_radius: float
    penalty: float = PENALTY

    @property
    def bounds(self) -> tuple[Array, Array]:
        """(lower, upper) of the scaled variables."""
        return self.vmap.scaled_bounds

    def gain_set(self, z: Sequence[float] | Array) -> GainSet:
        return self.vmap.gain_set(self.vmap.natural(z), self.base, {})

    def feasible(self, gains: GainSet) -> bool:
        """The tuner's linear constraints (module docstring) hold."""
        from mrba_tune.control.stability import spectral_radius

        plant = self.analysis.plant
        n_d = plant.delay_samples
        if spectral_radius(gains, n_d) > self.radius:
            return False
        if plant.drive.ideal:
            return True
        return bool(
            spectral_radius(gains, n_d, plant) <= self.actuator_radius
            and spectral_radius(gains, n_d + 1, plant) < 1.0
        )

    def passes_safety_check(self, z: Sequence[float] | Array) -> bool:
        """The tuner's feasibility test of its result: the gain file's safety check and the
        stability margin (:meth:`LinearAnalysis.check`)."""
        return self.analysis.check(self.gain_set(z), self.radius)[0]

    def many(self, points: Array) -> Array:
        """Objective of P points (P, n) at once (one compiled batch), shape (P,)."""
        z = np.atleast_2d(np.asarray(points, dtype=float))
        lower, upper = self.bounds
        inside = np.all((z >= lower) & (z <= upper), axis=1)
        costs = np.full(z.shape[0], self.penalty)
        index = np.flatnonzero(inside)
        if index.size == 0:
            return costs
        rows = evaluate_exact(self.setup, [self.gain_set(z[i]) for i in index])
        for i, row in zip(index, rows, strict=True):
            value = aggregate([r["cost"] for r in row], self.setup.config)
            if math.isfinite(value) and self.feasible(self.gain_set(z[i])):
                costs[i] = value
        return costs

    def __call__(self, z: Sequence[float] | Array) -> float:
        return float(self.many(np.asarray(z, dtype=float)[None, :])[0])


def exact_objective(
    model: Any,
    trajectories: Sequence[Any],
    config: TuningConfig | None = None,
    robot: Any = None,
    base: GainSet | None = None,
    controller: str = "proposed",
    arm: Any = None,
) -> ExactObjective:
    """The objective :func:`mrba_tune.tuner.tuning.tune` scores ``controller`` with, on these
    walks and this plant (same defaults as ``tune``: the paper's gains as the base, the tuned
    observer input ``config.observer_input`` or ``measured``, the input the tuner's categorical
    choice keeps on the shipped walks, with the anti-windup; the configured stability margin).
    """
    from mrba_tune.control.stability import DEFAULT_MARGIN
    from mrba_tune.plant.arm import ArmGeometry
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig

    config = config if config is not None else TuningConfig()
    robot = robot if robot is not None else RobotConfig()
    arm = arm if arm is not None else ArmGeometry()
    base = base if base is not None else paper_gains(observer_input="command")
    template = dataclasses.replace(
        base,
        observer_input=config.observer_input or "measured",
        anti_windup="conditional",
        delay_samples=int(robot.delay_samples),
        drive=robot.drive,
    )
    one_plant = Plant.build(model, robot, arm, substeps=config.substeps)
    analysis = linear_analysis(one_plant)
    if config.stability_margin == "paper":
        radius = min(analysis.ideal_radius(base), 1 - DEFAULT_MARGIN)
    else:
        radius = 1 - float(config.stability_margin)
    if controller == "pid":
        radius = max(radius, 1 - DEFAULT_MARGIN)
    plant = loop_plant(one_plant, template, controller, config)
    setup = EvaluationSetup(
        model, robot, plant, tuple(trajectories), config, config.ideal_sensors, arm
    )
    return ExactObjective(
        setup,
        variable_map(config, controller, template),
        template,
        analysis,
        radius,
        1 - float(config.actuator_margin),
    )


@dataclass(frozen=True)
class BaselineResult:
    """What a black-box optimiser reached: best cost, where, how long, how many evaluations."""

    method: str
    cost: float
    z: Array
    seconds: float
    evaluations: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "cost": self.cost,
            "z": self.z.tolist(),
            "seconds": self.seconds,
            "evaluations": self.evaluations,
        }


def tuner_budget(config: TuningConfig) -> int:
    """Objective evaluations of one controller in a default tuning run: the sweep, then one
    per IPOPT iteration of every start."""
    return int(config.sweep_points + config.starts * config.max_iterations)


def nelder_mead(
    objective: ExactObjective, budget: int, start: Array | None = None
) -> BaselineResult:
    """scipy's Nelder-Mead from ``start`` (default: the centre of the bounds) for at most
    ``budget`` evaluations."""
    from scipy.optimize import minimize

    lower, upper = objective.bounds
    x0 = 0.5 * (lower + upper) if start is None else np.asarray(start, dtype=float)
    began = time.perf_counter()
    result = minimize(
        objective,
        x0,
        method="Nelder-Mead",
        options={"maxfev": int(budget), "xatol": 1e-4, "fatol": 1e-8},
    )
    return BaselineResult(
        "Nelder-Mead",
        float(result.fun),
        np.asarray(result.x, dtype=float),
        time.perf_counter() - began,
        int(result.nfev),
    )


def differential_evolution(
    objective: ExactObjective, budget: int, seed: int = 0, population: int = 8
) -> BaselineResult:
    """scipy's differential evolution over the bounds, each generation one compiled batch,
    stopped when the next generation would exceed ``budget`` evaluations (no polishing: that
    would be a second optimiser's evaluations)."""
    from scipy.optimize import differential_evolution as scipy_de

    lower, upper = objective.bounds
    size = population * lower.size
    generations = max(1, int(budget) // size - 1)
    count = 0

    def batch(points: Array) -> Array:  # (n, S) -> (S,)
        nonlocal count
        count += points.shape[1]
        return objective.many(points.T)

    began = time.perf_counter()
    result = scipy_de(
        batch,
        list(zip(lower, upper, strict=True)),
        popsize=population,
        maxiter=generations,
        tol=0.0,
        seed=seed,
        polish=False,
        vectorized=True,
        updating="deferred",
        init="latinhypercube",
    )
    return BaselineResult(
        "differential evolution",
        float(result.fun),
        np.asarray(result.x, dtype=float),
        time.perf_counter() - began,
        count,
    )
