"""The paper's control laws, as pure vectorised functions.

Every law takes arrays with leading batch axes (which broadcast against each other) and
returns float64 arrays; vectors have a last axis of 3 and are expressed in the inertial
frame at the height of the arm's shoulder. Every finite input gives a finite output; NaN or
infinity in an input raises :class:`mmopt.InputError` naming the argument.

Notation (``docs/reading_of_the_paper.md``, which gives mmopt's reading of every
equation): for a vector r from the base, ``rho(r) = sqrt(x^2 + y^2)`` (distance
from the arm's vertical axis), ``d(r) = |r|`` (distance from the shoulder) and
``n(r) = (x, y, 0) / rho`` (eq. 1). Where a direction is undefined (a zero vector) the
laws use :data:`mmopt.geometry.FALLBACK_DIRECTION`, the inertial +x axis.

Each law the closed loop calls every tick also has an ``*_unchecked`` form: the same
arithmetic, on inputs already checked (float64 arrays, finite, broadcasting; parameters
positive). The loop's ticks (:func:`mmopt.control.reactive.base_law`,
:func:`~mmopt.control.reactive.arm_law`) check their own inputs once and chain these: each
law's output is finite for finite inputs (or the law says it overflowed), so the checks
between the laws of one tick are already made.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from mmopt.errors import ConfigError, InputError
from mmopt.geometry import (
    FloatArray,
    as_scalars,
    as_vectors,
    clamp,
    planar_direction,
    spherical_distance,
    turn_left,
)
from mmopt.params import Bands, Escape, ObstacleField

#: Floor on |r'_dg(s)| in eq. (10) [m per unit of s], so that a stationary parametrisation
#: gives a large but finite rate instead of a division by zero.
MIN_PATH_SPEED = 1e-12

_DEFAULT_ESCAPE = Escape()


def _batch(**arrays: FloatArray) -> None:
    """InputError unless the arrays' batch axes (all but the vector axis) broadcast."""
    shapes = {k: v.shape[:-1] for k, v in arrays.items()}
    try:
        np.broadcast_shapes(*shapes.values())
    except ValueError:
        shown = ", ".join(f"{k} {v.shape}" for k, v in arrays.items())
        raise InputError(
            ", ".join(arrays), f"expected batch axes that broadcast together, got {shown}"
        ) from None


def finite_result(out: FloatArray, what: str, names: str) -> FloatArray:
    """``out``, or InputError naming ``names`` where finite inputs overflowed float64."""
    if not np.isfinite(out).all():
        raise InputError(names, f"{what} overflows float64 for these (finite) inputs")
    return out


def positive(x: ArrayLike, name: str) -> FloatArray:
    """``x`` as a float64 array, every entry finite and positive (ConfigError naming
    ``name`` otherwise)."""
    a = as_scalars(x, name)
    if not (a > 0.0).all():
        raise ConfigError(name, x if a.ndim == 0 else a[a <= 0.0][0], "a positive number")
    return a


def arm_coordination_gain(p: FloatArray, d: FloatArray, bands: Bands) -> FloatArray:
    """The signed gain of eq. (2), in [-1, 1], from rho ``p`` and d ``d`` of r_dgb [m].

    Lower cases (rho): -1 below R_LA, the ramp ``-(R_LG - rho)/(R_LG - R_LA)`` on
    [R_LA, R_LG]. Upper cases (d): the ramp ``(d - R_UG)/(R_UA - R_UG)`` on [R_UG, R_UA],
    1 beyond R_UA. 0 elsewhere (the dead zone). Where a lower and an upper case both hold
    (only above the height restriction) the lower case wins.
    """
    return _gain(as_scalars(p, "rho"), as_scalars(d, "d"), bands)


def _gain(p: FloatArray, d: FloatArray, bands: Bands) -> FloatArray:
    """:func:`arm_coordination_gain` of checked ``p`` and ``d``."""
    with np.errstate(over="ignore"):  # a huge distance saturates the ramp, as it should
        lower = -clamp((bands.r_lg - p) / (bands.r_lg - bands.r_la), 0.0, 1.0)
        upper = clamp((d - bands.r_ug) / (bands.r_ua - bands.r_ug), 0.0, 1.0)
    return np.where(p <= bands.r_lg, lower, upper)


