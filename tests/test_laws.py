"""The laws of mmopt.laws against independent scalar implementations (tests/reference.py)."""

import math

import numpy as np
import pytest
import reference as ref
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mmopt import Bands, ConfigError, Escape, InputError, ObstacleField, laws
from mmopt.geometry import planar_direction

BANDS = Bands()
FIELD = ObstacleField()
V_MAX = 0.2
EPS = 1e-9

coord = st.floats(-1.5, 1.5, allow_nan=False)
height = st.floats(-BANDS.z_limit, BANDS.z_limit, allow_nan=False)
angle = st.floats(0.0, 2 * math.pi, allow_nan=False)


def at(rho, theta=0.3, z=0.0):
    return np.array([rho * math.cos(theta), rho * math.sin(theta), z])


def rows(fn, points, *args):
    return np.array([fn(p, *args) for p in points])


# ---------------------------------------------------------------- eq. (2): arm coordination
LOWER_EDGES = [BANDS.r_min, BANDS.r_la, BANDS.r_lg]
UPPER_EDGES = [BANDS.r_ug, BANDS.r_ua, BANDS.r_max]


def edge_points():
    pts = []
    for edge in LOWER_EDGES:  # lower bands: rho, in the plane of the shoulder
        for off in (-EPS, 0.0, EPS):
            for theta in (0.0, 1.0, -2.5):
                pts.append(at(edge + off, theta))
    for edge in UPPER_EDGES:  # upper bands: d, with a height inside the restriction
        for off in (-EPS, 0.0, EPS):
            for z in (0.0, 0.2, -0.3):
                r = edge + off
                pts.append(at(math.sqrt(r * r - z * z), 0.7, z))
    return np.array(pts)


def test_arm_coordination_at_every_band_edge():
    pts = edge_points()
    got = laws.arm_coordination(pts, BANDS, V_MAX)
    np.testing.assert_allclose(got, rows(ref.arm_coordination, pts, BANDS, V_MAX), atol=1e-15)


def test_arm_coordination_values_the_paper_names():
    # Fig. 3: full speed towards the base's inside below R_LA, dead zone, full speed out past R_UA.
    v = laws.arm_coordination(
        [at(0.3, 0.0), at(0.6, 0.0), at(0.9, 0.0), at(0.52, 0.0)], BANDS, V_MAX
    )
    np.testing.assert_allclose(v[:, 0], [-0.2, 0.0, 0.2, -0.1], atol=1e-15)
    np.testing.assert_array_equal(v[:, 2], 0.0)


@given(coord, coord, st.floats(-1.0, 1.0), st.floats(0.05, 1.0))
def test_arm_coordination_random_points(x, y, z, v_max):
    r = np.array([x, y, z])
    np.testing.assert_allclose(
        laws.arm_coordination(r, BANDS, v_max), ref.arm_coordination(r, BANDS, v_max), atol=1e-15
    )


def test_arm_coordination_rho_zero_is_finite_and_documented():
    v = laws.arm_coordination([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3]], BANDS, V_MAX)
    np.testing.assert_array_equal(v, [[-V_MAX, 0.0, 0.0], [-V_MAX, 0.0, 0.0]])


@given(coord, coord, st.floats(-1.0, 1.0))
def test_lower_and_upper_cases_are_disjoint_under_mmopts_height_restriction(x, y, u):
    # Bands.z_limit is the height within which eq. (2)'s lower case (rho < R_LG) and upper
    # case (d > R_UG) never both hold; just above it, both do at rho just below R_LG.
    z = u * BANDS.z_limit
    rho = math.hypot(x, y)
    d = math.sqrt(x * x + y * y + z * z)
    assert not (rho < BANDS.r_lg and d > BANDS.r_ug)
    above = BANDS.z_limit * (1 + 1e-6)
    rho = BANDS.r_lg * (1 - 1e-9)
    assert rho < BANDS.r_lg and math.hypot(rho, above) > BANDS.r_ug  # the positive control


