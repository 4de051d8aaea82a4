"""Report documents: one self-contained HTML file and a paginated vector PDF with the same content.

A :class:`Report` is a list of blocks (headings, paragraphs, preformatted text, tables,
matplotlib figures) in reading order. Stage modules build reports from result objects (never from
raw computation); this module only lays them out, and :mod:`mrba_tune.report.provenance` adds the
provenance section every report carries.

HTML: rendered from the jinja2 templates shipped in ``mrba_tune/templates/`` (``report.html.j2``,
``blocks.html.j2``, ``report.css``; found with :mod:`importlib.resources`, so an installed
package, a wheel or a zip import all find them). Figures inline as SVG (text as paths, so no
font is fetched), styles inline, nothing loaded from the network; a contents list of the level-2
and level-3 headings; wide tables scroll inside their own box so the page stays readable on a
laptop screen. A table cell may carry a tooltip (:class:`Cell`): a shortened SHA-256 shows its
first characters and holds the full hash in its ``title``.

PDF: A4 pages typeset with matplotlib; a contents list with page numbers on the first page,
numbered pages with the report title in the footer, tables that wrap their cells instead of
running off the page (the header repeats after a page break), and each figure on an A4 page of
its own (595 x 842 pt, like every other page) as vectors, with the headings that lead to it
above, its caption below and the page number in the footer. A figure wider than the text block
is scaled down to it (its layout is redone at the new size).

Determinism: the same report gives byte-identical HTML and PDF. SVG ids come from a fixed hash
salt and are prefixed per figure (unique ids in the page); the SVG metadata block (date,
generator) is dropped; the PDF has no CreationDate and fixed Title/Creator/Producer.
"""

from __future__ import annotations

import html
import html.parser
import io
import os
import re
import textwrap
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The SVG id hash salt: fixed, so the same figure gives the same ids in every run.
SVG_HASH_SALT = "mrba-tune"
#: The PDF's Producer entry (matplotlib's default names its version; the version is in the
#: provenance section instead, so upgrading matplotlib alone does not change the metadata).
PDF_PRODUCER = "mrba-tune report (matplotlib PDF backend)"


_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?( ?%)?$")
_HASH = re.compile(r"^(sha256:)?[0-9a-f]{64}$")


def _cell_class(text: str) -> str:
    if _HASH.match(text):
        return "hash"
    return "num" if _NUMBER.match(text.strip()) else ""


@dataclass(frozen=True)
class Heading:
    """A section heading; level 2 is a section, 3 a subsection (level 1 is the title)."""

    text: str
    level: int = 2

    @property
    def anchor(self) -> str:
        return re.sub(r"[^a-z0-9]+", "-", self.text.lower()).strip("-") or "section"


@dataclass(frozen=True)
class Paragraph:
    text: str
    css_class: str = ""


@dataclass(frozen=True)
class Preformatted:
    text: str


@dataclass(frozen=True)
class BulletList:
    """An unordered list of short statements."""

    items: tuple[str, ...]
    css_class: str = ""


@dataclass(frozen=True)
class Cell:
    """A table cell whose shown text differs from what a reader may need in full.

    ``text`` is shown (HTML and PDF); ``title`` is the HTML tooltip (e.g. a full SHA-256 behind
    its first 12 characters); ``css_class`` overrides the automatic one ("num", "hash").
    """

    text: str
    title: str = ""
    css_class: str = ""

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class Table:
    """A table of already formatted cells; ``table_id`` names it for tests and links.

    ``titles`` and ``classes`` (same shape as ``rows``, or empty) hold the tooltip and CSS class
    of each cell given as a :class:`Cell`; "" for a plain cell.
    """

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""
    table_id: str = ""
    titles: tuple[tuple[str, ...], ...] = ()
    classes: tuple[tuple[str, ...], ...] = ()


@dataclass(frozen=True)
class Figure:
    """A matplotlib figure: its inline SVG (made once) and the figure itself, for the PDF."""

    svg: str
    pdf_figure: Any
    caption: str = ""
    figure_id: str = ""


Block = Heading | Paragraph | Preformatted | BulletList | Table | Figure


