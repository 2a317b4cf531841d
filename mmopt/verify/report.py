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

import base64
import inspect
import io
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import fields, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.control.mpc import MPCController
from mmopt.errors import ConfigError, MmoptError
from mmopt.htmlpage import render_page
from mmopt.io import cell, write_json, write_text
from mmopt.parallel import Finished, Job, check_workers, run_all
from mmopt.problem import Problem, load_problem
from mmopt.sim.loop import check_memory, simulate
from mmopt.sim.metrics import STALL_SPEED, compute_metrics
from mmopt.verify.bounds import (
    FOCUS_WIDTH,
    GRIPPER_OFFSET,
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
from mmopt.verify.qp_loop import HORIZON as QP_ROLLOUT_HORIZON
from mmopt.verify.qp_loop import REPLAY_HORIZON as QP_REPLAY_HORIZON
from mmopt.verify.qp_loop import SWEEP_CELLS, explain_stop, search_qp_traps_together, sweep_cells
from mmopt.verify.regions import enumeration_report, search_by_regions
from mmopt.verify.results import (
    LONG_REPLAY,
    UNITS,
    BoundCounterexample,
    BoundProperty,
    BoundVerdict,
    Coverage,
    Deadlock,
    DeadlockCounterexample,
    Enumeration,
    Feasibility,
    MethodSummary,
    MPCBoundVerdict,
    OwnRun,
    QPTrapCounterexample,
    QPTrapVerdict,
    Ratio,
    TrapCounterexample,
    TrapVerdict,
    Verdict,
    Verification,
)
from mmopt.verify.rollouts import IDEAL_RATES, LOOPS, PAPER_RATES, Loop, replay_command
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
    ours = [done[search, "cross-entropy", seed] for seed in range(seeds)]
    rand = [done[search, "random", seed] for seed in range(seeds)]
    swept = [] if sweep is None else [done[sweep, seed] for seed in range(seeds)]
    every = ours + rand + swept
    hits = [QPTrapCounterexample.of(r["counterexample"]) for r in every if r["counterexample"]]
    baselines = [MethodSummary.of(rand, budget=budget)] + (
        [MethodSummary.of(swept)] if sweep is not None else []
    )
    return QPTrapVerdict(
        verdict=Verdict.VIOLATED if hits else Verdict.NOT_FOUND,
        definition=definition,
        search=MethodSummary.of(ours, budget=budget) if seeds else NOT_RUN,
        baselines=tuple(baselines) if seeds else (),
        best_score=min((r["best_score"] for r in every), default=math.nan),
        counterexample=hits[0] if hits else None,
        coverage=coverage(problem, [r["visited"] for r in every]),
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


def _mpc_bounds(results: list[dict[str, Any]]) -> MPCBoundVerdict:
    """The MPC loop's bound verdict from its seeds' rollouts (:func:`bound_rollouts`)."""
    hits = [r["counterexample"] for r in results if r["counterexample"] is not None]
    n = sum(r["rollouts"] for r in results)
    return MPCBoundVerdict(
        verdict=Verdict.VIOLATED if hits else Verdict.NOT_FOUND,
        method=results[0]["method"].split(",")[0] + f", {n} rollouts in all" if results else "none",
        rollouts=n,
        worst_band_margin=min(r["worst_band_margin"] for r in results),
        worst_clearance_margin=min(r["worst_clearance_margin"] for r in results),
        counterexample=min(hits, key=lambda c: min(c["band_margin"], c["clearance_margin"]))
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
#: The deadlock verdict where the saturated-gain argument closes (what it proves:
#: :data:`mmopt.verify.regions.PROVES`).
#: The ratio the searches aim at against "random, same prior", in both units.
AIM = 10.0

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
    traps: list[dict[str, Any]],
    rand: list[dict[str, Any]],
    shots: list[dict[str, Any]],
    trap_budget: int,
    shooting_budget: int,
) -> TrapVerdict:
    """The verdict of the trap searches in ``loop`` (``traps``, the random baseline
    ``rand`` and multiple shooting ``shots``, a result per seed), each stall found
    replayed for ``LONG_REPLAY`` to tell a long stall from a trap."""
    cover = coverage(problem, [r["visited"] for r in traps + rand])
    found = []
    stalls = [c for t in traps + shots if (c := t["counterexample"]) is not None]
    # a stall that long may still end: say whether it does (their replays run together)
    cases = [_case(problem, c) for c in stalls]
    s0, b0 = np.array([c["s"] for c in stalls]), np.array([c["b"] for c in stalls])
    longer = trap_replay_many(cases, loop, s0, b0.reshape(-1, 2), LONG_REPLAY) if stalls else []
    for c, later in zip(stalls, longer, strict=True):
        # The replay command runs the long replay: it prints the verdict ("a trap", or "no
        # trap" for a stall that ends) and the stall's length.
        more = f" --horizon {LONG_REPLAY:g}"
        command = replay_command(problem, loop, c["s"], c["b"], None, _sets(c), more)
        found.append(
            TrapCounterexample.of(
                c
                | {"ends_within_long_replay": not later["confirmed"], "long_replay_s": LONG_REPLAY}
                | {"stall_s": later["longest_stall"]}
                | {"replay": c["replay"] | {"command": command}}
            )
        )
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
    runs: dict[str, list[dict[str, Any]]],
    restarts: dict[str, Any],
    own_margin: float | None,
    budget: int,
) -> BoundVerdict:
    """The verdict of the searches for a violation of ``prop`` in ``loop``: ``runs`` by
    method (cross-entropy, random with its prior, uniform random; a result per seed), and
    ``restarts``, the problem's own run restarted (:func:`restart_own_run`), whose own
    margin in this loop is ``own_margin``."""
    every = [*(r for m in METHODS for r in runs[m]), restarts]
    cover = coverage(problem, [x["visited"] for x in every])
    hits = [
        BoundCounterexample.of(
            c
            | {
                "command": replay_command(
                    problem, loop, c["s"], c["b"], c.get("gripper"), _sets(c), " --bounds"
                )
            }
        )
        for c in (x["counterexample"] for x in every)
        if c is not None
    ]
    margins = [x["worst_margin"] for x in every if x["worst_margin"] is not None]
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


def _other_seeds(t: TrapVerdict) -> list[str]:
    """The methods of ``t`` that ran another number of seeds than its search, with theirs."""
    return [f"{m.method}: {m.seeds}" for m in t.methods() if m.seeds != t.seeds]


def _group(name: tuple[Any, ...] | str) -> str:
    """A job's search, its loop named if it has one: "bounds paper_rates", "deadlock"."""
    if isinstance(name, str):
        return name
    return " ".join(str(x) for x in name[:2] if isinstance(x, str))


def own_run_restarted(
    problem: Problem, loop: Loop
) -> tuple[dict[str, float | None], dict[str, dict[str, Any]]]:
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
    processes (the loop's cost per tick is mostly its own, not its cases': 3 paper-rate
    trap seeds took 5.3 s together and 12.8 s one at a time), and the other searches, a
    seed a job, fill the other workers."""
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
        _write(out, report, _figure(problem, feas, counterexamples))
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


def _write(out: Path, report: Verification, figure: str) -> None:
    """The report's files in ``out``: ``verification.json``, ``.md`` and ``.html`` (with
    ``figure``, a PNG as base64)."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "verification.json", report.to_dict())
    md = _markdown(report)
    write_text(out / "verification.md", md)
    write_text(out / "verification.html", _html(md, figure))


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
    regions = Enumeration.of(done["regions"])
    counterexamples = [
        DeadlockCounterexample.of(c) for r in ours + by_regions for c in r["counterexamples"]
    ]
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
        best_baseline_residual=min(r["best_residual"] for r in rand + anneal),
        counterexample=counterexamples[0] if counterexamples else None,
        candidates_failing_replay=sum(
            len(r["candidates"]) - len(r["counterexamples"]) for r in ours + by_regions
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


def _num(x: float | None, unit: str = "") -> str:
    return "-" if x is None else f"{x:.3g}{unit}"


def _ratio_cells(r: Ratio | None) -> tuple[str, str]:
    """A ratio in rollouts and in seconds, a cell each: "-" where ours has no known median,
    "at least" where the baseline's median is only a lower bound."""
    if r is None or r.value is None:
        return "-", "-"
    at = "at least " if r.lower_bound else ""
    return f"{at}{r.value:.3g}x", "-" if r.seconds is None else f"{at}{r.seconds:.3g}x"


def _ratio_cell(r: Ratio | None) -> str:
    """:func:`_ratio_cells` in one cell, rollouts / seconds ("-" where there is none)."""
    cells = _ratio_cells(r)
    return "-" if cells == ("-", "-") else " / ".join(cells)


def _costs(m: MethodSummary) -> tuple[str, str]:
    """A method's mean and median cost to its first counterexample, a cell per unit."""
    return tuple(  # type: ignore[return-value]
        f"{_num(m.mean_to_first(u))}, {_num(m.median_to_first(u))}" for u in UNITS
    )


#: The columns of :func:`_arch_row`.
ARCH_COLUMNS = (
    "method",
    "budget per seed",
    "success",
    "rollouts to the first: mean, median",
    "seconds to the first: mean, median",
    "random, same prior over ours",
    "uniform random over ours",
)


def _arch_header(*lead: str) -> list[str]:
    """The header and rule of a table of :func:`_arch_row` rows after ``lead`` columns."""
    columns = (*lead, *ARCH_COLUMNS)
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _arch_row(m: MethodSummary, ratios: Sequence[Ratio | None] = (None, None)) -> str:
    """One method's cells of :data:`ARCH_COLUMNS` (ratios: to the same prior, to uniform)."""
    rollouts, seconds = _costs(m)
    return (
        f"{m.method} | {'-' if m.budget is None else m.budget} | {m.success} | {rollouts} | "
        f"{seconds} | {_ratio_cell(ratios[0])} | {_ratio_cell(ratios[1])}"
    )


ARCH_NOTE = (
    "ARCH-COMP's form: success over the seeds at a fixed budget per seed, and the mean and "
    "median cost to the first confirmed counterexample over the seeds that found one, in "
    "rollout-equivalents (one evaluation of the loop over the whole horizon; for multiple "
    "shooting every evaluation of its constraints and their Jacobian over the horizon that "
    "CasADi counts, plus the rollout behind each start's initial guess) and in wall-clock "
    "seconds (each search charged its own work and its share of the closed loops it ran "
    "in). A ratio is a baseline's median cost over ours, both over every seed (a seed that "
    'found nothing counts its whole spend), in rollouts / seconds: "at least" where the '
    'baseline found nothing on half its seeds or more; "-" where ours did not find one '
    "on half its seeds or more."
)


def _case(problem: Problem, c: dict[str, Any]) -> Problem:
    """The problem a counterexample lives in: ``problem`` with its ``parameters`` set."""
    return problem.with_fields(c.get("parameters") or {})


def _sets(c: dict[str, Any]) -> str:
    """A counterexample's parameters as ``mmopt replay``'s ``--set`` options."""
    return "".join(f" --set '{k}={_toml(v)}'" for k, v in (c.get("parameters") or {}).items())


def _toml(v: Any) -> str:
    """A parameter value as the command line's ``--set`` takes it (TOML)."""
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.17g}" for x in v) + "]"
    return f"{v:.17g}"


