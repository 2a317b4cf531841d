"""Geometry shared by the laws: distances, safe normalisation, closest points.

Every function takes arrays with leading batch axes and broadcasts them; the last axis is
the vector's (3 for points in space, 2 for points in the plane).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mmopt.errors import InputError

FloatArray = NDArray[np.float64]

#: The direction used where a direction is undefined (a zero vector): the inertial +x axis.
FALLBACK_DIRECTION: FloatArray = np.array([1.0, 0.0, 0.0])
FALLBACK_DIRECTION.flags.writeable = False


def clamp(x: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> FloatArray:
    """``x`` limited to ``[lo, hi]``, elementwise: ``np.clip``'s value (NaN stays NaN),
    without its per-call overhead, which the simulators' inner loops feel."""
    return np.minimum(np.maximum(x, lo), hi)


def _float_array(x: ArrayLike, name: str) -> FloatArray:
    """``x`` as a float64 array, or InputError naming ``name`` if it holds no numbers (a
    string, None, a ragged list)."""
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        shown = repr(x)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise InputError(name, f"expected numbers, got {shown}") from None


def as_vectors(x: ArrayLike, name: str, dim: int = 3) -> FloatArray:
    """``x`` as a float64 array whose last axis has length ``dim``, every entry finite.

    Raises:
        InputError: naming ``name`` if it holds no numbers, the shape is wrong or an entry
            is NaN or infinite.
    """
    a = _float_array(x, name)
    if a.ndim == 0 or a.shape[-1] != dim:
        raise InputError(name, f"expected an array of shape (..., {dim}), got shape {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(
            name, f"expected finite numbers, got {a[tuple(bad)]} at index {tuple(bad.tolist())}"
        )
    return a


def as_scalars(x: ArrayLike, name: str) -> FloatArray:
    """``x`` as a float64 array with every entry finite (any shape; InputError naming
    ``name`` otherwise)."""
    a = _float_array(x, name)
    if not np.isfinite(a).all():
        raise InputError(name, "expected finite numbers, got NaN or infinity")
    return a


def rho(r: FloatArray) -> FloatArray:
    """Cylindrical distance ``sqrt(x^2 + y^2)`` of ``r`` (..., 3) from the vertical axis [m]."""
    return np.hypot(r[..., 0], r[..., 1])


def spherical_distance(r: FloatArray) -> FloatArray:
    """Spherical distance ``|r|`` of ``r`` (..., 3) from the origin [m]; finite for every
    finite ``r`` (where the squares overflow, ``r`` is scaled by its largest entry first)."""
    d = np.sqrt(np.einsum("...i,...i->...", r, r))
    if np.isfinite(d).all():
        return d
    m = np.max(np.abs(r), axis=-1)
    finite = np.isfinite(m)  # an infinite or NaN entry keeps its inf or NaN distance
    scaled = r / np.where(finite & (m > 0.0), m, 1.0)[..., None]
    with np.errstate(over="ignore"):  # |r| beyond the largest float is inf, as it is
        rescaled = m * np.sqrt(np.einsum("...i,...i->...", scaled, scaled))
    return np.where(np.isfinite(d) | ~finite, d, rescaled)


def planar_direction(r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The unit vector ``(x, y, 0) / rho`` of eq. (1), and rho.

    Where rho is 0 the direction is undefined; :data:`FALLBACK_DIRECTION` (+x) is returned.
    The components are scaled by the larger before they are squared, so the direction is a
    unit vector at every finite magnitude (subnormal ones included, where x / rho is not).
    """
    p = rho(r)
    n = np.zeros(np.broadcast_shapes(r.shape), dtype=np.float64)
    n[..., :2] = unit_planar(r[..., :2], p)
    return np.where((p > 0.0)[..., None], n, FALLBACK_DIRECTION), p


#: Lengths within which ``v / |v|`` is a unit vector to rounding as it stands [m].
_PLAIN_LENGTHS = (1e-150, 1e150)


def unit_planar(v: FloatArray, length: FloatArray | None = None) -> FloatArray:
    """``v / |v|`` for planar vectors ``v`` (..., 2) (``length``: their lengths, if known);
    zero where ``v`` is zero. Vectors of extreme magnitude (subnormal, or near overflow) are
    scaled by their larger component first, so the result is a unit vector at every finite
    magnitude; the others are divided as they are."""
    length = np.hypot(v[..., 0], v[..., 1]) if length is None else length
    lo, hi = _PLAIN_LENGTHS
    if ((length > lo) & (length < hi)).all():
        return v / length[..., None]
    m = np.max(np.abs(v), axis=-1, keepdims=True)
    scaled = v / np.where(m > 0.0, m, 1.0)
    norm = np.hypot(scaled[..., 0], scaled[..., 1])[..., None]
    return scaled / np.where(norm > 0.0, norm, 1.0)


def yaw_matrix(theta: float) -> FloatArray:
    """The rotation (3, 3) by ``theta`` [rad] about the vertical: a base's axes to the
    world's at heading ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)))


def turn_left(v: FloatArray) -> FloatArray:
    """``v`` (..., 3) turned by +90 degrees about z: ``(-y, x, 0)``."""
    out = np.zeros_like(v)
    out[..., 0] = -v[..., 1]
    out[..., 1] = v[..., 0]
    return out


def closest_point_on_segments(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """The point of segment ``[a, b]`` nearest to ``p``; all broadcast, last axis 2 or 3.

    A degenerate segment (``a == b``) gives ``a``.
    """
    ab = b - a
    denom = np.einsum("...i,...i->...", ab, ab)
    t = np.einsum("...i,...i->...", p - a, ab) / np.where(denom > 0.0, denom, 1.0)
    t = clamp(np.where(denom > 0.0, t, 0.0), 0.0, 1.0)
    return a + t[..., None] * ab


def polygon_closest_point(p: FloatArray, vertices: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The nearest point of a polygon's boundary to planar points ``p`` (..., 2), and inside.

    Args:
        p: Query points (..., 2) [m].
        vertices: The polygon's vertices (k, 2) in order (either sense), k >= 3; the last
            joins the first.

    Returns:
        ``(closest, inside)``: closest boundary points (..., 2) and a boolean array (...)
        that is True where ``p`` lies strictly inside the polygon (even-odd rule).
    """
    a = vertices
    b = np.roll(vertices, -1, axis=0)
    q = p[..., None, :]  # (..., 1, 2) against k edges
    c = closest_point_on_segments(q, a, b)  # (..., k, 2)
    d2 = np.einsum("...ki,...ki->...k", c - q, c - q)
    k = np.argmin(d2, axis=-1)
    closest = np.take_along_axis(c, k[..., None, None], axis=-2)[..., 0, :]
    # Even-odd ray casting along +x.
    ya, yb = a[:, 1], b[:, 1]
    py = p[..., 1, None]
    px = p[..., 0, None]
    crosses = (ya > py) != (yb > py)
    dy = np.where(yb != ya, yb - ya, 1.0)
    x_at = a[:, 0] + (py - ya) * (b[:, 0] - a[:, 0]) / dy
    inside = (np.count_nonzero(crosses & (px < x_at), axis=-1) % 2) == 1
    on_edge = np.min(d2, axis=-1) == 0.0
    return closest, inside & ~on_edge
