"""The whole-body model: the Puma 560 on a holonomic XR4000 base, in pinocchio (9 DOF).

The base is pinocchio's planar joint (x, y, yaw; its configuration is
``(x, y, cos yaw, sin yaw)`` and its velocity is expressed in the base frame); the six arm
joints are revolute about their DH z axes, their placements the fixed part
``Tz(d) Tx(a) Rx(alpha)`` of each standard DH link. The flange is an operational frame.

XR4000 figures (assumptions, stated here because the paper gives none): the arm's DH
frame 0 sits on the platform's vertical axis at ``MOUNT_HEIGHT`` above the floor; the
platform is a cylinder of radius ``BASE_RADIUS``; its top speed is the paper's
V_max = 0.2 m/s (Section 6), its top yaw rate ``BASE_YAW_RATE`` and its acceleration limit
``BASE_ACCEL_MAX``.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from mmopt.errors import InputError
from mmopt.geometry import FloatArray
from mmopt.robot.puma560 import Puma560

#: Height of the arm's mounting surface above the floor [m] (assumed).
MOUNT_HEIGHT = 0.70
#: Radius of the XR4000's body [m] (assumed).
BASE_RADIUS = 0.31
#: The base's top speed [m/s] (the paper's V_max) and yaw rate [rad/s] (assumed).
BASE_SPEED = 0.2
BASE_YAW_RATE = 0.5
#: The base's acceleration limit [m/s^2] (assumed: a heavy platform; the paper gives none).
#: The time-optimal baselines use it unless a problem sets ``sim.base_accel_max``.
BASE_ACCEL_MAX = 0.5

FLANGE = "flange"


def _placement(d: float, a: float, alpha: float) -> pin.SE3:
    R = np.array(
        [
            [1.0, 0.0, 0.0],
            [0.0, math.cos(alpha), -math.sin(alpha)],
            [0.0, math.sin(alpha), math.cos(alpha)],
        ]
    )
    return pin.SE3(R, np.array([a, 0.0, d]))


class WholeBody:
    """The 9-DOF mobile manipulator: ``(x, y, yaw, q1 ... q6)``.

    Attributes:
        puma: The arm's kinematic description.
        model: The pinocchio model (nq = 10, nv = 9).
        data: Its pinocchio data.
        flange_id: The flange frame's index.
    """

    def __init__(self, puma: Puma560 | None = None, mount_height: float = MOUNT_HEIGHT) -> None:
        self.puma = Puma560() if puma is None else puma
        model = pin.Model()
        model.name = "xr4000_puma560"
        base = model.addJoint(
            0,
            pin.JointModelPlanar(),
            pin.SE3.Identity(),
            "base",
            np.full(3, 1e3),
            np.array([BASE_SPEED, BASE_SPEED, BASE_YAW_RATE]),
            np.array([-1e3, -1e3, -1.01, -1.01]),
            np.array([1e3, 1e3, 1.01, 1.01]),
        )
        parent = base
        placement = pin.SE3(np.eye(3), np.array([0.0, 0.0, mount_height]))
        p = self.puma
        for i in range(6):
            parent = model.addJoint(
                parent,
                pin.JointModelRZ(),
                placement,
                f"joint{i + 1}",
                np.array([1e3]),
                np.array([p.qd_max[i]]),
                np.array([p.q_min[i]]),
                np.array([p.q_max[i]]),
            )
            placement = _placement(p.d[i], p.a[i], p.alpha[i])
        self.flange_id = model.addFrame(
            pin.Frame(FLANGE, parent, placement, pin.FrameType.OP_FRAME)
        )
        self.mount_height = mount_height
        self.model = model
        self.data = model.createData()

    @staticmethod
    def configuration(base: ArrayLike, q_arm: ArrayLike) -> FloatArray:
        """Pinocchio's configuration (10,) from ``base = (x, y, yaw)`` and arm joints (6,)."""
        b = np.asarray(base, dtype=np.float64)
        q = np.asarray(q_arm, dtype=np.float64)
        if (
            b.shape != (3,)
            or q.shape != (6,)
            or not (np.isfinite(b).all() and np.isfinite(q).all())
        ):
            raise InputError(
                "configuration",
                f"expected finite base (3,) and q_arm (6,), got {b.shape}, {q.shape}",
            )
        return np.r_[b[0], b[1], math.cos(b[2]), math.sin(b[2]), q]

    def fk(self, q: ArrayLike) -> FloatArray:
        """The flange pose in the world (4, 4) for a pinocchio configuration (10,)."""
        q = np.asarray(q, dtype=np.float64)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.flange_id].homogeneous.copy()

    def arm_jacobian(self, q_arm: FloatArray) -> FloatArray:
        """The flange's linear Jacobian over the arm's joints (3, 6) [m/rad], in the arm
        base's axes: :meth:`jacobian`'s rows 0-2, columns 3-8 with the base at the origin,
        for finite joints ``q_arm`` (6,) (not checked: a controller's tick)."""
        cfg = np.empty(10)
        cfg[:4] = (0.0, 0.0, 1.0, 0.0)
        cfg[4:] = q_arm
        J = pin.computeFrameJacobian(
            self.model, self.data, cfg, self.flange_id, pin.LOCAL_WORLD_ALIGNED
        )
        return J[:3, 3:]

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """The flange's Jacobian (6, 9): linear then angular velocity in the world's axes.

        Columns: the base's world-frame velocity ``(x_dot, y_dot, yaw_dot)``, then the arm's
        joint speeds. (Pinocchio's planar joint takes its velocity in the base frame; the
        first two columns are rotated here so that they answer to world-frame velocities.)
        """
        q = np.asarray(q, dtype=np.float64)
        J = pin.computeFrameJacobian(
            self.model, self.data, q, self.flange_id, pin.LOCAL_WORLD_ALIGNED
        )
        c, s = q[2], q[3]
        J = J.copy()
        J[:, :2] = J[:, :2] @ np.array([[c, s], [-s, c]])
        return J
