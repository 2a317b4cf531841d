"""The QP controller's limits: the paper's requirements as constraints, one object each.

A :class:`Limit` gives, at a tick, its rows ``G x <= h`` as a :class:`Constraint` (None
when it does not apply at this tick: the base's limits at arm ticks, where the base
velocity is the command in force) and bounds on the variables as a :class:`Box`. Each
barrier ``g`` (>= 0 where the requirement holds) may shrink by at most ``alpha dt`` of
itself per tick, ``g_next >= (1 - alpha dt) g``, linearised at the current state:

- :class:`UpperBand`, ``d(r_gb) <= R_max``: through the tangent plane of a sphere shrunk
  by ``delta^2 / (2 R_max)``, delta the most the gripper can move in a tick, so that the
  true (curved) bound holds, not only its linearisation;
- :class:`LowerBand`, ``rho(r_gb) >= R_min``: through the tangent plane (outside a
  cylinder a tangent half-space is exact);
- :class:`JointPositionLimit`: the Puma's joint ranges;
- :class:`ObstacleBarrier`, one per obstacle: its R_L from its closest point (walls and
  polygons too) plus a margin for what the controller cannot see
  (:func:`obstacle_margin`); the base command is held for a base period, over which the
  straight-line motion must keep the half-plane;
- :class:`EscapeSpeed` (``[qp] escape``): eq. (6) carried into the QP, the base along an
  obstacle's tangent at ``kappa V_max`` at least where the loop has stalled at its barrier;
- :class:`SpeedPolygon`: ``|v_b| <= V_max`` as a polygon inside the disc;
- :class:`JointSpeedLimit`, :class:`YawRateLimit`, :class:`ProgressLimit`: bounds on the
  joint speeds, the yaw rate, and ``0 <= s_dot <= v0 / |r'_dg|``.

A limit of one's own is a subclass with a ``name`` and a ``constraint``; pass it to
:class:`~mmopt.control.qp.controller.QPController` with the others (notebook 03).
"""

from __future__ import annotations

import math
from typing import Generic, NamedTuple, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from mmopt import laws
from mmopt.control.qp.state import N_VARS, VB, YAW, Layout, QPState
from mmopt.geometry import FloatArray
from mmopt.params import QPSettings
from mmopt.problem import Problem
from mmopt.robot.puma560 import Q_MAX, Q_MIN

#: What a limit's rows hold: numpy arrays (the tick's QP), or CasADi symbols (the
#: ``*_expr`` forms the compiled build is made of).
T = TypeVar("T")


class Constraint(NamedTuple, Generic[T]):
    """Rows ``G x <= h``: G (m, n), h (m,)."""

    G: T
    h: T


class Box(NamedTuple, Generic[T]):
    """Bounds ``lower <= x <= upper`` (n,) each, -inf/inf where a limit leaves a variable."""

    lower: T
    upper: T

    @classmethod
    def on(
        cls,
        index: int | slice,
        lower: FloatArray | float,
        upper: FloatArray | float,
        n: int = N_VARS,
    ) -> Box[FloatArray]:
        """A box on the variables ``index`` only, of a QP of ``n`` variables."""
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        lo[index], hi[index] = lower, upper
        return Box(lo, hi)


class Limit:
    """A requirement of the QP: rows, variable bounds, or both, at each tick. A subclass
    overrides :meth:`constraint`, :meth:`box` or both."""

    #: The limit's name; its rows are named ``name`` or ``name[k]`` in a built QP.
    name: str = "limit"

    def constraint(self, state: QPState) -> Constraint | None:
        """The limit's rows at ``state`` (None: none at this tick)."""
        return None

    def box(self, state: QPState) -> Box | None:
        """The limit's bounds on the variables at ``state`` (None: none)."""
        return None

    def constraint_expr(self, state) -> Constraint | None:
        """:meth:`constraint` as CasADi expressions of a symbolic state (the same maths),
        for the compiled QP (:mod:`.compiled`). A subclass that overrides
        :meth:`constraint` without this is built by :meth:`constraint` instead."""
        return None

    def box_expr(self, state) -> Box | None:
        """:meth:`box` as CasADi expressions of a symbolic state (as :meth:`constraint_expr`)."""
        return None


