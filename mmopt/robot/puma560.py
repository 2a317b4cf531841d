"""The Puma 560: standard DH kinematics and the closed-form inverse kinematics.

Kinematic parameters: Corke & Armstrong-Hélouvry, "A search for consensus among model
parameters reported for the PUMA 560 robot" (ICRA 1994), the same table and zero
configuration as the Robotics Toolbox for Python's ``models.DH.Puma560`` (d1 includes the
pedestal). Joint limits: Wang & Chen, IEEE Trans. Robotics and Automation 7(4), 1991, as in
that toolbox.

The flange frame is DH frame 6; its origin is the wrist centre (the axes of joints 4-6
meet there, and d5 = d6 = 0), which is the point the paper's controller positions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import product
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from mmopt.errors import ConfigError, InputError
from mmopt.geometry import FloatArray, clamp

DEG = math.pi / 180.0

#: Standard DH table (d [m], a [m], alpha [rad]) of joints 1-6; theta is the joint angle.
DH_D = (0.6718, 0.0, 0.15005, 0.4318, 0.0, 0.0)
DH_A = (0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)

#: Joint limits [rad] (Wang & Chen 1991).
Q_MIN = tuple(v * DEG for v in (-160.0, -45.0, -225.0, -110.0, -100.0, -266.0))
Q_MAX = tuple(v * DEG for v in (160.0, 225.0, 45.0, 170.0, 100.0, 266.0))

#: Joint speed limits [rad/s]. ASSUMED, not from a datasheet: no source for the Puma 560's
#: rated joint speeds could be consulted when this was written. These are conservative
#: values (1 rad/s for the three large joints, 2 rad/s for the wrist) that bound the
#: wrist-centre speed well above what the paper's controller asks (0.05-0.25 m/s).
QD_MAX = (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)
#: Joint acceleration limits [rad/s^2]. ASSUMED likewise (no rated figures consulted):
#: the speed limits reached in half a second for joints 1-3, in a quarter for the wrist.
#: Only the time-optimal baselines (:mod:`mmopt.timeopt`) use them.
QDD_MAX = (2.0, 2.0, 2.0, 8.0, 8.0, 8.0)


class IKStatus(NamedTuple):
    """Why a target has no (or a degenerate) inverse kinematics solution.

    Attributes:
        reachable: The wrist centre can be placed at the target (ignoring joint limits).
        n_raw: Solutions before the joint limits were applied.
        n_valid: Solutions within the joint limits.
        reason: Empty when solutions exist; otherwise what went wrong, in words.
    """

    reachable: bool
    n_raw: int
    n_valid: int
    reason: str


@dataclass(frozen=True)
class Singularity:
    """Distances of a configuration from the Puma 560's three singularities.

    Attributes:
        shoulder: Distance of the wrist centre from the shoulder-singular surface, where
            it lies on the cylinder of radius d3 about joint 1's axis (X = 0) [m].
        elbow: ``1 - |cos(theta3 + phi)|``: 0 when the arm is stretched or folded.
        wrist: ``|sin(theta5)|``: 0 when the axes of joints 4 and 6 line up.
    """

    shoulder: float
    elbow: float
    wrist: float

    def near(self, tol: float = 1e-3) -> list[str]:
        """The singularities closer than ``tol`` (in each measure's own unit)."""
        return [n for n in ("shoulder", "elbow", "wrist") if getattr(self, n) < tol]


def dh_transform(theta: FloatArray, d: float, a: float, alpha: float) -> FloatArray:
    """Standard DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``, (..., 4, 4)."""
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    T = np.zeros((*np.shape(theta), 4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2], T[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = sa, ca, d
    T[..., 3, 3] = 1.0
    return T


#: The four branches of :meth:`Puma560.wrist_branches`: shoulder and elbow signs.
_SHOULDER = np.array([1.0, 1.0, -1.0, -1.0])
_ELBOW = np.array([1.0, -1.0, 1.0, -1.0])
#: (shoulder, elbow) of the four branches, in :data:`_SHOULDER`, :data:`_ELBOW`'s order.
_BRANCHES = tuple(zip(_SHOULDER.tolist(), _ELBOW.tolist(), strict=True))
_TURN = 2.0 * math.pi
#: Which of joint 1's two values (shoulder right, left) and joint 3's (elbow up, down)
#: each of the four branches takes.
_BY_SHOULDER = np.array([0, 0, 1, 1])
_BY_ELBOW = np.array([0, 1, 0, 1])


def _limits(values: Sequence[float], field: str, what: str) -> FloatArray:
    """Six positive finite joint limits as an array, or a ConfigError naming ``field``."""
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (6,) or not (np.isfinite(a) & (a > 0.0)).all():
        shown = list(values) if isinstance(values, list | tuple | np.ndarray) else values
        raise ConfigError(field, shown, f"six positive {what}, one per joint")
    return a


def _wrap(x: FloatArray) -> FloatArray:
    """Angles in (-3 pi, 3 pi) wrapped to (-pi, pi] (two selects, no division)."""
    x = np.where(x > np.pi, x - 2 * np.pi, x)
    return np.where(x <= -np.pi, x + 2 * np.pi, x)


class Puma560:
    """Kinematics of the Puma 560 (standard DH, the Robotics Toolbox's zero configuration).

    All methods work in the arm's base frame (DH frame 0: on joint 1's axis, at the
    mounting surface; the shoulder is d1 = 0.6718 m above it).
    """

    d = DH_D
    a = DH_A
    alpha = DH_ALPHA
    q_min = np.array(Q_MIN)
    q_max = np.array(Q_MAX)

    def __init__(
        self, qd_max: Sequence[float] = QD_MAX, qdd_max: Sequence[float] = QDD_MAX
    ) -> None:
        """``qd_max`` [rad/s] and ``qdd_max`` [rad/s^2]: the joint speed and acceleration
        limits (defaults :data:`QD_MAX`, :data:`QDD_MAX`, both assumed; a problem file
        sets its own in ``[robot]``)."""
        self.qd_max = _limits(qd_max, "robot.qd_max", "joint speed limits [rad/s]")
        self.qdd_max = _limits(qdd_max, "robot.qdd_max", "joint acceleration limits [rad/s^2]")
        self._wrist = self._wrist_constants()
        self._lo3, self._hi3 = self.q_min[:3] - 1e-12, self.q_max[:3] + 1e-12

    @property
    def shoulder(self) -> FloatArray:
        """The shoulder point (joint 1's axis at joint 2's height) in the base frame [m]."""
        return np.array([0.0, 0.0, self.d[0]])

    # ----------------------------------------------------------------------------- forward
    def fk_all(self, q: ArrayLike) -> FloatArray:
        """Poses of DH frames 1-6 in the base frame, (..., 6, 4, 4)."""
        q = _joints(q)
        T = np.broadcast_to(np.eye(4), (*q.shape[:-1], 4, 4)).copy()
        frames = []
        for i in range(6):
            T = T @ dh_transform(q[..., i], self.d[i], self.a[i], self.alpha[i])
            frames.append(T)
        return np.stack(frames, axis=-3)

    def fk(self, q: ArrayLike) -> FloatArray:
        """The flange pose (DH frame 6) in the base frame, (..., 4, 4); q (..., 6) [rad]."""
        return self.fk_all(q)[..., 5, :, :]

    def wrist_centre(self, q: ArrayLike) -> FloatArray:
        """The wrist centre (..., 3) in the base frame [m] (first three joints only)."""
        q = _joints(q)
        c1, s1 = np.cos(q[..., 0]), np.sin(q[..., 0])
        c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
        c3, s3 = np.cos(q[..., 2]), np.sin(q[..., 2])
        d1, d3, d4 = self.d[0], self.d[2], self.d[3]
        a2, a3 = self.a[1], self.a[2]
        u = a2 + a3 * c3 - d4 * s3
        v = a3 * s3 + d4 * c3
        x = c2 * u - s2 * v
        y = s2 * u + c2 * v
        return np.stack([c1 * x + s1 * d3, s1 * x - c1 * d3, d1 + y], axis=-1)

    # ----------------------------------------------------------------------------- inverse
    def _branches(self, p: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Joints 1, 2 and 3 of the branches, unwrapped, and reach (...): joint 1 per
        shoulder (..., 2), joint 3 per elbow (..., 2), joint 2 per branch (..., 4); the
        four branches take them by :data:`_BY_SHOULDER` and :data:`_BY_ELBOW`."""
        d1, d3, d4 = self.d[0], self.d[2], self.d[3]
        a2, a3 = self.a[1], self.a[2]
        r2 = p[..., 0] ** 2 + p[..., 1] ** 2
        Y = (p[..., 2] - d1)[..., None]
        rho3 = math.hypot(a3, d4)
        phi = math.atan2(d4, a3)
        X = np.sqrt(np.maximum(r2 - d3**2, 0.0))[..., None]
        K = (X**2 + Y**2 - a2**2 - a3**2 - d4**2) / (2.0 * a2 * rho3)
        reachable = (r2 >= d3**2) & (np.abs(K[..., 0]) <= 1.0)
        Xs = np.concatenate([X, -X], axis=-1)  # shoulder right, left
        q1 = np.arctan2(p[..., 1], p[..., 0])[..., None] - np.arctan2(-d3, Xs)
        bend = np.arccos(clamp(K, -1.0, 1.0))
        q3 = np.concatenate([bend, -bend], axis=-1) - phi  # elbow up, down
        c3, s3 = np.cos(q3), np.sin(q3)
        u = a2 + a3 * c3 - d4 * s3
        v = a3 * s3 + d4 * c3
        q2 = np.arctan2(Y, Xs)[..., _BY_SHOULDER] - np.arctan2(v, u)[..., _BY_ELBOW]
        return q1, q2, q3, reachable

    def wrist_branches(self, p: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The four closed-form branches of joints 1-3 for wrist centres ``p`` (..., 3) [m].

        Returns:
            ``(q, reachable)``: angles (..., 4, 3) wrapped to (-pi, pi], in the order
            (shoulder right, elbow up), (right, down), (left, up), (left, down); and
            whether each point can be reached at all (...). Where it cannot, ``q`` holds
            finite placeholders.
        """
        q1, q2, q3, reachable = self._branches(np.asarray(p, dtype=np.float64))
        q = [_wrap(q1)[..., _BY_SHOULDER], _wrap(q2), _wrap(q3)[..., _BY_ELBOW]]
        return np.stack(q, axis=-1), reachable

    def ik_wrist(self, p: ArrayLike, within_limits: bool = False) -> FloatArray:
        """Joint angles (k, 3) of joints 1-3 placing the wrist centre at ``p`` (3,) [m].

        The four branches of :meth:`wrist_branches`, wrapped to (-pi, pi]; with
        ``within_limits``, each at every turn within joints 1-3's limits instead. Empty
        (0, 3) if ``p`` is out of reach.
        """
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise InputError("p", f"expected a finite point of shape (3,), got {p!r}")
        q, reachable = self.wrist_branches(p)
        if not reachable:
            return np.zeros((0, 3))
        return self._turns_within_limits(q) if within_limits else q

    def ik_wrist_nearest(self, p: ArrayLike, q_ref: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """For each wrist centre ``p`` (N, 3) [m], the valid joints 1-3 nearest ``q_ref``.

        The vectorised form of ``nearest(ik_wrist(p, within_limits=True), q_ref)``: the
        branch whose largest joint move from ``q_ref`` (N, 3) is smallest, ties to the
        first. Joints 1-3 each span less than a turn, so a branch has at most one valid
        turn per joint: the least that reaches the lower limit, if it stays below the upper.

        Returns:
            ``(q, ok)``: joints 1-3 (N, 3) [rad] (``q_ref`` where there is no solution)
            and whether a valid solution exists (N,).
        """
        q_ref = np.asarray(q_ref, dtype=np.float64)
        q1, q2, q3, reachable = self._branches(np.asarray(p, dtype=np.float64))
        lo, hi = self._lo3, self._hi3

        def least_turn(w: FloatArray, j: int) -> FloatArray:
            """Joint j's angles wrapped, at the least turn reaching its lower limit."""
            w = _wrap(w)
            return w + _TURN * np.ceil((lo[j] - w) / _TURN)

        # each joint's values over the four branches (..., 4), joint by joint: a joint's
        # turns are taken before the branches share them out (the same values, fewer)
        sol = (
            least_turn(q1, 0)[..., _BY_SHOULDER],
            least_turn(q2, 1),
            least_turn(q3, 2)[..., _BY_ELBOW],
        )
        valid = reachable[..., None] & (sol[0] <= hi[0]) & (sol[1] <= hi[1]) & (sol[2] <= hi[2])
        move = np.abs(sol[0] - q_ref[..., 0:1])
        for j in (1, 2):
            move = np.maximum(move, np.abs(sol[j] - q_ref[..., j : j + 1]))
        best = np.argmin(np.where(valid, move, np.inf), axis=-1)
        # each joint's value on the best branch: one gather from the flat (..., 4) values
        pick = best.ravel() + valid.shape[-1] * np.arange(best.size)
        q = np.stack([v.reshape(-1)[pick] for v in sol], axis=-1).reshape(*best.shape, 3)
        ok = valid.any(axis=-1)
        return np.where(ok[..., None], q, q_ref[..., :3]), ok

    def ik_wrist_nearest_one(
        self, p: Sequence[float] | FloatArray, q_ref: Sequence[float] | FloatArray
    ) -> tuple[tuple[float, float, float], bool]:
        """:meth:`ik_wrist_nearest` for one wrist centre ``p`` (3,) [m], in scalar
        arithmetic: the same branches, turns and choice, without an array's overhead (a
        controller's tick). Returns joints 1-3 [rad] (``q_ref``'s where there is no
        solution) and whether a valid solution exists."""
        d1, d3, d4, a2, a3, rho3, phi, lo, hi = self._wrist
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        ref = (float(q_ref[0]), float(q_ref[1]), float(q_ref[2]))
        r2 = x**2 + y**2
        Y = z - d1
        X = math.sqrt(max(r2 - d3**2, 0.0))
        K = (X**2 + Y**2 - a2**2 - a3**2 - d4**2) / (2.0 * a2 * rho3)
        if not (r2 >= d3**2 and abs(K) <= 1.0):
            return ref, False
        heading, bend = math.atan2(y, x), math.acos(K)
        best, least = ref, math.inf
        for shoulder, elbow in _BRANCHES:
            Xs = shoulder * X
            q3 = elbow * bend - phi
            c3, s3 = math.cos(q3), math.sin(q3)
            u, v = a2 + a3 * c3 - d4 * s3, a3 * s3 + d4 * c3
            raw = (heading - math.atan2(-d3, Xs), math.atan2(Y, Xs) - math.atan2(v, u), q3)
            sol, move, valid = [], 0.0, True
            for j in range(3):
                w = raw[j] - _TURN if raw[j] > math.pi else raw[j]
                w = w + _TURN if w <= -math.pi else w
                q = w + _TURN * math.ceil((lo[j] - w) / _TURN)  # the least turn reaching lo
                valid = valid and q <= hi[j]
                move = max(move, abs(q - ref[j]))
                sol.append(q)
            if valid and move < least:  # ties to the first
                best, least = (sol[0], sol[1], sol[2]), move
        return best, least < math.inf

    def wrist_centre_expr(self, q):
        """:meth:`wrist_centre` as a CasADi expression of the joints ``q`` (3 or 6, a
        column): the compiled QP tick's kinematics (its Jacobian by ``casadi.jacobian``)."""
        import casadi as ca

        c1, s1, c2, s2 = ca.cos(q[0]), ca.sin(q[0]), ca.cos(q[1]), ca.sin(q[1])
        c3, s3 = ca.cos(q[2]), ca.sin(q[2])
        d1, d3, d4, a2, a3 = self._wrist[:5]
        u = a2 + a3 * c3 - d4 * s3
        v = a3 * s3 + d4 * c3
        x = c2 * u - s2 * v
        y = s2 * u + c2 * v
        return ca.vertcat(c1 * x + s1 * d3, s1 * x - c1 * d3, d1 + y)

    def ik_wrist_nearest_expr(self, p, q_ref):
        """:meth:`ik_wrist_nearest_one` as CasADi expressions of the wrist centre ``p`` (3)
        and ``q_ref`` (3 or more): the same branches, turns and choice (ties to the first),
        each decision an ``if_else``. Returns joints 1-3 (a column; ``q_ref``'s where there
        is no solution) and whether a valid solution exists (1 or 0)."""
        import casadi as ca

        d1, d3, d4, a2, a3, rho3, phi, lo, hi = self._wrist
        x, y, z = p[0], p[1], p[2]
        ref = (q_ref[0], q_ref[1], q_ref[2])
        r2 = x**2 + y**2
        Y = z - d1
        X = ca.sqrt(ca.fmax(r2 - d3**2, 0.0))
        K = (X**2 + Y**2 - a2**2 - a3**2 - d4**2) / (2.0 * a2 * rho3)
        reachable = ca.logic_and(r2 >= d3**2, ca.fabs(K) <= 1.0)
        heading, bend = ca.atan2(y, x), ca.acos(ca.fmin(1.0, ca.fmax(-1.0, K)))
        best, least = list(ref), ca.inf
        for shoulder, elbow in _BRANCHES:
            Xs = shoulder * X
            q3 = elbow * bend - phi
            c3, s3 = ca.cos(q3), ca.sin(q3)
            u, v = a2 + a3 * c3 - d4 * s3, a3 * s3 + d4 * c3
            raw = (heading - ca.atan2(-d3, Xs), ca.atan2(Y, Xs) - ca.atan2(v, u), q3)
            sol, move, valid = [], 0.0, 1
            for j in range(3):
                w = ca.if_else(raw[j] > math.pi, raw[j] - _TURN, raw[j])
                w = ca.if_else(w <= -math.pi, w + _TURN, w)
                q = w + _TURN * ca.ceil((lo[j] - w) / _TURN)
                valid = ca.logic_and(valid, q <= hi[j])
                move = ca.fmax(move, ca.fabs(q - ref[j]))
                sol.append(q)
            better = ca.logic_and(valid, move < least)
            best = [ca.if_else(better, a, b) for a, b in zip(sol, best, strict=True)]
            least = ca.if_else(better, move, least)
        ok = ca.logic_and(reachable, least < ca.inf)
        q123 = [ca.if_else(ok, b, r) for b, r in zip(best, ref, strict=True)]
        return ca.vertcat(*q123), ok

    def _wrist_constants(self) -> tuple:
        """The floats :meth:`ik_wrist_nearest_one` works with: d1, d3, d4, a2, a3,
        ``hypot(a3, d4)``, ``atan2(d4, a3)``, and joints 1-3's limits widened by 1e-12."""
        d1, d3, d4 = float(self.d[0]), float(self.d[2]), float(self.d[3])
        a2, a3 = float(self.a[1]), float(self.a[2])
        lo = tuple(float(v) - 1e-12 for v in self.q_min[:3])
        hi = tuple(float(v) + 1e-12 for v in self.q_max[:3])
        return d1, d3, d4, a2, a3, math.hypot(a3, d4), math.atan2(d4, a3), lo, hi

    def ik(self, T: ArrayLike, within_limits: bool = True) -> FloatArray:
        """Every joint solution (k, 6) reaching the flange pose ``T`` (4, 4) [rad].

        The eight closed-form branches (shoulder, elbow, wrist flip), each angle repeated at
        every turn (2 pi k) that lies within the joint limits (joint 6's range spans more
        than a turn). At a wrist singularity (sin theta5 = 0) only theta4 + theta6 (or its
        difference) is determined; theta4 is then set to 0. Empty (0, 6) when the pose is
        out of reach or no branch lies within the limits (see :meth:`ik_status`).
        """
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InputError("T", f"expected a finite 4x4 pose, got shape {T.shape}")
        R06 = T[:3, :3]
        q123 = self.ik_wrist(T[:3, 3])
        sols = []
        if len(q123):
            frames = self.fk_all(np.c_[q123, np.zeros((len(q123), 3))])
            for q, R03 in zip(q123, frames[:, 2, :3, :3], strict=True):
                R = R03.T @ R06  # = Rz(q4) Ry(-q5) Rz(q6)
                s5 = math.hypot(R[0, 2], R[1, 2])
                q5 = math.atan2(s5, R[2, 2])
                if s5 > 1e-12:
                    q4 = math.atan2(-R[1, 2], -R[0, 2])
                    q6 = math.atan2(-R[2, 1], R[2, 0])
                else:  # wrist singular: R = Rz(q4 + q6) (q5 = 0) or Rz(q4) Ry(pi) Rz(q6)
                    q4 = 0.0
                    q6 = math.atan2(R[1, 0], R[0, 0] if R[2, 2] > 0 else -R[0, 0])
                sols.append((*q, q4, q5, q6))
                sols.append((*q, q4 + math.pi, -q5, q6 + math.pi))
        raw = _wrap(np.array(sols).reshape(-1, 6))
        return self._turns_within_limits(raw) if within_limits else raw

    def _turns_within_limits(self, raw: FloatArray) -> FloatArray:
        """Each solution (k, n) at every turn of each of its n joints within the limits."""
        n = raw.shape[1] if raw.ndim == 2 else 6
        lo, hi = self.q_min[:n] - 1e-12, self.q_max[:n] + 1e-12
        turns = 2 * np.pi * np.arange(-2, 3)
        out = []
        for sol in raw:
            cands = sol[:, None] + turns[None, :]  # (n, 5)
            options = [c[(c >= lo[j]) & (c <= hi[j])] for j, c in enumerate(cands)]
            if all(len(o) == 1 for o in options):
                out.append([o[0] for o in options])
            elif all(len(o) for o in options):
                out.extend(list(c) for c in product(*options))
        return np.array(out, dtype=np.float64).reshape(-1, n)

    def ik_status(self, T: ArrayLike) -> IKStatus:
        """Why :meth:`ik` finds what it finds for ``T``: reach, raw and valid counts."""
        T = np.asarray(T, dtype=np.float64)
        raw = self.ik(T, within_limits=False)
        valid = self._turns_within_limits(raw) if len(raw) else raw
        if not len(raw):
            r = np.linalg.norm(T[:3, 3] - self.shoulder)
            reason = f"the wrist centre is out of reach ({r:.4f} m from the shoulder)"
        elif not len(valid):
            reason = "every branch breaks a joint limit"
        else:
            reason = ""
        return IKStatus(bool(len(raw)), len(raw), len(valid), reason)

    def nearest(self, solutions: FloatArray, q_ref: ArrayLike) -> FloatArray | None:
        """The solution closest to ``q_ref`` (largest joint move smallest), or None."""
        if not len(solutions):
            return None
        q_ref = np.asarray(q_ref, dtype=np.float64)
        return solutions[np.argmin(np.abs(solutions - q_ref).max(axis=1))]

    def ik_nearest(self, T: ArrayLike, q_ref: ArrayLike) -> FloatArray | None:
        """The valid solution for ``T`` nearest to ``q_ref``, or None."""
        return self.nearest(self.ik(T), q_ref)

    def within_limits(self, q: ArrayLike) -> np.ndarray:
        """Whether each configuration (..., 6) lies within the joint limits."""
        q = _joints(q)
        return np.asarray(((q >= self.q_min) & (q <= self.q_max)).all(axis=-1))

    def singularity_measures(
        self, q: ArrayLike, p: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The three measures of :class:`Singularity` for configurations (..., 6).

        Returns ``(shoulder, elbow, wrist)``, each (...): the wrist centre's distance from
        the shoulder-singular cylinder [m], ``1 - |cos(theta3 + phi)|`` and ``|sin(theta5)|``.
        ``p``, the wrist centres if known (..., 3) [m], saves their computation.
        """
        q = _joints(q)
        p = self.wrist_centre(q) if p is None else p
        phi = math.atan2(self.d[3], self.a[2])
        elbow = 1.0 - np.abs(np.cos(q[..., 2] + phi))
        return self.shoulder_measure(p), elbow, np.abs(np.sin(q[..., 4]))

    def shoulder_measure(self, p: ArrayLike) -> FloatArray:
        """Distance [m] of wrist centres ``p`` (..., 3) from the shoulder-singular cylinder
        (radius d3 about joint 1's axis); only x and y are used."""
        p = np.asarray(p, dtype=np.float64)
        return np.sqrt(np.maximum(p[..., 0] ** 2 + p[..., 1] ** 2 - self.d[2] ** 2, 0.0))

    def singularity(self, q: ArrayLike) -> Singularity:
        """How far ``q`` (6,) is from the shoulder, elbow and wrist singularities."""
        shoulder, elbow, wrist = self.singularity_measures(q)
        return Singularity(shoulder=float(shoulder), elbow=float(elbow), wrist=float(wrist))


def _joints(q: ArrayLike) -> FloatArray:
    a = np.asarray(q, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 6:
        raise InputError("q", f"expected joint angles of shape (..., 6), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InputError("q", "expected finite joint angles, got NaN or infinity")
    return a
