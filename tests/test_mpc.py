"""The MPC controller: its condensed horizon against the dynamics stepped one by one, its
base model against the plant, its runs holding the bands and R_L, its settings checked."""

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import qpsolvers
from hypothesis import given, settings
from hypothesis import strategies as st

from mmopt import ProblemFileError
from mmopt.cli import main
from mmopt.control.mpc import BaseModel, MPCController
from mmopt.control.mpc.horizon import command_index, lag_midpoints, lag_response, stage_index
from mmopt.problem import load_problem
from mmopt.sim import simulate
from mmopt.sim.metrics import compute_metrics
from mmopt.sim.platform import BaseStep

pytestmark = pytest.mark.xdist_group("mpc")
PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


@pytest.fixture(scope="module")
def paper():
    return load_problem(PROBLEMS / "paper_experiment.toml")


@pytest.fixture(scope="module")
def paper_run(paper):
    ctrl = MPCController(paper)
    trace = simulate(paper, controller=ctrl)
    return ctrl, trace, compute_metrics(trace, paper)


#: The lag tests' cases: a base lag [s], a start velocity and four held commands [m/s].
lag_cases = given(
    tau=st.sampled_from([0.0, 0.3, 0.5]),
    v0=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)),
    commands=st.lists(
        st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)), min_size=4, max_size=4
    ),
)


@settings(max_examples=25, deadline=None)
@lag_cases
def test_the_lag_response_is_the_plants_base_step(tau, v0, commands):
    """The horizon's base positions (``lag_response``) are the simulator's exact lag step
    (``BaseStep``) under the same held commands, stage by stage."""
    h = (1 / 65, 0.2, 0.2, 0.2)
    Gb, gb, Gv, gv = lag_response(h, tau)
    c = np.array(commands)
    b, v = np.zeros(2), np.array(v0)
    for k, hk in enumerate(h):
        b, v = BaseStep.of(hk, tau)(b, v, c[k])
        np.testing.assert_allclose(gb[k] * np.array(v0) + Gb[k] @ c, b, atol=1e-12)
        np.testing.assert_allclose(gv[k] * np.array(v0) + Gv[k] @ c, v, atol=1e-12)


@settings(max_examples=25, deadline=None)
@lag_cases
def test_the_midpoints_are_the_plants_base_half_way_through_each_stage(tau, v0, commands):
    """``lag_midpoints``: the simulator's lag step (``BaseStep``) half a stage on from
    each stage's start, the stage's command held."""
    h = (1 / 65, 0.2, 0.2, 0.2)
    Gm, gm = lag_midpoints(h, tau)
    c = np.array(commands)
    b, v = np.zeros(2), np.array(v0)
    for k, hk in enumerate(h):
        mid, _ = BaseStep.of(hk / 2, tau)(b, v, c[k])
        np.testing.assert_allclose(gm[k] * np.array(v0) + Gm[k] @ c, mid, atol=1e-12)
        b, v = BaseStep.of(hk, tau)(b, v, c[k])


def test_the_base_model_moves_as_the_plant_between_commands():
    """The controller's base model (the lag driven by its own commands) gives the plant's
    displacement over any interval, across a command change."""
    model = BaseModel(0.5)
    model.command(0.0, np.array([0.2, 0.0]))
    model.command(0.5, np.array([0.0, -0.1]))
    b, v = np.zeros(2), np.zeros(2)
    h = 1 / 130
    step = BaseStep.of(h, 0.5)
    positions = {}
    for n in range(130):
        t = n * h
        positions[round(t, 9)] = b.copy()
        b, v = step(b, v, np.array([0.2, 0.0]) if t < 0.5 - 1e-12 else np.array([0.0, -0.1]))
    for t0, t1 in ((0.2, 0.4), (0.4, 0.6), (0.1, 0.9)):
        x0, x1 = model.state(t0)[0], model.state(t1)[0]
        p0 = positions[round(round(t0 * 130) / 130, 9)]
        p1 = positions[round(round(t1 * 130) / 130, 9)]
        np.testing.assert_allclose(x1 - x0, p1 - p0, atol=1e-12)


def _horizon_at_a_tick(problem):
    ctrl = MPCController(problem)
    r_b = np.array(problem.base_start)
    r_gb = problem.path.position(0.0) - np.r_[r_b, 0.0]
    params = ctrl._parameters(0.0, 0.0, r_b, r_gb, np.zeros(2), 0.3)
    return ctrl, params


