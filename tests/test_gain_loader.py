"""Nothing unsafe loads: the gain file's actuator record (no downgrade is trusted), the arm's
workspace, the protected distance and stop limits, documented maxima, YAML 1.2 floats and
strict model files (issue 20, items 1, 2, 3, 6, 9, 10, 11; issue 19's gain-file fields).

Forgeries are written the way an attacker with the toolkit would: the content edited, the
safety claims recomputed where the edit needs it, and the checksum re-signed here,
independently of the toolkit (SHA-256 of the key-sorted compact JSON of everything but it).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from mrba_tune.cli import main
from mrba_tune.control.gains import (
    DEFAULT_ANGULAR_DECELERATION_RAD_S2,
    DEFAULT_LINEAR_DECELERATION_M_S2,
    MIN_DISTANCE_FLOOR_M,
    ControllerLimits,
    ForcedGainsWarning,
    GainSet,
    LegacyGainFileWarning,
    UnverifiedActuatorWarning,
    load_gains,
    paper_gains,
    recheck_safety,
    save_gains,
)
from mrba_tune.errors import ConfigError, NumericalError, UnsafeGainsError
from mrba_tune.export.ros2 import gains_from_ros2
from mrba_tune.fileio import read_yaml
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.plant.arm import ArmGeometry, in_workspace
from mrba_tune.plant.drive import DEFAULT_DRIVE, DRIVE_PRESETS
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.plant.settings import read_settings

ROOT = Path(__file__).resolve().parents[1]
WALK = ROOT / "datasets/walking/generated/scenario_30s_seed1.csv"
#: The robot: the nominal wheels behind the default drive (1 kHz, 60 rad/s, 24 V).
PLANT = Plant.build(nominal_motor_model(), RobotConfig())
#: Raised gains (Q = 5000 I): spectral radius 0.646 on the ideal actuator, 1.037 on the
#: default drive: safe on paper, unstable on the robot (the issue's forgery).
RAISED = replace(paper_gains(observer_input="applied"), q=(5000.0, 5000.0))
#: A tuned set that passes the safety check's margin floors on the default drive with these
#: wheels (the paper's gains miss them there: disk margin 0.199 < 0.536).
SAFE = replace(
    paper_gains(observer_input="applied"),
    q=(5.3295120798973965**2, 39.99999939327589**2),
    beta=(0.7869386425825413, 30.963621359482634, 0.09169421770026509, 0.4203914779831804),
)


def _resign(path: Path, content: dict[str, Any]) -> Path:
    body = {key: value for key, value in content.items() if key != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    content["checksum"] = "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def _content(path: Path) -> dict[str, Any]:
    return yaml.safe_load(path.read_text())


def _as_version_2(content: dict[str, Any]) -> dict[str, Any]:
    """The same content laid out as a mrba-tune/gains/2 file."""
    content = dict(content, schema="mrba-tune/gains/2")
    del content["arm"]
    content["limits"] = {
        name: content["limits"][name]
        for name in ("max_linear_speed_m_s", "max_angular_speed_rad_s", "min_x_m")
    }
    return content


def _as_version_1(content: dict[str, Any], gains: GainSet) -> dict[str, Any]:
    """The same gains as a mrba-tune/gains/1 file, with the claims recomputed for v1's rule."""
    content = _as_version_2(content)
    content["schema"] = "mrba-tune/gains/1"
    del content["actuator"], content["observer"]["input"]
    del (
        content["safety"]["actuator_spectral_radius"],
        content["safety"]["actuator_max_stable_delay"],
    )
    report = recheck_safety(replace(gains, observer_input="command"))
    content["safety"].update(
        spectral_radius=report.spectral_radius,
        max_stable_delay=report.max_stable_delay,
        actuator_included=report.actuator_included,
    )
    return content


def _forge(tmp_path: Path, variant: str) -> Path:
    """A forged file of the raised gains that passes every check on the ideal actuator."""
    path = tmp_path / f"forged_{variant}.yaml"
    if variant == "drive_null":
        save_gains(RAISED, path)  # drive and wheels null: the claims are the ideal actuator's
        content = _content(path)
        content["actuator"]["wheels"] = PLANT_WHEELS
        return _resign(path, content)
    if variant == "wheels_null":
        save_gains(replace(RAISED, drive=DEFAULT_DRIVE), path)
        return path
    if variant == "drive_ideal":
        save_gains(replace(RAISED, drive=DRIVE_PRESETS["ideal"]), path)
        return path
    save_gains(RAISED, path)
    content = _content(path)
    if variant == "version_2":
        return _resign(path, _as_version_2(content))
    assert variant == "version_1"
    return _resign(path, _as_version_1(content, RAISED))