def figure_svg(fig: Any) -> str:
    """The figure as an inline ``<svg>`` element: deterministic ids, no prolog, no metadata."""
    import matplotlib

    buffer = io.StringIO()
    with matplotlib.rc_context({"svg.hashsalt": SVG_HASH_SALT, "svg.fonttype": "path"}):
        fig.savefig(buffer, format="svg", metadata={"Date": None}, bbox_inches="tight")
    svg = buffer.getvalue()
    svg = svg[svg.index("<svg") :]  # drop the XML prolog and doctype for inline use
    # The RDF metadata names matplotlib's version and external vocabularies: not for the page.
    return re.sub(r"\s*<metadata>.*?</metadata>", "", svg, count=1, flags=re.DOTALL)


def _prefix_svg_ids(svg: str, prefix: str) -> str:
    """Make every id of one inline SVG unique in the page (figures share glyph/clip ids)."""
    svg = re.sub(r'\bid="([^"]+)"', lambda m: f'id="{prefix}{m.group(1)}"', svg)
    svg = re.sub(r'(\bhref=)"#([^"]+)"', lambda m: f'{m.group(1)}"#{prefix}{m.group(2)}"', svg)
    return re.sub(r"url\(#([^)]+)\)", lambda m: f"url(#{prefix}{m.group(1)})", svg)


