"""The MPC's horizon as one QP: its decisions, the linearised dynamics that carry them to
the states, the constraints and the cost, built once with CasADi and evaluated each tick.

Stages ``k = 0 .. H-1`` last ``h_0`` (one arm tick: the stage the robot executes) then
``[mpc] step``. Over stage k the decisions are the free joints' speeds ``qd_k`` [rad/s] and
the path's rate ``sigma_k`` [1/s]; the base commands ``c_1 .. c_J`` (2,) [m/s] are held for
a base period each (the problem's base rate), ``c_0`` being the command in force; stage k
sees their time-weighted mean ``cbar_k = sum_j W_kj c_j`` (``W``: the stage's overlap with
each period, a parameter: where the next base tick falls moves from tick to tick). The
states at each stage's end are affine in the decisions (the condensed form: no state
variables): the joints ``q_{k+1} = q_k + h_k qd_k``; the gripper from the shoulder
``p_{k+1} = p_k + h_k J qd_k`` (world axes, a holonomic base keeping heading 0; ``J`` the
gripper's Jacobian at the joints' estimate now); ``s_{k+1} = s_k + h_k sigma_k``; the base,
whose velocity follows its command by a first-order lag ``tau`` (``[mpc] base_lag``),
integrated exactly over each stage (:func:`lag_response`):

    v_{k+1} = a_k v_k + (1 - a_k) cbar_k,   b_{k+1} = b_k + beta_k v_k + (h_k - beta_k) cbar_k

with ``a_k = exp(-h_k / tau)``, ``beta_k = tau (1 - a_k)`` (``tau = 0``: ``v = cbar``).

The cost is contouring: ``w_track`` times the gripper's distance from the path's
linearisation at each stage's end, ``r_dg(sbar) + r'(sbar) (s_k - sbar_k) - (b_k, 0) - p_k``
(``sbar`` the last plan's s there, ``r'`` a secant over the trust region ahead:
:meth:`~mmopt.control.mpc.controller.MPCController._secants`); minus ``w_progress`` times the
mean over the stages of the path reached, ``|r'| s_k`` (early progress worth more than
late); plus ``w_arm |qd|^2``, ``w_base |c|^2`` and the slacks' weights. The constraints at
every stage's end (the QP controller's, over the horizon): the upper band ``|p| <= R_max``
and the lower ``|p_xy| >= R_min`` (eq. 14) linearised about the last plan (the lower band's
tangent half-plane lies inside it; the upper band's plane is the sphere's outer
linearisation, off by ``|p_t|^2 / 2 R`` across it, which ``[mpc] margin`` covers); each
obstacle's ``R_L`` for the base, linearised likewise (the distance to a convex obstacle is
convex: the half-plane lies outside the R_L disc), at each stage's end and, so that the
base cannot cross a corner of the disc between two stage ends (a lagging base curves
there), at each stage's midpoint; the base commands inside the speed
polygon (``[qp] sides``); the joints' ranges and speeds; ``0 <= sigma``, ``s <= s_end``, and
``s_k`` at most :data:`TRUST` of path ahead of ``sbar_k``. Softened, with a heavy weight:
the bands and R_L within their margin (never beyond it), and the acceleration limits (the
joints' ``qdd_max``; the base's ``[mpc] base_accel``, on the lag's acceleration
``(cbar_k - v_k) / tau``, or without a lag on each command's change over a period).

The QP is dense (a hundred variables, a few hundred rows), built in CasADi's matrix
expressions (MX: a few dozen dense products a tick, whatever the horizon), its data
compiled (:func:`mmopt.native.native`) and solved by DAQP in the same call
(:attr:`HorizonQP.solve`), or handed to OSQP or a qpsolvers backend
(:attr:`HorizonQP.data`).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from mmopt.geometry import FloatArray
from mmopt.native import native

#: The path's rate is boxed to this [1/s] (the tracking weight binds long before).
SIGMA_MAX = 10.0
#: How far along the path [m] a stage's s may run ahead of the last plan's (the trust
#: region of the path's linearisation: its error is about curvature x TRUST^2 / 2; behind
#: the last plan it is free, so the reference can always wait for the gripper).
TRUST = 0.05
#: The path's rate's own weight, which keeps the QP strictly convex [s^2].
SIGMA_WEIGHT = 1e-6
#: The weight of a slack (quadratic, and as much again linear): the plan enters a band's
#: or an obstacle's margin only where the state leaves it no choice (the base's command in
#: force carrying it there before the next base tick), never beyond the margin; and it
#: exceeds the base's acceleration limit only where the bands or R_L would break.
SLACK_WEIGHT = 1e6


class Shape(NamedTuple):
    """The horizon's sizes: stages, free joints, obstacles, base periods (free commands)."""

    stages: int
    joints: int
    obstacles: int
    periods: int

    @property
    def stage_vars(self) -> int:
        """Per stage: the joint speeds qd and the path's rate sigma."""
        return self.joints + 1

    @property
    def n(self) -> int:
        """The QP's variables: every stage's, the free base commands c_1 .. c_J, then the
        three slacks (:func:`slack_index`)."""
        return self.stages * self.stage_vars + 2 * self.periods + 3


