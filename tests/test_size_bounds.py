"""Bounds before work: trajectory time columns, drive-log sample counts, metrics files, and the
exact speed clamp of the runtime controller (each case named in the issue it comes from)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from test_trajectories import waist_markers_world, write_c3d, write_csv, write_trc
from test_trajectory_rigs import RIGS, pelvis_path, write_bvh

from mrba_tune.cli import main
from mrba_tune.control.controller import limit_command
from mrba_tune.data import logs, trajectories
from mrba_tune.data.trajectories import load_trajectory
from mrba_tune.errors import ConfigError, LogFormatError, TrajectoryFormatError

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
WALK = DATA / "walking/generated/scenario_30s_seed1.csv"


def _walk_columns(rate_hz: float = 100.0, duration_s: float = 4.0) -> tuple[np.ndarray, ...]:
    time_s = np.arange(int(duration_s * rate_hz) + 1) / rate_hz
    x, y, heading, _height, _roll = pelvis_path(time_s)
    return time_s, x, y, heading


# ------------------------------------------------------------------------------------------------
# Trajectory time columns
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("factor", "unit", "word"),
    [(1e3, "ms", "milliseconds"), (1e6, "us", "microseconds"), (1e9, "ns", "nanoseconds")],
)
def test_a_time_column_in_another_unit_is_refused_naming_it_and_read_with_the_flag(
    tmp_path: Path, factor: float, unit: str, word: str
) -> None:
    time_s, x, y, heading = _walk_columns()
    path = write_csv(tmp_path / "walk.csv", time_s * factor, x, y, heading)
    with pytest.raises(TrajectoryFormatError) as caught:
        load_trajectory(path)
    message = str(caught.value)
    assert str(path) in message and f"looks like {word} (100 Hz)" in message
    assert f"--time-unit {unit}" in message and "\n" not in message
    # Read in its unit, it is the walk written in seconds (known truth: the same samples).
    reference = load_trajectory(write_csv(tmp_path / "s.csv", time_s, x, y, heading))
    loaded = load_trajectory(path, time_unit=unit)
    np.testing.assert_allclose(loaded.time_s, reference.time_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(loaded.x_m, reference.x_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(loaded.heading_rad, reference.heading_rad, rtol=0, atol=1e-9)


def test_the_issues_two_row_file_spanning_1e9_s_is_refused_before_any_allocation(
    tmp_path: Path,
) -> None:
    """60 bytes that resampled at 200 Hz would allocate 1.46 TB; refused within 1 MB."""
    path = tmp_path / "two.csv"
    path.write_text("time,x,y,heading\n0,0,0,0\n1000000000,1,0,0\n")
    assert path.stat().st_size < 60
    tracemalloc.start()
    try:
        with pytest.raises(TrajectoryFormatError, match="not a plausible rate for a walk"):
            load_trajectory(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20, f"peak {peak} bytes"


def test_a_walk_longer_than_the_limit_is_refused_and_one_just_within_is_read(
    tmp_path: Path,
) -> None:
    """The 3.3 h 'walk' of the issue (a time column in ms) at a plausible rate; the bound."""
    rate = 10.0  # the lowest plausible rate (0.1 s steps), so the span is what is checked
    for duration, refused in (
        (trajectories.MAX_TRAJECTORY_DURATION_S + 1.0, True),
        (1800.0, False),
    ):
        time_s = np.arange(int(duration * rate) + 1) / rate
        x = 0.5 * np.sin(2 * np.pi * time_s / 60.0)
        path = write_csv(tmp_path / f"long_{duration:g}.csv", time_s, x, 0 * x, 0 * x)
        if refused:
            with pytest.raises(TrajectoryFormatError, match=r"span 3601 s \(1 h\).*longer than"):
                load_trajectory(path, sample_rate_hz=10.0)
        else:
            assert load_trajectory(path, sample_rate_hz=10.0).duration_s == pytest.approx(1800.0)


@pytest.mark.parametrize(("gap_s", "refused"), [(1.0, True), (0.11, True), (0.09, False)])
def test_a_time_gap_over_0_1_s_is_refused_as_the_marker_readers_do(
    tmp_path: Path, gap_s: float, refused: bool
) -> None:
    time_s, x, y, heading = _walk_columns(rate_hz=100.0)
    later = time_s > 2.0
    time_s = time_s + np.where(later, gap_s - 0.01, 0.0)
    path = write_csv(tmp_path / "gap.csv", time_s, x, y, heading)
    if refused:
        with pytest.raises(TrajectoryFormatError) as caught:
            load_trajectory(path)
        assert f"a {gap_s:g} s gap between t = 2 s" in str(caught.value)
        assert "longer than the 0.1 s that is interpolated" in str(caught.value)
    else:
        load_trajectory(path)


def test_a_heading_in_degrees_is_refused_naming_the_fix(tmp_path: Path) -> None:
    time_s, x, y, heading = _walk_columns()
    path = write_csv(tmp_path / "deg.csv", time_s, x, y, np.degrees(heading))
    with pytest.raises(TrajectoryFormatError) as caught:
        load_trajectory(path)
    message = str(caught.value)
    assert "look like degrees" in message and "degrees * pi / 180" in message
    # The same walk in radians passes, and so does the shipped generated walk (turns included).
    load_trajectory(write_csv(tmp_path / "rad.csv", time_s, x, y, heading))
    walk = load_trajectory(WALK)
    peak = np.max(np.abs(np.diff(walk.heading_rad))) * walk.sample_rate_hz
    assert 0.1 < peak < trajectories.MAX_YAW_RATE_RAD_S  # it turns, at a human rate


@pytest.mark.parametrize("rate_hz", [1e-6, 2.0, 2e5])
@pytest.mark.parametrize("kind", ["c3d", "trc", "bvh"])
def test_marker_and_bvh_files_with_an_implausible_frame_rate_are_refused(
    tmp_path: Path, kind: str, rate_hz: float
) -> None:
    """Two frames a microhertz apart are 11.6 days: refused at once, naming the frame rate."""
    frames = 3
    time_s = np.arange(frames) / rate_hz
    x, y, heading, _h, _r = pelvis_path(np.arange(frames) / 100.0)
    markers = waist_markers_world(x, y, heading)
    if kind == "c3d":
        path = write_c3d(tmp_path / "w.c3d", rate_hz, markers, ("L_IAS", "R_IAS", "L_IPS", "R_IPS"))
    elif kind == "trc":
        path = _trc_at(tmp_path / "w.trc", time_s, markers, rate_hz)
    else:
        rig = dataclasses.replace(RIGS["translating-root-z-up-m-120hz"], rate_hz=rate_hz)
        path = write_bvh(tmp_path / "w.bvh", rig, duration_s=2.0 / rate_hz)
    start = time.monotonic()
    with pytest.raises(TrajectoryFormatError) as caught:
        load_trajectory(path)
    assert time.monotonic() - start < 5.0
    assert str(path) in str(caught.value)
    assert "frame rate" in str(caught.value) or "not a plausible rate" in str(caught.value)


def _trc_at(path: Path, time_s: np.ndarray, markers: np.ndarray, rate_hz: float) -> Path:
    from test_trajectories import OPENSIM_NAMES

    write_trc(path, time_s, markers, OPENSIM_NAMES)
    lines = path.read_text().splitlines()
    fields = lines[2].split("\t")
    fields[0] = fields[1] = fields[5] = repr(rate_hz)
    lines[2] = "\t".join(fields)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_simulate_takes_time_unit_and_names_it_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A walk written in ms, read with --time-unit ms, simulates as the walk in seconds."""
    time_s, x, y, heading = _walk_columns()
    seconds = write_csv(tmp_path / "s.csv", time_s, x, y, heading)
    walk = write_csv(tmp_path / "ms.csv", time_s * 1e3, x, y, heading)
    model = tmp_path / "m.yaml"
    shutil.copy(DATA / "drive/synthetic/reference_wheels.yaml", model)
    out = tmp_path / "metrics.json"
    argv = ["simulate", "--model", str(model), "--no-compare", "--trajectory"]
    assert main([*argv, str(walk), "--out", str(out)]) == 3
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "--time-unit ms" in error and not out.exists()
    assert main([*argv, str(walk), "--time-unit", "ms", "--out", str(out)]) == 0
    assert main([*argv, str(seconds), "--out", str(tmp_path / "reference.json")]) == 0
    run = json.loads(out.read_text())["runs"][0]
    reference = json.loads((tmp_path / "reference.json").read_text())["runs"][0]
    assert run["duration_s"] > 0.02 and run["human_path_m"] > 0
    # The same walk: equal to rounding (t * 1e3 * 1e-3 is not always t to the last bit).
    assert run.keys() == reference.keys()
    for key, value in reference.items():
        if isinstance(value, float):
            assert run[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        elif key != "trajectory":
            assert run[key] == value, key


# ------------------------------------------------------------------------------------------------
# Drive logs: a sample limit, checked before parsing
# ------------------------------------------------------------------------------------------------


def test_a_log_over_the_sample_limit_is_refused_before_parsing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """MAX_LOG_SAMPLES + 1 rows (never parsed: pandas is not called) vs exactly the limit."""
    import pandas as pd

    header = b"time,voltage_left,voltage_right,velocity_left,velocity_right\n"
    path = tmp_path / "big.csv"
    path.write_bytes(header + b"0,0,0,0,0\n" * (logs.MAX_LOG_SAMPLES + 1))

    def never(*args: object, **kwargs: object) -> None:
        raise AssertionError("the log was parsed")

    monkeypatch.setattr(pd, "read_csv", never)
    with pytest.raises(LogFormatError) as caught:
        logs.read_drive_log(path)
    message = str(caught.value)
    assert f"{logs.MAX_LOG_SAMPLES + 1:,} samples, over the limit of 500,000" in message
    assert "head -n 500001 big.csv" in message and "awk 'NR == 1 || NR % 10 == 2'" in message
    monkeypatch.undo()
    # Exactly at the limit (no line break after the last row: still counted) it is parsed.
    path.write_bytes(header + b"0,0,0,0,0\n" * (logs.MAX_LOG_SAMPLES - 1) + b"0,0,0,0,0")
    assert logs._count_csv_rows(path) == logs.MAX_LOG_SAMPLES
    with pytest.raises(LogFormatError, match="time is repeated at row 2"):
        logs.read_drive_log(path)  # parsed, then refused for its (constant) time


def test_a_parquet_log_and_a_frame_over_the_limit_are_refused_too(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import pandas as pd

    monkeypatch.setattr(logs, "MAX_LOG_SAMPLES", 1000)
    n = 1001
    t = np.arange(n) / 200.0
    frame = pd.DataFrame({"time": t, "voltage": np.sin(t), "velocity": np.cos(t)})
    path = tmp_path / "big.parquet"
    frame.to_parquet(path)
    with pytest.raises(LogFormatError, match="1,001 samples, over the limit of 1,000"):
        logs.read_drive_log(path)
    with pytest.raises(LogFormatError, match="1,001 samples"):
        logs.drive_log_from_frame(frame, "frame.csv")
    logs.drive_log_from_frame(frame.iloc[:1000].copy(), "frame.csv")


def test_identify_refuses_the_issues_large_log_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The 4.2 M-row log of the issue: exit 3 in seconds, not minutes of silence."""
    header = b"time,voltage_left,voltage_right,velocity_left,velocity_right\n"
    path = tmp_path / "huge.csv"
    path.write_bytes(header + b"0.0,1.0,1.0,1.0,1.0\n" * 4_200_000)
    out = tmp_path / "model.yaml"
    start = time.monotonic()
    assert main(["identify", str(path), "--out", str(out)]) == 3
    elapsed = time.monotonic() - start
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "4,200,000 samples" in error and not out.exists()
    assert elapsed < 30.0


# ------------------------------------------------------------------------------------------------
# Metrics files read by the report
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def metrics_payload(tmp_path_factory: pytest.TempPathFactory) -> dict:
    folder = tmp_path_factory.mktemp("metrics")
    model = folder / "m.yaml"
    shutil.copy(DATA / "drive/synthetic/reference_wheels.yaml", model)
    time_s, x, y, heading = _walk_columns(duration_s=3.0)
    walk = write_csv(folder / "w.csv", time_s, x, y, heading)
    out = folder / "metrics.json"
    argv = ["simulate", "--model", str(model), "--trajectory", str(walk), "--no-compare"]
    assert main([*argv, "--out", str(out)]) == 0
    return dict(json.loads(out.read_text()))


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda d: d["runs"][0].update(mean_abs_ex_cm=math.nan), "runs[0].mean_abs_ex_cm is not"),
        (lambda d: d["runs"][0].update(rms_error_cm=math.inf), "runs[0].rms_error_cm is not a"),
        (lambda d: d["summary"]["proposed"].update(x=-math.inf), "summary.proposed.x is not"),
        (
            lambda d: d["runs"][0].update(mean_abs_ex_cmm=1.0),
            "runs[0]: unknown key 'mean_abs_ex_cmm' (did you mean 'mean_abs_ex_cm'?)",
        ),
        (lambda d: d.update(sumary={}), "unknown key 'sumary' (did you mean 'summary'?)"),
    ],
)
def test_report_refuses_nan_and_unknown_keys_in_a_metrics_file(
    tmp_path: Path, metrics_payload: dict, capsys: pytest.CaptureFixture[str], edit, expected
) -> None:
    data = json.loads(json.dumps(metrics_payload))
    data.setdefault("summary", {}).setdefault("proposed", {})
    edit(data)
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(data))  # json writes NaN and Infinity, as another tool would
    out = tmp_path / "report"
    capsys.readouterr()
    assert main(["report", str(path), "--out", str(out)]) == 3
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and str(path) in error and expected in error, error
    assert not out.exists()


def test_the_unedited_metrics_file_is_reported(
    tmp_path: Path, metrics_payload: dict, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps(metrics_payload))
    assert main(["report", str(path), "--out", str(tmp_path / "report")]) == 0


def test_metrics_from_dict_names_a_run_that_is_not_a_mapping() -> None:
    from mrba_tune.sim.metrics import SCHEMA, MetricsReport

    with pytest.raises(ConfigError, match=r"runs\[0\]: expected a mapping, found list"):
        MetricsReport.from_dict({"schema": SCHEMA, "runs": [[1, 2]]})


# ------------------------------------------------------------------------------------------------
# The runtime clamp: never 1 ULP over the limit
# ------------------------------------------------------------------------------------------------


def test_limit_command_never_returns_a_speed_above_its_limit() -> None:
    """200 000 saturating commands as in the audit (3 809 were 1 ULP over on main)."""
    rng = np.random.default_rng(20)
    n = 200_000
    command = rng.uniform(-50.0, 50.0, (n, 2)) * rng.choice([1e-2, 1.0, 1e3], (n, 1))
    v_max = np.full(n, 1.5)
    w_max = np.full(n, 3.0)
    limited, active = limit_command(command, v_max, w_max)
    assert np.all(np.abs(limited[:, 0]) <= v_max)
    assert np.all(np.abs(limited[:, 1]) <= w_max)
    # Direction kept: the same signs, the same ratio to within rounding of the clamp.
    assert np.all(np.sign(limited) == np.sign(command))
    ratio = limited / command
    np.testing.assert_allclose(ratio[:, 0], ratio[:, 1], rtol=4e-16, atol=0)
    # A binding limit is reached to within 1 ULP below, never above (3.0000000000000004).
    binding = np.abs(command[:, 1]) * 1.5 > np.abs(command[:, 0]) * 3.0
    saturated = active & binding
    assert saturated.sum() > 20_000
    assert np.all(np.abs(limited[saturated, 1]) >= np.nextafter(3.0, 0.0))
    assert np.any(np.abs(limited[saturated, 1]) == 3.0)
    inside = ~active
    np.testing.assert_array_equal(limited[inside], command[inside])
