"""Stage reuse: unchanged inputs reuse, changed settings or inputs recompute, outputs verified."""

from pathlib import Path

from mrba_tune.fileio import write_text_atomic
from mrba_tune.stages import StageOutcome, StageRunner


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
    outcome = StageOutcome("tune", "abc", True, 1.5, ("a.yaml",))
    assert StageOutcome.from_dict(outcome.to_dict()) == outcome