def test_the_condensed_plan_is_the_dynamics_stepped_stage_by_stage(paper):
    """The plan's states (the condensed form's affine maps, CasADi) equal the dynamics of
    the module docstring stepped one stage at a time in numpy, for a random decision."""
    ctrl, P = _horizon_at_a_tick(paper)
    shape, c = ctrl.shape, ctrl.constants
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.2, 0.2, shape.n)
    for k in range(shape.stages):
        x[stage_index(shape, k).sigma] = abs(x[stage_index(shape, k).sigma])
    ctrl._params[:] = 0.0
    from mmopt.control.mpc.horizon import pack

    pack(P, ctrl._params)
    ctrl._keep_plan(0.0, x)
    _, s_plan, p_plan, b_plan, _ = ctrl._plan
    commands = [P.c0] + [x[command_index(shape, j)] for j in range(1, shape.periods + 1)]
    s, p, b, v = P.s0, P.p0.copy(), P.b0.copy(), P.v0.copy()
    for k, hk in enumerate(c.h):
        ix = stage_index(shape, k)
        cbar = sum(P.W[k, j] * commands[j] for j in range(shape.periods + 1))
        a = math.exp(-hk / c.tau)
        b = b + c.tau * (1 - a) * v + (hk - c.tau * (1 - a)) * cbar
        v = a * v + (1 - a) * cbar
        p = p + hk * P.J @ x[ix.qd]
        s = s + hk * x[ix.sigma]
        assert s_plan[k] == pytest.approx(s, abs=1e-12)
        np.testing.assert_allclose(p_plan[k], p, atol=1e-12)
        np.testing.assert_allclose(b_plan[k], b, atol=1e-12)


@pytest.mark.skipif("quadprog" not in qpsolvers.available_solvers, reason="quadprog")
def test_daqp_in_the_compiled_call_and_quadprog_solve_the_same_horizon(paper):
    """Two active-set solvers, one QP: DAQP inside the compiled CasADi call and quadprog
    through qpsolvers find the same optimum."""
    ctrl, P = _horizon_at_a_tick(paper)
    x_daqp = ctrl._solve(P)
    other = MPCController(paper, replace(paper.mpc, solver="quadprog"))
    x_quadprog = other._solve(P)
    assert ctrl.failures == 0 and other.failures == 0
    np.testing.assert_allclose(x_daqp, x_quadprog, atol=1e-6)


def test_the_paper_run_completes_with_the_bands_and_r_l_held(paper, paper_run):
    """The paper's problem with ``--controller mpc``: completed, within 1.5 T* (the
    reactive run's whole-body time-optimal T*, 23.6 s: results/paper_experiment/timeopt),
    tracking within 2 cm, eq. (14) and R_L held at the paper's rates, no failed solve."""
    ctrl, _, m = paper_run
    assert m.completed and m.t_final <= 1.5 * 23.6
    assert m.max_tracking_error <= 0.02
    assert m.bound14_margin >= 0.0
    assert m.min_obstacle_clearance >= paper.field.r_l
    assert ctrl.failures == 0


def test_its_trace_counts_the_solves_and_the_tick_times(paper_run):
    ctrl, trace, m = paper_run
    f = trace.frame
    assert f["qp_solves"].is_monotonic_increasing and (f["qp_failures"] == 0).all()
    assert (f["mpc_tick_us"] > 0).all()
    assert m.solver_calls == ctrl.solves and m.solver_failures == 0


def test_a_urdf_arm_runs_under_it_too():
    ur5 = load_problem(PROBLEMS / "ur5_holonomic.toml").with_fields({"sim.t_max": 8.0})
    ctrl = MPCController(ur5)
    m = compute_metrics(simulate(ur5, controller=ctrl), ur5)
    assert m.bound14_margin >= 0.0 and m.min_obstacle_clearance >= ur5.field.r_l
    assert m.max_tracking_error <= 0.02 and ctrl.failures == 0
    assert m.s_final > 1.0  # (it moves along: the full run is in results/)


def test_a_failed_solve_falls_back_safely_and_is_counted(paper):
    """A horizon without a solution (here: the gripper measured beyond R_max by more than
    the margin) holds the base, stops the reference and the arm, and counts."""
    ctrl = MPCController(paper)
    r_b = np.array(paper.base_start)
    far = np.array([0.0, paper.bands.r_max + 0.05, 0.0])
    cmd = ctrl.base_command(0.0, r_b, far)
    np.testing.assert_array_equal(cmd.v_b, 0.0)
    arm = ctrl.arm_command(0.0, r_b, far, cmd.v_b, 1 / 65)
    assert arm.s_dot == 0.0 and arm.s_next == 0.0
    np.testing.assert_array_equal(arm.r_gb_target, far)
    assert ctrl.failures == 2 and ctrl.diagnostics()["qp_failures"] == 2.0


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("mpc.horizon", 0.0, "positive"),
        ("mpc.w_track", -1.0, ">= 0"),
        ("mpc.step", 3.0, "at most the horizon"),
        ("mpc.solver", "nosuchsolver", "installed"),
        ("mpc.horizon", 1000.0, "stages"),
    ],
)
def test_bad_mpc_settings_are_one_line_naming_the_field(paper, field, value, words):
    with pytest.raises(ProblemFileError, match=re.escape(field) + ".*" + re.escape(words)):
        paper.with_fields({field: value})


