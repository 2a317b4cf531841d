"""The QP controller's objective, one task per term.

A :class:`Task` gives its term of the cost ``1/2 x' H x + c' x`` at a tick as an
:class:`Objective`; the QP's objective is their sum. The controller's tasks
(:func:`default_tasks`):

    w_track |v_g(x) - (r'_dg s_dot + k_p e)|^2      gripper tracking (:class:`GripperTracking`)
    w_base |v_b|^2 + w_arm |q_dot|^2                 regularisation (:class:`Regularisation`)
    - w_progress |r'_dg| s_dot                      progress along the path (:class:`Progress`)

``v_g = v_b + yaw_rate z x r_gb + J_arm q_dot`` is the gripper's velocity (on a differential
base ``v_b`` is the driven point's, ``base_map`` times the base variables).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

from mmopt.control.qp.state import VB, YAW, Layout, QPState
from mmopt.params import QPSettings

#: What a cost term holds: numpy arrays (the tick's QP), or CasADi symbols (the
#: ``*_expr`` forms the compiled build is made of).
T = TypeVar("T")


class Objective(NamedTuple, Generic[T]):
    """A cost term ``1/2 x' H x + c' x``: H (n, n), c (n,)."""

    H: T
    c: T


class Task(ABC):
    """A term of the QP's objective."""

    #: The task's name, as reports show it.
    name: str = "task"

    @abstractmethod
    def objective(self, state: QPState) -> Objective:
        """The task's term at ``state``."""

    def objective_expr(self, state: Any) -> Objective:
        """The same term as a CasADi expression of a symbolic state (the same maths): a
        task that defines it beside :meth:`objective` lets the controller compile the
        tick's QP (:mod:`.compiled`); one without it is built by :meth:`objective`."""
        raise NotImplementedError(f"{type(self).__name__} gives no CasADi expression")


class GripperTracking(Task):
    """``w |v_g - r'_dg s_dot - k_p e|^2``: the gripper follows the reference's velocity
    along the path, corrected by ``k_p`` times its error [1/s]."""

    name = "gripper tracking"

    def __init__(self, weight: float, k_p: float) -> None:
        self.weight, self.k_p = float(weight), float(k_p)

    def objective(self, state: QPState) -> Objective:
        lay = Layout.of(state)
        r = state.r_gb
        M = np.zeros((3, lay.n))  # v_g - r'_dg s_dot = M x
        if state.base_map is None:
            M[0, 0] = M[1, 1] = 1.0
            M[0, YAW], M[1, YAW] = -r[1], r[0]
        else:
            M[:2, :3] = state.base_map
            M[0, YAW] -= r[1]
            M[1, YAW] += r[0]
        M[:, lay.qd] = state.J_arm
        M[:, lay.sdot] = -state.dr_ds
        w = 2.0 * self.weight
        return Objective(w * (M.T @ M), (-w * self.k_p) * (M.T @ state.e))

    def objective_expr(self, state) -> Objective:
        import casadi as ca

        lay = Layout.of(state)
        r = state.r_gb
        M = ca.SX.zeros(3, lay.n)
        if state.base_map is None:
            M[0, 0] = M[1, 1] = 1.0
            M[0, YAW], M[1, YAW] = -r[1], r[0]
        else:
            M[:2, :3] = state.base_map
            M[0, YAW] = M[0, YAW] - r[1]
            M[1, YAW] = M[1, YAW] + r[0]
        M[:, lay.qd] = state.J_arm
        M[:, lay.sdot] = -state.dr_ds
        w = 2.0 * self.weight
        return Objective(w * (M.T @ M), (-w * self.k_p) * (M.T @ state.e))


class Regularisation(Task):
    """``w_base (|v_b|^2 + yaw_rate^2) + w_arm |q_dot|^2`` (and a 1e-9 on s_dot, so the
    Hessian is positive definite)."""

    name = "regularisation"

    def __init__(self, w_base: float, w_arm: float, joints: int = 6) -> None:
        lay = Layout(joints)
        reg = np.zeros(lay.n)
        reg[VB] = w_base
        reg[YAW] = w_base
        reg[lay.qd] = w_arm
        reg[lay.sdot] = 1e-9
        self._H = 2.0 * np.diag(reg)

    def objective(self, state: QPState) -> Objective:
        return Objective(self._H, np.zeros(len(self._H)))

    objective_expr = objective  # a constant term


class Progress(Task):
    """``- w |r'_dg| s_dot``: progress along the path rewarded (never forced)."""

    name = "progress"

    def __init__(self, weight: float) -> None:
        self.weight = float(weight)

    def objective(self, state: QPState) -> Objective:
        lay = Layout.of(state)
        c = np.zeros(lay.n)
        c[lay.sdot] = -self.weight * state.path_speed
        return Objective(np.zeros((lay.n, lay.n)), c)

    def objective_expr(self, state) -> Objective:
        import casadi as ca

        lay = Layout.of(state)
        c = ca.SX.zeros(lay.n)
        c[lay.sdot] = -self.weight * state.path_speed
        return Objective(np.zeros((lay.n, lay.n)), c)


def default_tasks(settings: QPSettings, joints: int = 6) -> list[Task]:
    """The controller's tasks with the weights of ``[qp]``, for an arm of ``joints``."""
    return [
        GripperTracking(settings.w_track, settings.k_p),
        Regularisation(settings.w_base, settings.w_arm, joints),
        Progress(settings.w_progress),
    ]
