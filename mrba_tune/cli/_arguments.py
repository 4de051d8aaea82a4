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
    """How motion-capture trajectories are read: pelvis joint or markers, length unit,
    heading."""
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
    group.add_argument(
        "--heading",
        choices=("auto", "as-recorded", "repair"),
        default="auto",
        help="a heading that points against the walking direction (walking backwards, or "
        "swapped labels): auto keeps it when the file names left and right unambiguously "
        "(BVH hips agreeing with the feet, C3D/TRC waist markers agreeing with front/back, a "
        "CSV's heading) and turns "
        "it by pi otherwise; as-recorded never turns it; repair always may (default %(default)s)",
    )
    group.add_argument(
        "--time-unit",
        choices=("s", "ms", "us", "ns"),
        default="s",
        help="unit of a trajectory CSV's time column (default %(default)s); a walk whose "
        "sample rate or length is implausible in this unit is refused, naming the unit that "
        "fits (marker files and BVH take their times from their frame rate)",
    )


def trajectory_options(args: argparse.Namespace) -> dict[str, object]:
    """The keyword arguments of ``load_trajectory`` that the flags above set."""
    options: dict[str, object] = {
        "pelvis_joint": args.pelvis_joint,
        "markers": args.pelvis_markers,
        "length_unit_m": args.length_unit,
        "heading": args.heading,
    }
    if args.time_unit != "s":
        options["time_unit"] = args.time_unit
    return options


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
OUTPUT_FLAGS = ("--out", "--report", "--json", "--series")


def output_arguments(parser: argparse.ArgumentParser) -> tuple[tuple[str, str, str], ...]:
    """(dest, kind, flag) of every output flag of a command's parser (see :data:`OUTPUT_FLAGS`)."""
    found = []
    for action in parser._actions:
        flags = [flag for flag in action.option_strings if flag in OUTPUT_FLAGS]
        if flags:
            kind = "folder" if action.metavar == "DIR" else "file"
            found.append((action.dest, kind, flags[0]))
    return tuple(found)


def _input_paths(args: argparse.Namespace, output_dests: set[str]) -> list[str]:
    """Every other string argument that names an existing file or folder: the command's inputs.

    Taken from all arguments rather than a list per command, so a new command or flag is
    covered without registering it; a value that is not a path exists nowhere and drops out.
    """
    import os

    found = []
    for dest, value in vars(args).items():
        if dest.startswith("_") or dest == "command" or dest in output_dests:
            continue
        values = value if isinstance(value, (list, tuple)) else [value]
        for item in values:
            if isinstance(item, str) and item:
                try:
                    if os.path.exists(item):
                        found.append(item)
                except (OSError, ValueError):
                    continue
    return found


def check_output_arguments(args: argparse.Namespace) -> None:
    """Refuse unusable output paths before a command does any work (exit code 3).

    ``args._outputs`` lists the command's output flags and ``args._side_outputs`` (a command
    module's optional ``side_outputs(args)``) the files it writes beside them; a module's
    optional ``replaceable_inputs(args)`` names inputs that an output may replace because the
    user asked for exactly that (``export --format gains --accept-edits`` re-signs a gain file
    in place). All are set by :func:`mrba_tune.cli.build_parser`. Every output is checked by
    :func:`mrba_tune.fileio.check_outputs`: writable, the right kind, and not one of the inputs.
    """
    from mrba_tune.fileio import check_outputs

    outputs: list[tuple[str, str, str]] = []
    dests = set()
    for dest, kind, flag in getattr(args, "_outputs", ()):
        dests.add(dest)
        value = getattr(args, dest, None)
        if isinstance(value, str) and value:
            outputs.append((value, kind, flag))
    inputs = _input_paths(args, dests)
    replaceable = getattr(args, "_replaceable_inputs", None)
    if replaceable is not None:  # an explicit in-place rewrite (export --accept-edits)
        allowed = set(replaceable(args))
        inputs = [path for path in inputs if path not in allowed]
    check_outputs(outputs, inputs)
    side = getattr(args, "_side_outputs", None)
    if side is not None:  # named after the checked outputs, so checked after them
        outputs += [(str(path), kind, label) for path, kind, label in side(args)]
        check_outputs(outputs, inputs)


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
