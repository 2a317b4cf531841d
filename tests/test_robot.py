"""The Puma 560: FK against an independent DH chain, IK round trips, pinocchio against both."""

import functools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmopt import InputError
from mmopt.robot import Puma560
from mmopt.robot.model import WholeBody

PUMA = Puma560()
N = 3000

# The standard DH table, written out again here (d, a, alpha) as published.
TABLE = [
    (0.6718, 0.0, math.pi / 2),
    (0.0, 0.4318, 0.0),
    (0.15005, 0.0203, -math.pi / 2),
    (0.4318, 0.0, math.pi / 2),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.0, 0.0),
]


def rot_z(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def rot_x(t):
    c, s = math.cos(t), math.sin(t)
    return np.array([[1.0, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def trans(x, y, z):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def dh_chain(q):
    T = np.eye(4)
    for theta, (d, a, alpha) in zip(q, TABLE, strict=True):
        T = T @ rot_z(theta) @ trans(0, 0, d) @ trans(a, 0, 0) @ rot_x(alpha)
    return T


@pytest.fixture(scope="module")
def configs():
    return np.random.default_rng(7).uniform(PUMA.q_min, PUMA.q_max, (N, 6))


def test_fk_equals_an_independent_dh_chain(configs):
    got = PUMA.fk(configs)
    want = np.array([dh_chain(q) for q in configs])
    assert np.abs(got - want).max() < 1e-9


def test_zero_configuration_is_the_toolbox_l_shape():
    T = PUMA.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [0.4318 + 0.0203, -0.15005, 0.6718 + 0.4318], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)


def test_wrist_centre_is_the_flange_origin(configs):
    np.testing.assert_allclose(PUMA.wrist_centre(configs), PUMA.fk(configs)[:, :3, 3], atol=1e-12)


def test_ik_of_fk_returns_q_among_valid_solutions(configs):
    worst = 0.0
    for q in configs:
        T = PUMA.fk(q)
        sols = PUMA.ik(T)
        assert len(sols) >= 1
        assert PUMA.within_limits(sols).all()
        worst = max(worst, np.abs(sols - q).max(axis=1).min())
        assert np.abs(PUMA.fk(sols) - T).max() < 1e-9  # every solution reaches T
    assert worst < 1e-9


def test_eight_distinct_branches_for_a_generic_pose():
    q = np.array([0.3, 0.6, -1.2, 0.4, 0.8, -0.5])
    raw = PUMA.ik(PUMA.fk(q), within_limits=False)
    assert raw.shape == (8, 6)
    assert len({tuple(np.round(s, 9)) for s in raw}) == 8
    np.testing.assert_allclose(PUMA.fk(raw), np.broadcast_to(PUMA.fk(q), (8, 4, 4)), atol=1e-9)


def test_wrist_position_ik_has_four_branches():
    p = PUMA.wrist_centre(np.array([0.2, 0.5, -1.0, 0, 0, 0]))
    sols = PUMA.ik_wrist(p)
    assert sols.shape == (4, 3)
    np.testing.assert_allclose(
        PUMA.wrist_centre(np.c_[sols, np.zeros((4, 3))]), np.tile(p, (4, 1)), atol=1e-12
    )


def test_out_of_reach_is_empty_with_a_reason():
    T = np.eye(4)
    T[:3, 3] = (2.0, 0.0, 0.7)
    assert PUMA.ik(T).shape == (0, 6)
    status = PUMA.ik_status(T)
    assert not status.reachable and "out of reach" in status.reason
    T[:3, 3] = (0.0, 0.0, 1.0)  # on joint 1's axis: inside the d3 cylinder
    assert PUMA.ik(T).shape == (0, 6)


def test_nearest_solution():
    q = np.array([0.3, 0.6, -1.2, 0.4, 0.8, -0.5])
    best = PUMA.ik_nearest(PUMA.fk(q), q + 0.01)
    np.testing.assert_allclose(best, q, atol=1e-9)


def test_wrist_singularity_is_reported_and_ik_still_reaches_the_pose():
    q = np.array([0.3, 0.6, -1.2, 0.4, 0.0, -0.5])
    assert "wrist" in PUMA.singularity(q).near()
    T = PUMA.fk(q)
    sols = PUMA.ik(T)
    assert len(sols) and np.abs(PUMA.fk(sols) - T).max() < 1e-9


def test_stretched_arm_is_an_elbow_singularity():
    phi = math.atan2(0.4318, 0.0203)
    q = np.array([0.0, 0.3, -phi, 0.0, 0.5, 0.0])  # theta3 + phi = 0: stretched
    assert "elbow" in PUMA.singularity(q).near()
    assert "elbow" not in PUMA.singularity(q + np.array([0, 0, 0.3, 0, 0, 0])).near()


def test_bad_joint_input():
    with pytest.raises(InputError, match=r"\(\.\.\., 6\)"):
        PUMA.fk(np.zeros(5))
    with pytest.raises(InputError, match="finite"):
        PUMA.fk([0, 0, math.nan, 0, 0, 0])


# ------------------------------------------------------------------------ pinocchio model
@pytest.fixture(scope="module")
def body():
    return WholeBody()


def planar(base, mount):
    c, s = math.cos(base[2]), math.sin(base[2])
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (base[0], base[1], mount)
    return T


def test_pinocchio_fk_equals_the_dh_chain_on_the_base(body):
    rng = np.random.default_rng(3)
    for _ in range(500):
        base = rng.uniform([-3, -3, -math.pi], [3, 3, math.pi])
        q = rng.uniform(PUMA.q_min, PUMA.q_max)
        T = body.fk(body.configuration(base, q))
        assert np.abs(T - planar(base, body.mount_height) @ dh_chain(q)).max() < 1e-9


def _log_rotation(R):
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
    if angle < 1e-12:
        return np.zeros(3)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return angle * w / (2 * math.sin(angle))


def test_pinocchio_jacobian_matches_finite_differences(body):
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(50):
        x = np.r_[
            rng.uniform([-3, -3, -math.pi], [3, 3, math.pi]), rng.uniform(PUMA.q_min, PUMA.q_max)
        ]
        J = body.jacobian(body.configuration(x[:3], x[3:]))
        T0 = body.fk(body.configuration(x[:3], x[3:]))
        for i in range(9):
            dx = np.zeros(9)
            dx[i] = h
            Tp = body.fk(body.configuration((x + dx)[:3], (x + dx)[3:]))
            Tm = body.fk(body.configuration((x - dx)[:3], (x - dx)[3:]))
            lin = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            ang = (
                _log_rotation(Tp[:3, :3] @ T0[:3, :3].T) - _log_rotation(Tm[:3, :3] @ T0[:3, :3].T)
            ) / (2 * h)
            np.testing.assert_allclose(J[:3, i], lin, atol=1e-7)
            np.testing.assert_allclose(J[3:, i], ang, atol=1e-7)


def test_the_arm_jacobian_is_the_whole_bodys_arm_block_at_the_origin(body):
    # the QP controller's per-tick form: rows 0-2, the arm's columns, the base at (0, 0, 0)
    rng = np.random.default_rng(6)
    for _ in range(200):
        q = rng.uniform(PUMA.q_min, PUMA.q_max)
        full = body.jacobian(body.configuration(np.zeros(3), q))
        np.testing.assert_array_equal(body.arm_jacobian(q), full[:3, 3:])


# ------------------------------------------------------------------------------ workspace
def test_analytic_reach_bounds_every_configuration(configs):
    from mmopt.robot.workspace import reach

    r = reach(PUMA)
    p = PUMA.wrist_centre(configs) - PUMA.shoulder
    d = np.linalg.norm(p, axis=1)
    assert d.max() <= r.d_max + 1e-12 and d.min() >= r.d_min - 1e-12
    assert np.hypot(p[:, 0], p[:, 1]).min() >= r.rho_min - 1e-12
    phi = math.atan2(0.4318, 0.0203)
    stretched = PUMA.wrist_centre(np.array([0.0, 0.3, -phi, 0, 0, 0])) - PUMA.shoulder
    assert np.linalg.norm(stretched) == pytest.approx(r.d_max, abs=1e-12)
    folded = PUMA.wrist_centre(np.array([0.0, 0.3, PUMA.q_min[2], 0, 0, 0])) - PUMA.shoulder
    assert np.linalg.norm(folded) == pytest.approx(r.d_min, abs=1e-12)


def test_the_paper_bands_lie_in_the_reachable_workspace():
    from mmopt import Bands
    from mmopt.robot.workspace import workspace_grid

    b = Bands()
    rho, z = np.linspace(b.r_min, b.r_max, 9), np.linspace(-b.z_limit, b.z_limit, 7)
    grid = workspace_grid(rho, z, PUMA, azimuths=12)
    inside = np.hypot(rho[None, :], z[:, None]) <= b.r_max
    assert (grid.reachable[inside] == 1.0).all()


@pytest.mark.parametrize(
    ("kwargs", "field", "by"),
    [
        ({"r_ua": 0.85, "r_max": 0.95}, "bands.r_max", "0.0730 m beyond"),
        ({"r_min": 0.3}, "bands.r_min", "0.0461 m inside"),
    ],
)
def test_bands_outside_the_workspace_are_refused_saying_by_how_much(kwargs, field, by):
    from mmopt import Bands, ConfigError
    from mmopt.robot.workspace import check_bands

    check_bands(Bands())
    with pytest.raises(ConfigError, match=field) as info:
        check_bands(Bands(**kwargs))
    assert by in str(info.value)


@settings(max_examples=300, deadline=None)
@given(
    p=st.tuples(*(st.floats(-1.0, 1.0),) * 2, st.floats(-0.3, 1.6)),
    ref=st.tuples(*(st.floats(-3.0, 3.0),) * 3),
)
def test_the_scalar_wrist_ik_is_the_vectorised_one(p, ref):
    """ik_wrist_nearest_one (a controller's tick) chooses what ik_wrist_nearest chooses: the
    same branch, or where two branches are equally near ``ref`` (their largest joint moves
    equal to rounding, which can order them either way) one as near; each places the wrist
    centre at ``p``."""
    puma = Puma560()
    q, ok = puma.ik_wrist_nearest(np.array([p]), np.array([ref]))
    q1, ok1 = puma.ik_wrist_nearest_one(p, ref)
    assert ok1 == ok[0]
    _assert_as_near(puma, p, ref, q1, q[0], ok1)


def test_the_as_near_check_refuses_a_farther_branch():
    """The check above fails on a valid branch farther from ``ref`` than the nearest."""
    puma, p, ref = Puma560(), (0.4, 0.3, 0.9), (0.0, 0.0, 0.0)
    branches = puma.ik_wrist(np.array(p), within_limits=True)
    moves = np.abs(branches - ref).max(axis=1)
    nearest, farthest = branches[np.argmin(moves)], branches[np.argmax(moves)]
    _assert_as_near(puma, p, ref, nearest, nearest, True)
    with pytest.raises(AssertionError):
        _assert_as_near(puma, p, ref, farthest, nearest, True)


def _assert_as_near(puma, p, ref, q_a, q_b, ok) -> None:
    """Two forms' answers for wrist centre ``p`` from ``ref``: ``ref`` itself where there
    is no solution; else equally near ``ref`` (the largest joint move) to rounding, each
    placing the wrist centre at ``p``."""
    q_a, q_b = np.asarray(q_a, dtype=float), np.asarray(q_b, dtype=float)
    if not ok:
        np.testing.assert_array_equal(q_a, ref)
        np.testing.assert_array_equal(q_b, ref)
        return
    move = np.abs(q_a - ref).max()
    assert move == pytest.approx(np.abs(q_b - ref).max(), abs=1e-12)
    for chosen in (q_a, q_b):
        np.testing.assert_allclose(puma.wrist_centre(np.r_[chosen, 0, 0, 0]), p, atol=1e-9)


@functools.cache
def _wrist_functions():
    import casadi as ca

    puma = Puma560()
    p, ref, q = ca.SX.sym("p", 3), ca.SX.sym("ref", 3), ca.SX.sym("q", 6)
    ik = ca.Function("ik", [p, ref], list(puma.ik_wrist_nearest_expr(p, ref)))
    centre = puma.wrist_centre_expr(q)
    fk = ca.Function("fk", [q], [centre, ca.jacobian(centre, q)])
    return puma, ik, fk


@settings(max_examples=300, deadline=None)
@given(
    p=st.tuples(*(st.floats(-1.0, 1.0),) * 2, st.floats(-0.3, 1.6)),
    ref=st.tuples(*(st.floats(-3.0, 3.0),) * 3),
)
def test_the_wrist_ik_expression_is_the_scalar_ik(p, ref):
    """The compiled QP tick's IK (CasADi expressions, each choice an if_else) chooses
    what ik_wrist_nearest_one chooses (or, at a tie, a branch as near)."""
    puma, ik, _ = _wrist_functions()
    q1, ok1 = puma.ik_wrist_nearest_one(p, ref)
    q, ok = ik(p, ref)
    assert bool(ok) == ok1
    _assert_as_near(puma, p, ref, q.full().ravel(), q1, ok1)


def test_the_wrist_centre_expression_and_its_jacobian_are_pinocchios():
    """The compiled QP tick's kinematics: the wrist centre and, by casadi.jacobian, its
    Jacobian, against the numpy wrist centre and pinocchio's frame Jacobian (the one the
    controller's ordinary path uses)."""
    puma, _, fk = _wrist_functions()
    body = WholeBody(puma)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-np.pi, np.pi, (200, 6)):
        centre, J = fk(q)
        np.testing.assert_allclose(centre.full().ravel(), puma.wrist_centre(q), atol=1e-14)
        np.testing.assert_allclose(J.full(), body.arm_jacobian(q), atol=1e-12)
