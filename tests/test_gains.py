"""The gain file: round trips, the checksum, every rejection with its message, and --force."""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrba_tune.control.gains import (
    OBSERVER_INPUTS,
    SAFETY_MARGIN_FLOOR,
    ControllerLimits,
    ForcedGainsWarning,
    GainFileChecksumError,
    GainSet,
    LegacyGainFileWarning,
    PidGains,
    SafetyRecord,
    UnverifiedActuatorWarning,
    WheelParameters,
    canonical_json,
    gains_checksum,
    load_gains,
    lqr_gain,
    make_provenance,
    paper_gains,
    prepare_gains,
    save_gains,
    write_gain_file,
)
from mrba_tune.control.stability import max_stable_delay
from mrba_tune.errors import ConfigError, UnsafeGainsError
from mrba_tune.plant.drive import DRIVE_PRESETS

#: Two slightly different wheels (the nominal 24 V wheelchair wheel and a 10 % heavier one).
WHEELS = WheelParameters((0.5, 0.55), (0.925, 0.925), (2.0, 2.1))
#: The paper drive with a 300 rad/s speed loop: at the preset's 200 rad/s the paper's gains miss
#: the disk-margin floor of the safety check (0.503 < 0.536 on these wheels), at 300 they pass.
FAST_DRIVE = replace(DRIVE_PRESETS["paper"], bandwidth_rad_s=300.0)

positive = st.floats(min_value=1e-3, max_value=1e4, allow_nan=False, allow_infinity=False)
pairs = st.tuples(positive, positive)
plain_text = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=12)
provenance_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=False, allow_infinity=False)
    | plain_text,
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(plain_text, children, max_size=3)
    ),
    max_leaves=8,
)


@st.composite
def gain_sets(draw: st.DrawFn) -> GainSet:
    """Any gain set the file format accepts (safe or not)."""
    rate = draw(st.sampled_from([50.0, 100.0, 200.0, 500.0, 1000.0]))
    # inside the default arm's workspace, with the default protected distance above its floor
    setpoint_x = draw(st.floats(min_value=0.46, max_value=0.8))
    controller = draw(st.sampled_from(["proposed", "pid"]))
    pid = None
    if controller == "pid":
        non_negative = st.floats(min_value=0.0, max_value=1e3)
        pid = PidGains(
            kp=draw(pairs),
            ki=draw(st.tuples(non_negative, non_negative)),
            kd=draw(st.tuples(non_negative, non_negative)),
            derivative_filter_hz=draw(st.floats(min_value=0.1, max_value=rate / 2 * 0.99)),
        )
    return GainSet(
        controller=controller,
        sample_rate_hz=rate,
        setpoint_x_m=setpoint_x,
        setpoint_y_m=draw(st.floats(min_value=-0.15, max_value=0.15)),
        q=draw(pairs),
        r=draw(pairs),
        observer_form=draw(st.sampled_from(["discrete", "continuous"])),
        beta=draw(st.tuples(positive, positive, positive, positive)),
        pid=pid,
        limits=ControllerLimits(
            draw(st.floats(min_value=0.1, max_value=2.0)),  # the hard ceilings
            draw(st.floats(min_value=0.1, max_value=3.0)),
            draw(st.floats(min_value=0.1, max_value=0.3)),  # the floor of min_x_m
            None,  # the default protected distance
            draw(st.floats(min_value=0.1, max_value=3.0)),  # the deceleration ceilings
            draw(st.floats(min_value=0.1, max_value=6.0)),
        ),
        provenance=draw(st.dictionaries(plain_text, provenance_values, max_size=4)),
        observer_input=draw(st.sampled_from(OBSERVER_INPUTS)),
        delay_samples=draw(st.integers(0, 2)),
        # a speed loop at the controller's rate (a drive's rate is a whole multiple of it)
        drive=draw(
            st.sampled_from(
                [None, DRIVE_PRESETS["ideal"], replace(DRIVE_PRESETS["pi-200hz"], rate_hz=rate)]
            )
        ),
        wheels=draw(st.sampled_from([None, WHEELS])),
    )


def _load(path: Path, **kwargs: Any) -> GainSet:
    """``load_gains`` for the tests of this file, whose files record the ideal actuator (or none):
    forced past the actuator rule with a reason (its own tests are below)."""
    if "actuator" not in kwargs:
        kwargs.setdefault("force", True)
        kwargs.setdefault("reason", "test of the file format on the ideal actuator")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnverifiedActuatorWarning)
        return load_gains(path, **kwargs)


