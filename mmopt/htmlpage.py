"""A report's HTML page: its Markdown rendered (tables included, markdown-it-py), its
figures inline, and every code span or block copyable with one click.

The reports are written as Markdown first (``verification.md``, ...); the HTML page is that
same text rendered, not a second report, so the two never disagree.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from pathlib import Path

import markupsafe
from markdown_it import MarkdownIt

from mmopt.io import write_text
from mmopt.render import render


def render_page(title: str, markdown: str, figures: Sequence[tuple[str, str | Path]] = ()) -> str:
    """The HTML page of a report: ``markdown`` rendered (CommonMark with tables; images
    it links stay links, relative to the page), under the ``figures`` (each ``(caption,
    PNG)``, the PNG as base64 or a file, embedded), titled ``title``."""
    body = MarkdownIt("commonmark", {"html": False}).enable("table").render(markdown)
    shown = [(caption, png if isinstance(png, str) else _base64(png)) for caption, png in figures]
    return render("page.html.j2", title=title, body=markupsafe.Markup(body), figures=shown)


def write_page(
    path: Path, title: str, markdown: str, figures: Sequence[tuple[str, str | Path]] = ()
) -> Path:
    """Write :func:`render_page` to ``path``; returns it."""
    write_text(path, render_page(title, markdown, figures))
    return path


def _base64(path: Path) -> str:
    return base64.b64encode(Path(path).read_bytes()).decode()