def _cover(c: Coverage) -> str:
    return (
        f"{100 * c.fraction:.1f} % of the {c.admissible_cells} admissible cells of a "
        f"{c.grid} grid over ({c.axes})"
    )


def _enumeration_lines(e: Enumeration) -> list[str]:
    """Markdown of the region enumeration's result."""
    lines = [
        "### Region enumeration",
        "",
        f"**{e.verdict}**: at {e.s_samples} values of s, {e.lines} cancelling lines cut "
        f"into {e.pieces} pieces ({e.pieces_c_zero} with C = 0, each solved in closed "
        f"form); {e.candidates} candidates checked with the exact laws, {e.deadlocks} "
        f"deadlocks; {e.seconds:.1f} s.",
    ]
    if e.deadlocks_by_region:
        lines += ["", "| kind, region | deadlocks |", "|---|---|"]
        lines += [f"| {k} | {n} |" for k, n in e.deadlocks_by_region.items()]
    if e.replayed:
        lines.append("")
    for c in e.replayed:
        lines.append(
            f"- {c.kind} {c.region} at s = {c.s:.6g}, base ({c.b[0]:.6g}, "
            f"{c.b[1]:.6g}): replay {'confirms' if c.confirmed else 'refutes'} it "
            f"(progress {c.progress:.3g}, base motion {c.base_motion:.3g} m): "
            f"`{c.command}`"
        )
    head, _, body = e.proof.partition(": " if e.proof.startswith("not proven") else ", ")
    lines += ["", f"**{head.capitalize()}** for every s: {body}."]
    return lines


