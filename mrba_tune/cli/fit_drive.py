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
    from pathlib import Path

    import pandas as pd

    from mrba_tune.errors import BadInputError
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.plant.drive import fit_speed_step

    path = Path(args.log)
    if not path.is_file():
        raise BadInputError(f"{path}: file not found")
    try:
        frame = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except (ValueError, OSError) as error:
        raise BadInputError(f"{path}: cannot read ({error})") from None
    missing = [c for c in ("time", "reference", "velocity") if c not in frame.columns]
    if missing:
        raise BadInputError(
            f"{path}: column(s) {missing} missing; found {sorted(map(str, frame.columns))}"
        )
    try:
        fit = fit_speed_step(
            frame["time"].to_numpy(float),
            frame["reference"].to_numpy(float),
            frame["velocity"].to_numpy(float),
            order=args.order,
        )
    except BadInputError as error:
        raise BadInputError(f"{path}: {error}") from None
    if fit.damping is None:
        shape = f"bandwidth {fit.bandwidth_rad_s:.2f} rad/s (1 / time constant)"
        advice = f"robot.drive.bandwidth_rad_s: {fit.bandwidth_rad_s:.4g}"
    else:
        shape = f"natural frequency {fit.bandwidth_rad_s:.2f} rad/s, damping {fit.damping:.3f}"
        advice = (
            "a second-order loop; robot.drive models a first-order closed speed loop, so fit "
            "with --order 1 for its bandwidth_rad_s"
        )
    print(
        f"{path.name}: order {fit.order}, {shape}, delay {1000 * fit.delay_s:.2f} ms, gain "
        f"{fit.gain:.4f}, fit {fit.fit_percent:.1f} %; {advice}",
        file=sys.stderr,
    )
    if args.json:
        write_json_atomic(args.json, {"schema": "mrba-tune/drive-fit/1", **fit.to_dict()})
    else:
        sys.stdout.write(json.dumps(fit.to_dict()) + "\n")
    return 0
