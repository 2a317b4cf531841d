"""Sweep files (TOML): a base problem and axes over its parameters, expanded as a product.

A sweep file names a base problem file and lists axes; each axis sets one field of the
problem file (the names of :mod:`mmopt.problem`, with ``[i]`` for the i-th obstacle) to
each of its values. The cases are the Cartesian product of the axes, the first axis
varying slowest; case ``i`` is always the same parameters for the same file::

    name = "gamma_vmax"
    description = "..."
    base = "../problems/paper_experiment.toml"     # relative to this file

    [run]
    chunk_size = 200          # cases per chunk (the unit of work and of resumption)
    engine = "batch"          # "batch" (the vectorised simulator) or "scalar"
    controller = "reactive"   # "qp" needs engine = "scalar"

    [[axes]]
    field = "gains.gamma"
    values = [0.03, 0.05, 0.08]                           # a list

    [[axes]]
    field = "gains.v_max"
    range = { start = 0.1, stop = 0.3, num = 5 }           # evenly spaced, both ends in

    [[axes]]
    field = "obstacles[0].at"
    random = { low = [0.8, -0.4], high = [1.2, 0.0], n = 8, seed = 1 }   # uniform, seeded

Every error names the file, the field, the value and what was expected (exit code 2 from
the command line). A value that makes a case's problem invalid (bands out of order, say)
is not an error of the file: that case is recorded with its error when the sweep runs.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.errors import ConfigError, ProblemFileError
from mmopt.fields import set_field
from mmopt.params import check_name
from mmopt.problem import Problem, parse_problem, read_toml
from mmopt.values import MAX_MAGNITUDE, is_plain_number

ENGINES = ("batch", "scalar")
CONTROLLERS = ("reactive", "qp")
#: Cases per chunk unless the file says otherwise.
CHUNK_SIZE = 200


@dataclass(frozen=True)
class Axis:
    """One sweep axis: a problem-file field and the values it takes.

    Attributes:
        field: The field, e.g. ``"gains.v_max"`` or ``"obstacles[0].at"``.
        values: Its values, numbers or lists of numbers (points).
    """

    field: str
    values: tuple[Any, ...]

    def columns(self) -> list[str]:
        """The result table's column names for this axis (a point gets one per coordinate)."""
        v = self.values[0]
        if isinstance(v, list):
            return [f"{self.field}.{'xyz'[k]}" for k in range(len(v))]
        return [self.field]

    def varying(self) -> list[str]:
        """The columns of :meth:`columns` whose value changes along the axis (a point's
        coordinates that move: a mount height's z, not its fixed x and y)."""
        cols = self.columns()
        if len(cols) == 1:
            return cols if len(self.values) > 1 else []
        return [c for k, c in enumerate(cols) if len({v[k] for v in self.values}) > 1]


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: everything needed to build any of its cases, anywhere.

    Attributes:
        name: Identifier; results go to ``results/sweeps/<name>/``.
        description: What the sweep studies.
        base: The base problem file's parsed TOML.
        axes: The axes, first varying slowest.
        chunk_size: Cases per chunk.
        engine: ``"batch"`` or ``"scalar"``.
        controller: ``"reactive"`` or ``"qp"`` (scalar engine only).
        source: The sweep file.
        base_source: The base problem file.
    """

    name: str
    base: dict[str, Any]
    axes: tuple[Axis, ...]
    description: str = ""
    chunk_size: int = CHUNK_SIZE
    engine: str = "batch"
    controller: str = "reactive"
    source: str = "<sweep>"
    base_source: str = "<problem>"
    #: The case warnings said so far in this process, without their case numbers.
    _said: set[str] = dataclasses.field(default_factory=set, init=False, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes)

    def __len__(self) -> int:
        return math.prod(self.shape)

    def parameters(self, i: int) -> dict[str, Any]:
        """Case ``i``'s values, by field."""
        if not 0 <= i < len(self):
            raise IndexError(f"case {i} of a sweep with {len(self)} cases")
        index = np.unravel_index(i, self.shape) if self.axes else ()
        return {a.field: a.values[k] for a, k in zip(self.axes, index, strict=True)}

    def columns(self, i: int) -> dict[str, Any]:
        """Case ``i``'s values as result-table columns (points split by coordinate)."""
        out: dict[str, Any] = {}
        for axis in self.axes:
            v = self.parameters(i)[axis.field]
            out |= dict(zip(axis.columns(), v if isinstance(v, list) else [v], strict=True))
        return out

    def problem(self, i: int) -> Problem:
        """Case ``i`` as a validated problem.

        Raises:
            ProblemFileError: naming the case, if its parameters make the problem invalid.
        """
        data = copy.deepcopy(self.base)
        for field, value in self.parameters(i).items():
            set_field(data, field, value, self.source, "axes.field")
        data["name"] = f"{self.name}-{i:05d}"
        case = f"{self.source} case {i}"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            problem = parse_problem(data, case)
        for w in caught:  # without the case's number: a warning many cases share is said once
            text = str(w.message).replace(f"{case}: ", f"{self.source}: ", 1)
            if text not in self._said:
                self._said.add(text)
                warnings.warn(f"{text} (said once for the cases it applies to)", w.category, 2)
        return problem

    def digest(self) -> str:
        """A hash of everything that decides the cases' results (not the chunking)."""
        payload = {
            "base": self.base,
            "axes": [(a.field, list(a.values)) for a in self.axes],
            "engine": self.engine,
            "controller": self.controller,
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------- parsing
#: The most values one axis may take (its grid or draws are made in memory at load).
MAX_AXIS_VALUES = 1_000_000


def _value(v: Any) -> bool:
    return (
        is_plain_number(v)
        or isinstance(v, str | bool)
        or (isinstance(v, list) and 0 < len(v) <= 3 and all(map(is_plain_number, v)))
    )


def _kind(v: Any) -> str:
    """What an axis value is: a number, a string, true/false, or a point of n coordinates."""
    if isinstance(v, bool):
        return "true/false"
    if isinstance(v, str):
        return "string"
    if isinstance(v, list):
        return f"point of {len(v)}"
    return "number"


def _axis(file: str, i: int, table: Any) -> Axis:
    where = f"axes[{i}]"
    if not isinstance(table, dict):
        raise ProblemFileError(file, where, table, "a table [[axes]] with field and values")
    table = dict(table)
    field = table.pop("field", None)
    if not isinstance(field, str) or not field:
        raise ProblemFileError(file, f"{where}.field", field, "a field name such as gains.v_max")
    kinds = [k for k in ("values", "range", "random") if k in table]
    if len(kinds) != 1:
        raise ProblemFileError(file, where, sorted(table), "exactly one of values, range, random")
    spec = table.pop(kinds[0])
    if table:
        key = sorted(table)[0]
        raise ProblemFileError(
            file, f"{where}.{key}", table[key], "one of field, values, range, random"
        )
    name = f"{where}.{kinds[0]}"
    if kinds[0] == "values":
        return Axis(field, _values(file, name, spec))
    if not isinstance(spec, dict):
        raise ProblemFileError(file, name, spec, "an inline table")
    spec = dict(spec)
    if kinds[0] == "range":
        return Axis(field, _range(file, name, spec))
    return Axis(field, _random(file, name, spec))


def _values(file: str, name: str, spec: Any) -> tuple:
    """An axis's ``values``: a non-empty list of one kind."""
    if not isinstance(spec, list) or not spec or not all(map(_value, spec)):
        raise ProblemFileError(file, name, spec, "a non-empty list of numbers, strings or points")
    kinds_seen = sorted({_kind(v) for v in spec})
    if len(kinds_seen) > 1:
        raise ProblemFileError(
            file, name, spec, f"values of one kind (these mix {', '.join(kinds_seen)})"
        )

    return tuple(spec)


def _range(file: str, name: str, spec: dict[str, Any]) -> tuple:
    """An axis's ``range``: start, stop and num or step (each value to 12 digits)."""
    start, stop = spec.pop("start", None), spec.pop("stop", None)
    num, step = spec.pop("num", None), spec.pop("step", None)
    if not (is_plain_number(start) and is_plain_number(stop)):
        raise ProblemFileError(
            file,
            f"{name}.start",
            [start, stop],
            f"numbers start and stop, of magnitude <= {MAX_MAGNITUDE:g}",
        )
    if spec:
        raise ProblemFileError(file, name, sorted(spec), "only start, stop and num or step")
    if (num is None) == (step is None):
        raise ProblemFileError(file, name, {"num": num, "step": step}, "one of num or step")
    if num is not None:
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= MAX_AXIS_VALUES:
            raise ProblemFileError(
                file, f"{name}.num", num, f"a whole number from 1 to {MAX_AXIS_VALUES}"
            )
        grid = np.linspace(start, stop, num)
    else:
        if not is_plain_number(step) or step <= 0 or stop < start:
            raise ProblemFileError(
                file, f"{name}.step", step, "a positive step, with stop >= start"
            )
        if (stop - start) / step + 1 > MAX_AXIS_VALUES:
            raise ProblemFileError(
                file, f"{name}.step", step, f"a step giving at most {MAX_AXIS_VALUES} values"
            )
        grid = np.arange(round((stop - start) / step + 1e-9) + 1) * step + start

    return tuple(float(f"{v:.12g}") for v in grid)  # 0.2, not 0.19999...


def _random(file: str, name: str, spec: dict[str, Any]) -> tuple:
    """An axis's ``random``: n uniform draws in [low, high] (numbers or points), seeded."""
    low, high = spec.pop("low", None), spec.pop("high", None)
    n, seed = spec.pop("n", None), spec.pop("seed", None)
    if spec:
        raise ProblemFileError(file, name, sorted(spec), "only low, high, n and seed")
    lo, hi = (
        np.atleast_1d(np.asarray(low, dtype=object)),
        np.atleast_1d(np.asarray(high, dtype=object)),
    )
    numbers = lo.shape == hi.shape and lo.ndim == 1 and all(map(is_plain_number, [*lo, *hi]))
    if not numbers or not all(a <= b for a, b in zip(lo, hi, strict=True)):
        raise ProblemFileError(
            file, f"{name}.low", [low, high], "numbers (or points) low <= high, of one shape"
        )
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_AXIS_VALUES:
        raise ProblemFileError(file, f"{name}.n", n, f"a whole number from 1 to {MAX_AXIS_VALUES}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ProblemFileError(file, f"{name}.seed", seed, "a whole number >= 0 (it is required)")
    draws = np.random.default_rng(seed).uniform(lo.astype(float), hi.astype(float), (n, len(lo)))
    scalar = not isinstance(low, list)
    return tuple(float(d[0]) if scalar else d.tolist() for d in draws)


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (and its base problem file).

    Raises:
        ProblemFileError: naming the file, the field, the value and what was expected.
    """
    path = Path(path)
    file = str(path)
    data = read_toml(path, "sweep file")
    known = ("name", "description", "base", "run", "axes")
    for key in data:
        if key not in known:
            raise ProblemFileError(file, key, data[key], "one of " + ", ".join(known))
    name = data.get("name")
    try:
        name = check_name("name", name)
    except ConfigError as err:
        raise ProblemFileError(file, err.field, err.value, err.expected) from None
    base = data.get("base")
    if not isinstance(base, str):
        raise ProblemFileError(file, "base", base, "the base problem file's path (a string)")
    # as the sweep file's path is given (relative stays relative: manifests name no machine)
    base_path = Path(os.path.normpath(path.parent / base))
    base_data = read_toml(base_path, "base problem file")
    run = data.get("run", {})
    if not isinstance(run, dict):
        raise ProblemFileError(file, "run", run, "a table")
    run = dict(run)
    chunk = run.pop("chunk_size", CHUNK_SIZE)
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ProblemFileError(file, "run.chunk_size", chunk, "a whole number >= 1")
    engine = run.pop("engine", "batch")
    if engine not in ENGINES:
        raise ProblemFileError(file, "run.engine", engine, "one of " + ", ".join(ENGINES))
    controller = run.pop("controller", "reactive")
    if controller not in CONTROLLERS:
        raise ProblemFileError(
            file, "run.controller", controller, "one of " + ", ".join(CONTROLLERS)
        )
    if controller == "qp" and engine == "batch":
        raise ProblemFileError(
            file,
            "run.engine",
            engine,
            '"scalar" for the QP controller (the batch engine runs the reactive law)',
        )
    if run:
        key = sorted(run)[0]
        raise ProblemFileError(
            file, f"run.{key}", run[key], "one of chunk_size, engine, controller"
        )
    axes_data = data.get("axes", [])
    if not isinstance(axes_data, list):
        raise ProblemFileError(file, "axes", axes_data, "an array of tables [[axes]]")
    axes = tuple(_axis(file, i, a) for i, a in enumerate(axes_data))
    fields = [a.field for a in axes]
    for i, f in enumerate(fields):
        if f in fields[:i]:
            raise ProblemFileError(file, f"axes[{i}].field", f, "a field no earlier axis sets")
    sweep = Sweep(
        name=name,
        description=str(data.get("description", "")),
        base=base_data,
        axes=axes,
        chunk_size=chunk,
        engine=engine,
        controller=controller,
        source=file,
        base_source=str(base_path),
    )
    _check_fields(sweep)
    return sweep


def _check_fields(sweep: Sweep) -> None:
    """Each axis must name a field the problem file knows: try its first value alone."""
    try:
        parse_problem(copy.deepcopy(sweep.base), sweep.base_source)
    except ConfigError as err:
        raise ProblemFileError(
            sweep.source, "base", sweep.base_source, f"a valid problem ({err})"
        ) from None
    for i, axis in enumerate(sweep.axes):
        top = axis.field.split(".")[0].split("[")[0]
        if top in ("name", "description") or isinstance(sweep.base.get(axis.field), dict):
            raise ProblemFileError(
                sweep.source,
                f"axes[{i}].field",
                axis.field,
                "a field holding a value (not the problem's name or description, not a table)",
            )
        data = copy.deepcopy(sweep.base)
        try:
            set_field(data, axis.field, axis.values[0], sweep.source, f"axes[{i}].field")
        except ProblemFileError as err:
            raise ProblemFileError(
                sweep.source, f"axes[{i}].field", axis.field, err.expected
            ) from None
        try:
            parse_problem(data, sweep.source)
        except ProblemFileError as err:
            if "unknown keys are errors" in err.expected or err.field in ("obstacles",):
                raise ProblemFileError(
                    sweep.source,
                    f"axes[{i}].field",
                    axis.field,
                    f"a field of the problem file ({err.field}: {err.expected})",
                ) from None
