"""Drive logs from ROS 2 bags that the tests write with rosbags' own writer (SQLite and MCAP)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

# rosbags is the 'ros' extra; the dev extra (make test) installs it, so this never skips.
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from mrba_tune.cli import main
from mrba_tune.data.ros_bag import read_bag_frame, read_bag_log
from mrba_tune.errors import LogFormatError, MrbaTuneError
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.ident.synthetic import make_log, reference_model

TYPES = get_typestore(Stores.ROS2_HUMBLE)
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT_ARRAY = "std_msgs/msg/Float64MultiArray"
TOPICS = {"voltage": "/wheels/voltage", "velocity": "/wheels/joint_states"}


def _joint_state(stamp_ns: int, names, velocity, position=None):
    t = TYPES.types
    header = t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        ),
        frame_id="base_link",
    )
    velocity = np.asarray(velocity, dtype=float)
    position = np.zeros_like(velocity) if position is None else np.asarray(position, float)
    return t[JOINT_STATE](
        header=header,
        name=list(names),
        position=position,
        velocity=velocity,
        effort=np.zeros(0),
    )


def _voltage(values):
    t = TYPES.types
    layout = t["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return t[FLOAT_ARRAY](layout=layout, data=np.asarray(values, dtype=float))


def write_bag(
    path: Path,
    joint_stamps_ns,
    joint_values,
    voltage_record_ns,
    voltages,
    names=("left", "right"),
    latency_ns: int = 3_000_000,
    header: bool = True,
    storage: str = "sqlite3",
    motion: str = "velocity",
) -> Path:
    """A bag: joint states stamped at ``joint_stamps_ns``, recorded ``latency_ns`` later; the
    voltage (no header) recorded at ``voltage_record_ns``."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        joints = writer.add_connection(TOPICS["velocity"], JOINT_STATE, typestore=TYPES)
        volts = writer.add_connection(TOPICS["voltage"], FLOAT_ARRAY, typestore=TYPES)
        events = []
        for stamp, values in zip(joint_stamps_ns, joint_values, strict=True):
            kwargs = {"velocity": values} if motion == "velocity" else {"velocity": 0 * values}
            if motion == "position":
                kwargs["position"] = values
            message = _joint_state(int(stamp) if header else 0, names, **kwargs)
            events.append((int(stamp) + latency_ns, joints, message, JOINT_STATE))
        for stamp, values in zip(voltage_record_ns, voltages, strict=True):
            events.append((int(stamp), volts, _voltage(values), FLOAT_ARRAY))
        for stamp, connection, message, kind in sorted(events, key=lambda e: e[0]):
            writer.write(connection, stamp, TYPES.serialize_cdr(message, kind))
    return path


def _grid(count: int, step_ns: int, start_ns: int = 1_700_000_000_000_000_000):
    return start_ns + step_ns * np.arange(count, dtype=np.int64)


