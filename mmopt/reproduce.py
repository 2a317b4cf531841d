"""The canonical results (``mmopt reproduce``): every problem run, cross-checked, verified
and retimed, the robot's workspace, the sweeps, and the paper's claims set beside what the
runs measured (``results/summary.md``)."""

from __future__ import annotations

import importlib.util
import math
import shutil
import time
from collections.abc import Callable, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.crosscheck import crosscheck
from mmopt.errors import ConfigError, MmoptError
from mmopt.experiment import (
    SpectrumAtLag,
    paper_observations,
    run_problem,
    spectrum_against_lag,
    time_optimal_report,
)
from mmopt.htmlpage import write_page
from mmopt.io import cell, save_figure, write_json, write_text
from mmopt.parallel import Job, check_scheduler, check_workers, executor
from mmopt.params import Bands
from mmopt.problem import Problem, load_problem
from mmopt.robot.workspace import reach, workspace_grid
from mmopt.robot_report import write_robot
from mmopt.sim.metrics import RunMetrics
from mmopt.sweep import load_sweep, run_sweep
from mmopt.verify.escape import escape_study
from mmopt.verify.escape import figure as escape_figure
from mmopt.verify.escape import markdown as escape_markdown
from mmopt.verify.report import verify
from mmopt.verify.results import AIM, Verdict, Verification
from mmopt.verify.rollouts import LOOPS, PAPER_RATES

#: The paper-rate problem behind the canonical results.
PAPER_PROBLEM = "paper_experiment.toml"
#: What the canonical results need beyond mmopt's own dependencies (the ``reproduce``
#: extra, ``pip install -e ".[reproduce]"``): each module and what it makes.
EXTRAS = {
    "meshcat": "the paper's run in 3D (replay3d.html; the replay extra)",
    "daqp": "the QP loop's rollouts, many cases at once, as results/ was made (the qp extra)",
    "example_robot_data": "the UR5, Panda and TIAGo of problems/ (the robots extra)",
}


def missing_extras() -> dict[str, str]:
    """The modules of :data:`EXTRAS` this environment lacks, with what each makes."""
    return {m: why for m, why in EXTRAS.items() if importlib.util.find_spec(m) is None}


def _timeopt_row(name: str, report: dict[str, Any]) -> str:
    c, t = report["constant_v0"], report["toppra_v0"]

    def f(v: Any, scale: float = 1.0, fmt: str = ".1f") -> str:
        return "n/a" if v is None else format(v * scale, fmt)

    def end(m: dict[str, Any]) -> str:
        return f(m["t_final"]) + ("" if m["completed"] else " (unfinished)")

    ratio = c.get("t_star_limit_ratio")
    excess = "n/a" if ratio is None else f"{ratio:.3g} ({c['t_star_limit_exceeded']})"

    return (
        f"| {name} | {end(c)} | {f(report['t_star_whole_body'])} | "
        f"{f(c['t_final_over_t_star'], fmt='.2f')} | {f(report['t_star_gripper'])} | "
        f"{f(c['t_final_over_t_star_gripper'], fmt='.2f')} | {end(t)} | "
        f"{f(c['max_tracking_error'], 100, '.2f')} / {f(t['max_tracking_error'], 100, '.2f')} | "
        f"{f(c['bound14_margin'], fmt='.4f')} / {f(t['bound14_margin'], fmt='.4f')} | "
        f"{f(c['bound15_margin'], fmt='.4f')} / {f(t['bound15_margin'], fmt='.4f')} | "
        f"{excess} |"
    )


def _margins(m: RunMetrics) -> str:
    thm21 = m.thm21_margin
    return "margins: Thm 2.1 {}, eq. (14) {:.4f} m, eq. (15) {:.2e} m".format(
        "n/a (never within R_L)" if thm21 is None else f"{thm21:.2e} m/s",
        m.bound14_margin,
        m.bound15_margin,
    )


