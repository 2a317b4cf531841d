"""What ``mmopt verify`` found, typed: one frozen dataclass per verdict, and the report.

:func:`mmopt.verify.report.verify` builds a :class:`Verification`; the renderers (Markdown,
HTML) and ``mmopt reproduce`` read its attributes; :meth:`Verification.to_dict` is the form
written to ``verification.json``. A counterexample, and the region enumeration's account,
stay plain records (``dict``): leaves, each as its search wrote it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np


def _plain(obj: Any) -> dict[str, Any]:
    """A dataclass's fields as a dict, nested dataclasses by their own ``to_dict``."""
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        if hasattr(v, "to_dict"):
            v = v.to_dict()
        elif isinstance(v, tuple) and v and hasattr(v[0], "to_dict"):
            v = [x.to_dict() for x in v]
        elif isinstance(v, dict) and v and hasattr(next(iter(v.values())), "to_dict"):
            v = {k: x.to_dict() for k, x in v.items()}
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


@dataclass(frozen=True)
class MethodSummary:
    """One method's runs over its seeds.

    Attributes:
        method: What it is ("cross-entropy search over rollouts", ...).
        successes: Seeds on which it found a confirmed counterexample.
        seeds: How many seeds it ran.
        median_evaluations_to_first: The median cost to the first one, over the successes.
        evaluations_per_seed: What each seed spent.
        seconds: Its time in all, where reported (multiple shooting).
    """

    method: str
    successes: int
    seeds: int
    median_evaluations_to_first: float | None
    evaluations_per_seed: tuple[int, ...]
    seconds: float | None = None

    @property
    def success(self) -> str:
        """``"successes/seeds"``."""
        return f"{self.successes}/{self.seeds}"

    @classmethod
    def of(cls, runs: Sequence[dict[str, Any]], timed: bool = False) -> MethodSummary:
        """From a search's per-seed results (``timed``: add their seconds up)."""
        hits = [
            r["first_counterexample_evaluations"]
            for r in runs
            if r["first_counterexample_evaluations"] is not None
        ]
        return cls(
            method=runs[0]["method"],
            successes=len(hits),
            seeds=len(runs),
            median_evaluations_to_first=float(np.median(hits)) if hits else None,
            evaluations_per_seed=tuple(int(r["evaluations"]) for r in runs),
            seconds=float(sum(r["seconds"] for r in runs)) if timed else None,
        )

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self) | {"success": self.success}
        out["evaluations_per_seed"] = list(self.evaluations_per_seed)
        if self.seconds is None:
            del out["seconds"]
        return out


@dataclass(frozen=True)
class Feasibility:
    """The path's feasibility (:mod:`mmopt.verify.feasibility`)."""

    verdict: str
    definition: str
    samples: int
    grid_step: float
    least_cells: int
    failures_s: tuple[float, float] | None

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class Deadlock:
    """The deadlock searches and the region enumeration (:mod:`mmopt.verify.deadlock`,
    :mod:`mmopt.verify.regions`)."""

    verdict: str
    budget_per_seed: int
    seeds: tuple[int, ...]
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    evaluation_ratio_random_over_ours: float | None
    best_baseline_residual: float
    counterexample: dict[str, Any] | None
    candidates_failing_replay: int
    enumeration: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class TrapVerdict:
    """The trap searches in one loop (:mod:`mmopt.verify.trap`, :mod:`.shooting`).

    Attributes:
        loop: The loop in words, with the problem's rates.
        counterexample: A permanent trap if one was found, else the first long stall.
        shooting: Multiple shooting's runs (ideal rates only).
    """

    verdict: str
    loop: str
    seeds: int
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    evaluation_ratio_random_over_ours: float | None
    counterexample: dict[str, Any] | None
    stalls_found: int
    stalls_ending: int
    coverage: dict[str, Any]
    shooting: MethodSummary | None = None

    def methods(self) -> tuple[MethodSummary, ...]:
        """The search, multiple shooting (if run), then the baselines."""
        return (self.search, *((self.shooting,) if self.shooting else ()), *self.baselines)

    def to_dict(self) -> dict[str, Any]:
        out = _plain(self)
        if self.shooting is None:
            del out["shooting"]
        return out


@dataclass(frozen=True)
class QPTrapVerdict:
    """The trap search of the QP controller's loop (:mod:`mmopt.verify.qp_loop`)."""

    verdict: str
    definition: str
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    best_score: float
    counterexample: dict[str, Any] | None
    coverage: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class BoundVerdict:
    """One bound's searches in one loop (:mod:`mmopt.verify.bounds`).

    Attributes:
        baselines: The random baseline, then the problem's own run restarted.
    """

    verdict: str
    loop: str
    seeds: int
    worst_margin: float | None
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    counterexample: dict[str, Any] | None
    coverage: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class OwnRun:
    """A bound's margin in the problem's own run at its own rates (one run, not a search)."""

    loop: str
    margin: float | None

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class BoundProperty:
    """One bound: its own run's margin beside its verdict in each loop (by loop key)."""

    name: str
    own_run: OwnRun
    loops: dict[str, BoundVerdict]

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class Verification:
    """What ``mmopt verify`` found on one problem.

    Attributes:
        no_trap: The trap verdict in each loop, by loop key; ``trap_definition`` what a
            trap is.
        bounds: Each bound property (``clearance``, ``thm21``, ``bound14``, ``bound15``).
        not_yet_searched: What the searches do not cover yet.
        seconds: The whole verification's wall time [s].
    """

    problem: str
    source: str | None
    feasible_path: Feasibility
    no_deadlock: Deadlock
    trap_definition: str
    no_trap: dict[str, TrapVerdict]
    no_qp_trap: QPTrapVerdict
    bounds: dict[str, BoundProperty]
    not_yet_searched: tuple[str, ...]
    seconds: float
    versions: dict[str, str]

    def to_dict(self) -> dict[str, Any]:
        """The form written to ``verification.json``."""
        return {
            "problem": self.problem,
            "source": self.source,
            "properties": {
                "feasible_path": self.feasible_path.to_dict(),
                "no_deadlock": self.no_deadlock.to_dict(),
                "no_trap": {
                    "definition": self.trap_definition,
                    "loops": {k: v.to_dict() for k, v in self.no_trap.items()},
                },
                "no_qp_trap": self.no_qp_trap.to_dict(),
                "bounds": {k: v.to_dict() for k, v in self.bounds.items()},
            },
            "not_yet_searched": list(self.not_yet_searched),
            "seconds": self.seconds,
            "versions": self.versions,
        }
