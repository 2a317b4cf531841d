"""Hostile input through the command line: problem and sweep files mutated field by field
and byte by byte. Every input exits 0 or 2, with no traceback, at most one line on standard
error besides one-line warnings, and nothing written outside its --out."""

import contextlib
import io
import os
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mmopt.cli import main

ROOT = Path(__file__).resolve().parent.parent
#: A short problem with every section, so that each field can be mutated.
PROBLEM = """name = "fuzzed"
description = "a short run with every section"
[bands]
r_min = 0.40
r_la = 0.48
r_lg = 0.56
r_ug = 0.64
r_ua = 0.72
r_max = 0.80
[field]
r_l = 0.3
r_u = 0.6
policy = "nearest"
[gains]
v_max = 0.2
v0 = 0.05
gamma = 0.05
gripper = "position"
[escape]
enabled = true
tol = 1e-9
kappa = 0.5
side = "left"
[rates]
profile = "paper"
[path]
kind = "sinusoid"
x1 = 0.3
amplitude = 0.6
wavelength = 1.5
[[obstacles]]
kind = "point"
at = [1.0, -0.2]
[start]
base = [0.0, -0.57]
[sim]
t_max = 2.0
seed = 0
[robot]
arm = "puma560"
servo = "exact"
[timeopt]
grid = 50
"""
LINES = PROBLEM.splitlines()
#: The lines that set a value (``key = value``), the ones a field mutation replaces.
FIELDS = [i for i, line in enumerate(LINES) if " = " in line]
HOSTILE_VALUES = [
    "0",
    "-1",
    "1e300",
    "-1e300",
    "1e-320",
    "nan",
    "inf",
    '"text"',
    "true",
    "[]",
    "[1.0]",
    "[1.0, 2.0, 3.0]",
    '["a", "b"]',
    "{ x = 1 }",
    "1e9",
    "3",
    '"../../escaped"',
    '"/tmp/escaped"',
    "2000-01-01",
    "0.35",
    "0.7",
    "1.5",
    "0.01",
]


def _mutated(lines: list[str], changes: list[tuple[int, str]]) -> bytes:
    """The file ``lines`` with line i's value replaced by each (i, value) of ``changes``."""
    out = list(lines)
    for i, value in changes:
        out[i] = f"{out[i].split(' = ')[0]} = {value}"
    return ("\n".join(out) + "\n").encode()


def _fuzz(examples: int):
    """Hypothesis settings of these tests: a fixed number of examples, no deadline."""
    return settings(
        max_examples=examples,
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


def _run(tmp_path: Path, text: bytes, command: str = "run") -> tuple[int, list[str]]:
    file = tmp_path / "input.toml"
    file.write_bytes(text)
    out = tmp_path / "out"
    before = set(tmp_path.iterdir())
    err = io.StringIO()
    cwd = os.getcwd()
    os.chdir(tmp_path)  # a default output folder would land here, and be seen
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            extra = ["--workers", "1"] if command == "sweep" else []
            code = main([command, str(file), "--out", str(out), "--quiet", *extra])
    finally:
        os.chdir(cwd)
    written = set(tmp_path.iterdir()) - before - {out}
    assert not written, f"written outside --out: {sorted(map(str, written))}"
    return code, err.getvalue().strip().splitlines()


def _check(code: int, lines: list[str]) -> None:
    assert code in (0, 2), (code, lines)
    assert not any("Traceback" in line for line in lines), lines
    errors = [line for line in lines if ": warning: " not in line]
    assert len(errors) <= (1 if code == 2 else 0), lines


@_fuzz(60)
@given(st.lists(st.tuples(st.sampled_from(FIELDS), st.sampled_from(HOSTILE_VALUES)), max_size=3))
def test_a_problem_file_mutated_field_by_field(tmp_path_factory, changes):
    tmp_path = tmp_path_factory.mktemp("field")
    _check(*_run(tmp_path, _mutated(LINES, changes)))


@_fuzz(60)
@given(
    st.lists(
        st.tuples(st.integers(0, len(PROBLEM.encode()) - 1), st.integers(0, 255)),
        min_size=1,
        max_size=4,
    )
)
def test_a_problem_file_mutated_byte_by_byte(tmp_path_factory, flips):
    tmp_path = tmp_path_factory.mktemp("bytes")
    data = bytearray(PROBLEM.encode())
    for i, byte in flips:
        data[i] = byte
    _check(*_run(tmp_path, bytes(data)))


SWEEP = f"""name = "fuzzed"
base = "{(ROOT / "problems" / "paper_experiment.toml").as_posix()}"
[run]
chunk_size = 2
[[axes]]
field = "path.x1"
values = [0.2]
[[axes]]
field = "gains.v_max"
values = [0.15, 0.2]
"""
SWEEP_LINES = SWEEP.splitlines()
SWEEP_FIELDS = [i for i, line in enumerate(SWEEP_LINES) if " = " in line]


@_fuzz(40)
@given(
    st.lists(
        st.tuples(st.sampled_from(SWEEP_FIELDS), st.sampled_from([*HOSTILE_VALUES, '[0.1, "a"]'])),
        min_size=1,
        max_size=2,
    )
)
def test_a_sweep_file_mutated_field_by_field(tmp_path_factory, changes):
    tmp_path = tmp_path_factory.mktemp("sweep")
    _check(*_run(tmp_path, _mutated(SWEEP_LINES, changes), command="sweep"))


@pytest.mark.parametrize("value", ['[0.1, "a"]', "[0.1, [1, 2]]", "[true, 0.2]"])
def test_sweep_axes_whose_values_mix_types_are_one_line(tmp_path, value):
    text = SWEEP.replace("values = [0.15, 0.2]", f"values = {value}")
    code, lines = _run(tmp_path, text.encode(), command="sweep")
    assert code == 2 and len(lines) == 1, lines


def tally(flips: int = 300, seed: int = 0) -> None:
    """Every single hostile field change and ``flips`` seeded byte mutations, counted by
    outcome (``python tests/test_fuzz.py --tally``; the closing notes quote it)."""
    import collections
    import random
    import tempfile

    cases = []
    for i in FIELDS:
        for value in HOSTILE_VALUES:
            cases.append(("field by field", _mutated(LINES, [(i, value)])))
    rng = random.Random(seed)
    for _ in range(flips):
        data = bytearray(PROBLEM.encode())
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        cases.append(("byte by byte", bytes(data)))
    counts: collections.Counter = collections.Counter()
    for kind, text in cases:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                code, lines = _run(Path(tmp), text)
                errors = [line for line in lines if ": warning: " not in line]
                if code == 0 and not errors:
                    outcome = "exit 0"
                elif code == 2 and len(errors) == 1:
                    outcome = "exit 2, one line"
                else:
                    outcome = f"exit {code}, {len(errors)} lines"
            except AssertionError:
                outcome = "wrote outside --out"
            except BaseException as err:  # a traceback
                outcome = f"raised {type(err).__name__}"
        counts[kind, outcome] += 1
    print(f"{len(cases)} inputs")
    for (kind, outcome), n in sorted(counts.items()):
        print(f"  {kind}: {outcome}: {n}")


if __name__ == "__main__" and sys.argv[1:] == ["--tally"]:
    tally()
