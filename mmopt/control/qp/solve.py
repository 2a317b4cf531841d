"""Solving one tick's QP: qpsolvers' backends, the solution checked against every row.

``solve_qp`` is thin: it converts the problem for the sparse backends, asks for the
tolerance of ``[qp] eps`` and raises :class:`mmopt.SolverFailed`, carrying the problem and
the solver's answer, when the solver fails or its answer breaks a constraint by more than
:data:`CHECK_TOL`.
"""

from __future__ import annotations

import warnings
from typing import Any, NamedTuple

import numpy as np
import qpsolvers

from mmopt.control.qp.build import QPBuild
from mmopt.errors import SolverFailed
from mmopt.geometry import FloatArray

#: A solution counts as accurate when no constraint or bound is broken by more than this.
CHECK_TOL = 1e-6


#: Backends that take sparse matrices (the problem is converted for them).
SPARSE_SOLVERS = frozenset({"osqp", "clarabel", "scs", "piqp", "highs"})


class TickSolution(NamedTuple):
    """One tick's solve by a solver the controller keeps (:mod:`.osqp_solver`,
    :mod:`.daqp_solver`): the optimum (the full x), the solver's iterations and its own
    solve time [s] (both solves if a fallback ran), and whether a fallback ran."""

    x: FloatArray
    iterations: int
    solve_time: float
    fallback: bool


def free_violation(G: FloatArray, h: FloatArray, lower: FloatArray, upper: FloatArray, y) -> float:
    """The largest amount by which ``y`` breaks a free form's rows ``G y <= h`` or bounds
    (inf if ``y`` is not finite): the full QP's check, the held variables being exact and
    the rows set aside checked apart (:class:`~mmopt.control.qp.build.FreeIndex`)."""
    if y is None or not np.isfinite(y).all():
        return float("inf")
    worst = max(float((lower - y).max()), float((y - upper).max()))
    return max(worst, float((G @ y - h).max())) if len(h) else worst


def max_violation(build: QPBuild, x: FloatArray) -> float:
    """The largest amount by which ``x`` breaks a constraint or bound of ``build``."""
    p = build.problem
    parts = [p.G @ x - p.h, p.lb - x, x - p.ub]
    if p.A is not None:
        parts.append(np.abs(p.A @ x - p.b))
    return float(np.concatenate(parts).max(initial=0.0))


def _solver_options(solver: str, eps: float) -> dict[str, Any]:
    if solver == "osqp":
        return {"eps_abs": eps, "eps_rel": eps, "polishing": True, "max_iter": 200_000}
    if solver == "clarabel":
        return {"tol_gap_abs": eps, "tol_gap_rel": eps, "tol_feas": eps}
    return {}


#: The tolerance asked of a backend through qpsolvers when none is given.
EPS = 1e-9


def solve_qp(
    build: QPBuild,
    solver: str = "osqp",
    eps: float | None = None,
    initvals: FloatArray | None = None,
):
    """Solve ``build`` through qpsolvers (set up afresh: the controller keeps OSQP warm
    itself, :mod:`.osqp_solver`); raise :class:`SolverFailed` if the solver fails or is
    inaccurate. ``eps`` defaults to :data:`EPS`.

    Returns the qpsolvers Solution (``.x`` the optimum).
    """
    eps = EPS if eps is None else eps
    problem: qpsolvers.Problem = build.problem
    if solver in SPARSE_SOLVERS:
        from scipy.sparse import csc_matrix

        problem = qpsolvers.Problem(
            csc_matrix(problem.P),
            problem.q,
            csc_matrix(problem.G),
            problem.h,
            csc_matrix(problem.A),
            problem.b,
            problem.lb,
            problem.ub,
        )
    options = _solver_options(solver, eps)
    try:
        with warnings.catch_warnings():  # a failure is reported below, as SolverFailed
            warnings.simplefilter("ignore", UserWarning)
            # OSQP announces a future change of its own default; it does not concern us.
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            sol = qpsolvers.solve_problem(problem, solver=solver, initvals=initvals, **options)
    except Exception as err:  # a backend's own error: report it as ours, with the problem
        status = f"raised {type(err).__name__}: {err}"
        raise SolverFailed(build.problem, None, solver, status) from err
    if not sol.found or sol.x is None:
        raise SolverFailed(build.problem, sol, solver, _status(sol))
    worst = max_violation(build, sol.x)
    if worst > CHECK_TOL:
        status = f"inaccurate: a constraint broken by {worst:.3g}"
        raise SolverFailed(build.problem, sol, solver, status)
    return sol


def _status(sol) -> str:
    info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
    if info is not None and hasattr(info, "status"):
        return f"status {info.status!r} after {getattr(info, 'iter', '?')} iterations"
    return "no solution found"
