"""``mmopt verify``: run the searches on a problem, write verification.{json,md,html}.

Properties checked (each with its verdict: violated, with the replayed counterexample, or
not found within the budget):

- ``feasible_path``: the path is feasible (:mod:`mmopt.verify.feasibility`); a violation
  names where it fails.
- ``no_deadlock``: no equilibrium of the reactive closed loop short of the path's end
  (Theorem 4.3; :mod:`mmopt.verify.deadlock`), searched over ``seeds`` seeds by
  multistart IPOPT and by the region enumeration run as a search (s in a seeded order,
  :func:`mmopt.verify.regions.search_by_regions`), with the random-sampling and
  dual-annealing baselines on the same budget: success over the seeds, the median number
  of evaluations to the first counterexample and random's over each of ours
  (:class:`~mmopt.verify.results.Ratio`); and by enumerating the laws' regions
  (:mod:`mmopt.verify.regions`), exact in the base position at each sampled s; "holds:
  proven for every s" where the saturated-gain argument covers the whole path
  (:func:`mmopt.verify.regions.every_s_proof`).
- ``no_trap``: no initial state from which the reactive loop hardly progresses over 30 s
  and still has not moved on after ``LONG_REPLAY`` (:mod:`mmopt.verify.trap`, and by
  multiple shooting, :mod:`mmopt.verify.shooting`), against random initial states; stalls
  that end are reported as such.
- ``no_qp_trap``: the same for the QP controller's loop (:mod:`mmopt.verify.qp_loop`).
- ``no_mpc_trap``, ``mpc_bounds``: the MPC controller's loop, its traps by the same search
  and its bounds from random states, small budgets (:mod:`mmopt.verify.mpc_loop`).
- ``bounds``: clearance, Theorem 2.1, eq. (14), eq. (15) (:mod:`mmopt.verify.bounds`).

Every search reports how much of its space it started from (:mod:`mmopt.verify.coverage`);
what is not searched yet is listed in every report (``NOT_YET``).
"""

from __future__ import annotations

import inspect
import math
import os
import sys
import time
from dataclasses import fields, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.control.mpc import MPCController
from mmopt.errors import ConfigError, MmoptError
from mmopt.parallel import Finished, Job, check_workers, run_all
from mmopt.problem import Problem, load_problem
from mmopt.sim.loop import check_memory, simulate
from mmopt.sim.metrics import compute_metrics
from mmopt.verify import render
from mmopt.verify.bounds import (
    FOCUS_WIDTH,
    REPLAY_HZ,
    focused,
    own_margins,
    restart_own_run,
    search_bounds,
)
from mmopt.verify.bounds import PROPERTIES as BOUND_PROPERTIES
from mmopt.verify.budgets import CASE_BYTES, Budgets, largest_loop
from mmopt.verify.coverage import coverage
from mmopt.verify.deadlock import baseline_annealing, baseline_random, search_equilibria
from mmopt.verify.estimate import estimate, trials
from mmopt.verify.feasibility import path_feasibility
from mmopt.verify.mpc_loop import MPC_BATCH, MPC_BUDGET, MPC_ELITE, MPC_SEEDS, bound_rollouts
from mmopt.verify.qp_loop import REPLAY_HORIZON as QP_REPLAY_HORIZON
from mmopt.verify.qp_loop import SWEEP_CELLS, explain_stop, search_qp_traps_together, sweep_cells
from mmopt.verify.regions import enumeration_report, search_by_regions
from mmopt.verify.results import (
    LONG_REPLAY,
    BoundCounterexample,
    BoundProperty,
    BoundVerdict,
    Deadlock,
    DeadlockCounterexample,
    Enumeration,
    Feasibility,
    MethodSummary,
    MPCBoundRun,
    MPCBoundVerdict,
    OwnRun,
    QPTrapCounterexample,
    QPTrapVerdict,
    Ratio,
    SearchRun,
    Stall,
    TrapCounterexample,
    TrapVerdict,
    Verdict,
    Verification,
)
from mmopt.verify.rollouts import (
    IDEAL_RATES,
    LOOPS,
    PAPER_RATES,
    Loop,
    replay_command,
    set_options,
)
from mmopt.verify.search import METHODS
from mmopt.verify.shooting import search_traps_shooting_in
from mmopt.verify.trap import replay_many as trap_replay_many
from mmopt.verify.trap import search_traps_together

