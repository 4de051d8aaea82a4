"""Tuning: configuration validation, the variable map, the stability constraint, aggregation, the
result round trip, a tuning problem whose optimum is computed independently in the test, the
settings' robot and arm reaching every stage, and a small end-to-end run (local and on a Dask
LocalCluster)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_differentiable_loop import gentle_walk, loop_for, reference_model

from mrba_tune.control.gains import GainSet, PidGains, paper_gains
from mrba_tune.control.stability import bandwidth_to_beta, spectral_radius
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.errors import ConfigError
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim.casadi_loop import find_c_compiler
from mrba_tune.tuner.tuning import (
    STATUS_CONVERGED,
    EvaluationSetup,
    TuningConfig,
    TuningResult,
    aggregate,
    characteristic_polynomial,
    evaluate_exact,
    linear_analysis,
    schur_cohn_reflections,
    sweep_points,
    tune,
    variable_map,
)


# -- configuration -----------------------------------------------------------------------------
def test_default_config_round_trips() -> None:
    config = TuningConfig()
    assert TuningConfig.from_dict(config.to_dict()) == config
    custom = TuningConfig.from_dict(
        {
            "variables": {
                "observer_parameterisation": "betas",
                "free": ["k_x", "beta_2"],
                "bounds": {"k_x": [3, 30]},
            },
            "objective": {"aggregation": "cvar", "cvar_level": 0.7, "effort_weight": 0.2},
            "constraints": {"stability_margin": 0.01},
            "sweep": {"sweep_method": "grid", "sweep_points": 9},
            "seed": 4,
        }
    )
    assert TuningConfig.from_dict(custom.to_dict()) == custom
    assert custom.bounds["k_x"] == (3.0, 30.0) and custom.free == ("k_x", "beta_2")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"objectve": {}}, "did you mean 'objective'"),
        ({"objective": {"traking_weight": 1}}, "did you mean 'tracking_weight'"),
        ({"variables": {"bounds": {"k_x": [30, 3]}}}, "lower bound 30.0 is not below"),
        ({"variables": {"bounds": {"k_x": [3, 3]}}}, "not below"),
        ({"variables": {"bounds": {"kx": [3, 30]}}}, "did you mean 'k_x'"),
        ({"variables": {"bounds": {"k_x": [0, 30]}}}, r"bounds.k_x\[0\]: must be > 0, found 0"),
        ({"variables": {"bounds": {"k_x": [3]}}}, "expected \\[lower, upper\\]"),
        ({"variables": {"free": ["k_xx"]}}, "did you mean 'k_x'"),
        ({"variables": {"free": []}}, "at least one"),
        ({"objective": {"tracking_weight": 0}}, "tracking_weight: must be > 0, found 0"),
        ({"objective": {"effort_weight": -1}}, "effort_weight: must be"),
        ({"objective": {"jerk_weight": math.nan}}, "jerk_weight: must be"),
        ({"objective": {"aggregation": "median"}}, "aggregation"),
        ({"objective": {"cvar_level": 1.0}}, "cvar_level"),
        ({"constraints": {"stability_margin": 1.5}}, "below 1"),
        ({"sweep": {"sweep_points": 0}}, "sweep_points: must be >= 1"),
        ({"sweep": {"sweep_method": "random"}}, "sweep_method"),
        ({"optimiser": {"max_iterations": 2.5}}, "whole number"),
        ({"evaluation": {"delays": []}}, "delays"),
        ({"loop": {"smoothing": {"coulomb_speed": 1}}}, "did you mean 'coulomb_speed_rad_s'"),
        ({"loop": {"observer_input": "aplied"}}, "did you mean 'applied'"),
        ({"evaluation": {"ideal_sensors": "yes"}}, "ideal_sensors: expected true or false"),
        ([1, 2], "expected a mapping"),
    ],
)
def test_bad_config_is_a_config_error(data: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        TuningConfig.from_dict(data, where="study.yaml: tuning")


def test_budget_must_be_positive() -> None:
    assert TuningConfig().with_budget(7).max_iterations == 7
    with pytest.raises(ConfigError, match="--budget"):
        TuningConfig().with_budget(0)


# -- variables ---------------------------------------------------------------------------------
def test_variable_map_reports_q_r_and_bandwidth_betas() -> None:
    config = TuningConfig()
    base = paper_gains()
    vmap = variable_map(config, "proposed", base)
    natural = {
        "k_x": 10.0,
        "k_y": 20.0,
        "observer_bandwidth_x_rad_s": 30.0,
        "observer_bandwidth_y_rad_s": 60.0,
    }
    gains = vmap.gain_set(vmap.natural(vmap.scaled(natural)), base, {})
    assert gains.q == pytest.approx((100.0, 400.0)) and gains.r == (1.0, 1.0)
    assert gains.k == pytest.approx((10.0, 20.0))
    assert gains.beta[:2] == pytest.approx(bandwidth_to_beta(30.0, "discrete", 0.005))
    assert gains.beta[2:] == pytest.approx(bandwidth_to_beta(60.0, "discrete", 0.005))
    lower, upper = vmap.scaled_bounds
    assert np.all(lower < upper)


def test_fixed_variables_keep_the_base_values() -> None:
    config = TuningConfig.from_dict(
        {"variables": {"observer_parameterisation": "betas", "free": ["k_x"]}}
    )
    base = paper_gains()
    vmap = variable_map(config, "proposed", base)
    gains = vmap.gain_set(vmap.natural([math.log(5.0)]), base, {})
    assert gains.k[0] == pytest.approx(5.0) and gains.k[1] == pytest.approx(base.k[1])
    assert gains.beta == pytest.approx(base.beta)


def test_sweep_points_lie_inside_the_bounds_and_grid_has_full_size() -> None:
    base = paper_gains()
    config = TuningConfig(sweep_points=16)
    vmap = variable_map(config, "proposed", base)
    points = sweep_points(vmap, config, np.random.default_rng(0))
    lower, upper = vmap.scaled_bounds
    assert points.shape == (16, 4) and np.all(points >= lower) and np.all(points <= upper)
    # Latin hypercube: one point in each of the 16 strata of every variable
    strata = np.floor((points - lower) / (upper - lower) * 16).astype(int)
    assert all(sorted(strata[:, i]) == list(range(16)) for i in range(4))
    grid = sweep_points(
        vmap, dataclasses.replace(config, sweep_method="grid"), np.random.default_rng(0)
    )
    assert grid.shape == (16, 4)


# -- stability constraint ----------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-0.99, 0.99), min_size=2, max_size=5),
    st.floats(0.3, 1.2),
)
def test_schur_cohn_agrees_with_root_magnitudes(roots: list[float], radius: float) -> None:
    matrix = np.diag(roots) + np.diag(np.full(len(roots) - 1, 0.7), 1)  # same eigenvalues
    coefficients = characteristic_polynomial(matrix)
    np.testing.assert_allclose(coefficients, np.poly(roots), atol=1e-9)
    largest = max(abs(r) for r in roots)
    if min(abs(abs(r) - radius) for r in roots) < 1e-6:
        return  # a root on the circle: the boundary case, where the recursion is singular
    inside = all(k * k < 1 for k in schur_cohn_reflections(coefficients, radius))
    assert inside == (largest < radius)


def test_stability_constraints_match_the_numeric_spectral_radius() -> None:
    import casadi as ca

    model = reference_model()
    robot = RobotConfig()
    base = paper_gains()
    loop = loop_for(model, robot, base)
    analysis = linear_analysis(Plant.build(model, RobotConfig(drive=DRIVE_PRESETS["ideal"])))
    assert analysis.wheels == ()  # the ideal drive has no drive loop to check
    vmap = variable_map(TuningConfig(), "proposed", base)
    z = ca.SX.sym("z", vmap.size)
    function = ca.Function(
        "g",
        [z],
        [ca.vertcat(*analysis.constraints(vmap, vmap.theta_symbolic(z), loop, 0.95, 0.999))],
    )
    for natural, expected in (
        (
            {
                "k_x": 14.0,
                "k_y": 14.0,
                "observer_bandwidth_x_rad_s": 40.0,
                "observer_bandwidth_y_rad_s": 40.0,
            },
            True,
        ),
        (
            {
                "k_x": 9.0,
                "k_y": 14.0,
                "observer_bandwidth_x_rad_s": 40.0,
                "observer_bandwidth_y_rad_s": 40.0,
            },
            False,
        ),  # 1 - 9 h = 0.955 > 0.95
    ):
        gains = vmap.gain_set(natural, base, {})
        assert (spectral_radius(gains, 0) <= 0.95) == expected
        values = np.asarray(function(vmap.scaled(natural))).ravel()
        assert bool(np.all(values > 0)) == expected


# -- aggregation and result --------------------------------------------------------------------
def test_aggregation_by_hand() -> None:
    costs = [1.0, 2.0, 3.0, 10.0]
    assert aggregate(costs, TuningConfig(aggregation="mean")) == pytest.approx(4.0)
    assert aggregate(costs, TuningConfig(aggregation="worst")) == pytest.approx(10.0)
    # CVaR at 0.75 of four equally likely values: the worst quarter, 10
    assert aggregate(costs, TuningConfig(aggregation="cvar", cvar_level=0.75)) == pytest.approx(10)
    # CVaR at 0.5: mean of the worst half, (3 + 10) / 2
    assert aggregate(costs, TuningConfig(aggregation="cvar", cvar_level=0.5)) == pytest.approx(6.5)
    assert aggregate([1.0, math.inf], TuningConfig()) == math.inf


def test_empty_training_set_and_holdout_equal_training_are_config_errors() -> None:
    model = reference_model()
    walk = gentle_walk(1.5, "a")
    with pytest.raises(ConfigError, match="empty"):
        tune(model, [], [walk])
    with pytest.raises(ConfigError, match="equals the training set"):
        tune(model, [walk], [walk])


def small_config(**changes: object) -> TuningConfig:
    base = TuningConfig(
        sweep_points=3,
        starts=1,
        max_iterations=3,
        folds=2,
        robustness_samples=1,
        delays=(0, 1),
        workers=1,
        stability_margin=0.05,
    )
    # a box inside the stable region of the reference wheel (spectral radius <= 0.95 needs
    # k >= 10 and w_o >= 10.3 rad/s; the PID's integrator mode needs ki / kp >~ 1)
    bounds = dict(base.bounds)
    bounds.update(
        k_x=(11.0, 25.0),
        k_y=(11.0, 25.0),
        observer_bandwidth_x_rad_s=(15.0, 50.0),
        observer_bandwidth_y_rad_s=(15.0, 50.0),
        kp_x=(5.0, 12.0),
        kp_y=(5.0, 12.0),
        ki_x=(15.0, 30.0),
        ki_y=(15.0, 30.0),
        kd_x=(0.005, 0.05),
        kd_y=(0.005, 0.05),
    )
    return dataclasses.replace(base, bounds=bounds, **changes)


def test_small_tuning_run_has_every_part_and_round_trips() -> None:
    model = reference_model()
    training = [gentle_walk(1.5, "a"), gentle_walk(1.8, "b")]
    holdout = [gentle_walk(1.6, "c")]
    # The paper drive: on the 200 Hz, 30 rad/s loop of the first release this box's candidates
    # miss the safety check's margin floors at one sample of delay (the tuner then refuses).
    robot = RobotConfig(delay_samples=1, drive=DRIVE_PRESETS["paper"])
    result, tuned, tuned_pid = tune(model, training, holdout, small_config(), robot)
    assert TuningResult.from_dict(result.to_dict()) == result
    assert tuned.controller == "proposed" and tuned_pid.controller == "pid"
    # how the smooth objective was evaluated is recorded (a C compiler is found: compiled)
    expected = "interpreted" if find_c_compiler() is None else "compiled"
    assert result.backend["kind"] == expected
    assert set(result.backend) == {"kind", "proposed", "pid"}
    # the gain sets say what they were tuned for: observer input, delay, drive
    for gains in (tuned, tuned_pid):
        assert gains.observer_input == "measured"  # DEFAULT_TUNED_OBSERVER_INPUT
        assert gains.delay_samples == 1 and gains.drive == DRIVE_PRESETS["paper"]
    sets = {(r["set"], r["controller"]) for r in result.per_trajectory}
    assert ("holdout", "tuned") in sets and ("training", "tuned_pid") in sets
    assert len(result.cross_validation) == 2
    assert {r["kind"] for r in result.robustness} == {"delay", "motor_sample"}
    assert {r["gain"] for r in result.sensitivity} >= {"k_x", "kp_y"}
    assert spectral_radius(tuned, 1) <= 0.95 + 1e-9  # at the robot's delay
    # The point kept is never worse than an IPOPT optimum nothing was wrong with (a new user's
    # run once kept its start while an acceptable optimum 35 % better was dropped for touching
    # the voltage limit for one sample).
    for controller, label in (("proposed", "training/tuned"), ("pid", "training/tuned_pid")):
        kept_cost = result.summary[label]["objective"]
        history = result.history[controller]
        acceptable = [h["exact_objective"] for h in history if not h["rejected"]]
        assert all(cost >= kept_cost - 1e-9 for cost in acceptable if cost is not None)
        assert sum(h["kept"] for h in history) <= 1
        for h in history:
            if h["kept"]:
                assert h["exact_objective"] == pytest.approx(kept_cost, rel=1e-9)
    # the robustness map of each gain set rides along (for the tuning and study reports); the
    # paper's gains, ideal actuator, LESO fed the computed v: the published check values
    paper = {
        (e["drive_bandwidth_rad_s"], e["delay_samples"], e["observer_input"]): e
        for e in result.robustness_map["paper"]
    }
    assert set(result.robustness_map) == {"paper", "tuned", "tuned_pid"}
    for delay, radius in ((0, 0.9293), (1, 0.9305), (2, 0.9798)):
        assert paper[(None, delay, "command")]["spectral_radius"] == pytest.approx(radius, abs=5e-5)


def test_sweep_on_a_dask_local_cluster_matches_local_evaluation() -> None:
    distributed = pytest.importorskip("distributed")
    model = reference_model()
    robot = RobotConfig()
    base = paper_gains()
    plant = loop_for(model, robot, base)
    setup = EvaluationSetup(model, robot, plant, (gentle_walk(1.2, "a"),), TuningConfig())
    gain_sets = [base, dataclasses.replace(base, q=(100.0, 100.0))]
    local = evaluate_exact(setup, gain_sets)
    with (
        distributed.LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = evaluate_exact(setup, gain_sets, scheduler=client)
    assert [r[0]["cost"] for r in remote] == pytest.approx([r[0]["cost"] for r in local])


# -- a tuning problem whose optimum is known ---------------------------------------------------
RATE_HZ = 200.0
STRAIGHT_ONSET_S = 0.5


def straight_walk(duration_s: float = 3.0, name: str = "straight") -> HumanTrajectory:
    """Walking straight ahead (y = 0, heading 0): onset at 0.5 s, up to 0.8 m/s in 0.3 s, with a
    +-8 % gait speed pulse at 1.8 Hz."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    ramp = np.clip((t - STRAIGHT_ONSET_S) / 0.3, 0.0, 1.0)
    speed = 0.8 * ramp * (1 + 0.08 * np.sin(2 * np.pi * 1.8 * t))
    x = np.cumsum(speed) / RATE_HZ
    zeros = np.zeros_like(t)
    return HumanTrajectory(name, t, x, zeros, zeros, RATE_HZ, STRAIGHT_ONSET_S)


