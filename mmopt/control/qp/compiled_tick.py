"""The QP controller's tick compiled: kinematics and QP in one call, and the solve.

A tick's work is a chain of small steps: the arm's joints by the nearest IK branch, their
Jacobian, the QP of the tasks and limits, its free form, the solve, the check. Each is a
few numpy calls, and in a Python loop their overhead, not their arithmetic, is the tick's
time. :func:`tick_expressions` writes the chain up to the solve as one CasADi function per
structure (base or arm tick, and the obstacles): the IK and the wrist centre's Jacobian of
:class:`~mmopt.robot.puma560.Puma560` as expressions (``ik_wrist_nearest_expr``,
``wrist_centre_expr``), the QP assembled from the tasks' and limits' expressions
(:func:`~mmopt.control.qp.compiled.assemble`), the held variables substituted. Then, by
the controller's solver:

- ``"daqp"`` (:class:`CompiledTick`): DAQP (CasADi's own ``conic`` plugin) on the free
  form, inside the same function, and the largest amount by which the answer breaks a row
  or bound of the full QP. One call through the function's buffer returns the command,
  the joints and the check; mapped, it serves N cases at once.
- ``"osqp"`` (:class:`CompiledOSQPTick`): the function's output is OSQP's data in OSQP's
  own order (the dense patterns of :mod:`~mmopt.control.qp.osqp_solver`), handed to one
  warm ``osqp.OSQP`` per structure (set up once, updated in place), so the trace keeps
  OSQP's own iterations and solve time.

Either function (on DAQP, the chain before CasADi's DAQP) runs as machine code
(:func:`mmopt.native.native`: compiled once per machine, the same numbers to the bit), or
on CasADi's virtual machine where it cannot be compiled.

It is the controller's fast path, not a second controller: a tick whose answer breaks a
constraint by more than ``CHECK_TOL`` (or is not finite: a QP without a solution; on OSQP,
also an unpolished answer) is done again the ordinary way, by the controller's solver on
the built QP (OSQP's fallback tolerance) and the recovery QP if need be, so failures,
recoveries and their counts are the ordinary path's. The tests hold the two paths' runs
side by side.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from mmopt.control.qp.build import free_variables, held_variables
from mmopt.control.qp.compiled import (
    CompiledCache,
    SymbolicState,
    assemble,
    bind_outputs,
    compilable,
    fingerprint,
    free_form_expr,
)
from mmopt.control.qp.limits import Limit
from mmopt.control.qp.osqp_solver import OSQP_INFTY, Warm
from mmopt.control.qp.solve import CHECK_TOL
from mmopt.control.qp.state import N_VARS
from mmopt.control.qp.tasks import Task
from mmopt.geometry import FloatArray
from mmopt.native import bind, native
from mmopt.robot.puma560 import Puma560


class TickAnswer(NamedTuple):
    """One compiled tick's answer: the QP's optimum (the full x), the arm's joints
    estimated (6,) [rad] and whether the IK found them (else the previous ones), the
    wrist centre's Jacobian (3, 6) [m/rad], and the largest amount by which x breaks a
    row or bound of the tick's QP (NaN or inf: no solution)."""

    x: FloatArray
    q: FloatArray
    ik_ok: bool
    J_arm: FloatArray
    violation: float
    iterations: int = -1
    solve_time: float = math.nan


#: Outputs of the compiled tick, one after another: x, q, ik_ok, J_arm (row by row),
#: violation.
_SIZES = (N_VARS, 6, 1, 18, 1)

#: Compiled ticks by (tasks, limits, arm and yaw bound pickled; structure).
_COMPILED = CompiledCache(32)


def _inputs(
    dt: Any,
    hold: Any,
    r_dg: Any,
    dr_ds: Any,
    r_gb: Any,
    b_hat: Any,
    v_b: Any,
    q_ref: Any,
    offsets: Sequence[tuple[Any, Any]],
    v0: Any,
    path_speed: Any,
) -> list:
    """The compiled tick's inputs in the order of its symbols (:meth:`CompiledTick._compile`):
    ``hold`` only at base ticks, each obstacle's distance and away direction."""
    parts = [dt] if hold is None else [dt, hold]
    parts += [r_dg, dr_ds, r_gb, b_hat, v_b, q_ref]
    for dist, away in offsets:
        parts += [dist, away]
    return [*parts, v0, path_speed]


