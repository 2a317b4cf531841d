"""The QP whole-body velocity controller (qpsolvers; OSQP by default), stating the paper's
requirements as hard constraints, behind the same interface as the reactive controller.

Each tick poses one QP (:mod:`.build`) over ``x = (v_b, yaw_rate, q_dot, s_dot)``
(:mod:`.state`): the tasks' objective (:mod:`.tasks`) under the limits (:mod:`.limits`).
Base commands are taken at base ticks (the base is a variable then); at arm ticks the base
velocity is the command in force (held), and the arm and the virtual vehicle are solved for.
It drives the Puma 560 (its closed-form IK; its wrist joints held, the paper positioning the
wrist centre) and any URDF arm (every joint free; its joints estimated by damped
least-squares steps), on a holonomic base or a differential one, whose base variables are
its forward speed and yaw rate (the lateral speed held at 0) mapped to the driven point's
velocity by ``base_map`` (:mod:`.state`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mmopt import laws
from mmopt.control.base import ArmCommand, BaseCommand, Controller
from mmopt.control.qp.build import QPBuild, build_qp, held_variables, wheel_speeds
from mmopt.control.qp.compiled import CompiledBuild, compilable
from mmopt.control.qp.compiled_tick import (
    CompiledOSQPTick,
    CompiledTick,
    PumaTickArm,
    TickArm,
    UrdfTickArm,
)
from mmopt.control.qp.daqp_solver import DAQPSolver
from mmopt.control.qp.limits import Limit, default_limits, obstacle_margin
from mmopt.control.qp.osqp_solver import OSQPSolver
from mmopt.control.qp.recovery import recovery_qp
from mmopt.control.qp.solve import CHECK_TOL, solve_qp
from mmopt.control.qp.state import VB, Layout, QPState
from mmopt.control.qp.tasks import Task, default_tasks
from mmopt.errors import SolverFailed
from mmopt.geometry import FloatArray, yaw_matrix
from mmopt.params import QPSettings
from mmopt.problem import Problem
from mmopt.robot.model import WholeBody
from mmopt.robot.puma560 import Q_MAX, Q_MIN
from mmopt.robot.urdf import STEPS_PER_TICK

#: The reference's speed below which the loop counts as stalled over a base period [m/s]
#: (:meth:`QPController._escape`).
STALL = 1e-3


class QPController(Controller):
    """The QP controller behind the same interface as the reactive one.

    ``tasks`` and ``limits`` default to :func:`~mmopt.control.qp.tasks.default_tasks` and
    :func:`~mmopt.control.qp.limits.default_limits`; a limit of one's own is added to the
    latter (``limits=[*default_limits(problem, settings, qd_max), MyLimit()]``).
    ``record``, if a list, collects every QP built (for tests and reports). The controller
    keeps its own estimate of the arm's joints (the IK branch of the
    measured wrist centre nearest the last estimate), whose pinocchio Jacobian enters the
    QP. The gripper command is the wrist centre the QP's joint speeds reach to first order,
    ``r_gb + J_arm q_dot dt``. On a solver failure it falls back safely: the base command
    becomes zero, the reference stops, the arm holds; the count is in the trace. A QP
    without a solution (a state outside its constraints) is first answered by the recovery
    QP (:mod:`.recovery`), which drives the robot back inside; those ticks are counted too.
    With ``compiled`` (the default) and tasks and limits that all give their CasADi
    expressions (the defaults do), each tick's QP is evaluated by one compiled function
    (:mod:`.compiled`) instead of the objects' numpy methods: the same QP, faster. With
    ``record`` None the tick itself is compiled (:mod:`.compiled_tick`): on OSQP the
    kinematics and QP in one call whose output is OSQP's data, then the warm solver; on
    DAQP the whole tick, solve too, in one call, and the loop's N cases are served at once
    by it mapped over them (:meth:`base_batch`, :meth:`arm_batch`), each case's joints its
    own.
    """

    def __init__(
        self,
        problem: Problem,
        settings: QPSettings | None = None,
        record: list | None = None,
        tasks: Sequence[Task] | None = None,
        limits: Sequence[Limit] | None = None,
        compiled: bool = True,
    ) -> None:
        self.problem = problem
        self.settings = problem.qp if settings is None else settings
        robot = problem.robot
        self.urdf = robot.urdf_arm() if robot.arm == "urdf" else None
        self.differential = robot.base == "differential"
        self.lead = robot.lead_xy() if self.differential else (0.0, 0.0)
        self._theta = np.zeros(1)  # the bases' headings, as the loop tells them
        # the arm as the QP sees it: its joints, those held, its limits (TickArm)
        if self.urdf is None:
            self.body = WholeBody(robot.puma())
            self.puma = self.body.puma
            self.arm: TickArm = PumaTickArm(self.puma)
            arm_limits = (self.puma.qd_max, np.asarray(Q_MIN), np.asarray(Q_MAX))
        else:
            u = self.urdf
            self.arm = UrdfTickArm(u, robot)
            arm_limits = (u.qd_max, u.q_min, u.q_max)
        self.tasks = list(default_tasks(self.settings, self.arm.joints) if tasks is None else tasks)
        self._margin = obstacle_margin(problem)
        self._since = math.inf  # the reference's top speed since the last base tick [m/s]
        self.limits = list(
            default_limits(problem, self.settings, *arm_limits) if limits is None else limits
        )
        # the QP compiled per structure when every task and limit gives its expression
        # (:mod:`.compiled`; the same QP as build_qp's), else built by build_qp
        self._compiled = (
            CompiledBuild(self.tasks, self.limits)
            if compiled and compilable(self.tasks, self.limits)
            else None
        )
        # the tick compiled (:mod:`.compiled_tick`: on DAQP solve and all, on OSQP up to the
        # solve), unless every QP is to be recorded (the records are the ordinary path's
        # QPBuilds)
        self._tick: CompiledTick | None = None
        if self._compiled is not None and record is None:
            args = (self.tasks, self.limits, self.arm, self.settings.yaw_rate_max)
            lead = self.lead if self.differential else None
            if self.settings.solver == "daqp":
                self._tick = CompiledTick(*args, lead)
            elif self.settings.solver == "osqp":
                osqp_settings = OSQPSolver(self.settings.eps).settings
                self._tick = CompiledOSQPTick(*args, osqp_settings, lead)
        if self._tick is not None:
            self._tick.prepare(len(problem.obstacles))
        self.compiled_ticks = 0  # ticks the compiled tick answered
        self._batch: _Cases | None = None  # the loop's cases, when served at once
        self.q = np.array(self.arm.nominal, dtype=np.float64)
        self.failures = 0
        self.solves = 0  # QPs posed (base and arm ticks); failures counts those that failed
        self.last_failure = ""
        self.solve_time = 0.0
        self._x: FloatArray | None = None
        # OSQP kept warm (one solver object per QP structure) and DAQP called directly;
        # the other backends through qpsolvers
        self._warm: OSQPSolver | DAQPSolver | None = None
        if self.settings.solver == "osqp":
            self._warm = OSQPSolver(self.settings.eps)
        elif self.settings.solver == "daqp":
            self._warm = DAQPSolver()
        self.iterations = 0  # the last solve's iterations and the solver's own time [s]
        self.backend_time = 0.0
        self.fallbacks = 0  # solves OSQP repeated at its fallback tolerance
        self.recoveries = 0  # ticks outside the constraints, answered by the recovery QP
        self.record = record  # if a list, every QPBuild solved is appended to it

    def headings(self, theta: FloatArray) -> None:
        self._theta = np.asarray(theta, dtype=np.float64)

    def _turn(self) -> FloatArray:
        """The base's rotation (3, 3) about the vertical: the world's axes from the base's
        (the identity on a holonomic base)."""
        return yaw_matrix(float(self._theta[0]))

    def _base_map(self) -> FloatArray | None:
        """A differential base's map (2, 3) from (v, lateral, omega) to the driven point's
        world velocity at the (first) heading; None on a holonomic one."""
        return self._base_maps(self._theta[0]) if self.differential else None

    def _base_maps(self, theta: FloatArray) -> FloatArray:
        """``R(theta) [[1, 0, -l_y], [0, 1, l_x]]`` for headings ``theta`` (...,): the
        maps (..., 2, 3) from a differential base's variables to its driven point's world
        velocity."""
        lx, ly = self.lead
        c, s = np.cos(theta), np.sin(theta)
        rotation = np.stack((np.stack((c, -s), -1), np.stack((s, c), -1)), -2)  # (..., 2, 2)
        return rotation @ np.array(((1.0, 0.0, -ly), (0.0, 1.0, lx)))

    def driven_velocity(self, x: FloatArray) -> FloatArray:
        """The world velocity (2,) [m/s] of the base point the laws move, from a solution
        ``x``: its base velocity, or on a differential base ``base_map`` times (v, 0,
        omega)."""
        B = self._base_map()
        return x[VB].copy() if B is None else B @ x[:3]

    def base_variables(self, v_b: FloatArray) -> FloatArray:
        """The base variables (3,) that give the driven point the velocity ``v_b`` (2,)
        [m/s]: :meth:`driven_velocity` inverted (the yaw rate 0 on a holonomic base)."""
        B = self._base_map()
        if B is None:
            return np.array((v_b[0], v_b[1], 0.0))
        v, omega = wheel_speeds(B, v_b)
        return np.array((v, 0.0, omega))

    def _joints(self, r_gb: FloatArray) -> FloatArray:
        """The controller's estimate of the arm's joints from the measured gripper: the
        Puma's IK branch nearest the last estimate, or a URDF arm's damped least-squares
        steps from it (:meth:`~mmopt.robot.urdf.UrdfArmModel.ik_step`, the null space
        pulled as the arm's own servo pulls it)."""
        if self.urdf is not None:
            body = self._turn().T @ np.asarray(r_gb[:3], dtype=np.float64)
            q = self.q[None]
            for _ in range(STEPS_PER_TICK):
                q = self.urdf.ik_step(q, body[None])
            self.q = q[0]
            return self.q
        d1 = float(self.puma.d[0])  # the wrist centre in the arm's frame: r_gb above the shoulder
        wrist = (float(r_gb[0]), float(r_gb[1]), float(r_gb[2]) + d1)
        q123, ok = self.puma.ik_wrist_nearest_one(wrist, self.q)
        if ok:
            self.q = self.q.copy()
            self.q[:3] = q123
        return self.q

    def _offsets(
        self, b_hat: FloatArray, hold: float | None
    ) -> tuple[tuple[FloatArray, FloatArray], ...]:
        """Per obstacle, its distance [m] and unit away direction (2,) from the base at
        ``b_hat`` (2,) (for N bases (N, 2): (N,) and (N, 2)); at base ticks only
        (``hold``), the obstacles entering where the base is free."""
        if hold is None:
            return ()
        return tuple(
            (o.distance, o.away[..., :2])
            for o in (ob.offset(b_hat) for ob in self.problem.obstacles)
        )

    def _escape(
        self,
        dr_ds: FloatArray,
        b_hat: FloatArray,
        offsets: tuple[tuple[Any, FloatArray], ...],
        hold: float | None,
        since: Any,
    ) -> FloatArray | None:
        """The state's ``escape`` direction at a base tick (None at arm ticks, or with
        ``[qp] escape`` off): where the reference's top speed since the last base tick,
        ``since`` [m/s], is below :data:`STALL` and the nearest obstacle's barrier (its R_L
        plus the QP's margin) is within a base period's travel at V_max, that obstacle's
        unit tangent on the side the path runs (``dr_ds``, the path's derivative here;
        ``[escape] side`` where the path runs straight at the obstacle); else zeros. For
        one base ``b_hat`` (2,) or N (N, 2), ``since`` (N,)."""
        if hold is None or not self.settings.escape:
            return None
        out = np.zeros(np.shape(b_hat))
        if not offsets:
            return out
        p = self.problem
        slack = np.stack([np.asarray(d, dtype=np.float64) for d, _ in offsets], axis=-1)
        slack = slack - p.field.r_l - self._margin
        k = np.argmin(slack, axis=-1)
        away = np.stack([a for _, a in offsets], axis=-2)  # (..., K, 2)
        away = np.take_along_axis(away, np.asarray(k)[..., None, None], axis=-2)[..., 0, :]
        near = np.take_along_axis(slack, np.asarray(k)[..., None], axis=-1)[..., 0]
        tangent = np.stack((away[..., 1], -away[..., 0]), axis=-1)  # -away turned left
        side = 1.0 if p.escape.side == "left" else -1.0
        dot = (np.asarray(dr_ds)[..., :2] * tangent).sum(axis=-1)
        sign = np.where(dot > 0.0, 1.0, np.where(dot < 0.0, -1.0, side))
        on = (near < p.gains.v_max * hold) & (np.asarray(since) < STALL)
        return np.where(on[..., None], sign[..., None] * tangent, out)

    def _state(
        self,
        s: float,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        v_b: FloatArray,
        dt: float,
        hold: float | None,
        escape: FloatArray | None = None,
    ) -> QPState:
        """The QP's state from the controller's view (``escape`` at a base tick: the
        direction :meth:`_escape` gave; None: zeros)."""
        p = self.problem
        q = self._joints(r_gb)
        r_dg, dr_ds = p.path.position(s), p.path.derivative(s)
        b_hat = np.array((r_b_hat[0], r_b_hat[1]), dtype=np.float64)
        r_gb = np.array((r_gb[0], r_gb[1], r_gb[2]), dtype=np.float64)
        e = r_dg - r_gb
        e[:2] -= b_hat
        offsets = self._offsets(b_hat, hold)
        return QPState(
            dt=dt,
            hold=hold,
            r_dg=r_dg,
            dr_ds=dr_ds,
            r_gb=r_gb,
            e=e,
            q=q,
            J_arm=self._jacobian(q),
            b_hat=b_hat,
            v_b=np.array((v_b[0], v_b[1]), dtype=np.float64),
            offsets=offsets,
            v0=float(p.nominal_speed(s)),
            path_speed=math.hypot(dr_ds[0], dr_ds[1], dr_ds[2]),
            base_map=self._base_map(),
            escape=np.zeros(2)
            if escape is None and hold is not None and self.settings.escape
            else escape,
        )

    def _jacobian(self, q: FloatArray) -> FloatArray:
        """The gripper's position Jacobian (3, n) in the world's axes at joints ``q``."""
        if self.urdf is None:
            return self.body.arm_jacobian(q)
        return self._turn() @ self.urdf.jacobian(q[None])[0]

    def held(self, state: QPState) -> dict[int, float]:
        """The variables ``state``'s tick holds, for this robot (:func:`held_variables`)."""
        return held_variables(
            state, self.settings.yaw_rate_max, self.arm.joints_held, self.differential
        )

    def build(self, state: QPState) -> QPBuild:
        """The QP of ``state``: this controller's tasks and limits (:func:`build_qp`, or
        its compiled form)."""
        held = self.held(state)
        if self._compiled is not None:
            return self._compiled(state, held)
        return build_qp(state, self.tasks, self.limits, held)

    def _solve(self, state: QPState) -> FloatArray | None:
        build = self.build(state)
        if self.record is not None:
            self.record.append(build)
        t0 = time.perf_counter()
        self.solves += 1
        try:
            if self._warm is not None:
                res = self._warm.solve(build)
                x, self.iterations, self.backend_time = res.x, res.iterations, res.solve_time
                self.fallbacks += res.fallback
            else:
                x = solve_qp(build, self.settings.solver, self.settings.eps, self._x).x
        except SolverFailed as err:
            recovered = self._recover(build)
            if recovered is None:
                self.failures += 1
                self.last_failure = str(err)
                return None
            x = recovered
        finally:
            self.solve_time += time.perf_counter() - t0
        self._x = x
        return x

    def _recover(self, build: QPBuild) -> FloatArray | None:
        """The recovery QP's answer for a QP without a solution (:mod:`.recovery`), or
        None if it has none either (the tick then falls back: hold still)."""
        relaxed, soft = recovery_qp(build)
        if not len(soft):
            return None
        solver = self.settings.solver
        try:
            sol = solve_qp(relaxed, solver, None if solver == "osqp" else self.settings.eps)
        except SolverFailed:
            return None
        self.recoveries += 1
        return sol.x[: build.problem.P.shape[0]]

    def _tick_answer(
        self,
        s: float,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        v_b: FloatArray,
        dt: float,
        hold: float | None,
    ) -> tuple[FloatArray | None, FloatArray, FloatArray, FloatArray]:
        """One tick: the QP's optimum (None: the safe fallback), the Jacobian it used,
        the measured r_gb and ``r_dg - (b_hat, 0)``. By the compiled tick where there is
        one and its answer keeps every constraint; else built and solved (:meth:`_solve`).
        At a base tick the stall since the last one decides eq. (6)'s escape
        (:meth:`_escape`)."""
        p = self.problem
        r_dg, dr_ds = p.path.position(s), p.path.derivative(s)
        path_speed = math.hypot(*dr_ds)
        b_hat = np.asarray(r_b_hat, dtype=np.float64)[:2]  # (a view: read, not kept)
        offsets = self._offsets(b_hat, hold)
        escape = self._escape(dr_ds, b_hat, offsets, hold, self._since)
        if hold is not None:
            self._since = 0.0
        if self._tick is not None:
            t0 = time.perf_counter()
            ans = self._tick(
                dt,
                hold,
                r_dg,
                dr_ds,
                r_gb[:3],
                b_hat,
                v_b[:2],
                self.q,
                float(self._theta[0]) if self.differential else None,
                offsets,
                float(p.nominal_speed(s)),
                path_speed,
                escape,
            )
            spent = time.perf_counter() - t0
            if ans.violation <= CHECK_TOL:  # (NaN, inf: no solution; done the ordinary way)
                self.solves += 1
                self.compiled_ticks += 1
                self.solve_time += spent
                self.iterations = ans.iterations  # OSQP's own; -1: CasADi's DAQP's
                self.backend_time = spent if ans.iterations < 0 else ans.solve_time
                if ans.ik_ok:
                    self.q = ans.q
                self._x = ans.x
                self._stalled(hold, ans.x, path_speed)
                r_dgb = r_dg.copy()
                r_dgb[:2] -= b_hat
                return ans.x, ans.J_arm, r_gb[:3], r_dgb  # (r_gb the caller's: read only)
        state = self._state(s, r_b_hat, r_gb, v_b, dt, hold, escape)
        x = self._solve(state)
        self._stalled(hold, x, path_speed)
        return x, state.J_arm, state.r_gb, state.e + state.r_gb

    def _stalled(self, hold: float | None, x: FloatArray | None, path_speed: float) -> None:
        """At an arm tick, the reference's speed ``s_dot |r'_dg|`` (s_dot the last
        variable; 0 where the tick fell back) into the top speed since the last base tick
        (:meth:`_escape`'s stall)."""
        if hold is None and x is not None:
            self._since = max(self._since, float(x[-1]) * path_speed)

    def base_command(self, s: float, r_b_hat: FloatArray, r_gb: FloatArray) -> BaseCommand:
        p = self.problem
        hold = 1.0 / p.rates.base_hz
        x = self._tick_answer(s, r_b_hat, r_gb, np.zeros(3), 1.0 / p.rates.arm_hz, hold)[0]
        v = np.zeros(3)  # fallback: hold the base
        if x is not None:
            v[:2] = self.driven_velocity(x)
        nan = np.full(3, np.nan)  # the QP has no separate behaviours
        return BaseCommand(v, nan, nan, False)

    def arm_command(
        self, s: float, r_b_hat: FloatArray, r_gb: FloatArray, v_b: FloatArray, dt: float
    ) -> ArmCommand:
        x, J_arm, r_gb, r_dgb = self._tick_answer(s, r_b_hat, r_gb, v_b, dt, None)
        coordination = laws.coordination_factor_one(r_dgb, self.problem.bands)
        if x is None:  # safe fallback: the reference stops, the arm holds
            return ArmCommand(0.0, s, coordination, r_gb.copy())
        lay = Layout(J_arm.shape[1])
        s_dot = float(x[lay.sdot])
        target = r_gb + (J_arm @ x[lay.qd]) * dt
        return ArmCommand(s_dot, min(s + s_dot * dt, self.problem.path.s_end), coordination, target)

    # ------------------------------------------------------- N cases: the compiled tick
    @property
    def batched(self) -> bool:
        """Whether it serves a loop's N cases at once (the compiled DAQP tick, mapped over
        them); otherwise it runs one case at a time, as :class:`Controller` does."""
        return self._tick is not None and self._tick.batched

    def _batch_mode(self, n: int) -> bool:
        """Whether the loop's N cases are served at once (by the compiled tick, mapped
        over them): from the first call with more than one case, on a controller that has
        the compiled tick. (Without it, the default: one case at a time.)"""
        if self._batch is None and n > 1 and self.batched:
            self._batch = _Cases(n, self.arm.nominal)
        if self._batch is not None and len(self._batch.q) != n:
            raise ValueError(
                f"this QP controller serves the {len(self._batch.q)} cases of a run and was "
                f"given {n}: make one controller per run"
            )
        return self._batch is not None

    def _batch_answer(
        self,
        s: FloatArray,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        v_b: FloatArray,
        dt: float,
        hold: float | None,
    ) -> tuple[FloatArray, np.ndarray, FloatArray, FloatArray]:
        """:meth:`_tick_answer` for N cases: the optima (N, 10), which cases fell back
        (N,), the Jacobians (N, 3, 6) and ``r_dg - (b_hat, 0)`` (N, 3). A case whose
        compiled answer breaks a constraint is done the ordinary way, alone."""
        assert self._tick is not None and self._batch is not None
        p, cases = self.problem, self._batch
        r_dg, dr_ds = p.path.position(s), p.path.derivative(s)
        b_hat = r_b_hat[:, :2]
        offsets = self._offsets(b_hat, hold)
        escape = self._escape(dr_ds, b_hat, offsets, hold, cases.since)
        if hold is not None:
            cases.since = np.zeros(len(s))
        t0 = time.perf_counter()
        ans = self._tick.batch(
            dt,
            hold,
            r_dg,
            dr_ds,
            r_gb[:, :3],
            b_hat,
            v_b[:, :2],
            cases.q,
            self._theta if self.differential else None,
            offsets,
            p.nominal_speed(s),
            np.linalg.norm(dr_ds, axis=-1),
            escape,
        )
        self.backend_time = (time.perf_counter() - t0) / len(s)
        x, q, J = ans.x, ans.q, ans.J_arm
        good = np.asarray(ans.violation) <= CHECK_TOL  # (NaN: no solution)
        failed = np.zeros(len(s), dtype=bool)
        headings = self._theta
        for k in np.flatnonzero(~good):  # the ordinary path, one case
            self.q = cases.q[k].copy()
            failures, recoveries = self.failures, self.recoveries
            if self.differential:
                self._theta = headings[k : k + 1]
            mine = None if escape is None else escape[k]
            state = self._state(float(s[k]), r_b_hat[k], r_gb[k], v_b[k], dt, hold, mine)
            xk = self._solve(state)
            self._theta = headings
            q[k], J[k] = self.q, state.J_arm
            cases.failures[k] += self.failures - failures
            cases.recoveries[k] += self.recoveries - recoveries
            if xk is None:
                failed[k] = True
            else:
                x[k] = xk
        self.solves += int(good.sum())
        self.compiled_ticks += int(good.sum())
        cases.q, cases.solves = q, cases.solves + 1
        if hold is None:  # the reference's speed into the stall's top speed (_stalled)
            speed = np.where(failed, 0.0, x[:, -1]) * np.linalg.norm(dr_ds, axis=-1)
            cases.since = np.maximum(cases.since, speed)
        r_dgb = r_dg.copy()
        r_dgb[:, :2] -= b_hat
        return x, failed, J, r_dgb

    def base_batch(self, cases, s, r_b_hat, r_gb) -> BaseCommand:
        if not self._batch_mode(len(s)):
            return super().base_batch(cases, s, r_b_hat, r_gb)
        p, n = self.problem, len(s)
        hold = 1.0 / p.rates.base_hz
        x, failed, _, _ = self._batch_answer(
            s, r_b_hat, r_gb, np.zeros((n, 3)), 1.0 / p.rates.arm_hz, hold
        )
        v = np.zeros((n, 3))
        moved = x[:, VB]
        if self.differential:  # the driven point's velocity, base_map x per case
            moved = np.einsum("nij,nj->ni", self._base_maps(self._theta), x[:, :3])
        v[:, :2] = np.where(failed[:, None], 0.0, moved)  # fallback: hold the base
        nan = np.full((n, 3), np.nan)
        return BaseCommand(v, nan, nan, np.zeros(n, dtype=bool))

    def arm_batch(self, cases, s, r_b_hat, r_gb, v_b, dt) -> ArmCommand:
        if not self._batch_mode(len(s)):
            return super().arm_batch(cases, s, r_b_hat, r_gb, v_b, dt)
        x, failed, J, r_dgb = self._batch_answer(s, r_b_hat, r_gb, v_b, dt, None)
        coordination = laws.coordination_factor(r_dgb, self.problem.bands)
        lay = Layout(J.shape[2])
        s_dot = np.where(failed, 0.0, x[:, lay.sdot])  # fallback: the reference stops
        moved = np.einsum("nij,nj->ni", J, x[:, lay.qd]) * dt
        target = r_gb + np.where(failed[:, None], 0.0, moved)  # and the arm holds
        s_next = np.minimum(s + s_dot * dt, self.problem.path.s_end)
        return ArmCommand(s_dot, s_next, coordination, target)

    def take(self, keep: np.ndarray) -> None:
        if self._batch is not None:
            self._batch = self._batch.take(keep)

    def diagnostics_batch(self) -> dict[str, FloatArray]:
        """:meth:`diagnostics` per case, when the cases are served at once: each case's
        QPs, failures and recoveries, -1 iterations and the mapped evaluation's time per
        case [us]."""
        if self._batch is None:
            return super().diagnostics_batch()
        c = self._batch
        return {
            "qp_solves": c.solves.astype(np.float64),
            "qp_failures": c.failures.astype(np.float64),
            "qp_recoveries": c.recoveries.astype(np.float64),
            "qp_iterations": np.full(len(c.q), -1.0),
            "qp_solve_us": np.full(len(c.q), 1e6 * self.backend_time),
        }

    def diagnostics(self) -> dict[str, float]:
        """Per-tick columns for the trace: QPs posed, solver failures and recovery QPs so
        far, and with OSQP or DAQP the last solve's iterations and the solver's own solve
        time [us] (on DAQP, for a tick the compiled tick answered, -1 iterations, CasADi's
        DAQP not reporting them, and the compiled evaluation's time: kinematics, QP and
        solve)."""
        out = {"qp_solves": float(self.solves), "qp_failures": float(self.failures)}
        out["qp_recoveries"] = float(self.recoveries)
        if self._warm is not None:
            out |= {"qp_iterations": float(self.iterations), "qp_solve_us": 1e6 * self.backend_time}
        return out


class _Cases:
    """What the controller keeps per case when it serves N at once: the joints' estimate
    (N, n) and each case's QPs, failures and recovery QPs so far."""

    def __init__(self, n: int, nominal: FloatArray) -> None:
        self.q = np.tile(nominal, (n, 1))
        self.since = np.full(n, np.inf)  # the reference's top speed since a base tick
        self.solves = np.zeros(n, dtype=np.int64)
        self.failures = np.zeros(n, dtype=np.int64)
        self.recoveries = np.zeros(n, dtype=np.int64)

    def take(self, keep: np.ndarray) -> _Cases:
        out = _Cases.__new__(_Cases)
        out.q, out.solves = self.q[keep], self.solves[keep]
        out.failures, out.recoveries = self.failures[keep], self.recoveries[keep]
        out.since = self.since[keep]
        return out
