"""A differential-drive base: the unicycle plant against its own geometry (no lateral
motion, the driven point at the commanded velocity), the limits, the refusals, and runs
on it (an ideal arm, and a UR5 carried round as the base turns)."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmopt.control.qp.controller import QPController
from mmopt.errors import ConfigError
from mmopt.problem import load_problem
from mmopt.sim.loop import simulate
from mmopt.sim.metrics import compute_metrics
from mmopt.sim.platform import UnicycleStep

DATA = Path(__file__).resolve().parent / "data" / "robots"
PAPER = Path(__file__).resolve().parents[1] / "problems" / "paper_experiment.toml"

finite = st.floats(-1.0, 1.0)


def _lateral(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The component of planar velocities ``v`` (n, 2) across the headings ``theta``."""
    return -np.sin(theta) * v[:, 0] + np.cos(theta) * v[:, 1]


@settings(max_examples=200, deadline=None)
@given(
    finite,
    finite,
    st.floats(-math.pi, math.pi),
    finite,
    finite,
    st.floats(0.05, 1.0),
    st.floats(-0.2, 0.2),
)
def test_the_axle_moves_along_its_heading_only(x, y, theta, vx, vy, lead, lateral):
    step = UnicycleStep.of(1.0 / 130.0, (lead, lateral), None, None)
    p0, th0, v = np.array([[x, y]]), np.array([theta]), np.array([[vx, vy]])
    p1, th1, bv = step(p0, th0, v)
    axle0, axle1 = (
        p0 - step._offset(np.cos(th0), np.sin(th0)),
        p1 - step._offset(np.cos(th1), np.sin(th1)),
    )
    chord = axle1 - axle0  # an arc's chord lies along the mean heading
    assert abs(_lateral(0.5 * (th0 + th1), chord)[0]) <= 1e-15
    assert abs(_lateral(th1, bv)[0]) <= 1e-15  # the velocity it reports: along the heading


def test_the_driven_point_moves_at_the_commanded_velocity_to_second_order():
    rng = np.random.default_rng(0)
    p, theta = rng.uniform(-1, 1, (50, 2)), rng.uniform(-math.pi, math.pi, 50)
    v = rng.uniform(-0.3, 0.3, (50, 2))
    for lead in ((0.2, 0.0), (0.093, 0.014)):  # on the heading's line, and beside it
        errors = []
        for h in (1e-2, 1e-3):
            p1, _, _ = UnicycleStep.of(h, lead, None, None)(p, theta, v)
            errors.append(np.abs(p1 - p - v * h).max())
        assert errors[0] > 0.0 and 80.0 < errors[0] / errors[1] < 120.0  # O(h^2)


def test_the_limits_bind_and_the_point_then_lags_the_command():
    step = UnicycleStep.of(0.01, (0.2, 0.0), 0.1, 0.5)
    theta = np.zeros(3)
    v_cmd = np.array([[0.3, 0.0], [0.0, 0.3], [0.05, 0.05]])
    v, omega = step.wheels(theta, v_cmd)
    np.testing.assert_allclose(v, [0.1, 0.0, 0.05])  # the speed limit binds on the first
    np.testing.assert_allclose(omega, [0.0, 0.5, 0.25])  # the turn-rate limit on the second


def _differential(extra: dict | None = None):
    return load_problem(PAPER).with_fields(
        {"robot.arm": "ideal", "robot.base": "differential", "sim.base_lag": 0.0} | (extra or {})
    )


def test_an_ideal_arm_on_a_differential_base_runs_the_papers_path_with_the_bands_held():
    problem = _differential({"sim.t_max": 60.0})
    trace = simulate(problem)
    m = compute_metrics(trace, problem)
    theta = trace.col("b_theta")
    assert np.ptp(theta) > 0.5  # it turns to follow the path
    assert trace.max_lateral_speed() <= 1e-9
    assert m.bound14_margin > 0.0 and m.min_obstacle_clearance > problem.field.r_l
    assert m.s_final > 0.3


