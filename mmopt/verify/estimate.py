"""How long a verification will take, before it starts: a trial of the same jobs at small
counts, each job's time scaled by how many more evaluations the asked-for counts give it.

Each of :func:`~mmopt.verify.report.verify`'s jobs does work in proportion to one of its
counts (a bound search's rollouts, a deadlock search's evaluations, the region
enumeration's values of s): :func:`job_work` says which, and how many, for given
:class:`~mmopt.verify.budgets.Budgets`. The trial runs every job once at
:data:`TRIAL` counts, in this process; a job's time at the asked-for counts is its trial
time times the ratio of the two works (its fixed costs, a compile, the problem's own run,
scaled too: the estimate leans high). The wall time is the larger of the longest job and
the sum over the processes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, NamedTuple

from mmopt.parallel import Job
from mmopt.verify.bounds import PROPERTIES
from mmopt.verify.budgets import Budgets
from mmopt.verify.mpc_loop import MPC_SEEDS
from mmopt.verify.qp_loop import METHOD_NAMES as QP_METHODS
from mmopt.verify.search import METHODS

#: The trial's counts (seeds, evaluations, rollouts, cells, samples): each job's smallest
#: run that still does what it does at scale.
TRIAL = Budgets.of(
    1,
    None,
    None,
    budget=200,
    trap_budget=20,
    bound_budget=20,
    qp_budget=2,
    qp_sweep_cells=2,
    mpc_budget=1,
    shooting_budget=20,
    region_samples=20,
)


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


def total_work(jobs: dict[tuple[Any, ...] | str, Job], b: Budgets) -> float:
    """The evaluations of every job of ``jobs`` at the counts ``b`` (:func:`job_work`)."""
    return sum(job_work(key, b) for key in jobs)


def _name(key: tuple[Any, ...] | str) -> str:
    return key if isinstance(key, str) else " ".join(str(k) for k in key)


def estimate(
    wanted: dict[tuple[Any, ...] | str, Job],
    b: Budgets,
    trial_jobs: dict[tuple[Any, ...] | str, Job],
    processes: int,
    trial: Budgets = TRIAL,
) -> Estimate:
    """The wall time [s] on ``processes`` of the jobs ``wanted`` at the counts ``b``, from
    a trial of the same jobs at the counts ``trial`` (``trial_jobs``) in this process
    (module docstring)."""
    per_job: dict[str, float] = {}
    for key, job in trial_jobs.items():
        if key not in wanted:
            continue
        t0 = time.perf_counter()
        job.fn(*job.args, **job.kwargs)
        seconds = time.perf_counter() - t0
        per_job[_name(key)] = seconds * job_work(key, b) / job_work(key, trial)
    for key in wanted:  # seeds the trial does not run: as its first seed's
        if _name(key) not in per_job and isinstance(key, tuple) and len(key) > 1:
            first = _name((*key[:-1], 0))
            if first in per_job:
                per_job[_name(key)] = per_job[first]
    total = sum(per_job.values())
    longest = max(per_job.values(), default=0.0)
    return Estimate(max(longest, total / max(1, processes)), processes, per_job)
