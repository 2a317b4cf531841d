"""The region enumeration of deadlocks: against the simulator's replay, against dense
sampling of the exact laws along the lines it solves, and against the multistart search."""

from dataclasses import replace
from pathlib import Path

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from mmopt import laws
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import load_problem, parse_problem
from mmopt.verify.deadlock import replay
from mmopt.verify.regions import _breakpoints, enumerate_regions, enumeration_report

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


def _raised(z: float, obstacle: tuple[float, float]):
    """A straight path at height z (above the height restriction if z > 0.31), one obstacle."""
    return parse_problem(
        {
            "name": "raised",
            "path": {"kind": "polyline", "points": [[0, 0, z], [3, 0, z]], "deliberate": True},
            "obstacles": [{"kind": "point", "at": list(obstacle)}],
            "start": {"base": [0.0, -0.5]},
        }
    )


def test_the_saddle_without_the_escape_is_enumerated_as_intervals_the_replay_confirms():
    problem = load_problem(PROBLEMS / "fault_no_escape.toml")
    report = enumeration_report(problem, 200)
    assert report.verdict == "violated" and report.failing_replay == 0
    kinds = set(report.deadlocks_by_region)
    # The two saddles: gripper beyond R_max past the obstacle, and too close with the
    # obstacle behind the base.
    assert {"interval U_sat/O_in", "interval L_sat/O_in"} <= kinds
    for c in report.replayed:
        assert c.replay.confirmed and c.replay.progress == 0.0
    # The same problem with the escape on: no deadlock anywhere, by the same enumeration.
    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    clean = enumeration_report(paper, 200)
    assert clean.deadlocks == 0 and clean.saturated_argument
    assert clean.pieces_c_zero == report.pieces_c_zero > 0


def test_no_deadlock_is_proven_for_every_s_only_where_the_saturated_argument_holds():
    from mmopt.verify.regions import every_s_proof

    proven, proof = every_s_proof(load_problem(PROBLEMS / "paper_experiment.toml"))
    assert proven and proof.startswith("proven") and "escape.enabled = true" in proof
    assert "no state with v_b = 0 and C = 0" in proof and "escape.tol = 1e-09" in proof
    # positive controls: the proof does not close where deadlocks exist
    no_escape = load_problem(PROBLEMS / "fault_no_escape.toml")
    proven, proof = every_s_proof(no_escape)
    assert not proven and proof.startswith("not proven") and "escape of eq. (6) is on" in proof
    report = enumeration_report(no_escape, 50)
    assert report.verdict == "violated" and not report.proven_for_every_s
    assert report.proof.startswith("not proven") and "whatever the obstacles" not in report.proof
    proven, proof = every_s_proof(_raised(0.65, (1.5, -0.97)))
    assert not proven and "its largest |z| is 0.65 m" in proof


def test_the_proof_checks_its_floating_point_premise_and_never_stands_beside_a_deadlock():
    """escape.tol = 1e-15 is legal, but below the equilibrium test's 2e-12: a state whose
    |v_b| lies between the two passes the test and not the escape's. The argument says so,
    and the enumeration, which finds such states on the cancelling lines, reports them
    without a proof sentence beside them."""
    from mmopt.verify.regions import every_s_proof

    paper = load_problem(PROBLEMS / "paper_experiment.toml")
    tight = paper.with_fields({"escape.tol": 1e-15})
    proven, proof = every_s_proof(tight)
    assert not proven and proof.startswith("not proven")
    assert "in floating point" in proof and "escape.tol = 1e-15" in proof
    at_floor = paper.with_fields({"escape.tol": 2e-12})
    assert every_s_proof(at_floor)[0]  # the premise's edge holds
    report = enumeration_report(tight, 100)
    assert report.deadlocks > 0 and not report.proven_for_every_s
    if report.verdict == "violated":
        assert report.proof.startswith("not proven")
        assert "whatever the obstacles" not in report.proof


def test_above_the_height_restriction_the_lower_ramp_meets_the_repulsion_ramp():
    """z = 0.65 m: with rho <= R_LG the desired gripper can still be beyond R_max (C = 0)
    while eq. (2)'s gain is on its lower ramp, |g_a| < 1, and the escape cannot fire. An
    obstacle 0.97 m across the path balances it at rho = 0.52 m, dist = 0.45 m."""
    problem = _raised(0.65, (1.5, -0.97))
    res = enumerate_regions(problem, 300)  # s = 0, 0.01, ..., 2.99
    ramp = [d for d in res.deadlocks if d.region == "L_ramp/O_ramp"]
    assert ramp and not res.saturated_argument
    at = min(ramp, key=lambda d: abs(d.s - 1.5))
    assert abs(at.s - 1.5) < 1e-12
    np.testing.assert_allclose(at.b, (1.5, -0.52), atol=1e-12)
    assert replay(problem, np.array(at.b), at.s).confirmed
    # and the boundary circle rho = R_LG (g_a = 0, no obstacle near): a deadlock too.
    assert any(d.kind == "circle" for d in res.deadlocks)


