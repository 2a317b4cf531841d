"""Traps of the QP controller's closed loop: states from which it makes no progress.

For the QP controller (:mod:`mmopt.control.qp`) an equilibrium short of the path's end is a
KKT point of its QP with zero progress and a still robot; a state where the QP has no
solution stops the loop too (the controller then holds the base and the reference). Such
points involve the arm's state (the gripper held off the desired point by an active band
constraint, say) and have tiny basins in state space, so probing single ticks finds
nothing (tried: the QP moves the base at nearly full speed almost everywhere); the loop
itself is drawn into them. The search therefore rolls the closed loop out: from states
(s0, radius, angle) about the desired gripper, the gripper on the desired point, restricted
to those the QP's hard constraints admit at the start (clearance at least R_L plus the QP's
obstacle margin: outside that set the QP is infeasible by construction), the simulator runs
the QP controller for :data:`HORIZON` at the problem's rates with exact odometry (DAQP as
the backend when installed: the same optimum as OSQP to 1e-6, ``tests/test_qp.py``, its
whole tick compiled). A search round's rollouts run together through the one closed loop
(:func:`rollouts`: one QP controller serving the cases at once). The score is the
progress over the rollout's final :data:`WINDOW` as a fraction of what the window allows
(:func:`mmopt.verify.trap.score`): every start in the basin of a stop scores near zero,
not only the stop itself. The cross-entropy method minimises it,
and uniform random states with the same budget of rollouts are the baseline; a sweep
(:func:`sweep_cells`) rolls out one state in each of many random cells of the coverage
grid, so that ten seeds between them try half the admissible cells. A candidate
counts only when the replay, with the problem's own solver, shows the same over the last
:data:`REPLAY_WINDOW` of :data:`REPLAY_HORIZON`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from mmopt.control.factory import make_controller
from mmopt.control.qp import QPController, obstacle_margin
from mmopt.control.qp.solve import solve_qp
from mmopt.errors import SolverFailed
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Start, Tick, run
from mmopt.sim.loop import simulate
from mmopt.verify.coverage import admissible_cells, draw_in_cells, visited
from mmopt.verify.results import QPStop, QPTrapCounterexample, Replay, SearchRun
from mmopt.verify.rollouts import Progress
from mmopt.verify.search import (
    Batch,
    CrossEntropy,
    Evaluation,
    Judge,
    Measure,
    Minimisation,
    minimise_together,
)
from mmopt.verify.states import admissible, states
from mmopt.verify.trap import TRAP_FRACTION, score

#: Rollout length and its final window [s]: the score is the progress made in the window.
HORIZON = 15.0
WINDOW = 5.0
#: Draws per rollout of the budget before a search gives up on finding admissible states.
MAX_DRAWS = 50
#: Admissible cells a seed's sweep rolls out from (:func:`sweep_cells`).
SWEEP_CELLS = 128
#: The replay's length and final window [s].
REPLAY_HORIZON = 40.0
REPLAY_WINDOW = 10.0


def _controller(problem: Problem, controller: str) -> Any:
    """The loop's controller for ``problem``: the QP controller (``"qp"``) or the MPC
    (``"mpc"``), the two whose loops these searches roll out."""
    return make_controller(problem, controller)


def _rollout(
    problem: Problem,
    s0: float,
    b0: np.ndarray,
    horizon: float,
    window: float,
    solver: str | None,
    controller: str = "qp",
) -> tuple[Any, Any, float, float]:
    """The ``controller``'s loop from (s0, b0) for ``horizon`` as one run: the trace, the
    controller, the arc length travelled in the final ``window`` and its fraction of what
    the window allows (:func:`mmopt.verify.trap.score`)."""
    p = _rollout_problem(problem, horizon, solver)
    p = replace(p, base_start=(float(b0[0]), float(b0[1])), s_start=float(s0))
    ctrl = _controller(p, controller)
    trace = simulate(p, controller=ctrl)
    t, s = trace.col("t"), trace.col("s")
    late = t >= t[-1] - window
    s_late = s[late]
    travelled = float(
        np.sum(np.diff(s_late) * np.linalg.norm(problem.path.derivative(s_late[:-1]), axis=-1))
    )
    if trace.info["completed"]:
        return trace, ctrl, travelled, math.inf  # finished: no trap
    fraction = float(score(problem, s_late[:1], np.array([travelled]), window)[0])
    return trace, ctrl, travelled, fraction


def _rollout_problem(problem: Problem, horizon: float, solver: str | None) -> Problem:
    """``problem`` as a rollout runs it: ``solver`` (None: its own), ``horizon`` long,
    exact odometry (a run from another state, not another problem file: no re-parse)."""
    p = problem if solver is None else problem.with_fields({"qp.solver": solver})
    return replace(p, sim=replace(p.sim, t_max=horizon, odometry_noise=0.0))


class WindowProgress(Progress):
    """:class:`~mmopt.verify.rollouts.Progress` over the arm ticks from ``opens`` [s] on
    (the final window), and each rollout's path parameter when the window opens."""

    def __init__(self, n: int, opens: float) -> None:
        super().__init__(n)
        self.opens = opens
        self.s_from = np.full(n, np.nan)

    def tick(self, tick: Tick) -> None:
        if tick.t < self.opens - 1e-12:
            return
        first = np.isnan(self.s_from[tick.idx])
        self.s_from[tick.idx[first]] = tick.s[first]
        super().tick(tick)


