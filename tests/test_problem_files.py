"""Problem files: every kind of bad input gets one line naming file, field and value; exit 2."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mmopt import ProblemFileError
from mmopt.cli import main
from mmopt.problem import load_problem, parse_problem
from mmopt.sim.metrics import RunMetrics

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
GOOD = """
name = "ok"
[path]
kind = "sinusoid"
x1 = 1.0
[start]
base = [0.0, -0.6]
[sim]
t_max = 5.0
"""

BAD = {
    "bands out of order": (GOOD + "[bands]\nr_la = 0.7\n", "bands.r_lg", "greater than bands.r_la"),
    "negative speed": (GOOD + "[gains]\nv_max = -0.2\n", "gains.v_max", "positive"),
    "unknown key": (
        GOOD.replace("x1 = 1.0", "x1 = 1.0\namplitud = 0.3"),
        "path.amplitud",
        "known key",
    ),
    "unknown section": (GOOD + "[colour]\nred = 1\n", "colour", "known key"),
    "NaN": (GOOD.replace("x1 = 1.0", "x1 = nan"), "path.x1", "finite"),
    "missing path": ('name = "x"\n', "path", "[path] table"),
    "missing kind": ('name = "x"\n[path]\nx1 = 2.0\n', "path.kind", "missing"),
    "wrong type": (GOOD.replace("t_max = 5.0", 't_max = "long"'), "sim.t_max", "a number"),
    "bad point": (GOOD.replace("base = [0.0, -0.6]", "base = [0.0]"), "start.base", "[x, y]"),
    "bad obstacle kind": (GOOD + '[[obstacles]]\nkind = "cube"\n', "obstacles[0].kind", "'point'"),
    "bad policy": (GOOD + '[field]\npolicy = "sum"\n', "field.policy", "'nearest'"),
    "bad rate profile": (GOOD + '[rates]\nprofile = "fast"\n', "rates.profile", "'paper'"),
    "not TOML": ("name = \n", "toml", "valid TOML"),
    "too high": (GOOD.replace("x1 = 1.0", "x1 = 1.0\nz = 0.5"), "path", "deliberate"),
    "bands beyond the arm": (
        GOOD + "[bands]\nr_ua = 0.85\nr_max = 0.95\n",
        "bands.r_max",
        "beyond",
    ),
    "start beyond the path": (GOOD.replace("[start]", "[start]\ns = 2.0"), "start.s", "[0, 1)"),
    "bad verify range field": (
        GOOD + '[verify]\nranges = [{ field = "gains.v_mx", low = 0.1, high = 0.2 }]\n',
        "verify.ranges[0].field",
        "gains.<name>",
    ),
    "verify range upside down": (
        GOOD + '[verify]\nranges = [{ field = "gains.v_max", low = 0.3, high = 0.2 }]\n',
        "verify.ranges[0].low",
        "low <= high",
    ),
    "verify ranges crossing at a corner": (
        GOOD
        + '[verify]\nranges = [{ field = "bands.r_lg", low = 0.5, high = 0.62 },'
        + ' { field = "bands.r_ug", low = 0.6, high = 0.7 }]\n',
        "verify.ranges",
        "every combination is valid",
    ),
    "bad v0 profile": (GOOD + '[gains]\nv0_profile = "fast"\n', "gains.v0_profile", "'toppra'"),
    "bad timeopt grid": (GOOD + "[timeopt]\ngrid = 3\n", "timeopt.grid", ">= 10"),
    "negative joint speed": (
        GOOD + "[robot]\nqd_max = [1, 1, 1, 2, 2, -2]\n",
        "robot.qd_max",
        "six positive joint speed limits",
    ),
    "five joint accelerations": (
        GOOD + "[robot]\nqdd_max = [2, 2, 2, 8, 8]\n",
        "robot.qdd_max",
        "six positive joint acceleration limits",
    ),
    "a scalar where six limits belong": (
        GOOD + "[robot]\nqd_max = 1.0\n",
        "robot.qd_max",
        "six positive joint speed limits",
    ),
    "a name that climbs out of results/": (
        GOOD.replace('name = "ok"', 'name = "../../escaped"'),
        "name",
        "letters, digits",
    ),
    "an absolute name": (GOOD.replace('name = "ok"', 'name = "/tmp/escaped"'), "name", "letters"),
    "a dot for a name": (GOOD.replace('name = "ok"', 'name = ".."'), "name", "letters"),
    "a start inside a polygon": (
        GOOD + '[[obstacles]]\nkind = "polygon"\nvertices = [[-1, -1], [1, -1], [1, 1], [-1, 1]]\n',
        "start.base",
        "inside obstacles[0]",
    ),
    "a bow-tie polygon": (
        GOOD + '[[obstacles]]\nkind = "polygon"\nvertices = [[3, 0], [6, 0], [3, 2], [5, 3]]\n',
        "obstacle.vertices",
        "simple polygon",
    ),
    "a polygon of no area": (
        GOOD + '[[obstacles]]\nkind = "polygon"\nvertices = [[3, 0], [4, 0], [5, 0]]\n',
        "obstacle.vertices",
        "area > 0",
    ),
    "a speed that overflows": (GOOD + "[gains]\nv_max = 1e300\n", "gains.v_max", "magnitude"),
    "a path that overflows": (GOOD.replace("x1 = 1.0", "x1 = 1e300"), "path.x1", "magnitude"),
    "a point that overflows": (
        GOOD.replace("base = [0.0, -0.6]", "base = [1e300, -0.6]"),
        "start.base",
        "|x| <=",
    ),
    "a time-optimal grid past memory": (
        GOOD + "[timeopt]\ngrid = 100000000\n",
        "timeopt.grid",
        "at most",
    ),
    "a QP solver that is not installed": (GOOD + '[qp]\nsolver = "nope"\n', "qp.solver", "osqp"),
    "an escape that is not a switch": (GOOD + "[qp]\nescape = 1\n", "qp.escape", "true or false"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_problem_file_exits_2_with_one_line(case, tmp_path, capsys):
    text, field, expected = BAD[case]
    file = tmp_path / "bad.toml"
    file.write_text(text)
    with pytest.raises(ProblemFileError) as info:
        load_problem(file)
    assert info.value.field == field
    assert str(file) in str(info.value) and expected in str(info.value)
    assert main(["run", str(file), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert str(file) in err[0] and field in err[0]
    assert not (tmp_path / "out").exists()


def test_a_robot_section_keeps_the_problem_name(tmp_path):
    """Any [robot] section once renamed the problem to its last joint-limit key: two problems
    then wrote to one results folder."""
    file = tmp_path / "named.toml"
    file.write_text(
        GOOD.replace('name = "ok"', 'name = "mine"')
        + "[robot]\nqd_max = [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]\nqdd_max = [2, 2, 2, 8, 8, 8]\n"
    )
    problem = load_problem(file)
    assert problem.name == "mine"
    assert problem.robot.qd_max == (1.0, 1.0, 1.0, 2.0, 2.0, 2.0)


def test_bytes_that_are_not_utf8_are_one_line(tmp_path, capsys):
    file = tmp_path / "latin1.toml"
    file.write_bytes(GOOD.replace("ok", "caf\xe9").encode("latin-1"))
    with pytest.raises(ProblemFileError, match="UTF-8"):
        load_problem(file)
    assert main(["run", str(file), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(file) in err[0] and "UTF-8" in err[0]


def test_missing_file_is_one_line_too(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_the_console_script_prints_no_traceback(tmp_path):
    file = tmp_path / "bad.toml"
    file.write_text(GOOD + "[gains]\nv0 = 0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "mmopt.cli", "run", str(file)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip() == f"mmopt run: {file}: gains.v0 = 0.0: expected a positive number"


def test_height_violation_is_refused_unless_deliberate(tmp_path):
    text = (PROBLEMS / "height_violation.toml").read_text()
    assert "deliberate = true" in text
    assert load_problem(PROBLEMS / "height_violation.toml").deliberate
    file = tmp_path / "h.toml"
    file.write_text(text.replace("deliberate = true\n", ""))
    with pytest.raises(ProblemFileError, match=r"height restriction"):
        load_problem(file)


def test_run_writes_trace_metrics_and_figures(tmp_path, capsys):
    file = tmp_path / "ok.toml"
    file.write_text(GOOD + '[[obstacles]]\nkind = "point"\nat = [0.5, -0.9]\n')
    assert main(["run", str(file), "--out", str(tmp_path / "out"), "--quiet", "--animate"]) == 0
    out = tmp_path / "out"
    names = {p.name for p in out.iterdir()}
    assert {"trace.parquet", "metrics.json", "fig5_paths.png", "fig6_distance.png"} <= names
    assert {"fig7_error.png", "error_spectrum.png", "animation.gif"} <= names
    from PIL import Image

    assert Image.open(out / "animation.gif").n_frames == 6  # one a second of the 5 s run
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["s_end"] == 1.0
    assert RunMetrics.from_dict(metrics).s_end == 1.0  # metrics.json is the flat form
    assert "completed" in capsys.readouterr().out


@pytest.mark.parametrize(
    "args",
    [
        ["verify", "--seeds", "0"],
        ["verify", "--budget", "-5"],
        ["verify", "--region-samples", "0"],
        ["replay", "--base", "0", "-0.6", "--s", "0.1", "--horizon", "0"],
    ],
    ids=["seeds", "budget", "region samples", "horizon"],
)
def test_counts_of_zero_or_below_are_one_line_before_anything_runs(args, capsys):
    command, *rest = args
    assert main([command, str(PROBLEMS / "paper_experiment.toml"), *rest]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"mmopt {command}: --")


def test_a_start_within_r_l_is_legal_and_warned_of(tmp_path):
    file = tmp_path / "near.toml"
    file.write_text(GOOD + '[[obstacles]]\nkind = "point"\nat = [0.1, -0.6]\n')
    with pytest.warns(UserWarning, match="within its R_L"):
        load_problem(file)


@pytest.mark.parametrize(
    "text, field",
    [
        (GOOD + "[gains]\nv_max = 5.0\n", "gains.v_max"),
        (GOOD + "[gains]\nv0 = 0.5\n", "gains.v0"),
        (GOOD.replace("t_max = 5.0", "t_max = 5.0\nbase_lag = 12.0"), "sim.base_lag"),
        (GOOD + "[qp]\nodometry_noise = 0.5\n", "qp.odometry_noise"),
    ],
)
def test_a_legal_but_implausible_value_is_warned_of_in_one_line(tmp_path, capsys, text, field):
    file = tmp_path / "odd.toml"
    file.write_text(text)
    assert main(["run", str(file), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{field} = " in err[0] and "suspicious" in err[0], err


def test_the_problem_files_hold_nothing_implausible():
    from mmopt.problem import implausible

    for file in sorted(PROBLEMS.glob("*.toml")):
        assert list(implausible(load_problem(file))) == [], file.name


def test_reproduce_on_a_folder_without_problem_files_is_one_line(tmp_path, capsys):
    for folder in (tmp_path / "missing", tmp_path):
        assert main(["reproduce", "--problems", str(folder), "--out", str(tmp_path / "r")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--problems" in err[0]
    assert not (tmp_path / "r").exists()


def test_reproduce_without_its_extras_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    # Without meshcat the paper's problem would fail at its 3D replay, and without DAQP the
    # QP loop's rollouts would run one case at a time on another solver than results/'s:
    # one line, naming each missing module and the install, and nothing written.
    import importlib.util

    find = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda m, *a: None if m in ("daqp", "meshcat") else find(m)
    )
    assert main(["reproduce", "--problems", str(PROBLEMS), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "meshcat" in err[0] and "daqp" in err[0] and ".[reproduce]" in err[0]
    assert not (tmp_path / "r").exists()


def test_reproduce_runs_problems_in_processes_in_the_files_order(tmp_path):
    from mmopt.reproduce import _each_job

    text = (PROBLEMS / "height_violation.toml").read_text().replace("deliberate = true\n", "")
    files = []
    for name in ("b", "a", "c"):  # refused at load: each outcome says so, in the given order
        files.append(tmp_path / f"{name}.toml")
        files[-1].write_text(text)
    one, _, _ = _each_job(files, [], tmp_path / "r", 1000.0, False, workers=1)
    two, _, seconds = _each_job(files, [], tmp_path / "r", 1000.0, False, workers=2)
    assert len(seconds) == 3 and all(t > 0.0 for t in seconds)
    assert one == two and [o.file for o in two] == ["b.toml", "a.toml", "c.toml"]
    assert all("refused" in o.line and "height restriction" in o.line for o in two)


def test_reproduce_starts_the_papers_problem_first_the_sweeps_last_and_reports_in_order(
    tmp_path, monkeypatch
):
    from mmopt import reproduce as rep

    started = []

    def note(file, *args):
        started.append(file.name)
        return rep.ProblemFailure(file.name, f"- `{file.name}`: fine")

    def sweep(file, *args):
        started.append(file.name)
        return f"- `{file.name}`: swept"

    monkeypatch.setattr(rep, "reproduce_problem", note)
    monkeypatch.setattr(rep, "reproduce_sweep", sweep)
    files = [tmp_path / n for n in ("a.toml", rep.PAPER_PROBLEM, "b.toml")]
    sweeps = [tmp_path / "sweeps" / n for n in ("s1.toml", "s2.toml")]
    out, lines, seconds = rep._each_job(files, sweeps, tmp_path, 1000.0, False, workers=1)
    # the paper's problem first, the other problems, then the sweeps (the smallest jobs)
    assert started == [rep.PAPER_PROBLEM, "a.toml", "b.toml", "s1.toml", "s2.toml"]
    assert [o.file for o in out] == ["a.toml", rep.PAPER_PROBLEM, "b.toml"] and len(seconds) == 5
    assert lines == ["- `s1.toml`: swept", "- `s2.toml`: swept"]


def test_reproduce_records_a_problem_that_fails_and_goes_on(tmp_path, monkeypatch):
    from mmopt import reproduce as rep

    def boom(file, *args):
        if file.name == "a.toml":
            raise rep.ConfigError("verify", 1, "a planted failure")
        return rep.ProblemFailure(file.name, f"- `{file.name}`: fine")

    monkeypatch.setattr(rep, "reproduce_problem", boom)
    files = [tmp_path / "a.toml", tmp_path / "b.toml"]
    out, _, _ = rep._each_job(files, [], tmp_path, 1000.0, False, workers=1)
    assert "failed: ConfigError" in out[0].line and "planted" in out[0].line
    assert out[1].line == "- `b.toml`: fine"


def test_an_out_that_cannot_be_a_folder_is_refused_before_the_run(tmp_path, capsys):
    file = tmp_path / "ok.toml"
    file.write_text(GOOD.replace("t_max = 5.0", "t_max = 1000.0"))
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    for out in (blocker, blocker / "below"):
        assert main(["run", str(file), "--out", str(out), "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--out" in err[0] and "a folder" in err[0]


def test_a_run_too_long_for_memory_is_refused_with_the_figure(tmp_path, capsys):
    file = tmp_path / "long.toml"
    file.write_text(GOOD.replace("t_max = 5.0", "t_max = 1e7"))
    assert main(["run", str(file), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sim.t_max" in err[0] and "GiB" in err[0]
    assert "--stream" in err[0]  # the way to run it anyway
    # streamed, it must fit on the disk instead
    assert main(["run", str(file), "--out", str(tmp_path / "o"), "--quiet", "--stream"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sim.t_max" in err[0] and "on the disk" in err[0]


def test_a_streamed_run_writes_the_trace_a_run_in_memory_keeps(tmp_path, capsys):
    import pandas as pd
    import pyarrow.parquet as pq

    from mmopt.sim import Trace, simulate
    from mmopt.sim.loop import simulate_to_file
    from mmopt.sim.metrics import compute_metrics

    problem = load_problem(PROBLEMS / "paper_experiment.toml").with_fields({"sim.t_max": 20.0})
    kept = simulate(problem)
    streamed = simulate_to_file(problem, tmp_path / "trace.parquet", rows=500)  # several groups

    assert pq.ParquetFile(streamed.path).num_row_groups == -(-len(kept) // 500)
    back = Trace.from_parquet(streamed.path)
    pd.testing.assert_frame_equal(back.frame, kept.frame)
    assert back.info == kept.info == streamed.info and streamed.rows == len(kept)
    whole = compute_metrics(kept, problem).to_dict()
    folded = streamed.metrics.to_dict()
    assert folded["median_tracking_error"] is None and folded["error_spectrum_peak_hz"] is None
    for k, v in whole.items():
        if folded[k] is not None and isinstance(v, float):
            assert folded[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    out = tmp_path / "cli"
    file = PROBLEMS / "paper_experiment.toml"
    assert main(["run", str(file), "--out", str(out), "--quiet", "--stream"]) == 0
    assert "a streamed run" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "trace.parquet"]


def test_a_run_too_short_for_a_spectrum_still_reports(tmp_path, capsys):
    file = tmp_path / "short.toml"
    file.write_text(GOOD.replace("t_max = 5.0", "t_max = 0.05"))  # three arm ticks
    assert main(["run", str(file), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    assert "n/a (too few samples)" in capsys.readouterr().out


def test_with_fields_sets_any_key_of_the_file_and_validates_it_as_the_file_would():
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    changed = paper.with_fields(
        {"gains.v_max": 0.25, "obstacles[0].at": [1.0, -0.2], "start.s": 0.1, "sim.t_max": 9.0}
    )
    assert changed.gains.v_max == 0.25 and changed.sim.t_max == 9.0
    assert changed.obstacles[0].at == (1.0, -0.2) and changed.s_start == 0.1
    assert paper.gains.v_max != 0.25  # the original is untouched
    assert changed.with_fields({}) == changed
    with pytest.raises(ProblemFileError, match=r"gains\.v_max.*positive"):
        paper.with_fields({"gains.v_max": -1.0})
    with pytest.raises(ProblemFileError, match=r"gains\.nope.*known key"):
        paper.with_fields({"gains.nope": 1.0})
    with pytest.raises(ProblemFileError, match=r"obstacles\[5\]\.at.*index below 1"):
        paper.with_fields({"obstacles[5].at": [0.0, 0.0]})
    with pytest.raises(ProblemFileError, match=r"names like"):
        paper.with_fields({"gains..v_max": 0.2})


def test_the_ideal_rates_problem_is_the_file_with_those_fields_set():
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    ideal = paper.with_ideal_rates(250.0)
    assert (ideal.rates.arm_hz, ideal.rates.base_hz, ideal.rates.odometry_hz) == (250.0,) * 3
    assert ideal.gains.gripper == "velocity"
    assert ideal.gains.gamma == pytest.approx(paper.gains.gamma_continuous(paper.rates.arm_hz))
    assert (ideal.sim.odometry_noise, ideal.sim.base_lag, ideal.sim.base_accel_max) == (0, 0, 0)
    assert ideal.with_fields({}) == ideal  # its data says what it is


@pytest.mark.parametrize("file", sorted(PROBLEMS.glob("*.toml")), ids=lambda f: f.stem)
def test_a_problem_written_as_data_parses_back_to_itself(file):
    problem = load_problem(file)
    again = parse_problem(problem.to_data(), str(file))
    assert again == problem and again.verify_ranges == problem.verify_ranges


def test_with_fields_keeps_what_dataclasses_replace_changed():
    from dataclasses import replace

    from mmopt import ObstacleField

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    changed = replace(paper, field=ObstacleField(policy="capped_sum"))
    assert changed.with_fields({"gains.v_max": 0.25}).field.policy == "capped_sum"
    assert changed.with_ideal_rates().field.policy == "capped_sum"


def test_commands_write_under_runs_by_default_and_never_the_canonical_results(
    tmp_path, monkeypatch, capsys
):
    file = tmp_path / "ok.toml"
    file.write_text(GOOD)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(file), "--quiet"]) == 0
    assert (tmp_path / "runs" / "ok" / "reactive" / "metrics.json").is_file()
    assert not (tmp_path / "results").exists()
    assert "runs/ok/reactive" in capsys.readouterr().out


def test_every_command_takes_quiet_and_the_program_its_version(capsys):
    import argparse

    from mmopt.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [
        name
        for name, p in sub.choices.items()
        if not any("--quiet" in a.option_strings for a in p._actions)
    ]
    assert not missing, f"commands without --quiet: {missing}"
    with pytest.raises(SystemExit) as exit_:
        parser.parse_args(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("mmopt ")


@pytest.mark.parametrize("file", sorted(p.name for p in PROBLEMS.glob("*.toml")))
def test_with_values_is_with_fields_without_the_parse(file):
    # The verifier's fast way to its cases must make the very problem the file's way does.
    import numpy as np

    from mmopt import ranges

    problem = load_problem(PROBLEMS / file)
    rng = np.random.default_rng(0)
    settings = [
        {"gains.v_max": 0.21, "gains.gamma": 0.04, "escape.enabled": False},
        {"rates.profile": "ideal", "rates.arm_hz": 20.0, "rates.base_hz": 20, "robot.arm": "ideal"},
        {"sim.base_lag": 0.0, "field.policy": "nearest", "qp.alpha": 3.0},
    ]
    if problem.verify_ranges:
        u = rng.uniform(size=(3, ranges.dims(problem.verify_ranges)))
        settings += [ranges.values(problem.verify_ranges, row) for row in u]
    if problem.obstacles and type(problem.obstacles[0]).__name__ == "PointObstacle":
        settings.append({"obstacles[0].at": [1.0, -0.25]})
    for values in settings:
        assert problem.with_values(values) == problem.with_fields(values), values
    ideal = problem.with_fields(
        {
            "rates": {"profile": "ideal", "arm_hz": 50.0, "base_hz": 50.0, "odometry_hz": 50.0},
            "gains.gamma": problem.gains.gamma_continuous(problem.rates.arm_hz),
            "gains.gripper": "velocity",
            "sim.odometry_noise": 0.0,
            "sim.base_lag": 0.0,
            "sim.base_accel_max": 0.0,
        }
    )
    assert problem.with_ideal_rates(50.0) == ideal
    # what it cannot take by replace goes the file's way, and is refused the file's way
    with pytest.raises(ProblemFileError, match=r"gains\.v_max"):
        problem.with_values({"gains.v_max": -1.0})
    with pytest.raises(ProblemFileError):
        problem.with_values({"path.x1": "far"})


def test_reproduce_refuses_a_bad_sweep_file_beside_good_problems_before_any_work(tmp_path, capsys):
    import shutil
    import time

    problems, sweeps = tmp_path / "problems", tmp_path / "sweeps"
    problems.mkdir()
    sweeps.mkdir()
    shutil.copy(PROBLEMS / "paper_experiment.toml", problems)
    base = (problems / "paper_experiment.toml").as_posix()
    (sweeps / "bad.toml").write_text(
        f'name = "bad"\nbase = "{base}"\n[[axes]]\nfield = "gains.v_maxx"\nvalues = [0.1]\n'
    )
    t0 = time.monotonic()
    assert main(["reproduce", "--problems", str(problems), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and "v_maxx" in err[0], err
    assert time.monotonic() - t0 < 30.0 and not (tmp_path / "r").exists()  # before any work


def test_a_sweep_whose_every_case_fails_and_one_that_raises_keep_their_summary_lines(
    tmp_path, monkeypatch
):
    from mmopt import reproduce as rep

    base = tmp_path / "base.toml"
    base.write_text(
        (PROBLEMS / "paper_experiment.toml").read_text().replace("t_max = 250.0", "t_max = 2.0")
    )
    doomed = tmp_path / "doomed.toml"  # every start 3.5 m from the gripper: none can run
    doomed.write_text(
        f'name = "doomed"\nbase = "{base.as_posix()}"\n[[axes]]\nfield = "start.base"\n'
        "values = [[-3.0, -2.0], [-2.0, -3.0]]\n"
    )
    line = rep.reproduce_sweep(doomed, tmp_path / "results")
    assert "2 cases, none ran: every case failed" in line and "reach" in line, line

    def boom(file, *args):
        raise rep.MmoptError("a planted failure")

    monkeypatch.setattr(rep, "reproduce_sweep", boom)
    _, lines, _ = rep._each_job([], [doomed], tmp_path / "results", 1000.0, False, workers=1)
    assert lines == ["- `doomed.toml`: failed: MmoptError: a planted failure"]


def test_files_tomllib_lets_through_and_runs_with_no_tick_are_one_line(tmp_path, capsys):
    cases = {
        "digits.toml": 'name = "x"\nv = ' + "1" * 5000 + "\n",  # past Python's digit limit
        "deep.toml": "a = " + "[" * 3000 + "]" * 3000 + "\n",  # nested past the recursion limit
        "short.toml": GOOD.replace("t_max = 5.0", "t_max = 0.001"),  # below one arm period
    }
    for name, text in cases.items():
        file = tmp_path / name
        file.write_text(text)
        assert main(["run", str(file), "--out", str(tmp_path / "o"), "--quiet"]) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and name in err[0] and "Traceback" not in err[0], err
    big = tmp_path / "big.toml"  # a file past the size read is refused before parsing
    big.write_bytes(b"# " + b"x" * (9 * 1024 * 1024) + b"\n")
    assert main(["run", str(big), "--quiet"]) == 2
    assert "more than" in capsys.readouterr().err


def test_replay_validates_its_state_and_gives_no_trap_verdict_over_a_short_horizon(capsys):
    paper = str(PROBLEMS / "paper_experiment.toml")
    state = ["--base", "0.6", "0.26", "--s", "0.37"]
    for extra, expected in (
        (["--horizon", "1e-9", "--loop", "paper_rates"], "at least 30 s"),
        (["--horizon", "29"], "at least 30 s"),
    ):
        assert main(["replay", paper, *state, *extra]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and expected in err[0], err
    for bad, field in (
        (["--base", "nan", "0.26", "--s", "0.37"], "start.base"),
        (["--base", "0.6", "0.26", "--s", "7"], "start.s"),
        (["--base", "1.0", "-0.2", "--s", "0.4"], "inside obstacles[0]"),
    ):
        assert main(["replay", paper, *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and field in err[0], err


def test_a_name_holding_control_characters_cannot_forge_a_line_of_the_message(tmp_path, capsys):
    text = GOOD + '\n[qp]\n"w_track\\nmmopt run: fine\\u001b[2J" = 1.0\n'
    for name in ("key.toml", "odd\nname.toml"):
        file = tmp_path / name
        file.write_text(text)
        assert main(["run", str(file), "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "\x1b" not in err, err
        assert "w_track\\nmmopt run: fine\\x1b[2J" in err


@pytest.mark.parametrize("command", ["run", "timeopt"])
def test_a_write_that_fails_is_one_line_naming_the_path(command, tmp_path, capsys, monkeypatch):
    import errno

    from mmopt import experiment

    def full(path, data):  # the disk full as the first JSON file is written
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(experiment, "write_json", full)
    short = tmp_path / "short.toml"
    short.write_text(
        (PROBLEMS / "paper_experiment.toml").read_text().replace("t_max = 250.0", "t_max = 3.0")
    )
    assert main([command, str(short), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and ".json" in err[0], err


def test_a_path_given_from_the_floor_stays_in_the_room_when_the_mount_moves():
    """``[path] heights = "floor"``: the path (and the gripper's start) are lowered by the
    shoulder's height, so moving the arm's mount moves the path the laws see, not the task;
    the file's data keeps the heights from the floor (a round trip gives the same problem)."""
    ur5 = load_problem(PROBLEMS / "ur5_holonomic.toml")
    floor = {"path.heights": "floor", "path.z": 0.7, "start.gripper": [0.0, 0.0, 0.65]}
    low, high = (ur5.with_fields({**floor, "robot.mount": [0.0, 0.0, z]}) for z in (0.40, 0.55))
    assert high.robot.shoulder_height() - low.robot.shoulder_height() == pytest.approx(0.15)
    for p in (low, high):
        assert p.robot.shoulder_height() == pytest.approx(p.robot.mount[2] + 0.089159)
        assert p.path.z + p.robot.shoulder_height() == pytest.approx(0.7, abs=1e-15)
        assert p.gripper_start[2] + p.robot.shoulder_height() == pytest.approx(0.65, abs=1e-15)
        again = parse_problem(p.to_data(), p.source)
        assert again == p and again.to_data()["path"]["heights"] == "floor"
    assert high.path.z == pytest.approx(low.path.z - 0.15)
    paper = load_problem(PROBLEMS / "paper_experiment.toml")  # the Puma: d1 on its mount
    lifted = paper.with_fields({"path.heights": "floor", "path.z": paper.path.z + 1.3718})
    assert lifted.path.z == pytest.approx(paper.path.z, abs=1e-12)
    assert "heights" not in paper.to_data()["path"]  # the paper's: from the shoulder
    with pytest.raises(ProblemFileError, match=r"path\.heights.*'shoulder'.*'floor'"):
        ur5.with_fields({"path.heights": "ceiling"})


#: Budgets small enough for a reproduce in the suite (each search runs, none finds much).
TINY = dict(
    seeds=1,
    budget=50,
    trap_budget=20,
    bound_budget=20,
    qp_budget=1,
    mpc_budget=1,
    qp_sweep_cells=2,
    shooting_budget=5,
    region_samples=20,
)


@pytest.mark.slow
def test_reproduce_writes_its_summary_and_page_from_every_problems_outcome(tmp_path, monkeypatch):
    """``mmopt reproduce`` end to end on two problems (the paper's and another robot's),
    the verifier at tiny budgets: the summary's sections, a line and a row per problem in
    each table, the index page linking the files it names."""
    from functools import partial

    from mmopt import reproduce as rep
    from mmopt.verify.report import verify

    problems = tmp_path / "problems"
    problems.mkdir()
    for name in ("two_obstacles", "ur5_holonomic"):
        text = (PROBLEMS / f"{name}.toml").read_text()
        (problems / f"{name}.toml").write_text(text.replace("../", "../../"))
    monkeypatch.setattr(rep, "verify", partial(verify, **TINY))
    summary = rep.reproduce(problems, tmp_path / "results")
    text = summary.read_text()
    heads = [line for line in text.splitlines() if line.startswith("## ")]
    assert heads == [
        "## Every problem",
        "## Time-optimal baselines (toppra)",
        "## Three controllers",
        "## The robot",
        "## Every robot",
    ]
    assert "- `two_obstacles.toml` (PumaArm): completed True" in text
    assert "- `ur5_holonomic.toml` (UrdfArm): completed True" in text
    for stem in ("two_obstacles", "ur5_holonomic"):
        assert f"| {stem} | " in text  # its time-optimal row
        assert sum(line.startswith(f"| `{stem}` | ") for line in text.splitlines()) == 4
        assert f"(`{stem}/verify/verification.md`)" in text
    page = (tmp_path / "results" / "index.html").read_text()
    assert 'href="two_obstacles/verify/verification.html"' in page
