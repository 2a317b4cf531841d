"""Sweep files, their expansion, failed cases, resumption after a kill, and the executors."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from mmopt.cli import main
from mmopt.errors import ProblemFileError
from mmopt.problem import parse_problem
from mmopt.sweep import load_sweep, read_results, run_sweep

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "problems" / "paper_experiment.toml"

#: A short version of the paper's problem (the first 0.4 m of its path), for quick cases.
SHORT = """
[[axes]]
field = "path.x1"
values = [0.4]
"""


def _write(tmp_path: Path, body: str, name: str = "s") -> Path:
    f = tmp_path / f"{name}.toml"
    f.write_text(f'name = "{name}"\nbase = "{PAPER.as_posix()}"\n' + body, encoding="utf-8")
    return f


def _frame(out: Path) -> pd.DataFrame:
    return read_results(out)


# ----------------------------------------------------------------------------- the file
def test_axes_expand_as_a_cartesian_product_first_axis_slowest(tmp_path):
    f = _write(
        tmp_path,
        """
[[axes]]
field = "gains.gamma"
values = [0.03, 0.05]
[[axes]]
field = "gains.v_max"
range = { start = 0.1, stop = 0.3, num = 3 }
[[axes]]
field = "obstacles[0].at"
random = { low = [0.8, -0.4], high = [1.2, 0.0], n = 2, seed = 7 }
""",
    )
    sweep = load_sweep(f)
    assert len(sweep) == 12 and sweep.shape == (2, 3, 2)
    assert sweep.axes[1].values == (0.1, 0.2, 0.3)
    p = sweep.parameters(5)  # (0, 2, 1)
    assert p["gains.gamma"] == 0.03 and p["gains.v_max"] == 0.3
    assert p["obstacles[0].at"] == sweep.axes[2].values[1]
    assert load_sweep(f).axes[2].values == sweep.axes[2].values  # the seed fixes the draws
    problem = sweep.problem(5)
    assert problem.gains.v_max == 0.3 and problem.obstacles[0].at == tuple(p["obstacles[0].at"])
    # a sweep case is its base problem with the case's fields set, as anywhere else
    base = parse_problem(sweep.base, sweep.base_source)
    same = base.with_fields({**p, "name": problem.name})
    assert replace(problem, source=None) == replace(same, source=None)
    cols = sweep.columns(5)
    assert set(cols) == {"gains.gamma", "gains.v_max", "obstacles[0].at.x", "obstacles[0].at.y"}


@pytest.mark.parametrize(
    "body, field, expected",
    [
        ("color = 1\n", "color", "one of name"),
        ('[[axes]]\nfield = "gains.v_max"\n', "axes[0]", "exactly one of values"),
        ('[[axes]]\nfield = "gains.v_max"\nvalues = []\n', "axes[0].values", "non-empty"),
        (
            '[[axes]]\nfield = "gains.v_max"\nrange = { start = 0.1, stop = 0.2, num = 0 }\n',
            "axes[0].range.num",
            "from 1 to 1000000",
        ),
        (
            '[[axes]]\nfield = "gains.v_max"\nrandom = { low = 0.1, high = 0.2, n = 3 }\n',
            "axes[0].random.seed",
            "required",
        ),
        ('[[axes]]\nfield = "gains.gama"\nvalues = [0.1]\n', "axes[0].field", "a field of"),
        ('[[axes]]\nfield = "obstacles[3].at"\nvalues = [[1, 1]]\n', "axes[0].field", "index"),
        ('[run]\nengine = "gpu"\n', "run.engine", "batch"),
        ('[run]\ncontroller = "qp"\n', "run.engine", "scalar"),
        ("[run]\nchunk_size = 0\n", "run.chunk_size", ">= 1"),
    ],
)
def test_bad_sweep_files_name_file_field_value_and_expectation(tmp_path, body, field, expected):
    f = _write(tmp_path, body)
    with pytest.raises(ProblemFileError) as info:
        load_sweep(f)
    assert info.value.field == field
    assert expected in info.value.expected
    assert str(f) in str(info.value)


def test_bad_sweep_file_on_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    f = _write(tmp_path, '[[axes]]\nfield = "gains.gama"\nvalues = [0.1]\n')
    assert main(["sweep", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "axes[0].field" in err[0]


# --------------------------------------------------------------------------- running
def test_a_sweeps_cases_read_with_one_read_parquet_and_an_old_layout_moves_in(tmp_path):
    f = _write(
        tmp_path,
        SHORT
        + """