NOT_YET = [
    "bound violations by multiple shooting (the trap search has it; the bound searches are "
    "cross-entropy searches over batched rollouts)",
    "parameter ranges and obstacle placements in the deadlock searches (multistart IPOPT "
    "and the region enumeration take the file's own values; the trap and bound searches "
    "vary them, multiple shooting the obstacle placements only)",
    "the QP controller's loop by multiple shooting (its trap searches roll the loop out: "
    "cross-entropy and random states on a small budget, and a sweep of the grid's cells)",
]


def _loop_trap_verdict(
    problem: Problem,
    done: dict,
    search: str,
    seeds: int,
    budget: int,
    definition: str,
    sweep: str | None = None,
    explain: bool = False,
) -> QPTrapVerdict:
    """A controller loop's trap verdict from its searches' results in ``done``: the jobs
    ``search`` (cross-entropy and random, by seed) and, where given, ``sweep`` (the cells'
    sweep, by seed); with ``explain``, the first stop explained (:func:`explain_stop`: the
    QP controller's rows)."""
    ours: list[SearchRun[QPTrapCounterexample]] = [
        done[search, "cross-entropy", seed] for seed in range(seeds)
    ]
    rand = [done[search, "random", seed] for seed in range(seeds)]
    swept = [] if sweep is None else [done[sweep, seed] for seed in range(seeds)]
    every = ours + rand + swept
    hits = [c for r in every if (c := r.counterexample) is not None]
    baselines = [MethodSummary.of(rand, budget=budget)] + (
        [MethodSummary.of(swept)] if sweep is not None else []
    )
    return QPTrapVerdict(
        verdict=Verdict.VIOLATED if hits else Verdict.NOT_FOUND,
        definition=definition,
        search=MethodSummary.of(ours, budget=budget) if seeds else NOT_RUN,
        baselines=tuple(baselines) if seeds else (),
        best_score=min((math.inf if r.best is None else r.best for r in every), default=math.nan),
        counterexample=hits[0] if hits else None,
        coverage=coverage(problem, [r.visited for r in every if r.visited is not None]),
        stop=explain_stop(problem, hits[0].s, np.array(hits[0].b)) if hits and explain else None,
    )


def _qp_verdict(
    problem: Problem, done: dict, suffix: str, qp_seeds: int, qp_budget: int
) -> QPTrapVerdict:
    """The QP loop's verdict from its searches' results in ``done`` (the jobs ``"qp
    traps" + suffix`` and ``"qp sweep" + suffix``), its first stop explained."""
    definition = (
        "a state inside the QP's constraints from which the QP controller's loop comes to a "
        f"stop: over the last 10 s of a {QP_REPLAY_HORIZON:g} s replay (the problem's solver) "
        "the reference advances less than 1 % of what those 10 s allow"
    )
    search, sweep = "qp traps" + suffix, "qp sweep" + suffix
    return _loop_trap_verdict(problem, done, search, qp_seeds, qp_budget, definition, sweep, True)


def _mpc_verdict(problem: Problem, done: dict, seeds: int, budget: int) -> QPTrapVerdict:
    """The MPC loop's trap verdict from its searches' results in ``done`` (no sweep)."""
    definition = (
        "a state inside the QP's obstacle margin from which the MPC controller's loop comes "
        f"to a stop: over the last 10 s of a {QP_REPLAY_HORIZON:g} s replay the reference "
        "advances less than 1 % of what those 10 s allow"
    )
    return _loop_trap_verdict(problem, done, "mpc traps", seeds, budget, definition)


def _mpc_bounds(results: list[MPCBoundRun]) -> MPCBoundVerdict:
    """The MPC loop's bound verdict from its seeds' rollouts (:func:`bound_rollouts`)."""
    hits = [c for r in results if (c := r.counterexample) is not None]
    n = sum(r.rollouts for r in results)
    return MPCBoundVerdict(
        verdict=Verdict.VIOLATED if hits else Verdict.NOT_FOUND,
        method=results[0].method.split(",")[0] + f", {n} rollouts in all" if results else "none",
        rollouts=n,
        worst_band_margin=min(r.worst_band_margin for r in results),
        worst_clearance_margin=min(r.worst_clearance_margin for r in results),
        counterexample=min(hits, key=lambda c: min(c.band_margin, c.clearance_margin))
        if hits
        else None,
    )


