"""argparse value types and flag groups shared by several commands (a bad value is exit 2)."""

from __future__ import annotations

import argparse


def name_value(text: str) -> tuple[str, str]:
    """argparse type for ``NAME=VALUE`` (a malformed pair is a usage error, exit 2)."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), value.strip()


def name_number(text: str) -> tuple[str, float]:
    """argparse type for ``NAME=NUMBER``."""
    name, value = name_value(text)
    try:
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}={value}: the value is not a number") from None
    return name, number


def positive_int(text: str) -> int:
    """argparse type for an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """``--map NAME=COLUMN`` and ``--counts-per-rev N``: how to read drive logs."""
    parser.add_argument(
        "--map",
        action="append",
        default=[],
        type=name_value,
        metavar="NAME=COLUMN",
        help="read logical column NAME (time, voltage, velocity, position, counts, with _left/"
        "_right suffix for wheels) from COLUMN; repeatable",
    )
    parser.add_argument(
        "--counts-per-rev",
        type=positive_int,
        default=4096,
        metavar="N",
        help="encoder counts per revolution for counts columns (default %(default)s)",
    )


def non_negative_int(text: str) -> int:
    """argparse type for an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def length_unit(text: str) -> float:
    """argparse type for ``--length-unit``: m, cm, mm, in, cmu, or metres per file unit."""
    from mrba_tune.data.trajectories import parse_length_unit

    try:
        return parse_length_unit(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def marker_names(text: str) -> tuple[str, ...]:
    """argparse type for ``--pelvis-markers LA,RA,LP,RP`` (or ``LA,RA,SACRAL``)."""
    names = tuple(name.strip() for name in text.split(","))
    if len(names) not in (3, 4) or not all(names):
        raise argparse.ArgumentTypeError(
            f"expected 4 comma-separated waist markers (left/right anterior, left/right "
            f"posterior) or 3 (left/right anterior, sacral), got {text!r}"
        )
    return names


def add_trajectory_arguments(parser: argparse.ArgumentParser) -> None:
    """How motion-capture trajectories are read: pelvis joint or markers, length unit."""
    group = parser.add_argument_group("reading motion capture")
    group.add_argument(
        "--pelvis-joint",
        metavar="NAME",
        help="BVH pelvis joint (default: the joint whose children are the left and right hips)",
    )
    group.add_argument(
        "--pelvis-markers",
        type=marker_names,
        metavar="LA,RA,LP,RP",
        help="C3D/TRC waist markers (default: Qualisys, Plug-in Gait, OpenSim names and others)",
    )
    group.add_argument(
        "--length-unit",
        type=length_unit,
        metavar="UNIT",
        help="length unit of BVH/C3D/TRC files: m, cm, mm, in, cmu or metres per unit "
        "(default: BVH from the leg length, C3D/TRC as the file declares)",
    )


def trajectory_options(args: argparse.Namespace) -> dict[str, object]:
    """The keyword arguments of ``load_trajectory`` that the flags above set."""
    return {
        "pelvis_joint": args.pelvis_joint,
        "markers": args.pelvis_markers,
        "length_unit_m": args.length_unit,
    }


def add_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """``--topic ROLE=/TOPIC``: read LOG arguments that are ROS 2 bags."""
    parser.add_argument(
        "--topic",
        action="append",
        default=[],
        type=name_value,
        metavar="ROLE=/TOPIC",
        help="for ROS 2 bag logs: voltage=/TOPIC (std_msgs/Float64MultiArray, one entry per "
        "joint) and velocity=/TOPIC or position=/TOPIC (sensor_msgs/JointState); with a bag, "
        "--map left=JOINT --map right=JOINT names the joints (needs: pip install "
        "'mrba-tune[ros]')",
    )


# Flags that name something a command writes; a metavar of DIR marks a folder, else a file.
OUTPUT_FLAGS = ("--out", "--report", "--json")


def output_arguments(parser: argparse.ArgumentParser) -> tuple[tuple[str, str, str], ...]:
    """(dest, kind, flag) of every output flag of a command's parser (see :data:`OUTPUT_FLAGS`)."""
    found = []
    for action in parser._actions:
        flags = [flag for flag in action.option_strings if flag in OUTPUT_FLAGS]
        if flags:
            kind = "folder" if action.metavar == "DIR" else "file"
            found.append((action.dest, kind, flags[0]))
    return tuple(found)


def check_output_arguments(args: argparse.Namespace) -> None:
    """Refuse unusable output paths before a command does any work (exit code 3).

    ``args._outputs`` lists the command's output flags (set by :func:`mrba_tune.cli.build_parser`).
    """
    from mrba_tune.fileio import check_output_path

    for dest, kind, flag in getattr(args, "_outputs", ()):
        value = getattr(args, dest, None)
        if isinstance(value, str) and value:
            check_output_path(value, kind, flag)


def add_time_unit_argument(parser: argparse.ArgumentParser) -> None:
    """``--time-unit s|ms|us|ns``: the unit of the drive logs' time column."""
    parser.add_argument(
        "--time-unit",
        choices=("s", "ms", "us", "ns"),
        default="s",
        help="unit of the drive logs' time column (default %(default)s); a log whose sample "
        "rate is implausible in this unit is refused, naming the unit that fits",
    )


def add_gain_force_arguments(parser: argparse.ArgumentParser) -> None:
    """``--force --reason TEXT``: load a gain file that records no real actuator without
    ``--model`` (the load rule of :func:`mrba_tune.control.gains.load_gains`)."""
    parser.add_argument(
        "--force",
        action="store_true",
        help="load a gain file that records no real drive and wheels (or a mrba-tune/gains/1 or "
        "/2 file) without --model; its safety check then runs on the ideal actuator only",
    )
    parser.add_argument("--reason", metavar="TEXT", help="why --force (shown in the warning)")


def force_reason_error(args: argparse.Namespace, command: str) -> str | None:
    """The usage error of an inconsistent ``--force``/``--reason`` pair, or None."""
    force, reason = getattr(args, "force", False), getattr(args, "reason", None)
    if force and not (reason and reason.strip()):
        return f"{command}: --force needs --reason TEXT"
    if reason and not force:
        return f"{command}: --reason is only used with --force"
    return None
