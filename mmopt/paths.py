"""Desired gripper paths r_dg(s) (eq. 7) with their first derivative r'_dg(s) (eq. 8).

A path maps its parameter ``s`` in ``[0, s_end]`` to points (..., 3) in the inertial frame,
z measured from the shoulder's height. The parameter need not be arc length: eq. (10)
divides by ``|r'_dg(s)|``, so the reference moves at ``v0 exp(-|e|) C`` [m/s] whatever the
parametrisation. Outside ``[0, s_end]`` the parameter is clamped.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field, replace
from itertools import pairwise
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import quad
from scipy.interpolate import CubicSpline, PPoly

from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray, as_scalars, clamp
from mmopt.params import Bands
from mmopt.values import MAX_MAGNITUDE, is_plain_number


@runtime_checkable
class Path(Protocol):
    """What the simulator and the laws need of a desired gripper path."""

    @property
    def s_end(self) -> float:
        """The parameter at the end of the path (it starts at 0)."""
        ...

    @property
    def length(self) -> float:
        """Arc length of the whole path [m]."""
        ...

    def position(self, s: ArrayLike) -> FloatArray:
        """r_dg(s), shape ``np.shape(s) + (3,)`` [m]."""
        ...

    def derivative(self, s: ArrayLike) -> FloatArray:
        """r'_dg(s), shape ``np.shape(s) + (3,)`` [m per unit of s]."""
        ...

    def max_abs_z(self) -> float:
        """The largest |z| along the path [m], exact for the kind."""
        ...


def _clamp(s: ArrayLike, s_end: float) -> FloatArray:
    """``s`` limited to the path, [0, s_end]; InputError unless it is finite numbers."""
    return clamp(as_scalars(s, "s"), 0.0, s_end)


def _arc_length(derivative, s_end: float, breaks: FloatArray | None = None) -> float:
    """Arc length by adaptive quadrature of |r'| over [0, s_end], split at ``breaks``."""
    knots = np.unique(np.concatenate([[0.0, s_end], [] if breaks is None else breaks]))
    total = 0.0
    for a, b in pairwise(knots):
        value, _ = quad(lambda s: float(np.linalg.norm(derivative(s))), a, b, limit=200)
        total += value
    return total


def _points(value: ArrayLike, name: str, minimum: int) -> FloatArray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < minimum or not np.isfinite(a).all():
        raise ConfigError(name, value, f"at least {minimum} finite points [x, y, z] in metres")
    return a


@dataclass(frozen=True)
class SinusoidPath:
    """``r(s) = (x0 + s, y0 + amplitude sin(2 pi s / wavelength + phase), z)``, s in [0, x1 - x0].

    The paper's Fig. 5 curve: a sinusoid in the plane at constant height. Lengths in [m],
    phase in [rad].
    """

    x0: float = 0.0
    x1: float = 3.0
    y0: float = 0.0
    amplitude: float = 0.3
    wavelength: float = 2.0
    phase: float = 0.0
    z: float = 0.0
    _length: float = field(init=False, repr=False, compare=False, default=math.nan)

    def __post_init__(self) -> None:
        for name in ("x0", "x1", "y0", "amplitude", "wavelength", "phase", "z"):
            v = getattr(self, name)
            if not is_plain_number(v):
                raise ConfigError(
                    f"path.{name}", v, f"a finite number of magnitude <= {MAX_MAGNITUDE:g}"
                )
            object.__setattr__(self, name, float(v))
        if not self.x1 > self.x0:
            raise ConfigError("path.x1", self.x1, f"a value greater than path.x0 = {self.x0}")
        if not self.wavelength > 0:
            raise ConfigError("path.wavelength", self.wavelength, "a positive length in metres")

    @property
    def s_end(self) -> float:
        return self.x1 - self.x0

    @property
    def length(self) -> float:
        """Arc length [m], by quadrature on first use (a sweep builds many paths)."""
        if math.isnan(self._length):
            object.__setattr__(self, "_length", _arc_length(self.derivative, self.s_end))
        return self._length

    def position(self, s: ArrayLike) -> FloatArray:
        if isinstance(s, float):  # one point (a controller's tick): scalar arithmetic
            u = min(max(s, 0.0), self.s_end)
            k = 2.0 * math.pi / self.wavelength
            return np.array(
                (self.x0 + u, self.y0 + self.amplitude * math.sin(k * u + self.phase), self.z)
            )
        u = _clamp(s, self.s_end)
        out = np.empty((*u.shape, 3))
        out[..., 0] = self.x0 + u
        out[..., 1] = self.y0 + self.amplitude * np.sin(
            2.0 * np.pi / self.wavelength * u + self.phase
        )
        out[..., 2] = self.z
        return out

    def derivative(self, s: ArrayLike) -> FloatArray:
        if isinstance(s, float):  # one point: scalar arithmetic, as position
            u = min(max(s, 0.0), self.s_end)
            k = 2.0 * math.pi / self.wavelength
            return np.array((1.0, self.amplitude * k * math.cos(k * u + self.phase), 0.0))
        u = _clamp(s, self.s_end)
        k = 2.0 * np.pi / self.wavelength
        out = np.zeros((*u.shape, 3))
        out[..., 0] = 1.0
        out[..., 1] = self.amplitude * k * np.cos(k * u + self.phase)
        return out

    def max_abs_z(self) -> float:
        return abs(self.z)


