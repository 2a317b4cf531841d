"""Writing results: JSON with non-finite numbers as null (the one place mmopt writes JSON
reports; Parquet tables are written by the trace and the sweep store), and text made fit
for the Markdown reports' table cells."""

from __future__ import annotations

import json
import math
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

    path.write_text(json.dumps(clean(data), indent=2) + "\n", encoding="utf-8")


def cell(text: object) -> str:
    """``text`` fit for a Markdown table cell: a ``|`` escaped, a line break a space."""
    return str(text).replace("|", "\\|").replace("\n", " ")