def _deadlock_lines(d: Deadlock) -> list[str]:
    """The deadlock searches: the ARCH-COMP table without ratios, and why none."""
    lines = [
        "",
        "## Deadlock search",
        "",
        "| method | budget per seed | success | evaluations to the first: mean, median "
        "| seconds to the first: mean, median |",
        "|---|---|---|---|---|",
    ]
    for m in (*d.searches(), *d.baselines):
        evaluations, seconds = _costs(m)
        lines.append(f"| {m.method} | {m.budget} | {m.success} | {evaluations} | {seconds} |")
    rand = d.baselines[0]
    lines += [
        "",
        "An evaluation is one of the laws at one state (for IPOPT, of its objective; its "
        "gradients and the enumeration's closed-form steps on each line are not counted).",
        "",
        "No ratio to random sampling: a deadlock is a point or a segment of the (s, base) "
        "space, a set of measure zero, so uniform sampling hits one with probability zero "
        f"whatever its budget (here {rand.success} seeds of {rand.budget} evaluations), and a "
        "ratio to it would be the budget chosen. The region enumeration does not sample: at "
        "each of its values of s it takes every cancelling line (through the desired gripper "
        "and each obstacle's closest point, where the two behaviours can cancel), cuts it at "
        "the bands' and the field's breakpoints into pieces on which the laws are linear, "
        "solves each piece with C = 0 in closed form and checks every root, breakpoint and "
        "zero interval with the exact numpy laws; as a search it visits the values of s in a "
        "seeded order.",
        "",
        f"Best residual any baseline reached: {d.best_baseline_residual:.3g} "
        "(a deadlock is a zero; every zero is replayed before it counts).",
        "",
        *_enumeration_lines(d.enumeration),
    ]
    return lines