class Index(NamedTuple):
    """Where stage k's decisions lie in the QP's variables."""

    qd: slice
    sigma: int


def stage_index(shape: Shape, k: int) -> Index:
    """The variables of stage ``k`` (:class:`Index`)."""
    n, o = shape.joints, k * shape.stage_vars
    return Index(slice(o, o + n), o + n)


def slack_index(shape: Shape) -> slice:
    """The slacks: how far into its margin the plan goes at the bands [m], at the
    obstacles [m], and by how much its base exceeds its acceleration limit [m/s]."""
    return slice(shape.n - 3, shape.n)


def command_index(shape: Shape, j: int) -> slice:
    """The base command ``c_j`` (j = 1 .. periods) in the QP's variables."""
    o = shape.stages * shape.stage_vars + 2 * (j - 1)
    return slice(o, o + 2)


class Constants(NamedTuple):
    """What the horizon's QP is built with once: stage lengths [s], the lag [s], the
    weights, the bands less the margin [m], R_L plus the margin [m], the margin [m], the
    speed polygon, the joint limits (free joints: speeds, accelerations, ranges), the
    base's acceleration limit [m/s^2] (0: none), the base period [s] and the path's end;
    on a differential base its driven point ``lead`` (l_x, l_y) [m] and its wheels' speed
    [m/s] and turn-rate [rad/s] limits (None: a holonomic base)."""

    h: tuple[float, ...]
    tau: float
    w_track: float
    w_progress: float
    w_arm: float
    w_base: float
    r_max: float
    r_min: float
    r_l: float
    margin: float
    v_max: float
    sides: int
    qd_max: tuple[float, ...]
    qdd_max: tuple[float, ...]
    base_accel: float
    base_period: float
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    s_end: float
    lead: tuple[float, float] | None = None
    speed_max: float = math.inf
    turn_max: float = math.inf


