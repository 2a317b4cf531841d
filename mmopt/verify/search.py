"""The cross-entropy method the verifier's rollout searches share.

A sample is an initial state ``(s0, radius, angle)`` of the base about the desired gripper
(:func:`mmopt.verify.states.states`), followed by one coordinate in [0, 1] per dimension of
the problem's ``[verify] ranges`` (:mod:`mmopt.ranges`), then, for a search that starts the
gripper off the desired point (``CrossEntropy.gripper_offset``), three in [-1, 1]: the
gripper's offset per axis in units of that offset. With ranges, each sample's rollouts use
its own parameters, the cases stacked as the closed loop stacks them
(:class:`mmopt.sim.cases.CaseStack`). Each round draws a batch (the first, and each
after a restart, from the search's proposal: uniform, or uniform within a focus the search
names), keeps the admissible samples, evaluates them, asks for a replay of those whose
objective passes the threshold, in the order they were drawn, and refits a Gaussian to
the elite (:func:`refit`). The baselines are the same loop without refits: "random, same
prior" draws from the search's own proposal (its focus, where it has one: the strongest
naive method that knows what the search knows), uniform random from the whole space.

Evaluations are counted one sample at a time: a round's rollouts run together, but a
search that stops on a counterexample is charged the samples drawn up to it, as one that
drew and rolled out one sample at a time would be (the refits come between rounds either
way). The baselines are counted the same way, and draws outside a focus count for neither.
Wall-clock seconds are charged the same way: each search its own drawing, refits and
confirmations, and its share of every closed loop it took part in (the round's rollouts,
by its share of the time their cases were simulated where the measure reports it, a
rollout stopped early costing less, else of their cases; the replays it read, up to its
first confirmed, by their share of the starts replayed; a round it stopped in, up to the
sample it stopped at), so that a search is charged what it would have spent in batches
of its own.

The searches differ only in what they evaluate and confirm (:mod:`.trap`, :mod:`.bounds`,
:mod:`.qp_loop`) and in their :class:`CrossEntropy` settings.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from mmopt import ranges
from mmopt.errors import ConfigError
from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack
from mmopt.verify import coverage
from mmopt.verify.results import Counterexample, SearchRun
from mmopt.verify.states import states


def range_cases(problem: Problem, u: np.ndarray, base: CaseStack | None = None) -> CaseStack:
    """The cases of the rows of ``u`` (n, dims) in [0, 1], stacked: ``problem`` with its
    ranges' values there set (:meth:`~mmopt.sim.cases.CaseStack.with_values`, no problem
    made per row; :meth:`Batch.sample_problem` makes one); ``base``: ``problem`` stacked once,
    if the caller keeps it."""
    base = CaseStack.of([problem]) if base is None else base
    cases = base.take(np.zeros(len(u), dtype=int))
    if not problem.verify_ranges:
        return cases
    return cases.with_values(ranges.columns(problem.verify_ranges, np.asarray(u)))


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
    lo, hi = _box(problem, extra, gripper)
    if mean is None or cov is None:
        x = rng.uniform(lo, hi, (n, len(lo)))
    else:
        x = rng.multivariate_normal(mean, cov, n)
    return np.clip(x, lo, hi)


def _box(problem: Problem, extra: int, gripper: bool) -> tuple[np.ndarray, np.ndarray]:
    """The samples' bounds, low and high (:func:`_sample`)."""
    g = 3 if gripper else 0
    lo = np.r_[problem.s_start, problem.bands.r_min, -math.pi, np.zeros(extra), -np.ones(g)]
    # s0 short of the path's end: a start there is no problem (start.s < s_end), and a
    # refitted Gaussian clipped to the box would put samples exactly on it
    s_top = np.nextafter(problem.path.s_end, -np.inf)
    hi = np.r_[s_top, problem.bands.r_max, math.pi, np.ones(extra), np.ones(g)]
    return lo, hi


