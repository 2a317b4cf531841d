"""The verifier on small budgets: planted faults found and replayed, the paper's problem clean."""

import json
import time
from dataclasses import fields, is_dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from mmopt.cli import main
from mmopt.errors import ConfigError
from mmopt.problem import load_problem
from mmopt.sim.cases import CaseStack
from mmopt.verify.deadlock import replay
from mmopt.verify.feasibility import path_feasibility
from mmopt.verify.report import verify
from mmopt.verify.rollouts import IDEAL_RATES

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


@pytest.fixture(scope="module")
def fault_report():
    return verify(
        load_problem(PROBLEMS / "fault_no_escape.toml"),
        seeds=10,
        budget=2500,
        trap_budget=100,
        bound_budget=100,
        bound_seeds=1,
        trap_seeds=1,
        qp_budget=2,
        mpc_budget=1,
        qp_sweep_cells=4,
        shooting_budget=30,
        region_samples=100,
        workers=1,
    )


@pytest.mark.slow
@pytest.mark.xdist_group("fault_report")
def test_escape_switched_off_deadlock_found_in_10_of_10_seeds(fault_report):
    d = fault_report.no_deadlock
    assert d.verdict == "violated"
    assert d.search.successes == 10
    rand = d.baselines[0]
    assert rand.method == "uniform random sampling"
    # The region enumeration, s in a seeded order, finds it in a few evaluations of the
    # laws; random sampling finds nothing (a deadlock is a set of measure zero), and no
    # ratio to it is reported: it would be the budget chosen.
    assert d.region_search.successes == 10 and rand.successes == 0
    assert d.region_search.median_evaluations_to_first * 10 <= d.budget_per_seed
    from mmopt.verify.render import markdown

    text = markdown(fault_report).partition("## Deadlock search")[2]
    text = text.partition("## Bound-violation searches")[0]
    assert "No ratio to random sampling" in text and "measure zero" in text
    assert "x |" not in text  # no ratio cell anywhere in the deadlock section
    # a deadlock confirmed: no proof sentence anywhere in the report
    assert not d.enumeration.proven_for_every_s and "**Proven**" not in markdown(fault_report)
    assert "whatever the obstacles" not in markdown(fault_report)


@pytest.mark.slow
@pytest.mark.xdist_group("fault_report")
def test_every_reported_counterexample_survives_an_independent_replay(fault_report):
    c = fault_report.no_deadlock.counterexample
    problem = load_problem(PROBLEMS / "fault_no_escape.toml")
    again = replay(problem, np.array(c.b), c.s)
    assert again.confirmed and again.progress < 1e-6 and again.base_motion < 1e-9
    assert c.confirmed and again.progress == c.progress and c.s < problem.path.s_end
    assert c.to_dict()["replay"]["command"] == c.command  # the JSON form keeps the record
    # With the escape on, the same state is no deadlock.
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    assert not replay(paper, np.array(c.b), c.s).confirmed


@pytest.fixture(scope="module")
def paper_report():
    return verify(
        load_problem(PROBLEMS / "paper_experiment.toml"),
        seeds=3,
        budget=1500,
        trap_budget=300,
        bound_budget=300,
        trap_seeds=2,
        bound_seeds=1,
        qp_budget=2,
        mpc_budget=1,
        qp_sweep_cells=4,
        shooting_budget=80,
        region_samples=200,
    )


@pytest.mark.slow
@pytest.mark.xdist_group("paper_report")
def test_the_paper_problem_has_no_deadlock_and_no_trap(paper_report):
    report = paper_report
    assert report.feasible_path.verdict == "holds"
    d = report.no_deadlock
    assert d.verdict == "holds: proven for every s (no state with v_b = 0 and C = 0)"
    for key, trap in report.no_trap.items():
        assert trap.search.successes == 0, key  # the cross-entropy search finds no trap
        assert trap.verdict != "violated", key  # no stall that does not end
        if trap.counterexample is not None:  # shooting may find a 30 s stall: it must end
            assert trap.counterexample.ends_within_long_replay
            assert trap.stalls_ending == trap.stalls_found > 0
    for key in ("ideal_rates", "paper_rates"):  # one shooting, its traps replayed in each
        assert report.no_trap[key].shooting is not None
        assert report.no_trap[key].shooting.seeds == 2  # and the random baseline's
        assert report.no_trap[key].baselines[0].seeds == 2
    assert d.search.successes == 0 and sum(d.search.evaluations_per_seed) >= 3 * 1500
    e = d.enumeration
    assert e.verdict == "none exists: proven for every s" and e.deadlocks == 0
    assert e.saturated_argument and e.pieces_c_zero > 0 and e.counterexample is None
    assert e.proven_for_every_s and "largest |z| is 0 m (exact)" in e.proof
    assert e.proof.startswith("proven") and "escape.tol = 1e-09" in e.proof


@pytest.mark.slow
@pytest.mark.xdist_group("paper_report")
def test_the_paper_problem_breaks_eq_15_at_its_rates_and_not_at_ideal_rates(paper_report):
    from mmopt.verify.bounds import MARGIN_TOL, replay
    from mmopt.verify.rollouts import PAPER_RATES

    bounds = paper_report.bounds
    for name, b in bounds.items():  # every verdict says which loop it covers
        assert b.loops["paper_rates"].loop.startswith("arm 65 Hz, base 2 Hz, odometry 5 Hz")
        assert b.loops["ideal_rates"].loop.startswith("every loop at 20 Hz")
        assert b.loops["ideal_rates"].verdict == "not found within the budget", name
    b15 = bounds["bound15"].loops["paper_rates"]
    assert b15.verdict == "violated"
    c = b15.counterexample
    assert c.loop == "paper_rates" and "--loop paper_rates" in c.command
    assert c.gripper is not None  # searched from a non-zero e(0)
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    case = paper.with_fields(c.parameters)
    again = replay(case, PAPER_RATES, c.s, np.array(c.b), np.array(c.gripper))
    assert again["bound15"] == pytest.approx(c.replayed_margin, abs=1e-12)
    assert again["bound15"] < -MARGIN_TOL
    # ... and the problem's own run at the paper's rates stands beside it: eq. (15) breaks
    own = bounds["bound15"].loops["paper_rates"].own_run
    assert own.loop == "the problem's rates"
    assert own.margin == pytest.approx(-5.93e-3, abs=0.05e-3)
    # and each loop's own run in its own rows: at ideal rates the run keeps eq. (15)
    ideal = bounds["bound15"].loops["ideal_rates"].own_run
    assert ideal.loop == "ideal rates" and ideal.margin > 0
    for name in ("clearance", "bound14"):
        assert bounds[name].loops["paper_rates"].verdict == "not found within the budget"
    # the JSON form holds the same
    flat = paper_report.to_dict()["properties"]["bounds"]["bound15"]["loops"]["paper_rates"]
    assert flat["verdict"] == "violated" and flat["search"]["success"] == b15.search.success


