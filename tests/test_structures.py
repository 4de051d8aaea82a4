"""The model-structure registry: every registered structure keeps the structure contract."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from mrba_tune.errors import ConfigError
from mrba_tune.ident.motor_model import STRUCTURES as STRUCTURE_NAMES
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.ident.structures import STRUCTURES, ModelStructure, get_structure
from mrba_tune.ident.structures.base import AXIS_KINDS, SHARED_SECTION

GEOMETRY = {"wheel_radius_m": 0.17, "track_width_m": 0.56}


def _random_channels(
    spec: ModelStructure, rng: np.random.Generator, count: int
) -> dict[str, np.ndarray]:
    ranges = {
        "inertia": (0.05, 1.0),
        "input_gain": (0.5, 2.0),
        "viscous_friction": (0.1, 3.0),
        "coulomb_friction": (0.0, 1.0),
        "torque_offset": (-0.3, 0.3),
        "dead_zone": (0.0, 1.5),
    }
    return {name: rng.uniform(*ranges[name], size=count) for name in spec.channel_parameter_units()}


def _random_shared(spec: ModelStructure, rng: np.random.Generator) -> dict[str, float]:
    shared = {name: float(rng.uniform(5.0, 60.0)) for name in spec.shared_parameters}
    return {**shared, **GEOMETRY} if spec.needs_geometry else shared


def test_the_registry_lists_every_structure_once_under_its_own_name() -> None:
    assert tuple(STRUCTURES) == STRUCTURE_NAMES
    assert STRUCTURE_NAMES[0] == "first-order"  # the default of identify and --model
    for name, spec in STRUCTURES.items():
        assert spec.name == name and isinstance(spec, ModelStructure)
        assert get_structure(name) is spec
        assert spec.description


def test_an_unknown_structure_names_the_closest_one() -> None:
    with pytest.raises(ConfigError, match=r"unknown model structure 'coupeld' .*'coupled'"):
        get_structure("coupeld")


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_every_parameter_has_a_unit(name: str) -> None:
    spec = STRUCTURES[name]
    assert spec.axes and set(spec.axes) <= set(AXIS_KINDS)
    for axis in spec.axes:
        units = spec.channel_parameter_units(axis)
        assert {"inertia", "input_gain", "viscous_friction"} <= set(units)
        assert all(isinstance(u, str) and u for u in units.values()), units
    assert all(isinstance(u, str) and u for u in spec.shared_parameters.values())
    if "linear" in spec.axes:
        assert spec.channel_parameter_units("linear")["inertia"] == "kg"
    assert spec.channel_parameter_units("rotary")["inertia"] == "kg m^2"


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_fixable_groups_name_parameters_of_the_structure(name: str) -> None:
    spec = STRUCTURES[name]
    groups = spec.fixable_groups()
    assert set(groups["channel"]) == set(spec.channel_parameter_units())
    assert set(groups.get(SHARED_SECTION, ())) == set(spec.shared_parameters)
    fixable = {n for names in groups.values() for n in names}
    assert spec.scale_groups(), "a structure must say what sets its scale"
    for group in spec.scale_groups():
        assert group and set(group) <= fixable, group
    channels = ("left", "right")
    fitted = spec.fit_groups(channels)
    assert sorted(c for group in fitted for c in group) == sorted(channels)  # a partition
    assert len(fitted) == (1 if spec.couples_channels else 2)


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_the_exact_step_matches_the_symbolic_step_on_random_inputs(name: str) -> None:
    import casadi as ca

    spec = STRUCTURES[name]
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    channel_names = spec.channel_parameter_units()
    speed_sym, voltage_sym, dt_sym = ca.SX.sym("w", 2), ca.SX.sym("V", 2), ca.SX.sym("dt")
    per_channel = [{p: ca.SX.sym(f"{p}_{k}") for p in channel_names} for k in range(2)]
    shared_sym = {p: ca.SX.sym(p) for p in spec.shared_parameters}
    geometry = GEOMETRY if spec.needs_geometry else {}
    symbolic = ca.Function(
        "step",
        [
            speed_sym,
            voltage_sym,
            dt_sym,
            *[per_channel[k][p] for k in range(2) for p in channel_names],
            *shared_sym.values(),
        ],
        [
            spec.step_symbolic(
                speed_sym, voltage_sym, dt_sym, per_channel, {**shared_sym, **geometry}
            )
        ],
    )
    compared = 0
    for trial in range(200):
        channels = _random_channels(spec, rng, 2)
        shared = _random_shared(spec, rng)
        speed = rng.normal(0.0, 2.0, size=2)
        if trial % 4 == 0:
            speed[rng.integers(2)] = 0.0  # the sticking branch
        voltage = rng.uniform(-5.0, 5.0, size=2)
        dt = float(rng.choice([0.001, 0.005, 0.05, 0.5]))
        exact = spec.step(speed, voltage, dt, channels, shared)
        assert exact.shape == (2,) and np.all(np.isfinite(exact))
        arguments = [channels[p][k] for k in range(2) for p in channel_names]
        arguments += [shared[p] for p in spec.shared_parameters]
        symbolic_value = np.asarray(symbolic(speed, voltage, dt, *arguments)).ravel()
        np.testing.assert_allclose(exact, symbolic_value, rtol=1e-10, atol=1e-12)
        compared += 1
    assert compared == 200


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_the_step_keeps_a_wheel_stuck_that_friction_holds(name: str) -> None:
    # Known truth: at rest, with |k_u V - tau_0| below Coulomb friction, nothing moves.
    spec = STRUCTURES[name]
    rng = np.random.default_rng(1)
    channels = _random_channels(spec, rng, 2)
    channels["coulomb_friction"] = np.array([2.0, 2.0])
    channels["torque_offset"] = np.zeros(2)
    shared = _random_shared(spec, rng)
    voltage = np.array([0.5, -0.5]) / channels["input_gain"]
    out = spec.step(np.zeros(2), voltage, 0.005, channels, shared)
    np.testing.assert_array_equal(out, np.zeros(2))


@pytest.mark.parametrize("name", list(STRUCTURES))
def test_a_model_of_each_structure_steps_with_its_structure(name: str) -> None:
    from mrba_tune.ident.synthetic import reference_model

    spec = STRUCTURES[name]
    base = reference_model("coupled" if spec.shared_parameters else "first-order")
    model = MotorModel(name, base.sample_rate_hz, base.channels, base.extra, base.axis)
    if "dead_zone" in spec.channel_parameter_units():
        from mrba_tune.ident.motor_model import ChannelModel, Parameter

        channels = {
            c: ChannelModel({**m.parameters, "dead_zone": Parameter(0.4, unit="V")})
            for c, m in model.channels.items()
        }
        model = MotorModel(name, model.sample_rate_hz, channels, model.extra, model.axis)
    assert model.structure_spec is spec
    speed, voltage = np.array([0.3, -0.2]), np.array([3.0, 1.0])
    p = model._own_wheel_parameters()
    p["dead_zone"] = model._channel_array("dead_zone")
    expected = spec.step(speed, voltage, 0.005, p, model.shared_values())
    np.testing.assert_array_equal(model.wheel_step(speed, voltage, 0.005), expected)


def test_a_model_file_of_an_unknown_structure_is_refused_at_load() -> None:
    from mrba_tune.ident.synthetic import reference_model

    data = reference_model().to_dict()
    with pytest.raises(
        ConfigError, match=r"m.yaml: structure 'first-ordre' is unknown .*'first-order'"
    ):
        MotorModel.from_dict({**data, "structure": "first-ordre"}, "m.yaml")
    del data["structure"]
    with pytest.raises(ConfigError, match=r"m.yaml: structure None is unknown"):
        MotorModel.from_dict(data, "m.yaml")
