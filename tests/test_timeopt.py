"""Time-optimal baselines (toppra) against closed forms, and the v0(s) option."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mmopt import timeopt
from mmopt.experiment import run_problem, time_optimal_report
from mmopt.paths import PolylinePath
from mmopt.problem import load_problem
from mmopt.sim import simulate
from mmopt.sim.batch import simulate_batch

#: The tests share heavy module fixtures: one xdist worker runs them all.
pytestmark = pytest.mark.xdist_group("timeopt_paper_run")
PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def bang_coast_bang(length: float, v: float, a: float) -> float:
    """Least time over a straight line from rest to rest under |v| <= v, |a| <= a."""
    if length >= v * v / a:
        return length / v + v / a
    return 2.0 * np.sqrt(length / a)


@pytest.mark.parametrize("length, v, a", [(2.0, 0.2, 0.5), (0.05, 0.2, 0.5), (1.0, 0.1, 0.02)])
def test_straight_line_matches_bang_coast_bang(length, v, a):
    u = np.linspace(0.0, 1.0, 50)
    pts = np.c_[length * u, np.zeros_like(u)]  # along x: a face normal of the polygon
    opt = timeopt.retime(u, pts, speed_norms=[([0, 1], v)], accel_norms=[([0, 1], a)], grid=800)
    assert opt.duration == pytest.approx(bang_coast_bang(length, v, a), rel=5e-3)


def test_the_speed_norm_is_exact_in_every_direction():
    u = np.linspace(0.0, 1.0, 50)
    d = np.array([np.cos(0.4), np.sin(0.4)])  # not along an axis: a box would be wrong
    opt = timeopt.retime(u, np.outer(u, d), speed_norms=[([0, 1], 0.1)], grid=400)
    # from rest and back to rest within one grid interval at each end (no acceleration limit)
    step = 1.0 / (len(opt.u) - 1)
    assert opt.duration == pytest.approx(1.0 / 0.1 + 2 * step / 0.1, rel=1e-6)


def test_a_circle_is_limited_by_centripetal_acceleration():
    radius, a = 0.5, 0.02
    th = np.linspace(0.0, 2 * np.pi, 400)
    pts = radius * np.c_[np.cos(th), np.sin(th)]
    opt = timeopt.retime(th, pts, speed_norms=[([0, 1], 1.0)], accel_norms=[([0, 1], a)], grid=600)
    v_circle = np.sqrt(a * radius)  # v^2 / r <= a; the polygon lets up to a / cos(pi/16)
    mid = opt.u_dot[len(opt.u) // 2] * radius
    assert v_circle <= mid <= v_circle / np.sqrt(np.cos(np.pi / 16)) * 1.01


def test_joint_boxes_bound_the_slowest_joint():
    u = np.linspace(0.0, 1.0, 30)
    pts = np.c_[np.zeros_like(u), np.zeros_like(u), 2.0 * u, 0.5 * u]  # joints move 2, 0.5
    opt = timeopt.retime(u, pts, speed_box={2: 1.0, 3: 1.0}, grid=300)
    step = 1.0 / (len(opt.u) - 1)
    assert opt.duration == pytest.approx(2.0 * (1 + 2 * step), rel=1e-6)


@pytest.fixture(scope="module")
def paper_run():
    return run_problem(load_problem(PROBLEMS / "paper_experiment.toml"), figures=False)


def test_paper_run_is_slower_than_its_time_optimal_retimings(paper_run):
    m, trace = paper_run.metrics, paper_run.trace
    assert m.completed
    # the base alone needs its path length at V_max: T* cannot be below that
    b = trace.xyz("b")
    base_path = np.hypot(*np.diff(b, axis=0).T).sum()
    assert base_path / paper_run.problem.gains.v_max <= m.t_star < m.t_final
    assert m.t_final_over_t_star == pytest.approx(m.t_final / m.t_star)
    # an independent lower bound: the same path with speed limits only, every joint's and the
    # base's, each step at the pace of its slowest coordinate (toppra's T* adds the
    # acceleration limits, so it can only be longer). At the joints' own limits the base's
    # acceleration binds first; at a quarter of their speed limits the joints do: toppra's T* must
    # then be above the bound that only the joints' limits make, which T* at the full
    # limits is not (so the check would catch joint limits dropped on the way to toppra)
    q = trace.frame[["q1", "q2", "q3"]].to_numpy()
    base_step = np.hypot(*np.diff(b, axis=0).T) / paper_run.problem.gains.v_max

    def speed_only(qd_max):
        return np.maximum(base_step, (np.abs(np.diff(q, axis=0)) / qd_max[:3]).max(1)).sum()

    qd = np.asarray(paper_run.problem.robot.puma().qd_max)
    assert 0.97 * speed_only(qd) <= m.t_star
    slow = paper_run.problem.with_fields({"robot.qd_max": (qd / 4).tolist()})
    bound = speed_only(qd / 4)
    assert bound > 1.2 * m.t_star  # the joints' speed limits alone make it longer
    assert timeopt.whole_body(trace, slow).duration >= 0.97 * bound
    lim = paper_run.problem.timeopt
    assert paper_run.problem.path.length / lim.gripper_speed < m.t_star_gripper


def test_v0_profile_from_toppra_caps_the_reference_speed_and_batch_agrees():
    p = load_problem(PROBLEMS / "paper_experiment.toml")
    p = replace(
        p,
        path=replace(p.path, x1=1.0),
        sim=replace(p.sim, t_max=30.0),
        gains=replace(p.gains, v0_profile="toppra"),
    )
    grid, speed = p.v0_table()
    assert speed.max() <= p.timeopt.gripper_speed * (1 + 1e-6)
    assert speed.min() < 0.6 * speed.max()  # it slows where the sinusoid curves
    trace = simulate(p)
    s = trace.col("s")
    ref = trace.col("sdot") * np.linalg.norm(p.path.derivative(s), axis=-1)
    assert (ref <= np.interp(s, grid, speed) + 1e-12).all()  # exp(-|e|) C <= 1
    m = simulate_batch([p]).metrics.iloc[0]
    assert m.t_final == pytest.approx(trace.info["t_final"], abs=1e-9)


def test_time_optimal_report_compares_both_nominal_speeds(paper_run, tmp_path):
    p = paper_run.problem
    short = replace(p, path=replace(p.path, x1=0.8), sim=replace(p.sim, t_max=60.0))
    report = time_optimal_report(run_problem(short, figures=False), tmp_path)
    assert report.constant_v0.completed and report.toppra_v0.completed
    assert report.t_star_whole_body < report.constant_v0.t_final
    assert report.to_dict()["constant_v0"]["t_final"] == report.constant_v0.t_final
    for name in ("timeopt.md", "timeopt.json", "timeopt.png"):
        assert (tmp_path / name).exists()


def test_a_polyline_path_retimes_too():
    path = PolylinePath(points=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0)))
    p = replace(load_problem(PROBLEMS / "paper_experiment.toml"), path=path, obstacles=())
    opt = timeopt.gripper_alone(p)
    assert opt.duration > path.length / p.timeopt.gripper_speed


def test_a_runs_peak_over_t_stars_limits_is_measured_per_limit():
    from types import SimpleNamespace

    import pandas as pd

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    qdd_max, qd_max = problem.robot.qdd_max, problem.robot.qd_max
    t = np.arange(0.0, 0.1, 1.0 / 650.0)
    a = 3.0 * qdd_max[1]  # joint 2 at three times its acceleration limit, from rest
    frame = pd.DataFrame(
        {"t": t, "b_x": 0.1 * t, "b_y": 0.0 * t, "q1": 0.0 * t, "q2": 0.5 * a * t**2, "q3": 0 * t}
    )
    excess = timeopt.LimitExcess.of(SimpleNamespace(frame=frame), problem)
    assert excess.worst == ("joint 2 acceleration", pytest.approx(3.0, rel=1e-6))
    assert excess.ratios["joint 2 speed"] < 1.0
    assert excess.ratios["base speed"] == pytest.approx(0.1 / problem.gains.v_max, rel=1e-9)
    assert excess.ratios["base acceleration"] == pytest.approx(0.0, abs=1e-9)
    speed = a * (t[-1] - 0.5 / 650.0) / qd_max[1]  # the last tick's mean speed
    assert excess.ratios["joint 2 speed"] == pytest.approx(speed, rel=1e-9)
    assert "joint 4 acceleration" not in excess.ratios  # T* holds the Puma's wrist still
    # held within its limits, the same motion is reported under 1
    frame["q2"] = 0.5 * (0.5 * qdd_max[1]) * t**2
    assert timeopt.LimitExcess.of(SimpleNamespace(frame=frame), problem).ratios[
        "joint 2 acceleration"
    ] == pytest.approx(0.5, rel=1e-9)