@dataclass(frozen=True)
class PolylinePath:
    """Straight segments through ``points`` (k >= 2, each [x, y, z] in m), by arc length.

    At a vertex the derivative is that of the segment ahead (the last segment's at the end).
    """

    points: tuple[tuple[float, float, float], ...]
    _p: FloatArray = field(init=False, repr=False, compare=False)
    _cum: FloatArray = field(init=False, repr=False, compare=False)
    _span: FloatArray = field(init=False, repr=False, compare=False)
    _delta: FloatArray = field(init=False, repr=False, compare=False)
    _rows: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = _points(self.points, "path.points", 2)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if not (seg > 0).all():
            i = int(np.argmin(seg > 0))
            raise ConfigError(
                f"path.points[{i + 1}]",
                p[i + 1].tolist(),
                "a point different from the one before it",
            )
        object.__setattr__(self, "points", tuple(map(tuple, p.tolist())))
        object.__setattr__(self, "_p", p)
        object.__setattr__(self, "_cum", np.concatenate([[0.0], np.cumsum(seg)]))
        # per segment: its start's arc length, its length in arc and its vector (the same
        # differences position and derivative took point by point, once)
        object.__setattr__(self, "_span", np.diff(self._cum))
        object.__setattr__(self, "_delta", np.diff(p, axis=0))
        # the same, as floats, for one point at a time (a controller's tick)
        rows = (self._cum[1:-1], self._cum, self._span, p, self._delta)
        object.__setattr__(self, "_rows", tuple(a.tolist() for a in rows))

    @property
    def s_end(self) -> float:
        return float(self._cum[-1])

    def _one(self, s: float) -> tuple[int, float]:
        """For one point: its segment and its fraction along it (the arithmetic of the
        arrays' form, in floats)."""
        inner, cum, span = self._rows[:3]
        u = min(max(s, 0.0), cum[-1])
        i = bisect_right(inner, u)
        return i, (u - cum[i]) / span[i]

    @property
    def length(self) -> float:
        return self.s_end

    def _segment(self, s: ArrayLike) -> tuple[FloatArray, np.ndarray]:
        u = _clamp(s, self.s_end)
        # the segment whose start is the last vertex at or before u (the last at s_end):
        # how many inner vertices lie at or before u
        return u, np.searchsorted(self._cum[1:-1], u, side="right")

    def position(self, s: ArrayLike) -> FloatArray:
        if isinstance(s, float):  # one point: float arithmetic, as the arrays' below
            i, t = self._one(s)
            (x, y, z), (dx, dy, dz) = self._rows[3][i], self._rows[4][i]
            return np.array((x + t * dx, y + t * dy, z + t * dz))
        u, i = self._segment(s)
        t = (u - self._cum[i]) / self._span[i]
        return self._p[i] + t[..., None] * self._delta[i]

    def derivative(self, s: ArrayLike) -> FloatArray:
        if isinstance(s, float):
            i = self._one(s)[0]
            span = self._rows[2][i]
            dx, dy, dz = self._rows[4][i]
            return np.array((dx / span, dy / span, dz / span))
        _, i = self._segment(s)
        return self._delta[i] / self._span[i][..., None]

    def max_abs_z(self) -> float:
        return float(np.abs(self._p[:, 2]).max())