@given(angle, height, st.floats(0.0, 1.2))
def test_arm_coordination_gain_is_continuous_along_rays(theta, z, r):
    # The gain's slopes are 1/(R_LG - R_LA) and 1/(R_UA - R_UG); under the height
    # restriction it is Lipschitz in rho with the larger of the two (d' <= 1 in rho).
    h = 1e-7
    a, b = at(r, theta, z), at(r + h, theta, z)
    ga = laws.arm_coordination(a, BANDS, 1.0) @ laws.arm_coordination(a, BANDS, 1.0)
    gb = laws.arm_coordination(b, BANDS, 1.0) @ laws.arm_coordination(b, BANDS, 1.0)
    lip = max(1 / (BANDS.r_lg - BANDS.r_la), 1 / (BANDS.r_ua - BANDS.r_ug))
    assert abs(math.sqrt(gb) - math.sqrt(ga)) <= lip * h * (1 + 1e-6) + 1e-12


def test_arm_coordination_lower_case_wins_above_the_height_restriction():
    # rho in the lower ramp but d beyond R_UA: only possible above the restriction.
    r = at(0.5, 0.0, 0.6)
    assert math.sqrt(r @ r) > BANDS.r_ua
    np.testing.assert_allclose(laws.arm_coordination(r, BANDS, V_MAX), [-0.15, 0.0, 0.0])


def test_arm_coordination_broadcasts_over_batch_axes():
    r = np.random.default_rng(0).uniform(-1, 1, (4, 5, 3))
    v_max = np.linspace(0.1, 0.5, 5)
    got = laws.arm_coordination(r, BANDS, v_max)
    assert got.shape == (4, 5, 3)
    want = np.array(
        [[ref.arm_coordination(r[i, j], BANDS, v_max[j]) for j in range(5)] for i in range(4)]
    )
    np.testing.assert_allclose(got, want, atol=1e-15)


# ---------------------------------------------------------------- eq. (3)-(4): obstacles
def test_obstacle_repulsion_at_r_l_and_r_u():
    pts = np.array(
        [
            at(e + o, th)
            for e in (FIELD.r_l, FIELD.r_u)
            for o in (-EPS, 0.0, EPS)
            for th in (0.0, 2.0)
        ]
    )
    np.testing.assert_allclose(
        laws.obstacle_repulsion(pts, FIELD, V_MAX),
        rows(ref.obstacle_repulsion, pts, FIELD, V_MAX),
        atol=1e-15,
    )


@given(coord, coord, st.floats(-1, 1))
def test_obstacle_repulsion_random_points(x, y, z):
    r = np.array([x, y, z])
    np.testing.assert_allclose(
        laws.obstacle_repulsion(r, FIELD, V_MAX),
        ref.obstacle_repulsion(r, FIELD, V_MAX),
        atol=1e-15,
    )


def test_obstacle_repulsion_points_away_and_is_continuous_in_distance():
    d = np.linspace(0.0, 1.0, 100001)[1:]
    v = laws.obstacle_repulsion(np.stack([d, 0 * d, 0 * d], -1), FIELD, V_MAX)
    assert (v[:, 0] <= 0).all()  # obstacle on +x: pushed to -x
    assert np.abs(np.diff(v[:, 0])).max() <= V_MAX / (FIELD.r_u - FIELD.r_l) * 1e-5 * (1 + 1e-9)


def test_obstacle_at_base_centre_is_finite():
    np.testing.assert_array_equal(
        laws.obstacle_repulsion([0.0, 0.0, 0.0], FIELD, V_MAX), [-V_MAX, 0, 0]
    )


def test_combine_repulsions_nearest_and_capped_sum():
    v_each = np.array([[0.2, 0.0, 0.0], [0.0, 0.15, 0.0], [0.0, 0.0, 0.0]])
    dist = np.array([0.25, 0.4, 0.9])
    np.testing.assert_array_equal(laws.combine_repulsions(v_each, dist, FIELD, V_MAX), v_each[0])
    capped = ObstacleField(policy="capped_sum")
    got = laws.combine_repulsions(v_each, dist, capped, V_MAX)
    np.testing.assert_allclose(np.linalg.norm(got), V_MAX)
    np.testing.assert_allclose(got / np.linalg.norm(got), [0.8, 0.6, 0.0])
    small = laws.combine_repulsions(0.1 * v_each, dist, capped, V_MAX)
    np.testing.assert_allclose(small, 0.1 * v_each.sum(0))
    assert laws.combine_repulsions(np.zeros((0, 3)), np.zeros(0), FIELD, V_MAX).tolist() == [
        0,
        0,
        0,
    ]


