"""The QP controller: hard constraints hold on every problem; backends agree; failures are safe."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import qpsolvers

from mmopt import ConfigError, SolverFailed
from mmopt.control.qp import (
    CHECK_TOL,
    SDOT,
    VB,
    QPController,
    free_form,
    max_violation,
    solve_qp,
)
from mmopt.problem import load_problem
from mmopt.sim import simulate
from mmopt.sim.metrics import compute_metrics

#: The tests share heavy module fixtures: one xdist worker runs them all.
pytestmark = pytest.mark.xdist_group("qp_paper_run")
PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
#: Every committed problem (the QP controller drives every robot they name).
FILES = sorted(p.name for p in PROBLEMS.glob("*.toml"))
BACKENDS = [
    s
    for s in ("osqp", "daqp", "quadprog", "clarabel", "proxqp", "piqp", "highs")
    if s in qpsolvers.available_solvers
]
EXACT = next(s for s in ("daqp", "quadprog") if s in qpsolvers.available_solvers)


def run_qp(problem, record=None):
    controller = QPController(problem, record=record)
    trace = simulate(problem, controller=controller)
    return trace, compute_metrics(trace, problem), controller


@pytest.fixture(scope="module")
def paper_run():
    record: list = []
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    trace, metrics, controller = run_qp(problem, record)
    return problem, trace, metrics, controller, record


def assert_hard_constraints(problem, trace, metrics):
    tol = CHECK_TOL
    assert metrics.min_rho_gb >= problem.bands.r_min - tol
    assert metrics.max_d_gb <= problem.bands.r_max + tol
    if problem.obstacles:
        assert trace.col("clearance").min() >= problem.field.r_l - tol
    speed = np.hypot(trace.col("vb_x"), trace.col("vb_y"))
    assert speed.max() <= problem.gains.v_max + tol


def test_paper_problem_completes_within_every_hard_constraint(paper_run):
    problem, trace, metrics, controller, _ = paper_run
    assert metrics.completed
    assert metrics.solver_failures == 0 and controller.failures == 0
    assert_hard_constraints(problem, trace, metrics)


@pytest.mark.parametrize("file", [f for f in FILES if f != "paper_experiment.toml"])
def test_every_other_problem_keeps_the_hard_constraints(file):
    problem = load_problem(PROBLEMS / file)
    problem = replace(problem, sim=replace(problem.sim, t_max=min(problem.sim.t_max, 40.0)))
    trace, metrics, _ = run_qp(problem)
    assert_hard_constraints(problem, trace, metrics)


@pytest.fixture(scope="module")
def ticks(paper_run):
    record = paper_run[4]
    idx = np.linspace(0, len(record) - 1, 40).astype(int)
    return [record[i] for i in idx]


@pytest.mark.parametrize("solver", [s for s in BACKENDS if s != EXACT])
def test_every_backend_agrees_with_an_exact_dense_solver(ticks, solver):
    for build in ticks:
        exact = solve_qp(build, EXACT).x
        x = solve_qp(build, solver, eps=1e-10).x
        assert max_violation(build, x) <= 1e-6
        assert np.abs(x - exact).max() <= 1e-6, f"{solver} differs from {EXACT}"


@pytest.mark.filterwarnings("ignore::UserWarning", "ignore::PendingDeprecationWarning")
def test_osqp_at_its_default_tolerance_misses_the_gate(ticks):
    # Why the controller asks OSQP for tight tolerances and polishing: at eps 1e-3 it
    # misses the exact solution by far more than 1e-6 on recorded ticks.
    worst = 0.0
    for build in ticks:
        exact = solve_qp(build, EXACT).x
        loose = qpsolvers.solve_problem(
            build.problem, solver="osqp", eps_abs=1e-3, eps_rel=1e-3, polishing=False
        )
        worst = max(worst, np.abs(loose.x - exact).max())
    assert worst > 1e-4


def test_an_infeasible_qp_raises_with_the_problem_and_the_status(ticks):
    build = ticks[0]
    p = build.problem
    bad = qpsolvers.Problem(p.P, p.q, p.G, p.h, p.A, p.b, p.lb.copy(), p.ub.copy())
    bad.lb[SDOT], bad.ub[SDOT] = 1.0, 0.5  # lower bound above the upper: infeasible
    with pytest.raises(SolverFailed) as info:
        solve_qp(type(build)(bad, build.rows), EXACT)
    assert info.value.problem is bad and info.value.solver == EXACT
    assert "failed" in str(info.value)


def test_solver_failure_in_the_loop_falls_back_and_is_recorded(monkeypatch):
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    # The base starts on the obstacle: no admissible base velocity gets it clear of the
    # margin within one base period, so the base QP is infeasible. The recovery QP answers
    # it; without the recovery, the tick falls back.
    from mmopt import PointObstacle

    problem = replace(
        problem, obstacles=(PointObstacle((0.0, -0.57)),), sim=replace(problem.sim, t_max=3.0)
    )
    _, _, recovered = run_qp(problem)
    assert recovered.failures == 0 and recovered.recoveries > 0
    monkeypatch.setattr(QPController, "_recover", lambda self, build: None)
    trace, metrics, controller = run_qp(problem)
    assert controller.failures > 0 and metrics.solver_failures == controller.failures
    assert metrics.solver_calls == controller.solves > controller.failures
    assert "failed" in controller.last_failure
    held = trace.frame[(trace.col("t") < 0.5)]
    assert (held[["vb_x", "vb_y"]].to_numpy() == 0).all()  # the base held


def test_crosscheck_writes_its_report(tmp_path, capsys):
    from mmopt.cli import main

    problem = PROBLEMS / "paper_experiment.toml"
    short = tmp_path / "short.toml"
    short.write_text(problem.read_text().replace("t_max = 250.0", "t_max = 15.0"))
    assert main(["crosscheck", str(short), "--out", str(tmp_path / "cc"), "--quiet"]) == 0
    import json

    report = json.loads((tmp_path / "cc" / "crosscheck.json").read_text())
    assert set(report["side_by_side"]) == {"reactive", "qp", "mpc"} and not report["refused"]
    for side in report["side_by_side"].values():  # each ran, its ticks timed
        assert side["tick_median"] > 0 and side["tick_p99"] >= side["tick_median"]
    assert len(report["samples"]) == 200 and report["pointwise"]["largest"]
    for name in ("crosscheck.md", "crosscheck.html", "base_paths.png", "command_difference.png"):
        assert (tmp_path / "cc" / name).exists()
    page = (tmp_path / "cc" / "crosscheck.html").read_text()
    assert "<table>" in page and page.count("data:image/png;base64,") == 2
    import re

    md = (tmp_path / "cc" / "crosscheck.md").read_text()
    for block in re.findall(r"(?:^\|.*\n)+", md, flags=re.M):  # every table well formed:
        bars = {len(re.findall(r"(?<!\\)\|", row)) for row in block.splitlines()}
        assert len(bars) == 1, block  # each row as many cells as its header (| escaped)
    assert "| metric |" in capsys.readouterr().out


def test_a_run_whose_every_qp_tick_fails_says_so_and_exits_non_zero(tmp_path, capsys, monkeypatch):
    from mmopt.cli import main
    from mmopt.control.qp.compiled_tick import WarmOSQP
    from mmopt.control.qp.osqp_solver import OSQPSolver

    def fail(*args, **kwargs):
        raise SolverFailed(None, None, "osqp", "status: planted failure")

    solve = WarmOSQP.solve  # the compiled tick's answers refused: each tick done the
    monkeypatch.setattr(  # ordinary way, where OSQP fails
        WarmOSQP, "solve", lambda self, parts: solve(self, parts)._replace(violation=math.inf)
    )
    monkeypatch.setattr(OSQPSolver, "solve", fail)
    monkeypatch.setattr(QPController, "_recover", lambda self, build: None)
    problem = PROBLEMS / "paper_experiment.toml"
    short = tmp_path / "short.toml"
    short.write_text(problem.read_text().replace("t_max = 250.0", "t_max = 2.0"))
    args = ["run", str(short), "--controller", "qp", "--out", str(tmp_path / "o"), "--quiet"]
    assert main(args) == 1
    out, err = capsys.readouterr()
    assert "the QP solver failed on" in out
    assert err.strip().splitlines() == [err.strip()] and "failed on every tick" in err


def test_the_qp_is_built_from_its_limits_and_names_each_row_by_its_limit(ticks):
    from mmopt.control.qp import JointPositionLimit, ObstacleBarrier, SpeedPolygon, UpperBand

    base_tick = next(b for b in ticks if b.rows_of(SpeedPolygon).size)
    rows = base_tick.rows
    assert [rows[k] for k in base_tick.rows_of(ObstacleBarrier)] == ["obstacle[0]"]
    assert [rows[k] for k in base_tick.rows_of(SpeedPolygon)] == [f"speed[{k}]" for k in range(16)]
    assert len(base_tick.rows_of(JointPositionLimit)) == 12
    assert isinstance(base_tick.limit_of_row(0), UpperBand) and rows[0] == "band_upper"
    arm_tick = next(b for b in ticks if not b.rows_of(SpeedPolygon).size)
    assert not arm_tick.rows_of(ObstacleBarrier).size  # the base is held at arm ticks


def test_a_limit_of_ones_own_is_a_few_lines_and_holds_in_the_loop():
    from mmopt.control.qp import VB, Constraint, Limit, default_limits

    class SlowSideways(Limit):
        """The base's sideways speed at most 2 cm/s, at base ticks."""

        name = "slow_sideways"

        def constraint(self, state):
            if state.hold is None:
                return None
            G = np.zeros((2, 10))
            G[:, VB.start + 1] = (1.0, -1.0)
            return Constraint(G, np.array([0.02, 0.02]))

    problem = load_problem(PROBLEMS / "paper_experiment.toml").with_fields({"sim.t_max": 15.0})
    plain = simulate(problem, controller=QPController(problem))
    record: list = []
    limits = [*default_limits(problem, problem.qp, QPController(problem).puma.qd_max)]
    ctrl = QPController(problem, record=record, limits=[*limits, SlowSideways()])
    trace = simulate(problem, controller=ctrl)
    assert ctrl.failures == 0
    assert np.abs(plain.col("vb_y")).max() > 0.05  # without it the base moves sideways faster
    assert np.abs(trace.col("vb_y")).max() <= 0.02 + CHECK_TOL
    assert any("slow_sideways[1]" in b.rows for b in record)
    assert ctrl._compiled is None  # a limit without its expression: built by build_qp


