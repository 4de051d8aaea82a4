"""Export a gain file for the robot: a ROS 2 parameter file, or a re-signed gain file.

    mrba-tune export GAINS.yaml --format ros2 [--node NAME] [--layout nested|flat] --out FILE
    mrba-tune export GAINS.yaml --format gains [--accept-edits] --out GAINS.yaml

The gain file is validated (schema, keys, types, ranges, speed limits under the hard ceilings,
no duplicated keys, checksum), then its safety check is recomputed from its gains and the
actuator it records (computation delay, drive, wheels), with a margin floor the file cannot
lower: a file whose safety claims (spectral radius, largest stable delay, passed) differ from
the recomputation is refused with exit code 3, one that claims to pass but fails with exit
code 4. The exported actuator (the recorded one, or --model / --drive-bandwidth /
--delay-samples) must pass the check too; gains that fail are refused with exit code 4 unless
--force is given with --reason TEXT, which is recorded in the output. Every real-valued ROS 2
parameter is written as a double (50.0, never 50).

No downgrade is trusted: a gain file that records no real drive and wheels (actuator.drive or
actuator.wheels null, an ideal drive), and any mrba-tune/gains/1 or /2 file, is exported only
with --model MODEL.yaml (the robot's wheels; the check then runs on them, and a recorded
actuator must match them) or with --force --reason TEXT; otherwise exit code 3 naming what is
missing. The set-point must lie in the recorded arm's workspace; delays, rates and limits are
held to their documented maxima and ceilings (exit code 3, one line naming the field).

--format gains writes the gain file again (a mrba-tune/gains/1 or /2 file as
mrba-tune/gains/3, recording the --model actuator); with --accept-edits it re-signs a
hand-edited gain file: every check runs again and a new checksum is written; use it only for
an edit you intend.
"""

from __future__ import annotations

import argparse
import sys

from mrba_tune.cli import usage_error
from mrba_tune.cli._arguments import non_negative_int

HELP = "export a gain file as a ROS 2 parameter file (or re-sign a gain file)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "gains", metavar="GAINS.yaml", help="gain file (mrba-tune/gains/3, or /2, /1)"
    )
    parser.add_argument("--format", required=True, choices=("ros2", "gains"), help="output format")
    parser.add_argument("--out", required=True, metavar="FILE", help="file to write")
    parser.add_argument(
        "--node",
        default="mrba_user_following",
        metavar="NAME",
        help="ROS 2 node name (default %(default)s)",
    )
    parser.add_argument(
        "--layout",
        default="nested",
        choices=("nested", "flat"),
        help="ROS 2 parameter names nested or dotted (default %(default)s)",
    )
    parser.add_argument(
        "--model",
        metavar="MODEL.yaml",
        help="the robot's motor model: check and export with its wheels (drive: the file's "
        "speed loop, else the default preset); needed for a file that records no actuator",
    )
    parser.add_argument(
        "--drive-bandwidth",
        type=float,
        metavar="RAD_S",
        help="drive speed-loop bandwidth to check and export [rad/s] (default: the file's)",
    )
    parser.add_argument(
        "--delay-samples",
        type=non_negative_int,
        metavar="N",
        help="computation delay to check [samples] (default: the gain file's)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="write gains that fail the safety check, or load a file that records no actuator "
        "without --model",
    )
    parser.add_argument("--reason", metavar="TEXT", help="why --force (recorded in the output)")
    parser.add_argument(
        "--accept-edits",
        action="store_true",
        help="re-sign a hand-edited gain file (with --format gains)",
    )


def replaceable_inputs(args: argparse.Namespace) -> list[str]:
    """``--format gains --accept-edits`` may re-sign the gain file in place (its own edit)."""
    return [args.gains] if args.format == "gains" and args.accept_edits else []


def run(args: argparse.Namespace) -> int:
    from mrba_tune.export.ros2 import export_gains

    if args.force and not (args.reason and args.reason.strip()):
        return usage_error("export: --force needs --reason TEXT (it is recorded in the file)")
    if args.reason and not args.force:
        return usage_error("export: --reason is only used with --force")
    if args.accept_edits and args.format != "gains":
        return usage_error("export: --accept-edits works with --format gains only")
    result = export_gains(
        args.gains,
        args.out,
        args.format,
        node_name=args.node,
        layout=args.layout,
        force=args.force,
        reason=args.reason,
        model_path=args.model,
        drive_bandwidth_rad_s=args.drive_bandwidth,
        delay_samples=args.delay_samples,
        accept_edits=args.accept_edits,
    )
    for message in result.warnings:
        print(f"mrba-tune export: {message}", file=sys.stderr)
    if result.forced:
        print(
            f"mrba-tune export: WARNING: unsafe gains written with --force: "
            f"{result.safety_summary}",
            file=sys.stderr,
        )
    print(f"wrote {result.out_path} ({result.format}; safety check: {result.safety_summary})")
    return 0