def not_covered_on(problem: Problem) -> list[str]:
    """What the searches cannot cover on ``problem``'s robot, in words (the report's list
    of what is not searched yet)."""
    out = []
    if problem.robot.base == "differential":
        out.append(
            "a differential base's own kinematics in the CasADi mirror (multiple shooting, "
            "the deadlock search and the region enumeration move the driven point as a "
            "holonomic base, which it is while no wheel limit binds; every candidate is "
            "replayed in the loop that runs, the unicycle with it), and its heading as a "
            "search dimension (every start takes the problem's heading)"
        )
    return out


#: What a trap is, as the reports say it.
TRAP_DEFINITION = (
    "a state from which the reference moves less than 1 % of v0 T over "
    f"the whole horizon T = 30 s (a stall) and has not moved on {LONG_REPLAY:g} s later "
    "(a trap)"
)

#: The trap searches' baseline with their prior (module docstring of :mod:`.trap`).
SAME_PRIOR_TRAPS = "uniform random initial states (random, same prior)"
BOUND_NAMES = {
    "clearance": "obstacle clearance >= R_L",
    "thm21": "Theorem 2.1 (inside R_L the distance never decreases)",
    "bound14": "eq. (14) band bound on the gripper",
    "bound15": "eq. (15) tracking-error bound",
}


def _versions() -> dict[str, str]:
    out = {}
    for pkg in ("mmopt", "numpy", "scipy", "casadi"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            continue
    return out


class _Progress:
    """A tqdm bar of the searches done (or nothing); ``step(finished)`` ticks it."""

    def __init__(self, total: int, name: str, enabled: bool) -> None:
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit="search", desc=f"verify {name}", leave=False)

    def __call__(self, finished: Finished) -> None:
        if self.bar is not None:
            self.bar.update()
            if self.bar.total is not None and self.bar.n >= self.bar.total:
                self.bar.close()


def _trap_verdict(
    problem: Problem,
    loop: Loop,
    seeds: int,
    traps: list[SearchRun[Stall]],
    rand: list[SearchRun[Stall]],
    shots: list[SearchRun[Stall]],
    trap_budget: int,
    shooting_budget: int,
) -> TrapVerdict:
    """The verdict of the trap searches in ``loop`` (``traps``, the random baseline
    ``rand`` and multiple shooting ``shots``, a result per seed), each stall found
    replayed for ``LONG_REPLAY`` to tell a long stall from a trap."""
    cover = coverage(problem, [r.visited for r in traps + rand if r.visited is not None])
    found = []
    stalls = [c for t in traps + shots if (c := t.counterexample) is not None]
    # a stall that long may still end: say whether it does (their replays run together)
    cases = [problem.with_fields(c.parameters) for c in stalls]
    s0, b0 = np.array([c.s for c in stalls]), np.array([c.b for c in stalls])
    longer = trap_replay_many(cases, loop, s0, b0.reshape(-1, 2), LONG_REPLAY) if stalls else []
    for c, later in zip(stalls, longer, strict=True):
        # The replay command runs the long replay: it prints the verdict ("a trap", or "no
        # trap" for a stall that ends) and the stall's length.
        more = f" --horizon {LONG_REPLAY:g}"
        command = replay_command(problem, loop, c.s, c.b, None, set_options(c.parameters), more)
        found.append(TrapCounterexample.after(c, later, command))
    permanent = [c for c in found if not c.ends_within_long_replay]
    longest = max(found, key=lambda c: c.stall_s, default=None)
    t_ours = MethodSummary.of(traps, budget=trap_budget)
    t_rand = MethodSummary.of(rand, budget=trap_budget, method=SAME_PRIOR_TRAPS)
    t_shots = MethodSummary.of(shots, budget=shooting_budget) if shots else None
    ratios = tuple(Ratio.of(m, t_rand) for m in (t_ours, t_shots) if m is not None)
    if permanent:
        verdict = Verdict.VIOLATED
    elif found:
        verdict = Verdict.LONG_STALLS
    else:
        verdict = Verdict.NOT_FOUND
    return TrapVerdict(
        verdict=verdict,
        loop=loop.describe(problem),
        seeds=seeds,
        search=t_ours,
        baselines=(t_rand,),
        counterexample=permanent[0] if permanent else longest,
        stalls_found=len(found),
        stalls_ending=len(found) - len(permanent),
        coverage=cover,
        longest_stall_s=None if longest is None else longest.stall_s,
        shooting=t_shots,
        ratios=ratios,
        prior="uniform over the admissible initial states (and the ranges): the "
        "cross-entropy search's first round and restarts are drawn so (its later rounds "
        "start where its slowest rollouts ended, and from its refitted Gaussian), as are "
        "multiple shooting's starts, so uniform random initial states are also random, "
        "same prior",
    )


