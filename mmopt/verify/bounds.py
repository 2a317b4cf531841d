"""Bound-violation search: initial states from which the closed loop breaks a bound.

The properties (margins >= 0 where they hold, as in :mod:`mmopt.sim.metrics`):

- ``clearance``: the base stays outside every obstacle's R_L (it starts outside);
- ``thm21``: Theorem 2.1, within R_L of the nearest obstacle its distance never decreases;
- ``bound14``: eq. (14), ``R_min - |e| <= rho(r_gb)`` and ``d(r_gb) <= R_max + |e|``;
- ``bound15``: eq. (15) with v0, ``|e(t)| <= exp(-gamma t)|e(0)| + v0 (1 - exp(-gamma t))/gamma``.

Each is searched over initial states (the path parameter and the base about the desired
gripper, outside R_L and on the gripper's side of every wall; the gripper on the desired
point, except for eq. (15), whose search starts it up to ``GRIPPER_OFFSET`` off it per axis:
the bound as the paper states it, from e(0)), and over the parameter ranges and obstacle
placements the problem file allows (``[verify] ranges``, :mod:`mmopt.ranges`), by the
cross-entropy method on batched rollouts of each loop the verifier covers
(:mod:`mmopt.verify.rollouts`), against two baselines with the same budget: "random, same
prior" (the search's own first draws, without refits) and uniform random states. A
violation counts only when one run of the same loop from there (at ``REPLAY_HZ`` for the
ideal rates) reports the same margin below ``-MARGIN_TOL``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack
from mmopt.sim.loop import simulate
from mmopt.sim.metrics import RunMetrics, clearance_margin, compute_metrics
from mmopt.sim.observers import MetricsObserver
from mmopt.sim.trace import Trace
from mmopt.verify.results import BoundCounterexample, SearchRun
from mmopt.verify.rollouts import (
    IDEAL_RATES,
    Loop,
    Replays,
    own_run_starts,
    replay_command,
    rollout,
    set_options,
    start_problem,
)
from mmopt.verify.search import (
    METHODS,
    Admit,
    Batch,
    Confirm,
    CrossEntropy,
    Evaluation,
    Focus,
    Judge,
    Measure,
    Minimisation,
    Prefetch,
    candidate_starts,
    check_methods,
    evaluate_starts,
    minimise_together,
    settings_of,
)
from mmopt.verify.states import admissible, near_r_l, outside

PROPERTIES = ("clearance", "thm21", "bound14", "bound15")
#: How far off the desired point, per axis, the eq. (15) search may start the gripper [m].
GRIPPER_OFFSET = 0.05


def own_margins(metrics: RunMetrics, problem: Problem) -> dict[str, float | None]:
    """A run's margins of the searched properties (``>= 0``: held throughout that run)."""
    return {
        "clearance": clearance_margin(metrics, problem),
        "thm21": metrics.thm21_margin,
        "bound14": metrics.bound14_margin,
        "bound15": metrics.bound15_margin,
    }


HORIZON = 20.0
#: The share of every cross-entropy batch still drawn uniformly, so that the search keeps
#: looking elsewhere when its distribution has settled on a near miss.
EXPLORE = 0.2
#: A cross-entropy run that has not lowered its best score by STALL_GAIN in STALL_BATCHES
#: batches restarts from uniform samples.
STALL_BATCHES = 3
STALL_GAIN = 1e-4
#: The replay that confirms a violation runs every loop at this rate [Hz], ten times the
#: searches' rollouts (1 / STEP): the discretisation's own O(h^2) excursions (a base moving
#: tangentially on the R_max sphere drifts out by (v h)^2 / 2R, 1.6e-5 m at 20 Hz) shrink a
#: hundredfold, below MARGIN_TOL, while the laws' real violations stay.
REPLAY_HZ = 200.0
#: A margin counts as broken below this (past rounding) [m or m/s].
MARGIN_TOL = 1e-6
#: The obstacle bounds' searches (clearance, Theorem 2.1) start, and restart, from bases
#: within this distance of the nearest obstacle's R_L [m] (:func:`near_r_l`), and draw the
#: explored share of their refitted rounds there too; so does "random, same prior", and
#: uniform random draws from the whole space.
FOCUS_WIDTH = 0.05
#: The properties whose searches have that focus.
FOCUSED = ("clearance", "thm21")


def focused(problem: Problem, prop: str) -> bool:
    """Whether the search for a violation of ``prop`` draws from the focus near R_L (an
    obstacle bound, on a problem with obstacles)."""
    return prop in FOCUSED and bool(problem.obstacles)


def rollout_margins(
    cases: CaseStack,
    loop: Loop,
    s0: np.ndarray,
    b0: np.ndarray,
    gripper: np.ndarray | None = None,
    horizon: float = HORIZON,
    hz: float | None = None,
) -> dict[str, np.ndarray]:
    """The worst margin of each property over N rollouts of ``loop`` (at ``hz`` if given)
    from (s0, b0, gripper), case k in ``cases``' (stacked problems as they are), measured
    by the run metrics' own reducers; inf where the arm cannot take the start (not a state
    the loop can be in), and for Theorem 2.1 where the base never came within R_L (a single
    run's metrics say None)."""
    measured = MetricsObserver(len(s0), margins_only=True)
    rollout(cases, loop, s0, b0, horizon, [measured], gripper, hz=hz)
    return measured.margins


