"""One run with its trace: the closed loop (:mod:`mmopt.sim.engine`) at N = 1.

The trace records one row per arm tick, as the paper's data was collected at the rate of
control (65 Hz): the columns of :data:`mmopt.sim.trace.COLUMNS`, then the arm's and the
controller's per-tick columns (the Puma 560's joints and singularity measures, the QP's
solver counts).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mmopt.control.base import Controller
from mmopt.control.reactive import ReactiveController
from mmopt.errors import ConfigError
from mmopt.problem import Problem
from mmopt.sim.arm import Arm
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Schedule, Start, make_arm, run
from mmopt.sim.metrics import RunMetrics
from mmopt.sim.observers import MetricsObserver, TraceRecorder, TraceWriter
from mmopt.sim.trace import COLUMNS, Trace


def available_memory() -> int | None:
    """The memory this machine has free [bytes], where the system says (POSIX)."""
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


#: What :func:`check_memory` says can be done instead, unless told otherwise.
STREAM_HINT = "mmopt run --stream writes a trace to disk as the run goes"


def check_memory(need: int, field: str, value: object, what: str, hint: str = STREAM_HINT) -> None:
    """ConfigError naming ``field`` if ``need`` bytes exceed the free memory; ``what`` is what
    was expected instead ("a duration whose trace"), ``hint`` what can be done instead."""
    free = available_memory()
    if free is not None and need > free:
        raise ConfigError(
            field,
            value,
            f"{what} fits in memory (it needs {need / 2**30:.1f} GiB, "
            f"{free / 2**30:.1f} GiB are free; {hint})",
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
    return recorder.traces([_info(problem, controller, arm, end)])[0]


def _info(problem: Problem, controller: Controller, arm: Arm, end: Any) -> dict[str, Any]:
    """A one-case run's description (``Trace.info``); ConfigError if its gripper start was
    out of the arm's reach."""
    if not end.reachable[0]:
        raise ConfigError(
            "start", np.round(end.r_gb0[0], 4).tolist(), "a gripper start the arm can reach"
        )
    return run_info(problem, controller, arm, bool(end.completed[0]), float(end.t_final[0]))


def run_info(
    problem: Problem, controller: Controller, arm: Arm, completed: bool, t_final: float
) -> dict[str, Any]:
    """A run's description, ``Trace.info``: the problem, the controller's and the arm's
    classes, the base, the rates and the loop's grid [Hz], whether the reference reached
    the path's end and when [s], the path's end."""
    rates = problem.rates
    return {
        "problem": problem.name,
        "controller": type(controller).__name__,
        "arm": type(arm).__name__,
        "base": problem.robot.base,
        "rates_hz": {"arm": rates.arm_hz, "base": rates.base_hz, "odometry": rates.odometry_hz},
        "grid_hz": Schedule.of(problem).hz,
        "completed": completed,
        "t_final": t_final,
        "s_end": problem.path.s_end,
    }


class StreamedRun(NamedTuple):
    """A run whose trace went to disk as it ran (:func:`simulate_to_file`).

    Attributes:
        path: The trace's Parquet file. rows: Its rows (arm ticks).
        info: The run's description, as ``Trace.info``.
        metrics: The run's metrics, folded tick by tick; the two that need the whole
            signal (the median error, the spectrum's peak) are None.
    """

    path: Path
    rows: int
    info: dict[str, Any]
    metrics: RunMetrics


def simulate_to_file(
    problem: Problem,
    path: str | Path,
    controller: Controller | None = None,
    arm: Arm | None = None,
    progress: bool = False,
    rows: int = 1 << 16,
) -> StreamedRun:
    """:func:`simulate`, the trace written to ``path`` as the run goes instead of kept:
    memory stays bounded whatever ``sim.t_max`` (``rows`` trace rows at a time, a row group
    of the file each), and the disk must hold the trace.

    Raises:
        ConfigError: if the arm cannot reach the gripper's start, or the trace would not
            fit on the disk of ``path``.
    """
    controller = ReactiveController(problem) if controller is None else controller
    arm = make_arm(problem) if arm is None else arm
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    need, free = trace_bytes(problem) // 4, shutil.disk_usage(path.parent).free
    if need > free:  # Parquet of float64 columns: about a quarter of the in-memory bound
        raise ConfigError(
            "sim.t_max",
            problem.sim.t_max,
            f"a duration whose trace fits on the disk (it needs about {need / 2**30:.1f} GiB, "
            f"{free / 2**30:.1f} GiB are free in {path.parent})",
        )
    writer = TraceWriter(problem, path, rows)
    measured = MetricsObserver(1)
    end = run(
        CaseStack.of([problem]),
        Start.of([problem]),
        controller=controller,
        arm=arm,
        observers=[writer, measured],
        progress=problem.name if progress else None,
    )
    info = _info(problem, controller, arm, end)
    writer.close(info)
    metrics = measured.runs[0]
    assert metrics is not None
    return StreamedRun(path, writer.written, info, metrics)
