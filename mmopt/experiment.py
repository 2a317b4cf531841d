"""Runs that write files: one problem (``mmopt run``) and the canonical results
(``mmopt reproduce``), with the paper's claims set beside what the run measured."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.geometry import spherical_distance
from mmopt.problem import Problem, load_problem
from mmopt.sim.loop import simulate
from mmopt.sim.metrics import RunMetrics, compute_metrics
from mmopt.sim.trace import Trace

#: The paper-rate problem behind the canonical results.
PAPER_PROBLEM = "paper_experiment.toml"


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


def make_controller(problem: Problem, name: str):
    """The controller called ``name`` (``"reactive"`` or ``"qp"``) for ``problem``."""
    if name == "reactive":
        from mmopt.control.reactive import ReactiveController

        return ReactiveController(problem)
    if name == "qp":
        from mmopt.control.qp import QPController

        return QPController(problem)
    from mmopt.errors import ConfigError

    raise ConfigError("controller", name, "'reactive' or 'qp'")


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


def run_problem(
    problem: Problem | str | Path,
    out: Path | None = None,
    figures: bool = True,
    progress: bool = False,
    animate: bool = False,
    controller: str = "reactive",
    baselines: bool = True,
) -> RunResult:
    """Simulate a problem with the ``"reactive"`` or ``"qp"`` controller; write its files
    if ``out`` is given. With ``baselines``, the metrics gain the time-optimal T* and
    T_final / T* (:func:`mmopt.timeopt.metrics`).

    Writes ``trace.parquet``, ``metrics.json``, (with ``figures``) the PNGs of
    :mod:`mmopt.plots` and (with ``animate``) ``animation.gif`` into ``out``.
    """
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    trace = simulate(problem, make_controller(problem, controller), progress=progress)
    metrics = compute_metrics(trace, problem)
    optima = None
    if baselines:
        from mmopt import timeopt
        from mmopt.errors import MmoptError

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
    "max_tracking_error",
    "mean_tracking_error",
    "min_obstacle_clearance",
    "thm21_margin",
    "bound14_margin",
    "bound15_margin",
    "longest_stall",
)


def time_optimal_report(run: RunResult, out: Path, progress: bool = False) -> dict[str, Any]:
    """The time-optimal baselines of a finished run and the v0(s) option's effect.

    Retimes the run's whole-body path and the gripper path alone (:mod:`mmopt.timeopt`),
    runs the same problem with ``gains.v0_profile = "toppra"``, and writes ``timeopt.md``,
    ``timeopt.json`` and ``timeopt.png`` (s(t) of both runs beside the optima) into ``out``.
    """
    from dataclasses import replace

    import matplotlib.pyplot as plt

    from mmopt import timeopt
    from mmopt.plots import fig_timeopt

    problem = run.problem
    if run.optima is not None:  # computed with the run's metrics
        whole, grip = run.optima["whole_body"], run.optima["gripper"]
    else:
        whole, grip = timeopt.whole_body(run.trace, problem), timeopt.gripper_alone(problem)
    profiled = replace(problem, gains=replace(problem.gains, v0_profile="toppra"))
    alt = run_problem(profiled, None, figures=False, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    fig = fig_timeopt(
        run.trace,
        problem,
        {"whole-body optimum (constant-v0 run's path)": whole, "gripper path alone": grip},
        {"constant v0": run.trace, "v0(s) from toppra": alt.trace},
    )
    fig.savefig(out / "timeopt.png", dpi=110)
    plt.close(fig)
    lim = problem.timeopt
    report = {
        "problem": problem.name,
        "limits": {
            "gripper_speed": lim.gripper_speed,
            "gripper_accel": lim.gripper_accel,
            "base_speed": problem.gains.v_max,
        },
        "t_star_whole_body": whole.duration,
        "t_star_gripper": grip.duration,
        "constant_v0": {k: getattr(run.metrics, k) for k in TIMEOPT_KEYS},
        "toppra_v0": {k: getattr(alt.metrics, k) for k in TIMEOPT_KEYS},
        "v0_profile_range": [float(min(profiled.v0_table()[1])), profiled.peak_nominal_speed()],
    }
    write_json(out / "timeopt.json", report)

    def fmt(v: Any) -> str:
        if v is None:
            return "n/a"
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = [
        f"# Time-optimal baselines: {problem.name}",
        "",
        f"T* of the run's whole-body path (base at V_max {problem.gains.v_max} m/s, joint "
        f"speed and acceleration limits): {whole.duration:.1f} s; of the gripper path alone "
        f"(|v| <= {lim.gripper_speed} m/s, |a| <= {lim.gripper_accel} m/s^2): "
        f'{grip.duration:.1f} s. With `v0_profile = "toppra"` the virtual vehicle\'s '
        f"nominal speed follows the gripper path's time-optimal profile "
        f"({report['v0_profile_range'][0]:.3f} to {report['v0_profile_range'][1]:.3f} m/s) "
        f"instead of v0 = {problem.gains.v0} m/s.",
        "",
        "| metric | constant v0 | v0(s) from toppra |",
        "|---|---:|---:|",
        *(
            f"| {k} | {fmt(getattr(run.metrics, k))} | {fmt(getattr(alt.metrics, k))} |"
            for k in TIMEOPT_KEYS
        ),
        "",
        "![s(t)](timeopt.png)",
        "",
    ]
    (out / "timeopt.md").write_text("\n".join(lines), encoding="utf-8")
    return report


def _timeopt_row(name: str, report: dict[str, Any]) -> str:
    c, t = report["constant_v0"], report["toppra_v0"]

    def f(v: Any, scale: float = 1.0, fmt: str = ".1f") -> str:
        return "n/a" if v is None else format(v * scale, fmt)

    def end(m: dict[str, Any]) -> str:
        return f(m["t_final"]) + ("" if m["completed"] else " (unfinished)")

    return (
        f"| {name} | {end(c)} | {f(report['t_star_whole_body'])} | "
        f"{f(c['t_final_over_t_star'], fmt='.2f')} | {f(report['t_star_gripper'])} | "
        f"{f(c['t_final_over_t_star_gripper'], fmt='.2f')} | {end(t)} | "
        f"{f(c['max_tracking_error'], 100, '.2f')} / {f(t['max_tracking_error'], 100, '.2f')} | "
        f"{f(c['bound14_margin'], fmt='.4f')} / {f(t['bound14_margin'], fmt='.4f')} | "
        f"{f(c['bound15_margin'], fmt='.4f')} / {f(t['bound15_margin'], fmt='.4f')} |"
    )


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
    from mmopt.sim.metrics import STILL_SPEED, runs_of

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


def _margins(m: RunMetrics) -> str:
    thm21 = m.thm21_margin
    return "margins: Thm 2.1 {}, eq. (14) {:.4f} m, eq. (15) {:.2e} m".format(
        "n/a (never within R_L)" if thm21 is None else f"{thm21:.2e} m/s",
        m.bound14_margin,
        m.bound15_margin,
    )


def _claims_table(
    obs: dict[str, Any], metrics: RunMetrics, ideal: RunMetrics, ideal_hz: float, problem: Problem
) -> str:
    f = problem.field
    rows = [
        (
            "Fig. 5: the base avoids the inner obstacle circle (R_L)",
            f"min clearance {obs['min_clearance']:.3f} m vs R_L {f.r_l} m "
            f"({'entered' if obs['inner_circle_entered'] else 'never entered'}); "
            f"within R_U {f.r_u} m: {'yes' if obs['obstacle_influenced'] else 'no'}",
        ),
        (
            "Fig. 6: in the right part the desired gripper stays in the dead zone and the base "
            "stands still while the gripper tracks",
            "longest such interval past x = {:.2f} m: {:.1f} s, desired gripper x {}".format(
                obs["right_part_from_x"],
                obs["dead_zone_still_s"],
                "n/a"
                if obs["dead_zone_still_x"] is None
                else "{:.2f} to {:.2f} m".format(*obs["dead_zone_still_x"]),
            ),
        ),
        (
            "Fig. 6: a little below the dead zone there, and the base reverses a little",
            "min distance in the right part {}; base backed away {:.1f} mm".format(
                "n/a"
                if obs["right_part_min_d"] is None
                else f"{obs['right_part_min_d']:.3f} m (R_LG {problem.bands.r_lg} m)",
                1000 * obs["reversed_m"],
            ),
        ),
        (
            "Fig. 7: the tracking error is about a centimetre, largest near the obstacle",
            f"max {100 * obs['max_error']:.2f} cm at x = {obs['max_error_x']:.2f} m, base "
            f"{obs['max_error_clearance']:.2f} m from the obstacle; median "
            f"{100 * metrics.median_tracking_error:.2f} cm",
        ),
        (
            "Section 6: the error spectrum has its major peak at 5 Hz (the odometry)",
            f"peak at {metrics.error_spectrum_peak_hz:.2f} Hz (sought above 1 Hz)",
        ),
        (
            "Theorem 2.1, eq. (14), eq. (15) (ideal rates: every loop at "
            f"{ideal_hz:g} Hz, continuous gripper law)",
            _margins(ideal),
        ),
        (
            "The same bounds at the paper's rates (odometry lag bends them)",
            _margins(metrics),
        ),
        (
            "The path is completed",
            f"completed: {metrics.completed}, t_final {metrics.t_final:.1f} s",
        ),
    ]
    lines = ["| paper | measured |", "|---|---|"]
    lines += [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines)


def write_workspace(out: Path, bands) -> Path:
    """Compute the Puma 560's workspace on a grid and draw it with ``bands``; the PNG path."""
    import matplotlib.pyplot as plt

    from mmopt.plots import fig_workspace
    from mmopt.robot.workspace import reach, workspace_grid

    grid = workspace_grid(np.linspace(0.0, 1.0, 41), np.linspace(-0.95, 0.95, 39), orientations=12)
    out.mkdir(parents=True, exist_ok=True)
    fig = fig_workspace(grid, bands, reach())
    target = out / "workspace.png"
    fig.savefig(target, dpi=100)
    plt.close(fig)
    r = reach()
    write_json(
        out / "workspace.json",
        {"reach": r._asdict(), "grid_reachable_fraction": float(grid.reachable.mean())},
    )
    return target


