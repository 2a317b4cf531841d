"""Walls and polygons: closest points against brute force, and the field they make."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmopt import (
    ConfigError,
    ObstacleField,
    PointObstacle,
    PolygonObstacle,
    SegmentObstacle,
    laws,
    obstacle_behaviour,
)

FIELD = ObstacleField()
V_MAX = 0.2
xy = st.floats(-3, 3, allow_nan=False)


def brute_segment_distance(p, a, b, n=20001):
    t = np.linspace(0, 1, n)[:, None]
    return np.linalg.norm(a + t * (b - a) - p, axis=1).min()


@given(xy, xy)
def test_segment_distance_matches_brute_force(x, y):
    wall = SegmentObstacle((-1.0, 0.5), (2.0, 1.5))
    off = wall.offset(np.array([x, y]))
    want = brute_segment_distance(np.array([x, y]), np.array([-1.0, 0.5]), np.array([2.0, 1.5]))
    assert off.distance == pytest.approx(want, abs=2e-4)
    assert np.linalg.norm(off.away) == pytest.approx(1.0)
    assert off.away[2] == 0.0


def test_point_obstacle_behaviour_equals_the_point_law():
    base = np.random.default_rng(1).uniform(-1, 2, (50, 2))
    obstacle = PointObstacle((0.5, 0.3))
    v, clearance = obstacle_behaviour(base, [obstacle], FIELD, V_MAX)
    r_ob = np.c_[np.asarray(obstacle.at) - base, np.zeros(50)]
    np.testing.assert_allclose(v, laws.obstacle_repulsion(r_ob, FIELD, V_MAX), atol=1e-16)
    np.testing.assert_allclose(clearance, np.linalg.norm(r_ob, axis=1))


def test_polygon_inside_outside_and_push_direction():
    square = PolygonObstacle(((0, 0), (1, 0), (1, 1), (0, 1)))
    base = np.array([[0.5, 0.2], [0.5, 0.9], [2.0, 0.5], [-0.1, -0.1]])
    off = square.offset(base)
    np.testing.assert_allclose(off.distance, [0.0, 0.0, 1.0, np.hypot(0.1, 0.1)])
    np.testing.assert_allclose(off.away[:2, :2], [[0, -1], [0, 1]])  # out through the nearest side
    np.testing.assert_allclose(off.away[2, :2], [1, 0])
    v, _ = obstacle_behaviour(base, [square], FIELD, V_MAX)
    np.testing.assert_allclose(np.linalg.norm(v[:2], axis=1), V_MAX)


def test_nearest_policy_picks_the_nearest_obstacle():
    obstacles = [PointObstacle((0.0, 0.0)), SegmentObstacle((1.0, -1.0), (1.0, 1.0))]
    v, clearance = obstacle_behaviour(np.array([0.7, 0.0]), obstacles, FIELD, V_MAX)
    np.testing.assert_allclose(v, [-V_MAX, 0, 0])  # the wall at 0.3 beats the point at 0.7
    assert clearance == pytest.approx(0.3)


def test_no_obstacles_means_no_repulsion():
    v, clearance = obstacle_behaviour(np.zeros((3, 2)), [], FIELD, V_MAX)
    assert v.shape == (3, 3) and not v.any() and np.isinf(clearance).all()


@pytest.mark.parametrize(
    "make",
    [
        lambda: PointObstacle((np.nan, 0.0)),
        lambda: PointObstacle((1.0, 2.0, 3.0)),
        lambda: SegmentObstacle((0, 0), (0, 0)),
        lambda: PolygonObstacle(((0, 0), (1, 0))),
    ],
)
def test_bad_obstacles_are_config_errors(make):
    with pytest.raises(ConfigError, match="obstacle"):
        make()


def _crossing_by_every_pair(v):
    """The first crossing pair of edges by testing every pair (the definition, O(n^2))."""
    from mmopt.obstacles import _meet

    n = len(v)
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            a, b = v[i][None], v[(i + 1) % n][None]
            c, d = v[j][None], v[(j + 1) % n][None]
            if _meet(a, b, c, d)[0]:
                return i, j
    return None


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-4, 4), st.integers(-4, 4)), min_size=3, max_size=9, unique=True)
)
def test_the_polygon_sweep_finds_the_first_crossing_every_pair_finds(points):
    # integer vertices: many collinear touches and crossings, the hard cases
    from mmopt.obstacles import _crossing_edges

    v = np.asarray(points, dtype=np.float64)
    assert _crossing_edges(v) == _crossing_by_every_pair(v)


def test_a_polygon_of_twelve_thousand_vertices_is_checked_and_a_crossing_found():
    from mmopt.obstacles import _crossing_edges

    t = np.linspace(0.0, 2 * np.pi, 12000, endpoint=False)
    circle = np.c_[np.cos(t), np.sin(t)]
    PolygonObstacle(vertices=tuple(map(tuple, circle)))  # simple: accepted
    bowtie = circle.copy()
    bowtie[[100, 6100]] = bowtie[[6100, 100]]  # two vertices swapped across: edges cross
    assert _crossing_edges(bowtie) is not None
    with pytest.raises(ConfigError, match="simple polygon"):
        PolygonObstacle(vertices=tuple(map(tuple, bowtie)))
