"""One tick's QP from the controller's tasks and limits: an inspectable qpsolvers problem.

``build_qp`` sums the tasks' objectives, stacks the limits' rows in their order and
intersects their boxes; variables held this tick (``held``) become equalities (some
backends fail on lb == ub). The :class:`QPBuild` names every row and says which limit
each came from (:meth:`QPBuild.rows_of`), so reports pick rows by limit, not by name.

:func:`free_form` is the same QP over the variables the tick leaves free (the held ones
substituted, the rows they leave without a free variable checked and set aside): what
the warm OSQP solves, a QP of 4 variables at arm ticks instead of 10.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache, lru_cache
from typing import NamedTuple

import numpy as np
import qpsolvers

from mmopt.control.qp.limits import Limit
from mmopt.control.qp.state import N_VARS, YAW, Layout, QPState
from mmopt.control.qp.tasks import Task
from mmopt.geometry import FloatArray

#: The bound a held variable's box is opened to (its equality holds it).
OPEN = 1e3


class DenseQP(qpsolvers.Problem):
    """A qpsolvers problem whose every array is set and dense (a build sets them all:
    the held variables are its equalities ``A x = b``)."""

    P: FloatArray
    q: FloatArray
    G: FloatArray
    h: FloatArray
    A: FloatArray
    b: FloatArray
    lb: FloatArray
    ub: FloatArray


@dataclass(frozen=True)
class QPBuild:
    """A built QP and the rows it is made of (for inspection and reports).

    Attributes:
        problem: The qpsolvers problem ``min 1/2 x'Px + q'x, Gx <= h, Ax = b, lb <= x <= ub``.
        rows: Name of each row of G (e.g. ``"band_upper"``, ``"obstacle[0]"``).
        blocks: Each limit with rows this tick and the slice of G they fill.
        held: The variables held this tick, in the order of the equalities ``A x = b``
            (each row of A is the unit row of its variable).
        free: The QP over the variables it leaves free, where the build worked it out
            along the way (the compiled build does, :mod:`.compiled`; else None, and
            :func:`free_form` gives it). Its ``kept`` rows are those with a free
            variable structurally (a coefficient that happens to be 0 keeps its row).
    """

    problem: DenseQP
    rows: tuple[str, ...]
    blocks: tuple[tuple[Limit, slice], ...] = ()
    held: tuple[int, ...] = ()
    free: FreeForm | None = None

    def rows_of(self, *kinds: type[Limit]) -> np.ndarray:
        """The indices of G's rows that limits of ``kinds`` made."""
        idx = [np.arange(sl.start, sl.stop) for lim, sl in self.blocks if isinstance(lim, kinds)]
        return np.concatenate(idx) if idx else np.zeros(0, dtype=int)

    def limit_of_row(self, k: int) -> Limit:
        """The limit that made row ``k`` of G."""
        return next(lim for lim, sl in self.blocks if sl.start <= k < sl.stop)


def build_qp(
    state: QPState,
    tasks: Sequence[Task],
    limits: Sequence[Limit],
    held: Mapping[int, float] | None = None,
) -> QPBuild:
    """The QP of one tick: the tasks' summed objective under the limits' rows and boxes,
    the ``held`` variables (index -> value) fixed by equalities."""
    n = Layout.of(state).n
    P = np.zeros((n, n))
    q = np.zeros(n)
    for task in tasks:
        H, c = task.objective(state)
        P += H
        q += c
    Gs, hs, made = [], [], []
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    for lim in limits:
        if (con := lim.constraint(state)) is not None:
            Gs.append(con.G)
            hs.append(con.h)
            made.append((lim, len(con.h)))
        if (box := lim.box(state)) is not None:
            np.maximum(lb, box.lower, out=lb)
            np.minimum(ub, box.upper, out=ub)
    held = {} if held is None else held
    index = tuple(held)
    k = free_variables(index, n)[1]
    lb[k], ub[k] = -OPEN, OPEN
    G = np.concatenate(Gs) if Gs else np.zeros((0, n))
    h = np.concatenate(hs) if hs else np.zeros(0)
    b = np.fromiter(held.values(), dtype=np.float64, count=len(index))
    qp = DenseQP(P, q, G, h, _unit_rows(index, n), b, lb, ub)
    made_rows = tuple(made)
    try:
        names, blocks = _layout_once(made_rows)
    except TypeError:  # a limit of one's own that cannot be hashed (an eq dataclass)
        names, blocks = _layout(made_rows)
    return QPBuild(qp, names, blocks, index)