def _states_of(problem, t_max):
    """Every QPState a QP controller built its QPs from, over ``t_max`` [s] of ``problem``."""
    ctrl = QPController(problem.with_fields({"sim.t_max": t_max}), compiled=False)
    states = []
    build = ctrl.build
    ctrl.build = lambda state: (states.append(state), build(state))[1]
    simulate(ctrl.problem, controller=ctrl)
    return ctrl, states


@pytest.mark.parametrize(
    "file",
    [
        "paper_experiment.toml",
        "two_obstacles.toml",
        "corridor.toml",
        "infeasible_path.toml",
        "panda_holonomic.toml",  # 7 joints, every one free
        "tiago_differential.toml",  # (v, omega) through the base map
    ],
)
def test_the_compiled_qp_is_the_objects_qp(file):
    # Two implementations of one tick's QP: the tasks' and limits' numpy methods
    # (build_qp) and their CasADi expressions compiled into one function per structure.
    # Same rows, names, blocks and numbers (to rounding), at base and arm ticks, with
    # point, wall and polygon obstacles.
    from mmopt.control.qp.build import build_qp
    from mmopt.control.qp.compiled import CompiledBuild, compilable

    ctrl, states = _states_of(load_problem(PROBLEMS / file), 3.0)
    assert compilable(ctrl.tasks, ctrl.limits)
    compiled = CompiledBuild(ctrl.tasks, ctrl.limits)
    kinds = set()
    for state in states:
        held = ctrl.held(state)
        ours, theirs = compiled(state, held), build_qp(state, ctrl.tasks, ctrl.limits, held)
        assert ours.rows == theirs.rows and ours.held == theirs.held
        assert ours.blocks == theirs.blocks
        for field in ("P", "q", "G", "h", "A", "b", "lb", "ub"):
            a, b = getattr(ours.problem, field), getattr(theirs.problem, field)
            assert a.shape == b.shape, field
            assert np.allclose(a, b, rtol=1e-12, atol=1e-12), field
        kinds.add(state.hold is None)
        # its free form, worked out along the way, is free_form's (whose rows it keeps
        # structurally: at least those with a free coefficient that is not 0)
        mine, ref = ours.free, free_form(theirs)
        assert all(a or not b for a, b in zip(mine.kept, ref.kept, strict=True))
        in_ref = np.array(ref.kept)[list(mine.kept)]
        for field in ("P", "q", "lower", "upper", "x_held"):
            assert np.allclose(getattr(mine, field), getattr(ref, field), rtol=1e-12, atol=1e-12)
        assert np.allclose(mine.G[in_ref], ref.G, rtol=1e-12, atol=1e-12)
        assert np.allclose(mine.h[in_ref], ref.h, rtol=1e-12, atol=1e-12)
        assert not np.any(mine.G[~in_ref]) and len(mine.h) == sum(mine.kept)
        assert mine.slack_set_aside == pytest.approx(ref.slack_set_aside, rel=1e-12) or (
            mine.slack_set_aside >= ref.slack_set_aside  # fewer rows set aside
        )
        assert np.array_equal(mine.free, ref.free)
    assert kinds == {True, False}  # both structures met
    # a second build of equal tasks and limits reuses the compiled functions, and its
    # blocks name its own limit objects
    again = CompiledBuild(ctrl.tasks, ctrl.limits)
    held = ctrl.held(states[0])
    assert again(states[0], held).blocks[0][0] is ctrl.limits[0]


