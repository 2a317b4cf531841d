"""A sweep survives what happens to real batch jobs: a worker killed, the sweep's own process
killed or interrupted, two runs into one folder, damaged files, a scheduler that is not one.

Each fault is followed by a rerun that must complete every case once, with the same table
as an uninterrupted run, and leave no process behind.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from mmopt.cli import main
from mmopt.errors import SweepLocked
from mmopt.sweep import read_results, run_sweep
from mmopt.sweep.store import LOCK, MANIFEST, locked

#: The tests share heavy module fixtures: one xdist worker runs them all.
pytestmark = pytest.mark.xdist_group("sweep_faults")
ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "problems" / "paper_experiment.toml"

#: Eight cases of about 1-2 s each (the first 1.6 m of the paper's path), one per chunk.
BODY = """
[run]
chunk_size = 1
[[axes]]
field = "path.x1"
values = [1.6]
[[axes]]
field = "gains.v_max"
range = { start = 0.15, stop = 0.3, num = 4 }
[[axes]]
field = "gains.v0"
values = [0.05, 0.08]
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    f = tmp_path_factory.mktemp("faults") / "faults.toml"
    f.write_text(f'name = "faults"\nbase = "{PAPER.as_posix()}"\n' + BODY, encoding="utf-8")
    return f


@pytest.fixture(scope="module")
def whole(sweep_file, tmp_path_factory) -> pd.DataFrame:
    """The uninterrupted table."""
    out = tmp_path_factory.mktemp("whole") / "out"
    return run_sweep(sweep_file, out, workers=1, progress=False, summary=False)


def _start(sweep_file: Path, out: Path, workers: int = 2) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "mmopt.cli", "sweep", str(sweep_file), "--out", str(out)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [*cmd, "--workers", str(workers), "--quiet"],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's job is
        preexec_fn=_default_sigint,  # and Ctrl-C's default, whatever the suite inherited
    )


def _default_sigint() -> None:
    """SIGINT back to its default in the sweep's process: a suite started in the background
    (``nohup ... &`` from a script) hands its children SIGINT ignored, and a Python program
    started so keeps ignoring it, as a terminal's background job should."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _workers(proc: subprocess.Popen) -> list[psutil.Process]:
    """The sweep's worker processes (not multiprocessing's resource tracker)."""
    try:
        children = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for c in children:
        try:
            if any("spawn_main" in part for part in c.cmdline()):
                out.append(c)
        except psutil.NoSuchProcess:
            continue
    return out


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)


def _signal_masks(pid: int) -> dict[str, str]:
    """The process's blocked, ignored and caught signal masks (Linux ``/proc``; SIGINT is
    bit 1 from 0), or {} where ``/proc`` has none."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return {}
    keys = ("SigBlk", "SigIgn", "SigCgt")
    return {k: v.strip() for line in lines for k, _, v in [line.partition(":")] if k in keys}


def _chunks(out: Path) -> int:
    return len(list((out / "cases").glob("cases-*.parquet")))


def _midway(proc: subprocess.Popen, out: Path) -> list[psutil.Process]:
    """Wait until the sweep has two workers and has finished a chunk; return the workers."""
    _wait_for(lambda: len(_workers(proc)) == 2 and _chunks(out) >= 1, 120, "the first chunk")
    workers = _workers(proc)
    assert _chunks(out) < 8, "the fault should land halfway"
    return workers


def _gone(processes: list[psutil.Process], timeout: float = 10.0) -> None:
    _, alive = psutil.wait_procs(processes, timeout=timeout)
    assert not alive, f"processes left behind: {[p.pid for p in alive]}"


def _rerun_is_whole(sweep_file: Path, out: Path, whole: pd.DataFrame) -> None:
    again = run_sweep(sweep_file, out, workers=2, progress=False, summary=False)
    assert sorted(again["case"]) == list(range(8))  # every case, once
    assert (again["status"] == "ok").all()
    pd.testing.assert_frame_equal(again, whole)
    assert len(read_results(out)) == 8


