"""The public API runs the workflow: the examples in the docstrings of ``mmopt``,
``mmopt.verify`` and ``mmopt.sweep``, run as doctests from the repository's root."""

import doctest
import subprocess
import sys
from pathlib import Path

import pytest

import mmopt
import mmopt.sweep
import mmopt.verify

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize(
    "module",
    [mmopt, pytest.param(mmopt.verify, marks=pytest.mark.slow), mmopt.sweep],
    ids=lambda m: m.__name__,
)
def test_the_docstring_examples_run(module, monkeypatch):
    monkeypatch.chdir(ROOT)
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE, verbose=False)
    assert result.attempted > 0 and result.failed == 0


def test_the_workflows_names_are_at_the_top_level_and_import_mmopt_stays_light():
    for name in ("Problem", "load_problem", "simulate", "run", "RunMetrics", "compute_metrics"):
        assert name in dir(mmopt) and name in mmopt.__all__
        assert getattr(mmopt, name).__module__.startswith("mmopt.")
    assert mmopt.run is __import__("mmopt.experiment").experiment.run_problem
    assert mmopt.verify.verify is __import__("mmopt.verify.report").verify.report.verify
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        mmopt.simulat  # noqa: B018
    heavy = "('casadi', 'pinocchio', 'matplotlib', 'dask')"
    code = f"import sys, mmopt; print(sorted(m for m in {heavy} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
