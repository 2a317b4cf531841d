"""Obstacles in the plane and the base's obstacle behaviour among them (Section 2.2).

Obstacles are low (they block the base, never the gripper), so they live in the plane. A
point obstacle repels radially (eq. 3–4); a segment (a wall) or a polygon repels with the
same profile from its closest point. Each obstacle reports, for base positions (..., 2),
the distance to it and the unit direction pointing away from it; :func:`obstacle_behaviour`
turns those into ``v_bo`` under the field's multi-obstacle policy.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from mmopt.errors import ConfigError
from mmopt.geometry import (
    FALLBACK_DIRECTION,
    FloatArray,
    as_vectors,
    closest_point_on_segments,
    polygon_closest_point,
    unit_planar,
)
from mmopt.laws import (
    combine_repulsions_unchecked,
    finite_result,
    positive,
    repulsion_from_unchecked,
)
from mmopt.params import ObstacleField
from mmopt.values import MAX_MAGNITUDE


class Offset(NamedTuple):
    """Where the base is relative to one obstacle.

    Attributes:
        distance: Distance from the base centre to the obstacle (...) [m]; 0 inside it.
        away: Unit vector (..., 3), horizontal, pointing from the obstacle to the base:
            the direction the obstacle pushes the base.
    """

    distance: FloatArray
    away: FloatArray


def away_from(points: FloatArray, base: FloatArray) -> Offset:
    """Offset of ``base`` (..., 2) from the nearest obstacle points ``points`` (..., 2).

    At zero distance the direction is undefined; the base is then pushed along -x, the same
    choice as :func:`mmopt.laws.obstacle_repulsion` makes for r_ob = 0.
    """
    delta = base - points
    dist = np.hypot(delta[..., 0], delta[..., 1])
    away = np.zeros((*dist.shape, 3))
    away[..., :2] = unit_planar(delta, dist)
    away = np.where((dist > 0.0)[..., None], away, -FALLBACK_DIRECTION)
    return Offset(dist, away)


def _points(value: ArrayLike, field: str, expected: str, shape_ok: Any) -> FloatArray:
    """``value`` as a float64 array whose shape ``shape_ok`` accepts, every coordinate
    finite and of magnitude at most ``MAX_MAGNITUDE`` (so that no difference of two
    positions overflows), or ConfigError naming ``field``."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(field, value, expected) from None
    if not shape_ok(a.shape) or not (np.isfinite(a) & (np.abs(a) <= MAX_MAGNITUDE)).all():
        raise ConfigError(field, value, f"{expected}, |x| <= {MAX_MAGNITUDE:g}")
    return a


def _point2(value: ArrayLike, field: str) -> FloatArray:
    return _points(value, field, "a finite point [x, y] in metres", lambda s: s == (2,))


def _assembled(cls: type[Obstacle], **fields: FloatArray) -> Obstacle:
    """An obstacle of kind ``cls`` with ``fields`` set as they are (the stacked positions of
    obstacles each validated when built), past ``__post_init__``."""
    obj = object.__new__(cls)
    for name, value in fields.items():
        object.__setattr__(obj, name, value)
    return obj


class Obstacle(ABC):
    """An obstacle in the plane; for N cases at once, its :meth:`stack`."""

    @classmethod
    def stack(cls, column: Sequence[Obstacle]) -> Obstacle:
        """Obstacle k of N cases as one obstacle of this kind whose positions are (N, ...)
        arrays (:meth:`offset` then takes (N, 2) bases, one per case). Kinds that cannot
        differ between the cases of a batch (polygons) return the first, unchanged."""
        return column[0]

    def take(self, keep: np.ndarray) -> Obstacle:
        """The cases ``keep`` (an index array or a mask) of a :meth:`stack`."""
        return self

    @classmethod
    def concat(cls, parts: Sequence[Obstacle]) -> Obstacle:
        """Stacks (:meth:`stack`) of this obstacle end to end: their cases in order."""
        return parts[0]

    @abstractmethod
    def offset(self, base: FloatArray) -> Offset:
        """Distance and away-direction for base positions ``base`` (..., 2) [m]."""

    @abstractmethod
    def outline(self) -> FloatArray:
        """Points (k, 2) that draw the obstacle (one point for a point obstacle) [m]."""


