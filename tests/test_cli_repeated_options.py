"""Repeated list options accumulate: ``--trajectory a --trajectory b`` is ``--trajectory a b``.

argparse's plain ``nargs="+"`` keeps only the last occurrence, so a repeated ``--trajectory``
used to simulate (or tune on) the last walk alone, silently. Every list option of every
command is checked at the parser (the list of options is read from the parsers themselves, so
a new one is covered without editing this file), and simulate, tune and make-scenario once
end to end.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from test_cli_simulate import write_walk
from test_cli_tune import SMALL
from test_differentiable_loop import gentle_walk, reference_model

from mrba_tune.cli import build_parser, main
from mrba_tune.data.trajectories import load_trajectory


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("mrba-tune has no sub-commands")


COMMANDS = _commands()


def _list_options() -> list[tuple[str, argparse.Action]]:
    """(command, action) of every optional flag that collects values into a list."""
    found = []
    for name, sub in COMMANDS.items():
        for action in sub._actions:
            if not action.option_strings:
                continue
            if isinstance(action, (argparse._AppendAction, argparse._ExtendAction)) or (
                action.nargs in ("+", "*")
            ):
                found.append((name, action))
    return found


LIST_OPTIONS = _list_options()


def _minimal_argv(command: str, leave_out: argparse.Action) -> list[str]:
    """The command with a placeholder for each positional and each required flag."""
    sub = COMMANDS[command]
    argv = [command]
    for action in sub._actions:
        if not action.option_strings and action.nargs != argparse.PARSER:
            argv.append("placeholder.yaml")
    for action in sub._actions:
        if action.option_strings and action.required and action is not leave_out:
            # a typed flag (design-experiment --duration) gets a value its type accepts
            value = "placeholder.yaml" if action.type in (None, str) else "1"
            argv += [action.option_strings[0], value]
    for group in sub._mutually_exclusive_groups:
        if group.required and leave_out not in group._group_actions:
            argv += [group._group_actions[0].option_strings[0], "placeholder.yaml"]
    return argv


def _values(action: argparse.Action, texts: list[str]) -> list[Any]:
    convert = action.type if callable(action.type) else str
    return [convert(text) for text in texts]


def test_the_list_options_are_the_ones_users_repeat() -> None:
    """The discovery above finds the flags the issue names (guards the discovery itself)."""
    found = {(command, action.option_strings[0]) for command, action in LIST_OPTIONS}
    for expected in [
        ("simulate", "--trajectory"),
        ("simulate", "--pid-training"),
        ("tune", "--trajectory"),
        ("tune", "--holdout"),
        ("conditions", "--stepping"),
        ("conditions", "--mid-stride"),
        ("conditions", "--pid-training"),
        ("make-scenario", "--modes"),
        ("make-scenario", "--gait"),
        ("identify", "--fix"),
        ("identify", "--map"),
        ("identify", "--topic"),
        ("validate", "--map"),
        ("validate", "--topic"),
        ("report", "--map"),
    ]:
        assert expected in found, expected


@pytest.mark.parametrize(
    ("command", "action"),
    LIST_OPTIONS,
    ids=[f"{command} {action.option_strings[0]}" for command, action in LIST_OPTIONS],
)
def test_a_repeated_list_option_keeps_every_occurrence(
    command: str, action: argparse.Action
) -> None:
    flag = action.option_strings[0]
    takes_many = action.nargs in ("+", "*")
    assert isinstance(action, argparse._ExtendAction) or (
        isinstance(action, argparse._AppendAction) and not takes_many
    ), f"{command} {flag}: a list option must be action='extend' (or 'append' of one value)"
    parser = build_parser()
    base = _minimal_argv(command, action)
    if takes_many:
        # two values, then one more: all three, in order
        argv = [*base, flag, "a=1", "b=2", flag, "c=3"]
        expected = _values(action, ["a=1", "b=2", "c=3"])
    else:
        argv = [*base, flag, "a=1", flag, "b=2"]
        expected = _values(action, ["a=1", "b=2"])
    assert getattr(parser.parse_args(argv), action.dest) == expected
    # and once is just that one (no value left over from another parse or from a default)
    once = build_parser().parse_args([*base, flag, "a=1"])
    assert getattr(once, action.dest) == _values(action, ["a=1"])


def test_simulate_runs_every_walk_of_a_repeated_trajectory_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mrba_tune.plant.robot import nominal_motor_model

    model = tmp_path / "model.yaml"
    nominal_motor_model().save(model)
    first = write_walk(tmp_path / "first.csv", 1.2)
    second = write_walk(tmp_path / "second.csv", 1.4, speed_m_s=0.5)
    out = tmp_path / "metrics.json"
    argv = ["simulate", "--model", str(model), "--no-compare", "--ideal-sensors", "--out", str(out)]
    assert main([*argv, "--trajectory", str(first), "--trajectory", str(second)]) == 0, (
        capsys.readouterr().err
    )
    runs = json.loads(out.read_text())["runs"]
    assert [run["trajectory"] for run in runs] == ["first", "second"]
    # each run is its own walk: the durations are the files' (1.2 s and 1.4 s at 200 Hz)
    durations = [run["duration_s"] for run in runs]
    assert durations[0] == pytest.approx(1.2 - 1 / 200, abs=0.011)
    assert durations[1] == pytest.approx(1.4 - 1 / 200, abs=0.011)


def test_tune_trains_on_every_walk_of_a_repeated_trajectory_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's failure: a tune given two walks with two flags trained on the last one."""
    model = tmp_path / "model.yaml"
    reference_model().save(model)
    walks = {}
    for name, duration in (("a", 1.4), ("b", 1.6), ("c", 1.5)):
        walks[name] = tmp_path / f"{name}.csv"
        gentle_walk(duration, name).to_csv(walks[name])
    config = tmp_path / "tuning.yaml"
    config.write_text(yaml.safe_dump(SMALL))
    out = tmp_path / "out" / "gains.yaml"
    argv = [
        "tune",
        "--model",
        str(model),
        "--trajectory",
        str(walks["a"]),
        "--trajectory",
        str(walks["b"]),
        "--holdout",
        str(walks["c"]),
        "--config",
        str(config),
        "--budget",
        "2",
        "--seed",
        "3",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(argv) == 0, capsys.readouterr().err
    tuning = json.loads(out.with_suffix(".tuning.json").read_text())
    sets: dict[str, set[str]] = {}
    for row in tuning["per_trajectory"]:
        sets.setdefault(row["set"], set()).add(row["trajectory"])
    assert sets == {"training": {"a", "b"}, "holdout": {"c"}}


def test_make_scenario_runs_every_mode_of_a_repeated_modes_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "walk.csv"
    argv = ["make-scenario", "--duration", "12", "--seed", "1", "--out", str(out)]
    assert main([*argv, "--modes", "stepping_in_place", "--modes", "turning"]) == 0
    # the printed schedule: both modes, in order, sharing the 12 s (after the 1 s standing start)
    printed = capsys.readouterr().out
    assert "modes=['stepping_in_place', 'turning']" in printed, printed
    assert "stepping_in_place 1.00-6.50 s; turning 6.50-12.00 s" in printed, printed
    assert load_trajectory(out).duration_s == pytest.approx(12.0, abs=0.01)