def test_the_controller_compiles_its_qp_and_runs_as_the_objects_do():
    problem = load_problem(PROBLEMS / "two_obstacles.toml").with_fields({"sim.t_max": 10.0})
    fast = QPController(problem)
    assert fast._compiled is not None
    plain = simulate(problem, controller=QPController(problem, compiled=False))
    trace = simulate(problem, controller=fast)
    for column in ("g_x", "g_y", "b_x", "b_y", "s"):
        assert np.abs(trace.col(column) - plain.col(column)).max() <= 1e-9, column


@pytest.mark.parametrize("solver", ["osqp", "daqp"])
@pytest.mark.parametrize("name", ["infeasible_path", "corridor"])  # a polygon; walls
def test_the_compiled_tick_takes_walls_and_polygons_as_the_ordinary_path_does(name, solver):
    # their distances come as 0-d arrays (a point's as a float): one case, the tick compiled
    if solver not in qpsolvers.available_solvers:
        pytest.skip(f"{solver} not installed")
    problem = load_problem(PROBLEMS / f"{name}.toml")
    problem = problem.with_fields({"sim.t_max": 3.0, "qp.solver": solver})
    fast = QPController(problem)
    trace = simulate(problem, controller=fast)
    assert fast.compiled_ticks == fast.solves > 0
    plain = simulate(problem, controller=QPController(problem, compiled=False))
    for column in ("g_x", "g_y", "b_x", "b_y", "s"):
        assert np.abs(trace.col(column) - plain.col(column)).max() <= 1e-9, column


