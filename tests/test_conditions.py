"""The one-change-at-a-time table: each row runs what its conditions say."""

from __future__ import annotations

import dataclasses

import numpy as np

from mrba_tune.control.gains import paper_gains
from mrba_tune.data.trajectories import HumanTrajectory
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.sim.closed_loop import simulate_batch
from mrba_tune.sim.conditions import CONDITIONS, Condition, condition_markdown, condition_table

RATE_HZ = 200.0


def walk(name: str, duration_s: float, speed_m_s: float) -> HumanTrajectory:
    t = np.arange(0.0, duration_s, 1 / RATE_HZ)
    ramp = np.clip((t - 0.2) / 0.4, 0, 1)
    x = np.cumsum(speed_m_s * ramp) / RATE_HZ
    return HumanTrajectory(name, t, x, 0.02 * np.sin(5 * t) * ramp, 0 * t, RATE_HZ, 0.2)


def test_each_row_is_the_paper_conditions_with_one_change() -> None:
    paper = CONDITIONS[0]
    for condition in CONDITIONS[1:]:
        changed = {
            f.name
            for f in dataclasses.fields(Condition)
            if f.name not in ("name", "description")
            and getattr(condition, f.name) != getattr(paper, f.name)
        }
        # one assumption, except the mid-stride rows, which change the walks (and their start),
        # and the rows that say they make two changes
        if condition.description.startswith("two changes"):
            assert len(changed) == 2, condition.name
        else:
            assert len(changed) == 1 or changed <= {"walks", "start"}, (condition.name, changed)


def test_condition_rows_are_the_simulations_they_name() -> None:
    model = nominal_motor_model()
    walks = [walk("a", 1.5, 0.5)]
    training = [walk("t", 1.2, 0.6)]
    rows = condition_table(
        model,
        walks,
        walks,
        training,
        conditions=[CONDITIONS[0], Condition("delay 2", "", delay_samples=2)],
    )
    assert [row.condition.name for row in rows] == ["paper conditions", "delay 2"]
    for row in rows:
        robot = RobotConfig(drive=DRIVE_PRESETS["paper"], delay_samples=row.condition.delay_samples)
        (direct,) = simulate_batch(walks, model, [paper_gains()], robot).runs[0]
        error = np.abs(direct.error_m[direct.time_s >= direct.walking_onset_s]) * 100
        assert row.paper["mean_abs_ex_cm"] == float(np.mean(error[:, 0]))
        assert row.paper["max_abs_ey_cm"] == float(np.max(error[:, 1]))
        assert row.pid_gains["kp"][0] > 0
    table = condition_markdown(rows)
    assert table.count("\n") == 2 + 2 * len(rows) - 1 and "| paper gains |" in table


def test_a_given_pid_is_used_in_every_row_and_rows_are_batched() -> None:
    from mrba_tune.control.gains import GainSet, PidGains

    pid = GainSet(controller="pid", pid=PidGains((6.0, 6.0), (3.0, 3.0), (0.02, 0.02), 20.0))
    model = nominal_motor_model()
    walks = [walk("a", 1.2, 0.5)]
    seen: list[str] = []
    rows = condition_table(
        model,
        walks,
        walks,
        conditions=CONDITIONS[:1] + CONDITIONS[6:8],
        pid=pid,
        progress=seen.append,
    )
    # the three rows share the robot, start and walks: one batch
    assert seen == ["paper conditions, observer: applied, observer: measured"]
    assert all(row.pid_gains["kp"] == [6.0, 6.0] for row in rows)
    assert rows[0].pid == rows[1].pid == rows[2].pid
