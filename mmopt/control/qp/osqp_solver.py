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
(``mmopt bench --only qp`` shows it, on the full QP). The answer is checked by OSQP's own
primal residual, ``||A y - z||_inf`` with ``z`` in ``[l, u]`` (after polishing, the
polished answer's): it bounds how far ``y`` breaks ``l <= A y <= u`` row by row, so no
product of ours is needed. The free form is the full QP's check (the held variables are
exact; the rows set aside are checked before the solve). The default ADMM tolerance
:data:`EPS` is the fastest that polishes reliably there; when polishing does not succeed,
or the residual is above ``CHECK_TOL``, the tick is solved again at :data:`EPS_FALLBACK`.
"""

from __future__ import annotations

import io
import math
import sys
import warnings
from functools import cache
from typing import Any

import numpy as np
import scipy.sparse as sp

from mmopt.control.qp.build import FreeForm, FreeIndex, QPBuild, kept_rows
from mmopt.control.qp.solve import CHECK_TOL, TickSolution
from mmopt.errors import SolverFailed
from mmopt.geometry import FloatArray

#: The ADMM tolerance (absolute and relative) the controller asks of OSQP by default.
EPS = 1e-5
#: The tolerance of a second solve when polishing fails or the answer is inaccurate.
EPS_FALLBACK = 1e-9


def dense_osqp(n: int, m: int, data: tuple[FloatArray, ...], settings: dict[str, Any]) -> Any:
    """An ``osqp.OSQP`` of ``n`` variables and ``m`` rows besides the bounds, set up with
    ``data`` ``(Px, q, Ax, l, u)`` on the dense pattern (module docstring)."""
    import osqp

    Px, q, Ax, low, up = data
    upper = sp.csc_matrix(np.triu(np.ones((n, n))))
    full = sp.csc_matrix(np.ones((m + n, n)))
    upper.data, full.data = Px, Ax
    solver = osqp.OSQP()
    with warnings.catch_warnings():  # OSQP announces a change of its own defaults
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        solver.setup(upper, q, full, low, up, **settings)
    return solver


#: OSQP's infinity (``osqp.OSQP().constant("OSQP_INFTY")`` in osqp 1.x): ``l`` and ``u``
#: are clipped to it before the direct calls (:func:`direct_calls`), as ``OSQP.update`` does.
OSQP_INFTY = 1e30
_DIRECT = ("update_data_vec", "update_data_mat", "solve", "info", "solution")


def direct_calls(solver: Any) -> Any:
    """The object ``solver`` (an ``osqp.OSQP``) wraps, if it has the calls the warm
    solvers make (``update_data_vec``, ``update_data_mat``, ``solve``, as the wrapper's own
    ``update`` and ``solve`` do, without the wrapper's work per call: a cache for
    derivatives, a namespace of every info field) and OSQP's infinity is
    :data:`OSQP_INFTY`; else None (the wrapper's own calls)."""
    inner = getattr(solver, "_solver", None)
    try:
        same = float(solver.constant("OSQP_INFTY")) == OSQP_INFTY
    except Exception:
        return None
    return inner if same and all(hasattr(inner, a) for a in _DIRECT) else None


def _pattern(n: int, m: int) -> tuple[np.ndarray, ...]:
    """Row and column of each entry of the dense patterns, in CSC order: P's upper
    triangle (n x n), then ``A = [G; I]`` ((m + n) x n)."""
    upper = sp.csc_matrix(np.triu(np.ones((n, n))))
    full = sp.csc_matrix(np.ones((m + n, n)))
    p_i, p_j = upper.indices, np.repeat(np.arange(n), np.diff(upper.indptr))
    a_i, a_j = full.indices, np.repeat(np.arange(n), np.diff(full.indptr))
    return p_i, p_j, a_i, a_j


class Warm:
    """An ``osqp.OSQP`` set up once (with its first data) and updated in place after,
    through the object it wraps where it can (:func:`direct_calls`). The QP controller's
    structures (:class:`WarmStructure`, :class:`FreeStructure`) and its compiled tick's
    (:class:`~mmopt.control.qp.compiled_tick.WarmOSQP`) all go through it."""

    solver: Any = None
    direct: Any = None
    fresh = False
    #: Whether ``l`` and ``u`` may hold infinities, clipped to :data:`OSQP_INFTY` before
    #: the direct calls (as ``OSQP.update`` clips them); False where they come clipped.
    clips = True

    def set_up(self, n: int, m: int, data: tuple[FloatArray, ...], settings: dict) -> None:
        """The solver of ``n`` variables and ``m`` rows set up with ``data``
        ``(Px, q, Ax, l, u)`` (:func:`dense_osqp`); the next :meth:`update` has them."""
        self.solver = dense_osqp(n, m, data, settings)
        self.direct = direct_calls(self.solver)
        self.fresh = True

    def update(self, data: tuple[FloatArray, ...]) -> None:
        Px, q, Ax, low, up = data
        if self.fresh:  # set up with these very values
            self.fresh = False
            return
        if self.direct is None:
            self.solver.update(q=q, l=low, u=up, Px=Px, Ax=Ax)
            return
        if self.clips:
            low, up = np.maximum(low, -OSQP_INFTY), np.minimum(up, OSQP_INFTY)
        self.direct.update_data_vec(q=q, l=low, u=up)
        self.direct.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)

    def solved(self) -> tuple[Any, FloatArray, Any]:
        """OSQP's info, answer and its result (the wrapped object's solution, or the
        wrapper's result) for the data in place."""
        out, sys.stdout = sys.stdout, _SILENT  # (OSQP says "Polishing not needed" there)
        try:
            if self.direct is None:
                res = self.solver.solve(raise_error=False)
                return res.info, res.x, res
            self.direct.solve()
        finally:
            sys.stdout = out
        solution = self.direct.solution
        return self.direct.info, solution.x, solution


