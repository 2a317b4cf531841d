"""The QP controller's decision variables and what one tick's QP is built from.

One QP per tick over ``x = (v_bx, v_by, yaw_rate, q_dot_1..n, s_dot)``: the base velocity
[m/s], its yaw rate [rad/s], the arm's n joint speeds [rad/s] and the reference's rate [1/s]
(:class:`Layout`; the module's constants are the Puma's, n = 6). On a holonomic base the base
velocity is the world's (the base keeps heading 0); on a differential one it is the axle's
in the base's frame, forward and lateral (the lateral held at 0: the wheels do not slip),
and the driven point's world velocity is ``base_map`` times the base variables
(:attr:`QPState.base_map`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

from mmopt.geometry import FloatArray

#: Variable layout (the Puma's: 6 joints; :class:`Layout` for any arm).
VB = slice(0, 2)
YAW = 2
QD = slice(3, 9)
SDOT = 9
N_VARS = 10


class Layout(NamedTuple):
    """The variables of a QP over an arm of ``joints`` joints: the base's three
    (:data:`VB`, :data:`YAW`), the joint speeds, the reference's rate."""

    joints: int

    @property
    def qd(self) -> slice:
        return slice(3, 3 + self.joints)

    @property
    def sdot(self) -> int:
        return 3 + self.joints

    @property
    def n(self) -> int:
        return 4 + self.joints

    @classmethod
    def of(cls, state: QPState | Any) -> Layout:
        """The layout of ``state``'s QP (its Jacobian's columns: numbers or symbols)."""
        return cls(int(state.J_arm.shape[1]))


class QPState(NamedTuple):
    """What one QP is built from (the controller's view of the robot now).

    Attributes:
        dt: The arm tick [s].
        hold: The base period [s] if the base is free this tick, else None.
        r_dg: Desired gripper (3,) [m]. dr_ds: its path derivative (3,).
        r_gb: Gripper from the base, measured (3,) [m].
        e: Gripper error as seen, ``r_dg - (b_hat + r_gb)`` (3,) [m].
        q: Arm joints (n,) [rad]. J_arm: the gripper's Jacobian (3, n) [m/rad], in the
            world's axes (the Puma's: its wrist centre's).
        b_hat: Base position from odometry (2,) [m].
        v_b: The base command in force (2,) [m/s] (used when the base is fixed).
        offsets: Per obstacle, (distance [m], unit away direction (2,)), at base ticks
            (empty at arm ticks, where the base velocity is held).
        v0: The nominal speed of eq. (10) here [m/s] (the cap on progress).
        path_speed: ``|r'_dg(s)|`` [m per unit of s].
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
    offsets: tuple[tuple[float | FloatArray, FloatArray], ...]
    v0: float
    path_speed: float
    base_map: FloatArray | None = None
    escape: FloatArray | None = None
