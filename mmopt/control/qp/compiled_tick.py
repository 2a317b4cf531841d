"""The QP controller's tick compiled: kinematics and QP in one call, and the solve.

A tick's work is a chain of small steps: the arm's joints by the nearest IK branch, their
Jacobian, the QP of the tasks and limits, its free form, the solve, the check. Each is a
few numpy calls, and in a Python loop their overhead, not their arithmetic, is the tick's
time. :func:`tick_expressions` writes the chain up to the solve as one CasADi function per
structure (base or arm tick, and the obstacles): the arm's joints and Jacobian as
expressions (:class:`TickArm`: the Puma's nearest IK branch and wrist-centre Jacobian,
:class:`PumaTickArm`; a URDF arm's damped least-squares steps and frame Jacobian,
:class:`UrdfTickArm`), turned by a differential base's heading, the QP assembled from the
tasks' and limits' expressions (:func:`~mmopt.control.qp.compiled.assemble`), the held
variables substituted. Then, by the controller's solver:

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
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from mmopt.control.qp.build import WRIST, free_variables, held_variables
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
from mmopt.control.qp.state import Layout
from mmopt.control.qp.tasks import Task
from mmopt.geometry import FloatArray
from mmopt.native import Bindings, bind, native
from mmopt.robot.arm import Q_NOMINAL
from mmopt.robot.puma560 import Puma560
from mmopt.robot.urdf import STEPS_PER_TICK, UrdfArmModel


class TickArm(ABC):
    """The arm's part of a compiled tick: the controller's estimate of its joints from the
    measured gripper and the gripper's Jacobian, as CasADi expressions (what
    ``QPController._joints`` and ``_jacobian`` compute).

    Attributes:
        joints: The arm's joints. joints_held: Those the QP holds (indices among them).
        nominal: Where the estimate starts (joints,) [rad or m].
        key: What the expressions depend on, pickled into the compiled functions' key.
    """

    joints: int
    joints_held: tuple[int, ...]
    nominal: FloatArray
    key: Any

    @abstractmethod
    def expressions(self, r_gb: Any, q_ref: Any) -> tuple[Any, Any, Any]:
        """The joints' estimate (joints,), whether it was found (1 or 0) and the
        gripper's Jacobian (3, joints), from the gripper ``r_gb`` (3,) measured in the
        base's frame and the last estimate ``q_ref`` (joints,)."""


class PumaTickArm(TickArm):
    """The Puma 560's: the IK branch of the measured wrist centre nearest the last
    estimate (``ik_wrist_nearest_expr``; the wrist joints kept, and held in the QP) and
    the wrist centre's Jacobian."""

    joints, joints_held = 6, WRIST
    nominal = Q_NOMINAL

    def __init__(self, puma: Puma560) -> None:
        self.puma, self.key = puma, ("puma", puma._wrist)

    def expressions(self, r_gb: Any, q_ref: Any) -> tuple[Any, Any, Any]:
        import casadi as ca

        puma = self.puma
        wrist = ca.vertcat(r_gb[0], r_gb[1], r_gb[2] + float(puma.d[0]))
        q123, ok = puma.ik_wrist_nearest_expr(wrist, q_ref)
        q = ca.vertcat(q123, q_ref[3:])
        joints = ca.SX.sym("q", 6)
        jacobian = ca.jacobian(puma.wrist_centre_expr(joints), joints)
        return q, ok, ca.Function("wrist_jacobian", [joints], [jacobian])(q)


class UrdfTickArm(TickArm):
    """A URDF arm's: :data:`~mmopt.robot.urdf.STEPS_PER_TICK` damped least-squares steps
    from the last estimate towards the measured gripper
    (:meth:`~mmopt.robot.urdf.UrdfArmModel.ik_step_expr`), every joint free, and the
    frame Jacobian there."""

    joints_held = ()

    def __init__(self, arm: UrdfArmModel, key: Any) -> None:
        self.arm, self.key = arm, ("urdf", key)
        self.joints, self.nominal = arm.dof, arm.q_nominal

    def expressions(self, r_gb: Any, q_ref: Any) -> tuple[Any, Any, Any]:
        q = q_ref
        for _ in range(STEPS_PER_TICK):
            q = self.arm.ik_step_expr(q, r_gb)
        return q, 1.0, self.arm.kinematics_expr(q)[1]


class TickAnswer(NamedTuple):
    """One compiled tick's answer: the QP's optimum (the full x), the arm's joints
    estimated (n,) and whether they were found (else the previous ones), the gripper's
    Jacobian (3, n) in the world's axes, and the largest amount by which x breaks a row or
    bound of the tick's QP (NaN or inf: no solution)."""

    x: FloatArray
    q: FloatArray
    ik_ok: bool | np.ndarray  # (a batch's: (N,) each)
    J_arm: FloatArray
    violation: float | FloatArray
    iterations: int = -1
    solve_time: float = math.nan


#: The escape direction of a base tick without one.
_NO_ESCAPE = np.zeros(2)
_NO_ESCAPE.flags.writeable = False


