"""How much of the search space the trap and bound searches started from.

The searches draw initial states (s0, radius, angle): the path parameter, and the base's
distance and bearing from the desired gripper (:func:`mmopt.verify.trap._sample`). This
module cuts that box into :data:`CELLS` cells and counts those at least one rolled-out state
fell in, over the cells whose centre is itself a state the searches admit (on the
gripper's side of every wall, outside every obstacle's R_L). A clean verdict then says
which share of the admissible space was tried, not only how many rollouts were spent.
"""

from __future__ import annotations

import math

import numpy as np

from mmopt.problem import Problem
from mmopt.verify.results import Coverage
from mmopt.verify.states import admissible, outside, states

#: Cells along (s0, radius, angle).
CELLS = (24, 4, 16)


def _bounds(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([problem.s_start, problem.bands.r_min, -math.pi])
    hi = np.array([problem.path.s_end, problem.bands.r_max, math.pi])
    return lo, hi


def visited(problem: Problem, x: np.ndarray) -> np.ndarray:
    """A boolean grid of shape :data:`CELLS`: the cells the states ``x`` (n, 3) fell in."""
    lo, hi = _bounds(problem)
    grid = np.zeros(CELLS, dtype=bool)
    if len(x):
        idx = np.floor((x - lo) / (hi - lo) * np.array(CELLS)).astype(int)
        idx = np.clip(idx, 0, np.array(CELLS) - 1)
        grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return grid


def draw_in_cells(problem: Problem, cells: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One state (s0, radius, angle) uniform in each of ``cells`` (k, 3) (grid indices)."""
    lo, hi = _bounds(problem)
    width = (hi - lo) / np.array(CELLS)
    return lo + (cells + rng.uniform(size=cells.shape)) * width


def admissible_cells(problem: Problem) -> np.ndarray:
    """The cells whose centre is an admissible initial state (boolean grid)."""
    lo, hi = _bounds(problem)
    axes = [lo[k] + (np.arange(n) + 0.5) * (hi[k] - lo[k]) / n for k, n in enumerate(CELLS)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    s0, b0 = states(problem, centres)
    ok = admissible(problem, s0, b0) & outside(problem, b0)
    return ok.reshape(CELLS)


def coverage(problem: Problem, grids: list[np.ndarray]) -> Coverage:
    """The share of admissible cells the union of ``grids`` (from :func:`visited`) covers."""
    allowed = admissible_cells(problem)
    union = np.zeros(CELLS, dtype=bool)
    for g in grids:
        union |= g
    n = int(allowed.sum())
    hit = int((union & allowed).sum())
    return Coverage(
        cells=int(np.prod(CELLS)),
        grid="x".join(map(str, CELLS)),
        axes="s0, radius, angle",
        admissible_cells=n,
        covered_cells=hit,
        fraction=hit / n if n else 0.0,
    )