# ---------------------------------------------------------------- eq. (5)-(6): arbitration
@given(
    arrays(np.float64, 3, elements=st.floats(-0.2, 0.2)),
    arrays(np.float64, 3, elements=st.floats(-0.2, 0.2)),
)
def test_arbitrate_is_the_mean_away_from_cancellation(a, b):
    a[2] = b[2] = 0.0
    if np.linalg.norm(a + b) <= 1e-9 * V_MAX:
        return
    np.testing.assert_allclose(laws.arbitrate(a, b, V_MAX), (a + b) / 2, atol=1e-17)


@given(angle)
def test_arbitrate_escapes_perpendicular_at_exact_cancellation(theta):
    a = V_MAX * np.array([math.cos(theta), math.sin(theta), 0.0])
    v = laws.arbitrate(a, -a, V_MAX)
    np.testing.assert_allclose(
        v, 0.5 * V_MAX * np.array([-math.sin(theta), math.cos(theta), 0.0]), atol=1e-16
    )
    right = laws.arbitrate(a, -a, V_MAX, Escape(side="right", kappa=0.3))
    np.testing.assert_allclose(
        right, 0.3 * V_MAX * np.array([math.sin(theta), -math.cos(theta), 0.0]), atol=1e-16
    )


def test_arbitrate_escape_needs_full_speed_and_can_be_disabled():
    a = np.array([0.1, 0.0, 0.0])  # |v_ba| < V_max: eq. (6) does not apply
    np.testing.assert_array_equal(laws.arbitrate(a, -a, V_MAX), [0, 0, 0])
    full = np.array([V_MAX, 0.0, 0.0])
    np.testing.assert_array_equal(
        laws.arbitrate(full, -full, V_MAX, Escape(enabled=False)), [0, 0, 0]
    )
    near = -full + np.array([0.0, 1e-3, 0.0])  # far outside the default tolerance
    np.testing.assert_allclose(laws.arbitrate(full, near, V_MAX), [0.0, 5e-4, 0.0])
    cone = Escape(tol=0.01)  # a wider escape cone catches it
    np.testing.assert_allclose(laws.arbitrate(full, near, V_MAX, cone), [0.0, 0.1, 0.0])


@given(
    arrays(np.float64, (4, 3), elements=st.floats(-0.2, 0.2)),
    st.sampled_from([Escape(), Escape(tol=0.5), Escape(enabled=False)]),
)
def test_arbitration_reports_where_eq6_made_the_command(a, escape):
    """One evaluation of eq. (6)'s condition serves the command and the report (the
    kernel the base tick calls): the command is arbitrate's, the flags escape_condition's."""
    a[:, 2] = 0.0
    a[1] = [V_MAX, 0.0, 0.0]
    b = -a[::-1]  # row 1 cancels at full speed (eq. 6 applies); the others need not
    b[1] = -a[1]
    v_b, hit = laws.arbitration_unchecked(a, b, np.float64(V_MAX), escape)
    np.testing.assert_array_equal(v_b, laws.arbitrate(a, b, V_MAX, escape))
    np.testing.assert_array_equal(hit, laws.escape_condition(a, b, np.float64(V_MAX), escape))
    assert hit.shape == (4,) and hit.dtype == bool and hit[1] == escape.enabled


def test_arbitrate_escape_from_the_paper_saddle():
    # Desired gripper too close on the far side of the base from an obstacle inside R_L:
    # the arm behaviour pushes the base onto the obstacle, the obstacle pushes it back.
    r_ob = at(0.2, 1.1)
    r_dgb = at(0.3, 1.1 + math.pi)
    v_ba = laws.arm_coordination(r_dgb, BANDS, V_MAX)
    v_bo = laws.obstacle_repulsion(r_ob, FIELD, V_MAX)
    v_b = laws.arbitrate(v_ba, v_bo, V_MAX)
    assert np.linalg.norm(v_b) == pytest.approx(0.5 * V_MAX)
    assert abs(v_b @ r_ob) <= 1e-15


