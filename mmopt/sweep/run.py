"""Running a sweep: chunks of cases on local processes or a Dask cluster, resumable results.

The cases are cut into chunks of ``chunk_size`` consecutive case numbers. Each chunk runs
where the executor puts it (:func:`run_chunk`: the closed loop at N per problem family, or
one run per case with a trace) and comes back as a table, which the calling process
writes as one Parquet file, ``cases-<first>-<last>.parquet``, atomically (written aside,
then renamed). Run again, a sweep reads which cases its directory already holds and does
only the others, so an interrupted sweep, run again, gives the same table as an
uninterrupted one, with nothing done twice and nothing lost. A case that fails (its
parameters make the problem invalid, its arm cannot reach the start, the simulator
raises) is a row with ``status = "error"`` and the message, and the sweep goes on.

An executor's failure is not a case's: a local worker killed, a Dask worker lost, a
cluster gone. It records nothing; the chunk is tried again with a new pool, and what still
fails is left for the next run (:class:`~mmopt.errors.SweepIncomplete`). The executors are
:mod:`mmopt.parallel`'s: local workers leave Ctrl-C to the sweep's process, which stops
them, and end themselves when that process is gone (killed with -9 included). The
directory itself, its lock, manifest and chunk files, is :mod:`mmopt.sweep.store`.
"""

from __future__ import annotations

import math
import os
import time
from collections import defaultdict
from collections.abc import Iterable
from contextlib import closing
from pathlib import Path
from typing import Any

import pandas as pd

from mmopt.control.factory import make_controller
from mmopt.errors import ConfigError, MmoptError, SweepIncomplete
from mmopt.parallel import Job, check_scheduler, check_workers, executor, fit_cost
from mmopt.sim import simulate
from mmopt.sim.batch import family_key, simulate_batch
from mmopt.sim.metrics import compute_metrics
from mmopt.sweep.spec import Sweep, load_sweep
from mmopt.sweep.store import done_cases, locked, prepare, read_results, write_chunk
from mmopt.sweep.summary import write_summary

#: A sweep's default folder (``runs/``, which git ignores; ``mmopt reproduce`` writes the
#: canonical ``results/sweeps/``).
RESULTS = Path("runs") / "sweeps"


