"""The verifier's counts: how many seeds each search runs and how much work each does
(:func:`~mmopt.verify.report.verify`'s arguments), checked, with their caps.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from mmopt.errors import ConfigError
from mmopt.values import is_whole
from mmopt.verify.bounds import PROPERTIES
from mmopt.verify.rollouts import PAPER_RATES
from mmopt.verify.search import METHODS, CrossEntropy

#: The most seeds a search takes (each a process's job).
MAX_SEEDS = 1000
#: The most of any other count (evaluations, rollouts, cells, samples per seed): what the
#: searches keep per evaluation stays within memory (a few hundred bytes each).
MAX_COUNT = 1_000_000
#: What one case of a search's closed loop takes at most [bytes]: its state, the laws' and
#: the metrics' arrays, its sample (tests/test_verify.py holds the bound searches to it).
CASE_BYTES = 1024


def check_count(name: str, value: Any, flag: str | None = None) -> int:
    """``value`` as a whole-number count of ``name`` from 1 to its cap (:data:`MAX_SEEDS`
    for seeds, :data:`MAX_COUNT` for the others); a ConfigError naming ``flag`` (or the
    name) otherwise."""
    cap = MAX_SEEDS if name.endswith("seeds") else MAX_COUNT
    if not is_whole(value) or not 1 <= value <= cap:
        raise ConfigError(flag or name, value, f"a whole number from 1 to {cap}")
    return int(value)


#: Seeds of the QP-loop trap searches (its rollouts run at once, the QP controller serving
#: them together: :func:`mmopt.verify.qp_loop.rollouts`).
QP_SEEDS = 10


#: Seeds of the searches at the problem's rates, at most (each rollout runs the arm, base
#: and odometry loops on the multi-rate grid: several times an ideal-rate rollout's cost),
#: but for the random trap baseline's: its rollouts stop once past the threshold, so it
#: runs every seed (10 of them in 6-17 s on the planted faults), as multiple shooting does.
PAPER_RATE_SEEDS = 3


def loop_seeds(key: str, seeds: int) -> int:
    """A search's seeds in the loop ``key``: ``seeds``, at most :data:`PAPER_RATE_SEEDS`
    at the problem's rates."""
    return min(seeds, PAPER_RATE_SEEDS) if key == PAPER_RATES.key else seeds


@dataclass(frozen=True)
class Budgets:
    """:func:`~mmopt.verify.report.verify`'s counts (its arguments of the same names),
    checked, with the seeds each search runs derived from them."""

    seeds: int
    budget: int
    trap_budget: int
    bound_budget: int
    qp_budget: int
    qp_sweep_cells: int
    mpc_budget: int
    shooting_budget: int
    bound_seeds: int
    trap_seeds: int
    region_samples: int

    def __post_init__(self) -> None:
        for f in fields(self):  # each a whole number within MAX_COUNT (seeds MAX_SEEDS)
            check_count(f.name, getattr(self, f.name))

    @classmethod
    def of(
        cls, seeds: int, bound_seeds: int | None, trap_seeds: int | None, **more: int
    ) -> Budgets:
        """The counts (``more``: the others by name), checked; ``bound_seeds`` and
        ``trap_seeds`` None: ``seeds``."""
        bound = seeds if bound_seeds is None else bound_seeds
        trap = seeds if trap_seeds is None else trap_seeds
        return cls(seeds=seeds, bound_seeds=bound, trap_seeds=trap, **more)

    @property
    def qp_seeds(self) -> int:
        """The QP loop's trap-search seeds (at most :data:`QP_SEEDS`)."""
        return min(self.seeds, QP_SEEDS)

    def loop_seeds(self, key: str, bounds: bool = False) -> int:
        """The trap (or with ``bounds``, the bound) searches' seeds in the loop ``key``."""
        return loop_seeds(key, self.bound_seeds if bounds else self.trap_seeds)


def largest_loop(b: Budgets) -> int:
    """The most cases one closed loop of the verifier runs at once [cases]: the bound
    searches of every seed, property and method at ideal rates, in step, a round each; the
    trap searches' loops (the search and random, a round each) where they are larger."""
    round_ = CrossEntropy().batch
    return max(b.bound_seeds * len(PROPERTIES) * len(METHODS), 2 * b.trap_seeds) * round_
