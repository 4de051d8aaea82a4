"""Validation on known truth: fit %, residual tests that pass for the true structure and fail
for a structure without Coulomb friction, and the result round trip."""

from __future__ import annotations

import numpy as np
import pytest

from mrba_tune.ident.fit import fit_percent, identify
from mrba_tune.ident.synthetic import make_log, reference_model, to_drive_log
from mrba_tune.ident.validation import (
    ValidationResult,
    allowed_outside,
    cross_correlation,
    validate,
)

GAINS = {"left.input_gain": 1.42, "right.input_gain": 1.38}


def test_fit_percent_matches_the_hand_value() -> None:
    y = np.array([1.0, 2.0, 3.0, 4.0])
    y_hat = np.array([1.0, 2.0, 3.0, 5.0])
    # ||y - y_hat|| = 1, ||y - mean|| = sqrt(5)
    assert fit_percent(y, y_hat) == pytest.approx(100 * (1 - 1 / np.sqrt(5)))
    assert fit_percent(y, y) == 100.0


def test_allowed_outside_is_the_binomial_one_percent_count() -> None:
    assert allowed_outside(25) == 2
    assert allowed_outside(26) == 2
    assert allowed_outside(1) == 1


def test_cross_correlation_finds_a_delayed_copy() -> None:
    rng = np.random.default_rng(0)
    u = rng.standard_normal(5000)
    e = np.roll(u, 3)
    r = cross_correlation(e, u, 10)
    assert int(np.argmax(np.abs(r))) == 3 and r[3] > 0.99


@pytest.fixture(scope="module")
def data() -> tuple[list, list]:
    rng = np.random.default_rng(5)
    model = reference_model()
    estimation = [
        to_drive_log(make_log(rng, model, 30.0, 200.0, k, "velocity"), f"est{j}")
        for j, k in enumerate([("steps", "ramps"), ("prbs", "chirp")])
    ]
    held_out = [
        to_drive_log(make_log(rng, model, 30.0, 200.0, ("mixed", "ramps"), "velocity"), "val")
    ]
    return estimation, held_out


def test_true_structure_passes_and_no_coulomb_structure_fails(data: tuple[list, list]) -> None:
    estimation, held_out = data
    right = validate(identify(estimation, fixes=GAINS, starts=1).to_motor_model(), held_out)
    assert right.passed
    for channel in right.channels:
        assert channel.fit_percent_free_run > 95
        assert channel.horizon_samples == 20
    wrong_fit = identify(estimation, fixes={**GAINS, "coulomb_friction": 0.0}, starts=1)
    wrong = validate(wrong_fit.to_motor_model(), held_out)
    assert not wrong.passed
    for channel in wrong.channels:
        assert not (channel.whiteness.passed and channel.cross_correlation.passed)


def test_noise_free_one_step_prediction_is_exact() -> None:
    rng = np.random.default_rng(6)
    model = reference_model()
    log = to_drive_log(make_log(rng, model, 5.0, 200.0, ("prbs",), "velocity", noise_rad_s=0.0))
    result = validate(model, [log], horizon_samples=1)
    for channel in result.channels:
        assert channel.fit_percent_k_step == pytest.approx(100.0, abs=1e-6)
        assert channel.fit_percent_free_run == pytest.approx(100.0, abs=1e-4)


def test_validation_result_round_trip(data: tuple[list, list]) -> None:
    _, held_out = data
    result = validate(reference_model(), held_out)
    metrics_only = ValidationResult.from_dict(result.to_dict())
    assert metrics_only.channels == result.channels and metrics_only.traces == ()
    full = ValidationResult.from_dict(result.to_dict(include_traces=True))
    np.testing.assert_allclose(
        full.traces[0].simulated_speed_rad_s, result.traces[0].simulated_speed_rad_s
    )
    np.testing.assert_array_equal(
        np.isnan(full.traces[0].predicted_speed_rad_s),
        np.isnan(result.traces[0].predicted_speed_rad_s),
    )


def test_constant_speed_log_gives_null_fit_percent_in_json() -> None:
    import json

    from mrba_tune.data.logs import DriveLog

    t = np.arange(400) / 200.0
    log = DriveLog(
        "rest.csv", t, np.zeros((400, 2)), np.zeros((400, 2)), "velocity", ("left", "right")
    )
    result = validate(reference_model(), [log])
    payload = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert payload["channels"][0]["fit_percent_free_run"] is None
    again = ValidationResult.from_dict(payload)
    assert np.isnan(again.channels[0].fit_percent_free_run)