def _error_text(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def _scalar_case(problem: Any, controller: str) -> dict[str, Any]:
    trace = simulate(problem, make_controller(problem, controller))
    return {"status": "ok", "error": ""} | compute_metrics(trace, problem).to_dict()


def _batch_group(problems: list[Any]) -> list[dict[str, Any]]:
    """One family through the closed loop at N; if it raises, each case alone."""
    try:
        return simulate_batch(problems).metrics.to_dict("records")
    except Exception:
        rows = []
        for p in problems:
            try:
                rows += simulate_batch([p]).metrics.to_dict("records")
            except Exception as err:
                rows.append({"status": "error", "error": _error_text(err)})
        return rows


def run_chunk(sweep: Sweep, cases: list[int]) -> pd.DataFrame:
    """Run the given cases of ``sweep``: one row per case, its parameters and metrics.

    Never raises for a case: a failure is a row with ``status = "error"`` and the message.
    """
    rows: dict[int, dict[str, Any]] = {i: {"case": i, **sweep.columns(i)} for i in cases}
    families: dict[Any, list[tuple[int, Any]]] = defaultdict(list)
    for i in cases:
        try:
            problem = sweep.problem(i)
        except Exception as err:
            rows[i] |= {"status": "error", "error": _error_text(err)}
            continue
        if sweep.engine == "scalar":
            try:
                rows[i] |= _scalar_case(problem, sweep.controller)
            except Exception as err:
                rows[i] |= {"status": "error", "error": _error_text(err)}
        else:
            families[family_key(problem)].append((i, problem))
    for members in families.values():
        results = _batch_group([p for _, p in members])
        for (i, _), result in zip(members, results, strict=True):
            rows[i] |= result
    return pd.DataFrame([rows[i] for i in cases])


# ------------------------------------------------------------------------------ chunks
Task = list[int]


def _chunks(cases: Iterable[int], size: int) -> list[Task]:
    """Runs of consecutive missing cases, cut at ``size``."""
    tasks: list[Task] = []
    for i in sorted(cases):
        if tasks and len(tasks[-1]) < size and tasks[-1][-1] == i - 1:
            tasks[-1].append(i)
        else:
            tasks.append([i])
    return tasks


#: How often a chunk the executor failed on is tried again in one run (a new pool each time).
RETRIES = 2
#: A sweep with more cases left than this has its cost estimated before it starts.
ESTIMATE_FROM = 1000
#: Work estimated above this [s] starts only when asked to (``confirm``, ``--yes``).
CONFIRM_ABOVE = 3600.0
#: The estimate's trials: batches of these many cases, over this many simulated seconds.
TRIAL_SIZES, TRIAL_SECONDS = (8, 64), 4.0


def _trial(sweep: Sweep, cases: list[int]) -> tuple[int, float, float] | None:
    """How many of ``cases`` ran together, their wall time per simulated second, and their
    mean ``t_max``; None if none could run."""

    trial, durations = [], []
    for i in cases:
        try:
            p = sweep.problem(i)
        except Exception:
            continue
        durations.append(p.sim.t_max)
        trial.append(p.with_fields({"sim.t_max": min(p.sim.t_max, TRIAL_SECONDS)}))
    if not trial:
        return None
    t0 = time.perf_counter()
    try:
        if sweep.engine == "batch":
            simulate_batch(trial)
        else:
            for p in trial:
                _scalar_case(p, sweep.controller)
    except Exception:
        return None
    simulated = max(p.sim.t_max for p in trial)
    return len(trial), (time.perf_counter() - t0) / simulated, sum(durations) / len(durations)


def estimate_seconds(sweep: Sweep, cases: list[int], workers: int) -> float | None:
    """The wall time ``cases`` of ``sweep`` will take on ``workers`` [s], or None if the
    trials cannot tell. Two trials (:data:`TRIAL_SIZES` cases, :data:`TRIAL_SECONDS`
    simulated) fit the time of a batch per simulated second as ``a + b N`` (a per-step
    overhead, a per-case cost), which is then taken for the sweep's chunks over each case's
    ``t_max`` (a case that finishes early costs less: the estimate leans high)."""
    chunk = sweep.chunk_size if sweep.engine == "batch" else 1  # scalar: one case at a time
    sizes = sorted({min(n, chunk, len(cases)) for n in TRIAL_SIZES})
    tried = [_trial(sweep, cases[:n]) for n in sizes]
    runs = [r for r in tried if r is not None]
    if len(runs) < len(tried):
        return None
    (n1, t1, t_max), (n2, t2, _) = runs[0], runs[-1]
    a, b = fit_cost((t1, t2), (n1, n2))
    per_chunk = (a + b * min(chunk, len(cases))) * t_max
    return per_chunk * math.ceil(len(cases) / chunk) / max(1, workers)


def _refuse_if_long(sweep: Sweep, cases: list[int], workers: int) -> None:
    """Refuse more than :data:`ESTIMATE_FROM` cases estimated above :data:`CONFIRM_ABOVE`."""
    if len(cases) <= ESTIMATE_FROM:
        return
    seconds = estimate_seconds(sweep, cases, workers)
    if seconds is not None and seconds > CONFIRM_ABOVE:
        raise MmoptError(
            f"sweep {sweep.name!r}: {len(cases)} cases estimated at about {seconds / 3600:.1f} h "
            f"on {workers} worker(s) (from a trial of its first cases); run it with --yes to "
            "start it, or with fewer cases"
        )


def _run_chunks(
    sweep: Sweep,
    out: Path,
    tasks: list[Task],
    workers: int | None,
    scheduler: str | None,
    progress: bool,
) -> None:
    """Run the chunks ``tasks`` and write each into ``out`` as it ends; a chunk the
    executor failed on is tried again, up to :data:`RETRIES` times (:func:`run_sweep`).

    Raises:
        SweepIncomplete: some chunks failed every time.
    """
    run = executor(workers, scheduler, len(tasks))
    left = sum(map(len, tasks))
    bar = None
    if progress and tasks:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(sweep), initial=len(sweep) - left, unit="case", desc=sweep.name)
    failure: BaseException | None = None
    try:
        for _ in range(1 + RETRIES):
            failed: list[Task] = []
            # A chunk's cases never raise (run_chunk records them): a failure here is
            # the executor's (a worker killed, a cluster gone), and the chunk is retried.
            jobs = [Job(run_chunk, (sweep, task)) for task in tasks]
            with closing(run(jobs)) as each:
                for done in each:
                    task = tasks[done.index]
                    if done.failure is not None:
                        failed.append(task)
                        failure = done.failure
                        continue
                    write_chunk(out, sweep, task, done.value, done.seconds)
                    if bar is not None:
                        bar.update(len(task))
            tasks = failed
            if not tasks:
                break
    finally:
        if bar is not None:
            bar.close()
    if tasks:
        assert failure is not None
        raise SweepIncomplete(
            out, sum(map(len, tasks)), len(sweep), 1 + RETRIES, _error_text(failure)
        )