PLANT_WHEELS = {
    "inertia": [0.5, 0.5],
    "input_gain": [0.925, 0.925],
    "viscous_friction": [2.0, 2.0],
}
VARIANTS = ("drive_null", "wheels_null", "drive_ideal", "version_2", "version_1")
MISSING = {
    "drive_null": "actuator.drive is null",
    "wheels_null": "actuator.wheels is null",
    "drive_ideal": "actuator.drive is the ideal drive",
    "version_2": "mrba-tune/gains/2 file",
    "version_1": "mrba-tune/gains/1 file",
}


def _one_line(error: BaseException, path: Path) -> str:
    message = str(error)
    assert "\n" not in message and str(path) in message, message
    return message


# --- item 1: a forged file reaches the robot by dropping its actuator record --------------------


def test_the_raised_gains_pass_on_the_ideal_actuator_and_fail_on_the_drive() -> None:
    # The premise of the forgeries below, from the analysis itself.
    assert recheck_safety(RAISED).passed
    on_robot = recheck_safety(replace(RAISED, drive=DEFAULT_DRIVE, wheels=_plant_wheels()))
    assert not on_robot.passed
    assert on_robot.actuator_spectral_radius is not None
    assert 1.0 < on_robot.actuator_spectral_radius < 1.1


def _plant_wheels() -> Any:
    from mrba_tune.control.gains import WheelParameters

    return WheelParameters.from_plant(PLANT)


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_file_without_a_real_actuator_record_is_refused_without_the_robots_actuator(
    tmp_path: Path, variant: str
) -> None:
    path = _forge(tmp_path, variant)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LegacyGainFileWarning)
        with pytest.raises(ConfigError) as caught:
            load_gains(path)
        message = _one_line(caught.value, path)
        assert MISSING[variant] in message and "--model MODEL.yaml" in message
        assert "--force --reason" in message
        # With the robot's actuator the check runs on it, and the raised gains fail (exit 4).
        with pytest.raises(UnsafeGainsError, match="with the given actuator they fail") as unsafe:
            load_gains(path, actuator=PLANT)
        _one_line(unsafe.value, path)
        # Forced with a reason, it loads, loudly.
        with pytest.warns(UnverifiedActuatorWarning, match="checked on the ideal actuator only"):
            forced = load_gains(path, force=True, reason="bench test without a person")
    assert forced.q == (5000.0, 5000.0)
    with pytest.raises(ConfigError, match="--force needs --reason"):
        load_gains(path, force=True)


def test_a_safe_version_2_file_loads_with_the_robots_actuator_which_it_then_carries(
    tmp_path: Path,
) -> None:
    path = tmp_path / "v2.yaml"
    save_gains(SAFE, path)
    _resign(path, _as_version_2(_content(path)))
    model_path = tmp_path / "model.yaml"
    nominal_motor_model().save(model_path)
    for actuator in (PLANT, nominal_motor_model(), model_path, str(model_path)):
        with pytest.warns(LegacyGainFileWarning, match="gains/2 gain file"):
            gains = load_gains(path, actuator=actuator)
        assert gains.drive == DEFAULT_DRIVE and gains.wheels == _plant_wheels()
        assert gains.limits.min_distance_m == pytest.approx(0.4)  # the default (issue 19)
        assert gains.arm == ArmGeometry()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LegacyGainFileWarning)
        with pytest.raises(ConfigError, match="actuator must be a Plant"):
            load_gains(path, actuator=42)


