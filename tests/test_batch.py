"""N cases run together in the one closed loop against each case run alone in it, case by
case, tick by tick, to 1e-9: the cases stacked in one loop do not leak into each other (both
sides are :func:`mmopt.sim.engine.run`; the loop itself is checked against independent
reference traces in ``tests/test_engine_reference.py``)."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mmopt import ConfigError
from mmopt.obstacles import PointObstacle
from mmopt.params import Bands
from mmopt.problem import RobotSettings, load_problem
from mmopt.sim import simulate
from mmopt.sim.batch import TRACE_ONLY_METRICS, family_key, simulate_batch
from mmopt.sim.metrics import compute_metrics

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
TOL = 1e-9


def _short(problem, x1=0.6, t_max=40.0):
    """The problem until ``t_max``, on the first ``x1`` metres of its sinusoid if given."""
    path = problem.path if x1 is None else replace(problem.path, x1=x1)
    return replace(problem, path=path, sim=replace(problem.sim, t_max=t_max))


def _variants(problem):
    """Cases of one family that differ in every numeric parameter the batch stacks."""
    g, s = problem.gains, problem.sim
    yield problem
    yield replace(problem, gains=replace(g, v_max=0.27, v0=0.07, gamma=0.09))
    yield replace(problem, base_start=(0.04, -0.61), escape=replace(problem.escape, kappa=0.3))
    yield replace(problem, bands=Bands(0.38, 0.47, 0.55, 0.65, 0.71, 0.79))
    yield replace(problem, sim=replace(s, base_lag=s.base_lag * 1.7, seed=s.seed + 5))
    if problem.obstacles and isinstance(problem.obstacles[0], PointObstacle):
        ob = PointObstacle((problem.obstacles[0].at[0] - 0.55, problem.obstacles[0].at[1] - 0.1))
        yield replace(problem, obstacles=(ob, *problem.obstacles[1:]))


def _agree(cases):
    """Every case's trace and metrics run together equal its run alone, to TOL."""
    result = simulate_batch(cases, record=True)
    assert (result.metrics["status"] == "ok").all()
    for case, batch_trace, (_, row) in zip(
        cases, result.traces, result.metrics.iterrows(), strict=True
    ):
        frame = batch_trace.frame
        trace = simulate(case)
        assert len(trace) == len(frame), case.name
        for col in frame.columns:
            np.testing.assert_allclose(
                frame[col].to_numpy(), trace.col(col), rtol=0, atol=TOL, err_msg=col
            )
        scalar = compute_metrics(trace, case).to_dict()
        for key, value in scalar.items():
            if key in TRACE_ONLY_METRICS:
                assert row[key] is None  # the batch keeps no trace
                continue
            got = row[key]
            if value is None:
                assert got is None or (isinstance(got, float) and math.isnan(got)), key
            else:
                assert got == pytest.approx(value, abs=TOL), key
    return result


def test_paper_family_run_together_agrees_with_each_case_alone():
    paper = _short(load_problem(PROBLEMS / "paper_experiment.toml"))
    cases = list(_variants(paper))
    result = _agree(cases)
    m = result.metrics
    assert m["completed"].all()  # every case finished, at different times
    assert m["t_final"].nunique() > 1


@pytest.mark.slow
def test_full_paper_run_together_agrees_with_each_case_alone():
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    result = _agree([paper, replace(paper, gains=replace(paper.gains, v_max=0.24))])
    assert result.metrics["completed"].all()


@pytest.mark.parametrize(
    "name, change",
    [
        ("corridor", {}),  # walls (segments)
        ("two_obstacles", {}),
        ("fault_capped_sum_trap", {}),  # the capped-sum policy
        ("paper_experiment", {"servo": "pd", "noise": 0.004, "accel": 0.4}),
        ("paper_experiment", {"arm": "ideal", "velocity": True}),
    ],
)
def test_other_families_run_together_agree_with_each_case_alone(name, change):
    problem = _short(load_problem(PROBLEMS / f"{name}.toml"), x1=None, t_max=12.0)
    if "servo" in change or "arm" in change:
        problem = replace(
            problem,
            robot=RobotSettings(
                arm=change.get("arm", "puma560"), servo=change.get("servo", "exact")
            ),
        )
    if "noise" in change:
        problem = replace(
            problem,
            sim=replace(
                problem.sim, odometry_noise=change["noise"], base_accel_max=change["accel"]
            ),
        )
    if change.get("velocity"):
        problem = problem.with_ideal_rates(200.0)
    _agree(list(_variants(problem))[:4])


def test_a_case_the_arm_cannot_start_is_an_error_row_and_the_others_run():
    paper = _short(load_problem(PROBLEMS / "paper_experiment.toml"), t_max=5.0)
    far = replace(paper, base_start=(-2.0, -2.0))  # 2.6 m from the gripper start
    m = simulate_batch([paper, far, paper]).metrics
    assert m["status"].tolist() == ["ok", "error", "ok"]
    assert "cannot reach the gripper start" in m.loc[1, "error"]
    assert m.loc[0, "t_final"] == m.loc[2, "t_final"]