class _Silent(io.TextIOBase):
    """A text stream that keeps nothing: where OSQP's own line is sent, which it writes
    to Python's standard output whatever its ``verbose`` setting, at a solve whose
    optimum has no active constraint (its polishing then not needed)."""

    def write(self, text: str) -> int:
        return len(text)


_SILENT = _Silent()


class WarmStructure(Warm):
    """One QP structure's ``osqp.OSQP``, set up once, and where each of OSQP's numbers comes
    from in the full QP: each tick's data are gathered from a :class:`QPBuild` by index
    (:meth:`data`), without forming the free form. They are the values of
    ``osqp_form(free_form(build))`` in OSQP's CSC order (a test checks it).

    Args:
        build: A QP of this structure. index: Its gather (which rows and variables it keeps).
        settings: OSQP's settings.
    """

    def __init__(self, build: QPBuild, index: FreeIndex, settings: dict[str, Any]) -> None:
        self.index = index
        width = build.problem.P.shape[1]
        f, rows = index.free, index.rows
        n, m = len(f), len(rows)
        p_i, p_j, a_i, a_j = _pattern(n, m)
        self.p_src = f[p_i] * width + f[p_j]  # P's upper triangle, from the full P
        g_size = build.problem.G.size
        in_g = a_i < m  # A = [G; I]: G's kept rows, then the identity's 0s and 1s
        self.a_src = np.where(
            in_g,
            np.append(rows, 0)[np.minimum(a_i, m)] * width + f[a_j],  # (m = 0: no G rows)
            g_size + (a_i - m == a_j),
        )
        self._src = np.zeros(g_size + 2)
        self._src[-1] = 1.0
        self._low = np.full(m + n, -np.inf)
        self.set_up(n, m, self.data(build), settings)

    def data(self, build: QPBuild) -> tuple[FloatArray, ...]:
        """``(Px, q, Ax, l, u)``: OSQP's data of ``build`` over its free variables."""
        p, ix = build.problem, self.index
        m = len(ix.rows)
        G = p.G.ravel()
        self._src[: G.size] = G
        q, h = ix.vectors(build)
        low = self._low.copy()
        low[m:] = p.lb.take(ix.free)
        up = np.concatenate([h, p.ub.take(ix.free)])
        P = p.P.ravel()
        return P.take(self.p_src), q, self._src.take(self.a_src), low, up

    def expand(self, build: QPBuild, y: FloatArray) -> FloatArray:
        return self.index.expand(build, y)


