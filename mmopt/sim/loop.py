"""The multi-rate closed loop (Section 5): arm, base and odometry loops at their own rates.

Time advances on a grid of step ``h = 1 / lcm(arm_hz, base_hz, odometry_hz)`` so that
every loop's ticks fall on grid points (the paper's 65, 2 and 5 Hz give h = 1/130 s). At a
grid point the loops run in the order: odometry sample, base command, arm tick; then the
base moves for h under the command in force. The trace records one row per arm tick, as
the paper's data was collected at the rate of control (65 Hz).
"""

from __future__ import annotations

import math
import os

import numpy as np

from mmopt.control.base import Controller
from mmopt.errors import ConfigError
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem
from mmopt.sim.arm import Arm, IdealArm
from mmopt.sim.platform import HolonomicBase
from mmopt.sim.trace import COLUMNS, Trace

#: The finest time grid the loop accepts [Hz].
MAX_GRID_HZ = 100_000


def grid(problem: Problem) -> tuple[int, int, int, int]:
    """The grid rate [Hz] and each loop's period in grid steps: (hz, arm, base, odometry).

    Raises:
        ConfigError: if a rate is not a whole number of hertz or the grid would be finer
            than :data:`MAX_GRID_HZ`.
    """
    rates = problem.rates
    values = {"arm_hz": rates.arm_hz, "base_hz": rates.base_hz, "odometry_hz": rates.odometry_hz}
    for name, v in values.items():
        if v != round(v):
            raise ConfigError(f"rates.{name}", v, "a whole number of hertz")
    ints = [round(v) for v in values.values()]
    hz = math.lcm(*ints)
    if hz > MAX_GRID_HZ:
        raise ConfigError(
            "rates", values, f"rates whose least common multiple is <= {MAX_GRID_HZ} Hz"
        )
    return hz, hz // ints[0], hz // ints[1], hz // ints[2]


def available_memory() -> int | None:
    """The memory this machine has free [bytes], where the system says (POSIX)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(need: int, field: str, value: object, what: str) -> None:
    """ConfigError naming ``field`` if ``need`` bytes exceed the free memory; ``what`` is what
    was expected instead ("a duration whose trace")."""
    free = available_memory()
    if free is not None and need > free:
        raise ConfigError(
            field,
            value,
            f"{what} fits in memory (it needs {need / 2**30:.1f} GiB, "
            f"{free / 2**30:.1f} GiB are free)",
        )


def make_arm(problem: Problem) -> Arm:
    """The arm a problem asks for (``[robot] arm``): the Puma 560 or an ideal positioner."""
    if problem.robot.arm == "ideal":
        return IdealArm()
    from mmopt.robot.arm import PumaArm

    return PumaArm(problem.robot.puma(), servo=problem.robot.servo)  # type: ignore[arg-type]


def simulate(
    problem: Problem,
    controller: Controller | None = None,
    arm: Arm | None = None,
    progress: bool = False,
) -> Trace:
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
        from mmopt.control.reactive import ReactiveController

        controller = ReactiveController(problem)
    if arm is None:
        arm = make_arm(problem)
    hz, arm_every, base_every, odo_every = grid(problem)
    h, dt_arm = 1.0 / hz, arm_every / hz
    path, sim = problem.path, problem.sim
    rng = np.random.default_rng(sim.seed)

    base = HolonomicBase(np.asarray(problem.base_start), sim.base_lag, sim.base_accel_max)
    s = problem.s_start
    arm.reset(path.position(s) - np.array([*base.position, 0.0]))
    n_steps = math.ceil(sim.t_max * hz)
    n_rows = n_steps // arm_every + 2
    need = n_rows * (len(COLUMNS) + 12) * 8  # the rows and the arm's and controller's columns
    check_memory(need, "sim.t_max", sim.t_max, "a duration whose trace")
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
    import pandas as pd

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
