"""The searches' initial states: how a sample becomes one, and which are admissible.

A search samples ``(s0, radius, angle)``: the path parameter, and the base's distance and
bearing from the desired gripper there (:func:`states`). A state is admissible when its base
sees the desired gripper past every wall (:func:`admissible`); the bound searches also start
the base outside every obstacle's R_L (:func:`outside`). The searches
(:mod:`mmopt.verify.search`) and their coverage (:mod:`mmopt.verify.coverage`) share these.
"""

from __future__ import annotations

import numpy as np

from mmopt import ranges
from mmopt.obstacles import PolygonObstacle, SegmentObstacle, obstacle_behaviour
from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack


def states(problem: Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Initial (s0, b0) from samples (s0, radius, angle). The planar radius is capped at
    ``sqrt(R_max^2 - z^2)`` so that the start lies inside the upper band (d <= R_max) on a
    path off the shoulder's height, as it does in the plane."""
    s0 = x[:, 0]
    dg = problem.path.position(s0)
    radius = np.minimum(x[:, 1], _cap(problem, dg))
    b0 = dg[:, :2] - radius[:, None] * np.c_[np.cos(x[:, 2]), np.sin(x[:, 2])]
    return s0, b0


def _cap(problem: Problem, dg: np.ndarray) -> np.ndarray:
    """The largest planar distance (n,) of a base from desired grippers ``dg`` (n, 3) that
    keeps it inside the upper band, ``sqrt(R_max^2 - z^2)`` [m]."""
    return np.sqrt(np.maximum(problem.bands.r_max**2 - dg[:, 2] ** 2, 0.0))


def _crosses(p: np.ndarray, q: np.ndarray, a: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Whether segments p-q (n, 2) properly cross the segment a-c (2,)."""

    def orient(u, v, w):
        return np.sign(
            (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1])
            - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])
        )

    return (orient(p, q, a) * orient(p, q, c) < 0) & (orient(a, c, p) * orient(a, c, q) < 0)


def admissible(problem: Problem, s0: np.ndarray, b0: np.ndarray) -> np.ndarray:
    """Initial states whose base sees the desired gripper: no wall (segment, polygon edge)
    between them. A base on the far side of a wall from the path is not a state the
    closed loop can be in, and would count as trapped for nothing."""
    dg = problem.path.position(s0)[:, :2]
    ok = np.ones(len(s0), dtype=bool)
    for ob in problem.obstacles:
        if isinstance(ob, SegmentObstacle):
            edges = [(ob.start, ob.end)]
        elif isinstance(ob, PolygonObstacle):
            v = ob.vertices
            edges = [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]
        else:
            continue
        for a, c in edges:
            ok &= ~_crosses(b0, dg, np.asarray(a), np.asarray(c))
    return ok


def in_band(problem: Problem, s0: np.ndarray, b0: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Initial states whose base lies in the band annulus about the desired gripper, as
    :func:`states` makes them (to ``tol`` [m]): what an optimiser's last iterate, which
    need not be feasible, must also satisfy to count as a start."""
    dg = problem.path.position(s0)
    radius = np.hypot(*(dg[:, :2] - b0).T)
    return (radius >= problem.bands.r_min - tol) & (radius <= _cap(problem, dg) + tol)


def outside(problem: Problem | CaseStack, b0: np.ndarray) -> np.ndarray:
    """Initial bases outside every obstacle's R_L (where the bound searches start)."""
    if not problem.obstacles:
        return np.ones(len(b0), dtype=bool)
    _, clearance = obstacle_behaviour(b0, problem.obstacles, problem.field, problem.gains.v_max)
    return clearance > problem.field.r_l


def near_r_l(
    problem: Problem, values: dict[str, np.ndarray], b0: np.ndarray, width: float
) -> np.ndarray:
    """Initial bases outside every obstacle's R_L and within ``width`` [m] of the nearest
    one's: where the obstacle bounds (clearance, Theorem 2.1) are closest to breaking.
    ``values`` are the samples' values of ``problem``'s ranges by field
    (:func:`mmopt.ranges.columns`): the obstacles they place and R_L if they vary it,
    taken from there without a problem per sample."""
    if not problem.obstacles:
        return np.zeros(len(b0), dtype=bool)
    placed = {ranges.moved_obstacle(f): v for f, v in values.items()}
    distances = [
        np.hypot(*(b0 - placed[k]).T) if k in placed else ob.offset(b0).distance
        for k, ob in enumerate(problem.obstacles)
    ]
    clearance = np.min(distances, axis=0)
    r_l = values.get("field.r_l", problem.field.r_l)
    return (clearance > r_l) & (clearance <= r_l + width)