def _row(index: int | slice, coeffs: FloatArray | float, n: int) -> FloatArray:
    c = np.zeros((1, n))
    c[0, index] = coeffs
    return c


def _base_rows(coeffs: FloatArray, state: QPState) -> FloatArray:
    """Rows (m, n) on the base variables of the driven point's velocity's ``coeffs``
    (m, 2): the coefficients themselves on a holonomic base, through ``base_map`` on a
    differential one."""
    rows = np.zeros((len(coeffs), Layout.of(state).n))
    if state.base_map is None:
        rows[:, VB] = coeffs
    else:
        rows[:, :3] = coeffs @ state.base_map
    return rows


def _base_rows_expr(coeffs, state):
    """:func:`_base_rows` of CasADi coefficients (rows of the compiled QP)."""
    import casadi as ca

    coeffs = ca.SX(coeffs)
    rows = ca.SX.zeros(coeffs.shape[0], Layout.of(state).n)
    if state.base_map is None:
        rows[:, VB] = coeffs
    else:
        rows[:, :3] = coeffs @ state.base_map
    return rows


def spectral_norm(J: FloatArray) -> float:
    """The largest singular value of ``J`` (3, n): the square root of the largest
    eigenvalue of the symmetric 3x3 ``J J'``, in closed form (Smith's trigonometric
    formula; what ``np.linalg.norm(J, 2)`` gives, without an SVD each tick)."""
    (a, b, c), (_, d, e), (_, _, f) = (J @ J.T).tolist()
    if b * b + c * c + e * e == 0.0:
        return math.sqrt(max(a, d, f, 0.0))
    largest = _smith_largest((a, b, c, d, e, f), math, lambda x: min(1.0, max(-1.0, x)))
    return math.sqrt(max(largest, 0.0))


def spectral_norm_expr(J):
    """:func:`spectral_norm` as a CasADi expression of ``J`` (the compiled QP's)."""
    import casadi as ca

    S = J @ J.T
    a, b, c, d, e, f = S[0, 0], S[0, 1], S[0, 2], S[1, 1], S[1, 2], S[2, 2]
    clip = lambda x: ca.fmin(1.0, ca.fmax(-1.0, x))  # noqa: E731
    largest = _smith_largest((a, b, c, d, e, f), ca, clip)
    diagonal = ca.fmax(ca.fmax(a, d), ca.fmax(f, 0.0))
    return ca.sqrt(ca.fmax(ca.if_else(b * b + c * c + e * e == 0.0, diagonal, largest), 0.0))


def _smith_largest(entries, ops, clip):
    """The largest eigenvalue of the symmetric ``[[a b c] [b d e] [c e f]]`` with an
    off-diagonal part (Smith's formula), in the arithmetic of ``ops`` (``math`` for
    floats, ``casadi`` for expressions) and ``clip`` (to [-1, 1])."""
    a, b, c, d, e, f = entries
    off = b * b + c * c + e * e
    mean = (a + d + f) / 3.0
    spread = ops.sqrt(((a - mean) ** 2 + (d - mean) ** 2 + (f - mean) ** 2 + 2.0 * off) / 6.0)
    a, d, f = (a - mean) / spread, (d - mean) / spread, (f - mean) / spread
    b, c, e = b / spread, c / spread, e / spread
    half_det = (a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)) / 2.0
    angle = ops.acos(clip(half_det)) / 3.0
    return mean + 2.0 * spread * ops.cos(angle)


def _row_expr(index: int | slice, coeffs, n: int):
    """:func:`_row` of CasADi coefficients (a row of the compiled QP)."""
    import casadi as ca

    row = ca.SX.zeros(1, n)
    row[0, index] = coeffs
    return row


def _box_expr(index: int | slice, lower, upper, n: int) -> Box:
    """:meth:`Box.on` of CasADi bounds (a box of the compiled QP)."""
    import casadi as ca

    lo, hi = ca.SX(ca.DM(np.full(n, -np.inf))), ca.SX(ca.DM(np.full(n, np.inf)))
    lo[index], hi[index] = lower, upper
    return Box(lo, hi)


