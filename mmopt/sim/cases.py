"""N cases of one problem family stacked for the closed loop (:mod:`mmopt.sim.engine`).

A *family* is a set of problems that share everything that shapes the loop's structure
(:func:`family_key`): rates and time limit, path, obstacle kinds, the multi-obstacle policy,
the gripper form, the escape's switch and side, the arm and its servo, and which of the
base lag, acceleration limit and odometry noise are on. Everything numeric may differ
from case to case: bands, field radii, gains, escape tolerance and kappa, obstacle
positions, starts, lag and limit values, noise and seeds. One problem is the family of one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray
from mmopt.obstacles import Obstacle, PolygonObstacle
from mmopt.params import Bands, Escape, Gains, ObstacleField, stack, take
from mmopt.problem import Problem
from mmopt.timeopt import interp_rows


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
    :func:`~mmopt.control.reactive.arm_law` take, and the plant's per-case settings. The
    parameters are the problems' own classes with (N,) arrays for fields
    (:func:`mmopt.params.stack`, :meth:`mmopt.obstacles.Obstacle.stack`).

    Attributes:
        first: The first case's problem: what the family shares (rates, path, arm, ...).
        path, bands, field, gains, escape, obstacles: The laws' parameters, stacked.
        gamma_c: The continuous gripper gain [1/s] (N,) (eq. 15).
        lag, accel_max: The base's velocity lag [s] and acceleration limit [m/s^2] (N,).
        noise: The odometry's noise, standard deviation per axis [m] (N,).
        seeds: Each case's seed of its odometry noise (N,).
        v0_peak: The largest nominal speed [m/s] (N,) (eq. 15).
        arm_hz: The arm's rate [Hz] (the metrics count durations in arm ticks).
        v0_grid, v0_table: The toppra profiles of v0, on one grid of s, (N, G) values.
    """

    first: Problem
    path: Any
    bands: Bands
    field: ObstacleField
    gains: Gains
    escape: Escape
    obstacles: list[Obstacle]
    gamma_c: FloatArray
    lag: FloatArray
    accel_max: FloatArray
    noise: FloatArray
    seeds: np.ndarray
    v0_peak: FloatArray
    arm_hz: float
    v0_grid: FloatArray | None = None
    v0_table: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.lag)

    def nominal_speed(self, s: FloatArray) -> FloatArray:
        """v0 of eq. (10) per case at ``s`` (N,) [m/s] (Problem.nominal_speed, stacked)."""
        if self.v0_table is None:
            return self.gains.v0
        return interp_rows(self.v0_grid, self.v0_table, s)

    @classmethod
    def of(cls, problems: Sequence[Problem]) -> CaseStack:
        """Stack ``problems``; ConfigError unless they are one family (:func:`family_key`)."""
        distinct = list({id(p): p for p in problems}.values())
        keys = {family_key(p) for p in distinct}
        if len(keys) != 1:
            raise ConfigError(
                "problems", [p.name for p in distinct], "problems of one family (family_key)"
            )
        p0 = problems[0]
        grid = table = None
        if p0.gains.v0_profile != "constant":
            tables = {id(p): p.v0_table() for p in distinct}
            grid = tables[id(p0)][0]
            table = np.stack([tables[id(p)][1] for p in problems])
        return cls(
            first=p0,
            path=p0.path,
            bands=stack([p.bands for p in problems], "bands"),
            field=stack([p.field for p in problems], "field"),
            gains=stack([p.gains for p in problems], "gains"),
            escape=stack([p.escape for p in problems], "escape"),
            obstacles=[
                type(first).stack([p.obstacles[k] for p in problems])
                for k, first in enumerate(p0.obstacles)
            ],
            gamma_c=np.array([p.gains.gamma_continuous(p.rates.arm_hz) for p in problems]),
            lag=np.array([p.sim.base_lag for p in problems]),
            accel_max=np.array([p.sim.base_accel_max for p in problems]),
            noise=np.array([p.sim.odometry_noise for p in problems]),
            seeds=np.array([p.sim.seed for p in problems]),
            v0_peak=np.array([p.peak_nominal_speed() for p in problems]),
            arm_hz=p0.rates.arm_hz,
            v0_grid=grid,
            v0_table=table,
        )

    def take(self, keep: np.ndarray) -> CaseStack:
        """The cases ``keep`` (an index array or a mask)."""
        return CaseStack(
            first=self.first,
            path=self.path,
            bands=take(self.bands, keep),
            field=take(self.field, keep),
            gains=take(self.gains, keep),
            escape=take(self.escape, keep),
            obstacles=[o.take(keep) for o in self.obstacles],
            gamma_c=self.gamma_c[keep],
            lag=self.lag[keep],
            accel_max=self.accel_max[keep],
            noise=self.noise[keep],
            seeds=self.seeds[keep],
            v0_peak=self.v0_peak[keep],
            arm_hz=self.arm_hz,
            v0_grid=self.v0_grid,
            v0_table=None if self.v0_table is None else self.v0_table[keep],
        )