def straight_walk_objective(
    controller: str,
    gains: np.ndarray,
    walk: HumanTrajectory,
    base: GainSet,
    weights: tuple[float, float, float],
    wheel: tuple[float, float, float] = (0.17, 6.0, 2.8),
    battery_V: float = 24.0,
) -> np.ndarray:
    """The tuner's objective for a straight walk on the ideal drive, written out by hand.

    On a straight walk the base never turns (y = 0, w_r = 0), so the loop is one axis: the
    relative position x = x_h - x_r, the command v_r = -v_x (u = M^-1 v with y = 0), the robot
    moving h v_r a sample (ideal drive, no delay), the LESO fed the applied v = -v_r, the wheel
    voltage b (v_r / r) / k_u (steady voltage, no friction offset), the robot speed at t_k the
    command of the previous sample. ``gains`` (G,) are k_x (proposed) or kp_x (PID, with the
    base's ki_x, kd_x and derivative filter); the result (G,) is tracking [cm^2] + effort + jerk,
    weighted, averaged over the samples after onset.
    """
    radius, friction, input_gain = wheel
    h = 1.0 / RATE_HZ
    x_d = base.setpoint_x_m
    beta_1, beta_2 = base.beta[0], base.beta[1]
    pid = base.pid or PidGains(kp=(1.0, 1.0), ki=(0.0, 0.0), kd=(0.0, 0.0))
    ki, kd = pid.ki[0], pid.kd[0]
    alpha = math.exp(-2 * math.pi * pid.derivative_filter_hz * h)
    human = np.asarray(walk.x_m)
    g = np.asarray(gains, dtype=float)
    robot = np.full_like(g, human[0] - x_d)
    x_hat, d_hat = np.full_like(g, x_d), np.zeros_like(g)
    integral, derivative, previous_error = (np.zeros_like(g) for _ in range(3))
    speed, previous_speed, previous_acceleration = (np.zeros_like(g) for _ in range(3))
    errors, voltages, jerks = [], [], []
    for k in range(len(human)):
        x = human[k] - robot
        e = x - x_d
        if controller == "proposed":
            v_x = -g * e - d_hat
        else:
            derivative = alpha * derivative + (1 - alpha) * (e - previous_error) / h
            v_x = -(g * e + ki * integral + kd * derivative)
        v_r = -v_x
        acceleration = (speed - previous_speed) / h
        jerks.append((acceleration - previous_acceleration) / h)
        errors.append(e)
        voltages.append(friction * (v_r / radius) / input_gain)
        if controller == "proposed":
            observer_error = x_hat - x
            x_hat = x_hat + h * (-v_r + d_hat) - beta_1 * observer_error
            d_hat = d_hat - beta_2 * observer_error
        else:
            integral, previous_error = integral + h * e, e
        previous_speed, previous_acceleration, speed = speed, acceleration, v_r
        robot = robot + h * v_r
    onset = int(round(STRAIGHT_ONSET_S * RATE_HZ))
    tracking = np.mean(1e4 * np.array(errors[onset:]) ** 2, axis=0)
    effort = np.mean(np.array(voltages[onset:]) ** 2, axis=0) / battery_V**2
    jerk = np.mean(np.array(jerks[onset:]) ** 2, axis=0)
    return weights[0] * tracking + weights[1] * effort + weights[2] * jerk


