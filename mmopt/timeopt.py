"""Time-optimal baselines with toppra: lower bounds T* on a run's completion time.

Two retimings, both by TOPP-RA (Pham & Pham, IEEE T-RO 2018, the ``toppra`` package):

- :func:`whole_body` takes a finished run's whole-body geometric path, the base (x, y) and
  the Puma's joints 1-3 (the wrist holds still) as functions of a path parameter, and finds
  the fastest traversal under the joint speed and acceleration limits and the base's
  V_max and acceleration limit. The path parameter is the run's own progress through
  configuration space (base metres plus joint radians, the points where nothing moves
  dropped): the virtual vehicle's s stalls while the base moves, so the configuration is
  not a function of s alone. The path is the run's sampled at ``2 x grid`` points along
  that parameter and splined (toppra's ``SplineInterpolator``).
- :func:`gripper_alone` retimes the desired gripper path r_dg(s) under Cartesian limits
  (``[timeopt] gripper_speed`` and ``gripper_accel``).

The speed limits on a norm (the base's |v| <= V_max, the gripper's |v| <= v_g) are exact:
along the path they bound s_dot by V / |p'(s)|, given to toppra per coordinate. The
acceleration limits on a norm are relaxed to the 16-gon circumscribing the disc (the
third coordinate boxed): a superset of the feasible set, so T* stays a lower bound.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from mmopt.errors import MmoptError
from mmopt.geometry import FloatArray
from mmopt.robot.model import BASE_ACCEL_MAX

#: Sides of the polygon circumscribing an acceleration disc.
POLYGON_SIDES = 16


@dataclass(frozen=True)
class TimeOptimal:
    """A time-optimal parametrisation of a geometric path.

    Attributes:
        duration: T*, the least time to traverse the path under the limits [s].
        u: The grid of the path parameter.
        u_dot: The time-optimal rate of the parameter on the grid [1/s in units of u].
        t: The time at each grid point [s].
        what: What was retimed, in words.
        s: The desired path's parameter s at each grid point (for :func:`whole_body`, the
            run's s where its robot was there), to set the profile beside the run's s(t).
    """

    duration: float
    u: FloatArray
    u_dot: FloatArray
    t: FloatArray
    what: str
    s: FloatArray | None = None


def _polygon_rows(dof: int, coords: list[int], limit: float) -> tuple[FloatArray, FloatArray]:
    """Rows ``F a <= g`` of the polygon circumscribing |a[coords[:2]]| <= limit (boxed third)."""
    rows, g = [], []
    angles = 2.0 * np.pi * np.arange(POLYGON_SIDES) / POLYGON_SIDES
    for th in angles:
        row = np.zeros(dof)
        row[coords[0]], row[coords[1]] = math.cos(th), math.sin(th)
        rows.append(row)
        g.append(limit)
    for c in coords[2:]:
        for sign in (1.0, -1.0):
            row = np.zeros(dof)
            row[c] = sign
            rows.append(row)
            g.append(limit)
    return np.array(rows), np.array(g)


def _constraints(
    path: Any,
    dof: int,
    speed_norms: Sequence[tuple[list[int], float]],
    speed_box: dict[int, float],
    accel_norms: Sequence[tuple[list[int], float]],
    accel_box: dict[int, float],
) -> tuple[list[Any], Callable[[float], FloatArray]]:
    """toppra's constraints of :func:`retime`'s limits on ``path``, and the speed limits
    per coordinate at s (``vlim(s)`` (dof, 2)) they start from."""
    import toppra.constraint as constraint

    def vlim(s: float) -> FloatArray:
        d = path(np.atleast_1d(s), 1)[0]
        out = np.full(dof, 1e6)
        for j, v in speed_box.items():
            out[j] = v
        for coords, v in speed_norms:
            norm = float(np.linalg.norm(d[coords]))
            for j in coords:  # |p_j'| s_dot <= v |p_j'| / |p_g'|  <=>  s_dot <= v / |p_g'|
                out[j] = min(out[j], v * abs(d[j]) / norm if norm > 0 else 1e6)
        out = np.maximum(out, 1e-9)
        return np.c_[-out, out]

    cons: list[Any] = [constraint.JointVelocityConstraintVarying(vlim)]
    blocks_F, blocks_g = [], []
    for coords, a in accel_norms:
        F, g = _polygon_rows(dof, coords, a)
        blocks_F.append(F)
        blocks_g.append(g)
    for j, a in accel_box.items():
        row = np.zeros((2, dof))
        row[0, j], row[1, j] = 1.0, -1.0
        blocks_F.append(row)
        blocks_g.append(np.array([a, a]))
    if blocks_F:
        F_all, g_all = np.vstack(blocks_F), np.concatenate(blocks_g)
        cons.append(
            constraint.SecondOrderConstraint(
                lambda q, qd, qdd: qdd, lambda q: F_all, lambda q: g_all, dof
            )
        )
    return cons, vlim


def retime(
    u: FloatArray,
    waypoints: FloatArray,
    *,
    speed_norms: list[tuple[list[int], float]] = (),  # type: ignore[assignment]
    speed_box: dict[int, float] | None = None,
    accel_norms: list[tuple[list[int], float]] = (),  # type: ignore[assignment]
    accel_box: dict[int, float] | None = None,
    grid: int = 400,
    start_rest: bool = True,
    what: str = "path",
) -> TimeOptimal:
    """The time-optimal parametrisation of the spline through ``waypoints`` (k, dof) at ``u``.

    Args:
        u: Strictly increasing path parameters of the waypoints (k,).
        waypoints: The path's points (k, dof).
        speed_norms: Groups of coordinates whose velocity norm is limited, with the limit.
        speed_box: Per-coordinate speed limits.
        accel_norms: Groups whose acceleration norm is limited (polygon relaxation).
        accel_box: Per-coordinate acceleration limits.
        grid: Grid points of the parametrisation.
        start_rest: Start and end at rest (a lower bound on a task's time); False lets both
            ends run at their largest feasible rate (a speed profile to follow).
        what: A label.

    Raises:
        MmoptError: if toppra finds no parametrisation.
    """
    import toppra as ta
    import toppra.algorithm as algo

    logging.getLogger("toppra").setLevel(logging.WARNING)
    u = np.asarray(u, dtype=np.float64)
    waypoints = np.asarray(waypoints, dtype=np.float64)
    dof = waypoints.shape[1]
    path = ta.SplineInterpolator(u, waypoints)
    cons, vlim = _constraints(path, dof, speed_norms, speed_box or {}, accel_norms, accel_box or {})
    gridpoints = np.linspace(u[0], u[-1], grid)
    instance = algo.TOPPRA(cons, path, gridpoints=gridpoints)
    if start_rest:
        sd_start = sd_end = 0.0
    else:

        def fastest(s: float) -> float:  # the speed limits' bound on s_dot at s
            d = np.abs(path(np.atleast_1d(s), 1)[0])
            moving = d > 1e-12
            return float(np.min(vlim(s)[moving, 1] / d[moving]))

        sd_start, sd_end = 0.5 * fastest(u[0]), 0.5 * fastest(u[-1])
    _, sd, _ = instance.compute_parameterization(sd_start, sd_end)  # s_dot on the grid
    if sd is None or not np.all(np.isfinite(sd)):
        raise MmoptError(f"toppra found no time-optimal parametrisation of the {what}")
    sd = np.maximum(sd, 0.0)
    du = np.diff(gridpoints)
    dt = 2.0 * du / np.maximum(sd[1:] + sd[:-1], 1e-12)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return TimeOptimal(float(t[-1]), gridpoints, sd, t, what)


@dataclass(frozen=True)
class LimitExcess:
    """How far a run goes past the limits its whole-body T* keeps (:func:`whole_body`):
    the run's peak over each limit, sampled at its trace's rate (speeds as each tick's
    mean, accelerations as the change of those means over a tick). A ratio above 1 is a
    limit the simulated robot does not keep (its arms limit joint speeds only; its base
    changes velocity at a base tick within one tick, or through the lag): T* is then the
    least time of a robot that keeps every limit, not a lower bound on this run.

    Attributes:
        ratios: The peak over the limit, by limit ("joint 3 acceleration", "base speed").
    """

    ratios: dict[str, float]

    @property
    def worst(self) -> tuple[str, float]:
        """The limit the run goes furthest past, and by how much."""
        return max(self.ratios.items(), key=lambda kv: kv[1])

    @classmethod
    def of(cls, trace: Any, problem: Any) -> LimitExcess:
        frame = trace.frame
        t = frame["t"].to_numpy(dtype=np.float64)
        dt = np.diff(t)
        if len(dt) < 2:
            return cls({})
        ratios = {}
        b = frame[["b_x", "b_y"]].to_numpy(dtype=np.float64)
        v = np.diff(b, axis=0) / dt[:, None]
        a = np.diff(v, axis=0) / dt[1:, None]
        ratios["base speed"] = float(np.linalg.norm(v, axis=1).max() / problem.gains.v_max)
        ratios["base acceleration"] = float(np.linalg.norm(a, axis=1).max() / _base_accel(problem))
        for col in retimed_joints(problem, frame):
            j = int(col[1:]) - 1  # (q1 is joint 1)
            qd = np.diff(frame[col].to_numpy(dtype=np.float64)) / dt
            qdd = np.diff(qd) / dt[1:]
            ratios[f"joint {j + 1} speed"] = float(np.abs(qd).max() / problem.robot.qd_max[j])
            ratios[f"joint {j + 1} acceleration"] = float(
                np.abs(qdd).max() / problem.robot.qdd_max[j]
            )
        return cls(ratios)


def retimed_joints(problem: Any, frame: Any) -> list[str]:
    """The trace's joint columns (``q1`` ...) the whole-body T* retimes: the Puma's joints
    1-3 (its wrist holds still), a URDF arm's every joint, none for the ideal arm."""
    n = 3 if problem.robot.arm == "puma560" else len(problem.robot.qd_max or ())
    return [c for c in (f"q{k}" for k in range(1, n + 1)) if c in frame]


def _base_accel(problem: Any) -> float:
    """The base's acceleration limit T* keeps [m/s^2]."""
    return problem.timeopt.base_accel or problem.sim.base_accel_max or BASE_ACCEL_MAX


# -------------------------------------------------------------------------------- paths
def _configuration_parameter(
    points: FloatArray, s: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The cumulative chord length of ``points`` (n, dof), and the points and path
    parameters ``s`` (n,) kept: those where the configuration moved."""
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    u = np.concatenate([[0.0], np.cumsum(step)])
    keep = np.concatenate([[True], step > 1e-9])
    return u[keep], points[keep], s[keep]


def whole_body(trace: Any, problem: Any) -> TimeOptimal:
    """T* of a run: its whole-body path retimed under the robot's limits (module docstring).

    Takes the Puma 560's joints 1-3 (columns ``q1``-``q3``: its wrist holds still), a URDF
    arm's every joint (:mod:`mmopt.robot.urdf`), each under ``[robot]``'s limits; with the
    ideal arm, the base's path alone is retimed.
    """
    frame = trace.frame
    cols = ["b_x", "b_y", *retimed_joints(problem, frame)]
    u, pts, s_run = _configuration_parameter(
        frame[cols].to_numpy(dtype=np.float64), frame["s"].to_numpy(dtype=np.float64)
    )
    if len(u) < 4:
        raise MmoptError("the run's robot hardly moved: nothing to retime")
    n = 2 * problem.timeopt.grid
    grid = np.linspace(0.0, u[-1], n)
    sampled = np.stack([np.interp(grid, u, pts[:, j]) for j in range(pts.shape[1])], axis=1)
    base_accel = _base_accel(problem)
    qd_max, qdd_max = problem.robot.qd_max, problem.robot.qdd_max  # the arm's, filled in
    joints = range(2, len(cols))
    opt = retime(
        grid,
        sampled,
        speed_norms=[([0, 1], problem.gains.v_max)],
        speed_box={j: float(qd_max[j - 2]) for j in joints},
        accel_norms=[([0, 1], base_accel)],
        accel_box={j: float(qdd_max[j - 2]) for j in joints},
        grid=problem.timeopt.grid,
        what="whole-body path (base x, y"
        + (f", joints 1-{len(cols) - 2})" if len(cols) > 2 else ")"),
    )
    return replace(opt, s=np.interp(opt.u, u, s_run))


def gripper_alone(problem: Any, start_rest: bool = True) -> TimeOptimal:
    """T* of the desired gripper path r_dg(s) under ``[timeopt]``'s Cartesian limits.

    The parameter is the path's own s, so ``u_dot`` is s_dot.
    """
    s = np.linspace(problem.s_start, problem.path.s_end, 2 * problem.timeopt.grid)
    pts = problem.path.position(s)
    lim = problem.timeopt
    opt = retime(
        s,
        pts,
        speed_norms=[([0, 1, 2], lim.gripper_speed)],
        accel_norms=[([0, 1, 2], lim.gripper_accel)],
        grid=lim.grid,
        start_rest=start_rest,
        what="desired gripper path",
    )
    return replace(opt, s=opt.u)


def gripper_profile(problem: Any) -> tuple[FloatArray, FloatArray]:
    """The speed profile v0(s) [m/s] on a grid of s, for ``gains.v0_profile = "toppra"``.

    The time-optimal speed along the desired gripper path under the Cartesian limits, its
    ends not forced to rest (the law's constant v0 does not start from rest either).
    """
    opt = gripper_alone(problem, start_rest=False)
    speed = opt.u_dot * np.linalg.norm(problem.path.derivative(opt.u), axis=-1)
    return opt.u, speed


def interp_rows(grid: FloatArray, table: FloatArray, s: FloatArray) -> FloatArray:
    """Row i of ``table`` (N, G) interpolated at ``s[i]``, all rows on one ``grid`` (G,)."""
    s = np.clip(s, grid[0], grid[-1])
    k = np.clip(np.searchsorted(grid, s) - 1, 0, len(grid) - 2)
    w = (s - grid[k]) / (grid[k + 1] - grid[k])
    rows = np.arange(len(s))
    return table[rows, k] * (1.0 - w) + table[rows, k + 1] * w


def metrics(
    trace: Any,
    problem: Any,
    whole: TimeOptimal | None = None,
    grip: TimeOptimal | None = None,
) -> dict[str, Any]:
    """A run's time-optimal baselines: T* of its whole-body path and of the gripper path
    alone (computed unless given), T_final over each (None where the run did not
    finish), and the limit of T*'s the run goes furthest past (:class:`LimitExcess`)."""
    whole = whole_body(trace, problem) if whole is None else whole
    grip = gripper_alone(problem) if grip is None else grip
    done = bool(trace.info["completed"])
    t_final = float(trace.info["t_final"])
    excess = LimitExcess.of(trace, problem)
    worst = excess.worst if excess.ratios else (None, None)
    return {
        "t_star": whole.duration,
        "t_star_limit_exceeded": worst[0],
        "t_star_limit_ratio": worst[1],
        "t_final_over_t_star": t_final / whole.duration if done else None,
        "t_star_gripper": grip.duration,
        "t_final_over_t_star_gripper": t_final / grip.duration if done else None,
    }