def _robot_section(results: Path, bands) -> list[str]:
    from mmopt.params import Bands
    from mmopt.robot.workspace import reach

    target = write_workspace(results / "robot", bands or Bands())
    r = reach()
    return [
        "## The robot",
        "",
        f"Puma 560 wrist centre about the shoulder: reach {r.d_max:.4f} m, inner radius "
        f"{r.d_min:.4f} m (joint 3's limits), never closer than {r.rho_min:.5f} m to joint 1's "
        f"axis. Figure: `{target.relative_to(results)}`.",
        "",
    ]


def _sweep_section(sweeps_dir: Path, results: Path, progress: bool) -> list[str]:
    """Run every sweep file of ``sweeps_dir`` into ``results/sweeps/<name>/`` (resumable)."""
    from mmopt.sweep import load_sweep, run_sweep

    files = sorted(sweeps_dir.glob("*.toml"))
    if not files:
        return []
    lines = ["## Sweeps", ""]
    for file in files:
        sweep = load_sweep(file)
        out = results / "sweeps" / sweep.name
        frame = run_sweep(sweep, out, progress=progress)
        ok = frame[frame["status"] == "ok"]
        lines.append(
            f"- `{file.name}`: {len(frame)} cases, {len(ok)} ran, "
            f"{int(ok['completed'].astype(bool).sum())} completed; t_final "
            f"{ok['t_final'].min():.1f} to {ok['t_final'].max():.1f} s, least eq. (14) margin "
            f"{ok['bound14_margin'].min():.4f} m (`sweeps/{sweep.name}/summary.md`)"
        )
    return [*lines, ""]