def _sizes(joints: int) -> tuple[int, ...]:
    """The sizes of the compiled tick's outputs, one after another: x, q, ik_ok, J_arm
    (row by row), violation."""
    return (Layout(joints).n, joints, 1, 3 * joints, 1)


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
    theta: Any,
    offsets: Sequence[tuple[Any, Any]],
    v0: Any,
    path_speed: Any,
    escape: Any = None,
) -> list:
    """The compiled tick's inputs in the order of its symbols (:meth:`CompiledTick._compile`):
    ``hold`` only at base ticks, ``theta`` only on a differential base, each obstacle's
    distance and away direction, and at base ticks the ``escape`` direction."""
    parts = [dt] if hold is None else [dt, hold]
    parts += [r_dg, dr_ds, r_gb, b_hat, v_b, q_ref]
    if theta is not None:
        parts.append(theta)
    for dist, away in offsets:
        parts += [dist, away]
    parts += [v0, path_speed]
    return parts if escape is None else [*parts, escape]


def _column(value: Any, n: int) -> FloatArray:
    """An input of N cases as columns: (N, k) as it is; one value for every case, or a
    value per case (N,), as an (N, 1) column."""
    a = np.asarray(value)
    return a if a.ndim == 2 else np.broadcast_to(a.reshape(-1, 1), (n, 1))


def _pack(arg: FloatArray, inputs: Sequence[Any]) -> None:
    """One case's inputs written into ``arg`` in :func:`_inputs`' order, each in its place
    (no array made: a tick's arithmetic is smaller than its arrays' making; a test holds
    this against :func:`_inputs`)."""
    dt, hold, r_dg, dr_ds, r_gb, b_hat, v_b, q_ref, theta, offsets, v0, path_speed, escape = inputs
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
    n = len(q_ref)
    arg[i + 13 : i + 13 + n] = q_ref
    i += 13 + n
    if theta is not None:
        arg[i] = theta
        i += 1
    for dist, away in offsets:
        arg[i] = dist
        arg[i + 1 : i + 3] = away
        i += 3
    arg[i] = v0
    arg[i + 1] = path_speed
    if escape is not None:
        arg[i + 2 : i + 4] = escape