def test_problems_of_different_families_are_refused():
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    other = replace(paper, gains=replace(paper.gains, gripper="velocity", gamma=3.0))
    assert family_key(paper) != family_key(other)
    with pytest.raises(ConfigError, match="one family"):
        simulate_batch([paper, other])


def test_bare_loop_runs_the_same_cases_without_metrics():
    paper = _short(load_problem(PROBLEMS / "paper_experiment.toml"), t_max=3.0)
    m = simulate_batch([paper, paper], metrics=False).metrics
    assert m["status"].tolist() == ["ok", "ok"]
    assert "max_tracking_error" not in m


def test_until_ends_the_cases_it_names_and_leaves_the_others_as_they_were():
    from mmopt.sim.cases import CaseStack
    from mmopt.sim.engine import Start, run
    from mmopt.verify.rollouts import Progress

    problem = _short(load_problem(PROBLEMS / "paper_experiment.toml"), x1=None, t_max=6.0)
    cases = CaseStack.of(list(_variants(problem))[:3])
    s0 = np.zeros(3)
    b0 = np.array([problem.base_start] * 3)

    whole = Progress(3)
    end = run(cases, Start(s0, b0), observers=[whole])
    arc = whole.arc
    stop_at = np.array([np.inf, 0.5 * arc[1], np.inf])  # case 1 stops half way

    def until(tick):
        return arc_now[tick.idx] >= stop_at[tick.idx]

    progress = Progress(3)
    arc_now = progress.arc
    stopped = run(cases, Start(s0, b0), observers=[progress], until=until)
    assert stopped.t_final[1] < end.t_final[1] and not stopped.completed[1]
    assert stop_at[1] <= progress.arc[1] < arc[1]
    np.testing.assert_array_equal(progress.arc[[0, 2]], arc[[0, 2]])  # the others: unchanged
    np.testing.assert_array_equal(stopped.t_final[[0, 2]], end.t_final[[0, 2]])


def _stack_fields(cases):
    """Every array and shared value of a stack, by name (its parameters' fields too)."""
    out = {"first": family_key(cases.first), "arm_hz": cases.arm_hz}
    for name in ("bands", "field", "gains", "escape"):
        part = getattr(cases, name)
        out |= {f"{name}.{k}": v for k, v in vars(part).items()}
    for k, o in enumerate(cases.obstacles):
        out |= {f"obstacles[{k}].{a}": v for a, v in vars(o).items()}
    for name in ("gamma_c", "lag", "accel_max", "noise", "seeds", "v0_peak"):
        out[name] = getattr(cases, name)
    return out


def _same_stacks(got, want):
    a, b = _stack_fields(got), _stack_fields(want)
    assert a.keys() == b.keys()
    for key, value in b.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_allclose(a[key], value, rtol=1e-15, atol=0, err_msg=key)
        else:
            assert a[key] == value, key


def test_a_stack_given_values_case_by_case_is_the_stack_of_those_problems():
    # The verifier's samples set their ranges' values on the stack at once
    # (CaseStack.with_values), and the ideal-rate loop converts the stack at once
    # (Loop.stack): both as one problem made per case and stacked.
    from mmopt import ranges
    from mmopt.sim.cases import CaseStack
    from mmopt.verify.rollouts import IDEAL_RATES
    from mmopt.verify.search import range_cases

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    u = np.random.default_rng(0).uniform(size=(7, ranges.dims(problem.verify_ranges)))
    each = [problem.with_values(ranges.values(problem.verify_ranges, row)) for row in u]
    stacked = range_cases(problem, u)
    _same_stacks(stacked, CaseStack.of(each))
    _same_stacks(IDEAL_RATES.stack(stacked), CaseStack.of([IDEAL_RATES.of(p) for p in each]))
    lag = CaseStack.repeat(problem, 3).with_values({"sim.base_lag": [0.2, 0.5, 0.7]})
    np.testing.assert_array_equal(lag.lag, [0.2, 0.5, 0.7])
    both = CaseStack.concat([stacked, lag])
    _same_stacks(
        both,
        CaseStack.of(each + [problem] * 3).with_values(
            {"sim.base_lag": np.r_[[problem.sim.base_lag] * 7, 0.2, 0.5, 0.7]}
        ),
    )


def test_a_stack_refuses_a_value_per_case_of_a_family_field_or_of_the_wrong_count():
    from mmopt.sim.cases import CaseStack

    cases = CaseStack.repeat(load_problem(PROBLEMS / "paper_experiment.toml"), 3)
    with pytest.raises(ConfigError, match=r"rates\.arm_hz.*one value for every case"):
        cases.with_values({"rates.arm_hz": [65.0, 60.0, 65.0]})
    with pytest.raises(ConfigError, match=r"gains\.v_max.*3 of them"):
        cases.with_values({"gains.v_max": [0.2, 0.2]})
    with pytest.raises(ConfigError, match=r"sim\.base_lag.*on in every case or in none"):
        cases.with_values({"sim.base_lag": [0.5, 0.0, 0.5]})