def _column(value: Any, n: int) -> FloatArray:
    """An input of N cases as columns: (N, k) as it is; one value for every case, or a
    value per case (N,), as an (N, 1) column."""
    a = np.asarray(value)
    return a if a.ndim == 2 else np.broadcast_to(a.reshape(-1, 1), (n, 1))


def _pack(arg: FloatArray, inputs: Sequence[Any]) -> None:
    """One case's inputs written into ``arg`` in :func:`_inputs`' order, each in its place
    (no array made: a tick's arithmetic is smaller than its arrays' making; a test holds
    this against :func:`_inputs`)."""
    dt, hold, r_dg, dr_ds, r_gb, b_hat, v_b, q_ref, offsets, v0, path_speed = inputs
    arg[0] = dt
    i = 1
    if hold is not None:
        arg[1] = hold
        i = 2
    arg[i : i + 3] = r_dg
    arg[i + 3 : i + 6] = dr_ds
    arg[i + 6 : i + 9] = r_gb
    arg[i + 9 : i + 11] = b_hat
    arg[i + 11 : i + 13] = v_b
    arg[i + 13 : i + 19] = q_ref
    i += 19
    for dist, away in offsets:
        arg[i] = dist
        arg[i + 1 : i + 3] = away
        i += 3
    arg[i] = v0
    arg[i + 1] = path_speed