class UpperBand(Limit):
    """The spherical upper band ``d(r_gb) <= R_max`` (module docstring).

    Args:
        r_max: R_max [m]. alpha: the barrier's rate [1/s].
        qd_max: The joint speed limits [rad/s] (the most the gripper moves in a tick).
        yaw_rate_max: The yaw-rate bound [rad/s].
    """

    name = "band_upper"

    def __init__(self, r_max: float, alpha: float, qd_max: FloatArray, yaw_rate_max: float):
        self.r_max, self.alpha = r_max, alpha
        self.qd_norm, self.yaw_rate_max = float(np.linalg.norm(qd_max)), yaw_rate_max

    def constraint(self, state: QPState) -> Constraint:
        r = state.r_gb
        d = math.hypot(r[0], r[1], r[2])
        speed = spectral_norm(state.J_arm) * self.qd_norm + self.yaw_rate_max * d
        delta = speed * state.dt
        r_eff = self.r_max - delta**2 / (2.0 * self.r_max)
        lay = Layout.of(state)
        row = _row(lay.qd, (r / d) @ state.J_arm, lay.n)
        return Constraint(row, np.array((self.alpha * (r_eff - d),)))

    def constraint_expr(self, state) -> Constraint:
        import casadi as ca

        r = state.r_gb
        d = ca.norm_2(r)
        speed = spectral_norm_expr(state.J_arm) * self.qd_norm + self.yaw_rate_max * d
        delta = speed * state.dt
        r_eff = self.r_max - delta**2 / (2.0 * self.r_max)
        lay = Layout.of(state)
        row = _row_expr(lay.qd, (r / d).T @ state.J_arm, lay.n)
        return Constraint(row, self.alpha * (r_eff - d))


class LowerBand(Limit):
    """The cylindrical lower band ``rho(r_gb) >= R_min`` (module docstring)."""

    name = "band_lower"

    def __init__(self, r_min: float, alpha: float) -> None:
        self.r_min, self.alpha = r_min, alpha

    def constraint(self, state: QPState) -> Constraint:
        r = state.r_gb
        rho = math.hypot(r[0], r[1])
        J, lay = state.J_arm, Layout.of(state)
        row = _row(lay.qd, (J[0] * (-r[0] / rho)) - J[1] * (r[1] / rho), lay.n)
        return Constraint(row, np.array((self.alpha * (rho - self.r_min),)))

    def constraint_expr(self, state) -> Constraint:
        import casadi as ca

        r, J = state.r_gb, state.J_arm
        rho = ca.hypot(r[0], r[1])
        lay = Layout.of(state)
        row = _row_expr(lay.qd, J[0, :] * (-r[0] / rho) - J[1, :] * (r[1] / rho), lay.n)
        return Constraint(row, self.alpha * (rho - self.r_min))


class JointPositionLimit(Limit):
    """The arm's joint ranges (the Puma's by default), as barriers: rows
    ``joint<j>_max``, ``joint<j>_min``."""

    name = "joint"

    def __init__(self, alpha: float, q_min: ArrayLike = Q_MIN, q_max: ArrayLike = Q_MAX):
        self.alpha = alpha
        self.q_min, self.q_max = np.asarray(q_min), np.asarray(q_max)
        n = len(self.q_min)
        lay = Layout(n)
        G = np.zeros((2 * n, lay.n))
        G[0::2, lay.qd] = np.eye(n)
        G[1::2, lay.qd] = -np.eye(n)
        self._G = G
        self.rows = tuple(f"joint{j + 1}_{end}" for j in range(n) for end in ("max", "min"))

    def constraint(self, state: QPState) -> Constraint:
        h = np.empty(len(self._G))
        h[0::2] = self.alpha * (self.q_max - state.q)
        h[1::2] = self.alpha * (state.q - self.q_min)
        return Constraint(self._G, h)

    def constraint_expr(self, state) -> Constraint:
        import casadi as ca

        h = ca.SX.zeros(len(self._G))
        h[0::2] = self.alpha * (ca.DM(self.q_max) - state.q)
        h[1::2] = self.alpha * (state.q - ca.DM(self.q_min))
        return Constraint(self._G, h)


