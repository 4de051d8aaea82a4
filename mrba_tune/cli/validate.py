"""Validate a motor model on held-out drive logs.

For each log and channel: fit % of the wheel speed for the free-run simulation (initial state
estimated by least squares) and for the k-step-ahead prediction (restarted from the measured
speed k samples earlier), and the residual whiteness and residual-voltage cross-correlation
tests (lags up to 25, 99% band) with pass/fail. Without --out the JSON goes to stdout.
Exit code 0 even when a residual test fails: the verdict is in the JSON ("passed").
"""

from __future__ import annotations

import argparse
import json
import sys

from mrba_tune.cli._arguments import (
    add_bag_arguments,
    add_log_arguments,
    add_time_unit_argument,
    positive_int,
)

HELP = "validate a motor model on held-out drive logs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL.yaml", help="motor model file")
    parser.add_argument("logs", nargs="+", metavar="LOG", help="held-out drive logs")
    add_log_arguments(parser)
    add_bag_arguments(parser)
    add_time_unit_argument(parser)
    parser.add_argument(
        "--horizon",
        type=positive_int,
        default=20,
        metavar="K",
        help="k-step prediction horizon in samples (default %(default)s)",
    )
    parser.add_argument("--out", metavar="VALIDATION.json", help="validation file to write")
    parser.add_argument("--report", metavar="DIR", help="write validation.html/.pdf here")
    parser.add_argument(
        "--traces",
        action="store_true",
        help="keep the time series (voltage, measured and estimated speed, residual) in the "
        "JSON, so 'mrba-tune report' and the study report can draw Fig. 4 and the residuals",
    )
    parser.add_argument(
        "--battery-voltage",
        type=float,
        default=24.0,
        metavar="V",
        help="voltages beyond this are flagged (default %(default)s V)",
    )


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.ident.stage.validate_stage` -> print what it wrote."""
    from mrba_tune.ident.stage import validate_stage

    done = validate_stage(
        args.model,
        args.logs,
        column_map=dict(args.map),
        counts_per_rev=args.counts_per_rev,
        battery_voltage_V=args.battery_voltage,
        topics=args.topic,
        time_unit=args.time_unit,
        horizon_samples=args.horizon,
        traces=args.traces,
        out=args.out,
        report_dir=args.report,
    )
    print(done.summary, file=sys.stderr)
    if done.out_path is not None:
        print(f"validation written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(json.dumps(done.payload, indent=2, sort_keys=True, allow_nan=False) + "\n")
    if done.report is not None:
        html, pdf = done.report
        print(f"report written to {html} and {pdf}", file=sys.stderr)
    return 0
