"""The tuner from the start a recording has, and its saturation budget.

- a walk that begins mid-stride is tuned from steady following (``start="walking"``): the smooth
  loop's objective and gradient equal the exact simulator's walking start (and its finite
  differences) for the proposed controller and the PID (whose integrator hold d_0 / ki depends
  on the tuned ki);
- the saturation budget is a constraint with a known answer (:func:`keep_best`);
- per-walk starts are checked at the boundary (names, values, files).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from test_differentiable_loop import loop_for, reference_model

from mrba_tune.control.gains import GainSet, PidGains, paper_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.errors import ConfigError
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim.closed_loop import simulate_batch
from mrba_tune.tuner.tuning import (
    Candidate,
    TuningConfig,
    build_objective,
    exact_cost_terms,
    keep_best,
    trajectory_data,
    tuning_walks,
    variable_map,
    walk_starts,
)

RATE_HZ = 200.0


def mid_stride(
    duration_s: float = 1.5, name: str = "mid-stride", speed: float = 0.9
) -> HumanTrajectory:
    """A person already walking at ``speed`` [m/s] when the recording begins (onset at 0), with
    lateral sway at step frequency and pelvis yaw, heading 0.3 rad off the world x axis."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    heading = 0.3 + 0.05 * np.sin(2 * np.pi * 0.9 * t)
    along = speed * t
    sway = 0.02 * np.sin(2 * np.pi * 0.9 * t)
    x = along * math.cos(0.3) - sway * math.sin(0.3)
    y = along * math.sin(0.3) + sway * math.cos(0.3)
    return HumanTrajectory(name, t, x, y, heading, RATE_HZ, 0.0)


def _pid_base() -> GainSet:
    return dataclasses.replace(
        paper_gains(), controller="pid", pid=PidGains(kp=(9.0, 7.0), ki=(3.0, 2.0), kd=(0.02, 0.01))
    )


def _exact(
    zs: list[Any],
    vmap: Any,
    model: Any,
    robot: RobotConfig,
    base: GainSet,
    walks: list[HumanTrajectory],
    config: TuningConfig,
    plant: Any,
    start: str,
) -> np.ndarray:
    """Mean exact objective of each scaled point, every walk from ``start``."""
    gain_sets = [vmap.gain_set(vmap.natural(z), base, {}) for z in zs]
    batch = simulate_batch(walks, model, gain_sets, robot, ideal_sensors=True, start=start)
    values = []
    for runs in batch.runs:
        total = 0.0
        for walk, run in zip(walks, runs, strict=True):
            terms, stable = exact_cost_terms(run, walk.walking_onset_s, plant, start)
            assert stable and not np.any(run.voltage_saturated) and not np.any(run.command_clipped)
            total += (
                config.tracking_weight * terms["tracking_cm2"]
                + config.effort_weight * terms["effort"]
                + config.jerk_weight * terms["jerk"]
            )
        values.append(total / len(walks))
    return np.array(values)


@pytest.mark.parametrize(
    ("controller", "drive", "delay_samples", "natural"),
    [
        (
            "proposed",
            "default",
            0,
            {
                "k_x": 8.0,
                "k_y": 12.0,
                "observer_bandwidth_x_rad_s": 30.0,
                "observer_bandwidth_y_rad_s": 45.0,
            },
        ),
        (
            "proposed",
            "pi-200hz",
            2,
            {
                "k_x": 14.0,
                "k_y": 6.0,
                "observer_bandwidth_x_rad_s": 50.0,
                "observer_bandwidth_y_rad_s": 20.0,
            },
        ),
        (
            "pid",
            "default",
            1,
            {"kp_x": 9.0, "kp_y": 7.0, "ki_x": 3.0, "ki_y": 2.0, "kd_x": 0.02, "kd_y": 0.01},
        ),
        (
            "pid",
            "ideal",
            0,
            {"kp_x": 6.0, "kp_y": 10.0, "ki_x": 12.0, "ki_y": 1.5, "kd_x": 0.01, "kd_y": 0.03},
        ),
    ],
)
def test_smooth_walking_start_equals_the_exact_walking_start(
    controller: str, drive: str, delay_samples: int, natural: dict[str, float]
) -> None:
    """Objective to 1e-9 and gradient to 1e-4 of the exact simulator's central differences,
    every walk started in steady following; a start at rest behind the same walks costs far
    more (the step in the person's speed), so the start is what is being compared."""
    model = reference_model()
    robot = RobotConfig(delay_samples=delay_samples, drive=DRIVE_PRESETS[drive])
    base = paper_gains() if controller == "proposed" else _pid_base()
    config = TuningConfig(jerk_weight=1e-5)
    plant = loop_for(model, robot, base, controller, config)
    walks = [mid_stride(1.5, "a", 0.9), mid_stride(1.8, "b", 0.7)]
    data = [trajectory_data(w, RATE_HZ, "walking") for w in walks]
    walking = tuning_walks(plant, data)
    if controller == "pid":
        assert np.all(np.abs(walking.pid_hold[:, 0]) > 0.5)  # the hold is d_0, not zero
    vmap = variable_map(config, controller, base)
    objective = build_objective(vmap, plant, config, walking.padded, pid_hold=walking.pid_hold)
    z = vmap.scaled(natural)
    value, gradient = (np.asarray(v).ravel() for v in objective.mean_cost_gradient(z))
    step = 1e-5
    shifted = [z] + [
        z + sign * step * np.eye(vmap.size)[i] for i in range(vmap.size) for sign in (1, -1)
    ]
    exact = _exact(shifted, vmap, model, robot, base, walks, config, plant, "walking")
    assert value[0] == pytest.approx(exact[0], rel=1e-9)
    for i in range(vmap.size):
        central = (exact[1 + 2 * i] - exact[2 + 2 * i]) / (2 * step)
        scale = max(abs(central), 1e-3 * np.max(np.abs(gradient)))
        assert abs(gradient[i] - central) / scale < 1e-4, (i, gradient[i], central)
    rest = build_objective(
        vmap,
        plant,
        config,
        tuning_walks(plant, [trajectory_data(w, RATE_HZ) for w in walks]).padded,
    )
    assert rest.mean_cost(z) > 5 * value[0]


