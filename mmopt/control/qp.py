"""A QP whole-body velocity controller (qpsolvers; OSQP by default) stating the paper's
requirements as hard constraints.

One QP per tick over ``x = (v_bx, v_by, yaw_rate, q_dot_1..6, s_dot)``:

    minimise   w_track |v_g(x) - (r'_dg s_dot + k_p e)|^2 + w_base |v_b|^2 + w_arm |q_dot|^2
               - w_progress |r'_dg| s_dot
    subject to the control-barrier inequalities below, linearised at the current state,
               |v_b| <= V_max (a polygon inside the disc), joint speed limits,
               0 <= s_dot <= v0 / |r'_dg| (progress rewarded, never forced).

``v_g = v_b + yaw_rate z x r_gb + J_arm q_dot`` is the gripper's velocity (J_arm from
pinocchio). Each barrier g (>= 0 where the requirement holds) may shrink by at most
``alpha dt`` of itself per tick, ``g_next >= (1 - alpha dt) g``:

- the spherical upper band ``d(r_gb) <= R_max``: through the tangent plane of a sphere
  shrunk by ``delta^2 / (2 R_max)``, delta the most the gripper can move in a tick, so that
  the true (curved) bound holds, not only its linearisation;
- the cylindrical lower band ``rho(r_gb) >= R_min``: through the tangent plane (outside a
  cylinder a tangent half-space is exact);
- every obstacle's R_L, from its closest point (walls, polygons too), with a margin for what
  the controller cannot see: the odometry's age (V_max / odometry_hz) and the base's velocity
  lag (2 V_max base_lag); the base command is held for a base period, over which the
  straight-line motion must keep the half-plane;
- joint position limits.

Base commands are taken at base ticks (the base is a variable then); at arm ticks the base
velocity is the command in force (fixed), and the arm and the virtual vehicle are solved
for. ``build_qp`` returns an inspectable :class:`qpsolvers.Problem`; ``solve_qp`` is thin
and raises :class:`mmopt.SolverFailed`, carrying the problem and the solver's answer, when
the solver fails or its answer breaks a constraint by more than ``CHECK_TOL``.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import qpsolvers

from mmopt import laws
from mmopt.control.base import ArmCommand, BaseCommand, Controller
from mmopt.errors import SolverFailed
from mmopt.geometry import FloatArray
from mmopt.params import QPSettings
from mmopt.problem import Problem
from mmopt.robot.arm import Q_NOMINAL
from mmopt.robot.model import WholeBody
from mmopt.robot.puma560 import Q_MAX, Q_MIN

#: A solution counts as accurate when no constraint or bound is broken by more than this.
CHECK_TOL = 1e-6

#: Variable layout.
VB = slice(0, 2)
YAW = 2
QD = slice(3, 9)
SDOT = 9
N_VARS = 10


class QPState(NamedTuple):
    """What one QP is built from (the controller's view of the robot now).

    Attributes:
        dt: The arm tick [s].
        hold: The base period [s] if the base is free this tick, else None.
        r_dg: Desired gripper (3,) [m]. dr_ds: its path derivative (3,).
        r_gb: Gripper from the base, measured (3,) [m].
        e: Gripper error as seen, ``r_dg - (b_hat + r_gb)`` (3,) [m].
        q: Arm joints (6,) [rad]. J_arm: wrist-centre Jacobian (3, 6) [m/rad].
        b_hat: Base position from odometry (2,) [m].
        v_b: The base command in force (2,) [m/s] (used when the base is fixed).
        offsets: Per obstacle, (distance [m], unit away direction (2,)).
        v0: The nominal speed of eq. (10) here [m/s] (the cap on progress).
    """

    dt: float
    hold: float | None
    r_dg: FloatArray
    dr_ds: FloatArray
    r_gb: FloatArray
    e: FloatArray
    q: FloatArray
    J_arm: FloatArray
    b_hat: FloatArray
    v_b: FloatArray
    offsets: tuple[tuple[float, FloatArray], ...]
    v0: float


@dataclass(frozen=True)
class QPBuild:
    """A built QP and the rows it is made of (for inspection and reports).

    Attributes:
        problem: The qpsolvers problem ``min 1/2 x'Px + q'x, Gx <= h, lb <= x <= ub``.
        rows: Name of each row of G (e.g. ``"band_upper"``, ``"obstacle[0]"``).
    """

    problem: qpsolvers.Problem
    rows: tuple[str, ...]


def obstacle_margin(problem: Problem) -> float:
    """The margin added to R_L for what the controller cannot see [m] (module docstring)."""
    v = problem.gains.v_max
    return (
        v / problem.rates.odometry_hz
        + 2.0 * v * problem.sim.base_lag
        + 3.0 * problem.sim.odometry_noise
    )


def build_qp(state: QPState, problem: Problem, settings: QPSettings, qd_max: FloatArray) -> QPBuild:
    """The QP of one tick (module docstring), as an inspectable qpsolvers problem."""
    s, b = settings, problem.bands
    dt, r = state.dt, state.r_gb
    speed = float(np.linalg.norm(state.dr_ds))
    zxr = np.array([-r[1], r[0], 0.0])

    # Tracking: v_g - r'_dg s_dot = M x should equal k_p e.
    M = np.zeros((3, N_VARS))
    M[:2, VB] = np.eye(2)
    M[:, YAW] = zxr
    M[:, QD] = state.J_arm
    M[:, SDOT] = -state.dr_ds
    target = s.k_p * state.e
    reg = np.zeros(N_VARS)
    reg[VB] = s.w_base
    reg[YAW] = s.w_base
    reg[QD] = s.w_arm
    reg[SDOT] = 1e-9
    P = 2.0 * (s.w_track * M.T @ M + np.diag(reg))
    q = -2.0 * s.w_track * M.T @ target
    q[SDOT] -= s.w_progress * speed

    G, h, rows = [], [], []

    def row(name: str, coeffs: FloatArray, bound: float) -> None:
        G.append(coeffs)
        h.append(bound)
        rows.append(name)

    a = s.alpha
    # Upper band: r_hat . (J q_dot) <= alpha (R_eff - |r|).
    d = float(np.linalg.norm(r))
    delta = (np.linalg.norm(state.J_arm, 2) * np.linalg.norm(qd_max) + s.yaw_rate_max * d) * dt
    r_eff = b.r_max - delta**2 / (2.0 * b.r_max)
    c = np.zeros(N_VARS)
    c[QD] = (r / d) @ state.J_arm
    row("band_upper", c, a * (r_eff - d))
    # Lower band: -n . (J q_dot) <= alpha (rho - R_min).
    rho = float(math.hypot(r[0], r[1]))
    n = np.array([r[0] / rho, r[1] / rho, 0.0])
    c = np.zeros(N_VARS)
    c[QD] = -n @ state.J_arm
    row("band_lower", c, a * (rho - b.r_min))
    # Joint position limits.
    for j in range(6):
        c = np.zeros(N_VARS)
        c[3 + j] = 1.0
        row(f"joint{j + 1}_max", c, a * (Q_MAX[j] - state.q[j]))
        row(f"joint{j + 1}_min", -c, a * (state.q[j] - Q_MIN[j]))

    v_max = problem.gains.v_max
    lb = np.zeros(N_VARS)
    ub = np.zeros(N_VARS)
    lb[VB], ub[VB] = -v_max, v_max
    lb[QD], ub[QD] = -qd_max, qd_max
    lb[YAW], ub[YAW] = -s.yaw_rate_max, s.yaw_rate_max
    lb[SDOT], ub[SDOT] = 0.0, state.v0 / max(speed, laws.MIN_PATH_SPEED)
    # Fixed variables are equalities (some backends fail on lb == ub): the wrist joints
    # hold (the paper positions the wrist centre), so does the yaw if its rate bound is 0,
    # and at arm ticks the base velocity is the command in force.
    fixed = {3 + j: 0.0 for j in range(3, 6)}
    if s.yaw_rate_max == 0.0:
        fixed[YAW] = 0.0
    if state.hold is None:
        fixed[YAW] = 0.0
        fixed[0], fixed[1] = float(state.v_b[0]), float(state.v_b[1])
    for i in fixed:
        lb[i], ub[i] = -1e3, 1e3
    A = np.zeros((len(fixed), N_VARS))
    A[np.arange(len(fixed)), list(fixed)] = 1.0
    b_eq = np.array(list(fixed.values()))
    if state.hold is not None:
        alpha_b = min(a, 1.0 / state.hold)
        margin = obstacle_margin(problem)
        for k, (dist, away) in enumerate(state.offsets):
            c = np.zeros(N_VARS)
            c[VB] = -away
            row(f"obstacle[{k}]", c, alpha_b * (dist - problem.field.r_l - margin))
        for k in range(s.sides):
            t = 2.0 * math.pi * (k + 0.5) / s.sides
            c = np.zeros(N_VARS)
            c[VB] = (math.cos(t), math.sin(t))
            row(f"speed[{k}]", c, v_max * math.cos(math.pi / s.sides))
    qp = qpsolvers.Problem(P, q, np.array(G), np.array(h), A, b_eq, lb, ub)
    return QPBuild(qp, tuple(rows))


#: Backends that take sparse matrices (the problem is converted for them).
SPARSE_SOLVERS = frozenset({"osqp", "clarabel", "scs", "piqp", "highs"})


def max_violation(build: QPBuild, x: FloatArray) -> float:
    """The largest amount by which ``x`` breaks a constraint or bound of ``build``."""
    p = build.problem
    worst = float(np.max(p.G @ x - p.h, initial=0.0))
    worst = max(worst, float(np.max(p.lb - x, initial=0.0)), float(np.max(x - p.ub, initial=0.0)))
    if p.A is not None:
        worst = max(worst, float(np.max(np.abs(p.A @ x - p.b), initial=0.0)))
    return worst


def _solver_options(solver: str, eps: float) -> dict[str, Any]:
    if solver == "osqp":
        return {"eps_abs": eps, "eps_rel": eps, "polishing": True, "max_iter": 200_000}
    if solver == "clarabel":
        return {"tol_gap_abs": eps, "tol_gap_rel": eps, "tol_feas": eps}
    return {}


def solve_qp(
    build: QPBuild, solver: str = "osqp", eps: float = 1e-9, initvals: FloatArray | None = None
):
    """Solve ``build``; raise :class:`SolverFailed` if the solver fails or is inaccurate.

    Returns the qpsolvers Solution (``.x`` the optimum).
    """
    problem = build.problem
    if solver in SPARSE_SOLVERS:
        from scipy.sparse import csc_matrix

        problem = qpsolvers.Problem(
            csc_matrix(problem.P),
            problem.q,
            csc_matrix(problem.G),
            problem.h,
            csc_matrix(problem.A),
            problem.b,
            problem.lb,
            problem.ub,
        )
    options = _solver_options(solver, eps)
    try:
        with warnings.catch_warnings():  # a failure is reported below, as SolverFailed
            warnings.simplefilter("ignore", UserWarning)
            # OSQP announces a future change of its own default; it does not concern us.
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            sol = qpsolvers.solve_problem(problem, solver=solver, initvals=initvals, **options)
    except Exception as err:  # a backend's own error: report it as ours, with the problem
        status = f"raised {type(err).__name__}: {err}"
        raise SolverFailed(build.problem, None, solver, status) from err
    if not sol.found or sol.x is None:
        raise SolverFailed(build.problem, sol, solver, _status(sol))
    worst = max_violation(build, sol.x)
    if worst > CHECK_TOL:
        status = f"inaccurate: a constraint broken by {worst:.3g}"
        raise SolverFailed(build.problem, sol, solver, status)
    return sol


def _status(sol) -> str:
    info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
    if info is not None and hasattr(info, "status"):
        return f"status {info.status!r} after {getattr(info, 'iter', '?')} iterations"
    return "no solution found"


class QPController(Controller):
    """The QP controller behind the same interface as the reactive one.

    ``record``, if a list, collects every QP built (for tests and reports). The controller
    keeps its own estimate of the arm's joints (the IK branch of the
    measured wrist centre nearest the last estimate), whose pinocchio Jacobian enters the
    QP. The gripper command is the wrist centre the QP's joint speeds reach to first order,
    ``r_gb + J_arm q_dot dt``. On a solver failure it falls back safely: the base command
    becomes zero, the reference stops, the arm holds; the count is in the trace.
    """

    def __init__(
        self, problem: Problem, settings: QPSettings | None = None, record: list | None = None
    ) -> None:
        self.problem = problem
        self.settings = problem.qp if settings is None else settings
        self.body = WholeBody(problem.robot.puma())
        self.puma = self.body.puma
        self.q = Q_NOMINAL.copy()
        self.failures = 0
        self.solves = 0  # QPs posed (base and arm ticks); failures counts those that failed
        self.last_failure = ""
        self.solve_time = 0.0
        self._x: FloatArray | None = None
        self.record = record  # if a list, every QPBuild solved is appended to it

    def _joints(self, r_gb: FloatArray) -> FloatArray:
        q123, ok = self.puma.ik_wrist_nearest((self.puma.shoulder + r_gb)[None], self.q[None])
        if ok[0]:
            self.q = np.r_[q123[0], self.q[3:]]
        return self.q

    def _state(
        self,
        s: float,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        v_b: FloatArray,
        dt: float,
        hold: float | None,
    ) -> QPState:
        p = self.problem
        q = self._joints(r_gb)
        J = self.body.jacobian(self.body.configuration(np.zeros(3), q))[:3, 3:]
        r_dg = p.path.position(s)
        offsets = tuple(
            (float(o.distance), o.away[:2]) for o in (ob.offset(r_b_hat) for ob in p.obstacles)
        )
        return QPState(
            dt=dt,
            hold=hold,
            r_dg=r_dg,
            dr_ds=p.path.derivative(s),
            r_gb=np.asarray(r_gb, dtype=np.float64),
            e=r_dg - np.r_[r_b_hat, 0.0] - r_gb,
            q=q,
            J_arm=J,
            b_hat=np.asarray(r_b_hat, dtype=np.float64),
            v_b=np.asarray(v_b[:2], dtype=np.float64),
            offsets=offsets,
            v0=float(p.nominal_speed(s)),
        )

    def _solve(self, state: QPState) -> FloatArray | None:
        build = build_qp(state, self.problem, self.settings, self.puma.qd_max)
        if self.record is not None:
            self.record.append(build)
        t0 = time.perf_counter()
        self.solves += 1
        try:
            sol = solve_qp(build, self.settings.solver, self.settings.eps, self._x)
        except SolverFailed as err:
            self.failures += 1
            self.last_failure = str(err)
            return None
        finally:
            self.solve_time += time.perf_counter() - t0
        self._x = sol.x
        return sol.x

    def base_command(self, s: float, r_b_hat: FloatArray, r_gb: FloatArray) -> BaseCommand:
        p = self.problem
        hold = 1.0 / p.rates.base_hz
        state = self._state(s, r_b_hat, r_gb, np.zeros(3), 1.0 / p.rates.arm_hz, hold)
        x = self._solve(state)
        v = np.zeros(3) if x is None else np.r_[x[VB], 0.0]  # fallback: hold the base
        nan = np.full(3, np.nan)  # the QP has no separate behaviours
        return BaseCommand(v, nan, nan, False)

    def arm_command(
        self, s: float, r_b_hat: FloatArray, r_gb: FloatArray, v_b: FloatArray, dt: float
    ) -> ArmCommand:
        state = self._state(s, r_b_hat, r_gb, v_b, dt, None)
        x = self._solve(state)
        r_dgb = state.r_dg - np.r_[r_b_hat, 0.0]
        coordination = float(laws.coordination_factor(r_dgb, self.problem.bands))
        if x is None:  # safe fallback: the reference stops, the arm holds
            return ArmCommand(0.0, s, coordination, state.r_gb.copy())
        s_dot = float(x[SDOT])
        target = state.r_gb + (state.J_arm @ x[QD]) * dt
        return ArmCommand(s_dot, min(s + s_dot * dt, self.problem.path.s_end), coordination, target)

    def diagnostics(self) -> dict[str, float]:
        """Per-tick columns for the trace: QPs posed and solver failures so far."""
        return {"qp_solves": float(self.solves), "qp_failures": float(self.failures)}