def test_a_recorded_actuator_must_match_the_given_one(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    written = save_gains(SAFE, path, actuator=PLANT)
    assert load_gains(path) == written  # a complete record needs nothing more
    assert load_gains(path, actuator=PLANT) == written
    heavier = Plant.build(nominal_motor_model(inertia=0.6), RobotConfig())
    with pytest.raises(ConfigError, match=r"actuator.wheels.inertia\[0\] = 0.5 differs") as caught:
        load_gains(path, actuator=heavier)
    _one_line(caught.value, path)
    faster = Plant.build(nominal_motor_model(), RobotConfig(drive=DRIVE_PRESETS["paper"]))
    with pytest.raises(ConfigError, match=r"actuator.drive.bandwidth_rad_s = 60.0 differs"):
        load_gains(path, actuator=faster)


def test_every_command_that_loads_gains_holds_the_rule(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    forged = _forge(tmp_path, "drive_null")
    model = tmp_path / "model.yaml"
    nominal_motor_model().save(model)
    out = tmp_path / "out.yaml"
    runs = {
        "export": ["export", str(forged), "--format", "ros2", "--out", str(out)],
        "simulate": ["simulate", "--trajectory", str(WALK), "--gains", str(forged)],
        "analyse": ["analyse", str(forged), "--json", str(out)],
        "report": ["report", str(forged), "--kind", "gains", "--out", str(tmp_path / "r")],
    }
    for name, argv in runs.items():
        if name == "simulate":
            argv = [*argv, "--model", str(model), "--out", str(out)]
            expected = 4  # the model is the actuator: the raised gains fail on it
        else:
            expected = 3
        capsys.readouterr()
        assert main(argv) == expected, name
        error = capsys.readouterr().err
        assert error.count("\n") == 1 and str(forged) in error, error
        assert "Traceback" not in error and not out.exists()
    # With the robot's model, export and analyse run the check on it: exit 4.
    for argv in (runs["export"], runs["analyse"]):
        assert main([*argv, "--model", str(model)]) == 4
        assert "with the given actuator they fail" in capsys.readouterr().err
        assert not out.exists()
    # --force --reason loads it (the analysis is for a bench, the warning says so).
    assert main([*runs["analyse"], "--force", "--reason", "bench analysis"]) == 0
    assert "ideal actuator only" in capsys.readouterr().err
    assert main([*runs["analyse"], "--force"]) == 2


# --- item 2: the set-point must lie in the arm's workspace; floors ------------------------------


@pytest.fixture
def recorded(tmp_path: Path) -> Path:
    path = tmp_path / "gains.yaml"
    save_gains(SAFE, path, actuator=PLANT)
    return path


@pytest.mark.parametrize(
    ("section", "key", "value", "field"),
    [
        ("setpoint", "x_m", 0.16, "setpoint = (0.16, 0) m is outside the arm's reachable"),
        ("setpoint", "x_m", 5.0, "setpoint = (5, 0) m is outside the arm's reachable"),
        ("setpoint", "y_m", 3.0, "setpoint = (0.5, 3) m is outside the arm's reachable"),
        ("limits", "min_x_m", 1e-12, "limits.min_x_m = 1e-12 is below the floor 0.1 m"),
    ],
)
def test_an_unreachable_set_point_or_a_tiny_min_x_is_refused_naming_the_field(
    recorded: Path, section: str, key: str, value: float, field: str
) -> None:
    content = _content(recorded)
    content[section][key] = value
    _resign(recorded, content)
    with pytest.raises(ConfigError, match=re.escape(field)) as caught:
        load_gains(recorded)
    _one_line(caught.value, recorded)


def test_accept_edits_cannot_re_sign_an_unreachable_set_point(
    recorded: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recorded.write_text(recorded.read_text().replace("x_m: 0.5", "x_m: 0.16"))
    argv = ["export", str(recorded), "--format", "gains", "--accept-edits", "--out", str(recorded)]
    before = recorded.read_text()
    assert main(argv) == 3
    assert "outside the arm's reachable workspace" in capsys.readouterr().err
    assert recorded.read_text() == before


def test_the_arm_geometry_is_recorded_and_the_set_point_checked_against_it(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    save_gains(SAFE, path, actuator=PLANT)
    assert _content(path)["arm"] == ArmGeometry().to_dict()
    # The set-point (0.5, 0) needs sliders of 0.514 m (hand-computed: hypot(0.5, 0.12)): a
    # shorter arm cannot reach it, and nothing is written.
    assert math.hypot(0.5, 0.3 - 0.18) == pytest.approx(0.5142, abs=1e-4)
    short = ArmGeometry(max_slider_m=0.5)
    other = tmp_path / "short.yaml"
    with pytest.raises(ConfigError, match=r"sliders 0.514, 0.514 m"):
        save_gains(SAFE, other, actuator=PLANT, arm=short)
    assert not other.exists()
    longer = ArmGeometry(max_slider_m=0.52)
    save_gains(SAFE, other, actuator=PLANT, arm=longer)
    assert load_gains(other).arm == longer
    # Both sides of the boundary, from the kinematics directly.
    assert bool(in_workspace(np.array([0.5, 0.0, 0.0]), longer))
    assert not bool(in_workspace(np.array([0.5, 0.0, 0.0]), short))


# --- issue 19: the protected distance and the controlled-stop limits ---------------------------


def test_the_new_limits_have_their_defaults_and_are_written_and_read(tmp_path: Path) -> None:
    assert paper_gains().limits.min_distance_m == pytest.approx(0.5 - 0.1)
    # |(0.6, 0.2)| - 0.1 = 0.532456
    offset = GainSet(setpoint_x_m=0.6, setpoint_y_m=0.2)
    assert offset.limits.min_distance_m == pytest.approx(math.hypot(0.6, 0.2) - 0.1, abs=1e-12)
    # never below min_x_m
    close = GainSet(setpoint_x_m=0.5, limits=ControllerLimits(min_x_m=0.45))
    assert close.limits.min_distance_m == 0.45
    gains = SAFE
    assert gains.limits.max_linear_deceleration_m_s2 == DEFAULT_LINEAR_DECELERATION_M_S2 == 1.0
    assert gains.limits.max_angular_deceleration_rad_s2 == DEFAULT_ANGULAR_DECELERATION_RAD_S2
    path = tmp_path / "gains.yaml"
    save_gains(gains, path, actuator=PLANT)
    limits = _content(path)["limits"]
    assert limits["min_distance_m"] == pytest.approx(0.4)
    assert limits["max_linear_deceleration_m_s2"] == 1.0
    assert limits["max_angular_deceleration_rad_s2"] == 2.0
    assert load_gains(path).limits == gains.limits


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("max_linear_deceleration_m_s2", 3.01, "above the hard ceiling 3.0"),
        ("max_angular_deceleration_rad_s2", 6.5, "above the hard ceiling 6.0"),
        ("max_linear_deceleration_m_s2", 0.0, "must be > 0"),
        ("min_distance_m", 0.3, "below the floor 0.35 m"),
        ("min_distance_m", 0.5, "must be below the set-point distance"),
        ("min_distance_m", 0.12, "at least limits.min_x_m = 0.15"),
    ],
)
def test_the_new_limits_are_refused_on_load_naming_the_field(
    recorded: Path, key: str, value: float, message: str
) -> None:
    content = _content(recorded)
    content["limits"][key] = value
    _resign(recorded, content)
    with pytest.raises(ConfigError, match=message) as caught:
        load_gains(recorded)
    assert f"limits.{key}" in _one_line(caught.value, recorded)


def test_a_protected_distance_below_the_floor_needs_force_and_a_reason(tmp_path: Path) -> None:
    close = replace(
        SAFE,
        limits=ControllerLimits(min_distance_m=MIN_DISTANCE_FLOOR_M - 0.05),
    )
    path = tmp_path / "gains.yaml"
    with pytest.raises(ConfigError, match="limits.min_distance_m = 0.3 is below the floor"):
        save_gains(close, path, actuator=PLANT)
    assert not path.exists()
    save_gains(close, path, actuator=PLANT, force=True, reason="a narrow corridor trial")
    assert _content(path)["limits"]["min_distance_reason"] == "a narrow corridor trial"
    with pytest.warns(ForcedGainsWarning, match="min_distance_m = 0.3 is below the floor"):
        loaded = load_gains(path)
    assert loaded.limits.min_distance_m == pytest.approx(0.3)


def test_the_ros2_export_carries_the_new_limits_and_the_arm_as_doubles(
    recorded: Path, tmp_path: Path
) -> None:
    out = tmp_path / "params.yaml"
    assert main(["export", str(recorded), "--format", "ros2", "--out", str(out)]) == 0
    text = out.read_text()
    for line in (
        "min_distance_m: 0.4",
        "max_linear_deceleration_m_s2: 1.0",
        "max_angular_deceleration_rad_s2: 2.0",
        "joint_spacing_m: 0.6",
    ):
        assert line in text
    back = gains_from_ros2(out)
    assert back.limits == load_gains(recorded).limits and back.arm == ArmGeometry()


# --- items 3, 9, 10: bounds before work -------------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda c: c["actuator"].update(delay_samples=100000), "actuator.delay_samples = 100000"),
        (lambda c: c["safety"].update(extra_delay_samples=1000000), "extra_delay_samples"),
        (lambda c: c["safety"].update(extra_delay_samples=1e6), "extra_delay_samples"),
        (lambda c: c["actuator"]["drive"].update(rate_hz=2e8), "rate_hz = 2e+08"),
        (lambda c: c.update(sample_rate_hz=1e-6), "sample_rate_hz = 1e-06 Hz is outside"),
        (lambda c: c["actuator"]["drive"].update(bandwidth_rad_s=1e308), "bandwidth_rad_s"),
    ],
)
def test_sizes_beyond_the_documented_maxima_are_refused_on_load(
    recorded: Path, edit: Any, field: str
) -> None:
    content = _content(recorded)
    edit(content)
    _resign(recorded, content)
    with pytest.raises(ConfigError, match=re.escape(field)) as caught:
        load_gains(recorded)
    _one_line(caught.value, recorded)