def _layout(made: tuple[tuple[Limit, int], ...]) -> tuple[tuple[str, ...], tuple]:
    """The row names and blocks of a QP whose limits made ``made`` (limit, rows) in
    order."""
    names: list[str] = []
    blocks = []
    for lim, m in made:
        blocks.append((lim, slice(len(names), len(names) + m)))
        names += _row_names(lim, m)
    return tuple(names), tuple(blocks)


#: :func:`_layout` is the same at every tick of a structure: worked out once.
_layout_once = lru_cache(maxsize=64)(_layout)


def _unit_rows(index: tuple[int, ...], n: int = N_VARS) -> np.ndarray:
    return _units(index, n).copy()


@cache
def _units(index: tuple[int, ...], n: int) -> np.ndarray:
    A = np.zeros((len(index), n))
    A[np.arange(len(index)), list(index)] = 1.0
    return A


class FreeForm(NamedTuple):
    """A built QP over the variables its tick leaves free (:func:`free_form`).

    ``min 1/2 y'Py + q'y, G y <= h, lower <= y <= upper`` over ``y = x[free]``; ``kept``
    marks the rows of the full G that have a free variable (the others, constant, are
    ``slack_set_aside`` from breaking: negative if the QP has no solution). ``x_held``
    is x with the held values and zeros at ``free`` (:meth:`expand`).
    """

    P: FloatArray
    q: FloatArray
    G: FloatArray
    h: FloatArray
    lower: FloatArray
    upper: FloatArray
    free: np.ndarray
    kept: tuple[bool, ...]
    x_held: FloatArray
    slack_set_aside: float

    def expand(self, y: FloatArray) -> FloatArray:
        """The full x of a free solution ``y``."""
        x = self.x_held.copy()
        x[self.free] = y
        return x


@cache
def free_variables(index: tuple[int, ...], n: int = N_VARS) -> tuple[np.ndarray, np.ndarray]:
    """The free variables of a tick holding ``index`` in a QP of ``n`` variables, and the
    held ones, as indices."""
    free = np.array([i for i in range(n) if i not in index], dtype=np.intp)
    free.flags.writeable = False
    return free, np.array(index, dtype=np.intp)


def kept_rows(build: QPBuild) -> tuple[bool, ...]:
    """Which rows of ``build``'s G have a free variable (its free form keeps them)."""
    free, _ = free_variables(build.held, build.problem.P.shape[0])
    return tuple(bool(v) for v in np.asarray(build.problem.G.take(free, axis=1).any(axis=1)))


class FreeIndex:
    """Where a QP structure's free form comes from in the full QP, by flat index: the
    gather :func:`free_form` and the warm OSQP make each tick (one ``take`` per block, no
    boolean masks or fancy 2-D indexing).

    Args:
        build: A QP of the structure. kept: Its :func:`kept_rows`.
    """

    def __init__(self, build: QPBuild, kept: tuple[bool, ...]) -> None:
        n = build.problem.P.shape[0]
        f, k = free_variables(build.held, n)
        has_free = np.array(kept, dtype=bool)
        rows, aside = np.flatnonzero(has_free), np.flatnonzero(~has_free)
        self.free, self.held, self.rows, self.aside, self.kept = f, k, rows, aside, kept
        self.n = n
        self.ff = (f[:, None] * n + f[None, :]).ravel()  # P[f][:, f]
        self.fk = (f[:, None] * n + k[None, :]).ravel()  # P[f][:, k]
        self.rf = (rows[:, None] * n + f[None, :]).ravel()  # G[rows][:, f]
        self.rk = (rows[:, None] * n + k[None, :]).ravel()  # G[rows][:, k]
        self.ak = (aside[:, None] * n + k[None, :]).ravel()  # G[aside][:, k]

    def slack_set_aside(self, build: QPBuild) -> float:
        """How far the rows without a free variable are from breaking (inf if none;
        negative if the QP has no solution)."""
        if not len(self.aside):
            return math.inf
        p = build.problem
        G_k = p.G.ravel().take(self.ak).reshape(len(self.aside), -1)
        return float((p.h.take(self.aside) - G_k @ p.b).min())

    def vectors(self, build: QPBuild) -> tuple[FloatArray, FloatArray]:
        """``(q, h)`` of ``build`` over its free variables: the held values substituted."""
        p = build.problem
        q, h = p.q.take(self.free), p.h.take(self.rows)
        if len(self.held):
            q = q + p.P.ravel().take(self.fk).reshape(len(self.free), -1) @ p.b
            h = h - p.G.ravel().take(self.rk).reshape(len(self.rows), -1) @ p.b
        return q, h

    def dense(self, build: QPBuild) -> tuple[FloatArray, ...]:
        """``(P, q, G, h, lower, upper)`` of ``build`` over its free variables."""
        p = build.problem
        n, m = len(self.free), len(self.rows)
        q, h = self.vectors(build)
        P_f, G_f = p.P.ravel().take(self.ff).reshape(n, n), p.G.ravel().take(self.rf).reshape(m, n)
        return P_f, q, G_f, h, p.lb.take(self.free), p.ub.take(self.free)

    def expand(self, build: QPBuild, y: FloatArray) -> FloatArray:
        """The full x of a free solution ``y``: the held values, and ``y`` at the free
        variables."""
        x = np.empty(self.n)
        x[self.held] = build.problem.b
        x[self.free] = y
        return x


