"""DAQP called directly: the exact dual active-set solver on each tick's QP.

Each tick's QP is small and dense (10 variables, 10 to 30 rows), the case DAQP is written
for: it solves it exactly (its answer is an active set's, to rounding) in a few
microseconds. :class:`DAQPSolver` hands DAQP the built QP as it is, without qpsolvers'
conversions: the held variables become bounds with equal ends, marked immutable
(DAQP's own form of an equality on one variable), and each solve starts from the active
set of the last solve of the same structure (one ``daqp.Model`` per structure, set up
once and updated each tick, as DAQP's authors recommend for a QP solved again and again).
The answer is checked as every backend's is (every row and bound to ``CHECK_TOL``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mmopt.control.qp.build import QPBuild, free_variables
from mmopt.control.qp.solve import CHECK_TOL, TickSolution, free_violation
from mmopt.errors import SolverFailed

#: DAQP's exit flags that mean a solution (1 optimal, 2 soft optimal).
SOLVED = (1, 2)
#: DAQP's sense flag of an equality (active and immutable).
EQUALITY = 5


class _Structure:
    """One QP structure's DAQP model and the bound vectors it is handed: the simple bounds
    first (the held variables' ends equal), then the rows' upper ends (their lower ends
    -inf, set once)."""

    def __init__(self, build: QPBuild) -> None:
        import daqp  # an optional backend (the qp extra): imported only when chosen

        self.held = free_variables(build.held, build.problem.P.shape[0])[1]
        self.n, m = len(build.problem.q), len(build.problem.h)
        self.upper, self.lower = np.empty(self.n + m), np.full(self.n + m, -np.inf)
        self.sense = np.zeros(self.n + m, dtype=np.int32)
        self.sense[self.held] = EQUALITY
        self.model: Any = daqp.Model()
        self.ready = False  # set up once, then updated
        self.data: tuple = ()  # the arrays the model was last handed (kept alive)

    def fill(self, build: QPBuild) -> None:
        """The bound vectors of ``build``."""
        p, n, held = build.problem, self.n, self.held
        self.upper[:n], self.lower[:n] = p.ub, p.lb
        self.upper[held] = self.lower[held] = p.b
        self.upper[n:] = p.h

    def solve(self, build: QPBuild) -> tuple:
        p = build.problem
        self.data = (p.P, p.q, p.G, self.upper, self.lower)
        if self.ready:
            self.model.update(*self.data)  # the last solve's active set is kept: warm
        else:
            self.model.setup(*self.data, self.sense)
            self.ready = True
        return self.model.solve()


class DAQPSolver:
    """DAQP on a controller's QPs (module docstring)."""

    def __init__(self) -> None:
        import daqp  # noqa: F401  (an optional backend: fail here if it is missing)

        self._structures: dict[tuple, _Structure] = {}  # per QP structure, its model

    def solve(self, build: QPBuild) -> TickSolution:
        """Solve ``build``; raise :class:`SolverFailed` if DAQP finds no solution or its
        answer breaks a constraint by more than ``CHECK_TOL``."""
        p = build.problem
        key = (build.rows, build.held)
        st = self._structures.get(key)
        if st is None:
            st = self._structures[key] = _Structure(build)
        st.fill(build)
        x, _, flag, info = st.solve(build)
        if flag not in SOLVED:
            del self._structures[key]  # the next solve of the structure starts afresh
            raise SolverFailed(p, info, "daqp", f"exit flag {flag}")
        n = st.n
        worst = free_violation(p.G, p.h, st.lower[:n], st.upper[:n], x)  # bounds: held too
        if worst > CHECK_TOL:
            raise SolverFailed(p, info, "daqp", f"inaccurate: a constraint broken by {worst:.3g}")
        return TickSolution(x, int(info["iterations"]), info["solve_time"], False)
