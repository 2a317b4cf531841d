"""mmopt: reactive mobile manipulation with dynamic trajectory tracking.

The paper's laws live in :mod:`mmopt.laws`; their parameters here at the top level.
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
    "ProblemFileError",
    "QPSettings",
    "Rates",
    "SegmentObstacle",
    "SinusoidPath",
    "SolverFailed",
    "SplinePath",
    "SweepIncomplete",
    "SweepLocked",
    "__version__",
    "check_height",
    "laws",
    "obstacle_behaviour",
]
