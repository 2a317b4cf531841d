"""The reports' renderer: each report is a Jinja2 template (``mmopt/templates``) fed the
typed result its pipeline returns; the Markdown is rendered first, the HTML page is that
Markdown on a page (:mod:`mmopt.htmlpage`), so the two never disagree.

The templates' filters are the reports' number forms (:func:`fmt`, and :func:`spec`,
Python's format specifications) and :func:`~mmopt.io.cell` for text in a table cell.
"""

from __future__ import annotations

import functools
from typing import Any

import jinja2

from mmopt.io import cell


def fmt(v: Any, none: str = "None") -> str:
    """A value as the reports' tables show it: a float to 4 significant digits, None as
    ``none``, the rest as it prints."""
    if v is None:
        return none
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def spec(v: Any, format_spec: str) -> str:
    """``v`` in Python's format ``format_spec`` (``{{ x | spec(".3g") }}`` is f"{x:.3g}")."""
    return format(v, format_spec)


@functools.cache
def environment() -> jinja2.Environment:
    """The templates' environment: Markdown as it is written (no escaping, every newline
    kept, a block tag's own line dropped), HTML escaped (``*.html.j2``), a missing name an
    error."""
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("mmopt", "templates"),
        autoescape=jinja2.select_autoescape(["html.j2"]),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters |= {"fmt": fmt, "spec": spec, "cell": cell}
    return env


def render(template: str, **context: Any) -> str:
    """The template ``template`` (a name in ``mmopt/templates``) rendered with ``context``."""
    return environment().get_template(template).render(**context)
