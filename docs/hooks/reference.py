"""The docs' generated pages: the problem-file reference from the code's own settings
classes (:data:`mmopt.problem.SETTINGS_SECTIONS`, each field's default and the class
docstring's ``Attributes:`` entry), written where ``<!-- problem-file-reference -->``
stands."""

from __future__ import annotations

import dataclasses
import inspect
import re

MARK = "<!-- problem-file-reference -->"
#: A table cell's pipe, escaped.
PIPE = "\\|"


def _attributes(cls: type) -> dict[str, str]:
    """The ``Attributes:`` entries of ``cls``'s docstring, by name (several names sharing
    one entry, ``a, b: ...``, each get it)."""
    doc = inspect.getdoc(cls) or ""
    if "Attributes:" not in doc:
        return {}
    block = doc.split("Attributes:", 1)[1]
    out: dict[str, str] = {}
    names: list[str] = []
    for line in block.splitlines():
        if line and not line.startswith(" "):
            break  # the next section
        if m := re.match(r"^    (\w[\w, ]*):\s*(.*)$", line):
            names = [n.strip() for n in m.group(1).split(",")]
            for n in names:
                out[n] = m.group(2)
        elif line.strip():
            for n in names:
                out[n] += " " + line.strip()
    return out


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return f"`{f.default!r}`"
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return f"`{f.default_factory()!r}`"  # type: ignore[misc]
    return "required"


def reference() -> str:
    """The reference's Markdown: a table a section."""
    from mmopt.problem import SETTINGS_SECTIONS

    parts = []
    for section, cls in SETTINGS_SECTIONS.items():
        doc = inspect.getdoc(cls) or ""
        attributes = _attributes(cls)
        parts += [f"## `[{section}]`", "", doc.split("\n\n", 1)[0], ""]
        parts += ["| key | default | meaning |", "|---|---|---|"]
        for f in dataclasses.fields(cls):
            if f.name.startswith("_"):
                continue
            meaning = attributes.get(f.name, "").replace("|", PIPE)
            default = _default(f).replace("|", PIPE)
            parts.append(f"| `{f.name}` | {default} | {meaning} |")
        parts.append("")
    return "\n".join(parts)


def on_page_markdown(markdown: str, **_: object) -> str:
    """mkdocs' hook: the reference where its mark stands."""
    return markdown.replace(MARK, reference()) if MARK in markdown else markdown
