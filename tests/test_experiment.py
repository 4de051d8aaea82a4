"""The identification experiment design (mrba_tune.ident.experiment), on known truth.

The information is checked against a hand-computed sum and against the fit's own covariance on
a log replayed from the schedule; the limits as properties over random priors; the design
against the shipped hand-made signals by identifying the logs they give; the command line's
output and its errors.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from mrba_tune.cli import main
from mrba_tune.errors import ConfigError
from mrba_tune.ident.experiment import (
    ExperimentDesign,
    baseline_schedule,
    design_experiment,
    free_parameters,
    predicted_errors,
    schedule_log,
)
from mrba_tune.ident.fit import identify
from mrba_tune.ident.motor_model import FIRST_ORDER_PARAMETERS, ChannelModel, MotorModel, Parameter
from mrba_tune.ident.synthetic import reference_model, simulate_truth

AXIS = {
    "inertia": 0.5,
    "input_gain": 1.0,
    "viscous_friction": 2.0,
    "coulomb_friction": 0.5,
    "torque_offset": 0.1,
}


def axis_model(
    values: dict[str, float] = AXIS, stderr: dict[str, float] | None = None
) -> MotorModel:
    stderr = stderr or {}
    parameters = {
        k: Parameter(float(v), float(stderr.get(k, 0.0)), FIRST_ORDER_PARAMETERS[k], False)
        for k, v in values.items()
    }
    return MotorModel("first-order", 50.0, {"axis": ChannelModel(parameters)})


def test_information_of_a_constant_voltage_is_the_hand_computed_sum() -> None:
    # Only the offset free: from rest under 10 V the wheel runs forward and
    # dw_k/dtau_0 = -(1/b)(1 - exp(-b t_k / J)) exactly, so F = sum_k (dw_k/dtau_0)^2 / sigma^2.
    rate, samples, sigma = 50.0, 200, 0.05
    voltage = np.full((samples, 1), 10.0)
    fixed = ["inertia", "input_gain", "viscous_friction", "coulomb_friction"]
    evaluation = predicted_errors(axis_model(), voltage, rate, noise=sigma, fixed=fixed)
    t = np.arange(samples) / rate
    b, j = AXIS["viscous_friction"], AXIS["inertia"]
    information = np.sum(((1.0 - np.exp(-b * t / j)) / b) ** 2) / sigma**2
    assert evaluation.parameter_names == ("axis.torque_offset",)
    assert evaluation.information[0][0] == pytest.approx(information, rel=1e-9)
    assert evaluation.stderr["axis.torque_offset"] == pytest.approx(
        1.0 / math.sqrt(information), rel=1e-9
    )
    # A one-way run never crosses zero: Coulomb friction and offset cannot be told apart.
    both = predicted_errors(axis_model(), voltage, rate, noise=sigma, fixed=fixed[:3])
    assert both.zero_crossings == (0,)
    assert both.max_abs_correlation > 0.999


def test_predicted_errors_match_the_fits_covariance_on_a_replayed_log() -> None:
    model = axis_model()
    rng = np.random.default_rng(3)
    time_s = np.arange(1500) / 50.0
    voltage = baseline_schedule("prbs", time_s, 1, 8.0, seed=4)
    predicted = predicted_errors(model, voltage, 50.0, noise=0.05)
    log = schedule_log(model, time_s, voltage, 0.05, seed=int(rng.integers(1 << 30)))
    fit = identify([log], fixes={"input_gain": 1.0}, starts=1)
    for name in predicted.parameter_names:
        owner, parameter = name.split(".")
        reported = fit.parameters[owner][parameter].stderr
        # The fit also estimates the initial speed and its sigma^2 from the residual: a few %.
        assert reported == pytest.approx(predicted.stderr[name], rel=0.1), name


@settings(
    max_examples=6,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
    phases=[Phase.explicit, Phase.generate],
)
@given(
    inertia=st.floats(0.2, 1.0),
    viscous=st.floats(1.0, 4.0),
    coulomb=st.floats(0.0, 1.0),
    offset=st.floats(-0.3, 0.3),
    max_voltage=st.floats(6.0, 24.0),
    max_speed=st.floats(1.0, 6.0),
)
@example(  # a Coulomb friction of ~0 once made the relative scaling divide by zero
    inertia=1.0, viscous=1.0, coulomb=5.6e-288, offset=0.0, max_voltage=6.0, max_speed=1.0
)
def test_the_schedule_keeps_the_voltage_and_speed_bounds(
    inertia: float,
    viscous: float,
    coulomb: float,
    offset: float,
    max_voltage: float,
    max_speed: float,
) -> None:
    model = axis_model(
        {
            "inertia": inertia,
            "input_gain": 1.0,
            "viscous_friction": viscous,
            "coulomb_friction": coulomb,
            "torque_offset": offset,
        }
    )
    design = design_experiment(
        model,
        3.0,
        max_voltage_V=max_voltage,
        max_speed=max_speed,
        hold_s=0.1,
        iterations=15,
        baselines=(),
    )
    assert np.max(np.abs(design.voltage_V)) <= max_voltage
    assert np.max(np.abs(design.predicted_speed)) <= design.limits["speed_limit"] * (1 + 1e-9)
    # The truth (the same model, ten substeps a sample) keeps the bound the user gave.
    truth, _ = simulate_truth(design.time_s, design.voltage_V, model, substeps=10)
    assert np.max(np.abs(truth)) <= max_speed
    # And the schedule uses the room: it is not scaled to nothing.
    assert np.max(np.abs(truth)) > 0.5 * design.limits["speed_limit"] or (
        np.max(np.abs(design.voltage_V)) > 0.99 * max_voltage
    )


def test_the_margin_keeps_a_faster_truth_inside_the_speed_bound() -> None:
    # The prior states 5 % uncertainty of its viscous friction; the truth has 5 % less friction
    # (a faster wheel) and 5 % more gain. The margin (10 % + 2 x 7.1 %) keeps it inside.
    prior = axis_model(stderr={"viscous_friction": 0.1, "input_gain": 0.05})
    truth = axis_model({**AXIS, "viscous_friction": 1.9, "input_gain": 1.05})
    design = design_experiment(
        prior, 3.0, max_voltage_V=12.0, max_speed=3.0, hold_s=0.1, iterations=15, baselines=()
    )
    assert design.limits["margin"] == pytest.approx(0.1 + 2 * math.hypot(0.05, 0.05))
    speed, _ = simulate_truth(design.time_s, design.voltage_V, truth, substeps=10)
    assert 0.5 * 3.0 < np.max(np.abs(speed)) <= 3.0


def test_the_travel_bound_holds_on_the_truth() -> None:
    model = reference_model()
    design = design_experiment(
        model,
        4.0,
        max_voltage_V=20.0,
        max_speed=8.0,
        max_travel_m=0.5,
        rate_hz=50.0,
        hold_s=0.1,
        iterations=15,
        baselines=(),
    )
    _, angle = simulate_truth(design.time_s, design.voltage_V, model, substeps=10)
    travel = np.max(np.abs(angle)) * 0.17
    assert travel <= 0.5
    assert np.max(np.abs(design.predicted_travel_m)) <= design.limits["travel_limit_m"] + 1e-9


@pytest.fixture(scope="module")
def wheel_design() -> ExperimentDesign:
    return design_experiment(
        reference_model(), 12.0, max_voltage_V=20.0, max_speed=8.0, rate_hz=100.0, iterations=150
    )


def test_the_design_is_more_informative_than_the_hand_made_signals(
    wheel_design: ExperimentDesign,
) -> None:
    designed = wheel_design.designed
    assert set(wheel_design.baselines) == {"prbs", "chirp", "steps"}
    for name, baseline in wheel_design.baselines.items():
        assert designed.log_det > baseline.log_det, name
        assert designed.max_abs_correlation < baseline.max_abs_correlation, name
        assert max(baseline.peak_speed) <= wheel_design.limits["speed_limit"] * (1 + 1e-9)
    assert min(designed.zero_crossings) >= 4
    assert wheel_design.warnings == ()


def test_identifying_the_designed_log_gives_smaller_errors_than_prbs_and_chirp(
    wheel_design: ExperimentDesign,
) -> None:
    truth = reference_model()
    time_s = wheel_design.time_s
    gains = {"left.input_gain": 1.42, "right.input_gain": 1.38}
    schedules = {"designed": wheel_design.voltage_V}
    for kind in ("prbs", "chirp"):
        raw = baseline_schedule(kind, time_s, 2, 20.0, seed=7)
        scale = wheel_design.baselines[kind].amplitude_scale
        schedules[kind] = np.round(raw * scale, 3)
    stderrs: dict[str, list[np.ndarray]] = {k: [] for k in schedules}
    normalised = []
    for label, voltage in schedules.items():
        for seed in range(3):
            fit = identify(
                [schedule_log(truth, time_s, voltage, 0.05, seed)], fixes=gains, starts=1
            )
            names = fit.covariance_names
            true = np.array([truth.channels[q.split(".")[0]].value(q.split(".")[1]) for q in names])
            estimate = fit.x
            stderr = np.array(
                [fit.parameters[q.split(".")[0]][q.split(".")[1]].stderr for q in names]
            )
            stderrs[label].append(stderr / np.abs(true))
            if label == "designed":
                normalised.extend((estimate - true) / stderr)
    designed = np.mean(stderrs["designed"], axis=0)
    for label in ("prbs", "chirp"):
        ratio = designed / np.mean(stderrs[label], axis=0)
        assert float(np.exp(np.mean(np.log(ratio)))) < 0.9, label
    # The reported errors describe the realised ones: z-scores of unit spread.
    spread = float(np.sqrt(np.mean(np.square(normalised))))
    assert 0.4 < spread < 1.8


def test_free_parameters_follow_the_fits_scale_choice() -> None:
    assert "left.input_gain" not in free_parameters(reference_model())
    coupled = free_parameters(reference_model("coupled"))
    assert "coupling.base_mass" not in coupled and "coupling.yaw_inertia" in coupled
    assert free_parameters(axis_model(), ["inertia"])[0] == "axis.input_gain"
    with pytest.raises(ConfigError, match="did you mean 'inertia'"):
        free_parameters(axis_model(), ["inertai"])


def test_the_design_round_trips_through_to_dict(wheel_design: ExperimentDesign) -> None:
    again = ExperimentDesign.from_dict(wheel_design.to_dict())
    np.testing.assert_array_equal(again.voltage_V, wheel_design.voltage_V)
    assert again.designed == wheel_design.designed
    assert again.baselines == wheel_design.baselines
    assert again.limits == wheel_design.limits


# -- the command line --------------------------------------------------------------------------
@pytest.fixture
def prior_file(tmp_path: Path) -> Path:
    path = tmp_path / "prior.yaml"
    axis_model().save(path)
    return path


def test_cli_writes_the_schedule_and_the_report(
    prior_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "schedule.csv"
    code = main(
        [
            "design-experiment",
            "--model",
            str(prior_file),
            "--duration",
            "2",
            "--max-voltage",
            "9",
            "--max-speed",
            "3",
            "--hold",
            "0.1",
            "--out",
            str(out),
            "--report",
            str(tmp_path / "report"),
            "--quiet",
        ]
    )
    assert code == 0
    with out.open() as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == ["time", "voltage"]
    values = np.array(rows[1:], dtype=float)
    assert values.shape == (100, 2)
    assert np.all(np.diff(values[:, 0]) > 0)
    assert np.max(np.abs(values[:, 1])) <= 9.0
    assert (tmp_path / "report" / "experiment.html").is_file()
    assert "predicted relative standard errors" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--model", "missing.yaml"], "no such model file"),
        (["--max-voltage", "0.4"], "does not move at --max-voltage"),
        (["--fix", "inertai"], "did you mean 'inertia'"),
        (["--margin", "0.95"], "--margin must be in [0, 0.9)"),
    ],
)
def test_cli_bad_input_is_exit_3_with_one_line_and_no_output(
    prior_file: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    arguments: list[str],
    message: str,
) -> None:
    out = tmp_path / "schedule.csv"
    base = {
        "--model": str(prior_file),
        "--duration": "2",
        "--max-voltage": "9",
        "--max-speed": "3",
        "--out": str(out),
    }
    base.update(dict(zip(arguments[::2], arguments[1::2], strict=True)))
    argv = ["design-experiment", *[x for pair in base.items() for x in pair], "--quiet"]
    assert main(argv) == 3
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1
    assert not out.exists()


def test_cli_a_negative_bound_is_a_usage_error(prior_file: Path, tmp_path: Path) -> None:
    argv = [
        "design-experiment",
        "--model",
        str(prior_file),
        "--duration",
        "2",
        "--max-voltage",
        "-1",
        "--max-speed",
        "3",
        "--out",
        str(tmp_path / "s.csv"),
    ]
    assert main(argv) == 2


def test_a_coupled_design_includes_the_yaw_inertia_and_keeps_the_bounds() -> None:
    model = reference_model("coupled")
    design = design_experiment(
        model,
        3.0,
        max_voltage_V=20.0,
        max_speed=6.0,
        rate_hz=50.0,
        hold_s=0.1,
        iterations=10,
        baselines=("prbs",),
    )
    assert "coupling.yaw_inertia" in design.designed.parameter_names
    assert "coupling.base_mass" not in design.designed.parameter_names
    assert 0 < design.designed.stderr["coupling.yaw_inertia"] < 12.0
    assert list(design.columns()) == ["voltage_left", "voltage_right"]
    speed, _ = simulate_truth(design.time_s, design.voltage_V, model, substeps=10)
    assert np.max(np.abs(speed)) <= 6.0
    assert np.max(np.abs(design.voltage_V)) <= 20.0
