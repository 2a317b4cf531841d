"""The model-predictive controller: the horizon's QP (:mod:`.horizon`) solved at every
base and arm tick, its first stage executed.

At each tick the controller

1. estimates the arm's joints from the measured gripper and takes the gripper's Jacobian
   there (the QP controller's :class:`~mmopt.control.qp.compiled_tick.TickArm`, compiled);
2. estimates the base now: the last odometry sample moved on by its own model of the
   base (:class:`BaseModel`: the first-order lag ``[mpc] base_lag`` driven by the commands
   it sent), since odometry arrives at its own rate and the base moves between samples;
3. linearises the path, the bands and the obstacles about the last plan, moved on to now;
4. solves the horizon's QP (OSQP kept warm, or a qpsolvers backend) and executes its
   first stage: the gripper command ``p_1 = r_gb + dt J qd_0`` and the path's rate
   ``sigma_0``; at a base tick, the first free base command ``c_1``, held for the period.

A failed solve falls back as the QP controller's does (the base held at zero, the
reference stopped, the arm still) and is counted (the trace's ``qp_failures``).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from mmopt import laws
from mmopt.control.base import ArmCommand, BaseCommand, Controller
from mmopt.control.mpc.horizon import (
    TRUST,
    Constants,
    HorizonQP,
    Parameters,
    Shape,
    build,
    command_index,
    pack,
    parameter_sizes,
    stage_index,
)
from mmopt.control.qp.compiled import bind_outputs
from mmopt.control.qp.compiled_tick import PumaTickArm, TickArm, UrdfTickArm
from mmopt.control.qp.osqp_solver import OSQP_INFTY
from mmopt.geometry import FloatArray, turn_left, yaw_matrix
from mmopt.native import native
from mmopt.params import MPCSettings
from mmopt.problem import Problem
from mmopt.robot.puma560 import Q_MAX, Q_MIN

#: The most a solution may break a row or bound of the horizon's QP by [m, m/s] (DAQP's
#: own accuracy is about 1e-6; every row holds a margin of millimetres).
CHECK_TOL = 1e-5


class BaseModel:
    """The controller's model of a holonomic base: its velocity follows the commands it
    was sent by a first-order lag ``tau`` [s] (0: at once), from rest at t = 0; the
    position it gives is relative (a displacement from any time to another is exact
    for the model)."""

    def __init__(self, tau: float) -> None:
        self.tau = tau
        self._segments: list[tuple[float, FloatArray, FloatArray, FloatArray]] = [
            (0.0, np.zeros(2), np.zeros(2), np.zeros(2))
        ]

    def state(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The model's position and velocity at time ``t`` [s], from the last command sent
        at or before ``t`` (the earliest kept, for a time before it)."""
        t0, x0, v0, c = next(
            (seg for seg in reversed(self._segments) if seg[0] <= t + 1e-12), self._segments[0]
        )
        d = t - t0
        if self.tau <= 0.0:
            return x0 + c * d, c.copy()
        a = math.exp(-d / self.tau)
        return x0 + c * d + (v0 - c) * self.tau * (1.0 - a), c + (v0 - c) * a

    def command(self, t: float, c: FloatArray) -> None:
        """The command ``c`` (2,) [m/s] sent at ``t`` [s], held until the next."""
        x, v = self.state(t)
        self._segments = [*self._segments[-3:], (t, x, v, np.array(c[:2], dtype=np.float64))]


