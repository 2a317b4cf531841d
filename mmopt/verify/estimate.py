"""How long a verification will take, before it starts: two trials of the same jobs at
small counts, each job's time fitted as ``a + b W`` in its work ``W``.

Each of :func:`~mmopt.verify.report.verify`'s jobs does work in proportion to one of its
counts (a bound search's rollouts, a deadlock search's evaluations, the region
enumeration's values of s), up to what it finds first: :func:`job_work` says which, and
how many, for given :class:`~mmopt.verify.budgets.Budgets`. The trials run every job at
the two counts of :func:`trials`, in this process (the smaller twice, its faster run
taken: a process's first run of a loop carries one-off costs that would otherwise pass
for the fixed cost); the two times fit a fixed cost ``a`` and a cost ``b`` per unit of
work (:func:`mmopt.parallel.fit_cost`, the sweeps' fit too), and a job's time at the
asked-for counts is ``a + b W``. A search that stops early (a counterexample found) costs
less: the estimate leans high. The wall time is the larger of the longest job and the sum
over the processes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

from mmopt.parallel import Job, fit_cost
from mmopt.verify.bounds import PROPERTIES
from mmopt.verify.budgets import Budgets
from mmopt.verify.mpc_loop import MPC_SEEDS
from mmopt.verify.qp_loop import METHOD_NAMES as QP_METHODS
from mmopt.verify.search import METHODS

#: The most seeds a trial runs; a search's work past them is taken to grow in proportion
#: (its cases' own cost, not the loop's fixed cost per tick: leaning high).
TRIAL_SEEDS = 10


def trials(b: Budgets) -> tuple[Budgets, Budgets]:
    """The trials' counts for the asked-for counts ``b``: its seeds (at most
    :data:`TRIAL_SEEDS`), since the searches of a loop run in one closed loop whose cost
    per rollout depends on how many run together, and small budgets, the second twice or
    four times the first (each rollout search one and two rounds of its batch)."""

    def seeds(n: int) -> int:
        return min(n, TRIAL_SEEDS)

    small, large = (
        Budgets.of(
            seeds(b.seeds),
            seeds(b.bound_seeds),
            seeds(b.trap_seeds),
            budget=200 * k * k,
            trap_budget=100 * k,
            bound_budget=100 * k,
            qp_budget=8 * k,
            qp_sweep_cells=2 * k * k,
            mpc_budget=k,
            shooting_budget=20 * k * k,
            region_samples=20 * k * k,
        )
        for k in (1, 2)
    )
    return small, large


class Estimate(NamedTuple):
    """A verification's estimated wall time [s] on ``processes``, and each job's [s]."""

    seconds: float
    processes: int
    jobs: dict[str, float]


def job_work(key: tuple[Any, ...] | str, b: Budgets) -> float:
    """The evaluations (rollouts, objective evaluations, values of s) the job ``key`` of
    :func:`~mmopt.verify.report._jobs` does at the counts ``b``."""
    name = key if isinstance(key, str) else key[0]
    loop = key[1] if isinstance(key, tuple) and len(key) > 1 else ""
    qp = b.qp_seeds * len(QP_METHODS) * b.qp_budget
    work: dict[str, Callable[[], float]] = {
        "bounds": lambda: (
            b.loop_seeds(loop, True) * len(PROPERTIES) * len(METHODS) * b.bound_budget
        ),
        "traps": lambda: (b.loop_seeds(loop) + b.trap_seeds) * b.trap_budget,
        "shooting": lambda: b.shooting_budget,
        "own run": lambda: 1.0,
        "qp traps": lambda: qp,
        "qp traps plain": lambda: qp,
        "qp sweep": lambda: b.qp_sweep_cells,
        "qp sweep plain": lambda: b.qp_sweep_cells,
        "deadlock": lambda: b.budget,
        "deadlock regions": lambda: b.budget,
        "deadlock random": lambda: b.budget,
        "deadlock annealing": lambda: b.budget,
        "regions": lambda: b.region_samples,
        "mpc traps": lambda: min(b.seeds, MPC_SEEDS) * len(QP_METHODS) * b.mpc_budget,
        "mpc bounds": lambda: b.mpc_budget,
    }
    return float(work[name]())


def _later_seed(key: tuple[Any, ...] | str) -> bool:
    """Whether ``key`` is a job of one seed, not the first (``("deadlock", 3)``)."""
    last = key[-1] if isinstance(key, tuple) and len(key) > 1 else None
    return isinstance(last, int) and last != 0


def _name(key: tuple[Any, ...] | str) -> str:
    return key if isinstance(key, str) else " ".join(str(k) for k in key)


def _timed(job: Job) -> float:
    t0 = time.perf_counter()
    job.fn(*job.args, **job.kwargs)
    return time.perf_counter() - t0


def estimate(
    wanted: dict[tuple[Any, ...] | str, Job],
    b: Budgets,
    trial_jobs: tuple[dict[tuple[Any, ...] | str, Job], dict[tuple[Any, ...] | str, Job]],
    processes: int,
    counts: tuple[Budgets, Budgets],
) -> Estimate:
    """The wall time [s] on ``processes`` of the jobs ``wanted`` at the counts ``b``, from
    two trials of the same jobs at the counts ``counts`` (``trial_jobs``, :func:`trials`) in
    this process, a job of each seed searched alone: its first (module docstring)."""
    per_job: dict[str, float] = {}
    small, large = trial_jobs
    for key, job in small.items():
        if key not in wanted or _later_seed(key):
            continue
        works = (job_work(key, counts[0]), job_work(key, counts[1]))
        first = min(_timed(job), _timed(job))  # (the first run carries one-off costs)
        second = _timed(large[key]) if works[1] > works[0] else first
        a, per_unit = fit_cost((first, second), works)
        per_job[_name(key)] = a + per_unit * job_work(key, b)
    for key in wanted:  # seeds the trials do not run: as their first seed's
        if _name(key) not in per_job and isinstance(key, tuple) and len(key) > 1:
            seed0 = _name((*key[:-1], 0))
            if seed0 in per_job:
                per_job[_name(key)] = per_job[seed0]
    total = sum(per_job.values())
    longest = max(per_job.values(), default=0.0)
    return Estimate(max(longest, total / max(1, processes)), processes, per_job)
