"""Drive logs: reading voltage and wheel-motion records (CSV or Parquet) and checking them.

A drive log has one row a sample, SI units and named columns:

- ``time`` [s], strictly increasing at a steady rate;
- per wheel ``<ch>`` in ``left``, ``right``: ``voltage_<ch>`` [V] and one of ``velocity_<ch>``
  [rad/s], ``position_<ch>`` [rad] or ``counts_<ch>`` (encoder counts, ``counts_per_rev`` a
  revolution, 4096 by default);
- a single-axis log (one drive) drops the suffix: ``voltage`` and ``velocity`` / ``position`` /
  ``counts``. Its channel is called ``axis``.

Other column names are read through ``column_map`` (``{"voltage": "vir", "position": "qm"}``).
When a channel has several motion columns the most direct one is used: velocity, then position,
then counts.

Position and counts are kept as a position measurement, not differentiated for the fit: the
identification fits them on position directly (output error on the integrated model speed).
Differentiating encoder counts amplifies the quantisation error by 1/h and colours it, which
would make the residual tests and the Gauss-Newton intervals meaningless; the position error of
an encoder is bounded by one count and close to white while the wheel moves. A speed is still
derived for the equation-error initialiser, the k-step prediction and the plots, by a central
difference followed by a zero-phase (forward-backward) Butterworth low-pass, which does not shift
the signal in time (:func:`zero_phase_derivative`).

Checks on load (each failure is a one-line :class:`~mrba_tune.errors.LogFormatError` naming the
file, the problem and the fix): readable non-empty file no larger than :data:`MAX_LOG_BYTES` and
with at most :data:`MAX_LOG_SAMPLES` rows (both checked before parsing), no column named twice in
the raw header (pandas would silently rename the copy), rows no longer than the header, required
columns present, numeric column types (a boolean, text-typed Parquet or date column is refused, not
coerced), no NaN/inf, magnitudes within :data:`MAX_ABS_VALUE` (SI units), at least
:data:`MIN_SAMPLES` rows, strictly increasing time, a sample rate between :data:`MIN_RATE_HZ` and
:data:`MAX_RATE_HZ` (else the time column is in another unit: the message names the ``time_unit`` /
``--time-unit`` that fits), no gross gap (a step longer than :data:`MAX_GAP_RATIO` times the
median). Sample-time jitter is reported; voltages beyond the battery limit are flagged as warnings,
not errors.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrba_tune.errors import LogFormatError, closest_match


def _misspelt(wanted: str, columns: Sequence[str]) -> str:
    """`` (is 'voltge' a misspelling?)`` for the found column closest to ``wanted``.

    Columns that are themselves names the reader knows (``velocity_left`` when
    ``velocity_right`` is wanted) are never offered: they are not misspellings.
    """
    import difflib

    known = {"time"} | {
        f"{kind}{suffix}"
        for kind in ("voltage", *MOTION_KINDS)
        for suffix in ("", *(f"_{c}" for c in CHANNELS))
    }
    candidates = [c for c in columns if c not in known]
    matches = difflib.get_close_matches(wanted, candidates, n=1, cutoff=0.6)
    return f" (is '{matches[0]}' a misspelling?)" if matches else ""


MIN_SAMPLES = 50
# A drive log larger than this is refused before parsing (split it into experiments).
MAX_LOG_BYTES = 1 << 30
#: Most samples one drive log may hold (8.3 min at 1 kHz, 42 min at 200 Hz): rows are
#: counted before parsing, so a longer log is refused in about a second instead of fitting
#: for minutes in silence. Cut it into experiments or decimate it.
MAX_LOG_SAMPLES = 500_000
# Sample rates a wheel-drive log can have; outside, the time column is in another unit.
MIN_RATE_HZ = 5.0
MAX_RATE_HZ = 100e3
# Time column units and their factor to seconds (``--time-unit``).
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
_UNIT_WORDS = {"s": "seconds", "ms": "milliseconds", "us": "microseconds", "ns": "nanoseconds"}
# No wheel drive reaches these magnitudes (SI units: V, rad/s, rad); beyond them a value is a
# unit or logging error, and near the float limit it would overflow later computations.
MAX_ABS_VALUE = 1e6
MAX_ABS_TIME_S = 1e12
MAX_GAP_RATIO = 2.5
JITTER_WARNING = 0.01
DEFAULT_COUNTS_PER_REV = 4096
MOTION_KINDS = ("velocity", "position", "counts")
CHANNELS = ("left", "right")
BASE_NAMES = ("time", "voltage", "velocity", "position", "counts")


@dataclass(frozen=True)
class DriveLog:
    """One experiment: voltages and wheel motion of one or two channels.

    Attributes
    ----------
    path : str
        The file the log was read from (or a label for synthetic data).
    time_s : ndarray, shape (N,)
        Sample times [s], strictly increasing.
    voltage_V : ndarray, shape (N, C)
        Applied voltage per channel [V].
    measurement : ndarray, shape (N, C)
        The measured motion: speed [rad/s] when ``measured == "velocity"``, else angle [rad].
    measured : str
        ``"velocity"`` or ``"position"`` (counts are converted to an angle on load).
    channel_names : tuple of str
        ``("left", "right")``, ``("left",)``, ``("right",)`` or ``("axis",)``.
    source_kind : str
        The column kind read: ``velocity``, ``position`` or ``counts``.
    warnings : tuple of str
        Problems that did not stop the load (voltage beyond the battery, jitter).
    """

    path: str
    time_s: NDArray[np.float64]
    voltage_V: NDArray[np.float64]
    measurement: NDArray[np.float64]
    measured: str
    channel_names: tuple[str, ...]
    source_kind: str = "velocity"
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV
    warnings: tuple[str, ...] = field(default=())

    def __str__(self) -> str:
        # Messages that name "the log" name its file, whether given as a path or as a DriveLog.
        return self.path

    @property
    def samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def sample_time_s(self) -> float:
        """Median sample interval [s]."""
        return float(np.median(np.diff(self.time_s)))

    @property
    def sample_rate_hz(self) -> float:
        return 1.0 / self.sample_time_s

    @property
    def jitter(self) -> float:
        """Standard deviation of the sample interval relative to its median."""
        steps = np.diff(self.time_s)
        return float(np.std(steps) / np.median(steps))

    def speed_rad_s(self) -> NDArray[np.float64]:
        """Wheel speed of shape (N, C) [rad/s]: the measurement, or its zero-phase derivative."""
        if self.measured == "velocity":
            return self.measurement
        return zero_phase_derivative(self.time_s, self.measurement)

    def channel(self, name: str) -> DriveLog:
        """The log restricted to one channel."""
        index = self.channel_names.index(name)
        return DriveLog(
            self.path,
            self.time_s,
            self.voltage_V[:, index : index + 1],
            self.measurement[:, index : index + 1],
            self.measured,
            (name,),
            self.source_kind,
            self.counts_per_rev,
            self.warnings,
        )

    def summary(self) -> dict[str, Any]:
        """Plain-data description for result files (no arrays)."""
        return {
            "path": self.path,
            "samples": self.samples,
            "duration_s": float(self.time_s[-1] - self.time_s[0]),
            "sample_rate_hz": self.sample_rate_hz,
            "jitter": self.jitter,
            "channels": list(self.channel_names),
            "measured": self.measured,
            "source_kind": self.source_kind,
            "warnings": list(self.warnings),
        }


def zero_phase_derivative(
    time_s: NDArray[np.float64], position: NDArray[np.float64], cutoff_ratio: float = 0.1
) -> NDArray[np.float64]:
    """Derivative of ``position`` (shape (N, C)) without time shift.

    A central difference (exact for a quadratic, no delay) is followed by a second-order
    Butterworth low-pass run forwards and backwards (zero phase), with its cutoff at
    ``cutoff_ratio`` times the Nyquist frequency, to suppress the amplified quantisation noise.
    """
    from scipy.signal import butter, filtfilt

    position = np.asarray(position, dtype=float)
    derivative = np.gradient(position, time_s, axis=0)
    if position.shape[0] <= 15:
        return derivative
    b, a = butter(2, cutoff_ratio)
    return np.asarray(filtfilt(b, a, derivative, axis=0, padtype="odd"), dtype=float)


def _duplicated_columns(path: Path, names: Sequence[str]) -> None:
    """Refuse a header that names a column twice (also after trimming spaces, or by case).

    pandas renames a second ``voltage_left`` to ``voltage_left.1`` and reads the first without a
    word, so the check runs on the raw header.
    """
    seen: dict[str, int] = {}
    for index, raw in enumerate(names):
        name = str(raw).strip()
        folded = name.casefold()
        if folded in seen:
            first = names[seen[folded]]
            same = "" if str(first).strip() == name else f" ('{first}' and '{raw}')"
            raise LogFormatError(
                f"{path}: column '{name}' appears twice in the header{same}, columns "
                f"{seen[folded] + 1} and {index + 1}; it is ambiguous which one holds the data: "
                "remove or rename one (--map NAME=COLUMN picks a column)"
            )
        seen[folded] = index


def _csv_header(path: Path) -> list[str]:
    import csv

    try:
        with open(path, encoding="utf-8", newline="") as handle:
            return next(csv.reader(handle, skipinitialspace=True), [])
    except (UnicodeDecodeError, csv.Error) as error:
        raise LogFormatError(
            f"{path}: cannot read the header ({error}); save as UTF-8 CSV"
        ) from None


def _read_table(path: Path) -> Any:
    import pandas as pd

    if not path.exists():
        raise LogFormatError(f"{path}: file not found; check the path")
    if not path.is_file():
        raise LogFormatError(f"{path}: is not a file; give a .csv or .parquet drive log")
    size = path.stat().st_size
    if size == 0:
        raise LogFormatError(f"{path}: file is empty; expected a header row and samples")
    if size > MAX_LOG_BYTES:
        raise LogFormatError(
            f"{path}: {size / (1 << 30):.3g} GB, over the {MAX_LOG_BYTES / (1 << 30):g} GB limit "
            "for one drive log (refused before parsing); split it into several experiments"
        )
    suffix = path.suffix.lower()
    try:
        if suffix in (".parquet", ".pq"):
            import pyarrow.parquet as pq

            _duplicated_columns(path, pq.read_schema(path).names)
            _check_sample_count(path, pq.read_metadata(path).num_rows)
            return pd.read_parquet(path)
        if suffix in (".csv", ".txt"):
            _duplicated_columns(path, _csv_header(path))
            _check_sample_count(path, _count_csv_rows(path))
            frame = pd.read_csv(path, skipinitialspace=True)
            if not isinstance(frame.index, pd.RangeIndex):
                # pandas turns the first column into the index when every row has one field
                # more than the header: all columns would be shifted by one.
                raise LogFormatError(
                    f"{path}: the rows have more fields than the header "
                    f"({len(frame.columns)} names); every row needs one value a column"
                )
            return frame
    except LogFormatError:
        raise
    except pd.errors.EmptyDataError:
        raise LogFormatError(f"{path}: file is empty; expected a header row and samples") from None
    except (OSError, ValueError, pd.errors.ParserError) as error:
        raise LogFormatError(f"{path}: cannot parse the table ({_first_line(error)})") from None
    except Exception as error:  # pyarrow raises its own error types on corrupt files
        raise LogFormatError(
            f"{path}: cannot read ({type(error).__name__}: {_first_line(error)})"
        ) from None
    raise LogFormatError(
        f"{path}: unknown file type '{suffix}'; drive logs are .csv or .parquet files"
    )


def _count_csv_rows(path: Path) -> int:
    """Data rows of a CSV file (lines after the header), counted in 4 MB blocks (0.1 s for
    200 MB) without parsing."""
    lines = 0
    last = b"\n"
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            lines += block.count(b"\n")
            last = block[-1:]
    if last != b"\n":
        lines += 1  # a last line without a line break
    return max(0, lines - 1)


def _check_sample_count(path: Path | str, rows: int) -> None:
    """Refuse a drive log with more than :data:`MAX_LOG_SAMPLES` samples, naming the fix."""
    if rows > MAX_LOG_SAMPLES:
        name = Path(path).name
        raise LogFormatError(
            f"{path}: {rows:,} samples, over the limit of {MAX_LOG_SAMPLES:,} for one drive log "
            "(refused before parsing; identification on more would run for minutes); cut it "
            f"into experiments (head -n {MAX_LOG_SAMPLES + 1} {name} > part.csv) or decimate "
            f"it (every 10th sample: awk 'NR == 1 || NR % 10 == 2' {name} > decimated.csv)"
        )


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def _resolve_columns(
    path: Path, columns: Sequence[str], column_map: Mapping[str, str]
) -> tuple[str, dict[str, tuple[str, str, str]]]:
    """Return the time column and, per channel, (voltage column, motion kind, motion column)."""
    present = set(columns)
    logical_names = [f"{b}_{c}" for b in BASE_NAMES[1:] for c in CHANNELS] + list(BASE_NAMES)
    for name, mapped in column_map.items():
        if name not in logical_names:
            raise LogFormatError(
                f"{path}: --map name '{name}' is not a drive-log column"
                f"{closest_match(name, logical_names)}; use one of {sorted(logical_names)}"
            )
        if mapped not in present:
            raise LogFormatError(
                f"{path}: --map {name}={mapped}: column '{mapped}' not found"
                f"{closest_match(mapped, columns)}; found {sorted(present)}"
            )

    def column(name: str) -> str | None:
        target = column_map.get(name, name)
        return target if target in present else None

    time_column = column("time")
    if time_column is None:
        raise LogFormatError(
            f"{path}: column 'time' missing{_misspelt('time', columns)}; "
            f"found {sorted(present)} (use --map time=COLUMN)"
        )
    found: dict[str, tuple[str, str, str]] = {}
    for suffix, channel_name in [(f"_{c}", c) for c in CHANNELS] + [("", "axis")]:
        voltage = column(f"voltage{suffix}")
        motion = [(k, column(f"{k}{suffix}")) for k in MOTION_KINDS]
        motion = [(k, c) for k, c in motion if c is not None]
        if voltage is None and not motion:
            continue
        if voltage is None:
            wanted = f"voltage{suffix}"
            raise LogFormatError(
                f"{path}: column '{wanted}' missing{_misspelt(wanted, columns)}; "
                f"found {sorted(present)} (use --map {wanted}=COLUMN)"
            )
        if not motion:
            wanted = f"velocity{suffix}"
            raise LogFormatError(
                f"{path}: channel '{channel_name}' has '{voltage}' but no motion column "
                f"(velocity{suffix}, position{suffix} or counts{suffix})"
                f"{_misspelt(wanted, columns)}; found {sorted(present)} "
                f"(add the column, or use --map {wanted}=COLUMN)"
            )
        kind, motion_column = motion[0]
        found[channel_name] = (voltage, kind, str(motion_column))
    if not found:
        raise LogFormatError(
            f"{path}: no drive channel found: need 'voltage_left'/'voltage_right' or 'voltage' "
            f"with a velocity, position or counts column; found {sorted(present)} "
            "(use --map NAME=COLUMN)"
        )
    if "axis" in found and len(found) > 1:
        raise LogFormatError(
            f"{path}: mixes a single-axis 'voltage' column with per-wheel columns; "
            "keep one layout a file"
        )
    kinds = {kind for _, kind, _ in found.values()}
    if len({"velocity" if k == "velocity" else "position" for k in kinds}) > 1:
        raise LogFormatError(
            f"{path}: channels mix velocity and position measurements ({sorted(kinds)}); "
            "log the same quantity for every wheel"
        )
    return time_column, found


def _numeric(
    path: Path, frame: Any, column: str, text_source: bool, limit: float, unit: str
) -> NDArray[np.float64]:
    """The column as floats; refused if not numbers, not finite, or beyond ``limit``.

    Numbers stored as something else (booleans, text in a Parquet file, dates) are refused,
    not coerced: a typed file that stores them so was written by a program that meant
    something else. Only a CSV, which has no types, has its cells parsed as numbers.
    """
    import pandas as pd
    from pandas.api import types

    raw = frame[column]
    dtype = raw.dtype
    if types.is_bool_dtype(dtype):
        raise LogFormatError(
            f"{path}: column '{column}' holds booleans (true/false), not numbers; "
            "drive logs hold numbers only"
        )
    if text_source is False and (types.is_object_dtype(dtype) or types.is_string_dtype(dtype)):
        raise LogFormatError(
            f"{path}: column '{column}' holds text (type {dtype}), not numbers, even where the "
            "text reads as a number; store it as a float or integer column"
        )
    if types.is_complex_dtype(dtype) or not (
        types.is_numeric_dtype(dtype)
        or (text_source and types.is_object_dtype(dtype))
        or (text_source and types.is_string_dtype(dtype))
    ):
        raise LogFormatError(
            f"{path}: column '{column}' has type {dtype}, not a real number type; store it as "
            "a float or integer column"
        )
    if types.is_numeric_dtype(dtype):
        array = raw.to_numpy(dtype=float, na_value=np.nan)
    else:
        values = pd.to_numeric(raw, errors="coerce")
        bad = values.isna() & raw.notna()
        if bool(bad.any()):
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise LogFormatError(
                f"{path}: column '{column}' row {row + 1} is not a number ({raw.iloc[row]!r}); "
                "drive logs hold numbers only"
            )
        array = values.to_numpy(dtype=float, na_value=np.nan)
    finite = np.isfinite(array)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise LogFormatError(
            f"{path}: column '{column}' row {row + 1} is {array[row]} (missing, NaN or inf); "
            "remove or fill the sample"
        )
    return _plausible(path, column, array, limit, unit)


def _plausible(
    path: Path, column: str, array: NDArray[np.float64], limit: float, unit: str
) -> NDArray[np.float64]:
    beyond = np.abs(array) > limit
    if beyond.any():
        row = int(np.flatnonzero(beyond)[0])
        raise LogFormatError(
            f"{path}: column '{column}' row {row + 1} is {array[row]:.6g}, beyond the "
            f"plausibility limit of {limit:g} {unit}; check the log's units or remove the sample"
        )
    return array


def _check_rate(path: Path, column: str, median_step: float, time_unit: str) -> None:
    """Refuse a sample rate no drive log has, naming the ``--time-unit`` that fits."""
    rate = 1.0 / median_step
    if MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        return
    declared = f" read as {_UNIT_WORDS[time_unit]}" if time_unit != "s" else ""
    hint = "check the time column"
    for unit, factor in TIME_UNITS.items():
        candidate = rate * TIME_UNITS[time_unit] / factor
        if unit != time_unit and MIN_RATE_HZ <= candidate <= MAX_RATE_HZ:
            hint = (
                f"if '{column}' is in {_UNIT_WORDS[unit]} ({candidate:.6g} Hz), pass "
                f"--time-unit {unit} (drive.time_unit: {unit} in a study)"
            )
            break
    raise LogFormatError(
        f"{path}: time column '{column}'{declared} has a median step of {median_step:.6g} s "
        f"({rate:.6g} Hz), not a plausible drive-log rate ({MIN_RATE_HZ:g} Hz to "
        f"{MAX_RATE_HZ / 1e3:g} kHz); {hint}"
    )


def log_channels(
    path: str | os.PathLike[str], column_map: Mapping[str, str] | None = None
) -> tuple[str, ...]:
    """The channel names of a drive log from its header alone (CSV first line, Parquet schema).

    A cheap check before any work: a missing, unreadable or ambiguous header, or one without a
    complete drive channel, raises the same :class:`LogFormatError` :func:`read_drive_log` would.
    """
    target = Path(path)
    if not target.is_file():
        raise LogFormatError(f"{target}: file not found; check the path")
    suffix = target.suffix.lower()
    if suffix in (".parquet", ".pq"):
        import pyarrow.parquet as pq

        try:
            names = list(pq.read_schema(target).names)
        except Exception as error:  # pyarrow raises its own error types on corrupt files
            raise LogFormatError(
                f"{target}: cannot read ({type(error).__name__}: {_first_line(error)})"
            ) from None
    elif suffix in (".csv", ".txt"):
        names = [name.strip() for name in _csv_header(target)]
    else:
        raise LogFormatError(
            f"{target}: unknown file type '{suffix}'; drive logs are .csv or .parquet files"
        )
    _duplicated_columns(target, names)
    _, channels = _resolve_columns(target, [str(n) for n in names], dict(column_map or {}))
    return tuple(channels)


def read_drive_log(
    path: str | os.PathLike[str] | DriveLog | Any,
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV,
    battery_voltage_V: float = 24.0,
    time_unit: str = "s",
    name: str | None = None,
) -> DriveLog:
    """Read and check one drive log (CSV, Parquet, or a pandas DataFrame).

    Parameters
    ----------
    path : path, pandas.DataFrame or DriveLog
        The ``.csv`` or ``.parquet`` file, or a table in memory with the same columns; a
        DataFrame gets exactly the checks a file gets (it is not modified). A
        :class:`DriveLog` is returned as it is (it was checked when read).
    column_map : mapping, optional
        Logical column name -> column in the file, e.g. ``{"voltage": "vir", "position": "qm"}``.
    counts_per_rev : int
        Encoder counts per revolution for ``counts`` columns (default 4096).
    battery_voltage_V : float
        Voltages beyond +/- this value are flagged in :attr:`DriveLog.warnings`.
    time_unit : str
        Unit of the time column: ``s`` (default), ``ms``, ``us`` or ``ns``. A time column
        whose sample rate is implausible in the declared unit is refused, naming the unit that
        fits.
    name : str, optional
        What messages call a DataFrame (default ``DataFrame``); ignored for files.

    Returns
    -------
    DriveLog
        ``measurement`` holds speed [rad/s] or angle [rad] (counts converted) of shape (N, C).

    Raises
    ------
    LogFormatError
        Naming the file and the problem, for every failed check listed in the module docstring.
    """
    if isinstance(path, DriveLog):
        return path
    if not isinstance(path, (str, os.PathLike)) and _is_frame(path):
        if counts_per_rev <= 0:
            raise LogFormatError(
                f"{name or 'DataFrame'}: counts per revolution must be positive, got "
                f"{counts_per_rev}"
            )
        return drive_log_from_frame(
            path.copy(),
            name or "DataFrame",
            column_map,
            counts_per_rev,
            battery_voltage_V,
            time_unit=time_unit,
        )
    if not isinstance(path, (str, os.PathLike)):
        raise LogFormatError(
            f"a drive log is a file path or a pandas DataFrame, not {type(path).__name__}"
        )
    target = Path(path)
    if time_unit not in TIME_UNITS:
        raise LogFormatError(
            f"{target}: unknown time unit '{time_unit}'{closest_match(time_unit, TIME_UNITS)}; "
            f"use one of {list(TIME_UNITS)}"
        )
    if counts_per_rev <= 0:
        raise LogFormatError(
            f"{target}: counts per revolution must be positive, got {counts_per_rev}"
        )
    frame = _read_table(target)
    return drive_log_from_frame(
        frame, target, column_map, counts_per_rev, battery_voltage_V, time_unit=time_unit
    )


def _is_frame(value: Any) -> bool:
    """True for a pandas DataFrame (checked without importing pandas for file paths)."""
    if isinstance(value, (str, os.PathLike, DriveLog)):
        return False
    import pandas as pd

    return isinstance(value, pd.DataFrame)


def drive_log_from_frame(
    frame: Any,
    path: str | os.PathLike[str],
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV,
    battery_voltage_V: float = 24.0,
    warnings: Sequence[str] = (),
    time_unit: str = "s",
) -> DriveLog:
    """Check a table already in memory (a pandas DataFrame) exactly as :func:`read_drive_log`.

    For readers of other containers (ROS 2 bags): ``path`` names the source in messages;
    ``warnings`` are the reader's own, carried into :attr:`DriveLog.warnings`. Columns of a
    text file (CSV) may be parsed from text; any other source must hold numbers.
    """
    target = Path(path)
    if time_unit not in TIME_UNITS:
        raise LogFormatError(
            f"{target}: unknown time unit '{time_unit}'{closest_match(time_unit, TIME_UNITS)}; "
            f"use one of {list(TIME_UNITS)}"
        )
    text_source = target.suffix.lower() in (".csv", ".txt")
    columns = [str(c) for c in frame.columns]
    frame.columns = columns
    time_column, channels = _resolve_columns(target, columns, dict(column_map or {}))
    _check_sample_count(target, len(frame))
    if len(frame) < MIN_SAMPLES:
        raise LogFormatError(
            f"{target}: {len(frame)} sample rows; at least {MIN_SAMPLES} are needed to fit a model"
        )
    time_s = _numeric(target, frame, time_column, text_source, np.inf, "")
    time_s = time_s * TIME_UNITS[time_unit] if time_unit != "s" else time_s
    steps = np.diff(time_s)
    if np.any(steps <= 0):
        row = int(np.flatnonzero(steps <= 0)[0]) + 1
        what = "repeated" if steps[row - 1] == 0 else "decreasing"
        raise LogFormatError(
            f"{target}: time is {what} at row {row + 1} ({float(time_s[row - 1])!r} -> "
            f"{float(time_s[row])!r}); "
            "time must increase strictly (sort the log or drop duplicate samples)"
        )
    median_step = float(np.median(steps))
    _check_rate(target, time_column, median_step, time_unit)
    _plausible(target, time_column, time_s, MAX_ABS_TIME_S, "s")
    if np.max(steps) > MAX_GAP_RATIO * median_step:
        row = int(np.argmax(steps)) + 1
        raise LogFormatError(
            f"{target}: gap of {steps[row - 1]:.6g} s at row {row + 1} "
            f"(median sample interval {median_step:.6g} s); split the log at the gap"
        )
    warnings = list(warnings)
    jitter = float(np.std(steps) / median_step)
    if jitter > JITTER_WARNING:
        warnings.append(
            f"{target}: sample-interval jitter {100 * jitter:.2f}% of the median "
            f"{median_step:.6g} s; the model is simulated on the logged time stamps"
        )
    voltages, motions, kinds = [], [], []
    for name, (voltage_column, kind, motion_column) in channels.items():
        voltage = _numeric(target, frame, voltage_column, text_source, MAX_ABS_VALUE, "V")
        peak = float(np.max(np.abs(voltage)))
        if peak > battery_voltage_V:
            warnings.append(
                f"{target}: channel '{name}' voltage reaches {peak:.3g} V, beyond the "
                f"{battery_voltage_V:g} V battery limit; check the log units"
            )
        unit = {"velocity": "rad/s", "position": "rad"}.get(kind, "counts")
        limit = MAX_ABS_VALUE * (counts_per_rev / (2.0 * np.pi) if kind == "counts" else 1.0)
        motion = _numeric(target, frame, motion_column, text_source, limit, unit)
        if kind == "counts":
            motion = motion * (2.0 * np.pi / counts_per_rev)
        voltages.append(voltage)
        motions.append(motion)
        kinds.append(kind)
    measured = "velocity" if kinds[0] == "velocity" else "position"
    return DriveLog(
        path=str(target),
        time_s=time_s,
        voltage_V=np.column_stack(voltages),
        measurement=np.column_stack(motions),
        measured=measured,
        channel_names=tuple(channels),
        source_kind=kinds[0],
        counts_per_rev=counts_per_rev,
        warnings=tuple(warnings),
    )


def read_drive_logs(
    paths: Sequence[str | os.PathLike[str] | DriveLog],
    column_map: Mapping[str, str] | None = None,
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV,
    battery_voltage_V: float = 24.0,
    time_unit: str = "s",
) -> list[DriveLog]:
    """Read several logs (several experiments); they must have the same channels.

    Items that are already :class:`DriveLog` objects are taken as they are.
    """
    if not paths:
        raise LogFormatError("no drive log given; pass at least one LOG file")
    logs = [
        read_drive_log(p, column_map, counts_per_rev, battery_voltage_V, time_unit) for p in paths
    ]
    first = logs[0]
    for log in logs[1:]:
        if log.channel_names != first.channel_names:
            raise LogFormatError(
                f"{log.path}: channels {list(log.channel_names)} differ from "
                f"{list(first.channel_names)} in {first.path}; fit logs of the same drive together"
            )
    return logs


def write_drive_log(
    path: str | os.PathLike[str],
    time_s: NDArray[np.float64],
    columns: Mapping[str, NDArray[np.float64]],
    float_format: str | None = None,
) -> None:
    """Write a drive log (CSV or Parquet by extension) atomically; ``time`` first."""
    import io

    import pandas as pd

    from mrba_tune.fileio import write_bytes_atomic, write_text_atomic

    frame = pd.DataFrame({"time": np.asarray(time_s, dtype=float), **columns})
    target = Path(path)
    if target.suffix.lower() in (".parquet", ".pq"):
        buffer = io.BytesIO()
        frame.to_parquet(buffer, index=False, compression="zstd")
        write_bytes_atomic(target, buffer.getvalue())
    else:
        write_text_atomic(target, frame.to_csv(index=False, float_format=float_format))