def rollouts(
    problem: Problem,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float = HORIZON,
    window: float = WINDOW,
    solver: str | None = None,
    controller: str = "qp",
) -> np.ndarray:
    """N rollouts of the ``controller``'s loop from (s0, b0) at once, through the one
    closed loop (the QP controller serving the N cases at once, its compiled tick mapped
    over them, when ``solver`` is DAQP; a controller that cannot, the MPC or the QP on
    another solver, runs them one loop each): the progress over each one's final
    ``window`` as a fraction of what the window allows; inf for a rollout that reached the
    path's end or whose start the arm cannot take."""
    p = _rollout_problem(problem, horizon, solver)
    ctrl = _controller(p, controller)
    if len(s0) > 1 and not getattr(ctrl, "batched", False):
        one = [
            rollouts(problem, s0[k : k + 1], b0[k : k + 1], horizon, window, solver, controller)
            for k in range(len(s0))
        ]
        return np.concatenate(one)
    cases = CaseStack.repeat(p, len(s0))
    progress = WindowProgress(len(s0), horizon - window)
    end = run(cases, Start(s0, b0), controller=ctrl, observers=[progress])
    fraction = score(problem, np.nan_to_num(progress.s_from), progress.arc, window)
    return np.where(end.completed | ~end.reachable, math.inf, fraction)


def _fast_solver() -> str | None:
    """DAQP, whose compiled tick serves many cases at once, where it is installed; else
    None (the problem's own solver, one case a loop, said once a process)."""
    import qpsolvers

    if "daqp" in qpsolvers.available_solvers:
        return "daqp"
    warnings.warn(
        "without DAQP the QP loop's rollouts run one case at a time on the problem's own "
        'solver, many times slower: pip install -e ".[qp]" adds it',
        stacklevel=2,
    )
    return None


def _inside_qp_set(problem: Problem, b0: np.ndarray) -> np.ndarray:
    if not problem.obstacles:
        return np.ones(len(b0), dtype=bool)
    _, clearance = obstacle_behaviour(b0, problem.obstacles, problem.field, problem.gains.v_max)
    return clearance > problem.field.r_l + obstacle_margin(problem)


