"""The PID baseline of ``simulate`` is tuned on walks it does not report (leave-one-out, a
training set, or given gains), and the result says which walks each PID was tuned on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_closed_loop import MODEL, walk

from mrba_tune.control.gains import paper_gains
from mrba_tune.errors import BadInputError, ConfigError
from mrba_tune.sim.closed_loop import PidBaseline, run_simulation_study, simulate
from mrba_tune.tuner.pid_baseline import held_out_pid_baseline, pid_gain_set, tune_pid_baseline

# kp = 20 1/s; ki = 0 or 40 1/s^2. On the turning walk the integrator helps a lot; on the
# walk in place (sway only) it costs a little, so the choice depends on the training walks:
# trained on the turning walk, ki = 40; on the swaying walk alone, ki = 0 (checked below by
# recomputing the objective with the per-step loop).
GRID = {"kp_grid": (20.0,), "ki_grid": (0.0, 40.0)}


def walks() -> list:
    return [
        walk("turning", 1.0, speed_m_s=0.4, turn_rad_s=0.4, onset_s=0.2),
        walk("sway", 1.2, speed_m_s=0.0, sway_m=0.08),
        walk("straight", 1.1, speed_m_s=0.6, sway_m=0.05, onset_s=0.3),
    ]


def test_leave_one_out_picks_the_grid_optimum_of_the_other_walks() -> None:
    trajectories = walks()
    # The objective, recomputed independently: the per-step loop on every walk, squares summed
    # after the onset, pooled over the training walks (sum of squares / number of samples).
    squares: dict[tuple[float, float], list[tuple[float, int]]] = {}
    for kp in GRID["kp_grid"]:
        for ki in GRID["ki_grid"]:
            per_walk = []
            for t in trajectories:
                run = simulate(t, MODEL, pid_gain_set(kp, ki))
                assert run.stable and not run.voltage_saturated.any()  # every point admissible
                after = run.error_m[run.time_s >= run.walking_onset_s]
                per_walk.append((float(np.sum(after**2)) * 1e4, after.shape[0]))
            squares[(kp, ki)] = per_walk
    baseline = held_out_pid_baseline(trajectories, MODEL, **GRID)  # type: ignore[arg-type]
    names = ("turning", "sway", "straight")
    assert baseline.trained_on == tuple(tuple(n for n in names if n != m) for m in names)
    assert baseline.in_sample == (False, False, False)
    for i, gains in enumerate(baseline.gains):
        others = [j for j in range(3) if j != i]

        def pooled(point: tuple[float, float], others: list[int] = others) -> float:
            picked = [squares[point][j] for j in others]
            return sum(s for s, _ in picked) / sum(n for _, n in picked)

        best = min(squares, key=pooled)
        assert gains.pid is not None and (gains.pid.kp[0], gains.pid.ki[0]) == best
        # the same choice as the procedure run on the other walks alone
        alone = tune_pid_baseline([trajectories[j] for j in others], MODEL, **GRID)  # type: ignore[arg-type]
        assert alone.gains == gains
    per_walk = baseline.record["per_walk"] if baseline.record else []
    assert [w["tuned_on"] for w in per_walk] == [list(n) for n in baseline.trained_on]
    # two walks: each PID is the optimum of the other walk, and the two differ
    pair = held_out_pid_baseline(trajectories[:2], MODEL, **GRID)  # type: ignore[arg-type]
    chosen = [(g.pid.kp[0], g.pid.ki[0]) for g in pair.gains if g.pid is not None]
    for i, other in ((0, 1), (1, 0)):
        assert chosen[i] == min(squares, key=lambda p, o=other: squares[p][o][0] / squares[p][o][1])
    assert chosen == [(20.0, 0.0), (20.0, 40.0)]


def test_the_pid_of_a_walk_does_not_depend_on_that_walk() -> None:
    turning, sway, _ = walks()
    # the swaying walk alone would pick ki = 0; reported next to the turning walk, its PID is
    # the turning walk's choice (ki = 40), whatever the swaying walk is
    alone = tune_pid_baseline([sway], MODEL, **GRID)  # type: ignore[arg-type]
    assert alone.gains.pid is not None and alone.gains.pid.ki[0] == 0.0
    other_sway = walk("sway", 1.0, speed_m_s=0.0, sway_m=0.02)
    for reported in ([sway, turning], [other_sway, turning]):
        baseline = held_out_pid_baseline(reported, MODEL, **GRID)  # type: ignore[arg-type]
        assert baseline.gains[0] == pid_gain_set(20.0, 40.0)
    # a training set: the reported walk does not enter at all
    for reported_walk in (sway, other_sway):
        one = held_out_pid_baseline([reported_walk], MODEL, training=[turning], **GRID)  # type: ignore[arg-type]
        assert one.gains == (pid_gain_set(20.0, 40.0),)
        assert one.trained_on == (("turning",),) and one.in_sample == (False,)


def test_the_study_simulates_each_walk_with_its_own_held_out_pid() -> None:
    trajectories = walks()[:2]
    baseline = held_out_pid_baseline(trajectories, MODEL, **GRID)  # type: ignore[arg-type]
    study = run_simulation_study(trajectories, MODEL, pid_baseline=baseline, ideal_sensors=True)
    assert study.pid_tuned_on == baseline.trained_on
    for i, t in enumerate(trajectories):
        expected = simulate(t, MODEL, baseline.gains[i], ideal_sensors=True)
        np.testing.assert_allclose(study.comparison[i].error_m, expected.error_m, atol=1e-9)
        np.testing.assert_allclose(
            study.results[i].error_m,
            simulate(t, MODEL, paper_gains(), ideal_sensors=True).error_m,
            atol=1e-9,
        )
    assert study.pid_gains == baseline.gains and baseline.gains[0] != baseline.gains[1]
    again = type(study).from_dict(study.to_dict())
    assert again.pid_tuned_on == study.pid_tuned_on and again.pid_gains == study.pid_gains


def test_a_training_walk_that_is_also_reported_is_marked_in_sample() -> None:
    a, b, c = walks()
    copy = dataclasses.replace(a, name="turning-copy")  # same samples under another name
    baseline = held_out_pid_baseline([a, b], MODEL, training=[copy, c], **GRID)  # type: ignore[arg-type]
    assert baseline.in_sample == (True, False)
    from mrba_tune.report.simulation import pid_baseline_text

    assert baseline.record is not None
    text, css = pid_baseline_text(baseline.record)
    assert "In-sample (training numbers): turning," in text and css == "warn"


def test_errors() -> None:
    a = walks()[0]
    with pytest.raises(BadInputError, match="only one walk"):
        held_out_pid_baseline([a], MODEL, **GRID)  # type: ignore[arg-type]
    with pytest.raises(BadInputError, match="training set is empty"):
        held_out_pid_baseline([a], MODEL, training=[], **GRID)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="none was given"):
        run_simulation_study([a], MODEL)
    with pytest.raises(ConfigError, match="not a PID"):
        run_simulation_study([a], MODEL, pid_baseline=PidBaseline((paper_gains(),)))
    pid = pid_gain_set(2.0, 0.0)
    with pytest.raises(ConfigError, match="2 gain sets for 1 walks"):
        run_simulation_study([a], MODEL, pid_baseline=PidBaseline((pid, pid)))
    # no baseline needed: the paper's gains alone
    assert len(run_simulation_study([a], MODEL, compare=False).results) == 1


def test_simulation_baseline_gives_what_the_study_needs() -> None:
    from mrba_tune.tuner.pid_baseline import simulation_baseline

    turning, sway, _ = walks()
    assert simulation_baseline([turning], MODEL, compare=False) is None
    pid = pid_gain_set(20.0, 40.0)
    assert simulation_baseline([turning], MODEL, gains=pid, compare=False) is None
    given = simulation_baseline([turning], MODEL, pid_gains=pid, pid_source="pid.yaml")
    assert given is not None and given.gains == (pid,) and given.trained_on == ()
    with pytest.raises(ConfigError, match="pid.yaml: needs a PID gain set"):
        simulation_baseline([turning], MODEL, pid_gains=paper_gains(), pid_source="pid.yaml")
    # the study's set-point and delay reach the tuned gains
    far = paper_gains(setpoint_x_m=0.55)
    tuned = simulation_baseline(
        [turning, sway],
        MODEL,
        gains=far,
        delay_samples=1,
        **GRID,  # type: ignore[arg-type]
    )
    assert tuned is not None and tuned.trained_on == (("sway",), ("turning",))
    assert all(g.setpoint_x_m == 0.55 and g.controller == "pid" for g in tuned.gains)
    # leave-one-out needs two walks
    with pytest.raises(BadInputError, match="only one walk"):
        simulation_baseline([turning], MODEL, **GRID)  # type: ignore[arg-type]
