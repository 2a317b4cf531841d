"""The verifier: a CasADi mirror of the laws, feasibility, deadlock, trap and bound searches,
in the loops of :mod:`mmopt.verify.rollouts`; :func:`verify` runs them all on a problem.

>>> import mmopt
>>> from mmopt.verify import verify
>>> problem = mmopt.load_problem("problems/fault_no_escape.toml")
>>> report = verify(problem, seeds=2, budget=300, trap_budget=20, bound_budget=20,
...                 qp_budget=1, mpc_budget=1, qp_sweep_cells=2, shooting_budget=5,
...                 region_samples=50, workers=1, progress=False)
>>> report.no_deadlock.verdict               # the planted fault: eq. (6)'s escape is off
<Verdict.VIOLATED: 'violated'>
>>> report.no_deadlock.counterexample.command.startswith("mmopt replay")
True

:func:`verify` and :class:`~mmopt.verify.results.Verification` are imported on first use.
"""

#: The verifier's entry points, by the module each comes from.
_ENTRY: dict[str, str] = {
    "verify": "mmopt.verify.report",
    "Verification": "mmopt.verify.results",
}


def __getattr__(name: str) -> object:
    """:func:`verify` or :class:`Verification`, imported from its module on first use."""
    if name not in _ENTRY:
        raise AttributeError(f"module 'mmopt.verify' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_ENTRY[name]), name)
    globals()[name] = value
    return value


__all__ = ["Verification", "verify"]
