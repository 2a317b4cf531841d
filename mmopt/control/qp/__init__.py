"""The QP whole-body velocity controller, built from task and limit objects.

:class:`QPController` poses one QP per tick: the :mod:`.tasks`' objective under the
:mod:`.limits`, assembled by :func:`build_qp` into an inspectable ``qpsolvers.Problem``
and solved by :func:`solve_qp` (OSQP by default; any qpsolvers backend). The README's QP
section shows the objects; notebook 03 adds a limit of its own.
"""

from mmopt.control.qp.build import FreeForm, QPBuild, build_qp, free_form, held_variables
from mmopt.control.qp.controller import QPController
from mmopt.control.qp.limits import (
    Box,
    Constraint,
    EscapeSpeed,
    JointPositionLimit,
    JointSpeedLimit,
    Limit,
    LowerBand,
    ObstacleBarrier,
    ProgressLimit,
    SpeedPolygon,
    UpperBand,
    YawRateLimit,
    default_limits,
    obstacle_margin,
)
from mmopt.control.qp.solve import CHECK_TOL, SPARSE_SOLVERS, max_violation, solve_qp
from mmopt.control.qp.state import N_VARS, QD, SDOT, VB, YAW, QPState
from mmopt.control.qp.tasks import (
    GripperTracking,
    Objective,
    Progress,
    Regularisation,
    Task,
    default_tasks,
)

__all__ = [
    "CHECK_TOL",
    "N_VARS",
    "QD",
    "SDOT",
    "SPARSE_SOLVERS",
    "VB",
    "YAW",
    "Box",
    "Constraint",
    "EscapeSpeed",
    "FreeForm",
    "GripperTracking",
    "JointPositionLimit",
    "JointSpeedLimit",
    "Limit",
    "LowerBand",
    "Objective",
    "ObstacleBarrier",
    "Progress",
    "ProgressLimit",
    "QPBuild",
    "QPController",
    "QPState",
    "Regularisation",
    "SpeedPolygon",
    "Task",
    "UpperBand",
    "YawRateLimit",
    "build_qp",
    "default_limits",
    "default_tasks",
    "free_form",
    "held_variables",
    "max_violation",
    "obstacle_margin",
    "solve_qp",
]
