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
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from dataclasses import field as dc_field
from enum import StrEnum
from typing import Any

import numpy as np

#: A confirmed trap is replayed this long [s] to tell a long stall from a permanent one.
LONG_REPLAY = 120.0


class Verdict(StrEnum):
    """A property's verdict, as the reports write it (a ``str``: the JSON and the text hold
    its value)."""

    HOLDS = "holds"
    #: The deadlock enumeration's proof (:func:`mmopt.verify.regions.every_s_proof`).
    PROVEN = "holds: proven for every s (no state with v_b = 0 and C = 0)"
    VIOLATED = "violated"
    NOT_FOUND = "not found within the budget"
    #: Stalls were found, and each ended within :data:`LONG_REPLAY`.
    LONG_STALLS = f"long stalls only (each ends within {LONG_REPLAY:g} s)"
    #: The region enumeration's: no deadlock at any s (proven), or at the sampled s.
    NONE_PROVEN = "none exists: proven for every s"
    NONE_SAMPLED = "none exists at the sampled s"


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
            gripper=None if g is None else (float(g[0]), float(g[1]), float(g[2])),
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
    verdict: Verdict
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


#: The units a search's cost is counted in: rollout-equivalents (the method's
#: ``evaluations``: one evaluation of the loop over the whole horizon, or for the deadlock
#: searches one of the laws at one state) and wall-clock seconds.
UNITS = ("evaluations", "seconds")
#: The ratio the searches aim at against "random, same prior", in both units.
AIM = 10.0


@dataclass(frozen=True)
class MethodSummary:
    """One method's runs over its seeds, ARCH-COMP's way: success over the seeds at a fixed
    budget, and the mean and median cost to the first counterexample over the successes,
    in each of :data:`UNITS`.

    Attributes:
        method: What it is ("cross-entropy search over rollouts", ...).
        successes: Seeds on which it found a confirmed counterexample.
        seeds: How many seeds it ran.
        median_evaluations_to_first: The median cost to the first one, over the successes.
        evaluations_per_seed: What each seed spent.
        seconds: Its wall-clock seconds in all (each seed's, added up).
        evaluations_to_first: Each seed's cost to its first one (None: it found none).
        seconds_per_seed, seconds_to_first: The same in wall-clock seconds.
        budget: Each seed's budget (None: not a budget of evaluations).
    """

    method: str
    successes: int
    seeds: int
    median_evaluations_to_first: float | None
    evaluations_per_seed: tuple[int, ...]
    seconds: float | None = None
    evaluations_to_first: tuple[int | None, ...] = ()
    seconds_per_seed: tuple[float, ...] = ()
    seconds_to_first: tuple[float | None, ...] = ()
    budget: int | None = None

    def _firsts(self, unit: str) -> tuple[list[float | None], list[float]]:
        if unit == "evaluations":
            return list(self.evaluations_to_first), [float(x) for x in self.evaluations_per_seed]
        return list(self.seconds_to_first), list(self.seconds_per_seed)

    def mean_to_first(self, unit: str = "evaluations") -> float | None:
        """The mean cost to the first counterexample over the successes (None: none)."""
        hits = [x for x in self._firsts(unit)[0] if x is not None]
        return float(np.mean(hits)) if hits else None

    def median_to_first(self, unit: str = "evaluations") -> float | None:
        """The median cost to the first counterexample over the successes (None: none)."""
        hits = [x for x in self._firsts(unit)[0] if x is not None]
        return float(np.median(hits)) if hits else None

    def median_over_seeds(self, unit: str = "evaluations") -> tuple[float, bool]:
        """The median cost to the first counterexample over every seed, a seed that found
        none counting what it spent; and whether that is only a lower bound (at least half
        the seeds found none, so the median is one of theirs: each would have needed more)."""
        firsts, spent = self._firsts(unit)
        costs = [s if f is None else f for f, s in zip(firsts, spent, strict=True)]
        return float(np.median(costs)), 2 * (self.seeds - self.successes) >= self.seeds

    @property
    def success(self) -> str:
        """``"successes/seeds"``."""
        return f"{self.successes}/{self.seeds}"

    @classmethod
    def of(
        cls, runs: Sequence[dict[str, Any]], budget: int | None = None, method: str | None = None
    ) -> MethodSummary:
        """From a search's per-seed results (``method``: its name, if not theirs)."""
        firsts = [r["first_counterexample_evaluations"] for r in runs]
        hits = [f for f in firsts if f is not None]
        seconds = [float(r.get("seconds", math.nan)) for r in runs]
        return cls(
            method=runs[0]["method"] if method is None else method,
            successes=len(hits),
            seeds=len(runs),
            median_evaluations_to_first=float(np.median(hits)) if hits else None,
            evaluations_per_seed=tuple(int(r["evaluations"]) for r in runs),
            seconds=float(sum(seconds)),
            evaluations_to_first=tuple(None if f is None else int(f) for f in firsts),
            seconds_per_seed=tuple(seconds),
            seconds_to_first=tuple(
                None if f is None else float(r.get("first_counterexample_seconds", s))
                for f, r, s in zip(firsts, runs, seconds, strict=True)
            ),
            budget=budget,
        )

    def to_dict(self) -> dict[str, Any]:
        out = _plain(self) | {"success": self.success}
        for unit in UNITS:
            out[f"mean_{unit}_to_first"] = self.mean_to_first(unit)
            out[f"median_{unit}_to_first"] = self.median_to_first(unit)
        return out


