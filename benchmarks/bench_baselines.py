"""The black-box alternatives to the tuner, at their best: scipy Nelder-Mead and differential
evolution over the *compiled* exact simulator, with the tuner's objective and budget.

Same data as ``bench_tuning`` (two seeded 12 s gait scenarios, the reference wheel model, the
default drive), same objective (the default TuningConfig's mean of tracking + effort + jerk per
walk, :mod:`mrba_tune.tuner.baselines`), same scaled variables and bounds, the tuner's linear
constraints as a penalty. Budget: the objective evaluations of one controller in a default
tuning run (sweep points + starts x IPOPT iterations = 74); each optimiser is also run with ten
times that budget, to show the cost it converges to. Nelder-Mead starts at the centre of the
bounds; differential evolution (Latin-hypercube start, population 8 per variable, one compiled
batch a generation) stops when the next generation would exceed the budget.

Compare the costs with the tuner's (``bench_tuning``): the tuner's time to reach each cost is
the figure of merit (goal >= 10x faster to the same cost).
"""

from __future__ import annotations

import time
from typing import Any


def _data() -> tuple[Any, list[Any]]:
    from mrba_tune.data.gait import generate_scenario
    from mrba_tune.ident.motor_model import MotorModel

    model = MotorModel.load("datasets/drive/synthetic/reference_wheels.yaml")
    trajectories = []
    for seed, modes in ((11, ["straight"]), (12, ["turning"])):
        walk = generate_scenario(modes, duration_s=12.0, seed=seed)
        trajectories.append(walk.__class__(**{**walk.__dict__, "name": f"bench_{seed}"}))
    return model, trajectories


def run() -> list[dict[str, str]]:
    import numpy as np

    from mrba_tune.tuner.baselines import (
        differential_evolution,
        exact_objective,
        nelder_mead,
        tuner_budget,
    )
    from mrba_tune.tuner.tuning import TuningConfig

    model, trajectories = _data()
    config = TuningConfig(workers=1)
    objective = exact_objective(model, trajectories, config)
    centre = np.mean(objective.bounds, axis=0)
    objective(centre)  # compile or load the cache
    start = time.perf_counter()
    for _ in range(5):
        objective(centre)
    per_evaluation = (time.perf_counter() - start) / 5
    budget = tuner_budget(config)
    rows: list[dict[str, str]] = [
        {
            "figure": "tuner's exact objective on the compiled simulator, 2 x 12 s walks",
            "value": f"{per_evaluation * 1e3:.1f}",
            "unit": "ms",
            "note": "one evaluation (2 x 2,401 steps and the linear constraints); "
            f"budget {budget} evaluations",
        }
    ]
    for scale in (1, 10):
        for method in (nelder_mead, differential_evolution):
            result = method(objective, scale * budget)
            safe = "passes" if objective.passes_safety_check(result.z) else "FAILS"
            rows.append(
                {
                    "figure": f"scipy {result.method}, {scale}x the tuner's budget",
                    "value": f"{result.cost:.5g}",
                    "unit": "cost",
                    "note": f"{result.seconds:.1f} s, {result.evaluations} evaluations; "
                    f"{safe} the gain file's safety check",
                }
            )
    rows.append(_tuner_row(model, trajectories, config, objective))
    return rows


def _tuner_row(model: Any, trajectories: list[Any], config: Any, objective: Any) -> dict[str, str]:
    """The default tuning run scored with the same objective, so the costs compare."""
    from mrba_tune.control.gains import paper_gains
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.tuner.tuning import tune

    start = time.perf_counter()
    result, tuned, _ = tune(model, trajectories, (), config, RobotConfig(), paper_gains())
    seconds = time.perf_counter() - start
    optimum = result.sweep["proposed"]["optimum"]  # the kept point, natural units
    z = objective.vmap.scaled({n: optimum[n] for n in objective.vmap.names})
    safe = "passes" if objective.passes_safety_check(z) else "FAILS"
    return {
        "figure": "our tuner (default run: sweep + IPOPT, proposed and PID), same objective",
        "value": f"{objective(z):.5g}",
        "unit": "cost",
        "note": f"{seconds:.1f} s for both controllers, status {result.status}; {safe} the "
        "gain file's safety check",
    }


if __name__ == "__main__":
    for row in run():
        print(row)
