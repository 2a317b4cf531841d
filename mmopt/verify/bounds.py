"""Bound-violation search: initial states from which the closed loop breaks a bound.

The properties (margins >= 0 where they hold, as in :mod:`mmopt.sim.metrics`):

- ``clearance``: the base stays outside every obstacle's R_L (it starts outside);
- ``thm21``: Theorem 2.1, within R_L of the nearest obstacle its distance never decreases;
- ``bound14``: eq. (14), ``R_min - |e| <= rho(r_gb)`` and ``d(r_gb) <= R_max + |e|``;
- ``bound15``: eq. (15) with v0, ``|e(t)| <= exp(-gamma t)|e(0)| + v0 (1 - exp(-gamma t))/gamma``.

Each is searched over initial states (the path parameter and the base about the desired
gripper, outside R_L and on the gripper's side of every wall, the gripper on the desired
point), and over the parameter ranges and obstacle placements the problem file allows
(``[verify] ranges``, :mod:`mmopt.ranges`), by the cross-entropy method on
batched rollouts of the ideal-rate loop (:func:`mmopt.verify.trap.rollout`'s
discretisation), against uniform random states with the same budget. A violation counts
only when the simulator, started there, reports the same margin below ``-MARGIN_TOL``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mmopt.control.reactive import lift
from mmopt.problem import Problem
from mmopt.sim.batch import CaseStack
from mmopt.sim.loop import simulate
from mmopt.sim.metrics import (
    MetricParams,
    MetricsAccumulator,
    RunMetrics,
    Samples,
    compute_metrics,
)
from mmopt.verify.search import Batch, CrossEntropy, Evaluation, minimise
from mmopt.verify.states import admissible, outside
from mmopt.verify.trap import STEP, loop_rates, step

PROPERTIES = ("clearance", "thm21", "bound14", "bound15")
#: The loop these searches cover, as every verdict states it.
LOOP = (
    "ideal rates: Euler steps of 1/20 s (violations replayed at 200 Hz), exact odometry, "
    "no base lag, an ideal arm, the continuous gripper law, the gripper starting on the "
    "desired point (e(0) = 0)"
)


def own_margins(metrics: RunMetrics, problem: Problem) -> dict[str, float | None]:
    """A run's margins of the searched properties (``>= 0``: held throughout that run)."""
    clearance = metrics.min_obstacle_clearance
    return {
        "clearance": None if clearance is None else clearance - problem.field.r_l,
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


def rollout_margins(
    problem: Problem | CaseStack,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float = HORIZON,
    h: float = STEP,
) -> dict[str, np.ndarray]:
    """The worst margin of each property over N rollouts from (s0, b0): the ideal-rate
    loop (:func:`mmopt.verify.trap.step`) measured by the run metrics' own reducers
    (:class:`mmopt.sim.metrics.MetricsAccumulator`), one step a block."""
    p = problem
    _, gamma = loop_rates(p)  # one per rollout with parameter ranges
    blend = np.asarray(-np.expm1(-gamma * h))[..., None]  # per rollout, or one for all
    s, b = np.array(s0, dtype=np.float64), np.array(b0, dtype=np.float64)
    g = p.path.position(s)
    n = len(s)
    prm = MetricParams.of(p)
    acc = MetricsAccumulator(n)
    no_escape = np.zeros((n, 1), dtype=bool)
    for k in range(round(horizon / h) + 1):
        r_dg = p.path.position(s)
        r_gb = g - lift(b)
        nxt = step(p, s, b, g, blend, h)
        sample = Samples(
            t=np.array([k * h]),
            s=s[:, None],
            s_dot=nxt.s_dot[:, None],
            dg_x=r_dg[:, None, 0],
            r_gb=r_gb[:, None],
            b=b[:, None],
            bv=nxt.v_b[:, None, :2],  # the ideal base moves at its command
            err=np.linalg.norm(r_dg - g, axis=-1)[:, None],
            escape=no_escape,
        )
        acc.update(sample, prm)
        s, b, g = nxt.s, nxt.b, nxt.g
    return acc.margins(prm)._asdict()


def replay(
    problem: Problem, s0: float, b0: np.ndarray, horizon: float = HORIZON
) -> dict[str, float | None]:
    """The simulator's margins (every loop at ``REPLAY_HZ``, ideal arm) from (s0, b0)."""
    from mmopt.verify import replay_problem

    start = replay_problem(problem, s0, b0, horizon, REPLAY_HZ)
    return own_margins(compute_metrics(simulate(start), start), problem)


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


def search_bound(
    problem: Problem,
    prop: str,
    budget: int = 1000,
    seed: int = 0,
    batch: int = 100,
    elite: int = 10,
    method: str = "cross-entropy",
) -> dict[str, Any]:
    """Minimise the worst margin of ``prop`` over initial states and the problem's
    ``[verify] ranges`` (module docstring; :mod:`mmopt.verify.search`).

    ``method="random"`` is the baseline: uniform states, same budget, no refits.
    """
    settings = CrossEntropy(
        batch=batch,
        elite=elite,
        uniform=method != "cross-entropy",
        stall_batches=STALL_BATCHES,
        stall_gain=STALL_GAIN,
        explore=EXPLORE,
    )

    def admit(loop: Problem | CaseStack, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
        return outside(loop, b0) & admissible(problem, s0, b0)

    def evaluate(batch: Batch) -> Evaluation:
        margins = rollout_margins(batch.loop, batch.s0, batch.b0)
        return Evaluation(margins[prop], search_score(problem, prop, margins), margins[prop])

    def confirm(batch: Batch, k: int, margin: np.ndarray) -> dict[str, Any] | None:
        rep = replay(batch.case(problem, k), float(batch.s0[k]), batch.b0[k])
        if rep[prop] is None or rep[prop] >= -MARGIN_TOL:
            return None
        return {
            "s": float(batch.s0[k]),
            "b": batch.b0[k].tolist(),
            "parameters": batch.parameters(problem, k),
            "margin": float(margin[k]),
            "replayed_margin": rep[prop],
        }

    out = minimise(problem, budget, seed, settings, admit, evaluate, -MARGIN_TOL, confirm)
    method_name = (
        "cross-entropy search over rollouts"
        if method == "cross-entropy"
        else "uniform random initial states"
    )
    worst = out.best if math.isfinite(out.best) else None
    return out.result(method_name, seed, property=prop, worst_margin=worst)
