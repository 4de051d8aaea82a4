"""``mrba-tune report``: rebuild reports from result files, refuse inconsistent inputs.

The result files are made here by the real stages on known inputs: the reference wheel model
of the synthetic drive data, a 4 s cut of one of its validation logs, the paper's gains, and a
1.6 s closed-loop walk with the proposed controller and a PID baseline.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mrba_tune.cli import main
from mrba_tune.control.gains import GainSet, paper_gains
from mrba_tune.errors import ConfigError
from mrba_tune.fileio import read_json, sha256_file, write_json_atomic
from mrba_tune.report.document import network_references

DATA = Path(__file__).resolve().parents[1] / "datasets" / "drive" / "synthetic"
RATE_HZ = 200.0
LOG_SAMPLES = 800


class _Tables(HTMLParser):
    """Cell texts of every table with an id, and every figure id, of an HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str]]] = {}
        self.figures: list[str] = []
        self.svg_count = 0
        self._table: str | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        named = dict(attrs)
        if tag == "table" and named.get("id"):
            self._table = str(named["id"])
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "figure":
            self.figures.append(str(named.get("id") or ""))
        elif tag == "svg":
            self.svg_count += 1

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            self.tables[self._table][-1].append("".join(self._cell))
            self._cell = None
        elif tag == "table":
            self._table = None


def safe_gains(**changes: object) -> GainSet:
    """Gains that pass the safety check's margin floors on the default drive with the shipped
    wheels (a tuned set: the paper's gains miss the disk-margin floor there, 0.199 < 0.536);
    the LESO fed the applied command."""
    import dataclasses

    tuned = dataclasses.replace(
        paper_gains(observer_input="applied"),
        q=(5.3295120798973965**2, 39.99999939327589**2),
        beta=(0.7869386425825413, 30.963621359482634, 0.09169421770026509, 0.4203914779831804),
    )
    return dataclasses.replace(tuned, **changes)  # type: ignore[arg-type]


def _parse(path: Path) -> _Tables:
    parser = _Tables()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