def _bound_verdict(
    problem: Problem,
    prop: str,
    loop: Loop,
    seeds: int,
    runs: dict[str, list[SearchRun[BoundCounterexample]]],
    restarts: SearchRun[BoundCounterexample],
    own_margin: float | None,
    budget: int,
) -> BoundVerdict:
    """The verdict of the searches for a violation of ``prop`` in ``loop``: ``runs`` by
    method (cross-entropy, random with its prior, uniform random; a result per seed), and
    ``restarts``, the problem's own run restarted (:func:`restart_own_run`), whose own
    margin in this loop is ``own_margin``."""
    every = [*(r for m in METHODS for r in runs[m]), restarts]
    cover = coverage(problem, [x.visited for x in every if x.visited is not None])
    hits = [c for x in every if (c := x.counterexample) is not None]
    margins = [x.best for x in every if x.best is not None]
    ours, prior, rand = (MethodSummary.of(runs[m], budget=budget) for m in METHODS)
    return BoundVerdict(
        verdict=Verdict.VIOLATED if hits else Verdict.NOT_FOUND,
        loop=loop.describe(problem, REPLAY_HZ if loop.ideal_hz is not None else None),
        seeds=seeds,
        worst_margin=min(margins) if margins else None,
        search=ours,
        baselines=(prior, rand, MethodSummary.of([restarts])),
        counterexample=hits[0] if hits else None,
        coverage=cover,
        own_run=OwnRun(LOOPS[loop.key].title, own_margin),
        ratios=(Ratio.of(ours, prior), Ratio.of(ours, rand)),
        prior=(
            f"bases within {FOCUS_WIDTH * 100:g} cm of the nearest obstacle's R_L (the "
            "search's first round and restarts, and a fifth of each refitted round)"
            if focused(problem, prop)
            else "uniform over the admissible initial states: random, same prior is uniform "
            "random here"
        ),
    )


def _group(name: tuple[Any, ...] | str) -> str:
    """A job's search, its loop named if it has one: "bounds paper_rates", "deadlock"."""
    if isinstance(name, str):
        return name
    return " ".join(str(x) for x in name[:2] if isinstance(x, str))


def own_run_restarted(
    problem: Problem, loop: Loop
) -> tuple[dict[str, float | None], dict[str, SearchRun[BoundCounterexample]]]:
    """The margins of the problem's own run in ``loop`` and that run restarted
    (:func:`~mmopt.verify.bounds.restart_own_run`), from one simulation of it: a job of
    the searches', not a run before they start."""
    trace = simulate(loop.of(problem))
    margins = own_margins(compute_metrics(trace, problem), problem)
    return margins, restart_own_run(problem, loop, trace)


#: A search that did not run (the QP controller's loop on a robot it cannot drive).
NOT_RUN = MethodSummary("not run", 0, 0, None, ())


