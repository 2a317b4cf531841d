"""The Puma 560 as the simulator's arm: Cartesian commands through IK to a joint servo.

Each arm tick's gripper command (the wrist centre relative to the base, at the shoulder's
height, Section 6) goes through the closed-form position IK to targets for joints 1-3, the
branch nearest the current configuration; the wrist joints hold their angles (the paper
controls the wrist centre's position only). A joint servo then tracks the targets over the
tick: ``"exact"`` reaches them within the tick unless a joint speed limit stops it short;
``"pd"`` runs a 1 kHz PD loop per joint with its speed limited. The gripper's position is the
forward kinematics of the joints reached (independent of the IK's algebra; equal to
pinocchio's, ``tests/test_robot.py``).
A target out of reach or outside the joint limits, and configurations near a singularity,
are recorded, never crashed into: an unreachable target leaves the joint targets where
they were.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from mmopt.geometry import FloatArray, clamp
from mmopt.params import SERVOS, check_choice
from mmopt.robot.puma560 import Puma560

ServoMode = Literal["exact", "pd"]

#: The configuration whose nearest IK branch starts a run: shoulder right, elbow up,
#: wrist bent by 45 degrees (away from its singularity) [rad].
Q_NOMINAL = np.array([0.0, 0.8, -2.4, 0.0, math.pi / 4, 0.0])
#: A configuration counts as near a singularity below this measure (see Puma560.singularity).
SINGULAR_TOL = 0.02


def servo_exact(
    q: FloatArray, q_target: FloatArray, qd_max: FloatArray, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The ``"exact"`` joint servo over one tick, vectorised over leading axes.

    Each joint reaches its target within ``dt`` [s] unless its speed limit ``qd_max``
    [rad/s] stops it short. Returns ``(q, qd, limited)``: joints (..., n) [rad], the tick's
    mean speeds [rad/s] and whether a limit acted (...).
    """
    room = qd_max * dt
    want = q_target - q
    step = clamp(want, -room, room)
    return q + step, step / dt, np.any(np.abs(want) > room, axis=-1)


#: The PD servo's inner loop rate [Hz].
PD_HZ = 1000.0