@pytest.mark.slow
def test_a_killed_worker_is_the_executors_failure_not_the_cases(sweep_file, whole, tmp_path):
    out = tmp_path / "out"
    proc = _start(sweep_file, out)
    workers = _midway(proc, out)
    workers[0].send_signal(signal.SIGKILL)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err  # the chunks the dead pool lost were run again
    frame = read_results(out)
    assert len(frame) == 8 and (frame["status"] == "ok").all(), frame["error"].unique()
    _gone(workers)
    _rerun_is_whole(sweep_file, out, whole)


@pytest.mark.slow
def test_the_sweep_killed_leaves_no_worker_and_resumes(sweep_file, whole, tmp_path):
    out = tmp_path / "out"
    proc = _start(sweep_file, out)
    workers = _midway(proc, out)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    _gone(workers)  # each ends itself within WATCH_PARENT_EVERY of its parent's death
    assert _chunks(out) < 8
    _rerun_is_whole(sweep_file, out, whole)


@pytest.mark.slow
def test_ctrl_c_stops_the_workers_at_once_and_the_rerun_resumes(tmp_path):
    """Two chunks of four paper runs on a path twice the paper's length, by the scalar
    simulator (10 s a chunk or more: four of the paper's own length took under 5 s of CPU on
    an idle machine, too little to be inside them after the workers' imports): Ctrl-C a few
    seconds into them must end the sweep well before either could finish."""
    f = tmp_path / "long.toml"
    f.write_text(
        f'name = "long"\nbase = "{PAPER.as_posix()}"\n'
        + BODY.replace("chunk_size = 1", 'chunk_size = 4\nengine = "scalar"').replace(
            "[1.6]", "[6.0]"
        ),
        encoding="utf-8",
    )
    out = tmp_path / "out"
    proc = _start(f, out)
    _wait_for(lambda: len(_workers(proc)) == 2, 60, "two workers")
    workers = _workers(proc)

    def busy() -> bool:  # both well inside their first chunk (imports take about 2 s of CPU)
        return all(sum(w.cpu_times()[:2]) > 5.0 for w in workers)

    _wait_for(busy, 60, "both workers inside a chunk")
    assert _chunks(out) == 0
    masks = _signal_masks(proc.pid)  # how the parent stood to SIGINT as it was sent
    t0 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the terminal signals the process group
    _, err = proc.communicate(timeout=60)
    elapsed = time.monotonic() - t0
    assert elapsed < 4.0, (  # stopped, not left to finish its chunks
        f"stopped {elapsed:.1f} s after Ctrl-C: exit {proc.returncode}, "
        f"{_chunks(out)} chunks written, stderr {err.strip()!r}, the parent's signal "
        f"masks as it was sent {masks}"
    )
    assert proc.returncode == 130
    assert err.strip().splitlines() == ["mmopt sweep: interrupted"]
    _gone(workers, timeout=2.0)
    assert _chunks(out) == 0
    # nothing was written, so the rerun is the whole sweep (that a rerun gives the
    # uninterrupted table is the other faults' check, on the quicker sweep)
    again = run_sweep(f, out, workers=2, progress=False, summary=False)
    assert sorted(again["case"]) == list(range(8)) and (again["status"] == "ok").all()
    assert again["t_final"].notna().all()