def _jobs(problem: Problem, b: Budgets) -> dict[tuple[Any, ...] | str, Job]:
    """Every search of :func:`verify` by name, the longest first (the searches in the
    problem's loop, then ...), so that the workers end together. The rollout searches of a
    loop run in step (:func:`~mmopt.verify.search.minimise_together`: one closed loop for
    many searches' rounds), a loop's bound searches (every seed, property and method) in
    one job and its trap searches (the cross-entropy search's seeds and the random
    baseline's) in another: seeds batched into one closed loop cost less than spread over
    processes (the loop's cost per tick is mostly its own, not its cases'), and the other
    searches, a seed a job, fill the other workers."""
    p, qp_seeds, qp_budget, budget = problem, b.qp_seeds, b.qp_budget, b.budget
    jobs: dict[tuple[Any, ...] | str, Job] = {}
    for key in sorted(LOOPS, key=lambda k: LOOPS[k].ideal_hz is not None):
        loop = LOOPS[key]
        bound_seeds = list(range(b.loop_seeds(key, bounds=True)))
        jobs["bounds", key] = Job(search_bounds, (p, b.bound_budget, bound_seeds, loop))
        ce_seeds = list(range(b.loop_seeds(key)))
        more = {"random_seeds": list(range(b.trap_seeds))}
        jobs["traps", key] = Job(search_traps_together, (p, b.trap_budget, ce_seeds, loop), more)
        if loop.ideal_hz is not None:  # one shooting a seed, its traps replayed in each loop
            for seed in range(b.loop_seeds(key)):
                args = (p, (IDEAL_RATES, PAPER_RATES), b.shooting_budget, seed)
                jobs["shooting", seed] = Job(search_traps_shooting_in, args)
        # the own run's margins in this loop and its restarts: one simulation
        jobs["own run", key] = Job(own_run_restarted, (p, loop))
    if qp_seeds:
        jobs[("qp traps",)] = Job(search_qp_traps_together, (p, qp_budget, list(range(qp_seeds))))
    for seed in range(qp_seeds):
        jobs["qp sweep", seed] = Job(sweep_cells, (p, b.qp_sweep_cells, seed))
    if qp_seeds and p.qp.escape:  # the positive control: the same searches, no escape
        plain = p.with_fields({"qp.escape": False})
        seeds_ = list(range(qp_seeds))
        jobs[("qp traps plain",)] = Job(search_qp_traps_together, (plain, qp_budget, seeds_))
        for seed in range(qp_seeds):
            jobs["qp sweep plain", seed] = Job(sweep_cells, (plain, b.qp_sweep_cells, seed))
    for seed in range(b.seeds):
        jobs["deadlock", seed] = Job(search_equilibria, (p, budget, seed))
        regions = (p, budget, seed, b.region_samples)
        jobs["deadlock regions", seed] = Job(search_by_regions, regions)
        jobs["deadlock random", seed] = Job(baseline_random, (p, budget, seed))
        jobs["deadlock annealing", seed] = Job(baseline_annealing, (p, budget, seed))
    jobs["regions"] = Job(enumeration_report, (p, b.region_samples))
    return jobs


def verify(
    problem: Problem | str | Path,
    out: Path | None = None,
    seeds: int = 10,
    budget: int = 4000,
    trap_budget: int = 3000,
    bound_budget: int = 2000,
    qp_budget: int = 32,
    qp_sweep_cells: int = SWEEP_CELLS,
    mpc_budget: int = MPC_BUDGET,
    shooting_budget: int = 1000,
    bound_seeds: int | None = None,
    trap_seeds: int | None = None,
    region_samples: int = 1000,
    progress: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    confirm: bool = False,
) -> Verification:
    """Check the properties of the module docstring; write the report files into ``out``.

    ``budget`` is the deadlock search's objective evaluations per seed, ``trap_budget`` the
    trap search's rollouts per seed, ``bound_budget`` the bound searches' rollouts per seed
    over ``bound_seeds`` seeds (default: ``seeds``; the trap searches over ``trap_seeds``,
    likewise; at the problem's rates at most ``PAPER_RATE_SEEDS`` of them), and
    ``qp_budget`` the QP-loop trap search's rollouts per seed (over at most ``QP_SEEDS``
    seeds, each also sweeping ``qp_sweep_cells`` cells of the state space),
    ``mpc_budget`` the MPC loop's trap search's rollouts per seed and its bound check's
    (over at most ``MPC_SEEDS`` seeds; :mod:`mmopt.verify.mpc_loop`),
    ``shooting_budget`` multiple shooting's rollout-equivalents per seed
    (:mod:`mmopt.verify.shooting`), ``region_samples`` the path parameters at which the
    region enumeration is exact.
    ``progress`` shows a bar (tqdm) of the searches run.

    The searches, a seed each, run in ``workers`` local processes (default: the machine's
    cores; 1: in this process) or on the Dask cluster at ``scheduler``
    (:mod:`mmopt.parallel`); the report is the same either way.

    Raises:
        MmoptError: a count of :data:`ESTIMATE_ABOVE_DEFAULTS` times its default or more
            and the run estimated above an hour (:mod:`mmopt.verify.estimate`), unless
            ``confirm``.
    """
    check_workers(workers)
    b = Budgets.of(
        seeds,
        bound_seeds,
        trap_seeds,
        budget=budget,
        trap_budget=trap_budget,
        bound_budget=bound_budget,
        qp_budget=qp_budget,
        qp_sweep_cells=qp_sweep_cells,
        mpc_budget=mpc_budget,
        shooting_budget=shooting_budget,
        region_samples=region_samples,
    )
    cases = largest_loop(b)
    what = f"a number of seeds whose searches' closed loop ({cases} cases at once)"
    check_memory(CASE_BYTES * cases, "seeds", seeds, what, "fewer seeds")
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    t0 = time.perf_counter()
    feas = path_feasibility(problem)
    jobs = _jobs(problem, b)
    mpc_seeds, mpc_not_run = _mpc_jobs(problem, jobs, min(seeds, MPC_SEEDS), mpc_budget)
    processes = 1 if workers == 1 or len(jobs) == 1 else (workers or os.cpu_count() or 1)
    if not confirm:
        _refuse_if_long(problem, b, jobs, processes, progress)
    done, spent = _run_jobs(jobs, problem.name, workers, scheduler, progress)
    report, counterexamples = _assemble(
        problem, b, done, _feasibility(feas), mpc_seeds, mpc_not_run, t0, spent, processes
    )
    if out is not None:
        render.write(out, report, render.figure(problem, feas, counterexamples))
    return report


