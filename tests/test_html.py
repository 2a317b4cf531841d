"""The reports' HTML pages: their Markdown rendered, figures embedded, paths linked."""

import base64

from mmopt.htmlpage import render_page, write_page
from mmopt.io import cell
from mmopt.reproduce import _linked

PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg=="
)


def test_a_report_page_has_its_tables_rendered_and_its_figures_embedded(tmp_path):
    figure = tmp_path / "fig.png"
    figure.write_bytes(PNG)
    md = (
        "# Report\n\n| a | why |\n|---|---|\n"
        f"| 1 | {cell('escape on | outside the set')} |\n\n"
        "**holds**; replay: `mmopt replay p.toml --s 1`\n"
    )
    page = render_page("t", md, [("a figure", figure)])
    assert "<table>" in page and "<strong>holds</strong>" in page
    assert "|---|" not in page and "**" not in page
    assert page.count("<td>") == 2  # the escaped | stays inside its cell
    assert "data:image/png;base64," + base64.b64encode(PNG).decode() in page
    assert "<code>mmopt replay p.toml --s 1</code>" in page  # copyable by a click
    assert write_page(tmp_path / "p.html", "t", md).read_text(encoding="utf-8") == render_page(
        "t", md
    )


def test_the_results_index_links_what_exists_to_its_html_twin(tmp_path):
    (tmp_path / "paper" / "verify").mkdir(parents=True)
    (tmp_path / "paper" / "verify" / "verification.md").write_text("x")
    (tmp_path / "paper" / "verify" / "verification.html").write_text("x")
    (tmp_path / "paper" / "reactive").mkdir()
    text = _linked(
        "`paper/verify/verification.md`, `paper/reactive/`, `gone/x.md`, `name`", tmp_path
    )
    assert "[`paper/verify/verification.md`](paper/verify/verification.html)" in text
    assert "[`paper/reactive/`](paper/reactive)" in text
    assert "`gone/x.md`," in text and text.endswith("`name`")
