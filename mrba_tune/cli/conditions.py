"""Reproduce the paper's conditions, then change one assumption at a time (README table).

Runs the paper's gains and a PID (--pid: one gain file for every row, e.g. a tuned PID; or
--pid-training: the baseline procedure, tuned per row on walks that are not evaluated) under
the paper's conditions (drive 'paper', LESO fed the computed v, no delay, robot at rest behind a
person stepping in place) and under each change alone: 24 V saturation, the default and the
slow drive, 1 and 2 samples of delay, the applied and measured observer inputs, and walks that
begin mid-stride (robot following, or at rest); then two rows with two changes. Prints a
Markdown table; --json writes the rows. Minutes: every distinct drive/delay/start tunes its PID
baseline unless --pid is given.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

HELP = "paper's conditions, then one change at a time: paper gains and PID (README table)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.yaml", help="motor model file")
    parser.add_argument(
        "--stepping",
        nargs="+",
        required=True,
        metavar="TRAJ",
        help="walks that start stepping in place (the paper's scenario), e.g. the generated ones",
    )
    parser.add_argument(
        "--mid-stride", nargs="*", default=[], metavar="TRAJ", help="walks that begin mid-stride"
    )
    pid = parser.add_mutually_exclusive_group(required=True)
    pid.add_argument(
        "--pid-training",
        nargs="+",
        metavar="TRAJ",
        help="walks the PID baseline procedure is tuned on, per row (not evaluated)",
    )
    pid.add_argument(
        "--pid", metavar="GAINS.yaml", help="a PID gain file used in every row (e.g. a tuned one)"
    )
    parser.add_argument("--settings", metavar="FILE", help="robot and arm settings (YAML)")
    parser.add_argument("--json", metavar="OUT.json", help="write the rows as JSON")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from mrba_tune.control.gains import load_gains
    from mrba_tune.data.trajectories import load_trajectory
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.settings import load_settings_file
    from mrba_tune.sim.conditions import condition_markdown, condition_table

    model = MotorModel.load(args.model)
    settings = load_settings_file(args.settings)
    rate = settings.robot.controller_rate_hz

    def load(paths: list[str]) -> list[Any]:
        return [load_trajectory(path, sample_rate_hz=rate) for path in paths]

    rows = condition_table(
        model,
        load(args.stepping),
        load(args.mid_stride),
        load(args.pid_training or []),
        settings.robot,
        settings.arm,
        pid=load_gains(args.pid) if args.pid else None,
        progress=lambda name: print(f"conditions: {name}", file=sys.stderr, flush=True),
    )
    pid_label = f"PID ({Path(args.pid).name})" if args.pid else "PID baseline"
    print(condition_markdown(rows, pid_label))
    if args.json:
        write_json_atomic(
            args.json,
            {
                "schema": "mrba-tune/conditions/1",
                "pid_label": pid_label,
                "pid_source": args.pid or "baseline procedure, tuned per row on --pid-training",
                "rows": [row.to_dict() for row in rows],
            },
        )
        print(f"rows written to {args.json}", file=sys.stderr)
    return 0
