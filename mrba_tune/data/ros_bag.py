"""Drive logs from ROS 2 bags (``ros2 bag record``), read with the pure-Python ``rosbags`` package.

A bag is a directory with ``metadata.yaml`` and one or more ``.db3`` (SQLite) or ``.mcap`` files
(the path of one of those files names its bag too). Two topics make a drive log, named with
``topics`` (``--topic voltage=/wheels/voltage --topic velocity=/wheels/joint_states``, or
``position=`` for angles):

- the motion topic is a ``sensor_msgs/msg/JointState``: one channel per joint name, its
  ``velocity`` [rad/s] (or ``position`` [rad]) entry. Joints named ``left`` and ``right`` (or
  with exactly one ``left``/``right`` word in their name, ``wheel_left_joint``) become those
  channels; one joint is the single ``axis``; any other naming needs ``channel_map``
  (``--map left=JOINT --map right=JOINT``);
- the voltage topic is a ``std_msgs/msg/Float64MultiArray`` with one entry per joint, in the
  order of the JointState's names (or ``std_msgs/msg/Float64`` for a single axis) [V].

Times: the JointState's header stamp when it is set, else the time the bag recorded the message.
A voltage topic without header is on the recorder's clock; when the motion topic uses header
stamps, the voltage times are moved onto that clock by the median recorder-minus-header offset of
the motion messages (said in the warnings). The voltage is held from each message to the next (the
drive applies the last command) and sampled at the motion stamps; motion samples before the first
voltage message, or more than two voltage intervals after the last one, are dropped (said).

The resulting table goes through the same checks as a CSV or Parquet log
(:func:`mrba_tune.data.logs.drive_log_from_frame`): strictly increasing times, steady rate, no gaps,
finite values, at least 50 samples, voltages within the battery limit.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.data.logs import DriveLog
from mrba_tune.errors import LogFormatError, MrbaTuneError

#: Topic roles a bag log takes (``--topic ROLE=/topic``).
TOPIC_ROLES = ("voltage", "velocity", "position")
#: Message types read per role.
MOTION_TYPES = ("sensor_msgs/msg/JointState",)
VOLTAGE_TYPES = ("std_msgs/msg/Float64MultiArray", "std_msgs/msg/Float64")
#: A motion sample later than this many voltage intervals after the last voltage is dropped.
HOLD_LIMIT_INTERVALS = 2.0
INSTALL_HINT = "pip install 'mrba-tune[ros]' (or pip install rosbags)"


def bag_directory(path: str | os.PathLike[str]) -> Path | None:
    """The bag directory ``path`` names (the directory or one of its storage files), else None."""
    target = Path(path)
    if target.is_dir() and (
        (target / "metadata.yaml").is_file()
        or any(target.glob("*.db3"))
        or any(target.glob("*.mcap"))
    ):
        return target
    if target.suffix.lower() in (".db3", ".mcap"):
        return target.parent
    return None


def _import_rosbags() -> Any:
    try:
        from rosbags import highlevel
    except ImportError:
        raise MrbaTuneError(
            f"reading ROS 2 bags needs the rosbags package, which is not installed: {INSTALL_HINT}"
        ) from None
    return highlevel


def parse_topics(
    pairs: Sequence[tuple[str, str]] | Mapping[str, str], where: str = "--topic"
) -> dict[str, str]:
    """Check ``ROLE=/topic`` pairs: a voltage topic and one motion topic (velocity or position)."""
    items = list(pairs.items()) if isinstance(pairs, Mapping) else list(pairs)
    topics: dict[str, str] = {}
    for role, topic in items:
        if role not in TOPIC_ROLES:
            from mrba_tune.errors import closest_match

            raise LogFormatError(
                f"{where}: unknown topic role '{role}'{closest_match(role, TOPIC_ROLES)}; use "
                "voltage=/TOPIC and velocity=/TOPIC (or position=/TOPIC)"
            )
        if role in topics:
            raise LogFormatError(f"{where}: topic role '{role}' given twice")
        topics[role] = topic
    motion = [role for role in ("velocity", "position") if role in topics]
    if "voltage" not in topics or len(motion) != 1:
        raise LogFormatError(
            f"{where}: a bag log needs --topic voltage=/TOPIC and one of --topic "
            f"velocity=/TOPIC or --topic position=/TOPIC; got {sorted(topics) or 'none'}"
        )
    return topics


def _stamp_ns(message: Any) -> int:
    header = getattr(message, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return 0
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _channels_of(
    where: Path, joints: Sequence[str], channel_map: Mapping[str, str]
) -> list[tuple[str, int]]:
    """(channel, index in the JointState) for every channel, from the joint names."""
    if channel_map:
        unknown = [name for name in channel_map if name not in ("left", "right", "axis")]
        if unknown:
            raise LogFormatError(
                f"{where}: --map {unknown[0]}=...: for a bag, --map names a channel (left, "
                f"right or axis) and the JointState joint that gives it; joints are {list(joints)}"
            )
        missing = [joint for joint in channel_map.values() if joint not in joints]
        if missing:
            raise LogFormatError(
                f"{where}: joint '{missing[0]}' (from --map) is not in the JointState; joints "
                f"are {list(joints)}"
            )
        if "axis" in channel_map and len(channel_map) > 1:
            raise LogFormatError(f"{where}: --map axis=... cannot go with left/right")
        return [(name, list(joints).index(joint)) for name, joint in channel_map.items()]
    if set(joints) >= {"left", "right"}:
        return [("left", list(joints).index("left")), ("right", list(joints).index("right"))]
    sides: dict[str, list[int]] = {"left": [], "right": []}
    for index, joint in enumerate(joints):
        words = set(re.findall(r"[a-z]+", joint.lower()))
        for side in sides:
            if side in words:
                sides[side].append(index)
    if len(sides["left"]) == 1 and len(sides["right"]) == 1:
        return [("left", sides["left"][0]), ("right", sides["right"][0])]
    if len(joints) == 1:
        return [("axis", 0)]
    raise LogFormatError(
        f"{where}: cannot tell the left and right wheel from the joint names {list(joints)}; "
        "name them: --map left=JOINT --map right=JOINT (or --map axis=JOINT)"
    )


def read_bag_frame(
    path: str | os.PathLike[str],
    topics: Mapping[str, str],
    channel_map: Mapping[str, str] | None = None,
) -> tuple[Any, list[str]]:
    """The drive-log table of a bag (a pandas DataFrame) and what the reader decided.

    Columns as in a CSV log: ``time`` [s from the first sample], ``voltage_<ch>`` and
    ``velocity_<ch>`` (or ``position_<ch>``), without suffix for a single axis.

    Raises
    ------
    LogFormatError
        Not a bag, an unreadable bag, a missing topic, a topic of the wrong type, joint names
        that do not give the channels, or a voltage message of the wrong length.
    MrbaTuneError
        The ``rosbags`` package is not installed (the message says how to install it).
    """
    import pandas as pd

    highlevel = _import_rosbags()
    from rosbags.typesys import Stores, get_typestore

    bag = bag_directory(path)
    if bag is None:
        raise LogFormatError(
            f"{path}: not a ROS 2 bag (a directory with metadata.yaml and .db3 or .mcap files)"
        )
    topics = parse_topics(topics, f"{bag}: --topic")
    motion_role = "velocity" if "velocity" in topics else "position"
    notes: list[str] = []
    try:
        reader_context = highlevel.AnyReader(
            [bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)
        )
        with reader_context as reader:
            found = {c.topic: c for c in reader.connections}
            for role in ("voltage", motion_role):
                topic = topics[role]
                if topic not in found:
                    raise LogFormatError(
                        f"{bag}: topic '{topic}' ({role}) is not in the bag; topics are "
                        f"{sorted(found)}"
                    )
                wanted = VOLTAGE_TYPES if role == "voltage" else MOTION_TYPES
                if found[topic].msgtype not in wanted:
                    raise LogFormatError(
                        f"{bag}: topic '{topic}' is {found[topic].msgtype}; the {role} topic "
                        f"must be {' or '.join(wanted)}"
                    )
            motion = _messages(reader, found[topics[motion_role]])
            voltage = _messages(reader, found[topics["voltage"]])
    except LogFormatError:
        raise
    except Exception as error:  # rosbags raises its own reader errors on damaged bags
        raise LogFormatError(
            f"{bag}: cannot read the bag ({type(error).__name__}: {error})"
        ) from None
    if not motion or not voltage:
        empty = topics[motion_role] if not motion else topics["voltage"]
        raise LogFormatError(f"{bag}: topic '{empty}' has no messages")

    joints = list(motion[0][1].name)
    channels = _channels_of(bag, joints, dict(channel_map or {}))
    motion_ns, motion_values = [], []
    for k, (recorded_ns, message) in enumerate(motion):
        if list(message.name) != joints:
            raise LogFormatError(
                f"{bag}: JointState message {k + 1} names joints {list(message.name)}, the "
                f"first named {joints}; record one set of joints"
            )
        values = np.asarray(getattr(message, motion_role), dtype=float)
        if values.size != len(joints):
            raise LogFormatError(
                f"{bag}: JointState message {k + 1} has {values.size} {motion_role} values for "
                f"{len(joints)} joints; the drive must publish {motion_role}"
            )
        motion_ns.append((recorded_ns, _stamp_ns(message)))
        motion_values.append(values)
    recorded = np.array([r for r, _ in motion_ns], dtype=np.int64)
    header = np.array([h for _, h in motion_ns], dtype=np.int64)
    use_header = bool(np.all(header > 0))
    stamps = header if use_header else recorded
    notes.append(
        f"{bag}: motion times from the JointState header stamps"
        if use_header
        else f"{bag}: motion times are the bag's record times (JointState header stamps unset)"
    )
    voltage_ns = np.array([r for r, _ in voltage], dtype=np.int64)
    if use_header:
        offset = int(np.median(recorded - header))
        voltage_ns = voltage_ns - offset
        notes.append(
            f"{bag}: voltage messages have no header; their record times were moved onto the "
            f"header clock by the median record delay of the joint states ({offset / 1e6:.3f} ms)"
        )
    volts = np.array([_voltage_values(bag, m, k, len(joints)) for k, (_, m) in enumerate(voltage)])
    order = np.argsort(voltage_ns, kind="stable")
    voltage_ns, volts = voltage_ns[order], volts[order]
    order = np.argsort(stamps, kind="stable")
    stamps, values = stamps[order], np.array(motion_values)[order]

    held = _hold(voltage_ns, stamps)
    interval = float(np.median(np.diff(voltage_ns))) if voltage_ns.size > 1 else 0.0
    late = stamps > voltage_ns[-1] + HOLD_LIMIT_INTERVALS * interval
    keep = (held >= 0) & ~late
    early, after = int(np.sum(held < 0)), int(np.sum(late & (held >= 0)))
    if early or after:
        notes.append(
            f"{bag}: dropped {early} motion sample(s) before the first voltage message and "
            f"{after} more than {HOLD_LIMIT_INTERVALS:g} voltage intervals after the last one"
        )
    if not keep.any():
        raise LogFormatError(
            f"{bag}: no motion sample lies within the voltage messages' time span; check that "
            "the topics were recorded together"
        )
    notes.append(
        f"{bag}: voltage ({voltage_ns.size} messages) held between its messages and sampled at "
        f"the {int(keep.sum())} motion stamps"
    )
    stamps, values, held = stamps[keep], values[keep], held[keep]
    table: dict[str, NDArray[np.float64]] = {"time": (stamps - stamps[0]) / 1e9}
    for channel, index in channels:
        suffix = "" if channel == "axis" else f"_{channel}"
        table[f"voltage{suffix}"] = volts[held, index]
    for channel, index in channels:
        suffix = "" if channel == "axis" else f"_{channel}"
        table[f"{motion_role}{suffix}"] = values[:, index]
    mapped = ", ".join(f"{c}={joints[i]}" for c, i in channels)
    notes.append(f"{bag}: channels from joints {mapped}")
    return pd.DataFrame(table), notes


def _messages(reader: Any, connection: Any) -> list[tuple[int, Any]]:
    return [
        (int(timestamp), reader.deserialize(raw, connection.msgtype))
        for _, timestamp, raw in reader.messages(connections=[connection])
    ]


def _voltage_values(bag: Path, message: Any, index: int, joints: int) -> NDArray[np.float64]:
    data = np.atleast_1d(np.asarray(message.data, dtype=float))
    if data.size != joints:
        raise LogFormatError(
            f"{bag}: voltage message {index + 1} has {data.size} value(s) for {joints} joint(s); "
            "publish one voltage per joint, in the JointState's order"
        )
    return data


def _hold(event_ns: NDArray[np.int64], at_ns: NDArray[np.int64]) -> NDArray[np.intp]:
    """Index of the last event at or before each time (-1 before the first): zero-order hold."""
    return np.searchsorted(event_ns, at_ns, side="right") - 1


def read_bag_log(
    path: str | os.PathLike[str],
    topics: Mapping[str, str],
    channel_map: Mapping[str, str] | None = None,
    battery_voltage_V: float = 24.0,
) -> DriveLog:
    """Read a drive log from a ROS 2 bag and check it like a CSV log (module docstring)."""
    from mrba_tune.data.logs import drive_log_from_frame

    frame, notes = read_bag_frame(path, topics, channel_map)
    bag = bag_directory(path) or Path(path)
    return drive_log_from_frame(
        frame, bag, battery_voltage_V=battery_voltage_V, warnings=tuple(notes)
    )


def read_drive_sources(
    paths: Sequence[str | os.PathLike[str] | DriveLog],
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = 4096,
    battery_voltage_V: float = 24.0,
    topics: Mapping[str, str] | None = None,
    time_unit: str = "s",
) -> list[DriveLog]:
    """Read drive logs that are files (CSV, Parquet) or ROS 2 bags; one set of channels.

    ``topics`` is needed for bags (and refused without one); for a bag, ``column_map`` maps
    channels to joint names (``{"left": "wheel_left_joint"}``). ``time_unit`` is the unit of a
    file's time column. Items that are already :class:`DriveLog` objects are taken as they are.
    """
    from mrba_tune.data.logs import read_drive_log

    if not paths:
        raise LogFormatError("no drive log given; pass at least one LOG file or bag")
    logs = []
    for path in paths:
        if isinstance(path, DriveLog):
            logs.append(path)
        elif bag_directory(path) is not None:
            if not topics:
                raise LogFormatError(
                    f"{path}: a ROS 2 bag; name its topics: --topic voltage=/TOPIC --topic "
                    "velocity=/TOPIC (or position=/TOPIC)"
                )
            logs.append(read_bag_log(path, topics, column_map, battery_voltage_V))
        else:
            if topics:
                raise LogFormatError(
                    f"{path}: --topic is for ROS 2 bags; this is not one (a directory with "
                    "metadata.yaml and .db3 or .mcap files)"
                )
            logs.append(
                read_drive_log(path, column_map, counts_per_rev, battery_voltage_V, time_unit)
            )
    first = logs[0]
    for log in logs[1:]:
        if log.channel_names != first.channel_names:
            raise LogFormatError(
                f"{log.path}: channels {list(log.channel_names)} differ from "
                f"{list(first.channel_names)} in {first.path}; fit logs of the same drive together"
            )
    return logs
