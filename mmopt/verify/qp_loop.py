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
the backend when installed: the same optimum as OSQP to 1e-6, ``tests/test_qp.py``, 20x
faster). The score is the progress over the rollout's final :data:`WINDOW` as a fraction of
what the window allows (:func:`mmopt.verify.trap.score`): every start in the basin of a
stop scores near zero, not only the stop itself. The cross-entropy method minimises it,
and uniform random states with the same budget of rollouts are the baseline. A candidate
counts only when the replay, with the problem's own solver, shows the same over the last
:data:`REPLAY_WINDOW` of :data:`REPLAY_HORIZON`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from mmopt.control.qp import QPController, obstacle_margin
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack
from mmopt.sim.loop import simulate
from mmopt.verify.search import Batch, CrossEntropy, Evaluation, minimise
from mmopt.verify.states import admissible
from mmopt.verify.trap import TRAP_FRACTION, score

#: Rollout length and its final window [s]: the score is the progress made in the window.
HORIZON = 15.0
WINDOW = 5.0
#: Draws per rollout of the budget before a search gives up on finding admissible states.
MAX_DRAWS = 50
#: The replay's length and final window [s].
REPLAY_HORIZON = 40.0
REPLAY_WINDOW = 10.0


def _rollout(
    problem: Problem,
    s0: float,
    b0: np.ndarray,
    horizon: float,
    window: float,
    solver: str | None,
) -> tuple[Any, Any, float, float]:
    """The QP controller's loop from (s0, b0) for ``horizon``: the trace, the controller,
    the arc length travelled in the final ``window`` and its fraction of what the window
    allows (:func:`mmopt.verify.trap.score`)."""
    p = problem if solver is None else problem.with_fields({"qp.solver": solver})
    p = replace(  # a run from another state, not another problem file: no re-parse
        p,
        base_start=(float(b0[0]), float(b0[1])),
        s_start=float(s0),
        sim=replace(p.sim, t_max=horizon, odometry_noise=0.0),
    )
    ctrl = QPController(p)
    trace = simulate(p, controller=ctrl)
    t, s = trace.col("t"), trace.col("s")
    late = t >= t[-1] - window
    s_late = s[late]
    travelled = float(
        np.sum(np.diff(s_late) * np.linalg.norm(problem.path.derivative(s_late[:-1]), axis=-1))
    )
    if trace.info["completed"]:
        return trace, ctrl, travelled, math.inf  # finished: no trap
    fraction = float(score([problem], s_late[:1], np.array([travelled]), window)[0])
    return trace, ctrl, travelled, fraction


def _fast_solver() -> str | None:
    import qpsolvers

    return "daqp" if "daqp" in qpsolvers.available_solvers else None


def _inside_qp_set(problem: Problem, b0: np.ndarray) -> np.ndarray:
    if not problem.obstacles:
        return np.ones(len(b0), dtype=bool)
    _, clearance = obstacle_behaviour(b0, problem.obstacles, problem.field, problem.gains.v_max)
    return clearance > problem.field.r_l + obstacle_margin(problem)


def replay(problem: Problem, s0: float, b0: np.ndarray) -> dict[str, Any]:
    """The simulator with the QP controller (the problem's solver) from (s0, b0): trapped
    if over the last :data:`REPLAY_WINDOW` of :data:`REPLAY_HORIZON` the reference advances
    less than ``TRAP_FRACTION`` of what the window allows, short of the path's end."""
    trace, ctrl, travelled, fraction = _rollout(
        problem, s0, b0, REPLAY_HORIZON, REPLAY_WINDOW, None
    )
    return {
        "progress_in_window": travelled,
        "fraction_of_allowed": fraction,
        "base_motion": float(np.hypot(*(trace.xyz("b")[-1] - b0))),
        "solver_failures": ctrl.failures,
        "confirmed": fraction < TRAP_FRACTION and not trace.info["completed"],
        "command": f"mmopt replay {problem.source} --base {b0[0]:.6g} {b0[1]:.6g} "
        f"--s {s0:.6g} --controller qp",
    }


def search_qp_traps(
    problem: Problem,
    budget: int = 16,
    seed: int = 0,
    batch: int = 8,
    elite: int = 3,
    method: str = "cross-entropy",
) -> dict[str, Any]:
    """Minimise the QP loop's progress over admissible states (module docstring);
    ``budget`` rollouts (states drawn outside the admissible set are not rolled out and do
    not count; at most ``MAX_DRAWS * budget`` are drawn). ``method="random"``: uniform
    states, same budget, no refits. (The problem's ``[verify] ranges`` are not searched
    here: each rollout is a scalar simulation.)"""
    solver = _fast_solver()
    settings = CrossEntropy(
        batch=batch,
        elite=elite,
        uniform=method != "cross-entropy",
        count_rejected=False,
        max_draws=MAX_DRAWS,
        ranges=False,
    )

    def admit(cases: CaseStack, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
        # a start at the end is no problem to run
        return admissible(problem, s0, b0) & _inside_qp_set(problem, b0) & (s0 < problem.path.s_end)

    def evaluate(batch: Batch) -> Evaluation:
        scores = np.array(
            [
                _rollout(problem, float(s), b, HORIZON, WINDOW, solver)[3]
                for s, b in zip(batch.s0, batch.b0, strict=True)
            ]
        )
        return Evaluation(scores, scores, scores)

    def confirm(batch: Batch, k: int, scores: np.ndarray) -> dict[str, Any] | None:
        rep = replay(problem, float(batch.s0[k]), batch.b0[k])
        if not rep["confirmed"]:
            return None
        found = {"s": float(batch.s0[k]), "b": batch.b0[k].tolist()}
        return found | {"score": float(scores[k]), "replay": rep}

    out = minimise(problem, budget, seed, settings, admit, evaluate, TRAP_FRACTION, confirm)
    method_name = (
        "cross-entropy search over QP-loop rollouts"
        if method == "cross-entropy"
        else "uniform random initial states"
    )
    return out.result(method_name, seed, best_score=out.best, states_drawn=out.drawn)