def arm_coordination(r_dgb: ArrayLike, bands: Bands, v_max: ArrayLike) -> FloatArray:
    """Eq. (1)–(2): the arm-coordination base velocity ``v_ba = g V_max n(r_dgb)`` [m/s].

    Args:
        r_dgb: Desired gripper position from the base (..., 3) [m].
        bands: The distance bands.
        v_max: Top base speed [m/s], broadcasting against the batch axes.

    Returns:
        ``v_ba`` (..., 3), horizontal (z = 0) [m/s].

    Departures from the letter of the paper: eq. (2) writes ``||r̂_dgb||``, the norm of a
    unit vector, where a distance is meant. As mmopt reads it
    (``docs/reading_of_the_paper.md``), the lower bands compare with rho and the upper bands
    with d; where both hold the lower case wins; at rho = 0 (direction undefined) n = +x, so
    the base backs away along -x.
    """
    return arm_coordination_unchecked(as_vectors(r_dgb, "r_dgb"), bands, positive(v_max, "v_max"))


#: The largest float: a distance past it (|r| overflows) is beyond every band.
_TOP = float(np.finfo(np.float64).max)


def arm_coordination_unchecked(r: FloatArray, bands: Bands, v: FloatArray) -> FloatArray:
    """:func:`arm_coordination` of checked inputs (module docstring)."""
    with np.errstate(over="ignore"):
        n, p = planar_direction(r)
        d = spherical_distance(r)
    g = _gain(np.minimum(p, _TOP), np.minimum(d, _TOP), bands)
    return (g * v)[..., None] * n


def obstacle_gain(distance: ArrayLike, field: ObstacleField) -> FloatArray:
    """The magnitude profile of eq. (4), in [0, 1], at base–obstacle ``distance`` [m].

    1 inside R_L, ``(R_U - dist)/(R_U - R_L)`` on [R_L, R_U), 0 beyond. (Eq. 4 leaves the
    points dist = R_L and dist = R_U out of every case; the ramp is continuous there, so we
    close it on both ends.)
    """
    return _obstacle_gain(as_scalars(distance, "distance"), field)


def _obstacle_gain(dist: FloatArray, field: ObstacleField) -> FloatArray:
    with np.errstate(over="ignore"):  # a huge distance saturates the ramp, as it should
        return clamp((field.r_u - dist) / (field.r_u - field.r_l), 0.0, 1.0)


def repulsion_from(
    distance: FloatArray, away: FloatArray, field: ObstacleField, v_max: FloatArray
) -> FloatArray:
    """Eq. (4) given the distance (...) and the unit direction away from the obstacle (..., 3).

    The form shared by point obstacles and large ones (walls, polygons: the distance and
    direction from their closest point, Section 2.2).
    """
    unit = as_vectors(away, "away")
    dist = as_scalars(distance, "distance")
    return repulsion_from_unchecked(dist, unit, field, positive(v_max, "v_max"))


def repulsion_from_unchecked(
    distance: FloatArray, away: FloatArray, field: ObstacleField, v_max: FloatArray
) -> FloatArray:
    """:func:`repulsion_from` of checked inputs (module docstring)."""
    return (_obstacle_gain(distance, field) * v_max)[..., None] * away


def obstacle_repulsion(r_ob: ArrayLike, field: ObstacleField, v_max: ArrayLike) -> FloatArray:
    """Eq. (3)–(4): the repulsion ``v_bo = -g V_max r_ob/|r_ob|`` of one point obstacle [m/s].

    Args:
        r_ob: Obstacle position from the base (..., 3) [m]; only x and y are used (the
            obstacles are low and block the base only, Section 2.2).
        field: R_L and R_U of the field.
        v_max: Top base speed [m/s].

    Returns:
        ``v_bo`` (..., 3), horizontal [m/s].

    An obstacle at the base centre (r_ob = 0, direction undefined) takes r̂_ob = +x, so the
    base is pushed along -x at V_max.
    """
    r = as_vectors(r_ob, "r_ob")
    v = positive(v_max, "v_max")
    with np.errstate(over="ignore"):
        n, dist = planar_direction(r)
    # a distance past the largest float (rho overflows) is beyond the field: no repulsion
    return repulsion_from(np.minimum(dist, np.finfo(np.float64).max), -n, field, v)


