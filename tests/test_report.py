"""The report document: self-contained HTML and deterministic PDF."""

from html.parser import HTMLParser

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mrba_tune.report import Report  # noqa: E402


def _sample_report() -> Report:
    report = Report("Sample")
    report.heading("Data")
    report.paragraph("Two numbers.")
    report.table(["name", "value"], [["a", "1.00"], ["b", "2.00"]], caption="Table 1")
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    ax.set_xlabel("Time [s]")
    report.figure(fig, caption="A line")
    plt.close(fig)
    return report


class _ResourceFinder(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.external: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if name in ("src", "href") and value and not value.startswith("#"):
                self.external.append(value)


def test_html_is_self_contained_and_has_contents() -> None:
    text = _sample_report().to_html()
    finder = _ResourceFinder()
    finder.feed(text)
    assert finder.external == []
    assert '<a href="#data">Data</a>' in text
    assert "<svg" in text and "<caption>Table 1</caption>" in text


def test_same_report_gives_identical_bytes() -> None:
    first, second = _sample_report(), _sample_report()
    assert first.to_html() == second.to_html()
    pdf = first.to_pdf()
    assert pdf.startswith(b"%PDF") and pdf == second.to_pdf()
