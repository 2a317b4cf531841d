"""DAQP called directly: the exact dual active-set solver on each tick's QP.

Each tick's QP is small and dense (10 variables, 10 to 30 rows), the case DAQP is written
for: it solves it exactly (its answer is an active set's, to rounding) in a few
microseconds. :class:`DAQPSolver` hands ``daqp.solve`` the built QP as it is, without
qpsolvers' conversions: the held variables become bounds with equal ends, marked immutable
(DAQP's own form of an equality on one variable), and each solve starts from the active
set of the last solve of the same structure. The answer is checked as every backend's is
(every row and bound to ``CHECK_TOL``).
"""

from __future__ import annotations

import numpy as np

from mmopt.control.qp.build import QPBuild, free_variables
from mmopt.control.qp.solve import CHECK_TOL, TickSolution, max_violation
from mmopt.errors import SolverFailed

#: DAQP's exit flags that mean a solution (1 optimal, 2 soft optimal).
SOLVED = (1, 2)
#: DAQP's sense flags: a constraint active (warm start), and an equality (active, immutable).
ACTIVE, EQUALITY = 1, 5


class DAQPSolver:
    """DAQP on a controller's QPs (module docstring)."""

    def __init__(self) -> None:
        import daqp  # an optional backend (the qp extra): imported only when chosen

        self._daqp = daqp
        self._sense: dict[tuple, np.ndarray] = {}  # per structure, the last active set

    def solve(self, build: QPBuild) -> TickSolution:
        """Solve ``build``; raise :class:`SolverFailed` if DAQP finds no solution or its
        answer breaks a constraint by more than ``CHECK_TOL``."""
        p = build.problem
        held = free_variables(build.held)[1]
        lower, upper = p.lb.copy(), p.ub.copy()
        lower[held] = upper[held] = p.b  # DAQP: the simple bounds first, then the rows
        b_up = np.concatenate([upper, p.h])
        b_low = np.concatenate([lower, np.full(len(p.h), -np.inf)])
        key = (build.rows, build.held)
        sense = self._sense.get(key)
        if sense is None:
            sense = np.zeros(len(b_up), dtype=np.int32)
            sense[held] = EQUALITY
        x, _, flag, info = self._daqp.solve(p.P, p.q, p.G, b_up, b_low, sense)
        if flag not in SOLVED:
            self._sense.pop(key, None)
            raise SolverFailed(p, info, "daqp", f"exit flag {flag}")
        worst = max_violation(build, x)
        if worst > CHECK_TOL:
            raise SolverFailed(p, info, "daqp", f"inaccurate: a constraint broken by {worst:.3g}")
        warm = np.where(info["lam"] != 0.0, ACTIVE, 0).astype(np.int32)
        warm[held] = EQUALITY
        self._sense[key] = warm
        return TickSolution(x, int(info["iterations"]), info["solve_time"], False)
