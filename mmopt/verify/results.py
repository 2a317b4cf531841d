"""What ``mmopt verify`` found, typed: one frozen dataclass per verdict, and the report.

:func:`mmopt.verify.report.verify` builds a :class:`Verification`; the renderers (Markdown,
HTML) and ``mmopt reproduce`` read its attributes; :meth:`Verification.to_dict` is the form
written to ``verification.json``. Counterexamples are typed too, one class per kind
(:class:`DeadlockCounterexample`, :class:`TrapCounterexample`, :class:`BoundCounterexample`,
:class:`QPTrapCounterexample`), made from the record their search wrote (:meth:`of`), whose
JSON form they keep (``to_dict``); so are the region enumeration's account
(:class:`Enumeration`) and a search's coverage (:class:`Coverage`).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from dataclasses import field as dc_field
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


@dataclass(frozen=True, kw_only=True)
class Counterexample:
    """A confirmed violation: the state it starts from and the command that replays it.

    Attributes:
        s: The path parameter it starts at.
        b: The base's start (x, y) [m].
        command: The one-line ``mmopt replay ...`` that shows it.
        parameters: The ``[verify] ranges`` values it needs, by field path (none: the
            problem's own).
        record: Its search's record, as written to ``verification.json`` (:meth:`to_dict`).
    """

    s: float
    b: tuple[float, float]
    command: str
    parameters: Mapping[str, Any] = dc_field(default_factory=dict)
    record: Mapping[str, Any] = dc_field(default_factory=dict, repr=False, compare=False)

    @staticmethod
    def _common(record: Mapping[str, Any], command: str) -> dict[str, Any]:
        return {
            "s": float(record["s"]),
            "b": (float(record["b"][0]), float(record["b"][1])),
            "command": command,
            "parameters": dict(record.get("parameters") or {}),
            "record": copy.deepcopy(dict(record)),
        }

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(dict(self.record))


@dataclass(frozen=True, kw_only=True)
class DeadlockCounterexample(Counterexample):
    """A deadlock (eq. 5 and eq. 6 both zero), found by the search or the enumeration.

    Attributes:
        residual: The search's objective there (None: found by the region enumeration).
        kind, region: The enumeration's piece (None: found by the search).
        confirmed: Whether the replay (20 s at ideal rates) shows it.
        progress: The replay's progress in s. base_motion: its base motion [m].
    """

    residual: float | None
    kind: str | None
    region: str | None
    confirmed: bool
    progress: float
    base_motion: float

    @classmethod
    def of(cls, record: Mapping[str, Any]) -> DeadlockCounterexample:
        rep = record["replay"]
        return cls(
            **cls._common(record, rep["command"]),
            residual=record.get("residual"),
            kind=record.get("kind"),
            region=record.get("region"),
            confirmed=bool(rep["confirmed"]),
            progress=float(rep["progress"]),
            base_motion=float(rep["base_motion"]),
        )


@dataclass(frozen=True, kw_only=True)
class TrapCounterexample(Counterexample):
    """A state from which the loop stalls for the trap horizon (30 s).

    Attributes:
        loop: The loop's key. progress: the replay's arc length travelled in 30 s [m].
        base_motion: The replay's base motion [m].
        ends_within_long_replay: Whether the stall ends within ``long_replay_s``.
        stall_s: The longest stall of the ``long_replay_s`` replay [s] (the run metrics'
            ``longest_stall``); equal to ``long_replay_s`` when it never ends there.
    """

    loop: str
    progress: float
    base_motion: float
    ends_within_long_replay: bool
    long_replay_s: float
    stall_s: float

    @classmethod
    def of(cls, record: Mapping[str, Any]) -> TrapCounterexample:
        rep = record["replay"]
        return cls(
            **cls._common(record, rep["command"]),
            loop=rep["loop"],
            progress=float(rep["progress"]),
            base_motion=float(rep["base_motion"]),
            ends_within_long_replay=bool(record["ends_within_long_replay"]),
            long_replay_s=float(record["long_replay_s"]),
            stall_s=float(record["stall_s"]),
        )


@dataclass(frozen=True, kw_only=True)
class BoundCounterexample(Counterexample):
    """A start from which a bound breaks.

    Attributes:
        loop: The loop's key. gripper: the gripper's start [m] (None: on the desired point).
        margin: The search's margin there; replayed_margin: the replay's (< 0: broken).
    """

    loop: str
    gripper: tuple[float, float, float] | None
    margin: float
    replayed_margin: float

    @classmethod
    def of(cls, record: Mapping[str, Any]) -> BoundCounterexample:
        g = record.get("gripper")
        return cls(
            **cls._common(record, record["command"]),
            loop=record["loop"],
            gripper=None if g is None else tuple(float(v) for v in g),
            margin=float(record["margin"]),
            replayed_margin=float(record["replayed_margin"]),
        )


@dataclass(frozen=True, kw_only=True)
class QPTrapCounterexample(Counterexample):
    """A state from which the QP controller's loop comes to a stop.

    Attributes:
        score: The search's progress fraction; fraction_of_allowed: the replay's.
        base_motion: The replay's base motion [m]; solver_failures: its solver failures.
    """

    score: float
    fraction_of_allowed: float
    base_motion: float
    solver_failures: int

    @classmethod
    def of(cls, record: Mapping[str, Any]) -> QPTrapCounterexample:
        rep = record["replay"]
        return cls(
            **cls._common(record, rep["command"]),
            score=float(record["score"]),
            fraction_of_allowed=float(rep["fraction_of_allowed"]),
            base_motion=float(rep["base_motion"]),
            solver_failures=int(rep["solver_failures"]),
        )


@dataclass(frozen=True)
class Coverage:
    """The share of the admissible initial-state cells a search's states fell in
    (:func:`mmopt.verify.coverage.coverage`)."""

    cells: int
    grid: str
    axes: str
    admissible_cells: int
    covered_cells: int
    fraction: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Enumeration:
    """The region enumeration's account (:func:`mmopt.verify.regions.enumeration_report`).

    Attributes:
        verdict: ``"violated"``, ``"none exists: proven for every s"`` or ``"none exists
            at the sampled s"``.
        proven_for_every_s: Whether no deadlock is proven for every s
            (:func:`mmopt.verify.regions.every_s_proof`).
        proof: That proof in words, or what keeps it from closing.
        s_samples: The path parameters it is exact at.
        lines, pieces, pieces_c_zero: The cancelling lines and the pieces they cut.
        candidates: Candidates checked with the exact laws; deadlocks: those that are.
        deadlocks_by_region: Their count by "kind region".
        replayed: One deadlock per region, replayed.
        failing_replay: Those whose replay refutes them.
        saturated_argument: Whether C = 0 forces |v_ba| = V_max (no deadlock at C = 0).
        not_covered: What it does not cover.
        seconds: Its wall time [s].
    """

    method: str
    verdict: str
    proven_for_every_s: bool
    proof: str
    s_samples: int
    lines: int
    pieces: int
    pieces_c_zero: int
    candidates: int
    deadlocks: int
    deadlocks_by_region: Mapping[str, int]
    replayed: tuple[DeadlockCounterexample, ...]
    failing_replay: int
    saturated_argument: bool
    not_covered: tuple[str, ...]
    seconds: float

    @property
    def counterexample(self) -> DeadlockCounterexample | None:
        """The first replayed deadlock its replay confirms."""
        return next((c for c in self.replayed if c.confirmed), None)

    @classmethod
    def of(cls, record: Mapping[str, Any]) -> Enumeration:
        kw = {f.name: record[f.name] for f in fields(cls) if f.name != "replayed"}
        kw["not_covered"] = tuple(kw["not_covered"])
        kw["deadlocks_by_region"] = dict(kw["deadlocks_by_region"])
        return cls(**kw, replayed=tuple(DeadlockCounterexample.of(c) for c in record["replayed"]))

    def to_dict(self) -> dict[str, Any]:
        out = _plain(self)
        out["replayed"] = [c.to_dict() for c in self.replayed]
        c = self.counterexample
        return out | {"counterexample": None if c is None else c.to_dict()}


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
        evaluations_to_first: Each seed's cost to its first one (None: it found none).
    """

    method: str
    successes: int
    seeds: int
    median_evaluations_to_first: float | None
    evaluations_per_seed: tuple[int, ...]
    seconds: float | None = None
    evaluations_to_first: tuple[int | None, ...] = ()

    def median_over_seeds(self) -> tuple[float, bool]:
        """The median cost to the first counterexample over every seed, a seed that found
        none counting what it spent; and whether that is only a lower bound (at least half
        the seeds found none, so the median is one of theirs: each would have needed more)."""
        pairs = zip(self.evaluations_to_first, self.evaluations_per_seed, strict=True)
        costs = [spent if first is None else first for first, spent in pairs]
        return float(np.median(costs)), 2 * (self.seeds - self.successes) >= self.seeds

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
            evaluations_to_first=tuple(
                None if (f := r["first_counterexample_evaluations"]) is None else int(f)
                for r in runs
            ),
        )

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self) | {"success": self.success}
        out["evaluations_per_seed"] = list(self.evaluations_per_seed)
        if self.seconds is None:
            del out["seconds"]
        return out


