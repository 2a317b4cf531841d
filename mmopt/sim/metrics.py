"""Metrics of a run: completion, tracking, bounds, stalls, spectrum. Defined once, here.

A run's metrics are a :class:`RunMetrics` (frozen; :meth:`RunMetrics.to_dict` is the flat
form written to ``metrics.json`` and to the sweeps' columns). They are folded by one set of
reducers, :class:`MetricsAccumulator`, from blocks of recorded rows (:class:`Samples`,
shaped (cases, rows)): :func:`compute_metrics` folds a whole trace as one block, and the
closed loop folds each arm tick of N cases as it goes (one row a block), so a trace
and a batch run are measured by the same arithmetic. Two metrics need the whole error
signal (a median, a periodogram): only a trace gives them, a run without one reports None.

Margins are signed so that ``>= 0`` means the property held at every sample:

- ``thm21_margin`` [m/s]: Theorem 2.1, the least rate of change of the clearance to the
  nearest obstacle over the samples within R_L of it (None if the base never came that
  close).
- ``bound14_margin`` [m]: eq. (14), the least of ``rho(r_gb) - (R_min - |e|)`` and
  ``(R_max + |e|) - d(r_gb)``.
- ``bound15_margin`` [m]: eq. (15) with v0 restored,
  ``exp(-gamma t)|e(0)| + v0 (1 - exp(-gamma t))/gamma - |e(t)|`` over the samples with
  t > 0 (at t = 0 the bound is |e(0)| itself: a margin of exactly 0), gamma the continuous
  gain (:meth:`mmopt.Gains.gamma_continuous`), v0 the largest nominal speed
  (:meth:`mmopt.problem.Problem.peak_nominal_speed`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from scipy.signal import periodogram

from mmopt.geometry import FloatArray, rho, spherical_distance
from mmopt.problem import Problem
from mmopt.sim.trace import Trace

#: The reference point counts as stalled while it moves along the path slower than this
#: [m/s] (s_dot |r'_dg(s)|; 0.2 % of the paper's v0). The virtual vehicle often stops
#: asymptotically (C -> 0 as the base runs out of room), so a strict zero would miss it.
STALL_SPEED = 1e-4
#: Base speeds below this count as standing still [m/s] (1 mm/s: with a velocity lag the
#: speed decays towards 0 without reaching it).
STILL_SPEED = 1e-3
#: The error spectrum's peak is sought above this frequency [Hz], past the path's own
#: slow variation.
SPECTRUM_MIN_HZ = 1.0
#: The metrics only a whole trace gives (a median, a periodogram); a run measured tick by
#: tick without one (the sweeps, the verifier's rollouts) reports them as None.
TRACE_ONLY_METRICS = ("median_tracking_error", "error_spectrum_peak_hz")


def error_spectrum(
    trace: Trace, f_min: float = SPECTRUM_MIN_HZ
) -> tuple[np.ndarray, np.ndarray, float]:
    """Periodogram of the tracking error |e| (linearly detrended), and its peak above f_min.

    Returns:
        ``(f, power, peak_hz)``: frequencies [Hz], power [m^2/Hz], the peak's frequency.
    """
    fs = float(trace.info["rates_hz"]["arm"])
    e = trace.col("err")
    if len(e) < 8:
        return np.zeros(1), np.zeros(1), math.nan
    f, p = periodogram(e, fs=fs, detrend="linear", window="hann")
    band = f >= f_min
    peak = float(f[band][np.argmax(p[band])]) if band.any() else math.nan
    return f, p, peak


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """Start and end (exclusive) of each run of True in ``mask``."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


# ------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class ArmMetrics:
    """What an arm with joints (the Puma 560) adds to a run's metrics.

    Attributes:
        min_singularity_shoulder: Least distance of the wrist centre from the shoulder
            singularity [m] (:meth:`mmopt.robot.Puma560.singularity_measures`).
        min_singularity_elbow: Least elbow measure, ``1 - |cos(theta3 + phi)|``.
        min_singularity_wrist: Least wrist measure, ``|sin(theta5)|``.
        ik_unreachable_ticks: Arm ticks whose gripper command the IK could not reach.
        speed_limited_ticks: Arm ticks on which a joint speed limit held the servo back.
    """

    min_singularity_shoulder: float
    min_singularity_elbow: float
    min_singularity_wrist: float
    ik_unreachable_ticks: int
    speed_limited_ticks: int


