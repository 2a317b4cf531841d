"""The sweeps' runs: N cases of one problem family (:mod:`mmopt.sim.cases`) through the
closed loop (:mod:`mmopt.sim.engine`) together, measured tick by tick.

The loop is the one ``mmopt run`` runs, at N; the metrics are the run metrics' own reducers
(:class:`~mmopt.sim.observers.MetricsObserver`), with no trace kept, so the two that need
the whole signal are None (:data:`~mmopt.sim.metrics.TRACE_ONLY_METRICS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from mmopt.control.reactive import ReactiveController
from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack, family_key
from mmopt.sim.engine import Observer, Start, make_arm, run
from mmopt.sim.loop import check_memory, run_info, trace_bytes
from mmopt.sim.metrics import TRACE_ONLY_METRICS, RunMetrics, metrics_table
from mmopt.sim.observers import MetricsObserver, TraceRecorder
from mmopt.sim.trace import Trace

__all__ = ["TRACE_ONLY_METRICS", "BatchResult", "family_key", "simulate_batch"]


@dataclass(frozen=True)
class BatchResult:
    """What :func:`simulate_batch` returns, one entry per case in the order given.

    Attributes:
        runs: Each case's metrics (None for a case that could not run, or without metrics).
        errors: Why a case could not run, or ``""``.
        traces: With ``record=True``, each case's trace (as ``mmopt run`` records it);
            else empty.
    """

    runs: tuple[RunMetrics | None, ...]
    errors: tuple[str, ...]
    traces: tuple[Trace, ...] = ()

    @property
    def metrics(self) -> pd.DataFrame:
        """The columnar form: one row per case, ``status`` (``"ok"`` or ``"error"``),
        ``error`` and the flat metrics (:meth:`RunMetrics.to_dict`)."""
        return metrics_table(self.runs, self.errors)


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
    cases = CaseStack.of(problems)
    observers: list[Observer] = []
    measured = MetricsObserver(len(problems)) if metrics else None
    recorder = TraceRecorder(problems) if record else None
    if measured is not None:
        observers.append(measured)
    if recorder is not None:
        check_memory(
            trace_bytes(problems[0], len(problems)), "record", True, "a batch whose traces"
        )
        observers.append(recorder)
    controller, arm = ReactiveController(cases.first), make_arm(cases.first)
    end = run(
        cases,
        Start.of(problems),
        controller=controller,
        arm=arm,
        observers=observers,
        progress=f"{len(problems)} cases" if progress else None,
    )
    errors = tuple(
        "" if ok else f"start: the arm cannot reach the gripper start {np.round(r, 4).tolist()}"
        for ok, r in zip(end.reachable, end.r_gb0, strict=True)
    )
    runs = tuple(measured.runs) if measured is not None else (None,) * len(problems)
    traces: tuple[Trace, ...] = ()
    if recorder is not None:
        info = [
            run_info(p, controller, arm, bool(c), float(t))
            for p, c, t in zip(problems, end.completed, end.t_final, strict=True)
        ]
        traces = tuple(recorder.traces(info))
    return BatchResult(runs, errors, traces)
