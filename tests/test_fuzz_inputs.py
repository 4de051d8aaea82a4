"""Fuzzing the command line with malformed inputs: the error contract holds for every one.

Hypothesis generates broken drive logs, gain files, model files and study files by mutating
valid ones (one mutation a case, each chosen so the result cannot be valid), and semantic
gain-file forgeries (well-typed values beyond the workspace, floors, ceilings and documented
maxima, or raised gains with the actuator record dropped, claims recomputed and the file
re-signed), and runs them through the CLI entry point in-process (``mrba_tune.cli.main``). For
every case:

- the exit code is the documented one (3 bad input; 4 is allowed only where the gain-file safety
  recheck may refuse);
- stderr is exactly one line and names the file;
- no output file is written;
- "internal error" (reserved for bugs) never appears;
- each case ends in bounded time (a generous bound against the pathological class, such as the
  50 MB gain file that once took minutes; not a speed benchmark).

The issue's named cases are explicit tests below the strategies. The suite runs in well under a
minute.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrba_tune.cli import main
from mrba_tune.fileio import dump_yaml, read_yaml

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets"
CASE_BOUND_S = 30.0
FUZZ = settings(
    max_examples=40,
    deadline=None,  # bounded by CASE_BOUND_S per case, checked in _contract
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,  # the same cases every run: a failure is reproducible
)
LOG_COLUMNS = ("time", "voltage_left", "voltage_right", "velocity_left", "velocity_right")


def _contract(
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    named: Path,
    outputs: list[Path],
    codes: tuple[int, ...] = (3,),
) -> str:
    """Run ``mrba-tune argv`` and assert the error contract; return the error line."""
    capsys.readouterr()
    start = time.monotonic()
    code = main(argv)
    elapsed = time.monotonic() - start
    captured = capsys.readouterr()
    error = captured.err
    assert "internal error" not in error and "Traceback" not in error, error
    assert code in codes, f"exit {code}: {error}"
    lines = error.strip().splitlines()
    assert len(lines) == 1, error
    assert str(named) in lines[0], error
    for path in outputs:
        assert not path.exists(), f"{path} was written: {error}"
    assert elapsed < CASE_BOUND_S, f"{elapsed:.1f} s for {argv}"
    return lines[0]


@pytest.fixture(scope="module")
def workspace() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="mrba_fuzz_") as folder:
        yield Path(folder)


@pytest.fixture(scope="module")
def model(workspace: Path) -> Path:
    path = workspace / "model.yaml"
    shutil.copy(DATA / "drive/synthetic/reference_wheels.yaml", path)
    return path


@pytest.fixture(scope="module")
def gain_text(workspace: Path) -> str:
    from mrba_tune.control.gains import save_gains

    path = workspace / "gains.yaml"
    # A file that records the robot's actuator (the nominal wheels behind the default drive), so
    # a mutation is what is refused, not the missing actuator.
    save_gains(_safe_gains(), path, actuator=_nominal_plant())
    return path.read_text(encoding="utf-8")


def _nominal_plant() -> Any:
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig, nominal_motor_model

    return Plant.build(nominal_motor_model(), RobotConfig())


def _case_folder(workspace: Path) -> Path:
    return Path(tempfile.mkdtemp(dir=workspace))


def _valid_log_rows(n: int = 120) -> list[list[str]]:
    t = np.arange(n) / 200.0
    columns = [t, 6 * np.sin(3 * t), 6 * np.cos(2 * t), 2 * np.sin(3 * t), 2 * np.cos(2 * t)]
    return [[repr(float(c[i])) for c in columns] for i in range(n)]


# ------------------------------------------------------------------------------------------------
# Drive logs
# ------------------------------------------------------------------------------------------------

_BAD_CELLS = ("nan", "inf", "-inf", "", "1e308", "-3e7", "abc", "True", "0x10", "--1", "1.2.3")
_OTHER_NAMES = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_ABC0123456789", min_size=1).filter(
    lambda name: (
        name not in LOG_COLUMNS
        and name.strip()
        and name.split("_")[0] not in ("voltage", "velocity", "position", "counts", "time")
    )
)


@st.composite
def broken_csv_logs(draw: st.DrawFn) -> bytes:
    """A valid two-wheel CSV drive log with one mutation that makes it invalid."""
    header = list(LOG_COLUMNS)
    rows = _valid_log_rows()
    kind = draw(
        st.sampled_from(
            (
                "duplicate_column",
                "drop_column",
                "rename_column",
                "time_unit",
                "bad_cell",
                "swap_rows",
                "repeat_row",
                "too_few_rows",
                "extra_field_everywhere",
                "extra_field_once",
                "missing_field",
                "garbage",
                "header_only",
                "gap",
            )
        )
    )
    if kind == "duplicate_column":
        index = draw(st.integers(0, len(header) - 1))
        header.append(draw(st.sampled_from((header[index], " " + header[index]))))
        fill = draw(st.sampled_from(("0", "copy")))
        rows = [r + [r[index] if fill == "copy" else "0"] for r in rows]
    elif kind == "drop_column":
        index = draw(st.integers(0, len(header) - 1))
        header.pop(index)
        rows = [r[:index] + r[index + 1 :] for r in rows]
    elif kind == "rename_column":
        header[draw(st.integers(0, len(header) - 1))] = draw(_OTHER_NAMES)
    elif kind == "time_unit":
        factor = draw(st.sampled_from((1e3, 1e6, 1e9, 1e-3, 60.0)))
        rows = [[repr(float(r[0]) * factor), *r[1:]] for r in rows]
    elif kind == "bad_cell":
        row = draw(st.integers(0, len(rows) - 1))
        column = draw(st.integers(0, len(header) - 1))
        rows[row][column] = draw(st.sampled_from(_BAD_CELLS))
    elif kind == "swap_rows":
        first = draw(st.integers(0, len(rows) - 2))
        second = draw(st.integers(first + 1, len(rows) - 1))
        rows[first], rows[second] = rows[second], rows[first]
    elif kind == "repeat_row":
        index = draw(st.integers(0, len(rows) - 1))
        rows.insert(index, list(rows[index]))
    elif kind == "too_few_rows":
        rows = rows[: draw(st.integers(0, 49))]
    elif kind == "extra_field_everywhere":
        rows = [r + ["1"] for r in rows]
    elif kind == "extra_field_once":
        rows[draw(st.integers(0, len(rows) - 1))].append("1")
    elif kind == "missing_field":
        index = draw(st.integers(0, len(rows) - 1))
        rows[index] = rows[index][:-1]
    elif kind == "garbage":
        return draw(st.binary(min_size=1, max_size=300))
    elif kind == "header_only":
        rows = []
    elif kind == "gap":
        index = draw(st.integers(1, len(rows) - 1))
        shift = draw(st.sampled_from((0.05, 1.0, 1e300)))
        rows = rows[:index] + [[repr(float(r[0]) + shift), *r[1:]] for r in rows[index:]]
    lines = [",".join(header)] + [",".join(r) for r in rows]
    return ("\n".join(lines) + "\n").encode("utf-8")


@FUZZ
@given(content=broken_csv_logs(), command=st.sampled_from(("identify", "validate")))
def test_fuzzed_csv_drive_logs_keep_the_contract(
    workspace: Path, model: Path, capsys: pytest.CaptureFixture[str], content: bytes, command: str
) -> None:
    folder = _case_folder(workspace)
    log = folder / "drive.csv"
    log.write_bytes(content)
    if command == "identify":
        out, report = folder / "model.yaml", folder / "report"
        argv = ["identify", str(log), "--out", str(out), "--report", str(report)]
    else:
        out, report = folder / "validation.json", folder / "report"
        argv = ["validate", str(model), str(log), "--out", str(out), "--report", str(report)]
    _contract(capsys, argv, log, [out, report])


_PARQUET_MUTATIONS = ("booleans", "text", "dates", "duplicate", "truncated", "huge", "int_time")


@FUZZ
@given(
    mutation=st.sampled_from(_PARQUET_MUTATIONS),
    column=st.sampled_from(LOG_COLUMNS),
    command=st.sampled_from(("identify", "validate")),
)
def test_fuzzed_parquet_drive_logs_keep_the_contract(
    workspace: Path,
    model: Path,
    capsys: pytest.CaptureFixture[str],
    mutation: str,
    column: str,
    command: str,
) -> None:
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = np.array(_valid_log_rows(), dtype=float)
    frame = pd.DataFrame(rows, columns=list(LOG_COLUMNS))
    folder = _case_folder(workspace)
    log = folder / "drive.parquet"
    if mutation == "booleans":
        frame[column] = frame[column] > 0.1
    elif mutation == "text":
        frame[column] = frame[column].astype(str)  # numeric strings: still refused
    elif mutation == "dates":
        frame[column] = pd.to_datetime(frame[column] * 1e3, unit="ms")
    elif mutation == "huge":
        frame.loc[7, column] = 1e308
    elif mutation == "int_time":
        frame["time"] = np.arange(len(frame))  # integer seconds: 1 Hz, implausible
    if mutation == "duplicate":
        table = pa.Table.from_pandas(frame, preserve_index=False)
        table = table.append_column(column, table.column(column))
        pq.write_table(table, log)
    else:
        frame.to_parquet(log)
    if mutation == "truncated":
        data = log.read_bytes()
        log.write_bytes(data[: len(data) // 2])
    out = folder / "out.yaml"
    argv = (
        ["identify", str(log), "--out", str(out)]
        if command == "identify"
        else ["validate", str(model), str(log), "--out", str(out)]
    )
    _contract(capsys, argv, log, [out])


# ------------------------------------------------------------------------------------------------
# Gain files
# ------------------------------------------------------------------------------------------------

_BAD_VALUES = (".nan", ".inf", "-.inf", "abc", "true", "[]", "{}", "1e308", "-1", "null", "!!str 1")


@st.composite
def broken_gain_files(draw: st.DrawFn, text: str) -> str:
    """A valid gain file with one mutation (the parsed content always changes or breaks)."""
    lines = text.splitlines()
    body = [i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")]
    kind = draw(
        st.sampled_from(
            (
                "duplicate_line",
                "change_digit",
                "delete_line",
                "bad_value",
                "unknown_key",
                "anchor",
                "truncate",
                "insert_bytes",
            )
        )
    )
    index = draw(st.sampled_from(body))
    if kind == "duplicate_line":
        keyed = [i for i in body if ":" in lines[i]]
        index = draw(st.sampled_from(keyed))
        lines.insert(index + 1, lines[index])
    elif kind == "change_digit":
        digits = [(i, j) for i in body for j, c in enumerate(lines[i]) if c.isdigit()]
        i, j = draw(st.sampled_from(digits))
        new = draw(st.sampled_from([d for d in "0123456789" if d != lines[i][j]]))
        lines[i] = lines[i][:j] + new + lines[i][j + 1 :]
    elif kind == "delete_line":
        lines.pop(index)
    elif kind == "bad_value":
        valued = [i for i in body if ": " in lines[i]]
        index = draw(st.sampled_from(valued))
        key = lines[index].split(": ", 1)[0]
        lines[index] = f"{key}: {draw(st.sampled_from(_BAD_VALUES))}"
    elif kind == "unknown_key":
        indent = len(lines[index]) - len(lines[index].lstrip())
        name = draw(st.sampled_from(("gain", "K2", "lqr_extra", "note", "betta")))
        lines.insert(index + 1, " " * indent + f"{name}: 1")
    elif kind == "anchor":
        lines.insert(index + 1, "extra_anchor: &a 1")
        lines.insert(index + 2, "extra_alias: *a")
    elif kind == "truncate":
        cut = draw(st.integers(0, len("\n".join(lines[: body[-1]])) - 1))
        return "\n".join(lines)[:cut]
    elif kind == "insert_bytes":
        noise = draw(st.sampled_from(("\x00", "\t\t:", "{[", "'", "\ufeff", "- -", ": :")))
        line = lines[index]
        at = draw(st.integers(0, len(line)))
        lines[index] = line[:at] + noise + line[at:]
    return "\n".join(lines) + "\n"


def _parses_to(text: str, folder: Path) -> Any:
    """What the file means: the canonical gain content and the checksum, or the raw data."""
    from mrba_tune.control.gains import GainSet

    probe = folder / "probe.yaml"
    probe.write_text(text, encoding="utf-8")
    try:
        data = read_yaml(probe)
        # Loading recomputes K = sqrt(Q / R) and accepts a written K within a tolerance of it,
        # so an edit of K below that tolerance changes nothing the file means or the robot uses.
        return GainSet.from_dict(data, "probe").to_dict(), data.get("checksum")
    except Exception:
        return "unreadable"
    finally:
        probe.unlink()


@FUZZ
@given(data=st.data(), command=st.sampled_from(("export", "report")))
def test_fuzzed_gain_files_keep_the_contract(
    workspace: Path,
    gain_text: str,
    capsys: pytest.CaptureFixture[str],
    data: st.DataObject,
    command: str,
) -> None:
    from hypothesis import assume

    text = data.draw(broken_gain_files(gain_text))
    folder = _case_folder(workspace)
    original = _parses_to(gain_text, folder)
    assume(_parses_to(text, folder) != original)  # e.g. noise inside a quoted string
    gains = folder / "gains.yaml"
    gains.write_text(text, encoding="utf-8")
    out = folder / ("gains_ros2.yaml" if command == "export" else "report")
    argv = (
        ["export", str(gains), "--format", "ros2", "--out", str(out)]
        if command == "export"
        else ["report", str(gains), "--kind", "gains", "--out", str(out)]
    )
    _contract(capsys, argv, gains, [out], codes=(3, 4))


# ------------------------------------------------------------------------------------------------
# Semantic gain-file forgeries: valid YAML, valid types, re-signed, claims recomputed
# ------------------------------------------------------------------------------------------------


def _resign(path: Path, content: dict[str, Any]) -> Path:
    """Re-sign ``content`` as a forger would: SHA-256 of its key-sorted compact JSON."""
    import hashlib

    body = {key: value for key, value in content.items() if key != "checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    content["checksum"] = "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()
    path.write_text(dump_yaml(content), encoding="utf-8")
    return path


_FORGERIES = {
    # (section path, key, values that must be refused)
    "setpoint_x_near": (("setpoint",), "x_m", st.floats(1e-6, 0.2)),
    "setpoint_x_far": (("setpoint",), "x_m", st.floats(0.9, 1e6)),
    # |y| >= 0.6 m puts a slider beyond 0.85 m (hypot(0.5, 0.6 - 0.18 + 0.3) = 0.87)
    "setpoint_y_far": (("setpoint",), "y_m", st.floats(0.6, 1e6) | st.floats(-1e6, -0.6)),
    "min_x_tiny": (("limits",), "min_x_m", st.floats(1e-300, 0.0999)),
    "min_distance_low": (("limits",), "min_distance_m", st.floats(0.15, 0.3499)),
    "linear_deceleration": (("limits",), "max_linear_deceleration_m_s2", st.floats(3.0001, 1e300)),
    "angular_deceleration": (
        ("limits",),
        "max_angular_deceleration_rad_s2",
        st.floats(6.0001, 1e300),
    ),
    "delay": (("actuator",), "delay_samples", st.integers(51, 10**29)),
    "extra_delay": (("safety",), "extra_delay_samples", st.integers(51, 10**29)),
    "drive_rate": (("actuator", "drive"), "rate_hz", st.floats(1.0001e5, 1e300)),
    "drive_bandwidth": (("actuator", "drive"), "bandwidth_rad_s", st.floats(3142.0, 1e300)),
    "sample_rate": (("",), "sample_rate_hz", st.floats(1e-300, 9.99) | st.floats(2001.0, 1e300)),
}


@st.composite
def gain_forgeries(draw: st.DrawFn) -> tuple[str, Any]:
    """One semantic forgery: a field given a well-typed value the loader must refuse, or the
    actuator record dropped from raised gains whose claims are recomputed for the ideal one."""
    kind = draw(st.sampled_from((*_FORGERIES, "drive_null", "wheels_null", "version_2")))
    if kind in _FORGERIES:
        return kind, draw(_FORGERIES[kind][2])
    return kind, None


@FUZZ
@given(forgery=gain_forgeries())
def test_semantic_gain_file_forgeries_never_load(
    workspace: Path, gain_text: str, capsys: pytest.CaptureFixture[str], forgery: tuple[str, Any]
) -> None:
    from dataclasses import replace

    from mrba_tune.control.gains import save_gains

    kind, value = forgery
    folder = _case_folder(workspace)
    path = folder / "forged.yaml"
    if kind in _FORGERIES:
        content = json.loads(json.dumps(_parses_to_content(gain_text, folder)))
        section, key, _ = _FORGERIES[kind]
        target = content
        for name in section:
            target = target if not name else target[name]
        target[key] = value
        _resign(path, content)
    else:
        # Raised gains (Q = 5000 I): safe on the ideal actuator, unstable on the default drive.
        raised = replace(_safe_gains(), q=(5000.0, 5000.0))
        recorded = raised if kind != "wheels_null" else replace(raised, drive=_default_drive())
        save_gains(recorded, path)  # claims computed for what the file records
        content = read_yaml(path)
        if kind == "drive_null":
            content["actuator"]["wheels"] = {
                "inertia": [0.5, 0.5],
                "input_gain": [0.925, 0.925],
                "viscous_friction": [2.0, 2.0],
            }
        if kind == "version_2":
            content["schema"] = "mrba-tune/gains/2"
            del content["arm"]
            for name in (
                "min_distance_m",
                "max_linear_deceleration_m_s2",
                "max_angular_deceleration_rad_s2",
            ):
                del content["limits"][name]
        _resign(path, content)
    out = folder / "params.yaml"
    argv = ["export", str(path), "--format", "ros2", "--out", str(out)]
    _contract(capsys, argv, path, [out], codes=(3, 4))
    # With the robot's actual model given, the check runs on it: still never exit 0.
    model = folder / "model.yaml"
    _nominal_model().save(model)
    _contract(capsys, [*argv, "--model", str(model)], path, [out], codes=(3, 4))


def _parses_to_content(text: str, folder: Path) -> Any:
    probe = folder / "valid.yaml"
    probe.write_text(text, encoding="utf-8")
    return read_yaml(probe)


def _default_drive() -> Any:
    from mrba_tune.plant.drive import DEFAULT_DRIVE

    return DEFAULT_DRIVE


def _nominal_model() -> Any:
    from mrba_tune.plant.robot import nominal_motor_model

    return nominal_motor_model()


# ------------------------------------------------------------------------------------------------
# Motor model files
# ------------------------------------------------------------------------------------------------

_MODEL_BAD_VALUES = st.sampled_from(
    (True, False, "0.78", "abc", None, [], {}, 1e-300, -1.0, 0.0, 1e308, -1e308, 10**40)
)
_PARAMETERS = ("inertia", "input_gain", "viscous_friction", "coulomb_friction", "torque_offset")


@st.composite
def broken_model_files(draw: st.DrawFn) -> dict[str, Any]:
    """The nominal model file with one mutation that makes it invalid."""
    content = json.loads(json.dumps(_nominal_model().to_dict()))
    channel = content["channels"][draw(st.sampled_from(("left", "right")))]["parameters"]
    kind = draw(
        st.sampled_from(("value", "stderr", "fixed", "unknown", "missing", "rate", "not_mapping"))
    )
    name = draw(st.sampled_from(_PARAMETERS))
    if kind == "value":
        value = draw(_MODEL_BAD_VALUES)
        # 0 and negative values are valid for frictions and the offset: pick a refused one
        if name in ("viscous_friction", "coulomb_friction", "torque_offset"):
            value = draw(st.sampled_from((True, "0.78", None, [], 1e308, -1e308, 10**40)))
        channel[name]["value"] = value
    elif kind == "stderr":
        channel[name]["stderr"] = draw(st.sampled_from((-1.0, True, "0.1", None, 1e400)))
    elif kind == "fixed":
        channel[name]["fixed"] = draw(st.sampled_from(("yes", 1, 0, None, "true")))
    elif kind == "unknown":
        channel[draw(st.sampled_from(("inertai", "gain", "damping", "J")))] = {"value": 1.0}
    elif kind == "missing":
        del channel[name]
    elif kind == "rate":
        content["sample_rate_hz"] = draw(st.sampled_from((0, -200.0, True, "200", 1e12, None)))
    else:
        channel[name] = draw(st.sampled_from((1.0, "x", [1.0], None)))
    return content


@FUZZ
@given(content=broken_model_files(), command=st.sampled_from(("validate", "simulate", "export")))
def test_fuzzed_model_files_keep_the_contract(
    workspace: Path,
    gain_text: str,
    capsys: pytest.CaptureFixture[str],
    content: dict[str, Any],
    command: str,
) -> None:
    folder = _case_folder(workspace)
    model = folder / "model.yaml"
    model.write_text(dump_yaml(content), encoding="utf-8")
    out = folder / "out.json"
    if command == "validate":
        log = _write_log(folder / "log.csv", _valid_log_rows())
        argv = ["validate", str(model), str(log), "--out", str(out)]
    elif command == "simulate":
        walk = DATA / "walking/generated/scenario_30s_seed1.csv"
        argv = ["simulate", "--model", str(model), "--trajectory", str(walk), "--out", str(out)]
    else:
        gains = folder / "gains.yaml"
        gains.write_text(gain_text, encoding="utf-8")
        argv = ["export", str(gains), "--format", "ros2", "--model", str(model), "--out", str(out)]
    _contract(capsys, argv, model, [out])


# ------------------------------------------------------------------------------------------------
# Study files
# ------------------------------------------------------------------------------------------------


def _valid_study(folder: Path) -> dict[str, Any]:
    def rel(path: Path) -> str:
        return os.path.relpath(path, folder)

    return {
        "name": "fuzz",
        "output": "out_fuzz",
        "drive": {
            "estimation": [rel(DATA / "drive/synthetic/estimation_1.csv")],
            "validation": [rel(DATA / "drive/synthetic/validation_1.csv")],
            "fix": {"left.input_gain": 1.42, "right.input_gain": 1.38},
            "counts_per_rev": 4096,
        },
        "walking": {"training": [rel(DATA / "walking/generated/scenario_30s_seed1.csv")]},
        "robot": {"delay_samples": 0, "controller_rate_hz": 200.0},
        "simulation": {"substeps": 4},
        "tuning": {"seed": 1, "optimiser": {"starts": 1, "max_iterations": 3}},
        "export": {"node": "mrba_fuzz"},
    }


_SECTIONS = ("drive", "walking", "robot", "simulation", "tuning", "export")
_NUMERIC = (
    ("drive", "fix", "left.input_gain"),
    ("drive", "counts_per_rev"),
    ("robot", "delay_samples"),
    ("robot", "controller_rate_hz"),
    ("simulation", "substeps"),
    ("tuning", "seed"),
    ("tuning", "optimiser", "starts"),
)
_PATHS = (("drive", "estimation"), ("drive", "validation"), ("walking", "training"))


def _set(study: dict[str, Any], keys: tuple[str, ...], value: Any) -> None:
    target = study
    for key in keys[:-1]:
        target = target[key]
    target[keys[-1]] = value


@st.composite
def broken_studies(draw: st.DrawFn) -> tuple[str, Any]:
    """(mutation, argument) applied by :func:`_apply_study_mutation`."""
    kind = draw(
        st.sampled_from(
            ("unknown_key", "non_finite", "wrong_type", "bad_path", "not_a_mapping", "duplicate")
        )
    )
    if kind == "unknown_key":
        where = draw(st.sampled_from(("", *_SECTIONS)))
        return kind, (where, draw(st.sampled_from(("tunning", "seeds", "extra", "rate_hz"))))
    if kind == "non_finite":
        return kind, (draw(st.sampled_from(_NUMERIC)), draw(st.sampled_from((np.nan, np.inf))))
    if kind == "wrong_type":
        keys = draw(st.sampled_from(_NUMERIC))
        return kind, (keys, draw(st.sampled_from(("many", [1, 2], {"a": 1}, True, "1.5"))))
    if kind == "bad_path":
        keys = draw(st.sampled_from(_PATHS))
        value = draw(
            st.sampled_from(("missing.csv", "../../etc/hosts", "notes.json", ".", [], [3], ""))
        )
        return kind, (keys, value)
    if kind == "not_a_mapping":
        return kind, (draw(st.sampled_from(_SECTIONS)), draw(st.sampled_from((1, "x", [1]))))
    return kind, draw(st.sampled_from(("name", "drive", "robot", "tuning")))


def _apply_study_mutation(study: dict[str, Any], kind: str, argument: Any) -> str:
    if kind == "unknown_key":
        where, key = argument
        (study[where] if where else study)[key] = 1
    elif kind in ("non_finite", "wrong_type", "bad_path"):
        keys, value = argument
        _set(study, keys, value)
    elif kind == "not_a_mapping":
        section, value = argument
        study[section] = value
    text = dump_yaml(study)
    if kind == "duplicate":
        text += f"{argument}: {json.dumps(study[argument])}\n"
    return text


@FUZZ
@given(mutation=broken_studies())
def test_fuzzed_study_files_are_refused_at_load_writing_nothing(
    workspace: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    mutation: tuple[str, Any],
) -> None:
    import mrba_tune.study.pipeline as study_module

    def never(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError(f"a study with mutation {mutation} was accepted and started")

    monkeypatch.setattr(study_module, "_run_stages", never)
    folder = _case_folder(workspace)
    study = folder / "study.yaml"
    study.write_text(_apply_study_mutation(_valid_study(folder), *mutation), encoding="utf-8")
    before = sorted(folder.rglob("*"))
    _contract(capsys, ["study", str(study)], study, [folder / "out_fuzz"])
    assert sorted(folder.rglob("*")) == before


def test_the_unmutated_fuzz_study_is_valid(
    workspace: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The base of the study mutations passes every load check, so each mutation is the cause."""
    import mrba_tune.study.pipeline as study_module

    started: list[Any] = []
    monkeypatch.setattr(study_module, "_run_stages", lambda *args: started.append(args) or 1 / 0)
    folder = _case_folder(workspace)
    study = folder / "study.yaml"
    study.write_text(dump_yaml(_valid_study(folder)), encoding="utf-8")
    assert main(["study", str(study)]) == 1
    assert len(started) == 1
    assert "internal error: ZeroDivisionError" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------