def reproduce(
    problems_dir: Path = Path("problems"),
    results: Path = Path("results"),
    ideal_hz: float = 1000.0,
    progress: bool = False,
) -> Path:
    """Regenerate the canonical results: every problem file, and the paper's claims.

    Each ``problems/*.toml`` is run into ``results/<name>/reactive/``, cross-checked
    against the QP controller in ``results/<name>/crosscheck/``, set against its
    time-optimal baselines in ``results/<name>/timeopt/`` and verified in
    ``results/<name>/verify/``; every sweep file of ``sweeps/`` (beside ``problems_dir``)
    is run into ``results/sweeps/<name>/``; the paper's problem is also
    run at ideal rates; ``results/summary.md`` puts each paper claim beside the
    measured figure. Returns the summary's path.
    """
    from mmopt.errors import ConfigError

    results.mkdir(parents=True, exist_ok=True)
    sections = []
    timeopt_rows: list[str] = []
    paper = None
    for file in sorted(problems_dir.glob("*.toml")):
        try:
            res = run_problem(file, results / file.stem / "reactive", progress=progress)
        except ConfigError as err:  # a problem refused on purpose (documented in its file)
            sections.append(f"- `{file.name}`: refused: {err}")
            continue
        from mmopt.crosscheck import crosscheck
        from mmopt.verify.report import verify

        cross = crosscheck(res.problem, results / file.stem / "crosscheck", progress=progress)
        topt = time_optimal_report(res, results / file.stem / "timeopt", progress=progress)
        timeopt_rows.append(_timeopt_row(file.stem, topt))
        checked = verify(res.problem, results / file.stem / "verify", progress=progress)[
            "properties"
        ]
        qp = cross["side_by_side"]["qp"]
        m = res.metrics
        sections.append(
            f"- `{file.name}` ({res.trace.info['arm']}): completed {m.completed}, "
            f"t_final {m.t_final:.1f} s, "
            f"max error {100 * m.max_tracking_error:.2f} cm, min clearance "
            + ("n/a" if m.min_obstacle_clearance is None else f"{m.min_obstacle_clearance:.3f} m")
            + f", longest stall {m.longest_stall:.1f} s; QP controller: completed "
            f"{qp['completed']}, t_final {qp['t_final']:.1f} s, max error "
            f"{100 * qp['max_tracking_error']:.2f} cm, solver failures {qp['solver_failures']} "
            f"(`{file.stem}/crosscheck/crosscheck.md`); verification: feasible path "
            f"{checked['feasible_path']['verdict']}, no deadlock "
            f"{checked['no_deadlock']['verdict']}, no 30 s trap {checked['no_trap']['verdict']}, "
            "bounds violated: "
            + (
                ", ".join(k for k, v in checked["bounds"].items() if v["verdict"] == "violated")
                or "none"
            )
            + f" (`{file.stem}/verify/verification.md`)"
        )
        if file.name == PAPER_PROBLEM:
            paper = res
    text = ["# mmopt results", "", "Regenerated by `mmopt reproduce`.", ""]
    if paper is not None:
        ideal_problem = paper.problem.with_ideal_rates(ideal_hz)
        ideal = run_problem(
            ideal_problem, results / paper.problem.name / "reactive_ideal", progress=progress
        )
        obs = paper_observations(paper.trace, paper.problem)
        write_json(results / paper.problem.name / "observations.json", obs)
        text += [
            f"## The paper's experiment (`problems/{PAPER_PROBLEM}`)",
            "",
            _claims_table(obs, paper.metrics, ideal.metrics, ideal_hz, paper.problem),
            "",
            f"Figures: `{paper.problem.name}/reactive/` (paper rates) and "
            f"`{paper.problem.name}/reactive_ideal/` (ideal rates).",
            "",
        ]
    text += ["## Every problem", "", *sections, ""]
    text += [
        "## Time-optimal baselines (toppra)",
        "",
        "T*: the run's whole-body path retimed under the robot's limits; T*_g: the gripper "
        "path alone under the Cartesian limits of `[timeopt]`. Then the same problem with "
        '`v0_profile = "toppra"` (the virtual vehicle\'s nominal speed from the gripper '
        "path's time-optimal profile). Details and s(t) figures: `<problem>/timeopt/`.",
        "",
        "| problem | T_final [s] | T* [s] | T_final/T* | T*_g [s] | T_final/T*_g "
        "| v0(s): T_final [s] | max error [cm] (const / v0(s)) "
        "| eq. (14) margin [m] (const / v0(s)) | eq. (15) margin [m] (const / v0(s)) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        *timeopt_rows,
        "",
    ]
    text += _robot_section(results, paper.problem.bands if paper is not None else None)
    text += _sweep_section(problems_dir.parent / "sweeps", results, progress)
    summary = results / "summary.md"
    summary.write_text("\n".join(text), encoding="utf-8")
    return summary