def _signed_speed(problem, s: float, o: np.ndarray, mu: np.ndarray):
    """h(mu) = 2 v_b.u / V_max and C along the line b = o + mu u, from the exact laws."""
    r_dg = problem.path.position(s)
    u = (r_dg[:2] - o) / np.hypot(*(r_dg[:2] - o))
    b = o + mu[:, None] * u
    v_max = problem.gains.v_max
    r_dgb = r_dg - np.c_[b, np.zeros(len(b))]
    v_bo, _ = obstacle_behaviour(b, problem.obstacles, problem.field, v_max)
    v_ba = laws.arm_coordination(r_dgb, problem.bands, v_max)
    v_b = laws.arbitrate(v_ba, v_bo, v_max, problem.escape)
    return (
        2.0 * (v_b[:, :2] @ u) / v_max,
        np.linalg.norm(v_b, axis=-1) / v_max,
        laws.coordination_factor(r_dgb, problem.bands),
        u,
    )


@given(z=st.floats(0.2, 0.75), dx=st.floats(-1.2, 0.4), dy=st.floats(0.3, 1.0))
@example(z=0.65, dx=-0.7, dy=0.5)  # a lower-ramp/repulsion-ramp root at mu = 0.4287 m
def test_every_sign_change_of_the_laws_along_a_line_is_a_root_or_a_breakpoint(z, dx, dy):
    """Dense sampling of the exact laws on the cancelling line finds no zero crossing with
    C = 0 that the enumeration missed (crossings at a breakpoint are jumps, not zeros), and
    no sample at rest with C = 0 outside what it found."""
    problem = _raised(z, (1.5 + dx, -dy))
    res = enumerate_regions(problem, 1)  # s = 0 only; move the obstacle instead
    s = problem.s_start
    o = np.asarray(problem.obstacles[0].at)
    r_u = problem.field.r_u
    mu = np.linspace(-r_u, r_u, 4001)
    h, speed, c, u = _signed_speed(problem, s, o, mu)

    def along(p) -> float:
        return float(np.dot(np.asarray(p) - o, u))

    roots = [along(d.b) for d in res.deadlocks if d.kind != "interval"]
    spans = [sorted(map(along, d.extent)) for d in res.deadlocks if d.kind == "interval"]
    cuts = _breakpoints(problem, float(np.hypot(*(problem.path.position(s)[:2] - o))), z)
    clear = np.abs(h) > 1e-9  # below that, rounding of a zero (or the escape's perpendicular)
    crossing = (h[:-1] * h[1:] < 0) & clear[:-1] & clear[1:] & (c[:-1] == 0) & (c[1:] == 0)
    for i in np.flatnonzero(crossing):
        lo, hi = mu[i], mu[i + 1]
        assert any(lo <= r <= hi for r in roots + cuts), (lo, hi, roots)
    step = mu[1] - mu[0]
    for m in mu[(speed <= 1e-12) & (c == 0)]:
        near = [r for r in roots + cuts if abs(r - m) <= step]
        assert near or any(a - step <= m <= b + step for a, b in spans), (m, roots, spans)


def test_the_enumeration_counts_every_deadlock_and_keeps_the_first_few(monkeypatch):
    """Past :data:`KEPT` records the deadlocks are counted, not kept (a million values of s
    on a faulty problem find millions): the report's counts, by region too, and its
    replays are those of an enumeration that keeps them all."""
    import mmopt.verify.regions as regions

    problem = load_problem(PROBLEMS / "fault_no_escape.toml")
    whole = enumeration_report(problem, 40)
    monkeypatch.setattr(regions, "KEPT", 3)
    res = enumerate_regions(problem, 40)
    assert res.found == whole.deadlocks > 3 + len(res.by_region)
    assert len(res.deadlocks) <= 3 + len(res.by_region) and sum(res.by_region.values()) == res.found
    few = enumeration_report(problem, 40)
    assert replace(few, seconds=0.0) == replace(whole, seconds=0.0)