@dataclass(frozen=True)
class Ratio:
    """Uniform random search's cost over one of our searches (:func:`of`).

    Attributes:
        method: Our search. value: Random's median cost over ours, both over every seed
            (a seed that found nothing counts what it spent); None where ours found nothing
            on half its seeds or more (its own median is then not known).
        lower_bound: Whether ``value`` is only a lower bound: random found nothing on half
            its seeds or more, so its median is a budget it spent, short of what it needed.
        found: Whether either found anything on any seed (where neither did, there is
            nothing to compare: the reports say so once rather than per method).
    """

    method: str
    value: float | None
    lower_bound: bool
    found: bool = True

    @classmethod
    def of(cls, ours: MethodSummary, rand: MethodSummary) -> Ratio:
        mine, mine_censored = ours.median_over_seeds()
        theirs, censored = rand.median_over_seeds()
        found = ours.successes + rand.successes > 0
        if mine_censored or mine <= 0:
            return cls(ours.method, None, False, found)
        return cls(ours.method, theirs / mine, censored, found)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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
    best_baseline_residual: float
    counterexample: DeadlockCounterexample | None
    candidates_failing_replay: int
    enumeration: Enumeration
    #: The region enumeration as a search with the same budget (s in a seeded order).
    region_search: MethodSummary | None = None
    #: Random sampling's evaluations over each of ours (multistart IPOPT, the regions).
    ratios: tuple[Ratio, ...] = ()

    def searches(self) -> tuple[MethodSummary, ...]:
        """Our searches: multistart IPOPT, then the region search (if run)."""
        return (self.search, *((self.region_search,) if self.region_search else ()))

    def to_dict(self) -> dict[str, Any]:
        out = _plain(self)
        if self.region_search is None:
            del out["region_search"]
        return out


