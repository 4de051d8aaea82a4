"""The one validation dialect (mrba_tune.checks) and the four file kinds that speak it.

Each table is bad value -> the parts the one-line message must contain: the file, the key path,
what was expected and what was found (or the closest match). ``True`` and ``"3"`` are refused
wherever a number belongs, in every file kind.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from mrba_tune import checks
from mrba_tune.control.gains import GainSet, paper_gains
from mrba_tune.errors import ConfigError
from mrba_tune.fileio import dump_yaml
from mrba_tune.plant.settings import read_settings
from mrba_tune.study.pipeline import load_study
from mrba_tune.tuner.tuning import TuningConfig

DATA = Path(__file__).resolve().parents[1] / "datasets"


def _refused(call: Callable[[], Any], parts: tuple[str, ...]) -> str:
    with pytest.raises(ConfigError) as raised:
        call()
    message = str(raised.value)
    assert "\n" not in message, message
    for part in parts:
        assert part in message, f"{part!r} not in {message!r}"
    return message


# ---------------------------------------------------------------------------------- the rules


@pytest.mark.parametrize(
    ("call", "parts"),
    [
        (
            lambda: checks.number(True, "f.yaml: a"),
            ("f.yaml: a: expected a number, found a boolean",),
        ),
        (lambda: checks.number("3", "f.yaml: a"), ("expected a number, found str '3'",)),
        (lambda: checks.number(None, "f.yaml: a"), ("expected a number, found nothing (null)",)),
        (lambda: checks.number(math.nan, "f.yaml: a"), ("f.yaml: a: must be finite, found nan",)),
        (lambda: checks.number(-math.inf, "a"), ("must be finite, found -inf",)),
        (lambda: checks.number(0, "a", above=0.0), ("a: must be > 0, found 0",)),
        (lambda: checks.number(-0.5, "a", minimum=0.0), ("a: must be >= 0, found -0.5",)),
        (lambda: checks.number(1.0, "a", below=1.0), ("a: must be < 1, found 1",)),
        (lambda: checks.number(2.5, "a", maximum=2.0), ("a: must be <= 2, found 2.5",)),
        (lambda: checks.integer(2.0, "a"), ("a: expected an integer, found float 2.0",)),
        (lambda: checks.integer(True, "a"), ("expected an integer, found a boolean",)),
        (lambda: checks.integer("3", "a"), ("expected an integer, found str '3'",)),
        (lambda: checks.integer(0, "a", minimum=1), ("a: must be >= 1, found 0",)),
        (lambda: checks.boolean(1, "a"), ("a: expected true or false, found int 1",)),
        (lambda: checks.boolean("yes", "a"), ("expected true or false, found str 'yes'",)),
        (lambda: checks.text(3, "a"), ("a: expected text, found int 3",)),
        (lambda: checks.text(" ", "a"), ("a: expected text",)),
        (lambda: checks.mapping([1], "a"), ("a: expected a mapping, found list [1]",)),
        (lambda: checks.mapping({1: 2}, "a"), ("a: keys must be strings, found int 1",)),
        (lambda: checks.mapping(None, "a"), ("expected a mapping, found nothing",)),
        (
            lambda: checks.check_keys({"rate_hx": 1}, ("rate_hz", "node"), "f.yaml: s"),
            ("f.yaml: s: unknown key 'rate_hx' (did you mean 'rate_hz'?)", "['node', 'rate_hz']"),
        ),
        (
            lambda: checks.check_keys({}, ("a", "b"), "s", required=("b",)),
            ("s: required key 'b' missing",),
        ),
        (
            lambda: checks.choice("discreet", ("discrete", "continuous"), "g.yaml.form"),
            ("g.yaml.form 'discreet' is unknown (did you mean 'discrete'?); expected one of",),
        ),
        (lambda: checks.choice(3, ("a",), "c"), ("c 3 is unknown; expected one of ['a']",)),
        (
            lambda: checks.number_list([1.0, True], 2, "q", above=0.0),
            ("q[1]: expected a number, found a boolean",),
        ),
        (lambda: checks.number_list([1.0], 2, "q"), ("q: expected a list of 2 numbers",)),
        (lambda: checks.plain({"a": [1, math.inf]}, "p"), ("p.a[1]: must be finite, found inf",)),
        (lambda: checks.plain({"a": object()}, "p"), ("p.a: expected plain data",)),
        (lambda: checks.like_default("3", 1.0, "d"), ("d: expected a number, found str '3'",)),
        (lambda: checks.like_default(1, True, "d"), ("d: expected true or false",)),
        (lambda: checks.like_default(1.5, 2, "d"), ("d: expected an integer, found float 1.5",)),
        (lambda: checks.like_default(4, None, "d"), ("d: expected text, found int 4",)),
    ],
)
def test_each_rule_refuses_in_one_line(call: Callable[[], Any], parts: tuple[str, ...]) -> None:
    _refused(call, parts)


def test_the_rules_pass_good_values_through_converted() -> None:
    assert checks.number(3, "a", above=0.0) == 3.0 and isinstance(checks.number(3, "a"), float)
    assert checks.number(0.0, "a", minimum=0.0) == 0.0  # inclusive bound
    assert checks.integer(0, "a", minimum=0) == 0
    assert checks.boolean(False, "a") is False
    assert checks.mapping(None, "a", none_is_empty=True) == {}
    assert checks.choice("flat", ("nested", "flat"), "a") == "flat"
    assert checks.number_list([1, 2.5], None, "a") == [1.0, 2.5]
    assert checks.like_default(None, None, "a") is None and checks.like_default(2, 1.0, "a") == 2.0
    assert checks.plain({"a": (1, "x")}, "p") == {"a": [1, "x"]}


# ---------------------------------------------------------------------------------- gain file

GAINS = paper_gains().to_dict()


def _gain_case(path: str, value: Any) -> Callable[[], Any]:
    def call() -> Any:
        content = copy.deepcopy(GAINS)
        *parents, last = path.split(".")
        node = content
        for key in parents:
            node = node[key]
        node[last] = value
        return GainSet.from_dict(content, "gains.yaml")

    return call


@pytest.mark.parametrize(
    ("path", "value", "parts"),
    [
        (
            "sample_rate_hz",
            True,
            ("gains.yaml.sample_rate_hz: expected a number, found a boolean",),
        ),
        (
            "sample_rate_hz",
            "200",
            ("gains.yaml.sample_rate_hz: expected a number, found str '200'",),
        ),
        ("setpoint.x_m", "3", ("gains.yaml.setpoint.x_m: expected a number, found str '3'",)),
        ("lqr.Q", [200.0, True], ("gains.yaml.lqr.Q[1]: expected a number, found a boolean",)),
        ("lqr.R", [1.0, 0.0], ("gains.yaml.lqr.R[1]: must be > 0, found 0",)),
        ("observer.beta", [1.0, math.nan, 1.0, 1.0], ("observer.beta[1]: must be finite",)),
        ("observer.form", "discreet", ("observer.form 'discreet' is unknown", "'discrete'")),
        ("observer.input", "comand", ("observer.input 'comand' is unknown", "'command'")),
        ("controller", "pdi", ("gains.yaml: controller 'pdi' is unknown", "'pid'")),
        (
            "actuator.delay_samples",
            1.0,
            ("actuator.delay_samples: expected an integer, found float",),
        ),
        ("actuator.delay_samples", -1, ("actuator.delay_samples: must be >= 0, found -1",)),
        ("limits.min_x_m", True, ("limits.min_x_m: expected a number, found a boolean",)),
        ("safety.passed", 1, ("gains.yaml.safety.passed: expected true or false, found int 1",)),
        (
            "limits.max_linear_speed",
            1.0,
            ("unknown key 'max_linear_speed'", "'max_linear_speed_m_s'"),
        ),
    ],
)
def test_gain_files_speak_the_dialect(path: str, value: Any, parts: tuple[str, ...]) -> None:
    _refused(_gain_case(path, value), parts)


# ---------------------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("data", "parts"),
    [
        (
            {"robot": {"wheel_radius_m": True}},
            ("s.yaml: robot.wheel_radius_m: expected a number, found a boolean",),
        ),
        (
            {"robot": {"wheel_radius_m": "0.17"}},
            ("robot.wheel_radius_m: expected a number, found str '0.17'",),
        ),
        (
            {"robot": {"delay_samples": 1.0}},
            ("s.yaml: robot.delay_samples: expected an integer, found float 1.0",),
        ),
        (
            {"robot": {"controller_rate_hz": math.inf}},
            ("robot.controller_rate_hz: must be finite, found inf",),
        ),
        (
            {"robot": {"wheel_radus_m": 0.2}},
            ("s.yaml: robot: unknown key 'wheel_radus_m'", "'wheel_radius_m'"),
        ),
        (
            {"arm": {"joint_spacing_m": "0.6"}},
            ("s.yaml: arm.joint_spacing_m: expected a number, found str",),
        ),
        (
            {"robot": {"drive": {"feedforward": 1}}},
            ("robot.drive.feedforward: expected true or false, found int 1",),
        ),
        (
            {"robot": {"drive": {"rate_hz": "1000"}}},
            ("robot.drive.rate_hz: expected a number, found str '1000'",),
        ),
        (
            {"simulation": {"start": "runing"}},
            ("s.yaml: simulation", "start 'runing' is unknown", "expected one of"),
        ),
        (
            {"simulation": {"observer_input": "aplied"}},
            ("observer_input 'aplied' is unknown", "'applied'"),
        ),
        ({"simulaton": {}}, ("s.yaml: unknown key 'simulaton' (did you mean 'simulation'?)",)),
        ({"robot": [1, 2]}, ("s.yaml: robot: expected a mapping, found list",)),
    ],
)
def test_settings_files_speak_the_dialect(data: dict[str, Any], parts: tuple[str, ...]) -> None:
    _refused(lambda: read_settings(data, "s.yaml"), parts)


# ---------------------------------------------------------------------------------- tuning config


@pytest.mark.parametrize(
    ("data", "parts"),
    [
        (
            {"objective": {"effort_weight": True}},
            ("t.yaml: tuning.objective.effort_weight: expected a number, found a boolean",),
        ),
        (
            {"objective": {"effort_weight": "3"}},
            ("tuning.objective.effort_weight: expected a number, found str '3'",),
        ),
        (
            {"objective": {"tracking_weight": 0}},
            ("tuning.objective.tracking_weight: must be > 0, found 0",),
        ),
        (
            {"objective": {"cvar_level": 1.0}},
            ("tuning.objective.cvar_level: must be < 1, found 1",),
        ),
        (
            {"optimiser": {"starts": True}},
            ("tuning.optimiser.starts: expected an integer, found a boolean",),
        ),
        (
            {"optimiser": {"max_iterations": "25"}},
            ("tuning.optimiser.max_iterations: expected an integer, found str '25'",),
        ),
        (
            {"optimiser": {"max_iterations": 25.0}},
            ("max_iterations: expected an integer, found float 25.0",),
        ),
        ({"sweep": {"workers": -1}}, ("tuning.sweep.workers: must be >= 0, found -1",)),
        ({"seed": 1.5}, ("t.yaml: tuning.seed: expected an integer, found float 1.5",)),
        (
            {"evaluation": {"delays": [0, True]}},
            ("tuning.evaluation.delays[1]: expected an integer, found a boolean",),
        ),
        (
            {"evaluation": {"ideal_sensors": 1}},
            ("tuning.evaluation.ideal_sensors: expected true or false, found int 1",),
        ),
        (
            {"constraints": {"stability_margin": "0.01"}},
            ("tuning.constraints.stability_margin: expected a number, found str",),
        ),
        (
            {"variables": {"bounds": {"k_x": [True, 30]}}},
            ("tuning.variables.bounds.k_x[0]: expected a number, found a boolean",),
        ),
        (
            {"variables": {"free": "k_x"}},
            ("tuning.variables.free: expected a list of names, found str 'k_x'",),
        ),
        (
            {"objective": {"aggregation": "wrost"}},
            ("tuning.objective.aggregation 'wrost' is unknown", "'worst'"),
        ),
        (
            {"loop": {"smoothing": {"saturation_width": "1"}}},
            ("tuning.loop.smoothing.saturation_width: expected a number",),
        ),
        (
            {"optimizer": {}},
            ("t.yaml: tuning: unknown key 'optimizer' (did you mean 'optimiser'?)",),
        ),
    ],
)
def test_tuning_configs_speak_the_dialect(data: dict[str, Any], parts: tuple[str, ...]) -> None:
    _refused(lambda: TuningConfig.from_dict(data, "t.yaml: tuning"), parts)


# ---------------------------------------------------------------------------------- study file


@pytest.fixture(scope="module")
def study_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    from mrba_tune.data.gait import generate_scenario

    folder = tmp_path_factory.mktemp("study")
    shutil.copy(DATA / "drive/synthetic/validation_1.csv", folder / "drive.csv")
    generate_scenario(("straight",), duration_s=4.0, seed=1).to_csv(folder / "walk.csv")
    study = {
        "name": "dialect",
        "drive": {
            "estimation": ["drive.csv"],
            "validation": [os.path.relpath(DATA / "drive/synthetic/validation_1.csv", folder)],
            "fix": {"left.input_gain": 1.42},
        },
        "walking": {"training": ["walk.csv"]},
    }
    return folder, study


@pytest.mark.parametrize(
    ("edit", "parts"),
    [
        (
            {"drive": {"counts_per_rev": True}},
            ("drive.counts_per_rev: expected an integer, found a boolean",),
        ),
        (
            {"drive": {"counts_per_rev": "4096"}},
            ("drive.counts_per_rev: expected an integer, found str '4096'",),
        ),
        (
            {"drive": {"fix": {"left.input_gain": "1.4"}}},
            ("drive.fix.left.input_gain: expected a number, found str '1.4'",),
        ),
        (
            {"drive": {"fix": {"left.input_gain": True}}},
            ("drive.fix.left.input_gain: expected a number, found a boolean",),
        ),
        (
            {"drive": {"structure": "coupeld"}},
            ("drive.structure 'coupeld' is unknown (did you mean 'coupled'?)",),
        ),
        (
            {"simulation": {"substeps": True}},
            ("simulation.substeps: expected an integer, found a boolean",),
        ),
        (
            {"simulation": {"ideal_sensors": "no"}},
            ("simulation.ideal_sensors: expected true or false, found str 'no'",),
        ),
        (
            {"simulation": {"start": "walkng"}},
            ("simulation.start 'walkng' is unknown (did you mean 'walking'?)",),
        ),
        (
            {"export": {"layout": "nestd"}},
            ("export.layout 'nestd' is unknown (did you mean 'nested'?)",),
        ),
        (
            {"robot": {"delay_samples": True}},
            ("robot.delay_samples: expected an integer, found a boolean",),
        ),
        (
            {"tuning": {"objective": {"jerk_weight": "3"}}},
            ("tuning.objective.jerk_weight: expected a number, found str '3'",),
        ),
        ({"description": 5}, ("description: expected text, found int 5",)),
        ({"walkng": {}}, ("unknown key 'walkng' (did you mean 'walking'?)",)),
    ],
)
def test_study_files_speak_the_dialect(
    study_folder: tuple[Path, dict[str, Any]], edit: dict[str, Any], parts: tuple[str, ...]
) -> None:
    folder, base = study_folder
    study = copy.deepcopy(base)
    for key, value in edit.items():
        if isinstance(value, dict) and isinstance(study.get(key), dict):
            for inner, item in value.items():
                if isinstance(item, dict) and isinstance(study[key].get(inner), dict):
                    study[key][inner].update(item)
                else:
                    study[key][inner] = item
        else:
            study[key] = value
    path = folder / "bad.yaml"
    path.write_text(dump_yaml(study), encoding="utf-8")
    _refused(lambda: load_study(path), (str(path), *parts))


def test_the_unedited_study_loads(study_folder: tuple[Path, dict[str, Any]]) -> None:
    folder, base = study_folder
    path = folder / "good.yaml"
    path.write_text(dump_yaml(base), encoding="utf-8")
    assert load_study(path).counts_per_rev == 4096
