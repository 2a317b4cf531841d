"""What watches the closed loop (:mod:`mmopt.sim.engine`): the metrics and the trace.

:class:`MetricsObserver` folds every arm tick of the N cases into the run metrics' one set
of reducers (:class:`~mmopt.sim.metrics.MetricsAccumulator`, one row a block) and keeps
each case's :class:`~mmopt.sim.metrics.RunMetrics` and margins when it finishes; no trace
is kept, so the two metrics that need the whole signal are None
(:data:`~mmopt.sim.metrics.TRACE_ONLY_METRICS`). :class:`TraceRecorder` keeps every arm
tick of every case as a :class:`~mmopt.sim.trace.Trace`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.geometry import spherical_distance
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem
from mmopt.sim.engine import Finish, Tick
from mmopt.sim.metrics import Margins, MetricParams, MetricsAccumulator, RunMetrics, Samples
from mmopt.sim.trace import COLUMNS, Trace

#: The arm's per-tick columns the metrics read, in the order of ``Samples.sing``.
SINGULARITY_COLUMNS = ("sing_shoulder", "sing_elbow", "sing_wrist")


def tick_samples(tick: Tick, diagnostics: bool = True) -> Samples:
    """An arm tick of the active cases as a block of one row each (M, 1); without the
    arm's and the controller's columns unless ``diagnostics`` (the margins read none)."""
    d = tick.diagnostics if diagnostics else {}
    extra: dict[str, Any] = {}
    if "sing_elbow" in d:
        extra = {
            "sing": np.stack([d[c] for c in SINGULARITY_COLUMNS], axis=-1),
            "unreachable": d["ik_unreachable"],
            "limited": d["joint_speed_limited"] > 0.0,
        }
    if "qp_failures" in d:
        extra["solver_failures"] = d["qp_failures"]
        extra["solver_calls"] = d.get("qp_solves")
    return Samples.one_row(
        tick.t,
        s=tick.s,
        s_dot=tick.arm.s_dot,
        dg_x=tick.r_dg[:, 0],
        r_gb=tick.r_gb,
        b=tick.b,
        bv=tick.bv,
        err=tick.err,
        escape=tick.base.escape,
        **extra,
    )


class MetricsObserver:
    """The run metrics of N cases, folded tick by tick (module docstring).

    Args:
        n: The cases. margins_only: Fold only the margins (a search's rollouts): ``runs``
            then stays None.

    Attributes:
        runs: Each case's metrics once it has finished (None before, or if it never ran).
        margins: Each case's margins of the searched properties when it finished, as
            :class:`~mmopt.sim.metrics.Margins` arrays (N,) (inf for a case never run).
    """

    def __init__(self, n: int, margins_only: bool = False) -> None:
        self._n, self._margins_only = n, margins_only
        self._acc: MetricsAccumulator | None = None
        self._params_of: tuple[Any, MetricParams] | None = None  # (cases, their parameters)
        self.runs: list[RunMetrics | None] = [None] * n
        self.margins = {k: np.full(n, np.inf) for k in Margins._fields}

    def tick(self, tick: Tick) -> None:
        blk = tick_samples(tick, diagnostics=not self._margins_only)
        if self._acc is None:  # the first tick says what the arm and controller report
            self._acc = MetricsAccumulator(
                len(tick.idx),
                arm=blk.sing is not None,
                solver=blk.solver_failures is not None,
                margins_only=self._margins_only,
            )
        self._acc.update(blk, self._params(tick.cases))

    def _params(self, cases: Any) -> MetricParams:
        """The metrics' parameters of the active cases, made again only when they change
        (the loop's stack of cases is replaced, never changed, when cases leave)."""
        if self._params_of is None or self._params_of[0] is not cases:
            self._params_of = (cases, MetricParams.of(cases))
        return self._params_of[1]

    def finish(self, finish: Finish) -> None:
        acc = self._acc
        if acc is None:
            return
        prm = MetricParams.of(finish.cases)
        if not self._margins_only:
            local = np.flatnonzero(finish.done)
            for j, i, completed, t_final in zip(
                local, finish.idx, finish.completed, finish.t_final, strict=True
            ):
                self.runs[int(i)] = acc.result(int(j), prm, bool(completed), float(t_final))
        for name, value in acc.margins(prm)._asdict().items():
            self.margins[name][finish.idx] = value[finish.done]
        acc.take(~finish.done)


def trace_rows(tick: Tick, extra: Sequence[str]) -> np.ndarray:
    """An arm tick of the active cases as trace rows (M, columns): :data:`COLUMNS` then the
    diagnostics ``extra``; the clearance left NaN (filled from the bases afterwards)."""
    a, c = tick.arm, tick.base
    block = np.empty((len(tick.idx), len(COLUMNS) + len(extra)))
    block[:, 0] = tick.t
    block[:, 1] = tick.s
    block[:, 2] = a.s_dot
    block[:, 3] = a.coordination
    block[:, 4:7] = tick.r_dg
    block[:, 7:9] = tick.b + tick.r_gb[:, :2]
    block[:, 9] = tick.r_gb[:, 2]
    block[:, 10:12] = tick.b
    block[:, 12:14] = tick.b_hat
    block[:, 14:16] = c.v_b[:, :2]
    block[:, 16:18] = c.v_ba[:, :2]
    block[:, 18:20] = c.v_bo[:, :2]
    block[:, 20] = c.escape
    block[:, 21:23] = tick.bv
    block[:, 23] = tick.err
    seen = tick.r_dg - tick.r_gb
    seen[:, :2] -= tick.b_hat
    block[:, 24] = spherical_distance(seen)
    block[:, 25] = np.nan  # clearance: from the bases, once the rows are assembled
    block[:, 26] = 0.0 if tick.theta is None else tick.theta
    for k, name in enumerate(extra, start=len(COLUMNS)):
        block[:, k] = tick.diagnostics[name]
    return block


def _clearance(rows: np.ndarray, names: list[str], problem: Problem) -> None:
    """Fill the clearance column of trace ``rows`` from their bases."""
    _, rows[:, names.index("clearance")] = obstacle_behaviour(
        rows[:, names.index("b_x") : names.index("b_y") + 1],
        problem.obstacles,
        problem.field,
        problem.gains.v_max,
    )


class TraceRecorder:
    """Every arm tick of N cases, as one :class:`~mmopt.sim.trace.Trace` per case.

    Args:
        problems: The cases' problems (their obstacles give the ``clearance`` column).
    """

    def __init__(self, problems: Sequence[Problem]) -> None:
        self.problems = list(problems)
        self._blocks: list[tuple[np.ndarray, np.ndarray]] = []
        self._extra: list[str] | None = None

    def tick(self, tick: Tick) -> None:
        if self._extra is None:
            self._extra = list(tick.diagnostics)
        block = trace_rows(tick, self._extra)
        self._blocks.append((tick.idx, block))

    def finish(self, finish: Finish) -> None:
        pass

    def traces(self, info: Sequence[dict[str, Any]]) -> list[Trace]:
        """The cases' traces, ``info[i]`` each's description."""
        import pandas as pd

        names = list(COLUMNS) + (self._extra or [])
        width = len(names)
        if self._blocks:
            idx = np.concatenate([i for i, _ in self._blocks])
            rows = np.concatenate([r for _, r in self._blocks])
        else:
            idx, rows = np.zeros(0, dtype=int), np.zeros((0, width))
        order = np.argsort(idx, kind="stable")
        idx, rows = idx[order], rows[order]
        bounds = np.searchsorted(idx, np.arange(len(self.problems) + 1))
        out = []
        for i, problem in enumerate(self.problems):
            block = rows[bounds[i] : bounds[i + 1]].copy()
            _clearance(block, names, problem)
            frame = pd.DataFrame(block, columns=names)
            frame["escape"] = frame["escape"].astype(bool)
            out.append(Trace(frame, dict(info[i])))
        return out


class TraceWriter:
    """Every arm tick of one case written to a Parquet file as the run goes, ``rows`` at a
    time (one row group each): a trace longer than memory holds, in the file
    :meth:`Trace.from_parquet <mmopt.sim.trace.Trace.from_parquet>` reads.

    Args:
        problem: The case's problem. path: The file. rows: Rows per row group.
    """

    def __init__(self, problem: Problem, path: Path, rows: int = 1 << 16) -> None:
        self.problem, self.path, self.rows = problem, Path(path), rows
        self._extra: list[str] | None = None
        self._buffer: list[np.ndarray] = []
        self._buffered = 0
        self._writer: Any = None
        self.written = 0

    def tick(self, tick: Tick) -> None:
        if self._extra is None:
            self._extra = list(tick.diagnostics)
        self._buffer.append(trace_rows(tick, self._extra))
        self._buffered += len(tick.idx)
        if self._buffered >= self.rows:
            self._flush()

    def finish(self, finish: Finish) -> None:
        pass

    def _flush(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self._buffer:
            return
        names = list(COLUMNS) + (self._extra or [])
        rows = np.concatenate(self._buffer)
        _clearance(rows, names, self.problem)
        arrays = [
            pa.array(rows[:, k].astype(bool) if n == "escape" else rows[:, k])
            for k, n in enumerate(names)
        ]
        table = pa.Table.from_arrays(arrays, names=names)
        if self._writer is None:
            self._writer = pq.ParquetWriter(self.path, table.schema)
        self._writer.write_table(table)
        self.written += len(rows)
        self._buffer, self._buffered = [], 0

    def close(self, info: dict[str, Any]) -> None:
        """Write what is left and ``info`` (the trace's description), and close the file."""
        import json

        self._flush()
        if self._writer is not None:
            self._writer.add_key_value_metadata({"mmopt": json.dumps(info)})
            self._writer.close()
            self._writer = None