class Parameters(NamedTuple):
    """A tick's values (the QP's parameters), for :func:`pack`.

    Attributes:
        q0: The free joints' estimate now (n,). J: The gripper's Jacobian over them (3, n).
        p0: The gripper from the shoulder now (3,) [m]. s0: The path parameter now.
        b0, v0: The base's estimated position and velocity now (2,) [m], [m/s].
        c0: The base command in force (2,) [m/s].
        qd_last: The joint speeds the last tick executed (n,) [rad/s].
        W: Each stage's share of each command (H, periods + 1), column 0 for c0.
        r, t: The path's point and derivative at the last plan's s, per stage end (H, 3).
        sbar: That s (H,).
        n_up: The upper band's normal at the last plan's gripper, per stage end (H, 3).
        n_low: The lower band's horizontal normal there (H, 2).
        away: Per obstacle, the unit direction from it at the last plan's base (K, H, 2).
        rhs: Per obstacle, R_L + margin - its distance there + away . bbar (K, H).
        zp: A differential base's turning of the gripper: ``z x pbar`` at each stage's
            start (H, 3) [m] (zeros on a holonomic base).
        wheels: The maps from the driven point's velocity to the wheels' ``(v, omega)``
            at the last plan's heading at each stage's start (H, 2, 2).
        theta0: The heading now [rad].
        away_mid, rhs_mid: ``away`` and ``rhs`` at the last plan's base at each stage's
            midpoint (K, H, 2), (K, H).
    """

    q0: FloatArray
    J: FloatArray
    p0: FloatArray
    s0: float
    b0: FloatArray
    v0: FloatArray
    c0: FloatArray
    qd_last: FloatArray
    W: FloatArray
    r: FloatArray
    t: FloatArray
    sbar: FloatArray
    n_up: FloatArray
    n_low: FloatArray
    away: FloatArray
    rhs: FloatArray
    zp: FloatArray
    wheels: FloatArray
    theta0: float
    away_mid: FloatArray
    rhs_mid: FloatArray


def parameter_sizes(shape: Shape) -> tuple[int, ...]:
    """The sizes of :class:`Parameters`' fields, flattened, in order."""
    H, n, K, J = shape
    sizes = (n, 3 * n, 3, 1, 2, 2, 2, n, H * (J + 1), 3 * H, 3 * H, H, 3 * H, 2 * H)
    return (*sizes, 2 * K * H, K * H, 3 * H, 4 * H, 1, 2 * K * H, K * H)


def pack(values: Parameters, out: FloatArray) -> None:
    """``values`` flattened into ``out`` in :func:`parameter_sizes`' order (row-major)."""
    i = 0
    for v in values:
        a = np.ravel(v)
        out[i : i + a.size] = a
        i += a.size


class HorizonQP(NamedTuple):
    """The horizon's QP for one shape and its constants, as CasADi functions of the
    packed :class:`Parameters`.

    Attributes:
        data: ``parameters -> (H, g, G, lo, hi)``: the dense QP ``min x'Hx/2 + g'x`` with
            rows ``lo <= G x <= hi`` (the variables' boxes are :attr:`lower`, :attr:`upper`).
        solve: ``parameters -> (x, worst)``: the QP solved by DAQP (CasADi's plugin) in
            the same call, and the most any row or bound of it is broken by at x (NaN or
            inf: no solution).
        plan: ``(parameters, x) -> (s (H,), p (H, 3), b (H, 2), theta (H,))`` (its one
            input the two end to end): the states at the stages' ends, row by row (theta:
            a differential base's heading; on a holonomic base the wheels' maps are
            zeros and it stays theta0).
        shape: Its sizes. lower, upper: The variables' boxes.
    """

    data: Any
    solve: Any
    plan: Any
    shape: Shape
    lower: FloatArray
    upper: FloatArray