def successor_samples(batch: Batch, s: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The samples (n, dims) of the states (s, b) the batch's rollouts ended in, each
    with its own sample's other coordinates (its ranges' values, its gripper offset),
    clipped to the samples' box; a row of NaN where a rollout reached the path's end or
    has no end state (:attr:`Evaluation.successors`)."""
    p, x = batch.problem, batch.x
    ok = np.isfinite(s) & np.isfinite(b).all(axis=1) & (s < p.path.s_end)
    out = np.full(x.shape, np.nan)
    if ok.any():
        lo, hi = _box(p, batch.extra, x.shape[1] > 3 + batch.extra)
        ends = np.c_[state_samples(p, s[ok], b[ok]), x[ok, 3:]]
        out[ok] = np.clip(ends, lo, hi)
    return out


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
        uniform: Never refit: a random baseline.
        focused: Whether the proposal is the search's focus, where it has one (the
            search and "random, same prior"); False: uniform over the whole space (the
            uniform random baseline).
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
        stop_above: The objective beyond which a rollout is of no use to the search, and
            may stop (the measure's ``stop_above``); None: every rollout runs its horizon.
            The random baseline, which asks only whether a sample ends below the
            threshold, of an objective that never goes back (the trap search's progress).
        follow: Samples of each round after the first drawn from where the last round's
            lowest-ranked rollouts ended (their :attr:`Evaluation.successors`), the rest
            as without: a search that follows the loop's own flow towards what it seeks
            (a trap the loop runs into). 0: none.
        opening: Samples of the first round, and of a round after a restart with nothing
            to follow (None: ``batch``): a small opening round lets the followed samples
            come early.
    """

    batch: int = 100
    elite: int = 10
    uniform: bool = False
    focused: bool = True
    restart_every: int | None = None
    stall_batches: int | None = None
    stall_gain: float = 1e-4
    explore: float = 0.0
    count_rejected: bool = True
    max_draws: int | None = None
    ranges: bool = True
    gripper_offset: float = 0.0
    stop_above: float | None = None
    follow: int = 0
    opening: int | None = None


@dataclass(frozen=True)
class Batch:
    """The admissible samples of one round.

    Attributes:
        x: The samples (module docstring).
        s0, b0: Their initial path parameters (N,) and bases (N, 2) [m].
        problem: The problem searched.
        cases: Each sample's case, stacked (:class:`~mmopt.sim.cases.CaseStack`): the
            problem with its ranges' values set (the problem itself without ranges).
        gripper: The grippers' starts (N, 3) [m], or None: on the desired points.
        extra: How many of ``x``'s coordinates are ranges.
        position: Each sample's place in its search's count of evaluations (N,), from 1:
            what the search has spent when it reaches that sample, drawn one by one.
    """

    x: np.ndarray
    s0: np.ndarray
    b0: np.ndarray
    problem: Problem
    cases: CaseStack
    gripper: np.ndarray | None = None
    extra: int = 0
    position: np.ndarray | None = None

    def parameters(self, k: int) -> dict[str, Any]:
        """Sample ``k``'s values of the ranges, by field (empty without ranges)."""
        if not self.extra:
            return {}
        return ranges.values(self.problem.verify_ranges, self.x[k, 3 : 3 + self.extra])

    def sample_problem(self, k: int) -> Problem:
        """Sample ``k``'s case as a problem (its ranges' values set): what its replay runs."""
        if not self.extra:
            return self.problem
        return self.problem.with_values(self.parameters(k))


@dataclass(frozen=True)
class Outcome:
    """What a search spent and found: ``evaluations`` (rollouts, counted as the module
    docstring says) and ``seconds`` (its wall-clock share, likewise) up to its first
    counterexample, or its whole budget where it found none."""

    evaluations: int
    drawn: int
    best: float
    found: Counterexample | None
    visited: np.ndarray
    seconds: float

    def result(self, method: str, seed: int, **more: Any) -> SearchRun[Any]:
        """The search's run as the reports take it (``more``: :class:`SearchRun`'s other
        fields), its best objective and the cells it visited."""
        best = self.best if math.isfinite(self.best) else None
        return SearchRun.stopping_at(
            method, seed, self.evaluations, self.seconds, self.found, best=best,
            visited=self.visited, **more,
        )  # fmt: skip