def test_osqp_kept_warm_agrees_with_an_exact_solver_and_keeps_one_solver_per_structure(
    paper_run, ticks
):
    from mmopt.control.qp.osqp_solver import OSQPSolver

    warm = OSQPSolver()
    for build in ticks:
        res = warm.solve(build)
        assert max_violation(build, res.x) <= CHECK_TOL
        assert np.abs(res.x - solve_qp(build, EXACT).x).max() <= 1e-6
        assert res.iterations > 0 and res.solve_time > 0
    assert len(warm._structures) == 2  # base ticks and arm ticks, each set up once
    # the run's own solver did the same, and its trace shows OSQP's iterations and time
    _, trace, _, controller, _ = paper_run
    assert len(controller._warm._structures) == 2
    assert trace.col("qp_iterations").min() >= 1 and trace.col("qp_solve_us").max() > 0


def test_the_osqp_tick_compiled_up_to_the_solve_runs_as_the_ordinary_path(paper_run):
    # Kinematics and QP in one compiled call, OSQP's data in its own order, then a warm
    # osqp.OSQP per structure: the same run as the recorded (ordinary) one, OSQP's own
    # iterations and time in the trace.
    problem, ordinary, _, _, _ = paper_run
    problem = problem.with_fields({"sim.t_max": 20.0})
    trace, metrics, controller = run_qp(problem)
    assert controller.compiled_ticks == controller.solves > 0 and metrics.solver_failures == 0
    assert len(controller._tick.warm) == 2  # base ticks and arm ticks, each set up once
    assert trace.col("qp_iterations").min() >= 1 and trace.col("qp_solve_us").min() > 0
    n = len(trace.col("t"))
    for column in ("g_x", "g_y", "b_x", "b_y", "s"):
        gap = np.abs(trace.col(column) - ordinary.col(column)[:n]).max()
        assert gap <= 1e-9, f"{column} departs from the ordinary path by {gap:.3g}"


@pytest.mark.parametrize(("joints", "theta"), [(6, None), (7, 0.4)])  # the Puma; a TIAGo-like
@pytest.mark.parametrize("n_obstacles", [0, 2])
@pytest.mark.parametrize("hold", [None, 0.5])
def test_one_cases_inputs_are_packed_in_the_order_the_compiled_tick_takes_them(
    hold, n_obstacles, joints, theta
):
    from mmopt.control.qp.compiled_tick import _inputs, _pack

    rng = np.random.default_rng(3)
    offsets = [(float(rng.normal()), rng.normal(size=2)) for _ in range(n_obstacles)]
    parts = [rng.normal(size=k) for k in (3, 3, 3, 2, 2, joints)]
    escape = None if hold is None else rng.normal(size=2)
    inputs = (0.1, hold, *parts, theta, offsets, 0.2, 1.3, escape)
    flat = [np.atleast_1d(p) for p in _inputs(*inputs)]
    arg = np.full(sum(len(p) for p in flat), np.nan)
    _pack(arg, inputs)
    assert np.array_equal(arg, np.concatenate(flat))


@pytest.mark.skipif("daqp" not in qpsolvers.available_solvers, reason="daqp not installed")
def test_daqp_called_directly_agrees_with_another_exact_solver_and_warm_starts(ticks):
    from mmopt.control.qp.daqp_solver import DAQPSolver

    other = next((s for s in ("quadprog", "clarabel") if s in qpsolvers.available_solvers), "osqp")
    direct = DAQPSolver()
    iterations = []
    for build in ticks:
        res = direct.solve(build)
        assert max_violation(build, res.x) <= 1e-9  # an active set's answer, to rounding
        assert np.abs(res.x - solve_qp(build, other).x).max() <= 1e-6
        assert not res.fallback and res.solve_time > 0
        iterations.append(res.iterations)
    assert len(direct._structures) == 2  # base ticks and arm ticks
    # warm: the last tick's active set of the structure is where the next solve starts
    cold = [DAQPSolver().solve(b).iterations for b in ticks]
    assert sum(iterations) < sum(cold)