def brute_force_minimum(function: Any, lower: float, upper: float) -> float:
    """argmin of ``function`` (vectorised) on a log grid of 4001 points, then a 4001-point grid
    over the two cells around the best point."""
    grid = np.exp(np.linspace(math.log(lower), math.log(upper), 4001))
    i = int(np.argmin(function(grid)))
    fine = np.linspace(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)], 4001)
    return float(fine[np.argmin(function(fine))])


def test_tuner_reaches_the_known_optimum_of_a_straight_walk_and_says_converged() -> None:
    """One free gain per controller (k_x; kp_x with ki_x, kd_x fixed) on a straight walk with the
    ideal drive and ideal sensors: the test's own one-axis model of the loop gives the optimum by
    brute force; the jerk weight makes it interior (a stiffer loop tracks better but jerks more).
    """
    walk = straight_walk()
    base = dataclasses.replace(
        paper_gains(observer_input="applied"),
        pid=PidGains(kp=(20.0, 20.0), ki=(50.0, 50.0), kd=(0.1, 0.1)),
    )
    weights = (1.0, 0.05, 3e-3)
    config = TuningConfig(
        observer_parameterisation="betas",  # so the fixed betas are the base's, as written
        free=("k_x",),
        pid_free=("kp_x",),
        jerk_weight=weights[2],
        sweep_points=5,
        starts=1,
        max_iterations=40,
        tolerance=1e-9,
        folds=0,
        robustness_samples=0,
        delays=(0,),
        ideal_sensors=True,
        workers=1,
        observer_input="applied",  # the input the test's one-axis model of the loop feeds
    )
    robot = RobotConfig(drive=DRIVE_PRESETS["ideal"])
    result, tuned, tuned_pid = tune(reference_model(), [walk], (), config, robot, base)
    assert result.status == STATUS_CONVERGED, result.message
    for controller, label, value, (lower, upper) in (
        ("proposed", "tuned", tuned.k[0], config.bounds["k_x"]),
        ("pid", "tuned_pid", tuned_pid.pid.kp[0] if tuned_pid.pid else math.nan, (1.0, 60.0)),
    ):

        def oracle(gains: np.ndarray, controller: str = controller) -> np.ndarray:
            return straight_walk_objective(controller, gains, walk, base, weights)

        best = brute_force_minimum(oracle, lower, upper)
        assert lower * 1.05 < best < upper / 1.05  # an interior optimum (3.3 and 44.6)
        # the grid resolves 5e-7 relative; IPOPT at tolerance 1e-9 lands within 2e-6 (measured)
        assert value == pytest.approx(best, rel=1e-4), controller
        # the tuner's exact evaluation is the same problem as the test's model
        reported = result.summary[f"training/{label}"]["objective"]
        assert reported == pytest.approx(float(oracle(np.array([value]))[0]), rel=1e-9)
        assert reported <= float(oracle(np.array([best]))[0]) * (1 + 1e-6)