def lag_response(
    h: tuple[float, ...], tau: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The base's positions and velocities at the stages' ends as linear maps of its mean
    command in each stage and of its velocity now, under the first-order lag ``tau`` [s]
    (module docstring): ``(Gb, gb, Gv, gv)``, ``b_k = b_0 + gb_k v_0 + sum_j Gb_kj cbar_j``
    and ``v_k = gv_k v_0 + sum_j Gv_kj cbar_j`` ((H, H) and (H,) each)."""
    H = len(h)
    Gb, gb, Gv, gv = np.zeros((H, H)), np.zeros(H), np.zeros((H, H)), np.zeros(H)
    # the recurrence run on unit inputs: each stage's cbar = 1 in turn, then v0 = 1
    for col in range(H + 1):
        b, v = 0.0, 1.0 if col == H else 0.0
        for k, hk in enumerate(h):
            cbar = 1.0 if k == col else 0.0
            if tau > 0.0:
                a = math.exp(-hk / tau)
                beta = tau * (1.0 - a)
                b, v = b + beta * v + (hk - beta) * cbar, a * v + (1.0 - a) * cbar
            else:
                b, v = b + hk * cbar, cbar
            if col == H:
                gb[k], gv[k] = b, v
            else:
                Gb[k, col], Gv[k, col] = b, v
    return Gb, gb, Gv, gv


def lag_midpoints(h: tuple[float, ...], tau: float) -> tuple[FloatArray, FloatArray]:
    """The base's positions at the stages' midpoints, as :func:`lag_response`'s:
    ``(Gm, gm)``, ``b_k = b_0 + gm_k v_0 + sum_j Gm_kj cbar_j`` at the middle of stage k
    (its mean command held over it)."""
    Gb, gb, Gv, gv = lag_response(h, tau)
    H = len(h)
    zero = np.zeros((1, H))
    Gb0, Gv0 = np.vstack((zero, Gb[:-1])), np.vstack((zero, Gv[:-1]))  # at each start
    gb0, gv0 = np.r_[0.0, gb[:-1]], np.r_[1.0, gv[:-1]]
    half = 0.5 * np.asarray(h)
    beta = tau * (1.0 - np.exp(-half / tau)) if tau > 0.0 else np.zeros(H)
    Gm = Gb0 + beta[:, None] * Gv0 + np.diag(half - beta)
    gm = gb0 + beta * gv0
    return Gm, gm


def build(shape: Shape, c: Constants) -> HorizonQP:
    """The horizon's QP over the decisions alone, the states written out as the
    dynamics' affine maps of them (the condensed form: module docstring), in CasADi's
    matrix expressions (MX): a few dozen dense products a tick, whatever the horizon."""
    import casadi as ca

    H, nv = shape.stages, shape.n
    sizes = parameter_sizes(shape)
    par = ca.MX.sym("p", sum(sizes))
    x = ca.MX.sym("x", nv)
    parts, i = [], 0
    for size in sizes:
        parts.append(par[i : i + size])
        i += size
    st = _condensed(shape, c, parts)
    Hess, g, speed = _cost(shape, c, st, x, parts)
    rows = _rows(shape, c, st, parts, speed)
    s0, ones_h = parts[3], ca.DM.ones(H, 1)
    Ms, Mp, Mb, Mth = st.Ms, st.Mp, st.Mb, st.Mth
    p_free, b_free, th_free = st.p_free, st.b_free, st.th_free
    G = ca.vertcat(*[ca.densify(m) for m, _, _ in rows])
    lo = ca.vertcat(*[ca.densify(ca.MX(v)) for _, v, _ in rows])
    hi = ca.vertcat(*[ca.densify(ca.MX(v)) for _, _, v in rows])
    Hess = ca.densify(Hess)
    g = ca.densify(g)
    data = ca.Function("mpc_horizon", [par], [Hess, g, G, lo, hi])
    states = ca.Function(
        "mpc_states",
        [par, x],
        [s0 * ones_h + Ms @ x, p_free + Mp @ x, b_free + Mb @ x, th_free + Mth @ x],
    )
    z = ca.MX.sym("z", par.numel() + nv)
    plan = ca.Function("mpc_plan", [z], list(states(z[: par.numel()], z[par.numel() :])))
    lower, upper = _bounds(shape, c)
    return HorizonQP(data, _daqp(data, lower, upper), plan, shape, lower, upper)


class _Condensed(NamedTuple):
    """The horizon's states as affine maps of the decisions x (``M @ x + free``, CasADi
    MX), and the selections of x (module docstring: the condensed form).

    Attributes:
        Sq, Ss, Sc: x's joint speeds (Hn), path rates (H) and base commands (2J).
        Mq: The joints' displacements (Hn). Mp, p_free: The gripper (3H). Ms: s - s0 (H).
        Mb, b_free: The base's positions at the stages' ends (2H).
        Mb_mid, b_mid_free: At the stages' midpoints (2H).
        CW, c_free: Each stage's mean base command (2H).
        Mv_w, v_w, Mom, om: A differential base's forward speeds and turn rates (H).
        Mth, th_free: Its headings at the stages' ends (H).
    """

    Sq: Any
    Ss: Any
    Sc: Any
    Mq: Any
    Mp: Any
    Ms: Any
    Mb: Any
    b_free: Any
    Mb_mid: Any
    b_mid_free: Any
    p_free: Any
    CW: Any
    c_free: Any
    Mv_w: Any
    v_w: Any
    Mom: Any
    om: Any
    Mth: Any
    th_free: Any


def _condensed(shape: Shape, c: Constants, parts: list[Any]) -> _Condensed:
    """The states of :class:`_Condensed` from the parameters' ``parts``
    (:func:`parameter_sizes`' order)."""
    import casadi as ca

    H, n, _, J = shape
    nv = shape.n
    Jf, p0, b0, v0, c0, W = parts[1], parts[2], parts[4], parts[5], parts[6], parts[8]
    zp, wheels, theta0 = parts[16:19]
    Jm = ca.reshape(Jf, n, 3).T  # (row-major (3, n) flattened)
    Wm = ca.reshape(W, J + 1, H).T  # (H, J + 1)
    # selections of x: the joint speeds (Hn), the path's rates (H), the commands (2J)
    eye = np.eye(nv)
    Sq = ca.DM(np.concatenate([eye[stage_index(shape, k).qd] for k in range(H)]))
    Ss = ca.DM(np.stack([eye[stage_index(shape, k).sigma] for k in range(H)]))
    Sc = ca.DM(eye[H * shape.stage_vars : H * shape.stage_vars + 2 * J])
    h = np.asarray(c.h)
    L = ca.DM(np.tril(np.ones((H, H))) * h[None, :])  # state k: inputs j <= k, times h_j
    Gb, gb, _, _ = lag_response(c.h, c.tau)
    ones_h = ca.DM.ones(H, 1)
    # the states: the joints, the gripper, s, the base (x, y per stage, end to end)
    Mq = ca.kron(L, ca.DM.eye(n)) @ Sq  # joint displacements (Hn, nv)
    Mp = ca.kron(L, Jm) @ Sq  # gripper displacements (3H, nv)
    Ms = L @ Ss  # s (H, nv)
    GW = ca.DM(Gb) @ Wm  # (H, J + 1): each stage end's base position per command
    Mb = ca.kron(GW[:, 1:], ca.DM.eye(2)) @ Sc  # (2H, nv)
    b_free = ca.kron(ones_h, b0) + ca.kron(ca.DM(gb), v0) + ca.kron(GW[:, 0], c0)
    Gm, gm = lag_midpoints(c.h, c.tau)
    GWm = ca.DM(Gm) @ Wm
    Mb_mid = ca.kron(GWm[:, 1:], ca.DM.eye(2)) @ Sc
    b_mid_free = ca.kron(ones_h, b0) + ca.kron(ca.DM(gm), v0) + ca.kron(GWm[:, 0], c0)
    p_free = ca.kron(ones_h, p0)
    # a differential base: the wheels' (v, omega) of each stage's mean command, at the last
    # plan's heading; the arm turns with the base, p moving by omega z x pbar
    CW = ca.kron(Wm[:, 1:], ca.DM.eye(2)) @ Sc  # each stage's mean command (2H, nv)
    c_free = ca.kron(Wm[:, 0], c0)
    A_w = ca.reshape(wheels, 4 * H, 1)
    rows_v = ca.vertcat(*[ca.horzcat(*[A_w[4 * k + j] for j in (0, 1)]) for k in range(H)])
    rows_w = ca.vertcat(*[ca.horzcat(*[A_w[4 * k + j] for j in (2, 3)]) for k in range(H)])
    blocks2 = ca.DM(np.kron(np.eye(H), np.ones((1, 2))))
    Av = blocks2 @ ca.diag(ca.vec(rows_v.T))  # (H, 2H): v_k = row k . cbar_k
    Aw = blocks2 @ ca.diag(ca.vec(rows_w.T))
    Mv_w, v_w = Av @ CW, Av @ c_free  # the wheels' forward speeds (H, nv), (H,)
    Mom, om = Aw @ CW, Aw @ c_free  # their turn rates
    ones_tri = ca.DM(np.tril(np.ones((H, H))))
    Mth = ones_tri @ ca.diag(ca.DM(h)) @ Mom  # the headings at the stages' ends
    th_free = theta0 * ones_h + ones_tri @ ca.diag(ca.DM(h)) @ om
    if c.lead is not None:
        Zb = ca.diag(zp) @ ca.DM(np.kron(np.eye(H), np.ones((3, 1))))  # (3H, H)
        turn = ca.kron(ones_tri, ca.DM.eye(3)) @ Zb @ ca.diag(ca.DM(h))
        Mp = Mp + turn @ Mom
        p_free = p_free + turn @ om
    return _Condensed(
        Sq, Ss, Sc, Mq, Mp, Ms, Mb, b_free, Mb_mid, b_mid_free, p_free, CW, c_free,
        Mv_w, v_w, Mom, om, Mth, th_free,
    )  # fmt: skip


def _cost(shape: Shape, c: Constants, st: _Condensed, x: Any, parts: list[Any]) -> tuple:
    """The contouring cost's Hessian and gradient in x, and ``|r'_dg(sbar_k)|`` (H,)."""
    import casadi as ca

    H = shape.stages
    eye = np.eye(shape.n)
    ones_h = ca.DM.ones(H, 1)
    s0, r, t, sbar = parts[3], parts[9], parts[10], parts[11]
    Ss, Sq, Sc, Ms, Mb, Mp, b_free, p_free = (
        st.Ss, st.Sq, st.Sc, st.Ms, st.Mb, st.Mp, st.b_free, st.p_free
    )  # fmt: skip
    Z = ca.DM(np.kron(np.eye(H), np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])))
    T = ca.diag(t) @ ca.DM(np.kron(np.eye(H), np.ones((3, 1))))  # (3H, H): t_k in block k
    # the contouring error e = a + E x
    E = T @ Ms - Z @ Mb - Mp
    a = r + T @ (s0 * ones_h - sbar) - Z @ b_free - p_free
    speed = ca.sqrt(ca.sum1(ca.reshape(t, 3, H) ** 2)).T  # |r'_dg(sbar_k)| (H,)
    reg = c.w_arm * ca.sumsqr(Sq @ x) + c.w_base * ca.sumsqr(Sc @ x)
    reg += SIGMA_WEIGHT * ca.sumsqr(Ss @ x) + SLACK_WEIGHT * ca.sumsqr(x[shape.n - 3 :])
    Hess = 2.0 * c.w_track * (E.T @ E) + ca.hessian(reg, x)[0]
    g = 2.0 * c.w_track * (E.T @ a) - (c.w_progress / H) * (Ms.T @ speed)
    g = g + ca.DM(SLACK_WEIGHT * eye[shape.n - 3 :].sum(0))
    return Hess, g, speed


