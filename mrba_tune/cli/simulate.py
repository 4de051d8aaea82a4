"""Simulate the closed loop on human trajectories and write the metrics (and a report page).

Without --gains the paper's gains are used (Q = diag(200, 200), R = I, beta = 1, 200/3 at
200 Hz, discrete observer form). With --controller pid and no --gains, the PID baseline is
simulated. Unless --no-compare is given, the other controller is simulated too (the PID baseline
next to the proposed controller, the paper's gains next to a PID) for Table 1 and Fig. 6; its
runs are in the metrics file under "comparison_runs". Without --out the metrics JSON goes to
stdout.

The PID baseline is never tuned on the walk it is reported on: by default leave-one-out (the
PID of each walk is the documented grid search of mrba_tune.tuner.pid_baseline on the other
walks; needs two walks or more), or tuned once on --pid-training walks, or read from
--pid-gains. The metrics file's provenance.pid_baseline.per_walk and the report say which walks
each PID was tuned on, and mark a walk that is also a training walk as in-sample.

Exit codes: 0 also when a run goes unstable (the metrics say "stable": false); 3 for a bad
model, gain or trajectory file, or a set-point outside the arm's reach.
"""

from __future__ import annotations

import argparse
import json
import sys

from mrba_tune.cli._arguments import (
    add_gain_force_arguments,
    add_trajectory_arguments,
    force_reason_error,
    non_negative_int,
    positive_int,
    trajectory_options,
)
from mrba_tune.control.kinds import OBSERVER_INPUTS

HELP = "simulate the closed loop on human trajectories; write metrics and Table 1"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="MODEL.yaml", help="motor model file")
    parser.add_argument(
        "--trajectory",
        required=True,
        nargs="+",
        metavar="TRAJ",
        help="human trajectories (CSV, C3D, BVH, TRC)",
    )
    add_trajectory_arguments(parser)
    parser.add_argument("--gains", metavar="GAINS.yaml", help="gain file (default: paper gains)")
    baseline = parser.add_mutually_exclusive_group()
    baseline.add_argument(
        "--pid-training",
        nargs="+",
        metavar="TRAJ",
        help="walks the PID baseline is tuned on, once for all reported walks (default: "
        "leave-one-out over the --trajectory walks: each walk's PID tuned on the others)",
    )
    baseline.add_argument(
        "--pid-gains",
        metavar="GAINS.yaml",
        help="a PID gain file used as the baseline on every walk (no tuning)",
    )
    parser.add_argument(
        "--controller",
        choices=("proposed", "pid"),
        help="controller to simulate (default: the gain file's, else proposed)",
    )
    parser.add_argument("--out", metavar="METRICS.json", help="metrics file to write")
    parser.add_argument(
        "--settings",
        metavar="FILE",
        help="robot, arm and simulation settings (YAML with 'robot', 'arm' and 'simulation' "
        "sections, e.g. studies/settings/paper.yaml for the paper's conditions; default: "
        "built-in)",
    )
    parser.add_argument(
        "--drive",
        metavar="PRESET",
        help="drive model preset (ideal, paper, default, pi-200hz); overrides the settings' "
        "robot.drive",
    )
    parser.add_argument("--report", metavar="DIR", help="write simulation.html/.pdf here")
    parser.add_argument(
        "--series",
        metavar="FILE.json.gz",
        help="also write the time series behind Fig. 5 and Fig. 6 (paths, errors, voltages, "
        "observer; at most 4000 samples a run) for 'mrba-tune report' and the study report",
    )
    parser.add_argument(
        "--delay-samples",
        type=non_negative_int,
        default=None,
        metavar="N",
        help="computation delay in controller samples (default 0)",
    )
    parser.add_argument(
        "--substeps",
        type=positive_int,
        default=1,
        metavar="N",
        help="plant integration substeps a drive period (default %(default)s)",
    )
    parser.add_argument(
        "--ideal-sensors", action="store_true", help="no arm or wheel encoder quantisation"
    )
    parser.add_argument(
        "--no-compare", action="store_true", help="do not simulate the other controller"
    )
    parser.add_argument(
        "--start",
        choices=("rest", "walking"),
        default=None,
        help="initial state: robot at rest (default), or already following a user who walks "
        "at the trajectory's initial velocity (for recordings that begin mid-walk)",
    )
    parser.add_argument(
        "--observer-input",
        choices=OBSERVER_INPUTS,
        default=None,
        help="what the LESO is fed (default: the gain file's observer.input; the paper's gains: "
        "command): applied = the command after the limits, delayed like the plant's input; "
        "command = the computed v (the paper read literally; winds up under saturation); "
        "measured = the base velocity from the wheel encoders",
    )
    parser.add_argument(
        "--engine",
        choices=("compiled", "reference"),
        default="compiled",
        help="closed-loop implementation: compiled (numba; default) or reference (the numpy "
        "loop it is tested against; same results, a few hundred times slower)",
    )
    add_gain_force_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.sim.stage.simulate_stage` -> print what it wrote."""
    from mrba_tune.cli import usage_error
    from mrba_tune.progress import Progress
    from mrba_tune.report.provenance import command_line
    from mrba_tune.sim.stage import simulate_stage

    problem = force_reason_error(args, "simulate")
    if problem:
        return usage_error(problem)
    with Progress("simulate") as progress:
        done = simulate_stage(
            args.model,
            args.trajectory,
            gains=args.gains,
            controller=args.controller,
            settings=args.settings,
            drive=args.drive,
            delay_samples=args.delay_samples,
            substeps=args.substeps,
            ideal_sensors=args.ideal_sensors,
            compare=not args.no_compare,
            start=args.start,
            observer_input=args.observer_input,
            trajectory_options=trajectory_options(args),
            out=args.out,
            series=args.series,
            report_dir=args.report,
            command=command_line(),
            announce=lambda note: print(note, file=sys.stderr),
            progress=progress,
            pid_training=args.pid_training or (),
            pid_gains=args.pid_gains,
            engine=args.engine,
            force=args.force,
            reason=args.reason,
        )
    for line in done.summary_lines:
        print(line, file=sys.stderr)
    if done.out_path is not None:
        print(f"metrics written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(json.dumps(done.payload, indent=2, allow_nan=False) + "\n")
    if done.series_path is not None:
        print(f"time series written to {args.series}", file=sys.stderr)
    if done.report is not None:
        html, pdf = done.report
        print(f"report written to {html} and {pdf}", file=sys.stderr)
    return 0