@pytest.mark.skipif("daqp" not in qpsolvers.available_solvers, reason="daqp not installed")
def test_the_controller_on_daqp_runs_the_paper_problem_within_its_constraints(paper_run):
    problem, osqp_trace, _, _, _ = paper_run
    problem = problem.with_fields({"qp.solver": "daqp", "sim.t_max": 30.0})
    trace, metrics, controller = run_qp(problem)
    assert metrics.solver_failures == 0 and controller.failures == 0
    assert_hard_constraints(problem, trace, metrics)
    # every tick answered by the compiled tick (kinematics, QP and CasADi's DAQP in one
    # call), which reports its evaluation's time and no iterations
    assert controller.compiled_ticks == controller.solves > 0
    assert trace.col("qp_iterations").max() == -1 and trace.col("qp_solve_us").min() > 0
    n = len(trace.col("t"))  # the same run as OSQP's over its first 30 s
    for column in ("g_x", "g_y", "b_x", "s"):
        gap = np.abs(trace.col(column) - osqp_trace.col(column)[:n]).max()
        assert gap <= 1e-5, f"{column} departs from the OSQP run by {gap:.3g}"
    # and the same run as the ordinary path's (the QP built, DAQP called from Python)
    ordinary = QPController(problem, compiled=False)
    plain = simulate(problem, controller=ordinary)
    assert ordinary.compiled_ticks == 0 and trace.col("qp_iterations").size == plain.col("t").size
    assert plain.col("qp_iterations").min() >= 0
    for column in ("g_x", "g_y", "b_x", "b_y", "s"):
        gap = np.abs(trace.col(column) - plain.col(column)).max()
        assert gap <= 1e-9, f"{column} departs from the ordinary path by {gap:.3g}"


def test_the_free_form_is_the_qp_over_the_variables_a_tick_leaves_free(ticks):
    # The held variables substituted: the free form's optimum, expanded, is the full QP's
    # (both solved exactly), and a row left without a free variable is set aside, its
    # constant checked.
    arm_ticks = 0
    for build in ticks:
        free = free_form(build)
        assert set(free.free).isdisjoint(build.held) and len(free.free) + len(build.held) == 10
        arm_ticks += len(free.free) == 4
        p = qpsolvers.Problem(free.P, free.q, free.G, free.h, lb=free.lower, ub=free.upper)
        y = qpsolvers.solve_problem(p, solver=EXACT).x
        x = free.expand(y)
        assert np.array_equal(x[list(build.held)], build.problem.b)
        assert np.abs(x - solve_qp(build, EXACT).x).max() <= 1e-9
        assert len(free.h) == sum(free.kept) < len(build.problem.h)  # the wrist joints' rows
        assert free.slack_set_aside >= 0.0
    assert arm_ticks > 0
    build = ticks[-1]
    p = build.problem
    wrist = build.rows.index("joint4_max")  # a row of a held variable only
    h = p.h.copy()
    h[wrist] = -1.0
    broken = type(build)(
        qpsolvers.Problem(p.P, p.q, p.G, h, p.A, p.b, p.lb, p.ub),
        build.rows,
        build.blocks,
        build.held,
    )
    assert free_form(broken).slack_set_aside == -1.0
    from mmopt.control.qp.osqp_solver import OSQPSolver

    with pytest.raises(SolverFailed, match="held variables"):
        OSQPSolver().solve(broken)
    if "daqp" in qpsolvers.available_solvers:
        from mmopt.control.qp.daqp_solver import DAQPSolver

        with pytest.raises(SolverFailed, match="'daqp' failed: exit flag -1"):
            DAQPSolver().solve(broken)


