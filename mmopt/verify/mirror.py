"""The paper's laws as CasADi expressions: the symbolic mirror of :mod:`mmopt.laws`.

Each function takes CasADi column vectors (SX or MX, length 3) and the same parameter
objects as the numpy laws, and returns an expression; ``if_else``, ``fmin`` and ``fmax``
make the pieces. Denominators and square roots are guarded (``sqrt(fmax(x, TINY))``) so that
no branch, taken or not, can put a NaN or an infinity into a value or a derivative; the
values differ from the numpy laws' only where a distance is below ``sqrt(TINY)`` = 1e-150 m.
The tests evaluate both on thousands of points and require agreement to 1e-12.
"""

from __future__ import annotations

import casadi as ca

from mmopt.laws import MIN_PATH_SPEED
from mmopt.params import Bands, Escape, ObstacleField

#: Guard under square roots and denominators.
TINY = 1e-300

_DEFAULT_ESCAPE = Escape()


def _clip01(x):
    return ca.fmin(ca.fmax(x, 0.0), 1.0)


def _planar(r):
    """``(n, rho)``: the unit vector (x, y, 0)/rho (+x where rho = 0) and rho, guarded."""
    r2 = r[0] ** 2 + r[1] ** 2
    rho = ca.sqrt(ca.fmax(r2, TINY))
    n = ca.if_else(r2 > TINY, ca.vertcat(r[0] / rho, r[1] / rho, 0.0), ca.DM([1.0, 0.0, 0.0]))
    return n, ca.if_else(r2 > TINY, rho, 0.0)


def _norm(r):
    return ca.sqrt(ca.fmax(ca.dot(r, r), TINY))


def arm_coordination_gain(rho, d, bands: Bands):
    """Eq. (2)'s signed gain (see :func:`mmopt.laws.arm_coordination_gain`)."""
    lower = -_clip01((bands.r_lg - rho) / (bands.r_lg - bands.r_la))
    upper = _clip01((d - bands.r_ug) / (bands.r_ua - bands.r_ug))
    return ca.if_else(rho <= bands.r_lg, lower, upper)


def arm_coordination(r_dgb, bands: Bands, v_max: float):
    """Eq. (1)-(2), as :func:`mmopt.laws.arm_coordination`."""
    n, rho = _planar(r_dgb)
    return arm_coordination_gain(rho, _norm(r_dgb), bands) * v_max * n


def obstacle_gain(distance, field: ObstacleField):
    """Eq. (4)'s magnitude profile (see :func:`mmopt.laws.obstacle_gain`)."""
    return _clip01((field.r_u - distance) / (field.r_u - field.r_l))


def obstacle_repulsion(r_ob, field: ObstacleField, v_max: float):
    """Eq. (3)-(4), as :func:`mmopt.laws.obstacle_repulsion`."""
    n, dist = _planar(r_ob)
    return -obstacle_gain(dist, field) * v_max * n


def arbitrate(v_ba, v_bo, v_max: float, escape: Escape = _DEFAULT_ESCAPE):
    """Eq. (5)-(6), as :func:`mmopt.laws.arbitrate`."""
    mean = 0.5 * (v_ba + v_bo)
    if not escape.enabled:
        return mean
    tol = escape.tol * v_max
    cancel = _norm(v_ba + v_bo) <= tol
    full = ca.fabs(_norm(v_ba) - v_max) <= tol
    n, _ = _planar(v_ba)
    t = ca.vertcat(-n[1], n[0], 0.0)
    if escape.side == "right":
        t = -t
    return ca.if_else(ca.logic_and(cancel, full), escape.kappa * v_max * t, mean)


def coordination_factor(r_dgb, bands: Bands):
    """Eq. (12), as :func:`mmopt.laws.coordination_factor`."""
    _, rho = _planar(r_dgb)
    low = _clip01((rho - bands.r_min) / (bands.r_lg - bands.r_min))
    up = _clip01((bands.r_max - _norm(r_dgb)) / (bands.r_max - bands.r_ug))
    return ca.fmin(low, up)


def reference_rate(dr_ds, r_g_err, r_dgb, bands: Bands, v0: float):
    """Eq. (10), as :func:`mmopt.laws.reference_rate`."""
    speed = ca.fmax(_norm(dr_ds), MIN_PATH_SPEED)
    err = ca.if_else(ca.dot(r_g_err, r_g_err) > TINY, _norm(r_g_err), 0.0)
    return v0 * ca.exp(-err) * coordination_factor(r_dgb, bands) / speed


def law_functions(
    bands: Bands, field: ObstacleField, v_max: float, v0: float, escape: Escape
) -> dict[str, ca.Function]:
    """Each law as a CasADi Function of 3-vectors (for evaluation and tests)."""
    a, b, c = (ca.SX.sym(n, 3) for n in ("a", "b", "c"))
    return {
        "arm_coordination": ca.Function(
            "arm_coordination", [a], [arm_coordination(a, bands, v_max)]
        ),
        "obstacle_repulsion": ca.Function(
            "obstacle_repulsion", [a], [obstacle_repulsion(a, field, v_max)]
        ),
        "arbitrate": ca.Function("arbitrate", [a, b], [arbitrate(a, b, v_max, escape)]),
        "coordination_factor": ca.Function(
            "coordination_factor", [a], [coordination_factor(a, bands)]
        ),
        "reference_rate": ca.Function(
            "reference_rate", [a, b, c], [reference_rate(a, b, c, bands, v0)]
        ),
    }
