"""OSQP the way its authors intend: one solver object per QP structure, set up once, its
data updated in place each tick and warm-started from the last solution.

The controller poses two structures of QP (base ticks, with the obstacle and speed rows and
the base free; arm ticks, the base held), each of fixed size. OSQP solves each over the
variables its tick leaves free (:func:`~mmopt.control.qp.build.free_form`: 4 of the 10 at arm
ticks). :class:`OSQPSolver` keeps an ``osqp.OSQP`` per structure, set up with a dense
sparsity pattern (every entry of P's upper triangle and of ``A = [G; I]`` structural, so a
coefficient that happens to be zero never changes the pattern), and each tick updates
``q, l, u`` and the values of P and A.

Accuracy: OSQP's polishing solves the active set exactly, so on the recorded ticks the
polished answer meets every constraint to 1e-16 whatever the ADMM tolerance
(``mmopt bench --only qp`` shows it, on the full QP). The answer is checked on the free
form (``l <= A y <= u``, and the rows set aside), which is the full QP's check: the held
variables are exact. The default ADMM tolerance :data:`EPS` is the
fastest that polishes reliably there; when polishing does not succeed, or an answer breaks
a constraint by more than ``CHECK_TOL``, the tick is solved again at :data:`EPS_FALLBACK`.
"""

from __future__ import annotations

import math
import warnings
from functools import cache
from typing import Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from mmopt.control.qp.build import FreeForm, QPBuild, free_form
from mmopt.control.qp.solve import CHECK_TOL
from mmopt.errors import SolverFailed
from mmopt.geometry import FloatArray

#: The ADMM tolerance (absolute and relative) the controller asks of OSQP by default.
EPS = 1e-5
#: The tolerance of a second solve when polishing fails or the answer is inaccurate.
EPS_FALLBACK = 1e-9


class OSQPResult(NamedTuple):
    """One tick's solve: the optimum, OSQP's iterations and solve time [s] (both solves
    if the fallback ran), and whether the fallback ran."""

    x: FloatArray
    iterations: int
    solve_time: float
    fallback: bool


class WarmStructure:
    """One QP structure's ``osqp.OSQP``, set up once from ``stacked`` (:func:`osqp_form`),
    and where P's and A's values sit in its CSC data (``p_idx``, ``a_idx``)."""

    def __init__(self, stacked: tuple[FloatArray, ...], settings: dict[str, Any]) -> None:
        import osqp

        P, q, A, low, up = stacked
        n, m = P.shape[0], A.shape[0]
        upper = sp.csc_matrix(np.triu(np.ones((n, n))))
        full = sp.csc_matrix(np.ones((m, n)))
        self.p_idx = (upper.indices, np.repeat(np.arange(n), np.diff(upper.indptr)))
        self.a_idx = (full.indices, np.repeat(np.arange(n), np.diff(full.indptr)))
        upper.data, full.data = P[self.p_idx], A[self.a_idx]
        self.solver = osqp.OSQP()
        with warnings.catch_warnings():  # OSQP announces a change of its own defaults
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            self.solver.setup(upper, q, full, low, up, **settings)
        self.fresh = True

    def update(self, stacked: tuple[FloatArray, ...]) -> None:
        P, q, A, low, up = stacked
        if self.fresh:  # set up with these very values
            self.fresh = False
            return
        self.solver.update(q=q, l=low, u=up, Px=P[self.p_idx], Ax=A[self.a_idx])


def osqp_form(free: FreeForm) -> tuple[FloatArray, ...]:
    """A QP's free form in OSQP's form ``l <= A y <= u`` with ``A = [G; I]``."""
    n = len(free.free)
    A = np.concatenate([free.G, _eye(n)])
    low = np.concatenate([np.full(len(free.h), -np.inf), free.lower])
    up = np.concatenate([free.h, free.upper])
    return free.P, free.q, A, low, up


@cache
def _eye(n: int) -> FloatArray:
    return np.eye(n)


def structure_key(build: QPBuild, free: FreeForm) -> tuple:
    """What fixes a QP's structure: its named rows, the variables it holds and the rows
    its free form keeps."""
    return (build.rows, build.held, free.kept)


class OSQPSolver:
    """A warm OSQP for a controller's QPs (module docstring).

    Args:
        eps: The ADMM tolerance (None: :data:`EPS`).
        polishing: Whether to polish (the accuracy comes from it).
    """

    def __init__(self, eps: float | None = None, polishing: bool = True) -> None:
        self.eps = EPS if eps is None else float(eps)
        self.settings = {
            "eps_abs": self.eps,
            "eps_rel": self.eps,
            "polishing": polishing,
            "warm_starting": True,
            "max_iter": 200_000,
            "verbose": False,
        }
        self._structures: dict[tuple, WarmStructure] = {}

    def solve(self, build: QPBuild) -> OSQPResult:
        """Solve ``build``; raise :class:`SolverFailed` if OSQP fails or its answer breaks a
        constraint by more than ``CHECK_TOL`` even at :data:`EPS_FALLBACK`."""
        free = free_form(build)
        if free.slack_set_aside < -CHECK_TOL:  # a row without a free variable, broken
            raise SolverFailed(
                build.problem, None, "osqp", "infeasible: a row of held variables is broken"
            )
        stacked = osqp_form(free)
        key = structure_key(build, free)
        s = self._structures.get(key)
        if s is None:
            s = self._structures[key] = WarmStructure(stacked, self.settings)
        s.update(stacked)
        res = s.solver.solve(raise_error=False)
        iters, seconds, fallback = int(res.info.iter), float(res.info.solve_time), False
        worst = _violation(stacked, res.x)
        polished = not self.settings["polishing"] or res.info.status_polish == 1
        if res.info.status_val != 1 or not polished or worst > CHECK_TOL:
            fallback = True  # polishing failed or an inaccurate answer: solve it tighter
            s.solver.update_settings(eps_abs=EPS_FALLBACK, eps_rel=EPS_FALLBACK)
            try:
                res = s.solver.solve(raise_error=False)
            finally:
                s.solver.update_settings(eps_abs=self.eps, eps_rel=self.eps)
            iters += int(res.info.iter)
            seconds += float(res.info.solve_time)
            worst = _violation(stacked, res.x)
        if res.info.status_val not in (1, 2) or not math.isfinite(worst):
            status = f"status {res.info.status!r} after {res.info.iter} iterations"
            raise SolverFailed(build.problem, res, "osqp", status)
        if worst > CHECK_TOL:
            raise SolverFailed(
                build.problem, res, "osqp", f"inaccurate: a constraint broken by {worst:.3g}"
            )
        return OSQPResult(free.expand(res.x), iters, seconds, fallback)


def _violation(stacked: tuple[FloatArray, ...], y: FloatArray | None) -> float:
    """How far OSQP's answer ``y`` breaks ``l <= A y <= u`` (inf if it is not finite)."""
    if y is None or not np.isfinite(y).all():
        return math.inf
    _, _, A, low, up = stacked
    Ay = A @ y
    return max(float(np.max(Ay - up)), float(np.max(low - Ay)), 0.0)
