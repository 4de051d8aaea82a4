"""ROS 2 export: doubles stay doubles, the file reads back to the same numbers, unsafe gains are
refused unless forced, and the CLI's exit codes."""

from __future__ import annotations

import hashlib
import json
import re
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrba_tune.cli import main
from mrba_tune.control.gains import (
    OBSERVER_INPUTS,
    ControllerLimits,
    ForcedGainsWarning,
    GainSet,
    LegacyGainFileWarning,
    PidGains,
    UnverifiedActuatorWarning,
    WheelParameters,
    load_gains,
    paper_gains,
    save_gains,
)
from mrba_tune.control.stability import max_stable_delay
from mrba_tune.errors import ConfigError, UnsafeGainsError
from mrba_tune.export.ros2 import (
    flatten_parameters,
    format_double,
    format_ros2_parameter_file,
    gains_from_ros2,
    read_ros2_parameter_file,
    ros2_parameters,
    write_ros2_parameter_file,
)
from mrba_tune.ident.motor_model import ChannelModel, MotorModel, Parameter
from mrba_tune.plant.drive import DRIVE_PRESETS
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model

WHEELS = WheelParameters((0.5, 0.55), (0.925, 1.0), (2.0, 0.5))
positive = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False, allow_infinity=False)


@st.composite
def gain_sets(draw: st.DrawFn) -> GainSet:
    rate = draw(st.sampled_from([100.0, 200.0, 1000.0]))
    pid = None
    controller = draw(st.sampled_from(["proposed", "pid"]))
    if controller == "pid":
        pid = PidGains(
            kp=(draw(positive), draw(positive)),
            ki=(draw(positive), 0.0),
            kd=(0.0, draw(positive)),
            derivative_filter_hz=draw(st.floats(min_value=0.5, max_value=rate / 2.5)),
        )
    setpoint_x = draw(st.floats(min_value=0.2, max_value=1.5))
    return GainSet(
        controller=controller,
        sample_rate_hz=rate,
        setpoint_x_m=setpoint_x,
        setpoint_y_m=draw(st.floats(min_value=-0.5, max_value=0.5)),
        q=(draw(positive), draw(positive)),
        r=(draw(positive), draw(positive)),
        observer_form=draw(st.sampled_from(["discrete", "continuous"])),
        beta=(draw(positive), draw(positive), draw(positive), draw(positive)),
        pid=pid,
        limits=ControllerLimits(
            draw(positive), draw(positive), draw(st.floats(0.01, setpoint_x * 0.9))
        ),
        provenance={"study": draw(st.sampled_from(["2024", "yes", "studies/paper.yaml", "a: b"]))},
        observer_input=draw(st.sampled_from(OBSERVER_INPUTS)),
        delay_samples=draw(st.integers(0, 3)),
        drive=draw(st.sampled_from([None, *DRIVE_PRESETS.values()])),
        wheels=draw(st.sampled_from([None, WHEELS])),
    )


def _same_numbers(back: GainSet, gains: GainSet) -> None:
    assert back.controller == gains.controller
    assert back.sample_rate_hz == gains.sample_rate_hz
    assert (back.setpoint_x_m, back.setpoint_y_m) == (gains.setpoint_x_m, gains.setpoint_y_m)
    assert (back.q, back.r, back.k, back.beta) == (gains.q, gains.r, gains.k, gains.beta)
    assert back.observer_form == gains.observer_form
    assert back.observer_input == gains.observer_input
    assert (back.delay_samples, back.drive, back.wheels) == (
        gains.delay_samples,
        gains.drive,
        gains.wheels,
    )
    assert back.pid == gains.pid
    assert back.limits == gains.limits
    exported = ("toolkit_version", "created_utc", "study")
    assert back.provenance == {k: gains.provenance[k] for k in exported if k in gains.provenance}
    # The export's safety record is of the check it ran: at the delay it exports.
    assert (back.safety.delay_samples, back.safety.margin) == (
        gains.delay_samples,
        gains.safety.margin,
    )


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gains=gain_sets(), layout=st.sampled_from(["nested", "flat"]))
def test_a_ros2_file_reads_back_to_the_same_numbers(
    tmp_path_factory: pytest.TempPathFactory, gains: GainSet, layout: str
) -> None:
    path = tmp_path_factory.mktemp("ros") / "params.yaml"
    path.write_text(format_ros2_parameter_file(ros2_parameters(gains), "follower", layout))
    _same_numbers(gains_from_ros2(path), gains)
    node, flat = read_ros2_parameter_file(path)
    assert node == "follower"
    assert flat == flatten_parameters(ros2_parameters(gains))


