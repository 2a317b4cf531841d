"""The canonical results (``mmopt reproduce``): every problem run, cross-checked, verified
and retimed, the robot's workspace, the sweeps, and the paper's claims set beside what the
runs measured (``results/summary.md``)."""

from __future__ import annotations

import importlib.util
import shutil
import time
from collections.abc import Callable, Sequence
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.crosscheck import Crosscheck, crosscheck
from mmopt.errors import ConfigError, MmoptError
from mmopt.experiment import (
    RunResult,
    SpectrumAtLag,
    TimeOptReport,
    paper_observations,
    run_problem,
    spectrum_against_lag,
    time_optimal_report,
)
from mmopt.htmlpage import write_page
from mmopt.io import save_figure, write_json, write_text
from mmopt.parallel import Job, check_scheduler, check_workers, executor
from mmopt.params import Bands
from mmopt.problem import Problem, load_problem
from mmopt.render import render
from mmopt.robot.workspace import reach, workspace_grid
from mmopt.robot_report import RobotSummary, write_robot
from mmopt.sim.metrics import RunMetrics
from mmopt.sweep import load_sweep, run_sweep
from mmopt.verify.escape import EscapeStudy, escape_study
from mmopt.verify.escape import figure as escape_figure
from mmopt.verify.escape import markdown as escape_markdown
from mmopt.verify.report import verify
from mmopt.verify.results import AIM, Verification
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


def _sweep_files(sweeps_dir: Path) -> list[Path]:
    return sorted(sweeps_dir.glob("*.toml")) if sweeps_dir.is_dir() else []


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
class PaperRun:
    """What the paper's problem adds to ``results/summary.md``: its claims measured.

    Attributes:
        observations: What the paper reports, measured on its run
            (:func:`~mmopt.experiment.paper_observations`).
        ideal: The run at ideal rates (every loop at ``ideal_hz`` [Hz]).
        lags: The error spectrum's peak against the base lag.
        escape: The escape's stalls against its tolerance (:func:`escape_study`).
    """

    observations: dict[str, Any]
    ideal: RunMetrics
    ideal_hz: float
    lags: tuple[SpectrumAtLag, ...]
    escape: EscapeStudy


@dataclass(frozen=True)
class ProblemOutcome:
    """One problem file's results, as ``results/summary.md`` shows them.

    Attributes:
        file: The problem file's name. problem: The problem.
        arm: The arm's class in the run. metrics: The run's metrics.
        lateral_speed: Its base's largest speed across its heading [m/s] (None:
            holonomic).
        cross: The cross-check of the three controllers.
        timeopt: The time-optimal baselines.
        checked: The verification.
        robot: The robot's summary; workspace: its figure, relative to the results (None:
            an arm without one).
        paper: The paper's claims measured (its problem only).
    """

    file: str
    problem: Problem
    arm: str
    metrics: RunMetrics
    lateral_speed: float | None
    cross: Crosscheck
    timeopt: TimeOptReport
    checked: Verification
    robot: RobotSummary
    workspace: str | None
    paper: PaperRun | None = None

    #: A problem that ran (a :class:`ProblemFailure` did not).
    ran = True

    @property
    def stem(self) -> str:
        return Path(self.file).stem

    @property
    def qp_band_margin(self) -> float:
        """The QP controller's run's least band margin: the least of rho - R_min and
        R_max - d over the run [m]."""
        qp, bands = self.cross.side("qp"), self.problem.bands
        return min(qp["min_rho_gb"] - bands.r_min, bands.r_max - qp["max_d_gb"])


@dataclass(frozen=True)
class ProblemFailure:
    """A problem file that did not run: ``line``, its line of the summary (refused on
    purpose, or failed, with the error)."""

    file: str
    line: str
    ran = False