class CompiledTick:
    """A QP controller's tick on DAQP, compiled per structure (module docstring).

    Args:
        tasks, limits: The controller's (:func:`~mmopt.control.qp.compiled.compilable`).
        puma: The arm (its IK and Jacobian). yaw_rate_max: ``[qp] yaw_rate_max`` [rad/s].
    """

    #: The solver the compiled function ends in (part of its cache key).
    solver = "daqp"
    #: Whether :meth:`batch` serves N cases at once.
    batched = True

    def __init__(
        self, tasks: Sequence[Task], limits: Sequence[Limit], puma: Puma560, yaw_rate_max: float
    ) -> None:
        if not compilable(tasks, limits):
            raise ValueError("CompiledTick: a task or limit gives no CasADi expression")
        self.tasks, self.limits, self.puma = list(tasks), list(limits), puma
        self.yaw_rate_max = float(yaw_rate_max)
        self._bound: dict[tuple, tuple] = {}  # per structure: (evaluate, arg, out, buffer)
        self._maps: dict[tuple, tuple] = {}  # the same, mapped, per (structure, cases)
        self._fingerprint = fingerprint(self.tasks, self.limits, puma._wrist, self.yaw_rate_max)
        self._ends = np.cumsum(_SIZES)[:-1].tolist()

    def __call__(
        self,
        dt: float,
        hold: float | None,
        r_dg: FloatArray,
        dr_ds: FloatArray,
        r_gb: FloatArray,
        b_hat: FloatArray,
        v_b: FloatArray,
        q_ref: FloatArray,
        offsets: Sequence[tuple[float, FloatArray]],
        v0: float,
        path_speed: float,
    ) -> TickAnswer:
        """The tick of the controller's state (the fields of
        :class:`~mmopt.control.qp.state.QPState`, with the joints' last estimate
        ``q_ref`` (6,) in place of ``q`` and ``J_arm``, which it works out)."""
        key = (hold is None, len(offsets))
        inputs = (dt, hold, r_dg, dr_ds, r_gb, b_hat, v_b, q_ref, offsets, v0, path_speed)
        return self._answer(key, self._evaluate(key, inputs))

    def _evaluate(self, key: tuple, inputs: Sequence[Any]) -> Any:
        """The structure ``key``'s function at ``inputs`` (:func:`_inputs`' arguments), bound
        the first time (:meth:`_bind`): its output arrays, rewritten by the next call."""
        bound = self._bound.get(key)
        if bound is None:
            bound = self._bound[key] = self._bind(key)
        evaluate, arg, out, _ = bound
        _pack(arg, inputs)
        evaluate()
        return out

    def _bind(self, key: tuple) -> tuple:
        """The structure ``key``'s function bound to its input and output arrays."""
        return bind(self._function(key))

    def _answer(self, key: tuple, out: FloatArray) -> TickAnswer:
        """The tick's answer from the function's output ``out`` (copied: it is rewritten)."""
        x, q, ok, J, worst = np.split(out.copy(), self._ends)
        return TickAnswer(x, q, bool(ok[0]), J.reshape(3, 6), float(worst[0]))

    def batch(
        self,
        dt: float,
        hold: float | None,
        r_dg: FloatArray,
        dr_ds: FloatArray,
        r_gb: FloatArray,
        b_hat: FloatArray,
        v_b: FloatArray,
        q_ref: FloatArray,
        offsets: Sequence[tuple[FloatArray, FloatArray]],
        v0: FloatArray | float,
        path_speed: FloatArray,
    ) -> TickAnswer:
        """:meth:`__call__` for N cases at once: (N, ...) arrays (``offsets`` per obstacle,
        distances (N,) and away directions (N, 2)); the compiled function mapped over the
        cases (``Function.map``), one call. Returns a :class:`TickAnswer` of (N, ...)
        arrays."""
        n = len(r_dg)
        key = (hold is None, len(offsets))
        bound = self._maps.get((key, n))
        if bound is None:
            if len(self._maps) >= _COMPILED.size:
                self._maps.pop(next(iter(self._maps)))
            bound = self._maps[key, n] = bind(self._function(key), n)
        evaluate, arg, out, _ = bound
        parts = _inputs(dt, hold, r_dg, dr_ds, r_gb, b_hat, v_b, q_ref, offsets, v0, path_speed)
        np.concatenate([_column(p, n) for p in parts], axis=1, out=arg)
        evaluate()
        x, q, ok, J, worst = np.split(out.copy(), self._ends, axis=1)
        return TickAnswer(x, q, ok[:, 0] > 0.5, J.reshape(n, 3, 6), worst[:, 0])

    def prepare(self, n_obstacles: int) -> None:
        """Compile (or take from the process's cache) and bind both structures of a
        problem with ``n_obstacles`` obstacles, as a solver is set up before its first
        solve: about 20 ms each, paid here rather than in a tick."""
        for key in ((True, 0), (False, n_obstacles)):
            if key not in self._bound:
                self._bound[key] = self._bind(key)

    def _function(self, key: tuple) -> Any:
        """The structure ``key``'s CasADi function (:meth:`_compiled`)."""
        return self._compiled(key)

    def _compiled(self, key: tuple) -> Any:
        """The structure ``key`` compiled, from the process's cache if it is there."""
        return _COMPILED.get(self._fingerprint, (self.solver, *key), lambda: self._compile(*key))

    def _compile(self, arm_tick: bool, n_obstacles: int) -> Any:
        import casadi as ca

        ex = tick_expressions(self, arm_tick, n_obstacles)
        arg = ca.MX.sym("tick", ex.data.nnz_in(0))
        data = native(ex.data)  # (machine code; DAQP stays CasADi's plugin)
        H_f, g_f, A_f, u_f, lo_f, up_f, x_held, G, h, lb, ub, q, ok, J, _ = data(arg)
        n, m = len(ex.free), ex.m
        qp = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}
        daqp = ca.conic("tick_daqp", "daqp", qp, {"error_on_fail": False})
        y = daqp(h=H_f, g=g_f, a=A_f, lba=-ca.inf * ca.DM.ones(m), uba=u_f, lbx=lo_f, ubx=up_f)["x"]
        x = x_held + ca.mtimes(_expansion(ex.free), y)
        worst = ca.mmax(ca.vertcat(ca.mtimes(G, x) - h, lb - x, x - ub))
        return ca.Function("tick", [arg], [ca.vertcat(x, q, ok, J, worst)])