def obstacle_margin(problem: Problem) -> float:
    """The margin added to R_L for what the controller cannot see [m]: the odometry's age
    (V_max / odometry_hz), the base's velocity lag it assumes (2 V_max ``[qp] base_lag``)
    and three standard deviations of the odometry noise it assumes
    (``[qp] odometry_noise``). Never the simulator's ``[sim]``: the plant's truth."""
    v, qp = problem.gains.v_max, problem.qp
    return v / problem.rates.odometry_hz + 2.0 * v * qp.base_lag + 3.0 * qp.odometry_noise


class ObstacleBarrier(Limit):
    """Obstacle ``index`` kept beyond ``r_l + margin`` [m] by the base, at base ticks
    (module docstring): ``-away . v_b <= min(alpha, 1/T_hold) (distance - r_l - margin)``."""

    def __init__(self, index: int, r_l: float, margin: float, alpha: float) -> None:
        self.index, self.r_l, self.margin, self.alpha = index, r_l, margin, alpha
        self.name = f"obstacle[{index}]"

    def constraint(self, state: QPState) -> Constraint | None:
        if state.hold is None:
            return None
        dist, away = state.offsets[self.index]
        rate = min(self.alpha, 1.0 / state.hold)
        row = _base_rows(-np.asarray(away)[None], state)
        return Constraint(row, np.array([rate * (dist - self.r_l - self.margin)]))

    def constraint_expr(self, state) -> Constraint | None:
        import casadi as ca

        if state.hold is None:
            return None
        dist, away = state.offsets[self.index]
        rate = ca.fmin(self.alpha, 1.0 / state.hold)
        row = _base_rows_expr(-away.T, state)
        return Constraint(row, rate * (dist - self.r_l - self.margin))


class EscapeSpeed(Limit):
    """Eq. (6) carried into the QP, at base ticks: ``t . v_b >= speed |t|``, ``t`` the
    state's ``escape`` direction (an obstacle's unit tangent where the loop has stalled at
    its barrier; zeros otherwise, the row then ``0 <= 0``). The base moves along the
    obstacle at ``speed`` at least, as eq. (6) moves it perpendicular to ``v_ba``: a
    one-step QP with hard barrier rows otherwise holds still at such a boundary
    equilibrium."""

    name = "escape"

    def __init__(self, speed: float) -> None:
        self.speed = float(speed)

    def constraint(self, state: QPState) -> Constraint | None:
        if state.hold is None or state.escape is None:
            return None
        t = np.asarray(state.escape, dtype=np.float64)
        h = -self.speed * math.hypot(t[0], t[1])
        return Constraint(_base_rows(-t[None], state), np.array([h]))

    def constraint_expr(self, state) -> Constraint | None:
        import casadi as ca

        if state.hold is None or state.escape is None:
            return None
        t = state.escape
        return Constraint(_base_rows_expr(-t.T, state), -self.speed * ca.norm_2(t))


class SpeedPolygon(Limit):
    """``|v_b| <= V_max``: a polygon of ``sides`` inside the disc at base ticks (rows
    ``speed[k]``), and on a holonomic base the box ``|v_bx|, |v_by| <= V_max`` always. On a
    differential base ``v_b`` is the driven point's velocity (``base_map`` times the base
    variables): the same polygon, through the map."""

    name = "speed"

    def __init__(
        self, v_max: float, sides: int, joints: int = 6, differential: bool = False
    ) -> None:
        self.v_max, self.sides, self.differential = v_max, sides, differential
        angles = [2.0 * math.pi * (k + 0.5) / sides for k in range(sides)]
        self._coeffs = np.array([(math.cos(t), math.sin(t)) for t in angles])
        n = Layout(joints).n
        G = np.zeros((sides, n))
        G[:, VB] = self._coeffs
        self._G, self._h = G, np.full(sides, v_max * math.cos(math.pi / sides))
        self._box = None if differential else Box.on(VB, -v_max, v_max, n)
        self.rows = tuple(f"speed[{k}]" for k in range(sides))

    def constraint(self, state: QPState) -> Constraint | None:
        if state.hold is None:
            return None
        if state.base_map is None:
            return Constraint(self._G, self._h)
        return Constraint(_base_rows(self._coeffs, state), self._h)

    def constraint_expr(self, state) -> Constraint | None:
        if state.hold is None or state.base_map is None:
            return self.constraint(state)  # the rows depend on the tick's kind only
        return Constraint(_base_rows_expr(self._coeffs, state), self._h)

    def box(self, state: QPState) -> Box | None:
        return self._box

    box_expr = box  # a constant box


