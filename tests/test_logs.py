"""Drive-log reading and its boundary checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mrba_tune.errors import LogFormatError
from mrba_tune.logs import (
    MIN_SAMPLES,
    read_drive_log,
    read_drive_logs,
    write_drive_log,
    zero_phase_derivative,
)


def _columns(n: int = 200) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t = np.arange(n) / 200.0
    return t, {
        "voltage_left": np.sin(t),
        "voltage_right": np.cos(t),
        "velocity_left": 2 * np.sin(t),
        "velocity_right": 3 * np.cos(t),
    }


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_csv_and_parquet(tmp_path: Path, suffix: str) -> None:
    t, cols = _columns()
    path = tmp_path / f"log{suffix}"
    write_drive_log(path, t, cols)
    log = read_drive_log(path)
    assert log.channel_names == ("left", "right")
    assert log.measured == "velocity"
    np.testing.assert_allclose(log.time_s, t)
    np.testing.assert_allclose(log.voltage_V[:, 1], cols["voltage_right"])
    np.testing.assert_allclose(log.measurement[:, 0], cols["velocity_left"])
    assert log.sample_rate_hz == pytest.approx(200.0)
    assert log.warnings == ()


def test_counts_become_angle_with_counts_per_rev(tmp_path: Path) -> None:
    t = np.arange(100) / 100.0
    path = tmp_path / "c.csv"
    write_drive_log(path, t, {"voltage": np.ones_like(t), "counts": np.arange(100.0) * 10})
    log = read_drive_log(path)
    assert log.channel_names == ("axis",)
    assert log.measured == "position" and log.source_kind == "counts"
    np.testing.assert_allclose(log.measurement[:, 0], np.arange(100) * 10 * 2 * np.pi / 4096)
    log2 = read_drive_log(path, counts_per_rev=1000)
    np.testing.assert_allclose(log2.measurement[:, 0], np.arange(100) * 10 * 2 * np.pi / 1000)


def test_column_map_reads_other_names(tmp_path: Path) -> None:
    t = np.arange(100) / 100.0
    path = tmp_path / "m.csv"
    write_drive_log(path, t, {"vir": np.ones_like(t), "qm": t**2})
    log = read_drive_log(path, column_map={"voltage": "vir", "position": "qm"})
    assert log.measured == "position"
    np.testing.assert_allclose(log.measurement[:, 0], t**2)
    with pytest.raises(LogFormatError, match="did you mean 'position'"):
        read_drive_log(path, column_map={"positon": "qm"})
    with pytest.raises(LogFormatError, match="column 'qx' not found"):
        read_drive_log(path, column_map={"position": "qx"})


def test_zero_phase_derivative_has_no_time_shift() -> None:
    t = np.arange(2000) / 200.0
    position = np.sin(2 * np.pi * 0.5 * t)[:, None]
    speed = zero_phase_derivative(t, position)
    expected = 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    interior = slice(100, -100)
    # A delayed estimate would show an error ~ delay * amplitude of the derivative.
    assert np.max(np.abs(speed[interior, 0] - expected[interior])) < 2e-3


def _write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _good_rows(n: int = MIN_SAMPLES + 5) -> list[str]:
    return [f"{k / 100:.2f},1.0,{k * 0.1:.3f}" for k in range(n)]


def _csv(header: str, rows: list[str]) -> str:
    return "\n".join([header, *rows]) + "\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "file is empty"),
        ("time,voltage,velocity\n", "sample rows"),
        (_csv("time,voltage,velocity", _good_rows()[:1]), "1 sample rows"),
        (
            _csv("time,voltge,velocity", _good_rows()),
            "column 'voltage' missing .is 'voltge' a misspelling",
        ),
        (_csv("time,voltage", [r.rsplit(",", 1)[0] for r in _good_rows()]), "no motion column"),
        (_csv("tme,voltage,velocity", _good_rows()), "column 'time' missing"),
        (
            _csv("time,voltage,velocity", [*_good_rows()[:10], "0.10,abc,1.0", *_good_rows()[11:]]),
            "not a number",
        ),
        (
            _csv("time,voltage,velocity", [*_good_rows()[:10], "0.10,nan,1.0", *_good_rows()[11:]]),
            "NaN",
        ),
        (
            _csv("time,voltage,velocity", [*_good_rows()[:10], "0.09,1,1.0", *_good_rows()[11:]]),
            "time is repeated",
        ),
        (
            _csv("time,voltage,velocity", [*_good_rows()[:10], "0.05,1,1.0", *_good_rows()[11:]]),
            "time is decreasing",
        ),
        (_csv("time,voltage,velocity", [*_good_rows()[:10], *_good_rows(60)[20:]]), "gap of"),
    ],
)
def test_bad_logs_raise_one_line_naming_the_file(tmp_path: Path, text: str, message: str) -> None:
    path = _write_text(tmp_path / "bad.csv", text)
    with pytest.raises(LogFormatError, match=message) as info:
        read_drive_log(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file_and_unknown_type(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match="file not found"):
        read_drive_log(tmp_path / "nope.csv")
    path = _write_text(tmp_path / "x.json", "{}")
    with pytest.raises(LogFormatError, match="unknown file type"):
        read_drive_log(path)


def test_voltage_beyond_battery_and_jitter_are_warnings(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    t = np.arange(200) / 200.0 + rng.uniform(-1e-4, 1e-4, 200)
    path = tmp_path / "w.csv"
    write_drive_log(path, t, {"voltage": np.full(200, 30.0), "velocity": np.zeros(200)})
    log = read_drive_log(path)
    assert any("beyond the 24 V battery limit" in w for w in log.warnings)
    assert any("jitter" in w for w in log.warnings)
    assert log.jitter > 0.01


def test_several_logs_must_share_channels(tmp_path: Path) -> None:
    t, cols = _columns()
    write_drive_log(tmp_path / "a.csv", t, cols)
    write_drive_log(tmp_path / "b.csv", t, {"voltage": cols["voltage_left"], "velocity": t})
    logs = read_drive_logs([tmp_path / "a.csv", tmp_path / "a.csv"])
    assert len(logs) == 2
    with pytest.raises(LogFormatError, match="differ"):
        read_drive_logs([tmp_path / "a.csv", tmp_path / "b.csv"])
