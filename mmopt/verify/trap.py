"""Trapping search: initial states from which the closed loop makes no progress.

A trap is weaker than an equilibrium (:mod:`mmopt.verify.deadlock`): the base may keep
moving (the escape of eq. 6 kicking it back and forth, say) while the virtual vehicle stays
put. The search minimises the progress ``s(T) - s(0)`` over a horizon T, over initial
states ``(s0, b0)`` with the base in the band annulus about the desired gripper, on the
gripper's side of every wall (:func:`mmopt.verify.states.admissible`), and the gripper on
the desired point.

The closed loop is rolled out for many initial states at once, in each of the loops the
verifier covers (:mod:`mmopt.verify.rollouts`: the problem's rates, ideal rates). The
search is the cross-entropy method (sample, keep the elite with the least progress, refit
a Gaussian, repeat), a standard falsification optimiser, that also follows the loop: each
round after a small first one starts :data:`FOLLOW` rollouts where the last round's
slowest ended (a trap the closed loop runs into lies on its own flow, as trajectory
splitting exploits in rare-event simulation). The baseline is uniform random sampling
with the same budget of rollouts, which is also the baseline with the search's prior
("random, same prior": the search's first round and every restart are uniform). A
candidate counts only when its replay (one run of the same loop, started there) shows it:
progress below ``TRAP_FRACTION`` of what the horizon allows, s short of its end.

The problem's ``[verify] ranges`` (parameters, obstacle placements) are searched with the
initial states (:mod:`mmopt.verify.search`). The same trap is also sought by multiple
shooting through the ideal-rate loop's discretisation (:mod:`mmopt.verify.shooting`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from mmopt.errors import ConfigError
from mmopt.paths import Path
from mmopt.problem import Problem
from mmopt.sim.batch import simulate_batch
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Tick
from mmopt.sim.metrics import compute_metrics
from mmopt.verify.results import Replay, SearchRun, Stall
from mmopt.verify.rollouts import (
    IDEAL_RATES,
    IDEAL_SEARCH_HZ,
    Loop,
    Progress,
    Replays,
    start_problem,
)
from mmopt.verify.rollouts import rollout as run_rollouts
from mmopt.verify.search import (
    METHODS,
    Batch,
    CrossEntropy,
    Evaluation,
    Judge,
    Measure,
    Minimisation,
    Prefetch,
    candidate_starts,
    check_methods,
    minimise_together,
    successor_samples,
)
from mmopt.verify.states import admissible

HORIZON = 30.0
#: The ideal-rate loop's step [s] (the shooting discretisation's too).
STEP = 1.0 / IDEAL_SEARCH_HZ
#: A rollout is trapped when its progress along the path over the horizon is below this
#: fraction of what the horizon allows (v0 T, or the path left if less: see ``score``).
TRAP_FRACTION = 0.01
#: The cross-entropy search's rounds after the first start this many rollouts where the
#: last round's slowest ended (:attr:`~mmopt.verify.search.CrossEntropy.follow`): a trap
#: the closed loop runs into is found from the states it runs through.
FOLLOW = 15
#: The cross-entropy search's first round [rollouts]
#: (:attr:`~mmopt.verify.search.CrossEntropy.opening`).
OPENING = 20


def rollout(
    cases: CaseStack,
    loop: Loop,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float = HORIZON,
    stop_at: np.ndarray | None = None,
) -> Progress:
    """N rollouts of ``loop`` from (s0, b0), the gripper on the desired point, case k in
    ``cases``' (stacked problems): their progress along the path (``arc`` [m of arc], inf
    where the arm cannot take the start: not a state the loop can be in), the state each
    ended in (``s``, ``b``: NaN where it never ran) and how long each ran (``simulated``
    [s], 0 where it never ran). With ``stop_at`` (N,) [m], a rollout stops once its
    progress reaches its own: progress never goes back (s_dot >= 0), so whether it ends
    below stays known, and its value is then that far."""
    progress = Progress(len(s0))
    until = None
    if stop_at is not None:

        def until(tick: Tick) -> np.ndarray:
            return progress.arc[tick.idx] >= stop_at[tick.idx]

    end = run_rollouts(cases, loop, s0, b0, horizon, [progress], until=until)
    progress.arc = np.where(end.reachable, progress.arc, np.inf)
    progress.simulated = np.where(end.reachable, end.t_final, 0.0)
    return progress


def _remaining(path: Path, s0: np.ndarray) -> np.ndarray:
    """Arc length left after s0 [m] (by the trapezoid on a fine grid)."""
    s = np.linspace(0.0, path.s_end, 2001)
    speed = np.linalg.norm(path.derivative(s), axis=-1)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(s))])
    return cum[-1] - np.interp(s0, s, cum)


def score(
    of: Problem | CaseStack, s0: np.ndarray, progress: np.ndarray, horizon: float = HORIZON
) -> np.ndarray:
    """Progress of rollouts from ``s0`` of a problem, or of N cases, as a fraction of what
    the horizon allows: v0 T, or the path left if less. (A start near the end makes little
    progress without being trapped.)"""
    v0 = of.v0_peak if isinstance(of, CaseStack) else of.peak_nominal_speed()
    allowed = np.minimum(v0 * horizon, _remaining(of.path, s0))
    return progress / np.maximum(allowed, 1e-9)


def replay(
    problem: Problem, loop: Loop, s0: float, b0: np.ndarray, horizon: float = HORIZON
) -> Replay:
    """One run of ``loop`` from (s0, b0) over ``horizon``: trapped or not, and its longest
    stall [s] (the run metrics' ``longest_stall``: the reference slower than ``STALL_SPEED``)."""
    return replay_many([problem], loop, np.array([s0]), np.asarray(b0)[None], horizon)[0]


def replay_many(
    problems: Sequence[Problem],
    loop: Loop,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float = HORIZON,
) -> list[Replay]:
    """:func:`replay` of N starts (case k in ``problems[k]``), their runs batched in one
    closed loop (:func:`~mmopt.sim.batch.simulate_batch`: each the run it would be alone).
    A start replayed before in this process is not run again (:data:`REPLAYED`).

    Raises:
        ConfigError: if the arm cannot take a start (as :func:`~mmopt.sim.loop.simulate`).
    """
    s0, b0 = np.asarray(s0, dtype=np.float64), np.asarray(b0, dtype=np.float64)
    keys = [
        (p, loop.key, horizon, float(s), tuple(b))
        for p, s, b in zip(problems, s0.tolist(), b0.tolist(), strict=True)
    ]

    def run(new: list[int]) -> list[Replay]:
        return _replays([problems[k] for k in new], loop, s0[new], b0[new], horizon)

    return REPLAYED.many(keys, run)


#: The trap replays (:func:`replay_many`) kept per process.
REPLAYED = Replays(4096)


def _replays(
    problems: Sequence[Problem],
    loop: Loop,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float,
) -> list[Replay]:
    """:func:`replay_many`'s runs, every one."""
    starts = [
        start_problem(p, loop, float(s), b, horizon)
        for p, s, b in zip(problems, s0, b0, strict=True)
    ]
    # the metrics from each trace at the end, in one block (not folded tick by tick)
    batch = simulate_batch(starts, metrics=False, record=True)
    if error := next((e for e in batch.errors if e), None):
        raise ConfigError("start", error, "a start the arm can take")
    out = []
    for p, start, s, b, trace in zip(problems, starts, s0, b0, batch.traces, strict=True):
        s_run = trace.col("s")
        speed = np.linalg.norm(p.path.derivative(s_run[:-1]), axis=-1)
        travelled = float(np.sum(np.diff(s_run) * speed))
        fraction = float(score(p, np.array([s]), np.array([travelled]), horizon)[0])
        out.append(
            Replay(
                progress=travelled,
                fraction_of_allowed=fraction,
                s_end_reached=bool(trace.info["completed"]),
                confirmed=fraction < TRAP_FRACTION and not trace.info["completed"],
                base_motion=float(np.hypot(*(trace.xyz("b")[-1] - b))),
                longest_stall=compute_metrics(trace, start).longest_stall,
                loop=loop.key,
            )
        )
    return out


def _trap_search(
    problem: Problem, loop: Loop, budget: int, seed: int, settings: CrossEntropy
) -> tuple[Minimisation, Judge]:
    def judge(batch: Batch, measured: dict[str, np.ndarray]) -> Evaluation:
        progress = measured["progress"]
        scores = score(batch.cases, batch.s0, progress)
        ends = successor_samples(batch, measured["end_s"], measured["end_b"])
        return Evaluation(scores, scores, progress, ends)

    def one(batch: Batch, k: int, progress: np.ndarray) -> Stall | None:
        rep = replay(batch.sample_problem(k), loop, float(batch.s0[k]), batch.b0[k])
        if not rep.confirmed:
            return None
        s, b, parameters = batch.s0[k], batch.b0[k], batch.parameters(k)
        return Stall(
            s=s,
            b=(b[0], b[1]),
            parameters=parameters,
            search_progress=float(progress[k]),
            replay=rep,
        )

    def confirm(batch: Batch, ks: list[int], progress: np.ndarray) -> Iterator[Stall | None]:
        return (one(batch, k, progress) for k in ks)  # one 120 s replay at a time

    def admit(cases: CaseStack, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
        return admissible(problem, s0, b0)

    search = Minimisation(problem, budget, seed, settings, admit, TRAP_FRACTION, confirm)
    return search, judge


def replay_candidates(loop: Loop) -> Prefetch:
    """A round's candidates of the trap searches in ``loop`` replayed in one closed loop
    (:func:`replay_many`), which each search's confirmation then reads (a search stops at
    its first confirmed: the rest of its candidates ran in the same loop, at little cost)."""

    def prefetch(pending: Sequence[tuple[Batch, list[int]]]) -> None:
        c = candidate_starts(pending)  # (the grippers on the desired points: trap starts)
        replay_many(c.problems, loop, c.s0, c.b0)

    return prefetch


def measure(loop: Loop) -> Measure:
    """The trap searches' measure in ``loop``: each rollout's progress (:func:`rollout`),
    each stopped once its score passes its ``stop_above`` (N,) if given (inf: never)."""

    def run(
        cases: CaseStack,
        s0: np.ndarray,
        b0: np.ndarray,
        gripper: np.ndarray | None,
        stop_above: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        stop_at = None
        if stop_above is not None:  # the progress whose score is stop_above
            stop_at = stop_above / score(cases, s0, np.ones(len(s0)))
        ends = rollout(cases, loop, s0, b0, stop_at=stop_at)
        return {
            "progress": ends.arc,
            "end_s": ends.s,
            "end_b": ends.b,
            "simulated": ends.simulated,
        }

    return run


def search_traps_together(
    problem: Problem,
    budget: int = 3000,
    seeds: Sequence[int] = (0,),
    loop: Loop = IDEAL_RATES,
    methods: Sequence[str] = ("cross-entropy", "random"),
    batch: int = 100,
    elite: int = 10,
    rounds: int = 5,
    random_seeds: Sequence[int] | None = None,
    follow: int = FOLLOW,
    opening: int | None = OPENING,
) -> dict[tuple[str, int], SearchRun[Stall]]:
    """The trap searches by each method and seed, in step
    (:func:`~mmopt.verify.search.minimise_together`: one closed loop a round), by
    ``(method, seed)``: ``"cross-entropy"`` (:func:`search_traps`) and ``"random"``
    (:func:`baseline_traps`), the random baseline over ``random_seeds`` if given (else
    ``seeds``). Each result is what the search gives alone."""
    settings = {
        "cross-entropy": CrossEntropy(
            batch=batch, elite=elite, restart_every=rounds, follow=follow, opening=opening
        ),
        # the baseline asks only whether a rollout ends below the threshold: its rollouts
        # stop once they pass it (their best_score is then capped there)
        "random": CrossEntropy(uniform=True, stop_above=TRAP_FRACTION),
    }
    each = dict.fromkeys(settings, seeds)
    if random_seeds is not None:
        each["random"] = random_seeds
    keys = [(m, seed) for m in check_methods(methods, settings) for seed in each[m]]
    searches = [_trap_search(problem, loop, budget, seed, settings[m]) for m, seed in keys]
    outcomes = minimise_together(searches, measure(loop), replay_candidates(loop))
    return {
        (m, seed): o.result(METHODS[m], seed) for (m, seed), o in zip(keys, outcomes, strict=True)
    }


def search_traps(
    problem: Problem,
    budget: int = 3000,
    seed: int = 0,
    batch: int = 100,
    elite: int = 10,
    rounds: int = 5,
    loop: Loop = IDEAL_RATES,
) -> SearchRun[Stall]:
    """The cross-entropy search (module docstring); ``budget`` rollouts in all, restarted
    from the uniform distribution every ``rounds`` refits; over the problem's
    ``[verify] ranges`` too (:mod:`mmopt.verify.search`)."""
    found = search_traps_together(
        problem, budget, [seed], loop, ["cross-entropy"], batch, elite, rounds
    )
    return found["cross-entropy", seed]


def baseline_traps(
    problem: Problem, budget: int = 3000, seed: int = 0, loop: Loop = IDEAL_RATES
) -> SearchRun[Stall]:
    """Uniform random initial states (and range values), the same budget of rollouts."""
    return search_traps_together(problem, budget, [seed], loop, ["random"])["random", seed]
