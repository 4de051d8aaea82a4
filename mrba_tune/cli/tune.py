"""Tune the LQR weights Q, R and the observer gains (and a PID baseline, for a fair comparison)
over a set of walking trajectories, then check them on held-out walks.

Writes the gain file (--out), the tuned PID baseline next to it (``<stem>_pid.yaml``), a tuning
JSON (``<stem>.tuning.json``: sweep, optimiser history, per-trajectory results, cross-validation,
robustness, sensitivity) and, with --report, a report page.

Everything runs on the robot and arm of --settings (its ``robot`` section with ``robot.drive``
and ``delay_samples``, its ``arm`` section, and ``simulation.observer_input`` for the tuned
gains unless the tuning config's ``loop.observer_input`` says otherwise; default ``applied``).
The tuned gain sets carry the observer input, the delay and the drive they were tuned for.

--start walking tunes and checks every walk (training and held-out, both controllers) from
steady following of the person at the walk's initial velocity, as ``simulate --start walking``
runs it: for recordings that begin mid-stride, where a start at rest behind a person already
walking is a step in their speed, not a test of following. The default is the settings'
``simulation.start``, else rest. The tuning JSON (``starts``, and ``start`` in every per-walk
row) and the gain files' provenance (``walk_starts``) record each walk's start.

The saturation budget (the settings' ``simulation.saturation_budget``, default 10 %) is a
constraint on every training walk: gains whose wheel voltage sits at the battery limit, or
whose speed limit scales the command, for more than that share of a walk's samples rank below
every gain set within it. Every held-out walk is checked against it: its status (``kept``,
``saturated`` or ``stopped``) is in the tuning JSON, the report and the gain files' provenance
(``holdout_status``).

Outcome (``tuning_status`` in the gain files' provenance, ``status`` in the tuning JSON, and the
last line printed): ``converged``; ``budget-exhausted`` (IPOPT used the iteration budget,
``--budget`` or ``optimiser.max_iterations``, without converging: the best stable point found
is kept, exit code 0); ``failed-best-stable-kept`` (IPOPT failed otherwise: the best stable
point is kept and the command exits with code 4). Gains that fail the safety check are refused
(exit code 4, nothing written).

Example:
    mrba-tune tune --model model.yaml --trajectory walk1.csv walk2.csv --holdout walk3.csv \\
        --out gains.yaml --report reports/tuning
"""

from __future__ import annotations

import argparse

from mrba_tune.cli._arguments import add_trajectory_arguments, trajectory_options

# The summary's wording lives with the stage; these names stay importable from here.
from mrba_tune.tuner.stage import status_line as status_line
from mrba_tune.tuner.stage import summary_lines as summary_lines

HELP = "tune Q, R and observer gains (and a PID baseline) over trajectories with CasADi"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``mrba-tune tune``."""
    parser.add_argument("--model", required=True, metavar="MODEL.yaml", help="motor model file")
    parser.add_argument(
        "--trajectory",
        required=True,
        action="extend",
        nargs="+",
        metavar="TRAJ",
        help="training trajectories; repeating the flag adds to the list",
    )
    parser.add_argument(
        "--holdout",
        action="extend",
        nargs="+",
        default=[],
        metavar="TRAJ",
        help="held-out trajectories; repeating the flag adds to the list",
    )
    add_trajectory_arguments(parser)
    parser.add_argument(
        "--out", default="tuned_gains.yaml", metavar="GAINS.yaml", help="gain file to write"
    )
    parser.add_argument("--report", metavar="DIR", help="write the tuning report page here")
    parser.add_argument(
        "--config", metavar="TUNING.yaml", help="tuning settings (a study's 'tuning' section)"
    )
    parser.add_argument(
        "--budget", type=int, metavar="N", help="IPOPT iterations per start (both controllers)"
    )
    parser.add_argument(
        "--scheduler", metavar="ADDRESS", help="run the sweeps on this Dask scheduler"
    )
    parser.add_argument(
        "--settings",
        metavar="FILE",
        help=(
            "settings file as for simulate: 'robot' (incl. drive, delay_samples), 'arm', "
            "'simulation.observer_input', 'simulation.start', 'simulation.saturation_budget' "
            "(default: built-in robot and arm, start at rest, budget 0.10)"
        ),
    )
    parser.add_argument(
        "--start",
        choices=("rest", "walking"),
        default=None,
        help="initial state of every walk: the robot at rest, or already following a person "
        "who walks at the walk's initial velocity (recordings that begin mid-stride); default: "
        "the settings' simulation.start, else rest",
    )
    parser.add_argument("--seed", type=int, help="random seed of the sweep and the draws")
    parser.add_argument(
        "--compiler",
        default="auto",
        metavar="CC",
        help=(
            "C compiler of the tuning objective: auto ($CC, gcc, cc, clang), a name or path, "
            "or none for CasADi's interpreter (same gains, slower)"
        ),
    )
    parser.add_argument(
        "--no-progress",
        action="store_true",
        help="say nothing on stderr while running (default: a line per phase, bars on a terminal)",
    )


def side_outputs(args: argparse.Namespace) -> list[tuple[str, str, str]]:
    """The files written beside ``--out``, checked with it before tuning."""
    from mrba_tune.tuner.stage import tuning_output_paths

    _, pid_path, json_path = tuning_output_paths(args.out)
    return [
        (str(pid_path), "file", "PID gain file (beside --out)"),
        (str(json_path), "file", "tuning JSON (beside --out)"),
    ]


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.tuner.stage.tune_stage` -> print the summary and the status."""
    from mrba_tune.errors import NumericalError
    from mrba_tune.report.provenance import command_line
    from mrba_tune.tuner.stage import tune_stage

    done = tune_stage(
        args.model,
        args.trajectory,
        args.holdout,
        config=args.config,
        settings=args.settings,
        budget=args.budget,
        seed=args.seed,
        scheduler=args.scheduler,
        progress=not (args.no_progress or args.quiet),
        trajectory_options=trajectory_options(args),
        out=args.out,
        report_dir=args.report,
        command=command_line(),
        compiler=args.compiler,
        start=args.start,
    )
    *summary, status = done.summary_lines
    for line in summary:
        print(line)
    written = f"wrote {done.gains_path}, {done.pid_path}, {done.json_path}"
    print(written + (f", report in {args.report}" if args.report else ""))
    backend = done.result.backend
    print(
        f"objective evaluated {backend.get('kind', 'interpreted')}: "
        + "; ".join(f"{k} {v}" for k, v in backend.items() if k != "kind")
    )
    print(status)
    if done.failed:
        raise NumericalError(done.failure)
    return 0
