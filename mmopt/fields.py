"""Dotted field paths into a problem file's data: the one way mmopt names what to change.

A field path names one key of a problem file (:mod:`mmopt.problem`): ``"gains.v_max"``,
``"sim.t_max"``, ``"start.base"``, ``"obstacles[0].at"``. Sweep axes (``[[axes]] field``),
the verifier's ``[verify] ranges`` and ``mmopt replay --set FIELD=VALUE`` all set fields
with :func:`set_field`, and :meth:`mmopt.problem.Problem.with_fields` builds a changed
problem through it, so each is validated exactly as the file itself would be::

    problem = load_problem("problems/paper_experiment.toml")
    faster = problem.with_fields({"gains.v_max": 0.25, "obstacles[0].at": [1.0, -0.2]})
"""

from __future__ import annotations

import re
from typing import Any

from mmopt.errors import ProblemFileError

#: One part of a field path: a key, optionally indexed (``obstacles[0]``).
PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(\[(\d+)\])?")  # matched whole: fullmatch

#: What a field path looks like, in words (error messages).
SHAPE = "names like gains.v_max or obstacles[0].at"


def set_field(
    data: dict[str, Any], field: str, value: Any, file: str = "<problem>", where: str = "field"
) -> None:
    """Set ``field`` of problem-file ``data`` to ``value``, in place.

    A missing table on the way is created (``sim.t_max`` on a file without ``[sim]``); an
    index must name an existing entry of the file's array (``obstacles[2]`` needs three
    obstacles). The value itself is checked when the data is parsed.

    Args:
        data: A problem file's data, as :func:`mmopt.problem.read_toml` returns it.
        field: The field path.
        value: The new value (TOML-shaped: a number, string, boolean or list).
        file: The file the field comes from, for errors.
        where: The key of that file the field path was given in, for errors (e.g.
            ``"axes[1].field"``).

    Raises:
        ProblemFileError: if the path is malformed or does not lead to a key of ``data``.
    """
    parts = field.split(".") if isinstance(field, str) else [None]
    node: Any = data
    for depth, part in enumerate(parts):
        m = PART.fullmatch(part) if isinstance(part, str) else None
        if m is None:
            raise ProblemFileError(file, where, field, SHAPE)
        key, index = m.group(1), m.group(3)
        last = depth == len(parts) - 1
        if index is not None:
            items = node.get(key) if isinstance(node, dict) else None
            if not isinstance(items, list) or int(index) >= len(items):
                n = len(items) if isinstance(items, list) else 0
                raise ProblemFileError(
                    file, where, field, f"an index below {n}, the number of {key} in the problem"
                )
            if last:
                items[int(index)] = value
            node = items[int(index)]
        elif last:
            if not isinstance(node, dict):
                raise ProblemFileError(file, where, field, f"{parts[depth - 1]} to be a table")
            node[key] = value
        else:
            if not isinstance(node, dict):
                raise ProblemFileError(file, where, field, f"{parts[depth - 1]} to be a table")
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                raise ProblemFileError(file, where, field, f"{key} to be a table")
