"""Design the identification experiment: a voltage schedule that identifies the model best.

From a prior motor model (a guess, a datasheet, or a first identification) optimise a
piecewise-constant voltage schedule for the information the output-error fit will have: the
Fisher information of the free parameters through the fit's own exact model step, D-optimal
(log det, default) or A-optimal (sum of squared relative standard errors). The voltage bound
holds at every sample; the prior's predicted speed (and, with --max-travel, each wheel's net
rolled distance) stays inside the bounds less a margin for the prior's uncertainty.

Writes the schedule as a drive-log-shaped CSV (time, voltage_left, voltage_right; voltage for a
single axis) for the robot to replay; record the speed alongside and identify the recording
(mrba-tune identify), then design again from that model for a sequential design. Prints the
predicted standard errors next to a PRBS, a chirp and steps of the same duration and bounds.
"""

from __future__ import annotations

import argparse
import sys

HELP = "design an identification experiment (optimal voltage schedule) from a prior model"


def _positive(text: str) -> float:
    """argparse type for a positive finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return value


def _fixed_name(text: str) -> str:
    """argparse type for ``--fix NAME`` (or identify's ``NAME=VALUE``: the name is kept)."""
    name = text.partition("=")[0].strip()
    if not name:
        raise argparse.ArgumentTypeError(f"expected NAME or NAME=VALUE, got {text!r}")
    return name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, metavar="PRIOR.yaml", help="prior model file")
    parser.add_argument(
        "--duration", required=True, type=_positive, metavar="S", help="experiment length [s]"
    )
    parser.add_argument(
        "--rate",
        type=_positive,
        default=None,
        metavar="HZ",
        help="sample rate of the schedule (default: the model's)",
    )
    parser.add_argument(
        "--max-voltage", required=True, type=_positive, metavar="V", help="voltage bound [V]"
    )
    parser.add_argument(
        "--max-speed",
        required=True,
        type=_positive,
        metavar="RAD_S",
        help="wheel speed bound [rad/s] (m/s for a linear axis)",
    )
    parser.add_argument(
        "--max-travel",
        type=_positive,
        default=None,
        metavar="M",
        help="bound on each wheel's net rolled distance from the start [m] (a floor run; a "
        "linear axis: its position); default none (robot on blocks)",
    )
    parser.add_argument(
        "--criterion",
        choices=("d", "a"),
        default="d",
        help="d: maximise log det of the information (default); a: minimise the sum of "
        "squared relative standard errors",
    )
    parser.add_argument(
        "--hold",
        type=_positive,
        default=None,
        metavar="S",
        help="length of each constant-voltage segment (default: a fifth of the prior's time "
        "constant)",
    )
    parser.add_argument(
        "--margin",
        type=float,
        default=0.1,
        metavar="FRACTION",
        help="fraction of the speed and travel bounds kept free, plus twice the prior's "
        "relative stderr of input_gain/viscous_friction (default %(default)s)",
    )
    parser.add_argument(
        "--noise",
        type=_positive,
        default=None,
        metavar="RAD_S",
        help="speed noise the fit will see (default: the prior's fit RMSE, else 0.05)",
    )
    parser.add_argument(
        "--fix",
        action="append",
        default=None,
        type=_fixed_name,
        metavar="NAME",
        help="a parameter the fit will fix (NAME or CHANNEL.NAME; NAME=VALUE as for identify "
        "is accepted, the prior's value is used; repeatable); default: input_gain (and "
        "base_mass for coupled), as identify does",
    )
    parser.add_argument(
        "--wheel-radius",
        type=_positive,
        default=None,
        metavar="M",
        help="wheel radius for --max-travel (default: the model's, else 0.17 m)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the start and baselines")
    parser.add_argument("--out", required=True, metavar="SCHEDULE.csv", help="schedule to write")
    parser.add_argument("--report", metavar="DIR", help="write experiment.html/.pdf here")


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.ident.experiment_stage.design_experiment_stage` -> print."""
    from mrba_tune.ident.experiment_stage import design_experiment_stage
    from mrba_tune.progress import Progress

    with Progress("design-experiment") as progress:
        done = design_experiment_stage(
            args.model,
            duration_s=args.duration,
            max_voltage_V=args.max_voltage,
            max_speed=args.max_speed,
            max_travel_m=args.max_travel,
            rate_hz=args.rate,
            criterion=args.criterion,
            hold_s=args.hold,
            margin=args.margin,
            noise=args.noise,
            fixed=args.fix,
            wheel_radius_m=args.wheel_radius,
            seed=args.seed,
            out=args.out,
            report_dir=args.report,
            progress=progress.phase,
        )
    print(done.summary, file=sys.stderr)
    print(f"schedule written to {done.schedule_path}", file=sys.stderr)
    if done.report is not None:
        html, pdf = done.report
        print(f"report written to {html} and {pdf}", file=sys.stderr)
    return 0
