"""The cross-entropy method the verifier's rollout searches share.

A sample is an initial state ``(s0, radius, angle)`` of the base about the desired gripper
(:func:`mmopt.verify.states.states`), followed by one coordinate in [0, 1] per dimension of
the problem's ``[verify] ranges`` (:mod:`mmopt.ranges`), then, for a search that starts the
gripper off the desired point (``CrossEntropy.gripper_offset``), three in [-1, 1]: the
gripper's offset per axis in units of that offset. With ranges, each sample's rollouts use
its own parameters, the cases stacked as the closed loop stacks them
(:class:`mmopt.sim.cases.CaseStack`). Each round draws a batch, keeps the admissible
samples, evaluates them, asks for a replay of the lowest objective when it passes the
threshold, and refits a Gaussian to the elite (:func:`refit`). The random
baseline is the same loop without refits.

The searches differ only in what they evaluate and confirm (:mod:`.trap`, :mod:`.bounds`,
:mod:`.qp_loop`) and in their :class:`CrossEntropy` settings.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from mmopt import ranges
from mmopt.fields import set_field
from mmopt.problem import Problem, parse_problem
from mmopt.sim.cases import CaseStack
from mmopt.verify import coverage
from mmopt.verify.states import states


def range_cases(problem: Problem, u: np.ndarray) -> list[Problem]:
    """One problem per row of ``u`` (n, dims) in [0, 1]: the values of ``problem``'s ranges
    there set (:func:`mmopt.fields.set_field`). Each case keeps ``problem``'s ranges: it is
    a sample of the search, not a new problem file."""
    file, base = problem.source or "<problem>", problem.to_data()
    out = []
    for row in np.asarray(u):
        data = copy.deepcopy(base)
        for field, value in ranges.values(problem.verify_ranges, row).items():
            set_field(data, field, value, file)
        out.append(parse_problem(data, file, ranges=problem.verify_ranges))
    return out


def _sample(
    problem: Problem,
    n: int,
    rng: np.random.Generator,
    mean: np.ndarray | None = None,
    cov: np.ndarray | None = None,
    extra: int = 0,
    gripper: bool = False,
) -> np.ndarray:
    """Initial states (n, 3 + extra [+ 3]): (s0, radius, angle) of the base about the
    desired gripper, ``extra`` coordinates in [0, 1] (parameter ranges, :mod:`.ranges`),
    and with ``gripper`` the gripper's offset per axis in [-1, 1]."""
    g = 3 if gripper else 0
    lo = np.r_[problem.s_start, problem.bands.r_min, -math.pi, np.zeros(extra), -np.ones(g)]
    hi = np.r_[problem.path.s_end, problem.bands.r_max, math.pi, np.ones(extra), np.ones(g)]
    x = rng.uniform(lo, hi, (n, len(lo))) if mean is None else rng.multivariate_normal(mean, cov, n)
    return np.clip(x, lo, hi)


#: Floor on the refitted covariance of (s0, radius, angle), so the search never collapses.
COV_FLOOR = np.diag([1e-4, 1e-5, 1e-4])


def refit(x: np.ndarray, scores: np.ndarray, elite: int) -> tuple[np.ndarray, np.ndarray]:
    """The cross-entropy step: mean and covariance of the ``elite`` lowest-scoring samples."""
    top = x[np.argsort(scores)[:elite]]
    floor = np.diag(np.r_[np.diag(COV_FLOOR), np.full(x.shape[1] - 3, 1e-4)])
    return top.mean(axis=0), np.cov(top.T) + floor


