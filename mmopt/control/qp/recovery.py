"""The recovery QP: a state outside the controller's constraints is driven back inside.

When a tick's QP has no solution (the base inside an obstacle's R_L plus margin, boxed in
by walls, a band broken), the controller does not hold still: it solves the same QP with
every barrier row ``g_i x <= h_i`` of the limits in :data:`SOFT` relaxed by a slack
``sigma_i >= 0`` charged at :data:`PENALTY` per unit, an exact penalty: where the QP is
feasible its optimum is the recovery QP's, and where it is not, the recovery QP's
optimum breaks the barriers as little as it can (in the sum of what each asks beyond what
the hard limits allow: the speed polygon, the joint speeds, the held variables). A barrier
asking the base away at a rate it cannot reach is then met at the fastest rate it can.
"""

from __future__ import annotations

import numpy as np

from mmopt.control.qp.build import DenseQP, QPBuild
from mmopt.control.qp.limits import LowerBand, ObstacleBarrier, UpperBand

#: The limits whose rows a recovery relaxes (the barriers a state can be outside of).
SOFT = (ObstacleBarrier, UpperBand, LowerBand)
#: The price of one unit of slack [objective units per (m/s)]: above any multiplier of the
#: controller's QPs (their objective's weights are of order 1), so the penalty is exact
#: (10 gives the same recoveries in the tests; 1e3 leaves OSQP short of convergence).
PENALTY = 100.0
#: A slack's own quadratic weight (keeps the Hessian positive definite for every backend).
SLACK_WEIGHT = 1e-9


def recovery_qp(build: QPBuild) -> tuple[QPBuild, np.ndarray]:
    """``build`` with its :data:`SOFT` rows relaxed by slacks (module docstring), and the
    indices of those rows. The recovery QP's variables are ``(x, sigma)``; its rows keep
    their names and limits."""
    p = build.problem
    soft = build.rows_of(*SOFT)
    n, k = p.P.shape[0], len(soft)
    P = np.zeros((n + k, n + k))
    P[:n, :n] = p.P
    P[n:, n:] = 2.0 * SLACK_WEIGHT * np.eye(k)
    q = np.r_[p.q, np.full(k, PENALTY)]
    G = np.zeros((len(p.h) + k, n + k))
    G[: len(p.h), :n] = p.G
    G[soft, n + np.arange(k)] = -1.0  # g_i x - sigma_i <= h_i
    G[len(p.h) :, n:] = -np.eye(k)  # sigma >= 0
    h = np.r_[p.h, np.zeros(k)]
    A = np.c_[p.A, np.zeros((len(p.b), k))]
    lb, ub = np.r_[p.lb, np.zeros(k)], np.r_[p.ub, np.full(k, np.inf)]
    rows = (*build.rows, *(f"slack {build.rows[i]}" for i in soft))
    problem = DenseQP(P, q, G, h, A, p.b, lb, ub)
    return QPBuild(problem, rows, build.blocks), soft