def _quiet_load(path: Path, **kwargs: Any) -> GainSet:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ForcedGainsWarning)
        return _load(path, **kwargs)


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    path = tmp_path / "gains.yaml"
    save_gains(paper_gains(), path)
    return path, yaml.safe_load(path.read_text())


def _write(path: Path, content: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


# --- round trips -------------------------------------------------------------------------------


def test_paper_gains_round_trip_and_read_as_the_interface_says(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    written = save_gains(paper_gains(), path)
    assert _load(path) == written
    content = yaml.safe_load(path.read_text())
    assert content["schema"] == "mrba-tune/gains/3"
    assert content["controller"] == "proposed"
    assert content["sample_rate_hz"] == 200.0
    assert content["setpoint"] == {"x_m": 0.5, "y_m": 0.0}
    assert content["lqr"] == {"Q": [200.0, 200.0], "R": [1.0, 1.0], "K": [math.sqrt(200)] * 2}
    assert content["observer"] == {
        "form": "discrete",
        "beta": [1.0, 200 / 3, 1.0, 200 / 3],
        "input": "command",
        "anti_windup": "none",  # the paper has none
    }
    assert "pid" not in content
    assert content["actuator"] == {"delay_samples": 0, "drive": None, "wheels": None}
    assert content["safety"]["passed"] is True and content["safety"]["forced"] is False
    # The paper's gains (discrete, computed v, ideal actuator): 0.9293, the check value
    assert content["safety"]["spectral_radius"] == pytest.approx(_paper_loop_radius(0), abs=1e-12)
    # ... and 0.9798 at 2 samples of delay: stable at 2, so the largest stable delay is >= 2.
    assert content["safety"]["max_stable_delay"] >= 2
    assert content["safety"]["actuator_included"] is False
    assert content["provenance"]["toolkit_version"] == "0.1.0"
    assert content["checksum"].startswith("sha256:") and len(content["checksum"]) == 71


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(gains=gain_sets())
def test_any_valid_gain_set_round_trips_through_the_file(
    tmp_path_factory: pytest.TempPathFactory, gains: GainSet
) -> None:
    path = tmp_path_factory.mktemp("round") / "gains.yaml"
    written = save_gains(gains, path, force=True, reason="property test")
    loaded = _quiet_load(path)
    assert loaded == written
    assert GainSet.from_dict(loaded.to_dict()) == loaded
    # Everything but the safety record and the added provenance entries is what was given.
    assert replace(written, safety=gains.safety, provenance=gains.provenance) == gains
    assert {k: written.provenance[k] for k in gains.provenance} == gains.provenance
    assert (loaded.observer_input, loaded.delay_samples) == (
        gains.observer_input,
        gains.delay_samples,
    )
    assert (loaded.drive, loaded.wheels) == (gains.drive, gains.wheels)


def test_checksum_is_the_sha256_of_the_canonical_json(saved: tuple[Path, dict[str, Any]]) -> None:
    path, content = saved
    stored = content.pop("checksum")
    digest = hashlib.sha256(canonical_json(content).encode()).hexdigest()
    assert stored == "sha256:" + digest == gains_checksum(_load(path))


@settings(max_examples=60, deadline=None)
@given(q=positive, r=positive)
def test_k_is_sqrt_q_over_r_as_control_lqr_gives_for_a_zero_a(q: float, r: float) -> None:
    import control

    gain, _, _ = control.lqr(np.zeros((1, 1)), np.eye(1), q * np.eye(1), r * np.eye(1))
    assert lqr_gain(q, r) == pytest.approx(float(gain[0, 0]), rel=1e-8)
    assert GainSet(q=(q, q), r=(r, r)).k[1] == pytest.approx(float(gain[0, 0]), rel=1e-8)


def test_paper_k_is_14_1421() -> None:
    assert paper_gains().k == pytest.approx((14.1421, 14.1421), abs=5e-5)


def test_make_provenance_hashes_the_inputs(tmp_path: Path) -> None:
    model = tmp_path / "model.yaml"
    model.write_text("a: 1\n")
    walk = tmp_path / "walk.csv"
    walk.write_bytes(b"time,x\n0,1\n")
    provenance = make_provenance(
        study="studies/paper.yaml",
        model_path=model,
        trajectory_paths=[walk],
        objective={"name": "mean_abs_error_cm", "value": 0.4},
        holdout_metrics={"mean_abs_ex_cm": 0.3},
    )
    assert provenance["model_sha256"] == hashlib.sha256(b"a: 1\n").hexdigest()
    assert provenance["trajectories_sha256"] == {
        str(walk): hashlib.sha256(walk.read_bytes()).hexdigest()
    }
    assert provenance["created_utc"].endswith("Z")
    path = tmp_path / "gains.yaml"
    save_gains(replace(paper_gains(), provenance=provenance), path)
    assert _load(path).provenance == provenance
    with pytest.raises(ConfigError, match="cannot hash"):
        make_provenance(model_path=tmp_path / "missing.yaml")


# --- rejections --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda c: c.update(contoller="pid"),
            r"unknown key 'contoller' \(did you mean 'controller'\?\)",
        ),
        (
            lambda c: c["observer"].update(betas=[1.0]),
            r"observer: unknown key 'betas' \(did you mean 'beta'\?\)",
        ),
        (
            lambda c: c["limits"].update(max_linear_speed=1.0),
            r"did you mean 'max_linear_speed_m_s'",
        ),
        (lambda c: c["safety"].update(forcd=True), r"did you mean 'forced'"),
        (
            lambda c: c.update(sample_rate_hz=True),
            r"sample_rate_hz: expected a number, found a boolean",
        ),
        (
            lambda c: c["setpoint"].update(x_m="0.5"),
            r"setpoint.x_m: expected a number, found str '0.5'",
        ),
        (lambda c: c["lqr"].update(Q=[200.0]), r"lqr.Q: expected a list of 2 numbers"),
        (lambda c: c["lqr"].update(R=1.0), r"lqr.R: expected a list of 2 numbers, found float"),
        (
            lambda c: c["observer"].update(beta=[1.0, float("nan"), 1.0, 2.0]),
            r"observer.beta\[1\]: must be finite, found nan",
        ),
        (
            lambda c: c["setpoint"].update(y_m=float("inf")),
            r"setpoint.y_m: must be finite, found inf",
        ),
        (lambda c: c["lqr"].update(Q=[0.0, 200.0]), r"lqr.Q\[0\]: must be > 0, found 0"),
        (lambda c: c["lqr"].update(R=[1.0, -1.0]), r"lqr.R\[1\]: must be > 0, found -1"),
        (
            lambda c: c["observer"].update(beta=[1.0, 0.0, 1.0, 2.0]),
            r"observer.beta\[1\]: must be > 0",
        ),
        (lambda c: c.update(sample_rate_hz=0), r"sample_rate_hz: must be > 0, found 0"),
        (lambda c: c["setpoint"].update(x_m=-0.5), r"setpoint.x_m: must be > 0"),
        (
            lambda c: c["limits"].update(min_x_m=0.6),
            r"limits.min_x_m = 0.6 must be below setpoint.x_m = 0.5",
        ),
        (
            lambda c: c["limits"].update(max_angular_speed_rad_s=0.0),
            r"max_angular_speed_rad_s: must be > 0",
        ),
        (
            lambda c: c["observer"].update(form="discreet"),
            r"observer.form 'discreet' is unknown \(did you mean 'discrete'\?\)",
        ),
        (lambda c: c.update(controller="mpc"), r"controller 'mpc' is unknown"),
        (
            lambda c: c.update(schema="mrba-tune/gains/4"),
            r"schema is 'mrba-tune/gains/4'; this toolkit reads 'mrba-tune/gains/3'",
        ),
        (
            lambda c: c["observer"].update(input="applyed"),
            r"observer.input 'applyed' is unknown \(did you mean 'applied'\?\)",
        ),
        (lambda c: c["observer"].pop("input"), r"observer: required key 'input' missing"),
        (lambda c: c.pop("actuator"), r"required key 'actuator' missing"),
        (
            lambda c: c["actuator"].update(delay_samples=-1),
            r"actuator.delay_samples: must be >= 0",
        ),
        (
            lambda c: c["actuator"].update(drive={"kind": "ideal"}),
            r"actuator.drive: required key 'rate_hz' missing",
        ),
        (
            lambda c: c["actuator"].update(
                drive={**DRIVE_PRESETS["default"].to_dict(), "rate_hz": 300.0}
            ),
            r"actuator.drive: drive rate_hz = 300.0 must be a whole multiple",
        ),
        (
            lambda c: c["actuator"].update(wheels={**WHEELS.to_dict(), "inertia": [0.5, 0.0]}),
            r"actuator.wheels.inertia\[1\]: must be > 0",
        ),
        (
            lambda c: c["limits"].update(max_linear_speed_m_s=2.5),
            r"limits.max_linear_speed_m_s = 2.5 is above the hard ceiling 2.0",
        ),
        (
            lambda c: c["limits"].update(max_angular_speed_rad_s=3.01),
            r"limits.max_angular_speed_rad_s = 3.01 is above the hard ceiling 3.0",
        ),
        (
            lambda c: c["lqr"].update(K=[15.0, 14.142135623730951]),
            r"lqr.K = .* is inconsistent with sqrt\(Q / R\)",
        ),
        (lambda c: c.pop("lqr"), r"required key 'lqr' missing"),
        (lambda c: c["setpoint"].pop("y_m"), r"setpoint: required key 'y_m' missing"),
        (lambda c: c.pop("checksum"), r"'checksum' missing"),
        (lambda c: c.update(checksum="md5:1234"), r"checksum: expected 'sha256:' and 64"),
        (
            lambda c: c.update(
                pid={
                    "kp": [1.0, 1.0],
                    "ki": [0.0, 0.0],
                    "kd": [0.0, 0.0],
                    "derivative_filter_hz": 20.0,
                }
            ),
            r"'pid' section is present but controller is 'proposed'",
        ),
        (
            lambda c: c.update(controller="pid"),
            r"controller is 'pid' but the 'pid' section is missing",
        ),
        (lambda c: c["safety"].update(forced=True), r"forced: true needs a non-empty 'reason'"),
        (lambda c: c["safety"].update(passed=False), r"passed: false without forced: true"),
        (
            lambda c: c["safety"].update(delay_samples=1.0),
            r"delay_samples: expected an integer, found float",
        ),
        (lambda c: c["safety"].update(margin=1.0), r"safety.margin: must be below 1"),
        (lambda c: c["safety"].update(margin=-0.1), r"safety.margin: must be >= 0"),
        (
            lambda c: c["provenance"].update(when=[1, float("nan")]),
            r"provenance.when\[1\]: must be finite",
        ),
    ],
)
def test_each_malformed_gain_file_is_refused_with_its_reason(
    saved: tuple[Path, dict[str, Any]], edit: Any, message: str
) -> None:
    path, content = saved
    edit(content)
    _write(path, content)
    with pytest.raises(ConfigError, match=message) as caught:
        _load(path)
    assert str(path) in str(caught.value)
    assert "\n" not in str(caught.value)


