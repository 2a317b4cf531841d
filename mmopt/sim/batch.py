"""The batch simulator: N cases of one problem family advanced together as numpy arrays.

A *family* is a set of problems that share everything that shapes the loop's structure
(:func:`family_key`): rates and time limit, path, obstacle kinds, the multi-obstacle policy,
the gripper form, the escape's switch and side, the arm and its servo, and which of the
base lag, acceleration limit and odometry noise are on. Everything numeric may differ
from case to case: bands, field radii, gains, escape tolerance and kappa, obstacle
positions, starts, lag and limit values, seeds.

Each grid step runs the same code as the scalar simulator (:func:`mmopt.sim.simulate`) on
(N, ...) arrays: the controller's ticks are :func:`~mmopt.control.reactive.base_law` and
:func:`~mmopt.control.reactive.arm_law`, the base :func:`~mmopt.sim.platform.base_step`,
the Puma 560 :meth:`~mmopt.robot.Puma560.ik_wrist_nearest` and the servos of
:mod:`mmopt.robot.arm`; there is no loop over cases inside a step. A case leaves the
arrays when it finishes. Metrics are accumulated as the run goes (no trace is kept), the
same reducers as :func:`mmopt.sim.metrics.compute_metrics` (:class:`~mmopt.sim.metrics.
MetricsAccumulator`, one row a block), so the two need the whole trace are None
(:data:`TRACE_ONLY_METRICS`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import pandas as pd

from mmopt.control.reactive import arm_law, base_law, lift
from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray, clamp, closest_point_on_segments, spherical_distance
from mmopt.obstacles import (
    Obstacle,
    Offset,
    PointObstacle,
    PolygonObstacle,
    SegmentObstacle,
    away_from,
)
from mmopt.problem import Problem
from mmopt.robot.arm import Q_NOMINAL, servo_exact, servo_pd
from mmopt.robot.puma560 import Puma560
from mmopt.sim.loop import grid
from mmopt.sim.metrics import (
    MetricParams,
    MetricsAccumulator,
    RunMetrics,
    Samples,
    metrics_table,
)
from mmopt.sim.platform import base_step

#: Metrics of :func:`~mmopt.sim.metrics.compute_metrics` the batch simulator does not give:
#: they need the whole error signal (a median, a periodogram).
TRACE_ONLY_METRICS = ("median_tracking_error", "error_spectrum_peak_hz")
#: Odometry ticks of noise drawn at a time per case (each case keeps its own generator,
#: seeded as the scalar simulator seeds it, so the draws are the same numbers).
NOISE_BLOCK = 256


# ------------------------------------------------------------------------------ stacking
class Stacked:
    """Parameters of N cases under one object: numeric fields as (N,) arrays, the rest shared.

    It has the attribute names of the dataclass it stacks (``Bands``, ``Gains``, ...), so
    the laws, which broadcast their parameters, take it in place of one case's.
    """

    def __init__(self, values: dict[str, Any]) -> None:
        self.__dict__.update(values)

    @classmethod
    def of(cls, items: Sequence[Any], owner: str) -> Stacked:
        """Stack dataclass instances; non-numeric fields must agree (ConfigError if not)."""
        values: dict[str, Any] = {}
        for f in fields(items[0]):
            column = [getattr(it, f.name) for it in items]
            if all(isinstance(v, float) for v in column):
                values[f.name] = np.array(column, dtype=np.float64)
            elif any(v != column[0] for v in column):
                raise ConfigError(
                    f"{owner}.{f.name}", column, "the same value in every case of a batch"
                )
            else:
                values[f.name] = column[0]
        return cls(values)

    def take(self, keep: np.ndarray) -> Stacked:
        """The cases ``keep`` (an index or mask)."""
        return Stacked(
            {k: v[keep] if isinstance(v, np.ndarray) else v for k, v in self.__dict__.items()}
        )


class StackedPoints:
    """Obstacle k of every case, point obstacles at (N, 2) positions [m]."""

    def __init__(self, at: FloatArray) -> None:
        self.at = at

    def offset(self, base: FloatArray) -> Offset:
        return away_from(self.at, base)

    def take(self, keep: np.ndarray) -> StackedPoints:
        return StackedPoints(self.at[keep])


class StackedSegments:
    """Obstacle k of every case, walls from (N, 2) starts to (N, 2) ends [m]."""

    def __init__(self, start: FloatArray, end: FloatArray) -> None:
        self.start, self.end = start, end

    def offset(self, base: FloatArray) -> Offset:
        return away_from(closest_point_on_segments(base, self.start, self.end), base)

    def take(self, keep: np.ndarray) -> StackedSegments:
        return StackedSegments(self.start[keep], self.end[keep])


def _stack_obstacles(problems: Sequence[Problem]) -> list[Any]:
    out: list[Any] = []
    for k, first in enumerate(problems[0].obstacles):
        column = [p.obstacles[k] for p in problems]
        if isinstance(first, PointObstacle):
            out.append(StackedPoints(np.array([o.at for o in column])))
        elif isinstance(first, SegmentObstacle):
            out.append(
                StackedSegments(
                    np.array([o.start for o in column]), np.array([o.end for o in column])
                )
            )
        else:  # polygons are shared by the family (family_key)
            out.append(first)
    return out


def _obstacle_kind(o: Obstacle) -> Any:
    return o if isinstance(o, PolygonObstacle) else type(o).__name__


def family_key(problem: Problem) -> tuple[Any, ...]:
    """What a problem shares with every other case of its batch (see the module docstring)."""
    p, sim = problem, problem.sim
    return (
        (p.rates.arm_hz, p.rates.base_hz, p.rates.odometry_hz),
        sim.t_max,
        repr(p.path),
        tuple(_obstacle_kind(o) for o in p.obstacles),
        p.field.policy,
        (p.gains.gripper, p.gains.v0_profile, p.timeopt.grid),
        (p.escape.enabled, p.escape.side),
        p.robot,
        (sim.base_lag > 0.0, sim.base_accel_max > 0.0, sim.odometry_noise > 0.0),
    )


@dataclass
class CaseStack:
    """N cases of one family, stacked: what :func:`~mmopt.control.reactive.base_law` and
    :func:`~mmopt.control.reactive.arm_law` take, plus the per-case starts and settings."""

    path: Any
    bands: Stacked
    field: Stacked
    gains: Stacked
    escape: Stacked
    obstacles: list[Any]
    gamma_c: FloatArray  # continuous gripper gain [1/s] (bound 15)
    lag: FloatArray
    accel_max: FloatArray
    v0_peak: FloatArray  # the largest nominal speed [m/s] (bound 15)
    arm_hz: float  # the arm's rate [Hz] (the metrics count durations in arm ticks)
    v0_grid: FloatArray | None = None  # the toppra profiles, on one grid of s
    v0_table: FloatArray | None = None  # (N, G)

    def nominal_speed(self, s: FloatArray) -> FloatArray:
        """v0 of eq. (10) per case at ``s`` (N,) [m/s] (Problem.nominal_speed, stacked)."""
        if self.v0_table is None:
            return self.gains.v0
        from mmopt.timeopt import interp_rows

        return interp_rows(self.v0_grid, self.v0_table, s)

    @classmethod
    def of(cls, problems: Sequence[Problem]) -> CaseStack:
        keys = {family_key(p) for p in problems}
        if len(keys) != 1:
            raise ConfigError(
                "problems", [p.name for p in problems], "problems of one family (family_key)"
            )
        p0 = problems[0]
        grid = table = None
        if p0.gains.v0_profile != "constant":
            tables = [p.v0_table() for p in problems]
            grid, table = tables[0][0], np.stack([t[1] for t in tables])
        return cls(
            path=p0.path,
            bands=Stacked.of([p.bands for p in problems], "bands"),
            field=Stacked.of([p.field for p in problems], "field"),
            gains=Stacked.of([p.gains for p in problems], "gains"),
            escape=Stacked.of([p.escape for p in problems], "escape"),
            obstacles=_stack_obstacles(problems),
            gamma_c=np.array([p.gains.gamma_continuous(p.rates.arm_hz) for p in problems]),
            lag=np.array([p.sim.base_lag for p in problems]),
            accel_max=np.array([p.sim.base_accel_max for p in problems]),
            v0_peak=np.array([p.peak_nominal_speed() for p in problems]),
            arm_hz=p0.rates.arm_hz,
            v0_grid=grid,
            v0_table=table,
        )

    def take(self, keep: np.ndarray) -> CaseStack:
        return CaseStack(
            path=self.path,
            bands=self.bands.take(keep),
            field=self.field.take(keep),
            gains=self.gains.take(keep),
            escape=self.escape.take(keep),
            obstacles=[o.take(keep) if hasattr(o, "take") else o for o in self.obstacles],
            gamma_c=self.gamma_c[keep],
            lag=self.lag[keep],
            accel_max=self.accel_max[keep],
            v0_peak=self.v0_peak[keep],
            arm_hz=self.arm_hz,
            v0_grid=self.v0_grid,
            v0_table=None if self.v0_table is None else self.v0_table[keep],
        )


# ---------------------------------------------------------------------------------- arms
class _BatchPuma:
    """The Puma 560 arm of :class:`mmopt.robot.arm.PumaArm` for N cases at once.

    The gripper is measured by the DH forward kinematics (:meth:`Puma560.wrist_centre`,
    equal to pinocchio's to 1e-9, ``tests/test_robot.py``), not by pinocchio per case.
    """

    def __init__(self, servo: str, puma: Puma560 | None = None) -> None:
        self.puma = Puma560() if puma is None else puma
        self.servo = servo
        self.kp, self.kd = 1.0e4, 200.0  # PumaArm's defaults

    def reset(self, r_gb: FloatArray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        n = len(r_gb)
        q_ref = np.tile(Q_NOMINAL, (n, 1))
        q123, ok = self.puma.ik_wrist_nearest(self.puma.shoulder + r_gb, q_ref)
        q = np.c_[q123, q_ref[:, 3:]]
        state = {
            "q": q,
            "qd": np.zeros((n, 6)),
            "q_target": q.copy(),
            "unreachable": np.zeros(n),
            "limited": np.zeros(n, dtype=bool),
        }
        return state, ok

    def measure(self, x: dict[str, np.ndarray]) -> FloatArray:
        return self.puma.wrist_centre(x["q"]) - self.puma.shoulder

    def command(self, x: dict[str, np.ndarray], target: FloatArray, dt: float) -> None:
        q = x["q"]
        q123, ok = self.puma.ik_wrist_nearest(self.puma.shoulder + target, q)
        x["unreachable"] = x["unreachable"] + ~ok
        x["q_target"] = np.where(ok[:, None], np.c_[q123, q[:, 3:]], x["q_target"])
        qd_max = self.puma.qd_max
        if self.servo == "exact":
            q, qd, limited = servo_exact(q, x["q_target"], qd_max, dt)
        else:
            q, qd, limited = servo_pd(q, x["qd"], x["q_target"], qd_max, dt, self.kp, self.kd)
        x["q"] = clamp(q, self.puma.q_min, self.puma.q_max)
        x["qd"], x["limited"] = qd, limited


class _BatchIdeal:
    """The ideal Cartesian positioner of :class:`mmopt.sim.arm.IdealArm` for N cases."""

    def reset(self, r_gb: FloatArray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        return {"r_gb": np.array(r_gb)}, np.ones(len(r_gb), dtype=bool)

    def measure(self, x: dict[str, np.ndarray]) -> FloatArray:
        return x["r_gb"]

    def command(self, x: dict[str, np.ndarray], target: FloatArray, dt: float) -> None:
        x["r_gb"] = np.array(target)


# ------------------------------------------------------------------------------- metrics
def _samples(
    x: dict[str, np.ndarray],
    t: float,
    s_dot: FloatArray,
    r_dg: FloatArray,
    r_gb: FloatArray,
    err: FloatArray,
    arm: Any,
) -> Samples:
    """This arm tick of every active case as a block of one row (N, 1)."""
    arm_rows: dict[str, Any] = {}
    if isinstance(arm, _BatchPuma):
        sing = np.stack(arm.puma.singularity_measures(x["q"], r_gb), axis=-1)  # from the shoulder
        arm_rows = {
            "sing": sing[:, None],
            "unreachable": x["unreachable"][:, None],
            "limited": x["limited"][:, None],
        }
    return Samples(
        t=np.array([t]),
        s=x["s"][:, None],
        s_dot=np.asarray(s_dot)[:, None],
        dg_x=r_dg[:, None, 0],
        r_gb=r_gb[:, None],
        b=x["b"][:, None],
        bv=x["bv"][:, None],
        err=err[:, None],
        escape=np.asarray(x["escape"])[:, None],
        **arm_rows,
    )


# ---------------------------------------------------------------------------------- loop
@dataclass(frozen=True)
class BatchResult:
    """What :func:`simulate_batch` returns, one entry per case in the order given.

    Attributes:
        runs: Each case's metrics (None for a case that could not run, or without metrics).
        errors: Why a case could not run, or ``""``.
        traces: With ``record=True``, one frame per case (columns t, s, sdot, C, b_x, b_y,
            g_x, g_y, g_z, err, one row per arm tick, as the scalar trace's); else empty.
    """

    runs: tuple[RunMetrics | None, ...]
    errors: tuple[str, ...]
    traces: tuple[pd.DataFrame, ...] = ()

    @property
    def metrics(self) -> pd.DataFrame:
        """The columnar form: one row per case, ``status`` (``"ok"`` or ``"error"``),
        ``error`` and the flat metrics (:meth:`RunMetrics.to_dict`)."""
        return metrics_table(self.runs, self.errors)


_RECORD = ("t", "s", "sdot", "C", "b_x", "b_y", "g_x", "g_y", "g_z", "err")


def simulate_batch(
    problems: Sequence[Problem],
    *,
    metrics: bool = True,
    record: bool = False,
    progress: bool = False,
) -> BatchResult:
    """Run the closed loops of ``problems`` (one family, :func:`family_key`) together.

    Args:
        problems: The cases; the reactive controller (the paper's) drives each.
        metrics: Accumulate the metrics (False: the bare loop, for benchmarks).
        record: Keep a trace of every case (memory grows with N x duration: for tests).
        progress: A progress bar (tqdm) of simulated time, after 2 s.

    Returns:
        The metrics per case (:class:`BatchResult`). A case whose gripper start the arm
        cannot reach is an ``"error"`` row; the others run.

    Raises:
        ConfigError: if the problems are not one family.
    """
    if not problems:
        return BatchResult((), ())
    cs = CaseStack.of(problems)
    p0 = problems[0]
    n_all = len(problems)
    hz, arm_every, base_every, odo_every = grid(p0)
    h, dt_arm = 1.0 / hz, arm_every / hz
    path, t_max = p0.path, p0.sim.t_max
    arm: Any = (
        _BatchIdeal() if p0.robot.arm == "ideal" else _BatchPuma(p0.robot.servo, p0.robot.puma())
    )

    s = np.array([p.s_start for p in problems])
    b = np.array([p.base_start for p in problems], dtype=np.float64)
    x, ok = arm.reset(path.position(s) - lift(b))
    x |= {
        "idx": np.arange(n_all),
        "s": s,
        "b": b,
        "bv": np.zeros((n_all, 2)),
        "bhat": b.copy(),
        "completed": np.zeros(n_all, dtype=bool),
        "t_final": np.full(n_all, t_max),
    }
    acc = MetricsAccumulator(n_all, arm=isinstance(arm, _BatchPuma)) if metrics else None
    noisy = p0.sim.odometry_noise > 0.0
    x["sigma"] = np.array([p.sim.odometry_noise for p in problems])
    rngs = [np.random.default_rng(p.sim.seed) for p in problems] if noisy else []
    noise = np.zeros((n_all, NOISE_BLOCK, 2))

    results: list[RunMetrics | None] = [None] * n_all
    errors = {
        int(i): f"start: the arm cannot reach the gripper start {np.round(v, 4).tolist()}"
        for i, v in zip(np.flatnonzero(~ok), (path.position(s) - lift(b))[~ok], strict=True)
    }
    traces: list[list[np.ndarray]] = [[] for _ in range(n_all)]

    def keep_only(keep: np.ndarray) -> None:
        nonlocal x, cs, rngs, noise
        x = {k: v[keep] for k, v in x.items()}
        cs = cs.take(keep)
        if acc is not None:
            acc.take(keep)
        noise = noise[keep]
        if noisy:
            rngs = [r for r, k in zip(rngs, keep, strict=True) if k]

    def finish(done: np.ndarray) -> None:
        if acc is not None:
            prm = MetricParams.of(cs)
            for j in np.flatnonzero(done):
                completed, t_final = x["completed"][j], x["t_final"][j]
                results[int(x["idx"][j])] = acc.result(j, prm, completed, t_final)
        keep_only(~done)

    if errors:
        keep_only(ok)

    n_steps = math.ceil(t_max * hz)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=round(t_max), unit="s simulated", desc=f"{n_all} cases", delay=2.0)
    cmd = None
    for n in range(n_steps + 1):
        if not len(x["idx"]):
            break
        t = n * h
        if n % odo_every == 0:
            x["bhat"] = x["b"].copy()
            if noisy:
                k = (n // odo_every) % NOISE_BLOCK
                if k == 0:
                    noise = np.stack(
                        [
                            r.normal(0.0, sg, (NOISE_BLOCK, 2))
                            for r, sg in zip(rngs, x["sigma"], strict=True)
                        ]
                    )
                x["bhat"] = x["b"] + noise[:, k]
        if n % base_every == 0:
            cmd = base_law(cs, x["s"], x["bhat"])
            x["v_b"], x["escape"] = cmd.v_b, cmd.escape
        if n % arm_every == 0:
            r_gb = arm.measure(x)
            out = arm_law(cs, x["s"], x["bhat"], r_gb, x["v_b"], dt_arm)
            r_dg = path.position(x["s"])
            b3 = lift(x["b"])
            err = spherical_distance(r_dg - b3 - r_gb)
            if acc is not None:
                acc.update(_samples(x, t, out.s_dot, r_dg, r_gb, err, arm), MetricParams.of(cs))
            if record:
                row = np.c_[
                    np.full(len(err), t),
                    x["s"],
                    out.s_dot,
                    out.coordination,
                    x["b"],
                    b3 + r_gb,
                    err,
                ]
                for j, i in enumerate(x["idx"]):
                    traces[i].append(row[j])
            was_done = x["completed"].copy()
            x["s"] = np.where(was_done, x["s"], out.s_next)
            arm.command(x, out.r_gb_target, dt_arm)
            newly = ~was_done & (x["s"] >= path.s_end)
            x["completed"] = x["completed"] | newly
            x["t_final"] = np.where(newly, t + dt_arm, x["t_final"])
            if was_done.any():
                finish(was_done)
                if not len(x["idx"]):
                    break
        x["b"], x["bv"] = base_step(x["b"], x["bv"], x["v_b"][:, :2], h, cs.lag, cs.accel_max)
        if bar is not None and n % hz == 0:
            bar.update(1)
    if bar is not None:
        bar.close()
    finish(np.ones(len(x["idx"]), dtype=bool))

    frames = (
        tuple(
            pd.DataFrame(np.array(r).reshape(-1, len(_RECORD)), columns=list(_RECORD))
            for r in traces
        )
        if record
        else ()
    )
    return BatchResult(tuple(results), tuple(errors.get(i, "") for i in range(n_all)), frames)