class WheelLimit(Limit):
    """A differential base's own limits: ``|v| <= speed_max`` forward [m/s] and
    ``|omega| <= turn_rate_max`` [rad/s] (inf: none)."""

    name = "wheels"

    def __init__(self, speed_max: float, turn_rate_max: float, joints: int = 6) -> None:
        lo, hi = np.full(Layout(joints).n, -np.inf), np.full(Layout(joints).n, np.inf)
        lo[0], hi[0] = -speed_max, speed_max
        lo[YAW], hi[YAW] = -turn_rate_max, turn_rate_max
        self._box = Box(lo, hi)

    def box(self, state: QPState) -> Box:
        return self._box

    box_expr = box  # a constant box


class JointSpeedLimit(Limit):
    """``|q_dot| <= qd_max`` [rad/s]."""

    name = "joint_speed"

    def __init__(self, qd_max: FloatArray) -> None:
        lay = Layout(len(qd_max))
        self._box = Box.on(lay.qd, -np.asarray(qd_max), np.asarray(qd_max), lay.n)

    def box(self, state: QPState) -> Box:
        return self._box

    box_expr = box  # a constant box


class YawRateLimit(Limit):
    """``|yaw_rate| <= yaw_rate_max`` [rad/s]."""

    name = "yaw_rate"

    def __init__(self, yaw_rate_max: float, joints: int = 6) -> None:
        self._box = Box.on(YAW, -yaw_rate_max, yaw_rate_max, Layout(joints).n)

    def box(self, state: QPState) -> Box:
        return self._box

    box_expr = box  # a constant box


class ProgressLimit(Limit):
    """``0 <= s_dot <= v0 / |r'_dg|``: the reference at most at eq. (10)'s nominal speed."""

    name = "progress"

    def box(self, state: QPState) -> Box:
        lay = Layout.of(state)
        top = state.v0 / max(state.path_speed, laws.MIN_PATH_SPEED)
        return Box.on(lay.sdot, 0.0, top, lay.n)

    def box_expr(self, state) -> Box:
        import casadi as ca

        lay = Layout.of(state)
        top = state.v0 / ca.fmax(state.path_speed, laws.MIN_PATH_SPEED)
        return _box_expr(lay.sdot, 0.0, top, lay.n)


def default_limits(
    problem: Problem,
    settings: QPSettings,
    qd_max: FloatArray,
    q_min: ArrayLike = Q_MIN,
    q_max: ArrayLike = Q_MAX,
) -> list[Limit]:
    """The controller's limits for ``problem`` (module docstring), in the QP's row order,
    for an arm with the joint limits given (the Puma's by default; its joint count is
    ``len(qd_max)``). A differential base takes :class:`WheelLimit` for the yaw rate's."""
    a = settings.alpha
    margin = obstacle_margin(problem)
    joints = len(qd_max)
    robot = problem.robot
    differential = robot.base == "differential"
    if differential:  # (the polygon on the driven point bounds the turn rate by V_max / l_x)
        turn = problem.gains.v_max / robot.lead_xy()[0]
        if robot.turn_rate_max is not None:
            turn = min(turn, robot.turn_rate_max)
        speed = math.inf if robot.base_speed_max is None else robot.base_speed_max
        base: Limit = WheelLimit(speed, turn, joints)
    else:
        turn = settings.yaw_rate_max
        base = YawRateLimit(turn, joints)
    return [
        UpperBand(problem.bands.r_max, a, qd_max, turn),
        LowerBand(problem.bands.r_min, a),
        JointPositionLimit(a, q_min, q_max),
        *(ObstacleBarrier(k, problem.field.r_l, margin, a) for k in range(len(problem.obstacles))),
        *([EscapeSpeed(problem.escape.kappa * problem.gains.v_max)] if settings.escape else []),
        SpeedPolygon(problem.gains.v_max, settings.sides, joints, differential),
        JointSpeedLimit(qd_max),
        base,
        ProgressLimit(),
    ]
