"""The paper's conditions first, then one change at a time.

The paper's Table 1 comes from a near-ideal actuator, the LESO fed the v the law computed, no
computation delay and walks that start from stepping in place. Every other choice in a
simulation of this robot is ours (the drive, the delay, what the observer is fed, the voltage
limit, how a walk starts). :func:`condition_table` runs the paper's gains and a fairly tuned PID
(the documented baseline procedure of :mod:`mrba_tune.tuner.pid_baseline`, tuned under the
same row's conditions on walks other than the ones evaluated) under the paper's conditions and
then under each change applied alone, so a reader sees which assumption moves which number.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mrba_tune.control.gains import GainSet, paper_gains
from mrba_tune.errors import BadInputError, ConfigError
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.plant.arm import ArmGeometry
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim.closed_loop import TrajectoryLike, simulate_batch
from mrba_tune.sim.metrics import summarise


@dataclass(frozen=True)
class Condition:
    """One row's conditions: a drive preset, delay, observer input, start and walk set."""

    name: str
    description: str
    drive: str = "paper"
    saturation: bool | None = None  # override the preset's voltage saturation
    delay_samples: int = 0
    observer_input: str = "command"
    start: str = "rest"
    walks: str = "stepping"  # "stepping": walks that start stepping in place; "mid-stride"

    def robot(self, base: RobotConfig) -> RobotConfig:
        drive = DRIVE_PRESETS[self.drive]
        if self.saturation is not None:
            drive = dataclasses.replace(drive, saturation=self.saturation)
        return dataclasses.replace(base, drive=drive, delay_samples=self.delay_samples)


#: The paper's conditions, then each change alone, then two rows with two changes (named so).
CONDITIONS: tuple[Condition, ...] = (
    Condition("paper conditions", "drive paper, LESO fed the computed v, no delay, rest start"),
    Condition("24 V saturation", "drive paper with the battery limit on", saturation=True),
    Condition("default drive", "60 rad/s speed loop at 1 kHz, encoder speed, 24 V", "default"),
    Condition("slow drive", "30 rad/s PI at 200 Hz on a one-count difference, 24 V", "pi-200hz"),
    Condition("delay 1 sample", "5 ms computation delay", delay_samples=1),
    Condition("delay 2 samples", "10 ms computation delay", delay_samples=2),
    Condition(
        "observer: applied", "LESO fed the limited, delayed command", observer_input="applied"
    ),
    Condition(
        "observer: measured", "LESO fed the wheel-encoder velocity", observer_input="measured"
    ),
    Condition(
        "mid-stride walks",
        "walks that begin mid-stride, robot already following",
        start="walking",
        walks="mid-stride",
    ),
    Condition(
        "mid-stride, start at rest",
        "walks that begin mid-stride, robot at rest",
        walks="mid-stride",
    ),
    # Then the toolkit's remedy, two changes at once: the limit that breaks the paper's reading,
    # and the observer input that survives it.
    Condition(
        "24 V, observer: applied",
        "two changes: the battery limit on, and the LESO fed the limited command",
        saturation=True,
        observer_input="applied",
    ),
    Condition(
        "toolkit defaults",
        "two changes: default drive and the applied observer input",
        "default",
        observer_input="applied",
    ),
)


@dataclass(frozen=True)
class ConditionRow:
    """Pooled Table 1 figures of the paper's gains and the PID under one condition."""

    condition: Condition
    paper: dict[str, Any]  # metrics.summarise of the paper's gains
    pid: dict[str, Any]  # metrics.summarise of the PID baseline
    pid_gains: dict[str, Any]
    # (trajectory, stop time [s], reason) of every run that stopped early, per controller
    stops: dict[str, list[tuple[str, float, str]]] = dataclasses.field(default_factory=dict)
    # share of the samples after onset in which a speed limit scaled the command [%], per
    # controller: a linearly unstable loop can be held in a limit cycle by the limits and still
    # end "stable" in simulation; this column shows it
    limited_percent: dict[str, float] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "condition": dataclasses.asdict(self.condition),
            "paper": self.paper,
            "pid": self.pid,
            "pid_gains": self.pid_gains,
            "stops": {key: [list(stop) for stop in value] for key, value in self.stops.items()},
            "limited_percent": dict(self.limited_percent),
        }


