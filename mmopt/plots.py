"""Figures of a run, after the paper's Fig. 5-7 (the only module that imports matplotlib).

Every run figure takes a :class:`~mmopt.sim.Trace` and its :class:`~mmopt.problem.Problem`
and returns a matplotlib Figure; :func:`save_run_figures` writes them as PNGs. The sweep
figures take result tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from mmopt.geometry import rho, spherical_distance
from mmopt.io import save_figure
from mmopt.obstacles import PointObstacle
from mmopt.problem import Problem
from mmopt.robot.model import BASE_RADIUS
from mmopt.robot.puma560 import Puma560
from mmopt.sim.metrics import error_spectrum
from mmopt.sim.trace import Trace
from mmopt.timeopt import TimeOptimal


def _draw_obstacles(ax, problem: Problem) -> None:
    """The obstacles, point obstacles with their R_L and R_U circles, each kind named once
    in the legend."""
    named: set[str] = set()

    def label(text: str) -> str:
        if text in named:
            return "_nolegend_"
        named.add(text)
        return text

    f = problem.field
    for ob in problem.obstacles:
        pts = ob.outline()
        if isinstance(ob, PointObstacle):
            ax.plot(*pts[0], "kx", label=label("point obstacle"))
            for r, style, name in ((f.r_l, "-", "R_L"), (f.r_u, "--", "R_U")):
                ax.add_patch(
                    plt.Circle(
                        pts[0], r, fill=False, ls=style, color="0.3", label=label(f"{name} {r:g} m")
                    )
                )
        else:
            ax.plot(pts[:, 0], pts[:, 1], "k-", lw=2.5, label=label("wall"))


def fig_paths(trace: Trace, problem: Problem, links: int = 40) -> Figure:
    """Fig. 5: gripper curve, actual gripper, base path, obstacle circles, concurrent links."""
    fig, ax = plt.subplots(figsize=(9, 4.8))
    s = np.linspace(0.0, problem.path.s_end, 800)
    curve = problem.path.position(s)
    g, b = trace.xyz("g"), trace.xyz("b")
    idx = np.linspace(0, len(trace) - 1, links).astype(int)
    for n, i in enumerate(idx):
        link = f"base to gripper, {links} instants" if n == 0 else "_nolegend_"
        ax.plot([g[i, 0], b[i, 0]], [g[i, 1], b[i, 1]], color="0.75", lw=0.6, label=link)
    ax.plot(
        curve[:, 0], curve[:, 1], color="C0", lw=2.5, alpha=0.35, label="gripper curve $r_{dg}(s)$"
    )
    ax.plot(g[:, 0], g[:, 1], color="C0", lw=0.8, label="gripper $r_g$")
    ax.plot(b[:, 0], b[:, 1], color="C3", lw=1.2, label="base $r_b$")
    ax.plot(*b[0, :2], "o", color="C3", ms=4, label="base start")
    _draw_obstacles(ax, problem)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Paths of the gripper and the base, seen from above (cf. the paper's Fig. 5)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def fig_distance(trace: Trace, problem: Problem) -> Figure:
    """Fig. 6: distance from base to desired gripper against x, the bands drawn."""
    dg, b = trace.xyz("dg"), trace.xyz("b")
    r_dgb = dg - np.c_[b, np.zeros(len(b))]
    fig, ax = plt.subplots(figsize=(9, 3.6))
    bands = problem.bands
    ax.axhspan(bands.r_lg, bands.r_ug, color="C2", alpha=0.15, label="dead zone (R_LG, R_UG)")
    for name in ("r_min", "r_la", "r_lg", "r_ug", "r_ua", "r_max"):
        ax.axhline(getattr(bands, name), color="0.5", lw=0.6, ls=":")
        ax.text(
            1.005,
            getattr(bands, name),
            name.upper(),
            transform=ax.get_yaxis_transform(),
            va="center",
            fontsize=7,
        )
    # d drawn wide and light, rho thin and dark over it: where they coincide both show
    ax.plot(dg[:, 0], spherical_distance(r_dgb), color="C0", lw=2.5, alpha=0.45, label="d [m]")
    ax.plot(dg[:, 0], rho(r_dgb), color="C1", lw=0.8, ls="--", label="rho [m]")
    ax.set_xlabel("x of the desired gripper [m]")
    ax.set_ylabel("distance, desired gripper to base [m]")
    ax.set_title("Distance of the desired gripper from the base, and the bands (cf. Fig. 6)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.08, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    return fig


def fig_error(trace: Trace, problem: Problem) -> Figure:
    """Fig. 7: the tracking error against x of the desired gripper."""
    fig, ax = plt.subplots(figsize=(9, 3.2))
    x = trace.col("dg_x")
    # The error seen through the odometry is a sawtooth at the odometry's rate (it jumps at
    # each sample): drawn as its range over each odometry period, light, under the true error.
    hz = problem.rates.odometry_hz
    period = np.floor(trace.col("t") * hz + 1e-9).astype(int)
    seen = pd.DataFrame({"p": period, "x": x, "e": 100 * trace.col("err_seen")}).groupby("p")
    lo, hi, xm = seen["e"].min(), seen["e"].max(), seen["x"].mean()
    ax.fill_between(
        xm,
        lo,
        hi,
        color="C1",
        alpha=0.3,
        lw=0,
        zorder=1,
        label=f"|r_dgb - r_gb| seen through the odometry: its range in each 1/{hz:g} s [cm]",
    )
    ax.plot(
        x, 100 * trace.col("err"), lw=1.1, color="C0", zorder=3, label="|r_dg - r_g|, true [cm]"
    )
    ax.set_xlabel("x of the desired gripper [m]")
    ax.set_ylabel("tracking error [cm]")
    ax.set_title("Tracking error of the gripper (cf. Fig. 7)")
    top = float(np.nanmax([np.nanmax(hi), np.nanmax(100 * trace.col("err"))]))
    ax.set_ylim(0.0, 1.35 * top if top > 0 else 1.0)  # room for the legend above the curves
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def fig_spectrum(trace: Trace, problem: Problem) -> Figure:
    """The tracking error's power spectrum, the odometry rate marked."""
    f, p, peak = error_spectrum(trace)
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.semilogy(f[1:], p[1:], lw=0.8)
    ax.axvline(
        problem.rates.odometry_hz,
        color="C3",
        ls="--",
        lw=0.8,
        label=f"odometry {problem.rates.odometry_hz:g} Hz",
    )
    ax.plot([peak], [p[np.argmin(np.abs(f - peak))]], "o", color="C1", label=f"peak {peak:.2f} Hz")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("power [m$^2$/Hz]")
    ax.set_title("spectrum of the tracking error")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_spectrum_against_lag(runs: Sequence[Any], odometry_hz: float) -> Figure:
    """The error spectra of one problem at several base lags (each a
    :class:`~mmopt.experiment.SpectrumAtLag`), their peaks marked, and where the peak is
    against the lag."""
    fig, (ax, side) = plt.subplots(1, 2, figsize=(9.5, 3.4), gridspec_kw={"width_ratios": [2.2, 1]})
    for k, r in enumerate(runs):
        keep = r.f > 0
        ax.semilogy(r.f[keep], r.power[keep], lw=0.7, color=f"C{k}", label=f"lag {r.lag:g} s")
        i = int(np.argmin(np.abs(r.f - r.peak_hz)))
        ax.plot([r.f[i]], [r.power[i]], "o", ms=4, color=f"C{k}")
    ax.axvline(odometry_hz, color="k", ls="--", lw=0.7, label=f"odometry {odometry_hz:g} Hz")
    ax.set_xlim(0.0, 3.0 * odometry_hz)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("power [m$^2$/Hz]")
    ax.set_title("spectrum of the tracking error (dots: the peak above 1 Hz)", fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    side.plot([r.lag for r in runs], [r.peak_hz for r in runs], "o-", color="C3")
    side.set_xlabel("[sim] base_lag [s]")
    side.set_ylabel("peak frequency [Hz]")
    side.set_title("where the peak is", fontsize=9)
    fig.tight_layout()
    return fig


def fig_workspace(
    grid,
    bands,
    reach,
    title: str = "Puma 560 wrist-centre workspace, the paper's bands",
    dextrous: bool = True,
) -> Figure:
    """An arm's reachable (and dextrous) workspace about the shoulder, bands drawn.

    Args:
        grid: A :class:`mmopt.robot.workspace.WorkspaceGrid` (with orientations sampled,
            if ``dextrous``).
        bands: The distance bands to draw.
        reach: The arm's :class:`mmopt.robot.workspace.Reach`.
        title: What the figure shows (the height restriction's note is added).
        dextrous: Whether to draw the dextrous workspace beside the reachable one.
    """
    panels = [(grid.reachable, "reachable (fraction of azimuths)")]
    if dextrous:
        panels.append((grid.dextrous, "dextrous (fraction of orientations reachable)"))
    width = 10 if dextrous else 7
    fig, axes = plt.subplots(
        1, len(panels), figsize=(width, 4.6), sharey=True, layout="constrained", squeeze=False
    )
    axes = axes[0]
    extent = (grid.rho[0], grid.rho[-1], grid.z[0], grid.z[-1])
    t = np.linspace(-np.pi / 2, np.pi / 2, 200)
    for ax, (values, panel) in zip(axes, panels, strict=True):
        im = ax.imshow(
            values, origin="lower", extent=extent, aspect="equal", cmap="Greens", vmin=0, vmax=1
        )
        for name, style in (("r_min", "-"), ("r_la", "--"), ("r_lg", ":")):
            ax.axvline(getattr(bands, name), color="C0", ls=style, lw=1, label=f"{name} (rho)")
        for name, style in (("r_ug", ":"), ("r_ua", "--"), ("r_max", "-")):
            r = getattr(bands, name)
            ax.plot(r * np.cos(t), r * np.sin(t), color="C3", ls=style, lw=1, label=f"{name} (d)")
        ax.plot(reach.d_max * np.cos(t), reach.d_max * np.sin(t), color="k", lw=0.8, label="reach")
        for sign in (1, -1):
            ax.axhline(sign * bands.z_limit, color="0.4", lw=0.8, ls="-.")
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xlabel("rho from the shoulder's vertical axis [m]")
        ax.set_title(panel, fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8)
    axes[0].set_ylabel("z above the shoulder [m]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="outside right center")
    fig.suptitle(f"{title} and height restriction (-.)")
    return fig


FIGURES = {
    "fig5_paths": fig_paths,
    "fig6_distance": fig_distance,
    "fig7_error": fig_error,
    "error_spectrum": fig_spectrum,
}


def save_run_figures(trace: Trace, problem: Problem, out: Path, dpi: int = 110) -> list[Path]:
    """Write every figure of :data:`FIGURES` as ``out/<name>.png``; returns the paths."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, make in FIGURES.items():
        fig = make(trace, problem)
        files.append(out / f"{name}.png")
        save_figure(fig, files[-1], dpi)
        plt.close(fig)
    return files


def animate_run(
    trace: Trace,
    problem: Problem,
    target: Path,
    seconds_per_frame: float = 1.0,
    fps: int = 10,
    dpi: int = 72,
) -> Path:
    """An animation of a run seen from above, written as a GIF (Pillow).

    The XR4000 as a disc, the Puma 560's links projected on the floor (joint frame origins
    from the forward kinematics of the trace's joint columns; a straight line from the
    base to the gripper for an ideal arm), the base and gripper paths so far, the desired
    path and the obstacles with their R_L and R_U circles.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    t = trace.col("t")
    step = max(1, round(seconds_per_frame * float(trace.info["rates_hz"]["arm"])))
    frames = np.arange(0, len(trace), step)
    b, g = trace.xyz("b"), trace.xyz("g")
    joints = None
    if "q1" in trace.frame:
        q = trace.frame[[f"q{i}" for i in range(1, 7)]].to_numpy()[frames]
        joints = Puma560().fk_all(q)[..., :3, 3]  # (frames, 6, 3) in the arm's base frame
    fig, ax = plt.subplots(figsize=(8, 4.5))
    s = np.linspace(0.0, problem.path.s_end, 600)
    curve = problem.path.position(s)
    ax.plot(curve[:, 0], curve[:, 1], color="C0", alpha=0.3, lw=2)
    _draw_obstacles(ax, problem)
    pad = 0.5
    ax.set_xlim(
        min(b[:, 0].min(), curve[:, 0].min()) - pad, max(b[:, 0].max(), curve[:, 0].max()) + pad
    )
    ax.set_ylim(
        min(b[:, 1].min(), curve[:, 1].min()) - pad, max(b[:, 1].max(), curve[:, 1].max()) + pad
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    disc = plt.Circle((b[0, 0], b[0, 1]), BASE_RADIUS, color="C3", alpha=0.25)
    ax.add_patch(disc)
    (base_trail,) = ax.plot([], [], color="C3", lw=1)
    (grip_trail,) = ax.plot([], [], color="C0", lw=1)
    (arm,) = ax.plot([], [], "o-", color="k", lw=2, ms=3)
    label = ax.text(0.01, 0.97, "", transform=ax.transAxes, va="top")

    def draw(k: int):
        i = frames[k]
        disc.center = (b[i, 0], b[i, 1])
        base_trail.set_data(b[: i + 1, 0], b[: i + 1, 1])
        grip_trail.set_data(g[: i + 1, 0], g[: i + 1, 1])
        if joints is not None:
            pts = np.vstack([[0.0, 0.0], joints[k, :, :2]]) + b[i]
        else:
            pts = np.array([b[i], g[i, :2]])
        arm.set_data(pts[:, 0], pts[:, 1])
        label.set_text(f"{problem.name}   t = {t[i]:.0f} s")
        return disc, base_trail, grip_trail, arm, label

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=True)
    target.parent.mkdir(parents=True, exist_ok=True)
    anim.save(target, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return target


def fig_sweep_plane(
    tables: dict[str, pd.DataFrame], x_label: str, y_label: str, title: str
) -> Figure:
    """Heatmaps of sweep results over the plane of two axes, one panel per table.

    Args:
        tables: Panel title -> pivot table (index: the y axis's values, columns: the x
            axis's values), as :func:`mmopt.sweep.summary.plane_tables` makes them.
        x_label, y_label: The two axes' fields.
        title: The figure's title.
    """
    fig, axes = plt.subplots(
        1, len(tables), figsize=(4.8 * len(tables), 4.0), squeeze=False, layout="constrained"
    )
    for ax, (name, table) in zip(axes[0], tables.items(), strict=True):
        values = table.to_numpy(dtype=float)
        im = ax.imshow(values, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(table.shape[1]), [f"{v:.3g}" for v in table.columns], fontsize=7)
        ax.set_yticks(range(table.shape[0]), [f"{v:.3g}" for v in table.index], fontsize=7)
        ax.set_xlabel(with_unit(x_label))
        ax.set_ylabel(with_unit(y_label))
        ax.set_title(name, fontsize=9)
        for (r, c), v in np.ndenumerate(values):
            if np.isfinite(v) and values.size <= 64:  # dark text on light cells, and back
                red, green, blue, _ = im.cmap(im.norm(v))
                light = 0.299 * red + 0.587 * green + 0.114 * blue > 0.5
                ink = "k" if light else "w"
                ax.text(c, r, f"{v:.3g}", ha="center", va="center", fontsize=6, color=ink)
        bar = fig.colorbar(im, ax=ax, shrink=0.85)
        bar.set_label(with_unit(name.split(" (")[0]), fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig


#: Units of the fields and metrics the figures name on their axes.
UNITS = {
    "gains.v_max": "m/s",
    "gains.v0": "m/s",
    "field.r_l": "m",
    "field.r_u": "m",
    "sim.base_lag": "s",
    "sim.odometry_noise": "m",
    "escape.tol": "of V_max",
    "escape.kappa": "of V_max",
    "t_final": "s",
    "bound14_margin": "m",
    "bound15_margin": "m",
    "min_obstacle_clearance": "m",
    "max_tracking_error": "m",
    "longest_stall": "s",
    "stall_time": "s",
}


def with_unit(name: str) -> str:
    """An axis label: a field or metric with its unit in brackets (positions in m)."""
    unit = UNITS.get(name)
    if unit is None and (name.endswith((".x", ".y")) and ("at" in name or "base" in name)):
        unit = "m"
    return f"{name} [{unit}]" if unit else name


def fig_sweep_line(frame: pd.DataFrame, x: str, metrics: dict[str, str], title: str) -> Figure:
    """Metrics of a one-axis sweep against that axis (worst case over any other axis).

    Args:
        frame: The sweep's results.
        x: The axis's column.
        metrics: Column -> ``"max"`` or ``"min"``: which way is worse for it.
        title: The figure's title.
    """
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
    for ax, (col, worst) in zip(axes[0], metrics.items(), strict=True):
        series = frame.groupby(x)[col].agg(worst)
        ax.plot(series.index, series.to_numpy(dtype=float), "o-", ms=3)
        ax.set_xlabel(with_unit(x))
        ax.set_ylabel(with_unit(col), fontsize=8)
        ax.set_title(f"{col} ({worst} over the other axes)", fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def fig_sweep_lines(
    frame: pd.DataFrame, x: str, y: str, metrics: dict[str, str], title: str
) -> Figure:
    """Metrics of a sweep against an axis ``x`` that spans decades (a log scale), one line
    per value of the axis ``y`` (worst case over any other axis).

    Args:
        frame: The sweep's results (the cases that ran).
        x, y: The two axes' columns.
        metrics: Column -> ``"max"`` or ``"min"``: which way is worse for it.
        title: The figure's title.
    """
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(4.2 * len(metrics), 3.6), squeeze=False, layout="constrained"
    )
    for ax, (col, worst) in zip(axes[0], metrics.items(), strict=True):
        table = frame.pivot_table(index=x, columns=y, values=col, aggfunc=worst)
        for value in table.columns:
            ax.plot(
                table.index,
                table[value].to_numpy(dtype=float),
                "o-",
                ms=3,
                label=f"{y} = {value:g}",
            )
        ax.set_xscale("log")
        ax.set_xlabel(with_unit(x))
        ax.set_ylabel(with_unit(col), fontsize=8)
        ax.set_title(f"{col} ({worst} over the other axes)", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    return fig


def fig_timeopt(
    trace: Trace, problem: Problem, optima: dict[str, TimeOptimal], runs: dict[str, Trace]
) -> Figure:
    """The virtual vehicle's s(t) beside time-optimal ones (:mod:`mmopt.timeopt`).

    Args:
        trace: The run the whole-body optimum retimes (drawn if not in ``runs``).
        problem: Its problem.
        optima: Label -> :class:`~mmopt.timeopt.TimeOptimal` (with ``s`` set).
        runs: Label -> a trace whose s(t) to draw.
    """
    fig, ax = plt.subplots(figsize=(8, 4))
    for label, tr in runs.items():
        ax.plot(tr.col("t"), tr.col("s"), lw=1.4, label=f"{label}: T = {tr.info['t_final']:.1f} s")
    for label, opt in optima.items():
        assert opt.s is not None  # (the docstring's: with s set)
        ax.plot(opt.t, opt.s, ls="--", lw=1.2, label=f"{label}: T* = {opt.duration:.1f} s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("path parameter s")
    ax.set_title(f"{problem.name}: the virtual vehicle against time-optimal retimings", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