def _base_accel_rows(
    shape: Shape, c: Constants, st: _Condensed, parts: list[Any], accel: Any
) -> list[tuple[Any, Any, Any]]:
    """The base's acceleration rows (``[mpc] base_accel``; none at 0): on a lagging base
    the lag's acceleration at each stage's start, without a lag each command's change
    over a base period; within the octagon inscribed in the disc, ``accel`` the slack."""
    import casadi as ca

    H, _, _, J = shape
    _, _, Gv, gv = lag_response(c.h, c.tau)
    v0, c0 = parts[5], parts[6]
    Sc, CW, c_free = st.Sc, st.CW, st.c_free
    rows: list[tuple[Any, Any, Any]] = []
    octagon = np.stack((np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)), -1)
    inside = math.cos(math.pi / 8)  # (the octagon inscribed in the disc)
    if c.base_accel > 0.0 and c.tau > 0.0:
        # the lag's acceleration at each stage's start, (cbar_k - v_k) / tau, its largest in
        # the stage
        V = ca.kron(ca.DM(np.r_[np.zeros((1, H)), Gv[:-1]]), ca.DM.eye(2))  # v_k per cbar
        v_free = ca.vertcat(v0, ca.kron(ca.DM(gv[:-1]), v0)) + V @ c_free
        Oct = ca.DM(np.kron(np.eye(H), octagon))
        bound = c.base_accel * c.tau * inside * ca.DM.ones(8 * H, 1)
        gap = Oct @ (CW - V @ CW) - accel[: 8 * H, :]
        rows.append((gap, -ca.inf * ca.DM.ones(8 * H, 1), bound - Oct @ (c_free - v_free)))
    elif c.base_accel > 0.0:
        # a base without lag: each command's change from the last within base_accel times a
        # base period (its mean acceleration over the period)
        Dc = ca.DM(np.kron(np.eye(J) - np.eye(J, k=-1), np.eye(2))) @ Sc
        Oct = ca.DM(np.kron(np.eye(J), octagon))
        first = ca.kron(ca.DM(np.eye(J)[:, :1]), ca.DM(octagon) @ c0)
        bound = c.base_accel * c.base_period * inside * ca.DM.ones(8 * J, 1)
        change = Oct @ Dc - accel[: 8 * J, :]
        rows.append((change, -ca.inf * ca.DM.ones(8 * J, 1), bound + first))
    return rows


