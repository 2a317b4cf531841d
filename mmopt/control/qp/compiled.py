"""The tick's QP compiled: one CasADi function of the state per QP structure.

:func:`~mmopt.control.qp.build.build_qp` asks every task and limit for its term at each
tick, a dozen small numpy computations and their assembly. When every task and limit also
gives its term as a CasADi expression (``objective_expr``, ``constraint_expr``,
``box_expr``: the same maths on a :class:`SymbolicState`), :class:`CompiledBuild` builds
the whole QP (``P, q, G, h, lb, ub``) as one CasADi function of the state's values, once
per structure (base or arm tick, the obstacles, the held variables), and evaluates it each
tick through its buffer: one call into CasADi's virtual machine, writing straight into the
QP's arrays. It returns the :class:`~mmopt.control.qp.build.QPBuild` that ``build_qp``
returns (the same rows, names and blocks, the same numbers to rounding; the tests hold
them side by side), so the solvers, the records and the recovery QP see no difference;
and with it the QP's free form (``QPBuild.free``: the held values substituted, the rows
without a free variable set aside, :func:`free_form_expr`), which the warm OSQP takes as
it is. The QP controller's compiled tick (:mod:`.compiled_tick`) builds on
:func:`assemble` and :func:`free_form_expr`.

A task or limit of one's own without these methods makes the controller build with
``build_qp``, as before (:func:`compilable`).
"""

from __future__ import annotations

import pickle
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from mmopt.control.qp.build import (
    OPEN,
    DenseQP,
    FreeForm,
    QPBuild,
    _layout,
    _unit_rows,
    free_variables,
)
from mmopt.control.qp.limits import Limit
from mmopt.control.qp.state import Layout, QPState
from mmopt.control.qp.tasks import Task
from mmopt.geometry import FloatArray
from mmopt.native import bind


class SymbolicState(NamedTuple):
    """A :class:`~mmopt.control.qp.state.QPState` of CasADi symbols (the same fields and
    shapes: vectors as columns, ``J_arm`` 3xn; ``hold`` None at arm ticks, ``base_map``
    None on a holonomic base)."""

    dt: Any
    hold: Any
    r_dg: Any
    dr_ds: Any
    r_gb: Any
    e: Any
    q: Any
    J_arm: Any
    b_hat: Any
    v_b: Any
    offsets: tuple
    v0: Any
    path_speed: Any
    base_map: Any = None
    escape: Any = None


def _defines(obj: object, name: str, base: type) -> bool:
    """Whether the class that gives ``obj`` its ``name`` method also gives ``name_expr``
    (or ``name`` is the base's own, which has nothing to mirror)."""
    for cls in type(obj).__mro__:
        if name in cls.__dict__:
            return cls is base or f"{name}_expr" in cls.__dict__
    return False


def compilable(tasks: Sequence[Task], limits: Sequence[Limit]) -> bool:
    """Whether every task and limit gives its term as an expression (the QP compiles)."""
    return all(_defines(t, "objective", Task) for t in tasks) and all(
        _defines(lim, "constraint", Limit) and _defines(lim, "box", Limit) for lim in limits
    )


def _symbols(state: QPState) -> tuple[SymbolicState, Any]:
    """Symbols in the structure of ``state``, and the vector :func:`pack` fills in order."""
    import casadi as ca

    parts = []

    def sym(name: str, n: int):
        parts.append(ca.SX.sym(name, n))
        return parts[-1]

    values: dict[str, Any] = {}
    for name in QPState._fields:
        v = getattr(state, name)
        if v is None:
            values[name] = None
        elif name == "offsets":
            values[name] = tuple((sym(f"dist{k}", 1), sym(f"away{k}", 2)) for k in range(len(v)))
        elif name == "J_arm":  # packed row by row
            values[name] = ca.reshape(sym(name, v.size), v.shape[1], 3).T
        elif name == "base_map":
            values[name] = ca.reshape(sym(name, 6), 3, 2).T
        else:
            values[name] = sym(name, int(np.size(v)))
    return SymbolicState(**values), ca.vertcat(*parts)


def pack(state: QPState, out: FloatArray | None = None) -> FloatArray:
    """The values of ``state`` as one vector, in :func:`_symbols`' order (into ``out``
    if given)."""
    parts: list = [(state.dt,)]
    if state.hold is not None:
        parts.append((state.hold,))
    parts += [state.r_dg, state.dr_ds, state.r_gb, state.e, state.q, state.J_arm.ravel()]
    parts += [state.b_hat, state.v_b]
    for dist, away in state.offsets:
        parts += [(dist,), away]
    parts.append((state.v0, state.path_speed))
    if state.base_map is not None:
        parts.append(state.base_map.ravel())
    if state.escape is not None:
        parts.append(state.escape)
    return np.concatenate(parts, out=out)


