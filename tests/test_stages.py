"""Stage reuse: unchanged inputs reuse, changed settings or inputs recompute, outputs verified."""

from pathlib import Path

import pytest

from mrba_tune.errors import ConfigError
from mrba_tune.fileio import write_text_atomic
from mrba_tune.study.stages import StageOutcome, StageRunner


def _pipeline(tmp: Path, weight: float, calls: list[str]) -> list[StageOutcome]:
    runner = StageRunner(tmp / ".stages")
    source, middle, final = tmp / "source.txt", tmp / "middle.txt", tmp / "final.txt"

    def first() -> None:
        calls.append("first")
        write_text_atomic(middle, source.read_text().upper())

    def second() -> None:
        calls.append("second")
        write_text_atomic(final, f"{middle.read_text()} x {weight}")

    runner.run("first", {"mode": "upper"}, [source], [middle], first)
    runner.run("second", {"weight": weight}, [middle], [final], second)
    return runner.outcomes


def test_second_run_reuses_every_stage(tmp_path: Path) -> None:
    (tmp_path / "source.txt").write_text("walk")
    calls: list[str] = []
    _pipeline(tmp_path, 1.0, calls)
    outcomes = _pipeline(tmp_path, 1.0, calls)
    assert calls == ["first", "second"]
    assert [o.reused for o in outcomes] == [True, True]


def test_changed_setting_reruns_only_that_stage(tmp_path: Path) -> None:
    (tmp_path / "source.txt").write_text("walk")
    calls: list[str] = []
    _pipeline(tmp_path, 1.0, calls)
    outcomes = _pipeline(tmp_path, 2.0, calls)
    assert calls == ["first", "second", "second"]
    assert [o.reused for o in outcomes] == [True, False]
    assert (tmp_path / "final.txt").read_text() == "WALK x 2.0"


def test_changed_input_file_reruns_downstream(tmp_path: Path) -> None:
    (tmp_path / "source.txt").write_text("walk")
    calls: list[str] = []
    _pipeline(tmp_path, 1.0, calls)
    (tmp_path / "source.txt").write_text("turn")
    _pipeline(tmp_path, 1.0, calls)
    assert calls == ["first", "second", "first", "second"]


def test_tampered_output_is_recomputed(tmp_path: Path) -> None:
    (tmp_path / "source.txt").write_text("walk")
    calls: list[str] = []
    _pipeline(tmp_path, 1.0, calls)
    (tmp_path / "final.txt").write_text("edited by hand")
    _pipeline(tmp_path, 1.0, calls)
    assert calls == ["first", "second", "second"]


def test_outcome_round_trip() -> None:
    outcome = StageOutcome("tune", "abc", True, 1.5, ("a.yaml",), "20261215T0800Z-1-abc")
    assert StageOutcome.from_dict(outcome.to_dict()) == outcome


def test_records_name_the_run_and_bind_inputs_to_the_stage_that_wrote_them(tmp_path: Path) -> None:
    from mrba_tune.fileio import read_json, sha256_file

    (tmp_path / "source.txt").write_text("walk")
    runner = StageRunner(tmp_path / ".stages", run_id="run-A")
    middle, final = tmp_path / "middle.txt", tmp_path / "final.txt"
    runner.run("first", {}, [tmp_path / "source.txt"], [middle], lambda: middle.write_text("M"))
    runner.run("second", {}, [middle], [final], lambda: final.write_text("F"))
    record = read_json(tmp_path / ".stages" / "second.json")
    assert record["run_id"] == "run-A"
    assert record["inputs"] == {"middle.txt": sha256_file(middle)}
    assert record["from"] == {"middle.txt": {"stage": "first", "run_id": "run-A"}}
    assert read_json(tmp_path / ".stages" / "first.json")["from"] == {}
    # A later run reuses both stages and reports the run that computed them.
    again = StageRunner(tmp_path / ".stages", run_id="run-B")
    again.run("first", {}, [tmp_path / "source.txt"], [middle], lambda: None)
    outcome = again.run("second", {}, [middle], [final], lambda: None)
    assert outcome.reused and outcome.run_id == "run-A"


def test_an_input_replaced_between_stages_is_refused(tmp_path: Path) -> None:
    (tmp_path / "source.txt").write_text("walk")
    runner = StageRunner(tmp_path / ".stages", run_id="mine")
    gains, export = tmp_path / "gains.yaml", tmp_path / "export.yaml"
    runner.run("tune", {}, [tmp_path / "source.txt"], [gains], lambda: gains.write_text("ours"))
    gains.write_text("another run's gains")  # a concurrent writer, between the two stages
    calls: list[str] = []
    with pytest.raises(ConfigError, match=r"gains\.yaml: changed after stage 'tune' of run mine"):
        runner.run("export", {}, [gains], [export], lambda: calls.append("export"))
    assert calls == [] and not (tmp_path / ".stages" / "export.json").exists()


def test_an_input_changed_while_a_stage_computes_is_refused(tmp_path: Path) -> None:
    source = tmp_path / "source.txt"
    source.write_text("walk")
    out = tmp_path / "out.txt"

    def compute() -> None:
        out.write_text("result")
        source.write_text("changed meanwhile")

    runner = StageRunner(tmp_path / ".stages")
    with pytest.raises(ConfigError, match=r"source\.txt: changed while stage 'first' was comp"):
        runner.run("first", {}, [source], [out], compute)
    assert not (tmp_path / ".stages" / "first.json").exists()


def test_an_unreadable_record_is_recomputed_not_trusted(tmp_path: Path) -> None:
    (tmp_path / "source.txt").write_text("walk")
    calls: list[str] = []
    _pipeline(tmp_path, 1.0, calls)
    (tmp_path / ".stages" / "second.json").write_text("{ half a record")
    outcomes = _pipeline(tmp_path, 1.0, calls)
    assert calls == ["first", "second", "second"]
    assert [o.reused for o in outcomes] == [True, False]
