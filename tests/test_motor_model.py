"""The motor model: exact steps, symbolic twins, coupled step, sampling and the model file."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrba_tune.errors import ConfigError
from mrba_tune.ident.motor_model import (
    ChannelModel,
    MotorModel,
    Parameter,
    coupled_step,
    coupled_step_symbolic,
    dead_zone_voltage,
    first_order_step,
    first_order_step_symbolic,
)
from mrba_tune.ident.synthetic import reference_model

PARAMS = {
    "inertia": 0.78,
    "input_gain": 1.42,
    "viscous_friction": 3.1,
    "coulomb_friction": 1.5,
    "torque_offset": 0.1,
}


def test_linear_step_matches_the_hand_formula() -> None:
    # No Coulomb friction: w(h) = target + (w0 - target) exp(-b h / J), target = (k V - t0) / b.
    w0, volts, h = 2.0, 10.0, 0.005
    target = (1.42 * volts - 0.1) / 3.1
    expected = target + (w0 - target) * np.exp(-3.1 * h / 0.78)
    got = first_order_step(w0, volts, h, 0.78, 1.42, 3.1, 0.0, 0.1)
    assert got == pytest.approx(expected, rel=1e-12)


def test_step_sticks_when_drive_is_below_coulomb() -> None:
    assert first_order_step(0.0, 1.0, 0.005, **_kw()) == 0.0  # 1.42 - 0.1 < 1.5
    assert first_order_step(0.0, 5.0, 0.005, **_kw()) > 0.0


def _kw() -> dict[str, float]:
    return {
        "inertia": 0.78,
        "input_gain": 1.42,
        "viscous_friction": 3.1,
        "coulomb_friction": 1.5,
        "torque_offset": 0.1,
    }


def test_step_agrees_with_fine_integration_through_a_reversal() -> None:
    from scipy.integrate import solve_ivp

    def rhs(_t: float, w: np.ndarray) -> np.ndarray:
        return (1.42 * -12.0 - 3.1 * w - 1.5 * np.sign(w) - 0.1) / 0.78

    # From 0.3 rad/s under -12 V the wheel reverses within one 50 ms step.
    exact = first_order_step(0.3, -12.0, 0.05, **_kw())
    ivp = solve_ivp(rhs, (0, 0.05), [0.3], rtol=1e-10, atol=1e-12, max_step=1e-4)
    assert exact == pytest.approx(ivp.y[0, -1], abs=2e-5)
    assert exact < 0


def test_dead_zone_voltage() -> None:
    np.testing.assert_allclose(
        dead_zone_voltage(np.array([-3.0, -0.5, 0.0, 0.5, 3.0]), 1.0), [-2.0, 0.0, 0.0, 0.0, 2.0]
    )


@settings(max_examples=60, deadline=None)
@given(
    w=st.floats(-12, 12),
    volts=st.floats(-24, 24),
    dead=st.sampled_from([0.0, 0.7]),
)
def test_symbolic_step_equals_numpy_step(w: float, volts: float, dead: float) -> None:
    import casadi as ca

    ws, vs = ca.SX.sym("w"), ca.SX.sym("v")
    params = {**PARAMS, "dead_zone": dead}
    f = ca.Function("f", [ws, vs], [first_order_step_symbolic(ws, vs, 0.005, params)])
    expected = first_order_step(w, volts, 0.005, **_kw(), dead_zone=dead)
    assert float(f(w, volts)) == pytest.approx(float(expected), rel=1e-9, abs=1e-12)


def _coupled_args(mass: float, yaw: float) -> dict[str, object]:
    return {
        "inertia": np.array([0.05, 0.06]),
        "input_gain": np.array([1.42, 1.38]),
        "viscous_friction": np.array([3.1, 3.0]),
        "coulomb_friction": np.array([0.0, 0.0]),
        "torque_offset": np.array([0.1, -0.08]),
        "base_mass": mass,
        "yaw_inertia": yaw,
        "wheel_radius_m": 0.17,
        "track_width_m": 0.56,
    }


def test_coupled_step_is_accurate_at_200_hz() -> None:
    from scipy.integrate import solve_ivp

    args = _coupled_args(100.0, 12.0)
    r, track = 0.17, 0.56
    m, i = 100.0 * r**2 / 4, 12.0 * r**2 / track**2
    inertia = args["inertia"]
    assert isinstance(inertia, np.ndarray)
    mass = np.array([[inertia[0] + m + i, m - i], [m - i, inertia[1] + m + i]])
    volts = np.array([12.0, 6.0])

    def rhs(_t: float, w: np.ndarray) -> np.ndarray:
        torque = np.array([1.42, 1.38]) * volts - np.array([3.1, 3.0]) * w - np.array([0.1, -0.08])
        return np.linalg.solve(mass, torque)

    w = np.array([1.0, 0.5])
    for _ in range(200):  # one second at 200 Hz
        w = coupled_step(w, volts, 0.005, **args)  # type: ignore[arg-type]
    ivp = solve_ivp(rhs, (0, 1.0), [1.0, 0.5], rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(w, ivp.y[:, -1], rtol=1e-4)


def test_coupled_symbolic_equals_numpy() -> None:
    import casadi as ca

    rng = np.random.default_rng(3)
    args = _coupled_args(100.0, 12.0)
    args["coulomb_friction"] = np.array([1.5, 1.4])
    left = {k: float(np.asarray(v)[0]) for k, v in args.items() if isinstance(v, np.ndarray)}
    right = {k: float(np.asarray(v)[1]) for k, v in args.items() if isinstance(v, np.ndarray)}
    coupling = {k: args[k] for k in ("base_mass", "yaw_inertia", "wheel_radius_m", "track_width_m")}
    w, v = ca.SX.sym("w", 2), ca.SX.sym("v", 2)
    f = ca.Function("f", [w, v], [coupled_step_symbolic(w, v, 0.005, left, right, coupling)])
    for _ in range(50):
        w0 = rng.uniform(-3, 3, 2) * rng.integers(0, 2, 2)
        v0 = rng.uniform(-24, 24, 2)
        expected = coupled_step(w0, v0, 0.005, **args)  # type: ignore[arg-type]
        np.testing.assert_allclose(np.asarray(f(w0, v0)).ravel(), expected, rtol=1e-12, atol=1e-12)


def test_wheel_step_of_a_single_axis_model_drives_both_wheels() -> None:
    model = reference_model("axis")
    speeds = model.wheel_step(np.zeros(2), np.array([10.0, -10.0]), 0.002)
    assert speeds[0] > 0 > speeds[1]
    assert speeds[0] == pytest.approx(-speeds[1], rel=0.2)


def _model_with_covariance() -> MotorModel:
    model = reference_model()
    names = ("inertia", "viscous_friction")
    cov = ((1e-4, 5e-5), (5e-5, 4e-4))
    channels = {
        c: dataclasses.replace(
            ch,
            parameters={
                k: dataclasses.replace(p, fixed=k not in names, stderr=0.01 if k in names else 0.0)
                for k, p in ch.parameters.items()
            },
            covariance_names=names,
            covariance=cov,
        )
        for c, ch in model.channels.items()
    }
    return dataclasses.replace(model, channels=channels)


def test_sample_draws_from_the_covariance_and_keeps_fixed_values() -> None:
    model = _model_with_covariance()
    rng = np.random.default_rng(0)
    draws = [model.sample(rng) for _ in range(600)]
    inertia = np.array([d.channels["left"].value("inertia") for d in draws])
    viscous = np.array([d.channels["left"].value("viscous_friction") for d in draws])
    assert inertia.mean() == pytest.approx(0.78, abs=3 * 0.01 / np.sqrt(600) * 3)
    assert np.cov(inertia, viscous)[0, 1] == pytest.approx(5e-5, rel=0.35)
    assert all(d.channels["left"].value("input_gain") == 1.42 for d in draws)


def test_sample_refuses_a_covariance_that_leaves_the_physical_region() -> None:
    model = _model_with_covariance()
    # An estimate 10 standard deviations from the physical region: every draw leaves it.
    left = model.channels["left"]
    parameters = {**left.parameters, "inertia": Parameter(-0.1, 0.01, "kg m^2", False)}
    channel = dataclasses.replace(left, parameters=parameters)
    broad = dataclasses.replace(model, channels={"left": channel, "right": channel})
    from mrba_tune.errors import ConfigError

    with pytest.raises(ConfigError, match="physical region"):
        for _ in range(5):
            broad.sample(np.random.default_rng(1))


def test_model_file_round_trip(tmp_path: Path) -> None:
    model = _model_with_covariance()
    path = tmp_path / "m.yaml"
    model.save(path)
    loaded = MotorModel.load(path)
    assert loaded == model
    coupled = reference_model("coupled")
    coupled.save(path)
    again = MotorModel.load(path)
    assert again.coupling_values() == coupled.coupling_values()
    np.testing.assert_allclose(
        again.wheel_step(np.array([1.0, 1.0]), np.array([10.0, 5.0]), 0.005),
        coupled.wheel_step(np.array([1.0, 1.0]), np.array([10.0, 5.0]), 0.005),
    )


def test_parameter_rejects_negative_stderr() -> None:
    from mrba_tune.errors import ConfigError

    with pytest.raises(ConfigError, match="stderr"):
        Parameter.from_dict({"value": 1.0, "stderr": -1.0}, "m.yaml: p")
    assert ChannelModel({"inertia": Parameter(2.0)}).value("inertia") == 2.0


def test_coupled_wheel_parameters_give_the_straight_line_inertia() -> None:
    coupled = reference_model("coupled")
    inertia = coupled.wheel_parameters()["inertia"]
    np.testing.assert_allclose(inertia, 0.05 + 100.0 * 0.17**2 / 2)
    # Equal voltages, equal wheels: the coupled step equals the first-order step with it.
    symmetric = dataclasses.replace(
        coupled, channels={c: coupled.channels["left"] for c in ("left", "right")}
    )
    p = symmetric.wheel_parameters()
    w = np.array([1.0, 1.0])
    first = first_order_step(
        w,
        np.array([10.0, 10.0]),
        0.005,
        p["inertia"],
        p["input_gain"],
        p["viscous_friction"],
        p["coulomb_friction"],
        p["torque_offset"],
    )
    np.testing.assert_allclose(
        symmetric.wheel_step(w, np.array([10.0, 10.0]), 0.005), first, rtol=1e-4
    )


# ---------------------------------------------------------------- linear axes (issue 13)


def _linear_axis():
    from mrba_tune.ident.motor_model import LINEAR_PARAMETERS, ChannelModel, MotorModel, Parameter

    values = {"inertia": 2.0, "input_gain": 5.0, "viscous_friction": 10.0}
    values |= {"coulomb_friction": 1.5, "torque_offset": 0.2}
    parameters = {k: Parameter(v, 0.0, LINEAR_PARAMETERS[k], True) for k, v in values.items()}
    return MotorModel("first-order", 1000.0, {"axis": ChannelModel(parameters)}, axis="linear")


def test_linear_axis_round_trips_and_names_its_units(tmp_path):
    from mrba_tune.ident.motor_model import MotorModel

    model = _linear_axis()
    path = tmp_path / "axis.yaml"
    model.save(path)
    text = path.read_text()
    assert "axis: linear" in text and "unit: N s/m" in text
    loaded = MotorModel.load(path)
    assert loaded.axis == "linear"
    assert loaded.units["speed_label"] == "Speed [m/s]"
    assert loaded.units["position"] == "m"
    assert [loaded.units[k] for k in ("inertia", "input_gain", "viscous_friction")] == [
        "kg",
        "N/V",
        "N s/m",
    ]
    assert loaded.units["coulomb_friction"] == "N" and loaded.units["torque_offset"] == "N"


def test_rotary_is_the_default_and_named_in_the_file(tmp_path):
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.plant.robot import nominal_motor_model

    model = nominal_motor_model()
    assert model.axis == "rotary"
    assert model.units["speed_label"] == "Wheel speed [rad/s]"
    assert model.units["viscous_friction"] == "N m s/rad"
    data = model.to_dict()
    assert data["axis"] == "rotary"
    del data["axis"]  # files written before the key existed are rotary
    assert MotorModel.from_dict(data).axis == "rotary"


def test_bad_axis_kinds_are_refused():
    from mrba_tune.ident.motor_model import MotorModel

    data = _linear_axis().to_dict()
    with pytest.raises(ConfigError, match=r"axis: unknown axis kind 'prismatic'"):
        MotorModel.from_dict({**data, "axis": "prismatic"})
    with pytest.raises(ConfigError, match="coupled structure .* is rotary"):
        MotorModel.from_dict({**data, "structure": "coupled"})


def test_a_linear_axis_cannot_drive_the_wheels():
    model = _linear_axis()
    with pytest.raises(ConfigError, match="linear axis .* cannot drive the robot's wheels"):
        model.wheel_parameters()
    with pytest.raises(ConfigError, match="cannot drive"):
        model.wheel_step(np.zeros(2), np.zeros(2), 0.005)


# ---------------------------------------------------------------- python-control (issue 13)


def _two_wheels() -> MotorModel:
    right = {**PARAMS, "inertia": 0.9, "viscous_friction": 2.5}
    channels = {
        name: ChannelModel({k: Parameter(v, 0.0, "", True) for k, v in values.items()})
        for name, values in (("left", PARAMS), ("right", right))
    }
    return MotorModel("first-order", 200.0, channels)


def test_state_space_is_the_hand_transfer_function() -> None:
    """One channel: k_u / (J s + b), evaluated by hand at a few frequencies."""
    import control

    model = _two_wheels()
    system = model.to_state_space("left")
    assert isinstance(system, control.StateSpace)
    assert system.input_labels == ["voltage_left"] and system.output_labels == ["speed_left"]
    omega = np.array([0.0, 0.5, 3.97, 40.0])
    hand = 1.42 / (0.78 * 1j * omega + 3.1)
    got = np.array([complex(system(1j * w)) for w in omega])
    np.testing.assert_allclose(got, hand, rtol=1e-12)
    np.testing.assert_allclose(system.poles(), [-3.1 / 0.78], rtol=1e-12)
    np.testing.assert_allclose(control.dcgain(system), 1.42 / 3.1, rtol=1e-12)
    both = model.to_state_space()
    np.testing.assert_allclose(both.A, np.diag([-3.1 / 0.78, -2.5 / 0.9]), rtol=1e-12)
    np.testing.assert_allclose(both.B, np.diag([1.42 / 0.78, 1.42 / 0.9]), rtol=1e-12)
    with pytest.raises(ConfigError, match="no channel 'middle'"):
        model.to_state_space("middle")


def test_nonlinear_system_matches_the_hand_step_response() -> None:
    """From rest at 10 V: w(t) = w_ss (1 - exp(-b t / J)), w_ss = (k_u V - tau_c - tau_0) / b."""
    import control

    system = _two_wheels().to_control()
    t = np.linspace(0.0, 2.0, 201)
    voltage = np.full((2, t.size), 10.0)
    response = control.input_output_response(
        system, t, voltage, [0.0, 0.0], solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12}
    )
    for k, (inertia, viscous) in enumerate(((0.78, 3.1), (0.9, 2.5))):
        steady = (1.42 * 10.0 - 1.5 - 0.1) / viscous
        hand = steady * (1.0 - np.exp(-viscous * t / inertia))
        np.testing.assert_allclose(response.outputs[k], hand, atol=1e-6)
    # Its numerical linearisation away from zero speed is the analytic state space.
    linear = system.linearize([1.0, -1.0], [10.0, -10.0])
    np.testing.assert_allclose(linear.A, _two_wheels().to_state_space().A, rtol=1e-6)
    np.testing.assert_allclose(linear.B, _two_wheels().to_state_space().B, rtol=1e-6)


def test_coupled_state_space_uses_the_mass_matrix() -> None:
    model = reference_model("coupled")
    coupling = model.coupling_values()
    r, track = coupling["wheel_radius_m"], coupling["track_width_m"]
    m = coupling["base_mass"] * r**2 / 4
    i = coupling["yaw_inertia"] * r**2 / track**2
    j = [model.channels[c].value("inertia") for c in ("left", "right")]
    mass = np.array([[j[0] + m + i, m - i], [m - i, j[1] + m + i]])
    b = np.diag([model.channels[c].value("viscous_friction") for c in ("left", "right")])
    k = np.diag([model.channels[c].value("input_gain") for c in ("left", "right")])
    system = model.to_state_space()
    np.testing.assert_allclose(system.A, -np.linalg.solve(mass, b), rtol=1e-12)
    np.testing.assert_allclose(system.B, np.linalg.solve(mass, k), rtol=1e-12)
    with pytest.raises(ConfigError, match="linearise both"):
        model.to_state_space("left")
