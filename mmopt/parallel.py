"""Independent jobs run in this process, in local processes or on a Dask cluster.

One executor serves the sweeps' chunks, the verifier's searches and ``mmopt reproduce``'s
problems. It yields each job's result as the job finishes, or the failure that kept it from
one: the job raised, a local worker was killed, a Dask worker or the cluster went away. The
caller decides what a failure means (a sweep tries the chunk again, the verifier raises it,
``mmopt reproduce`` records the problem as failed and goes on).

Local workers are spawned (a clean interpreter: no inherited locks or BLAS threads), ignore
Ctrl-C (the caller handles it and stops them), and end themselves when the process that
started them is gone, even if it was killed with -9.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Generator, Mapping, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from typing import Any

from mmopt.errors import ConfigError, MmoptError, one_line_warnings, warning_prefix
from mmopt.values import is_whole


@dataclass(frozen=True)
class Job:
    """``fn(*args, **kwargs)``: picklable (a module-level function and picklable arguments)
    to run in another process.

    Attributes:
        fn: The function.
        args: Its positional arguments.
        kwargs: Its keyword arguments.
    """

    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __call__(self) -> Any:
        return self.fn(*self.args, **self.kwargs)


@dataclass(frozen=True)
class Finished:
    """One job done: its result, or the failure that kept it from one.

    Attributes:
        index: The job's position in the list given to the executor.
        value: What the job returned (None when it failed).
        seconds: How long the job ran [s] (0 when it failed).
        failure: The exception, when the job raised or the executor could not run it.
    """

    index: int
    value: Any = None
    seconds: float = 0.0
    failure: BaseException | None = None

    def result(self) -> Any:
        """The job's value; its failure raised."""
        if self.failure is not None:
            raise self.failure
        return self.value


#: ``executor(jobs)`` yields one :class:`Finished` per job, in the order they finish.
Executor = Callable[[Sequence[Job]], Generator[Finished, None, None]]


def fit_cost(times: tuple[float, float], works: tuple[float, float]) -> tuple[float, float]:
    """The fixed cost ``a`` [s] and the cost per unit of work ``b`` [s] of two trials'
    ``times`` at ``works`` (both at least 0), the line ``a + b W`` through them (a fixed
    cost, a cost per unit: the sweeps' and the verifier's estimates). At the same work, ``a``
    is the first's time and ``b`` 0; where the larger trial is no slower, ``b`` is its time
    over its work and ``a`` 0: the time scaled, leaning high."""
    (t1, t2), (w1, w2) = times, works
    if w2 <= w1:
        return t1, 0.0
    b = (t2 - t1) / (w2 - w1)
    if b <= 0.0:
        return 0.0, t2 / w2
    return max(t1 - b * w1, 0.0), b


def _timed(job: Job) -> tuple[Any, float]:
    t0 = time.perf_counter()
    value = job()
    return value, time.perf_counter() - t0


def in_process(jobs: Sequence[Job]) -> Generator[Finished, None, None]:
    """The jobs one after another in this process."""
    for i, job in enumerate(jobs):
        try:
            value, seconds = _timed(job)
        except Exception as err:
            yield Finished(i, failure=err)
            continue
        yield Finished(i, value, seconds)


#: How often a local worker checks that the process that started it is still there [s].
WATCH_PARENT_EVERY = 0.5


def _watch_parent(parent: int) -> None:
    """End this worker when the process that started it is gone (killed, even with -9)."""
    while True:
        time.sleep(WATCH_PARENT_EVERY)
        if os.getppid() != parent:
            os._exit(1)