def _bound_lines(r: Verification) -> list[str]:
    """The bound searches: the verdicts with their own runs, then the ARCH-COMP table."""
    lines = [
        "",
        "## Bound-violation searches",
        "",
        "Each property is searched in two loops: "
        + "; ".join(
            f"**{LOOPS[k].title}** ({v.loop})"
            for k, v in next(iter(r.bounds.values())).loops.items()
        )
        + ". Eq. (15) is searched from initial tracking errors up to "
        f"{GRIPPER_OFFSET * 100:g} cm per axis, and its margin is taken over t > 0 (at t = 0 "
        "the bound is the error itself). Beside each verdict stands the margin of the "
        "problem's own run in that loop (one run, not a search; < 0: broken there).",
        "",
        "| property | loop | verdict | worst margin found | the problem's own run in this "
        "loop | own run restarted | search space covered |",
        "|---|---|---|---|---|---|---|",
    ]
    for b in r.bounds.values():
        for key, v in b.loops.items():
            own = v.own_run.margin
            own_text = "n/a" if own is None else f"{own:.3g}" + (" (**broken**)" if own < 0 else "")
            lines.append(
                f"| {b.name} | {LOOPS[key].title} | **{v.verdict}** | {_num(v.worst_margin)} | "
                f"{own_text} | {v.baselines[2].success} | {_cover(v.coverage)} |"
            )
            c = v.counterexample
            if c is not None:
                params, grip = c.parameters, c.gripper
                lines.append(
                    f"| | | replayed margin {c.replayed_margin:.3g} from s = {c.s:.6g}, "
                    f"base ({c.b[0]:.6g}, {c.b[1]:.6g})"
                    + ("" if grip is None else f", gripper ({', '.join(f'{g:.4g}' for g in grip)})")
                    + (
                        f", with {', '.join(f'{k} = {_toml(x)}' for k, x in params.items())}"
                        if params
                        else ""
                    )
                    + f": `{c.command}` | | | |"
                )
    lines += [
        "",
        "### The searches against the baselines",
        "",
        'Costs and ratios as under "Against random, same prior" above. The baselines draw '
        "as the search's first round does, with no refits: "
        '"random, same prior" from the search\'s own prior (for the obstacle bounds bases '
        f"within {FOCUS_WIDTH * 100:g} cm of the nearest obstacle's R_L, the draws outside "
        "that band free for both; for the others the whole space, so it is uniform random "
        "there), uniform random from the whole space.",
        "",
        *_arch_header("property", "loop"),
    ]
    for b in r.bounds.values():
        for key, v in b.loops.items():
            lines.append(f"| {b.name} | {LOOPS[key].title} | {_arch_row(v.search, v.ratios)} |")
            lines += [f"| | | {_arch_row(m)} |" for m in v.baselines[:2]]
    return lines