def test_the_warm_osqps_gathered_data_are_the_free_forms_in_osqps_order(ticks):
    # Two ways to OSQP's numbers: the free form (readable) and the per-structure gather
    # the controller uses (fast); they must be the same numbers.
    from mmopt.control.qp.build import FreeIndex, kept_rows
    from mmopt.control.qp.osqp_solver import WarmStructure, osqp_form

    for build in ticks:
        free = free_form(build)
        P, q, A, low, up = osqp_form(free)
        st = WarmStructure(build, FreeIndex(build, kept_rows(build)), {"verbose": False})
        Px, q2, Ax, low2, up2 = st.data(build)
        n = P.shape[0]
        upper = [P[i, j] for j in range(n) for i in range(j + 1)]  # CSC: by column
        np.testing.assert_allclose(Px, upper, rtol=0, atol=1e-15)
        np.testing.assert_allclose(Ax, A.T.ravel(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(q2, q, rtol=1e-14, atol=1e-15)
        assert np.array_equal(low2, low)
        np.testing.assert_allclose(up2, up, rtol=1e-14, atol=1e-15)


def test_an_inaccurate_osqp_answer_is_solved_again_at_the_tight_tolerance(ticks):
    from mmopt.control.qp.osqp_solver import OSQPSolver

    loose = OSQPSolver(eps=1e-3, polishing=False)  # ADMM alone misses the 1e-6 gate
    results = [loose.solve(b) for b in ticks]
    assert sum(r.fallback for r in results) > 0
    for build, r in zip(ticks, results, strict=True):
        assert max_violation(build, r.x) <= CHECK_TOL


def test_osqps_primal_residual_bounds_how_far_its_answer_breaks_the_qp(ticks):
    # The warm OSQP checks an answer by OSQP's own residual ||A y - z||, z in [l, u];
    # row by row it is at least the answer's violation. Unpolished ADMM at a loose
    # tolerance leaves residuals to compare (polished answers are exact to rounding).
    from mmopt.control.qp.build import FreeIndex, kept_rows
    from mmopt.control.qp.osqp_solver import WarmStructure, osqp_form

    settings = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False, "verbose": False}
    broken = 0
    for build in ticks:
        st = WarmStructure(build, FreeIndex(build, kept_rows(build)), settings)
        res = st.solver.solve(raise_error=False)
        _, _, A, low, up = osqp_form(free_form(build))
        Ay = A @ res.x
        worst = max(0.0, float(np.maximum(Ay - up, low - Ay).max()))
        assert worst <= res.info.prim_res * (1 + 1e-9) + 1e-15
        broken += worst > 1e-9
    assert broken > 0  # the bound was tested on answers that do break a row


def _outside_cases():
    """A base start inside an obstacle's R_L, and a base boxed in by four walls within
    R_L plus the controller's margin: states outside the QP's constraints."""
    p = load_problem(PROBLEMS / "paper_experiment.toml")
    x, y = p.base_start
    inside = [{"kind": "point", "at": [x + 0.2, y]}]
    corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    walls = [
        {
            "kind": "segment",
            "from": [x + 0.45 * a[0], y + 0.45 * a[1]],
            "to": [x + 0.45 * b[0], y + 0.45 * b[1]],
        }
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True)
    ]
    with pytest.warns(UserWarning, match="within its R_L"):
        first = p.with_fields({"obstacles": inside, "verify": {}, "sim.t_max": 8.0})
    return {
        "inside R_L": first,
        "boxed in": p.with_fields({"obstacles": walls, "verify": {}, "sim.t_max": 8.0}),
    }


def _time_to(trace, clearance: float) -> float:
    t, c = trace.col("t"), trace.col("clearance")
    return float(t[np.argmax(c >= clearance)]) if (c >= clearance).any() else np.inf


@pytest.mark.parametrize("solver", ["osqp", *(["daqp"] if "daqp" in BACKENDS else [])])
def test_a_state_outside_the_constraints_is_recovered_at_least_as_fast_as_the_reactive_law(
    solver,
):
    # (on DAQP, the compiled tick finds no answer there and the tick is done the ordinary
    # way, recovery QP included)
    cases = {k: v.with_fields({"qp.solver": solver}) for k, v in _outside_cases().items()}
    # inside an obstacle's R_L (0.2 m from it): R_L regained, and sooner than the laws do
    problem = cases["inside R_L"]
    ctrl = QPController(problem)
    qp, reactive = simulate(problem, controller=ctrl), simulate(problem)
    assert ctrl.failures == 0 and ctrl.recoveries > 0
    assert qp.col("qp_recoveries")[-1] == ctrl.recoveries  # the trace marks recovery ticks
    t_qp, t_rx = _time_to(qp, problem.field.r_l), _time_to(reactive, problem.field.r_l)
    assert t_qp <= t_rx < np.inf  # measured: 0.92 s against the laws' 1.48 s
    # boxed in by four walls 0.45 m away (inside R_L + margin, outside R_L): no longer
    # held still; the base moves, within R_L of no wall
    problem = cases["boxed in"]
    ctrl = QPController(problem)
    qp = simulate(problem, controller=ctrl)
    assert ctrl.failures == 0 and ctrl.recoveries > 0
    assert qp.col("clearance").min() >= problem.field.r_l
    assert qp.col("s")[-1] > 0.05  # the reference advanced


def test_the_recovery_qp_is_the_qp_where_the_qp_has_a_solution(ticks):
    from mmopt.control.qp.recovery import recovery_qp

    for build in ticks[::5]:
        relaxed, _ = recovery_qp(build)
        x = solve_qp(relaxed, EXACT).x
        assert np.abs(x[:10] - solve_qp(build, EXACT).x).max() <= 1e-6  # an exact penalty
        assert np.all(x[10:] <= 1e-8)  # no slack taken


def test_the_obstacle_margin_is_the_controllers_own_assumption_not_the_plants_truth():
    from mmopt.control.qp import obstacle_margin

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    assert paper.qp.base_lag == paper.sim.base_lag == 0.5  # the file assumes what it simulates
    margin = obstacle_margin(paper)
    v = paper.gains.v_max
    assert margin == pytest.approx(v / paper.rates.odometry_hz + 2.0 * v * 0.5)
    # the plant changes, the controller's assumption does not: nor does its margin
    plant = paper.with_fields({"sim.base_lag": 0.0, "sim.odometry_noise": 0.01})
    assert obstacle_margin(plant) == margin
    assumed = paper.with_fields({"qp.base_lag": 0.0, "qp.odometry_noise": 0.01})
    assert obstacle_margin(assumed) == pytest.approx(v / paper.rates.odometry_hz + 0.03)
    with pytest.raises(ConfigError, match=r"qp\.base_lag"):
        paper.with_fields({"qp.base_lag": -1.0})