def _walk(duration_s: float) -> Any:
    from mrba_tune.data.trajectories import HumanTrajectory

    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    ramp = np.clip((t - 0.5) / 0.8, 0.0, 1.0)
    x = np.cumsum(0.8 * ramp) / RATE_HZ
    y = 0.03 * np.sin(2 * math.pi * 0.9 * t) * ramp
    return HumanTrajectory("straight walk", t, x, y, 0.0 * t, RATE_HZ, 0.5)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Result files written by the stages themselves."""
    import dataclasses

    from mrba_tune.control.gains import GainSet, PidGains, make_provenance, save_gains
    from mrba_tune.ident.motor_model import MotorModel
    from mrba_tune.ident.validation import validate_logs
    from mrba_tune.report.study import write_simulation_series
    from mrba_tune.sim.closed_loop import SimulationStudy, simulate
    from mrba_tune.sim.metrics import metrics_report

    folder = tmp_path_factory.mktemp("results")
    model_path = folder / "model.yaml"
    shutil.copy(DATA / "reference_wheels.yaml", model_path)
    lines = (DATA / "validation_1.csv").read_text(encoding="utf-8").splitlines()
    log_path = folder / "validation_log.csv"
    log_path.write_text("\n".join(lines[: LOG_SAMPLES + 1]) + "\n", encoding="utf-8")
    model, validation = validate_logs(str(model_path), [str(log_path)])
    validation_path = folder / "validation.json"
    write_json_atomic(validation_path, validation.to_dict(include_traces=True))

    gains_path = folder / "gains.yaml"
    provenance = make_provenance(model_path=model_path)
    # The LESO fed the applied command: safe on the default drive with these wheels (the model
    # among the report's files is the actuator the gain file is checked with).
    gains = save_gains(
        dataclasses.replace(safe_gains(), provenance=provenance),
        gains_path,
    )
    pid = GainSet(controller="pid", pid=PidGains(kp=(4.0, 4.0), ki=(2.0, 2.0), kd=(0.05, 0.05)))
    walk = _walk(1.6)
    study = SimulationStudy(
        controller="proposed",
        gains=gains,
        gains_source=f"gain file {gains_path}",
        results=(simulate(walk, MotorModel.load(model_path), gains),),
        comparison_gains=pid,
        comparison_source="a hand-set PID",
        comparison=(simulate(walk, MotorModel.load(model_path), pid),),
    )
    content = metrics_report(study.results, study.comparison).to_dict()
    series_path = folder / "simulation.json.gz"
    references = {
        "gains_sha256": sha256_file(gains_path),
        "model_sha256": sha256_file(model_path),
    }
    write_simulation_series(series_path, study, references)
    plain_path = folder / "metrics_plain.json"
    write_json_atomic(plain_path, content)
    named_path = folder / "metrics.json"
    write_json_atomic(
        named_path,
        {
            **content,
            "provenance": {
                "gains_sha256": sha256_file(gains_path),
                "model_sha256": sha256_file(model_path),
            },
        },
    )
    return {
        "model": model_path,
        "log": log_path,
        "validation": validation_path,
        "gains": gains_path,
        "metrics": named_path,
        "metrics_plain": plain_path,
        "series": series_path,
        "folder": folder,
        "study": study,  # the simulation study behind the metrics files
    }


def _run(*arguments: Any) -> int:
    return main(["report", *(str(a) for a in arguments)])


def _study_files(results: dict[str, Any]) -> list[Path]:
    return [results[k] for k in ("model", "log", "validation", "metrics", "gains")]


@pytest.fixture(scope="module")
def study_output(results: dict[str, Any]) -> Path:
    """The study report rebuilt once from every result file (``DIR/study.html``, ``.pdf``)."""
    out = results["folder"] / "study_report"
    assert _run(*_study_files(results), "--out", out) == 0
    return out


def test_study_report_has_every_expected_figure_and_table(
    results: dict[str, Any], study_output: Path
) -> None:
    page = _parse(study_output / "study.html")
    expected = {
        "table-1",
        "metrics-runs",
        "gain-files",
        "model-parameters",
        "drive-logs",
        "provenance-inputs",
        "provenance-versions",
    }
    assert expected <= set(page.tables)
    validation = read_json(results["validation"])
    traces, channels = len(validation["traces"]), len(validation["channels"])
    # the drive log, the Bode/step figure, Fig. 4 and the residual plots of every validation
    # log, a residual-test figure for every channel, the pole map of the gain file
    assert page.svg_count == 1 + 1 + 2 * traces + channels + 1
    assert {"drive-log-1", "model-bode-step", "fig4-1", "residual-1", "pole-map"} <= set(
        page.figures
    )
    text = (study_output / "study.html").read_text(encoding="utf-8")
    # no series file given: the report says that Fig. 5 and Fig. 6 are left out, and why
    assert "Fig. 5 and Fig. 6 are drawn for 0 of 1 walks" in text
    assert "mrba-tune simulate --series" in text
    hashes = {row[3] for row in page.tables["provenance-inputs"][1:]}
    assert {sha256_file(p)[:12] + "\u2026" for p in _study_files(results)} <= hashes
    assert (study_output / "study.pdf").read_bytes().startswith(b"%PDF")


def test_every_number_in_table_1_equals_the_metrics_json(
    results: dict[str, Any], tmp_path: Path
) -> None:
    from mrba_tune.report.simulation import PAPER_TABLE_1

    assert _run(results["model"], results["metrics"], "--out", tmp_path) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["simulation.html", "simulation.pdf"]
    page = _parse(tmp_path / "simulation.html")
    table = page.tables["table-1"]
    summary = read_json(results["metrics"])["summary"]
    assert table[0][1:5] == [
        "PID |e_x| [cm]",
        "PID |e_y| [cm]",
        "proposed |e_x| [cm]",
        "proposed |e_y| [cm]",
    ]
    assert [row[0] for row in table[1:]] == ["Avg.", "Max."]
    for row, stat in zip(table[1:], ("mean", "max"), strict=True):
        keys = (f"{stat}_abs_ex_cm", f"{stat}_abs_ey_cm")
        expected = [summary["pid"][k] for k in keys] + [summary["proposed"][k] for k in keys]
        assert [float(cell) for cell in row[1:5]] == [round(v, 2) for v in expected]
        for cell, key in zip(row[5:7], keys, strict=True):
            pid_value, proposed_value = summary["pid"][key], summary["proposed"][key]
            reduction = 100.0 * (pid_value - proposed_value) / pid_value
            assert cell.endswith(" %") and float(cell[:-2]) == round(reduction, 1)
        for cell, key in zip(row[7:9], keys, strict=True):
            paper = f"{PAPER_TABLE_1['pid'][key]:.2f} / {PAPER_TABLE_1['proposed'][key]:.2f}"
            assert cell == paper
    runs = page.tables["metrics-runs"][1:]
    content = read_json(results["metrics"])
    for row, run in zip(runs, content["runs"] + content["comparison_runs"], strict=True):
        assert row[1] == run["controller"]
        assert float(row[5]) == round(run["mean_abs_ex_cm"], 2)
        assert float(row[8]) == round(run["max_abs_ey_cm"], 2)


def test_table_1_from_the_metrics_file_equals_the_simulation_report_s(
    results: dict[str, Any],
) -> None:
    """The rebuilt Table 1 shows exactly what ``simulate --report`` showed for the same runs."""
    from mrba_tune.report.simulation import table_1_rows as simulation_table_1
    from mrba_tune.report.study import table_1_rows
    from mrba_tune.sim.metrics import MetricsReport

    metrics = MetricsReport.from_dict(read_json(results["metrics"]))
    assert table_1_rows(metrics.summary) == simulation_table_1(results["study"])


def test_same_files_give_byte_identical_reports(
    results: dict[str, Any], study_output: Path
) -> None:
    names = ("study.html", "study.pdf")
    first = [(study_output / name).read_bytes() for name in names]
    # The same command again (the command line, --out included, is part of the provenance).
    assert _run(*_study_files(results), "--out", study_output) == 0
    assert [(study_output / name).read_bytes() for name in names] == first


def test_html_loads_nothing_from_the_network(study_output: Path) -> None:
    text = (study_output / "study.html").read_text(encoding="utf-8")
    assert network_references(text) == []
    assert "<script" not in text and "<link" not in text


def _refused(capsys: pytest.CaptureFixture[str], out: Path, *files: Any) -> str:
    code = _run(*files, "--out", out)
    error = capsys.readouterr().err.strip()
    assert code == 3
    assert len(error.splitlines()) == 1
    assert not out.exists()  # nothing written
    return error


def test_model_that_does_not_match_the_logs_channels_is_refused(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = results["model"].read_text(encoding="utf-8").replace("  left:", "  front:")
    other = tmp_path / "other_model.yaml"
    other.write_text(text, encoding="utf-8")
    error = _refused(capsys, tmp_path / "out", other, results["log"])
    assert "channel 'left' is not in the motor model" in error and "other_model.yaml" in error


def test_validation_of_other_channels_is_refused(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    content = read_json(results["validation"])
    for channel in content["channels"]:
        channel["channel"] = "front_" + channel["channel"]
    other = tmp_path / "validation_other.json"
    write_json_atomic(other, content)
    error = _refused(capsys, tmp_path / "out", results["model"], other)
    assert "validation_other.json" in error and "does not match the motor model" in error


def test_gain_file_tuned_on_another_model_is_refused(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import dataclasses

    from mrba_tune.control.gains import make_provenance, save_gains

    other_model = tmp_path / "axis.yaml"
    shutil.copy(DATA / "reference_axis.yaml", other_model)
    gains = tmp_path / "gains_other.yaml"
    save_gains(
        dataclasses.replace(
            safe_gains(),
            provenance=make_provenance(model_path=other_model),
        ),
        gains,
    )
    error = _refused(capsys, tmp_path / "out", results["model"], gains)
    assert "gains_other.yaml: tuned on a motor model" in error


def test_metrics_from_another_gain_file_are_refused(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    content = read_json(results["metrics"])
    content["provenance"]["gains_sha256"] = "0" * 64
    other = tmp_path / "metrics_other.json"
    write_json_atomic(other, content)
    error = _refused(capsys, tmp_path / "out", results["model"], other, results["gains"])
    assert "metrics_other.json: simulated with gain file 000000000000" in error


def test_metrics_naming_the_gain_checksum_are_accepted(
    results: dict[str, Any], tmp_path: Path
) -> None:
    from mrba_tune.fileio import read_yaml

    content = read_json(results["metrics"])
    content["provenance"] = {"gains_checksum": read_yaml(results["gains"])["checksum"]}
    named = tmp_path / "metrics_checksum.json"
    write_json_atomic(named, content)
    assert _run(results["model"], named, results["gains"], "--out", tmp_path / "out") == 0


def test_metrics_without_a_gain_reference_are_reported_as_unchecked(
    results: dict[str, Any], tmp_path: Path
) -> None:
    files = (results["model"], results["metrics_plain"], results["gains"])
    assert _run(*files, "--kind", "simulation", "--out", tmp_path) == 0
    text = (tmp_path / "simulation.html").read_text(encoding="utf-8")
    assert "does not record which gain file it was simulated with" in text


@pytest.mark.parametrize(
    "problem",
    ["missing", "not a result", "two models", "unknown type", "bad validation", "bad series"],
)
def test_bad_result_files_are_refused(
    problem: str, results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if problem == "missing":
        files: list[Path] = [results["model"], tmp_path / "nowhere.json"]
        expected = "nowhere.json: result file not found"
    elif problem == "not a result":
        stray = tmp_path / "settings.yaml"
        stray.write_text("schema: something/else\n", encoding="utf-8")
        files, expected = [stray], "settings.yaml: not a mrba-tune result file"
    elif problem == "two models":
        second = tmp_path / "model2.yaml"
        shutil.copy(results["model"], second)
        files, expected = [results["model"], second], "a second model file"
    elif problem == "unknown type":
        notes = tmp_path / "notes.txt"
        notes.write_text("x", encoding="utf-8")
        files, expected = [notes], "notes.txt: unknown result file type '.txt'"
    elif problem == "bad validation":
        broken = tmp_path / "validation.json"
        write_json_atomic(broken, {"schema": "mrba-tune/validation/1", "structure": "x"})
        files, expected = [results["model"], broken], "validation.json: malformed validation"
    else:
        broken = tmp_path / "series.json.gz"
        broken.write_bytes(b"not gzip")
        files, expected = [broken], "series.json.gz: cannot read the simulation series"
    assert expected in _refused(capsys, tmp_path / "out", *files)


def test_kind_that_the_files_cannot_make_is_refused(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    error = _refused(capsys, tmp_path / "out", results["model"], "--kind", "tuning")
    assert "a tuning report needs a tuning JSON" in error


def test_help_explains_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--kind" in text and "without recomputing" in text and "exit code 3" in text


def test_library_study_report_and_its_missing_inputs(results: dict[str, Any]) -> None:
    from mrba_tune.report.study import build_study_report

    report = build_study_report(
        model=results["model"],
        validation=[results["validation"]],
        metrics=[results["metrics"]],
        gains=[results["gains"]],
        logs=[results["log"]],
    )
    assert {"table-1", "gain-files", "provenance-inputs"} <= set(report.table_ids())
    assert report.find_table("provenance-inputs").rows[0][0] == "motor model"
    with pytest.raises(ConfigError, match="missing.json: result file not found"):
        build_study_report(model=results["model"], metrics=[results["folder"] / "missing.json"])


def test_metrics_file_round_trips_through_the_report_loader(results: dict[str, Any]) -> None:
    from mrba_tune.report.study import classify_result_files, load_results

    loaded = load_results(classify_result_files([results["model"], results["metrics"]]))
    original = json.loads(results["metrics"].read_text(encoding="utf-8"))
    assert loaded.metrics[0].summary == original["summary"]


def _tuning_result(tuned: dict[str, float]) -> Any:
    from mrba_tune.tuner.tuning import TuningResult

    empty: dict[str, Any] = {}
    return TuningResult(
        status="converged",
        message="",
        config=empty,
        gains={"paper": {"k_x": 14.142135623730951}, "tuned": tuned},
        stability=empty,
        sweep=empty,
        history=empty,
        per_trajectory=[],
        summary=empty,
        cross_validation=[],
        robustness=[],
        sensitivity=[],
        timing_s=empty,
    )


def test_gain_file_that_is_not_the_tuning_result_is_refused() -> None:
    import dataclasses

    from mrba_tune.control.gains import gains_checksum, paper_gains
    from mrba_tune.report.study import LoadedResults, ResultFiles, check_consistency

    gains = dataclasses.replace(paper_gains(), q=(100.0, 400.0))  # K = (10, 20)
    files = ResultFiles(tuning="tuning.json", gains=("gains.yaml",))

    def check(tuned: dict[str, float]) -> list[str]:
        loaded = LoadedResults(
            files=files,
            tuning=_tuning_result(tuned),
            gains=(gains,),
            gain_checksums=(gains_checksum(gains),),
        )
        return check_consistency(loaded)

    assert check({"k_x": 10.0, "k_y": 20.0, "q_y": 400.0, "beta_1": 1.0}) == []
    with pytest.raises(ConfigError, match=r"beta_2 = 66\.6667 but the tuning result"):
        check({"k_x": 10.0, "beta_2": 60.0})
    with pytest.raises(ConfigError, match=r"gains\.yaml: k_y = 20 but the tuning result"):
        check({"k_x": 10.0, "k_y": 21.0})
    with pytest.raises(ConfigError, match="has no tuned 'proposed' gains"):
        check({})


def test_model_report_shows_intervals_and_correlations(
    results: dict[str, Any], tmp_path: Path
) -> None:
    """Hand-computed: stderr 0.02 gives value +/- 0.0392; cov 2e-4 / (0.02 * 0.02) = +0.500."""
    from mrba_tune.fileio import dump_yaml, read_yaml

    content = read_yaml(results["model"])
    left = content["channels"]["left"]
    for name in ("input_gain", "viscous_friction"):
        left["parameters"][name].update(stderr=0.02, fixed=False)
    left["covariance"] = {
        "names": ["input_gain", "viscous_friction"],
        "matrix": [[4e-4, 2e-4], [2e-4, 4e-4]],
    }
    left["fit"] = {"fit_percent": 97.5, "rmse": 0.05, "samples": 1200}
    model = tmp_path / "fitted.yaml"
    model.write_text(dump_yaml(content), encoding="utf-8")
    assert _run(model, "--out", tmp_path / "out") == 0
    page = _parse(tmp_path / "out" / "identification.html")
    parameters = {(row[0], row[1]): row for row in page.tables["model-parameters"][1:]}
    assert parameters[("left", "input_gain")][4] == "[1.3808, 1.4592]"
    assert parameters[("left", "inertia")][3:5] == ["fixed", ""]
    correlation = page.tables["model-correlation-left"]
    assert correlation[1] == ["input_gain", "+1.000", "+0.500"]
    assert page.tables["model-fit"][1] == ["left", "97.5", "0.05", "1200"]


def test_series_file_round_trips(results: dict[str, Any]) -> None:
    from mrba_tune.report.study import read_simulation_series

    study = results["study"]
    back = read_simulation_series(results["series"])
    assert back.gains == study.gains and back.comparison_gains == study.comparison_gains
    for mine, theirs in zip(
        (*back.results, *back.comparison), (*study.results, *study.comparison), strict=True
    ):
        assert mine.trajectory == theirs.trajectory
        np.testing.assert_array_equal(mine.error_m, theirs.error_m)
        np.testing.assert_array_equal(mine.robot_pose_world, theirs.robot_pose_world)


def test_series_rebuild_draws_fig_5_and_fig_6(results: dict[str, Any], tmp_path: Path) -> None:
    files = [results[k] for k in ("model", "series", "metrics", "gains")]
    assert _run(*files, "--out", tmp_path) == 0
    page = _parse(tmp_path / "simulation.html")
    for prefix in ("fig5", "fig6", "observer", "voltage"):
        assert f"{prefix}-straight-walk" in page.figures
    # the metrics file reproduces the series' runs, so Table 1 appears once
    assert "table-1" in page.tables and "table-1-2" not in page.tables
    summary = read_json(results["metrics"])["summary"]
    avg = page.tables["table-1"][1]
    assert float(avg[1]) == round(summary["pid"]["mean_abs_ex_cm"], 2)


def test_metrics_that_are_not_from_the_series_runs_are_refused(
    results: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    content = read_json(results["metrics"])
    content["runs"][0]["max_abs_ex_cm"] += 0.5
    other = tmp_path / "metrics_edited.json"
    write_json_atomic(other, content)
    error = _refused(capsys, tmp_path / "out", results["model"], results["series"], other)
    assert "metrics_edited.json: proposed on 'straight walk' has max_abs_ex_cm" in error
    assert "the metrics are not from these runs" in error


# -- the paper's figures in the study report ------------------------------------------------------


def _turning_walk(duration_s: float) -> Any:
    from mrba_tune.data.trajectories import HumanTrajectory

    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    ramp = np.clip((t - 0.4) / 0.8, 0.0, 1.0)
    heading = 0.4 * ramp * t
    speed = 0.7 * ramp
    x = np.cumsum(speed * np.cos(heading)) / RATE_HZ
    y = np.cumsum(speed * np.sin(heading)) / RATE_HZ
    return HumanTrajectory("turning walk", t, x, y, heading, RATE_HZ, 0.4)


@pytest.fixture(scope="module")
def cli_results(results: dict[str, Any]) -> dict[str, Any]:
    """Result files written by the CLI with the flags the study report needs."""
    folder = results["folder"] / "cli"
    folder.mkdir()
    walks = []
    for walk in (_walk(1.6), _turning_walk(1.8)):
        path = folder / f"{walk.name.replace(' ', '_')}.csv"
        walk.to_csv(path)
        walks.append(path)
    validation = folder / "validation.json"
    assert (
        main(
            ["validate", str(results["model"]), str(results["log"]), "--traces"]
            + ["--out", str(validation)]
        )
        == 0
    )
    series, metrics = folder / "simulation.json.gz", folder / "metrics.json"
    arguments = ["simulate", "--model", str(results["model"]), "--trajectory", *map(str, walks)]
    arguments += ["--out", str(metrics), "--series", str(series)]
    assert main(arguments) == 0
    return {
        "validation": validation,
        "series": series,
        "metrics": metrics,
        "walks": walks,
        "folder": folder,
    }


def test_validate_traces_keep_the_tested_residual(
    results: dict[str, Any], cli_results: dict[str, Any]
) -> None:
    """For a velocity log the tested residual is the free-run estimate minus the measurement."""
    content = read_json(cli_results["validation"])
    (trace,) = content["traces"]
    assert trace["residual_output"] == "speed [rad/s]"
    simulated = np.array(trace["simulated_speed_rad_s"])
    measured = np.array(trace["measured_speed_rad_s"])
    np.testing.assert_allclose(np.array(trace["residual"]), simulated - measured, atol=1e-12)
    assert len(trace["time_s"]) == LOG_SAMPLES


def test_validate_without_traces_writes_none(results: dict[str, Any], tmp_path: Path) -> None:
    out = tmp_path / "v.json"
    assert main(["validate", str(results["model"]), str(results["log"]), "--out", str(out)]) == 0
    assert "traces" not in read_json(out)


def test_simulate_series_is_a_figure_series_of_the_same_runs(cli_results: dict[str, Any]) -> None:
    import gzip

    from mrba_tune.report.study import FIGURE_SERIES, is_figure_series, read_simulation_series
    from mrba_tune.sim.closed_loop import SERIES

    raw = cli_results["series"].read_bytes()
    assert raw[:2] == b"\x1f\x8b" and is_figure_series(cli_results["series"])
    content = json.loads(gzip.decompress(raw))
    assert content["figure_series"]["strides"] == [1, 1, 1, 1]  # short walks: every sample
    for run in content["results"] + content["comparison"]:
        for name in SERIES:
            assert (len(run[name]) > 0) == (name in FIGURE_SERIES), name
    study = read_simulation_series(cli_results["series"])
    metrics = read_json(cli_results["metrics"])
    runs = {
        (r["trajectory"], r["controller"]) for r in metrics["runs"] + metrics["comparison_runs"]
    }
    assert {(r.trajectory, r.controller) for r in (*study.results, *study.comparison)} == runs
    # the rounded error reproduces the metrics file's maximum to 7 digits
    first = metrics["runs"][0]
    chosen = next(r for r in study.results if r.trajectory == first["trajectory"])
    onset = chosen.time_s >= chosen.walking_onset_s - 1e-12
    peak = 100 * float(np.max(np.abs(chosen.error_m[onset, 0])))
    assert peak == pytest.approx(first["max_abs_ex_cm"], rel=1e-6)


def _study_page(results: dict[str, Any], cli_results: dict[str, Any], out: Path) -> Path:
    from mrba_tune.report.study import write_study_report

    html, _ = write_study_report(
        out,
        model=results["model"],
        validation=[cli_results["validation"]],
        metrics=[cli_results["metrics"]],
        simulations=[cli_results["series"]],
        gains=[results["gains"]],
        logs=[results["log"]],
        trajectories=cli_results["walks"],
        command="mrba-tune study studies/small.yaml",
    )
    return html


@pytest.fixture(scope="module")
def series_study(results: dict[str, Any], cli_results: dict[str, Any]) -> Path:
    """The study report with Fig. 4 traces and the series of every walk (its HTML path)."""
    return _study_page(results, cli_results, results["folder"] / "reports" / "small")


def test_study_report_has_fig_4_5_6_for_every_log_and_walk(
    results: dict[str, Any], series_study: Path
) -> None:
    html = series_study
    page = _parse(html)
    text = html.read_text(encoding="utf-8")
    walks = ("straight_walk", "turning_walk")  # named by their files
    for walk in walks:
        assert f"fig5-{walk}" in page.figures and f"fig6-{walk}" in page.figures
        assert f"<figcaption>Fig. 5: walk {walk}:" in text
        assert f"<figcaption>Fig. 6: walk {walk}:" in text
    assert "<figcaption>Fig. 4: validation_log.csv:" in text
    assert "98." in text.split("<figcaption>Fig. 4:")[1].split("</figcaption>")[0]  # fit %
    assert "Fig. 5 and Fig. 6 are drawn for every walk (2)." in text
    # both controllers of the simulate command on each walk, in Fig. 6's caption
    fig6 = text.split("<figcaption>Fig. 6: walk turning_walk:")[1].split("</figcaption>")[0]
    assert "paper gains: max |e_x|" in fig6 and "PID baseline: max |e_x|" in fig6
    assert "Command: mrba-tune study studies/small.yaml" in text
    # names relative to the report folder: no absolute path anywhere in the page
    assert str(results["folder"]) not in text
    assert '<h3 id="log-validation-log-csv">Log validation_log.csv</h3>' in text
    inputs = page.tables["provenance-inputs"]
    assert all(not row[1].startswith("/") for row in inputs[1:])
    pdf = html.with_suffix(".pdf").read_bytes()
    boxes = re.findall(rb"/MediaBox \[ ?0 0 ([\d.]+) ([\d.]+) ?\]", pdf)
    assert len(boxes) == len(re.findall(rb"/Type /Page\b", pdf)) > 10
    assert {(round(float(w), 2), round(float(h), 2)) for w, h in boxes} == {(595.28, 841.89)}


def test_study_report_bytes_are_reproducible(
    results: dict[str, Any], cli_results: dict[str, Any], series_study: Path
) -> None:
    """The same files give the same page (the PDF's determinism is tested in test_report and
    by test_same_files_give_byte_identical_reports)."""
    from mrba_tune.report.study import build_study_report

    again = build_study_report(
        model=results["model"],
        validation=[cli_results["validation"]],
        metrics=[cli_results["metrics"]],
        simulations=[cli_results["series"]],
        gains=[results["gains"]],
        logs=[results["log"]],
        trajectories=cli_results["walks"],
        command="mrba-tune study studies/small.yaml",
        base=series_study.parent,
    )
    assert again.to_html() == series_study.read_text(encoding="utf-8")


def test_tuning_report_draws_the_robustness_map_and_names_missing_pareto_keys() -> None:
    from mrba_tune.report.tuning import robustness_maps, tuning_report

    entries = [
        {
            "drive_bandwidth_rad_s": bandwidth,
            "delay_samples": delay,
            "observer_input": "measured",
            "spectral_radius": 0.9 + 0.05 * delay,
            "stable": 0.9 + 0.05 * delay < 1.0,
        }
        for bandwidth in (None, 30.0)
        for delay in (0, 1, 2, 3)
    ]
    result = _tuning_result({"k_x": 10.0})
    report = tuning_report(result, {"robustness_map": entries})
    assert "robustness-map" in report.figure_ids()
    assert robustness_maps(result, {"robustness_map": {"tuned": entries}}) == {"tuned": entries}
    assert "robustness-map" not in tuning_report(result, {}).figure_ids()
    text = report.to_html()
    assert "sweep.&lt;controller&gt;.tracking_cm2" in text or "per-walk terms" in text
