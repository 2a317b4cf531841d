"""One tick's QP from the controller's tasks and limits: an inspectable qpsolvers problem.

``build_qp`` sums the tasks' objectives, stacks the limits' rows in their order and
intersects their boxes; variables held this tick (``held``) become equalities (some
backends fail on lb == ub). The :class:`QPBuild` names every row and says which limit
each came from (:meth:`QPBuild.rows_of`), so reports pick rows by limit, not by name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import qpsolvers

from mmopt.control.qp.limits import Limit
from mmopt.control.qp.state import N_VARS, QPState
from mmopt.control.qp.tasks import Task

#: The bound a held variable's box is opened to (its equality holds it).
OPEN = 1e3


@dataclass(frozen=True)
class QPBuild:
    """A built QP and the rows it is made of (for inspection and reports).

    Attributes:
        problem: The qpsolvers problem ``min 1/2 x'Px + q'x, Gx <= h, Ax = b, lb <= x <= ub``.
        rows: Name of each row of G (e.g. ``"band_upper"``, ``"obstacle[0]"``).
        blocks: Each limit with rows this tick and the slice of G they fill.
    """

    problem: qpsolvers.Problem
    rows: tuple[str, ...]
    blocks: tuple[tuple[Limit, slice], ...] = ()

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
    P = np.zeros((N_VARS, N_VARS))
    q = np.zeros(N_VARS)
    for task in tasks:
        term = task.objective(state)
        P = P + term.H
        q = q + term.c
    Gs, hs, names, blocks = [], [], [], []
    lb, ub = np.full(N_VARS, -np.inf), np.full(N_VARS, np.inf)
    for lim in limits:
        if (con := lim.constraint(state)) is not None:
            start = sum(len(h) for h in hs)
            Gs.append(con.G)
            hs.append(con.h)
            names += _row_names(lim, len(con.h))
            blocks.append((lim, slice(start, start + len(con.h))))
        if (box := lim.box(state)) is not None:
            lb, ub = np.maximum(lb, box.lower), np.minimum(ub, box.upper)
    held = dict(held or {})
    for i in held:
        lb[i], ub[i] = -OPEN, OPEN
    A = np.zeros((len(held), N_VARS))
    A[np.arange(len(held)), list(held)] = 1.0
    G = np.concatenate(Gs) if Gs else np.zeros((0, N_VARS))
    h = np.concatenate(hs) if hs else np.zeros(0)
    qp = qpsolvers.Problem(P, q, G, h, A, np.array(list(held.values()), dtype=float), lb, ub)
    return QPBuild(qp, tuple(names), tuple(blocks))


def _row_names(lim: Limit, n: int) -> list[str]:
    rows = getattr(lim, "rows", None)
    if rows is not None and len(rows) == n:
        return list(rows)
    return [lim.name] if n == 1 else [f"{lim.name}[{k}]" for k in range(n)]


def held_variables(state: QPState, yaw_rate_max: float) -> dict[int, float]:
    """The variables a tick holds: the wrist joints (the paper positions the wrist
    centre), the yaw if its rate bound is 0 or at arm ticks, and at arm ticks the base
    velocity, the command in force."""
    held = {3 + j: 0.0 for j in range(3, 6)}
    if yaw_rate_max == 0.0:
        held[2] = 0.0
    if state.hold is None:
        held[2] = 0.0
        held[0], held[1] = float(state.v_b[0]), float(state.v_b[1])
    return held