# "internal error" is reserved for bugs
# ------------------------------------------------------------------------------------------------


def test_a_bug_is_reported_as_internal_error_exit_1_in_one_line(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """The marker the fuzz cases assert absent is what a real bug prints."""
    import mrba_tune.cli.export as export_command

    def buggy(args: Any) -> int:
        return {}["missing"]  # type: ignore[no-any-return]

    monkeypatch.setattr(export_command, "run", buggy)
    gains = tmp_path / "gains.yaml"
    code = main(["export", str(gains), "--format", "ros2", "--out", str(tmp_path / "r.yaml")])
    error = capsys.readouterr().err.strip()
    assert code == 1
    assert error == "mrba-tune export: internal error: KeyError: 'missing' (please report this)"


# ------------------------------------------------------------------------------------------------
# The named cases
# ------------------------------------------------------------------------------------------------


def _write_log(path: Path, rows: list[list[str]], header: list[str] | None = None) -> Path:
    lines = [",".join(header or LOG_COLUMNS)] + [",".join(r) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def test_named_duplicated_voltage_column_with_an_all_zero_first_copy(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [[r[0], "0", *r[1:]] for r in _valid_log_rows()]
    log = _write_log(tmp_path / "dup.csv", rows, ["time", "voltage_left", *LOG_COLUMNS[1:]])
    out = tmp_path / "model.yaml"
    line = _contract(capsys, ["identify", str(log), "--out", str(out)], log, [out])
    assert "column 'voltage_left' appears twice in the header, columns 2 and 3" in line


def test_named_time_in_milliseconds_for_identify_and_validate(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [[repr(float(r[0]) * 1e3), *r[1:]] for r in _valid_log_rows()]
    log = _write_log(tmp_path / "ms.csv", rows)
    out = tmp_path / "out.json"
    for argv in (["identify", str(log)], ["validate", str(model), str(log)]):
        line = _contract(capsys, [*argv, "--out", str(out)], log, [out])
        assert "median step of 5 s (0.2 Hz)" in line and "pass --time-unit ms" in line
    assert main(["validate", str(model), str(log), "--time-unit", "ms", "--out", str(out)]) == 0
    assert read_yaml(out)["schema"].startswith("mrba-tune/validation")


def test_named_log_at_another_rate_than_the_model_is_refused_by_validate(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [[repr(float(r[0]) * 2), *r[1:]] for r in _valid_log_rows()]  # 100 Hz
    log = _write_log(tmp_path / "slow.csv", rows)
    out = tmp_path / "validation.json"
    line = _contract(capsys, ["validate", str(model), str(log), "--out", str(out)], log, [out])
    assert f"sampled at 100 Hz, but the model {model} was identified at 200 Hz" in line


def test_named_value_near_the_float_limit(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = _valid_log_rows()
    rows[30][3] = "1e308"
    log = _write_log(tmp_path / "huge.csv", rows)
    out = tmp_path / "out.json"
    for argv in (["identify", str(log)], ["validate", str(model), str(log)]):
        line = _contract(capsys, [*argv, "--out", str(out)], log, [out])
        assert "column 'velocity_left' row 31 is 1e+308, beyond the plausibility limit" in line


def test_named_gain_file_with_k_twice_and_a_tampered_one_in_report(
    tmp_path: Path, gain_text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    doubled = tmp_path / "doubled.yaml"
    k_line = next(line for line in gain_text.splitlines() if line.startswith("  K: "))
    doubled.write_text(gain_text.replace(k_line, "  K: [1.0, 1.0]\n" + k_line), encoding="utf-8")
    out = tmp_path / "report"
    for argv in (
        ["export", str(doubled), "--format", "ros2", "--out", str(tmp_path / "r.yaml")],
        ["report", str(doubled), "--kind", "gains", "--out", str(out)],
    ):
        line = _contract(capsys, argv, doubled, [tmp_path / "r.yaml", out])
        assert "duplicated key 'lqr.K'" in line
    tampered = tmp_path / "tampered.yaml"
    tampered.write_text(gain_text.replace("x_m: 0.5", "x_m: 0.6"), encoding="utf-8")
    line = _contract(
        capsys, ["report", str(tampered), "--kind", "gains", "--out", str(out)], tampered, [out]
    )
    assert "checksum mismatch" in line
    good = tmp_path / "good.yaml"
    good.write_text(gain_text, encoding="utf-8")
    assert main(["report", str(good), "--kind", "gains", "--out", str(out)]) == 0
    assert (out / "gains.html").is_file()


def test_named_50_mb_gain_file_is_refused_at_once(
    tmp_path: Path, gain_text: str, capsys: pytest.CaptureFixture[str]
) -> None:
    big = tmp_path / "big.yaml"
    with open(big, "w", encoding="utf-8") as handle:
        handle.write(gain_text)
        handle.write("# " + "x" * (50 << 20) + "\n")
    out = tmp_path / "r.yaml"
    line = _contract(
        capsys, ["export", str(big), "--format", "ros2", "--out", str(out)], big, [out]
    )
    assert "50 MB, over the 256 kB limit for YAML files (refused before parsing)" in line


_COMMANDS_WITH_OUTPUTS = {
    "identify": ["identify", "{log}"],
    "validate": ["validate", "{model}", "{log}"],
    "simulate": ["simulate", "--model", "{model}", "--trajectory", "{walk}"],
    "tune": ["tune", "--model", "{model}", "--trajectory", "{walk}"],
    "export": ["export", "{gains}", "--format", "ros2"],
    "report": ["report", "{gains}"],
    "study": ["study", "{study}"],
}


@pytest.mark.parametrize("command", sorted(_COMMANDS_WITH_OUTPUTS))
@pytest.mark.parametrize("problem", ["out_is_a_folder", "parent_is_a_file"])
def test_named_unusable_out_is_refused_before_any_work(
    tmp_path: Path,
    model: Path,
    gain_text: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    command: str,
    problem: str,
) -> None:
    import importlib

    module = importlib.import_module(f"mrba_tune.cli.{command}")

    def never(args: Any) -> int:
        raise AssertionError(f"'{command}' started although its output path is unusable")

    monkeypatch.setattr(module, "run", never)
    gains = tmp_path / "gains.yaml"
    gains.write_text(gain_text, encoding="utf-8")
    names = {
        "log": str(DATA / "drive/synthetic/validation_1.csv"),
        "model": str(model),
        "walk": str(DATA / "walking/generated/scenario_30s_seed1.csv"),
        "gains": str(gains),
        "study": str(ROOT / "studies/paper.yaml"),
    }
    argv = [word.format(**names) for word in _COMMANDS_WITH_OUTPUTS[command]]
    folder_output = command in ("report", "study")
    if problem == "out_is_a_folder":
        target = tmp_path / "a_folder"
        target.mkdir()
        if folder_output:
            target = tmp_path / "a_file"
            target.write_text("x")
        expected = "is a file, but a folder" if folder_output else "is a folder, but a file"
    else:
        blocker = tmp_path / "blocker"
        blocker.write_text("x")
        target = blocker / "inside"
        expected = "blocker is a file, not a folder"
    line = _contract(capsys, [*argv, "--out", str(target)], target, [])
    assert expected in line


def test_named_report_folder_flag_is_checked_too(
    tmp_path: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a_file = tmp_path / "report"
    a_file.write_text("x")
    log = DATA / "drive/synthetic/validation_1.csv"
    out = tmp_path / "validation.json"
    argv = ["validate", str(model), str(log), "--out", str(out), "--report", str(a_file)]
    line = _contract(capsys, argv, a_file, [out])
    assert "--report is a file, but a folder is expected" in line


def _safe_gains() -> Any:
    """A tuned set that passes the margin floors on the default drive (the paper's gains miss
    them there: disk margin 0.199 < 0.536)."""
    from dataclasses import replace

    from mrba_tune.control.gains import paper_gains

    return replace(
        paper_gains(observer_input="applied"),
        q=(5.3295120798973965**2, 39.99999939327589**2),
        beta=(0.7869386425825413, 30.963621359482634, 0.09169421770026509, 0.4203914779831804),
    )
