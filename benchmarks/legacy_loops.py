"""The closed loops as they were before mmopt had one engine: the benchmark's baseline.

``mmopt bench`` measures the engine (:mod:`mmopt.sim.engine`) side by side with these, in
one run: the scalar simulator (one case, a ``Controller`` and a scalar arm: pinocchio's FK
per tick) and the batch simulator's loop (N cases, its own arrays). They are frozen copies
kept only for that comparison, outside the package; nothing in ``mmopt/`` imports them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from mmopt.control.reactive import ReactiveController, arm_law, base_law, lift
from mmopt.geometry import FloatArray, clamp, spherical_distance
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem
from mmopt.robot.arm import Q_NOMINAL, servo_exact, servo_pd
from mmopt.robot.puma560 import Puma560
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Schedule
from mmopt.sim.metrics import MetricParams, MetricsAccumulator, RunMetrics, Samples
from mmopt.sim.platform import base_step
from mmopt.sim.trace import COLUMNS, Trace

NOISE_BLOCK = 256


class HolonomicBase:
    """A holonomic base driven by velocity commands (the XR4000 translates freely).

    Args:
        position: Start position (2,) [m].
        lag: Time constant of a first-order lag from command to velocity [s]; 0 for none.
        accel_max: Acceleration limit [m/s^2]; 0 for none.

    Each step is :func:`base_step`.
    """

    def __init__(self, position: FloatArray, lag: float = 0.0, accel_max: float = 0.0) -> None:
        self.position = np.array(position, dtype=np.float64)
        self.velocity = np.zeros(2)
        self.lag = lag
        self.accel_max = accel_max

    def step(self, v_cmd: FloatArray, h: float) -> None:
        """Advance by ``h`` [s] under the command ``v_cmd`` (2,) [m/s]."""
        self.position, self.velocity = base_step(
            self.position, self.velocity, np.asarray(v_cmd), h, self.lag, self.accel_max
        )


class IdealArm:
    """One ideal Cartesian positioner (the scalar simulator's)."""

    def __init__(self) -> None:
        self._r_gb = np.zeros(3)

    def reset(self, r_gb: FloatArray) -> None:
        self._r_gb = np.array(r_gb, dtype=np.float64)

    def measure(self) -> FloatArray:
        return self._r_gb.copy()

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        self._r_gb = np.array(r_gb_target, dtype=np.float64)


class PumaArm:
    """The Puma 560 behind the simulator's :class:`~mmopt.sim.arm.Arm` interface.

    Args:
        puma: The arm's kinematics.
        servo: ``"exact"`` or ``"pd"`` (a 1 kHz PD loop, gains ``kp`` [1/s^2], ``kd`` [1/s]).
        kp, kd: PD gains; the defaults give a critically damped loop at 100 rad/s.
        q_nominal: Where the initial IK branch is chosen (nearest to it).
    """

    def __init__(
        self,
        puma: Puma560 | None = None,
        servo: str = "exact",
        kp: float = 1.0e4,
        kd: float = 200.0,
        q_nominal: FloatArray = Q_NOMINAL,
    ) -> None:
        self.puma = Puma560() if puma is None else puma
        from mmopt.robot.model import WholeBody

        self.body = WholeBody(self.puma)
        self._origin = np.array([0.0, 0.0, self.body.mount_height]) + self.puma.shoulder
        self.servo = servo
        self.kp, self.kd = kp, kd
        self.q_nominal = np.asarray(q_nominal, dtype=np.float64)
        self.q = self.q_nominal.copy()
        self.qd = np.zeros(6)
        self.q_target = self.q.copy()
        self.unreachable = 0
        self.speed_limited = False

    # ----------------------------------------------------------------------------------
    def _joint_targets(self, r_gb: FloatArray, q_ref: FloatArray) -> FloatArray | None:
        p = self.puma.shoulder + np.asarray(r_gb, dtype=np.float64)
        q123, ok = self.puma.ik_wrist_nearest(p[None], q_ref[None])
        return np.r_[q123[0], q_ref[3:]] if ok[0] else None

    def reset(self, r_gb: FloatArray) -> None:
        q = self._joint_targets(r_gb, self.q_nominal)
        if q is None:
            raise ValueError("a gripper start the Puma 560 can reach")
        self.q, self.q_target, self.qd = q, q.copy(), np.zeros(6)
        self.unreachable = 0

    def measure(self) -> FloatArray:
        """The wrist centre from the shoulder, by pinocchio's forward kinematics [m]."""
        T = self.body.fk(self.body.configuration(np.zeros(3), self.q))
        return T[:3, 3] - self._origin

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        target = self._joint_targets(r_gb_target, self.q)
        if target is None:
            self.unreachable += 1
        else:
            self.q_target = target
        if self.servo == "exact":
            self.q, self.qd, limited = servo_exact(self.q, self.q_target, self.puma.qd_max, dt)
        else:
            self.q, self.qd, limited = servo_pd(
                self.q, self.qd, self.q_target, self.puma.qd_max, dt, self.kp, self.kd
            )
        self.speed_limited = bool(limited)
        self.q = clamp(self.q, self.puma.q_min, self.puma.q_max)

    def diagnostics(self) -> dict[str, float]:
        """Per-tick columns for the trace: joints, singularity measures, limits hit."""
        s = self.puma.singularity(self.q)
        out = {f"q{i + 1}": float(v) for i, v in enumerate(self.q)}
        out.update(
            sing_shoulder=s.shoulder,
            sing_elbow=s.elbow,
            sing_wrist=s.wrist,
            ik_unreachable=float(self.unreachable),
            joint_speed_limited=float(self.speed_limited),
        )
        return out


def make_arm(problem):
    """The arm a problem asks for (``[robot] arm``): the Puma 560 or an ideal positioner."""
    if problem.robot.arm == "ideal":
        return IdealArm()
    return PumaArm(problem.robot.puma(), servo=problem.robot.servo)  # type: ignore[arg-type]


def simulate(problem, controller=None, arm=None, progress=False) -> Trace:
    """Run the closed loop of ``problem`` until the path ends or ``sim.t_max`` passes.

    Args:
        problem: The problem.
        controller: Defaults to the paper's :class:`~mmopt.control.ReactiveController`.
        arm: Defaults to the problem's (:func:`make_arm`). An arm or controller with a
            ``diagnostics()`` method adds its per-tick columns to the trace.
        progress: Show a progress bar (tqdm) of the path's progress, after 2 s.

    Returns:
        The trace; ``trace.info`` holds ``completed`` (the reference reached the path's
        end) and ``t_final`` (when it did, or the time limit).
    """
    if controller is None:
        controller = ReactiveController(problem)
    if arm is None:
        arm = make_arm(problem)
    g = Schedule.of(problem)
    hz, arm_every, base_every, odo_every = g.hz, g.arm_every, g.base_every, g.odometry_every
    h, dt_arm = 1.0 / hz, arm_every / hz
    path, sim = problem.path, problem.sim
    rng = np.random.default_rng(sim.seed)

    base = HolonomicBase(np.asarray(problem.base_start), sim.base_lag, sim.base_accel_max)
    s = problem.s_start
    arm.reset(path.position(s) - np.array([*base.position, 0.0]))
    n_steps = math.ceil(sim.t_max * hz)
    n_rows = n_steps // arm_every + 2
    rows = np.full((n_rows, len(COLUMNS)), np.nan)
    col = {name: i for i, name in enumerate(COLUMNS)}
    r_b_hat = base.position.copy()
    cmd = None
    completed, t_final, k = False, sim.t_max, 0
    reporters = [
        f
        for f in (getattr(arm, "diagnostics", None), getattr(controller, "diagnostics", None))
        if f
    ]
    extra: dict[str, list[float]] = {}

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=100, unit="% of path", desc=problem.name, leave=False, delay=2.0)
        shown = 0
    for n in range(n_steps + 1):
        t = n * h
        if n % odo_every == 0:
            r_b_hat = base.position + (
                rng.normal(0.0, sim.odometry_noise, 2) if sim.odometry_noise else 0.0
            )
        if n % base_every == 0:
            cmd = controller.base_command(s, r_b_hat, arm.measure())
        assert cmd is not None
        if n % arm_every == 0:
            r_gb = arm.measure()
            out = controller.arm_command(s, r_b_hat, r_gb, cmd.v_b, dt_arm)
            r_dg = path.position(s)
            b3 = np.array([*base.position, 0.0])
            bh3 = np.array([*r_b_hat, 0.0])
            row = rows[k]
            row[col["t"]], row[col["s"]], row[col["sdot"]], row[col["C"]] = (
                t,
                s,
                out.s_dot,
                out.coordination,
            )
            row[col["dg_x"] : col["dg_z"] + 1] = r_dg
            row[col["g_x"] : col["g_z"] + 1] = b3 + r_gb
            row[col["b_x"] : col["b_y"] + 1] = base.position
            row[col["bhat_x"] : col["bhat_y"] + 1] = r_b_hat
            row[col["vb_x"] : col["vb_y"] + 1] = cmd.v_b[:2]
            row[col["vba_x"] : col["vba_y"] + 1] = cmd.v_ba[:2]
            row[col["vbo_x"] : col["vbo_y"] + 1] = cmd.v_bo[:2]
            row[col["escape"]] = float(cmd.escape)
            row[col["bv_x"] : col["bv_y"] + 1] = base.velocity
            row[col["err"]] = np.linalg.norm(r_dg - b3 - r_gb)
            row[col["err_seen"]] = np.linalg.norm(r_dg - bh3 - r_gb)
            for report in reporters:
                for name, value in report().items():
                    extra.setdefault(name, []).append(value)
            k += 1
            if completed:
                break
            s = out.s_next
            arm.command(out.r_gb_target, dt_arm)
            if s >= path.s_end:
                completed, t_final = True, t + dt_arm
        base.step(cmd.v_b[:2], h)
        if bar is not None and n % hz == 0:
            done = int(100 * (s - problem.s_start) / (path.s_end - problem.s_start))
            bar.update(done - shown)
            shown = done
    if bar is not None:
        bar.close()
    rows = rows[:k]
    _, rows[:, col["clearance"]] = obstacle_behaviour(
        rows[:, col["b_x"] : col["b_y"] + 1], problem.obstacles, problem.field, problem.gains.v_max
    )
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    frame["escape"] = frame["escape"].astype(bool)
    for name, values in extra.items():
        frame[name] = values
    info = {
        "problem": problem.name,
        "controller": type(controller).__name__,
        "arm": type(arm).__name__,
        "rates_hz": {
            "arm": problem.rates.arm_hz,
            "base": problem.rates.base_hz,
            "odometry": problem.rates.odometry_hz,
        },
        "grid_hz": hz,
        "completed": completed,
        "t_final": t_final,
        "s_end": path.s_end,
    }
    return Trace(frame, info)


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


def simulate_batch(
    problems: Sequence[Problem],
    *,
    metrics: bool = True,
) -> list:
    """The batch simulator's loop as it was: each case's metrics (or None: the bare loop)."""
    cs = CaseStack.of(problems)
    p0 = problems[0]
    n_all = len(problems)
    g = Schedule.of(p0)
    hz, arm_every, base_every, odo_every = g.hz, g.arm_every, g.base_every, g.odometry_every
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
    finish(np.ones(len(x["idx"]), dtype=bool))

    return results