def combine_repulsions(
    v_each: ArrayLike, distance: ArrayLike, field: ObstacleField, v_max: ArrayLike
) -> FloatArray:
    """Combine the repulsions of several obstacles under ``field.policy`` [m/s].

    Args:
        v_each: Each obstacle's repulsion (..., m, 3) [m/s].
        distance: Each obstacle's distance from the base (..., m) [m].
        field: Its ``policy`` decides: ``"nearest"`` keeps only the nearest obstacle's
            repulsion (the paper assumes at most one obstacle influences any base position;
            ties go to the first listed); ``"capped_sum"`` sums them and caps the norm at
            V_max (it can create a trap between two obstacles).
        v_max: Top base speed [m/s].

    Returns:
        The obstacle behaviour ``v_bo`` (..., 3). With no obstacles (m = 0), zero.
    """
    v = as_vectors(v_each, "v_each")
    dist = as_scalars(distance, "distance")
    return combine_repulsions_unchecked(v, dist, field, positive(v_max, "v_max"))


def combine_repulsions_unchecked(
    v: FloatArray, dist: FloatArray, field: ObstacleField, vmax: FloatArray
) -> FloatArray:
    """:func:`combine_repulsions` of checked inputs (module docstring)."""
    if v.shape[-2] == 0:
        return np.zeros((*v.shape[:-2], 3))
    if field.policy == "nearest":
        k = np.argmin(dist, axis=-1)
        return np.take_along_axis(v, k[..., None, None], axis=-2)[..., 0, :]
    with np.errstate(over="ignore", invalid="ignore"):
        total = v.sum(axis=-2)
        norm = spherical_distance(total)
        out = total * np.minimum(1.0, vmax / np.where(norm > 0.0, norm, 1.0))[..., None]
    if np.isfinite(norm).all() and np.isfinite(out).all():
        return out
    # Extreme magnitudes (the sum or its norm overflowed): sum the repulsions scaled by the
    # largest entry m, then cap: total * min(1, V/|total|) = (total/m) * min(m, V/|total/m|).
    m = np.max(np.abs(v), axis=(-2, -1))
    unit = np.where(m > 0.0, m, 1.0)
    scaled = (v / unit[..., None, None]).sum(axis=-2)
    n = spherical_distance(scaled)
    return scaled * np.minimum(unit, vmax / np.where(n > 0.0, n, 1.0))[..., None]


def escape_condition(
    v_ba: FloatArray, v_bo: FloatArray, v_max: FloatArray, escape: Escape
) -> FloatArray:
    """Where eq. (6) applies: ``v_ba = -v_bo != 0`` and ``|v_ba| = V_max``, to ``escape.tol``.

    Both equalities are taken within ``escape.tol * V_max``. Returns a boolean array (...).
    """
    v_ba, v_bo = as_vectors(v_ba, "v_ba"), as_vectors(v_bo, "v_bo")
    v_max = positive(v_max, "v_max")
    _batch(v_ba=v_ba, v_bo=v_bo)
    return _escape_condition(v_ba, v_bo, v_max, escape)


def _escape_condition(
    v_ba: FloatArray, v_bo: FloatArray, v_max: FloatArray, escape: Escape
) -> np.ndarray:
    tol = escape.tol * v_max
    cancel = spherical_distance(0.5 * v_ba + 0.5 * v_bo) <= 0.5 * tol
    full = np.abs(spherical_distance(v_ba) - v_max) <= tol
    return cancel & full & escape.enabled


def arbitrate(
    v_ba: ArrayLike, v_bo: ArrayLike, v_max: ArrayLike, escape: Escape = _DEFAULT_ESCAPE
) -> FloatArray:
    """Eq. (5)–(6): the base command ``v_b`` [m/s] from the two behaviours.

    ``v_b = (v_ba + v_bo)/2`` (eq. 5), except where ``v_ba = -v_bo != 0`` and
    ``|v_ba| = V_max`` (within ``escape.tol`` of V_max, see :func:`escape_condition`):
    there ``v_b = kappa V_max t`` (eq. 6), with ``t`` the unit vector of ``v_ba`` turned by
    +90 degrees about z (``side="left"``) or -90 degrees (``"right"``).

    Eq. (6) only asks for some ``eps`` perpendicular to ``v_ba`` with ``|eps| < V_max``;
    kappa and the side make that choice definite. Within R_L of an obstacle the escape can
    close on it at most ``kappa V_max tol`` (Theorem 2.1 holds exactly at tol -> 0).

    Args:
        v_ba: Arm-coordination behaviour (..., 3) [m/s], horizontal.
        v_bo: Obstacle behaviour (..., 3) [m/s], horizontal.
        v_max: Top base speed [m/s].
        escape: Settings of eq. (6).
    """
    a = as_vectors(v_ba, "v_ba")
    b = as_vectors(v_bo, "v_bo")
    v = positive(v_max, "v_max")
    _batch(v_ba=a, v_bo=b)
    return arbitration_unchecked(a, b, v, escape)[0]


