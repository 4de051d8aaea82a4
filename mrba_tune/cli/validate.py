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
from typing import Any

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
    from mrba_tune.data.ros_bag import read_drive_sources
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.ident.validation import describe_validation, validate_logs

    logs = read_drive_sources(
        args.logs,
        dict(args.map),
        args.counts_per_rev,
        args.battery_voltage,
        _topics(args.topic),
        args.time_unit,
    )
    check_sample_rates(MotorModel.load(args.model).sample_rate_hz, args.model, logs)
    model, result = validate_logs(
        args.model,
        logs,
        column_map=dict(args.map),
        counts_per_rev=args.counts_per_rev,
        battery_voltage_V=args.battery_voltage,
        horizon_samples=args.horizon,
    )
    report = None
    if args.report:
        from mrba_tune.report.identification import validation_report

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
    from mrba_tune.data.ros_bag import parse_topics

    return parse_topics(pairs) if pairs else None


# A log sampled at another rate than the model's is refused: the k-step horizon, the residual
# tests and the fit figures all assume the model's sample time.
RATE_TOLERANCE = 0.02


def check_sample_rates(model_rate_hz: float, model_path: str, logs: list[Any]) -> None:
    """Refuse (exit 3) a log whose median sample rate differs from the model's by > 2 %."""
    from mrba_tune.errors import LogFormatError

    for log in logs:
        rate = log.sample_rate_hz
        if abs(rate - model_rate_hz) > RATE_TOLERANCE * model_rate_hz:
            raise LogFormatError(
                f"{log.path}: sampled at {rate:.6g} Hz, but the model {model_path} was "
                f"identified at {model_rate_hz:.6g} Hz; validate on logs at the model's rate "
                "(if the time column is in another unit, declare it with --time-unit)"
            )
