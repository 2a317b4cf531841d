"""verify and reproduce on a Dask cluster (a LocalCluster of two worker processes) with
a worker killed while the jobs run: the killed worker's jobs run again on another, and
the reports are those of a local run (every figure but the wall-clock ones)."""

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from mmopt.problem import load_problem
from mmopt.verify import verify

distributed = pytest.importorskip("distributed")
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("cluster")]
ROOT = Path(__file__).resolve().parent.parent

#: The report's wall-clock figures (and what is made of them), which differ run to run.
CLOCK = {"seconds", "search_seconds", "seconds_per_seed", "seconds_to_first", "workers"}
CLOCK |= {"mean_seconds_to_first", "median_seconds_to_first", "ratios", "at_seconds"}


def _without_clock(x):
    if isinstance(x, dict):
        return {k: _without_clock(v) for k, v in x.items() if k not in CLOCK}
    if isinstance(x, list):
        return [_without_clock(v) for v in x]
    return x


class _Killer:
    """Kills one of the cluster's worker processes (SIGKILL, as the OOM killer would) once
    ``after`` seconds have passed, while jobs run; the nanny starts another."""

    def __init__(self, client, after: float) -> None:
        self.client, self.killed = client, []
        self.timer = threading.Timer(after, self._kill)

    def _kill(self) -> None:
        pids = self.client.run(os.getpid)  # worker address -> its process
        busy = [w for w, tasks in self.client.processing().items() if tasks and w in pids]
        victim = (busy or sorted(pids))[0]
        os.kill(pids[victim], signal.SIGKILL)
        self.killed.append((victim, bool(busy)))

    def __enter__(self):
        self.timer.start()
        return self

    def __exit__(self, *exc) -> None:
        self.timer.cancel()


@pytest.fixture(scope="module")
def cluster():
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
        distributed.Client(c) as client,
    ):
        yield c, client


SMALL = dict(
    seeds=2,
    budget=300,
    trap_budget=60,
    bound_budget=60,
    qp_budget=2,
    mpc_budget=1,
    qp_sweep_cells=4,
    shooting_budget=20,
    region_samples=50,
)


def test_verify_on_a_cluster_with_a_worker_killed_writes_the_local_report(cluster, tmp_path):
    c, client = cluster
    problem = load_problem(ROOT / "problems" / "fault_no_escape.toml")
    verify(problem, tmp_path / "local", workers=1, **SMALL)
    t0 = time.perf_counter()
    with _Killer(client, after=4.0) as killer:
        verify(problem, tmp_path / "dask", scheduler=c.scheduler_address, **SMALL)
    assert killer.killed and killer.killed[0][1], "no worker was killed while it held a job"
    assert time.perf_counter() - t0 > 4.0
    local, dask = (
        json.loads((tmp_path / w / "verification.json").read_text()) for w in ("local", "dask")
    )
    assert _without_clock(dask) == _without_clock(local)


def test_reproduces_jobs_on_a_cluster_with_a_worker_killed_give_the_local_lines(cluster, tmp_path):
    """reproduce's jobs (here its sweeps, the smallest) on the cluster, a worker killed:
    every sweep's line as a local run gives it, each sweep's table complete."""
    from mmopt.reproduce import _each_job

    c, client = cluster
    base = tmp_path / "base.toml"
    paper = (ROOT / "problems" / "paper_experiment.toml").read_text(encoding="utf-8")
    base.write_text(paper.replace("t_max = 250.0", "t_max = 20.0"), encoding="utf-8")
    files = []
    for k in range(4):
        f = tmp_path / f"sweep{k}.toml"
        f.write_text(
            f'name = "sweep{k}"\nbase = "{base.as_posix()}"\n[[axes]]\nfield = "gains.v_max"\n'
            f'values = [0.15, 0.2, 0.25]\n[[axes]]\nfield = "gains.gamma"\n'
            f"values = [0.03, 0.05, {0.06 + 0.005 * k}]\n",
            encoding="utf-8",
        )
        files.append(f)
    _, local, _ = _each_job([], files, tmp_path / "local", 1000.0, False, 1)
    with _Killer(client, after=2.0) as killer:
        _, dask, _ = _each_job([], files, tmp_path / "dask", 1000.0, False, 2, c.scheduler_address)
    assert killer.killed and killer.killed[0][1], "no worker was killed while it held a job"
    assert dask == local