@dataclass(frozen=True)
class RunMetrics:
    """The metrics of one run (margins: ``>= 0`` means the property held at every sample).

    Attributes:
        completed: The reference reached the path's end.
        t_final: When it did, or the time limit [s].
        s_final, s_end: The last path parameter recorded, and the path's end.
        max_tracking_error, mean_tracking_error: Of |r_dg - r_g| over the arm ticks [m].
        max_tracking_error_at_x: The desired gripper's x where the error was largest [m].
        min_obstacle_clearance: Least distance from the base centre to an obstacle [m]
            (None without obstacles).
        min_rho_gb, max_d_gb: Least rho and largest d of the gripper from the base [m].
        thm21_margin: Theorem 2.1 [m/s] (module docstring; None if never within R_L).
        thm21_samples: Arm ticks within R_L of the nearest obstacle.
        bound14_margin, bound15_margin: Eq. (14) and eq. (15) [m] (module docstring).
        stall_time: Time the reference moved slower than :data:`STALL_SPEED` [s].
        longest_stall: The longest such stretch [s], and where it began
            (``longest_stall_at_t`` [s], ``longest_stall_at_s``; None without a stall).
        base_still_fraction: Share of arm ticks with the base slower than :data:`STILL_SPEED`.
        base_path_length: Distance the base travelled [m].
        escape_ticks: Arm ticks at which eq. (6) made the base command in force.
        median_tracking_error: [m]; needs the whole trace (None without one).
        error_spectrum_peak_hz: The error spectrum's main peak above
            :data:`SPECTRUM_MIN_HZ` [Hz]; needs the whole trace (None without one).
        arm: The arm's joint metrics (None for an ideal arm).
        solver_failures: QP ticks that failed (None for a controller without a solver).
        solver_calls: QPs the controller posed (None for a controller without a solver).
        t_star, t_final_over_t_star, t_star_gripper, t_final_over_t_star_gripper: The
            time-optimal baselines (:func:`mmopt.timeopt.metrics`), where computed.
        t_star_limit_exceeded, t_star_limit_ratio: The limit of T*'s the run goes
            furthest past, and the run's peak over it (above 1: T* keeps a limit the run
            does not, and is no lower bound on it; :class:`mmopt.timeopt.LimitExcess`).
        t_star_error: Why the baselines could not be computed, where they could not.
    """

    completed: bool
    t_final: float
    s_final: float
    s_end: float
    max_tracking_error: float
    mean_tracking_error: float
    max_tracking_error_at_x: float
    min_obstacle_clearance: float | None
    min_rho_gb: float
    max_d_gb: float
    thm21_margin: float | None
    thm21_samples: int
    bound14_margin: float
    bound15_margin: float
    stall_time: float
    longest_stall: float
    longest_stall_at_t: float | None
    longest_stall_at_s: float | None
    base_still_fraction: float
    base_path_length: float
    escape_ticks: int
    median_tracking_error: float | None = None
    error_spectrum_peak_hz: float | None = None
    arm: ArmMetrics | None = None
    solver_failures: int | None = None
    solver_calls: int | None = None
    t_star: float | None = None
    t_final_over_t_star: float | None = None
    t_star_gripper: float | None = None
    t_final_over_t_star_gripper: float | None = None
    t_star_limit_exceeded: str | None = None
    t_star_limit_ratio: float | None = None
    t_star_error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The flat form: one key per metric, the arm's as ``arm_<name>`` (None where a
        metric does not apply), the keys of ``metrics.json`` and of a sweep's columns."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "arm"}
        for f in fields(ArmMetrics):
            out[f"arm_{f.name}"] = None if self.arm is None else getattr(self.arm, f.name)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunMetrics:
        """The inverse of :meth:`to_dict` (a ``metrics.json`` read back)."""
        arm_keys = [f.name for f in fields(ArmMetrics)]
        own = {f.name for f in fields(cls)} - {"arm"}
        arm = None
        if data.get("arm_min_singularity_shoulder") is not None:
            arm = ArmMetrics(**{k: data[f"arm_{k}"] for k in arm_keys})
        return cls(**{k: v for k, v in data.items() if k in own}, arm=arm)