def test_the_upper_bands_closed_form_spectral_norm_is_the_svds():
    from mmopt.control.qp.limits import spectral_norm

    rng = np.random.default_rng(7)
    cases = [rng.normal(size=(3, 6)) * rng.uniform(0.0, 3.0, (3, 1)) for _ in range(500)]
    rank_one = np.outer([1.0, 2.0, -1.0], rng.normal(size=6))
    twice = rng.normal(size=(3, 6))
    twice[2] = twice[1]  # a repeated singular value's neighbourhood
    cases += [np.zeros((3, 6)), np.eye(3, 6), rank_one, twice]
    for J in cases:
        assert spectral_norm(J) == pytest.approx(np.linalg.norm(J, 2), rel=1e-12, abs=1e-15)
    # its CasADi expression (the compiled QP's), on the same cases
    import casadi as ca

    from mmopt.control.qp.limits import spectral_norm_expr

    J_sym = ca.SX.sym("J", 3, 6)
    norm = ca.Function("norm", [J_sym], [spectral_norm_expr(J_sym)])
    for J in cases:
        assert float(norm(J)) == pytest.approx(np.linalg.norm(J, 2), rel=1e-12, abs=1e-15)


class _Path:
    """Each case's path parameter and base at every arm tick (an engine observer)."""

    def __init__(self, n):
        self.rows = [[] for _ in range(n)]

    def tick(self, tick):
        for j, k in enumerate(tick.idx):
            self.rows[k].append(
                (tick.t, tick.s[j], *tick.b[j], tick.diagnostics["qp_recoveries"][j])
            )

    def finish(self, finish):
        pass


@pytest.mark.skipif("daqp" not in BACKENDS, reason="daqp not installed")
def test_the_qp_controller_serves_n_cases_at_once_as_it_serves_each_alone():
    # The loop's N cases through one QP controller (its compiled tick mapped over them,
    # each case's joints its own, a case the compiled tick cannot answer done the
    # ordinary way, recovery included) are N runs of one case each, to rounding; cases
    # that end leave the controller's per-case state with them.
    from mmopt.sim.cases import CaseStack
    from mmopt.sim.engine import Start, run

    problem = _outside_cases()["inside R_L"].with_fields({"qp.solver": "daqp", "sim.t_max": 6.0})
    s0 = np.array([0.0, 0.0, 0.3, 2.9])  # the last ends within the horizon
    offsets = np.array([[0.0, 0.0], [0.0, -0.05], [0.1, 0.05], [-0.05, 0.0]])
    starts = problem.path.position(s0)[:, :2] + np.array(problem.base_start) + offsets
    n = len(s0)
    together, ctrl = _Path(n), QPController(problem)
    end = run(
        CaseStack.of([problem]).take(np.zeros(n, dtype=int)),
        Start(s0, starts),
        controller=ctrl,
        observers=[together],
    )
    assert end.completed.tolist() == [False, False, False, True]
    assert ctrl._batch is not None and ctrl.compiled_ticks > 0
    _assert_each_alone(problem, s0, starts, together)
    recovered = sum(rows[-1][4] > 0 for rows in together.rows)
    assert recovered >= 1  # the start inside R_L needed the recovery QP
    # its cases are one run's: another run of its own is refused, saying why
    with pytest.raises(ValueError, match="one controller per run"):
        run(CaseStack.of([problem]).take([0, 0]), Start(s0[:2], starts[:2]), controller=ctrl)


@pytest.mark.parametrize("solver", ["osqp", *(["daqp"] if "daqp" in BACKENDS else [])])
@pytest.mark.parametrize("name", ["panda_holonomic", "tiago_differential"])
def test_the_compiled_tick_of_a_urdf_arm_and_a_differential_base_is_the_ordinary_path(name, solver):
    # The tick compiled with the arm's damped least-squares estimate, its frame Jacobian
    # and (the TIAGo) the heading's base map in it, against the controller building and
    # solving each QP from its numpy state (every QP recorded: no compiled tick).
    problem = load_problem(PROBLEMS / f"{name}.toml")
    problem = problem.with_fields({"sim.t_max": 15.0, "qp.solver": solver})
    fast = QPController(problem)
    trace = simulate(problem, controller=fast)
    plain = simulate(problem, controller=QPController(problem, record=[]))
    assert fast.compiled_ticks == fast.solves > 0 and fast.failures == 0
    for column in ("g_x", "g_y", "g_z", "b_x", "b_y", "b_theta", "s"):
        gap = np.abs(trace.col(column) - plain.col(column)).max()
        assert gap <= 1e-7, f"{column} departs from the ordinary path by {gap:.3g}"