@dataclass
class Report:
    """A document under construction: add blocks in reading order, then :meth:`write`.

    Parameters
    ----------
    title : str
        The document title (HTML ``<h1>`` and ``<title>``, PDF title and footer).
    """

    title: str
    blocks: list[Block] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        if level not in (2, 3, 4):
            raise ValueError(f"heading level must be 2, 3 or 4, not {level}")
        self.blocks.append(Heading(text, level))

    def paragraph(self, text: str, css_class: str = "") -> None:
        """Add a paragraph; ``css_class`` is one of "", "warn", "fail", "pass"."""
        self.blocks.append(Paragraph(text, css_class))

    def preformatted(self, text: str) -> None:
        self.blocks.append(Preformatted(text))

    def bullets(self, items: Sequence[str], css_class: str = "") -> None:
        """Add an unordered list; ``css_class`` as for :meth:`paragraph`."""
        self.blocks.append(BulletList(tuple(str(i) for i in items), css_class))

    def table(
        self,
        header: Sequence[str],
        rows: Sequence[Sequence[Any]],
        caption: str = "",
        table_id: str = "",
    ) -> None:
        """Add a table; cells are formatted with ``str`` (format numbers before passing them).

        A :class:`Cell` adds a tooltip or a CSS class to its cell.
        """
        header_cells = tuple(str(h) for h in header)
        body = tuple(tuple(str(c) for c in row) for row in rows)
        titles = tuple(tuple(c.title if isinstance(c, Cell) else "" for c in row) for row in rows)
        classes = tuple(
            tuple(c.css_class if isinstance(c, Cell) else "" for c in row) for row in rows
        )
        rich = any(isinstance(c, Cell) for row in rows for c in row)
        for k, row in enumerate(body):
            if len(row) != len(header_cells):
                raise ValueError(
                    f"table {table_id or caption!r}: row {k} has {len(row)} cells, "
                    f"header has {len(header_cells)}"
                )
        if not rich:
            titles, classes = (), ()
        self.blocks.append(Table(header_cells, body, caption, table_id, titles, classes))

    def figure(self, fig: Any, caption: str = "", figure_id: str = "") -> None:
        """Add a matplotlib figure (kept as a vector for both outputs)."""
        self.blocks.append(Figure(figure_svg(fig), fig, caption, figure_id))

    def extend(self, other: Report, demote: int = 0, skip_sections: Sequence[str] = ()) -> None:
        """Append ``other``'s blocks, headings ``demote`` levels lower (capped at 4).

        Sections whose heading text is in ``skip_sections`` are left out with their content
        (up to the next heading of the same or a higher level).
        """
        skipping_level: int | None = None
        for block in other.blocks:
            if isinstance(block, Heading):
                if skipping_level is not None and block.level <= skipping_level:
                    skipping_level = None
                if skipping_level is None and block.text in skip_sections:
                    skipping_level = block.level
                if skipping_level is None:
                    self.blocks.append(Heading(block.text, min(4, block.level + demote)))
            elif skipping_level is None:
                self.blocks.append(block)

    # -- queries used by tests and checks --------------------------------------------------------
    def figure_ids(self) -> list[str]:
        return [b.figure_id for b in self.blocks if isinstance(b, Figure) and b.figure_id]

    def table_ids(self) -> list[str]:
        return [b.table_id for b in self.blocks if isinstance(b, Table) and b.table_id]

    def find_table(self, table_id: str) -> Table:
        for block in self.blocks:
            if isinstance(block, Table) and block.table_id == table_id:
                return block
        raise KeyError(f"no table with id {table_id!r}; tables: {self.table_ids()}")

    # -- HTML ------------------------------------------------------------------------------------
    def _element_ids(self) -> dict[int, str]:
        """Block index -> its unique HTML id (headings, and tables and figures with an id).

        Explicit table and figure ids are allocated first (tests and links rely on them), then
        heading anchors, each in document order; whitespace becomes ``-`` and a repeat gets
        ``-2``, ``-3``, ... (a composed report may hold two stage reports that both name
        ``table-1``).
        """
        seen: dict[str, int] = {}
        out: dict[int, str] = {}

        def allocate(index: int, base: str) -> None:
            base = re.sub(r"\s+", "-", base.strip())  # an HTML id has no whitespace
            candidate, count = base, 1
            while candidate in seen:
                count += 1
                candidate = f"{base}-{count}"
            seen[candidate] = 1
            out[index] = candidate

        for index, block in enumerate(self.blocks):
            if isinstance(block, Table) and block.table_id:
                allocate(index, block.table_id)
            elif isinstance(block, Figure) and block.figure_id:
                allocate(index, block.figure_id)
        for index, block in enumerate(self.blocks):
            if isinstance(block, Heading):
                allocate(index, block.anchor)
        return out

    def to_html(self) -> str:
        """One self-contained HTML page with a contents list (from the shipped templates)."""
        ids = self._element_ids()
        contents: list[dict[str, Any]] = []
        body: list[dict[str, Any]] = []
        figure_number = 0
        for index, block in enumerate(self.blocks):
            element_id = ids.get(index, "")
            if isinstance(block, Heading):
                body.append(
                    {"kind": "heading", "level": block.level, "text": block.text, "id": element_id}
                )
                entry = {"text": block.text, "anchor": element_id, "children": []}
                if block.level == 2:
                    contents.append(entry)
                elif block.level == 3:
                    if not contents:  # a subsection before any section
                        contents.append({"text": "", "anchor": "", "children": []})
                    contents[-1]["children"].append(entry)
            elif isinstance(block, Paragraph):
                body.append({"kind": "paragraph", "text": block.text, "css": block.css_class})
            elif isinstance(block, Preformatted):
                body.append({"kind": "preformatted", "text": block.text})
            elif isinstance(block, BulletList):
                body.append({"kind": "bullets", "entries": block.items, "css": block.css_class})
            elif isinstance(block, Table):
                body.append(_table_view(block, element_id))
            elif isinstance(block, Figure):
                figure_number += 1
                svg = _prefix_svg_ids(block.svg, f"svg{figure_number}-")
                label = f' aria-label="{html.escape(block.caption)}"' if block.caption else ""
                svg = svg.replace("<svg ", f'<svg role="img"{label} ', 1)
                body.append(
                    {
                        "kind": "figure",
                        "id": element_id,
                        "svg": _markup(svg),
                        "caption": block.caption,
                    }
                )
        page = _template("report.html.j2").render(title=self.title, contents=contents, body=body)
        return page.rstrip("\n") + "\n"

    # -- PDF -------------------------------------------------------------------------------------
    def to_pdf(self) -> bytes:
        """The same content as a paginated A4 PDF; figures are vector pages."""
        from matplotlib.backends.backend_pdf import PdfPages

        pages = _PdfLayout(self.title, self.blocks).pages
        buffer = io.BytesIO()
        metadata = {
            "Title": self.title,
            "Creator": "mrba-tune",
            "Producer": PDF_PRODUCER,
            "CreationDate": None,
        }
        with PdfPages(buffer, metadata=metadata) as pdf:
            for number, page in enumerate(pages, start=1):
                page.render(pdf, number, len(pages), self.title)
        return buffer.getvalue()

    def write(self, directory: str | os.PathLike[str], stem: str) -> tuple[Path, Path]:
        """Write ``DIR/STEM.html`` and ``DIR/STEM.pdf`` atomically; return both paths.

        Both documents are made in memory first, so a failure writes neither.
        """
        from mrba_tune.fileio import write_bytes_atomic, write_text_atomic

        out = Path(directory)
        html_text, pdf_bytes = self.to_html(), self.to_pdf()
        html_path, pdf_path = out / f"{stem}.html", out / f"{stem}.pdf"
        write_text_atomic(html_path, html_text)
        write_bytes_atomic(pdf_path, pdf_bytes)
        return html_path, pdf_path


