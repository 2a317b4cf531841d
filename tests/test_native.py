"""CasADi functions compiled to machine code and cached on disk (mmopt.native)."""

from __future__ import annotations

import logging
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from mmopt import native as nat
from mmopt.problem import load_problem

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"

needs_cc = pytest.mark.skipif(nat.compiler() is None, reason="no C compiler")


def _function(name: str = "sample") -> ca.Function:
    x = ca.SX.sym("x", 4)
    y = ca.vertcat(ca.sin(x[0]) * x[1] + x[2] / (1.0 + x[3] ** 2), ca.fmax(x[0], x[3]) * 1e-3)
    return ca.Function(name, [x], [y, ca.dot(x, x) * x[0]])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MMOPT_CACHE", str(tmp_path))
    monkeypatch.delenv("MMOPT_NATIVE", raising=False)
    monkeypatch.setattr(nat, "_compiles", 0)  # (whatever this process compiled before)
    return tmp_path / "native"


@needs_cc
def test_a_compiled_function_gives_the_virtual_machines_numbers_to_the_bit(cache):
    fn = _function()
    compiled = nat.native(fn)
    assert compiled is not fn and compiled.name() == fn.name()
    assert len(list(cache.glob("sample-*.so"))) == 1
    points = np.random.default_rng(7).uniform(-3.0, 3.0, (200, 4))
    for x in points:
        for ours, theirs in zip(compiled(x), fn(x), strict=True):
            assert np.array_equal(np.asarray(ours), np.asarray(theirs))


@needs_cc
def test_the_library_is_compiled_once_and_found_again_only_for_the_same_code(cache, monkeypatch):
    nat.native(_function())
    built = {p.name: p.stat().st_mtime_ns for p in cache.glob("*.so")}
    calls = []
    monkeypatch.setattr(nat, "_compile", lambda *a: calls.append(a) or False)
    nat._loaded.clear()
    again = nat.native(_function())  # the same code: loaded from the cache, not compiled
    assert not calls and again.name() == "sample"
    assert {p.name: p.stat().st_mtime_ns for p in cache.glob("*.so")} == built
    x = ca.SX.sym("x", 4)
    other = ca.Function("sample", [x], [x * 2.0, x[0]])  # same name, other code
    assert nat.native(other) is other and len(calls) == 1  # (compile refused: itself)


def test_without_a_compiler_or_when_turned_off_the_function_runs_as_it_is(
    cache, monkeypatch, caplog
):
    fn = _function("off")
    monkeypatch.setenv("MMOPT_NATIVE", "0")
    assert nat.native(fn) is fn
    monkeypatch.setenv("MMOPT_NATIVE", "1")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with caplog.at_level(logging.WARNING, logger="mmopt.native"):
        assert nat.native(fn) is fn
    assert "no C compiler" in caplog.text and not cache.exists()


@needs_cc
def test_a_failed_compile_is_said_once_and_leaves_no_library(cache, monkeypatch, caplog, tmp_path):
    broken = tmp_path / "cc"
    broken.write_text("#!/bin/sh\necho 'cc: planted failure' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    fn = _function("broken")
    with caplog.at_level(logging.WARNING, logger="mmopt.native"):
        assert nat.native(fn) is fn
    assert "planted failure" in caplog.text
    assert not list(cache.glob("*.so")) and not list(cache.glob(".build-*"))


@needs_cc
def test_the_qp_controllers_tick_runs_the_same_compiled_or_not(cache, monkeypatch):
    from mmopt.control.qp import QPController, compiled_tick
    from mmopt.sim import simulate

    problem = load_problem(PROBLEMS / "paper_experiment.toml").with_fields({"sim.t_max": 3.0})
    traces = []
    for on in ("1", "0"):
        monkeypatch.setenv("MMOPT_NATIVE", on)
        monkeypatch.setattr(compiled_tick, "_COMPILED", compiled_tick.CompiledCache(32))
        ctrl = QPController(problem)
        traces.append(simulate(problem, controller=ctrl))
        assert ctrl.compiled_ticks == ctrl.solves > 0
    assert list(cache.glob("tick_osqp_data-*.so"))  # the OSQP tick's two structures
    for column in ("g_x", "g_y", "b_x", "b_y", "s"):
        assert np.array_equal(traces[0].col(column), traces[1].col(column)), column


@needs_cc
def test_a_process_compiles_at_most_its_limit_and_still_loads_what_is_cached(cache, monkeypatch):
    first = nat.native(_function("limited"))  # compiled, under the limit
    assert first.name() == "limited" and list(cache.glob("limited-*.so"))
    monkeypatch.setattr(nat, "_compiles", nat.COMPILE_LIMIT)
    x = ca.SX.sym("x", 2)
    fresh = ca.Function("fresh", [x], [x * 3.0])
    assert nat.native(fresh) is fresh and not list(cache.glob("fresh-*.so"))
    nat._loaded.clear()
    again = _function("limited")
    assert nat.native(again) is not again  # found in the cache: loaded, nothing compiled


@needs_cc
def test_a_library_that_does_not_load_leaves_the_function_as_it_is(cache, caplog):
    fn = _function("damaged")
    lib = nat.library(fn)
    assert lib is not None and lib.path.parent == cache and "damaged" in lib.source
    cache.mkdir(parents=True)
    lib.path.write_bytes(b"not a shared library")  # (never loaded in this process)
    with caplog.at_level(logging.WARNING, logger="mmopt.native"):
        assert nat.native(fn) is fn
    assert "does not load" in caplog.text


def test_bindings_keep_the_last_few_and_each_gives_the_functions_numbers():
    """A loop whose cases end one by one asks for a binding at every N it passes through:
    at most ``size`` are kept (each N's arrays would otherwise stay), each evaluating as
    the function does."""
    x = ca.SX.sym("x", 2)
    fn = ca.Function("f", [x], [ca.vertcat(x[0] * x[1], ca.sin(x[0]))])
    made = []

    def make():
        made.append(1)
        return fn

    kept = nat.Bindings(size=3)
    for n in range(10, 0, -1):
        evaluate, arg, out, _ = kept.get("f", make, n)
        arg[:] = np.arange(2 * n, dtype=float).reshape(n, 2)
        evaluate()
        np.testing.assert_array_equal(out, np.array(fn.map(n)(arg.T)).T)
        assert len(kept) <= 3
    kept.get("f", make, 1)  # kept: not bound again
    assert len(made) == 10


def test_a_urdf_arms_rollouts_keep_a_few_bindings_whatever_cases_end_when():
    """The arm's compiled steps bound for the last few numbers of cases only: a loop
    ends its cases at many different ticks, and each new N was a buffer kept."""
    from mmopt.sim.cases import CaseStack
    from mmopt.sim.engine import Start, make_arm, run
    from mmopt.verify.search import _sample
    from mmopt.verify.states import admissible, outside, states

    problem = load_problem(Path(__file__).parent.parent / "problems" / "panda_holonomic.toml")
    s0, b0 = states(problem, _sample(problem, 400, np.random.default_rng(0)))
    keep = admissible(problem, s0, b0) & outside(problem, b0)
    s0, b0 = s0[keep], b0[keep]
    arm = make_arm(problem)
    ends = []

    class Ends:
        def tick(self, tick):
            pass

        def finish(self, finish):
            ends.append(len(finish.idx))

    run(CaseStack.repeat(problem, len(s0)), Start(s0, b0), arm=arm, observers=[Ends()], t_max=60.0)
    assert len(ends) > 12  # the cases ended at many ticks: the loop ran at many N
    assert len(arm.arm._bound) <= nat.Bindings().size
