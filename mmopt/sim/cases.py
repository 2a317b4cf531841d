"""N cases of one problem family stacked for the closed loop (:mod:`mmopt.sim.engine`).

A *family* is a set of problems that share everything that shapes the loop's structure
(:func:`family_key`): rates and time limit, path, obstacle kinds, the multi-obstacle policy,
the gripper form, the escape's switch and side, the arm and its servo, and which of the
base lag, acceleration limit and odometry noise are on. Everything numeric may differ
from case to case: bands, field radii, gains, escape tolerance and kappa, obstacle
positions, starts, lag and limit values, noise and seeds. One problem is the family of one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray
from mmopt.obstacles import Obstacle, PointObstacle, PolygonObstacle
from mmopt.params import Bands, Escape, Gains, ObstacleField, concat, restack, stack, take
from mmopt.problem import Problem
from mmopt.ranges import moved_obstacle
from mmopt.timeopt import interp_rows

#: The parameter sections stacked case by case (their numeric fields are (N,) columns).
SECTIONS = ("bands", "field", "gains", "escape")
#: The plant's settings each case has its own of, by field, and the stack's attribute.
PLANT = {
    "sim.base_lag": "lag",
    "sim.base_accel_max": "accel_max",
    "sim.odometry_noise": "noise",
    "sim.seed": "seeds",
}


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
        if self.v0_table is None or self.v0_grid is None:
            return np.asarray(self.gains.v0, dtype=np.float64)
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

    @classmethod
    def repeat(cls, problem: Problem, n: int) -> CaseStack:
        """``n`` cases of ``problem`` (:meth:`of` ``[problem] * n``, stacked once)."""
        return cls.of([problem]).take(np.zeros(n, dtype=int))

    @classmethod
    def concat(cls, stacks: Sequence[CaseStack]) -> CaseStack:
        """Stacks of one family end to end: their cases in order (ConfigError otherwise)."""
        first = stacks[0]
        if len(stacks) == 1:
            return first
        if len({family_key(c.first) for c in stacks}) != 1:
            names = [c.first.name for c in stacks]
            raise ConfigError("problems", names, "problems of one family (family_key)")
        return cls(
            first=first.first,
            path=first.path,
            bands=concat([c.bands for c in stacks]),
            field=concat([c.field for c in stacks]),
            gains=concat([c.gains for c in stacks]),
            escape=concat([c.escape for c in stacks]),
            obstacles=[
                type(o).concat([c.obstacles[k] for c in stacks])
                for k, o in enumerate(first.obstacles)
            ],
            gamma_c=np.concatenate([c.gamma_c for c in stacks]),
            lag=np.concatenate([c.lag for c in stacks]),
            accel_max=np.concatenate([c.accel_max for c in stacks]),
            noise=np.concatenate([c.noise for c in stacks]),
            seeds=np.concatenate([c.seeds for c in stacks]),
            v0_peak=np.concatenate([c.v0_peak for c in stacks]),
            arm_hz=first.arm_hz,
            v0_grid=first.v0_grid,
            v0_table=None
            if first.v0_table is None
            else np.concatenate([c.v0_table for c in stacks]),
        )

    def with_values(self, settings: Mapping[str, Any]) -> CaseStack:
        """:meth:`Problem.with_values <mmopt.problem.Problem.with_values>` for the N cases
        at once: each field of ``settings`` set to its value, one for every case or a
        column of N ((N,) numbers, (N, 2) for a point obstacle's ``"obstacles[k].at"``).
        A per-case field is a parameter section's number (``"gains.v_max"``), the plant's
        lag, acceleration limit, noise or seed (:data:`PLANT`), or a point obstacle's
        position; any other field is the family's (:func:`family_key`: rates, forms, the
        arm) and takes one value.

        The first case is made by ``Problem.with_values`` and validated by it; the others'
        values are taken as they come: they are the caller's to have checked (the
        ``[verify] ranges`` are, at load, at every corner of their box:
        :func:`mmopt.ranges.parse_ranges`).

        Raises:
            ConfigError: naming the field, if a family field is given a column or a
                column's length is not N.
        """
        n = len(self)
        if n == 0:  # no case to set anything on
            return self
        per_case = {
            f: np.ndim(v) == 1 + (moved_obstacle(f) is not None) for f, v in settings.items()
        }
        first = self.first.with_values(
            {f: np.asarray(v)[0].tolist() if per_case[f] else v for f, v in settings.items()}
        )
        columns: dict[str, dict[str, FloatArray]] = {}
        plant = {attr: getattr(self, attr) for attr in PLANT.values()}
        obstacles = list(self.obstacles)
        for field, value in settings.items():
            if per_case[field] and len(value) != n:
                raise ConfigError(field, np.shape(value), f"a value per case: {n} of them")
            if (k := moved_obstacle(field)) is not None:
                obstacles[k] = PointObstacle.placed(np.broadcast_to(value, (n, 2)))
                continue
            section, _, name = field.partition(".")
            numeric = section in SECTIONS and isinstance(
                getattr(getattr(self, section), name, None), np.ndarray
            )
            if numeric or field in PLANT:
                dtype = int if field == "sim.seed" else np.float64
                column = np.broadcast_to(np.asarray(value, dtype=dtype), (n,)).copy()
                if numeric:
                    columns.setdefault(section, {})[name] = column
                else:
                    plant[PLANT[field]] = column
            elif per_case[field]:
                raise ConfigError(field, value, "one value for every case (a family's field)")
        for field in ("sim.base_lag", "sim.base_accel_max", "sim.odometry_noise"):
            attr = PLANT[field]  # (on in every case of a family, or in none: family_key)
            if np.any((plant[attr] > 0.0) != (plant[attr][0] > 0.0)):
                raise ConfigError(field, plant[attr], "on in every case or in none")
        parts = {
            name: restack(getattr(self, name), getattr(first, name), columns.get(name, {}))
            for name in SECTIONS
        }
        gains = parts["gains"]
        constant = first.gains.v0_profile == "constant"
        return CaseStack(
            first=first,
            path=first.path,
            obstacles=obstacles,
            gamma_c=np.broadcast_to(gains.gamma_continuous(first.rates.arm_hz), (n,)).copy(),
            v0_peak=np.array(gains.v0, dtype=np.float64) if constant else self.v0_peak,
            arm_hz=first.rates.arm_hz,
            v0_grid=self.v0_grid,
            v0_table=self.v0_table,
            **parts,
            **plant,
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