def replay(
    problem: Problem,
    loop: Loop,
    s0: float,
    b0: np.ndarray,
    gripper: np.ndarray | None = None,
    horizon: float = HORIZON,
) -> dict[str, float | None]:
    """The margins of one run of ``loop`` from (s0, b0, gripper) (ideal rates: every loop
    at ``REPLAY_HZ``)."""
    hz = REPLAY_HZ if loop.ideal_hz is not None else None
    start = start_problem(problem, loop, s0, b0, horizon, gripper, hz)
    return own_margins(compute_metrics(simulate(start), start), problem)


def replay_many(
    problems: Sequence[Problem],
    loop: Loop,
    s0: np.ndarray,
    b0: np.ndarray,
    gripper: np.ndarray | None = None,
    horizon: float = HORIZON,
) -> dict[str, np.ndarray]:
    """:func:`replay` of N starts in one closed loop (their margins (N,) by property, inf
    where :func:`replay` says None): the same runs, case by case (a test holds them to
    :func:`replay`'s), for the cost of about one. A start replayed before in this process
    is not run again (:data:`REPLAYED`); a gripper on its desired point is that start
    given as the point (``gripper`` None: every one there)."""
    if gripper is None:  # the point the loop would start it on (the same numbers)
        gripper = problems[0].path.position(np.asarray(s0, dtype=np.float64))
    keys = [
        (p, loop.key, horizon, float(s), tuple(b), tuple(g))
        for p, s, b, g in zip(problems, s0.tolist(), b0.tolist(), gripper.tolist(), strict=True)
    ]

    def run(new: list[int]) -> list[dict[str, float]]:
        hz = REPLAY_HZ if loop.ideal_hz is not None else None
        cases = CaseStack.of([problems[k] for k in new])
        margins = rollout_margins(cases, loop, s0[new], b0[new], gripper[new], horizon, hz)
        return [{prop: float(v[j]) for prop, v in margins.items()} for j in range(len(new))]

    known = REPLAYED.many(keys, run)
    return {prop: np.array([m[prop] for m in known]) for prop in PROPERTIES}


#: The bound replays (:func:`replay_many`) kept per process.
REPLAYED = Replays(4096)


def replay_candidates(loop: Loop) -> Prefetch:
    """A round's candidates of the bound searches in ``loop`` replayed in one closed loop
    (:func:`replay_many`), which each search's confirmation then reads."""

    def prefetch(pending: Sequence[tuple[Batch, list[int]]]) -> None:
        c = candidate_starts(pending)
        replay_many(c.problems, loop, c.s0, c.b0, c.gripper)

    return prefetch


def search_score(problem: Problem, prop: str, margins: dict[str, np.ndarray]) -> np.ndarray:
    """What the cross-entropy step ranks samples by: the property's margin, except that
    Theorem 2.1's margin exists only for rollouts that enter an R_L circle; the others rank
    after every one that did, by how close they came (V_max above their clearance margin,
    so that the search first learns to reach R_L, then to close in inside it)."""
    margin = margins[prop]
    if prop != "thm21":
        return margin
    never = ~np.isfinite(margin)
    return np.where(never, problem.gains.v_max + margins["clearance"], margin)


class _Search(NamedTuple):
    admit: Admit
    judge: Judge
    confirm: Confirm
    focus: Focus | None


