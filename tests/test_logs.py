"""Drive-log reading and its boundary checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mrba_tune.data.logs import (
    MIN_SAMPLES,
    read_drive_log,
    read_drive_logs,
    write_drive_log,
    zero_phase_derivative,
)
from mrba_tune.errors import LogFormatError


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


# ------------------------------------------------------------------------------------------------
# Plausibility: duplicated columns, time units, dtypes, magnitudes
# ------------------------------------------------------------------------------------------------


def _csv_text(n: int = 200, scale: float = 1.0) -> list[str]:
    t, cols = _columns(n)
    lines = ["time," + ",".join(cols)]
    for i in range(n):
        lines.append(
            ",".join(repr(float(v)) for v in [t[i] * scale, *(c[i] for c in cols.values())])
        )
    return lines


def test_a_duplicated_column_is_refused_from_the_raw_header(tmp_path: Path) -> None:
    lines = _csv_text()
    # An all-zero first copy: pandas would read it as 'voltage_left' and rename the real one.
    path = tmp_path / "dup.csv"
    path.write_text(
        "\n".join(
            ["time,voltage_left," + lines[0][5:]]
            + [line.split(",", 1)[0] + ",0," + line.split(",", 1)[1] for line in lines[1:]]
        )
        + "\n"
    )
    with pytest.raises(LogFormatError) as error:
        read_drive_log(path)
    assert str(error.value).startswith(
        f"{path}: column 'voltage_left' appears twice in the header, columns 2 and 3"
    )


@pytest.mark.parametrize("second", [" voltage_left", "Voltage_Left"])
def test_columns_equal_but_for_spaces_or_case_are_ambiguous(tmp_path: Path, second: str) -> None:
    lines = _csv_text()
    path = tmp_path / "amb.csv"
    path.write_text("\n".join([lines[0] + "," + second] + [f"{x},0" for x in lines[1:]]) + "\n")
    with pytest.raises(LogFormatError, match=r"appears twice in the header.*columns 2 and 6"):
        read_drive_log(path)


def test_a_duplicated_parquet_column_is_refused(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    t, cols = _columns()
    arrays = [pa.array(t), *(pa.array(v) for v in cols.values()), pa.array(np.zeros_like(t))]
    names = ["time", *cols, "velocity_left"]
    path = tmp_path / "dup.parquet"
    pq.write_table(pa.Table.from_arrays(arrays, names=names), path)
    with pytest.raises(LogFormatError, match="'velocity_left' appears twice.*columns 4 and 6"):
        read_drive_log(path)


def test_rows_longer_than_the_header_are_refused_not_shifted(tmp_path: Path) -> None:
    lines = _csv_text()
    path = tmp_path / "shifted.csv"
    # pandas would make 'time' the index and read every column one place to the left.
    path.write_text("\n".join([lines[0]] + [f"{x},9" for x in lines[1:]]) + "\n")
    with pytest.raises(LogFormatError, match=r"shifted\.csv: the rows have more fields than"):
        read_drive_log(path)


@pytest.mark.parametrize(
    ("scale", "unit", "word"),
    [(1e3, "ms", "milliseconds"), (1e6, "us", "microseconds"), (1e9, "ns", "nanoseconds")],
)
def test_a_time_column_in_another_unit_is_refused_naming_the_flag(
    tmp_path: Path, scale: float, unit: str, word: str
) -> None:
    path = tmp_path / f"time_{unit}.csv"
    path.write_text("\n".join(_csv_text(scale=scale)) + "\n")
    with pytest.raises(LogFormatError) as error:
        read_drive_log(path)
    step = 5e-3 * scale
    assert f"median step of {step:.6g} s ({1 / step:.6g} Hz)" in str(error.value)
    assert f"if 'time' is in {word} (200 Hz), pass --time-unit {unit}" in str(error.value)
    log = read_drive_log(path, time_unit=unit)
    assert log.sample_rate_hz == pytest.approx(200.0)
    np.testing.assert_allclose(log.time_s, np.arange(200) / 200.0, atol=1e-12)


def test_a_declared_unit_that_does_not_fit_is_refused_too(tmp_path: Path) -> None:
    path = tmp_path / "seconds.csv"
    path.write_text("\n".join(_csv_text()) + "\n")
    with pytest.raises(LogFormatError, match=r"'time' read as milliseconds.*\(200000 Hz\)"):
        read_drive_log(path, time_unit="ms")
    with pytest.raises(LogFormatError, match="unknown time unit 'min'"):
        read_drive_log(path, time_unit="min")


def test_boundaries_of_the_plausible_rate(tmp_path: Path) -> None:
    from mrba_tune.data.logs import MIN_RATE_HZ

    t, cols = _columns(100)
    at_floor = tmp_path / "floor.csv"
    write_drive_log(at_floor, t * (200.0 / MIN_RATE_HZ), cols)  # exactly 5 Hz
    assert read_drive_log(at_floor).sample_rate_hz == pytest.approx(MIN_RATE_HZ)
    below = tmp_path / "below.csv"
    write_drive_log(below, t * (200.0 / MIN_RATE_HZ) * 1.01, cols)
    with pytest.raises(LogFormatError, match="not a plausible drive-log rate"):
        read_drive_log(below)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda v: v > 0, "holds booleans"),
        (lambda v: v.astype(str), r"holds text \(type "),
        (
            lambda v: np.datetime64("2026-01-01") + v.astype("timedelta64[s]"),
            r"has type datetime64\[\w+\], not a real number",
        ),
    ],
)
def test_parquet_columns_of_the_wrong_type_are_refused_not_coerced(
    tmp_path: Path, make: object, message: str
) -> None:
    import pandas as pd

    t, cols = _columns()
    frame = pd.DataFrame({"time": t, **cols})
    frame["voltage_right"] = make(frame["voltage_right"].to_numpy())  # type: ignore[operator]
    path = tmp_path / "typed.parquet"
    frame.to_parquet(path)
    with pytest.raises(LogFormatError, match=rf"typed\.parquet: column 'voltage_right' {message}"):
        read_drive_log(path)


def test_a_csv_boolean_column_is_refused(tmp_path: Path) -> None:
    lines = _csv_text()
    header, rows = lines[0].replace("voltage_right", "flag"), lines[1:]
    body = [
        ",".join(r.split(",")[:2] + ["True" if i % 2 else "False"] + r.split(",")[3:])
        for i, r in enumerate(rows)
    ]
    path = tmp_path / "bool.csv"
    path.write_text("\n".join([header.replace("flag", "voltage_right"), *body]) + "\n")
    with pytest.raises(LogFormatError, match="column 'voltage_right' holds booleans"):
        read_drive_log(path)


def test_integer_and_float32_parquet_columns_are_numbers(tmp_path: Path) -> None:
    import pandas as pd

    t = np.arange(100) / 100.0
    frame = pd.DataFrame(
        {"time": t, "voltage": np.ones(100, dtype=np.float32), "counts": np.arange(100) * 7}
    )
    path = tmp_path / "ints.parquet"
    frame.to_parquet(path)
    log = read_drive_log(path)
    np.testing.assert_allclose(log.measurement[:, 0], np.arange(100) * 7 * 2 * np.pi / 4096)


@pytest.mark.parametrize("value", ["1e308", "-2e6", "1.5e6"])
def test_a_value_beyond_the_plausibility_cap_is_refused_with_column_and_row(
    tmp_path: Path, value: str
) -> None:
    lines = _csv_text()
    cells = lines[18].split(",")
    cells[3] = value  # velocity_left, data row 18
    lines[18] = ",".join(cells)
    path = tmp_path / "huge.csv"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError) as error:
        read_drive_log(path)
    assert str(error.value) == (
        f"{path}: column 'velocity_left' row 18 is {float(value):.6g}, beyond the plausibility "
        "limit of 1e+06 rad/s; check the log's units or remove the sample"
    )


def test_the_cap_applies_to_counts_after_conversion(tmp_path: Path) -> None:
    t = np.arange(100) / 100.0
    path = tmp_path / "counts.csv"
    turns = np.full(100, 1e6 / (2 * np.pi))  # exactly 1e6 rad: allowed
    write_drive_log(path, t, {"voltage": np.ones_like(t), "counts": turns * 4096})
    assert read_drive_log(path).measurement.max() == pytest.approx(1e6)
    write_drive_log(path, t, {"voltage": np.ones_like(t), "counts": turns * 4096 * 1.01})
    with pytest.raises(LogFormatError, match="column 'counts' row 1 .* beyond"):
        read_drive_log(path)


def test_a_log_object_passes_through_the_readers(tmp_path: Path) -> None:
    t, cols = _columns()
    path = tmp_path / "log.csv"
    write_drive_log(path, t, cols)
    log = read_drive_log(path)
    assert read_drive_logs([log]) == [log]
    assert str(log) == str(path)


def test_a_log_over_the_size_cap_is_refused_before_parsing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import mrba_tune.data.logs as logs

    path = tmp_path / "big.csv"
    path.write_text("\n".join(_csv_text()) + "\n")
    monkeypatch.setattr(logs, "MAX_LOG_BYTES", 1000)
    with pytest.raises(LogFormatError, match=r"big\.csv: .* GB, over the .* limit.*before parsing"):
        read_drive_log(path)


def test_a_missing_column_is_not_blamed_on_a_valid_one(tmp_path: Path) -> None:
    import pandas as pd

    from mrba_tune.data.logs import read_drive_log
    from mrba_tune.errors import LogFormatError

    ramp = np.linspace(0.0, 1.0, 50)
    columns = {"time": ramp, "voltage_left": ramp, "velocity_left": ramp, "voltage_right": ramp}
    path = tmp_path / "no_right_speed.csv"
    pd.DataFrame(columns).to_csv(path, index=False)
    with pytest.raises(LogFormatError) as caught:
        read_drive_log(path)
    message = str(caught.value)
    assert "misspelling" not in message  # velocity_left is a real column, not a typo
    assert "--map velocity_right=COLUMN" in message
    pd.DataFrame({**columns, "velocty_right": ramp}).to_csv(path, index=False)
    with pytest.raises(LogFormatError, match=r"is 'velocty_right' a misspelling\?"):
        read_drive_log(path)
