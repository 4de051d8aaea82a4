"""Identify a wheel-motor model from drive logs (output-error least squares).

Each LOG is one experiment (CSV or Parquet, columns as in the drive-log format); the parameters are
shared, the initial state is estimated per log. From voltage and speed alone only ratios are
identifiable: fix one parameter (e.g. --fix input_gain=1.42) for physical units. Without such a
fix the first-order structures fix input_gain = 1 N m/V (a voltage-normalised model) and say so;
the coupled structure needs --fix base_mass=KG and one torque scale (e.g. --fix input_gain=...).

Structures (--model): first-order (default), first-order-dead-zone, coupled.
--axis linear reads the logs as a linear axis: position [m], velocity [m/s]; the parameters are
then in kg, N/V, N s/m, N, N (the same equation with force for torque and mass for inertia).
--fix NAME=VALUE fixes a parameter on every channel, --fix left.NAME=VALUE on one channel.
Without --out the model file is printed on stdout.
"""

from __future__ import annotations

import argparse
import sys

from mrba_tune.cli._arguments import (
    add_bag_arguments,
    add_log_arguments,
    add_time_unit_argument,
    name_number,
    positive_int,
)

HELP = "identify a wheel-motor model from drive logs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG", help="drive logs (.csv or .parquet)")
    parser.add_argument(
        "--model",
        default="first-order",
        metavar="NAME",
        help="model structure: first-order (default), first-order-dead-zone, coupled",
    )
    parser.add_argument(
        "--fix",
        action="append",
        default=[],
        type=name_number,
        metavar="NAME=VALUE",
        help="fix a parameter (SI units); NAME or CHANNEL.NAME; repeatable",
    )
    parser.add_argument(
        "--axis",
        choices=("rotary", "linear"),
        default=None,
        help="rotary wheels (rad, rad/s; kg m^2, N m/V, N m s/rad, N m, N m) or a linear axis "
        "(m, m/s; kg, N/V, N s/m, N, N); written into the model file. Default: linear when a "
        "--map motion column declares metres (x_m, speed_m_s, 'v [m/s]'), else rotary",
    )
    add_log_arguments(parser)
    add_bag_arguments(parser)
    add_time_unit_argument(parser)
    parser.add_argument("--out", metavar="MODEL.yaml", help="model file to write")
    parser.add_argument("--report", metavar="DIR", help="write identification.html/.pdf here")
    parser.add_argument(
        "--loss",
        default="linear",
        choices=("linear", "soft_l1", "huber"),
        help="least-squares loss (default %(default)s; soft_l1 and huber are robust)",
    )
    parser.add_argument(
        "--starts", type=positive_int, default=3, help="number of starts (default %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random starts")
    parser.add_argument(
        "--wheel-radius",
        type=float,
        default=None,
        metavar="M",
        help="wheel radius for --model coupled (default: the robot configuration's, 0.17 m)",
    )
    parser.add_argument(
        "--track-width",
        type=float,
        default=None,
        metavar="M",
        help="track width for --model coupled (default: the robot configuration's, 0.56 m)",
    )
    parser.add_argument(
        "--battery-voltage",
        type=float,
        default=24.0,
        metavar="V",
        help="voltages beyond this are flagged (default %(default)s V)",
    )


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.ident.stage.identify_stage` -> print what it wrote."""
    from mrba_tune.fileio import dump_yaml
    from mrba_tune.ident.stage import identify_stage
    from mrba_tune.progress import Progress

    # A line per fit start (each least-squares run takes seconds), on a terminal or off one;
    # the first comes after the checks, so a refused input still gets a one-line error.
    with Progress("identify") as progress:
        done = identify_stage(
            args.logs,
            structure=args.model,
            fixes=dict(args.fix),
            column_map=dict(args.map),
            counts_per_rev=args.counts_per_rev,
            battery_voltage_V=args.battery_voltage,
            topics=args.topic,
            time_unit=args.time_unit,
            loss=args.loss,
            starts=args.starts,
            seed=args.seed,
            wheel_radius_m=args.wheel_radius,
            track_width_m=args.track_width,
            axis=args.axis,
            out=args.out,
            report_dir=args.report,
            progress=progress.phase,
        )
    print(done.summary, file=sys.stderr)
    if done.model_path is not None:
        print(f"model written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(dump_yaml(done.model.to_dict()))
    if done.report is not None:
        html, pdf = done.report
        print(f"report written to {html} and {pdf}", file=sys.stderr)
    return 0
