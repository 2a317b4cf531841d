"""One run with its trace: the closed loop (:mod:`mmopt.sim.engine`) at N = 1.

The trace records one row per arm tick, as the paper's data was collected at the rate of
control (65 Hz): the columns of :data:`mmopt.sim.trace.COLUMNS`, then the arm's and the
controller's per-tick columns (the Puma 560's joints and singularity measures, the QP's
solver counts).
"""

from __future__ import annotations

import os

import numpy as np

from mmopt.control.base import Controller
from mmopt.control.reactive import ReactiveController
from mmopt.errors import ConfigError
from mmopt.problem import Problem
from mmopt.sim.arm import Arm
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Schedule, Start, make_arm, run
from mmopt.sim.observers import TraceRecorder
from mmopt.sim.trace import COLUMNS, Trace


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


def trace_bytes(problem: Problem, n: int = 1) -> int:
    """What recording ``n`` traces of ``problem``'s length takes, at most [bytes]: the
    rows, the arm's and controller's columns, and the copies made assembling them."""
    ticks = Schedule.of(problem).arm_ticks(problem.sim.t_max)
    return 2 * n * ticks * (len(COLUMNS) + 12) * 8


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
        arm: Defaults to the problem's (:func:`~mmopt.sim.engine.make_arm`).
        progress: Show a progress bar (tqdm) of simulated time, after 2 s.

    Returns:
        The trace; ``trace.info`` holds ``completed`` (the reference reached the path's
        end) and ``t_final`` (when it did, or the time limit).

    Raises:
        ConfigError: if the arm cannot reach the gripper's start, or the trace would not
            fit in memory.
    """
    controller = ReactiveController(problem) if controller is None else controller
    arm = make_arm(problem) if arm is None else arm
    check_memory(trace_bytes(problem), "sim.t_max", problem.sim.t_max, "a duration whose trace")
    recorder = TraceRecorder([problem])
    end = run(
        CaseStack.of([problem]),
        Start.of([problem]),
        controller=controller,
        arm=arm,
        observers=[recorder],
        progress=problem.name if progress else None,
    )
    if not end.reachable[0]:
        raise ConfigError(
            "start", np.round(end.r_gb0[0], 4).tolist(), "a gripper start the arm can reach"
        )
    rates = problem.rates
    info = {
        "problem": problem.name,
        "controller": type(controller).__name__,
        "arm": type(arm).__name__,
        "rates_hz": {"arm": rates.arm_hz, "base": rates.base_hz, "odometry": rates.odometry_hz},
        "grid_hz": Schedule.of(problem).hz,
        "completed": bool(end.completed[0]),
        "t_final": float(end.t_final[0]),
        "s_end": problem.path.s_end,
    }
    return recorder.traces([info])[0]