[run]
chunk_size = 1
[[axes]]
field = "bands.r_la"
values = [0.45, 0.6]        # the second case fails: its chunk holds an error row
""",
    )
    out = tmp_path / "out"
    frame = run_sweep(f, out, workers=1, progress=False)
    cases = pd.read_parquet(out / "cases").sort_values("case").reset_index(drop=True)
    assert list(cases["case"]) == [0, 1] and list(cases["status"]) == ["ok", "error"]
    assert cases["t_final"].iloc[0] == frame["t_final"].iloc[0]
    # a folder an earlier mmopt wrote (chunks beside the manifest) is read, then moved in
    for chunk in (out / "cases").iterdir():
        os.replace(chunk, out / chunk.name)
    (out / "cases").rmdir()
    assert list(read_results(out)["case"]) == [0, 1]
    again = run_sweep(f, out, workers=1, progress=False)
    assert list(again["case"]) == [0, 1]
    assert sorted(p.name for p in (out / "cases").iterdir()) == sorted(
        f"cases-{k:06d}-{k:06d}.parquet" for k in (0, 1)
    )
    assert not list(out.glob("cases-*.parquet"))


def test_a_failing_case_is_recorded_and_the_sweep_goes_on(tmp_path):
    f = _write(
        tmp_path,
        SHORT
        + """
[[axes]]
field = "bands.r_la"
values = [0.45, 0.6]        # 0.6 > r_lg = 0.56: that case's problem is invalid
[[axes]]
field = "start.base"
values = [[0.0, -0.57], [-3.0, -3.0]]   # the second: the arm cannot reach the gripper
""",
    )
    frame = run_sweep(f, tmp_path / "out", workers=1, progress=False)
    assert len(frame) == 4
    status = dict(zip(frame["case"], frame["status"], strict=True))
    assert status == {0: "ok", 1: "error", 2: "error", 3: "error"}
    assert "bands.r_lg" in frame.loc[2, "error"]
    assert "cannot reach" in frame.loc[1, "error"]
    assert frame.loc[0, "completed"]
    assert (tmp_path / "out" / "summary.md").exists()


def _resumable(tmp_path: Path) -> Path:
    return _write(
        tmp_path,
        SHORT
        + """