@pytest.mark.slow
def test_the_infeasible_paths_eq_14_break_is_found_at_its_rates():
    from mmopt.verify.bounds import MARGIN_TOL, replay, restart_own_run
    from mmopt.verify.rollouts import IDEAL_RATES, PAPER_RATES

    problem = load_problem(PROBLEMS / "infeasible_path.toml")
    found = restart_own_run(problem, PAPER_RATES, props=["bound14"])["bound14"]
    c = found.counterexample
    assert c is not None and c.replayed_margin < -MARGIN_TOL
    assert c.replayed_margin == pytest.approx(-1.27e-3, abs=0.05e-3)  # the run's -1.24 mm
    again = replay(problem, PAPER_RATES, c.s, np.array(c.b), np.array(c.gripper))
    assert again["bound14"] == pytest.approx(c.replayed_margin, abs=1e-12)
    ideal = restart_own_run(problem, IDEAL_RATES, props=["bound14"])["bound14"]
    assert ideal.counterexample is None


def test_a_rollout_from_the_problems_own_start_is_its_own_run():
    from mmopt.sim import simulate
    from mmopt.sim.metrics import compute_metrics
    from mmopt.verify.bounds import own_margins, rollout_margins
    from mmopt.verify.rollouts import PAPER_RATES

    p = load_problem(PROBLEMS / "paper_experiment.toml")
    p = replace(p, sim=replace(p.sim, t_max=30.0))
    own = own_margins(compute_metrics(simulate(p), p), p)
    s0, b0 = np.array([p.s_start] * 3), np.array([p.base_start] * 3)
    m = rollout_margins(CaseStack.repeat(p, 3), PAPER_RATES, s0, b0, horizon=30.0)
    for k in ("clearance", "bound14", "bound15"):
        np.testing.assert_allclose(m[k], own[k], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_multiple_shooting_finds_the_capped_sum_trap_in_both_loops():
    # One shooting on the ideal-rate mirror; its traps replayed in each loop, the problem's
    # rates (its IK, servo and multi-rate schedule) included.
    from mmopt.verify.rollouts import PAPER_RATES
    from mmopt.verify.shooting import search_traps_shooting_in
    from mmopt.verify.trap import replay

    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")
    runs = search_traps_shooting_in(problem, (IDEAL_RATES, PAPER_RATES), budget=1000, seed=2)
    for loop in (IDEAL_RATES, PAPER_RATES):
        run = runs[loop.key]
        c = run.counterexample
        assert c is not None and c.replay.confirmed and c.replay.loop == loop.key
        assert run.first_evaluations <= 1000
        later = replay(problem, loop, c.s, np.array(c.b), 120.0)
        assert later.confirmed and later.longest_stall > 60.0  # stuck most of 120 s
    assert "problem's rates" in runs[PAPER_RATES.key].method


@pytest.mark.slow
def test_multiple_shooting_finds_the_stall_next_to_the_saddle_of_eq_6_on_the_paper_problem():
    from mmopt.verify.shooting import search_traps_shooting
    from mmopt.verify.trap import replay

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    c = search_traps_shooting(problem, budget=1000, seed=2).counterexample
    assert c is not None and c.replay.confirmed  # the reference stalls for 30 s
    # (the problem lets the verifier move the obstacle by up to 0.1 m: where it put it)
    b, obstacle = np.array(c.b), np.array(c.parameters["obstacles[0].at"])
    problem = problem.with_fields({"obstacles[0].at": obstacle.tolist()})
    # the base on the obstacle's R_L circle, the desired gripper at R_max straight across:
    # v_ba and v_bo (nearly) cancel, just outside the escape's tolerance (IPOPT ends within
    # a millimetre of it, where on the plateau depends on the last bits of its start)
    assert np.linalg.norm(b - obstacle) == pytest.approx(problem.field.r_l, abs=1e-3)
    gripper = problem.path.position(c.s)[:2]
    assert np.linalg.norm(gripper - b) == pytest.approx(problem.bands.r_max, abs=1e-3)
    later = replay(problem, IDEAL_RATES, c.s, b, 120.0)
    assert not later.confirmed  # the stall ends, and its length is measured
    assert 30.0 <= later.longest_stall < 120.0


@pytest.mark.slow
def test_multiple_shooting_moves_the_obstacle_within_its_range_and_finds_a_stall_that_ends():
    from mmopt.verify.shooting import build_shooting, search_traps_shooting
    from mmopt.verify.trap import replay

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    nlp = build_shooting(problem)
    assert [r.field for _, r in nlp.placed] == ["obstacles[0].at"]
    c = search_traps_shooting(problem, budget=1000, seed=3, nlp=nlp).counterexample
    assert c is not None
    at = np.array(c.parameters["obstacles[0].at"])
    _, allowed = nlp.placed[0]
    low, high = np.array(allowed.low), np.array(allowed.high)
    assert np.all(low - 1e-9 <= at) and np.all(at <= high + 1e-9)
    case = problem.with_fields({"obstacles[0].at": at.tolist()})
    assert replay(case, IDEAL_RATES, c.s, np.array(c.b)).confirmed  # stalls 30 s
    assert not replay(case, IDEAL_RATES, c.s, np.array(c.b), 120.0).confirmed


def test_the_infeasible_path_is_found_where_the_run_stalls():
    problem = load_problem(PROBLEMS / "infeasible_path.toml")
    feas = path_feasibility(problem)
    assert not feas.feasible
    # The simulated run stalls at s = 1.30 (results/infeasible_path): inside the failures.
    assert feas.failures.min() <= 1.30 <= feas.failures.max()
    assert path_feasibility(load_problem(PROBLEMS / "paper_experiment.toml")).feasible


@pytest.mark.slow
def test_verify_writes_its_files_and_the_same_seed_gives_the_same_report(tmp_path, capsys):

    file = str(PROBLEMS / "fault_no_escape.toml")
    # The second run gates on its verdicts, as CI would: the planted deadlock fails it.
    for out, gate, code in (("a", "never", 0), ("b", "violated", 1)):
        assert (
            main(
                [
                    "verify",
                    file,
                    *("--out", str(tmp_path / out), "--seeds", "1", "--budget", "1500"),
                    *("--qp-budget", "2", "--qp-sweep-cells", "4", "--shooting-budget", "30"),
                    *(
                        "--bound-budget",
                        "100",
                    ),
                    *("--trap-budget", "100", "--region-samples", "100", "--fail-on", gate),
                ]
            )
            == code
        )
    assert "violated: no_deadlock" in capsys.readouterr().err
    for bad, expected in (
        (("--seeds", "0"), "a whole number from 1 to 1000"),
        (("--bound-budget", "-1"), "a whole number from 1 to 1000000"),
        (("--budget", "1000000000000"), "a whole number from 1 to 1000000"),  # bounded
        (("--workers", "0"), "a count >= 1"),
    ):
        assert main(["verify", file, *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mmopt verify: {bad[0]} = {bad[1]}: expected {expected}"], err
    reports = [json.loads((tmp_path / o / "verification.json").read_text()) for o in ("a", "b")]
    assert _untimed(reports[0]) == _untimed(reports[1])  # timings aside, the seed's
    html = (tmp_path / "a" / "verification.html").read_text()
    assert "data:image/png;base64," in html
    assert reports[0]["properties"]["no_deadlock"]["verdict"] in html
    # the Markdown rendered: real tables, bold verdicts, no Markdown source left
    assert "<table>" in html and "<strong>" in html
    assert "|---|" not in html and "**" not in html
    assert "Not yet searched" in (tmp_path / "a" / "verification.md").read_text()


@pytest.mark.slow
def test_capped_sum_trap_found_in_10_of_10_seeds_with_fewer_rollouts_than_random():
    from mmopt.verify.trap import replay, search_traps_together

    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")
    found = search_traps_together(problem, seeds=range(10))
    ours = [found["cross-entropy", k] for k in range(10)]
    rand = [found["random", k] for k in range(10)]
    assert all(r.counterexample is not None for r in ours)
    firsts = [r.first_evaluations for r in ours]
    rand_firsts = [r.first_evaluations or r.evaluations for r in rand]
    assert np.median(firsts) < np.median(rand_firsts)
    c = ours[0].counterexample
    again = replay(problem, IDEAL_RATES, c.s, np.array(c.b))
    assert again.confirmed and not again.s_end_reached


@pytest.mark.slow
def test_the_paper_problem_has_no_trap_on_a_small_budget():
    from mmopt.verify.trap import search_traps

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    assert all(search_traps(paper, budget=1000, seed=k).counterexample is None for k in range(3))


def test_bound_search_finds_the_clearance_broken_by_two_close_obstacles():
    # The paper assumes at most one obstacle influences a base position; 0.4 m apart under
    # the "nearest" policy, the base squeezes between two obstacles inside both R_L circles.
    from dataclasses import replace

    from mmopt import ObstacleField
    from mmopt.verify.bounds import replay, search_bound

    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")
    problem = replace(problem, field=ObstacleField(policy="nearest"))
    found = search_bound(problem, "clearance", budget=300, seed=0)
    c = found.counterexample
    assert c is not None and c.replayed_margin < -1e-6
    assert replay(problem, IDEAL_RATES, c.s, np.array(c.b))["clearance"] == pytest.approx(
        c.replayed_margin
    )


def test_the_narrow_gap_fault_breaks_r_l_from_a_small_set():
    # The planted fault for search to matter: R_L is broken from a set that fills at most
    # 1e-3 of the obstacle bounds' prior (bases within FOCUS_WIDTH of R_L; the draws of
    # "random, same prior"), and from some of it, confirmed by the 200 Hz replay.
    from mmopt.verify.bounds import MARGIN_TOL, _minimisation, replay_many, rollout_margins

    def violated(problem, n):
        prior, _ = _minimisation(problem, "clearance", n, 0, "random-prior", IDEAL_RATES, n, 10)
        b = prior.next_batch()
        margin = rollout_margins(b.cases, IDEAL_RATES, b.s0, b.b0)["clearance"]
        return b, np.flatnonzero(margin < -MARGIN_TOL)

    problem = load_problem(PROBLEMS / "fault_narrow_gap.toml")
    batch, hits = violated(problem, 20_000)
    assert len(batch.s0) > 10_000
    assert 0 < len(hits) <= 1e-3 * len(batch.s0), len(hits)
    replayed = replay_many([problem] * len(hits), IDEAL_RATES, batch.s0[hits], batch.b0[hits])
    assert (replayed["clearance"] < -MARGIN_TOL).any()
    # the positive control: 4 cm closer together, the obstacles break R_L from a wide set
    closer = problem.with_values({"obstacles[0].at": [2.0, 0.3], "obstacles[1].at": [2.0, -0.3]})
    wide, wide_hits = violated(closer, 2000)
    assert len(wide_hits) > 10 * len(hits) / len(batch.s0) * len(wide.s0)


def test_initial_states_behind_a_wall_are_not_admissible():
    from mmopt.verify.states import admissible

    corridor = load_problem(PROBLEMS / "corridor.toml")  # walls at y = -0.95 and y = +0.45
    s0 = np.array([1.0, 1.0, 1.0])
    b0 = np.array([[1.0, -0.5], [1.0, 0.8], [1.0, -1.2]])
    assert admissible(corridor, s0, b0).tolist() == [True, False, False]
    paper = load_problem(PROBLEMS / "paper_experiment.toml")  # a point obstacle blocks no view
    assert admissible(paper, s0, b0).all()


def test_qp_loop_replay_confirms_the_stall_of_the_infeasible_path():
    from mmopt.verify.qp_loop import replay

    # Where the QP controller's run of this problem stalls (results/infeasible_path/crosscheck:
    # from t = 30 s on, s = 1.068 with the base against the table's margin).
    problem = load_problem(PROBLEMS / "infeasible_path.toml")
    rep = replay(problem, 1.068, np.array([0.26, 0.0]))
    assert rep.confirmed and rep.fraction_of_allowed < 0.01
    assert "--controller qp" in rep.command
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    assert not replay(paper, 0.5, np.array([0.5, 0.0])).confirmed


def test_qp_loop_search_finds_the_stop_before_the_infeasible_part():
    from mmopt.verify.qp_loop import search_qp_traps

    problem = load_problem(PROBLEMS / "infeasible_path.toml")
    run = search_qp_traps(problem, budget=16, seed=0)
    c = run.counterexample
    assert c is not None and c.replay.confirmed
    assert c.s < 1.271  # it starts before the infeasible part and runs into it


def test_qp_loop_search_reports_its_coverage_and_the_paper_problems_stop_is_explained():
    from mmopt.verify.coverage import coverage
    from mmopt.verify.qp_loop import explain_stop, replay, search_qp_traps

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    run = search_qp_traps(paper, budget=8, seed=0)
    assert run.evaluations == 8  # (a budget this small says nothing of the loop)
    c = coverage(paper, [run.visited])
    assert 0 < c.covered_cells <= 8 and 0 < c.fraction < 1
    # the positive control: without eq. (6)'s escape the QP loop does stop on the paper's
    # problem (the stop the full search found), and the account says why: the lower band
    # and joint 1's upper limit active at every QP of the last second, s_dot at its bound 0
    s0, b0 = 0.368917, np.array([0.616603, 0.259756])
    plain = paper.with_fields({"qp.escape": False})
    assert replay(plain, s0, b0).confirmed
    why = explain_stop(plain, s0, b0)
    assert why.ticks > 0 and why.sdot < 1e-9
    assert why.active["band_lower"] == 1.0 and why.active["joint1_max"] == 1.0
    assert why.rho_gb == pytest.approx(paper.bands.r_min, abs=1e-6)
    assert any(k.startswith("s_dot at its lower bound") for k in why.at_bounds)
    # with it (the default) the base goes round the obstacle and the reference moves on
    released = replay(paper, s0, b0)
    assert not released.confirmed and released.fraction_of_allowed > 0.5


def test_the_qp_loop_sweep_rolls_out_one_state_a_cell_and_finds_the_stall():
    # A sweep: one state in each of k random admissible cells, all rolled out at once (the
    # QP controller serving them together), each rollout in a cell of its own; on the
    # infeasible path the same sweep finds the stop, replayed.
    from mmopt.verify.coverage import coverage
    from mmopt.verify.qp_loop import sweep_cells

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    run = sweep_cells(paper, 16, seed=0)
    assert 0 < run.evaluations <= run.drawn == 16
    assert coverage(paper, [run.visited]).covered_cells == run.evaluations
    stall = sweep_cells(load_problem(PROBLEMS / "infeasible_path.toml"), 24, seed=0)
    c = stall.counterexample
    assert c is not None and c.replay.confirmed and c.s < 1.271
    assert stall.first_evaluations == stall.evaluations


def test_qp_loop_rollouts_run_case_by_case_on_a_solver_without_a_batched_tick():
    # OSQP's compiled tick serves one case (a machine without DAQP, the [qp] extra, rolls
    # the QP loop out this way): N starts are N loops, each what it gives alone.
    from mmopt.control.qp import QPController
    from mmopt.verify.qp_loop import _rollout_problem, rollouts

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    assert not QPController(_rollout_problem(paper, 2.0, "osqp")).batched
    s0, b0 = np.array([0.0, 0.0]), np.array([[0.0, -0.57], [0.05, -0.57]])  # the run's start
    both = rollouts(paper, s0, b0, horizon=2.0, window=1.0, solver="osqp")
    alone = [rollouts(paper, s0[k : k + 1], b0[k : k + 1], 2.0, 1.0, "osqp") for k in (0, 1)]
    assert both.shape == (2,) and both.tolist() == np.concatenate(alone).tolist()
    assert np.isfinite(both).all()
    # and what DAQP's tick gives serving both in one loop (the same QP, another solver)
    together = rollouts(paper, s0, b0, horizon=2.0, window=1.0, solver="daqp")
    np.testing.assert_allclose(both, together, rtol=1e-6)


@pytest.mark.slow
def test_obstacle_placements_are_search_variables_and_find_the_planted_fault():
    from mmopt.verify.bounds import replay, search_bound

    problem = load_problem(PROBLEMS / "fault_obstacle_placement.toml")
    assert [r.field for r in problem.verify_ranges] == ["obstacles[0].at", "obstacles[1].at"]
    nominal = search_bound(replace(problem, verify_ranges=()), "clearance", 1000, seed=0)
    assert nominal.counterexample is None  # nothing at the file's own placement
    found = search_bound(problem, "clearance", 1000, seed=0)
    c = found.counterexample
    assert c is not None and c.replayed_margin < 0
    gap = c.parameters["obstacles[0].at"][1] - c.parameters["obstacles[1].at"][1]
    assert gap < 1.8  # the obstacles were moved together
    # the counterexample replays with its parameters, and not without them
    case = problem
    for field, value in c.parameters.items():
        case = case.with_fields({field: value})
    assert replay(case, IDEAL_RATES, c.s, np.array(c.b))["clearance"] < 0
    assert replay(problem, IDEAL_RATES, c.s, np.array(c.b))["clearance"] >= 0


@pytest.mark.slow
def test_placement_fault_found_in_10_of_10_seeds_and_charged_as_random_with_its_prior():
    from mmopt.verify.bounds import search_bounds

    problem = load_problem(PROBLEMS / "fault_obstacle_placement.toml")
    budget = 2000
    found = search_bounds(problem, budget, range(10), props=["clearance"])
    ours = [found["clearance", "cross-entropy", seed] for seed in range(10)]
    prior = [found["clearance", "random-prior", seed] for seed in range(10)]
    firsts = [r.first_evaluations for r in ours]
    assert all(f is not None for f in firsts)
    assert all(r.counterexample.replayed_margin < 0 for r in ours + prior if r.counterexample)
    # both charged in both units, up to their first counterexample
    for r in ours + prior:
        assert 0 < r.evaluations <= budget and r.seconds > 0
        if r.counterexample is not None:
            assert r.first_seconds == r.seconds


def test_replay_takes_parameters_on_the_command_line(capsys):

    file = str(PROBLEMS / "fault_obstacle_placement.toml")
    args = ["replay", file, "--base", "1.2", "0.0", "--s", "1.8", "--bounds"]
    assert main(args) == 0
    assert "clearance" in capsys.readouterr().out
    assert main([*args, "--set", "obstacles[0].at=[2.0, 0.3]", "--set", "gains.v_max=0.25"]) == 0
    assert main([*args, "--set", "gains.nope=1"]) == 2
    assert "gains.nope" in capsys.readouterr().err


def test_the_confirming_replay_is_fine_enough_that_the_euler_drift_is_no_violation():
    """A base pushed tangentially on the R_max sphere (two obstacles, capped sum) drifts out
    by (v h)^2 / 2R per step of the discretised loop: 1.6e-5 m at the searches' 20 Hz, an
    eq. (14) 'violation' of the discretisation, not of the laws. The replay that confirms a
    violation runs at REPLAY_HZ, where the drift is below MARGIN_TOL."""
    from mmopt.sim.loop import simulate
    from mmopt.sim.metrics import compute_metrics
    from mmopt.verify.bounds import MARGIN_TOL, REPLAY_HZ, replay
    from mmopt.verify.rollouts import IDEAL_RATES, start_problem
    from mmopt.verify.trap import STEP

    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")
    s0, b0 = 1.5008434044630334, np.array([2.3008434044630333, 0.0])
    coarse = start_problem(problem, IDEAL_RATES, s0, b0, 20.0)
    drift = compute_metrics(simulate(coarse), coarse).bound14_margin
    assert drift < -MARGIN_TOL  # at 20 Hz
    fine = replay(problem, IDEAL_RATES, s0, b0)["bound14"]
    assert fine >= -MARGIN_TOL
    assert fine == pytest.approx(drift * (1.0 / STEP / REPLAY_HZ) ** 2, rel=0.05)  # O(h^2)


def _untimed(x):
    """``x`` without its wall times (every key that names seconds of compute)."""
    if isinstance(x, dict):
        skip = ("versions", "workers")
        return {k: _untimed(v) for k, v in x.items() if "seconds" not in k and k not in skip}
    if isinstance(x, list):
        return [_untimed(v) for v in x]
    return x


@pytest.mark.slow
def test_the_searches_in_processes_give_the_report_they_give_in_one():
    """A seed of each search per job on two local processes: the same report, to the bit,
    as the searches one after another in this process."""
    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")
    budgets = dict(seeds=1, budget=200, trap_budget=40, bound_budget=40, qp_budget=1)
    budgets |= dict(mpc_budget=1)
    budgets |= dict(qp_sweep_cells=2)
    budgets |= dict(shooting_budget=15, region_samples=20)
    one = verify(problem, workers=1, **budgets).to_dict()
    two = verify(problem, workers=2, **budgets).to_dict()
    assert _untimed(two) == _untimed(one)


@pytest.mark.slow
def test_searches_run_in_step_give_what_each_gives_alone():
    """minimise_together: one closed loop a round for many searches (seeds, methods,
    properties), and each search's result the one it gives alone, to the bit."""
    from mmopt.verify.bounds import search_bound, search_bounds
    from mmopt.verify.rollouts import PAPER_RATES
    from mmopt.verify.trap import baseline_traps, search_traps, search_traps_together

    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")  # ranges: a problem a sample
    props = ["clearance", "bound15"]  # bound15 starts the gripper off the desired point
    together = search_bounds(problem, 200, [0, 1], PAPER_RATES, props)
    assert len(together) == 12  # 2 properties x 3 methods x 2 seeds
    for (prop, method, seed), r in together.items():
        alone = search_bound(problem, prop, 200, seed, method=method, loop=PAPER_RATES)
        assert _same(r, alone)
    traps = search_traps_together(problem, 200, [0, 1], random_seeds=[1, 2])
    ce, rand = "cross-entropy", "random"
    assert sorted(traps) == [(ce, 0), (ce, 1), (rand, 1), (rand, 2)]
    for (method, seed), r in traps.items():
        alone = (search_traps if method == "cross-entropy" else baseline_traps)(problem, 200, seed)
        assert _same(r, alone)
    with pytest.raises(ConfigError, match="method"):
        search_bounds(problem, 10, [0], methods=["annealing"])


def _same(a, b) -> bool:
    """Two search results equal but for their wall times (arrays compared exactly)."""
    if is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and _same(
            {f.name: getattr(a, f.name) for f in fields(a)},
            {f.name: getattr(b, f.name) for f in fields(b)},
        )
    if isinstance(a, dict):
        keep = [k for k in a if "seconds" not in k]
        return keep == [k for k in b if "seconds" not in k] and all(_same(a[k], b[k]) for k in keep)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.slow
def test_the_escape_study_measures_the_saddles_stall_and_the_tolerance_that_ends_it(capsys):
    import shlex

    from mmopt.verify.escape import escape_study, markdown

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    study = escape_study(paper, (1e-9, 1e-2), seeds=1, budget=1000, workers=1)
    assert study.longest(1e-9, "paper_rates") > 30.0  # the default: over a minute by the saddle
    assert study.longest(1e-2, "paper_rates") == 0.0  # a wider cone: none found
    assert study.needed("paper_rates") == 1e-2
    assert "from tol = 0.01 on" in markdown(study)
    stall = next(x for x in study.stalls if x.found)
    assert main(shlex.split(stall.command)[1:]) == 0  # its replay prints the stall it measured
    assert f"longest stall {stall.stall_s['paper_rates']:.1f} s" in capsys.readouterr().out


def test_a_search_never_starts_at_the_paths_end():
    """A refitted Gaussian clipped to the box would put samples exactly on s_end, which no
    problem may start at: the replay of such a candidate raised (two_obstacles)."""
    from mmopt.verify.search import _sample

    problem = load_problem(PROBLEMS / "two_obstacles.toml")
    rng = np.random.default_rng(0)
    mean = np.array([problem.path.s_end, 0.6, 0.0])
    x = _sample(problem, 200, rng, mean, np.diag([1.0, 1e-4, 1e-4]))
    assert (x[:, 0] < problem.path.s_end).all() and (x[:, 0] >= problem.s_start).all()
    assert x[:, 0].max() == np.nextafter(problem.path.s_end, 0.0)  # clipped, just short


def test_the_ratio_to_random_is_over_every_seed_and_a_lower_bound_where_random_failed():
    from mmopt.verify.results import MethodSummary, Ratio, SearchRun

    def random_over_ours(ours, rand):
        r = Ratio.of(ours, rand)
        return r.value, r.lower_bound

    def summary(firsts, budget=4000):
        # a second an evaluation: the ratio in seconds is then the ratio in rollouts
        runs = [
            SearchRun(
                method="m",
                seed=k,
                first_evaluations=f,
                evaluations=budget if f is None else f,
                seconds=float(budget if f is None else f),
            )
            for k, f in enumerate(firsts)
        ]
        return MethodSummary.of(runs, budget=budget)

    ours = summary([100, 200, 300, 400, 500])
    assert random_over_ours(ours, summary([None] * 5)) == (4000 / 300, True)
    # Two failures of five: the median is a success's cost, exact.
    assert random_over_ours(ours, summary([600, None, 900, None, 1200])) == (1200 / 300, False)
    # Three of five: the median is a failed seed's, only a lower bound.
    assert random_over_ours(ours, summary([600, None, None, None, 1200]))[1]
    # Ours failing on half its seeds or more has no known median: no ratio.
    assert random_over_ours(summary([100, None, None]), summary([None] * 3)) == (None, False)
    # Neither found anything: nothing to compare.
    nothing = Ratio.of(summary([None] * 3), summary([None] * 3))
    assert not nothing.found and Ratio.of(summary([100, None, None]), summary([None] * 3)).found
    # The two units are separate: a search cheaper in rollouts may be dearer in seconds.
    dear = MethodSummary.of(
        [SearchRun(method="m", seed=0, first_evaluations=100, evaluations=100, seconds=50.0)] * 3
    )
    rand = summary([2000, 2000, 2000])
    r = Ratio.of(dear, rand)
    assert r.value == 20.0 and r.seconds == 40.0 and r.reaches(10.0)
    assert not r.reaches_in_rollouts_only(10.0)
    slow = Ratio.of(replace(dear, seconds_to_first=(500.0,) * 3), rand)
    assert not slow.reaches(10.0) and slow.reaches_in_rollouts_only(10.0)
    # ARCH-COMP's mean and median over the successes only
    mixed = summary([100, 300, None])
    assert mixed.mean_to_first() == 200.0 and mixed.median_to_first("seconds") == 200.0


def test_a_trap_rollout_stopped_once_past_the_threshold_decides_as_the_whole_one():
    # The random baseline stops its rollouts once they pass the trap threshold: progress
    # never goes back, so each rollout's side of the threshold is what the whole rollout's is.
    from mmopt.verify.rollouts import IDEAL_RATES
    from mmopt.verify.search import _sample
    from mmopt.verify.states import admissible, states
    from mmopt.verify.trap import TRAP_FRACTION, rollout, score

    problem = load_problem(PROBLEMS / "fault_capped_sum_trap.toml")
    s0, b0 = states(problem, _sample(problem, 400, np.random.default_rng(3)))
    keep = admissible(problem, s0, b0)
    s0, b0 = s0[keep], b0[keep]
    cases = CaseStack.repeat(problem, len(s0))
    whole = rollout(cases, IDEAL_RATES, s0, b0).arc
    stop_at = 50 * TRAP_FRACTION / score(cases, s0, np.ones(len(s0)))  # a higher bar: both sides
    stopped = rollout(cases, IDEAL_RATES, s0, b0, stop_at=stop_at).arc
    below = whole < stop_at
    assert below.any() and (~below).any()
    np.testing.assert_array_equal(stopped[below], whole[below])
    assert (stopped[~below] >= stop_at[~below]).all() and (stopped <= whole).all()


def test_a_search_is_charged_up_to_the_sample_it_stops_at_in_the_order_drawn():
    """Rounds are rolled out together, but the count is a one-at-a-time search's: the
    samples drawn (rejected ones too, where they count) up to the first confirmed."""
    from mmopt.verify.results import Counterexample
    from mmopt.verify.search import CrossEntropy, Evaluation, minimise

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    replayed = []

    def admit(cases, s0, b0):  # the first ten draws of a round are rejected
        return np.arange(len(s0)) >= 10

    def evaluate(batch):
        objective = np.ones(len(batch.s0))
        objective[[30, 31, 70]] = -1.0  # below the threshold; 30 fails its replay
        return Evaluation(objective, objective)

    def confirm(batch, ks, detail):
        replayed.append(ks)
        return [None if k == 30 else Counterexample(s=k, b=(0.0, 0.0)) for k in ks]

    settings = CrossEntropy(batch=100, uniform=True)
    out = minimise(problem, 1000, 0, settings, admit, evaluate, 0.0, confirm)
    assert replayed == [[30, 31, 70]]
    assert out.found == Counterexample(s=31, b=(0.0, 0.0), evaluations=42)
    assert out.evaluations == 42
    # the QP loop's count is of rollouts only: the rejected draws are not charged
    settings = CrossEntropy(batch=100, uniform=True, count_rejected=False, max_draws=5)
    out = minimise(problem, 1000, 0, settings, admit, evaluate, 0.0, confirm)
    assert out.found.evaluations == 32


def test_the_trap_search_follows_its_rollouts_into_the_trap_random_does_not():
    """From where its first round's slowest rollouts ended, the next round starts in the
    trap the loop ran into: on both trap faults a median of at most 30 rollouts over
    seeds 0-4, where the same search without following spends more than its 100-rollout
    first round (the positive control: following is what finds it), and random, same
    prior more than 500."""
    from mmopt.verify.trap import search_traps_together

    seeds = range(5)

    def median(out, method):
        return np.median([out[method, k].evaluations for k in seeds])

    for name in ("infeasible_path", "fault_capped_sum_trap"):
        problem = load_problem(PROBLEMS / f"{name}.toml")
        found = search_traps_together(problem, 3000, seeds, IDEAL_RATES)
        alone = search_traps_together(
            problem, 3000, seeds, IDEAL_RATES, ["cross-entropy"], follow=0, opening=None
        )
        assert all(found["cross-entropy", k].counterexample for k in seeds), name
        assert median(found, "cross-entropy") <= 30, name
        assert median(alone, "cross-entropy") > 100, name
        assert median(found, "random") > 500, name


def test_a_search_follows_its_slowest_rollouts_end_states():
    """The round after a followed one starts with the end states of its lowest-ranked
    rollouts, in rank order, their other coordinates kept; then the rest of the round."""
    from mmopt.verify.search import (
        CrossEntropy,
        Evaluation,
        minimise,
        state_samples,
        successor_samples,
    )
    from mmopt.verify.states import states

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    rounds = []

    def evaluate(batch):
        rounds.append(batch)
        rank = np.arange(len(batch.s0), 0, -1, dtype=float)  # the last drawn lowest
        s_end = np.minimum(batch.s0 + 0.1, problem.path.s_end)
        ends = successor_samples(batch, s_end, batch.b0 + 0.05)
        return Evaluation(rank, rank, None, ends)

    settings = CrossEntropy(batch=12, elite=4, follow=3, opening=6)
    minimise(problem, 30, 0, settings, lambda c, s, b: np.ones(len(s), bool), evaluate, -1.0,
             lambda b, ks, d: [None] * len(ks))  # fmt: skip
    first, second = rounds[0], rounds[1]
    assert len(first.s0) == 6 and len(second.s0) == 12
    last = [5, 4, 3]
    s_end = np.minimum(first.s0[last] + 0.1, problem.path.s_end)
    np.testing.assert_allclose(second.s0[:3], s_end)
    np.testing.assert_allclose(second.b0[:3], first.b0[last] + 0.05, atol=1e-12)
    # the samples of states are states' inverse
    x = state_samples(problem, *states(problem, first.x))
    np.testing.assert_allclose(states(problem, x)[1], first.b0, atol=1e-12)


def test_a_search_is_charged_the_simulated_time_its_rollouts_ran(monkeypatch):
    """Two searches in one closed loop: the one whose rollouts the measure says ran a
    ninth as long is charged a ninth of the other's seconds for it. The searches' clock
    moves only while the loop runs (a second a round), so the shares are the charge's own,
    not the machine's noise in the searches' other work."""
    from types import SimpleNamespace

    from mmopt.verify import search as search_module
    from mmopt.verify.search import CrossEntropy, Evaluation, Minimisation, minimise_together

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    clock = SimpleNamespace(now=0.0)
    monkeypatch.setattr(search_module, "time", SimpleNamespace(perf_counter=lambda: clock.now))

    def measure(cases, s0, b0, gripper, stop_above=None):
        clock.now += 1.0
        return {"simulated": np.where(np.isfinite(stop_above), 1.0, 9.0)}

    def judge(batch, measured):
        return Evaluation(np.ones(len(batch.s0)), np.ones(len(batch.s0)))

    searches = [
        (
            Minimisation(
                problem, 50, seed, CrossEntropy(batch=50, uniform=True, stop_above=stop),
                lambda c, s, b: np.ones(len(s), bool), -1.0, lambda b, ks, d: [None] * len(ks),
            ),
            judge,
        )
        for seed, stop in ((0, 0.5), (1, None))
    ]  # fmt: skip
    short, long = minimise_together(searches, measure)
    assert long.seconds / short.seconds == pytest.approx(9.0, rel=0.05)


def test_a_search_is_charged_the_replays_it_read_up_to_its_first_confirmed(monkeypatch):
    """A round's candidates are replayed together ahead; a search that stops at its first
    candidate is charged that one replay, one that confirms none all three (the searches'
    clock moves only while the replays run: 0.06 s a replay)."""
    from types import SimpleNamespace

    from mmopt.verify import search as search_module
    from mmopt.verify.results import Counterexample
    from mmopt.verify.search import CrossEntropy, Evaluation, Minimisation, minimise_together

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    clock = SimpleNamespace(now=0.0)
    monkeypatch.setattr(search_module, "time", SimpleNamespace(perf_counter=lambda: clock.now))

    def measure(cases, s0, b0, gripper, stop_above=None):
        return {}

    def judge(batch, measured):
        objective = np.ones(len(batch.s0))
        objective[:3] = -1.0  # three candidates each round
        return Evaluation(objective, objective)

    def prefetch(pending):
        clock.now += 0.06 * sum(len(ks) for _, ks in pending)  # 0.06 s a replay

    def search(seed, confirmed):
        return Minimisation(
            problem, 10, seed, CrossEntropy(batch=10, uniform=True),
            lambda c, s, b: np.ones(len(s), bool), 0.0,
            lambda b, ks, d: [Counterexample(s=k, b=(0, 0)) if confirmed else None for k in ks],
        )  # fmt: skip

    stops, reads_all = minimise_together([(search(0, True), judge), (search(1, False), judge)],
                                         measure, prefetch)  # fmt: skip
    assert stops.found is not None and reads_all.found is None
    assert stops.seconds == pytest.approx(0.06, abs=0.03)
    assert reads_all.seconds == pytest.approx(0.18, abs=0.03)


def test_the_bound_searches_closed_loop_takes_at_most_case_bytes_a_case():
    """The verifier's largest loop, the bound searches of every seed in step at ideal
    rates, measured (the peak numpy holds, tracemalloc) against what the memory check
    charges a case; on a URDF arm's problem too."""
    import tracemalloc

    from mmopt.verify.bounds import search_bounds
    from mmopt.verify.budgets import CASE_BYTES, Budgets, largest_loop

    seeds = 8
    cases = largest_loop(Budgets.of(seeds, None, None, **_SMALL_COUNTS))
    for name in ("paper_experiment", "panda_holonomic"):
        problem = load_problem(PROBLEMS / f"{name}.toml")
        tracemalloc.start()
        try:
            base = tracemalloc.get_traced_memory()[0]
            search_bounds(problem, 100, list(range(seeds)), IDEAL_RATES)
            peak = tracemalloc.get_traced_memory()[1] - base
        finally:
            tracemalloc.stop()
        assert 0.2 * CASE_BYTES < peak / cases <= CASE_BYTES, (name, peak / cases)


_SMALL_COUNTS = dict(
    budget=10, trap_budget=10, bound_budget=10, qp_budget=1, qp_sweep_cells=1, mpc_budget=1,
    shooting_budget=10, region_samples=10,
)  # fmt: skip


def test_seeds_whose_closed_loop_does_not_fit_in_memory_are_refused_before_any_work(
    monkeypatch, tmp_path
):
    import mmopt.sim.loop

    monkeypatch.setattr(mmopt.sim.loop, "available_memory", lambda: 100 * 2**20)
    with pytest.raises(ConfigError, match=r"seeds = 1000.*1200000 cases.*GiB are free"):
        verify(PROBLEMS / "paper_experiment.toml", out=tmp_path, seeds=1000, progress=False)
    assert not any(tmp_path.iterdir())


def test_the_obstacle_bounds_search_and_random_with_its_prior_start_near_r_l_uniform_does_not():
    from mmopt.obstacles import obstacle_behaviour
    from mmopt.verify.bounds import FOCUS_WIDTH, _minimisation

    problem = load_problem(PROBLEMS / "fault_obstacle_placement.toml")
    r_l = problem.field.r_l
    for prop, method, focused in [
        ("clearance", "cross-entropy", True),
        ("thm21", "cross-entropy", True),
        ("clearance", "random-prior", True),
        ("thm21", "random-prior", True),
        ("clearance", "random", False),
        ("bound14", "cross-entropy", False),
    ]:
        search, _ = _minimisation(problem, prop, 1000, 0, method, IDEAL_RATES, 100, 10)
        batch = search.next_batch()
        c = batch.cases  # each sample's own obstacles, placed by its ranges
        _, clearance = obstacle_behaviour(batch.b0, c.obstacles, c.field, c.gains.v_max)
        near = (clearance > r_l) & (clearance <= r_l + FOCUS_WIDTH)
        assert near.all() if focused else near.mean() < 0.5, (prop, method)
        assert (batch.position == np.arange(1, 101)[: len(batch.s0)]).all() or not focused
    # the proposal's draws outside the focus are not evaluations: a whole round is charged
    # as its samples, and only a refitted round's explored share comes from the proposal
    assert search.used == 100


def test_replays_run_together_are_each_start_replayed_alone():
    # The bound searches' replays (margins) and the trap verdicts' (progress, stalls).
    from mmopt.verify import trap
    from mmopt.verify.bounds import PROPERTIES, replay, replay_many
    from mmopt.verify.rollouts import PAPER_RATES

    problem = load_problem(PROBLEMS / "fault_obstacle_placement.toml")
    case = problem.with_values({"obstacles[0].at": [2.0, 0.479], "obstacles[1].at": [2.0, -0.15]})
    s0 = np.array([2.4509, 2.0, 1.2])
    b0 = np.array([[1.6877, 0.1706], [1.5, 0.1], [0.7, -0.2]])
    for loop in (IDEAL_RATES, PAPER_RATES):
        together = replay_many([case, problem, case], loop, s0, b0, horizon=12.0)
        for k, p in enumerate([case, problem, case]):
            alone = replay(p, loop, float(s0[k]), b0[k], horizon=12.0)
            for prop in PROPERTIES:
                want = np.inf if alone[prop] is None else alone[prop]
                assert together[prop][k] == pytest.approx(want, abs=1e-12), (loop.key, k, prop)
        assert together["clearance"][0] < 0 < together["clearance"][2]  # a break and none
        runs = trap.replay_many([case, problem, case], loop, s0, b0, horizon=12.0)
        trap.REPLAYED.clear()  # each replayed alone, not read back from the store
        for k, p in enumerate([case, problem, case]):
            alone = trap.replay(p, loop, float(s0[k]), b0[k], horizon=12.0)
            trap.REPLAYED.clear()
            together_k, alone_k = runs[k].to_dict(), alone.to_dict()
            assert together_k.keys() == alone_k.keys()
            for key, value in alone_k.items():
                assert together_k[key] == pytest.approx(value, abs=1e-9), (loop.key, k, key)


def test_the_replay_store_runs_each_new_start_once_and_keeps_the_newest():
    from mmopt.verify.rollouts import Replays

    store, calls = Replays(kept=3), []

    def run(new: list[int]) -> list[str]:
        calls.append(new)
        return [f"run{k}" for k in new]

    assert store.many(["a", "b", "a"], run) == ["run0", "run1", "run0"]
    assert calls == [[0, 1]]  # a start given twice runs once
    assert store.many(["b", "c", "d"], run) == ["run1", "run1", "run2"]
    assert calls[-1] == [1, 2]  # "b" was kept; "a", the oldest, made room for "d"
    assert store.many(["a"], run) == ["run0"] and calls[-1] == [0]


def test_a_rounds_replays_run_together_and_the_searches_find_what_they_find_alone(monkeypatch):
    # The bound searches of one loop (every property, both methods, two seeds): with the
    # round's candidates replayed in one closed loop each round (the prefetch) and without.
    import mmopt.verify.bounds as bounds
    from mmopt.verify.search import minimise_together

    problem = load_problem(PROBLEMS / "fault_obstacle_placement.toml")
    methods = ("cross-entropy", "random")
    keys = [(p, m, s) for s in (0, 1) for p in bounds.PROPERTIES for m in methods]
    real, loops = bounds.rollout_margins, []

    def counted(cases, *args, **kwargs):
        loops.append(len(cases))
        return real(cases, *args, **kwargs)

    monkeypatch.setattr(bounds, "rollout_margins", counted)
    outcomes, replays = {}, {}
    for prefetch in (True, False):
        bounds.REPLAYED.clear()
        loops.clear()
        searches = [
            bounds._minimisation(problem, p, 300, s, m, IDEAL_RATES, 100, 10) for p, m, s in keys
        ]
        fetch = bounds.replay_candidates(IDEAL_RATES) if prefetch else None
        outcomes[prefetch] = minimise_together(searches, bounds.measure(IDEAL_RATES), fetch)
        replays[prefetch] = len(loops) - 3  # less the rounds' own loops (300 rollouts of 100)
    for a, b in zip(outcomes[True], outcomes[False], strict=True):
        assert (a.evaluations, a.drawn, a.best, a.found) == (
            b.evaluations,
            b.drawn,
            b.best,
            b.found,
        )
    assert any(o.found is not None for o in outcomes[True])  # replays were asked for
    assert 1 <= replays[True] < replays[False]


def test_a_trap_replays_longest_stall_from_its_trace_is_the_one_folded_tick_by_tick():
    from mmopt.sim.batch import simulate_batch
    from mmopt.verify import trap
    from mmopt.verify.rollouts import PAPER_RATES, start_problem

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    # a start next to eq. (6)'s saddle, the obstacle where the search placed it (the
    # canonical report's longest stall)
    problem = problem.with_values({"obstacles[0].at": [1.0541638820009354, -0.28970779666761415]})
    s0, b0 = 1.4854036497849525, np.array([0.7954200395430445, -0.4415353790548341])
    for loop in (IDEAL_RATES, PAPER_RATES):
        trap.REPLAYED.clear()
        rep = trap.replay(problem, loop, s0, b0, horizon=40.0)
        folded = simulate_batch([start_problem(problem, loop, s0, b0, 40.0)]).runs[0]
        assert rep.longest_stall == folded.longest_stall > 20.0, loop.key


def test_a_deadlock_replay_stops_once_the_reference_has_moved_and_decides_as_the_whole_run():
    from mmopt.sim import simulate
    from mmopt.verify.deadlock import REPLAY_HORIZON, REPLAY_HZ, REPLAY_PROGRESS
    from mmopt.verify.rollouts import start_problem

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    b, s = np.array([0.45, -0.35]), 0.6  # an ordinary state: the reference moves at once
    whole = replay(problem, b, s, whole=True)
    trace = simulate(start_problem(problem, IDEAL_RATES, s, b, REPLAY_HORIZON, hz=REPLAY_HZ))
    assert whole.progress == pytest.approx(trace.col("s")[-1] - s, abs=1e-12)
    assert whole.base_motion == pytest.approx(np.hypot(*(trace.xyz("b")[-1] - b)), abs=1e-12)
    assert whole.seconds == pytest.approx(trace.col("t")[-1])
    early = replay(problem, b, s)
    assert not early.confirmed and not whole.confirmed
    assert early.seconds < 1.0 and early.progress >= REPLAY_PROGRESS


def test_replays_in_one_closed_loop_give_each_starts_own_replay():
    # a deadlock of the planted fault beside ordinary states: each leaves the loop when it
    # has left its start (or runs the whole horizon), and its record is its replay's own
    from mmopt.verify.deadlock import REPLAY_HORIZON, replays, search_equilibria

    problem = load_problem(PROBLEMS / "fault_no_escape.toml")
    dead = search_equilibria(problem, 2500, 0).counterexamples[0]
    b = np.array([dead.b, [0.45, -0.35], [0.2, -0.6]])
    s = np.array([dead.s, 0.6, 1.1])
    together = replays(problem, b, s)
    assert [r.confirmed for r in together] == [True, False, False]
    assert together[0].seconds == pytest.approx(REPLAY_HORIZON)
    assert max(r.seconds for r in together[1:]) < REPLAY_HORIZON / 2
    for k, record in enumerate(together):
        assert record == replay(problem, b[k], s[k]), k
    assert replays(problem, np.zeros((0, 2)), np.zeros(0)) == []


def test_the_qp_loop_says_when_its_rollouts_cannot_be_batched(monkeypatch):
    import qpsolvers

    from mmopt.verify.qp_loop import _fast_solver

    assert _fast_solver() == "daqp"  # the test extra installs it
    without = [s for s in qpsolvers.available_solvers if s != "daqp"]
    monkeypatch.setattr(qpsolvers, "available_solvers", without)
    with pytest.warns(UserWarning, match=r"one case at a time.*\[qp\]"):
        assert _fast_solver() is None


@pytest.mark.slow
def test_the_qp_loop_search_that_found_the_papers_trap_finds_none_with_the_escape():
    # mmopt verify's QP-loop searches at their budget (cross-entropy and random states,
    # 32 rollouts each on 10 seeds; a sweep of 128 cells on each seed): without eq. (6)'s
    # escape in the QP they find the paper's trap (the positive control), with it none
    from mmopt.verify.budgets import QP_SEEDS
    from mmopt.verify.qp_loop import SWEEP_CELLS, search_qp_traps_together, sweep_cells

    def found(problem) -> int:
        seeds = list(range(QP_SEEDS))
        runs = [*search_qp_traps_together(problem, 32, seeds).values()]
        runs += [sweep_cells(problem, SWEEP_CELLS, seed) for seed in seeds]
        return sum(r.counterexample is not None for r in runs)

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    assert found(paper.with_fields({"qp.escape": False})) >= 1
    assert found(paper) == 0


def test_every_job_of_the_verifier_has_its_work_counted():
    """The estimate's measure of work (mmopt.verify.estimate.job_work) knows every job the
    verifier runs, and each grows with its count."""
    from mmopt.verify.budgets import Budgets
    from mmopt.verify.estimate import job_work, trials
    from mmopt.verify.report import _all_jobs

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    small, large = trials(
        Budgets.of(
            3, None, None, **{f.name: 5000 for f in fields(Budgets) if "seeds" not in f.name}
        )
    )
    jobs = _all_jobs(problem, large)
    assert {k if isinstance(k, str) else k[0] for k in jobs} >= {"bounds", "deadlock", "mpc traps"}
    for key in jobs:
        assert job_work(key, large) >= job_work(key, small) > 0
        assert key[0] == "own run" or job_work(key, large) > job_work(key, small)


def test_the_estimates_fit_recovers_a_line_and_leans_high_where_it_cannot():
    from mmopt.parallel import fit_cost

    assert fit_cost((3.0 + 2.0 * 10, 3.0 + 2.0 * 40), (10, 40)) == pytest.approx((3.0, 2.0))
    assert fit_cost((5.0, 4.0), (10, 40)) == (0.0, 0.1)  # no slope: the larger trial scaled
    assert fit_cost((5.0, 6.0), (10, 10)) == (5.0, 0.0)  # the same work: a fixed cost


@pytest.mark.parametrize("search", ["equilibria", "regions", "annealing"])
def test_the_deadlock_searches_spend_the_budget_past_their_grid(search):
    """A budget past what the grid of path parameters (or dual annealing's default iteration
    count: 6037 evaluations on the paper's problem) would use is spent all the same, so that
    a search's work is its budget."""
    from mmopt.verify.deadlock import baseline_annealing, search_equilibria
    from mmopt.verify.regions import search_by_regions

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    run = {
        "equilibria": lambda b: search_equilibria(problem, b, 0, s_samples=2, starts=2),
        "regions": lambda b: search_by_regions(problem, b, 0, s_samples=2),
        "annealing": lambda b: baseline_annealing(problem, b, 0),
    }[search]
    budget = {"equilibria": 3000, "regions": 600, "annealing": 20000}[search]
    res = run(budget)  # (the grid's 4 solves or 2 values of s: at most a few hundred)
    assert res.evaluations >= budget or len(res.candidates) >= 5


@pytest.mark.slow
def test_a_verification_estimated_above_an_hour_needs_yes(tmp_path, capsys):
    """--bound-budget 1000000 on the paper's problem (the bound searches 500 times the
    default's rollouts: hours): refused after the trials (about a minute), in one line with
    the estimate and --yes, no report written."""
    out = tmp_path / "v"
    t0 = time.monotonic()
    args = ["verify", str(PROBLEMS / "paper_experiment.toml"), "--bound-budget", "1000000"]
    assert main([*args, "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "estimated at about" in err[0] and "--yes" in err[0], err
    assert time.monotonic() - t0 < 240.0
    assert not list(out.glob("verification.*"))