def _float_typed_scalars(parameters: dict[str, Any]) -> set[str]:
    names = set()
    for name, value in flatten_parameters(parameters).items():
        items = value if isinstance(value, list) else [value]
        if all(isinstance(item, float) for item in items):
            names.add(name)
    return names


@settings(max_examples=30, deadline=None)
@given(gains=gain_sets(), layout=st.sampled_from(["nested", "flat"]))
def test_every_real_valued_parameter_is_written_as_a_double(gains: GainSet, layout: str) -> None:
    parameters = ros2_parameters(gains)
    text = format_ros2_parameter_file(parameters, "follower", layout)
    floats = _float_typed_scalars(parameters)
    assert {"sample_rate_hz", "lqr.Q", "observer.beta", "safety.margin"} <= floats
    if gains.drive is not None:
        drive_reals = ("rate_hz", "bandwidth_rad_s", "speed_filter_hz")
        assert {f"actuator.drive.{name}" for name in drive_reals} <= floats
    if gains.wheels is not None:
        assert {"actuator.wheels.inertia", "actuator.wheels.viscous_friction"} <= floats
    assert isinstance(flatten_parameters(parameters)["actuator.delay_samples"], int)
    seen = set()
    prefix: list[str] = []
    for line in text.splitlines()[3:]:
        depth = (len(line) - len(line.lstrip())) // 2 - 2
        key, _, value = line.strip().partition(":")
        prefix = prefix[:depth]
        if not value.strip():
            prefix.append(key)
            continue
        name = ".".join([*prefix, key])
        if name in floats:
            seen.add(name)
            tokens = value.strip().strip("[]").split(", ")
            for token in tokens:
                assert re.fullmatch(r"-?\d+\.\d*(e[-+]\d+)?", token), (name, token)
    assert seen == floats
    # And every YAML 1.1 reader (PyYAML here) takes them as floats, never int or str.
    flat = flatten_parameters(yaml.safe_load(text)["follower"]["ros__parameters"])
    for name in floats:
        items = flat[name] if isinstance(flat[name], list) else [flat[name]]
        assert all(type(item) is float for item in items), name


def test_whole_numbers_keep_their_decimal_point(tmp_path: Path) -> None:
    gains = replace(paper_gains(), q=(50.0, 50.0), r=(2.0, 2.0))
    text = format_ros2_parameter_file(ros2_parameters(gains))
    assert "Q: [50.0, 50.0]" in text and "R: [2.0, 2.0]" in text
    assert "sample_rate_hz: 200.0" in text
    assert not re.search(r":\s*\[?\s*50\s*[,\]\n]", text)
    assert format_double(1e-05) == "1.0e-05" and format_double(2e16) == "2.0e+16"
    assert format_double(-3.0) == "-3.0"
    with pytest.raises(ConfigError, match="must be finite"):
        format_double(float("nan"))