@dataclass(frozen=True)
class CrossEntropy:
    """Settings of the cross-entropy method.

    Attributes:
        batch: Samples drawn per round.
        elite: Samples the Gaussian is refitted to.
        uniform: Never refit: the uniform random baseline.
        restart_every: Restart from the uniform distribution after this many refits.
        stall_batches: Restart when the round's lowest rank has not improved by
            ``stall_gain`` over this many rounds (a search settled on a near miss).
        stall_gain: See ``stall_batches``.
        explore: Share of every refitted round still drawn uniformly.
        count_rejected: Whether samples outside the admissible set count against the
            budget (they do for the cheap rollouts; the QP loop counts rollouts only, and
            draws at most ``max_draws`` times its budget).
        max_draws: See ``count_rejected``.
        ranges: Whether the problem's ``[verify] ranges`` are search dimensions.
        gripper_offset: The largest offset of the gripper's start from the desired point
            per axis [m]; 0: every rollout starts with zero tracking error.
    """

    batch: int = 100
    elite: int = 10
    uniform: bool = False
    restart_every: int | None = None
    stall_batches: int | None = None
    stall_gain: float = 1e-4
    explore: float = 0.0
    count_rejected: bool = True
    max_draws: int | None = None
    ranges: bool = True
    gripper_offset: float = 0.0


@dataclass(frozen=True)
class Batch:
    """The admissible samples of one round.

    Attributes:
        x: The samples (module docstring).
        s0, b0: Their initial path parameters (N,) and bases (N, 2) [m].
        problems: Each sample's problem (its ranges' values set; the problem itself
            without ranges).
        cases: The problems stacked (:class:`~mmopt.sim.cases.CaseStack`).
        gripper: The grippers' starts (N, 3) [m], or None: on the desired points.
        extra: How many of ``x``'s coordinates are ranges.
    """

    x: np.ndarray
    s0: np.ndarray
    b0: np.ndarray
    problems: list[Problem]
    cases: CaseStack
    gripper: np.ndarray | None = None
    extra: int = 0

    def parameters(self, problem: Problem, k: int) -> dict[str, Any]:
        """Sample ``k``'s values of the ranges, by field (empty without ranges)."""
        if not self.extra:
            return {}
        return ranges.values(problem.verify_ranges, self.x[k, 3 : 3 + self.extra])


@dataclass(frozen=True)
class Outcome:
    """What a search spent and found."""

    evaluations: int
    drawn: int
    best: float
    found: dict[str, Any] | None
    visited: np.ndarray
    seconds: float

    def result(self, method: str, seed: int, **more: Any) -> dict[str, Any]:
        """The search's result as the reports take it, with ``more`` fields."""
        return {
            "method": method,
            **more,
            "evaluations": self.evaluations,
            "seconds": self.seconds,
            "seed": seed,
            "counterexample": self.found,
            "first_counterexample_evaluations": None if self.found is None else self.evaluations,
            "visited": self.visited,
        }


class Evaluation(NamedTuple):
    """One round's evaluation: the ``objective`` is compared with the threshold, the
    ``rank`` (often the same array) orders the samples for the refit, and ``detail`` is
    whatever the search's ``confirm`` needs besides (the rollouts' progress, say)."""

    objective: np.ndarray
    rank: np.ndarray
    detail: Any = None


Evaluate = Callable[[Batch], Evaluation]
#: ``admit(cases, s0, b0) -> mask`` of admissible samples.
Admit = Callable[[CaseStack, np.ndarray, np.ndarray], np.ndarray]
#: ``confirm(batch, k, detail) -> counterexample dict, or None`` (the replay refuted it).
Confirm = Callable[[Batch, int, Any], dict[str, Any] | None]