@given(
    angle,
    st.floats(0.0, FIELD.r_l),
    coord,
    coord,
    st.floats(-0.3, 0.3),
    st.sampled_from([1e-9, 1e-3, 0.1]),
)
def test_theorem_2_1_inside_r_l_the_base_never_closes_on_the_obstacle(theta, dist, x, y, z, tol):
    escape = Escape(tol=tol)
    r_ob = at(dist, theta)
    v_ba = laws.arm_coordination([x, y, z], BANDS, V_MAX)
    v_bo = laws.obstacle_repulsion(r_ob, FIELD, V_MAX)
    for a in (v_ba, -v_bo, -v_bo * (1 - tol / 2) + tol / 3 * V_MAX * np.array([0, 1, 0])):
        v_b = laws.arbitrate(a, v_bo, V_MAX, escape)
        unit = r_ob / dist if dist > 0 else np.array([1.0, 0.0, 0.0])
        closing = v_b @ unit  # d/dt |r_ob| = -v_b . r_ob/|r_ob|
        # Eq. (5) gives V(1 + cos a)/2 >= 0; eq. (6) may close by at most kappa V tol.
        assert -closing >= -escape.kappa * V_MAX * tol - 1e-16


# ---------------------------------------------------------------- eq. (12): coordination factor
def test_coordination_factor_at_every_band_edge():
    pts = edge_points()
    np.testing.assert_allclose(
        laws.coordination_factor(pts, BANDS), rows(ref.coordination_factor, pts, BANDS), atol=1e-15
    )


@given(coord, coord, st.floats(-1, 1))
def test_coordination_factor_random_points(x, y, z):
    r = np.array([x, y, z])
    c = laws.coordination_factor(r, BANDS)
    assert 0.0 <= c <= 1.0
    assert c == pytest.approx(ref.coordination_factor(r, BANDS), abs=1e-15)


@given(coord, coord, st.floats(-1, 1))
def test_coordination_factor_of_one_point_is_the_vectorised_one(x, y, z):
    vectorised = float(laws.coordination_factor(np.array([x, y, z]), BANDS))
    assert laws.coordination_factor_one((x, y, z), BANDS) == pytest.approx(vectorised, abs=1e-14)


def test_coordination_factor_of_one_point_at_every_band_edge():
    pts = edge_points()
    one = [laws.coordination_factor_one(p, BANDS) for p in pts]
    np.testing.assert_allclose(one, laws.coordination_factor(pts, BANDS), rtol=0, atol=1e-14)


@given(
    arrays(np.float64, 3, elements=st.floats(-1.2, 1.2)),
    arrays(np.float64, 3, elements=st.floats(-1e-6, 1e-6)),
)
def test_coordination_factor_is_lipschitz_continuous(r, dr):
    # With rho in the lower ramp's value too (our reading), C is continuous everywhere.
    lip = max(1 / (BANDS.r_lg - BANDS.r_min), 1 / (BANDS.r_max - BANDS.r_ug))
    dc = abs(laws.coordination_factor(r + dr, BANDS) - laws.coordination_factor(r, BANDS))
    assert dc <= lip * np.linalg.norm(dr) * (1 + 1e-9) + 1e-15


# ---------------------------------------------------------------- eq. (10): reference rate
@given(
    arrays(np.float64, 3, elements=st.floats(-3, 3)),
    arrays(np.float64, 3, elements=st.floats(-0.1, 0.1)),
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
)
def test_reference_rate_matches_eq_10(dr, err, r_dgb):
    got = laws.reference_rate(dr, err, r_dgb, BANDS, 0.05)
    speed = np.linalg.norm(dr)
    assert math.isfinite(got) and got >= 0
    if speed > 1e-9:
        want = 0.05 * math.exp(-np.linalg.norm(err)) * ref.coordination_factor(r_dgb, BANDS) / speed
        assert got == pytest.approx(want, rel=1e-13, abs=1e-300)


def test_reference_rate_on_a_stationary_parametrisation_is_finite():
    assert math.isfinite(laws.reference_rate([0, 0, 0], [0, 0, 0], at(0.6), BANDS, 0.05))


# ---------------------------------------------------------------- eq. (13): gripper
@given(
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
    arrays(np.float64, 3, elements=st.floats(-1, 1)),
    st.floats(0.001, 0.999),
)
def test_gripper_position_command_is_the_blend(r_gb, r_dgb, gamma):
    got = laws.gripper_position_command(r_gb, r_dgb, gamma)
    np.testing.assert_allclose(got, (1 - gamma) * r_gb + gamma * r_dgb, atol=1e-15)


