"""The QP controller's decision variables and what one tick's QP is built from.

One QP per tick over ``x = (v_bx, v_by, yaw_rate, q_dot_1..6, s_dot)``: the base velocity
[m/s], its yaw rate [rad/s], the arm's joint speeds [rad/s] and the reference's rate [1/s].
"""

from __future__ import annotations

from typing import NamedTuple

from mmopt.geometry import FloatArray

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
    offsets: tuple[tuple[float, FloatArray], ...]
    v0: float
    path_speed: float