#: Folder of the HTML templates inside the package (``mrba_tune/templates``).
TEMPLATE_PACKAGE = "mrba_tune"
TEMPLATE_FOLDER = "templates"


def template_text(name: str) -> str:
    """The text of one shipped template, read with :mod:`importlib.resources`.

    Raises
    ------
    FileNotFoundError
        The template is not in the installed package (a broken installation).
    """
    from importlib.resources import files

    resource = files(TEMPLATE_PACKAGE).joinpath(TEMPLATE_FOLDER, name)
    if not resource.is_file():
        raise FileNotFoundError(
            f"report template {TEMPLATE_FOLDER}/{name} is missing from the installed "
            f"{TEMPLATE_PACKAGE} package; reinstall mrba-tune"
        )
    return resource.read_text(encoding="utf-8")


def _template(name: str) -> Any:
    import jinja2

    environment = jinja2.Environment(
        loader=jinja2.FunctionLoader(lambda n: (template_text(n), None, lambda: True)),
        autoescape=True,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,
    )
    return environment.get_template(name)


def _markup(text: str) -> Any:
    """Mark text made by this module (an SVG) as safe HTML for the template."""
    from markupsafe import Markup

    return Markup(text)


def _table_view(table: Table, element_id: str) -> dict[str, Any]:
    rows = []
    for r, row in enumerate(table.rows):
        cells = []
        for c, text in enumerate(row):
            title = table.titles[r][c] if table.titles else ""
            css = (table.classes[r][c] if table.classes else "") or _cell_class(text)
            cells.append({"text": text, "title": title, "css": css})
        rows.append(cells)
    return {
        "kind": "table",
        "id": element_id,
        "caption": table.caption,
        "header": table.header,
        "rows": rows,
    }


# ------------------------------------------------------------------------------------------------
# PDF layout: plan every page first (so page counts and contents page numbers are known), then
# draw. Sizes in points; y measured from the top of the page downwards.
# ------------------------------------------------------------------------------------------------

_PT_PER_IN = 72.0
_A4_IN = (210.0 / 25.4, 297.0 / 25.4)  # exactly A4: 595.28 x 841.89 pt
_MARGIN_PT = 50.0
_FOOTER_PT = 24.0
#: Advance widths as a fraction of the font size (DejaVu; sans is an upper bound for prose).
_SANS_EM = 0.58
_MONO_EM = 0.602
_TABLE_SIZES_PT = (8.0, 7.0, 6.0)
_COLOURS = {"warn": "#8a4b00", "fail": "#a00000", "pass": "#006400"}
_MIN_COLUMN_CHARS = 6


@dataclass(frozen=True)
class _Text:
    y_pt: float
    x_pt: float
    text: str
    size_pt: float
    weight: str = "normal"
    family: str = "sans-serif"
    colour: str = "#1b1b1b"
    align: str = "left"


@dataclass(frozen=True)
class _Rule:
    y_pt: float
    x0_pt: float
    x1_pt: float
    width_pt: float = 0.6


@dataclass(frozen=True)
class _ContentsLine:
    """A contents entry whose page number is known only after the layout."""

    y_pt: float
    text: str
    level: int
    heading_index: int


