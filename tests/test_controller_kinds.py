"""The controller-kind registry: every kind keeps its contract and its gain-file section."""

from __future__ import annotations

import dataclasses

import pytest

from mrba_tune.control import controller, gains, kinds, stability
from mrba_tune.control.gains import GainSet, PidGains, paper_gains
from mrba_tune.control.kinds import (
    CONTROLLER_KINDS,
    CONTROLLERS,
    KIND_SECTIONS,
    OBSERVER_FORMS,
    controller_kind,
)
from mrba_tune.errors import ConfigError
from mrba_tune.sim import casadi_loop

#: One gain set of each kind, with values chosen for the round trip.
EXAMPLES = {
    "proposed": dataclasses.replace(paper_gains(), q=(150.0, 90.0), beta=(0.9, 50.0, 0.8, 40.0)),
    "pid": GainSet(
        controller="pid",
        pid=PidGains(kp=(12.0, 9.5), ki=(4.0, 2.5), kd=(0.02, 0.01), derivative_filter_hz=15.0),
    ),
}


def test_the_registry_lists_every_kind_once() -> None:
    assert CONTROLLERS == tuple(CONTROLLER_KINDS) == ("proposed", "pid")
    assert set(EXAMPLES) == set(CONTROLLERS), "every kind needs an example gain set here"
    for name, kind in CONTROLLER_KINDS.items():
        assert kind.name == name and kind.description and kind.label
        assert controller_kind(name) is kind
        assert len(set(kind.gain_names)) == len(kind.gain_names) == 6


def test_the_names_and_observer_forms_have_one_home() -> None:
    assert gains.CONTROLLERS is kinds.CONTROLLERS and controller.CONTROLLERS is kinds.CONTROLLERS
    assert gains.OBSERVER_FORMS is kinds.OBSERVER_FORMS
    assert stability.OBSERVER_FORMS is kinds.OBSERVER_FORMS
    assert controller.OBSERVER_FORMS is kinds.OBSERVER_FORMS
    assert OBSERVER_FORMS == ("discrete", "continuous")
    assert casadi_loop.PROPOSED_GAIN_NAMES is CONTROLLER_KINDS["proposed"].gain_names
    assert casadi_loop.PID_GAIN_NAMES is CONTROLLER_KINDS["pid"].gain_names


def test_tuning_variables_are_bounded_by_the_tuning_defaults() -> None:
    from mrba_tune.tuner.tuning import DEFAULT_BOUNDS

    for kind in CONTROLLER_KINDS.values():
        assert set(kind.tuning_variables) <= set(DEFAULT_BOUNDS), kind.name


def test_an_unknown_kind_names_the_closest_one() -> None:
    with pytest.raises(ConfigError, match=r"walk.yaml: controller 'pdi' unknown .*'pid'"):
        controller_kind("pdi", "walk.yaml")
    with pytest.raises(ConfigError, match=r"controller True unknown"):
        controller_kind(True)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_each_kind_round_trips_through_the_gain_file_content(name: str) -> None:
    kind = CONTROLLER_KINDS[name]
    example = EXAMPLES[name]
    content = example.to_dict()
    assert content["controller"] == name
    # The kind's own section is in its files and in no other kind's.
    for section in KIND_SECTIONS:
        assert (section in content) == (section == kind.gain_section), section
    assert GainSet.from_dict(content, "example.yaml") == example
    if kind.gain_section is not None:
        assert kind.read_section is not None and kind.write_section is not None
        section = kind.read_section(content[kind.gain_section], "example.yaml.pid", 200.0)
        assert kind.write_section(section) == content[kind.gain_section]


@pytest.mark.parametrize("name", CONTROLLERS)
def test_a_missing_or_foreign_section_is_refused(name: str) -> None:
    kind = CONTROLLER_KINDS[name]
    content = EXAMPLES[name].to_dict()
    if kind.gain_section is not None:
        del content[kind.gain_section]
        with pytest.raises(ConfigError, match=f"controller is '{name}' but the '"):
            GainSet.from_dict(content, "g.yaml")
    else:
        content["pid"] = EXAMPLES["pid"].to_dict()["pid"]
        with pytest.raises(ConfigError, match="a 'pid' section is present but controller is"):
            GainSet.from_dict(content, "g.yaml")
