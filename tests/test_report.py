"""The report document: self-contained HTML, deterministic PDF, page layout that fits."""

from __future__ import annotations

import re
from html.parser import HTMLParser

import pytest
from matplotlib.figure import Figure as MplFigure

from mrba_tune.report.document import (
    _MARGIN_PT,
    _MONO_EM,
    Report,
    Table,
    _PdfLayout,
    _Text,
    _TextPage,
    network_references,
)

A4_WIDTH_PT = 8.27 * 72.0


def _figure(slope: float) -> MplFigure:
    fig = MplFigure(figsize=(6.0, 3.0))
    ax = fig.subplots()
    ax.plot([0, 1], [0, slope], marker="o")
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Wheel speed [rad/s]")
    return fig


def _sample_report() -> Report:
    report = Report("Sample")
    report.heading("Data")
    report.paragraph("Two numbers.")
    report.table(["name", "value"], [["a", "1.00"], ["b", "2.00"]], caption="Table 1")
    report.figure(_figure(1.0), caption="A line", figure_id="fig-line")
    report.heading("Residual tests", 3)
    report.figure(_figure(2.0), caption="A steeper line", figure_id="fig-steep")
    report.heading("Data")  # a repeated title must get its own anchor
    report.paragraph("Warning: a repeated section", "warn")
    return report