class Evaluation(NamedTuple):
    """One round's evaluation: the ``objective`` is compared with the threshold, the
    ``rank`` (often the same array) orders the samples for the refit, ``detail`` is
    whatever the search's ``confirm`` needs besides (the rollouts' progress, say), and
    ``successors`` (n, dims), where given, the sample of the state each rollout ended in
    (a row of NaN where none: :attr:`CrossEntropy.follow`)."""

    objective: np.ndarray
    rank: np.ndarray
    detail: Any = None
    successors: np.ndarray | None = None


Evaluate = Callable[[Batch], Evaluation]
#: ``admit(cases, s0, b0) -> mask`` of admissible samples.
Admit = Callable[[CaseStack, np.ndarray, np.ndarray], np.ndarray]
#: ``focus(values, b0) -> mask``: which samples lie in a search's proposal, from their
#: ranges' values by field (:func:`mmopt.ranges.columns`) and initial bases (n, 2).
Focus = Callable[[dict[str, np.ndarray], np.ndarray], np.ndarray]
#: ``confirm(batch, ks, detail) -> for each sample in ks, in order, its counterexample
#: or None (the replay refuted it)``: an iterable, lazy where a replay is dear (the
#: search stops at the first confirmed), or the replays of ``ks`` run together.
Confirm = Callable[[Batch, list[int], Any], Iterable[Counterexample | None]]


#: The rollout searches' methods, by name: the search and the two random baselines.
METHODS = {
    "cross-entropy": "cross-entropy search over rollouts",
    "random-prior": "random, same prior",
    "random": "uniform random initial states",
}


def settings_of(method: str, search: CrossEntropy) -> CrossEntropy:
    """The settings of ``method`` (:data:`METHODS`) beside the search's own: the search's;
    "random, same prior": its draws, from its own proposal, without refits; uniform random:
    the same from the whole space."""
    if method == "cross-entropy":
        return search
    return replace(search, uniform=True, focused=method == "random-prior")


def check_methods(methods: Sequence[str], allowed: Iterable[str] = METHODS) -> Sequence[str]:
    """``methods`` if each is one of ``allowed`` (default :data:`METHODS`), else ConfigError."""
    allowed = list(allowed)
    for method in methods:
        if method not in allowed:
            raise ConfigError("method", method, "one of " + ", ".join(map(repr, allowed)))
    return methods


#: ``measure(cases, s0, b0, gripper, stop_above=None) -> arrays by name``: what the
#: rollouts of N starts (their cases stacked, each a problem as it is) measured, case by
#: case (margins, progress); many searches' starts measured at once. ``gripper`` (N, 3):
#: each start's gripper (None: every one on its desired point). ``stop_above`` (N,), where
#: given, is each start's search's :attr:`CrossEntropy.stop_above` (inf: none).
Measure = Callable[..., dict[str, np.ndarray]]
#: ``judge(batch, measured) -> Evaluation``: a search's evaluation of its own batch from
#: what its rollouts measured (:data:`Measure`, sliced to the batch).
Judge = Callable[[Batch, dict[str, np.ndarray]], Evaluation]


#: ``prefetch(pending)``: told, each round of :func:`minimise_together` before the searches
#: take their evaluations, the samples each will ask its ``confirm`` about, as ``(batch,
#: ks)`` pairs (:meth:`Minimisation.candidates`): their replays can then run in one closed
#: loop, the confirmations reading them (a store by start: :class:`~.rollouts.Replays`).
Prefetch = Callable[[Sequence[tuple[Batch, list[int]]]], None]


