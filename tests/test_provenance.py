"""The provenance section: hashes of the inputs, versions, command, and no clock."""

from __future__ import annotations

import hashlib
from datetime import datetime, timezone
from pathlib import Path

import pytest

from mrba_tune import __version__
from mrba_tune.errors import ConfigError
from mrba_tune.report.document import Report
from mrba_tune.report.provenance import (
    Provenance,
    add_provenance,
    collect_provenance,
    command_line,
    input_record,
)

# SHA-256 of b"abc" (FIPS 180-2, appendix B.1).
ABC_SHA256 = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_hash_is_the_sha256_of_the_bytes(tmp_path: Path) -> None:
    path = tmp_path / "abc.csv"
    path.write_bytes(b"abc")
    record = input_record("drive log", path)
    assert record.sha256 == ABC_SHA256
    assert record.size_bytes == 3
    assert record.recorded == ()


def test_missing_input_is_a_config_error_naming_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "model.yaml"
    with pytest.raises(ConfigError, match=r"model\.yaml: motor model not found"):
        collect_provenance(inputs={"motor model": missing})


def test_roles_with_several_files_keep_their_order(tmp_path: Path) -> None:
    paths = []
    for name in ("b.csv", "a.csv"):
        (tmp_path / name).write_text(name, encoding="utf-8")
        paths.append(tmp_path / name)
    study = tmp_path / "study.yaml"
    study.write_text("name: demo\n", encoding="utf-8")
    provenance = collect_provenance(
        command=["report", "x y.json"], inputs={"drive log": paths}, study=study
    )
    assert [r.role for r in provenance.inputs] == ["study file", "drive log", "drive log"]
    assert [Path(r.path).name for r in provenance.inputs[1:]] == ["b.csv", "a.csv"]
    assert provenance.sha256_of("drive log") == [
        hashlib.sha256(b"b.csv").hexdigest(),
        hashlib.sha256(b"a.csv").hexdigest(),
    ]
    assert provenance.command == "report 'x y.json'"
    assert Provenance.from_dict(provenance.to_dict()) == provenance


def test_gain_file_facts_are_repeated(tmp_path: Path) -> None:
    from mrba_tune.control.gains import paper_gains, save_gains

    path = tmp_path / "gains.yaml"
    written = save_gains(paper_gains(), path)
    recorded = dict(input_record("gain file", path).recorded)
    assert recorded["schema"] == "mrba-tune/gains/3"
    assert recorded["checksum"].startswith("sha256:")
    # the file's own recorded time, not the clock of the report
    assert recorded["provenance.created_utc"] == written.provenance["created_utc"]


def test_versions_and_command_line() -> None:
    provenance = collect_provenance()
    assert provenance.toolkit_version == __version__
    assert provenance.command == "(library call)"
    names = dict(provenance.dependencies)
    assert {"numpy", "matplotlib", "casadi"} <= set(names)
    assert command_line(["report", "a b.json", "--out", "r"]) == (
        "mrba-tune report 'a b.json' --out r"
    )


def test_section_is_deterministic_and_never_reads_the_clock(tmp_path: Path) -> None:
    path = tmp_path / "metrics.json"
    path.write_text('{"schema": "mrba-tune/metrics/1", "runs": []}', encoding="utf-8")

    def page() -> str:
        report = Report("Provenance only")
        add_provenance(report, command="mrba-tune report metrics.json", inputs={"metrics": path})
        return report.to_html()

    first = page()
    assert first == page()
    today = datetime.now(timezone.utc)
    assert today.strftime("%Y-%m-%d") not in first
    assert today.strftime("%H:%M") not in first
    assert hashlib.sha256(path.read_bytes()).hexdigest() in first
    assert "schema: mrba-tune/metrics/1" in first


def test_section_has_its_tables_and_notes(tmp_path: Path) -> None:
    path = tmp_path / "a.csv"
    path.write_bytes(b"abc")
    report = Report("R")
    add_provenance(report, inputs={"drive log": path}, notes=["could not check X"])
    assert report.table_ids() == ["provenance-inputs", "provenance-versions"]
    inputs = report.find_table("provenance-inputs")
    assert inputs.rows[0][3] == ABC_SHA256[:12] + "\u2026"
    assert inputs.titles[0][3] == ABC_SHA256  # the full hash is the cell's tooltip
    text = report.to_html()
    assert '<p class="warn">could not check X</p>' in text
    assert f'<td class="hash" title="{ABC_SHA256}">{ABC_SHA256[:12]}\u2026</td>' in text


def test_paths_are_relative_to_the_report_folder_and_sha256sum_checks_them(
    tmp_path: Path,
) -> None:
    """The listed lines are what ``sha256sum -c`` reads, run in the report's folder."""
    import shutil
    import subprocess

    from mrba_tune.report.document import Preformatted
    from mrba_tune.report.provenance import display_name, display_path

    data = tmp_path / "data"
    data.mkdir()
    (data / "log.csv").write_bytes(b"abc")
    out = tmp_path / "reports" / "paper"
    out.mkdir(parents=True)
    (out / "model.yaml").write_text("schema: x\n", encoding="utf-8")
    report = Report("R")
    add_provenance(
        report,
        inputs={"drive log": data / "log.csv", "motor model": out / "model.yaml"},
        base=out,
    )
    paths = [row[1] for row in report.find_table("provenance-inputs").rows]
    assert paths == ["../../data/log.csv", "model.yaml"]
    assert str(tmp_path) not in report.to_html()  # no absolute path anywhere
    assert display_name(data / "log.csv", out) == "log.csv"
    assert display_path(data / "log.csv", out) == "../../data/log.csv"
    block = [b for b in report.blocks if isinstance(b, Preformatted)][-1].text
    assert block.splitlines()[0] == f"{ABC_SHA256}  ../../data/log.csv"
    if shutil.which("sha256sum") is None:
        return
    check = tmp_path / "check.sha256"
    check.write_text(block + "\n", encoding="utf-8")
    ok = subprocess.run(["sha256sum", "-c", str(check)], cwd=out, capture_output=True)
    assert ok.returncode == 0, ok.stdout
    (data / "log.csv").write_bytes(b"abd")
    changed = subprocess.run(["sha256sum", "-c", str(check)], cwd=out, capture_output=True)
    assert changed.returncode != 0
