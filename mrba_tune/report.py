"""Report documents: one self-contained HTML file and a paginated vector PDF with the same content.

A :class:`Report` is a list of blocks (headings, paragraphs, tables, matplotlib figures). Stage
modules build reports from result objects (never from raw computation); this module only lays
them out. Output is deterministic: the same report gives byte-identical HTML and PDF (fixed SVG
hash salt, no creation dates, no random ids).

HTML: figures inline as SVG, styles inline, nothing loaded from the network.
PDF: matplotlib's PDF backend; text and tables are typeset on A4 pages, figures stay vectors.
"""

from __future__ import annotations

import html
import io
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;max-width:62rem;
margin:2rem auto;padding:0 1rem;color:#1b1b1b;line-height:1.45}
h1{border-bottom:2px solid #444;padding-bottom:.3rem}
h2{margin-top:2.2rem;border-bottom:1px solid #bbb}
table{border-collapse:collapse;margin:.8rem 0;font-size:.92rem}
th,td{border:1px solid #bbb;padding:.25rem .6rem;text-align:right}
th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}
figure{margin:1rem 0}figure svg{max-width:100%;height:auto}
figcaption,caption{font-size:.9rem;color:#444;text-align:left;padding:.3rem 0}
nav{background:#f7f7f7;border:1px solid #ddd;padding:.5rem 1.2rem}
.warn{color:#8a4b00}.fail{color:#a00000;font-weight:600}.pass{color:#006400;font-weight:600}
code,pre{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:.85rem}
pre{background:#f7f7f7;padding:.6rem;overflow-x:auto}
"""


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2

    @property
    def anchor(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.text.lower()).strip("-")


@dataclass(frozen=True)
class Paragraph:
    text: str
    css_class: str = ""


@dataclass(frozen=True)
class Preformatted:
    text: str


@dataclass(frozen=True)
class Table:
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""
    table_id: str = ""


@dataclass(frozen=True)
class Figure:
    svg: str
    pdf_figure: Any  # the matplotlib Figure, kept for the PDF
    caption: str = ""
    figure_id: str = ""


@dataclass
class Report:
    """A document under construction: add blocks in reading order, then :meth:`write`."""

    title: str
    blocks: list[Any] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(Heading(text, level))

    def paragraph(self, text: str, css_class: str = "") -> None:
        self.blocks.append(Paragraph(text, css_class))

    def preformatted(self, text: str) -> None:
        self.blocks.append(Preformatted(text))

    def table(
        self,
        header: list[str] | tuple[str, ...],
        rows: list[list[Any]] | list[tuple[Any, ...]],
        caption: str = "",
        table_id: str = "",
    ) -> None:
        """Add a table; cells are formatted with ``str`` (format numbers before passing them)."""
        self.blocks.append(
            Table(
                tuple(header), tuple(tuple(str(c) for c in row) for row in rows), caption, table_id
            )
        )

    def figure(self, fig: Any, caption: str = "", figure_id: str = "") -> None:
        """Add a matplotlib figure (kept as a vector for both outputs)."""
        import matplotlib

        matplotlib.rcParams["svg.hashsalt"] = "mrba-tune"
        buffer = io.StringIO()
        fig.savefig(buffer, format="svg", metadata={"Date": None}, bbox_inches="tight")
        svg = buffer.getvalue()
        svg = svg[svg.index("<svg") :]  # drop the XML prolog and doctype for inline use
        self.blocks.append(Figure(svg, fig, caption, figure_id))

    # -- output ---------------------------------------------------------------------------------
    def to_html(self) -> str:
        """One self-contained HTML page with a contents list."""
        esc = html.escape
        headings = [b for b in self.blocks if isinstance(b, Heading) and b.level == 2]
        parts = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{esc(self.title)}</title><style>{_CSS}</style></head><body>",
            f"<h1>{esc(self.title)}</h1>",
        ]
        if headings:
            parts.append("<nav><strong>Contents</strong><ol>")
            parts += [f'<li><a href="#{h.anchor}">{esc(h.text)}</a></li>' for h in headings]
            parts.append("</ol></nav>")
        for block in self.blocks:
            if isinstance(block, Heading):
                parts.append(
                    f'<h{block.level} id="{block.anchor}">{esc(block.text)}</h{block.level}>'
                )
            elif isinstance(block, Paragraph):
                cls = f' class="{esc(block.css_class)}"' if block.css_class else ""
                parts.append(f"<p{cls}>{esc(block.text)}</p>")
            elif isinstance(block, Preformatted):
                parts.append(f"<pre>{esc(block.text)}</pre>")
            elif isinstance(block, Table):
                tid = f' id="{esc(block.table_id)}"' if block.table_id else ""
                parts.append(f"<table{tid}>")
                if block.caption:
                    parts.append(f"<caption>{esc(block.caption)}</caption>")
                parts.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in block.header) + "</tr>")
                for row in block.rows:
                    parts.append("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>")
                parts.append("</table>")
            elif isinstance(block, Figure):
                fid = f' id="{esc(block.figure_id)}"' if block.figure_id else ""
                parts.append(f"<figure{fid}>{block.svg}")
                if block.caption:
                    parts.append(f"<figcaption>{esc(block.caption)}</figcaption>")
                parts.append("</figure>")
        parts.append("</body></html>")
        return "\n".join(parts) + "\n"

    def to_pdf(self) -> bytes:
        """The same content as a paginated A4 PDF; figures are vector pages."""
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.backends.backend_pdf import PdfPages

        buffer = io.BytesIO()
        metadata = {"Title": self.title, "Creator": "mrba-tune", "CreationDate": None}
        with PdfPages(buffer, metadata=metadata) as pdf:
            _PdfTextPages(pdf, self.title).render(self.blocks)
        return buffer.getvalue()

    def write(self, directory: str | os.PathLike[str], stem: str) -> tuple[Path, Path]:
        """Write ``DIR/STEM.html`` and ``DIR/STEM.pdf`` atomically; return both paths."""
        from mrba_tune.fileio import write_bytes_atomic, write_text_atomic

        out = Path(directory)
        html_path, pdf_path = out / f"{stem}.html", out / f"{stem}.pdf"
        write_text_atomic(html_path, self.to_html())
        write_bytes_atomic(pdf_path, self.to_pdf())
        return html_path, pdf_path


class _PdfTextPages:
    """Flows headings, paragraphs and tables onto A4 pages; each figure gets a page of its own."""

    WIDTH_IN, HEIGHT_IN = 8.27, 11.69
    MARGIN = 0.07
    LINE = 0.018

    def __init__(self, pdf: Any, title: str) -> None:
        self.pdf = pdf
        self.page: Any = None
        self.y = 0.0
        self._new_page()
        self._text(title, size=16, weight="bold")

    def _new_page(self) -> None:
        import matplotlib.pyplot as plt

        if self.page is not None:
            self.pdf.savefig(self.page)
            plt.close(self.page)
        self.page = plt.figure(figsize=(self.WIDTH_IN, self.HEIGHT_IN))
        self.y = 1.0 - self.MARGIN

    def _room(self, lines: float) -> None:
        if self.y - lines * self.LINE < self.MARGIN:
            self._new_page()

    def _text(
        self, text: str, size: float = 9.5, weight: str = "normal", family: str = "sans-serif"
    ) -> None:
        import textwrap

        width = int(105 * 9.5 / size)
        for raw in text.splitlines() or [""]:
            for line in textwrap.wrap(raw, width) or [""]:
                self._room(1.3 * size / 9.5)
                self.page.text(
                    self.MARGIN, self.y, line, fontsize=size, weight=weight, family=family, va="top"
                )
                self.y -= self.LINE * size / 9.5 * 1.25

    def render(self, blocks: list[Any]) -> None:
        for block in blocks:
            if isinstance(block, Heading):
                self._room(3)
                self.y -= self.LINE * 0.6
                self._text(block.text, size=13 if block.level == 2 else 11, weight="bold")
            elif isinstance(block, Paragraph):
                self._text(block.text)
                self.y -= self.LINE * 0.4
            elif isinstance(block, Preformatted):
                self._text(block.text, size=8, family="monospace")
            elif isinstance(block, Table):
                self._table(block)
            elif isinstance(block, Figure):
                self._figure(block)
        self.pdf.savefig(self.page)
        import matplotlib.pyplot as plt

        plt.close(self.page)

    def _table(self, table: Table) -> None:
        widths = [
            max(len(str(c)) for c in col) for col in zip(table.header, *table.rows, strict=True)
        ]

        def fmt(cells: tuple[str, ...]) -> str:
            return "  ".join(str(c).ljust(w) for c, w in zip(cells, widths, strict=True))

        if table.caption:
            self._text(table.caption, size=9, weight="bold")
        self._text(fmt(table.header), size=8, family="monospace", weight="bold")
        for row in table.rows:
            self._text(fmt(row), size=8, family="monospace")
        self.y -= self.LINE * 0.5

    def _figure(self, figure: Figure) -> None:
        self.pdf.savefig(figure.pdf_figure, bbox_inches="tight")
        if figure.caption:
            self._text(f"Figure: {figure.caption}", size=9)


def provenance_rows(inputs: dict[str, str | os.PathLike[str]]) -> list[list[str]]:
    """Rows (role, path, SHA-256) for the provenance table of a report."""
    from mrba_tune.fileio import sha256_file

    return [[role, str(path), sha256_file(path)] for role, path in inputs.items()]


def versions_text() -> str:
    """Toolkit and dependency versions, one per line, for the provenance section."""
    from importlib.metadata import PackageNotFoundError, version

    from mrba_tune import __version__

    lines = [f"mrba-tune {__version__}"]
    for package in ("numpy", "scipy", "pandas", "casadi", "control", "matplotlib", "pyyaml"):
        try:
            lines.append(f"{package} {version(package)}")
        except PackageNotFoundError:
            lines.append(f"{package} (not installed)")
    return "\n".join(lines)