def free_form(build: QPBuild) -> FreeForm:
    """``build`` over its free variables: the held ones substituted into the objective
    and the rows, and the rows left without a free variable set aside."""
    ix = FreeIndex(build, kept_rows(build))
    P, q, G, h, lower, upper = ix.dense(build)
    x_held = ix.expand(build, np.zeros(len(ix.free)))
    return FreeForm(P, q, G, h, lower, upper, ix.free, ix.kept, x_held, ix.slack_set_aside(build))


def _row_names(lim: Limit, n: int) -> list[str]:
    rows = getattr(lim, "rows", None)
    if rows is not None and len(rows) == n:
        return list(rows)
    return [lim.name] if n == 1 else [f"{lim.name}[{k}]" for k in range(n)]


#: The Puma's wrist joints, held (the paper positions its wrist centre).
WRIST = (3, 4, 5)


def held_variables(
    state: QPState,
    yaw_rate_max: float,
    joints_held: tuple[int, ...] = WRIST,
    differential: bool = False,
) -> dict[int, float]:
    """The variables a tick holds: the joints ``joints_held`` (the Puma's wrist by
    default; none for an arm whose every joint moves its gripper), the yaw if its rate
    bound is 0 or at arm ticks, and at arm ticks the base velocity, the command in force.
    On a ``differential`` base the lateral velocity always (the wheels do not slip), the
    yaw never at base ticks (the base turns to steer), and at arm ticks the forward
    speed and yaw rate that give the driven point the command in force (``base_map``
    inverted)."""
    lay = Layout.of(state)
    held = {lay.qd.start + j: 0.0 for j in joints_held}
    if differential:
        held[1] = 0.0
        if state.hold is None:
            assert state.base_map is not None
            v, omega = wheel_speeds(state.base_map, state.v_b)
            held[0], held[YAW] = v, omega
        return held
    if yaw_rate_max == 0.0:
        held[YAW] = 0.0
    if state.hold is None:
        held[YAW] = 0.0
        held[0], held[1] = state.v_b[0], state.v_b[1]  # (floats, or expressions: .compiled)
    return held


def wheel_speeds(base_map: FloatArray, v_b: FloatArray) -> tuple[float, float]:
    """The forward speed [m/s] and yaw rate [rad/s] ``(v, omega)`` that give a differential
    base's driven point the velocity ``v_b`` (2,) [m/s]: ``v_b = base_map (v, 0, omega)``,
    ``base_map`` (2, 3) (:attr:`QPState.base_map`; numbers or expressions)."""
    B = base_map
    a, b, c, d = B[0, 0], B[0, 2], B[1, 0], B[1, 2]
    det = a * d - b * c
    u0, u1 = v_b[0], v_b[1]
    return (d * u0 - b * u1) / det, (a * u1 - c * u0) / det