def test_an_integer_of_5000_digits_is_a_one_line_refusal(
    recorded: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = recorded.read_text()
    assert "  delay_samples: 0\n" in text
    recorded.write_text(
        text.replace("  delay_samples: 0\n", "  delay_samples: " + "9" * 5000 + "\n")
    )
    with pytest.raises(ConfigError, match="an integer of 5000 digits") as caught:
        load_gains(recorded)
    _one_line(caught.value, recorded)
    out = recorded.with_name("out.yaml")
    assert main(["export", str(recorded), "--format", "ros2", "--out", str(out)]) == 3
    assert capsys.readouterr().err.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--delay-samples", "5000", "delay_samples = 5000 is above the documented maximum 50"),
        ("--drive-bandwidth", "1e308", "bandwidth_rad_s = 1e+308 is above pi"),
    ],
)
def test_export_flags_beyond_the_maxima_exit_3_in_one_line(
    recorded: Path, capsys: pytest.CaptureFixture[str], flag: str, value: str, message: str
) -> None:
    out = recorded.with_name("out.yaml")
    assert main(["export", str(recorded), "--format", "ros2", "--out", str(out), flag, value]) == 3
    error = capsys.readouterr().err
    assert message in error and error.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize(
    ("robot", "message"),
    [
        ({"controller_rate_hz": 1e-6}, "controller_rate_hz = 1e-06 Hz is outside"),
        ({"controller_rate_hz": 1e5}, "controller_rate_hz = 100000 Hz is outside"),
        ({"delay_samples": 100000}, "delay_samples = 100000 is above the documented maximum"),
        ({"drive": {"preset": "default", "rate_hz": 2e8}}, "rate_hz = 2e+08"),
        (
            {"controller_rate_hz": 100.0, "drive": {"preset": "default", "rate_hz": 1e5}},
            "1000 drive periods a sample, above the documented maximum 500",
        ),
    ],
)
def test_settings_ranges_are_refused_on_load(robot: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)) as caught:
        read_settings({"robot": robot}, "settings.yaml")
    assert "settings.yaml" in str(caught.value) and "\n" not in str(caught.value)
    # the boundaries themselves are accepted
    assert read_settings({"robot": {"controller_rate_hz": 1000.0}}, "s").robot.delay_samples == 0
    assert read_settings({"robot": {"delay_samples": 50}}, "s").robot.delay_samples == 50