@dataclass
class _TextPage:
    items: list[_Text | _Rule | _ContentsLine] = field(default_factory=list)
    contents_pages: dict[int, int] = field(default_factory=dict)

    def render(self, pdf: Any, number: int, total: int, title: str) -> None:
        from matplotlib.figure import Figure as MplFigure

        width_in, height_in = _A4_IN
        page = MplFigure(figsize=(width_in, height_in))
        height_pt = height_in * _PT_PER_IN
        width_pt = width_in * _PT_PER_IN

        def put(x_pt: float, y_pt: float, text: str, **style: Any) -> None:
            page.text(x_pt / width_pt, 1.0 - y_pt / height_pt, text, va="top", **style)

        for item in self.items:
            if isinstance(item, _Text):
                put(
                    item.x_pt,
                    item.y_pt,
                    item.text,
                    fontsize=item.size_pt,
                    weight=item.weight,
                    family=item.family,
                    color=item.colour,
                    ha=item.align,
                )
            elif isinstance(item, _Rule):
                y = 1.0 - item.y_pt / height_pt
                page.add_artist(
                    _line(page, item.x0_pt / width_pt, item.x1_pt / width_pt, y, item.width_pt)
                )
            else:
                indent = _MARGIN_PT + (14.0 if item.level == 3 else 0.0)
                size = 10.0 if item.level == 2 else 9.0
                put(indent, item.y_pt, item.text, fontsize=size)
                put(
                    width_pt - _MARGIN_PT,
                    item.y_pt,
                    str(self.contents_pages.get(item.heading_index, "")),
                    fontsize=size,
                    ha="right",
                )
        _footer_text(page, title, number, total, 0.5 * _MARGIN_PT / height_pt)
        pdf.savefig(page)


def _line(page: Any, x0: float, x1: float, y: float, width_pt: float) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([x0, x1], [y, y], transform=page.transFigure, color="#444", lw=width_pt)


def _footer_text(page: Any, title: str, number: int, total: int, y: float) -> list[Any]:
    style = {"fontsize": 8, "color": "#555", "va": "bottom"}
    return [
        page.text(_MARGIN_PT / (page.get_figwidth() * _PT_PER_IN), y, title, ha="left", **style),
        page.text(
            1.0 - _MARGIN_PT / (page.get_figwidth() * _PT_PER_IN),
            y,
            f"Page {number} of {total}",
            ha="right",
            **style,
        ),
    ]


@dataclass
class _FigurePage:
    figure: Figure
    headings: list[Heading] = field(default_factory=list)  # shown above the figure

    def render(self, pdf: Any, number: int, total: int, title: str) -> None:
        """An A4 page: headings, the figure (scaled down to fit if needed), caption, footer.

        The page is cut from the figure's own coordinates with an explicit ``bbox_inches`` of
        A4 size, so the figure stays vector and its layout is matplotlib's. The added texts
        are removed and the size restored afterwards, so the figure is unchanged.
        """
        from matplotlib.transforms import Bbox

        fig = self.figure.pdf_figure
        original_size = tuple(float(v) for v in fig.get_size_inches())
        page_w, page_h = _A4_IN
        margin = _MARGIN_PT / _PT_PER_IN
        usable_w = page_w - 2 * margin
        caption_size = 9.0
        caption = self.figure.caption
        lines = _wrap_measured(caption, caption_size, "normal", usable_w * _PT_PER_IN)
        lines = lines if caption else []
        line_in = caption_size * 1.35 / _PT_PER_IN
        sizes = [{2: 13.0, 3: 11.0, 4: 10.0}[h.level] for h in self.headings]
        headings_in = sum(size * 1.6 / _PT_PER_IN for size in sizes)
        gap = 0.12
        caption_in = (gap + line_in * len(lines)) if lines else 0.0
        footer_in = _FOOTER_PT / _PT_PER_IN
        room_h = page_h - 2 * margin - footer_in - headings_in - caption_in - gap
        width, height = original_size
        scale = min(1.0, usable_w / width, room_h / height)
        if scale < 1.0:
            fig.set_size_inches(width * scale, height * scale)
        fig_w, fig_h = (float(v) for v in fig.get_size_inches())
        added = []
        try:
            top_in = fig_h + gap
            for heading, size in zip(reversed(self.headings), reversed(sizes), strict=True):
                added.append(
                    fig.text(
                        0.0,
                        top_in / fig_h,
                        heading.text,
                        fontsize=size,
                        weight="bold",
                        va="bottom",
                        ha="left",
                    )
                )
                top_in += size * 1.6 / _PT_PER_IN
            if lines:
                added.append(
                    fig.text(
                        0.0,
                        -gap / fig_h,
                        "\n".join(lines),
                        fontsize=caption_size,
                        va="top",
                        ha="left",
                        linespacing=1.35,
                    )
                )
            # The page: left margin at the figure's left edge, top margin above the headings.
            page_top = top_in + margin - gap
            page_bottom = page_top - page_h
            footer_y = (page_bottom + 0.5 * margin) / fig_h
            style = {"fontsize": 8, "color": "#555", "va": "bottom"}
            added.append(fig.text(0.0, footer_y, title, ha="left", **style))
            added.append(
                fig.text(
                    usable_w / fig_w, footer_y, f"Page {number} of {total}", ha="right", **style
                )
            )
            page = Bbox.from_extents(-margin, page_bottom, page_w - margin, page_top)
            pdf.savefig(fig, bbox_inches=page)
        finally:
            for artist in added:
                artist.remove()
            fig.set_size_inches(*original_size)


