"""The compiled tuning objective: the same numbers and gains as CasADi's interpreter, a library
cached by content, and the same gains on one or two worker processes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_differentiable_loop import gentle_walk, loop_for, pose, reference_model
from test_tuning import small_config

from mrba_tune.control.gains import paper_gains
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim import casadi_loop
from mrba_tune.sim.casadi_loop import compile_function, find_c_compiler, pad_trajectories
from mrba_tune.tuner import tuning
from mrba_tune.tuner.tuning import (
    EvaluationSetup,
    build_objective,
    linear_analysis,
    optimise,
    variable_map,
)

needs_compiler = pytest.mark.skipif(
    find_c_compiler() is None, reason="no C compiler on this machine: nothing to compare"
)


def small_problem() -> tuple[object, ...]:
    model = reference_model()
    robot = RobotConfig()
    base = paper_gains(observer_input="applied")
    config = small_config(max_iterations=8)
    plant = loop_for(model, robot, base, "proposed", config)
    walks = [gentle_walk(1.5, "a"), gentle_walk(1.8, "b")]
    padded = pad_trajectories(plant, ["a", "b"], [pose(w) for w in walks], [100, 100])
    vmap = variable_map(config, "proposed", base)
    analysis = linear_analysis(Plant.build(model, robot))
    return model, robot, base, config, plant, walks, padded, vmap, analysis


@pytest.fixture(autouse=True)
def private_cache(tmp_path: object, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test compiles into its own cache folder, with no function kept from another."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(tuning, "_PROBLEM_FUNCTIONS", {})


@needs_compiler
def test_compiled_and_interpreted_objectives_agree_and_give_the_same_gains() -> None:
    _, _, base, config, plant, _, padded, vmap, analysis = small_problem()
    compiled = build_objective(vmap, plant, config, padded, compiler="auto")
    interpreted = build_objective(vmap, plant, config, padded, compiler="none")
    assert compiled.backend == "compiled" and interpreted.backend == "interpreted"
    assert "compilation off" in interpreted.backend_detail
    z = vmap.scaled({"k_x": 14.0, "k_y": 16.0, **{n: 25.0 for n in vmap.names[2:]}})
    for a, b in zip(compiled.evaluate(z), interpreted.evaluate(z), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-14)
    start = np.mean(vmap.scaled_bounds, axis=0)
    (fast,) = optimise(compiled, [start], base, analysis, 0.95, compiler="auto")
    (slow,) = optimise(interpreted, [start], base, analysis, 0.95, compiler="none")
    assert fast.iterations == slow.iterations > 1
    # rounding differences only: far below IPOPT's tolerance (1e-4) in the log-gains
    np.testing.assert_allclose(fast.final_z, slow.final_z, rtol=0, atol=1e-7)
    assert fast.final_z != pytest.approx(start, abs=1e-3)  # it did move


@needs_compiler
def test_the_compiled_library_is_cached_by_content(tmp_path: object) -> None:
    import casadi as ca

    x = ca.SX.sym("x", 2)
    first = compile_function(ca.Function("mrba_test_square", [x], [x * x]))
    again = compile_function(ca.Function("mrba_test_square", [x], [x * x]))
    other = compile_function(ca.Function("mrba_test_square", [x], [x * x * x]))
    assert (first.backend, again.backend) == ("compiled", "compiled")
    assert first.detail.endswith("built") and again.detail.endswith("cached")
    assert other.detail.endswith("built")  # same name, other content: another library
    libraries = sorted(p.name for p in casadi_loop.cache_folder().iterdir() if p.is_file())
    assert len(libraries) == 2 and all(n.startswith("mrba_test_square_") for n in libraries)
    assert np.asarray(again.function([3.0, -2.0])).ravel().tolist() == [9.0, 4.0]


def test_without_a_compiler_the_interpreter_evaluates_and_says_why() -> None:
    import casadi as ca

    x = ca.SX.sym("x")
    missing = compile_function(ca.Function("f", [x], [2 * x]), "no-such-compiler-mrba")
    assert missing.backend == "interpreted"
    assert "'no-such-compiler-mrba' not found" in missing.detail
    assert float(missing.function(1.5)) == 3.0


def test_sweep_and_starts_on_one_or_two_workers_give_the_same_gains() -> None:
    model, robot, base, config, plant, walks, padded, _, analysis = small_problem()
    config = dataclasses.replace(config, sweep_points=3, starts=2, max_iterations=3)
    setup = EvaluationSetup(model, robot, plant, tuple(walks), config)
    outcomes = [
        tuning._tune_controller(
            "proposed",
            base,
            config,
            setup,
            padded,
            analysis,
            0.95,
            np.random.default_rng(config.seed),
            workers,
            None,
            None,
        )
        for workers in (1, 2)
    ]
    one, two = outcomes
    assert one.sweep == two.sweep
    assert [h["final_gains"] for h in one.history] == [h["final_gains"] for h in two.history]
    assert len(one.history) == 2
    assert one.best_z.tolist() == two.best_z.tolist()


def test_the_tuning_report_says_how_the_objective_was_evaluated() -> None:
    from mrba_tune.report.tuning import tuning_report
    from mrba_tune.tuner.tuning import TuningResult

    fields = {f: {} for f in ("config", "gains", "stability", "sweep", "history", "summary")}
    lists = {f: [] for f in ("per_trajectory", "cross_validation", "robustness", "sensitivity")}
    result = TuningResult(
        status="converged",
        message="",
        timing_s={},
        backend={"kind": "compiled", "proposed": "compiled (gcc -O2, cached)"},
        **fields,  # type: ignore[arg-type]
        **lists,  # type: ignore[arg-type]
    )
    text = tuning_report(result).to_html()
    assert "evaluated compiled (proposed: compiled (gcc -O2, cached))" in text
