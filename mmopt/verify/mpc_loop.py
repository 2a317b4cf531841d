"""The MPC controller's closed loop under the verifier: its traps and its bounds.

The trap search is the QP loop's (:mod:`mmopt.verify.qp_loop`: cross-entropy over
rollouts from admissible states, uniform random states with the same budget as the
baseline, every candidate replayed), run on the MPC's loop with a small budget (an MPC
rollout runs one loop at a time, a horizon QP a tick). The bounds: the MPC keeps eq. (14)
and R_L as constraints of its horizon, so the check is whether its loop breaks them at the
problem's rates from states it did not start the problem in: :func:`bound_rollouts` rolls
the loop out from uniform random admissible states (the QP loop's prior) and records each
rollout's least eq. (14) margin and least clearance over R_L. It is a random search, not
an optimisation: its verdict says so, with its count.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from mmopt.control.mpc import MPCController
from mmopt.errors import ConfigError
from mmopt.problem import Problem
from mmopt.sim.loop import simulate
from mmopt.sim.metrics import clearance_margin, compute_metrics
from mmopt.verify.qp_loop import HORIZON, cell_starts
from mmopt.verify.results import MPCBoundCounterexample, MPCBoundRun

#: The MPC loop's searches: seeds, rollouts a seed (the trap search's, and as many for
#: the bounds), a trap-search round's batch and its elite (an MPC rollout is one loop of a
#: horizon QP a tick: small budgets).
MPC_SEEDS = 2
MPC_BUDGET = 4
MPC_BATCH = 4
MPC_ELITE = 2


def bound_rollouts(problem: Problem, rollouts: int = MPC_BUDGET, seed: int = 0) -> MPCBoundRun:
    """The MPC loop from ``rollouts`` uniform admissible states (the first the searches
    admit, inside the QP's obstacle margin, of one in each of four times as many random
    admissible cells of the coverage grid: :func:`~mmopt.verify.qp_loop.cell_starts`), each
    :data:`~mmopt.verify.qp_loop.HORIZON` at the problem's rates with exact odometry: the
    least eq. (14) margin and the least clearance over R_L of each [m]; the worst state,
    with its replay command, where either is below 0. A start the arm cannot take is
    skipped and counted (``unreachable``), as the engine's rollouts skip it."""
    t0 = time.perf_counter()
    _, _, s0, b0 = cell_starts(problem, 4 * rollouts, np.random.default_rng([seed, 20261224]))
    s0, b0 = s0[:rollouts], b0[:rollouts]
    band, clearance, rolled, unreachable = [], [], [], 0
    for k, (s, b) in enumerate(zip(s0.tolist(), b0, strict=True)):
        p = replace(
            problem,
            base_start=(float(b[0]), float(b[1])),
            s_start=float(s),
            sim=replace(problem.sim, t_max=HORIZON, odometry_noise=0.0),
        )
        try:
            trace = simulate(p, controller=MPCController(p))
        except ConfigError:  # a start the arm cannot take (the engine's rollouts skip it)
            unreachable += 1
            continue
        m = compute_metrics(trace, p)
        rolled.append(k)
        band.append(math.inf if m.bound14_margin is None else m.bound14_margin)
        c = clearance_margin(m, problem)
        clearance.append(math.inf if c is None else c)
    least = int(np.argmin(np.minimum(band, clearance))) if band else 0
    broken = bool(band) and min(band[least], clearance[least]) < 0.0
    worst = rolled[least] if band else 0  # (its start among the states drawn)
    found = None
    if broken:
        s, b = float(s0[worst]), b0[worst]
        found = MPCBoundCounterexample(
            s=s,
            b=(b[0], b[1]),
            band_margin=band[least],
            clearance_margin=clearance[least],
            replay_command=f"mmopt replay {problem.source} --base {b[0]:.6g} {b[1]:.6g} "
            f"--s {s:.6g} --controller mpc",
        )
    return MPCBoundRun(
        method=f"uniform random admissible states, {len(band)} rollouts of {HORIZON:g} s",
        seed=seed,
        rollouts=len(band),
        unreachable=unreachable,
        worst_band_margin=min(band, default=math.inf),
        worst_clearance_margin=min(clearance, default=math.inf),
        counterexample=found,
        seconds=time.perf_counter() - t0,
    )
