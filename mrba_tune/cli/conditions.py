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

from mrba_tune.cli._arguments import add_gain_force_arguments, force_reason_error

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
    add_gain_force_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.sim.stage.conditions_stage` -> print the table."""
    from mrba_tune.cli import usage_error
    from mrba_tune.sim.stage import conditions_stage

    problem = force_reason_error(args, "conditions")
    if problem:
        return usage_error(problem)
    done = conditions_stage(
        args.model,
        args.stepping,
        mid_stride=args.mid_stride,
        pid_training=args.pid_training or [],
        pid=args.pid,
        settings=args.settings,
        json_path=args.json,
        progress=lambda name: print(f"conditions: {name}", file=sys.stderr, flush=True),
        force=args.force,
        reason=args.reason,
    )
    print(done.markdown)
    if done.json_path is not None:
        print(f"rows written to {args.json}", file=sys.stderr)
    return 0
