"""One definition of the metrics: folding a trace in blocks of any size, one row at a time
as the batch simulator does or all at once as ``compute_metrics`` does, gives the same."""

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmopt import PointObstacle
from mmopt.problem import load_problem
from mmopt.sim import simulate
from mmopt.sim.metrics import (
    MetricParams,
    MetricsAccumulator,
    RunMetrics,
    Samples,
    compute_metrics,
    trace_samples,
)

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


@pytest.fixture(scope="module")
def stalled():
    """The infeasible path (a long stall at the table, the Puma's joints), its first 70 s,
    with a post beside the start: the base begins within its R_L (Theorem 2.1's samples)."""
    from dataclasses import replace

    p = load_problem(PROBLEMS / "infeasible_path.toml")
    post = PointObstacle(at=(p.base_start[0] - 0.1, p.base_start[1] - 0.2))
    p = replace(p, sim=replace(p.sim, t_max=70.0), obstacles=(*p.obstacles, post))
    trace = simulate(p)
    return p, trace, compute_metrics(trace, p)


def _cut(blk: Samples, a: int, b: int) -> Samples:
    return Samples(*(None if v is None else (v[a:b] if v.ndim == 1 else v[:, a:b]) for v in blk))


def _fold(problem, trace, sizes) -> dict:
    blk = trace_samples(trace)
    prm = MetricParams.of(problem)
    acc = MetricsAccumulator(1, arm=True)
    n, i = len(trace), 0
    sizes = itertools.cycle(sizes)
    while i < n:
        size = next(sizes)
        acc.update(_cut(blk, i, min(i + size, n)), prm)
        i += size
    return acc.result(0, prm, trace.info["completed"], trace.info["t_final"]).to_dict()


def _same(got: dict, whole: RunMetrics) -> None:
    for key, value in whole.to_dict().items():
        if key in ("median_tracking_error", "error_spectrum_peak_hz"):
            assert got[key] is None  # they need the whole signal
        elif isinstance(value, float):
            assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert got[key] == value, key


@settings(max_examples=40, deadline=None)
@given(cuts=st.lists(st.integers(1, 1500), min_size=1, max_size=20))
def test_folding_in_blocks_of_any_size_gives_the_whole_traces_metrics(stalled, cuts):
    problem, trace, whole = stalled
    assert whole.longest_stall > 10.0 and whole.thm21_samples > 0  # runs and minima to carry
    _same(_fold(problem, trace, cuts), whole)


def test_folding_one_row_at_a_time_as_the_batch_does_gives_the_same(stalled):
    problem, trace, whole = stalled
    _same(_fold(problem, trace, [1]), whole)


def test_the_flat_form_round_trips_through_json(stalled):
    _, _, m = stalled
    flat = json.loads(json.dumps(m.to_dict()))
    assert RunMetrics.from_dict(flat) == m
    assert flat["arm_min_singularity_elbow"] == m.arm.min_singularity_elbow
    assert not any(isinstance(v, dict) for v in flat.values())  # flat: one column a metric


def test_a_block_of_many_cases_must_be_one_row_each(stalled):
    problem, trace, _ = stalled
    blk = trace_samples(trace)
    two = Samples(*(None if v is None else (v if v.ndim == 1 else np.repeat(v, 2, 0)) for v in blk))
    with pytest.raises(ValueError, match="one row each"):
        MetricsAccumulator(2, arm=True).update(two, MetricParams.of(problem))
