"""One run that writes files (``mmopt run``, ``mmopt timeopt``): a problem simulated, its
metrics, its time-optimal baselines, and what the paper's figures show of it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mmopt import timeopt
from mmopt.control.base import Controller
from mmopt.control.factory import make_controller
from mmopt.errors import MmoptError
from mmopt.geometry import spherical_distance
from mmopt.io import save_figure, write_json, write_text
from mmopt.problem import Problem, load_problem
from mmopt.render import render
from mmopt.replay3d import write_replay
from mmopt.sim.loop import StreamedRun, simulate, simulate_to_file
from mmopt.sim.metrics import (
    SPECTRUM_MIN_HZ,
    STILL_SPEED,
    RunMetrics,
    compute_metrics,
    error_spectrum,
    runs_of,
)
from mmopt.sim.trace import Trace


@dataclass(frozen=True)
class RunResult:
    """What one run produced.

    Attributes:
        problem: The problem run.
        trace: Its trace.
        metrics: Its metrics (:func:`mmopt.sim.metrics.compute_metrics`).
        out: The folder written, if any.
        optima: The time-optimal retimings behind the metrics' T* (``"whole_body"``,
            ``"gripper"``: :class:`mmopt.timeopt.TimeOptimal`), if computed.
    """

    problem: Problem
    trace: Trace
    metrics: RunMetrics
    out: Path | None
    optima: dict[str, Any] | None = None


def run_problem(
    problem: Problem | str | Path,
    out: Path | None = None,
    figures: bool = True,
    progress: bool = False,
    animate: bool = False,
    controller: str | Controller = "reactive",
    baselines: bool = True,
    replay3d: bool = False,
) -> RunResult:
    """Simulate a problem with the ``"reactive"``, ``"qp"`` or ``"mpc"`` controller (or a
    controller of one's own, made for ``problem``); write its files
    if ``out`` is given. With ``baselines``, the metrics gain the time-optimal T* and
    T_final / T* (:func:`mmopt.timeopt.metrics`).

    Writes ``trace.parquet``, ``metrics.json``, (with ``figures``) the PNGs of
    :mod:`mmopt.plots`, (with ``animate``) ``animation.gif`` and (with ``replay3d``)
    ``replay3d.html``, the run in 3D in the browser (:mod:`mmopt.replay3d`), into ``out``.
    """
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    if isinstance(controller, str):
        controller = make_controller(problem, controller)
    trace = simulate(problem, controller, progress=progress)
    metrics = compute_metrics(trace, problem)
    optima = None
    if baselines:
        try:
            optima = {
                "whole_body": timeopt.whole_body(trace, problem),
                "gripper": timeopt.gripper_alone(problem),
            }
            found = timeopt.metrics(trace, problem, optima["whole_body"], optima["gripper"])
            metrics = replace(metrics, **found)
        except MmoptError as err:  # recorded, never fatal to the run
            metrics = replace(metrics, t_star_error=str(err))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        trace.to_parquet(out / "trace.parquet")
        write_json(out / "metrics.json", metrics.to_dict())
        if figures:
            from mmopt.plots import save_run_figures

            save_run_figures(trace, problem, out)
        if replay3d:
            write_replay(problem, trace, out / "replay3d.html")
        if animate:
            from mmopt.plots import animate_run

            animate_run(trace, problem, out / "animation.gif")
    return RunResult(problem, trace, metrics, out, optima)


#: The metrics the time-optimal report sets side by side for the two nominal speeds.
TIMEOPT_KEYS = (
    "completed",
    "t_final",
    "t_star",
    "t_final_over_t_star",
    "t_final_over_t_star_gripper",
    "t_star_limit_exceeded",
    "t_star_limit_ratio",
    "max_tracking_error",
    "mean_tracking_error",
    "min_obstacle_clearance",
    "thm21_margin",
    "bound14_margin",
    "bound15_margin",
    "longest_stall",
)


def stream_problem(
    problem: Problem | str | Path,
    out: Path,
    controller: str = "reactive",
    progress: bool = False,
) -> StreamedRun:
    """A run too long to hold in memory: its trace written to ``out/trace.parquet`` as it
    goes (:func:`mmopt.sim.loop.simulate_to_file`) and its metrics to ``metrics.json``
    (the median error and the spectrum's peak need the whole signal: None). No figures and
    no time-optimal baselines: they need the trace in memory."""
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    out.mkdir(parents=True, exist_ok=True)
    run = simulate_to_file(
        problem, out / "trace.parquet", make_controller(problem, controller), progress=progress
    )
    write_json(out / "metrics.json", run.metrics.to_dict())
    return run


@dataclass(frozen=True)
class TimeOptReport:
    """A run's time-optimal baselines (``timeopt.json``, :func:`time_optimal_report`).

    Attributes:
        problem: The problem's name.
        limits: The Cartesian limits of ``[timeopt]`` and the base's top speed, by name.
        t_star_whole_body, t_star_gripper: T* of the run's whole-body path and of the
            gripper path alone [s].
        constant_v0, toppra_v0: The run's metrics, and those of the same problem with
            ``gains.v0_profile = "toppra"``.
        v0_profile_range: The least and largest v0 of that profile [m/s].
    """

    problem: str
    limits: dict[str, float]
    t_star_whole_body: float
    t_star_gripper: float
    constant_v0: RunMetrics
    toppra_v0: RunMetrics
    v0_profile_range: tuple[float, float]

    def to_dict(self) -> dict[str, Any]:
        """The form written to ``timeopt.json`` (each run's :data:`TIMEOPT_KEYS`)."""
        runs = {
            name: {k: getattr(m, k) for k in TIMEOPT_KEYS}
            for name, m in (("constant_v0", self.constant_v0), ("toppra_v0", self.toppra_v0))
        }
        return {
            "problem": self.problem,
            "limits": dict(self.limits),
            "t_star_whole_body": self.t_star_whole_body,
            "t_star_gripper": self.t_star_gripper,
            **runs,
            "v0_profile_range": list(self.v0_profile_range),
        }


def time_optimal_report(run: RunResult, out: Path, progress: bool = False) -> TimeOptReport:
    """The time-optimal baselines of a finished run and the v0(s) option's effect.

    Retimes the run's whole-body path and the gripper path alone (:mod:`mmopt.timeopt`),
    runs the same problem with ``gains.v0_profile = "toppra"``, and writes ``timeopt.md``,
    ``timeopt.json`` and ``timeopt.png`` (s(t) of both runs beside the optima) into ``out``.
    """

    import matplotlib.pyplot as plt

    from mmopt.plots import fig_timeopt

    problem = run.problem
    if run.optima is not None:  # computed with the run's metrics
        whole, grip = run.optima["whole_body"], run.optima["gripper"]
    else:
        whole, grip = timeopt.whole_body(run.trace, problem), timeopt.gripper_alone(problem)
    profiled = problem.with_fields({"gains.v0_profile": "toppra"})
    alt = run_problem(profiled, None, figures=False, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    fig = fig_timeopt(
        run.trace,
        problem,
        {"whole-body optimum (constant-v0 run's path)": whole, "gripper path alone": grip},
        {"constant v0": run.trace, "v0(s) from toppra": alt.trace},
    )
    save_figure(fig, out / "timeopt.png", 110)
    plt.close(fig)
    lim = problem.timeopt
    report = TimeOptReport(
        problem=problem.name,
        limits={
            "gripper_speed": lim.gripper_speed,
            "gripper_accel": lim.gripper_accel,
            "base_speed": problem.gains.v_max,
        },
        t_star_whole_body=whole.duration,
        t_star_gripper=grip.duration,
        constant_v0=run.metrics,
        toppra_v0=alt.metrics,
        v0_profile_range=(float(min(profiled.v0_table()[1])), profiled.peak_nominal_speed()),
    )
    write_json(out / "timeopt.json", report.to_dict())

    text = render(
        "timeopt.md.j2",
        problem=problem,
        whole=whole,
        grip=grip,
        v0_range=report.v0_profile_range,
        m=run.metrics,
        alt=alt.metrics,
        keys=TIMEOPT_KEYS,
    )
    write_text(out / "timeopt.md", text)
    return report


def paper_observations(
    trace: Trace, problem: Problem, right_of: float | None = None
) -> dict[str, Any]:
    """What the paper reports of its experiment (Section 6), measured on a trace.

    ``right_of`` [m] is where the "right part" of the paper's Fig. 5 begins (the desired
    gripper's x); by default, past every obstacle's field (its largest x plus R_U).

    - ``inner_circle_entered``: whether the base came within R_L of an obstacle.
    - ``obstacle_influenced``: whether the base came within R_U (the obstacle acted).
    - ``dead_zone_still``: the longest interval in which the desired gripper stays in the
      dead zone, the base stands still and the reference keeps moving, in the right part:
      its length [s] and the x range of the desired gripper.
    - ``max_error``: the largest tracking error [m], where (x), and the base's clearance
      to the nearest obstacle then.
    """
    b = trace.xyz("b")
    r_dgb = trace.xyz("dg") - np.c_[b, np.zeros(len(b))]
    d = spherical_distance(r_dgb)
    speed = np.hypot(*trace.xyz("bv").T)
    x, e, clearance = trace.col("dg_x"), trace.col("err"), trace.col("clearance")
    dt = 1.0 / float(trace.info["rates_hz"]["arm"])
    bands = problem.bands
    if right_of is None:
        right_of = max((o.outline()[:, 0].max() for o in problem.obstacles), default=-np.inf)
        right_of += problem.field.r_u
    still = (d > bands.r_lg) & (d < bands.r_ug) & (speed < STILL_SPEED) & (trace.col("sdot") > 0)
    still &= x > right_of
    runs = runs_of(still)
    i0, i1 = max(runs, key=lambda r: r[1] - r[0], default=(0, 0))
    k = int(np.argmax(e))
    # Below the dead zone the base backs away from the desired gripper (eq. 2, lower ramp).
    n = r_dgb[:, :2] / np.maximum(np.hypot(*r_dgb[:, :2].T), 1e-12)[:, None]
    backing = np.maximum(-np.einsum("ni,ni->n", trace.xyz("bv"), n), 0.0)
    below = (x > right_of) & (d < bands.r_lg)
    return {
        "inner_circle_entered": bool((clearance < problem.field.r_l).any()),
        "obstacle_influenced": bool((clearance < problem.field.r_u).any()),
        "min_clearance": float(clearance.min()),
        "right_part_from_x": float(right_of),
        "dead_zone_still_s": float((i1 - i0) * dt),
        "dead_zone_still_x": [float(x[i0]), float(x[max(i1 - 1, i0)])] if i1 > i0 else None,
        "right_part_min_d": float(d[x > right_of].min()) if (x > right_of).any() else None,
        "reversed_m": float(backing[below].sum() * dt),
        "max_error": float(e[k]),
        "max_error_x": float(x[k]),
        "max_error_clearance": float(clearance[k]),
    }


#: The base lags [s] the spectrum's peak is measured against (the paper's problem: 0.5 s).
LAGS = (0.0, 0.05, 0.1, 0.25, 0.5, 1.0)


@dataclass(frozen=True)
class SpectrumAtLag:
    """The paper's run at one base lag: its error spectrum and where its peak is.

    Attributes:
        lag: ``[sim] base_lag`` [s].
        peak_hz: The spectrum's main peak above :data:`~mmopt.sim.metrics.SPECTRUM_MIN_HZ`.
        odometry_power: The power at the odometry's rate [m^2/Hz].
        floor_power: The power at the bottom of the searched band (1 Hz) [m^2/Hz]: in the
            paper's problem the line of the 1 s period that the 2 Hz base commands and the
            5 Hz odometry have in common.
        max_error: The largest tracking error [m].
        f, power: The spectrum [Hz], [m^2/Hz].
    """

    lag: float
    peak_hz: float
    odometry_power: float
    floor_power: float
    max_error: float
    f: np.ndarray
    power: np.ndarray

    def to_dict(self) -> dict[str, float]:
        return {
            "lag_s": self.lag,
            "peak_hz": self.peak_hz,
            "odometry_power": self.odometry_power,
            "floor_power": self.floor_power,
            "max_error_m": self.max_error,
        }


def spectrum_against_lag(
    problem: Problem, lags: Sequence[float] = LAGS, progress: bool = False
) -> list[SpectrumAtLag]:
    """What the error spectrum's peak rests on: ``problem`` run at each base lag of
    ``lags`` (``[sim] base_lag``), its spectrum, peak, and the power at the odometry's
    rate and at the band's floor (1 Hz)."""
    out = []
    for lag in lags:
        p = problem.with_fields({"sim.base_lag": float(lag)})
        trace = simulate(p, progress=progress)
        f, power, peak = error_spectrum(trace)

        def at(hz: float, f: np.ndarray = f, power: np.ndarray = power) -> float:
            return float(power[np.argmin(np.abs(f - hz))])

        out.append(
            SpectrumAtLag(
                float(lag),
                float(peak),
                at(p.rates.odometry_hz),
                at(SPECTRUM_MIN_HZ),
                float(trace.col("err").max()),
                f,
                power,
            )
        )
    return out
