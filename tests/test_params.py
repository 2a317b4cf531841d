"""Every ConfigError path of the parameter objects."""

import math

import pytest

from mmopt import Bands, ConfigError, Escape, Gains, ObstacleField, Rates

NAMES = ("r_min", "r_la", "r_lg", "r_ug", "r_ua", "r_max")


def test_paper_defaults():
    b = Bands()
    assert (b.r_min, b.r_la, b.r_lg, b.r_ug, b.r_ua, b.r_max) == (
        0.40,
        0.48,
        0.56,
        0.64,
        0.72,
        0.80,
    )
    assert b.z_limit == pytest.approx(math.sqrt(0.64**2 - 0.56**2))
    assert round(b.z_limit, 2) == 0.31
    assert (ObstacleField().r_l, ObstacleField().r_u, ObstacleField().policy) == (
        0.3,
        0.6,
        "nearest",
    )
    g = Gains()
    assert (g.v_max, g.v0, g.gamma, g.gripper) == (0.2, 0.05, 0.05, "position")
    assert g.gamma_continuous(65.0) == pytest.approx(3.334, abs=1e-3)
    r = Rates()
    assert (r.arm_hz, r.base_hz, r.odometry_hz) == (65.0, 2.0, 5.0)


def test_error_is_a_value_error_naming_field_value_and_expectation():
    with pytest.raises(ValueError) as info:
        Bands(r_lg=0.9)
    err = info.value
    assert isinstance(err, ConfigError)
    assert (err.field, err.value) == ("bands.r_ug", 0.64)
    assert str(err) == "bands.r_ug = 0.64: expected a value greater than bands.r_lg = 0.9"


@pytest.mark.parametrize("i", range(5))
def test_bands_must_strictly_increase(i):
    lo, hi = NAMES[i], NAMES[i + 1]
    value = getattr(Bands(), hi)
    with pytest.raises(ConfigError, match=f"bands.{hi} = .*greater than bands.{lo}"):
        Bands(**{lo: value})


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [0.0, -0.4, math.nan, math.inf, "0.5", True, None])
def test_bands_must_be_positive_finite_numbers(name, bad):
    with pytest.raises(ConfigError, match=f"bands.{name}"):
        Bands(**{name: bad})


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"r_l": 0.6, "r_u": 0.6}, "field.r_u"),
        ({"r_l": 0.7}, "field.r_u"),
        ({"r_l": -0.1}, "field.r_l"),
        ({"r_u": math.nan}, "field.r_u"),
        ({"policy": "sum"}, "field.policy"),
    ],
)
def test_obstacle_field_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        ObstacleField(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"v_max": 0.0}, "gains.v_max"),
        ({"v_max": -0.2}, "gains.v_max"),
        ({"v0": 0.0}, "gains.v0"),
        ({"gamma": -1.0}, "gains.gamma"),
        ({"gamma": 1.0}, "gains.gamma"),
        ({"gamma": math.inf, "gripper": "velocity"}, "gains.gamma"),
        ({"gripper": "torque"}, "gains.gripper"),
    ],
)
def test_gains_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        Gains(**kwargs)


def test_velocity_form_takes_gains_above_one():
    assert Gains(gamma=3.33, gripper="velocity").gamma_continuous(65.0) == 3.33


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"enabled": "yes"}, "escape.enabled"),
        ({"tol": 0.0}, "escape.tol"),
        ({"tol": 1.5}, "escape.tol"),
        ({"kappa": 1.0}, "escape.kappa"),
        ({"kappa": 0.0}, "escape.kappa"),
        ({"side": "up"}, "escape.side"),
    ],
)
def test_escape_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        Escape(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"profile": "fast"}, "rates.profile"),
        ({"arm_hz": 0.0}, "rates.arm_hz"),
        ({"base_hz": -2.0}, "rates.base_hz"),
        ({"odometry_hz": math.nan}, "rates.odometry_hz"),
    ],
)
def test_rates_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        Rates(**kwargs)


def test_rates_profiles_and_overrides():
    assert Rates(profile="ideal").base_hz == 1000.0
    assert Rates(odometry_hz=20).odometry_hz == 20.0


def test_parameters_are_frozen():
    with pytest.raises(AttributeError):
        Bands().r_min = 0.1  # type: ignore[misc]


def test_every_mmopt_error_pickles_as_itself():
    """A worker process's error reaches the parent whole (sweeps, reproduce)."""
    import pickle

    from mmopt.errors import (
        ConfigError,
        InputError,
        ProblemFileError,
        SolverFailed,
        SweepIncomplete,
        SweepLocked,
    )

    for err in (
        ConfigError("gains.v_max", -1.0, "a positive number"),
        ProblemFileError("p.toml", "gains.v_max", -1.0, "a positive number"),
        InputError("r", "holds NaN"),
        SolverFailed(None, None, "osqp", "primal infeasible"),
        SweepLocked("out", "pid 12"),
        SweepIncomplete("out", 2, 8, 3, "BrokenProcessPool"),
    ):
        again = pickle.loads(pickle.dumps(err))
        assert type(again) is type(err) and str(again) == str(err)
        assert again.__dict__.keys() >= {k for k in err.__dict__ if k != "_made_with"}