def _rows(
    shape: Shape, c: Constants, st: _Condensed, parts: list[Any], speed: Any
) -> list[tuple[Any, Any, Any]]:
    """The horizon's rows ``(M, lo, hi)``, ``lo <= M x <= hi``: the bands, the joints'
    ranges, s's trust region and end, a differential base's wheels, the joints' and the
    base's accelerations, the obstacles, the speed polygon."""
    import casadi as ca

    H, n, K, J = shape
    eye = np.eye(shape.n)
    ones_h = ca.DM.ones(H, 1)
    h = np.asarray(c.h)
    q0, s0, qd_last = parts[0], parts[3], parts[7]
    sbar, n_up, n_low, away, rhs = parts[11:16]
    Sq, Sc, Mq, Mp, Ms, Mb, b_free, p_free = (
        st.Sq, st.Sc, st.Mq, st.Mp, st.Ms, st.Mb, st.b_free, st.p_free
    )  # fmt: skip
    Mv_w, v_w, Mom, om = st.Mv_w, st.v_w, st.Mom, st.om
    blocks2 = ca.DM(np.kron(np.eye(H), np.ones((1, 2))))
    blocks3 = ca.DM(np.kron(np.eye(H), np.ones((1, 3))))
    N_up = blocks3 @ ca.diag(n_up)
    N_low = blocks3 @ ca.diag(ca.vec(ca.vertcat(ca.reshape(n_low, 2, H), ca.DM.zeros(1, H))))
    band = ca.DM(eye[[shape.n - 3] * H])  # (H, nv): the band slack, in every row
    obstacle = ca.DM(eye[[shape.n - 2] * H])
    accel = ca.DM(eye[[shape.n - 1] * 8 * max(H, J)])
    rows: list[tuple[Any, Any, Any]] = [
        (N_up @ Mp - band, -ca.inf * ones_h, c.r_max - N_up @ p_free),
        (N_low @ Mp + band, c.r_min - N_low @ p_free, ca.inf * ones_h),
        # (a joint the estimate puts beyond its range may stay there, not go further)
        (
            Mq,
            ca.kron(ones_h, ca.fmin(ca.DM(c.q_min) - q0, 0)),
            ca.kron(ones_h, ca.fmax(ca.DM(c.q_max) - q0, 0)),
        ),
        (ca.diag(speed) @ Ms, -ca.inf * ones_h, TRUST + speed * (sbar - s0)),
        (Ms[H - 1, :], -ca.inf, c.s_end - s0),
    ]
    if c.lead is not None:  # the wheels' limits, at the last plan's headings
        for M, free, top in ((Mv_w, v_w, c.speed_max), (Mom, om, c.turn_max)):
            if math.isfinite(top):
                rows.append((M, -top - free, top - free))
    # the joints' accelerations: qd_k - qd_{k-1} within qdd_max times the stages' mean
    # length (qd_{-1}: the speeds the last tick executed)
    qdd = np.asarray(c.qdd_max)
    step_h = np.r_[h[0], 0.5 * (h[1:] + h[:-1])]
    D = ca.DM(np.kron(np.eye(H) - np.eye(H, k=-1), np.eye(n)))
    room = ca.DM(np.kron(step_h, qdd))
    first = ca.vertcat(qd_last, ca.DM.zeros((H - 1) * n))
    soft = ca.DM(eye[[shape.n - 1] * H * n])  # (the acceleration slack: module docstring)
    rows.append((D @ Sq - soft, -ca.inf * ca.DM.ones(H * n, 1), room + first))
    rows.append((D @ Sq + soft, -room + first, ca.inf * ca.DM.ones(H * n, 1)))
    rows += _base_accel_rows(shape, c, st, parts, accel)
    away_mid, rhs_mid = parts[19], parts[20]
    for o in range(K):
        for a, r, M, free in (
            (away, rhs, Mb, b_free),
            (away_mid, rhs_mid, st.Mb_mid, st.b_mid_free),
        ):
            A_o = blocks2 @ ca.diag(a[o * 2 * H : (o + 1) * 2 * H])
            rhs_o = r[o * H : (o + 1) * H] - A_o @ free
            rows.append((A_o @ M + obstacle, rhs_o, ca.inf * ones_h))
    angles = 2.0 * math.pi * (np.arange(c.sides) + 0.5) / c.sides
    polygon = np.stack((np.cos(angles), np.sin(angles)), -1)  # (sides, 2)
    rows.append(
        (
            ca.DM(np.kron(np.eye(J), polygon)) @ Sc,
            -ca.inf * ca.DM.ones(J * c.sides, 1),
            c.v_max * math.cos(math.pi / c.sides) * ca.DM.ones(J * c.sides, 1),
        )
    )
    return rows