@pytest.mark.parametrize("observer_input", ["applied", "measured", "command"])
def test_constraints_follow_the_plant_drive_delay_and_observer_input(observer_input: str) -> None:
    """The tuner's smooth constraints hold exactly where the numeric linear analysis of the same
    plant (the default drive's speed loop at 1 kHz, 1 sample of delay) says the three loops are
    within their radii."""
    import casadi as ca

    from mrba_tune.control.stability import single_wheel_plants

    model = reference_model()
    robot = RobotConfig(delay_samples=1)
    plant = Plant.build(model, robot)
    base = paper_gains(observer_input=observer_input)
    loop = loop_for(model, robot, base)
    analysis = linear_analysis(plant)
    vmap = variable_map(TuningConfig(), "proposed", base)
    z = ca.SX.sym("z", vmap.size)
    radius, actuator_radius = 0.97, 0.99
    function = ca.Function(
        "g",
        [z],
        [
            ca.vertcat(
                *analysis.constraints(vmap, vmap.theta_symbolic(z), loop, radius, actuator_radius)
            )
        ],
    )
    verdicts = []
    for k, w_o in ((3.0, 20.0), (10.0, 60.0), (25.0, 90.0), (6.0, 8.0), (14.0, 150.0)):
        natural = {
            "k_x": k,
            "k_y": k,
            "observer_bandwidth_x_rad_s": w_o,
            "observer_bandwidth_y_rad_s": w_o,
        }
        gains = vmap.gain_set(natural, base, {})
        expected = spectral_radius(gains, 1) <= radius and all(
            spectral_radius(gains, 1, wheel) <= actuator_radius
            and spectral_radius(gains, 2, wheel) < 1
            for wheel in single_wheel_plants(plant)
        )
        values = np.asarray(function(vmap.scaled(natural))).ravel()
        assert bool(np.all(values > 0)) == expected, (k, w_o)
        verdicts.append(expected)
    assert any(verdicts) and not all(verdicts)  # both sides of the boundary are checked