class Candidates(NamedTuple):
    """A round's candidates of many searches, end to end (:func:`candidate_starts`).

    Attributes:
        problems: Each one's case as a problem (:meth:`Batch.sample_problem`).
        s0, b0: Their starts (n,), (n, 2) [m].
        gripper: Their grippers' starts (n, 3) [m]: their batch's, or the desired points.
    """

    problems: list[Problem]
    s0: np.ndarray
    b0: np.ndarray
    gripper: np.ndarray


def candidate_starts(pending: Sequence[tuple[Batch, list[int]]]) -> Candidates:
    """The starts of a :data:`Prefetch`'s ``pending`` candidates, in order."""
    return Candidates(
        [b.sample_problem(k) for b, ks in pending for k in ks],
        np.concatenate([b.s0[ks] for b, ks in pending]),
        np.concatenate([b.b0[ks] for b, ks in pending]),
        np.concatenate(
            [
                b.problem.path.position(b.s0[ks]) if b.gripper is None else b.gripper[ks]
                for b, ks in pending
            ]
        ),
    )


#: A focused proposal draws up to this many uniform samples per sample it keeps.
FOCUS_DRAWS = 20
#: Samples below the threshold replayed per round at most, in the order they were drawn.
CONFIRM_PER_ROUND = 3


#: A round's samples and their starts: ``(x, s0, b0, cases)``.
Drawn = tuple[np.ndarray, np.ndarray, np.ndarray, CaseStack]