def test_a_bad_mpc_section_in_a_file_exits_2(tmp_path, capsys):
    text = (PROBLEMS / "paper_experiment.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[mpc]\nbase_lag = 0.5", "[mpc]\nbase_lag = 0.5\nhorizon = 0"))
    assert main(["run", str(bad), "--controller", "mpc", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mpc.horizon" in err[0]


def test_a_differential_base_runs_without_lateral_motion():
    """The TIAGo on its differential base under the MPC: the wheels' map and the arm's
    turning in the horizon; its axle never moves sideways, the bands and R_L hold, the
    tracking error stays within 2 cm (the first 8 s)."""
    tiago = load_problem(PROBLEMS / "tiago_differential.toml").with_fields({"sim.t_max": 8.0})
    ctrl = MPCController(tiago)
    trace = simulate(tiago, controller=ctrl)
    m = compute_metrics(trace, tiago)
    assert trace.max_lateral_speed() <= 1e-9
    assert m.bound14_margin >= 0.0 and m.min_obstacle_clearance >= tiago.field.r_l
    assert m.max_tracking_error <= 0.02 and m.s_final > 1.0
    assert np.abs(np.diff(trace.col("b_theta"))).max() <= 0.2 * (1 / 65) + 1e-9  # the turn cap


def test_on_a_differential_base_the_plan_turns_the_arm_with_the_base():
    """The TIAGo's plan (CasADi) against the same stages stepped in numpy: the wheels'
    turn rate of each stage's mean command, the heading, and the gripper carried round by
    it (``omega z x pbar``) beside the joints' motion."""
    tiago = load_problem(PROBLEMS / "tiago_differential.toml")
    ctrl, P = _horizon_at_a_tick(tiago)
    shape, c = ctrl.shape, ctrl.constants
    x = np.random.default_rng(1).uniform(-0.1, 0.1, shape.n)
    from mmopt.control.mpc.horizon import pack

    pack(P, ctrl._params)
    ctrl._keep_plan(0.0, x)
    _, _, p_plan, b_plan, th_plan = ctrl._plan
    commands = [P.c0] + [x[command_index(shape, j)] for j in range(1, shape.periods + 1)]
    p, b, th = P.p0.copy(), P.b0.copy(), P.theta0
    for k, hk in enumerate(c.h):
        cbar = sum(P.W[k, j] * commands[j] for j in range(shape.periods + 1))
        omega = P.wheels[k][1] @ cbar
        p = p + hk * (P.J @ x[stage_index(shape, k).qd] + omega * P.zp[k])
        b, th = b + hk * cbar, th + hk * omega
        np.testing.assert_allclose(p_plan[k], p, atol=1e-12)
        np.testing.assert_allclose(b_plan[k], b, atol=1e-12)
        assert th_plan[k] == pytest.approx(th, abs=1e-12)


def test_the_mpc_bound_check_skips_starts_the_arm_cannot_take():
    """On the TIAGo, some admissible states put the gripper beyond the arm: the bound
    check counts them and rolls out the others (the engine's rollouts skip them too)."""
    from mmopt.verify.mpc_loop import bound_rollouts

    tiago = load_problem(PROBLEMS / "tiago_differential.toml")
    out = bound_rollouts(tiago, rollouts=3, seed=0)
    assert out.unreachable >= 1 and out.rollouts + out.unreachable == 3
    assert out.worst_band_margin >= 0.0 and out.counterexample is None


@pytest.mark.parametrize(
    ("fields", "broken"),
    [({}, False), ({"mpc.base_lag": 0.0, "mpc.margin": 0.0}, True)],
    ids=["its-own-model", "no-lag-in-its-model"],
)
def test_the_mpc_bound_check_finds_r_l_broken_by_a_model_without_the_lag(fields, broken):
    """The MPC bound check's positive control: on infeasible_path (its path pulls the base
    at the obstacle) the MPC told its base follows commands at once, with no margin, while
    the plant lags 0.5 s, overshoots into R_L, and the check's 4 rollouts say so; with the
    file's own model (the plant's lag, a 5 mm margin) they keep R_L."""
    from mmopt.verify.mpc_loop import bound_rollouts

    problem = load_problem(PROBLEMS / "infeasible_path.toml").with_fields(fields)
    out = bound_rollouts(problem, rollouts=4, seed=0)
    assert out.rollouts == 4
    assert (out.worst_clearance_margin < -1e-3) is broken
    assert (out.counterexample is not None) is broken


@pytest.mark.slow
def test_the_mpc_trap_search_finds_the_loop_stopped_where_the_path_cannot_be_followed():
    """The MPC trap search's positive control: infeasible_path's path leaves the arm's
    reach, so the MPC's loop stops short of it from any start; both methods of a seed at
    budget 4 confirm a trap (replayed)."""
    from mmopt.verify.qp_loop import search_qp_traps_together

    problem = load_problem(PROBLEMS / "infeasible_path.toml")
    out = search_qp_traps_together(problem, 4, [0], 4, 2, "mpc")
    assert all(r.counterexample is not None for r in out.values())