class _PdfLayout:
    """Flows the blocks onto text pages; each figure gets a page of its own."""

    def __init__(self, title: str, blocks: Sequence[Block]) -> None:
        width_in, height_in = _A4_IN
        self.width_pt = width_in * _PT_PER_IN
        self.height_pt = height_in * _PT_PER_IN
        self.usable_pt = self.width_pt - 2 * _MARGIN_PT
        self.bottom_pt = self.height_pt - _MARGIN_PT - _FOOTER_PT
        self.pages: list[_TextPage | _FigurePage] = []
        self.page: _TextPage | None = None
        self.y = 0.0
        self._new_page()
        self._prose(title, size=17, weight="bold")
        self.y += 6
        headings = [b for b in blocks if isinstance(b, Heading)]
        self.heading_pages: dict[int, int] = {}
        contents = [(k, h) for k, h in enumerate(headings) if h.level in (2, 3)]
        if contents:
            self._prose("Contents", size=12, weight="bold")
            for k, heading in contents:
                self._room(14)
                assert self.page is not None
                self.page.items.append(_ContentsLine(self.y, heading.text, heading.level, k))
                self.y += 14
            self.y += 10
        heading_index = 0
        # Headings not yet followed by content: (heading index, first item index, heading).
        self.pending: list[tuple[int, int, Heading]] = []
        for block in blocks:
            if not isinstance(block, (Heading, Figure)):
                self.pending = []
            if isinstance(block, Heading):
                pages_before = len(self.pages)
                start = len(self.page.items) if self.page is not None else 0
                self._heading(block)
                if len(self.pages) != pages_before:  # the heading opened a new page
                    self.pending, start = [], 0
                self.pending.append((heading_index, start, block))
                self.heading_pages[heading_index] = len(self.pages)
                heading_index += 1
            elif isinstance(block, Paragraph):
                self._prose(
                    block.text,
                    weight="bold" if block.css_class in ("fail", "pass") else "normal",
                    colour=_COLOURS.get(block.css_class, "#1b1b1b"),
                )
                self.y += 4
            elif isinstance(block, Preformatted):
                self._mono(block.text)
                self.y += 4
            elif isinstance(block, BulletList):
                for item in block.items:
                    self._prose(item, colour=_COLOURS.get(block.css_class, "#1b1b1b"), bullet=True)
                    self.y += 1
                self.y += 3
            elif isinstance(block, Table):
                self._table(block)
            elif isinstance(block, Figure):
                self._figure(block)
        for page in self.pages:
            if isinstance(page, _TextPage):
                page.contents_pages = self.heading_pages

    def _figure(self, figure: Figure) -> None:
        """A page of its own; headings directly before it move onto that page."""
        moved: list[Heading] = []
        if self.pending and self.page is not None:
            del self.page.items[self.pending[0][1] :]
            moved = [heading for _, _, heading in self.pending]
            if not self.page.items:
                self.pages.remove(self.page)
        self.page = None
        self.pages.append(_FigurePage(figure, moved))
        for index, _, _ in self.pending:
            self.heading_pages[index] = len(self.pages)
        self.pending = []

    # -- page management -------------------------------------------------------------------------
    def _new_page(self) -> None:
        self.page = _TextPage()
        self.pages.append(self.page)
        self.y = _MARGIN_PT

    def _room(self, height_pt: float) -> None:
        if self.page is None or self.y + height_pt > self.bottom_pt:
            self._new_page()

    def _emit(self, item: _Text | _Rule) -> None:
        assert self.page is not None  # _room() was called first
        self.page.items.append(item)

    # -- blocks ------------------------------------------------------------------------------------
    def _heading(self, heading: Heading) -> None:
        size = {2: 13.0, 3: 11.0, 4: 10.0}[heading.level]
        # Keep a heading with at least three lines of what follows.
        self._room(size * 1.4 + 8 + 3 * 13)
        self.y += 8
        self._prose(heading.text, size=size, weight="bold")
        if heading.level == 2:
            self._emit(_Rule(self.y - 2, _MARGIN_PT, self.width_pt - _MARGIN_PT, 0.5))
            self.y += 4

    def _prose(
        self,
        text: str,
        size: float = 9.5,
        weight: str = "normal",
        colour: str = "#1b1b1b",
        bullet: bool = False,
    ) -> None:
        indent = 12.0 if bullet else 0.0
        for raw in text.splitlines() or [""]:
            lines = _wrap_measured(raw, size, weight, self.usable_pt - indent)
            for k, line in enumerate(lines):
                self._room(size * 1.35)
                if bullet and k == 0:
                    self._emit(_Text(self.y, _MARGIN_PT + 2, "\u2022", size, weight, colour=colour))
                x = _MARGIN_PT + indent
                self._emit(_Text(self.y, x, line, size, weight, "sans-serif", colour))
                self.y += size * 1.35

    def _mono(self, text: str, size: float = 8.0) -> None:
        chars = max(10, int(self.usable_pt / (_MONO_EM * size)))
        for raw in text.splitlines() or [""]:
            for line in textwrap.wrap(raw, chars, drop_whitespace=False) or [""]:
                self._room(size * 1.3)
                self._emit(_Text(self.y, _MARGIN_PT, line, size, family="monospace"))
                self.y += size * 1.3

    def _table(self, table: Table) -> None:
        size, widths = _table_geometry(table, self.usable_pt)
        gap_pt = 2 * _MONO_EM * size
        char_pt = _MONO_EM * size
        line_pt = size * 1.3
        numeric = [
            bool(table.rows)
            and all(_NUMBER.match(row[c].strip()) or not row[c].strip() for row in table.rows)
            for c in range(len(table.header))
        ]
        lefts = []
        x = _MARGIN_PT
        for w in widths:
            lefts.append(x)
            x += w * char_pt + gap_pt
        right_edge = x - gap_pt

        def row_lines(cells: tuple[str, ...]) -> list[list[str]]:
            return [
                textwrap.wrap(cell, w, break_long_words=True, break_on_hyphens=False) or [""]
                for cell, w in zip(cells, widths, strict=True)
            ]

        def draw_row(cells: tuple[str, ...], weight: str) -> None:
            wrapped = row_lines(cells)
            for k in range(max(len(c) for c in wrapped)):
                for column, lines in enumerate(wrapped):
                    if k < len(lines) and lines[k]:
                        right = numeric[column] and weight == "normal"
                        x_pt = lefts[column] + (widths[column] * char_pt if right else 0.0)
                        self._emit(
                            _Text(
                                self.y,
                                x_pt,
                                lines[k],
                                size,
                                weight,
                                "monospace",
                                align="right" if right else "left",
                            )
                        )
                self.y += line_pt

        def draw_header(continued: bool) -> None:
            if table.caption or continued:
                caption = table.caption + (" (continued)" if continued else "")
                self._prose(caption.strip(), size=9, weight="bold")
            self._emit(_Rule(self.y, _MARGIN_PT, right_edge, 0.8))
            self.y += 2
            draw_row(table.header, "bold")
            self._emit(_Rule(self.y, _MARGIN_PT, right_edge, 0.5))
            self.y += 2

        header_height = max(len(c) for c in row_lines(table.header)) * line_pt + 24
        first_row = max(len(c) for c in row_lines(table.rows[0])) * line_pt if table.rows else 0
        self._room(header_height + first_row)
        draw_header(continued=False)
        for row in table.rows:
            height = max(len(c) for c in row_lines(row)) * line_pt
            if self.y + height > self.bottom_pt:
                self._new_page()
                draw_header(continued=True)
            draw_row(row, "normal")
        self._emit(_Rule(self.y, _MARGIN_PT, right_edge, 0.8))
        self.y += 10


