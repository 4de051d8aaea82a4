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
    return _objective_rows() + _scaling_rows() + _comparison_rows()


def _comparison_rows() -> list[dict[str, str]]:
    from scipy.optimize import minimize

    from mrba_tune.control.gains import paper_gains
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.sim.casadi_loop import pad_trajectories
    from mrba_tune.sim.closed_loop import simulate
    from mrba_tune.tuner.tuning import (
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
            "note": f"2 x 12 s walks, {robot.drive.preset} drive, status {result.status}; "
            f"objective {result.backend.get('kind')}; "
            + ", ".join(f"{k} {v:.0f} s" for k, v in result.timing_s.items() if k != "total"),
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


def _walks(count: int) -> list[Any]:
    """``count`` seeded 12 s walks, alternately straight and turning."""
    from mrba_tune.data.gait import generate_scenario

    walks = []
    for k in range(count):
        seed = 11 + k
        walk = generate_scenario(["straight" if k % 2 == 0 else "turning"], 12.0, seed=seed)
        walks.append(walk.__class__(**{**walk.__dict__, "name": f"bench_{seed}"}))
    return walks


def _problem(trajectories: list[Any]) -> tuple[Any, ...]:
    from mrba_tune.control.gains import paper_gains
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig
    from mrba_tune.sim.casadi_loop import pad_trajectories
    from mrba_tune.tuner.tuning import TuningConfig, loop_plant, trajectory_data, variable_map

    model, _ = _data()
    robot = RobotConfig()
    config = TuningConfig(workers=1)
    one_plant = Plant.build(model, robot, substeps=config.substeps)
    base = paper_gains(observer_input=config.observer_input or "applied")
    plant = loop_plant(one_plant, base, "proposed", config)
    vmap = variable_map(config, "proposed", base)
    data = [trajectory_data(t, robot.controller_rate_hz) for t in trajectories]
    padded = pad_trajectories(
        plant, [d.name for d in data], [d.pose for d in data], [d.onset_index for d in data]
    )
    return one_plant, base, plant, vmap, config, padded


def _best_of(function: Any, repeats: int = 5) -> float:
    """Minimum wall time of ``function()`` over ``repeats`` calls (after one warm-up) [s]."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def _call_time(objective: Any, z: Any, repeats: int = 5) -> float:
    """Best time of one objective + Jacobian call, each at a new point (none cached) [s]."""
    shift = [0.0]

    def call() -> None:
        shift[0] += 1e-9
        objective.evaluate(z + shift[0])

    return _best_of(call, repeats)


def _interpreted_gradient_baseline(vmap: Any, plant: Any, config: Any, padded: Any) -> Any:
    """The tuner's previous objective gradient: the trajectories as constants of one MX graph,
    reverse-mode gradient of the mean cost, CasADi's interpreter (one rollout for the value
    and the gradient; IPOPT called it separately for f, g, grad f and jac g)."""
    import casadi as ca

    from mrba_tune.sim.casadi_loop import build_rollout
    from mrba_tune.tuner.tuning import cost_expressions

    z = ca.MX.sym("z", vmap.size)
    theta = ca.Function("theta", [z], [vmap.theta_symbolic(z)])(z)
    n = padded.steps
    rollout = build_rollout(plant, n)
    costs = []
    for i in range(len(padded.names)):
        outputs = rollout(ca.DM(padded.initial[i]), ca.DM(padded.human[i].T), theta)
        valid = ca.DM.ones(1, n)
        terms = cost_expressions(outputs, ca.DM(padded.mask[i][None, :]), valid, plant)
        costs.append(
            config.tracking_weight * terms[0]
            + config.effort_weight * terms[1]
            + config.jerk_weight * terms[2]
        )
    mean = sum(costs) / len(costs)
    return ca.Function("baseline_gradient", [z], [mean, ca.gradient(mean, z)])


def _objective_rows() -> list[dict[str, str]]:
    from mrba_tune.tuner.tuning import build_objective

    _, trajectories = _data()
    _, _, plant, vmap, config, padded = _problem(trajectories)
    z = np.mean(vmap.scaled_bounds, axis=0)
    rows = []
    baseline = _interpreted_gradient_baseline(vmap, plant, config, padded)
    before = _best_of(lambda: baseline(z), 3)
    for compiler in ("auto", "none"):
        start = time.perf_counter()
        objective = build_objective(vmap, plant, config, padded, compiler)
        built = time.perf_counter() - start
        elapsed = _call_time(objective, z)
        rows.append(
            {
                "figure": f"tuning objective + Jacobian, 2 x 12 s walks ({objective.backend})",
                "value": f"{1e3 * elapsed:.1f}",
                "unit": "ms",
                "note": f"every walk's 5 terms and d/dz in one call; {objective.backend_detail}, "
                f"built in {built:.1f} s; previous gradient (interpreted, reverse mode, one of "
                f"four rollouts an IPOPT iteration) {1e3 * before:.1f} ms = "
                f"{before / elapsed:.1f}x",
            }
        )
    return rows


def _scaling_rows() -> list[dict[str, str]]:
    """IPOPT from one start (the default budget) over 1, 2, 4 and 8 walks of 12 s."""
    from mrba_tune.tuner.tuning import build_objective, linear_analysis, optimise

    counts = (1, 2, 4, 8)
    walks = _walks(max(counts))
    times, evaluations = [], []
    for count in counts:
        one_plant, base, plant, vmap, config, padded = _problem(walks[:count])
        objective = build_objective(vmap, plant, config, padded)
        start_z = np.mean(vmap.scaled_bounds, axis=0)
        evaluations.append(_call_time(objective, start_z, 3))
        start = time.perf_counter()
        (result,) = optimise(objective, [start_z], base, linear_analysis(one_plant), 0.995)
        times.append((time.perf_counter() - start, result.iterations, objective.evaluations))
    slope = float(np.polyfit(np.log(counts), np.log([t for t, _, _ in times]), 1)[0])
    eval_slope = float(np.polyfit(np.log(counts), np.log(evaluations), 1)[0])
    rows = [
        {
            "figure": f"IPOPT from one start, {count} x 12 s walks",
            "value": f"{elapsed:.2f}",
            "unit": "s",
            "note": f"{iterations} iterations, {calls} objective calls, "
            f"{1e3 * per_call:.0f} ms a call",
        }
        for count, (elapsed, iterations, calls), per_call in zip(
            counts, times, evaluations, strict=True
        )
    ]
    rows.append(
        {
            "figure": "scaling of the tuning time with the number of walks (1/2/4/8)",
            "value": f"{slope:.2f}",
            "unit": "log-log slope",
            "note": f"objective call alone: slope {eval_slope:.2f} (goal <= 1)",
        }
    )
    return rows


if __name__ == "__main__":
    for row in run():
        print(row)