def test_study_sweep_sizes_and_delays_are_bounded() -> None:
    from mrba_tune.tuner.tuning import TuningConfig

    for value in (100_000_000, 1e8):
        with pytest.raises(ConfigError, match="sweep_points") as caught:
            TuningConfig.from_dict({"sweep": {"sweep_points": value}}, "study.yaml: tuning")
        assert "\n" not in str(caught.value)
    assert TuningConfig.from_dict({"sweep": {"sweep_points": 10_000}}).sweep_points == 10_000
    with pytest.raises(ConfigError, match=r"delays\[1\] = 100000 is above"):
        TuningConfig.from_dict({"evaluation": {"delays": [0, 100000]}}, "study.yaml: tuning")


# --- item 11: YAML 1.2 floats -----------------------------------------------------------------


def test_yaml_1_2_exponent_floats_are_numbers(tmp_path: Path) -> None:
    path = tmp_path / "numbers.yaml"
    path.write_text("a: 8.0e1\nb: 1e6\nc: -2.5E-3\nd: 1.0e+3\ne: '8.0e1'\nf: 12\ng: 1e\n")
    data = read_yaml(path)
    assert data == {"a": 80.0, "b": 1e6, "c": -2.5e-3, "d": 1e3, "e": "8.0e1", "f": 12, "g": "1e"}
    assert all(type(data[k]) is float for k in "abcd") and type(data["f"]) is int
    settings = tmp_path / "settings.yaml"
    settings.write_text("robot:\n  drive: {preset: default, bandwidth_rad_s: 8.0e1}\n")
    from mrba_tune.plant.settings import load_settings_file

    assert load_settings_file(settings).robot.drive.bandwidth_rad_s == 80.0