def _lag_sentence(lags: Sequence[SpectrumAtLag], problem: Problem) -> str:
    """What the spectrum's peak rests on, from the runs at several base lags."""
    odo = problem.rates.odometry_hz
    peaks = ", ".join(f"{r.lag:g} s: {r.peak_hz:.2f} Hz" for r in lags)
    line = [r.odometry_power for r in lags]
    elsewhere = [r for r in lags if abs(r.peak_hz - odo) > 0.1]
    because = (
        " Where the peak is elsewhere, the line at the band's floor, 1 Hz, is stronger: the "
        "2 Hz base commands and the 5 Hz odometry repeat together every 1 s, and the base's "
        "velocity steps, which the lag smooths, feed that line: "
        + ", ".join(f"{r.floor_power:.1e} at lag {r.lag:g} s" for r in elsewhere)
        + "."
        if elsewhere
        else ""
    )
    return (
        f"It rests on the base's velocity lag (`[sim] base_lag` = {problem.sim.base_lag:g} s): "
        f"the peak at each lag is {peaks}. The odometry's {odo:g} Hz line has about the same "
        f"power at every lag ({min(line):.2e} to {max(line):.2e} m^2/Hz).{because} "
        f"(`{problem.name}/spectrum_lag/spectrum_lag.png`)"
    )