def _admit(problem: Problem, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
    """The starts the QP loop's searches roll out: admissible, inside the QP's set, and
    short of the path's end (a start at the end is no problem to run)."""
    return admissible(problem, s0, b0) & _inside_qp_set(problem, b0) & (s0 < problem.path.s_end)


def _confirmed(
    problem: Problem, s0: float, b0: np.ndarray, score: float, controller: str = "qp"
) -> QPTrapCounterexample | None:
    """A loop's counterexample from (s0, b0), scored ``score``, if its :func:`replay`
    confirms it; else None."""
    rep = replay(problem, s0, b0, controller)
    if not rep.confirmed:
        return None
    return QPTrapCounterexample(s=s0, b=(b0[0], b0[1]), score=score, replay=rep)


def replay(problem: Problem, s0: float, b0: np.ndarray, controller: str = "qp") -> Replay:
    """The simulator with the QP controller (the problem's solver), or the MPC, from
    (s0, b0): trapped if over the last :data:`REPLAY_WINDOW` of :data:`REPLAY_HORIZON` the
    reference advances less than ``TRAP_FRACTION`` of what the window allows, short of the
    path's end."""
    trace, ctrl, travelled, fraction = _rollout(
        problem, s0, b0, REPLAY_HORIZON, REPLAY_WINDOW, None, controller
    )
    return Replay(
        progress_in_window=travelled,
        fraction_of_allowed=fraction,
        base_motion=float(np.hypot(*(trace.xyz("b")[-1] - b0))),
        solver_failures=ctrl.failures,
        confirmed=fraction < TRAP_FRACTION and not trace.info["completed"],
        command=f"mmopt replay {problem.source} --base {b0[0]:.6g} {b0[1]:.6g} "
        f"--s {s0:.6g} --controller {controller}"
        + ("" if problem.qp.escape or controller != "qp" else " --set qp.escape=false"),
    )


#: A row is active where its slack is below this [its units].
ACTIVE_TOL = 1e-6
#: The replay's final span whose QPs :func:`explain_stop` reads [s].
EXPLAIN_SPAN = 1.0


def _variables(joints: int) -> tuple[str, ...]:
    """The QP's variables' names, for an arm of ``joints`` joints."""
    return ("v_bx", "v_by", "yaw_rate", *(f"q_dot_{k}" for k in range(1, joints + 1)), "s_dot")


def explain_stop(problem: Problem, s0: float, b0: np.ndarray) -> QPStop:
    """The QP loop's :func:`replay` from (s0, b0), every QP recorded, and its last
    ``EXPLAIN_SPAN``'s QPs solved again (through qpsolvers on the problem's solver) to say
    which rows and bounds are active where progress stops (:class:`QPStop`)."""
    p = _rollout_problem(problem, REPLAY_HORIZON, None)
    p = replace(p, base_start=(float(b0[0]), float(b0[1])), s_start=float(s0))
    built: list = []
    trace = simulate(p, controller=QPController(p, record=built))
    dt = float(np.median(np.diff(trace.col("t"))))  # the arm tick
    last = built[-max(1, round(EXPLAIN_SPAN / dt)) :]
    active: dict[str, int] = {}
    bounds: dict[str, int] = {}
    sdot, solved = 0.0, 0
    for build in last:
        try:
            x = solve_qp(build, problem.qp.solver).x
        except SolverFailed:
            continue
        solved += 1
        sdot = max(sdot, float(x[-1]))  # (s_dot: the last variable)
        qp = build.problem
        if qp.G is not None and len(qp.h):
            for row in np.flatnonzero(qp.h - qp.G @ x <= ACTIVE_TOL).tolist():
                active[build.rows[row]] = active.get(build.rows[row], 0) + 1
        held = set(build.held)
        for k, name in enumerate(_variables(len(x) - 4)):
            if k in held:
                continue
            at = []
            if qp.lb is not None and x[k] - qp.lb[k] <= ACTIVE_TOL:
                at.append(f"{name} at its lower bound ({qp.lb[k]:.3g})")
            if qp.ub is not None and qp.ub[k] - x[k] <= ACTIVE_TOL:
                at.append(f"{name} at its upper bound ({qp.ub[k]:.3g})")
            for key in at:
                bounds[key] = bounds.get(key, 0) + 1
    n = max(solved, 1)
    g, b = trace.xyz("g")[-1], trace.xyz("b")[-1]
    r_gb = g - np.r_[b, 0.0]
    clearance = trace.col("clearance")[-1] if "clearance" in trace.frame else None
    names = [c for c in trace.frame.columns if c[:1] == "q" and c[1:].isdigit()]
    joints = tuple(float(trace.col(c)[-1]) for c in names)
    return QPStop(
        s=float(trace.col("s")[-1]),
        b=(float(b[0]), float(b[1])),
        sdot=sdot,
        active={k: v / n for k, v in sorted(active.items(), key=lambda kv: -kv[1])},
        at_bounds={k: v / n for k, v in sorted(bounds.items(), key=lambda kv: -kv[1])},
        rho_gb=float(np.hypot(r_gb[0], r_gb[1])),
        d_gb=float(np.linalg.norm(r_gb)),
        clearance=None if clearance is None or not np.isfinite(clearance) else float(clearance),
        joints=joints,
        ticks=solved,
    )


def _qp_settings(method: str, batch: int, elite: int) -> CrossEntropy:
    return CrossEntropy(
        batch=batch,
        elite=elite,
        uniform=method != "cross-entropy",
        count_rejected=False,
        max_draws=MAX_DRAWS,
        ranges=False,
    )


def _qp_search(
    problem: Problem, budget: int, seed: int, settings: CrossEntropy, controller: str = "qp"
) -> tuple[Minimisation, Judge]:
    """One loop's trap search a round at a time (:class:`Minimisation`) and its judge."""

    def admit(cases: CaseStack, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
        return _admit(problem, s0, b0)

    def judge(batch: Batch, measured: dict[str, np.ndarray]) -> Evaluation:
        scores = measured["score"]
        return Evaluation(scores, scores, scores)

    def confirm(
        batch: Batch, ks: list[int], scores: np.ndarray
    ) -> Iterator[QPTrapCounterexample | None]:
        return (
            _confirmed(problem, float(batch.s0[k]), batch.b0[k], float(scores[k]), controller)
            for k in ks
        )

    search = Minimisation(problem, budget, seed, settings, admit, TRAP_FRACTION, confirm)
    return search, judge


def _measure(problem: Problem, controller: str = "qp") -> Measure:
    """The loop searches' measure: each rollout's score (:func:`rollouts`; the QP's on
    DAQP where it is installed)."""
    solver = _fast_solver() if controller == "qp" else None

    def run(cases, s0, b0, gripper, **_: Any) -> dict[str, np.ndarray]:
        return {"score": rollouts(problem, s0, b0, HORIZON, WINDOW, solver, controller)}

    return run


METHOD_NAMES = {
    "cross-entropy": "cross-entropy search over QP-loop rollouts",
    "random": "uniform random initial states",
}


def search_qp_traps(
    problem: Problem,
    budget: int = 16,
    seed: int = 0,
    batch: int = 8,
    elite: int = 3,
    method: str = "cross-entropy",
) -> SearchRun[QPTrapCounterexample]:
    """Minimise the QP loop's progress over admissible states (module docstring);
    ``budget`` rollouts (states drawn outside the admissible set are not rolled out and do
    not count; at most ``MAX_DRAWS * budget`` are drawn). ``method="random"``: uniform
    states, same budget, no refits. (The problem's ``[verify] ranges`` are not searched
    here.)"""
    search, judge = _qp_search(problem, budget, seed, _qp_settings(method, batch, elite))
    out = minimise_together([(search, judge)], _measure(problem))[0]
    return out.result(METHOD_NAMES[method], seed, drawn=out.drawn)


def search_qp_traps_together(
    problem: Problem,
    budget: int = 16,
    seeds: Sequence[int] = (0,),
    batch: int = 8,
    elite: int = 3,
    controller: str = "qp",
) -> dict[tuple[str, int], SearchRun[QPTrapCounterexample]]:
    """:func:`search_qp_traps` by each method and seed, in step
    (:func:`~mmopt.verify.search.minimise_together`: one closed loop a round for every
    search's batch, a batch the two methods of a seed both draw rolled out once), by
    ``(method, seed)``. Each result is what the search gives alone. ``controller="mpc"``:
    the same searches of the MPC's loop (its rollouts one loop each)."""
    keys = [(method, seed) for seed in seeds for method in METHOD_NAMES]
    searches = [
        _qp_search(problem, budget, seed, _qp_settings(method, batch, elite), controller)
        for method, seed in keys
    ]
    outcomes = minimise_together(searches, _measure(problem, controller))
    loop = "MPC-loop" if controller == "mpc" else "QP-loop"
    return {
        (m, seed): o.result(METHOD_NAMES[m].replace("QP-loop", loop), seed, drawn=o.drawn)
        for (m, seed), o in zip(keys, outcomes, strict=True)
    }


def cell_starts(
    problem: Problem, cells: int, rng: np.random.Generator
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """One uniform state in each of ``cells`` admissible cells of the coverage grid
    (:mod:`mmopt.verify.coverage`), drawn at random without replacement, and of those the
    starts the loop searches admit (:func:`_admit`): how many were drawn, their points in
    the search space, s0 and b0."""
    allowed = np.argwhere(admissible_cells(problem))
    pick = allowed[rng.permutation(len(allowed))[:cells]]
    x = draw_in_cells(problem, pick, rng)
    s0, b0 = states(problem, x)
    ok = _admit(problem, s0, b0)
    return len(pick), x[ok], s0[ok], b0[ok]


def sweep_cells(
    problem: Problem, cells: int = SWEEP_CELLS, seed: int = 0
) -> SearchRun[QPTrapCounterexample]:
    """The QP loop rolled out from one uniform state in each of ``cells`` admissible
    cells of the coverage grid (:mod:`mmopt.verify.coverage`), drawn at random without
    replacement, all at once (one closed loop of that many cases); the states below
    ``TRAP_FRACTION``, least first, replayed until one is confirmed. What the searches
    leave of the state space, a sweep covers: with :data:`SWEEP_CELLS` cells a seed, ten
    seeds between them try about half the admissible cells."""
    t0 = time.perf_counter()
    drawn, x, s0, b0 = cell_starts(problem, cells, np.random.default_rng([seed, 20261217]))
    scores = rollouts(problem, s0, b0, HORIZON, WINDOW, _fast_solver())
    found = None
    for k in np.argsort(scores):
        if not scores[k] < TRAP_FRACTION:
            break
        if (found := _confirmed(problem, float(s0[k]), b0[k], float(scores[k]))) is not None:
            break
    return SearchRun.stopping_at(
        f"a sweep: one uniform state in each of {cells} random admissible cells",
        seed,
        len(s0),
        time.perf_counter() - t0,
        found,
        best=float(scores.min()) if len(scores) else None,
        drawn=drawn,
        visited=visited(problem, x),
    )