@dataclass(frozen=True)
class Ratio:
    """A baseline's cost over one of our searches', in each of :data:`UNITS` (:func:`of`).

    Attributes:
        method: Our search. baseline: The baseline ("random, same prior", ...).
        value: The baseline's median cost over ours in rollout-equivalents, both over every
            seed (a seed that found nothing counts what it spent); None where ours found
            nothing on half its seeds or more (its own median is then not known).
        seconds: The same in wall-clock seconds.
        lower_bound: Whether the values are only lower bounds: the baseline found nothing
            on half its seeds or more, so its median is a budget it spent, short of what it
            needed.
        found: Whether either found anything on any seed (where neither did, there is
            nothing to compare: the reports say so once rather than per method).
    """

    method: str
    baseline: str
    value: float | None
    seconds: float | None
    lower_bound: bool
    found: bool = True

    @classmethod
    def of(cls, ours: MethodSummary, base: MethodSummary) -> Ratio:
        mine, mine_censored = ours.median_over_seeds()
        theirs, censored = base.median_over_seeds()
        mine_s, _ = ours.median_over_seeds("seconds")
        theirs_s, _ = base.median_over_seeds("seconds")
        found = ours.successes + base.successes > 0
        if mine_censored or mine <= 0:
            return cls(ours.method, base.method, None, None, False, found)
        seconds = theirs_s / mine_s if mine_s > 0 and math.isfinite(theirs_s / mine_s) else None
        return cls(ours.method, base.method, theirs / mine, seconds, censored, found)

    def reaches(self, aim: float) -> bool:
        """Whether the ratio is at least ``aim`` in both units."""
        return all(v is not None and v >= aim for v in (self.value, self.seconds))

    def reaches_in_rollouts_only(self, aim: float) -> bool:
        """Whether the ratio is at least ``aim`` in rollout-equivalents but not in seconds."""
        return self.value is not None and self.value >= aim and not self.reaches(aim)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Feasibility:
    """The path's feasibility (:mod:`mmopt.verify.feasibility`)."""

    verdict: Verdict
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

    verdict: Verdict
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

    verdict: Verdict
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
    #: The baseline with the searches' prior (uniform random initial states: the searches
    #: draw their starts uniformly) over each of ours (cross-entropy, shooting).
    ratios: tuple[Ratio, ...] = ()
    #: The searches' prior, in words.
    prior: str = ""

    def methods(self) -> tuple[MethodSummary, ...]:
        """The search, multiple shooting (if run), then the baselines."""
        return (self.search, *((self.shooting,) if self.shooting else ()), *self.baselines)

    def ratio_of(self, method: MethodSummary) -> Ratio | None:
        """The baseline's ratio over ``method`` (one of ours; None: a baseline)."""
        ours = [m.method for m in (self.search, self.shooting) if m is not None]
        return dict(zip(ours, self.ratios, strict=True)).get(method.method)

    def to_dict(self) -> dict[str, Any]:
        out = _plain(self)
        if self.shooting is None:
            del out["shooting"]
        return out