def _trap_lines(r: Verification) -> list[str]:
    """The trap searches in each loop: the ARCH-COMP table and the trap found."""
    lines: list[str] = []
    for key, t in r.no_trap.items():
        replayed = LOOPS[key].ideal_hz is None  # (the shooting's own loop: ideal rates)
        lines += [
            "",
            f"## Trap search against the baseline: {LOOPS[key].title}",
            "",
            f"The loop: {t.loop}; {t.seeds} seeds"
            + (f" ({', '.join(others)})." if (others := _other_seeds(t)) else ".")
            + f" The searches' prior: {t.prior}."
            + (
                " Multiple shooting runs on the ideal-rate mirror; each trap it finds there "
                "is replayed in this loop and counts only if trapped here."
                if replayed and t.shooting is not None
                else ""
            ),
            "",
            'Costs and ratios as under "Against random, same prior" above.',
            "",
            *_arch_header(),
        ]
        ratios = dict(zip((m.method for m in (t.search, t.shooting) if m), t.ratios, strict=True))
        for m in t.methods():
            same = ratios.get(m.method)
            lines.append(f"| {_arch_row(m, (same, same))} |")
        if t.counterexample is not None:
            c = t.counterexample
            lines += [
                "",
                f"Trap (replayed): s = {c.s:.6g}, base at ({c.b[0]:.6g}, {c.b[1]:.6g}) m"
                + "".join(f", {k} = {_toml(v)}" for k, v in c.parameters.items())
                + "; "
                f"the loop advanced the reference {c.progress:.3g} m in 30 s while the "
                f"base moved {c.base_motion:.3g} m.",
                f"Replay it: `{c.command}`",
                "",
                f"Replayed for {c.long_replay_s:g} s (the command above), the stall "
                + (
                    f"ends: a long stall, not a permanent trap. The reference stood still "
                    f"(slower than {STALL_SPEED:g} m/s) for {c.stall_s:.1f} s."
                    if c.ends_within_long_replay
                    else "does not end within that time."
                ),
                "",
                f"Stalls of 30 s found over all seeds and methods: {t.stalls_found}, of "
                f"which {t.stalls_ending} end within {c.long_replay_s:g} s; the longest "
                f"lasts {t.longest_stall_s:.1f} s (the one above).",
            ]
    return lines


def _aim_lines(r: Verification) -> list[str]:
    """Each search's ratio to "random, same prior", and whether the aim is reached."""
    ratios = r.against_same_prior()
    lines = [
        "",
        "## Against random, same prior",
        "",
        f"The aim: each search at least {AIM:g}x cheaper than random sampling from the same "
        "prior, in rollout-equivalents and in seconds (the median cost to the first "
        "counterexample over every seed).",
        "",
        ARCH_NOTE,
        "",
    ]
    if not ratios:
        return [*lines, "Nothing was found by any search or baseline: there is no ratio."]
    lines += ["| where | search | rollouts | seconds | aim reached |", "|---|---|---|---|---|"]
    for where, x in ratios:
        rollouts, seconds = _ratio_cells(x)
        lines.append(
            f"| {where} | {x.method} | {rollouts} | {seconds} | "
            f"{'yes' if x.reaches(AIM) else 'no'} |"
        )
    met = [w for w, x in ratios if x.reaches(AIM)]
    lines += [
        "",
        f"Reached in both units by: {', '.join(met)}."
        if met
        else f"Not reached: no search is {AIM:g}x cheaper than random, same prior, in both units "
        "on this problem.",
    ]
    half = [f"{w} ({x.method})" for w, x in ratios if x.reaches_in_rollouts_only(AIM)]
    if half:
        lines += [
            "",
            f"{AIM:g}x or more in rollout-equivalents but not in seconds: {'; '.join(half)}. "
            "The seconds are each search's share of the closed loops it ran in, by the "
            "simulated time of its rollouts; random's trap rollouts stop once past the "
            "threshold, so each costs a fraction of one run over the whole horizon.",
        ]
    return lines


