"""The QP controller's whole tick compiled, with DAQP: kinematics, QP and solve in one call.

With ``[qp] solver = "daqp"`` a tick's work is a chain of small steps: the arm's joints by
the nearest IK branch, their Jacobian, the QP of the tasks and limits, its free form, the
solve, the check. Each is a few numpy calls, and in a Python loop their overhead, not
their arithmetic, is the tick's time. :class:`CompiledTick` writes the chain as one CasADi
function per structure (base or arm tick, and the obstacles): the IK and the wrist
centre's Jacobian of :class:`~mmopt.robot.puma560.Puma560` as expressions
(``ik_wrist_nearest_expr``, ``wrist_centre_expr``), the QP assembled from the tasks' and
limits' expressions (:func:`~mmopt.control.qp.compiled.assemble`), the held variables
substituted, DAQP (CasADi's own ``conic`` plugin) on the free form, and the largest
amount by which the answer breaks a row or bound of the full QP. One call through the
function's buffer returns the command, the joints and the check.

It is the controller's fast path, not a second controller: a tick whose answer breaks a
constraint by more than ``CHECK_TOL`` (or is not finite: a QP without a solution) is done
again the ordinary way, by :class:`~mmopt.control.qp.daqp_solver.DAQPSolver` on the built
QP and the recovery QP if need be, so failures, recoveries and their counts are the
ordinary path's. The tests hold the two paths' runs side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from mmopt.control.qp.build import free_variables, held_variables
from mmopt.control.qp.compiled import (
    CompiledCache,
    SymbolicState,
    assemble,
    bind,
    compilable,
    fingerprint,
    free_form_expr,
)
from mmopt.control.qp.limits import Limit
from mmopt.control.qp.state import N_VARS
from mmopt.control.qp.tasks import Task
from mmopt.geometry import FloatArray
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


class CompiledTick:
    """A QP controller's tick on DAQP, compiled per structure (module docstring).

    Args:
        tasks, limits: The controller's (:func:`~mmopt.control.qp.compiled.compilable`).
        puma: The arm (its IK and Jacobian). yaw_rate_max: ``[qp] yaw_rate_max`` [rad/s].
    """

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
        bound = self._bound.get(key)
        if bound is None:
            bound = self._bound[key] = bind(self._function(key))
        evaluate, arg, out, _ = bound
        parts = _inputs(dt, hold, r_dg, dr_ds, r_gb, b_hat, v_b, q_ref, offsets, v0, path_speed)
        # (a wall's or polygon's distance is a 0-d array, a point's a float)
        np.concatenate(
            [(p,) if isinstance(p, int | float) or p.ndim == 0 else p for p in parts], out=arg
        )
        evaluate()
        x, q, ok, J, worst = np.split(out.copy(), self._ends)  # the buffer is rewritten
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
                self._bound[key] = bind(self._function(key))

    def _function(self, key: tuple) -> Any:
        """The structure ``key`` compiled, from the process's cache if it is there."""
        return _COMPILED.get(self._fingerprint, key, lambda: self._compile(*key))

    def _compile(self, arm_tick: bool, n_obstacles: int) -> Any:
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
        wrist = ca.vertcat(r_gb[0], r_gb[1], r_gb[2] + float(self.puma.d[0]))
        q123, ok = self.puma.ik_wrist_nearest_expr(wrist, q_ref)
        q = ca.vertcat(q123, q_ref[3:])
        joints = ca.SX.sym("q", 6)
        jacobian = ca.jacobian(self.puma.wrist_centre_expr(joints), joints)
        J = ca.Function("wrist_jacobian", [joints], [jacobian])(q)
        e = r_dg - r_gb - ca.vertcat(b_hat, 0.0)
        state = SymbolicState(
            dt, hold, r_dg, dr_ds, r_gb, e, q, J, b_hat, v_b, offsets, v0, path_speed
        )
        held = held_variables(state, self.yaw_rate_max)  # type: ignore[arg-type]
        index = tuple(held)
        P, c, G, h, lb, ub, _ = assemble(self.tasks, self.limits, state, index)
        free = free_variables(index)[0].tolist()
        b = ca.vertcat(*(ca.SX(held[i]) for i in index))
        x_held = ca.SX.zeros(N_VARS)
        for i, k in enumerate(index):
            x_held[k] = b[i]
        form = free_form_expr((P, c, G, h, lb, ub), index, b)
        x_in = ca.vertcat(*parts)
        data = ca.Function(
            "tick_data",
            [x_in],
            [ca.densify(v) for v in (*form[:6], x_held, G, h, lb, ub)]
            + [q, ok, ca.densify(ca.reshape(J.T, -1, 1))],
        )
        n, m = len(free), form.G.size1()
        qp = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}
        daqp = ca.conic("tick_daqp", "daqp", qp, {"error_on_fail": False})
        arg = ca.MX.sym("tick", x_in.numel())
        H_f, g_f, A_f, u_f, lo_f, up_f, x_held, G, h, lb, ub, q, ok, J = data(arg)
        y = daqp(h=H_f, g=g_f, a=A_f, lba=-ca.inf * ca.DM.ones(m), uba=u_f, lbx=lo_f, ubx=up_f)["x"]
        E = ca.DM.zeros(N_VARS, n)
        for j, i in enumerate(free):
            E[i, j] = 1.0
        x = x_held + ca.mtimes(E, y)
        worst = ca.mmax(ca.vertcat(ca.mtimes(G, x) - h, lb - x, x - ub))
        return ca.Function("tick", [arg], [ca.vertcat(x, q, ok, J, worst)])
