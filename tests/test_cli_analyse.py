"""``mrba-tune analyse`` end to end: the printed figures, the JSON's keys and check values, the
report, the settings' effect, and errors.

Expected values: the paper's loop (ideal actuator, LESO fed the computed v, n samples of delay)
has the characteristic polynomial, derived by hand from the paper's equations in z::

    (z - 1)^2 (z - 1 + b1) z^n + h k (z - 1 + b1)(z - 1) + h b2 (z - 1 + h k)

(n = 0 factors into (z - 1 + h k)(z^2 - (2 - b1) z + 1 - b1 + h b2): the separation principle).
With the LESO fed the applied v[k - n] the poles are the observer's and those of
z^(n+1) - z^n + h k.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mrba_tune.cli import main
from mrba_tune.control.gains import paper_gains, save_gains
from mrba_tune.control.stability import MAP_KEYS, MAP_MARGIN_KEYS

H = 1.0 / 200.0
HK = H * math.sqrt(200.0)
B1, B2 = 1.0, 200.0 / 3.0
REPO = Path(__file__).resolve().parents[1]


def command_radius(n: int) -> float:
    """Largest root magnitude of the hand-derived characteristic polynomial (module docstring)."""
    z1 = np.poly1d([1.0, -1.0])  # z - 1
    observer = np.poly1d([1.0, -1.0 + B1])  # z - 1 + b1
    delay = np.poly1d([1.0] + [0.0] * n)  # z^n
    polynomial = z1 * z1 * observer * delay + HK * observer * z1 + H * B2 * np.poly1d([1.0, HK - 1])
    return float(np.max(np.abs(polynomial.roots)))


def applied_radius(n: int) -> float:
    integrator = np.array([1.0, -1.0] + [0.0] * (n - 1) + [HK]) if n else np.array([1.0, HK - 1])
    return max(1 / math.sqrt(3), float(np.max(np.abs(np.roots(integrator)))))


def settings_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "settings.yaml"
    path.write_text(text)
    return path


def test_hand_polynomial_gives_the_issue_check_values() -> None:
    # The oracle itself: 0.9293, 0.9305, 0.9798 at 0, 1, 2 samples (issue 10), 1 - h k at 0.
    assert [round(command_radius(n), 4) for n in range(3)] == [0.9293, 0.9305, 0.9798]
    assert command_radius(0) == pytest.approx(1 - HK, abs=1e-12)
    assert command_radius(3) > 1


def test_analyse_paper_prints_and_writes_the_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "analysis.json"
    assert main(["analyse", "paper", "--json", str(out)]) == 0
    printed = capsys.readouterr()
    assert "observer fed: command" in printed.out
    assert "z = 0.5000 +/- 0.2887j" in printed.out
    assert "s = -0.5 +/- 8.15j, damping 0.061" in printed.out
    assert f"{command_radius(0):.4f} (stable) with the ideal actuator" in printed.out
    assert "reference wheels" in printed.out  # says which wheels it used without --model
    assert f"analysis written to {out}" in printed.err
    content = json.loads(out.read_text())
    assert content["schema"] == "mrba-tune/analysis/1"
    for key in ("gains", "observer_poles", "spectral_radius", "max_stable_delay", "map"):
        assert key in content
    rows = content["map"]
    assert len(rows) == 7 * 4 * 4  # drives x delays x observer inputs
    assert all(sorted(row) == sorted(MAP_KEYS + MAP_MARGIN_KEYS) for row in rows)  # just these
    inputs = ["applied", "command", "measured", "predicted"]
    assert sorted({row["observer_input"] for row in rows}) == inputs
    assert [row["drive_bandwidth_rad_s"] for row in rows[::16]] == [
        None,
        10.0,
        20.0,
        30.0,
        60.0,
        100.0,
        200.0,
    ]
    table = {(r["drive_bandwidth_rad_s"], r["delay_samples"], r["observer_input"]): r for r in rows}
    for n in range(4):
        entry = table[(None, n, "command")]
        assert entry["spectral_radius"] == pytest.approx(command_radius(n), abs=1e-9)
        assert entry["stable"] is (n < 3)
        assert table[(None, n, "applied")]["spectral_radius"] == pytest.approx(
            applied_radius(n), abs=1e-9
        )
    assert all(row["stable"] == (row["spectral_radius"] < 1) for row in rows)
    readings = content["observer_poles"]["readings"]
    discrete_x = next(r for r in readings if r["axis"] == "x" and r["form"] == "discrete")
    np.testing.assert_allclose(
        sorted(discrete_x["z_poles"]), [[0.5, -0.5 / math.sqrt(3)], [0.5, 0.5 / math.sqrt(3)]]
    )
    # The default drive (1 kHz, 60 rad/s, filtered encoder difference): stable at 0, not at 1.
    assert content["drive"]["preset"] == "default"
    assert content["spectral_radius"] < 1 and content["max_stable_delay"] == 0
    assert content["spectral_radius_ideal"] == pytest.approx(command_radius(0), abs=1e-9)
    assert content["max_stable_delay_ideal"] == 2
    assert not content["safety"]["passed"]


def test_the_settings_drive_and_observer_input_change_the_analysis(tmp_path: Path) -> None:
    out = tmp_path / "a.json"
    ideal = settings_file(tmp_path, "robot:\n  drive: ideal\n  delay_samples: 2\n")
    assert main(["analyse", "paper", "--settings", str(ideal), "--json", str(out)]) == 0
    content = json.loads(out.read_text())
    assert content["delay_samples"] == 2
    assert content["spectral_radius"] == pytest.approx(command_radius(2), abs=1e-9)
    assert content["max_stable_delay"] == 2
    # The first release's 200 Hz, 30 rad/s drive loop: the results page's 0.9976 at 0 delay
    # (stable), no sample of delay margin.
    first = settings_file(tmp_path, "robot:\n  drive: pi-200hz\n")
    assert main(["analyse", "paper", "--settings", str(first), "--json", str(out)]) == 0
    content = json.loads(out.read_text())
    assert round(content["spectral_radius"], 4) == 0.9976
    assert content["stable"] is True
    assert content["max_stable_delay"] == 0
    applied = settings_file(
        tmp_path,
        "robot:\n  drive: ideal\n  delay_samples: 3\nsimulation:\n  observer_input: applied\n",
    )
    assert main(["analyse", "paper", "--settings", str(applied), "--json", str(out)]) == 0
    content = json.loads(out.read_text())
    assert content["observer_input"] == "applied"
    assert content["spectral_radius"] == pytest.approx(applied_radius(3), abs=1e-9)
    assert content["max_stable_delay"] == 21  # Jury: h k < 2 sin(pi / (2 (2 n + 1))) up to 21


def test_the_paper_settings_preset(tmp_path: Path) -> None:
    out = tmp_path / "a.json"
    preset = REPO / "studies" / "settings" / "paper.yaml"
    assert main(["analyse", "paper", "--settings", str(preset), "--json", str(out)]) == 0
    content = json.loads(out.read_text())
    assert content["drive"]["preset"] == "paper"
    assert content["observer_input"] == "command"
    # The near-ideal paper drive keeps one of the ideal actuator's two samples of delay margin.
    assert content["stable"] and content["max_stable_delay"] == 1
    # ... but misses the disk-margin floor (0.50 < 0.536): the one check that fails.
    assert not content["safety"]["passed"]
    failed = [c["name"] for c in content["safety"]["checks"] if not c["passed"]]
    assert failed == ["disk_margin"]
    assert 0.45 < content["margins"]["disk_margin"] < 0.536


def test_analyse_a_gain_file_with_a_model_and_a_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from dataclasses import replace

    from mrba_tune.plant.drive import DRIVE_PRESETS
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig, nominal_motor_model

    # the file records its drive and wheels (the gain file v3 load rule): the paper drive at
    # 300 rad/s, where the paper's gains pass the margin floors (at its 200 they miss the disk)
    fast = replace(DRIVE_PRESETS["paper"], bandwidth_rad_s=300.0)
    gains = tmp_path / "gains.yaml"
    save_gains(
        paper_gains(observer_input="applied"),
        gains,
        actuator=Plant.build(nominal_motor_model(), RobotConfig(drive=fast)),
    )
    model = tmp_path / "model.yaml"
    nominal_motor_model().save(model)
    report = tmp_path / "report"
    out = tmp_path / "a.json"
    args = [
        "analyse",
        str(gains),
        "--model",
        str(model),
        "--json",
        str(out),
        "--report",
        str(report),
    ]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert f"gains: gain file {gains}" in printed and f"wheels: motor model {model}" in printed
    content = json.loads(out.read_text())
    # The gain file's own observer input (mrba-tune/gains/2 records it).
    assert content["observer_input"] == "applied"
    assert content["spectral_radius_ideal"] == pytest.approx(applied_radius(0), abs=1e-9)
    assert content["provenance"]["gains_sha256"]
    html = (report / "analysis.html").read_text()
    assert "Robustness map" in html and "<svg" in html
    assert (report / "analysis.pdf").read_bytes().startswith(b"%PDF")


def test_bad_input_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "a.json"
    report = tmp_path / "report"
    missing = tmp_path / "missing.yaml"
    assert main(["analyse", str(missing), "--json", str(out), "--report", str(report)]) == 3
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "missing.yaml" in error
    bad = settings_file(tmp_path, "robot:\n  drive: turbo\n")
    assert main(["analyse", "paper", "--settings", str(bad), "--json", str(out)]) == 3
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "drive preset 'turbo' unknown" in error
    gains = tmp_path / "gains.yaml"
    save_gains(paper_gains(), gains)
    gains.write_text(gains.read_text().replace("x_m: 0.5", "x_m: 0.6"))  # a hand edit
    assert main(["analyse", str(gains), "--json", str(out)]) == 3
    assert "checksum mismatch" in capsys.readouterr().err
    assert main(["analyse"]) == 2
    assert not out.exists() and not report.exists()


def test_help_explains_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyse", "--help"]) == 0
    text = capsys.readouterr().out
    for phrase in ("robustness map", "--settings", "--json", "drive_bandwidth_rad_s", "paper"):
        assert phrase in text


def test_the_margins_section_and_a_certificate_that_tells_designs_apart(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The paper's gains and a tuned set (the numbers of a run of 'mrba-tune tune' on the shipped
    training walks, default drive, LESO fed the applied command) on the default drive: the
    spectral radii agree to 0.001 (the wheel mode), the margins do not."""
    from dataclasses import replace

    tuned = replace(
        paper_gains(observer_input="applied"),
        q=(5.3295120798973965**2, 39.99999939327589**2),
        beta=(0.7869386425825413, 30.963621359482634, 0.09169421770026509, 0.4203914779831804),
    )
    from mrba_tune.ident.synthetic import reference_model
    from mrba_tune.plant.model import Plant
    from mrba_tune.plant.robot import RobotConfig

    path = tmp_path / "tuned.yaml"
    save_gains(tuned, path, actuator=Plant.build(reference_model(), RobotConfig()))
    found = {}
    for name, source in (("paper", "paper"), ("tuned", str(path))):
        out = tmp_path / f"{name}.json"
        assert main(["analyse", source, "--json", str(out)]) == 0
        found[name] = json.loads(out.read_text())
    printed = capsys.readouterr().out
    assert "loop margins at the plant input, this drive: disk margin" in printed
    assert "drive table:" in printed
    for content in found.values():
        margins = content["margins"]
        # The contract: a delay margin in samples, a disk or gain margin, a peak gain.
        assert [k for k in margins if "delay" in k and "sample" in k and "margin" in k]
        assert "disk_margin" in margins and "gain_margin_db" in margins
        assert [k for k in margins if "peak" in k]
        assert set(margins["axes"]) == {"x", "y"}
        assert len(content["drive_table"]) == 6
    paper, tuned_content = found["paper"], found["tuned"]
    assert abs(paper["spectral_radius"] - tuned_content["spectral_radius"]) < 0.001
    assert paper["margins"]["disk_margin"] < 0.25 < 0.536 < tuned_content["margins"]["disk_margin"]
    assert (
        paper["margins"]["delay_margin_samples"]
        < 1.0
        < tuned_content["margins"]["delay_margin_samples"]
    )
    assert not paper["safety"]["passed"] and tuned_content["safety"]["passed"]