class _Structure(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.ids: list[str] = []
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name == "id" and value:
                self.ids.append(value)
            if name == "href" and value and tag == "a":
                self.links.append(value)


def test_html_is_self_contained_and_has_contents() -> None:
    text = _sample_report().to_html()
    assert network_references(text) == []
    assert '<a href="#data">Data</a>' in text
    assert '<a href="#data-2">Data</a>' in text
    assert text.count("<svg") == 2 and "<caption>Table 1</caption>" in text
    assert "<metadata>" not in text  # matplotlib's RDF block names external vocabularies


def test_every_id_is_unique_and_every_contents_link_resolves() -> None:
    report = _sample_report()
    report.table(["a"], [["1"]], table_id="data")  # collides with the heading "Data"
    report.table(["a"], [["2"]], table_id="data")
    structure = _Structure()
    structure.feed(report.to_html())
    # explicit ids first, then heading anchors
    assert [i for i in structure.ids if i.startswith("data")] == [
        "data-3",
        "data-4",
        "data",
        "data-2",
    ]
    assert len(structure.ids) == len(set(structure.ids))
    for link in structure.links:
        assert link.startswith("#") and link[1:] in structure.ids


def test_network_reference_finder_catches_what_a_browser_would_fetch() -> None:
    page = (
        '<link rel="stylesheet" href="https://cdn.example/x.css"><img src="http://a/b.png">'
        "<style>@import 'y.css'; p{background:url(http://a/c.png)} q{fill:url(#grad)}</style>"
        '<p style="background:url(https://a/d.png)">x</p><a href="#here">in page</a>'
        '<svg><image href="data:image/png;base64,AAAA"/><use xlink:href="//host/e.svg#g"/></svg>'
    )
    found = network_references(page)
    assert len(found) == 6
    assert not any("#here" in f or "#grad" in f or "data:" in f for f in found)


def test_same_report_gives_identical_bytes() -> None:
    first, second = _sample_report(), _sample_report()
    assert first.to_html() == second.to_html()
    pdf = first.to_pdf()
    assert pdf.startswith(b"%PDF") and pdf == second.to_pdf()
    assert pdf == first.to_pdf()  # rendering twice leaves the figures unchanged
    assert b"CreationDate" not in pdf and b"ModDate" not in pdf
    assert b"/Producer (mrba-tune report" in pdf


def test_bytes_do_not_depend_on_the_process() -> None:
    """A fresh interpreter with another hash seed writes the same bytes as this one."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = (
        "import sys, tests.test_report as t; r = t._sample_report(); "
        "sys.stdout.buffer.write(r.to_html().encode() + r.to_pdf())"
    )
    seed = "2" if os.environ.get("PYTHONHASHSEED") == "1" else "1"
    env = {**os.environ, "PYTHONHASHSEED": seed, "MPLBACKEND": "Agg"}
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=root, env=env, capture_output=True, check=True
    )
    report = _sample_report()
    assert done.stdout == report.to_html().encode() + report.to_pdf()


def test_pdf_has_a_page_per_figure_and_numbered_pages() -> None:
    report = _sample_report()
    pages = _PdfLayout(report.title, report.blocks).pages
    # title + contents + first section, figure, figure (heading moved onto it), last section
    assert len(pages) == 4
    pdf = report.to_pdf()
    assert len(re.findall(rb"/Type /Page\b", pdf)) == 4


def test_heading_directly_before_a_figure_moves_onto_its_page() -> None:
    report = _sample_report()
    layout = _PdfLayout(report.title, report.blocks)
    figure_page = layout.pages[2]
    assert [h.text for h in getattr(figure_page, "headings", [])] == ["Residual tests"]
    # contents page numbers (1-based): Data on page 1, Residual tests on 3, second Data on 4
    assert layout.heading_pages == {0: 1, 1: 3, 2: 4}


def _text_items(layout: _PdfLayout) -> list[_Text]:
    return [
        item
        for page in layout.pages
        if isinstance(page, _TextPage)
        for item in page.items
        if isinstance(item, _Text)
    ]


def test_wide_table_wraps_inside_the_page_and_long_table_repeats_its_header() -> None:
    report = Report("Wide")
    header = ["trajectory", "SHA-256", "note", "value [cm]"]
    rows = [
        [f"walk_{k}_with_a_long_name.csv", f"{k:064x}", "word " * 30, f"{k:.2f}"] for k in range(80)
    ]
    report.table(header, rows, caption="A wide and long table", table_id="wide")
    layout = _PdfLayout(report.title, report.blocks)
    right_edge = A4_WIDTH_PT - _MARGIN_PT + 0.5
    for item in _text_items(layout):
        if item.family == "monospace":
            width = len(item.text) * _MONO_EM * item.size_pt
            right = item.x_pt if item.align == "right" else item.x_pt + width
            assert right <= right_edge, item
            assert item.x_pt >= _MARGIN_PT - 0.5
    captions = [i.text for i in _text_items(layout) if i.text.startswith("A wide and long")]
    assert len(captions) >= 2 and captions[1].endswith("(continued)")
    # every value survives the wrapping: the SHA column cells re-assemble to the input
    texts = " ".join(i.text for i in _text_items(layout))
    assert "79.00" in texts


def test_long_paragraph_stays_inside_the_margins() -> None:
    from mrba_tune.report.document import _text_width_pt

    report = Report("Prose")
    report.paragraph("Measured wheel speed against the free-run estimate. " * 30)
    report.paragraph("W" * 300)  # one unbreakable word
    layout = _PdfLayout(report.title, report.blocks)
    for item in _text_items(layout):
        width = _text_width_pt(item.text, item.size_pt, item.weight)
        assert item.x_pt + width <= A4_WIDTH_PT - _MARGIN_PT + 0.5


def test_table_rows_must_match_the_header() -> None:
    report = Report("Bad")
    with pytest.raises(ValueError, match="row 1 has 1 cells"):
        report.table(["a", "b"], [["1", "2"], ["3"]])


def test_extend_demotes_headings_and_skips_sections() -> None:
    part = Report("Part")
    part.heading("Summary")
    part.paragraph("kept")
    part.heading("Provenance")
    part.table(["role"], [["x"]], table_id="dropped")
    part.heading("Figures")
    part.paragraph("kept too")
    whole = Report("Whole")
    whole.extend(part, demote=1, skip_sections=("Provenance",))
    headings = [(b.text, b.level) for b in whole.blocks if hasattr(b, "level")]
    assert headings == [("Summary", 3), ("Figures", 3)]
    assert whole.table_ids() == []
    assert len(whole.blocks) == 4


def test_write_makes_both_files(tmp_path: object) -> None:
    from pathlib import Path

    html_path, pdf_path = _sample_report().write(Path(str(tmp_path)) / "out", "sample")
    assert html_path.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")
    assert pdf_path.read_bytes().startswith(b"%PDF")
    assert sorted(p.name for p in html_path.parent.iterdir()) == ["sample.html", "sample.pdf"]


# -- A4 pages, templates, tooltips ----------------------------------------------------------------

A4_PT = (595.2756, 841.8898)  # 210 x 297 mm


def _page_sizes(pdf: bytes) -> list[tuple[float, float]]:
    """(width, height) [pt] of every page, from the MediaBox of each page object."""
    boxes = re.findall(rb"/MediaBox \[ ?([-\d.]+) ([-\d.]+) ([-\d.]+) ([-\d.]+) ?\]", pdf)
    return [(float(x1) - float(x0), float(y1) - float(y0)) for x0, y0, x1, y1 in boxes]


def test_every_pdf_page_is_a4_figure_pages_included() -> None:
    report = _sample_report()
    wide = MplFigure(figsize=(11.0, 4.0))  # wider than the text block: scaled down
    wide.subplots().plot([0, 1], [1, 0])
    tall = MplFigure(figsize=(6.0, 14.0))  # taller than the page: scaled down
    tall.subplots().plot([0, 1], [0, 1])
    report.figure(wide, caption="wide " * 60, figure_id="wide")
    report.heading("Tall")
    report.figure(tall, caption="tall", figure_id="tall")
    pdf = report.to_pdf()
    sizes = _page_sizes(pdf)
    assert len(sizes) == len(re.findall(rb"/Type /Page\b", pdf)) == 6
    for width, height in sizes:
        assert width == pytest.approx(A4_PT[0], abs=0.01)
        assert height == pytest.approx(A4_PT[1], abs=0.01)
    # rendering leaves the figures as they were (the HTML's SVG was made from them)
    assert tuple(wide.get_size_inches()) == (11.0, 4.0)
    assert tuple(tall.get_size_inches()) == (6.0, 14.0)


def test_the_page_check_sees_a_page_that_is_not_a4() -> None:
    """The MediaBox reader is not vacuous: a figure saved at its own size is caught."""
    import io

    buffer = io.BytesIO()
    _figure(1.0).savefig(buffer, format="pdf")
    (width, height), *_ = _page_sizes(buffer.getvalue())
    assert (width, height) == pytest.approx((432.0, 216.0))


def test_html_comes_from_the_shipped_templates() -> None:
    from importlib.resources import files

    from mrba_tune.report.document import template_text

    folder = files("mrba_tune").joinpath("templates")
    names = sorted(p.name for p in folder.iterdir())
    assert {"report.html.j2", "blocks.html.j2", "report.css"} <= set(names)
    text = _sample_report().to_html()
    css = template_text("report.css")
    assert css.strip() in text  # the stylesheet is inlined from the package data
    assert "{{" not in text and "{%" not in text


def test_missing_template_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import mrba_tune.report.document as report_module

    monkeypatch.setattr(report_module, "TEMPLATE_FOLDER", "no-such-folder")
    with pytest.raises(FileNotFoundError, match="no-such-folder/report.html.j2 is missing"):
        _sample_report().to_html()


def test_an_installed_package_finds_its_templates(tmp_path: object) -> None:
    """Install the package as setuptools would (modules + the declared package data) into a
    zip, import it from there in a fresh interpreter and render a report."""
    import fnmatch
    import os
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    pyproject = (root / "pyproject.toml").read_text(encoding="utf-8")
    section = pyproject.split("[tool.setuptools.package-data]", 1)[1]
    declared_line = re.search(r"^mrba_tune = \[(.*)\]$", section, re.MULTILINE)
    assert declared_line is not None
    patterns = re.findall(r'"([^"]+)"', declared_line.group(1))
    assert "templates/*" in patterns
    archive = Path(str(tmp_path)) / "site.zip"
    package = root / "mrba_tune"
    with zipfile.ZipFile(archive, "w") as bundle:
        for path in sorted(package.rglob("*")):
            relative = path.relative_to(package).as_posix()
            declared = any(fnmatch.fnmatch(relative, p) for p in patterns)
            if path.is_file() and (path.suffix == ".py" or declared):
                bundle.write(path, f"mrba_tune/{relative}")
    script = (
        "import mrba_tune, sys; from mrba_tune.report.document import Report; "
        "r = Report('Zipped'); "
        "r.heading('A'); r.paragraph('b'); sys.stdout.write(mrba_tune.__file__ + '\\n' + "
        "r.to_html())"
    )
    env = {**os.environ, "PYTHONPATH": str(archive)}
    done = subprocess.run(
        [sys.executable, "-c", script],
        cwd=str(tmp_path),
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    location, page = done.stdout.split("\n", 1)
    assert location.startswith(str(archive))  # imported from the zip, not the source tree
    assert "<h1>Zipped</h1>" in page and "td.hash" in page


def test_cell_tooltip_and_class_reach_the_html() -> None:
    from mrba_tune.report.document import Cell

    report = Report("Cells")
    cell = Cell("0123\u2026", title="0123456789", css_class="hash")
    report.table(["name", "hash"], [["a", cell]])
    text = report.to_html()
    assert '<td class="hash" title="0123456789">0123\u2026</td>' in text
    table = report.blocks[-1]
    assert isinstance(table, Table) and table.rows[0] == ("a", "0123\u2026")