def _verdict_table(r: Verification) -> list[str]:
    """The report's table of every property's verdict."""
    f, d, qp = r.feasible_path, r.no_deadlock, r.no_qp_trap
    e = d.enumeration
    return [
        "| property | verdict | details |",
        "|---|---|---|",
        f"| feasible path ({f.definition}) | **{f.verdict}** | "
        + (
            f"least free cells {f.least_cells} on a {f.grid_step} m grid"
            if f.failures_s is None
            else "fails for s in [{:.3f}, {:.3f}]".format(*f.failures_s)
        )
        + " |",
        f"| no deadlock: no state with v_b = 0 and C = 0 short of the path's end (the "
        f"equilibria of the reactive laws) | **{d.verdict}** | seeds {len(d.seeds)}, budget "
        f"{d.budget_per_seed} evaluations each; region enumeration: {e.verdict} "
        f"({e.s_samples} values of s); "
        + ("proven: the premises below hold" if e.proven_for_every_s else e.proof)
        + " |",
        *(
            f"| no trap (Theorem 4.3: s_dot never stays 0), {LOOPS[key].title} | "
            f"**{t.verdict}** | searched, not proven: {r.trap_definition}; initial states "
            f"tried in {_cover(t.coverage)} |"
            for key, t in r.no_trap.items()
        ),
        f"| no trap of the QP controller's loop | **{qp.verdict}** | "
        + (
            f"{qp.definition}; least progress fraction {qp.best_score:.3g}; states tried in "
            f"{_cover(qp.coverage)}"
            + (
                ""
                if (plain := qp.without_escape) is None
                else f"; without `[qp] escape` the same searches: {plain.verdict}"
            )
            + " |"
            if qp.search.seeds
            else "not searched |"
        ),
        *(
            [
                f"| no trap of the MPC controller's loop | **{m.verdict}** | {m.definition}; "
                f"least progress fraction {m.best_score:.3g}; small budget |",
                f"| the MPC loop keeps eq. (14) and R_L | **{mb.verdict}** | {mb.method}: "
                f"least eq. (14) margin {mb.worst_band_margin:.3g} m, least clearance over "
                f"R_L {mb.worst_clearance_margin:.3g} m |",
            ]
            if (m := r.no_mpc_trap) is not None and (mb := r.mpc_bounds) is not None
            else [f"| the MPC controller's loop | not run | {cell(r.mpc_not_run or '')} |"]
        ),
    ]


def _deadlock_counterexample(c: DeadlockCounterexample | None) -> list[str]:
    """The deadlock found, replayed (none: no lines)."""
    if c is None:
        return []
    return [
        "",
        "### Counterexample (replayed in the numpy simulator)",
        "",
        f"- s = {c.s:.6g}, base at ({c.b[0]:.6g}, {c.b[1]:.6g}) m, "
        + (
            f"residual {c.residual:.3g}"
            if c.residual is not None
            else f"found by the region enumeration ({c.kind}, {c.region})"
        ),
        f"- replay: {c.progress:.3g} progress in s and {c.base_motion:.3g} m of "
        "base motion over 20 s at ideal rates",
        f"- replay it: `{c.command}`",
    ]


