"""Tuning speed: our sweep + IPOPT tuner against scipy Nelder-Mead over the per-step simulator.

Same objective (the default TuningConfig's mean objective), same data (two seeded 12 s gait
scenarios), same reference wheel model, same scaled variables (log k_x, log k_y, log w_o,x,
log w_o,y) and bounds. Nelder-Mead minimises the exact objective of :func:`closed_loop.simulate`
(one per-step run per trajectory; an unstable run or a point outside the bounds costs 1e6)
from the geometric centre of the bounds (the paper's observer lies outside them). Our tuner's
time to reach Nelder-Mead's final cost is the sweep time plus the IPOPT time until the first
iterate whose exact cost (scored after the run, not timed) is at or below it.

Rows: wall time of the default tuning run (``tune`` with the default config on the same data),
Nelder-Mead time and final cost, our time to reach that cost, and the ratio (target >= 10x).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

NELDER_MEAD_EVALUATIONS = 120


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
    from scipy.optimize import minimize

    from mrba_tune.control.gains import paper_gains
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.sim.casadi_loop import pad_trajectories
    from mrba_tune.sim.closed_loop import simulate
    from mrba_tune.tune.tuning import (
        EvaluationSetup,
        TuningConfig,
        aggregate,
        build_objective,
        evaluate_exact,
        exact_cost_terms,
        linear_analysis,
        loop_plant,
        optimise,
        sweep_points,
        trajectory_data,
        tune,
        variable_map,
    )

    model, trajectories = _data()
    robot = RobotConfig()
    base = paper_gains()
    config = TuningConfig(workers=1)
    rows: list[dict[str, str]] = []

    start = time.perf_counter()
    result, _, _ = tune(model, trajectories, (), config, robot, base)
    default_wall = time.perf_counter() - start
    rows.append(
        {
            "figure": "default tuning run (proposed + PID, sweep, IPOPT, CV, robustness)",
            "value": f"{default_wall:.1f}",
            "unit": "s",
            "note": f"2 x 12 s walks, {robot.drive.preset} drive, status {result.status}",
        }
    )

    one_plant = Plant.build(model, robot, substeps=config.substeps)
    tuned_base = paper_gains(observer_input=config.observer_input or "applied")
    plant = loop_plant(one_plant, tuned_base, "proposed", config)
    vmap = variable_map(config, "proposed", tuned_base)

    def exact_objective(z: np.ndarray) -> float:
        lower, upper = vmap.scaled_bounds
        if np.any(z < lower) or np.any(z > upper):
            return 1e6
        gains = vmap.gain_set(vmap.natural(z), tuned_base, {})
        costs = []
        for trajectory in trajectories:
            run_ = simulate(trajectory, model, gains, robot)
            terms, stable = exact_cost_terms(run_, trajectory.walking_onset_s, plant)
            cost = (
                config.tracking_weight * terms["tracking_cm2"]
                + config.effort_weight * terms["effort"]
                + config.jerk_weight * terms["jerk"]
            )
            costs.append(cost if stable else math.inf)
        value = aggregate(costs, config)
        return value if math.isfinite(value) else 1e6

    start = time.perf_counter()
    nelder_mead = minimize(
        exact_objective,
        np.mean(vmap.scaled_bounds, axis=0),
        method="Nelder-Mead",
        options={"maxfev": NELDER_MEAD_EVALUATIONS, "xatol": 1e-3, "fatol": 1e-6},
    )
    nm_time = time.perf_counter() - start
    nm_cost = float(nelder_mead.fun)
    rows.append(
        {
            "figure": "scipy Nelder-Mead over closed_loop.simulate: time",
            "value": f"{nm_time:.1f}",
            "unit": "s",
            "note": f"{nelder_mead.nfev} evaluations",
        }
    )
    rows.append(
        {
            "figure": "scipy Nelder-Mead: final cost",
            "value": f"{nm_cost:.4g}",
            "unit": "",
            "note": "",
        }
    )

    # Our tuner, timed until it reaches the Nelder-Mead cost.
    start = time.perf_counter()
    setup = EvaluationSetup(model, robot, plant, tuple(trajectories), config)
    points = sweep_points(vmap, config, np.random.default_rng(config.seed))
    gain_sets = [vmap.gain_set(vmap.natural(p), tuned_base, {}) for p in points]
    sweep_rows = evaluate_exact(setup, gain_sets)
    sweep_costs = np.array([aggregate([r["cost"] for r in row], config) for row in sweep_rows])
    sweep_time = time.perf_counter() - start
    reached: float | None = sweep_time if np.nanmin(sweep_costs) <= nm_cost else None
    best_points = [points[i] for i in np.argsort(sweep_costs)[: config.starts]]
    data = [trajectory_data(t, robot.controller_rate_hz) for t in trajectories]
    padded = pad_trajectories(
        plant, [d.name for d in data], [d.pose for d in data], [d.onset_index for d in data]
    )
    build_start = time.perf_counter()
    objective = build_objective(vmap, plant, config, padded)
    build_time = time.perf_counter() - build_start
    starts_results = optimise(
        objective, best_points, tuned_base, linear_analysis(one_plant), 1 - 0.005
    )
    elapsed = sweep_time + build_time
    if reached is None:
        for result_ in starts_results:
            iterate_times = [h["time_s"] for h in result_.history]
            for t_i, z in zip(iterate_times, result_.feasible_points, strict=True):
                if exact_objective(np.array(z)) <= nm_cost:
                    reached = elapsed + t_i
                    break
            if reached is not None:
                break
            elapsed += iterate_times[-1] if iterate_times else 0.0
    rows.append(
        {
            "figure": "our tuner (sweep + IPOPT): time to reach the Nelder-Mead cost",
            "value": "not reached" if reached is None else f"{reached:.1f}",
            "unit": "s",
            "note": (
                ""
                if reached is None
                else f"speed-up {nm_time / max(reached, 1e-9):.1f}x (target >= 10x)"
            ),
        }
    )
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