def _text_width_pt(text: str, size: float, weight: str) -> float:
    """Advance width of ``text`` in DejaVu Sans (matplotlib's default) at ``size`` points."""
    from matplotlib.font_manager import FontProperties, findfont, get_font

    font = get_font(findfont(FontProperties(family="sans-serif", weight=weight)))
    font.set_size(size, 72.0)
    font.set_text(text, 0.0)
    return float(font.get_width_height()[0]) / 64.0


def _wrap_measured(text: str, size: float, weight: str, width_pt: float) -> list[str]:
    """Greedy word wrap by measured width (2% slack for kerning); long words are split."""
    limit = 0.98 * width_pt
    lines: list[str] = []
    current = ""
    for word in text.split():
        candidate = f"{current} {word}" if current else word
        if _text_width_pt(candidate, size, weight) <= limit:
            current = candidate
            continue
        if current:
            lines.append(current)
        current = word
        while _text_width_pt(current, size, weight) > limit and len(current) > 1:
            cut = len(current)
            while cut > 1 and _text_width_pt(current[:cut], size, weight) > limit:
                cut = max(1, int(cut * 0.9))
            lines.append(current[:cut])
            current = current[cut:]
    lines.append(current)
    return lines


def _table_geometry(table: Table, usable_pt: float) -> tuple[float, list[int]]:
    """Font size and column widths [characters] so the table fits the page width.

    The natural widths are tried at each size of :data:`_TABLE_SIZES_PT`; if even the smallest
    is too narrow, the widest columns are narrowed (their cells wrap) until the table fits.
    """
    columns = list(zip(table.header, *table.rows, strict=True))
    natural = [max(len(c) for c in col) for col in columns]

    def capacity(size: float) -> int:
        gaps = 2 * (len(columns) - 1)
        return int(usable_pt / (_MONO_EM * size)) - gaps

    for size in _TABLE_SIZES_PT:
        if sum(natural) <= capacity(size):
            return size, natural
    size = _TABLE_SIZES_PT[-1]
    widths = list(natural)
    room = max(capacity(size), _MIN_COLUMN_CHARS * len(widths))
    while sum(widths) > room:
        widest = max(range(len(widths)), key=lambda c: widths[c])
        if widths[widest] <= _MIN_COLUMN_CHARS:
            break
        widths[widest] -= 1
    return size, widths


