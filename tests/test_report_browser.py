"""A report renders in a real (headless) browser without errors, figures included.

Needs Debian's ``chromium`` (``apt-get install -y chromium``); without it the tests skip and say
so. The browser runs with networking features off, on a ``file://`` URL, and dumps the DOM it
built; its console log (``--enable-logging=stderr``) must hold no error from the page. For the
study report a copy of the page gets a measuring script (the report itself has none) that
writes the laid-out size of every figure into the DOM, and a screenshot is checked for ink.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from matplotlib.figure import Figure as MplFigure

from mrba_tune.report.document import Report

CHROMIUM = shutil.which("chromium")
TIMEOUT_S = 120

pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="chromium is not installed (apt-get install -y chromium); the headless-browser "
    "rendering check cannot run",
)


def _render(page: Path, profile: Path, screenshot: Path | None = None) -> tuple[int, str, str]:
    """Run headless chromium on ``page``; return (exit code, dumped DOM, page console lines).

    With ``screenshot``, take a 1100 x 3000 px screenshot there instead of dumping the DOM.
    """
    assert CHROMIUM is not None
    action = (
        ["--dump-dom"]
        if screenshot is None
        else ["--hide-scrollbars", "--window-size=1100,3000", f"--screenshot={screenshot}"]
    )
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
        *action,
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
    from mrba_tune.ident.validation import validate_logs
    from mrba_tune.report.study import rebuild_report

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
    # the drive log; Fig. 4 and the residual plot of the validation log; a residual-test
    # figure for every channel
    assert dom.count("<svg") == 1 + 2 * len(result.traces) + len(result.channels)
    assert 'id="provenance-inputs"' in dom


# The study report built from the stages' own result files (fixtures of test_cli_report).
from test_cli_report import cli_results, results, series_study  # noqa: E402, F401

_MEASURE = """<script>
const sizes = Array.from(document.querySelectorAll('figure svg')).map(function (svg) {
  const box = svg.getBoundingClientRect();
  return {id: svg.parentElement.id, width: box.width, height: box.height};
});
const out = document.createElement('pre');
out.id = 'measured';
out.textContent = JSON.stringify(sizes);
document.body.appendChild(out);
</script>"""


def _figure_sizes(page: Path, folder: Path) -> tuple[list[dict[str, float]], str]:
    """(laid-out size of every figure's SVG, page console) of ``page`` in chromium."""
    measured = folder / "measured.html"
    text = page.read_text(encoding="utf-8")
    measured.write_text(text.replace("</body>", _MEASURE + "</body>"), encoding="utf-8")
    code, dom, console = _render(measured, folder / "profile-measure")
    assert code == 0
    found = re.search(r'<pre id="measured">(.*?)</pre>', dom, re.DOTALL)
    assert found is not None, "the measuring script did not run"
    return json.loads(found.group(1).replace("&quot;", '"')), console


def test_study_report_figures_render_in_the_browser(
    series_study: Path,  # noqa: F811 - the fixture imported above
    tmp_path: Path,
) -> None:
    import matplotlib.image

    page = series_study
    text = page.read_text(encoding="utf-8")
    figures = text.count("<figure")
    code, dom, console = _render(page, tmp_path / "profile")
    assert code == 0 and console == ""
    assert dom.count("<svg") == figures and "Fig. 5: walk straight_walk" in dom
    sizes, console = _figure_sizes(page, tmp_path)
    assert console == ""
    assert len(sizes) == figures > 10
    for size in sizes:
        # every figure is laid out at a readable size (not collapsed, not off the page)
        assert 300 < size["width"] <= 1100 and size["height"] > 150, size
    ids = {size["id"] for size in sizes}
    assert {"fig4-1", "fig5-straight_walk", "fig6-turning_walk", "pole-map"} <= ids
    shot = tmp_path / "top.png"
    code, _, console = _render(page, tmp_path / "profile-shot", screenshot=shot)
    assert code == 0 and console == "" and shot.is_file()
    pixels = matplotlib.image.imread(shot)[..., :3]
    assert pixels.shape[:2] == (3000, 1100)
    ink = float((pixels.min(axis=2) < 0.6).mean())  # share of dark pixels: text and lines
    assert ink > 0.01


def test_the_figure_check_sees_a_collapsed_figure(tmp_path: Path) -> None:
    """The size check is not vacuous: an SVG squeezed to nothing is reported as such."""
    page = tmp_path / "collapsed.html"
    page.write_text(
        "<!DOCTYPE html><html><body><figure id='f'><svg width='0' height='0'></svg></figure>"
        "</body></html>",
        encoding="utf-8",
    )
    sizes, _ = _figure_sizes(page, tmp_path)
    assert sizes == [{"id": "f", "width": 0, "height": 0}]