def _claims_table(
    obs: dict[str, Any],
    metrics: RunMetrics,
    ideal: RunMetrics,
    ideal_hz: float,
    problem: Problem,
    lags: Sequence[SpectrumAtLag],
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
            f"{100 * (metrics.median_tracking_error or math.nan):.2f} cm",
        ),
        (
            "Section 6: the error spectrum has its major peak at 5 Hz (the odometry)",
            f"peak at {metrics.error_spectrum_peak_hz:.2f} Hz (sought above 1 Hz). "
            + _lag_sentence(lags, problem),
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

    grid = workspace_grid(np.linspace(0.0, 1.0, 41), np.linspace(-0.95, 0.95, 39), orientations=12)
    out.mkdir(parents=True, exist_ok=True)
    fig = fig_workspace(grid, bands, reach())
    target = out / "workspace.png"
    save_figure(fig, target, 100)
    plt.close(fig)
    r = reach()
    write_json(
        out / "workspace.json",
        {"reach": r._asdict(), "grid_reachable_fraction": float(grid.reachable.mean())},
    )
    return target


def _robot_section(results: Path, bands) -> list[str]:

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
    """Run every sweep file of ``sweeps_dir`` afresh into ``results/sweeps/<name>/``
    (:func:`reproduce_sweep`), one after another; their section of the summary."""
    return _sweep_lines([reproduce_sweep(f, results, progress) for f in _sweep_files(sweeps_dir)])


def _sweep_files(sweeps_dir: Path) -> list[Path]:
    return sorted(sweeps_dir.glob("*.toml")) if sweeps_dir.is_dir() else []


def _sweep_lines(lines: list[str]) -> list[str]:
    return ["## Sweeps", "", *lines, ""] if lines else []


def reproduce_sweep(
    file: Path, results: Path, progress: bool = False, workers: int | None = None
) -> str:
    """Run the sweep ``file`` afresh into ``results/sweeps/<name>/``: into a folder beside
    it, which replaces the old one once the sweep has run (a sweep folder resumes what it
    holds, and the canonical results are regenerated, not resumed); its line of the
    summary. ``workers``: as :func:`~mmopt.sweep.run.run_sweep`'s."""
    sweep = load_sweep(file)
    out = results / "sweeps" / sweep.name
    fresh = out.with_name(f".{out.name}.reproducing")
    if fresh.exists():  # left by an interrupted reproduce
        shutil.rmtree(fresh)
    frame = run_sweep(sweep, fresh, progress=progress, workers=workers)
    if out.exists():
        shutil.rmtree(out)
    fresh.rename(out)
    ok = frame[frame["status"] == "ok"]
    if ok.empty:  # no metric columns to summarise: say what failed
        first = str(frame["error"].iloc[0]) if "error" in frame and len(frame) else "no rows"
        return (
            f"- `{file.name}`: {len(frame)} cases, none ran: every case failed (the first: "
            f"{first}) (`sweeps/{sweep.name}/`)"
        )
    return (
        f"- `{file.name}`: {len(frame)} cases, {len(ok)} ran, "
        f"{int(ok['completed'].astype(bool).sum())} completed; t_final "
        f"{ok['t_final'].min():.1f} to {ok['t_final'].max():.1f} s, least eq. (14) margin "
        f"{ok['bound14_margin'].min():.4f} m (`sweeps/{sweep.name}/summary.md`)"
    )


@dataclass(frozen=True)
class ProblemOutcome:
    """What one problem file adds to ``results/summary.md``.

    Attributes:
        file: The problem file's name.
        section: Its line of "Every problem".
        timeopt_row: Its row of the time-optimal table (None if refused).
        claims: The paper's claims table, for the paper's problem (else None).
        name: The problem's name (its results folder).
        bands: Its bands (the robot section draws the paper's).
    """

    file: str
    section: str
    timeopt_row: str | None = None
    claims: str | None = None
    name: str | None = None
    bands: Bands | None = None
    escape: str | None = None
    robot_row: str | None = None
    controller_rows: tuple[str, ...] = ()


def reproduce_problem(
    file: Path, results: Path, ideal_hz: float = 1000.0, progress: bool = False
) -> ProblemOutcome:
    """One problem file's canonical results: its run in ``results/<name>/reactive/``, its
    cross-check, time-optimal baselines and verification beside it, and, for the paper's
    problem, its run at ideal rates and the paper's claims."""
    try:
        res = run_problem(
            file,
            results / file.stem / "reactive",
            progress=progress,
            replay3d=file.name == PAPER_PROBLEM,
        )
    except ConfigError as err:  # a problem refused on purpose (documented in its file)
        return ProblemOutcome(file.name, f"- `{file.name}`: refused: {err}")
    cross = crosscheck(res.problem, results / file.stem / "crosscheck", progress=progress)
    topt = time_optimal_report(res, results / file.stem / "timeopt", progress=progress)
    # One process per problem: ``mmopt reproduce --workers`` runs the problems side by side.
    checked = verify(res.problem, results / file.stem / "verify", progress=progress, workers=1)
    m = res.metrics
    qp = cross.side("qp")
    qp_text = (
        f"QP controller: completed {qp['completed']}, t_final {qp['t_final']:.1f} s, max "
        f"error {100 * qp['max_tracking_error']:.2f} cm, solver failures "
        f"{qp['solver_failures']} (`{file.stem}/crosscheck/crosscheck.md`)"
    )
    section = (
        f"- `{file.name}` ({res.trace.info['arm']}): completed {m.completed}, "
        f"t_final {m.t_final:.1f} s, "
        f"max error {100 * m.max_tracking_error:.2f} cm, min clearance "
        + ("n/a" if m.min_obstacle_clearance is None else f"{m.min_obstacle_clearance:.3f} m")
        + f", longest stall {m.longest_stall:.1f} s; {qp_text}; verification: feasible path "
        f"{checked.feasible_path.verdict}, no deadlock {checked.no_deadlock.verdict}, "
        + _loop_verdicts(checked)
        + f"; the QP controller's loop: no trap {checked.no_qp_trap.verdict}"
        + "; broken by the problem's own run at its rates: "
        + (
            ", ".join(
                f"{k} ({margin:.3g})"
                for k, v in checked.bounds.items()
                if (margin := v.loops[PAPER_RATES.key].own_run.margin) is not None and margin < 0
            )
            or "none"
        )
        + "; "
        + _against_same_prior(checked)
        + f" (`{file.stem}/verify/verification.md`)"
    )
    claims = escape = None
    if file.name == PAPER_PROBLEM:
        ideal = run_problem(
            res.problem.with_ideal_rates(ideal_hz),
            results / res.problem.name / "reactive_ideal",
            progress=progress,
        )
        obs = paper_observations(res.trace, res.problem)
        write_json(results / res.problem.name / "observations.json", obs)
        lags = _spectrum_lag(res.problem, results / res.problem.name / "spectrum_lag", progress)
        claims = _claims_table(obs, res.metrics, ideal.metrics, ideal_hz, res.problem, lags)
        escape = _escape_section(res.problem, results / res.problem.name / "escape")
    return ProblemOutcome(
        file.name,
        section,
        _timeopt_row(file.stem, topt),
        claims,
        res.problem.name,
        res.problem.bands,
        escape,
        _robot_row(file, res, results, cross),
        _controller_rows(file, cross),
    )


def _controller_rows(file: Path, cross: Any) -> tuple[str, ...]:
    """The problem's rows of the three controllers' table (the cross-check's runs)."""

    def num(v: Any, fmt: str, scale: float = 1.0) -> str:
        return "n/a" if v is None else format(scale * v, fmt)

    rows = []
    for name in cross.runs:
        m = cross.side(name)
        rows.append(
            f"| `{file.stem}` | {name} | {m['completed']} | {num(m['t_final'], '.1f')} | "
            f"{num(m['t_final_over_t_star'], '.2f')} | "
            f"{num(m['max_tracking_error'], '.2f', 100.0)} | {num(m['bound14_margin'], '.4f')} | "
            f"{num(m['min_obstacle_clearance'], '.3f')} | {num(m['tick_median'], '.3f')} | "
            f"{num(m['tick_p99'], '.3f')} | {m['solver_failures']} |"
        )
    for name, why in cross.refused.items():
        rows.append(f"| `{file.stem}` | {name} | did not run: {cell(why)} |" + " |" * 8)
    return tuple(rows)


def _robot_row(file: Path, res: Any, results: Path, cross: Any) -> str:
    """The problem's row of the robots' table: its robot (:mod:`mmopt.robot_report`, its
    workspace figure written beside its run), how its own run kept the bands, and how the
    QP controller's run (the cross-check's) kept them."""
    summary, written = write_robot(res.problem, results / file.stem / "robot")
    m, r = res.metrics, summary.reach
    lateral = res.trace.max_lateral_speed()
    qp, bands = cross.side("qp"), res.problem.bands
    qp_band = min(qp["min_rho_gb"] - bands.r_min, bands.r_max - qp["max_d_gb"])
    qp_lateral = qp["max_lateral_speed"]
    return (
        f"| `{file.stem}` | {summary.arm} | {summary.base} | {len(summary.joints)} | "
        + ("-" if r is None else f"{r.d_max:.3f}")
        + f" | {summary.bands.r_min:.3f} ... {summary.bands.r_max:.3f} | {m.completed} | "
        f"{m.bound14_margin:.4f} | "
        + _clearance(m.min_obstacle_clearance)
        + f" | {'-' if lateral is None else f'{lateral:.1e}'} | {qp['completed']} | "
        f"{qp_band:.4f} | "
        + _clearance(qp["min_obstacle_clearance"])
        + f" | {'-' if qp_lateral is None else f'{qp_lateral:.1e}'} | "
        + (f"`{written[-1].relative_to(results)}`" if len(written) > 1 else "-")
        + " |"
    )


def _clearance(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _spectrum_lag(problem: Problem, out: Path, progress: bool) -> list[SpectrumAtLag]:
    """The error spectrum against the base lag (:func:`spectrum_against_lag`), written
    into ``out`` (JSON and a figure)."""
    from mmopt.plots import fig_spectrum_against_lag

    runs = spectrum_against_lag(problem, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "spectrum_lag.json", [r.to_dict() for r in runs])
    fig = fig_spectrum_against_lag(runs, problem.rates.odometry_hz)
    save_figure(fig, out / "spectrum_lag.png", 110)
    return runs


def _escape_section(problem: Problem, out: Path) -> str:
    """The escape's stalls against its tolerance (:mod:`mmopt.verify.escape`), written into
    ``out``, and its conclusion for ``results/summary.md``."""
    study = escape_study(problem, workers=1)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "escape.json", study.to_dict())
    write_text(out / "escape.md", escape_markdown(study))
    save_figure(escape_figure(study), out / "escape.png", 110)
    rows = ", ".join(
        f"tol {t:g}: {study.longest(t, 'paper_rates'):.0f} s" for t in study.tolerances
    )
    need = study.needed("paper_rates")
    return (
        f"The longest stall found by eq. (6)'s saddle at the problem's rates ({study.seeds} "
        f"shooting seeds per tolerance, each replayed {study.long_replay_s:g} s): {rows}. "
        + (
            f"To leave within {study.within_s:g} s the paper's robot needs `[escape] tol` "
            f">= {need:g} of V_max (no longer stall found from there on); the default, 1e-9, "
            "is the paper's exact cancellation."
            if need is not None
            else f"No tolerance studied keeps every stall found under {study.within_s:g} s."
        )
        + f" (`{out.parent.name}/escape/escape.md`, figure `escape.png`)"
    )


def _paper_section(paper: ProblemOutcome | None) -> list[str]:
    """The summary's section on the paper's experiment (none without it)."""
    text: list[str] = []
    if paper is not None and paper.claims is not None:
        text += [
            f"## The paper's experiment (`problems/{PAPER_PROBLEM}`)",
            "",
            paper.claims,
            "",
            f"Figures: `{paper.name}/reactive/` (paper rates) and "
            f"`{paper.name}/reactive_ideal/` (ideal rates). The run in 3D, in the browser: "
            f"`{paper.name}/reactive/replay3d.html`.",
            "",
        ]
        if paper.escape is not None:
            text += ["### The escape's stalls", "", paper.escape, ""]
    return text


def _tables(outcomes: Sequence[ProblemOutcome]) -> list[str]:
    """The summary's tables of the time-optimal baselines and of the three controllers."""
    text: list[str] = []
    text += [
        "## Time-optimal baselines (toppra)",
        "",
        "T*: the run's whole-body path retimed under the robot's limits; T*_g: the gripper "
        "path alone under the Cartesian limits of `[timeopt]`. Then the same problem with "
        '`v0_profile = "toppra"` (the virtual vehicle\'s nominal speed from the gripper '
        "path's time-optimal profile). Details and s(t) figures: `<problem>/timeopt/`. "
        "The last column: the constant-v0 run's peak over the limit of T*'s it goes "
        "furthest past (the simulated arms limit joint speeds only): above 1, T* is the "
        "least time of a robot that keeps every limit, not a lower bound on that run.",
        "",
        "| problem | T_final [s] | T* [s] | T_final/T* | T*_g [s] | T_final/T*_g "
        "| v0(s): T_final [s] | max error [cm] (const / v0(s)) "
        "| eq. (14) margin [m] (const / v0(s)) | eq. (15) margin [m] (const / v0(s)) "
        "| run's peak over a T* limit |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        *(o.timeopt_row for o in outcomes if o.timeopt_row is not None),
        "",
    ]
    text += [
        "## Three controllers",
        "",
        "The reactive, the QP and the MPC controller on each problem at its rates (the "
        "cross-checks: `<problem>/crosscheck/crosscheck.md`): T_final over the reactive "
        "run's whole-body time-optimal T*, one bound for the three; eq. (14)'s margin "
        "(>= 0: the bands held); the least obstacle clearance (R_L held above the "
        "problem's R_L); each controller's tick, median and 99th percentile, timed where "
        "the loop calls it; its solver failures.",
        "",
        "| problem | controller | completed | T_final [s] | T_final/T* | max error [cm] | "
        "eq. (14) margin [m] | clearance [m] | tick median [ms] | tick p99 [ms] | failures |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        *(row for o in outcomes for row in o.controller_rows),
        "",
    ]
    return text


def _robots_table(outcomes: Sequence[ProblemOutcome]) -> list[str]:
    """The summary's table of every problem's robot and what its runs kept."""
    text: list[str] = []
    text += [
        "## Every robot",
        "",
        "Each problem's robot (`mmopt robot`; joints, limits and the derived bands in "
        "`<problem>/robot/robot.json`) and what its own run at the problem's rates kept: "
        "eq. (14)'s margin (>= 0: the bands held), the least obstacle clearance (R_L "
        "held above the problem's R_L) and, on a differential base, the largest speed of "
        "its axle across its heading. Then the same for the QP controller's run (the "
        "cross-check's), whose bands are hard constraints: its band margin is the least of "
        "rho - R_min and R_max - d over the run.",
        "",
        "| problem | arm | base | joints | reach [m] | bands [m] | completed | eq. (14) "
        "margin [m] | clearance [m] | lateral speed [m/s] | QP: completed | QP: band "
        "margin [m] | QP: clearance [m] | QP: lateral speed [m/s] | workspace |",
        "|---|---|---|---:|---:|---|---|---:|---:|---:|---|---:|---:|---:|---|",
        *(o.robot_row for o in outcomes if o.robot_row is not None),
        "",
    ]
    return text


def reproduce(
    problems_dir: Path = Path("problems"),
    results: Path = Path("results"),
    ideal_hz: float = 1000.0,
    progress: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
) -> Path:
    """Regenerate the canonical results: every problem file, and the paper's claims.

    Each ``problems/*.toml`` is reproduced by :func:`reproduce_problem`, ``workers`` of them
    at once in local processes, or as jobs of the Dask cluster at ``scheduler`` (whose
    workers write into ``results``: a folder they share); every sweep file of ``sweeps/``
    (beside ``problems_dir``) is run into ``results/sweeps/<name>/``;
    ``results/summary.md`` puts each paper claim beside the measured figure. Returns the
    summary's path.
    """
    files = sorted(problems_dir.glob("*.toml")) if problems_dir.is_dir() else []
    if not files:
        what = "a folder of problem files" if problems_dir.is_dir() else "a folder"
        raise ConfigError("--problems", str(problems_dir), f"{what} (*.toml); there is none")
    check_workers(workers, "--workers")
    if scheduler is not None:
        check_scheduler(scheduler)
    if missing := missing_extras():  # refused before any work, not after a problem's run
        lacking = "; ".join(f"{m}, for {why}" for m, why in missing.items())
        raise MmoptError(f'the canonical results need {lacking}: pip install -e ".[reproduce]"')
    sweeps = _sweep_files(problems_dir.parent / "sweeps")
    check_files(files, sweeps)  # a bad file refused in seconds, before any work
    results.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    outcomes, sweep_lines, job_seconds = _each_job(
        files, sweeps, results, ideal_hz, progress, workers, scheduler
    )
    paper = next((o for o in outcomes if o.claims is not None), None)
    text = ["# mmopt results", "", "Regenerated by `mmopt reproduce`.", ""]
    at = len(text) - 1  # where the timing goes, once the sweeps have run
    text += _paper_section(paper)
    text += ["## Every problem", "", *(o.section for o in outcomes), ""]
    text += _tables(outcomes)
    text += _robot_section(results, paper.bands if paper is not None else None)
    text += _robots_table(outcomes)
    text += _sweep_lines(sweep_lines)
    t_all = time.perf_counter() - t0
    names = [f"`{f.stem}`" for f in files] + [f"sweep `{f.stem}`" for f in sweeps]
    processes = min(workers, len(names))
    where = f"{processes} process{'es' * (processes > 1)}"
    if scheduler is not None:
        where = f"the Dask cluster at {scheduler}"
    text[at:at] = [
        f"It took {t_all / 60:.1f} min on {where}: the "
        f"problems and the sweeps, each one process's job, {sum(job_seconds) / 60:.1f} min "
        "added up (one process's time for them, one after another: "
        + ", ".join(f"{n} {t / 60:.1f}" for n, t in zip(names, job_seconds, strict=True))
        + ").",
        "",
    ]
    summary = results / "summary.md"
    write_text(summary, "\n".join(text))
    write_page(results / "index.html", "mmopt results", _linked("\n".join(text), results))
    return summary


def _linked(markdown: str, results: Path) -> str:
    """``markdown`` with each file or folder it names in backticks (``paper/verify/x.md``)
    made a link, to the page's HTML twin where there is one: the index of ``results``."""
    import re

    def link(match: re.Match[str]) -> str:
        name = match.group(1)
        target = results / name
        if not target.exists():
            return match.group(0)
        html = target.with_suffix(".html")
        shown = html if target.suffix == ".md" and html.exists() else target
        return f"[`{name}`]({shown.relative_to(results).as_posix()})"

    return re.sub(r"`([\w.-]+(?:/[\w.-]*)+)`", link, markdown)


def check_files(files: Sequence[Path], sweeps: Sequence[Path]) -> None:
    """Load every problem file and every sweep file (with its base problem and axes), as
    the jobs will: the first that is not valid raises its error (naming the file, the
    field, the value), before any work. Their warnings are the runs' to give, once."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for file in files:
            load_problem(file)
        for file in sweeps:
            load_sweep(file)


def _or_failure(file: Path, outcome: Callable[[], ProblemOutcome]) -> ProblemOutcome:
    """``outcome()``, or, if it raises, a section that says what failed: one problem's
    failure is recorded in the summary and the others go on."""
    try:
        return outcome()
    except Exception as err:
        return ProblemOutcome(file.name, f"- `{file.name}`: failed: {type(err).__name__}: {err}")


def _each_job(
    files: list[Path],
    sweeps: list[Path],
    results: Path,
    ideal_hz: float,
    progress: bool,
    workers: int,
    scheduler: str | None = None,
) -> tuple[list[ProblemOutcome], list[str], list[float]]:
    """:func:`reproduce_problem` of each problem file and :func:`reproduce_sweep` of each
    sweep file, in ``workers`` local processes (:mod:`mmopt.parallel`; 1: in this process,
    with each one's own bars; else one bar of jobs) or on the Dask cluster at
    ``scheduler`` (a job a killed worker held runs again on another): the problems'
    outcomes in the files' order, the sweeps' lines, and each job's time [s] (the
    problems', then the sweeps').
    A problem that fails is a section that says what failed. The paper's problem starts
    first: it does the most (its run at ideal rates, the spectrum's lags and the escape
    study besides), and started last it would leave the other workers idle at the end; the
    sweeps, the smallest jobs, come last, where they fill the workers' ends."""
    workers = min(workers, len(files) + len(sweeps))
    if scheduler is not None:
        workers = 2  # (remote jobs: none runs in this process, each has no bars of its own)
    own_bars = progress and workers == 1
    order = sorted(range(len(files)), key=lambda i: files[i].name != PAPER_PROBLEM)
    jobs = [Job(reproduce_problem, (files[i], results, ideal_hz, own_bars)) for i in order]
    # a sweep in a worker process runs there (a worker starts no processes of its own)
    sweep_workers = 1 if workers > 1 else None
    jobs += [Job(reproduce_sweep, (f, results, own_bars, sweep_workers)) for f in sweeps]
    bar = None
    if progress and not own_bars:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), unit="job", desc="reproduce")
    out: list[ProblemOutcome | None] = [None] * len(files)
    lines = [""] * len(sweeps)
    seconds = [0.0] * len(jobs)
    try:
        with closing(executor(workers, scheduler, len(jobs))(jobs)) as each:
            for done in each:
                if done.index < len(files):
                    i = order[done.index]
                    out[i] = _or_failure(files[i], done.result)
                else:
                    i = done.index
                    lines[i - len(files)] = _sweep_or_failure(sweeps[i - len(files)], done.result)
                seconds[i] = done.seconds
                if bar is not None:
                    bar.update()
    finally:
        if bar is not None:
            bar.close()
    return [o for o in out if o is not None], lines, seconds