class CompiledOSQPTick(CompiledTick):
    """A QP controller's tick on OSQP kept warm: the chain up to the solve compiled per
    structure (:func:`tick_expressions`), its output OSQP's data in OSQP's own order
    (``Px`` the free P's upper triangle and ``Ax`` the dense ``[A; I]``, column by column,
    ``q``, ``l``, ``u``: the patterns of :mod:`~mmopt.control.qp.osqp_solver`), then one
    ``osqp.OSQP`` per structure, set up on the first tick's data and updated in place after,
    warm-started from its last solution. The answer stands when OSQP solved and polished it,
    its primal residual (a bound on every row's violation) is within ``CHECK_TOL`` and no row
    set aside is broken; else its ``violation`` is inf and the controller does the tick the
    ordinary way (its fallback tolerance, the recovery QP).

    Args:
        tasks, limits, puma, yaw_rate_max: As :class:`CompiledTick`'s.
        settings: OSQP's settings (:class:`~mmopt.control.qp.osqp_solver.OSQPSolver`'s).
    """

    solver = "osqp"
    batched = False

    def __init__(
        self,
        tasks: Sequence[Task],
        limits: Sequence[Limit],
        puma: Puma560,
        yaw_rate_max: float,
        settings: dict[str, Any],
    ) -> None:
        super().__init__(tasks, limits, puma, yaw_rate_max)
        self.settings = dict(settings)
        self.warm: dict[tuple, WarmOSQP] = {}

    def _answer(self, key: tuple, out: tuple[FloatArray, ...]) -> TickAnswer:
        """The tick solved by the structure's warm OSQP, from the function's outputs (one
        array each, :func:`~mmopt.control.qp.compiled.bind_outputs`)."""
        warm = self.warm.get(key)
        if warm is None:
            warm = self.warm[key] = WarmOSQP(self._compiled(key), self.settings)
        return warm.solve(out)

    def _bind(self, key: tuple) -> tuple:
        return bind_outputs(self._function(key))

    def _function(self, key: tuple) -> Any:
        return self._compiled(key).fn

    def batch(self, *args: Any, **kwargs: Any) -> TickAnswer:
        raise NotImplementedError("the OSQP tick serves one case at a time (batched: False)")

    def _compile(self, arm_tick: bool, n_obstacles: int) -> Any:
        import casadi as ca

        ex = tick_expressions(self, arm_tick, n_obstacles)
        arg = ca.SX.sym("tick", ex.data.nnz_in(0))
        H, g, A, u, lower, upper, x_held, _, _, _, _, q, ok, J, aside = ex.data(arg)
        n, m = len(ex.free), ex.m
        Px = [H[i, j] for j in range(n) for i in range(j + 1)]  # upper triangle, CSC order
        Ax = ca.densify(ca.reshape(ca.vertcat(A, ca.DM.eye(n)), -1, 1))  # [A; I], by column
        low = ca.fmax(ca.vertcat(-ca.inf * ca.DM.ones(m), lower), -OSQP_INFTY)
        up = ca.fmin(ca.vertcat(u, upper), OSQP_INFTY)  # (clipped, as OSQP.update clips)
        outs = [ca.vertcat(*Px), g, Ax, low, up, x_held, q, ok, J, aside]
        fn = ca.Function("tick_osqp_data", [arg], [ca.densify(v) for v in outs])
        return _OSQPData(native(fn), ex.free, m)


class _OSQPData(NamedTuple):
    """The OSQP tick's compiled function of one structure, its free variables and rows."""

    fn: Any
    free: list[int]
    m: int


class WarmOSQP(Warm):
    """One structure's ``osqp.OSQP`` for the OSQP tick (:class:`Warm`): set up on the first
    tick's data, updated in place after (warm-started from the last solution by OSQP's
    settings), through the object ``osqp.OSQP`` wraps where it can: without the wrapper's
    own work per call (a cache for derivatives; a namespace of every info field; clipping
    ``l`` and ``u`` to ``OSQP_INFTY``, which the compiled function has done), about half of
    a tick's update and solve here (``mmopt bench --only qp``).
    """

    clips = False  # (the compiled function clips l and u)

    def __init__(self, data: _OSQPData, settings: dict[str, Any]) -> None:
        self.n, self.m = len(data.free), data.m
        self.free = np.array(data.free, dtype=np.intp)
        self.settings = settings
        self.unpolished = not settings["polishing"]  # (then an unpolished answer stands)

    def solve(self, parts: Sequence[FloatArray]) -> TickAnswer:
        """The tick of the compiled function's outputs ``parts``: OSQP's ``Px, q, Ax, l,
        u``, then x with the held values, the joints, whether the IK found them, the
        Jacobian row by row and the slack of the rows set aside (copied where kept)."""
        Px, q, Ax, low, up, x_held, joints, ok, J, aside = parts
        data = (Px, q, Ax, low, up)
        if self.solver is None:
            self.set_up(self.n, self.m, data, self.settings)
        self.update(data)
        info, y, _ = self.solved()
        worst = math.inf
        x = x_held.copy()
        if (
            info.status_val == 1
            and (self.unpolished or info.status_polish == 1)
            and aside.item() >= -CHECK_TOL
        ):
            worst = info.prim_res  # a bound on every row's violation (osqp_solver)
            worst = worst if math.isfinite(worst) else math.inf
            x[self.free] = y  # x: the held values, zeros where free
        J_arm = J.reshape(3, 6).copy()
        return TickAnswer(
            x, joints.copy(), ok.item() > 0.5, J_arm, worst, info.iter, info.solve_time
        )


