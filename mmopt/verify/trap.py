"""Trapping search: initial states from which the closed loop makes no progress.

A trap is weaker than an equilibrium (:mod:`mmopt.verify.deadlock`): the base may keep
moving (the escape of eq. 6 kicking it back and forth, say) while the virtual vehicle stays
put. The search minimises the progress ``s(T) - s(0)`` over a horizon T, over initial
states ``(s0, b0)`` with the base in the band annulus about the desired gripper, on the
gripper's side of every wall (:func:`mmopt.verify.states.admissible`), and the gripper on
the desired point.

The closed loop is rolled out for many initial states at once (the numpy laws on arrays:
ideal rates, the continuous gripper law exactly discretised, an ideal arm): the same
discretisation as the simulator's ideal profile. The search is the cross-entropy method
(sample, keep the elite with the least progress, refit a Gaussian, repeat), a standard
falsification optimiser; the baseline is uniform random sampling with the same budget of
rollouts. A candidate counts only when the simulator itself, started there, shows it
(``replay``: progress below ``TRAP_FRACTION`` of what the horizon allows, s short of its
end).

The problem's ``[verify] ranges`` (parameters, obstacle placements) are searched with the
initial states (:mod:`mmopt.verify.search`). The same trap is also sought by multiple
shooting through the discretised loop (:mod:`mmopt.verify.shooting`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from mmopt import laws
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem
from mmopt.sim.batch import CaseStack
from mmopt.verify.search import Batch, CrossEntropy, Evaluation, minimise
from mmopt.verify.states import admissible

HORIZON = 30.0
STEP = 0.05
#: The loop the trap searches cover, as their verdict states it.
LOOP = (
    "ideal rates: Euler steps of 1/20 s, exact odometry, no base lag, an ideal arm, the "
    "continuous gripper law, the gripper starting on the desired point; stalls replayed in "
    "the simulator at 20 Hz"
)
#: A rollout is trapped when its progress along the path over the horizon is below this
#: fraction of what the horizon allows (v0 T, or the path left if less: see ``score``).
TRAP_FRACTION = 0.01


class Step(NamedTuple):
    """One Euler step of the ideal-rate loop for N states (:func:`step`).

    Attributes:
        s, b, g: The path parameters (N,), bases (N, 2) [m] and grippers (N, 3) [m] after it.
        arc: The arc length the reference moved [m] (N,).
        v_b: The base command the step applied (N, 3) [m/s] (the ideal base's velocity).
        s_dot: The virtual vehicle's rate the step applied (N,).
    """

    s: np.ndarray
    b: np.ndarray
    g: np.ndarray
    arc: np.ndarray
    v_b: np.ndarray
    s_dot: np.ndarray


def step(
    problem: Problem | CaseStack,
    s: np.ndarray,
    b: np.ndarray,
    g: np.ndarray,
    blend: float | np.ndarray,
    h: float = STEP,
) -> Step:
    """One Euler step of the ideal-rate loop for N states (:class:`Step`). ``blend`` is the
    gripper's per-step blend ``1 - exp(-gamma h)`` (the continuous law exactly discretised,
    an ideal arm)."""
    p = problem
    v_max = p.gains.v_max
    r_dg = p.path.position(s)
    dr = p.path.derivative(s)
    r_dgb = r_dg - np.c_[b, np.zeros(len(b))]
    v_ba = laws.arm_coordination(r_dgb, p.bands, v_max)
    v_bo, _ = obstacle_behaviour(b, p.obstacles, p.field, v_max)
    v_b = laws.arbitrate(v_ba, v_bo, v_max, p.escape)
    sdot = laws.reference_rate(dr, r_dg - g, r_dgb, p.bands, p.nominal_speed(s))
    arc = sdot * np.linalg.norm(dr, axis=-1) * h
    s_next = np.minimum(s + sdot * h, p.path.s_end)
    g = g + blend * (p.path.position(s_next) - g)
    return Step(s_next, b + v_b[:, :2] * h, g, arc, v_b, sdot)


def rollout(
    problem: Problem | CaseStack,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float = HORIZON,
    h: float = STEP,
) -> np.ndarray:
    """Progress along the path [m of arc, approximately s for unit-speed paths] of N rollouts.

    Args:
        s0: Initial path parameters (N,).
        b0: Initial base positions (N, 2) [m]; the gripper starts on the desired point.
    """
    p = problem
    blend = np.asarray(-np.expm1(-loop_rates(p)[1] * h))
    blend = blend[:, None] if blend.ndim else blend  # one per rollout, or one for all
    s = np.array(s0, dtype=np.float64)
    b = np.array(b0, dtype=np.float64)
    g = p.path.position(s)
    travelled = np.zeros(len(s))
    for _ in range(round(horizon / h)):
        s, b, g, arc, _, _ = step(p, s, b, g, blend, h)
        travelled += arc
    return travelled


def _remaining(problem: Problem, s0: np.ndarray) -> np.ndarray:
    """Arc length left after s0 [m] (by the trapezoid on a fine grid)."""
    s = np.linspace(0.0, problem.path.s_end, 2001)
    speed = np.linalg.norm(problem.path.derivative(s), axis=-1)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(s))])
    return cum[-1] - np.interp(s0, s, cum)


def score(
    problem: Problem | CaseStack,
    s0: np.ndarray,
    progress: np.ndarray,
    horizon: float = HORIZON,
    base: Problem | None = None,
) -> np.ndarray:
    """Progress as a fraction of what the horizon allows: v0 T, or the path left if less.
    (A start near the end makes little progress without being trapped.) For a
    :class:`CaseStack`, ``base`` is the problem the cases come from (its path)."""
    v0, _ = loop_rates(problem)
    allowed = np.minimum(v0 * horizon, _remaining(base or problem, s0))
    return progress / np.maximum(allowed, 1e-9)


def replay(problem: Problem, s0: float, b0: np.ndarray, horizon: float = HORIZON) -> dict[str, Any]:
    """The simulator at ideal rates, ideal arm, from (s0, b0): trapped or not."""
    from mmopt.sim.loop import simulate
    from mmopt.verify import replay_problem

    trace = simulate(replay_problem(problem, s0, b0, horizon, 1.0 / STEP))
    s = trace.col("s")
    travelled = float(np.sum(np.diff(s) * np.linalg.norm(problem.path.derivative(s[:-1]), axis=-1)))
    fraction = float(score(problem, np.array([s0]), np.array([travelled]), horizon)[0])
    return {
        "progress": travelled,
        "fraction_of_allowed": fraction,
        "s_end_reached": bool(trace.info["completed"]),
        "confirmed": fraction < TRAP_FRACTION and not trace.info["completed"],
        "base_motion": float(np.hypot(*(trace.xyz("b")[-1] - b0))),
    }


def loop_rates(p: Problem | CaseStack) -> tuple[Any, Any]:
    """``(v0_peak, gamma)``: the largest nominal speed [m/s] and the continuous gripper gain
    [1/s] of the loop, one value for a problem, one per case for a :class:`CaseStack`."""
    if isinstance(p, CaseStack):
        return p.v0_peak, p.gamma_c
    return p.peak_nominal_speed(), p.gains.gamma_continuous(p.rates.arm_hz)


def _trap_search(
    problem: Problem, budget: int, seed: int, settings: CrossEntropy, method: str
) -> dict[str, Any]:
    def evaluate(batch: Batch) -> Evaluation:
        progress = rollout(batch.loop, batch.s0, batch.b0)
        scores = score(batch.loop, batch.s0, progress, base=problem)
        return Evaluation(scores, scores, progress)

    def confirm(batch: Batch, k: int, progress: np.ndarray) -> dict[str, Any] | None:
        rep = replay(batch.case(problem, k), float(batch.s0[k]), batch.b0[k])
        if not rep["confirmed"]:
            return None
        found = {"s": float(batch.s0[k]), "b": batch.b0[k].tolist()}
        if isinstance(batch.loop, CaseStack):
            found["parameters"] = batch.parameters(problem, k)
        return found | {"progress": float(progress[k]), "replay": rep}

    def admit(loop: Problem | CaseStack, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
        return admissible(problem, s0, b0)

    out = minimise(problem, budget, seed, settings, admit, evaluate, TRAP_FRACTION, confirm)
    return out.result(method, seed, best_score=out.best)


def search_traps(
    problem: Problem,
    budget: int = 3000,
    seed: int = 0,
    batch: int = 100,
    elite: int = 10,
    rounds: int = 5,
) -> dict[str, Any]:
    """The cross-entropy search (module docstring); ``budget`` rollouts in all, restarted
    from the uniform distribution every ``rounds`` refits; over the problem's
    ``[verify] ranges`` too (:mod:`mmopt.verify.search`)."""
    settings = CrossEntropy(batch=batch, elite=elite, restart_every=rounds)
    return _trap_search(problem, budget, seed, settings, "cross-entropy search over rollouts")


def baseline_traps(problem: Problem, budget: int = 3000, seed: int = 0) -> dict[str, Any]:
    """Uniform random initial states (and range values), the same budget of rollouts."""
    settings = CrossEntropy(uniform=True)
    return _trap_search(problem, budget, seed, settings, "uniform random initial states")