def _sweep_or_failure(file: Path, line: Callable[[], str]) -> str:
    """``line()``, or, if the sweep raises, its line saying what failed: a failed sweep
    keeps its line in the summary and the others go on."""
    try:
        return line()
    except Exception as err:
        return f"- `{file.name}`: failed: {type(err).__name__}: {err}"


def _against_same_prior(checked: Verification) -> str:
    """The searches' best ratio to "random, same prior" in words, and whether the aim of
    :data:`~mmopt.verify.results.AIM` in both units is reached."""
    ratios = [(w, r) for w, r in checked.against_same_prior() if r.value is not None]
    if not ratios:
        return "against random, same prior: no ratio (nothing found, or ours not on half its seeds)"
    where, best = max(ratios, key=lambda wr: min(wr[1].value or 0.0, wr[1].seconds or 0.0))
    at = "at least " if best.lower_bound else ""
    met = [w for w, r in ratios if r.reaches(AIM)]
    half = [w for w, r in ratios if r.reaches_in_rollouts_only(AIM)]
    return (
        f"against random, same prior: best {at}{best.value:.3g}x in rollouts, {at}"
        + ("-" if best.seconds is None else f"{best.seconds:.3g}x")
        + f" in seconds ({best.method}, {where}); the {AIM:g}x aim in both units "
        + (f"reached by {', '.join(met)}" if met else "not reached")
        + (f" (in rollouts only: {', '.join(half)})" if half else "")
    )


def _loop_verdicts(checked: Verification) -> str:
    """Each loop's trap verdict and bounds violated, e.g. "at the problem's rates: no 30 s
    trap not found..., bounds violated: bound15; at ideal rates: ..."."""
    parts = []
    for key, loop in LOOPS.items():
        trap = checked.no_trap[key].verdict
        broken = [k for k, v in checked.bounds.items() if v.loops[key].verdict is Verdict.VIOLATED]
        parts.append(
            f"at {loop.title}: no 30 s trap {trap}, bounds violated {', '.join(broken) or 'none'}"
        )
    return "; ".join(parts)