class CompiledTick:
    """A QP controller's tick on DAQP, compiled per structure (module docstring).

    Args:
        tasks, limits: The controller's (:func:`~mmopt.control.qp.compiled.compilable`).
        arm: The arm's joints and Jacobian (:class:`TickArm`).
        yaw_rate_max: ``[qp] yaw_rate_max`` [rad/s].
        lead: A differential base's driven point from its axle (l_x, l_y) [m]; None on a
            holonomic base.
    """

    #: The solver the compiled function ends in (part of its cache key).
    solver = "daqp"
    #: Whether :meth:`batch` serves N cases at once.
    batched = True

    def __init__(
        self,
        tasks: Sequence[Task],
        limits: Sequence[Limit],
        arm: TickArm,
        yaw_rate_max: float,
        lead: tuple[float, float] | None = None,
    ) -> None:
        if not compilable(tasks, limits):
            raise ValueError("CompiledTick: a task or limit gives no CasADi expression")
        self.tasks, self.limits, self.arm = list(tasks), list(limits), arm
        self.yaw_rate_max, self.lead = float(yaw_rate_max), lead
        self._bound: dict[tuple, tuple] = {}  # per structure: (evaluate, arg, out, buffer)
        self._maps = Bindings(_COMPILED.size)  # the same, mapped, per (structure, cases)
        self._fingerprint = fingerprint(
            self.tasks, self.limits, arm.key, self.yaw_rate_max, self.lead
        )
        self._ends = np.cumsum(_sizes(arm.joints))[:-1].tolist()
        self._slices = tuple(map(slice, [0, *self._ends], [*self._ends, None]))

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
        theta: float | None,
        offsets: Sequence[tuple[float | FloatArray, FloatArray]],
        v0: float,
        path_speed: float,
        escape: FloatArray | None = None,
    ) -> TickAnswer:
        """The tick of the controller's state (the fields of
        :class:`~mmopt.control.qp.state.QPState`, with the joints' last estimate
        ``q_ref`` (n,) in place of ``q`` and ``J_arm``, which it works out, and on a
        differential base its heading ``theta`` [rad] in place of ``base_map``; at a base
        tick the ``escape`` direction, zeros if None)."""
        key = (hold is None, len(offsets))
        if hold is not None and escape is None:
            escape = _NO_ESCAPE
        inputs = (
            dt,
            hold,
            r_dg,
            dr_ds,
            r_gb,
            b_hat,
            v_b,
            q_ref,
            theta,
            offsets,
            v0,
            path_speed,
            escape,
        )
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

    def _answer(self, key: tuple, out: Any) -> TickAnswer:
        """The tick's answer from the function's output ``out`` (one array; copied: it is
        rewritten)."""
        x, q, ok, J, worst = self._slices
        out = out.copy()
        return TickAnswer(
            out[x], out[q], bool(out[ok][0]), out[J].reshape(3, -1), float(out[worst][0])
        )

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
        theta: FloatArray | None,
        offsets: Sequence[tuple[FloatArray, FloatArray]],
        v0: FloatArray | float,
        path_speed: FloatArray,
        escape: FloatArray | None = None,
    ) -> TickAnswer:
        """:meth:`__call__` for N cases at once: (N, ...) arrays (``offsets`` per obstacle,
        distances (N,) and away directions (N, 2)); the compiled function mapped over the
        cases (``Function.map``), one call. Returns a :class:`TickAnswer` of (N, ...)
        arrays."""
        n = len(r_dg)
        key = (hold is None, len(offsets))
        if hold is not None and escape is None:
            escape = np.zeros((n, 2))
        evaluate, arg, out, _ = self._maps.get(key, lambda: self._function(key), n)
        parts = _inputs(
            dt, hold, r_dg, dr_ds, r_gb, b_hat, v_b, q_ref, theta, offsets, v0, path_speed, escape
        )
        np.concatenate([_column(p, n) for p in parts], axis=1, out=arg)
        evaluate()
        x, q, ok, J, worst = np.split(out.copy(), self._ends, axis=1)
        return TickAnswer(x, q, ok[:, 0] > 0.5, J.reshape(n, 3, -1), worst[:, 0])

    def prepare(self, n_obstacles: int) -> None:
        """Compile (or take from the process's cache) and bind both structures of a
        problem with ``n_obstacles`` obstacles, as a solver is set up before its first
        solve: paid here rather than in a tick."""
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
        x = x_held + ca.mtimes(_expansion(ex.free, Layout(self.arm.joints).n), y)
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
        tasks, limits, arm, yaw_rate_max, lead: As :class:`CompiledTick`'s.
        settings: OSQP's settings (:class:`~mmopt.control.qp.osqp_solver.OSQPSolver`'s).
    """

    solver = "osqp"
    batched = False

    def __init__(
        self,
        tasks: Sequence[Task],
        limits: Sequence[Limit],
        arm: TickArm,
        yaw_rate_max: float,
        settings: dict[str, Any],
        lead: tuple[float, float] | None = None,
    ) -> None:
        super().__init__(tasks, limits, arm, yaw_rate_max, lead)
        self.settings = dict(settings)
        self.warm: dict[tuple, WarmOSQP] = {}

    def _answer(self, key: tuple, out: Any) -> TickAnswer:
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
        J_arm = J.reshape(3, -1).copy()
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
    arm = tick.arm
    b_hat, v_b, q_ref = sym("b_hat", 2), sym("v_b", 2), sym("q_ref", arm.joints)
    theta = None if tick.lead is None else sym("theta", 1)
    offsets = tuple((sym(f"dist{k}", 1), sym(f"away{k}", 2)) for k in range(n_obstacles))
    v0, path_speed = sym("v0", 1), sym("path_speed", 1)
    escape = None if arm_tick else sym("escape", 2)
    # the controller's kinematics (QPController._joints, _jacobian, _base_map)
    base_map = None
    if theta is None or tick.lead is None:
        q, ok, J = arm.expressions(r_gb, q_ref)
    else:
        c, s = ca.cos(theta), ca.sin(theta)
        turn = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
        q, ok, J = arm.expressions(turn.T @ r_gb, q_ref)
        J = turn @ J
        lx, ly = tick.lead
        base_map = turn[:2, :2] @ ca.DM([[1.0, 0.0, -ly], [0.0, 1.0, lx]])
    e = r_dg - r_gb - ca.vertcat(b_hat, 0.0)
    state = SymbolicState(
        dt, hold, r_dg, dr_ds, r_gb, e, q, J, b_hat, v_b, offsets, v0, path_speed, base_map, escape
    )
    held = held_variables(
        state,  # type: ignore[arg-type]
        tick.yaw_rate_max,
        arm.joints_held,
        differential=theta is not None,
    )
    index = tuple(held)
    P, c, G, h, lb, ub, _ = assemble(tick.tasks, tick.limits, state, index)
    n_vars = Layout(arm.joints).n
    free = free_variables(index, n_vars)[0].tolist()
    b = ca.vertcat(*(ca.SX(held[i]) for i in index))
    x_held = ca.SX.zeros(n_vars)
    for i, k in enumerate(index):
        x_held[k] = b[i]
    form = free_form_expr((P, c, G, h, lb, ub), index, b)
    outputs = [*form[:6], x_held, G, h, lb, ub, q, ca.SX(ok), ca.reshape(J.T, -1, 1)]
    outputs = [ca.densify(v) for v in outputs] + [form.slack_set_aside]
    data = ca.Function("tick_data", [ca.vertcat(*parts)], outputs)
    return TickExpressions(data, free, form.G.size1())


def _expansion(free: list[int], n_vars: int) -> Any:
    """The (n_vars, n) matrix that puts a free solution's entries in their places of x."""
    import casadi as ca

    E = ca.DM.zeros(n_vars, len(free))
    for j, i in enumerate(free):
        E[i, j] = 1.0
    return E
