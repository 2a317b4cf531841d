"""Parameter ranges and obstacle placements the bound searches may vary (``[verify]``).

A problem file may allow the verifier to search over more than initial states::

    [verify]
    ranges = [
        { field = "gains.v_max", low = 0.15, high = 0.25 },
        { field = "obstacles[0].at", low = [0.9, -0.3], high = [1.1, -0.1] },
    ]

Each range adds dimensions to the bound searches (:mod:`mmopt.verify.bounds`): a sample is
an initial state and a value in every range; its rollouts use that case's parameters (set
with :func:`mmopt.fields.set_field`, as sweep axes and ``replay --set`` are; the cases
stacked as the closed loop stacks them), and a counterexample is replayed with them and
reported with them (``mmopt replay ... --set gains.v_max=0.2``).
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from mmopt.errors import ConfigError
from mmopt.obstacles import PointObstacle

#: The fields a range may vary: a parameter object's numeric fields, and point obstacles.
SECTIONS = ("bands", "field", "gains", "escape")
_OBSTACLE = re.compile(r"obstacles\[(\d+)\]\.at")  # matched whole: fullmatch


@dataclass(frozen=True)
class Range:
    """One searched parameter: ``field`` between ``low`` and ``high`` (numbers or points)."""

    field: str
    low: tuple[float, ...]
    high: tuple[float, ...]

    def to_data(self) -> dict[str, Any]:
        """The range as its entry of ``[verify] ranges``."""
        point = self.point
        low, high = (list(self.low), list(self.high)) if point else (self.low[0], self.high[0])
        return {"field": self.field, "low": low, "high": high}

    @property
    def dims(self) -> int:
        return len(self.low)

    @property
    def point(self) -> bool:
        """Whether the value is a point (an obstacle's position, or more than one number)."""
        return self.dims > 1 or moved_obstacle(self.field) is not None

    def column(self, u: np.ndarray) -> np.ndarray:
        """The values at many ``u`` (n, dims) in [0, 1]^dims: (n,) numbers, or (n, dims)
        points."""
        low, high = np.asarray(self.low), np.asarray(self.high)
        v = low + np.asarray(u) * (high - low)
        return v if self.point else v[:, 0]

    def value(self, u: np.ndarray) -> Any:
        """The value at ``u`` in [0, 1]^dims (a float, or a list for a point)."""
        v = self.column(np.asarray(u)[None])[0]
        return v.tolist() if self.point else float(v)


def check_field(problem: Any, field: str, value: Any) -> None:
    """Refuse a ``field`` a range may not vary (see the module) for ``problem``.

    Raises:
        ConfigError: if the field is not a numeric parameter or a point obstacle's position.
    """
    k = moved_obstacle(field)
    if k is not None:
        if k >= len(problem.obstacles) or not isinstance(problem.obstacles[k], PointObstacle):
            raise ConfigError(field, value, "the position of one of the problem's point obstacles")
        return
    section, _, name = field.partition(".")
    if section not in SECTIONS or not hasattr(getattr(problem, section), name):
        known = ", ".join(f"{s}.<name>" for s in SECTIONS)
        raise ConfigError(field, value, f"one of {known}, obstacles[i].at")
    if not isinstance(getattr(getattr(problem, section), name), float):
        raise ConfigError(field, value, "a numeric parameter")


def parse_ranges(items: Any, problem: Any) -> tuple[Range, ...]:
    """``[verify] ranges`` as :class:`Range` s, each checked against ``problem``."""
    if not isinstance(items, list):
        raise ConfigError("verify.ranges", items, "an array of inline tables {field, low, high}")
    out = []
    for i, item in enumerate(items):
        where = f"verify.ranges[{i}]"
        if not isinstance(item, dict) or set(item) != {"field", "low", "high"}:
            raise ConfigError(where, item, "a table with exactly field, low and high")
        low, high = np.atleast_1d(item["low"]), np.atleast_1d(item["high"])
        ok = (
            low.shape == high.shape
            and low.ndim == 1
            and np.issubdtype(low.dtype, np.number)
            and np.issubdtype(high.dtype, np.number)
            and np.all(np.isfinite(low))
            and np.all(np.isfinite(high))
            and np.all(low <= high)
        )
        if not ok:
            raise ConfigError(f"{where}.low", [item["low"], item["high"]], "numbers low <= high")
        r = Range(str(item["field"]), tuple(map(float, low)), tuple(map(float, high)))
        for u in (0.0, 1.0):  # both ends must make a valid problem (its warnings are the file's)
            try:
                check_field(problem, r.field, r.value(np.full(r.dims, u)))
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    problem.with_fields({r.field: r.value(np.full(r.dims, u))})
            except ConfigError as err:
                raise ConfigError(f"{where}.field", r.field, f"a valid range ({err})") from None
        out.append(r)
    _check_corners(tuple(out), problem)
    return tuple(out)


#: The ranges may add at most this many search dimensions in all (their box's corners,
#: 2 ** dims, are each checked: :func:`_check_corners`).
MAX_DIMS = 10


def _check_corners(ranges: tuple[Range, ...], problem: Any) -> None:
    """Refuse ranges whose box holds an invalid problem. Every constraint a problem checks
    (positive values, bands increasing, gamma < 1, the height restriction, the arm's reach)
    is monotone in each field, so it holds over the box if it holds at its corners: these
    are checked, and the searches' samples inside need no check of their own
    (:meth:`mmopt.sim.cases.CaseStack.with_values`)."""
    d = dims(ranges)
    if d > MAX_DIMS:
        raise ConfigError("verify.ranges", d, f"at most {MAX_DIMS} search dimensions in all")
    if d < 2:
        return  # one number: its two ends are checked already
    for k in range(2**d):
        corner = np.array([(k >> j) & 1 for j in range(d)], dtype=float)
        settings = values(ranges, corner)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                problem.with_fields(settings)
        except ConfigError as err:
            raise ConfigError(
                "verify.ranges", settings, f"ranges whose every combination is valid ({err})"
            ) from None


def dims(ranges: tuple[Range, ...]) -> int:
    """Search dimensions the ranges add."""
    return sum(r.dims for r in ranges)


def columns(ranges: tuple[Range, ...], u: np.ndarray) -> dict[str, np.ndarray]:
    """The ranges' values at many ``u`` (n, dims), by field: (n,) for a number, (n, 2) for
    a point (the values :func:`values` gives row by row, without a problem for each)."""
    out, k = {}, 0
    for r in ranges:
        out[r.field] = r.column(u[:, k : k + r.dims])
        k += r.dims
    return out


def moved_obstacle(field: str) -> int | None:
    """The index of the point obstacle a range's ``field`` places, or None."""
    m = _OBSTACLE.fullmatch(field)
    return None if m is None else int(m.group(1))


def values(ranges: tuple[Range, ...], u: np.ndarray) -> dict[str, Any]:
    """The ranges' values at one ``u`` (dims,), by field."""
    out, k = {}, 0
    for r in ranges:
        out[r.field] = r.value(u[k : k + r.dims])
        k += r.dims
    return out