def test_gripper_forms_agree_at_the_continuous_equivalent_gain():
    from mmopt import Gains

    f_arm, ticks = 65.0, 130
    gains = Gains(gamma=0.05)
    goal, r = np.array([0.6, 0.1, 0.0]), np.array([0.5, 0.0, 0.05])
    for _ in range(ticks):
        r = laws.gripper_position_command(r, goal, gains.gamma)
    g_c = gains.gamma_continuous(f_arm)
    assert g_c == pytest.approx(-math.log(0.95) * 65)
    want = goal + (np.array([0.5, 0.0, 0.05]) - goal) * math.exp(-g_c * ticks / f_arm)
    np.testing.assert_allclose(r, want, atol=1e-14)
    np.testing.assert_allclose(laws.gripper_velocity([0.01, 0, 0], g_c), [0.01 * g_c, 0, 0])


# ---------------------------------------------------------------- bad input
LAW_CALLS = {
    "arm_coordination": lambda r: laws.arm_coordination(r, BANDS, V_MAX),
    "obstacle_repulsion": lambda r: laws.obstacle_repulsion(r, FIELD, V_MAX),
    "coordination_factor": lambda r: laws.coordination_factor(r, BANDS),
    "arbitrate": lambda r: laws.arbitrate(r, r, V_MAX),
    "reference_rate": lambda r: laws.reference_rate(r, r, r, BANDS, 0.05),
    "gripper_velocity": lambda r: laws.gripper_velocity(r, 1.0),
    "gripper_position_command": lambda r: laws.gripper_position_command(r, r, 0.05),
}


@pytest.mark.parametrize("name", LAW_CALLS)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_raises_a_clear_error(name, bad):
    with pytest.raises(InputError, match="finite") as info:
        LAW_CALLS[name](np.array([[0.5, 0.0, 0.0], [0.1, bad, 0.0]]))
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize("name", LAW_CALLS)
def test_wrong_shape_raises_a_clear_error(name):
    with pytest.raises(InputError, match=r"shape \(\.\.\., 3\)"):
        LAW_CALLS[name](np.zeros((4, 2)))


@pytest.mark.parametrize("v_max", [0.0, -0.2])
def test_non_positive_speed_in_a_law_is_a_config_error(v_max):
    with pytest.raises(ConfigError, match="v_max"):
        laws.arm_coordination([0.5, 0, 0], BANDS, v_max)
    with pytest.raises(ConfigError, match="gamma"):
        laws.gripper_position_command([0.5, 0, 0], [0.5, 0, 0], 1.0)


@given(
    st.floats(-320, 300),
    st.floats(-320, 300),
    st.sampled_from([-1.0, 1.0]),
    st.sampled_from([-1.0, 1.0]),
)
def test_directions_are_unit_and_behaviours_within_v_max_at_every_magnitude(ex, ey, sx, sy):
    """Subnormal and huge components: the direction is scaled before it is squared."""
    r = np.array([sx * 10.0**ex, sy * 10.0**ey, 0.0])
    n, _ = planar_direction(r)
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-15)
    for v in (
        laws.arm_coordination(r, BANDS, V_MAX),
        laws.obstacle_repulsion(r, FIELD, V_MAX),
    ):
        assert np.isfinite(v).all() and np.linalg.norm(v) <= V_MAX * (1 + 1e-15)


# ------------------------------------------------- every finite input, every law: finite, bounded
magnitude = st.one_of(
    st.just(0.0),
    st.builds(lambda e, sign: sign * 10.0**e, st.floats(-320, 308.2), st.sampled_from([-1.0, 1.0])),
)
vector = st.tuples(magnitude, magnitude, magnitude).map(np.array)
planar = st.tuples(magnitude, magnitude, st.just(0.0)).map(np.array)
positive = st.builds(lambda e: 10.0**e, st.floats(-300, 300))


def _norm(v):
    """|v| without overflow or underflow (numpy's norm squares as it stands)."""
    m = np.abs(v).max()
    return 0.0 if m == 0 else m * np.sqrt(np.sum((v / m) ** 2))