def test_a_gain_file_written_with_yaml_1_2_floats_loads(recorded: Path) -> None:
    text = recorded.read_text()
    assert "bandwidth_rad_s: 60.0\n" in text
    recorded.write_text(text.replace("bandwidth_rad_s: 60.0\n", "bandwidth_rad_s: 6.0e1\n"))
    assert load_gains(recorded).drive == DEFAULT_DRIVE  # same value, same checksum


# --- issue 20 item 6: model files get the one validation dialect -------------------------------


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c["left"]["parameters"]["inertia"].update(value=True), "found a boolean"),
        (lambda c: c["left"]["parameters"]["inertia"].update(value="0.78"), "found str '0.78'"),
        (lambda c: c["left"]["parameters"]["inertia"].update(value=1e-300), "plausible range"),
        (lambda c: c["left"]["parameters"]["input_gain"].update(value=1e308), "plausible range"),
        (lambda c: c["left"]["parameters"]["inertia"].update(value=-0.5), "plausible range"),
        (lambda c: c["left"]["parameters"]["inertia"].update(fixed="yes"), "expected true or"),
        (
            lambda c: c["left"]["parameters"].update(inertai={"value": 1.0}),
            "unknown key 'inertai' (did you mean 'inertia'?)",
        ),
        (lambda c: c["left"]["parameters"].pop("input_gain"), "'input_gain' missing"),
    ],
)
def test_model_files_are_refused_naming_the_parameter(
    tmp_path: Path, edit: Any, message: str
) -> None:
    content = nominal_motor_model().to_dict()
    edit(content["channels"])
    path = tmp_path / "model.yaml"
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(ConfigError, match=re.escape(message)) as caught:
        MotorModel.load(path)
    assert "channels.left.parameters" in _one_line(caught.value, path)


def test_a_model_file_sample_rate_must_be_a_positive_number(tmp_path: Path) -> None:
    for value, message in ((0, "must be > 0"), (True, "found a boolean"), (1e9, "outside")):
        content = nominal_motor_model().to_dict()
        content["sample_rate_hz"] = value
        path = tmp_path / "model.yaml"
        path.write_text(yaml.safe_dump(content))
        with pytest.raises(ConfigError, match=message):
            MotorModel.load(path)


def test_simulate_refuses_a_model_with_a_boolean_inertia(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    content = nominal_motor_model().to_dict()
    content["channels"]["left"]["parameters"]["inertia"]["value"] = True
    model = tmp_path / "model.yaml"
    model.write_text(yaml.safe_dump(content))
    assert main(["simulate", "--model", str(model), "--trajectory", str(WALK)]) == 3
    assert "inertia.value: expected a number, found a boolean" in capsys.readouterr().err


def test_identify_refuses_an_all_zero_log_with_exit_4_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "zeros.csv"
    rows = ["time,voltage_left,voltage_right,velocity_left,velocity_right"]
    rows += [f"{k / 200.0:.3f},0,0,0,0" for k in range(400)]
    log.write_text("\n".join(rows) + "\n")
    out = tmp_path / "model.yaml"
    assert main(["identify", str(log), "--out", str(out)]) == 4
    lines = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(lines) == 1 and str(log) in lines[0] and "no model is identifiable" in lines[0]
    assert not out.exists()
    with pytest.raises(NumericalError):
        from mrba_tune.ident.fit import identify_logs

        identify_logs([log])
