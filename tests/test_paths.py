"""Paths: derivatives against finite differences, arc length, the height restriction."""

import math

import numpy as np
import pytest

from mmopt import Bands, ConfigError, PolylinePath, SinusoidPath, SplinePath, check_height

PATHS = {
    "sinusoid": SinusoidPath(
        x0=-0.5, x1=3.0, y0=0.2, amplitude=0.4, wavelength=1.7, phase=0.3, z=0.1
    ),
    "polyline": PolylinePath(((0, 0, 0), (1, 0, 0.1), (1, 2, 0.1), (3, 2.5, -0.2))),
    "spline": SplinePath(((0, 0, 0), (1, 0.5, 0.1), (2, 0, -0.1), (3, 1, 0.05), (4, 0.8, 0.0))),
}


@pytest.mark.parametrize("name", PATHS)
def test_derivative_matches_central_differences(name):
    path = PATHS[name]
    s = np.linspace(0.01, path.s_end - 0.01, 997)
    if name == "polyline":  # stay off the corners
        s = s[np.min(np.abs(s[:, None] - path._cum[None, :]), axis=1) > 1e-4]
    h = 1e-6
    fd = (path.position(s + h) - path.position(s - h)) / (2 * h)
    np.testing.assert_allclose(path.derivative(s), fd, atol=1e-7)


@pytest.mark.parametrize("name", PATHS)
def test_one_point_is_the_arrays_answer_to_the_bit(name):
    """A float ``s`` (a controller's tick) takes the scalar arithmetic where a path has
    one: the same numbers as the arrays' form, at vertices and beyond both ends too."""
    path = PATHS[name]
    s = np.r_[np.linspace(-0.5, path.s_end + 0.5, 301), getattr(path, "_cum", [])]
    for fn in (path.position, path.derivative):
        many = fn(s)
        one = np.array([fn(float(u)) for u in s])
        np.testing.assert_array_equal(one, many)


@pytest.mark.parametrize("name", PATHS)
def test_arc_length_matches_a_fine_polyline(name):
    path = PATHS[name]
    s = np.linspace(0, path.s_end, 200001)
    if name == "polyline":  # sample the corners too: a chord that cuts one is shorter
        s = np.union1d(s, path._cum)
    p = path.position(s)
    assert path.length == pytest.approx(np.linalg.norm(np.diff(p, axis=0), axis=1).sum(), rel=1e-8)


def test_ends_and_clamping():
    path = PATHS["spline"]
    np.testing.assert_allclose(path.position(0.0), [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(path.position(path.s_end + 5), [4, 0.8, 0.0], atol=1e-12)
    assert path.position(np.zeros((2, 3))).shape == (2, 3, 3)


def test_max_abs_z_is_exact():
    assert PATHS["sinusoid"].max_abs_z() == 0.1
    assert PATHS["polyline"].max_abs_z() == 0.2
    spline = PATHS["spline"]
    dense = np.abs(spline.position(np.linspace(0, spline.s_end, 400001))[:, 2]).max()
    assert spline.max_abs_z() == pytest.approx(dense, abs=1e-9)
    assert spline.max_abs_z() >= dense


def test_height_restriction():
    bands = Bands()
    assert check_height(PATHS["spline"], bands) > 0
    high = SinusoidPath(z=0.35)
    with pytest.raises(ConfigError, match=r"height restriction.*deliberate"):
        check_height(high, bands)
    assert check_height(high, bands, deliberate=True) == pytest.approx(bands.z_limit - 0.35)
    assert math.isclose(bands.z_limit, 0.30983866769659335)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: SinusoidPath(x1=-1.0), "path.x1"),
        (lambda: SinusoidPath(wavelength=0.0), "path.wavelength"),
        (lambda: SinusoidPath(amplitude=math.nan), "path.amplitude"),
        (lambda: PolylinePath(((0, 0, 0),)), "path.points"),
        (lambda: PolylinePath(((0, 0, 0), (0, 0, 0))), r"path.points\[1\]"),
        (lambda: SplinePath(((0, 0, 0), (1, 1, 1))), "path.waypoints"),
        (lambda: SplinePath(((0, 0, 0), (1, 1, 0), (1, 1, 0))), r"path.waypoints\[2\]"),
    ],
)
def test_bad_paths_are_config_errors(make, field):
    with pytest.raises(ConfigError, match=field):
        make()