def test_strings_that_look_like_numbers_or_booleans_stay_strings(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    for study in ("2024", "yes", "1.5", "null"):
        gains = replace(paper_gains(), provenance={"study": study})
        path.write_text(format_ros2_parameter_file(ros2_parameters(gains)))
        assert gains_from_ros2(path).provenance["study"] == study


def _nominal_plant() -> Plant:
    """The nominal wheels behind the paper drive at 300 rad/s: a real actuator for the files to
    record, on which the paper's gains pass the margin floors (on the default drive they miss
    every floor: disk margin 0.199 < 0.536)."""
    fast = replace(DRIVE_PRESETS["paper"], bandwidth_rad_s=300.0)
    return Plant.build(nominal_motor_model(), RobotConfig(drive=fast))


def _bare_load(path: Path) -> GainSet:
    """Load a file that records no real actuator, forced past the rule (tested in
    test_gain_loader.py)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnverifiedActuatorWarning)
        return load_gains(path, force=True, reason="format test")


def test_export_of_a_saved_gain_file_matches_it(tmp_path: Path) -> None:
    gains_path = tmp_path / "gains.yaml"
    written = save_gains(
        paper_gains(observer_input="applied"), gains_path, actuator=_nominal_plant()
    )
    out = tmp_path / "params.yaml"
    result = write_ros2_parameter_file(load_gains(gains_path), out, "mrba")
    assert result.safety_summary == "passed" and not result.forced
    content = yaml.safe_load(out.read_text())
    parameters = content["mrba"]["ros__parameters"]
    assert parameters["gain_file_checksum"] == yaml.safe_load(gains_path.read_text())["checksum"]
    assert parameters["safety"] == {
        "passed": True,
        "forced": False,
        "delay_samples": 0,
        "margin": 0.005,
    }
    _same_numbers(gains_from_ros2(out), written)


def test_unsafe_gains_are_not_exported_unless_forced_with_a_reason(tmp_path: Path) -> None:
    out = tmp_path / "params.yaml"
    delay = max_stable_delay(paper_gains()) + 1
    with pytest.raises(UnsafeGainsError, match="refused to export"):
        write_ros2_parameter_file(paper_gains(), out, delay_samples=delay)
    with pytest.raises(ConfigError, match="needs a reason"):
        write_ros2_parameter_file(paper_gains(), out, delay_samples=delay, force=True)
    assert not out.exists()
    result = write_ros2_parameter_file(
        paper_gains(), out, delay_samples=delay, force=True, reason="hardware-in-the-loop bench"
    )
    assert result.forced
    safety = yaml.safe_load(out.read_text())["mrba_user_following"]["ros__parameters"]["safety"]
    assert safety == {
        "passed": False,
        "forced": True,
        "delay_samples": delay,
        "margin": 0.005,
        "reason": "hardware-in-the-loop bench",
    }


def test_the_reader_refuses_malformed_parameter_files(tmp_path: Path) -> None:
    path = tmp_path / "p.yaml"
    text = format_ros2_parameter_file(ros2_parameters(paper_gains()), "a")
    path.write_text(text + text.replace("a:", "b:", 1))
    with pytest.raises(ConfigError, match=r"holds nodes \['a', 'b'\]; name one"):
        read_ros2_parameter_file(path)
    assert read_ros2_parameter_file(path, "b")[0] == "b"
    with pytest.raises(ConfigError, match="node 'c' not found"):
        read_ros2_parameter_file(path, "c")
    path.write_text("a: {parameters: {x: 1.0}}\n")
    with pytest.raises(ConfigError, match="no 'ros__parameters' mapping"):
        read_ros2_parameter_file(path)
    path.write_text(text.replace("sample_rate_hz: 200.0", "sample_rate_hz: 200"))
    with pytest.raises(ConfigError, match="'sample_rate_hz' must be of type float, found 200"):
        gains_from_ros2(path)
    path.write_text(text.replace("    controller:", "    # controller:"))
    with pytest.raises(ConfigError, match="parameter 'controller' missing"):
        gains_from_ros2(path)
    with pytest.raises(ConfigError, match="not a valid ROS 2 node name"):
        format_ros2_parameter_file(ros2_parameters(paper_gains()), "9lives")


# --- the CLI -----------------------------------------------------------------------------------


@pytest.fixture
def gain_file(tmp_path: Path) -> Path:
    path = tmp_path / "gains.yaml"
    save_gains(paper_gains(observer_input="applied"), path, actuator=_nominal_plant())
    return path


@pytest.fixture
def bare_gain_file(tmp_path: Path) -> Path:
    """A gain file that records no drive and no wheels."""
    path = tmp_path / "bare_gains.yaml"
    save_gains(paper_gains(observer_input="applied"), path)
    return path


def test_cli_exports_a_ros2_file(gain_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "ros" / "params.yaml"
    code = main(
        ["export", str(gain_file), "--format", "ros2", "--node", "follow", "--out", str(out)]
    )
    assert code == 0
    _same_numbers(gains_from_ros2(out, "follow"), load_gains(gain_file))


def test_cli_exit_code_3_for_a_bad_gain_file(
    gain_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gain_file.write_text(gain_file.read_text().replace("min_x_m: 0.15", "min_x_m: 0.2"))
    out = tmp_path / "params.yaml"
    assert main(["export", str(gain_file), "--format", "ros2", "--out", str(out)]) == 3
    error = capsys.readouterr().err
    assert "checksum mismatch" in error and "Traceback" not in error
    assert not out.exists()


def test_cli_exit_code_4_for_unsafe_gains_and_force_with_reason(
    gain_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "params.yaml"
    # The file is read with its own observer input (a v1 file: applied), as the robot runs it.
    delay = str(max_stable_delay(load_gains(gain_file)) + 1)
    base = [
        "export",
        str(gain_file),
        "--format",
        "ros2",
        "--out",
        str(out),
        "--delay-samples",
        delay,
    ]
    assert main(base) == 4
    assert "refused to export" in capsys.readouterr().err
    assert not out.exists()
    assert main([*base, "--force"]) == 2
    assert "--force needs --reason" in capsys.readouterr().err
    assert main([*base, "--force", "--reason", "bench only"]) == 0
    assert "WARNING: unsafe gains written with --force" in capsys.readouterr().err
    assert "bench only" in out.read_text()


def test_cli_includes_the_wheel_speed_loop_of_a_motor_model(
    bare_gain_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gain_file = bare_gain_file
    wheel = ChannelModel(
        {
            "inertia": Parameter(0.5),
            "input_gain": Parameter(1.0),
            "viscous_friction": Parameter(0.5),
            "coulomb_friction": Parameter(0.0),
            "torque_offset": Parameter(0.0),
        }
    )
    model = tmp_path / "model.yaml"
    MotorModel("first-order", 200.0, {"left": wheel, "right": wheel}).save(model)
    out = tmp_path / "params.yaml"
    args = ["export", str(gain_file), "--format", "ros2", "--out", str(out), "--model", str(model)]
    # Loading a file that records no actuator checks it on the given wheels and the default
    # drive (1 kHz, 60 rad/s, filtered encoder difference): the paper's gains miss the margin
    # floors there, whatever --drive-bandwidth the export asks for afterwards.
    assert main([*args, "--drive-bandwidth", "400"]) == 4
    assert "disk margin" in capsys.readouterr().err
    # A tuned set that passes on the default drive: the export then checks the drive it writes.
    # A 20 rad/s drive loop is too slow for it (disk margin 0.240); at 200 it passes.
    tuned = replace(
        paper_gains(observer_input="applied"),
        q=(5.3295120798973965**2, 39.99999939327589**2),
        beta=(0.7869386425825413, 30.963621359482634, 0.09169421770026509, 0.4203914779831804),
    )
    gain_file.unlink()
    save_gains(tuned, gain_file)
    assert main([*args, "--drive-bandwidth", "20"]) == 4
    error = capsys.readouterr().err
    assert "refused to export" in error and "disk margin 0.240 < 0.536" in error
    assert main([*args, "--drive-bandwidth", "200"]) == 0


def test_cli_re_signs_an_intended_edit(
    gain_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gain_file.write_text(gain_file.read_text().replace("min_x_m: 0.15", "min_x_m: 0.2"))
    args = ["export", str(gain_file), "--format", "gains", "--out", str(gain_file)]
    assert main(args) == 3
    assert main([*args[:2], "--format", "ros2", "--accept-edits", "--out", "x.yaml"]) == 2
    assert main([*args, "--accept-edits"]) == 0
    gains = load_gains(gain_file)
    assert gains.limits.min_x_m == 0.2 and "re_signed_utc" in gains.provenance
    capsys.readouterr()


def test_cli_passes_on_the_warning_of_a_forced_gain_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "gains.yaml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ForcedGainsWarning)
        save_gains(
            replace(paper_gains(observer_input="applied"), observer_form="continuous"),
            path,
            force=True,
            reason="r1",
            actuator=_nominal_plant(),
        )
    out = tmp_path / "params.yaml"
    args = ["export", str(path), "--format", "ros2", "--out", str(out)]
    assert main(args) == 4  # forcing the gain file does not force the export
    assert main([*args, "--force", "--reason", "r2"]) == 0
    error = capsys.readouterr().err
    assert "FAILED the safety check" in error and "'r1'" in error
    safety = yaml.safe_load(out.read_text())["mrba_user_following"]["ros__parameters"]["safety"]
    assert safety["reason"] == "r2" and safety["gain_file_reason"] == "r1"


def test_cli_usage_errors_exit_2(gain_file: Path, tmp_path: Path) -> None:
    out = str(tmp_path / "p.yaml")
    assert main(["export", str(gain_file), "--format", "ros3", "--out", out]) == 2
    assert main(["export", str(gain_file), "--format", "ros2", "--out", out, "--reason", "x"]) == 2
    assert main(["export", str(gain_file), "--format", "ros2"]) == 2
    assert (
        main(["export", str(gain_file), "--format", "ros2", "--out", out, "--delay-samples", "-1"])
        == 2
    )


# --- the export recomputes the safety check and carries the actuator --------------------------


def test_the_ros2_file_carries_the_observer_input_and_the_actuator(tmp_path: Path) -> None:
    gains_path = tmp_path / "gains.yaml"
    # The paper drive at 300 rad/s: at its 200 the gains miss the disk-margin floor (0.503).
    fast = replace(DRIVE_PRESETS["paper"], bandwidth_rad_s=300.0)
    gains = replace(paper_gains(observer_input="applied"), drive=fast, wheels=WHEELS)
    save_gains(gains, gains_path)
    out = tmp_path / "params.yaml"
    assert main(["export", str(gains_path), "--format", "ros2", "--out", str(out)]) == 0
    text = out.read_text()
    parameters = yaml.safe_load(text)["mrba_user_following"]["ros__parameters"]
    assert parameters["observer"]["input"] == "applied"
    assert parameters["actuator"] == {
        "delay_samples": 0,
        "drive": {
            "kind": "speed-loop",
            "rate_hz": 1000.0,
            "bandwidth_rad_s": 300.0,
            "speed_estimate": "exact",
            "speed_filter_hz": 0.0,
            "feedforward": True,
            "saturation": False,
            "preset": "paper",
        },
        "wheels": {
            "inertia": [0.5, 0.55],
            "input_gain": [0.925, 1.0],
            "viscous_friction": [2.0, 0.5],
        },
    }
    assert "rate_hz: 1000.0" in text and "viscous_friction: [2.0, 0.5]" in text
    assert "delay_samples: 0" in text  # a count stays an integer
    _same_numbers(gains_from_ros2(out), load_gains(gains_path))
    # Without a recorded drive or wheels, those parameters are absent (ROS 2 has no null).
    save_gains(paper_gains(), gains_path)
    args = ["export", str(gains_path), "--format", "ros2", "--out", str(out)]
    assert main([*args, "--force", "--reason", "format test"]) == 0
    plain = yaml.safe_load(out.read_text())["mrba_user_following"]["ros__parameters"]
    assert plain["actuator"] == {"delay_samples": 0}
    assert gains_from_ros2(out).drive is None and gains_from_ros2(out).wheels is None


def _resign(path: Path, content: dict[str, Any]) -> Path:
    """Re-sign ``content`` by hand: SHA-256 of its key-sorted compact JSON (no checksum key)."""
    body = {key: value for key, value in content.items() if key != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    content["checksum"] = "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


@pytest.mark.parametrize(
    ("edit", "code", "field"),
    [
        (lambda c: c["safety"].update(spectral_radius=0.95), 3, "safety.spectral_radius"),
        (lambda c: c["safety"].update(max_stable_delay=0), 3, "safety.max_stable_delay"),
        (lambda c: c["limits"].update(max_linear_speed_m_s=2.01), 3, "max_linear_speed_m_s"),
        (lambda c: c["limits"].update(max_angular_speed_rad_s=9.0), 3, "max_angular_speed_rad_s"),
        (
            lambda c: (
                c["actuator"].update(delay_samples=20),  # the 'applied' input tolerates 19
                c["safety"].update(delay_samples=20),
            ),
            4,
            "safety.passed",
        ),
        (
            lambda c: c["actuator"].update(
                drive=DRIVE_PRESETS["pi-200hz"].to_dict(), wheels=WHEELS.to_dict()
            ),
            4,
            "safety.passed",
        ),
    ],
)
def test_cli_refuses_re_signed_claims_and_limits_above_the_ceilings(
    gain_file: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    edit: Any,
    code: int,
    field: str,
) -> None:
    content = yaml.safe_load(gain_file.read_text())
    edit(content)
    _resign(gain_file, content)
    for out_format in ("ros2", "gains"):
        out = tmp_path / f"out_{out_format}.yaml"
        assert main(["export", str(gain_file), "--format", out_format, "--out", str(out)]) == code
        error = capsys.readouterr().err
        assert field in error and str(gain_file) in error and "checksum" not in error
        assert error.count("\n") == 1 and "Traceback" not in error
        assert not out.exists()


def test_cli_refuses_a_duplicated_key(
    gain_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = gain_file.read_text()
    gain_file.write_text(
        text.replace("  form: discrete\n", "  form: discrete\n  form: continuous\n")
    )
    out = tmp_path / "params.yaml"
    assert main(["export", str(gain_file), "--format", "ros2", "--out", str(out)]) == 3
    error = capsys.readouterr().err
    assert "duplicated key 'observer.form' at line" in error and error.count("\n") == 1
    assert not out.exists()


def test_cli_writes_a_version_1_file_as_version_3(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gains_path = tmp_path / "gains.yaml"
    save_gains(paper_gains(), gains_path)
    content = yaml.safe_load(gains_path.read_text())
    # The same gains as the first release laid them out.
    content["schema"] = "mrba-tune/gains/1"
    del content["observer"]["input"], content["actuator"], content["arm"]
    for name in (
        "min_distance_m",
        "max_linear_deceleration_m_s2",
        "max_angular_deceleration_rad_s2",
    ):
        del content["limits"][name]
    del (
        content["safety"]["actuator_spectral_radius"],
        content["safety"]["actuator_max_stable_delay"],
    )
    _resign(tmp_path / "v1.yaml", content)
    out = tmp_path / "v3.yaml"
    args = ["export", str(tmp_path / "v1.yaml"), "--format", "gains", "--out", str(out)]
    assert main(args) == 3  # no actuator given: the downgrade is not trusted
    assert "--model" in capsys.readouterr().err and not out.exists()
    assert main([*args, "--force", "--reason", "legacy conversion"]) == 0
    assert "mrba-tune/gains/1 gain file" in capsys.readouterr().err
    with warnings.catch_warnings():
        warnings.simplefilter("error", LegacyGainFileWarning)  # v3 now: no warning
        converted = _bare_load(out)
    assert yaml.safe_load(out.read_text())["schema"] == "mrba-tune/gains/3"
    assert converted.observer_input == "command" and converted.drive is None
    assert converted.safety.spectral_radius == content["safety"]["spectral_radius"]