def test_pid_filter_above_nyquist_and_negative_gains_are_refused(tmp_path: Path) -> None:
    pid = PidGains(kp=(8.0, 8.0), ki=(20.0, 20.0), kd=(0.1, 0.1), derivative_filter_hz=20.0)
    path = tmp_path / "pid.yaml"
    save_gains(GainSet(controller="pid", pid=pid), path)
    content = yaml.safe_load(path.read_text())
    content["pid"]["derivative_filter_hz"] = 100.0
    with pytest.raises(ConfigError, match=r"below the Nyquist frequency 100.0 Hz"):
        _load(_write(path, content))
    content["pid"]["derivative_filter_hz"] = 20.0
    content["pid"]["ki"] = [-1.0, 0.0]
    with pytest.raises(ConfigError, match=r"pid.ki\[0\]: must be >= 0, found -1"):
        _load(_write(path, content))


def test_a_hand_edited_file_fails_its_checksum_and_says_how_to_fix_it(
    saved: tuple[Path, dict[str, Any]],
) -> None:
    path, _ = saved
    text = path.read_text().replace("max_linear_speed_m_s: 2.0", "max_linear_speed_m_s: 1.5")
    path.write_text(text)
    with pytest.raises(GainFileChecksumError, match="checksum mismatch") as caught:
        _load(path)
    assert "mrba-tune tune" in str(caught.value)
    assert "--accept-edits" in str(caught.value)
    # Re-reading without the checksum shows the edit is otherwise valid.
    assert _load(path, verify_checksum=False).limits.max_linear_speed_m_s == 1.5


