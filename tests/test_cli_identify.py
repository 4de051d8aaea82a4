"""The identify and validate commands end to end, and every bad-input case at the boundary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mrba_tune.cli import main
from mrba_tune.data.logs import write_drive_log
from mrba_tune.ident.motor_model import MotorModel
from mrba_tune.ident.synthetic import REFERENCE_AXIS, make_log, reference_model


@pytest.fixture(scope="module")
def wheel_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    directory = tmp_path_factory.mktemp("wheels")
    rng = np.random.default_rng(7)
    paths = []
    for name, kinds in (("est.csv", ("mixed", "ramps")), ("val.parquet", ("ramps", "mixed"))):
        log = make_log(rng, reference_model(), 10.0, 200.0, kinds, "velocity")
        write_drive_log(directory / name, log.time_s, log.columns)
        paths.append(directory / name)
    return paths


def test_identify_then_validate_with_reports(
    wheel_logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model_path, report_dir = tmp_path / "m.yaml", tmp_path / "report"
    code = main(
        [
            "identify",
            str(wheel_logs[0]),
            "--starts",
            "1",
            "--out",
            str(model_path),
            "--report",
            str(report_dir),
        ]
    )
    assert code == 0
    err = capsys.readouterr().err
    assert "input_gain = 1 N m/V was fixed by default" in err
    model = MotorModel.load(model_path)
    assert model.channel_names == ("left", "right")
    assert model.channels["left"].parameters["input_gain"].fixed
    assert (report_dir / "identification.html").exists()
    out = tmp_path / "v.json"
    code = main(
        [
            "validate",
            str(model_path),
            str(wheel_logs[1]),
            "--out",
            str(out),
            "--report",
            str(report_dir),
        ]
    )
    assert code == 0
    payload = json.loads(out.read_text())
    assert payload["schema"] == "mrba-tune/validation/1"
    assert all(c["fit_percent_free_run"] > 90 for c in payload["channels"]), payload["channels"]
    html = (report_dir / "validation.html").read_text()
    assert "fit % k-step" in html and "<svg" in html


def test_single_axis_position_log_fits_with_fixed_input_gain(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(8)
    log = make_log(rng, reference_model("axis"), 10.0, 500.0, ("mixed",), "position", peak_V=10.0)
    path = tmp_path / "axis.csv"
    write_drive_log(path, log.time_s, {"u": log.columns["voltage"], "q": log.columns["position"]})
    out = tmp_path / "axis.yaml"
    code = main(
        [
            "identify",
            str(path),
            "--map",
            "voltage=u",
            "--map",
            "position=q",
            "--fix",
            "input_gain=0.02",
            "--starts",
            "1",
            "--out",
            str(out),
        ]
    )
    assert code == 0, capsys.readouterr().err
    axis = MotorModel.load(out).channels["axis"]
    for name, value in REFERENCE_AXIS.items():
        assert axis.value(name) == pytest.approx(value, rel=0.02), name


def _good(n: int = 80) -> str:
    return "time,voltage,velocity\n" + "".join(f"{k / 100},1.0,{k * 0.01}\n" for k in range(n))


def _edit(row: int, text: str) -> str:
    lines = _good().splitlines()
    lines[row] = text
    return "\n".join(lines) + "\n"


BAD_LOGS = {
    "empty": "",
    "header only": "time,voltage,velocity\n",
    "single row": "time,voltage,velocity\n0,1,0\n",
    "missing column": _good().replace("velocity", "current"),
    "misspelt column": _good().replace("voltage", "votlage"),
    "text": _edit(10, "0.09,volts,0.1"),
    "nan": _edit(10, "0.09,nan,0.1"),
    "repeated time": _edit(10, "0.08,1.0,0.1"),
    "decreasing time": _edit(10, "0.02,1.0,0.1"),
}


@pytest.mark.parametrize("case", sorted(BAD_LOGS))
def test_bad_logs_exit_3_with_one_line_and_no_output(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(BAD_LOGS[case])
    out = tmp_path / "m.yaml"
    assert main(["identify", str(path), "--out", str(out), "--report", str(tmp_path / "r")]) == 3
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err
    assert not out.exists() and not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--model", "second-order"], "unknown --model 'second-order'"),
        (["--fix", "inertai=0.5"], "did you mean 'inertia'"),
        (["--model", "coupled"], "base mass"),
    ],
)
def test_unknown_model_or_fix_name_exit_3(
    flags: list[str],
    message: str,
    wheel_logs: list[Path],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "m.yaml"
    assert main(["identify", str(wheel_logs[0]), *flags, "--out", str(out)]) == 3
    err = capsys.readouterr().err.strip()
    assert message in err and str(wheel_logs[0]) in err and len(err.splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize(
    "flags",
    [
        ["--fix", "inertia"],
        ["--fix", "inertia=abc"],
        ["--map", "voltage"],
        ["--counts-per-rev", "0"],
        ["--loss", "cauchyish"],
    ],
)
def test_bad_flags_exit_2(flags: list[str], wheel_logs: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "m.yaml"
    assert main(["identify", str(wheel_logs[0]), *flags, "--out", str(out)]) == 2
    assert not out.exists()


def test_validate_bad_model_file_exits_3(
    wheel_logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "m.yaml"
    model.write_text("schema: something-else\n")
    out = tmp_path / "v.json"
    assert main(["validate", str(model), str(wheel_logs[1]), "--out", str(out)]) == 3
    assert str(model) in capsys.readouterr().err
    assert not out.exists()


def test_linear_axis_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """identify --axis linear on a 1 kHz carriage log in metres, then validate it."""
    from mrba_tune.ident.motor_model import LINEAR_PARAMETERS, ChannelModel, Parameter
    from mrba_tune.ident.synthetic import excitation, simulate_truth

    truth = {"inertia": 2.0, "input_gain": 5.0, "viscous_friction": 10.0}
    truth |= {"coulomb_friction": 1.5, "torque_offset": 0.2}
    parameters = {k: Parameter(v, 0.0, LINEAR_PARAMETERS[k], True) for k, v in truth.items()}
    model = MotorModel("first-order", 1000.0, {"axis": ChannelModel(parameters)}, axis="linear")
    rng = np.random.default_rng(11)
    paths = []
    for name, seconds in (("carriage_est.csv", 6.0), ("carriage_val.csv", 4.0)):
        time_s = np.arange(int(seconds * 1000)) / 1000.0
        voltage = np.round(excitation(rng, time_s, "mixed", 10.0), 3)
        _, position = simulate_truth(time_s, voltage[:, None], model, substeps=4)
        measured = position[:, 0] + 5e-6 * rng.standard_normal(time_s.size)  # 5 um noise
        write_drive_log(tmp_path / name, time_s, {"u_V": voltage, "x_m": measured})
        paths.append(tmp_path / name)
    out = tmp_path / "carriage.yaml"
    flags = ["--map", "voltage=u_V", "--map", "position=x_m"]
    code = main(
        ["identify", str(paths[0]), *flags, "--axis", "linear", "--fix", "input_gain=5"]
        + ["--starts", "1", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    assert "linear axis (position in m, speed in m/s)" in err
    assert "axis.viscous_friction = " in err and " N s/m  stderr" in err
    fitted = MotorModel.load(out)
    assert fitted.axis == "linear"
    for name, value in truth.items():
        parameter = fitted.channels["axis"].parameters[name]
        assert parameter.value == pytest.approx(value, rel=0.02), name
        assert parameter.unit == LINEAR_PARAMETERS[name]
    report = tmp_path / "validation.json"
    assert main(["validate", str(out), str(paths[1]), *flags, "--out", str(report)]) == 0
    (channel,) = json.loads(report.read_text())["channels"]
    assert channel["residual_output"] == "one-step-ahead position prediction error / h [m/s]"
    assert channel["fit_percent_free_run"] > 99
    assert channel["whiteness"]["passed"] and channel["cross_correlation"]["passed"]
    _check_linear_units_in_reports(tmp_path, out, paths, flags, capsys)
    # A linear axis cannot be a wheel model: simulate refuses it with exit 3.
    walk = tmp_path / "walk.csv"
    walk.write_text("time,x,y,heading\n" + "".join(f"{k / 100},0,0,0\n" for k in range(200)))
    capsys.readouterr()
    assert main(["simulate", "--model", str(out), "--trajectory", str(walk)]) == 3
    assert "cannot drive the robot's wheels" in capsys.readouterr().err


def _check_linear_units_in_reports(
    tmp_path: Path,
    model: Path,
    paths: list[Path],
    flags: list[str],
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The RMSE and speed headers of every report speak the linear axis's m/s, never rad/s."""
    from mrba_tune.report.study import rebuild_report

    fitted_dir, checked_dir = tmp_path / "identify-report", tmp_path / "validate-report"
    again = tmp_path / "again.yaml"
    argv = ["identify", str(paths[0]), *flags, "--axis", "linear", "--fix", "input_gain=5"]
    assert main([*argv, "--starts", "1", "--out", str(again), "--report", str(fitted_dir)]) == 0
    validation = tmp_path / "validation-traces.json"
    argv = ["validate", str(model), str(paths[1]), *flags, "--traces"]
    assert main([*argv, "--out", str(validation), "--report", str(checked_dir)]) == 0
    capsys.readouterr()
    html = (fitted_dir / "identification.html").read_text()
    assert "RMSE [m/s]" in html and "RMSE free run [m/s]" in html
    assert "RMSE [rad/s]" not in html and "RMSE free run [rad/s]" not in html
    html = (checked_dir / "validation.html").read_text()
    assert "RMSE free run [m/s]" in html and "RMSE free run [rad/s]" not in html
    study_html, _ = rebuild_report(
        [model, validation, paths[1]],
        tmp_path / "study-report",
        kind="study",
        column_map={"voltage": "u_V", "position": "x_m"},
    )
    html = study_html.read_text()
    for header in ("RMSE [m/s]", "RMSE free run [m/s]", "speed range [m/s]"):
        assert header in html, header
    for header in ("RMSE [rad/s]", "RMSE free run [rad/s]", "speed range [rad/s]"):
        assert header not in html, header