def minimise(
    problem: Problem,
    budget: int,
    seed: int,
    settings: CrossEntropy,
    admit: Admit,
    evaluate: Evaluate,
    threshold: float,
    confirm: Confirm,
) -> Outcome:
    """Minimise the objective over samples until ``budget`` evaluations are spent or a
    sample below ``threshold`` is confirmed (the module docstring)."""
    cfg = settings
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    extra = ranges.dims(problem.verify_ranges) if cfg.ranges else 0
    mean = cov = None
    used = drawn = fits = stale = 0
    best = run_best = math.inf
    found = None
    tried = np.zeros(coverage.CELLS, dtype=bool)
    while used < budget and (cfg.max_draws is None or drawn < cfg.max_draws * budget):
        if cfg.restart_every is not None and fits == cfg.restart_every:
            mean = cov = None
            fits = 0
        n = min(cfg.batch, budget - used) if cfg.count_rejected else cfg.batch
        grip = cfg.gripper_offset > 0.0
        if mean is None:
            x = _sample(problem, n, rng, None, None, extra, grip)
        else:
            wide = round(cfg.explore * n)  # a share stays uniform
            x = _sample(problem, n - wide, rng, mean, cov, extra, grip)
            if wide:
                x = np.vstack([x, _sample(problem, wide, rng, None, None, extra, grip)])
        s0, b0 = states(problem, x[:, :3])
        gripper = None
        if grip:
            gripper = problem.path.position(s0) + cfg.gripper_offset * x[:, -3:]
        problems = [problem] * len(x)
        if extra:  # each sample its own parameters
            problems = range_cases(problem, x[:, 3 : 3 + extra])
        cases = CaseStack.of(problems)
        keep = admit(cases, s0, b0)
        drawn += len(x)
        if not cfg.count_rejected:  # at most the rollouts the budget has left
            keep &= np.cumsum(keep) <= budget - used
        used += len(x) if cfg.count_rejected else int(keep.sum())
        if not keep.any():
            continue
        kept = np.flatnonzero(keep)
        batch = Batch(
            x[keep],
            s0[keep],
            b0[keep],
            [problems[k] for k in kept],
            cases.take(keep),
            None if gripper is None else gripper[keep],
            extra,
        )
        objective, rank, detail = evaluate(batch)
        tried |= coverage.visited(problem, batch.x[:, :3])
        k = int(np.argmin(objective))
        best = min(best, float(objective[k]))
        if objective[k] < threshold:
            found = confirm(batch, k, detail)
            if found is not None:
                found["evaluations"] = used
                break
        if cfg.uniform:
            continue
        if cfg.stall_batches is not None:
            low = float(np.min(rank))
            stale = 0 if low < run_best - cfg.stall_gain else stale + 1
            run_best = min(run_best, low)
            if stale >= cfg.stall_batches:  # settled on a near miss: start afresh
                mean = cov = None
                run_best, stale = math.inf, 0
                continue
        if np.isfinite(rank).sum() >= cfg.elite:
            mean, cov = refit(batch.x, rank, cfg.elite)
            fits += 1
    return Outcome(used, drawn, best, found, tried, time.perf_counter() - t0)


def state_samples(problem: Problem, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
    """The samples (n, 3) ``(s0, radius, angle)`` of given states (:func:`states`' inverse
    within the cap): where they sit in the searched space (its coverage)."""
    dg = problem.path.position(s0)[:, :2]
    d = dg - b0
    return np.c_[s0, np.hypot(d[:, 0], d[:, 1]), np.arctan2(d[:, 1], d[:, 0])]


def evaluate_starts(
    problem: Problem,
    s0: np.ndarray,
    b0: np.ndarray,
    gripper: np.ndarray | None,
    evaluate: Evaluate,
    threshold: float,
    confirm: Confirm,
) -> Outcome:
    """Evaluate given starts (the problem's own run restarted, say) in one batch, the
    problem's own parameters; confirm the lowest objective if it passes ``threshold``."""
    t0 = time.perf_counter()
    x = state_samples(problem, s0, b0)
    problems = [problem] * len(s0)
    batch = Batch(x, s0, b0, problems, CaseStack.of(problems), gripper)
    objective, _, detail = evaluate(batch)
    k = int(np.argmin(objective))
    found = None
    if objective[k] < threshold:
        found = confirm(batch, k, detail)
        if found is not None:
            found["evaluations"] = len(s0)
    tried = coverage.visited(problem, x)
    return Outcome(len(s0), len(s0), float(objective[k]), found, tried, time.perf_counter() - t0)