def servo_pd(
    q: FloatArray,
    qd: FloatArray,
    q_target: FloatArray,
    qd_max: FloatArray,
    dt: float,
    kp: float,
    kd: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The ``"pd"`` joint servo over one tick: a :data:`PD_HZ` PD loop, speeds limited.

    ``qdd = kp (q_target - q) - kd qd`` [rad/s^2], explicit Euler on the speed, clipped to
    ``qd_max``, the trapezoid on the angle. Vectorised over leading axes. Returns
    ``(q, qd, limited)`` as :func:`servo_exact` does.
    """
    n = max(1, round(dt * PD_HZ))
    h = dt / n
    limited = np.zeros(np.shape(q)[:-1], dtype=bool)
    for _ in range(n):
        qdd = kp * (q_target - q) - kd * qd
        raw = qd + qdd * h
        clipped = clamp(raw, -qd_max, qd_max)
        limited |= np.any(clipped != raw, axis=-1)
        q = q + 0.5 * (qd + clipped) * h
        qd = clipped
    return q, qd, limited


class PumaArm:
    """The Puma 560 behind the simulator's :class:`~mmopt.sim.arm.Arm` interface, for N
    cases at once (one arm per case; every array has the cases as its first axis).

    Args:
        puma: The arm's kinematics.
        servo: ``"exact"`` or ``"pd"`` (a 1 kHz PD loop, gains ``kp`` [1/s^2], ``kd`` [1/s]).
        kp, kd: PD gains; the defaults give a critically damped loop at 100 rad/s.
        q_nominal: Where the initial IK branch is chosen (nearest to it).

    State after :meth:`reset`: ``q``, ``qd``, ``q_target`` (N, 6) [rad, rad/s], the count
    of unreachable targets so far ``unreachable`` (N,) and whether a joint speed limit held
    the last tick back ``speed_limited`` (N,).
    """

    def __init__(
        self,
        puma: Puma560 | None = None,
        servo: ServoMode = "exact",
        kp: float = 1.0e4,
        kd: float = 200.0,
        q_nominal: FloatArray = Q_NOMINAL,
    ) -> None:
        check_choice("robot", "servo", servo, SERVOS)
        self.puma = Puma560() if puma is None else puma
        self.servo = servo
        self.kp, self.kd = kp, kd
        self.q_nominal = np.asarray(q_nominal, dtype=np.float64)
        self.q = self.q_nominal[None].copy()
        self.qd = np.zeros((1, 6))
        self.q_target = self.q.copy()
        self.unreachable = np.zeros(1)
        self.speed_limited = np.zeros(1, dtype=bool)
        self._wrist = self.puma.wrist_centre(self.q)  # of the joints now, kept with them

    def reset(self, r_gb: FloatArray) -> np.ndarray:
        """Place each gripper at ``r_gb`` (N, 3) from the base [m] on the IK branch nearest
        ``q_nominal``; returns which the arm can reach (N,) (the others keep ``q_nominal``)."""
        r_gb = np.atleast_2d(np.asarray(r_gb, dtype=np.float64))
        q_ref = np.tile(self.q_nominal, (len(r_gb), 1))
        q123, ok = self.puma.ik_wrist_nearest(self.puma.shoulder + r_gb, q_ref)
        self.q = np.c_[q123, q_ref[:, 3:]]
        self.qd = np.zeros_like(self.q)
        self.q_target = self.q.copy()
        self.unreachable = np.zeros(len(r_gb))
        self.speed_limited = np.zeros(len(r_gb), dtype=bool)
        self._wrist = self.puma.wrist_centre(self.q)
        return ok

    def measure(self) -> FloatArray:
        """The wrist centres from the shoulder (N, 3) [m]: the forward kinematics of the
        joints reached (:meth:`Puma560.wrist_centre`, pinocchio's to 1e-9 in the tests)."""
        return self._wrist - self.puma.shoulder

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        """Joint targets by IK nearest the joints now (held where a target is out of
        reach, and counted), then one tick of the servo, the joints clamped to limits."""
        q = self.q
        q123, ok = self._ik(self.puma.shoulder + r_gb_target, q)
        self.unreachable = self.unreachable + ~ok
        reached = np.concatenate([q123, q[:, 3:]], axis=1)
        self.q_target = np.where(ok[:, None], reached, self.q_target)
        if self.servo == "exact":
            q, self.qd, limited = servo_exact(q, self.q_target, self.puma.qd_max, dt)
        else:
            q, self.qd, limited = servo_pd(
                q, self.qd, self.q_target, self.puma.qd_max, dt, self.kp, self.kd
            )
        self.speed_limited = np.asarray(limited)
        self.q = clamp(q, self.puma.q_min, self.puma.q_max)
        self._wrist = self.puma.wrist_centre(self.q)

    def _ik(self, p: FloatArray, q_ref: FloatArray) -> tuple[FloatArray, np.ndarray]:
        """:meth:`Puma560.ik_wrist_nearest`; for one case its scalar form, the same
        branches and choice without an array's overhead (``mmopt run``'s ticks)."""
        if len(q_ref) != 1:
            return self.puma.ik_wrist_nearest(p, q_ref)
        q123, ok = self.puma.ik_wrist_nearest_one(p[0], q_ref[0])
        return np.array([q123]), np.array([ok])

    def take(self, keep: np.ndarray) -> None:
        """Keep the arms of the cases ``keep`` (an index array or a mask)."""
        self.q, self.qd, self.q_target = self.q[keep], self.qd[keep], self.q_target[keep]
        self.unreachable, self.speed_limited = self.unreachable[keep], self.speed_limited[keep]
        self._wrist = self._wrist[keep]

    def diagnostics(self) -> dict[str, FloatArray]:
        """Per-tick columns (N,) for the trace and the metrics: joints, singularity
        measures, unreachable targets so far, whether a speed limit acted."""
        shoulder, elbow, wrist = self.puma.singularity_measures(self.q, self._wrist)
        out = {f"q{i + 1}": self.q[:, i] for i in range(6)}
        out.update(
            sing_shoulder=shoulder,
            sing_elbow=elbow,
            sing_wrist=wrist,
            ik_unreachable=self.unreachable.astype(np.float64),
            joint_speed_limited=self.speed_limited.astype(np.float64),
        )
        return out