def test_a_ur5_is_carried_round_by_the_base_it_is_mounted_on():
    from mmopt.experiment import run_problem

    problem = load_problem(DATA / "ur5_differential.toml").with_fields({"sim.t_max": 30.0})
    run = run_problem(problem, None, figures=False)
    frame = run.trace.frame
    assert run.metrics.bound14_margin > 0.0 and run.metrics.max_tracking_error < 0.06
    # the gripper is the arm's forward kinematics turned by the base's heading
    q = frame[[f"q{k}" for k in range(1, 7)]].to_numpy()[-5:]
    theta = frame["b_theta"].to_numpy()[-5:]
    fk = problem.robot.urdf_arm().fk(q)
    c, s = np.cos(theta), np.sin(theta)
    turned = np.c_[c * fk[:, 0] - s * fk[:, 1], s * fk[:, 0] + c * fk[:, 1], fk[:, 2]]
    g = frame[["g_x", "g_y", "g_z"]].to_numpy()[-5:]
    b = np.c_[frame[["b_x", "b_y"]].to_numpy()[-5:], np.zeros(5)]
    np.testing.assert_allclose(turned, g - b, atol=1e-9)
    assert np.abs(fk - (g - b)).max() > 1e-3  # (unturned, it would not be)


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"robot.lead": 0.3}, "robot.lead"),  # on a holonomic base
        ({"start.heading": 0.5}, "start.heading"),
        ({"robot.base": "differential", "sim.base_lag": 0.5}, "sim.base_lag"),
        ({"robot.base": "differential", "sim.base_lag": 0.0, "robot.lead": 5.0}, "robot.lead"),
    ],
)
def test_what_a_differential_base_cannot_take_is_refused_naming_the_field(fields, field):
    with pytest.raises(ConfigError) as err:
        load_problem(PAPER).with_fields(fields)
    assert field in str(err.value) and "\n" not in str(err.value)


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(0.05, 1.0),
    st.floats(-0.2, 0.2),
    st.floats(-0.5, 0.5),
    st.floats(-1.0, 1.0),
)
def test_the_qp_controllers_base_map_is_the_unicycles_driven_point(theta, lx, ly, v, omega):
    # The QP's base variables (v, lateral 0, omega) map to the driven point's world
    # velocity by base_map: held to the point's motion under the unicycle's exact arc
    # (a central difference over +-h: O(h^2)), and inverted where the QP holds the base.
    ctrl = QPController(_differential({"robot.lead": lx}))
    ctrl.lead = (lx, ly)
    ctrl.headings(np.array([theta]))
    B = ctrl._base_map()

    def point(t: float) -> np.ndarray:  # the driven point after t [s] of (v, omega)
        th = theta + omega * t
        # the arc's chord, (v / omega) 2 sin(omega t / 2) along theta + omega t / 2, written
        # without the cancellation of sin(th) - sin(theta) at small omega
        mid = theta + 0.5 * omega * t
        axle = v * t * np.sinc(omega * t / (2 * np.pi)) * np.array([np.cos(mid), np.sin(mid)])
        c, s = np.cos(th), np.sin(th)
        return axle + np.array([c * lx - s * ly, s * lx + c * ly])

    h = 1e-4
    moved = (point(h) - point(-h)) / (2 * h)
    x = np.array([v, 0.0, omega])
    assert np.allclose(B @ x, moved, atol=1e-6)
    assert np.allclose(ctrl.driven_velocity(np.r_[x, np.zeros(7)]), moved, atol=1e-6)
    assert np.allclose(ctrl.base_variables(B @ x), x, atol=1e-9)


def test_the_qp_controller_drives_a_differential_base_without_lateral_motion():
    # an ideal arm on the paper's path, and the TIAGo: the bands and R_L as hard
    # constraints, the axle never across its heading, the base turning to steer
    from mmopt.control.qp.solve import CHECK_TOL

    for problem in (
        _differential({"sim.t_max": 40.0}),
        load_problem(PAPER.parent / "tiago_differential.toml").with_fields({"sim.t_max": 40.0}),
    ):
        ctrl = QPController(problem)
        trace = simulate(problem, controller=ctrl)
        m = compute_metrics(trace, problem)
        assert ctrl.failures == 0 and m.s_final > 0.3, problem.name
        assert m.min_rho_gb >= problem.bands.r_min - CHECK_TOL
        assert m.max_d_gb <= problem.bands.r_max + CHECK_TOL
        assert trace.col("clearance").min() >= problem.field.r_l - CHECK_TOL
        assert trace.max_lateral_speed() <= 1e-9
        assert np.ptp(trace.col("b_theta")) > 0.2  # it turns


def test_the_verifiers_rollouts_start_a_differential_base_at_the_problems_heading():
    from mmopt.verify import bounds
    from mmopt.verify.rollouts import PAPER_RATES

    s0, b0 = 0.3, np.array([0.1, -0.6])
    margins = {}
    for heading in (0.7, 0.0):
        p = _differential({"start.heading": heading}) if heading else _differential()
        one = bounds.replay(p, PAPER_RATES, s0, b0)  # a run of the problem from there
        many = bounds.replay_many([p], PAPER_RATES, np.array([s0]), b0[None])  # a rollout
        assert one["bound15"] == float(many["bound15"][0])
        margins[heading] = one["bound15"]
    assert margins[0.7] != margins[0.0]  # (the heading matters to the arm's start)


def test_the_verifier_says_what_it_cannot_cover_on_a_robot():
    from mmopt.verify.report import not_covered_on

    assert not_covered_on(load_problem(PAPER)) == []
    said = not_covered_on(_differential())
    assert len(said) == 1 and "heading" in said[0]


@pytest.mark.slow
def test_the_tiago_on_its_differential_base_is_verified_with_what_is_not_covered_said(tmp_path):
    from mmopt.verify.report import verify

    problem = load_problem(PAPER.parent / "tiago_differential.toml")
    checked = verify(
        problem,
        tmp_path,
        seeds=1,
        budget=200,
        trap_budget=60,
        bound_budget=60,
        shooting_budget=150,
        qp_budget=8,
        region_samples=50,
        workers=1,
    )
    verdicts = checked.verdicts()
    assert verdicts["no_qp_trap"] in ("not found within the budget", "violated")
    assert any("differential base" in x for x in checked.not_yet_searched)
    assert (tmp_path / "verification.md").is_file()
