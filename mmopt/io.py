"""Writing results: text files whole or not at all, JSON with non-finite numbers as null
(the one place mmopt writes JSON reports; Parquet tables are written by the trace and the
sweep store), and text made fit for the Markdown reports' table cells."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any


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
    """Write ``text`` (UTF-8) to ``path`` whole or not at all: into a hidden file beside it,
    renamed over ``path`` once written (a write that fails, the disk full, leaves ``path``
    as it was, never cut short). The OSError of a failed write is raised as it is."""
    part = path.with_name(f".{path.name}.part")
    try:
        part.write_text(text, encoding="utf-8")
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)


def cell(text: object) -> str:
    """``text`` fit for a Markdown table cell: a ``|`` escaped, a line break a space."""
    return str(text).replace("|", "\\|").replace("\n", " ")