def _finite_or_overflow(law, *args):
    """The law's output, or None where it says (InputError) that finite inputs overflowed."""
    try:
        out = law(*args)
    except InputError as err:
        assert "overflows float64" in str(err)
        return None
    assert np.isfinite(out).all()
    return out


@given(vector, planar, planar, st.sampled_from([1e-9, 1e-3]))
@example(np.array([0.0, -(10**308.125), -(10**308.125)]), np.zeros(3), np.zeros(3), 1e-9)
@example(np.array([1.3e308, 1.3e308, 0.0]), np.zeros(3), np.zeros(3), 1e-9)  # rho overflows
def test_every_finite_input_gives_a_finite_command_within_v_max(r, a, b, tol):
    escape = Escape(tol=tol)
    for v in (laws.arm_coordination(r, BANDS, V_MAX), laws.obstacle_repulsion(r, FIELD, V_MAX)):
        assert np.isfinite(v).all() and _norm(v) <= V_MAX * (1 + 1e-12)
    v_b = laws.arbitrate(a, b, V_MAX, escape)
    with np.errstate(over="ignore"):
        bound = max(_norm(a / 2) + _norm(b / 2), escape.kappa * V_MAX)
    assert np.isfinite(v_b).all() and _norm(v_b) <= bound * (1 + 1e-12)
    both = np.stack([a, b])
    capped = laws.combine_repulsions(both, [1.0, 2.0], ObstacleField(policy="capped_sum"), V_MAX)
    assert np.isfinite(capped).all() and _norm(capped) <= V_MAX * (1 + 1e-12)
    with np.errstate(over="ignore"):
        total = a + b
    if np.abs(total).max() > 1e-300:  # a sum that is not zero (or overflows)
        assert np.abs(capped).max() > 0.0  # capped, not lost
    assert 0.0 <= laws.coordination_factor(r, BANDS) <= 1.0


@given(vector, vector, vector, positive, positive, st.floats(1e-6, 1 - 1e-6))
def test_every_finite_input_gives_a_finite_rate_and_gripper_command(dr, e, r, v0, gamma, blend):
    rate = _finite_or_overflow(laws.reference_rate, dr, e, r, BANDS, v0)
    if rate is not None:
        assert 0.0 <= rate <= v0 / max(_norm(dr), laws.MIN_PATH_SPEED) * (1 + 1e-12)
    _finite_or_overflow(laws.gripper_velocity, e, gamma)
    _finite_or_overflow(laws.gripper_position_command, e, r, blend)


@pytest.mark.parametrize(
    "call",
    [
        lambda: laws.obstacle_gain(np.nan, FIELD),
        lambda: laws.repulsion_from(np.array(np.nan), np.array([1.0, 0, 0]), FIELD, V_MAX),
        lambda: laws.repulsion_from(np.array(0.1), np.array([np.nan, 0, 0]), FIELD, V_MAX),
        lambda: laws.arm_coordination_gain(np.nan, 0.5, BANDS),
        lambda: laws.arm_coordination_gain(0.5, np.inf, BANDS),
        lambda: laws.escape_condition(np.array([np.nan, 0, 0]), np.zeros(3), V_MAX, Escape()),
    ],
    ids=[
        "obstacle_gain",
        "repulsion_from distance",
        "repulsion_from away",
        "gain rho",
        "gain d",
        "escape_condition",
    ],
)
def test_nan_or_infinity_into_any_law_is_an_input_error(call):
    with pytest.raises(InputError, match="finite"):
        call()


@pytest.mark.parametrize(
    "call",
    [
        lambda: laws.arbitrate(np.zeros((2, 3)), np.zeros((3, 3)), V_MAX),
        lambda: laws.reference_rate(
            np.ones((2, 3)), np.zeros((3, 3)), np.ones((2, 3)), BANDS, 0.05
        ),
        lambda: laws.gripper_position_command(np.zeros((2, 3)), np.zeros((4, 3)), 0.05),
        lambda: laws.escape_condition(np.zeros((2, 3)), np.zeros((5, 3)), V_MAX, Escape()),
    ],
    ids=["arbitrate", "reference_rate", "gripper_position_command", "escape_condition"],
)
def test_batch_shapes_that_do_not_broadcast_are_an_input_error(call):
    with pytest.raises(InputError, match="broadcast"):
        call()
