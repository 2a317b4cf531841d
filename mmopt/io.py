"""Writing results: every file whole or not at all (:func:`written`: text, JSON, the
figures, the traces' and the sweeps' Parquet), JSON with non-finite numbers as null (the one
place mmopt writes JSON reports), and text made fit for the Markdown reports' table cells."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def written(path: Path) -> Iterator[Path]:
    """A hidden file beside ``path`` to write into (its suffix kept, so that a writer that
    goes by it, matplotlib's, still does), renamed over ``path`` once the block ends
    without an error; on an error it is removed and ``path`` stays as it was, never cut
    short (the error raised as it is). A reader of the folder skips hidden files."""
    path = Path(path)
    part = path.with_name(f".{path.stem}.part{path.suffix}")
    try:
        yield part
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)


def save_figure(fig: Any, path: Path, dpi: int) -> None:
    """Save the matplotlib figure ``fig`` as ``path`` (a PNG) at ``dpi``, whole or not at
    all (:func:`written`)."""
    with written(path) as part:
        fig.savefig(part, dpi=dpi)


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON; non-finite floats become null."""

    def clean(x: Any) -> Any:
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x

    write_text(path, json.dumps(clean(data), indent=2) + "\n")


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all (:func:`written`: a write that
    fails, the disk full, leaves ``path`` as it was). The OSError is raised as it is."""
    with written(path) as part:
        part.write_text(text, encoding="utf-8")


def cell(text: object) -> str:
    """``text`` fit for a Markdown table cell: a ``|`` escaped, a line break a space."""
    return str(text).replace("|", "\\|").replace("\n", " ")