@pytest.mark.skipif("daqp" not in BACKENDS, reason="daqp not installed")
def test_a_differential_urdf_robots_cases_are_served_at_once_as_each_alone():
    from mmopt.sim.cases import CaseStack
    from mmopt.sim.engine import Start, run

    problem = load_problem(PROBLEMS / "tiago_differential.toml")
    problem = problem.with_fields({"qp.solver": "daqp", "sim.t_max": 8.0})
    s0 = np.array([0.0, 0.1, 0.2])
    starts = np.array(problem.base_start) + np.array([[0.0, 0.0], [0.05, 0.0], [0.0, -0.05]])
    starts += problem.path.position(s0)[:, :2] - problem.path.position(0.0)[:2]
    together, ctrl = _Path(3), QPController(problem)
    run(
        CaseStack.of([problem]).take([0, 0, 0]),
        Start(s0, starts),
        controller=ctrl,
        observers=[together],
    )
    assert ctrl._batch is not None and ctrl.compiled_ticks > 0
    _assert_each_alone(problem, s0, starts, together)


def _assert_each_alone(problem, s0, starts, together):
    """Each case of a run served at once (``together``'s rows) is its run alone, to 1e-9."""
    from mmopt.sim.cases import CaseStack
    from mmopt.sim.engine import Start, run

    for k in range(len(s0)):
        alone = _Path(1)
        one = replace(problem, base_start=tuple(starts[k]), s_start=float(s0[k]))
        run(
            CaseStack.of([one]),
            Start(s0[k : k + 1], starts[k : k + 1]),
            controller=QPController(one),
            observers=[alone],
        )
        a, b = np.array(together.rows[k]), np.array(alone.rows[0])
        assert a.shape == b.shape
        assert np.abs(a - b).max() <= 1e-9, f"case {k} departs by {np.abs(a - b).max():.3g}"


def test_the_qp_escape_asks_the_base_along_the_obstacle_only_where_the_loop_has_stalled():
    # eq. (6) in the QP: at a base tick after a stalled base period with the base at an
    # obstacle's barrier, the row t . v_b >= kappa V_max, t the obstacle's tangent on the
    # side the path runs; a zero row otherwise; none with [qp] escape off
    from mmopt.control.qp import EscapeSpeed

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    ctrl = QPController(problem)
    (ob,) = problem.obstacles
    hold, v = 1.0 / problem.rates.base_hz, problem.gains.v_max
    b = np.array(ob.at) + 0.6 * np.array([-0.8, 0.6])  # 0.6 m from it, up the path
    at = ob.offset(b)
    gap = float(at.distance) - problem.field.r_l - ctrl._margin
    assert 0.0 < gap < v * hold  # within a base period's travel of its barrier
    offsets = ((at.distance, at.away[:2]),)
    dr_ds = np.array([1.0, 0.0, 0.0])  # the path runs +x
    t = ctrl._escape(dr_ds, b, offsets, hold, 0.0)
    assert np.isclose(np.linalg.norm(t), 1.0) and abs(t @ at.away[:2]) < 1e-12
    assert t @ dr_ds[:2] > 0.5  # the side the path runs
    assert not ctrl._escape(dr_ds, b, offsets, hold, 0.01).any()  # not stalled
    far = b - np.array([1.0, 0.0])
    assert not ctrl._escape(dr_ds, far, ctrl._offsets(far, hold), hold, 0.0).any()
    assert ctrl._escape(dr_ds, b, offsets, None, 0.0) is None  # arm ticks
    off = QPController(problem.with_fields({"qp.escape": False}))
    assert not any(isinstance(lim, EscapeSpeed) for lim in off.limits)
    assert off._escape(dr_ds, b, offsets, hold, 0.0) is None
    # the row holds at the QP's optimum, the base at kappa V_max along t at least
    state = ctrl._state(0.4, b, np.array([0.55, 0.0, 0.0]), np.zeros(3), 1 / 65, hold, t)
    build = ctrl.build(state)
    assert len(build.rows_of(EscapeSpeed)) == 1
    x = solve_qp(build, EXACT).x
    assert x[VB] @ t >= problem.escape.kappa * v - 1e-9


def test_the_escape_direction_of_n_bases_is_each_ones():
    # the batched form (the compiled tick serving N cases) against one base at a time,
    # with two obstacles: the nearest one's tangent where it applies, zeros elsewhere
    problem = load_problem(PROBLEMS / "two_obstacles.toml")
    ctrl, hold = QPController(problem), 1.0 / problem.rates.base_hz
    bases = np.array([[0.5, 0.0], [1.0, 0.3], [2.0, -0.4], [1.3, -0.2]])
    dr_ds = np.tile([1.0, 0.0, 0.0], (len(bases), 1))
    since = np.array([0.0, 0.0, 0.0, 0.01])  # the last one has not stalled
    many = ctrl._escape(dr_ds, bases, ctrl._offsets(bases, hold), hold, since)
    for k, b in enumerate(bases):
        one = ctrl._escape(dr_ds[k], b, ctrl._offsets(b, hold), hold, since[k])
        assert np.array_equal(one, many[k]), k
    assert np.abs(many).sum() > 0 and not many[3].any()