def _worker_init(parent: int, prefix: str | None = None) -> None:
    """Set up a local worker: the parent handles Ctrl-C, the worker dies with it, and it
    shows warnings as the parent does (``prefix``: one line each)."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    if prefix is not None:
        one_line_warnings(prefix)


#: The longest the parent waits for a local job without looking at its signals [s].
WAIT_SLICE = 0.2


def local_processes(workers: int) -> Executor:
    """The jobs in ``workers`` spawned local processes."""

    def run(jobs: Sequence[Job]) -> Generator[Finished, None, None]:
        import multiprocessing
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(os.getpid(), warning_prefix()),
        )
        finished = False
        try:
            futures = {pool.submit(_timed, job): i for i, job in enumerate(jobs)}
            pending = set(futures)
            while pending:
                # A bounded wait: a Ctrl-C the kernel hands to one of the pool's threads
                # cannot wake a main thread blocked for good, only one that looks again.
                done, pending = wait(pending, timeout=WAIT_SLICE, return_when=FIRST_COMPLETED)
                for fut in sorted(done, key=futures.__getitem__):
                    try:
                        value, seconds = fut.result()
                    except Exception as err:  # the job raised, or the pool broke (a worker died)
                        yield Finished(futures[fut], failure=err)
                        continue
                    yield Finished(futures[fut], value, seconds)
            finished = True
        finally:
            if not finished:  # interrupted (Ctrl-C) or abandoned: stop the workers now
                # ProcessPoolExecutor has no public way to end busy workers before 3.14.
                for proc in list(getattr(pool, "_processes", {}).values()):
                    proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)

    return run


#: Dask address schemes :func:`check_scheduler` accepts.
DASK_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")
#: How long to wait for a Dask scheduler to answer [s].
DASK_CONNECT_TIMEOUT = 10.0


def check_scheduler(address: str, name: str = "--scheduler") -> str:
    """``address`` if it has the form of a Dask scheduler's address, else ConfigError."""
    match = re.fullmatch(r"([a-z]+)://([^\s/:]+|\[[0-9a-fA-F:]+\])(:\d{1,5})?", address)
    if match is None or match.group(1) not in DASK_SCHEMES:
        raise ConfigError(
            name,
            address,
            "a Dask scheduler's address, SCHEME://HOST:PORT with SCHEME one of "
            + ", ".join(DASK_SCHEMES)
            + " (e.g. tcp://127.0.0.1:8786)",
        )
    return address


def dask_cluster(address: str) -> Executor:
    """The jobs on the Dask cluster whose scheduler is at ``address`` (the ``dask`` extra)."""
    check_scheduler(address)
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise MmoptError(
            "the Dask backend needs dask.distributed: pip install 'mmopt[dask]'"
        ) from None

    def run(jobs: Sequence[Job]) -> Generator[Finished, None, None]:
        try:
            client = Client(address, timeout=DASK_CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as err:
            raise MmoptError(
                f"--scheduler {address}: no Dask scheduler answered within "
                f"{DASK_CONNECT_TIMEOUT:g} s ({type(err).__name__}: {err})"
            ) from None
        with client:
            futures = {client.submit(_timed, job, pure=False): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                try:
                    value, seconds = fut.result()
                except Exception as err:  # the job raised, a worker died, the cluster went away
                    yield Finished(futures[fut], failure=err)
                    continue
                yield Finished(futures[fut], value, seconds)

    return run


def check_workers(workers: int | None, name: str = "workers") -> int | None:
    """``workers`` (an int, Python's or numpy's) if None or a whole number >= 1, else
    ConfigError."""
    if workers is None:
        return None
    if not is_whole(workers) or workers < 1:
        raise ConfigError(name, workers, "a whole number >= 1")
    return int(workers)


def executor(workers: int | None = None, scheduler: str | None = None, jobs: int = 0) -> Executor:
    """The executor for ``jobs`` jobs: the Dask cluster at ``scheduler`` if given, else
    ``workers`` local processes (default: the machine's cores; never more than the jobs),
    or this process when that comes to one."""
    if scheduler is not None:
        return dask_cluster(scheduler)
    n = check_workers(workers) or os.cpu_count() or 1
    n = min(n, max(1, jobs))
    return in_process if n == 1 else local_processes(n)


def run_all(
    jobs: Sequence[Job],
    workers: int | None = None,
    scheduler: str | None = None,
    done: Callable[[Finished], None] | None = None,
) -> list[Any]:
    """Every job's value, in the jobs' order; ``done(finished)`` is called as each job ends
    (a progress bar). The first failure is raised, after the jobs still running are stopped."""
    out: list[Any] = [None] * len(jobs)
    with closing(executor(workers, scheduler, len(jobs))(jobs)) as each:
        for finished in each:
            out[finished.index] = finished.result()
            if done is not None:
                done(finished)
    return out
