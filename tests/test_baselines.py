"""mrba_tune.tuner.baselines: the tuner's objective on the compiled simulator, and the scipy
optimisers run on it with a budget."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.sim.closed_loop import simulate
from mrba_tune.tuner.baselines import (
    PENALTY,
    ExactObjective,
    differential_evolution,
    exact_objective,
    nelder_mead,
    tuner_budget,
)
from mrba_tune.tuner.tuning import TuningConfig, exact_cost_terms

RATE_HZ = 200.0
MODEL = nominal_motor_model()


def walk(name: str, speed_m_s: float, turn_rad_s: float) -> HumanTrajectory:
    t = np.arange(0.0, 2.0, 1.0 / RATE_HZ)
    ramp = np.clip((t - 0.3) / 0.6, 0.0, 1.0)
    heading = np.cumsum(turn_rad_s * ramp) / RATE_HZ
    x = np.cumsum(speed_m_s * ramp * np.cos(heading)) / RATE_HZ
    y = np.cumsum(speed_m_s * ramp * np.sin(heading)) / RATE_HZ
    return HumanTrajectory(name, t, x, y, heading, RATE_HZ, 0.3)


@pytest.fixture(scope="module")
def objective() -> ExactObjective:
    walks = [walk("straight", 0.8, 0.0), walk("turning", 0.6, 0.4)]
    return exact_objective(MODEL, walks, TuningConfig(workers=1))


def test_budget_is_the_sweep_plus_every_ipopt_iteration() -> None:
    assert tuner_budget(TuningConfig()) == 24 + 2 * 25
    assert tuner_budget(TuningConfig(sweep_points=10, starts=3, max_iterations=5)) == 25


def test_objective_is_the_tuners_weighted_mean_of_per_walk_costs(objective: ExactObjective) -> None:
    # Independently: each walk on the reference per-step loop, the configured weights by hand.
    config = objective.setup.config
    z = np.mean(objective.bounds, axis=0)
    gains = objective.gain_set(z)
    assert (gains.observer_input, gains.anti_windup) == ("measured", "conditional")
    assert gains.controller == "proposed"
    costs = []
    for trajectory in objective.setup.trajectories:
        run = simulate(trajectory, MODEL, gains, RobotConfig(), engine="reference")
        terms, stable = exact_cost_terms(run, trajectory.walking_onset_s, objective.setup.plant)
        assert stable
        costs.append(
            config.tracking_weight * terms["tracking_cm2"]
            + config.effort_weight * terms["effort"]
            + config.jerk_weight * terms["jerk"]
        )
    assert objective(z) == pytest.approx(float(np.mean(costs)), rel=1e-9)
    assert objective.feasible(gains) and objective.passes_safety_check(z)


def test_points_outside_the_bounds_or_unstable_cost_the_penalty(objective: ExactObjective) -> None:
    lower, upper = objective.bounds
    outside = upper + 0.1
    assert objective(outside) == PENALTY
    inside = 0.5 * (lower + upper)
    values = objective.many(np.vstack([inside, outside, inside]))
    assert values[1] == PENALTY and values[0] == values[2] < PENALTY
    # A stability margin no gain can meet: every point fails the linear constraints.
    strict = dataclasses.replace(objective, radius=0.0)
    assert strict(inside) == PENALTY


def test_optimisers_stay_within_budget_and_report_what_they_reached(
    objective: ExactObjective,
) -> None:
    start = np.mean(objective.bounds, axis=0)
    first = objective(start)
    simplex = nelder_mead(objective, 15)
    evolution = differential_evolution(objective, 40, seed=1, population=4)
    for result in (simplex, evolution):
        assert (
            result.evaluations <= {"Nelder-Mead": 15, "differential evolution": 40}[result.method]
        )
        assert result.cost == pytest.approx(objective(result.z), rel=1e-12)
        assert math.isfinite(result.cost) and result.seconds > 0
        assert result.to_dict()["method"] == result.method
    assert simplex.cost <= first  # Nelder-Mead never ends above its start