def test_walk_starts_per_walk_and_at_the_boundary() -> None:
    walks = [mid_stride(0.5, "a"), mid_stride(0.5, "b")]
    assert walk_starts(walks) == {"a": "rest", "b": "rest"}
    assert walk_starts(walks, "walking") == {"a": "walking", "b": "walking"}
    assert walk_starts(walks, {"b": "walking"}) == {"a": "rest", "b": "walking"}
    with pytest.raises(ConfigError, match="'walkng' unknown.*did you mean 'walking'"):
        walk_starts(walks, "walkng")
    with pytest.raises(ConfigError, match="'c' is none of the walks"):
        walk_starts(walks, {"c": "walking"})
    with pytest.raises(ConfigError, match=r"start\.a: start 'standing' unknown"):
        walk_starts(walks, {"a": "standing"})
    with pytest.raises(ConfigError, match="found int 3"):
        walk_starts(walks, 3)


# ---- the saturation budget: a constraint with a known answer --------------------------------


def test_an_optimum_within_the_budget_is_kept_over_a_worse_start() -> None:
    """The start never saturates and costs 10; optimum 0 saturates 5 % of a walk and costs 6;
    optimum 1 saturates 20 % and costs 3. Within the default budget (10 %) optimum 0 is kept
    and optimum 1 rejected, naming its 20 %: the budget decides, not "any saturation at all"
    (which keeps the start) nor "saturation does not matter" (which keeps optimum 1)."""
    start = Candidate(cost=10.0, saturation=0.0, linear_ok=True)
    optima = [Candidate(6.0, 0.05, True), Candidate(3.0, 0.20, True)]
    kept, reasons = keep_best(start, optima)
    assert kept == 0
    assert reasons[0] == ""
    assert "20.0 % of a walk (budget 10 %)" in reasons[1]
    # the same numbers under a budget of 0 keep the start, under 0.25 optimum 1
    assert keep_best(start, optima, 0.0)[0] == -1
    assert keep_best(start, optima, 0.25)[0] == 1


def test_the_budget_ranks_before_the_cost_and_never_keeps_what_fails() -> None:
    # a start over the budget loses to any optimum within it, even a costlier one
    over = Candidate(cost=1.0, saturation=0.30, linear_ok=True)
    assert keep_best(over, [Candidate(5.0, 0.02, True)])[0] == 0
    # both over the budget: the cost decides, and the one kept is not called rejected
    assert keep_best(over, [Candidate(0.5, 0.40, True)]) == (0, [""])
    assert keep_best(over, [Candidate(2.0, 0.40, True)])[0] == -1
    # unstable or failing the linear check: never kept, and said why
    start = Candidate(10.0, 0.0, True)
    kept, reasons = keep_best(start, [Candidate(1.0, 0.0, False), Candidate(math.inf, 0.0, True)])
    assert kept == -1
    assert reasons == ["fails the linear stability check", "unstable in the exact simulator"]
    # exactly at the budget is within it
    assert keep_best(start, [Candidate(2.0, 0.10, True)])[0] == 0
    with pytest.raises(ConfigError, match="saturation budget"):
        keep_best(start, [], 1.5)