def test_an_equal_value_written_differently_keeps_the_checksum(
    saved: tuple[Path, dict[str, Any]],
) -> None:
    path, _ = saved
    path.write_text(path.read_text().replace("sample_rate_hz: 200.0", "sample_rate_hz: 200"))
    assert _load(path).sample_rate_hz == 200.0


@pytest.mark.parametrize(
    ("replacement", "message"),
    [
        (
            "sample_rate_hz: !!float 200",
            "YAML tags such as 'tag:yaml.org,2002:float' are not allowed",
        ),
        (
            "sample_rate_hz: !!python/object/apply:os.system ['true']",
            "could not determine a constructor for the tag 'tag:yaml.org,2002:python/object",
        ),
        ("sample_rate_hz: [200.0", "invalid YAML at line 7"),
        ("sample_rate_hz: &rate 200.0", "YAML anchors and aliases are not allowed"),
    ],
)
def test_yaml_tags_and_anchors_are_refused(
    saved: tuple[Path, dict[str, Any]], replacement: str, message: str
) -> None:
    path, _ = saved
    path.write_text(path.read_text().replace("sample_rate_hz: 200.0", replacement))
    with pytest.raises(ConfigError, match=message):
        _load(path)


def test_yaml_aliases_are_refused(saved: tuple[Path, dict[str, Any]]) -> None:
    path, _ = saved
    text = path.read_text().replace("x_m: 0.5", "x_m: &x 0.5").replace("y_m: 0.0", "y_m: *x")
    path.write_text(text)
    with pytest.raises(ConfigError, match="aliases/anchors are not allowed"):
        _load(path)