#: Counts of this many times their defaults or more are estimated before the verification
#: starts (:mod:`mmopt.verify.estimate`); the defaults' run is minutes.
ESTIMATE_ABOVE_DEFAULTS = 4.0
#: Work estimated above this [s] starts only when asked to (``confirm``, ``--yes``).
CONFIRM_ABOVE = 3600.0


def _all_jobs(problem: Problem, b: Budgets) -> dict[tuple[Any, ...] | str, Job]:
    """:func:`_jobs` and the MPC loop's (:func:`_mpc_jobs`) at the counts ``b``."""
    jobs = _jobs(problem, b)
    _mpc_jobs(problem, jobs, min(b.seeds, MPC_SEEDS), b.mpc_budget)
    return jobs


def _refuse_if_long(
    problem: Problem,
    b: Budgets,
    jobs: dict[tuple[Any, ...] | str, Job],
    processes: int,
    progress: bool = False,
) -> None:
    """Refuse counts of which one is :data:`ESTIMATE_ABOVE_DEFAULTS` times its default or
    more, if the verification is estimated above :data:`CONFIRM_ABOVE` (two trials of the
    same jobs at small counts: :func:`~mmopt.verify.estimate.estimate`)."""
    given = inspect.signature(verify).parameters  # the defaults: verify's own
    derived = ("bound_seeds", "trap_seeds")  # (None there: seeds)
    counts = {f.name: given[f.name].default for f in fields(Budgets) if f.name not in derived}
    defaults = Budgets.of(counts.pop("seeds"), None, None, **counts)
    if all(
        getattr(b, f.name) < ESTIMATE_ABOVE_DEFAULTS * getattr(defaults, f.name)
        for f in fields(Budgets)
    ):
        return
    if progress:
        print(
            f"{problem.name}: timing two trials of the searches first (about a minute)",
            file=sys.stderr,
        )
    small, large = trials(b)
    pair = (_all_jobs(problem, small), _all_jobs(problem, large))
    est = estimate(jobs, b, pair, processes, (small, large))
    if progress:
        print(
            f"{problem.name}: estimated at about {est.seconds / 60:.0f} min on "
            f"{processes} process(es)",
            file=sys.stderr,
        )
    if est.seconds > CONFIRM_ABOVE:
        raise MmoptError(
            f"{problem.name}: the verification is estimated at about {est.seconds / 3600:.1f} h on "
            f"{processes} process(es) (from two trials of its searches at small counts); run it "
            "with --yes to start it, or with smaller budgets"
        )