# --------------------------------------------------------------------------- reducers
class Samples(NamedTuple):
    """A block of recorded rows (one per arm tick) of N cases: arrays shaped (N, K, ...).

    Attributes:
        t: The rows' times (K,) [s].
        s, s_dot: The path parameter and its rate, eq. (10).
        dg_x: The desired gripper's x [m] (where the largest error was).
        r_gb: The gripper from the base (N, K, 3) [m].
        b, bv: The base's position and velocity (N, K, 2) [m, m/s].
        err: The tracking error |r_dg - r_g| [m].
        escape: Whether eq. (6) made the base command in force.
        sing: The arm's singularity measures (N, K, 3), or None for an ideal arm.
        unreachable: The arm's count of unreachable IK targets so far, or None.
        limited: Whether a joint speed limit held the servo back, or None.
        solver_failures: The controller's count of failed QP ticks so far, or None.
        solver_calls: The controller's count of QPs posed so far, or None.
    """

    t: FloatArray
    s: FloatArray
    s_dot: FloatArray
    dg_x: FloatArray
    r_gb: FloatArray
    b: FloatArray
    bv: FloatArray
    err: FloatArray
    escape: np.ndarray
    sing: FloatArray | None = None
    unreachable: FloatArray | None = None
    limited: np.ndarray | None = None
    solver_failures: FloatArray | None = None
    solver_calls: FloatArray | None = None

    @classmethod
    def one_row(cls, t: float, **columns: Any) -> Samples:
        """A block of one row per case from the cases' values at time ``t`` [s], each
        (N, ...) (None for an absent one)."""
        rows: dict[str, Any] = {
            k: None if v is None else np.asarray(v)[:, None] for k, v in columns.items()
        }
        return cls(t=np.array([t]), **rows)


class MetricParams(NamedTuple):
    """What the metrics take of a problem: numbers, or (N,) arrays for N cases.

    Attributes:
        r_min, r_max: The outer bands of eq. (14) [m].
        gamma_c: The continuous gripper gain of eq. (15) [1/s].
        v0_peak: The largest nominal speed of eq. (15) [m/s].
        r_l: The obstacles' R_L, Theorem 2.1 [m].
        obstacles: The obstacles (each with ``offset(b)``), one problem's or stacked.
        path: The desired gripper path (its derivative: the reference's speed).
        dt: The arm tick [s] (durations are counted in ticks).
        s_end: The path's end.
    """

    r_min: Any
    r_max: Any
    gamma_c: Any
    v0_peak: Any
    r_l: Any
    obstacles: Any
    path: Any
    dt: float
    s_end: float

    @classmethod
    def of(cls, p: Any) -> MetricParams:
        """From a :class:`~mmopt.problem.Problem`, or a stack of N cases (anything with the
        same ``bands``, ``field``, ``obstacles``, ``path``, plus ``gamma_c``, ``v0_peak``
        and ``arm_hz``)."""
        if isinstance(p, Problem):
            gamma_c = p.gains.gamma_continuous(p.rates.arm_hz)
            v0_peak, arm_hz = p.peak_nominal_speed(), p.rates.arm_hz
        else:
            gamma_c, v0_peak, arm_hz = p.gamma_c, p.v0_peak, p.arm_hz
        return cls(
            p.bands.r_min,
            p.bands.r_max,
            gamma_c,
            v0_peak,
            p.field.r_l,
            p.obstacles,
            p.path,
            1.0 / float(arm_hz),
            float(p.path.s_end),
        )