@dataclass(frozen=True)
class TrapVerdict:
    """The trap searches in one loop (:mod:`mmopt.verify.trap`, :mod:`.shooting`).

    Attributes:
        loop: The loop in words, with the problem's rates.
        counterexample: A permanent trap if one was found, else the longest stall.
        longest_stall_s: The longest stall of any stall found, replayed [s] (None: none).
        shooting: Multiple shooting's runs (on the ideal-rate mirror; at the problem's rates
            its traps replayed there).
    """

    verdict: str
    loop: str
    seeds: int
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    counterexample: TrapCounterexample | None
    stalls_found: int
    stalls_ending: int
    coverage: Coverage
    longest_stall_s: float | None = None
    shooting: MethodSummary | None = None
    #: Random initial states' rollouts over each of ours (cross-entropy, shooting).
    ratios: tuple[Ratio, ...] = ()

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
    counterexample: QPTrapCounterexample | None
    coverage: Coverage

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class BoundVerdict:
    """One bound's searches in one loop (:mod:`mmopt.verify.bounds`).

    Attributes:
        baselines: The random baseline, then the problem's own run restarted.
        ratio: The random baseline's rollouts over the search's.
    """

    verdict: str
    loop: str
    seeds: int
    worst_margin: float | None
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    counterexample: BoundCounterexample | None
    coverage: Coverage
    ratio: Ratio | None = None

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
        search_seconds: The searches' own time, by search and loop, summed over their jobs
            [s] (run on ``workers`` processes: their sum over the wall time is the speed-up).
        workers: How many processes ran the searches (1: this process).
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
    search_seconds: dict[str, float] = dc_field(default_factory=dict)
    workers: int = 1

    def verdicts(self) -> dict[str, str]:
        """Every verdict by name (``no_trap/paper_rates``, ``bounds/bound15/ideal_rates``)."""
        out = {
            "feasible_path": self.feasible_path.verdict,
            "no_deadlock": self.no_deadlock.verdict,
        }
        out |= {f"no_trap/{k}": v.verdict for k, v in self.no_trap.items()}
        out["no_qp_trap"] = self.no_qp_trap.verdict
        for name, b in self.bounds.items():
            out |= {f"bounds/{name}/{k}": v.verdict for k, v in b.loops.items()}
        return out

    def violated(self) -> list[str]:
        """The names of the verdicts that are "violated" (:meth:`verdicts`)."""
        return [k for k, v in self.verdicts().items() if v == "violated"]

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
            "search_seconds": self.search_seconds,
            "workers": self.workers,
            "versions": self.versions,
        }