def _search(problem: Problem, prop: str, loop: Loop) -> _Search:
    """What a search for a violation of ``prop`` in ``loop`` admits, how it judges its
    rollouts' margins (:func:`measure`), what it confirms."""

    def admit(cases: CaseStack, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
        return outside(cases, b0) & admissible(problem, s0, b0)

    def judge(batch: Batch, margins: dict[str, np.ndarray]) -> Evaluation:
        return Evaluation(margins[prop], search_score(problem, prop, margins), margins[prop])

    def one(
        batch: Batch, k: int, margin: np.ndarray, replayed: float
    ) -> BoundCounterexample | None:
        if not replayed < -MARGIN_TOL:
            return None
        s, b, parameters = float(batch.s0[k]), batch.b0[k], batch.parameters(k)
        g = None if batch.gripper is None else batch.gripper[k]
        gripper = None if g is None else (float(g[0]), float(g[1]), float(g[2]))
        sets = set_options(parameters)
        return BoundCounterexample(
            s=s,
            b=(b[0], b[1]),
            gripper=gripper,
            parameters=parameters,
            loop=loop.key,
            margin=float(margin[k]),
            replayed_margin=replayed,
            replay_command=replay_command(problem, loop, s, b, gripper, sets, " --bounds"),
        )

    def confirm(
        batch: Batch, ks: list[int], margin: np.ndarray
    ) -> list[BoundCounterexample | None]:
        grippers = None if batch.gripper is None else batch.gripper[ks]
        problems = [batch.sample_problem(k) for k in ks]
        replayed = replay_many(problems, loop, batch.s0[ks], batch.b0[ks], grippers)[prop]
        return [one(batch, k, margin, float(r)) for k, r in zip(ks, replayed, strict=True)]

    def focus(values: dict[str, np.ndarray], b0: np.ndarray) -> np.ndarray:
        return near_r_l(problem, values, b0, FOCUS_WIDTH)

    return _Search(admit, judge, confirm, focus if focused(problem, prop) else None)


def measure(loop: Loop) -> Measure:
    """The bound searches' measure in ``loop``: every property's margin of each rollout
    (:func:`rollout_margins`)."""

    def run(
        cases: CaseStack, s0: np.ndarray, b0: np.ndarray, gripper: np.ndarray | None
    ) -> dict[str, np.ndarray]:
        return rollout_margins(cases, loop, s0, b0, gripper)

    return run


def _minimisation(
    problem: Problem,
    prop: str,
    budget: int,
    seed: int,
    method: str,
    loop: Loop,
    batch: int,
    elite: int,
) -> tuple[Minimisation, Judge]:
    ours = CrossEntropy(
        batch=batch,
        elite=elite,
        stall_batches=STALL_BATCHES,
        stall_gain=STALL_GAIN,
        explore=EXPLORE,
        gripper_offset=GRIPPER_OFFSET if prop == "bound15" else 0.0,
    )
    settings = settings_of(method, ours)
    admit, judge, confirm, focus = _search(problem, prop, loop)
    search = Minimisation(problem, budget, seed, settings, admit, -MARGIN_TOL, confirm, focus)
    return search, judge


def search_bounds(
    problem: Problem,
    budget: int = 1000,
    seeds: Sequence[int] = (0,),
    loop: Loop = IDEAL_RATES,
    props: Sequence[str] = PROPERTIES,
    methods: Sequence[str] = tuple(METHODS),
    batch: int = 100,
    elite: int = 10,
) -> dict[tuple[str, str, int], SearchRun[BoundCounterexample]]:
    """Minimise the worst margin of each property in ``props`` in ``loop`` over initial
    states and the problem's ``[verify] ranges`` (module docstring;
    :mod:`mmopt.verify.search`), by each method and seed: the results by
    ``(prop, method, seed)``.

    ``"cross-entropy"`` is the search; the baselines, the same budget and no refits, are
    ``"random-prior"`` (random, same prior: the search's own proposal, near R_L for the
    obstacle bounds, the whole space for the others) and ``"random"`` (uniform states).
    All run in step (:func:`~mmopt.verify.search.minimise_together`): their rollouts are
    one closed loop a round, and each result is what the search gives alone
    (:func:`search_bound`).
    """
    keys = [
        (prop, method, seed)
        for seed in seeds
        for prop in props
        for method in check_methods(methods)
    ]
    searches = [
        _minimisation(problem, prop, budget, seed, method, loop, batch, elite)
        for prop, method, seed in keys
    ]
    outcomes = minimise_together(searches, measure(loop), replay_candidates(loop))
    return {key: o.result(METHODS[key[1]], key[2]) for key, o in zip(keys, outcomes, strict=True)}


def search_bound(
    problem: Problem,
    prop: str,
    budget: int = 1000,
    seed: int = 0,
    batch: int = 100,
    elite: int = 10,
    method: str = "cross-entropy",
    loop: Loop = IDEAL_RATES,
) -> SearchRun[BoundCounterexample]:
    """One search of :func:`search_bounds`: ``prop`` by ``method`` from ``seed``."""
    found = search_bounds(problem, budget, [seed], loop, [prop], [method], batch, elite)
    return found[prop, method, seed]


def restart_own_run(
    problem: Problem,
    loop: Loop,
    trace: Trace | None = None,
    props: Sequence[str] = PROPERTIES,
) -> dict[str, SearchRun[BoundCounterexample]]:
    """The problem's own run in ``loop`` restarted from its states every second or so
    (:func:`mmopt.verify.rollouts.own_run_starts`), each rollout a candidate violation of
    every property in ``props`` over the searches' horizon (``trace``: that run, if already
    run). The rollouts are run once for all the properties; each property's result is as
    :func:`search_bound`'s."""
    s0, b0, gripper = own_run_starts(problem, loop, trace)
    margins = rollout_margins(CaseStack.repeat(problem, len(s0)), loop, s0, b0, gripper)
    out = {}
    for prop in props:
        _, judge, confirm, _ = _search(problem, prop, loop)

        def evaluate(batch: Batch, judge: Judge = judge) -> Evaluation:
            return judge(batch, margins)

        found = evaluate_starts(problem, s0, b0, gripper, evaluate, -MARGIN_TOL, confirm)
        out[prop] = found.result(f"restarts of the problem's own run ({len(s0)} states)", 0)
    return out