class Minimisation:
    """One search of :func:`minimise`, a round at a time: :meth:`next_batch` draws the
    round's admissible samples, :meth:`take` takes their evaluation (replays those that
    pass the threshold, refits). :func:`minimise_together` runs many in step, their
    rollouts measured together.

    ``focus`` (:data:`Focus`), if given, is the search's proposal where it knows
    where to look (near the obstacles' R_L for the clearance bounds, say): its first
    round, and each after a restart, is drawn uniformly within it. The uniform baseline
    (``settings.uniform``) never focuses.
    """

    def __init__(
        self,
        problem: Problem,
        budget: int,
        seed: int,
        settings: CrossEntropy,
        admit: Admit,
        threshold: float,
        confirm: Confirm,
        focus: Focus | None = None,
    ) -> None:
        self.problem, self.budget, self.cfg = problem, budget, settings
        self.admit, self.threshold, self.confirm = admit, threshold, confirm
        self.focus = focus
        self.rng = np.random.default_rng(seed)
        self.base = CaseStack.of([problem])
        self.seconds = 0.0  # wall-clock seconds charged (module docstring)
        self.extra = ranges.dims(problem.verify_ranges) if settings.ranges else 0
        self.mean: np.ndarray | None = None
        self.cov: np.ndarray | None = None
        self.used = self.drawn = self.fits = self.stale = 0
        self.best = self.run_best = math.inf
        self.successors: np.ndarray | None = None  # the next round's followed samples
        self.found: Counterexample | None = None
        self.tried = np.zeros(coverage.CELLS, dtype=bool)
        self.done = False

    def _budget_left(self) -> bool:
        cfg = self.cfg
        return self.used < self.budget and (
            cfg.max_draws is None or self.drawn < cfg.max_draws * self.budget
        )

    def next_batch(self) -> Batch | None:
        """The next round's admissible samples (rounds with none are drawn and counted,
        as the budget says); None when the search is done."""
        t0 = time.perf_counter()
        try:
            return self._next_batch()
        finally:
            self.seconds += time.perf_counter() - t0

    def _next_batch(self) -> Batch | None:
        cfg, problem = self.cfg, self.problem
        while not self.done and self._budget_left():
            if cfg.restart_every is not None and self.fits == cfg.restart_every:
                self.mean = self.cov = None
                self.fits = 0
            size = cfg.batch
            if cfg.opening is not None and self.mean is None and self.successors is None:
                size = cfg.opening
            n = min(size, self.budget - self.used) if cfg.count_rejected else size
            x, s0, b0, cases = self._draw(n)
            gripper = None
            if cfg.gripper_offset > 0.0:
                gripper = problem.path.position(s0) + cfg.gripper_offset * x[:, -3:]
            keep = self.admit(cases, s0, b0)
            self.drawn += len(x)
            if not cfg.count_rejected:  # at most the rollouts the budget has left
                keep &= np.cumsum(keep) <= self.budget - self.used
            counted = np.ones(len(x), dtype=bool) if cfg.count_rejected else keep
            position = self.used + np.cumsum(counted)
            self.used += int(counted.sum())
            if not keep.any():
                continue
            return Batch(
                x[keep],
                s0[keep],
                b0[keep],
                problem,
                cases.take(keep),
                None if gripper is None else gripper[keep],
                self.extra,
                position[keep],
            )
        self.done = True
        return None

    def _draw(self, n: int) -> Drawn:
        """The round's ``n`` samples and their starts ``(x, s0, b0, cases)``:
        from the refitted Gaussian, a share :attr:`CrossEntropy.explore` from the
        proposal; or, at the start and after a restart, from the proposal alone
        (:meth:`_proposal`)."""
        followed = self.successors[:n] if self.successors is not None else None
        self.successors = None
        if followed is not None and len(followed):
            n -= len(followed)
            return _joined([self._starts(followed)] + ([self._fresh(n)] if n else []))
        return self._fresh(n)

    def _fresh(self, n: int) -> Drawn:
        """:meth:`_draw`'s ``n`` samples other than the followed ones."""
        if self.mean is None:
            return self._proposal(n)
        wide = round(self.cfg.explore * n)
        grip = self.cfg.gripper_offset > 0.0
        x = _sample(self.problem, n - wide, self.rng, self.mean, self.cov, self.extra, grip)
        drawn = self._starts(x)
        if not wide:
            return drawn
        return _joined([drawn, self._proposal(wide)])

    def _proposal(self, n: int) -> Drawn:
        """``n`` samples of the search's proposal and their starts: uniform, or where the
        search has a ``focus``, uniform samples drawn until ``n`` of them lie in it (those
        outside are no evaluations: nothing is rolled out from them)."""
        focused = self.focus is not None and self.cfg.focused
        grip = self.cfg.gripper_offset > 0.0
        draws = n * FOCUS_DRAWS if focused else n
        x = _sample(self.problem, draws, self.rng, None, None, self.extra, grip)
        if focused:
            _, b0 = states(self.problem, x[:, :3])
            u = x[:, 3 : 3 + self.extra]
            values = ranges.columns(self.problem.verify_ranges, u) if self.extra else {}
            near = np.flatnonzero(self.focus(values, b0))[:n]  # type: ignore[misc]
            x = x[near] if len(near) else x[:n]  # (none in the focus: uniform draws)
        return self._starts(x)

    def _starts(self, x: np.ndarray) -> Drawn:
        """Samples ``x`` and their starts: ``(x, s0, b0, cases)``, each sample its own
        parameters (:func:`range_cases`)."""
        s0, b0 = states(self.problem, x[:, :3])
        if not self.extra:
            return x, s0, b0, self.base.take(np.zeros(len(x), dtype=int))
        return x, s0, b0, range_cases(self.problem, x[:, 3 : 3 + self.extra], self.base)

    def candidates(self, objective: np.ndarray) -> list[int]:
        """The samples of a round (by their ``objective``) that :meth:`take` asks
        ``confirm`` about: those below the threshold, in the order they were drawn, at
        most :data:`CONFIRM_PER_ROUND`."""
        return np.flatnonzero(objective < self.threshold)[:CONFIRM_PER_ROUND].tolist()

    def take(
        self, batch: Batch, evaluation: Evaluation, seconds: float = 0.0, per_replay: float = 0.0
    ) -> None:
        """The round's evaluation: replay the samples below the threshold, in the order they
        were drawn (at most :data:`CONFIRM_PER_ROUND`), the search ending on the first
        confirmed, charged up to that sample (:attr:`Batch.position`: what a search drawing
        one sample at a time would have spent); then refit, restart or go on. ``seconds``:
        its share of the round's closed loops (module docstring), charged likewise;
        ``per_replay``: a replay's share of the loop that ran them ahead, charged for each
        replay up to the first confirmed."""
        t0 = time.perf_counter()
        share, replays = self._take(batch, evaluation)
        self.seconds += time.perf_counter() - t0 + seconds * share + per_replay * replays

    def _take(self, batch: Batch, evaluation: Evaluation) -> tuple[float, int]:
        """:meth:`take`'s work: the share of the round's samples the search is charged,
        and the replays it read."""
        objective, _, detail, _ = evaluation
        self.tried |= coverage.visited(self.problem, batch.x[:, :3])
        self.best = min(self.best, float(np.min(objective)))
        ks = self.candidates(objective)
        confirmed = self.confirm(batch, ks, detail) if ks else ()
        for j, (k, found) in enumerate(zip(ks, confirmed, strict=True)):
            if found is not None:
                if batch.position is not None:
                    self.used = int(batch.position[k])
                self.found, self.done = replace(found, evaluations=self.used), True
                return (k + 1) / len(batch.s0), j + 1
        self._refit(batch, evaluation)
        return 1.0, len(ks)

    def _refit(self, batch: Batch, evaluation: Evaluation) -> None:
        """After a round without a confirmed sample: the followed samples, the restart or
        the refit."""
        cfg = self.cfg
        rank = evaluation.rank
        if cfg.uniform:
            return
        if cfg.follow and evaluation.successors is not None:
            nxt = evaluation.successors
            order = [k for k in np.argsort(rank, kind="stable") if np.isfinite(rank[k])]
            order = [k for k in order if np.isfinite(nxt[k]).all()][: cfg.follow]
            self.successors = nxt[order] if order else None
        if cfg.stall_batches is not None:
            low = float(np.min(rank))
            self.stale = 0 if low < self.run_best - cfg.stall_gain else self.stale + 1
            self.run_best = min(self.run_best, low)
            if self.stale >= cfg.stall_batches:  # settled on a near miss: start afresh
                self.mean = self.cov = None
                self.run_best, self.stale = math.inf, 0
                return
        if np.isfinite(rank).sum() >= cfg.elite:
            self.mean, self.cov = refit(batch.x, rank, cfg.elite)
            self.fits += 1

    def outcome(self) -> Outcome:
        """What the search spent and found."""
        return Outcome(self.used, self.drawn, self.best, self.found, self.tried, self.seconds)