def test_a_missing_or_non_mapping_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="file not found"):
        _load(tmp_path / "none.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(ConfigError, match="expected a mapping, found list"):
        _load(tmp_path / "list.yaml")


# --- safety: refusal, --force and its record ----------------------------------------------------


def test_unsafe_gains_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    delay = max_stable_delay(paper_gains()) + 1
    with pytest.raises(UnsafeGainsError, match="refused: the gains fail the safety check"):
        save_gains(paper_gains(), path, delay_samples=delay)
    assert not path.exists()
    with pytest.raises(ConfigError, match="needs a reason"):
        save_gains(paper_gains(), path, delay_samples=delay, force=True, reason="  ")
    assert list(tmp_path.iterdir()) == []


def test_a_failed_save_keeps_the_previous_file(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    save_gains(paper_gains(), path)
    before = path.read_text()
    with pytest.raises(UnsafeGainsError):
        save_gains(replace(paper_gains(), observer_form="continuous"), path)
    assert path.read_text() == before


def test_forced_gains_are_recorded_and_load_with_a_loud_warning(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    unsafe = replace(paper_gains(), observer_form="continuous")
    written = save_gains(unsafe, path, force=True, reason="bench test without a user")
    content = yaml.safe_load(path.read_text())
    assert content["safety"]["forced"] is True
    assert content["safety"]["passed"] is False
    assert content["safety"]["reason"] == "bench test without a user"
    with pytest.warns(ForcedGainsWarning, match="FAILED the safety check.*bench test"):
        loaded = _load(path)
    assert loaded == written and loaded.observer_form == "continuous"


def test_force_on_safe_gains_records_nothing_forced(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    written = save_gains(paper_gains(), path, force=True, reason="habit")
    assert written.safety == replace(written.safety, forced=False, passed=True, reason="")
    assert _load(path) == written


def test_a_file_claiming_to_be_safe_but_failing_the_check_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    unsafe = prepare_gains(
        replace(paper_gains(), observer_form="continuous"), "x", force=True, reason="r"
    )
    write_gain_file(replace(unsafe, safety=SafetyRecord()), path)
    with pytest.raises(UnsafeGainsError, match="says its gains passed.*fails"):
        _load(path)


def test_malformed_in_memory_gains_are_a_config_error_before_any_check(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"lqr.Q\[0\]: must be finite"):
        save_gains(replace(paper_gains(), q=(math.nan, 1.0)), tmp_path / "g.yaml")
    with pytest.raises(ConfigError, match="provenance.when: expected plain data"):
        save_gains(replace(paper_gains(), provenance={"when": {1, 2}}), tmp_path / "g.yaml")
    assert list(tmp_path.iterdir()) == []


# --- version 2: the recorded actuator, the recomputed safety check, the v1 load rule ----------


def _paper_loop_radius(delay_samples: int) -> float:
    """Spectral radius of one axis of the paper's loop, written out here independently: error
    e[k+1] = e[k] + h v[k - n], v = -k e - d_hat, discrete LESO fed the computed v
    (x_hat += h (v + d_hat) - beta_1 (x_hat - e), d_hat -= beta_2 (x_hat - e)); n = 0 or 1."""
    h, k, b1, b2 = 1 / 200, math.sqrt(200.0), 1.0, 200.0 / 3.0
    # state (e, x_hat, d_hat[, v[k-1]])
    rows = [
        [1 - h * k, 0.0, -h],
        [b1 - h * k, 1 - b1, 0.0],
        [b2, -b2, 1.0],
    ]
    if delay_samples == 1:
        rows = [[1.0, 0.0, 0.0, h], [*rows[1], 0.0], [*rows[2], 0.0], [-k, 0.0, -1.0, 0.0]]
    radius = float(max(abs(np.linalg.eigvals(np.array(rows)))))
    assert radius == pytest.approx((0.9293, 0.9305)[delay_samples], abs=5e-5)  # issue 10
    return radius


def _resign(path: Path, content: dict[str, Any]) -> Path:
    """Write ``content`` with a checksum computed here, independently of the toolkit: SHA-256
    of the key-sorted compact JSON of everything but the checksum."""
    body = {key: value for key, value in content.items() if key != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    content["checksum"] = "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()
    path.write_text(yaml.safe_dump(content, sort_keys=False))
    return path


def test_the_actuator_section_round_trips_and_the_check_uses_it(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    gains = replace(paper_gains(observer_input="applied"), drive=FAST_DRIVE, wheels=WHEELS)
    with pytest.raises(UnsafeGainsError, match="disk margin 0.503 < 0.536"):
        save_gains(replace(gains, drive=DRIVE_PRESETS["paper"]), path)
    written = save_gains(gains, path)
    content = yaml.safe_load(path.read_text())
    assert content["observer"]["input"] == "applied"
    assert content["actuator"] == {
        "delay_samples": 0,
        "drive": FAST_DRIVE.to_dict(),
        "wheels": {
            "inertia": [0.5, 0.55],
            "input_gain": [0.925, 0.925],
            "viscous_friction": [2.0, 2.1],
        },
    }
    safety = content["safety"]
    assert safety["delay_samples"] == 0 and safety["actuator_included"] is True
    assert safety["spectral_radius"] == pytest.approx(_paper_loop_radius(0), abs=1e-12)
    assert isinstance(safety["actuator_spectral_radius"], float)
    loaded = _load(path)
    assert loaded == written
    assert (loaded.drive, loaded.wheels, loaded.delay_samples) == (
        FAST_DRIVE,
        WHEELS,
        0,
    )
    # Fed the computed v (the paper read literally), the same gains at one sample of delay fail
    # with this loop: they are stable with it up to 1 sample, not the 2 the check asks for.
    with pytest.raises(UnsafeGainsError, match="with 2 samples of delay"):
        save_gains(replace(gains, observer_input="command", delay_samples=1), tmp_path / "l.yaml")


def test_a_slow_recorded_drive_makes_the_same_gains_unsafe(tmp_path: Path) -> None:
    # The 30 rad/s loop of the first release leaves the paper's gains no delay margin (issue 10:
    # a first-order lag needs about 80 rad/s at one sample): refused, while the ideal passes.
    slow = replace(paper_gains(), drive=DRIVE_PRESETS["pi-200hz"], wheels=WHEELS)
    with pytest.raises(UnsafeGainsError, match="wheel-speed loop"):
        save_gains(slow, tmp_path / "slow.yaml")
    save_gains(replace(slow, wheels=None), tmp_path / "no_wheels.yaml")  # ideal: no loop to check
    save_gains(replace(slow, drive=DRIVE_PRESETS["ideal"]), tmp_path / "ideal.yaml")


def test_the_margin_floor_cannot_be_lowered(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    with pytest.raises(ConfigError, match="margin = 0.001 is below the floor 0.005"):
        save_gains(paper_gains(), path, margin=0.001)
    save_gains(paper_gains(), path)
    content = yaml.safe_load(path.read_text())
    assert content["safety"]["margin"] == SAFETY_MARGIN_FLOOR == 0.005
    content["safety"]["margin"] = 0.0001
    with pytest.raises(ConfigError, match=r"safety.margin = 0.0001 is below the floor 0.005"):
        _load(_resign(path, content))
    # A file may raise it: at 0.08 the paper's radius 0.9293 > 0.92 fails, so the file is unsafe.
    content["safety"]["margin"] = 0.08
    with pytest.raises(UnsafeGainsError, match=r"0.9293 > 0.9200"):
        _load(_resign(path, content))


@pytest.mark.parametrize(
    ("edit", "error", "message"),
    [
        (
            lambda c: c["safety"].update(spectral_radius=0.5),
            ConfigError,
            r"safety.spectral_radius = 0.5 differs from the recomputed 0.929289",
        ),
        (
            lambda c: c["safety"].update(spectral_radius=c["safety"]["spectral_radius"] + 2e-6),
            ConfigError,
            r"safety.spectral_radius = .* \(tolerance 1e-06\)",
        ),
        (
            lambda c: c["safety"].update(max_stable_delay=40),
            ConfigError,
            r"safety.max_stable_delay = 40 differs from the recomputed",
        ),
        (
            lambda c: c["safety"].update(actuator_included=True),
            ConfigError,
            r"safety.actuator_included = True differs from the recomputed False",
        ),
        (
            lambda c: c["safety"].update(actuator_spectral_radius=0.9),
            ConfigError,
            r"safety.actuator_spectral_radius = 0.9 differs from the recomputed None",
        ),
        (
            lambda c: c["safety"].update(delay_samples=1),
            ConfigError,
            r"safety.delay_samples = 1 differs from actuator.delay_samples = 0",
        ),
        # The delay the controller accounts for moves past the largest stable delay: the
        # recomputed check fails although the file still says passed.
        (
            lambda c: (
                c["actuator"].update(delay_samples=c["safety"]["max_stable_delay"] + 1),
                c["safety"].update(delay_samples=c["safety"]["max_stable_delay"] + 1),
            ),
            UnsafeGainsError,
            r"safety.passed: the file says its gains passed the safety check, but the check "
            r"recomputed from its gains and actuator fails",
        ),
    ],
)
def test_edited_and_re_signed_safety_claims_are_refused(
    saved: tuple[Path, dict[str, Any]], edit: Any, error: type[Exception], message: str
) -> None:
    path, content = saved
    edit(content)
    _resign(path, content)
    with pytest.raises(error, match=message) as caught:
        _load(path)
    assert not isinstance(caught.value, GainFileChecksumError)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_a_forced_file_re_signed_as_passed_is_refused_as_unsafe(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    save_gains(replace(paper_gains(), observer_form="continuous"), path, force=True, reason="r")
    content = yaml.safe_load(path.read_text())
    content["safety"].update(passed=True, forced=False)
    del content["safety"]["reason"]
    with pytest.raises(UnsafeGainsError, match=r"safety.passed: .*observer \(continuous form\)"):
        _load(_resign(path, content))
    # ... and a file whose gains pass cannot claim to have failed either.
    save_gains(paper_gains(), path)
    content = yaml.safe_load(path.read_text())
    content["safety"].update(passed=False, forced=True, reason="r")
    with pytest.raises(ConfigError, match=r"says its gains failed .* recomputed check passes"):
        _load(_resign(path, content))


def test_an_edited_recorded_drive_is_caught_by_the_recomputed_check(tmp_path: Path) -> None:
    path = tmp_path / "gains.yaml"
    save_gains(replace(paper_gains(), drive=FAST_DRIVE, wheels=WHEELS), path)
    content = yaml.safe_load(path.read_text())
    content["actuator"]["drive"]["bandwidth_rad_s"] = 30.0  # what the file was not checked for
    with pytest.raises(UnsafeGainsError, match="wheel-speed loop"):
        _load(_resign(path, content))
    content["actuator"]["drive"]["bandwidth_rad_s"] = 1000.0  # safe, but not what was claimed
    with pytest.raises(ConfigError, match=r"safety.actuator_spectral_radius = .* differs"):
        _load(_resign(path, content))


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("  y_m: 0.0\n", "  y_m: 0.0\n  x_m: 0.6\n", "x_m"),
        ("controller: proposed\n", "controller: proposed\ncontroller: pid\n", "controller"),
        ("  passed: true\n", "  passed: true\n  passed: true\n", "passed"),
    ],
)
def test_a_duplicated_key_is_refused_naming_the_key(
    saved: tuple[Path, dict[str, Any]], old: str, new: str, key: str
) -> None:
    path, _ = saved
    text = path.read_text()
    assert old in text
    edited = text.replace(old, new, 1)
    line = edited.splitlines().index(new.splitlines()[-1], text.splitlines().index(old[:-1]) + 1)
    path.write_text(edited)
    pattern = rf"duplicated key '([a-z_]+\.)?{key}' at line {line + 1}"
    with pytest.raises(ConfigError, match=pattern) as caught:
        _load(path)
    assert "\n" not in str(caught.value) and str(path) in str(caught.value)


def test_the_gain_file_loader_refuses_duplicated_keys_on_its_own(
    saved: tuple[Path, dict[str, Any]], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Were the shared YAML reader to accept duplicated keys, the gain file's own loader still
    # refuses them.
    import mrba_tune.fileio

    monkeypatch.setattr(
        mrba_tune.fileio, "read_yaml", lambda path: yaml.safe_load(Path(path).read_text())
    )
    path, _ = saved
    text = path.read_text()
    path.write_text(text.replace("  y_m: 0.0\n", "  y_m: 0.0\n  y_m: 0.3\n", 1))
    line = path.read_text().splitlines().index("  y_m: 0.3") + 1
    with pytest.raises(ConfigError, match=rf"duplicated key 'y_m' at line {line}: a gain file"):
        _load(path)


def _v1_content() -> dict[str, Any]:
    """A version 1 gain file's content, laid out by hand as the first release wrote it."""
    return {
        "schema": "mrba-tune/gains/1",
        "controller": "proposed",
        "sample_rate_hz": 200.0,
        "setpoint": {"x_m": 0.5, "y_m": 0.0},
        "lqr": {"Q": [200.0, 200.0], "R": [1.0, 1.0], "K": [math.sqrt(200.0)] * 2},
        "observer": {"form": "discrete", "beta": [1.0, 200.0 / 3.0, 1.0, 200.0 / 3.0]},
        "limits": {"max_linear_speed_m_s": 2.0, "max_angular_speed_rad_s": 3.0, "min_x_m": 0.15},
        "safety": {
            "passed": True,
            "forced": False,
            "delay_samples": 0,
            "margin": 0.005,
            "extra_delay_samples": 1,
            "actuator_included": True,
            "spectral_radius": _paper_loop_radius(0),  # 0.9293, the check value
            "max_stable_delay": 2,
        },
        "provenance": {"toolkit_version": "0.1.0"},
    }


def test_a_version_1_file_loads_by_the_documented_rule(tmp_path: Path) -> None:
    path = _resign(tmp_path / "v1.yaml", _v1_content())
    with pytest.warns(
        LegacyGainFileWarning, match="observer.input = command.*no actuator recorded"
    ):
        gains = _load(path)
    assert gains.observer_input == "command"
    assert (gains.delay_samples, gains.drive, gains.wheels) == (0, None, None)
    assert gains.q == (200.0, 200.0) and gains.safety.spectral_radius == _paper_loop_radius(0)
    # The same file at 1 sample of delay passed the first release's check; the margins refuse
    # it (phase margin 29.2 deg, gain margin 4.3 dB, disk margin 0.383 at one sample).
    late = _v1_content()
    late["safety"].update(delay_samples=1, spectral_radius=_paper_loop_radius(1))
    with (
        pytest.raises(UnsafeGainsError, match=r"phase margin 29\.2 deg < 30 deg"),
        pytest.warns(LegacyGainFileWarning),
    ):
        _load(_resign(tmp_path / "v1_late.yaml", late))
    # A v1 file is held to its claims too, and to its checksum.
    content = _v1_content()
    content["safety"]["spectral_radius"] = 0.8
    with (
        pytest.raises(ConfigError, match="safety.spectral_radius = 0.8 differs"),
        pytest.warns(LegacyGainFileWarning),
    ):
        _load(_resign(path, content))
    path.write_text(path.read_text().replace("min_x_m: 0.15", "min_x_m: 0.2"))
    with pytest.raises(GainFileChecksumError, match="checksum mismatch"):
        _load(path)
    content = _v1_content()
    content["observer"]["input"] = "applied"  # v1 had no such key
    with pytest.raises(ConfigError, match="observer: unknown key 'input'"):
        _load(_resign(path, content))
