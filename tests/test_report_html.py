"""The HTML report says what the Markdown report says: every cell's text, bold best values, inline code."""

from html.parser import HTMLParser

from granp.experiments.report import render_html, render_markdown


class _Page(HTMLParser):
    """Cells with their bold runs between **, paragraphs' text, and the tags seen."""

    def __init__(self):
        super().__init__()
        self.cells, self.paragraphs, self.tags, self._text = [], [], [], None

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        if tag in ("td", "th", "p"):
            self._text = ""
        elif tag == "b":
            self._text += "**"

    def handle_endtag(self, tag):
        if tag == "b":
            self._text += "**"
        elif tag in ("td", "th"):
            self.cells.append(self._text)
        elif tag == "p":
            self.paragraphs.append(self._text)

    def handle_data(self, data):
        if self._text is not None:
            self._text += data


def test_html_cells_and_paragraphs_match_the_markdown(tmp_path):
    header = ["Metric", "Time", "cv", "granp"]
    rows = [["RMSE (m)", "1 s", "**0.49**", "**0.49**"], ["", "5 s", "4.85 ± 0.10", "**4.12 ± 0.31**"],
            ["NLL (nats, m)", "5 s", "—", "**5.38**"], ["Inference (ms per 1000 samples)", "", "0.8", "<1 & >0"]]  # fmt: skip
    blocks = [("h1", "granp report: run"), ("p", "Data `/tmp/x` (SHA-256 ab12); **mean** over seeds:"),
              ("table", header, rows)]  # fmt: skip
    page = _Page()
    page.feed(render_html(blocks, "t"))
    assert page.cells == header + [c for r in rows for c in r]
    assert page.paragraphs == ["Data /tmp/x (SHA-256 ab12); **mean** over seeds:"]
    assert page.tags.count("code") == 1 and page.tags.count("b") == 5
    md = render_markdown(blocks, tmp_path)
    assert "| RMSE (m) | 1 s | **0.49** | **0.49** |" in md and "Data `/tmp/x`" in md