[run]
chunk_size = 1
[[axes]]
field = "gains.v_max"
range = { start = 0.15, stop = 0.3, num = 4 }
[[axes]]
field = "gains.v0"
values = [0.05, 0.08]
""",
        name="resumable",
    )


@pytest.mark.slow
def test_interrupted_sweep_run_again_gives_the_same_table_doing_only_what_is_missing(tmp_path):
    f = _resumable(tmp_path)
    whole = run_sweep(f, tmp_path / "whole", workers=1, progress=False)
    out = tmp_path / "killed"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "mmopt.cli", "sweep", str(f), "--out", str(out)]
    proc = subprocess.Popen([*cmd, "--workers", "1", "--quiet"], env=env, cwd=ROOT)
    deadline = time.monotonic() + 240
    while len(list((out / "cases").glob("cases-*.parquet"))) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("cases-*.parquet")}
    assert 3 <= len(before) < 8, "the kill should land halfway"
    again = run_sweep(f, out, workers=1, progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("cases-*.parquet")}
    assert {k: after[k] for k in before} == before  # nothing redone
    assert len(after) == 8  # nothing lost
    pd.testing.assert_frame_equal(again, whole)


def test_a_directory_of_another_sweep_is_refused(tmp_path):
    f = _resumable(tmp_path)
    out = tmp_path / "out"
    run_sweep(f, out, workers=1, progress=False, summary=False)
    g = _write(tmp_path, SHORT, name="resumable")  # same name, other axes
    with pytest.raises(ValueError, match="digest"):
        run_sweep(g, out, workers=1, progress=False)


@pytest.mark.slow
def test_local_processes_and_a_dask_cluster_give_the_same_table(tmp_path):
    import distributed

    f = _resumable(tmp_path)
    one = run_sweep(f, tmp_path / "one", workers=1, progress=False, summary=False)
    two = run_sweep(f, tmp_path / "two", workers=2, progress=False, summary=False)
    pd.testing.assert_frame_equal(two, one)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dask = run_sweep(f, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    pd.testing.assert_frame_equal(dask, one)
    assert len(list((tmp_path / "dask" / "cases").glob("cases-*.parquet"))) == 8


def test_a_sweep_of_a_million_cases_is_estimated_and_needs_yes(tmp_path, capsys):
    axes = "".join(
        f'[[axes]]\nfield = "{f}"\nrange = {{ start = {a}, stop = {b}, num = 100 }}\n'
        for f, a, b in (
            ("gains.gamma", 0.03, 0.08),
            ("gains.v_max", 0.15, 0.3),
            ("gains.v0", 0.03, 0.06),
        )
    )
    f = _write(tmp_path, axes, name="huge")
    out = tmp_path / "out"
    t0 = time.monotonic()
    assert main(["sweep", str(f), "--out", str(out), "--quiet", "--workers", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1000000 cases estimated at about" in err[0] and "--yes" in err[0]
    assert time.monotonic() - t0 < 60.0  # a trial, not the sweep
    assert not out.exists()  # refused before anything was written


def test_reproduce_runs_each_sweep_afresh_even_when_its_base_problem_changed(tmp_path):
    from mmopt.reproduce import _sweep_files, reproduce_sweep

    def sweep_lines(sweeps, results):
        return [reproduce_sweep(f, results) for f in _sweep_files(sweeps)]

    base = tmp_path / "base.toml"
    text = PAPER.read_text(encoding="utf-8").replace("t_max = 250.0", "t_max = 2.0")
    base.write_text(text, encoding="utf-8")
    sweeps = tmp_path / "sweeps"
    sweeps.mkdir()
    (sweeps / "tiny.toml").write_text(
        f'name = "tiny"\nbase = "{base.as_posix()}"\n'
        '[[axes]]\nfield = "gains.v_max"\nvalues = [0.15, 0.2]\n',
        encoding="utf-8",
    )
    results = tmp_path / "results"
    first = sweep_lines(sweeps, results)
    assert "2 cases, 2 ran" in first[0]
    base.write_text(text.replace("t_max = 2.0", "t_max = 3.0"), encoding="utf-8")  # new digest
    again = sweep_lines(sweeps, results)
    assert "2 cases, 2 ran" in again[0]
    assert _frame(results / "sweeps" / "tiny")["t_final"].max() == pytest.approx(3.0, abs=0.05)
    assert not list((results / "sweeps").glob(".*"))  # nothing left beside it
    # as jobs of reproduce's pool beside the problems (a sweep then runs in its worker)
    from mmopt.reproduce import _each_job

    (sweeps / "tiny2.toml").write_text(
        (sweeps / "tiny.toml").read_text().replace('"tiny"', '"tiny2"'), encoding="utf-8"
    )
    files = [sweeps / "tiny.toml", sweeps / "tiny2.toml"]
    _, lines, seconds = _each_job([], files, results, 1000.0, False, 2)  # two processes
    assert lines == [again[0], again[0].replace("tiny", "tiny2")] and len(seconds) == 2


def test_a_sweep_run_again_says_what_it_reused(tmp_path, capsys):

    base = tmp_path / "base.toml"
    text = PAPER.read_text(encoding="utf-8").replace("t_max = 250.0", "t_max = 2.0")
    base.write_text(text, encoding="utf-8")
    file = tmp_path / "tiny.toml"
    file.write_text(
        f'name = "tiny"\nbase = "{base.as_posix()}"\n'
        '[[axes]]\nfield = "gains.v_max"\nvalues = [0.15, 0.2]\n',
        encoding="utf-8",
    )
    out = ["--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]
    assert main(["sweep", str(file), *out]) == 0
    assert "2 cases: 2 ran, 0 reused" in capsys.readouterr().out
    assert main(["sweep", str(file), *out]) == 0
    assert "2 cases: 0 ran, 2 reused" in capsys.readouterr().out


def test_a_warning_every_case_shares_is_said_once():
    """The escape sweep starts each of its 30 cases on the obstacle's R_L circle: one
    warning, naming the sweep file, not one per case."""
    import warnings

    from mmopt.sweep.spec import load_sweep

    sweep = load_sweep(ROOT / "sweeps" / "escape_tolerance.toml")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for i in range(len(sweep)):
            sweep.problem(i)
    texts = [str(w.message) for w in caught]
    assert len(texts) == 1, texts[:3]
    assert "escape_tolerance.toml: start.base" in texts[0] and " case " not in texts[0]


@pytest.mark.parametrize("field", ["gains.v_max\\n", "name", "gains", "path"])
def test_an_axis_on_no_single_value_of_the_file_is_refused_in_one_line(field, tmp_path, capsys):
    # a field path is matched whole (a trailing newline is no gains.v_max), and an axis
    # must set a value: not the problem's name, not a whole table
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        f'name = "s"\nbase = "{PAPER.as_posix()}"\n[[axes]]\nfield = "{field}"\n'
        "values = [0.1, 0.2]\n"
    )
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "axes[0].field" in err[0], err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "axis, key",
    [
        ("range = { start = -1.7e308, stop = 1.7e308, step = 1e308 }", "range.start"),
        ("range = { start = 0.0, stop = 1.0, step = 1e-12 }", "range.step"),
        ("random = { low = 0.1, high = 0.2, n = 100000000000, seed = 1 }", "random.n"),
        ("values = [0.1, 1e300]", "values"),
    ],
)
def test_sweep_values_keep_the_files_limits_and_an_axis_fits_in_memory(axis, key, tmp_path, capsys):
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        f'name = "s"\nbase = "{PAPER.as_posix()}"\n[[axes]]\nfield = "gains.v_max"\n{axis}\n'
    )
    assert main(["sweep", str(sweep), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"axes[0].{key}" in err[0], err


def test_with_values_keeps_the_files_limit_on_every_number():
    from mmopt.errors import ProblemFileError
    from mmopt.problem import load_problem

    paper = load_problem(PAPER)
    for field, value in (("gains.v_max", 1e300), ("obstacles[0].at", [1e308, 0.0])):
        with pytest.raises(ProblemFileError, match="magnitude"):
            paper.with_values({field: value})
    assert paper.with_values({"gains.v_max": 0.25}).gains.v_max == 0.25


def test_a_point_axis_plots_the_coordinates_that_move():
    """A mount-height axis varies the point's z only: the summary's axis is its z column
    (one axis: a line), not the fixed x and y."""
    from mmopt.sweep.spec import Axis

    mount = Axis("robot.mount", [[0.0, 0.0, 0.3], [0.0, 0.0, 0.5]])
    assert mount.columns() == ["robot.mount.x", "robot.mount.y", "robot.mount.z"]
    assert mount.varying() == ["robot.mount.z"]
    assert Axis("gains.v_max", [0.2]).varying() == []
    assert Axis("obstacles[0].at", [[1.0, 0.0], [1.0, 0.1], [1.2, 0.1]]).varying() == [
        "obstacles[0].at.x",
        "obstacles[0].at.y",
    ]
