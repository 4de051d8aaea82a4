"""Fit the motor driver's closed speed loop from a logged speed step (for robot.drive).

The log (CSV or Parquet) has columns `time` [s], `reference` [rad/s] (the wheel-speed reference,
holding exactly one step) and `velocity` [rad/s] (the measured wheel speed). The response is
fitted as a first-order lag (bandwidth, delay, gain) or, with --order 2, a second-order one
(natural frequency, damping, delay, gain). Use the bandwidth in a settings file as
`robot: {drive: {preset: default, bandwidth_rad_s: ...}}`.
"""

from __future__ import annotations

import argparse
import json
import sys

HELP = "fit the drive's closed speed-loop bandwidth from a logged speed step"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="STEP_LOG", help="CSV or Parquet: time, reference, velocity")
    parser.add_argument("--order", type=int, choices=(1, 2), default=1, help="1 (default) or 2")
    parser.add_argument("--json", metavar="OUT.json", help="write the fit as JSON")


def run(args: argparse.Namespace) -> int:
    """Parse -> :func:`mrba_tune.plant.stage.fit_drive_stage` -> print the fit."""
    from mrba_tune.plant.stage import fit_drive_stage

    done = fit_drive_stage(args.log, order=args.order, json_path=args.json)
    print(done.summary, file=sys.stderr)
    if done.json_path is None:
        sys.stdout.write(json.dumps(done.payload) + "\n")
    return 0