def arbitration_unchecked(
    a: FloatArray, b: FloatArray, v: FloatArray, escape: Escape = _DEFAULT_ESCAPE
) -> tuple[FloatArray, np.ndarray]:
    """:func:`arbitrate` of checked inputs (module docstring), with where eq. (6) made the
    command (:func:`escape_condition`, boolean (...)): one evaluation of the condition
    serves both (the base tick reports it)."""
    mean = 0.5 * a + 0.5 * b  # halves first: no overflow (the same bits as 0.5 (a + b))
    if not escape.enabled:
        return mean, np.zeros(mean.shape[:-1], dtype=bool)
    hit = _escape_condition(a, b, v, escape)
    if not hit.any():
        return mean, hit
    n, _ = planar_direction(a)
    t = turn_left(n) if escape.side == "left" else -turn_left(n)
    return np.where(hit[..., None], (escape.kappa * v)[..., None] * t, mean), hit


def coordination_factor(r_dgb: ArrayLike, bands: Bands) -> FloatArray:
    """Eq. (12): the coordination factor ``C(r_dgb)`` in [0, 1].

    ``C = min(C_low, C_up)`` with ``C_low = clip((rho - R_min)/(R_LG - R_min), 0, 1)`` and
    ``C_up = clip((R_max - d)/(R_max - R_UG), 0, 1)``.

    Departure from the letter of the paper: eq. (12) tests the lower ramp with rho but
    computes its value from ``|r_dgb|``; with that mix C jumps at R_min. Here the lower ramp
    uses rho for both test and value, so C is continuous.

    Args:
        r_dgb: Desired gripper position from the base (..., 3) [m].
        bands: The distance bands.
    """
    return coordination_factor_unchecked(as_vectors(r_dgb, "r_dgb"), bands)


def coordination_factor_unchecked(r: FloatArray, bands: Bands) -> FloatArray:
    """:func:`coordination_factor` of a checked ``r`` (module docstring)."""
    d = spherical_distance(r)
    with np.errstate(over="ignore"):  # a huge distance saturates the ramp, as it should
        p = np.hypot(r[..., 0], r[..., 1])
        low = clamp((p - bands.r_min) / (bands.r_lg - bands.r_min), 0.0, 1.0)
        up = clamp((bands.r_max - d) / (bands.r_max - bands.r_ug), 0.0, 1.0)
    return np.minimum(low, up)


def coordination_factor_one(r_dgb: Sequence[float] | FloatArray, bands: Bands) -> float:
    """:func:`coordination_factor` (eq. 12) of one point ``r_dgb`` (3,) [m], in scalar
    arithmetic: the same ramps, without an array's overhead (a controller's tick)."""
    x, y, z = float(r_dgb[0]), float(r_dgb[1]), float(r_dgb[2])
    low = (math.hypot(x, y) - bands.r_min) / (bands.r_lg - bands.r_min)
    up = (bands.r_max - math.hypot(x, y, z)) / (bands.r_max - bands.r_ug)
    return min(_unit_ramp(low), _unit_ramp(up))


def _unit_ramp(v: float) -> float:
    return 0.0 if v <= 0.0 else 1.0 if v >= 1.0 else v


