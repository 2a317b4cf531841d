"""The closed loop reproduces, on every problem in problems/, the traces and metrics
recorded before the engine was reorganised (tests/data/engine_reference/, recorded at
commit 52187f9 by ``python tests/test_engine_reference.py --record``; the robots' problems,
ur5_holonomic, panda_holonomic and tiago_differential, when they were added): positions
to 1e-9 m, every metric to 1e-9 (but eq. (15)'s margin where it was the t = 0 sample's 0:
it is now taken over t > 0). ``--record`` writes the problems that have no reference yet
and leaves the others as they are.
"""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mmopt.problem import load_problem
from mmopt.sim import simulate
from mmopt.sim.metrics import compute_metrics

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = Path(__file__).resolve().parent / "data" / "engine_reference"
PROBLEMS = sorted((ROOT / "problems").glob("*.toml"))
#: The recorded columns: the state the loop evolves, and the base command.
COLUMNS = ["t", "s", "sdot", "b_x", "b_y", "g_x", "g_y", "g_z", "vb_x", "vb_y"]
TOL = 1e-9


def _flat(metrics: dict) -> dict:
    """The recorded metrics.json nested the arm's singularity measures."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            out |= {f"{k}_{kk}": vv for kk, vv in v.items()}
        else:
            out[k] = v
    return out


def _run(file: Path) -> tuple[pd.DataFrame, dict]:
    problem = load_problem(file)
    trace = simulate(problem)
    return trace.frame, compute_metrics(trace, problem).to_dict()


@pytest.mark.parametrize("file", PROBLEMS, ids=lambda f: f.stem)
def test_the_loop_reproduces_the_recorded_trace_and_metrics(file):
    frame, metrics = _run(file)
    ref = pd.read_parquet(REFERENCE / f"{file.stem}.parquet")
    assert len(frame) == len(ref)
    worst = np.abs(frame[COLUMNS].to_numpy() - ref[COLUMNS].to_numpy()).max()
    assert worst <= TOL, f"{file.stem}: the trace departs by {worst:.3g}"
    recorded = _flat(json.loads((REFERENCE / f"{file.stem}.metrics.json").read_text()))
    assert set(recorded) <= set(metrics)
    assert all(metrics[k] is None for k in set(metrics) - set(recorded))  # new, not computed
    for k, v in recorded.items():
        got = metrics[k]
        if k == "bound15_margin" and v == 0.0:
            # recorded over t >= 0, where the sample at t = 0 gives exactly 0 whatever
            # holds; the margin is now taken over t > 0: a run that kept the bound there
            # (the recorded 0 was its least) has a positive margin
            assert got > 0.0, k
        elif isinstance(v, float) and got is not None and math.isfinite(v):
            assert got == pytest.approx(v, rel=TOL, abs=TOL), k
        else:
            assert got == v, k


def record() -> None:
    """Write the reference of every problem that has none (run once, when it is added)."""
    REFERENCE.mkdir(parents=True, exist_ok=True)
    for file in PROBLEMS:
        if (REFERENCE / f"{file.stem}.parquet").exists():
            continue
        frame, metrics = _run(file)
        frame[COLUMNS].to_parquet(REFERENCE / f"{file.stem}.parquet", compression="zstd")
        text = json.dumps(metrics, indent=1, sort_keys=True) + "\n"
        (REFERENCE / f"{file.stem}.metrics.json").write_text(text, encoding="utf-8")
        print(f"recorded {file.stem}: {len(frame)} rows")


if __name__ == "__main__" and sys.argv[1:] == ["--record"]:
    record()