def _trap_verdicts(problem: Problem, done: dict[Any, Any], b: Budgets) -> dict[str, TrapVerdict]:
    """The reactive loop's trap verdict in each loop, by loop key, from its searches'
    results in ``done`` (the cross-entropy search, random, multiple shooting)."""
    out = {}
    for key, loop in LOOPS.items():
        n = b.loop_seeds(key)
        out[key] = _trap_verdict(
            problem,
            loop,
            n,
            [done["traps", key, "cross-entropy", seed] for seed in range(n)],
            [done["traps", key, "random", seed] for seed in range(b.trap_seeds)],
            [done[k][key] for seed in range(b.trap_seeds) if (k := ("shooting", seed)) in done],
            b.trap_budget,
            b.shooting_budget,
        )
    return out


def _assemble(
    problem: Problem,
    b: Budgets,
    done: dict[Any, Any],
    feasible: Feasibility,
    mpc_seeds: int,
    mpc_not_run: str | None,
    t0: float,
    spent: dict[str, float],
    workers: int,
) -> tuple[Verification, list[DeadlockCounterexample]]:
    """The report from the searches' results in ``done`` (``spent``: their seconds by
    search; ``t0``: the verification's start, :func:`time.perf_counter`), with every
    deadlock confirmed."""
    deadlock, counterexamples = _deadlock_verdict(done, b.seeds, b.budget)
    own_run = {}
    for key in LOOPS:
        own_run[key], done["restarts", key] = done.pop(("own run", key))
    traps = _trap_verdicts(problem, done, b)
    qp_loop = _qp_loop_verdict(problem, done, b.qp_seeds, b.qp_budget)
    mpc_trap = mpc_bound = None
    if mpc_seeds:
        mpc_trap = _mpc_verdict(problem, done, mpc_seeds, b.mpc_budget)
        mpc_bound = _mpc_bounds([done["mpc bounds", seed] for seed in range(mpc_seeds)])
    bounds = _bound_properties(problem, done, b, own_run)
    report = Verification(
        problem=problem.name,
        source=problem.source,
        feasible_path=feasible,
        no_deadlock=deadlock,
        trap_definition=TRAP_DEFINITION,
        no_trap=traps,
        no_qp_trap=qp_loop,
        bounds=bounds,
        not_yet_searched=tuple(
            NOT_YET
            + not_covered_on(problem)
            + [f"in the region enumeration: {x}" for x in deadlock.enumeration.not_covered]
        ),
        seconds=time.perf_counter() - t0,
        search_seconds=dict(sorted(spent.items(), key=lambda kv: -kv[1])),
        workers=workers,
        versions=_versions(),
        no_mpc_trap=mpc_trap,
        mpc_bounds=mpc_bound,
        mpc_not_run=mpc_not_run,
    )
    return report, counterexamples


def _run_jobs(
    jobs: dict[tuple[Any, ...] | str, Job],
    title: str,
    workers: int | None,
    scheduler: str | None,
    progress: bool,
) -> tuple[dict[Any, Any], dict[str, float]]:
    """Run ``jobs`` (:func:`~mmopt.parallel.run_all`): their results by name (a job that
    ran many seeds, each seed's under its own name), and the seconds spent by search."""
    spent: dict[str, float] = {}
    names = list(jobs)
    bar = _Progress(len(jobs), title, progress)

    def step(finished: Finished) -> None:
        group = _group(names[finished.index])
        spent[group] = spent.get(group, 0.0) + finished.seconds
        bar(finished)

    done = dict(zip(jobs, run_all(list(jobs.values()), workers, scheduler, step), strict=True))
    by_seed = ("bounds", "traps", "qp traps", "qp traps plain", "mpc traps")
    for name in [k for k in done if k[0] in by_seed]:  # by seed
        done |= {(*name[:2], *k): v for k, v in done.pop(name).items()}
    return done, spent


def _qp_loop_verdict(
    problem: Problem, done: dict[Any, Any], seeds: int, budget: int
) -> QPTrapVerdict:
    """The QP controller's loop's trap verdict, with its positive control (the same
    searches without ``[qp] escape``) where they ran."""
    verdict = _qp_verdict(problem, done, "", seeds, budget)
    if ("qp sweep plain", 0) not in done:
        return verdict
    plain = problem.with_fields({"qp.escape": False})
    return replace(verdict, without_escape=_qp_verdict(plain, done, " plain", seeds, budget))