class _ReferenceFinder(html.parser.HTMLParser):
    """Collects every attribute and CSS reference that could make a browser fetch something."""

    FETCHING = ("src", "href", "srcset", "data", "poster", "action", "formaction", "background")

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.references: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self._in_style = tag == "style"
        for name, value in attrs:
            if value is None:
                continue
            local = name.split(":")[-1]  # xlink:href
            if local in self.FETCHING and not value.startswith(("#", "data:")):
                self.references.append(f"<{tag} {name}={value!r}>")
            if local == "style":
                self.references += _css_references(value)

    def handle_endtag(self, tag: str) -> None:
        if tag == "style":
            self._in_style = False

    def handle_data(self, data: str) -> None:
        if self._in_style:
            self.references += _css_references(data)


def _css_references(css: str) -> list[str]:
    found = re.findall(r"@import[^;]*", css)
    for target in re.findall(r"url\(\s*['\"]?([^'\")]*)", css):
        if not target.startswith(("#", "data:")):
            found.append(f"url({target})")
    return found


def network_references(html_text: str) -> list[str]:
    """Everything in an HTML page that would load a resource (empty for a self-contained page).

    Reports ``src``/``href``-like attributes that are neither in-page anchors (``#id``) nor
    embedded ``data:`` URIs, and CSS ``@import`` and ``url(...)`` that are not in-page or
    embedded, in ``<style>`` and ``style=``.
    """
    finder = _ReferenceFinder()
    finder.feed(html_text)
    finder.close()
    return finder.references


def iter_tables(report: Report) -> Iterator[Table]:
    """The tables of ``report`` in order."""
    return (b for b in report.blocks if isinstance(b, Table))
