"""ROS 2 export: doubles stay doubles, the file reads back to the same numbers, unsafe gains are
refused unless forced, and the CLI's exit codes."""

from __future__ import annotations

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
from mrba_tune.errors import ConfigError, UnsafeGainsError
from mrba_tune.export import (
    flatten_parameters,
    format_double,
    format_ros2_parameter_file,
    gains_from_ros2,
    read_ros2_parameter_file,
    ros2_parameters,
    write_ros2_parameter_file,
)
from mrba_tune.gains import (
    ControllerLimits,
    ForcedGainsWarning,
    GainSet,
    PidGains,
    load_gains,
    paper_gains,
    save_gains,
)
from mrba_tune.motor_model import ChannelModel, MotorModel, Parameter
from mrba_tune.stability import max_stable_delay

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
    )


def _same_numbers(back: GainSet, gains: GainSet) -> None:
    assert back.controller == gains.controller
    assert back.sample_rate_hz == gains.sample_rate_hz
    assert (back.setpoint_x_m, back.setpoint_y_m) == (gains.setpoint_x_m, gains.setpoint_y_m)
    assert (back.q, back.r, back.k, back.beta) == (gains.q, gains.r, gains.k, gains.beta)
    assert back.observer_form == gains.observer_form
    assert back.pid == gains.pid
    assert back.limits == gains.limits
    exported = ("toolkit_version", "created_utc", "study")
    assert back.provenance == {k: gains.provenance[k] for k in exported if k in gains.provenance}
    assert (back.safety.delay_samples, back.safety.margin) == (
        gains.safety.delay_samples,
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


def test_export_of_a_saved_gain_file_matches_it(tmp_path: Path) -> None:
    gains_path = tmp_path / "gains.yaml"
    written = save_gains(paper_gains(), gains_path)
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
    save_gains(paper_gains(), path)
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
    gain_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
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
    # A 20 rad/s drive loop (default preset otherwise: 1 kHz, filtered encoder difference) is
    # too slow for the paper's gains with the LESO fed the applied command.
    assert main([*args, "--drive-bandwidth", "20"]) == 4
    assert "with the wheel-speed loop" in capsys.readouterr().err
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
            replace(paper_gains(), observer_form="continuous"), path, force=True, reason="r1"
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
