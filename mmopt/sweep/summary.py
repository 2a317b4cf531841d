"""A sweep's summary: counts, the spread of each metric, and the plane of its first two axes.

``summary.md`` sits beside the results with its figures: over the plane of the first two
numeric axes (say gamma x V_max), the completion time (worst: the largest over the other
axes), the eq. (14) margin and the least obstacle clearance (worst: the smallest), as
tables and heatmaps; with one numeric axis, the same against it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mmopt.htmlpage import write_page
from mmopt.io import save_figure, write_text
from mmopt.render import render
from mmopt.sweep.spec import Sweep

#: The summary's metrics and which way is worse for each.
WORST: dict[str, str] = {
    "t_final": "max",
    "bound14_margin": "min",
    "min_obstacle_clearance": "min",
    "longest_stall": "max",
}
SPREAD = (
    "t_final",
    "max_tracking_error",
    "mean_tracking_error",
    "bound14_margin",
    "bound15_margin",
    "min_obstacle_clearance",
    "thm21_margin",
    "stall_time",
    "longest_stall",
)


def numeric_axes(sweep: Sweep, frame: pd.DataFrame) -> list[str]:
    """The result columns of the sweep's axes that hold numbers and change along them
    (a point's coordinates that move; an axis of one value fixes a field)."""
    cols = [c for a in sweep.axes for c in a.varying()]
    return [c for c in cols if c in frame and pd.api.types.is_numeric_dtype(frame[c])]


def plane_tables(frame: pd.DataFrame, x: str, y: str) -> dict[str, pd.DataFrame]:
    """Pivot tables over the (x, y) plane of the metrics in :data:`WORST`, worst case over
    the other axes; cases that failed or did not complete are left out of each."""
    ok = frame[frame["status"] == "ok"]
    out = {}
    for col, worst in WORST.items():
        if col in ok and ok[col].notna().any():
            data = ok if col != "t_final" else ok[ok["completed"].astype(bool)]
            out[f"{col} ({worst})"] = data.pivot_table(
                index=y, columns=x, values=col, aggfunc=worst
            )
    return out


def _markdown(table: pd.DataFrame, digits: int = 4) -> str:
    def fmt(v: object) -> str:
        if isinstance(v, float | np.floating):
            return "" if not np.isfinite(v) else f"{v:.{digits}g}"
        return str(v)

    cols = [fmt(c) for c in table.columns]
    head = "| " + " | ".join([str(table.index.name or ""), *cols]) + " |"
    rule = "|" + "---|" * (len(cols) + 1)

    body = [
        "| " + " | ".join([fmt(i), *(fmt(v) for v in row)]) + " |"
        for i, row in zip(table.index, table.to_numpy(), strict=True)
    ]
    return "\n".join([head, rule, *body])


@dataclass(frozen=True)
class SweepSummary:
    """What a finished sweep's table says, computed once (:func:`summarise`) and drawn by
    :func:`write_summary`.

    Attributes:
        name, description, base, engine, controller: The sweep's own.
        cases, ran, completed: How many cases there were, ran, completed the path.
        axes: Each axis: its field, how many values, the first and the last.
        spread: Min, median and max of each metric over the cases that ran (a table).
        plane_axes: The (x, y) columns of the plane, or None.
        planes: The metrics over that plane, worst case over the other axes (tables).
        line_axis: The one numeric axis, where there is just one, or None.
        failed: The failed cases' numbers and errors.
    """

    name: str
    description: str
    base: str
    engine: str
    controller: str
    cases: int
    ran: int
    completed: int
    axes: tuple[tuple[str, int, Any, Any], ...]
    spread: pd.DataFrame | None
    plane_axes: tuple[str, str] | None
    planes: dict[str, pd.DataFrame]
    line_axis: str | None
    failed: tuple[tuple[Any, str], ...]

    def to_dict(self) -> dict[str, Any]:
        """The summary's figures (the tables as nested dicts)."""
        return {
            "name": self.name,
            "cases": self.cases,
            "ran": self.ran,
            "completed": self.completed,
            "axes": [list(a) for a in self.axes],
            "spread": None if self.spread is None else self.spread.to_dict(),
            "plane_axes": self.plane_axes,
            "planes": {k: v.to_dict() for k, v in self.planes.items()},
            "failed": [list(f) for f in self.failed],
        }


def summarise(sweep: Sweep, frame: pd.DataFrame) -> SweepSummary:
    """The summary of a sweep's table (:class:`SweepSummary`)."""
    ok = frame[frame["status"] == "ok"]
    spread_cols = [c for c in SPREAD if c in ok and ok[c].notna().any()]
    spread = None
    if spread_cols:
        spread = ok[spread_cols].astype(float).describe().loc[["min", "50%", "max"]].T
        spread.index.name = "metric"
    axes = numeric_axes(sweep, frame)
    plane_axes = (axes[1], axes[0]) if len(axes) >= 2 and len(ok) else None
    planes = plane_tables(frame, *plane_axes) if plane_axes else {}
    failed = frame[frame["status"] != "ok"]
    return SweepSummary(
        name=sweep.name,
        description=sweep.description.strip(),
        base=Path(sweep.base_source).name,
        engine=sweep.engine,
        controller=sweep.controller,
        cases=len(frame),
        ran=len(ok),
        completed=int(ok["completed"].astype(bool).sum()) if "completed" in ok else 0,
        axes=tuple((a.field, len(a.values), a.values[0], a.values[-1]) for a in sweep.axes),
        spread=spread,
        plane_axes=plane_axes,
        planes=planes,
        line_axis=axes[0] if len(axes) == 1 and len(ok) else None,
        failed=tuple(zip(failed["case"], failed["error"].astype(str), strict=True)),
    )


def write_summary(sweep: Sweep, frame: pd.DataFrame, out: Path) -> Path:
    """Write ``summary.md`` and its page (``templates/sweep_summary.md.j2``), and its figures
    (``plane.png`` or ``line.png``, and ``lines.png`` over an axis of decades), for a
    finished sweep."""
    s = summarise(sweep, frame)
    figure, lines = _figures(s, frame, out)
    md = render("sweep_summary.md.j2", s=s, table=_markdown, figure=figure, lines=lines)
    path = out / "summary.md"
    write_text(path, md)
    write_page(out / "summary.html", f"mmopt sweep: {s.name}", md)
    return path


def _figures(s: SweepSummary, frame: pd.DataFrame, out: Path) -> tuple[Path | None, bool]:
    """The summary's figures written: the plane's (or the one axis's line), if any, and
    whether the metrics against an axis of decades were drawn (``lines.png``)."""
    import matplotlib.pyplot as plt  # no backend chosen here: a notebook keeps its own

    from mmopt.plots import fig_sweep_line, fig_sweep_lines, fig_sweep_plane

    ok = frame[frame["status"] == "ok"]
    metrics = {c: w for c, w in WORST.items() if c in ok and ok[c].notna().any()}
    if s.plane_axes is not None and s.planes:
        x, y = s.plane_axes
        fig = fig_sweep_plane(s.planes, x, y, f"{s.name}: worst case over the other axes")
        figure = out / "plane.png"
        save_figure(fig, figure, 110)
        plt.close(fig)
        for a, b in ((x, y), (y, x)):
            values = frame[a].dropna().astype(float)
            if len(values) and values.min() > 0 and values.max() / values.min() >= 100:
                # an axis over decades: each metric against it, a line per value of b
                fig = fig_sweep_lines(ok, a, b, metrics, f"{s.name}: against {a}")
                save_figure(fig, out / "lines.png", 110)
                plt.close(fig)
                return figure, True
        return figure, False
    if s.plane_axes is None and s.line_axis is not None:
        fig = fig_sweep_line(ok, s.line_axis, metrics, s.name)
        figure = out / "line.png"
        save_figure(fig, figure, 110)
        plt.close(fig)
        return figure, False
    return None, False