def reference_rate(
    dr_ds: ArrayLike,
    r_g_err: ArrayLike,
    r_dgb: ArrayLike,
    bands: Bands,
    v0: ArrayLike,
    coordination: FloatArray | None = None,
) -> FloatArray:
    """Eq. (10): the virtual vehicle's rate ``s_dot = v0 exp(-|r_g,err|) C(r_dgb) / |r'_dg(s)|``.

    Args:
        dr_ds: Path derivative ``r'_dg(s)`` (..., 3) [m per unit of s].
        r_g_err: Tracking error ``r_dg - r_g`` (..., 3) [m].
        r_dgb: Desired gripper position from the base (..., 3) [m].
        bands: The distance bands (for C, eq. 12).
        v0: Nominal speed along the path [m/s].
        coordination: ``C(r_dgb)`` of eq. (12) where the caller has it already
            (:func:`coordination_factor` of the same ``r_dgb`` and ``bands``).

    Returns:
        ``s_dot`` (...) [units of s per second], >= 0. The reference point then moves at
        ``v0 exp(-|e|) C`` [m/s] along the path (eq. 11). ``|r'|`` is floored at
        :data:`MIN_PATH_SPEED` so the result stays finite.

    Note: ``exp(-|e|)`` takes the error in metres, as the paper writes it.
    """
    dr = as_vectors(dr_ds, "dr_ds")
    err = as_vectors(r_g_err, "r_g_err")
    speed = positive(v0, "v0")
    c = coordination_factor(r_dgb, bands) if coordination is None else coordination
    _batch(dr_ds=dr, r_g_err=err, r_dgb=np.asarray(r_dgb, dtype=np.float64))
    return reference_rate_unchecked(dr, err, speed, c)


def reference_rate_unchecked(
    dr: FloatArray, err: FloatArray, speed: FloatArray, c: FloatArray
) -> FloatArray:
    """:func:`reference_rate` of checked inputs and the coordination factor ``c``
    (module docstring); InputError as it, where finite inputs overflow."""
    with np.errstate(over="ignore"):
        rate = (
            speed
            * np.exp(-spherical_distance(err))
            * c
            / np.maximum(spherical_distance(dr), MIN_PATH_SPEED)
        )
    return finite_result(rate, "v0 exp(-|e|) C / |r'|", "v0, dr_ds")


def gripper_velocity(r_g_err: ArrayLike, gamma: ArrayLike) -> FloatArray:
    """Eq. (13): the gripper velocity ``v_g = gamma r_g,err`` [m/s], gamma in [1/s]."""
    err = as_vectors(r_g_err, "r_g_err")
    g = positive(gamma, "gamma")
    with np.errstate(over="ignore"):  # said in words below, for this call's arguments
        out = g[..., None] * err
    return finite_result(out, "gamma r_g,err", "r_g_err, gamma")


def gripper_position_command(r_gb: ArrayLike, r_dgb: ArrayLike, gamma: ArrayLike) -> FloatArray:
    """Section 6, the position form of eq. (13): ``r_g,out = (1 - gamma) r_gb + gamma r_dgb``.

    The paper's robot takes position commands each arm tick; ``r_gb`` comes from the arm's
    joint sensors and ``r_dgb`` from odometry. gamma is the dimensionless blend per tick, in
    (0, 1); it matches the continuous form at ``-ln(1 - gamma) * f_arm`` [1/s].

    Args:
        r_gb: Gripper position from the base, measured (..., 3) [m].
        r_dgb: Desired gripper position from the base (..., 3) [m].
        gamma: Blend per tick, in (0, 1).

    Returns:
        The commanded gripper position from the base (..., 3) [m].
    """
    now = as_vectors(r_gb, "r_gb")
    goal = as_vectors(r_dgb, "r_dgb")
    _batch(r_gb=now, r_dgb=goal)
    return gripper_position_command_unchecked(now, goal, blend(gamma))


def blend(gamma: ArrayLike) -> FloatArray:
    """``gamma`` of the position form of eq. (13), checked: in (0, 1) (ConfigError else)."""
    g = positive(gamma, "gamma")
    if not (g < 1.0).all():
        raise ConfigError("gamma", gamma, "a value in (0, 1) for the position form of eq. (13)")
    return g


def gripper_position_command_unchecked(
    now: FloatArray, goal: FloatArray, g: FloatArray
) -> FloatArray:
    """:func:`gripper_position_command` of checked inputs (``g``: :func:`blend`'s) (module
    docstring); InputError as it, where finite inputs overflow."""
    with np.errstate(over="ignore", invalid="ignore"):
        out = now + g[..., None] * (goal - now)
    return finite_result(out, "the command", "r_gb, r_dgb")
