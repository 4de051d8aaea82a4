"""A report renders in a real (headless) browser without errors.

Needs Debian's ``chromium`` (``apt-get install -y chromium``); without it the tests skip and say
so. The browser runs with networking features off, on a ``file://`` URL, and dumps the DOM it
built; its console log (``--enable-logging=stderr``) must hold no error from the page.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from matplotlib.figure import Figure as MplFigure

from mrba_tune.report import Report

CHROMIUM = shutil.which("chromium")
TIMEOUT_S = 120

pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="chromium is not installed (apt-get install -y chromium); the headless-browser "
    "rendering check cannot run",
)


def _render(page: Path, profile: Path) -> tuple[int, str, str]:
    """Run headless chromium on ``page``; return (exit code, dumped DOM, page console lines)."""
    assert CHROMIUM is not None
    command = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        "--enable-logging=stderr",
        "--log-level=0",
        "--dump-dom",
        page.resolve().as_uri(),
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=TIMEOUT_S, check=False)
    # Chromium also logs about its environment (D-Bus, GPU); only the page's console counts.
    console = [line for line in done.stderr.splitlines() if ":CONSOLE" in line]
    return done.returncode, done.stdout, "\n".join(console)


def _report() -> Report:
    report = Report("Browser check")
    report.heading("Tracking")
    report.paragraph("Errors after walking onset.")
    report.table(
        ["metric", "pid", "proposed"],
        [["mean |e_x| [cm]", "1.20", "0.40"]],
        caption="Table 1",
        table_id="table-1",
    )
    for k in range(2):
        fig = MplFigure(figsize=(6.0, 3.0))
        ax = fig.subplots()
        ax.plot([0.0, 1.0, 2.0], [0.0, 1.0 + k, 0.5])
        ax.set_xlabel("Time [s]")
        report.figure(fig, caption=f"Figure {k}", figure_id=f"fig-{k}")
    report.heading("Details", 3)
    report.preformatted("k_x = 14.1421")
    return report


def test_report_renders_without_errors(tmp_path: Path) -> None:
    html_path, _ = _report().write(tmp_path, "report")
    code, dom, console = _render(html_path, tmp_path / "profile")
    assert code == 0
    assert console == ""
    assert "<h1>Browser check</h1>" in dom
    assert dom.count("<svg") == 2 and 'id="table-1"' in dom and 'id="fig-1"' in dom


def test_the_check_sees_a_page_error(tmp_path: Path) -> None:
    """The console filter is not vacuous: a page with a script error is caught."""
    page = tmp_path / "broken.html"
    page.write_text(
        "<!DOCTYPE html><html><body><p>x</p><script>notDefined();</script></body></html>",
        encoding="utf-8",
    )
    code, dom, console = _render(page, tmp_path / "profile")
    assert code == 0 and "<p>x</p>" in dom
    assert "notDefined" in console


def test_rebuilt_validation_report_renders_without_errors(tmp_path: Path) -> None:
    """The real thing: a report rebuilt from a model, a drive log and its validation JSON."""
    from mrba_tune.fileio import write_json_atomic
    from mrba_tune.study_report import rebuild_report
    from mrba_tune.validation import validate_logs

    data = Path(__file__).resolve().parents[1] / "datasets" / "drive" / "synthetic"
    log = tmp_path / "log.csv"
    lines = (data / "validation_1.csv").read_text(encoding="utf-8").splitlines()
    log.write_text("\n".join(lines[:601]) + "\n", encoding="utf-8")
    model = data / "reference_wheels.yaml"
    _, result = validate_logs(str(model), [str(log)])
    validation = tmp_path / "validation.json"
    write_json_atomic(validation, result.to_dict(include_traces=True))
    html_path, _ = rebuild_report([model, log, validation], tmp_path / "report")
    code, dom, console = _render(html_path, tmp_path / "profile")
    assert code == 0 and console == ""
    # the drive log, Fig. 4 of the validation log, a residual-test figure for every channel
    assert dom.count("<svg") == 1 + len(result.traces) + len(result.channels)
    assert 'id="provenance-inputs"' in dom
