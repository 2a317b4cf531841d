"""The wrist centre's workspace around the shoulder, and whether a problem's bands fit in it.

The wrist centre of the Puma 560 (DH table of :mod:`mmopt.robot.puma560`) lies at
``|p - S|^2 = X^2 + Y^2 + d3^2`` from the shoulder S, where ``X^2 + Y^2 = a2^2 + rho3^2 +
2 a2 rho3 cos(theta3 + phi)`` depends on joint 3 alone (``rho3 = |(a3, d4)|``,
``phi = atan2(d4, a3)``). The reach is therefore a spherical shell about the shoulder: its
outer radius is the stretched arm's (theta3 = -phi), its inner radius set by joint 3's
limits (the folded arm, theta3 + phi = pi, lies outside them). The wrist centre also never
comes closer than d3 to joint 1's axis. :func:`workspace_grid` checks this numerically,
joint limits included, and computes the dextrous workspace (every sampled orientation
reachable).
"""

from __future__ import annotations

import math
from functools import cache
from typing import NamedTuple

import numpy as np

from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray
from mmopt.params import Bands
from mmopt.robot.puma560 import Puma560


class Reach(NamedTuple):
    """The wrist centre's reach about the shoulder [m].

    Attributes:
        d_max: Outer radius of the reachable shell (stretched arm).
        d_min: Inner radius, set by joint 3's limits.
        rho_min: Least distance from joint 1's axis (d3, the shoulder singularity).
    """

    d_max: float
    d_min: float
    rho_min: float


def reach(puma: Puma560 | None = None) -> Reach:
    """The analytic reach of the wrist centre about the shoulder (module docstring); the
    default arm's is worked out once (every problem checks its bands against it)."""
    if puma is None:
        return _default_reach()
    p = puma
    a2, a3, d3, d4 = p.a[1], p.a[2], p.d[2], p.d[3]
    rho3, phi = math.hypot(a3, d4), math.atan2(d4, a3)
    lo, hi = p.q_min[2], p.q_max[2]

    def planar(theta3: float) -> float:
        return a2**2 + rho3**2 + 2 * a2 * rho3 * math.cos(theta3 + phi)

    candidates = [lo, hi] + [t for t in (-phi, math.pi - phi, -math.pi - phi) if lo <= t <= hi]
    values = [planar(t) for t in candidates]
    return Reach(
        d_max=math.sqrt(max(values) + d3**2),
        d_min=math.sqrt(min(values) + d3**2),
        rho_min=d3,
    )


@cache
def _default_reach() -> Reach:
    return reach(Puma560())


def check_bands(
    bands: Bands, puma: Puma560 | None = None, *, arm: tuple[str, Reach] | None = None
) -> None:
    """Refuse bands that leave the arm's reachable workspace: the Puma 560's (``puma``, by
    default the paper's), or ``arm``, a name and its reach (a URDF arm's sampled one).

    The bands let the desired gripper range over ``rho >= R_min`` and ``d <= R_max`` about
    the shoulder; that region must lie in the reachable shell.

    Raises:
        ConfigError: naming the band and by how much it leaves the workspace.
    """
    name, r = ("the Puma 560", reach(puma)) if arm is None else arm
    if bands.r_max > r.d_max:
        raise ConfigError(
            "bands.r_max",
            bands.r_max,
            f"at most {name}'s reach from the shoulder, {r.d_max:.4f} m "
            f"(it lies {bands.r_max - r.d_max:.4f} m beyond)",
        )
    inner = max(r.d_min, r.rho_min)
    if bands.r_min < inner:
        raise ConfigError(
            "bands.r_min",
            bands.r_min,
            f"at least {name}'s inner reach from the shoulder, {inner:.4f} m "
            f"(it lies {inner - bands.r_min:.4f} m inside)",
        )


def _rotations(n: int, seed: int = 0) -> FloatArray:
    """``n`` rotation matrices spread over SO(3) (uniform random quaternions, seeded)."""
    q = np.random.default_rng(seed).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


class WorkspaceGrid(NamedTuple):
    """Reachability of the wrist centre on a (rho, z) grid about the shoulder.

    Attributes:
        rho: Cylindrical distances from joint 1's axis (m,) [m].
        z: Heights above the shoulder (n,) [m].
        reachable: Fraction of sampled azimuths at which the point is reachable (n, m).
        dextrous: Fraction of sampled (azimuth, orientation) pairs reachable (n, m); all
            zeros if no orientations were sampled.
    """

    rho: FloatArray
    z: FloatArray
    reachable: FloatArray
    dextrous: FloatArray


def workspace_grid(
    rho: FloatArray,
    z: FloatArray,
    puma: Puma560 | None = None,
    azimuths: int = 8,
    orientations: int = 0,
    seed: int = 0,
) -> WorkspaceGrid:
    """Reachable (and, with ``orientations`` > 0, dextrous) workspace on a grid.

    A point (rho, z) is tried at ``azimuths`` angles about joint 1's axis; reachable means
    the position IK has a branch within joints 1-3's limits, dextrous that the full IK has
    a solution within all six limits for each of ``orientations`` sampled flange
    orientations (seeded).
    """
    p = Puma560() if puma is None else puma
    rho, z = np.asarray(rho, dtype=np.float64), np.asarray(z, dtype=np.float64)
    angles = np.linspace(-np.pi, np.pi, azimuths, endpoint=False)
    rotations = _rotations(orientations, seed) if orientations else np.zeros((0, 3, 3))
    reach_frac = np.zeros((len(z), len(rho)))
    dex_frac = np.zeros((len(z), len(rho)))
    for i, zi in enumerate(z):
        for j, rj in enumerate(rho):
            ok = dex = 0
            for a in angles:
                point = p.shoulder + np.array([rj * math.cos(a), rj * math.sin(a), zi])
                if len(p.ik_wrist(point, within_limits=True)):
                    ok += 1
                    T = np.eye(4)
                    T[:3, 3] = point
                    for R in rotations:
                        T[:3, :3] = R
                        dex += bool(len(p.ik(T)))
            reach_frac[i, j] = ok / azimuths
            if orientations:
                dex_frac[i, j] = dex / (azimuths * orientations)
    return WorkspaceGrid(rho, z, reach_frac, dex_frac)