# ---------------------------------------------------------------- position logs (issue 13)

#: A linear axis (kg, N/V, N s/m, N, N): a 2 kg carriage, time constant 0.2 s.
LINEAR = {
    "inertia": 2.0,
    "input_gain": 5.0,
    "viscous_friction": 10.0,
    "coulomb_friction": 1.5,
    "torque_offset": 0.2,
}


def _linear_model(values: dict[str, float] | None = None):
    from mrba_tune.ident.motor_model import LINEAR_PARAMETERS, ChannelModel, MotorModel, Parameter

    values = values or LINEAR
    parameters = {k: Parameter(v, 0.0, LINEAR_PARAMETERS[k], True) for k, v in values.items()}
    return MotorModel("first-order", 500.0, {"axis": ChannelModel(parameters)}, axis="linear")


def _position_log(seed: int, noise_m: float, duration_s: float = 20.0):
    """A linear-axis position log [m] with white Gaussian position noise (known truth)."""
    from mrba_tune.data.logs import DriveLog
    from mrba_tune.ident.synthetic import excitation, simulate_truth

    rng = np.random.default_rng(seed)
    time_s = np.arange(int(duration_s * 500)) / 500.0
    voltage = np.round(excitation(rng, time_s, "mixed", 10.0), 3)[:, None]
    _, position = simulate_truth(time_s, voltage, _linear_model(), substeps=10)
    measured = position + noise_m * rng.standard_normal(position.shape)
    return DriveLog("linear.csv", time_s, voltage, measured, "position", ("axis",), "position")


def test_position_residual_is_the_differenced_position_error() -> None:
    from mrba_tune.data.logs import DriveLog
    from mrba_tune.ident.validation import _position_residual

    time_s = np.array([0.0, 0.5, 1.0, 2.0])
    log = DriveLog("h.csv", time_s, np.ones((4, 1)), np.zeros((4, 1)), "position", ("axis",), "")
    residual, voltage = _position_residual(log, np.array([[0.0], [1.0], [3.0], [2.0]]))
    # (1 - 0) / 0.5, (3 - 1) / 0.5, (2 - 3) / 1
    np.testing.assert_allclose(residual[:, 0], [2.0, 4.0, -1.0])
    assert voltage.shape == (3, 1)


def test_true_linear_model_passes_on_a_noisy_position_log_and_wrong_ones_fail() -> None:
    """White position noise: the true model's speed residual is white from lag 2 on."""
    log = _position_log(seed=3, noise_m=2e-5, duration_s=8.0)
    right = validate(_linear_model(), [log])
    (channel,) = right.channels
    assert channel.residual_output == "one-step-ahead position prediction error / h [m/s]"
    assert channel.whiteness.lags[0] == 2 and len(channel.whiteness.lags) == 24
    assert channel.whiteness.passed and channel.cross_correlation.passed, channel
    assert any("one-step-ahead position prediction error" in note for note in right.notes)
    for name, factor in (("coulomb_friction", 0.0), ("viscous_friction", 1.05)):
        wrong = validate(_linear_model({**LINEAR, name: LINEAR[name] * factor}), [log])
        assert not wrong.passed, name
        assert not wrong.channels[0].cross_correlation.passed, name


def test_axis_quantised_position_log_true_model_passes_the_cross_correlation() -> None:
    """The shipped 4096-count axis log: the true model's residual is uncorrelated with the
    voltage (it fails whiteness: quantisation at steady speed is periodic, not white)."""
    from pathlib import Path

    from mrba_tune.data.logs import read_drive_log
    from mrba_tune.ident.motor_model import MotorModel

    data = Path(__file__).resolve().parents[1] / "datasets" / "drive" / "synthetic"
    model = MotorModel.load(data / "reference_axis.yaml")
    log = read_drive_log(data / "axis_validation.csv")
    (channel,) = validate(model, [log]).channels
    assert channel.cross_correlation.outside == 0
    assert channel.residual_output == "one-step-ahead angle prediction error / h [rad/s]"