def _joined(parts: Sequence[Drawn]) -> Drawn:
    """Drawn samples and their starts ``(x, s0, b0, cases)``, one part after another."""
    return (
        np.vstack([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        np.vstack([p[2] for p in parts]),
        CaseStack.concat([p[3] for p in parts]),
    )


def minimise(
    problem: Problem,
    budget: int,
    seed: int,
    settings: CrossEntropy,
    admit: Admit,
    evaluate: Evaluate,
    threshold: float,
    confirm: Confirm,
    focus: Focus | None = None,
) -> Outcome:
    """Minimise the objective over samples until ``budget`` evaluations are spent or a
    sample below ``threshold`` is confirmed (the module docstring; ``focus``: the
    search's proposal, :class:`Minimisation`)."""
    search = Minimisation(problem, budget, seed, settings, admit, threshold, confirm, focus)
    while (batch := search.next_batch()) is not None:
        t0 = time.perf_counter()
        evaluation = evaluate(batch)
        search.take(batch, evaluation, time.perf_counter() - t0)
    return search.outcome()


def minimise_together(
    searches: Sequence[tuple[Minimisation, Judge]],
    measure: Measure,
    prefetch: Prefetch | None = None,
) -> list[Outcome]:
    """Run ``searches`` (each with its judge) in step: each round, every search still
    going draws its batch, the batches are measured in one call of ``measure`` (one closed
    loop at the sum of their sizes: the loop's cost per tick is mostly its own, not its
    cases'; a batch drawn twice, as baselines of one seed draw it, measured once; the
    grippers of batches that start them on the desired point given as those points where
    others start them off it; each start stopped at its own search's
    :attr:`CrossEntropy.stop_above`), and each search takes its own slice, ``prefetch``
    (if given) first told every search's candidates of the round, so that their replays
    run together. Each search's outcome is what :func:`minimise` gives it alone: its
    samples and choices depend on its own batches only, and each case of a closed loop
    runs as it would alone."""
    while True:
        batches = {
            i: b for i, (search, _) in enumerate(searches) if (b := search.next_batch()) is not None
        }
        if not batches:
            break
        keys = {i: (*_key(b), searches[i][0].cfg.stop_above) for i, b in batches.items()}
        first: dict[tuple, int] = {}  # each distinct batch (and stop) by its first search
        for i, key in keys.items():
            first.setdefault(key, i)
        unique = [batches[i] for i in first.values()]
        stops = [searches[i][0].cfg.stop_above for i in first.values()]
        gripper = None
        if any(b.gripper is not None for b in unique):
            gripper = np.concatenate(
                [b.problem.path.position(b.s0) if b.gripper is None else b.gripper for b in unique]
            )
        extra = {}
        if any(stop is not None for stop in stops):
            each = zip(unique, stops, strict=True)
            extra["stop_above"] = np.concatenate(
                [np.full(len(b.s0), math.inf if v is None else v) for b, v in each]
            )
        t0 = time.perf_counter()
        measured = measure(
            CaseStack.concat([b.cases for b in unique]),
            np.concatenate([b.s0 for b in unique]),
            np.concatenate([b.b0 for b in unique]),
            gripper,
            **extra,
        )
        spent = time.perf_counter() - t0
        ends = np.cumsum([0] + [len(b.s0) for b in unique])
        where = {key: slice(ends[j], ends[j + 1]) for j, key in enumerate(first)}
        # each search charged its batch's share of the loop, what it would pay alone: by
        # the simulated time its cases ran where the measure says (a rollout stopped early
        # costs less), else by its cases
        weight = measured.get("simulated", np.ones(ends[-1]))
        total = max(float(np.sum(weight)), 1e-300)
        seconds = {i: spent * float(np.sum(weight[where[keys[i]]])) / total for i in batches}
        judged = {
            i: searches[i][1](b, {k: v[where[keys[i]]] for k, v in measured.items()})
            for i, b in batches.items()
        }
        per_start = 0.0
        if prefetch is not None:
            asked = {i: searches[i][0].candidates(judged[i].objective) for i in batches}
            asks = {i: ks for i, ks in asked.items() if ks}
            if asks:
                t0 = time.perf_counter()
                prefetch([(batches[i], ks) for i, ks in asks.items()])
                per_start = (time.perf_counter() - t0) / sum(map(len, asks.values()))
        for i, b in batches.items():  # the replays by their share of the starts
            searches[i][0].take(b, judged[i], seconds[i], per_start)
    return [search.outcome() for search, _ in searches]


def _key(batch: Batch) -> tuple:
    """What makes two batches the same starts: their samples (which fix the rest)."""
    return batch.x.shape, batch.x.tobytes()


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
    batch = Batch(x, s0, b0, problem, CaseStack.repeat(problem, len(s0)), gripper)
    objective, _, detail, _ = evaluate(batch)
    k = int(np.argmin(objective))
    found = None
    if objective[k] < threshold:
        found = next(iter(confirm(batch, [k], detail)))
        if found is not None:
            found = replace(found, evaluations=len(s0))
    tried = coverage.visited(problem, x)
    return Outcome(len(s0), len(s0), float(objective[k]), found, tried, time.perf_counter() - t0)