def test_voltage_is_held_and_sampled_at_the_joint_state_stamps(tmp_path: Path) -> None:
    """Commands at 50 Hz, joint states at 200 Hz: the frame is the hand-made zero-order hold."""
    latency = 3_000_000
    joint_ns = _grid(200, 5_000_000)  # 200 Hz from t0
    command_true_ns = _grid(51, 20_000_000)  # 50 Hz from t0
    commands = np.column_stack([np.arange(51) * 0.1, -np.arange(51) * 0.2])
    speeds = np.column_stack([np.sin(np.arange(200) / 10), np.cos(np.arange(200) / 10)])
    bag = write_bag(
        tmp_path / "bag", joint_ns, speeds, command_true_ns + latency, commands, latency_ns=latency
    )
    frame, notes = read_bag_frame(bag, TOPICS)
    np.testing.assert_allclose(frame["time"], np.arange(200) * 0.005, atol=1e-12)
    # Sample j at 5 j ms holds command floor(5 j / 20) (the last one at or before it).
    expected = commands[np.arange(200) * 5 // 20]
    np.testing.assert_array_equal(frame["voltage_left"], expected[:, 0])
    np.testing.assert_array_equal(frame["voltage_right"], expected[:, 1])
    np.testing.assert_array_equal(frame["velocity_left"], speeds[:, 0])
    np.testing.assert_array_equal(frame["velocity_right"], speeds[:, 1])
    assert any("held between its messages and sampled at the 200 motion stamps" in n for n in notes)
    assert any("median record delay of the joint states (3.000 ms)" in n for n in notes)
    log = read_bag_log(bag, TOPICS)
    assert log.channel_names == ("left", "right") and log.samples == 200
    assert log.sample_rate_hz == pytest.approx(200.0)
    assert any("held between its messages" in w for w in log.warnings)


def test_without_header_stamps_the_bag_times_are_used_and_early_samples_dropped(
    tmp_path: Path,
) -> None:
    joint_ns = _grid(120, 10_000_000)
    # The first command is recorded 0.25 s after the first joint state's record time.
    command_ns = joint_ns[0] + 3_000_000 + 250_000_000 + _grid(40, 25_000_000, 0)
    bag = write_bag(
        tmp_path / "bag",
        joint_ns,
        np.ones((120, 1)),
        command_ns,
        np.full((40, 1), 2.0),
        names=("carriage",),
        header=False,
    )
    frame, notes = read_bag_frame(bag, TOPICS)
    assert list(frame.columns) == ["time", "voltage", "velocity"]
    assert any("record times (JointState header stamps unset)" in n for n in notes)
    # Joint states recorded at 3 + 10 j ms; the first command at 253 ms: j >= 25 are kept.
    assert any("dropped 25 motion sample(s) before the first voltage" in n for n in notes)
    assert len(frame) == 95


def test_joint_names_give_the_channels_or_need_a_map(tmp_path: Path) -> None:
    joint_ns = _grid(60, 5_000_000)
    speeds = np.column_stack([np.full(60, 1.0), np.full(60, 2.0)])
    volts = np.column_stack([np.full(60, 10.0), np.full(60, 20.0)])
    named = write_bag(
        tmp_path / "named", joint_ns, speeds, joint_ns, volts, names=("wheel_left_joint", "rw")
    )
    with pytest.raises(LogFormatError, match=r"cannot tell the left and right.*--map left=JOINT"):
        read_bag_frame(named, TOPICS)
    # Mapped the other way round: channels follow the map, voltages follow the joint order.
    frame, _ = read_bag_frame(named, TOPICS, {"left": "rw", "right": "wheel_left_joint"})
    assert frame["velocity_left"].iloc[0] == 2.0 and frame["voltage_left"].iloc[0] == 20.0
    assert frame["velocity_right"].iloc[0] == 1.0 and frame["voltage_right"].iloc[0] == 10.0
    wheels = write_bag(
        tmp_path / "wheels",
        joint_ns,
        speeds,
        joint_ns,
        volts,
        names=("wheel_right_joint", "wheel_left_joint"),
    )
    frame, _ = read_bag_frame(wheels, TOPICS)
    assert frame["velocity_left"].iloc[0] == 2.0 and frame["voltage_right"].iloc[0] == 10.0
    with pytest.raises(LogFormatError, match="joint 'nope' .* is not in the JointState"):
        read_bag_frame(wheels, TOPICS, {"left": "nope", "right": "wheel_left_joint"})


def test_bad_bags_are_refused_naming_the_bag(tmp_path: Path) -> None:
    joint_ns = _grid(80, 5_000_000)
    speeds = np.ones((80, 2))
    bag = write_bag(tmp_path / "bag", joint_ns, speeds, joint_ns, np.ones((80, 2)))
    with pytest.raises(LogFormatError, match=r"bag: topic '/other' \(velocity\) is not in the bag"):
        read_bag_frame(bag, {"voltage": TOPICS["voltage"], "velocity": "/other"})
    with pytest.raises(LogFormatError, match="must be sensor_msgs/msg/JointState"):
        read_bag_frame(bag, {"voltage": TOPICS["voltage"], "velocity": TOPICS["voltage"]})
    with pytest.raises(LogFormatError, match="needs --topic voltage=/TOPIC and one of"):
        read_bag_frame(bag, {"velocity": TOPICS["velocity"]})
    short = write_bag(tmp_path / "short", joint_ns, speeds, joint_ns, np.ones((80, 1)))
    with pytest.raises(LogFormatError, match=r"voltage message 1 has 1 value\(s\) for 2 joint"):
        read_bag_frame(short, TOPICS)
    # The same load checks as a CSV log: a repeated stamp is refused, naming the bag.
    repeated = joint_ns.copy()
    repeated[40] = repeated[39]
    twice = write_bag(tmp_path / "twice", repeated, speeds, joint_ns, np.ones((80, 2)))
    with pytest.raises(LogFormatError, match=r"twice: time is repeated at row 41"):
        read_bag_log(twice, TOPICS)
    few = write_bag(tmp_path / "few", joint_ns[:30], speeds[:30], joint_ns, np.ones((80, 2)))
    with pytest.raises(LogFormatError, match=r"few: 30 sample rows; at least 50"):
        read_bag_log(few, TOPICS)


def test_missing_rosbags_says_how_to_install_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    joint_ns = _grid(60, 5_000_000)
    bag = write_bag(tmp_path / "bag", joint_ns, np.ones((60, 2)), joint_ns, np.ones((60, 2)))
    monkeypatch.setitem(sys.modules, "rosbags", None)  # import rosbags now raises ImportError
    with pytest.raises(MrbaTuneError, match=r"pip install 'mrba-tune\[ros\]'"):
        read_bag_frame(bag, TOPICS)


def _bag_of_synthetic_log(path: Path, seed: int, seconds: float, storage: str) -> Path:
    """A bag of a synthetic 200 Hz wheel log: voltage and joint state published each sample."""
    rng = np.random.default_rng(seed)
    log = make_log(rng, reference_model(), seconds, 200.0, ("mixed", "ramps"), "velocity")
    stamps = _grid(log.time_s.size, 5_000_000)
    volts = np.column_stack([log.columns["voltage_left"], log.columns["voltage_right"]])
    speeds = np.column_stack([log.columns["velocity_left"], log.columns["velocity_right"]])
    return write_bag(path, stamps, speeds, stamps + 3_000_000, volts, storage=storage)


def test_identify_and_validate_from_bags_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    estimation = _bag_of_synthetic_log(tmp_path / "estimation", 21, 20.0, "mcap")
    validation = _bag_of_synthetic_log(tmp_path / "validation", 22, 10.0, "sqlite3")
    assert any(estimation.glob("*.mcap")) and any(validation.glob("*.db3"))
    topic_flags = ["--topic", "voltage=/wheels/voltage", "--topic", "velocity=/wheels/joint_states"]
    model_path = tmp_path / "model.yaml"
    code = main(
        ["identify", str(estimation), *topic_flags]
        + ["--fix", "left.input_gain=1.42", "--fix", "right.input_gain=1.38"]
        + ["--starts", "1", "--out", str(model_path)]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    model, truth = MotorModel.load(model_path), reference_model()
    for channel in ("left", "right"):
        for name in ("inertia", "viscous_friction", "coulomb_friction"):
            assert model.channels[channel].value(name) == pytest.approx(
                truth.channels[channel].value(name), rel=0.03
            ), (channel, name)
    out = tmp_path / "validation.json"
    assert (
        main(["validate", str(model_path), str(validation), *topic_flags, "--out", str(out)]) == 0
    )
    payload = json.loads(out.read_text())
    assert all(c["fit_percent_free_run"] > 95 for c in payload["channels"])
    assert any("held between its messages" in note for note in payload["notes"])
    capsys.readouterr()
    # A bag without --topic, and --topic with a CSV, are refused with exit 3 and one line.
    assert main(["validate", str(model_path), str(validation)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "a ROS 2 bag; name its topics: --topic voltage=" in err[0]
    csv = tmp_path / "log.csv"
    csv.write_text("time,voltage,velocity\n" + "".join(f"{k / 100},1,0\n" for k in range(60)))
    assert main(["validate", str(model_path), str(csv), *topic_flags]) == 3
    assert "--topic is for ROS 2 bags" in capsys.readouterr().err