@dataclass(frozen=True)
class PointObstacle(Obstacle):
    """A small obstacle at ``at`` [m], repelling radially (eq. 3–4)."""

    at: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "at", tuple(_point2(self.at, "obstacle.at").tolist()))

    def offset(self, base: FloatArray) -> Offset:
        return away_from(np.asarray(self.at), base)

    def outline(self) -> FloatArray:
        return np.asarray([self.at])

    @classmethod
    def stack(cls, column: Sequence[Obstacle]) -> Obstacle:
        return _assembled(cls, at=np.array([o.at for o in column]))  # type: ignore[attr-defined]

    def take(self, keep: np.ndarray) -> Obstacle:
        return _assembled(type(self), at=np.asarray(self.at)[keep])

    @classmethod
    def concat(cls, parts: Sequence[Obstacle]) -> Obstacle:
        return cls.placed(np.concatenate([np.asarray(o.at) for o in parts]))  # type: ignore[attr-defined]

    @classmethod
    def placed(cls, at: ArrayLike) -> Obstacle:
        """N cases of this obstacle at the positions ``at`` (N, 2) [m], stacked.

        Raises:
            ConfigError: unless every position is a finite point.
        """
        expected = "finite points [x, y] in metres, one per case"
        a = _points(at, "obstacle.at", expected, lambda s: len(s) == 2 and s[1] == 2)
        return _assembled(cls, at=a.copy())


@dataclass(frozen=True)
class SegmentObstacle(Obstacle):
    """A wall from ``start`` to ``end`` [m], repelling from its closest point."""

    start: tuple[float, float]
    end: tuple[float, float]

    def __post_init__(self) -> None:
        a = _point2(self.start, "obstacle.from")
        b = _point2(self.end, "obstacle.to")
        if np.array_equal(a, b):
            raise ConfigError("obstacle.to", self.end, "a point different from obstacle.from")
        object.__setattr__(self, "start", tuple(a.tolist()))
        object.__setattr__(self, "end", tuple(b.tolist()))

    def offset(self, base: FloatArray) -> Offset:
        c = closest_point_on_segments(base, np.asarray(self.start), np.asarray(self.end))
        return away_from(c, base)

    def outline(self) -> FloatArray:
        return np.asarray([self.start, self.end])

    @classmethod
    def stack(cls, column: Sequence[Obstacle]) -> Obstacle:
        return _assembled(
            cls,
            start=np.array([o.start for o in column]),  # type: ignore[attr-defined]
            end=np.array([o.end for o in column]),  # type: ignore[attr-defined]
        )

    def take(self, keep: np.ndarray) -> Obstacle:
        return _assembled(
            type(self), start=np.asarray(self.start)[keep], end=np.asarray(self.end)[keep]
        )

    @classmethod
    def concat(cls, parts: Sequence[Obstacle]) -> Obstacle:
        return _assembled(
            cls,
            start=np.concatenate([np.asarray(o.start) for o in parts]),  # type: ignore[attr-defined]
            end=np.concatenate([np.asarray(o.end) for o in parts]),  # type: ignore[attr-defined]
        )


#: The least area of a polygon obstacle [m^2]: one with less has no inside to speak of.
MIN_POLYGON_AREA = 1e-12


#: Candidate edge pairs tested at once by :func:`_crossing_edges` (bounds its memory).
PAIR_BLOCK = 1 << 20


def _crossing_edges(v: FloatArray) -> tuple[int, int] | None:
    """The first (lowest ``(i, j)``) two non-adjacent edges of the closed polygon ``v``
    (n, 2) that meet: crossing, or touching (an end on the other, collinear). A sweep over
    the edges sorted by their least x pairs only those whose boxes overlap, and the pairs
    are tested in vectorised blocks: about O(n log n) for a polygon whose edges do not all
    span one strip (10^4 vertices of a circle: a few milliseconds)."""
    n = len(v)
    p, q = v, np.roll(v, -1, axis=0)  # edge i runs from p[i] to q[i]
    lo, hi = np.minimum(p, q), np.maximum(p, q)
    order = np.argsort(lo[:, 0], kind="stable")
    ends = np.searchsorted(lo[order, 0], hi[order, 0], side="right")  # x-overlaps run to here
    counts = np.maximum(ends - np.arange(n) - 1, 0)
    found: tuple[int, int] | None = None
    start = 0
    while start < n:  # positions [start, stop) whose pairs fit one block
        total = np.cumsum(counts[start:])
        stop = start + max(1, int(np.searchsorted(total, PAIR_BLOCK, side="right")))
        rows = np.repeat(np.arange(start, stop), counts[start:stop])
        first = np.cumsum(counts[start:stop]) - counts[start:stop]
        cols = rows + 1 + np.arange(len(rows)) - np.repeat(first, counts[start:stop])
        i, j = order[rows], order[cols]
        i, j = np.minimum(i, j), np.maximum(i, j)
        keep = (j - i > 1) & ~((i == 0) & (j == n - 1))  # not adjacent
        keep &= (lo[i, 1] <= hi[j, 1]) & (lo[j, 1] <= hi[i, 1])  # their boxes meet in y
        i, j = i[keep], j[keep]
        hit = _meet(p[i], q[i], p[j], q[j])
        if hit.any():
            k = np.lexsort((j[hit], i[hit]))[0]
            pair = (int(i[hit][k]), int(j[hit][k]))
            found = pair if found is None or pair < found else found
        start = stop
    return found


