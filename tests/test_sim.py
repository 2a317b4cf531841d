"""The multi-rate simulator: the paper's observations and the theorems, asserted from traces."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mmopt import ConfigError, PointObstacle, Rates
from mmopt.experiment import paper_observations, spectrum_against_lag
from mmopt.problem import load_problem
from mmopt.sim import COLUMNS, Schedule, Trace, simulate
from mmopt.sim.metrics import compute_metrics, error_spectrum
from mmopt.sim.platform import base_step

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"

DESIGN_COLUMNS = ["t", "s", "dg_x", "dg_y", "dg_z", "g_x", "g_y", "g_z"]
DESIGN_COLUMNS += ["b_x", "b_y", "vb_x", "vb_y", "C", "sdot"]
DESIGN_METRICS = ["completed", "t_final", "s_final", "s_end", "max_tracking_error"]
DESIGN_METRICS += ["min_obstacle_clearance", "min_rho_gb", "max_d_gb", "bound14_margin"]
DESIGN_METRICS += ["bound15_margin", "base_still_fraction", "error_spectrum_peak_hz"]


@pytest.fixture(scope="module")
def paper():
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    trace = simulate(problem)
    return problem, trace, compute_metrics(trace, problem)


@pytest.fixture(scope="module")
def ideal(paper):
    # The theorems as stated: every loop at one small step (here 250 Hz, to keep the
    # suite quick; `mmopt reproduce` runs 1 kHz), exact odometry, continuous gripper law.
    problem = paper[0].with_ideal_rates(250.0)
    trace = simulate(problem)
    return problem, trace, compute_metrics(trace, problem)


def test_trace_and_metrics_carry_the_design_names(paper, tmp_path):
    _problem, trace, metrics = paper
    assert set(DESIGN_COLUMNS) <= set(COLUMNS) <= set(trace.frame.columns)
    assert set(DESIGN_METRICS) <= set(metrics.to_dict())
    trace.to_parquet(tmp_path / "t.parquet")
    back = Trace.from_parquet(tmp_path / "t.parquet")
    assert back.info == trace.info
    np.testing.assert_array_equal(back.frame.to_numpy(), trace.frame.to_numpy())


def test_paper_rates_sample_at_65_hz_on_a_130_hz_grid(paper):
    problem, trace, _ = paper
    assert Schedule.of(problem) == Schedule(130, 2, 65, 26)
    np.testing.assert_allclose(np.diff(trace.col("t")), 1 / 65, atol=1e-12)
    # The controller's base estimate changes only at the odometry's 5 Hz samples.
    changes = trace.col("t")[1:][np.any(np.diff(trace.xyz("bhat"), axis=0) != 0, axis=1)]
    np.testing.assert_allclose(np.round(changes * 5) / 5, changes, atol=1e-9)
    # The base command changes only at the 2 Hz base ticks (seen at the next arm tick).
    changes = trace.col("t")[1:][np.any(np.diff(trace.xyz("vb"), axis=0) != 0, axis=1)]
    since_tick = changes - np.floor(changes * 2 + 1e-9) / 2
    assert (since_tick < 1 / 65).all()


def test_paper_run_completes(paper):
    _, _, m = paper
    assert m.completed and m.s_final == m.s_end
    assert m.stall_time == 0.0


def test_paper_left_part_the_base_goes_round_the_obstacle_outside_r_l(paper):
    problem, trace, _ = paper
    clearance = trace.col("clearance")
    assert clearance.min() > problem.field.r_l  # never in the inner circle
    near = clearance < problem.field.r_u  # but within the field: the obstacle acted
    assert near.any()
    obstacle_x = problem.obstacles[0].at[0]
    assert trace.col("b_x")[near].min() < obstacle_x < trace.col("b_x")[near].max()  # round it
    assert (trace.col("vbo_x")[near] ** 2 + trace.col("vbo_y")[near] ** 2).max() > 0


def test_paper_right_part_dead_zone_base_still_gripper_tracking(paper):
    problem, trace, _ = paper
    b = trace.xyz("b")
    d = np.linalg.norm(trace.xyz("dg") - np.c_[b, np.zeros(len(b))], axis=1)
    speed = np.hypot(*trace.xyz("bv").T)
    right = trace.col("dg_x") > problem.obstacles[0].at[0] + problem.field.r_u
    interval = right & (d > problem.bands.r_lg) & (d < problem.bands.r_ug) & (speed < 1e-3)
    interval &= trace.col("sdot") > 0
    assert interval.sum() / 65 > 3.0  # seconds with the base still and the reference moving
    obs = paper_observations(trace, problem)
    assert obs["dead_zone_still_s"] > 3.0
    # While the base stands there, the gripper keeps tracking: error bounded, moving on.
    assert trace.col("err")[interval].max() < 0.02
    assert np.ptp(trace.col("dg_x")[interval]) > 0.05


def test_paper_tracking_error_about_a_centimetre_and_largest_near_the_obstacle(paper):
    problem, trace, m = paper
    e = trace.col("err")
    assert 0.005 < m.median_tracking_error < 0.02
    assert 0.01 < m.max_tracking_error < 0.03
    assert trace.col("clearance")[np.argmax(e)] < problem.field.r_u


def test_paper_error_spectrum_peaks_at_the_odometry_rate(paper):
    problem, trace, m = paper
    assert m.error_spectrum_peak_hz == pytest.approx(problem.rates.odometry_hz, abs=0.05)
    f, p, _ = error_spectrum(trace)
    at5 = p[np.argmin(np.abs(f - 5.0))]
    assert at5 > 10 * np.median(p[f > 1.0])


def test_the_5_hz_peak_rests_on_the_base_lag_not_on_the_odometry_line(paper):
    # The odometry's line is there with or without a lag; without one, the 1 Hz line (the
    # 1 s period common to the 2 Hz base commands and the 5 Hz odometry) is stronger.
    problem = paper[0].with_fields({"sim.t_max": 60.0})
    none, lagged = spectrum_against_lag(problem, (0.0, 0.5))
    assert lagged.peak_hz == pytest.approx(5.0, abs=0.05)
    assert none.peak_hz == pytest.approx(1.0, abs=0.1)
    assert 0.5 < none.odometry_power / lagged.odometry_power < 2.0
    assert none.floor_power > none.odometry_power > lagged.floor_power


@pytest.mark.slow
def test_ideal_rates_keep_theorem_2_1_and_bounds_14_15_at_every_sample(ideal):
    problem, _, m = ideal
    assert m.completed
    assert m.bound14_margin >= 0.0
    assert m.bound15_margin > 0.0  # over t > 0: at t = 0 the margin is 0 by definition
    # the paper's run never comes within R_L, so Theorem 2.1 has nothing to hold here: it
    # is tested from inside R_L (test_theorem_2_1_holds_from_inside_r_l)
    assert m.min_obstacle_clearance > problem.field.r_l and m.thm21_margin is None


def test_paper_rates_bend_bound_15_and_the_metrics_say_by_how_much(paper, ideal):
    assert paper[2].bound15_margin < 0.0 < ideal[2].bound15_margin


def test_theorem_2_1_holds_from_inside_r_l():
    # Start the base inside R_L of an obstacle: inside, its distance never decreases.
    problem = load_problem(PROBLEMS / "paper_experiment.toml").with_ideal_rates(250.0)
    problem = replace(
        problem,
        obstacles=(PointObstacle((0.15, -0.65)),),
        sim=replace(problem.sim, t_max=20.0),
    )
    trace = simulate(problem)
    m = compute_metrics(trace, problem)
    assert m.thm21_samples > 10
    assert m.thm21_margin >= -1e-12
    inside = trace.col("clearance") <= problem.field.r_l
    assert (np.diff(trace.col("clearance"))[inside[:-1]] >= -1e-12).all()


def test_odometry_noise_is_seeded():
    base = load_problem(PROBLEMS / "paper_experiment.toml")
    noisy = replace(base, sim=replace(base.sim, odometry_noise=0.002, t_max=5.0))
    a, b = simulate(noisy), simulate(noisy)
    c = simulate(replace(noisy, sim=replace(noisy.sim, seed=1)))
    np.testing.assert_array_equal(a.xyz("bhat"), b.xyz("bhat"))
    assert not np.array_equal(a.xyz("bhat"), c.xyz("bhat"))


def test_rates_must_be_whole_hertz():
    base = load_problem(PROBLEMS / "paper_experiment.toml")
    with pytest.raises(ConfigError, match=r"rates\.arm_hz"):
        Schedule.of(replace(base, rates=Rates(arm_hz=65.5)))


def test_base_lag_is_integrated_exactly():
    position, velocity = np.zeros(2), np.zeros(2)
    cmd = np.array([0.2, -0.1])
    for _ in range(100):
        position, velocity = base_step(position, velocity, cmd, 0.01, lag=0.5)
    t = 1.0
    want_v = cmd * (1 - math.exp(-t / 0.5))
    want_p = cmd * (t - 0.5 * (1 - math.exp(-t / 0.5)))
    np.testing.assert_allclose(velocity, want_v, rtol=1e-12)
    np.testing.assert_allclose(position, want_p, rtol=1e-12)


def test_base_acceleration_limit():
    position, velocity = np.zeros(2), np.zeros(2)
    for _ in range(10):
        position, velocity = base_step(position, velocity, np.array([0.2, 0.0]), 0.1, 0.0, 0.1)
    np.testing.assert_allclose(velocity, [0.1, 0.0])
    np.testing.assert_allclose(position, [0.05, 0.0])


def test_infeasible_path_stalls_and_says_where():
    problem = load_problem(PROBLEMS / "infeasible_path.toml")
    trace = simulate(problem)
    m = compute_metrics(trace, problem)
    assert not m.completed
    assert m.longest_stall > 30.0
    assert m.longest_stall + m.longest_stall_at_t == pytest.approx(problem.sim.t_max, abs=0.1)
    table_edge = problem.obstacles[0].vertices[0][0]
    assert m.longest_stall_at_s < table_edge + problem.bands.r_max
    assert trace.col("clearance").min() >= problem.field.r_l - 1e-6


@pytest.mark.parametrize("file", sorted(p.name for p in PROBLEMS.glob("*.toml")))
def test_every_problem_file_loads(file):
    problem = load_problem(PROBLEMS / file)
    assert problem.name == Path(file).stem
    assert problem.description.strip()


def test_a_subclass_of_the_reactive_controller_is_run_through_its_own_methods():
    """The loop calls a controller's batch forms; the reactive controller's are its
    vectorised laws, but a subclass that overrides the scalar method is served by it."""
    from mmopt.control.reactive import ReactiveController

    class StandStill(ReactiveController):
        def base_command(self, s, r_b_hat, r_gb):
            cmd = super().base_command(s, r_b_hat, r_gb)
            return cmd._replace(v_b=np.zeros(3))

    problem = load_problem(PROBLEMS / "paper_experiment.toml").with_fields({"sim.t_max": 5.0})
    moved = simulate(problem)
    held = simulate(problem, StandStill(problem))
    assert np.ptp(moved.col("b_x")) > 1e-3
    assert np.ptp(held.col("b_x")) == 0.0 and np.ptp(held.col("b_y")) == 0.0


def test_the_arms_columns_are_gathered_only_when_an_observer_reads_them(monkeypatch):
    """A search's margins-only rollouts never ask the arm for its per-tick columns (the
    singularity measures cost a paper-rate rollout several percent); a run's metrics do."""
    from mmopt.robot.arm import PumaArm
    from mmopt.sim.cases import CaseStack
    from mmopt.verify.bounds import rollout_margins
    from mmopt.verify.rollouts import PAPER_RATES

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    calls = []
    columns = PumaArm.diagnostics

    def counted(self):
        calls.append(1)
        return columns(self)

    monkeypatch.setattr(PumaArm, "diagnostics", counted)
    s0 = np.full(2, problem.s_start)
    b0 = np.array(problem.base_start) + np.array([[0.0, 0.0], [0.0, 0.02]])  # the own start
    margins = rollout_margins(CaseStack.repeat(problem, 2), PAPER_RATES, s0, b0, horizon=1.0)
    assert not calls and np.isfinite(margins["bound14"]).all()
    short = replace(problem, sim=replace(problem.sim, t_max=1.0))
    trace = simulate(short)
    assert calls and np.isfinite(trace.col("sing_elbow")).all()  # the trace's column is there