@dataclass(frozen=True)
class SplinePath:
    """A C2 cubic spline through ``waypoints`` (k >= 3, [x, y, z] in m), by chord length.

    scipy's ``CubicSpline`` with not-a-knot ends, parametrised by the cumulative chord
    length between waypoints (close to arc length for well-spaced points).
    """

    waypoints: tuple[tuple[float, float, float], ...]
    _spline: CubicSpline = field(init=False, repr=False, compare=False)
    _length: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = _points(self.waypoints, "path.waypoints", 3)
        chord = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if not (chord > 0).all():
            i = int(np.argmin(chord > 0))
            raise ConfigError(
                f"path.waypoints[{i + 1}]",
                p[i + 1].tolist(),
                "a point different from the one before it",
            )
        knots = np.concatenate([[0.0], np.cumsum(chord)])
        spline = CubicSpline(knots, p, axis=0)
        object.__setattr__(self, "waypoints", tuple(map(tuple, p.tolist())))
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_length", _arc_length(self.derivative, float(knots[-1]), knots))

    @property
    def s_end(self) -> float:
        return float(self._spline.x[-1])

    @property
    def length(self) -> float:
        return self._length

    def position(self, s: ArrayLike) -> FloatArray:
        return self._spline(_clamp(s, self.s_end))

    def derivative(self, s: ArrayLike) -> FloatArray:
        return self._spline(_clamp(s, self.s_end), 1)

    def max_abs_z(self) -> float:
        roots = np.concatenate([[0.0, self.s_end], _component_roots(self._spline.derivative(), 2)])
        roots = roots[(roots >= 0.0) & (roots <= self.s_end)]
        return float(np.abs(self._spline(roots)[:, 2]).max())


def _component_roots(poly: PPoly, k: int) -> FloatArray:
    """Real roots of component ``k`` of a vector-valued piecewise polynomial."""
    return np.asarray(PPoly(poly.c[..., k], poly.x).roots(extrapolate=False), dtype=np.float64)


def check_height(path: Path, bands: Bands, deliberate: bool = False) -> float:
    """Check the paper's height restriction ``|z_dg| <= sqrt(R_UG^2 - R_LG^2)`` (Section 2.1).

    Returns the margin ``z_limit - max|z|`` [m] (>= 0 when the restriction holds).

    Raises:
        ConfigError: where the path rises above it, unless ``deliberate``: above it the
            lower and upper cases of eq. (2) overlap and the paper's guarantees lapse.
    """
    margin = bands.z_limit - path.max_abs_z()
    if margin < 0.0 and not deliberate:
        raise ConfigError(
            "path",
            f"max |z| = {path.max_abs_z():.4g} m",
            f"|z| <= sqrt(r_ug^2 - r_lg^2) = {bands.z_limit:.4g} m (the height restriction of "
            "Section 2.1), or path.deliberate = true to run it anyway",
        )
    return margin


def raised(path: Path, dz: float) -> Path:
    """``path`` moved up by ``dz`` [m] (down for a negative one): the same kind, its heights
    changed where it states them (a sinusoid's ``z``, a polyline's points, a spline's
    waypoints), so every answer of the path, ``max_abs_z`` too, stays exact."""
    if isinstance(path, SinusoidPath):
        return replace(path, z=path.z + dz)
    if isinstance(path, PolylinePath):
        return PolylinePath(tuple((x, y, z + dz) for x, y, z in path.points))
    if isinstance(path, SplinePath):
        return SplinePath(tuple((x, y, z + dz) for x, y, z in path.waypoints))
    raise TypeError(f"raised: a path of mmopt.paths, not {type(path).__name__}")