class MPCController(Controller):
    """The model-predictive controller (module docstring), on a holonomic base or a
    differential one (its wheels' speeds and the arm's turning with it in the horizon,
    linearised about the last plan's headings).

    Args:
        problem: The problem; ``[mpc]`` its settings unless ``settings`` is given.
    """

    def __init__(self, problem: Problem, settings: MPCSettings | None = None) -> None:
        self.problem = p = problem
        self.settings = st = problem.mpc if settings is None else settings
        robot = p.robot
        self.differential = robot.base == "differential"
        self.lead = robot.lead_xy() if self.differential else None
        self._theta = float(p.heading_start)  # the heading, as the loop tells it [rad]
        if robot.arm == "urdf":
            u = robot.urdf_arm()
            self.arm: TickArm = UrdfTickArm(u, robot)
            qd_max, qdd_max, q_min, q_max = u.qd_max, u.qdd_max, u.q_min, u.q_max
        else:
            puma = robot.puma()
            self.arm = PumaTickArm(puma)
            qd_max, qdd_max = puma.qd_max, puma.qdd_max
            q_min, q_max = np.asarray(Q_MIN), np.asarray(Q_MAX)
        self.free = [i for i in range(self.arm.joints) if i not in self.arm.joints_held]
        arm_hz, base_hz, self._odometry_hz = p.rates.hz()
        self.dt = 1.0 / arm_hz
        self.base_period = 1.0 / base_hz
        h = (self.dt, *([st.step] * (st.stages - 1)))
        self.tau = np.cumsum((0.0, *h))  # the stages' ends from now [s]
        periods = math.ceil(self.tau[-1] / self.base_period) + 1
        self.shape = Shape(st.stages, len(self.free), len(p.obstacles), periods)
        free = self.free
        self.constants = Constants(
            h=h,
            tau=st.base_lag,
            w_track=st.w_track,
            w_progress=st.w_progress,
            w_arm=st.w_arm,
            w_base=st.w_base,
            r_max=p.bands.r_max - st.margin,
            r_min=p.bands.r_min + st.margin,
            r_l=p.field.r_l + st.margin,
            margin=st.margin,
            v_max=p.gains.v_max,
            sides=p.qp.sides,
            qd_max=tuple(float(np.asarray(qd_max)[i]) for i in free),
            qdd_max=tuple(float(np.asarray(qdd_max)[i]) for i in free),
            base_accel=st.base_accel,
            base_period=self.base_period,
            q_min=tuple(float(np.asarray(q_min)[i]) for i in free),
            q_max=tuple(float(np.asarray(q_max)[i]) for i in free),
            s_end=p.path.s_end,
            lead=self.lead,
            speed_max=math.inf if robot.base_speed_max is None else robot.base_speed_max,
            turn_max=min(
                st.turn_rate_max, math.inf if robot.turn_rate_max is None else robot.turn_rate_max
            ),
        )
        self.horizon: HorizonQP = _horizon(self.shape, self.constants)
        self._data = bind_outputs(self.horizon.data)
        self._daqp = bind_outputs(self.horizon.solve)
        self._plan_fn = bind_outputs(self.horizon.plan)
        self._arm = bind_outputs(_arm_function(self.arm))
        self._params = np.empty(sum(parameter_sizes(self.shape)))
        rows, cols = np.triu_indices(self.shape.n)
        order = np.lexsort((rows, cols))  # P's upper triangle, column by column (OSQP's)
        self._triu = (rows[order], cols[order])
        self.q = np.array(self.arm.nominal, dtype=np.float64)
        self.model = BaseModel(st.base_lag)
        self._arm_ticks = 0
        self._base_ticks = 0
        # the last plan: its stages' end times, s, p (H, 3), b (H, 2), theta (H,)
        self._plan: tuple[FloatArray, ...] | None = None
        self._solver: Any = None
        self._x: FloatArray | None = None
        self._qd_last = np.zeros(len(self.free))  # the joint speeds last executed
        self._y: FloatArray | None = None
        self.solves = 0
        self.failures = 0
        self.iterations = 0
        self.tick_times: list[float] = []  # each tick's [s]
        self.last_failure = ""

    def headings(self, theta: FloatArray) -> None:
        self._theta = float(np.asarray(theta).ravel()[0])

    # ------------------------------------------------------------------ the two ticks
    def base_command(self, s: float, r_b_hat: FloatArray, r_gb: FloatArray) -> BaseCommand:
        t = self._base_ticks * self.base_period
        self._base_ticks += 1
        x = self._tick(t, s, r_b_hat, r_gb, np.zeros(2), 0.0)
        c = np.zeros(3)
        if x is not None:
            c[:2] = x[command_index(self.shape, 1)]
        self.model.command(t, c)
        nan = np.full(3, np.nan)
        return BaseCommand(c, nan, nan, False)

    def arm_command(
        self, s: float, r_b_hat: FloatArray, r_gb: FloatArray, v_b: FloatArray, dt: float
    ) -> ArmCommand:
        t = self._arm_ticks * self.dt
        self._arm_ticks += 1
        next_base = self._base_ticks * self.base_period
        x = self._tick(t, s, r_b_hat, r_gb, np.asarray(v_b[:2]), max(next_base - t, 0.0))
        r_dg = self.problem.path.position(s)
        r_dgb = r_dg.copy()
        r_dgb[:2] -= r_b_hat[:2]
        coordination = laws.coordination_factor_one(tuple(r_dgb.tolist()), self.problem.bands)
        if x is None or self._plan is None:
            self._qd_last = np.zeros(len(self.free))
            return ArmCommand(0.0, s, coordination, np.array(r_gb[:3], dtype=np.float64))
        first = stage_index(self.shape, 0)
        self._qd_last = x[first.qd].copy()
        sigma = float(x[first.sigma])
        s_next = min(s + sigma * dt, self.problem.path.s_end)
        target = self._plan[2][0].copy()
        if self.lead is not None:  # the loop turns the command by the heading now: the
            # gripper's target turned back by the plan's turn over the tick lands where
            # the plan has it once the base has turned
            target = yaw_matrix(self._theta - float(self._plan[4][0])) @ target
        return ArmCommand(sigma, s_next, coordination, target)

    # ---------------------------------------------------------------------- the solve
    def _tick(
        self,
        t: float,
        s: float,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        c0: FloatArray,
        until_base: float,
    ) -> FloatArray | None:
        """The horizon's QP at time ``t`` [s] solved: its x, or None (a failure)."""
        t0 = time.perf_counter()
        try:
            params = self._parameters(t, s, r_b_hat, r_gb, c0, until_base)
            x = self._solve(params)
            if x is not None:
                self._keep_plan(t, x)
            return x
        finally:
            self.tick_times.append(time.perf_counter() - t0)

    def _parameters(
        self,
        t: float,
        s: float,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        c0: FloatArray,
        until_base: float,
    ) -> Parameters:
        shape = self.shape
        H = shape.stages
        # 1. the joints and the Jacobian
        evaluate, arg, outs, _ = self._arm
        n = self.arm.joints
        turn = yaw_matrix(self._theta)  # (the identity on a holonomic base)
        arg[:3] = turn.T @ np.asarray(r_gb[:3], dtype=np.float64)  # (the arm's own frame)
        arg[3 : 3 + n] = self.q
        evaluate()
        q, ok, J = outs
        if ok[0] > 0.5:
            self.q = q.copy()
        J = turn @ J.reshape(3, n)[:, self.free]  # (written row by row; the world's axes)
        # 2. the base now: the last odometry sample moved on by the model
        t_odo = math.floor(t * self._odometry_hz + 1e-9) / self._odometry_hz
        x_odo, _ = self.model.state(t_odo)
        x_now, v_now = self.model.state(t)
        b0 = np.asarray(r_b_hat[:2], dtype=np.float64) + (x_now - x_odo)
        p0 = np.array(r_gb[:3], dtype=np.float64)
        # 3. the last plan moved on to now, the linearisations about it
        ends = t + self.tau[1:]
        mids = t + 0.5 * (self.tau[1:] + self.tau[:-1])
        if self._plan is None:
            sbar = np.full(H, float(s))
            pbar = np.tile(p0, (H, 1))
            bbar = bmid = np.tile(b0, (H, 1))
            thbar = np.full(H, self._theta)
        else:
            times, s_plan, p_plan, b_plan, th_plan = self._plan
            sbar = np.interp(ends, times, s_plan)
            pbar = np.stack([np.interp(ends, times, p_plan[:, i]) for i in range(3)], -1)
            bbar = np.stack([np.interp(ends, times, b_plan[:, i]) for i in range(2)], -1)
            bmid = np.stack([np.interp(mids, times, b_plan[:, i]) for i in range(2)], -1)
            thbar = np.interp(ends, times, th_plan)
        r, tangent = self._secants(sbar)
        n_up = pbar / np.maximum(np.linalg.norm(pbar, axis=1, keepdims=True), 1e-9)
        n_low = pbar[:, :2] / np.maximum(np.linalg.norm(pbar[:, :2], axis=1, keepdims=True), 1e-9)
        away, rhs = self._obstacle_planes(bbar)
        away_mid, rhs_mid = self._obstacle_planes(bmid)
        return Parameters(
            q0=self.q[self.free],
            J=J,
            p0=p0,
            s0=float(s),
            b0=b0,
            v0=v_now,
            c0=c0,
            qd_last=self._qd_last,
            W=self._weights(until_base),
            r=r,
            t=tangent,
            sbar=sbar,
            n_up=n_up,
            n_low=n_low,
            away=away,
            rhs=rhs,
            **self._turning(p0, pbar, thbar),
            away_mid=away_mid,
            rhs_mid=rhs_mid,
        )

    def _obstacle_planes(self, bbar: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Each obstacle's R_L (plus the margin) linearised at the base positions ``bbar``
        (H, 2): the unit directions away from it (K, H, 2) and the half-planes' offsets
        (K, H), ``away . b >= rhs`` (:class:`~mmopt.control.mpc.horizon.Parameters`)."""
        obstacles = self.problem.obstacles
        away = np.zeros((len(obstacles), len(bbar), 2))
        rhs = np.zeros((len(obstacles), len(bbar)))
        for o, ob in enumerate(obstacles):
            off = ob.offset(bbar)
            away[o] = off.away[..., :2]
            rhs[o] = self.constants.r_l - off.distance + (away[o] * bbar).sum(-1)
        return away, rhs

    def _turning(self, p0: FloatArray, pbar: FloatArray, thbar: FloatArray) -> dict[str, Any]:
        """A differential base's parameters (:class:`Parameters`' ``zp``, ``wheels``,
        ``theta0``) from the last plan's gripper ``pbar`` (H, 3) and headings ``thbar``
        (H,) at the stages' ends, taken at each stage's start; zeros on a holonomic base."""
        H = self.shape.stages
        if self.lead is None:
            return {"zp": np.zeros((H, 3)), "wheels": np.zeros((H, 2, 2)), "theta0": 0.0}
        start = np.vstack((p0, pbar[:-1]))
        zp = turn_left(start)  # z x p
        theta = np.r_[self._theta, thbar[:-1]]
        lx, ly = self.lead
        c, s = np.cos(theta), np.sin(theta)
        RT = np.stack((np.stack((c, s), -1), np.stack((-s, c), -1)), -2)  # R(theta)^T
        wheels = np.array(((1.0, ly / lx), (0.0, 1.0 / lx))) @ RT  # (v, omega) per cbar
        return {"zp": zp, "wheels": wheels, "theta0": self._theta}

    def _secants(self, sbar: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The path's points at ``sbar`` (H,) and, after the first stage's tangent, its
        secants over the trust region ahead of them (:data:`~mmopt.control.mpc.horizon.TRUST`
        metres of path, clamped to the path's end): a linearisation exact at both ends of
        the stretch the plan may reach, which sees a polyline's corner before the
        reference is on it (a tangent there would hold the plan before the corner)."""
        path = self.problem.path
        r = path.position(sbar)
        speed = np.linalg.norm(path.derivative(sbar), axis=-1)
        ahead = np.minimum(sbar + TRUST / np.maximum(speed, 1e-9), path.s_end)
        span = ahead - sbar
        tangent = path.derivative(sbar)
        secant = np.where(
            span[:, None] > 1e-12,
            (path.position(ahead) - r) / np.maximum(span, 1e-12)[:, None],
            tangent,
        )
        return r, secant

    def _weights(self, until_base: float) -> FloatArray:
        """Each stage's share of each command (H, periods + 1): c_0 until the next base
        tick, ``until_base`` [s] from now, then c_1, c_2, ... a base period each (the last
        held to the horizon's end)."""
        J = self.shape.periods
        edges = until_base + self.base_period * np.arange(J)  # where c_1 .. c_J start
        starts = np.r_[-np.inf, edges]
        stops = np.r_[edges, np.inf]
        a, b = self.tau[:-1, None], self.tau[1:, None]
        overlap = np.clip(np.minimum(b, stops[None]) - np.maximum(a, starts[None]), 0.0, None)
        return overlap / (b - a)

    def _solve(self, params: Parameters) -> FloatArray | None:
        """The horizon's QP at ``params`` solved by the settings' solver: x, or None."""
        self.solves += 1
        pack(params, self._params)
        if self.settings.solver == "daqp":
            evaluate, arg, (x, worst), _ = self._daqp
            arg[:] = self._params
            evaluate()
            self.iterations = -1  # (CasADi's DAQP does not report them)
            if not worst[0] <= CHECK_TOL:  # (NaN: no solution)
                self.failures += 1
                self.last_failure = f"DAQP: a row broken by {worst[0]:.3g}"
                return None
            return x.copy()
        evaluate, arg, outs, _ = self._data
        arg[:] = self._params
        evaluate()
        Hd, g, G, lo, hi = outs
        n, m = self.shape.n, len(lo)
        G = G.reshape(n, m).T  # (CasADi's column-major)
        Hd = Hd.reshape(n, n)
        if self.settings.solver != "osqp":
            return self._solve_qpsolvers(Hd, g, G, lo, hi)
        up = np.minimum(np.r_[hi, self.horizon.upper], OSQP_INFTY)
        low = np.maximum(np.r_[lo, self.horizon.lower], -OSQP_INFTY)
        Px = Hd[self._triu]  # (the upper triangle, column by column)
        Ax = np.r_[G, np.eye(n)].T.ravel()  # ([G; I], column by column)
        if self._solver is None:
            self._solver = _osqp(self._triu, len(low), self.settings.eps, Px, g, Ax, low, up)
        else:
            self._solver.update(Px=Px, q=g, Ax=Ax, l=low, u=up)
            if self._x is not None:
                self._solver.warm_start(x=self._x, y=self._y)
        res = self._solver.solve()
        self.iterations = int(res.info.iter)
        self._x, self._y = res.x, res.y  # (a failed solve's last iterate: still the nearest)
        if res.info.status_val != 1:
            self.failures += 1
            self.last_failure = f"OSQP: {res.info.status} after {res.info.iter} iterations"
            return None
        return res.x

    def _solve_qpsolvers(
        self, Hd: FloatArray, g: FloatArray, G: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> FloatArray | None:
        """The QP by the qpsolvers backend ``[mpc] solver`` (cold: for cross-checks)."""
        import qpsolvers

        up, down = np.isfinite(hi), np.isfinite(lo)
        x = qpsolvers.solve_qp(
            Hd,
            g,
            np.r_[G[up], -G[down]],
            np.r_[hi[up], -lo[down]],
            lb=self.horizon.lower,
            ub=self.horizon.upper,
            solver=self.settings.solver,
        )
        if x is None:
            self.failures += 1
            self.last_failure = f"{self.settings.solver}: no solution"
            return None
        return np.asarray(x)

    def _keep_plan(self, t: float, x: FloatArray) -> None:
        """The plan's states at its stages' ends (:attr:`HorizonQP.plan`), with their
        times, for the next tick's linearisations and the arm's command."""
        evaluate, arg, (s, p, b, theta), _ = self._plan_fn
        k = len(self._params)
        arg[:k] = self._params
        arg[k:] = x
        evaluate()
        H = self.shape.stages
        ends = t + self.tau[1:]
        self._plan = (ends, s.copy(), p.reshape(H, 3).copy(), b.reshape(H, 2).copy(), theta.copy())

    def diagnostics(self) -> dict[str, float]:
        """Per-tick columns for the trace: the horizons' QPs posed and the failed solves so
        far (the QP controller's column names: the run's ``solver_calls`` and
        ``solver_failures`` count them), the last solve's iterations (-1 on DAQP, which
        CasADi's plugin does not report) and the last tick's time [us]."""
        last = self.tick_times[-1] if self.tick_times else 0.0
        return {
            "qp_solves": float(self.solves),
            "qp_failures": float(self.failures),
            "qp_iterations": float(self.iterations),
            "mpc_tick_us": 1e6 * last,
        }


_HORIZONS: dict[tuple, HorizonQP] = {}


def _horizon(shape: Shape, constants: Constants) -> HorizonQP:
    """The horizon's QP, built once per process for its shape and constants."""
    key = (shape, constants)
    if key not in _HORIZONS:
        _HORIZONS[key] = build(shape, constants)
    return _HORIZONS[key]


def _arm_function(arm: TickArm) -> Any:
    """The arm's joints estimate, whether found, and Jacobian (row by row) as one compiled
    function of ``(r_gb, q_ref)``."""
    import casadi as ca

    x = ca.SX.sym("x", 3 + arm.joints)
    q, ok, J = arm.expressions(x[:3], x[3:])
    outs = [q, ok, ca.reshape(J.T, -1, 1)]
    fn = ca.Function("mpc_arm", [x], [ca.densify(ca.vertcat(v)) for v in outs])
    return native(fn)


def _osqp(
    triu: tuple[np.ndarray, np.ndarray],
    m: int,
    eps: float,
    Px: Any,
    q: Any,
    Ax: Any,
    low: Any,
    up: Any,
) -> Any:
    """OSQP set up on the horizon's dense patterns (P's upper triangle, its entries
    ``triu`` column by column; ``[G; I]``, ``m`` rows) and its first tick's data."""
    import osqp
    import scipy.sparse as sp

    n = len(q)
    P = sp.csc_matrix((Px, triu), shape=(n, n))
    A = sp.csc_matrix(np.ones((m, n)))
    A.data[:] = Ax
    solver = osqp.OSQP()
    settings = {"eps_abs": eps, "eps_rel": eps, "polishing": False, "warm_starting": True}
    solver.setup(P, q.copy(), A, low, up, max_iter=20_000, verbose=False, **settings)
    return solver