class _Compiled(NamedTuple):
    """One QP structure compiled: the function of the packed state and the held values
    to the QP's arrays, one after another (``P, q, G, h, lb, ub``, then the free form's
    ``P, q, G, h, lower, upper`` and the slack of the rows set aside), its G's rows, the
    rows each limit made (limit's position among the limits, rows) in order, and which
    rows the free form keeps."""

    fn: Any
    m: int
    made: tuple[tuple[int, int], ...]
    kept: tuple[bool, ...]


def fingerprint(*objects: Any) -> bytes | None:
    """``objects`` pickled: the key under which what they compile is shared in the process
    (None if they do not pickle: then compiled for their owner alone)."""
    try:
        return pickle.dumps(objects)
    except Exception:
        return None


class CompiledCache:
    """Compiled CasADi functions by (fingerprint, structure), shared in the process: a
    controller of equal tasks and limits (the verifier's rollouts, a sweep's cases)
    compiles nothing again. At most ``size``, the oldest dropped first."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: dict[tuple[bytes, tuple], Any] = {}

    def get(self, key: bytes | None, structure: tuple, make: Callable[[], Any]) -> Any:
        """The function of ``structure`` under ``key``, made by ``make`` the first time
        (every time where ``key`` is None)."""
        if key is None:
            return make()
        full = (key, structure)
        if full not in self._items:
            if len(self._items) >= self.size:
                self._items.pop(next(iter(self._items)))
            self._items[full] = make()
        return self._items[full]


def bind_outputs(fn: Any) -> tuple[Any, FloatArray, tuple[FloatArray, ...], tuple]:
    """:func:`bind` for a function of one vector to several: ``(evaluate, arg, outs,
    keep)``, ``outs`` an array per output, each written in place by ``evaluate``."""
    arg = np.empty(fn.nnz_in(0))
    outs = tuple(np.empty(fn.nnz_out(i)) for i in range(fn.n_out()))
    buffer, evaluate = fn.buffer()
    buffer.set_arg(0, arg.data)
    for i, out in enumerate(outs):
        buffer.set_res(i, out.data)
    return evaluate, arg, outs, (buffer, fn)


_COMPILED = CompiledCache(64)


class _Structure:
    """A compiled structure's evaluator, bound once to this build's input vector (the
    packed state, then the held values) and output vector, and the row names and blocks
    of its G (CasADi's function is shared; each build has its own buffer)."""

    def __init__(
        self, compiled: _Compiled, limits: Sequence[Limit], index: tuple, n_vars: int
    ) -> None:
        m = compiled.m
        self.evaluate, self.arg, self.out, self._keep = bind(compiled.fn)
        self.n_state = len(self.arg) - len(index)
        self.m, self.kept = m, compiled.kept
        self.names, self.blocks = _layout(tuple((limits[i], k) for i, k in compiled.made))
        self.free, self.held = free_variables(index, n_vars)
        self.n_vars = N = n_vars
        n, k = len(self.free), sum(compiled.kept)
        sizes = [N * N, N, m * N, m, N, N]
        sizes += [n * n, n, k * n, k, n, n, 1]
        self.shapes = [(N, N), None, (m, N), None, None, None]
        self.shapes += [(n, n), None, (k, n), None, None, None, None]
        self.ends = np.cumsum(sizes)[:-1].tolist()

    def arrays(self) -> list[FloatArray]:
        """The last evaluation's arrays (views of one fresh copy), in the order of
        :class:`_Compiled`."""
        parts = np.split(self.out.copy(), self.ends)
        return [v if s is None else v.reshape(s) for v, s in zip(parts, self.shapes, strict=True)]


class CompiledBuild:
    """``build_qp`` of fixed tasks and limits, compiled per structure (module docstring).

    Args:
        tasks, limits: As the controller holds them; :func:`compilable` must hold.
    """

    def __init__(self, tasks: Sequence[Task], limits: Sequence[Limit]) -> None:
        if not compilable(tasks, limits):
            raise ValueError("CompiledBuild: a task or limit gives no CasADi expression")
        self.tasks, self.limits = list(tasks), list(limits)
        self._structures: dict[tuple, _Structure] = {}
        self._fingerprint = fingerprint(self.tasks, self.limits)

    def __call__(self, state: QPState, held: Mapping[int, float]) -> QPBuild:
        """The QP of ``state`` with ``held`` (index -> value) fixed: ``build_qp``'s."""
        index = tuple(held)
        key = (state.hold is None, len(state.offsets), index)
        st = self._structures.get(key)
        if st is None:
            compiled = self._compiled(key, state)
            n_vars = Layout.of(state).n
            st = self._structures[key] = _Structure(compiled, self.limits, index, n_vars)
        b = np.fromiter(held.values(), dtype=np.float64, count=len(index))
        pack(state, st.arg[: st.n_state])
        st.arg[st.n_state :] = b
        st.evaluate()
        P, q, G, h, lb, ub, *free = st.arrays()
        qp = DenseQP(P, q, G, h, _unit_rows(index, st.n_vars), b, lb, ub)
        x_held = np.zeros(st.n_vars)
        x_held[st.held] = b
        P_f, q_f, G_f, h_f, lower, upper = free[:6]
        form = FreeForm(
            P_f, q_f, G_f, h_f, lower, upper, st.free, st.kept, x_held, float(free[6][0])
        )
        return QPBuild(qp, st.names, st.blocks, index, form)

    def _compiled(self, key: tuple, state: QPState) -> _Compiled:
        """The structure ``key`` compiled, from the process's cache if it is there."""
        return _COMPILED.get(self._fingerprint, key, lambda: self._compile(state, key[2]))

    def _compile(self, state: QPState, index: tuple[int, ...]) -> _Compiled:
        import casadi as ca

        sym, x = _symbols(state)
        P, q, G, h, lb, ub, made = assemble(self.tasks, self.limits, sym, index)
        b = ca.SX.sym("held", len(index))
        free = free_form_expr((P, q, G, h, lb, ub), index, b)
        # one dense output; matrices transposed, so that CasADi's column-major order is
        # numpy's row order (P is symmetric, G.T's columns are G's rows)
        parts = (P.T, q, G.T, h, lb, ub, free.P.T, free.q, free.G.T, *free[3:6])
        out = ca.vertcat(*(ca.reshape(ca.densify(v), -1, 1) for v in parts), free.slack_set_aside)
        fn = ca.Function("tick_qp", [ca.vertcat(x, b)], [out])
        return _Compiled(fn, G.size1(), made, free.kept)


def assemble(
    tasks: Sequence[Task], limits: Sequence[Limit], sym: SymbolicState, index: tuple[int, ...]
) -> tuple:
    """``build_qp`` in CasADi expressions of ``sym``: ``(P, q, G, h, lb, ub, made)``, the
    held variables ``index`` with their boxes opened and ``made`` the rows each limit
    gave (its position among ``limits``, rows) in order."""
    import casadi as ca

    n = Layout.of(sym).n
    P, q = ca.SX.zeros(n, n), ca.SX.zeros(n)
    for task in tasks:
        H, c = task.objective_expr(sym)
        P, q = P + _sx(H), q + _sx(c)
    Gs, hs, made = [], [], []
    lb, ub = _sx(np.full(n, -np.inf)), _sx(np.full(n, np.inf))
    for i, lim in enumerate(limits):
        if (con := lim.constraint_expr(sym)) is not None:
            G_k = _sx(con.G)
            Gs.append(G_k)
            hs.append(ca.reshape(_sx(con.h), -1, 1))
            made.append((i, G_k.size1()))
        if (box := lim.box_expr(sym)) is not None:
            lb, ub = ca.fmax(lb, _sx(box.lower)), ca.fmin(ub, _sx(box.upper))
    for i in free_variables(index, n)[1].tolist():
        lb[i], ub[i] = -OPEN, OPEN
    G = ca.vertcat(*Gs) if Gs else ca.SX(0, n)
    h = ca.vertcat(*hs) if hs else ca.SX(0, 1)
    return P, q, G, h, lb, ub, tuple(made)


class FreeFormExpr(NamedTuple):
    """:class:`~mmopt.control.qp.build.FreeForm` in CasADi expressions: the QP over the
    free variables, the held values ``b`` substituted, the rows without a free variable
    (structurally) set aside; ``kept`` which rows stay, ``slack_set_aside`` how far the
    others are from breaking (inf if none)."""

    P: Any
    q: Any
    G: Any
    h: Any
    lower: Any
    upper: Any
    kept: tuple[bool, ...]
    slack_set_aside: Any


def free_form_expr(qp: tuple, index: tuple[int, ...], b: Any) -> FreeFormExpr:
    """:func:`~mmopt.control.qp.build.free_form` of the QP ``(P, q, G, h, lb, ub)`` in
    CasADi expressions, holding the variables ``index`` at ``b``."""
    import casadi as ca

    P, q, G, h, lb, ub = qp
    free, fixed = (v.tolist() for v in free_variables(index, P.size1()))
    G_free = G[:, free]
    kept = tuple(
        any(not G_free[r, j].is_zero() for j in range(len(free))) for r in range(G.size1())
    )
    rows = [r for r, k in enumerate(kept) if k]
    aside = [r for r, k in enumerate(kept) if not k]
    slack = ca.mmin(h[aside] - G[aside, fixed] @ b) if aside else ca.SX(ca.inf)
    h_free = h - G[:, fixed] @ b
    return FreeFormExpr(
        P[free, free],
        q[free] + P[free, fixed] @ b,
        G_free[rows, :],
        h_free[rows],
        lb[free],
        ub[free],
        kept,
        slack,
    )


def _sx(value: Any) -> Any:
    """``value`` (a CasADi expression or numbers) as an SX expression."""
    import casadi as ca

    if isinstance(value, ca.SX):
        return value
    return ca.SX(ca.DM(np.asarray(value, dtype=np.float64)))