def condition_table(
    model: MotorModel,
    stepping_walks: Sequence[TrajectoryLike],
    mid_stride_walks: Sequence[TrajectoryLike],
    pid_training: Sequence[TrajectoryLike] = (),
    robot: RobotConfig | None = None,
    arm: ArmGeometry | None = None,
    conditions: Sequence[Condition] = CONDITIONS,
    progress: Callable[[str], None] | None = None,
    pid: GainSet | None = None,
) -> list[ConditionRow]:
    """Simulate the paper's gains and a PID under each condition (module docstring).

    ``pid``: one PID gain set used in every row (e.g. the study's tuned PID: tuned once, like
    the paper's gains, which are fixed too). Without it the PID baseline procedure is run per
    distinct (drive, delay, start) on ``pid_training``, walks that are not evaluated, so its
    numbers are not in-sample. Rows that share a robot, start and walk set are simulated in one
    batch (the paper's gains with each row's observer input, plus the PID).
    """
    from mrba_tune.tuner.pid_baseline import tune_pid_baseline

    if pid is None and not pid_training:
        raise BadInputError("conditions: give a PID gain set or walks to tune the baseline on")
    if pid is not None and pid.controller != "pid":
        raise ConfigError(f"conditions: the PID gain set is for controller {pid.controller!r}")
    base = robot if robot is not None else RobotConfig()
    groups: dict[tuple[Any, ...], list[Condition]] = {}
    for condition in conditions:
        if stepping_walks if condition.walks == "stepping" else mid_stride_walks:
            key = (condition.robot(base), condition.start, condition.walks)
            groups.setdefault(key, []).append(condition)
    baselines: dict[tuple[RobotConfig, str], GainSet] = {}
    outcome: dict[str, ConditionRow] = {}
    for (row_robot, start, walk_set), members in groups.items():
        if progress is not None:
            progress(", ".join(c.name for c in members))
        walks = stepping_walks if walk_set == "stepping" else mid_stride_walks
        pid_gains = pid
        if pid_gains is None:
            tuned = (row_robot, start)
            if tuned not in baselines:
                baselines[tuned] = tune_pid_baseline(
                    pid_training, model, row_robot, arm, start=start
                ).gains
            pid_gains = baselines[tuned]
        gain_sets = [paper_gains(observer_input=c.observer_input) for c in members]
        runs = simulate_batch(
            walks, model, [*gain_sets, pid_gains], row_robot, arm, start=start
        ).runs
        for i, condition in enumerate(members):
            stops = {
                label: [
                    (r.trajectory, float(r.time_s[-1]) if r.samples else 0.0, r.stop_reason)
                    for r in results
                    if not r.stable
                ]
                for label, results in (("paper", runs[i]), ("pid", runs[-1]))
            }
            outcome[condition.name] = ConditionRow(
                condition,
                summarise(runs[i], start=start)["proposed"],
                summarise(runs[-1], start=start)["pid"],
                pid_gains.pid.to_dict() if pid_gains.pid is not None else {},
                stops,
                {"paper": _limited_percent(runs[i]), "pid": _limited_percent(runs[-1])},
            )
    return [outcome[c.name] for c in conditions if c.name in outcome]


TABLE_HEADER = (
    "condition (one change from the paper's)",
    "controller",
    "mean |e_x| [cm]",
    "mean |e_y| [cm]",
    "max |e_x| [cm]",
    "max |e_y| [cm]",
    "limit active",
    "runs kept / saturated / stopped",
)


def table_cells(rows: Sequence[dict[str, Any]], pid_label: str = "PID baseline") -> list[list[str]]:
    """Table cells of rows as :meth:`ConditionRow.to_dict` writes them (the JSON's ``rows``).

    Where a run stopped early (the person lost, or d_hat at its clamp, where the runtime
    controller stops the base), the errors are not comparable and the cells say so instead.
    """
    cells = []
    for row in rows:
        condition = row["condition"]
        for key, label in (("paper", "paper gains"), ("pid", pid_label)):
            summary = row[key]
            first = f"{condition['name']}: {condition['description']}" if key == "paper" else ""
            # what the runs were (a file from before runs had a status: how many were stable)
            stable = (
                f"{summary['kept_runs']} / {summary['saturated_runs']} / {summary['stopped_runs']}"
                if "kept_runs" in summary
                else f"{summary['stable_runs']}/{summary['runs']} stable"
            )
            limited = f"{row.get('limited_percent', {}).get(key, 0.0):.0f} %"
            stops = row.get("stops", {}).get(key, [])
            if stops:
                when = ", ".join(f"{stop[1]:.1f} s" for stop in stops)
                cells.append(
                    [first, label, *["stopped"] * 4, limited, f"{stable} (stopped at {when})"]
                )
                continue
            errors = [
                _cm(summary[name])
                for name in ("mean_abs_ex_cm", "mean_abs_ey_cm", "max_abs_ex_cm", "max_abs_ey_cm")
            ]
            cells.append([first, label, *errors, limited, stable])
    return cells


def condition_markdown(rows: Sequence[ConditionRow], pid_label: str = "PID baseline") -> str:
    """The rows as a Markdown table (pooled mean / max |e_x|, |e_y| in cm; runs kept,
    saturated and stopped)."""
    header = [h.replace("|", "\\|").replace(" [cm]", "") for h in TABLE_HEADER]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for cells in table_cells([row.to_dict() for row in rows], pid_label):
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _limited_percent(results: Sequence[Any]) -> float:
    """Share [%] of the samples after onset, pooled over runs, in which a limit was active."""
    after = [r.command_clipped[r.time_s >= r.walking_onset_s] for r in results]
    samples = sum(a.size for a in after)
    return 100.0 * sum(int(a.sum()) for a in after) / samples if samples else 0.0


def _cm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f}"
