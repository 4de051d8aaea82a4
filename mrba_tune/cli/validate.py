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

from mrba_tune.cli._arguments import add_bag_arguments, add_log_arguments, positive_int

HELP = "validate a motor model on held-out drive logs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL.yaml", help="motor model file")
    parser.add_argument("logs", nargs="+", metavar="LOG", help="held-out drive logs")
    add_log_arguments(parser)
    add_bag_arguments(parser)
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
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.validation import describe_validation, validate_logs

    model, result = validate_logs(
        args.model,
        args.logs,
        column_map=dict(args.map),
        counts_per_rev=args.counts_per_rev,
        topics=_topics(args.topic),
        battery_voltage_V=args.battery_voltage,
        horizon_samples=args.horizon,
    )
    report = None
    if args.report:
        from mrba_tune.identification_report import validation_report

        report = validation_report(result, model, args.model)
    print(describe_validation(result), file=sys.stderr)
    payload = result.to_dict(include_traces=args.traces)
    if args.out:
        write_json_atomic(args.out, payload)
        print(f"validation written to {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(json.dumps(payload, indent=2, sort_keys=True, allow_nan=False) + "\n")
    if report is not None:
        html, pdf = report.write(args.report, "validation")
        print(f"report written to {html} and {pdf}", file=sys.stderr)
    return 0


def _topics(pairs: list[tuple[str, str]]) -> dict[str, str] | None:
    """The checked ``--topic`` roles, or None without any."""
    from mrba_tune.ros_bag import parse_topics

    return parse_topics(pairs) if pairs else None