def _markdown(r: Verification) -> str:
    d, qp = r.no_deadlock, r.no_qp_trap
    lines = [
        f"# Verification: `{r.problem}`",
        "",
        f"Written by `mmopt verify {r.source}`; packages "
        + ", ".join(f"{k} {v}" for k, v in r.versions.items())
        + f"; {r.seconds:.1f} s on {r.workers} process{'es' if r.workers > 1 else ''}"
        + (
            f" ({sum(r.search_seconds.values()):.0f} s of searches: "
            + ", ".join(f"{k} {v:.0f} s" for k, v in r.search_seconds.items())
            + ")."
            if r.search_seconds
            else "."
        ),
        "",
    ]
    lines += _verdict_table(r)
    lines += _aim_lines(r)
    lines += _deadlock_lines(d)
    lines += _deadlock_counterexample(d.counterexample)
    lines += _bound_lines(r)
    lines += _trap_lines(r)
    if qp.search.seeds:
        lines += _qp_trap_lines(qp)
    lines += _mpc_lines(r)
    lines += [
        "",
        f"Candidates that failed their replay (not counted): {d.candidates_failing_replay}.",
        "",
        "## Not yet searched",
        "",
        *[f"- {x}" for x in r.not_yet_searched],
        "",
    ]
    return "\n".join(lines)


def _mpc_lines(r: Verification) -> list[str]:
    """The MPC controller's loop: its trap search against random states, its bounds from
    random states; or why it was not run on this robot."""
    lines = ["", "## The MPC controller's loop", ""]
    if r.mpc_not_run is not None:
        return [*lines, f"Not run on this robot: {r.mpc_not_run}."]
    t, b = r.no_mpc_trap, r.mpc_bounds
    if t is None or b is None:
        return []
    lines += [
        "The loop: the problem's rates with the MPC controller (`--controller mpc`) in "
        "place of the laws, rolled out from states inside the QP's obstacle margin (the QP "
        "loop's prior). These are small budgets (an MPC rollout is one loop of a horizon "
        "QP a tick): read a clean verdict as what these rollouts saw, no more. Each has a "
        "positive control in the suite, on infeasible_path: the trap search finds the "
        "MPC's loop stopped short of a path the arm cannot follow, and the bound check "
        "finds R_L broken by an MPC whose base model leaves out the plant's lag.",
        "",
        f"### Traps: {t.definition}",
        *_qp_search_lines(t, "####", False)[:7],
        "",
        f"### Bounds: eq. (14) and R_L, {b.method}",
        "",
        f"Verdict: {b.verdict}. Least eq. (14) margin {b.worst_band_margin:.4g} m, least "
        f"clearance over R_L {b.worst_clearance_margin:.4g} m (each rollout "
        f"{QP_ROLLOUT_HORIZON:g} s at the problem's rates, exact odometry).",
    ]
    if (c := b.counterexample) is not None:
        lines += [
            "",
            f"Broken from s = {c['s']:.6g}, base at ({c['b'][0]:.6g}, {c['b'][1]:.6g}) m: "
            f"eq. (14) margin {c['band_margin']:.3g} m, clearance over R_L "
            f"{c['clearance_margin']:.3g} m. Replay it: `{c['command']}`",
        ]
    return lines


def _qp_trap_lines(qp: QPTrapVerdict) -> list[str]:
    """The QP controller's loop: its searches against the baselines, and its stop; where
    the QP has eq. (6)'s escape, the same searches on the QP without it beside them (the
    positive control)."""
    escape = qp.without_escape is not None
    lines = [
        "",
        "## Trap search of the QP controller's loop",
        "",
        f"The loop: the problem's rates with the QP controller in place of the laws; "
        f"{qp.definition}."
        + (
            " The QP has eq. (6)'s escape (`[qp] escape`): where the reference has stalled "
            "over a base period at an obstacle's barrier, the base is asked along the "
            "obstacle's tangent at kappa V_max at least."
            if escape
            else ""
        ),
        *_qp_search_lines(qp, "###", escape),
    ]
    if qp.without_escape is not None:
        lines += [
            "",
            "### The positive control: the same searches on the QP without the escape",
            "",
            "`[qp] escape = false`, every other setting the problem's: what these searches "
            "find where the escape is not there to leave a stop.",
            *_qp_search_lines(qp.without_escape, "####", False),
        ]
    return lines