def run_sweep(
    sweep: Sweep | str | Path,
    out: str | Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    summary: bool = True,
    confirm: bool = False,
) -> pd.DataFrame:
    """Run the cases of ``sweep`` its directory does not hold yet; return every case.

    A case's own failure (its parameters make the problem invalid, the simulator raises) is
    recorded as a row with ``status = "error"`` and is not retried. An executor's failure (a
    worker killed, a cluster gone) records nothing: the chunk is tried again, up to
    :data:`RETRIES` times with a new pool, and if it still fails the sweep raises
    :class:`SweepIncomplete` and a rerun does what is missing. One run at a time writes to a
    directory (:func:`mmopt.sweep.store.locked`).

    Args:
        sweep: A :class:`~mmopt.sweep.Sweep` or a sweep file.
        out: The results directory; default ``runs/sweeps/<name>/``.
        workers: Local processes (default: the machine's cores; 1 runs in this process).
        scheduler: A Dask scheduler's address (``tcp://host:8786``) to run the chunks on
            instead; needs the ``dask`` extra.
        progress: Show a progress bar of cases (tqdm).
        summary: Write ``summary.md`` and its figures when every case is done.
        confirm: Start even if more than :data:`ESTIMATE_FROM` cases are left and their
            estimated work (:func:`estimate_seconds`) is above :data:`CONFIRM_ABOVE`.

    Returns:
        One row per case (:func:`read_results`).

    Raises:
        SweepLocked: another run is writing to ``out``.
        SweepIncomplete: the executor failed on some chunks every time they were tried.
        MmoptError: the work left is estimated above an hour and ``confirm`` is not set.
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    out = Path(out) if out is not None else RESULTS / sweep.name
    check_workers(workers)
    if scheduler is not None:
        check_scheduler(scheduler)
    if out.exists() and not out.is_dir():
        raise ConfigError("out", str(out), "a directory (it is a file)")
    if not confirm:  # before the folder is made: a refused sweep leaves nothing behind
        done = done_cases(out) if out.is_dir() else set()
        left = sorted(set(range(len(sweep))) - done)
        _refuse_if_long(sweep, left, workers or os.cpu_count() or 1)
    with locked(out):
        missing = set(range(len(sweep))) - prepare(sweep, out)
        _run_chunks(sweep, out, _chunks(missing, sweep.chunk_size), workers, scheduler, progress)
        frame = read_results(out)
        if summary and len(frame) == len(sweep):
            write_summary(sweep, frame, out)
    return frame
