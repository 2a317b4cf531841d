"""Hostile input through the Python API: a value is taken, or refused, whatever its type
(Python's or numpy's), a refusal is a ConfigError or an InputError naming the argument,
and a finite input gives a finite output."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmopt import laws
from mmopt.errors import ConfigError, InputError
from mmopt.obstacles import PointObstacle, PolygonObstacle, SegmentObstacle, obstacle_behaviour
from mmopt.params import Bands, ObstacleField
from mmopt.problem import SETTINGS_SECTIONS
from mmopt.values import MAX_MAGNITUDE

#: The settings sections' fields with a plain default: (section, class, field, default).
PLAIN_FIELDS = [
    (section, cls, f.name, f.default)
    for section, cls in SETTINGS_SECTIONS.items()
    for f in dataclasses.fields(cls)
    if f.init and type(f.default) in (bool, int, float)
]


def _numpy_twin(value):
    if isinstance(value, bool):
        return np.bool_(value)
    return np.int64(value) if isinstance(value, int) else np.float64(value)


@pytest.mark.parametrize(("section", "cls", "name", "default"), PLAIN_FIELDS)
def test_a_numpy_scalar_is_taken_where_the_plain_value_is(section, cls, name, default):
    """Every plain field of every settings section: its default given as numpy's scalar
    builds the same settings, with the plain type stored."""
    plain, twin = cls(**{name: default}), cls(**{name: _numpy_twin(default)})
    assert twin == plain and type(getattr(twin, name)) is type(getattr(plain, name))


@pytest.mark.parametrize(("section", "cls", "name", "default"), PLAIN_FIELDS)
def test_a_value_of_the_wrong_kind_is_one_config_error_naming_the_field(
    section, cls, name, default
):
    """A string, None or a list where a number or a flag goes: a ConfigError naming
    ``section.name``; a number of magnitude 1e300 likewise."""
    bad = ["fast", None, [default]] + ([] if isinstance(default, bool) else [1e300])
    for value in bad:
        with pytest.raises(ConfigError) as info:
            cls(**{name: value})
        assert info.value.field == f"{section}.{name}"


LAWS = [
    ("coordination_factor", lambda x: laws.coordination_factor(x, Bands())),
    ("arm_coordination", lambda x: laws.arm_coordination(x, Bands(), 0.2)),
    ("obstacle_repulsion", lambda x: laws.obstacle_repulsion(x, ObstacleField(), 0.2)),
    (
        "obstacle_behaviour",
        lambda x: obstacle_behaviour(x, [PointObstacle((0, 0))], ObstacleField(), 0.2),
    ),
]


@pytest.mark.parametrize(("law", "call"), LAWS, ids=[n for n, _ in LAWS])
@pytest.mark.parametrize("value", ["abc", None, object(), [[1.0, 2.0, 3.0], [1.0]], [np.nan] * 3])
def test_a_law_given_no_numbers_is_an_input_error(law, call, value):
    with pytest.raises(InputError):
        call(value)


@pytest.mark.parametrize(
    "make",
    [
        lambda v: PointObstacle(at=(v, 0.0)),
        lambda v: SegmentObstacle(start=(0.0, 0.0), end=(v, 1.0)),
        lambda v: PolygonObstacle(vertices=((0.0, 0.0), (v, 0.0), (0.0, 1.0))),
    ],
    ids=["point", "segment", "polygon"],
)
def test_an_obstacle_beyond_the_magnitude_limit_or_not_numbers_is_a_config_error(make):
    make(MAX_MAGNITUDE)  # at the limit: taken
    for v in (2 * MAX_MAGNITUDE, 1e308, "far", None):
        with pytest.raises(ConfigError):
            make(v)


coordinate = st.floats(-1.79e308, 1.79e308, allow_nan=False, allow_infinity=False)
placed = st.floats(-MAX_MAGNITUDE, MAX_MAGNITUDE, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(coordinate, coordinate),
    st.tuples(placed, placed),
    st.sampled_from(["nearest", "capped_sum"]),
)
def test_the_obstacle_behaviour_is_finite_for_every_finite_base(base, at, policy):
    """Any obstacle the constructors take and any finite base: a finite behaviour within
    V_max and a finite, non-negative clearance, or, for a base whose distance passes
    float64's largest number, an InputError saying so."""
    field = ObstacleField(policy=policy)
    try:
        v_bo, clearance = obstacle_behaviour(np.array(base), [PointObstacle(at=at)], field, 0.2)
    except InputError as err:
        assert "overflows float64" in str(err)
        assert np.hypot(*np.subtract(base, at)) == np.inf
        return
    assert np.isfinite(v_bo).all() and np.linalg.norm(v_bo) <= 0.2 * (1 + 1e-12)
    assert np.isfinite(clearance) and clearance >= 0.0


@pytest.mark.parametrize("value", [None, 3.0, ["problems/paper_experiment.toml"]])
def test_load_problem_given_no_path_is_a_config_error(value):
    from mmopt import load_problem

    with pytest.raises(ConfigError, match="the path of a problem file"):
        load_problem(value)


@pytest.mark.parametrize("value", [None, 1.0, np.float32(1.0), (1.0, "a"), (1e300, 0.0)])
def test_an_obstacle_moved_to_no_point_names_the_field(value):
    from mmopt import load_problem
    from mmopt.errors import ProblemFileError

    p = load_problem(Path(__file__).resolve().parent.parent / "problems" / "paper_experiment.toml")
    with pytest.raises(ProblemFileError) as info:
        p.with_values({"obstacles[0].at": value})
    assert info.value.field == "obstacles[0].at"
    assert p.with_values({"obstacles[0].at": (2.0, -0.5)}).obstacles[0].at == (2.0, -0.5)