def _qp_search_lines(qp: QPTrapVerdict, level: str, escape: bool) -> list[str]:
    """One QP-loop verdict's searches, its stop (replayed) and why it stops."""
    lines = [
        "",
        f"Verdict: {qp.verdict}. States tried in {_cover(qp.coverage)}; least progress "
        f"fraction {qp.best_score:.3g}.",
        "",
        *_arch_header(),
        *(f"| {_arch_row(m)} |" for m in (qp.search, *qp.baselines)),
    ]
    c = qp.counterexample
    if c is not None:
        lines += [
            "",
            f"Stop (replayed): s = {c.s:.6g}, base at ({c.b[0]:.6g}, {c.b[1]:.6g}) m; over "
            f"the replay's last 10 s the reference advanced {c.fraction_of_allowed:.3g} of "
            f"what they allow while the base moved {c.base_motion:.3g} m in all, with "
            f"{c.solver_failures} solver failures.",
            f"Replay it: `{c.command}`",
        ]
    if (w := qp.stop) is not None:
        active = ", ".join(f"{k} ({100 * v:.0f} %)" for k, v in w.active.items()) or "none"
        bounds = ", ".join(f"{k} ({100 * v:.0f} %)" for k, v in w.at_bounds.items()) or "none"
        joints = ", ".join(f"{q:.3g}" for q in w.joints)
        lines += [
            "",
            f"{level} Why it stops",
            "",
            f"Where it stops: s = {w.s:.6g}, the base at ({w.b[0]:.4g}, {w.b[1]:.4g}) m, the "
            f"gripper at rho = {w.rho_gb:.4g} m and d = {w.d_gb:.4g} m from the base, "
            + (
                "no obstacle"
                if w.clearance is None
                else f"the nearest obstacle {w.clearance:.3g} m away"
            )
            + f", the joints at ({joints}) rad.",
            "",
            f"The last second's {w.ticks} QPs of the replay, each solved again: the largest "
            f"s_dot any chose is {w.sdot:.3g} 1/s. Rows active at their optima (share of those "
            f"QPs): {active}. Variables at a bound: {bounds}.",
            "",
            "Progress stops because the QP's optimum sits at s_dot = 0 with these rows active: "
            "moving the reference on would move the gripper's target, and the active rows "
            "leave no direction in which the tracking task and the progress reward together "
            "gain more than they cost, so the one-step QP holds still. It is a boundary "
            "equilibrium of a QP with hard barrier rows (known for control-barrier-function "
            "QPs), "
            + (
                "which the escape does not leave: it acts only where the base is within a "
                "base period's travel of an obstacle's barrier."
                if escape
                else "and this QP has nothing like eq. (6)'s perpendicular escape to leave "
                "it (`[qp] escape` adds it)."
            ),
        ]
    return lines


def _figure(problem: Problem, feas, counterexamples: list[DeadlockCounterexample]) -> str:
    """A PNG (base64) of the path, obstacles, feasibility failures and counterexamples."""
    from matplotlib.figure import Figure

    from mmopt.plots import _draw_obstacles

    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.subplots()
    s = np.linspace(0, problem.path.s_end, 500)
    curve = problem.path.position(s)
    ax.plot(curve[:, 0], curve[:, 1], color="C0", label="desired gripper path")
    if len(feas.failures):
        bad = problem.path.position(feas.failures)
        ax.plot(bad[:, 0], bad[:, 1], "r.", label="infeasible s (no admissible base)")
    for c in counterexamples[:5]:
        dg = problem.path.position(c.s)
        ax.plot(*c.b, "ks")
        ax.plot([c.b[0], dg[0]], [c.b[1], dg[1]], "k--", lw=0.8)
    if counterexamples:
        ax.plot([], [], "ks--", label="deadlock: base, to its desired gripper")
    _draw_obstacles(ax, problem)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("The path, the obstacles and what the verifier found, seen from above")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return base64.b64encode(buf.getvalue()).decode()


def _html(markdown: str, png: str) -> str:
    """verification.html: the Markdown report rendered, its figure above it."""
    caption = "The desired path, the obstacles (R_L, R_U), infeasible s and deadlocks found"
    return render_page("mmopt verification", markdown, [(caption, png)])
