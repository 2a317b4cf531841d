"""The Puma 560 as the simulator's arm: Cartesian commands through IK to a joint servo.

Each arm tick's gripper command (the wrist centre relative to the base, at the shoulder's
height, Section 6) goes through the closed-form position IK to targets for joints 1-3, the
branch nearest the current configuration; the wrist joints hold their angles (the paper
controls the wrist centre's position only). A joint servo then tracks the targets over the
tick: ``"exact"`` reaches them within the tick unless a joint speed limit stops it short;
``"pd"`` runs a 1 kHz PD loop per joint with its speed limited. The gripper's position is
pinocchio's forward kinematics of the joints reached (independent of the IK's algebra).
A target out of reach or outside the joint limits, and configurations near a singularity,
are recorded, never crashed into: an unreachable target leaves the joint targets where
they were.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from mmopt.errors import ConfigError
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
    """The Puma 560 behind the simulator's :class:`~mmopt.sim.arm.Arm` interface.

    Args:
        puma: The arm's kinematics.
        servo: ``"exact"`` or ``"pd"`` (a 1 kHz PD loop, gains ``kp`` [1/s^2], ``kd`` [1/s]).
        kp, kd: PD gains; the defaults give a critically damped loop at 100 rad/s.
        q_nominal: Where the initial IK branch is chosen (nearest to it).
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
        from mmopt.robot.model import WholeBody

        self.body = WholeBody(self.puma)
        self._origin = np.array([0.0, 0.0, self.body.mount_height]) + self.puma.shoulder
        self.servo = servo
        self.kp, self.kd = kp, kd
        self.q_nominal = np.asarray(q_nominal, dtype=np.float64)
        self.q = self.q_nominal.copy()
        self.qd = np.zeros(6)
        self.q_target = self.q.copy()
        self.unreachable = 0
        self.speed_limited = False

    # ----------------------------------------------------------------------------------
    def _joint_targets(self, r_gb: FloatArray, q_ref: FloatArray) -> FloatArray | None:
        p = self.puma.shoulder + np.asarray(r_gb, dtype=np.float64)
        q123, ok = self.puma.ik_wrist_nearest(p[None], q_ref[None])
        return np.r_[q123[0], q_ref[3:]] if ok[0] else None

    def reset(self, r_gb: FloatArray) -> None:
        q = self._joint_targets(r_gb, self.q_nominal)
        if q is None:
            raise ConfigError(
                "start",
                np.asarray(r_gb).round(4).tolist(),
                "a gripper start the Puma 560 can reach",
            )
        self.q, self.q_target, self.qd = q, q.copy(), np.zeros(6)
        self.unreachable = 0

    def measure(self) -> FloatArray:
        """The wrist centre from the shoulder, by pinocchio's forward kinematics [m]."""
        T = self.body.fk(self.body.configuration(np.zeros(3), self.q))
        return T[:3, 3] - self._origin

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        target = self._joint_targets(r_gb_target, self.q)
        if target is None:
            self.unreachable += 1
        else:
            self.q_target = target
        if self.servo == "exact":
            self.q, self.qd, limited = servo_exact(self.q, self.q_target, self.puma.qd_max, dt)
        else:
            self.q, self.qd, limited = servo_pd(
                self.q, self.qd, self.q_target, self.puma.qd_max, dt, self.kp, self.kd
            )
        self.speed_limited = bool(limited)
        self.q = clamp(self.q, self.puma.q_min, self.puma.q_max)

    def diagnostics(self) -> dict[str, float]:
        """Per-tick columns for the trace: joints, singularity measures, limits hit."""
        s = self.puma.singularity(self.q)
        out = {f"q{i + 1}": float(v) for i, v in enumerate(self.q)}
        out.update(
            sing_shoulder=s.shoulder,
            sing_elbow=s.elbow,
            sing_wrist=s.wrist,
            ik_unreachable=float(self.unreachable),
            joint_speed_limited=float(self.speed_limited),
        )
        return out
