"""A report's HTML page: its Markdown rendered (tables included, markdown-it-py), its
figures inline, and every code span or block copyable with one click.

The reports are written as Markdown first (``verification.md``, ...); the HTML page is that
same text rendered, not a second report, so the two never disagree.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from pathlib import Path

import jinja2
from markdown_it import MarkdownIt

from mmopt.io import write_text

_TEMPLATE = jinja2.Template(
    """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{{ title }}</title>
<style>
body { font-family: system-ui, sans-serif; max-width: 72em; margin: 2em auto; padding: 0 1em;
       line-height: 1.45; color: #1a1a1a; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; vertical-align: top; text-align: left; }
th { background: #f2f2f2; }
code { background: #f5f5f5; padding: 0.05em 0.3em; border-radius: 3px; font-size: 0.92em; }
pre code { display: block; padding: 0.6em; overflow-x: auto; }
.copy { cursor: pointer; border-bottom: 1px dotted #888; }
.copied { background: #d8f5d8; }
figure { margin: 1.5em 0; }
figure img { max-width: 100%; }
figcaption { color: #555; font-size: 0.9em; }
</style></head>
<body>
{% for fig in figures %}<figure><img alt="{{ fig[0] }}" src="data:image/png;base64,{{ fig[1] }}">
<figcaption>{{ fig[0] }}</figcaption></figure>
{% endfor %}{{ body }}
<script>
// Click a command (a code span) to copy it.
for (const el of document.querySelectorAll("code")) {
  el.classList.add("copy");
  el.title = "click to copy";
  el.addEventListener("click", () => {
    navigator.clipboard?.writeText(el.innerText);
    el.classList.add("copied");
    setTimeout(() => el.classList.remove("copied"), 800);
  });
}
// Once loaded, the page says how many of its figures loaded (what a browser test reads).
window.addEventListener("load", () => {
  const imgs = [...document.images];
  const loaded = imgs.filter((im) => im.complete && im.naturalWidth > 0).length;
  document.body.dataset.figures = `${loaded}/${imgs.length}`;
});
</script>
</body></html>
"""
)


def render_page(title: str, markdown: str, figures: Sequence[tuple[str, str | Path]] = ()) -> str:
    """The HTML page of a report: ``markdown`` rendered (CommonMark with tables; images
    it links stay links, relative to the page), under the ``figures`` (each ``(caption,
    PNG)``, the PNG as base64 or a file, embedded), titled ``title``."""
    body = MarkdownIt("commonmark", {"html": False}).enable("table").render(markdown)
    shown = [(caption, png if isinstance(png, str) else _base64(png)) for caption, png in figures]
    return _TEMPLATE.render(title=title, body=jinja2.filters.Markup(body), figures=shown)


def write_page(
    path: Path, title: str, markdown: str, figures: Sequence[tuple[str, str | Path]] = ()
) -> Path:
    """Write :func:`render_page` to ``path``; returns it."""
    write_text(path, render_page(title, markdown, figures))
    return path


def _base64(path: Path) -> str:
    return base64.b64encode(Path(path).read_bytes()).decode()