def _daqp(data: Any, lower: FloatArray, upper: FloatArray) -> Any:
    """``parameters -> (x, worst)``: the horizon's QP (``data``'s) solved by DAQP
    (CasADi's plugin) in one call, and the most x breaks a row or bound of it by."""
    import casadi as ca

    p = ca.MX.sym("p", data.nnz_in(0))
    H, g, G, lo, hi = native(data)(p)  # (machine code; DAQP stays CasADi's plugin)
    n, m = G.shape[1], G.shape[0]
    qp = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}
    daqp = ca.conic("mpc_daqp", "daqp", qp, {"error_on_fail": False})
    lbx, ubx = ca.DM(lower), ca.DM(upper)
    x = daqp(h=H, g=g, a=G, lba=lo, uba=hi, lbx=lbx, ubx=ubx)["x"]
    Gx = ca.mtimes(G, x)
    worst = ca.mmax(ca.vertcat(Gx - hi, lo - Gx, lbx - x, x - ubx))
    return ca.Function("mpc_daqp", [p], [x, worst])


def _bounds(shape: Shape, c: Constants) -> tuple[FloatArray, FloatArray]:
    """The variables' boxes: the joint speeds, ``0 <= sigma <= SIGMA_MAX``, the base
    commands within V_max a coordinate (the polygon's rows bound them inside that), the
    slacks within the margin."""
    lower = np.full(shape.n, -c.v_max)
    upper = np.full(shape.n, c.v_max)
    for k in range(shape.stages):
        ix = stage_index(shape, k)
        lower[ix.qd], upper[ix.qd] = -np.asarray(c.qd_max), c.qd_max
        lower[ix.sigma], upper[ix.sigma] = 0.0, SIGMA_MAX
    lower[slack_index(shape)] = 0.0
    upper[shape.n - 3 : shape.n - 1] = c.margin  # (never beyond the margin)
    upper[shape.n - 1] = np.inf  # (the acceleration's: soft, where safety needs it)
    return lower, upper
