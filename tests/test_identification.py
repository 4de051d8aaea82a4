"""Identification on known truth: simulate with chosen parameters, fit, recover them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mrba_tune.data.logs import DriveLog
from mrba_tune.errors import ConfigError
from mrba_tune.ident.fit import (
    FitResult,
    _build_rollout,
    equation_error_estimate,
    identify,
    parse_fixes,
)
from mrba_tune.ident.motor_model import MotorModel, Parameter
from mrba_tune.ident.synthetic import (
    REFERENCE_WHEELS,
    make_log,
    reference_model,
    to_drive_log,
)


def _logs(seed: int, model: MotorModel | None = None, duration: float = 30.0) -> list[DriveLog]:
    rng = np.random.default_rng(seed)
    model = model or reference_model()
    kinds = [("steps", "ramps"), ("prbs", "chirp")]
    return [
        to_drive_log(make_log(rng, model, duration, 200.0, k, "velocity"), f"seed{seed}-{j}")
        for j, k in enumerate(kinds)
    ]


TRUE_GAINS = {"left.input_gain": 1.42, "right.input_gain": 1.38}


@pytest.mark.parametrize("seed", [11, 12])
def test_free_parameters_within_2_percent_of_truth(seed: int) -> None:
    fit = identify(_logs(seed), fixes=TRUE_GAINS, starts=1)
    for channel, truth in REFERENCE_WHEELS.items():
        for name, value in truth.items():
            estimate = fit.parameters[channel][name]
            assert estimate.value == pytest.approx(value, rel=0.02), f"{channel}.{name}"
            if not estimate.fixed:
                # The truth should lie within a few standard errors (white noise here).
                assert abs(estimate.value - value) < 5 * estimate.stderr
    assert fit.scale["default"] is False
    assert all(v["fit_percent"] > 95 for v in fit.fit.values())


def test_default_scale_is_explicit_and_keeps_the_ratios() -> None:
    fit = identify(_logs(13)[:1], starts=1)
    assert fit.scale["default"] is True and "input_gain = 1" in fit.scale["note"]
    left = fit.parameters["left"]
    assert left["input_gain"].fixed and left["input_gain"].value == 1.0
    truth = REFERENCE_WHEELS["left"]
    for name in ("inertia", "viscous_friction", "coulomb_friction"):
        assert left[name].value == pytest.approx(truth[name] / truth["input_gain"], rel=0.02)
    model = fit.to_motor_model()
    assert model.extra["identification"]["scale"]["default"] is True


def test_dead_zone_structure_recovers_the_dead_zone() -> None:
    model = reference_model()
    channels = {
        c: dataclasses.replace(
            ch, parameters={**ch.parameters, "dead_zone": Parameter(0.8, 0.0, "V", True)}
        )
        for c, ch in model.channels.items()
    }
    truth = dataclasses.replace(model, channels=channels, structure="first-order-dead-zone")
    fit = identify(
        _logs(14, truth, duration=20.0), "first-order-dead-zone", fixes=TRUE_GAINS, starts=1
    )
    assert fit.parameters["left"]["dead_zone"].value == pytest.approx(0.8, rel=0.05)
    assert fit.parameters["right"]["inertia"].value == pytest.approx(0.75, rel=0.02)


def test_coupled_structure_needs_base_mass_and_a_torque_scale() -> None:
    logs = _logs(15, duration=5.0)
    with pytest.raises(ConfigError, match="base mass and one torque scale"):
        identify(logs, "coupled", fixes={"base_mass": 100.0})
    with pytest.raises(ConfigError, match="base mass"):
        identify(logs, "coupled", fixes={"input_gain": 1.0})


def test_coupled_structure_recovers_yaw_inertia_and_gains() -> None:
    truth = reference_model("coupled")
    fit = identify(
        _logs(16, truth, duration=20.0),
        "coupled",
        fixes={"base_mass": 100.0, "left.input_gain": 1.42},
        starts=1,
    )
    assert fit.parameters["coupling"]["yaw_inertia"].value == pytest.approx(12.0, rel=0.02)
    assert fit.parameters["right"]["input_gain"].value == pytest.approx(1.38, rel=0.02)
    assert fit.parameters["left"]["viscous_friction"].value == pytest.approx(3.1, rel=0.02)
    model = fit.to_motor_model()
    assert model.coupling_values()["yaw_inertia"] == pytest.approx(12.0, rel=0.02)
    assert model.sample(np.random.default_rng(0)).structure == "coupled"


def test_sensitivity_jacobian_equals_finite_differences() -> None:
    log = _logs(17, duration=3.0)[0].channel("left")
    names = tuple(f"left.{n}" for n in REFERENCE_WHEELS["left"])
    p = np.array([0.7, 1.3, 2.9, 1.2, 0.05])
    for position in (False, True):
        rollout = _build_rollout("first-order", ("left",), names, position, {})
        x0 = np.array([0.5, 0.1]) if position else np.array([0.5])
        _, sens = rollout.simulate_with_sensitivity(log, p, x0)
        z = np.concatenate([x0, p])
        for k in range(z.size):
            step = 1e-6 * max(1.0, abs(z[k]))
            up, down = z.copy(), z.copy()
            up[k] += step
            down[k] -= step
            nx = x0.size
            diff = (
                rollout.simulate(log, up[nx:], up[:nx])
                - rollout.simulate(log, down[nx:], down[:nx])
            ) / (2 * step)
            np.testing.assert_allclose(sens[:, :, k], diff, rtol=1e-4, atol=1e-6)


def test_equation_error_estimate_is_a_good_start() -> None:
    logs = _logs(18)
    estimate = equation_error_estimate(
        logs, "left", {"input_gain": 1.42}, dict.fromkeys(REFERENCE_WHEELS["left"], "")
    )
    for name in ("inertia", "viscous_friction"):
        assert estimate[name] == pytest.approx(REFERENCE_WHEELS["left"][name], rel=0.2)


def test_unexcited_log_warns_about_identifiability() -> None:
    t = np.arange(2000) / 200.0
    model = reference_model()
    volts = np.full((2000, 2), 12.0)
    from mrba_tune.ident.synthetic import simulate_truth

    speed, _ = simulate_truth(t, volts, model, substeps=1)
    speed += 0.05 * np.random.default_rng(0).standard_normal(speed.shape)
    log = DriveLog("constant.csv", t, volts, speed, "velocity", ("left", "right"))
    fit = identify([log], fixes=TRUE_GAINS, starts=1)
    flagged = [w for w in fit.warnings if any(k in w for k in ("correlated", "poorly", "singular"))]
    assert flagged


def test_fix_names_are_checked_with_a_suggestion() -> None:
    with pytest.raises(ConfigError, match="did you mean 'inertia'"):
        parse_fixes({"inertai": 1.0}, "first-order", ("left", "right"))
    assert parse_fixes({"input_gain": 2.0}, "first-order", ("left", "right")) == {
        "left.input_gain": 2.0,
        "right.input_gain": 2.0,
    }
    with pytest.raises(ConfigError, match="must be >="):
        parse_fixes({"inertia": -1.0}, "first-order", ("axis",))
    with pytest.raises(ConfigError, match="unknown model structure"):
        identify(_logs(19, duration=2.0), "second-order")


def test_fit_result_and_model_file_round_trip(tmp_path: object) -> None:
    fit = identify(_logs(20, duration=5.0), fixes=TRUE_GAINS, starts=2, loss="soft_l1")
    again = FitResult.from_dict(fit.to_dict())
    assert again == fit
    model = fit.to_motor_model()
    assert MotorModel.from_dict(model.to_dict()) == model
    left = model.channels["left"]
    assert left.covariance_names == (
        "inertia",
        "viscous_friction",
        "coulomb_friction",
        "torque_offset",
    )
    cov = np.array(left.covariance)
    np.testing.assert_allclose(
        np.sqrt(np.diag(cov)), [left.parameters[n].stderr for n in left.covariance_names]
    )


def test_counts_log_is_fitted_on_position_to_truth() -> None:
    rng = np.random.default_rng(21)
    synthetic = make_log(rng, reference_model(), 12.0, 200.0, ("mixed", "ramps"), "counts")
    log = to_drive_log(synthetic, "counts.parquet")
    assert log.measured == "position" and log.source_kind == "counts"
    fit = identify([log], fixes=TRUE_GAINS, starts=1)
    assert fit.measured == "position"
    for channel, truth in REFERENCE_WHEELS.items():
        for name, value in truth.items():
            assert fit.parameters[channel][name].value == pytest.approx(value, rel=0.02)


@pytest.mark.parametrize(
    ("column_map", "axis"),
    [
        ({"position": "x_m"}, "linear"),
        ({"velocity": "speed_m_s"}, "linear"),
        ({"velocity": "v [m/s]", "voltage": "u"}, "linear"),
        ({"position_left": "q (m)"}, "linear"),
        ({"position": "qm"}, "rotary"),  # no unit word: 'qm' is a name, not metres
        ({"velocity": "w_rad_s"}, "rotary"),
        ({"voltage": "u_m"}, "rotary"),  # only motion columns declare the axis
        ({}, "rotary"),
    ],
)
def test_declared_axis_from_column_units(column_map, axis):
    from mrba_tune.ident.fit import declared_axis

    found, note = declared_axis(column_map)
    assert found == axis
    assert ("axis taken as linear" in note) == (axis == "linear")


def test_declared_axis_conflict_is_refused():
    from mrba_tune.errors import ConfigError
    from mrba_tune.ident.fit import declared_axis

    with pytest.raises(ConfigError, match="declare both kinds of axis"):
        declared_axis({"position_left": "x_m", "position_right": "q_rad"})
