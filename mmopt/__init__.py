"""mmopt: reactive mobile manipulation with dynamic trajectory tracking.

The workflow, from the top level: a problem file loaded, run, measured, verified and swept.

>>> import mmopt
>>> problem = mmopt.load_problem("problems/paper_experiment.toml")
>>> result = mmopt.run(problem, baselines=False)   # the paper's experiment, 141 s simulated
>>> result.metrics.completed, round(result.metrics.t_final, 1)
(True, 141.4)
>>> trace = mmopt.simulate(problem)                # the closed loop alone: its trace
>>> mmopt.compute_metrics(trace, problem).max_tracking_error < 0.03
True

:func:`mmopt.verify.verify` searches a problem's loops for deadlocks, traps and broken
bounds, and :func:`mmopt.sweep.run_sweep` runs a sweep file; each has its example. The
paper's laws live in :mod:`mmopt.laws`; their parameters here at the top level.

The names of the workflow (:data:`_WORKFLOW`) are imported when first used: ``import mmopt``
stays light (no CasADi, no pinocchio) until they are.
"""

from mmopt import laws
from mmopt.errors import (
    ConfigError,
    InputError,
    MmoptError,
    ProblemFileError,
    SolverFailed,
    SweepIncomplete,
    SweepLocked,
)
from mmopt.obstacles import (
    Obstacle,
    PointObstacle,
    PolygonObstacle,
    SegmentObstacle,
    obstacle_behaviour,
)
from mmopt.params import Bands, Escape, Gains, ObstacleField, QPSettings, Rates
from mmopt.paths import Path, PolylinePath, SinusoidPath, SplinePath, check_height

__version__ = "0.1.0"

#: The workflow's names at the top level, by the module each comes from (and its name
#: there, where another): imported on first use (:func:`__getattr__`).
_WORKFLOW: dict[str, tuple[str, str]] = {
    "Problem": ("mmopt.problem", "Problem"),
    "load_problem": ("mmopt.problem", "load_problem"),
    "simulate": ("mmopt.sim.loop", "simulate"),
    "Trace": ("mmopt.sim.trace", "Trace"),
    "RunMetrics": ("mmopt.sim.metrics", "RunMetrics"),
    "compute_metrics": ("mmopt.sim.metrics", "compute_metrics"),
    "run": ("mmopt.experiment", "run_problem"),
    "RunResult": ("mmopt.experiment", "RunResult"),
}


def __getattr__(name: str) -> object:
    """A name of :data:`_WORKFLOW`, imported from its module on first use."""
    if name not in _WORKFLOW:
        raise AttributeError(f"module 'mmopt' has no attribute {name!r}")
    import importlib

    module, attr = _WORKFLOW[name]
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_WORKFLOW])


__all__ = [
    "Bands",
    "ConfigError",
    "Escape",
    "Gains",
    "InputError",
    "MmoptError",
    "Obstacle",
    "ObstacleField",
    "Path",
    "PointObstacle",
    "PolygonObstacle",
    "PolylinePath",
    "Problem",
    "ProblemFileError",
    "QPSettings",
    "Rates",
    "RunMetrics",
    "RunResult",
    "SegmentObstacle",
    "SinusoidPath",
    "SolverFailed",
    "SplinePath",
    "SweepIncomplete",
    "SweepLocked",
    "Trace",
    "__version__",
    "check_height",
    "compute_metrics",
    "laws",
    "load_problem",
    "obstacle_behaviour",
    "run",
    "simulate",
]