def _feasibility(feas: Any) -> Feasibility:
    """The path feasibility's verdict (:func:`~mmopt.verify.feasibility.path_feasibility`)."""
    return Feasibility(
        verdict=Verdict.HOLDS if feas.feasible else Verdict.VIOLATED,
        definition="F(s) non-empty at every sampled s and consecutive sets overlap",
        samples=len(feas.s),
        grid_step=feas.step,
        least_cells=int(feas.cells.min()),
        failures_s=(float(feas.failures.min()), float(feas.failures.max()))
        if len(feas.failures)
        else None,
    )


def _mpc_jobs(
    problem: Problem, jobs: dict[tuple[Any, ...] | str, Job], seeds: int, budget: int
) -> tuple[int, str | None]:
    """The MPC loop's searches added to ``jobs`` (its trap searches' seeds in one job, a
    bound check a seed), where the MPC controller drives the problem's robot: the seeds
    they run, and why none do where it does not."""
    try:
        MPCController(problem)  # (whether it drives this robot; its horizon compiled once)
    except ConfigError as err:
        return 0, str(err)
    if seeds:
        args = (problem, budget, list(range(seeds)), MPC_BATCH, MPC_ELITE, "mpc")
        jobs[("mpc traps",)] = Job(search_qp_traps_together, args)
    for seed in range(seeds):
        jobs["mpc bounds", seed] = Job(bound_rollouts, (problem, budget, seed))
    return seeds, None


def _deadlock_verdict(
    done: dict[Any, Any], seeds: int, budget: int
) -> tuple[Deadlock, list[DeadlockCounterexample]]:
    """The deadlock searches' and the region enumeration's verdict from their jobs'
    results in ``done``, with every deadlock they confirmed."""
    ours = [done["deadlock", seed] for seed in range(seeds)]
    by_regions = [done["deadlock regions", seed] for seed in range(seeds)]
    rand = [done["deadlock random", seed] for seed in range(seeds)]
    anneal = [done["deadlock annealing", seed] for seed in range(seeds)]
    regions: Enumeration = done["regions"]
    counterexamples = [c for r in ours + by_regions for c in r.counterexamples]
    if regions.counterexample is not None:
        counterexamples.append(regions.counterexample)
    s_ours, s_regions, s_rand = (
        MethodSummary.of(r, budget=budget) for r in (ours, by_regions, rand)
    )
    if counterexamples:
        verdict = Verdict.VIOLATED
    elif regions.proven_for_every_s:
        verdict = Verdict.PROVEN
    else:
        verdict = Verdict.NOT_FOUND
    deadlock = Deadlock(
        verdict=verdict,
        budget_per_seed=budget,
        seeds=tuple(range(seeds)),
        search=s_ours,
        region_search=s_regions,
        baselines=(s_rand, MethodSummary.of(anneal, budget=budget)),
        best_baseline_residual=min(r.best for r in rand + anneal if r.best is not None),
        counterexample=counterexamples[0] if counterexamples else None,
        candidates_failing_replay=sum(
            len(r.candidates) - len(r.counterexamples) for r in ours + by_regions
        )
        + regions.failing_replay,
        enumeration=regions,
    )
    return deadlock, counterexamples


def _bound_properties(
    problem: Problem,
    done: dict[Any, Any],
    b: Budgets,
    own_run: dict[str, dict[str, float | None]],
) -> dict[str, BoundProperty]:
    """Each bound property's verdicts, a loop each, from the searches' results in ``done``,
    the own run restarted and its margins (``own_run`` by loop)."""
    seeds = {key: b.loop_seeds(key, bounds=True) for key in LOOPS}
    return {
        prop: BoundProperty(
            name=BOUND_NAMES[prop],
            loops={
                key: _bound_verdict(
                    problem,
                    prop,
                    loop,
                    seeds[key],
                    {
                        m: [done["bounds", key, prop, m, n] for n in range(seeds[key])]
                        for m in METHODS
                    },
                    done["restarts", key][prop],
                    own_run[key][prop],
                    b.bound_budget,
                )
                for key, loop in LOOPS.items()
            },
        )
        for prop in BOUND_PROPERTIES
    }