class TickExpressions(NamedTuple):
    """A compiled tick's chain up to the solve, for one structure: ``data``, a CasADi
    function of the packed inputs (:func:`_inputs`) to the free form ``(H, g, A, u, lower,
    upper)`` (rows ``A y <= u``), x with the held values (zeros where free), the full QP's
    ``G, h, lb, ub``, the joints, whether the IK found them (1 or 0), the Jacobian (row by
    row) and the slack of the rows the free form sets aside; ``free`` the free variables,
    ``m`` the free form's rows."""

    data: Any
    free: list[int]
    m: int


def tick_expressions(tick: CompiledTick, arm_tick: bool, n_obstacles: int) -> TickExpressions:
    """The kinematics and QP of ``tick``'s tasks and limits in CasADi expressions of the
    packed inputs (:func:`_inputs`): the chain every compiled tick shares, whatever solves
    it."""
    import casadi as ca

    parts: list = []

    def sym(name: str, n: int):
        parts.append(ca.SX.sym(name, n))
        return parts[-1]

    dt = sym("dt", 1)
    hold = None if arm_tick else sym("hold", 1)
    r_dg, dr_ds, r_gb = sym("r_dg", 3), sym("dr_ds", 3), sym("r_gb", 3)
    b_hat, v_b, q_ref = sym("b_hat", 2), sym("v_b", 2), sym("q_ref", 6)
    offsets = tuple((sym(f"dist{k}", 1), sym(f"away{k}", 2)) for k in range(n_obstacles))
    v0, path_speed = sym("v0", 1), sym("path_speed", 1)
    # the controller's kinematics (QPController._joints and _state)
    puma = tick.puma
    wrist = ca.vertcat(r_gb[0], r_gb[1], r_gb[2] + float(puma.d[0]))
    q123, ok = puma.ik_wrist_nearest_expr(wrist, q_ref)
    q = ca.vertcat(q123, q_ref[3:])
    joints = ca.SX.sym("q", 6)
    jacobian = ca.jacobian(puma.wrist_centre_expr(joints), joints)
    J = ca.Function("wrist_jacobian", [joints], [jacobian])(q)
    e = r_dg - r_gb - ca.vertcat(b_hat, 0.0)
    state = SymbolicState(dt, hold, r_dg, dr_ds, r_gb, e, q, J, b_hat, v_b, offsets, v0, path_speed)
    held = held_variables(state, tick.yaw_rate_max)  # type: ignore[arg-type]
    index = tuple(held)
    P, c, G, h, lb, ub, _ = assemble(tick.tasks, tick.limits, state, index)
    free = free_variables(index)[0].tolist()
    b = ca.vertcat(*(ca.SX(held[i]) for i in index))
    x_held = ca.SX.zeros(N_VARS)
    for i, k in enumerate(index):
        x_held[k] = b[i]
    form = free_form_expr((P, c, G, h, lb, ub), index, b)
    outputs = [*form[:6], x_held, G, h, lb, ub, q, ok, ca.reshape(J.T, -1, 1)]
    outputs = [ca.densify(v) for v in outputs] + [form.slack_set_aside]
    data = ca.Function("tick_data", [ca.vertcat(*parts)], outputs)
    return TickExpressions(data, free, form.G.size1())


def _expansion(free: list[int]) -> Any:
    """The (N_VARS, n) matrix that puts a free solution's entries in their places of x."""
    import casadi as ca

    E = ca.DM.zeros(N_VARS, len(free))
    for j, i in enumerate(free):
        E[i, j] = 1.0
    return E