def test_auto_observer_input_tunes_each_input_and_keeps_the_best() -> None:
    # loop.observer_input: auto makes the input a design variable: every input tuned with the
    # same objective and budget, the best (within the saturation budget first, then the lowest
    # exact objective) kept and recorded with every candidate's score.
    from mrba_tune.control.kinds import OBSERVER_INPUTS

    model = reference_model()
    training = [gentle_walk(1.5, "a")]
    robot = RobotConfig(drive=DRIVE_PRESETS["paper"])
    config = small_config(observer_input="auto", folds=0, robustness_samples=0, delays=(0,))
    result, tuned, _ = tune(model, training, (), config, robot)
    choice = result.observer_input
    assert set(choice["candidates"]) == set(OBSERVER_INPUTS)
    scored = {
        name: (not entry["within_saturation_budget"], entry["objective"])
        for name, entry in choice["candidates"].items()
        if entry["objective"] is not None
    }
    assert choice["chosen"] == min(scored, key=lambda name: scored[name])
    assert tuned.observer_input == choice["chosen"] and tuned.anti_windup == "conditional"
    assert choice["candidates"][choice["chosen"]]["relative_to_chosen"] == pytest.approx(1.0)
    assert result.summary["training/tuned"]["objective"] == pytest.approx(
        choice["candidates"][choice["chosen"]]["objective"], rel=1e-9
    )
    assert TuningConfig.from_dict(config.to_dict()).observer_input == "auto"