def reproduce_problem(
    file: Path, results: Path, ideal_hz: float = 1000.0, progress: bool = False
) -> ProblemOutcome | ProblemFailure:
    """One problem file's canonical results: its run in ``results/<name>/reactive/``, its
    cross-check, time-optimal baselines, verification and robot beside it, and, for the
    paper's problem, its run at ideal rates and the paper's claims."""
    try:
        res = run_problem(
            file,
            results / file.stem / "reactive",
            progress=progress,
            replay3d=file.name == PAPER_PROBLEM,
        )
    except ConfigError as err:  # a problem refused on purpose (documented in its file)
        return ProblemFailure(file.name, f"- `{file.name}`: refused: {err}")
    cross = crosscheck(res.problem, results / file.stem / "crosscheck", progress=progress)
    topt = time_optimal_report(res, results / file.stem / "timeopt", progress=progress)
    # One process per problem: ``mmopt reproduce --workers`` runs the problems side by side.
    checked = verify(res.problem, results / file.stem / "verify", progress=progress, workers=1)
    summary, written = write_robot(res.problem, results / file.stem / "robot")
    paper = None
    if file.name == PAPER_PROBLEM:
        paper = _paper_run(res, results / res.problem.name, ideal_hz, progress)
    return ProblemOutcome(
        file=file.name,
        problem=res.problem,
        arm=str(res.trace.info["arm"]),
        metrics=res.metrics,
        lateral_speed=res.trace.max_lateral_speed(),
        cross=cross,
        timeopt=topt,
        checked=checked,
        robot=summary,
        workspace=written[-1].relative_to(results).as_posix() if len(written) > 1 else None,
        paper=paper,
    )


def _paper_run(res: RunResult, out: Path, ideal_hz: float, progress: bool) -> PaperRun:
    """The paper's claims measured on its run ``res``, the runs they need written into
    ``out``: at ideal rates, at several base lags, and the escape's stalls."""
    problem = res.problem
    ideal = run_problem(
        problem.with_ideal_rates(ideal_hz), out / "reactive_ideal", progress=progress
    )
    obs = paper_observations(res.trace, problem)
    write_json(out / "observations.json", obs)
    lags = _spectrum_lag(problem, out / "spectrum_lag", progress)
    return PaperRun(
        obs, ideal.metrics, ideal_hz, tuple(lags), _escape_study(problem, out / "escape")
    )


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


def _escape_study(problem: Problem, out: Path) -> EscapeStudy:
    """The escape's stalls against its tolerance (:mod:`mmopt.verify.escape`), written
    into ``out``."""
    study = escape_study(problem, workers=1)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "escape.json", study.to_dict())
    write_text(out / "escape.md", escape_markdown(study))
    save_figure(escape_figure(study), out / "escape.png", 110)
    return study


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
    ran = [o for o in outcomes if isinstance(o, ProblemOutcome)]
    paper = next((o for o in ran if o.paper is not None), None)
    bands = paper.problem.bands if paper is not None else Bands()
    workspace = write_workspace(results / "robot", bands).relative_to(results).as_posix()
    names = [f"`{f.stem}`" for f in files] + [f"sweep `{f.stem}`" for f in sweeps]
    processes = min(workers, len(names))
    where = f"{processes} process{'es' * (processes > 1)}"
    if scheduler is not None:
        where = f"the Dask cluster at {scheduler}"
    text = render(
        "summary.md.j2",
        took=(
            time.perf_counter() - t0,
            where,
            tuple(zip(names, job_seconds, strict=True)),
            sum(job_seconds),
        ),
        paper=paper,
        paper_file=PAPER_PROBLEM,
        outcomes=outcomes,
        reach=reach(),
        workspace=workspace,
        sweeps=sweep_lines,
        loops=LOOPS,
        paper_rates=PAPER_RATES.key,
        aim=AIM,
    )
    summary = results / "summary.md"
    write_text(summary, text)
    write_page(results / "index.html", "mmopt results", _linked(text, results))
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


def _or_failure(
    file: Path, outcome: Callable[[], ProblemOutcome | ProblemFailure]
) -> ProblemOutcome | ProblemFailure:
    """``outcome()``, or, if it raises, a line that says what failed: one problem's
    failure is recorded in the summary and the others go on."""
    try:
        return outcome()
    except Exception as err:
        return ProblemFailure(file.name, f"- `{file.name}`: failed: {type(err).__name__}: {err}")


def _each_job(
    files: list[Path],
    sweeps: list[Path],
    results: Path,
    ideal_hz: float,
    progress: bool,
    workers: int,
    scheduler: str | None = None,
) -> tuple[list[ProblemOutcome | ProblemFailure], list[str], list[float]]:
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
    out: list[ProblemOutcome | ProblemFailure | None] = [None] * len(files)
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