def _meet(a: FloatArray, b: FloatArray, c: FloatArray, d: FloatArray) -> np.ndarray:
    """Whether segments a-b and c-d (each (m, 2)) meet: cross, or touch collinearly."""

    def orient(u: FloatArray, w: FloatArray, z: FloatArray) -> FloatArray:
        cross = (w[:, 0] - u[:, 0]) * (z[:, 1] - u[:, 1]) - (w[:, 1] - u[:, 1]) * (
            z[:, 0] - u[:, 0]
        )
        return np.sign(cross)

    def on(u: FloatArray, w: FloatArray, z: FloatArray) -> np.ndarray:  # z on u-w, collinear
        return (
            (np.minimum(u[:, 0], w[:, 0]) <= z[:, 0])
            & (z[:, 0] <= np.maximum(u[:, 0], w[:, 0]))
            & (np.minimum(u[:, 1], w[:, 1]) <= z[:, 1])
            & (z[:, 1] <= np.maximum(u[:, 1], w[:, 1]))
        )

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    touch = ((o1 == 0) & on(a, b, c)) | ((o2 == 0) & on(a, b, d))
    touch |= ((o3 == 0) & on(c, d, a)) | ((o4 == 0) & on(c, d, b))
    return proper | touch


@dataclass(frozen=True)
class PolygonObstacle(Obstacle):
    """A solid polygon with ``vertices`` [m] (at least 3, either sense).

    Outside, it repels from its closest boundary point; inside, the distance is 0 (full
    repulsion) and the push points to the nearest boundary point, out of the polygon.
    """

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        expected = "at least 3 finite points [x, y] in metres"
        v = _points(
            self.vertices,
            "obstacle.vertices",
            expected,
            lambda s: len(s) == 2 and s[0] >= 3 and s[1] == 2,
        )
        x, y = v[:, 0], v[:, 1]
        area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
        if area <= MIN_POLYGON_AREA:
            raise ConfigError(
                "obstacle.vertices", self.vertices, f"a polygon of area > 0 (it has {area:.3g} m^2)"
            )
        if (crossing := _crossing_edges(v)) is not None:
            i, j = crossing
            raise ConfigError(
                "obstacle.vertices",
                self.vertices,
                f"a simple polygon (its edges {i} and {j} cross: a bow-tie has no inside)",
            )
        object.__setattr__(self, "vertices", tuple(map(tuple, v.tolist())))

    def offset(self, base: FloatArray) -> Offset:
        closest, inside = polygon_closest_point(base, np.asarray(self.vertices))
        out = away_from(closest, base)
        return Offset(
            np.where(inside, 0.0, out.distance), np.where(inside[..., None], -out.away, out.away)
        )

    def outline(self) -> FloatArray:
        v = np.asarray(self.vertices)
        return np.vstack([v, v[:1]])


def obstacle_behaviour(
    base: ArrayLike,
    obstacles: Sequence[Obstacle],
    field: ObstacleField,
    v_max: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """The obstacle behaviour ``v_bo`` (eq. 3–4) at base positions among ``obstacles``.

    Args:
        base: Base positions (..., 2) [m].
        obstacles: The obstacles; empty gives zero.
        field: R_L, R_U and the multi-obstacle policy.
        v_max: Top base speed [m/s].

    Returns:
        ``(v_bo, clearance)``: the behaviour (..., 3) [m/s] and the distance to the nearest
        obstacle (...) [m] (``inf`` with no obstacles).
    """
    b = as_vectors(base, "base", dim=2)
    if not obstacles:
        return np.zeros((*b.shape[:-1], 3)), np.full(b.shape[:-1], np.inf)
    vmax = positive(v_max, "v_max")
    # an obstacle's coordinates are at most MAX_MAGNITUDE, so a finite base's offset from
    # it is finite; its length overflows only for a base near float64's own limit
    offsets = [o.offset(b) for o in obstacles]
    dist = finite_result(np.stack([o.distance for o in offsets], axis=-1), "a distance", "base")
    v_each = np.stack(
        [repulsion_from_unchecked(o.distance, o.away, field, vmax) for o in offsets], axis=-2
    )
    return combine_repulsions_unchecked(v_each, dist, field, vmax), dist.min(axis=-1)