class FreeStructure(Warm):
    """One QP structure's ``osqp.OSQP`` fed from the free form a build worked out itself
    (``QPBuild.free``: the compiled build's): OSQP's numbers are the free form's, written
    into this structure's own ``A = [G; I]``, ``l`` and ``u`` (OSQP copies what it is
    given); nothing is gathered from the full QP."""

    def __init__(self, build: QPBuild, settings: dict[str, Any]) -> None:
        free = build.free
        assert free is not None
        n, m = len(free.free), len(free.h)
        p_i, p_j, _, _ = _pattern(n, m)
        self.p_src = p_i * n + p_j
        self.m = m
        # column-major, so that A's values in OSQP's (dense CSC) order are a view of it
        self._A = np.asfortranarray(np.concatenate([np.zeros((m, n)), np.eye(n)]))
        self._low, self._up = np.full(m + n, -np.inf), np.empty(m + n)
        self.set_up(n, m, self.data(build), settings)

    def data(self, build: QPBuild) -> tuple[FloatArray, ...]:
        free, m = build.free, self.m
        assert free is not None  # (this structure is made from a build's free form)
        self._A[:m] = free.G
        self._low[m:] = free.lower
        self._up[:m], self._up[m:] = free.h, free.upper
        return free.P.ravel().take(self.p_src), free.q, self._A.ravel("F"), self._low, self._up

    def expand(self, build: QPBuild, y: FloatArray) -> FloatArray:
        assert build.free is not None
        return build.free.expand(y)


def _violation(info: Any) -> float:
    """A bound on how far OSQP's answer breaks ``l <= A y <= u``: its primal residual
    ``||A y - z||_inf``, ``z`` being in ``[l, u]`` (module docstring); NaN if the answer
    is not finite."""
    return float(info.prim_res)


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


def structure_key(build: QPBuild, kept: tuple[bool, ...]) -> tuple:
    """What fixes a QP's structure: its named rows, the variables it holds and the rows
    its free form keeps."""
    return (build.rows, build.held, kept)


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
        self._structures: dict[tuple, WarmStructure | FreeStructure] = {}

    def solve(self, build: QPBuild) -> TickSolution:
        """Solve ``build``; raise :class:`SolverFailed` if OSQP fails or its answer breaks a
        constraint by more than ``CHECK_TOL`` even at :data:`EPS_FALLBACK`."""
        p = build.problem
        s: WarmStructure | FreeStructure | None
        if build.free is not None:  # the build's own free form
            key = structure_key(build, build.free.kept)
            s = self._structures.get(key)
            if s is None:
                s = self._structures[key] = FreeStructure(build, self.settings)
            slack = build.free.slack_set_aside
        else:  # gathered from the full QP
            key = structure_key(build, kept_rows(build))
            s = self._structures.get(key)
            if s is None:
                s = WarmStructure(build, FreeIndex(build, key[2]), self.settings)
                self._structures[key] = s
            assert isinstance(s, WarmStructure)  # (a key of gathered rows is one)
            slack = s.index.slack_set_aside(build)
        if slack < -CHECK_TOL:  # rows without a free variable
            raise SolverFailed(p, None, "osqp", "infeasible: a row of held variables is broken")
        data = s.data(build)
        s.update(data)
        info, x, res = s.solved()  # (each read of an answer's x is a copy)
        iters, seconds, fallback = int(info.iter), float(info.solve_time), False
        worst = _violation(info)
        polished = info.status_polish == 1 or not self.settings["polishing"]
        if info.status_val != 1 or not polished or not worst <= CHECK_TOL:
            fallback = True  # polishing failed or an inaccurate answer: solve it tighter
            s.solver.update_settings(eps_abs=EPS_FALLBACK, eps_rel=EPS_FALLBACK)
            try:
                info, x, res = s.solved()
            finally:
                s.solver.update_settings(eps_abs=self.eps, eps_rel=self.eps)
            iters += int(info.iter)
            seconds += float(info.solve_time)
            worst = _violation(info)
        if info.status_val not in (1, 2) or not math.isfinite(worst):  # (NaN too)
            status = f"status {info.status!r} after {info.iter} iterations"
            raise SolverFailed(p, res, "osqp", status)
        if worst > CHECK_TOL:
            raise SolverFailed(p, res, "osqp", f"inaccurate: a constraint broken by {worst:.3g}")
        return TickSolution(s.expand(build, x), iters, seconds, fallback)