@pytest.mark.slow
def test_two_sweeps_into_one_folder_one_is_refused(sweep_file, whole, tmp_path, capsys):
    out = tmp_path / "out"
    proc = _start(sweep_file, out, workers=1)
    _wait_for(lambda: (out / LOCK).exists() and (out / LOCK).read_text().strip(), 60, "the lock")
    with pytest.raises(SweepLocked, match=str(proc.pid)):
        run_sweep(sweep_file, out, workers=1, progress=False)
    assert main(["sweep", str(sweep_file), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is running a sweep into this directory" in err[0]
    proc.communicate(timeout=180)
    assert proc.returncode == 0
    pd.testing.assert_frame_equal(read_results(out), whole)
    with locked(out):  # the finished run let go of it
        pass


@pytest.mark.slow
def test_a_truncated_chunk_is_moved_aside_and_run_again(sweep_file, whole, tmp_path):
    out = tmp_path / "out"
    run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    chunk = sorted((out / "cases").glob("cases-*.parquet"))[3]
    chunk.write_bytes(chunk.read_bytes()[:100])
    with pytest.warns(UserWarning, match="could not be read"):
        again = run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    pd.testing.assert_frame_equal(again, whole)
    assert (out / (chunk.name + ".damaged")).exists()  # kept, not deleted


@pytest.mark.slow
def test_a_corrupt_manifest_is_rewritten_when_the_chunks_show_whose_they_are(
    sweep_file, whole, tmp_path, capsys
):
    out = tmp_path / "out"
    run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    (out / MANIFEST).write_text('{"name": "fau', encoding="utf-8")
    with pytest.warns(UserWarning, match="rewritten"):
        again = run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    pd.testing.assert_frame_equal(again, whole)
    assert json.loads((out / MANIFEST).read_text())["name"] == "faults"
    # a chunk whose digest is another sweep's: whose the folder is cannot be told, refused
    stranger = sweep_file.with_name("stranger.toml")
    stranger.write_text(sweep_file.read_text().replace("[1.6]", "[0.4]"), encoding="utf-8")
    (out / MANIFEST).write_text("not json", encoding="utf-8")
    with pytest.raises(ValueError, match="chunk files do not all carry"):
        run_sweep(stranger, out, workers=1, progress=False)
    assert main(["sweep", str(stranger), "--out", str(out), "--quiet"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_bogus_scheduler_or_out_is_refused_before_anything_runs(sweep_file, tmp_path, capsys):
    t0 = time.monotonic()
    for bogus in ("nonsense", "http://127.0.0.1:8786", "tcp://"):
        assert main(["sweep", str(sweep_file), "--scheduler", bogus, "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--scheduler" in err[0] and "tcp://" in err[0]
        rep = ["reproduce", "--out", str(tmp_path / "r"), "--scheduler", bogus, "--quiet"]
        assert main(rep) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--scheduler" in err[0] and "tcp://" in err[0]
        assert not (tmp_path / "r").exists()
    assert time.monotonic() - t0 < 5.0
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert main(["sweep", str(sweep_file), "--out", str(a_file), "--quiet"]) == 2
    assert "a directory" in capsys.readouterr().err


@pytest.mark.slow
def test_a_scheduler_that_does_not_answer_is_one_line(sweep_file, tmp_path, capsys):
    pytest.importorskip("distributed")
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["sweep", str(sweep_file), "--out", str(tmp_path / "o"), "--quiet"]
    assert main([*args, "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no Dask scheduler answered" in err[0]


@pytest.mark.slow
def test_rows_an_earlier_mmopt_wrote_for_a_broken_pool_are_run_again(sweep_file, whole, tmp_path):
    """An executor's failure recorded as a case's error row (as mmopt once did) is no
    result: the rerun runs those cases again, and a case's result wins over such a row."""
    from mmopt.sweep import load_sweep
    from mmopt.sweep.store import done_cases, write_chunk

    out = tmp_path / "out"
    run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    sweep = load_sweep(sweep_file)
    lost = "BrokenProcessPool: A process in the process pool was terminated abruptly"
    for cases in ([2], [5, 6]):  # [5, 6]: a second row for case 6 beside its result
        poisoned = whole[whole["case"].isin(cases)].copy()
        poisoned["status"], poisoned["error"] = "error", lost
        write_chunk(out, sweep, cases, poisoned, 0.0)
    assert done_cases(out) == set(range(8)) - {2}  # 5 and 6 have their results too
    _rerun_is_whole(sweep_file, out, whole)


@pytest.mark.slow
def test_a_workers_warnings_are_one_line_each_as_the_commands_are(tmp_path):
    """The escape sweep starts on an obstacle's R_L circle, so each case warns; its
    workers show those warnings as the command does, one line each."""
    sweep = ROOT / "sweeps" / "escape_tolerance.toml"
    cmd = [sys.executable, "-m", "mmopt.cli", "sweep", str(sweep), "--workers", "2"]
    cmd += ["--out", str(tmp_path / "out"), "--quiet"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines and all(x.startswith("mmopt sweep: warning: ") for x in lines), lines[:4]


@pytest.mark.slow
def test_foreign_stale_and_duplicate_chunks_are_moved_aside_and_their_cases_run_again(
    sweep_file, whole, tmp_path
):
    """A chunk is results only if its digest and its case numbers are this sweep's: a
    foreign chunk, a stale one of an older layout over a good one's name and a second copy
    of a case are each moved aside (never over a file), their cases run again, and the
    folder read as Parquet holds each case once."""
    import shutil

    from mmopt.sweep import load_sweep
    from mmopt.sweep.store import write_chunk

    out = tmp_path / "out"
    run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    sweep = load_sweep(sweep_file)
    stranger_file = sweep_file.with_name("other.toml")
    stranger_file.write_text(sweep_file.read_text().replace("[1.6]", "[0.4]"), encoding="utf-8")
    stranger = load_sweep(stranger_file)
    cases = out / "cases"

    def bogus(case: int, value: float) -> pd.DataFrame:
        frame = whole[whole["case"] == case].copy()
        frame["t_final"] = value
        return frame

    (cases / "cases-000003-000003.parquet").unlink()
    write_chunk(out, stranger, [3], bogus(3, -1.0), 0.0)  # another sweep's digest
    scratch = tmp_path / "scratch"
    write_chunk(scratch, sweep, [4], bogus(4, -2.0), 0.0)  # an older layout's, beside
    shutil.copy(scratch / "cases" / "cases-000004-000004.parquet", out)
    write_chunk(scratch, sweep, [5], bogus(5, -3.0), 0.0)  # a second copy of case 5
    shutil.copy(
        scratch / "cases" / "cases-000005-000005.parquet", cases / "cases-000005-000005-b.parquet"
    )
    write_chunk(
        scratch, sweep, [7, 99], pd.concat([bogus(7, -4.0), bogus(7, -4.0).assign(case=99)]), 0.0
    )
    shutil.copy(
        scratch / "cases" / "cases-000007-000099.parquet", cases
    )  # case 99: not this sweep's
    # between runs, the reader counts only what a run keeps
    assert (read_results(out)["t_final"] > 0).all() and 3 not in set(read_results(out)["case"])
    with pytest.warns(UserWarning) as caught:
        again = run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    pd.testing.assert_frame_equal(again, whole)
    on_disk = pd.read_parquet(cases).sort_values("case").reset_index(drop=True)
    assert sorted(on_disk["case"]) == list(range(8))  # each case once, in the folder too
    pd.testing.assert_frame_equal(on_disk[whole.columns], whole, check_dtype=False)
    for aside in (
        "cases-000003-000003.parquet.foreign",
        "cases-000004-000004.parquet.stale",
        "cases-000005-000005-b.parquet.duplicate",
        "cases-000007-000099.parquet.foreign",
    ):
        assert (out / aside).exists(), aside  # kept, not deleted
    lines = [str(w.message) for w in caught]
    assert all("\n" not in x and "run again" in x for x in lines) and len(lines) == 4, lines
    # a move never replaces a file: the same faults again get numbered names
    write_chunk(out, stranger, [3], bogus(3, -1.0), 0.0)
    (cases / "cases-000003-000003.parquet").unlink()
    write_chunk(out, stranger, [3], bogus(3, -1.0), 0.0)
    with pytest.warns(UserWarning, match="digest"):
        again = run_sweep(sweep_file, out, workers=1, progress=False, summary=False)
    pd.testing.assert_frame_equal(again, whole)
    assert (out / "cases-000003-000003.parquet.foreign.1").exists()