@dataclass(frozen=True)
class QPStop:
    """Why the QP controller's loop stops at a state: the QPs of the replay's last second,
    each solved again (:func:`mmopt.verify.qp_loop.explain_stop`).

    Attributes:
        s, b: The path parameter and the base (x, y) [m] at the replay's end.
        sdot: The largest s_dot any of those QPs chose [1/s].
        active: Each constraint row active at those QPs' optima (within ``ACTIVE_TOL``),
            by row name, with the share of the ticks at which it was.
        at_bounds: The variables at a bound of the QP's box, likewise (``"s_dot >= 0"``).
        rho_gb, d_gb: The gripper's distances from the base's axis and shoulder [m].
        clearance: The base's least distance to an obstacle [m] (None: none).
        joints: The arm's joints at the end [rad].
        ticks: How many QPs the account rests on.
    """

    s: float
    b: tuple[float, float]
    sdot: float
    active: dict[str, float]
    at_bounds: dict[str, float]
    rho_gb: float
    d_gb: float
    clearance: float | None
    joints: tuple[float, ...]
    ticks: int

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class QPTrapVerdict:
    """The trap search of the QP controller's loop (:mod:`mmopt.verify.qp_loop`)."""

    verdict: Verdict
    definition: str
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    best_score: float
    counterexample: QPTrapCounterexample | None
    coverage: Coverage
    #: Why the loop stops at the counterexample (:func:`mmopt.verify.qp_loop.explain_stop`).
    stop: QPStop | None = None
    #: The positive control where the QP has eq. (6)'s escape (``[qp] escape``): the same
    #: searches on the QP without it.
    without_escape: QPTrapVerdict | None = None

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class MPCBoundVerdict:
    """The MPC loop's bounds from uniform random admissible states
    (:func:`mmopt.verify.mpc_loop.bound_rollouts`): eq. (14) and R_L at the problem's rates.

    Attributes:
        verdict: ``"violated"`` (a rollout broke one; its state replayed below) or ``"not
            found in N rollouts"``: a random search, not an optimisation.
        method: How the states were drawn.
        rollouts: How many were rolled out.
        worst_band_margin, worst_clearance_margin: The least eq. (14) margin and the least
            clearance over R_L over them [m].
        counterexample: The worst state (``s``, ``b``, the margins, the replay
            ``command``) where one is below 0, else None.
    """

    verdict: Verdict
    method: str
    rollouts: int
    worst_band_margin: float
    worst_clearance_margin: float
    counterexample: dict[str, Any] | None

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class BoundVerdict:
    """One bound's searches in one loop (:mod:`mmopt.verify.bounds`).

    Attributes:
        baselines: "random, same prior", uniform random, then the problem's own run
            restarted.
        ratios: The two random baselines' cost over the search's (same prior first).
        prior: The search's prior, in words (where its first draws come from).
        own_run: The problem's own run in this loop (one run, not a search).
    """

    verdict: Verdict
    loop: str
    seeds: int
    worst_margin: float | None
    search: MethodSummary
    baselines: tuple[MethodSummary, ...]
    counterexample: BoundCounterexample | None
    coverage: Coverage
    own_run: OwnRun
    ratios: tuple[Ratio, ...] = ()
    prior: str = ""

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class OwnRun:
    """A bound's margin in the problem's own run in one loop (one run, not a search;
    ``< 0``: broken there)."""

    loop: str
    margin: float | None

    def to_dict(self) -> dict[str, Any]:
        return _plain(self)


@dataclass(frozen=True)
class BoundProperty:
    """One bound: its verdict in each loop (by loop key), each with its own run's margin."""

    name: str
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
    #: The MPC controller's loop (:mod:`mmopt.verify.mpc_loop`): its trap search and its
    #: bounds, or why it was not run on this robot (``mpc_not_run``).
    no_mpc_trap: QPTrapVerdict | None = None
    mpc_bounds: MPCBoundVerdict | None = None
    mpc_not_run: str | None = None

    def verdicts(self) -> dict[str, Verdict]:
        """Every verdict by name (``no_trap/paper_rates``, ``bounds/bound15/ideal_rates``)."""
        out = {
            "feasible_path": self.feasible_path.verdict,
            "no_deadlock": self.no_deadlock.verdict,
        }
        out |= {f"no_trap/{k}": v.verdict for k, v in self.no_trap.items()}
        out["no_qp_trap"] = self.no_qp_trap.verdict
        if self.no_mpc_trap is not None:
            out["no_mpc_trap"] = self.no_mpc_trap.verdict
        if self.mpc_bounds is not None:
            out["mpc_bounds"] = self.mpc_bounds.verdict
        for name, b in self.bounds.items():
            out |= {f"bounds/{name}/{k}": v.verdict for k, v in b.loops.items()}
        return out

    def against_same_prior(self) -> list[tuple[str, Ratio]]:
        """Each search's ratio to "random, same prior" where either found something, by
        where it stands (``bounds/clearance/ideal_rates``, ``no_trap/paper_rates``)."""
        out = []
        for name, b in self.bounds.items():
            for key, v in b.loops.items():
                out += [(f"bounds/{name}/{key}", r) for r in v.ratios[:1] if r.found]
        for key, t in self.no_trap.items():
            out += [(f"no_trap/{key}", r) for r in t.ratios if r.found]
        return out

    def violated(self) -> list[str]:
        """The names of the verdicts that are "violated" (:meth:`verdicts`)."""
        return [k for k, v in self.verdicts().items() if v is Verdict.VIOLATED]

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
                "no_mpc_trap": None if self.no_mpc_trap is None else self.no_mpc_trap.to_dict(),
                "mpc_bounds": None if self.mpc_bounds is None else self.mpc_bounds.to_dict(),
                "mpc_not_run": self.mpc_not_run,
            },
            "not_yet_searched": list(self.not_yet_searched),
            "seconds": self.seconds,
            "search_seconds": self.search_seconds,
            "workers": self.workers,
            "versions": self.versions,
        }