class Margins(NamedTuple):
    """The properties' margins of N cases (N,) (``>= 0`` where a property held throughout).

    Attributes:
        clearance: Least distance to an obstacle beyond its R_L [m] (inf without obstacles).
        thm21: Theorem 2.1 [m/s] (inf where the base never came within R_L).
        bound14, bound15: Eq. (14) and eq. (15) [m].
    """

    clearance: FloatArray
    thm21: FloatArray
    bound14: FloatArray
    bound15: FloatArray


def _per_case(v: Any) -> Any:
    """A parameter as a column against (N, K) blocks: (N,) -> (N, 1); numbers as they are."""
    a = np.asarray(v, dtype=np.float64)
    return a[:, None] if a.ndim == 1 else a


def _obstacle_rates(obstacles: Any, b: FloatArray, bv: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Distance to the nearest obstacle and the rate at which it grows, (N, K) [m, m/s].

    One problem's obstacles take a trace's rows (N = 1); stacked obstacles take one row of
    N cases (K = 1).
    """
    n, k = b.shape[:2]
    if n != 1 and k != 1:
        raise ValueError(f"a block of {n} cases must have one row each (it has {k})")
    flat_b, flat_v = b.reshape(n * k, 2), bv.reshape(n * k, 2)
    offsets = [o.offset(flat_b) for o in obstacles]
    if len(offsets) == 1:  # the nearest is the one
        nearest, away = offsets[0].distance, offsets[0].away[:, :2]
    else:
        dist = np.stack([o.distance for o in offsets], axis=-1)
        j = np.argmin(dist, axis=-1)
        rows = np.arange(n * k)
        nearest = dist[rows, j]
        away = np.stack([o.away for o in offsets], axis=-2)[rows, j, :2]
    rate = np.einsum("ni,ni->n", flat_v, away)
    return nearest.reshape(n, k), rate.reshape(n, k)


_INF = math.inf


def _fold(a: np.ndarray, how: Any) -> np.ndarray:
    """Reduce a block's rows axis (axis 1) with ``how`` (np.min, np.max, np.sum)."""
    return a[:, 0] if a.shape[1] == 1 else how(a, axis=1)


def _first_max(e: FloatArray, at: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Each case's largest ``e`` over the block's rows, and ``at`` where it first occurs."""
    if e.shape[1] == 1:
        return e[:, 0], at[:, 0]
    j = np.argmax(e, axis=1)
    cases = np.arange(len(e))
    return e[cases, j], at[cases, j]


class MetricsAccumulator:
    """The reducers of every metric, folding blocks of rows (:class:`Samples`) of N cases.

    ``update`` takes a block, ``take`` keeps some cases (a batch drops those that finish),
    ``result`` gives one case's :class:`RunMetrics`. With ``margins_only`` it folds only
    what :meth:`margins` reads (a search's rollouts), and ``result`` is not to be asked.
    """

    def __init__(
        self, n: int, arm: bool = False, solver: bool = False, margins_only: bool = False
    ) -> None:
        self.margins_only = margins_only
        x: dict[str, np.ndarray] = {
            "rows": np.zeros(n),
            "t0": np.zeros(n),
            "e0": np.zeros(n),
            "err_max": np.full(n, -_INF),
            "err_max_x": np.zeros(n),
            "err_sum": np.zeros(n),
            "clear": np.full(n, _INF),
            "thm21": np.full(n, _INF),
            "thm21_n": np.zeros(n),
            "rho_min": np.full(n, _INF),
            "d_max": np.full(n, -_INF),
            "b14": np.full(n, _INF),
            "b15": np.full(n, _INF),
            "stall_n": np.zeros(n),
            "run": np.zeros(n),
            "run_t": np.zeros(n),
            "run_s": np.zeros(n),
            "long": np.zeros(n),
            "long_t": np.full(n, np.nan),
            "long_s": np.full(n, np.nan),
            "still_n": np.zeros(n),
            "path": np.zeros(n),
            "prev_b": np.zeros((n, 2)),
            "escape_n": np.zeros(n),
            "s": np.zeros(n),
        }
        if arm:
            x |= {
                "sing": np.full((n, 3), _INF),
                "unreach": np.zeros(n),
                "limited_n": np.zeros(n),
            }
        if solver:
            x["failures"] = np.zeros(n)
            x["calls"] = np.zeros(n)
        self.x = x

    def take(self, keep: np.ndarray) -> None:
        """Keep only the cases ``keep`` (an index or mask)."""
        self.x = {k: v[keep] for k, v in self.x.items()}

    def update(self, blk: Samples, prm: MetricParams) -> None:
        """Fold a block of rows (:class:`Samples`) of every case into its metrics."""
        x = self.x
        e = blk.err
        k = e.shape[1]
        first = x["rows"] == 0
        if first.any():
            x["t0"] = np.where(first, blk.t[0], x["t0"])
            x["e0"] = np.where(first, e[:, 0], x["e0"])
        x["rows"] = x["rows"] + k
        p, d = rho(blk.r_gb), spherical_distance(blk.r_gb)
        b14 = np.minimum(p - (_per_case(prm.r_min) - e), (_per_case(prm.r_max) + e) - d)
        x["b14"] = np.minimum(x["b14"], _fold(b14, np.min))
        gamma, v0 = _per_case(prm.gamma_c), _per_case(prm.v0_peak)
        decay = np.exp(-gamma * (blk.t - x["t0"][:, None]))
        b15 = decay * x["e0"][:, None] + v0 * (1.0 - decay) / gamma - e
        # over t > 0 only: at t = 0 the bound is e(0) itself, a margin of 0 whatever holds
        b15 = np.where(blk.t > x["t0"][:, None], b15, _INF)
        x["b15"] = np.minimum(x["b15"], _fold(b15, np.min))

        if prm.obstacles:
            nearest, rate = _obstacle_rates(prm.obstacles, blk.b, blk.bv)
            inside = nearest <= _per_case(prm.r_l)
            x["thm21_n"] = x["thm21_n"] + _fold(inside, np.sum)
            x["thm21"] = np.minimum(x["thm21"], _fold(np.where(inside, rate, _INF), np.min))
            x["clear"] = np.minimum(x["clear"], _fold(nearest, np.min))
        if self.margins_only:
            return

        top, at = _first_max(e, blk.dg_x)
        new_max = top > x["err_max"]
        x["err_max"] = np.where(new_max, top, x["err_max"])
        x["err_max_x"] = np.where(new_max, at, x["err_max_x"])
        x["err_sum"] = x["err_sum"] + _fold(e, np.sum)
        x["rho_min"] = np.minimum(x["rho_min"], _fold(p, np.min))
        x["d_max"] = np.maximum(x["d_max"], _fold(d, np.max))
        ref_speed = blk.s_dot * np.linalg.norm(prm.path.derivative(blk.s), axis=-1)
        self._stalls(ref_speed < STALL_SPEED, blk.t, blk.s)
        still = np.hypot(blk.bv[..., 0], blk.bv[..., 1]) < STILL_SPEED
        x["still_n"] = x["still_n"] + _fold(still, np.sum)
        if k == 1:
            step = blk.b[:, 0] - x["prev_b"]
            length = np.where(first, 0.0, np.hypot(step[:, 0], step[:, 1]))
        else:
            steps = np.diff(blk.b, axis=1, prepend=x["prev_b"][:, None, :])
            lengths = np.hypot(steps[..., 0], steps[..., 1])
            lengths[:, 0] = np.where(first, 0.0, lengths[:, 0])
            length = lengths.sum(axis=1)
        x["path"] = x["path"] + length
        x["prev_b"] = blk.b[:, -1].copy()
        x["escape_n"] = x["escape_n"] + _fold(np.asarray(blk.escape), np.sum)
        x["s"] = blk.s[:, -1].copy()
        if "sing" in x and blk.sing is not None:
            x["sing"] = np.minimum(x["sing"], _fold(blk.sing, np.min))
            assert blk.unreachable is not None  # (an arm's block has both)
            x["unreach"] = np.maximum(x["unreach"], _fold(blk.unreachable, np.max))
            x["limited_n"] = x["limited_n"] + _fold(np.asarray(blk.limited), np.sum)
        if "failures" in x and blk.solver_failures is not None:
            x["failures"] = np.maximum(x["failures"], _fold(blk.solver_failures, np.max))
        if "calls" in x and blk.solver_calls is not None:
            x["calls"] = np.maximum(x["calls"], _fold(blk.solver_calls, np.max))

    def _stalls(self, stalled: np.ndarray, t: FloatArray, s: FloatArray) -> None:
        """Stall time and the longest stall (its length and where it began), carrying the
        run in progress from block to block. The longest is the first to reach its length."""
        x = self.x
        n, k = stalled.shape
        x["stall_n"] = x["stall_n"] + _fold(stalled, np.sum)
        if k == 1:  # one row: the run in progress grows by one or ends
            st = stalled[:, 0]
            starting = st & (x["run"] == 0)
            run_t = np.where(starting, t[0], x["run_t"])
            run_s = np.where(starting, s[:, 0], x["run_s"])
            run = np.where(st, x["run"] + 1.0, 0.0)
            top, top_t, top_s = run, run_t, run_s
        else:
            idx = np.arange(k)
            last_moving = np.maximum.accumulate(np.where(stalled, -1, idx), axis=-1)
            carried = last_moving < 0  # no moving row yet in this block: the run goes on
            runs = np.where(
                stalled, idx - last_moving + np.where(carried, x["run"][:, None], 0.0), 0.0
            )
            begin = np.minimum(last_moving + 1, k - 1)
            cases = np.arange(n)[:, None]
            from_before = carried & (x["run"][:, None] > 0)
            runs_t = np.where(from_before, x["run_t"][:, None], t[begin])
            runs_s = np.where(from_before, x["run_s"][:, None], s[cases, begin])
            j = np.argmax(runs, axis=-1)[:, None]
            top, top_t, top_s = runs[cases, j][:, 0], runs_t[cases, j][:, 0], runs_s[cases, j][:, 0]
            run, run_t, run_s = runs[:, -1], runs_t[:, -1], runs_s[:, -1]
        longer = top > x["long"]
        x["long"] = np.where(longer, top, x["long"])
        x["long_t"] = np.where(longer, top_t, x["long_t"])
        x["long_s"] = np.where(longer, top_s, x["long_s"])
        x["run"], x["run_t"], x["run_s"] = run, run_t, run_s

    def margins(self, prm: MetricParams) -> Margins:
        """Every case's margins so far (``>= 0``: held at every row; inf: never measured)."""
        x = self.x
        clearance = x["clear"] - prm.r_l if prm.obstacles else np.full(len(x["clear"]), _INF)
        return Margins(clearance, x["thm21"].copy(), x["b14"].copy(), x["b15"].copy())

    def result(
        self,
        j: int,
        prm: MetricParams,
        completed: bool,
        t_final: float,
        **whole_trace: Any,
    ) -> RunMetrics:
        """Case ``j``'s metrics; ``whole_trace`` gives those that need the whole signal
        (``median_tracking_error``, ``error_spectrum_peak_hz``)."""
        m = {k: v[j] for k, v in self.x.items()}
        dt, longest = prm.dt, m["long"]
        arm = None
        if "sing" in m:
            shoulder, elbow, wrist = (float(v) for v in m["sing"])
            arm = ArmMetrics(shoulder, elbow, wrist, int(m["unreach"]), int(m["limited_n"]))
        return RunMetrics(
            completed=bool(completed),
            t_final=float(t_final),
            s_final=float(m["s"]),
            s_end=prm.s_end,
            max_tracking_error=float(m["err_max"]),
            mean_tracking_error=float(m["err_sum"] / m["rows"]),
            max_tracking_error_at_x=float(m["err_max_x"]),
            min_obstacle_clearance=_clean(m["clear"]) if prm.obstacles else None,
            min_rho_gb=float(m["rho_min"]),
            max_d_gb=float(m["d_max"]),
            thm21_margin=_clean(m["thm21"]),
            thm21_samples=int(m["thm21_n"]),
            bound14_margin=float(m["b14"]),
            bound15_margin=float(m["b15"]),
            stall_time=float(m["stall_n"] * dt),
            longest_stall=float(longest * dt),
            longest_stall_at_t=None if longest == 0 else float(m["long_t"]),
            longest_stall_at_s=None if longest == 0 else float(m["long_s"]),
            base_still_fraction=float(m["still_n"] / m["rows"]),
            base_path_length=float(m["path"]),
            escape_ticks=int(m["escape_n"]),
            arm=arm,
            solver_failures=int(m["failures"]) if "failures" in m else None,
            solver_calls=int(m["calls"]) if "calls" in m else None,
            **whole_trace,
        )


def metrics_table(
    runs: Sequence[RunMetrics | None], errors: Sequence[str] | None = None
) -> pd.DataFrame:
    """The columnar form of N runs: one row per run, ``status`` (``"ok"``, or ``"error"``
    where ``errors`` gives a reason), ``error`` and :meth:`RunMetrics.to_dict`'s columns."""
    errors = [""] * len(runs) if errors is None else errors
    rows = [
        {"status": "error" if err else "ok", "error": err}
        | ({} if run is None or err else run.to_dict())
        for run, err in zip(runs, errors, strict=True)
    ]
    return pd.DataFrame(rows)


def _clean(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def trace_samples(trace: Trace) -> Samples:
    """A whole trace as one block (N = 1, K = its rows)."""
    f = trace.frame
    b = trace.xyz("b")
    r_gb = trace.xyz("g") - np.c_[b, np.zeros(len(b))]

    def one(v: np.ndarray) -> np.ndarray:
        return np.asarray(v)[None]

    arm: dict[str, Any] = {}
    if "sing_elbow" in f:  # an arm that reports joints (the Puma 560)
        sing = np.c_[f["sing_shoulder"], f["sing_elbow"], f["sing_wrist"]]
        arm = {
            "sing": one(sing),
            "unreachable": one(f["ik_unreachable"].to_numpy()),
            "limited": one(f["joint_speed_limited"].to_numpy()),
        }
    if "qp_failures" in f:
        arm["solver_failures"] = one(f["qp_failures"].to_numpy())
        if "qp_solves" in f:
            arm["solver_calls"] = one(f["qp_solves"].to_numpy())
    return Samples(
        t=trace.col("t"),
        s=one(trace.col("s")),
        s_dot=one(trace.col("sdot")),
        dg_x=one(trace.col("dg_x")),
        r_gb=one(r_gb),
        b=one(b),
        bv=one(trace.xyz("bv")),
        err=one(trace.col("err")),
        escape=one(f["escape"].to_numpy()),
        **arm,
    )


def clearance_margin(metrics: RunMetrics, problem: Problem) -> float | None:
    """A run's least obstacle clearance over R_L [m] (``>= 0``: it stayed outside every R_L;
    None: no obstacles), the margins' ``clearance`` from its metrics."""
    c = metrics.min_obstacle_clearance
    return None if c is None else c - problem.field.r_l


def compute_metrics(trace: Trace, problem: Problem) -> RunMetrics:
    """The metrics of a run from its trace (see the module docstring for the margins)."""
    blk = trace_samples(trace)
    prm = MetricParams.of(problem)
    acc = MetricsAccumulator(1, arm=blk.sing is not None, solver=blk.solver_failures is not None)
    acc.update(blk, prm)
    _, _, peak = error_spectrum(trace)
    return acc.result(
        0,
        prm,
        trace.info["completed"],
        trace.info["t_final"],
        median_tracking_error=float(np.median(trace.col("err"))),
        error_spectrum_peak_hz=_clean(peak),
    )
