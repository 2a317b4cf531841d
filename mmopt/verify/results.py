"""What ``mmopt verify`` found, typed: one frozen dataclass per verdict, and the report.

:func:`mmopt.verify.report.verify` builds a :class:`Verification`; the renderers (Markdown,
HTML) and ``mmopt reproduce`` read its attributes; :meth:`Verification.to_dict` is the form
written to ``verification.json``. What the searches find is typed where they find it:
a candidate's :class:`Replay`, a counterexample per kind (:class:`DeadlockCounterexample`,
:class:`Stall` and :class:`TrapCounterexample`, :class:`BoundCounterexample`,
:class:`QPTrapCounterexample`, :class:`MPCBoundCounterexample`), a search's run from one
seed with its cost (:class:`SearchRun`), the region enumeration's account
(:class:`Enumeration`) and a search's coverage (:class:`Coverage`); each has the JSON form
``to_dict``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from dataclasses import field as dc_field
from enum import StrEnum
from typing import Any, Generic, TypeVar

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
class Replay:
    """A candidate run again in the loop that runs (the simulator, not a search's model):
    whether that run confirms it, and what it showed. One record for the verifier's
    replays: the reactive loop's traps (:func:`mmopt.verify.trap.replay`), its deadlocks
    (:func:`mmopt.verify.deadlock.replay`), the QP and MPC loops' stops
    (:func:`mmopt.verify.qp_loop.replay`); a figure a replay does not measure is None, and
    not in its JSON form (:meth:`to_dict`).

    Attributes:
        confirmed: Whether the run shows the candidate: a trap, a deadlock, a stop.
        base_motion: The base's distance from its start at the run's end [m].
        progress: The reference's progress: arc length [m] (a trap's), in s (a deadlock's).
        progress_in_window: The arc length over the last window [m] (a QP stop's).
        fraction_of_allowed: The progress over what the horizon (a QP stop's: the last
            window) allows.
        s_end_reached: Whether the reference reached the path's end (a trap's).
        longest_stall: The run's longest stall [s] (a trap's; the run metrics').
        base_farthest: The base's farthest from its start [m] (a deadlock's).
        seconds: How long the run went on [s] (a deadlock's: it stops once the state has
            left).
        solver_failures: The controller's failed solves (a QP stop's).
        loop: The loop's key (a trap's).
        command: The ``mmopt replay`` line that runs it again.
    """

    confirmed: bool
    base_motion: float
    progress: float | None = None
    progress_in_window: float | None = None
    fraction_of_allowed: float | None = None
    s_end_reached: bool | None = None
    longest_stall: float | None = None
    base_farthest: float | None = None
    seconds: float | None = None
    solver_failures: int | None = None
    loop: str | None = None
    command: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}

    def __repr__(self) -> str:  # the figures it has
        shown = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items())
        return f"Replay({shown})"


@dataclass(frozen=True, kw_only=True)
class Counterexample:
    """A confirmed violation (or a candidate, replayed): the state it starts from.

    Attributes:
        s: The path parameter it starts at.
        b: The base's start (x, y) [m].
        parameters: The ``[verify] ranges`` values it needs, by field path (none: the
            problem's own).
        evaluations: What its search had spent when it found it (None: not a search's).
    """

    s: float
    b: tuple[float, float]
    parameters: Mapping[str, Any] = dc_field(default_factory=dict)
    evaluations: int | None = None

    def __post_init__(self) -> None:  # (numbers as floats, whatever array they came from)
        object.__setattr__(self, "s", float(self.s))
        object.__setattr__(self, "b", (float(self.b[0]), float(self.b[1])))

    @property
    def command(self) -> str:
        """The one-line ``mmopt replay ...`` that shows it."""
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        """Its JSON form: its fields (:func:`_plain`), a field that is None or empty left
        out."""
        return {k: v for k, v in _plain(self).items() if v is not None and v != {}}


@dataclass(frozen=True, kw_only=True)
class Replayed(Counterexample):
    """A counterexample whose replay is its record (:class:`Replay`): the command that
    runs it again and what that run showed."""

    replay: Replay

    @property
    def command(self) -> str:
        return self.replay.command or ""

    @property
    def confirmed(self) -> bool:
        return self.replay.confirmed

    @property
    def progress(self) -> float:
        """The replay's progress (a trap's arc length [m], a deadlock's in s)."""
        return float(self.replay.progress or 0.0)

    @property
    def base_motion(self) -> float:
        """The replay's base motion [m]."""
        return self.replay.base_motion


@dataclass(frozen=True, kw_only=True)
class Commanded(Counterexample):
    """A counterexample replayed by a command of its own (the margins of its replay are
    its fields)."""

    replay_command: str

    @property
    def command(self) -> str:
        return self.replay_command

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        out["command"] = out.pop("replay_command")
        return out


@dataclass(frozen=True, kw_only=True)
class DeadlockCounterexample(Replayed):
    """A deadlock (eq. 5 and eq. 6 both zero), found by a deadlock search or the region
    enumeration, and its replay (20 s at ideal rates, :func:`mmopt.verify.deadlock.replay`).

    Attributes:
        residual: The search's objective there (None: found by the region enumeration).
        kind, region: The enumeration's piece (None: found by multistart IPOPT).
        at_seconds: The search's seconds when it found it (None: the enumeration's).
        feature, extent, speed: The enumeration's account of it (what cancels, the
            interval's ends [m], the base speed there [m/s]; None: a search's).
    """

    residual: float | None = None
    kind: str | None = None
    region: str | None = None
    at_seconds: float | None = None
    feature: str | None = None
    extent: tuple[tuple[float, ...], ...] | None = None
    speed: float | None = None


@dataclass(frozen=True, kw_only=True)
class Stall(Replayed):
    """A state from which the loop stalls for the trap horizon (30 s), as a trap search
    found it: its replay over that horizon (:func:`mmopt.verify.trap.replay`) confirms
    the stall.

    Attributes:
        search_progress: The progress the search measured there [m of arc] (its
            rollout's, or multiple shooting's on the mirror).
    """

    search_progress: float

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        out["progress"] = out.pop("search_progress")
        return out


@dataclass(frozen=True, kw_only=True)
class TrapCounterexample(Stall):
    """A stall replayed for ``long_replay_s`` too, to tell a long stall from a trap.

    Attributes:
        ends_within_long_replay: Whether the stall ends within ``long_replay_s``.
        stall_s: The longest stall of the ``long_replay_s`` replay [s] (the run metrics'
            ``longest_stall``); equal to ``long_replay_s`` when it never ends there.
    """

    ends_within_long_replay: bool
    long_replay_s: float
    stall_s: float

    @classmethod
    def after(cls, stall: Stall, later: Replay, command: str) -> TrapCounterexample:
        """``stall`` with its long replay ``later`` (run by ``command``)."""
        kept = {f.name: getattr(stall, f.name) for f in fields(Stall)}
        kept["replay"] = replace(stall.replay, command=command)
        return cls(
            **kept,
            ends_within_long_replay=not later.confirmed,
            long_replay_s=LONG_REPLAY,
            stall_s=float(later.longest_stall or 0.0),
        )

    @property
    def loop(self) -> str:
        return self.replay.loop or ""


@dataclass(frozen=True, kw_only=True)
class BoundCounterexample(Commanded):
    """A start from which a bound breaks, its replay's margin below 0.

    Attributes:
        loop: The loop's key. gripper: the gripper's start [m] (None: on the desired point).
        margin: The search's margin there; replayed_margin: the replay's (< 0: broken).
    """

    loop: str
    gripper: tuple[float, float, float] | None
    margin: float
    replayed_margin: float


@dataclass(frozen=True, kw_only=True)
class QPTrapCounterexample(Replayed):
    """A state from which the QP (or MPC) controller's loop comes to a stop (its replay:
    :func:`mmopt.verify.qp_loop.replay`).

    Attributes:
        score: The search's progress fraction there.
    """

    score: float

    @property
    def fraction_of_allowed(self) -> float:
        return float(self.replay.fraction_of_allowed or 0.0)

    @property
    def solver_failures(self) -> int:
        return int(self.replay.solver_failures or 0)


@dataclass(frozen=True, kw_only=True)
class MPCBoundCounterexample(Commanded):
    """The MPC loop's worst start where a bound broke
    (:func:`mmopt.verify.mpc_loop.bound_rollouts`).

    Attributes:
        band_margin, clearance_margin: Its least eq. (14) margin and clearance over R_L [m].
    """

    band_margin: float
    clearance_margin: float


C = TypeVar("C", bound=Counterexample)


@dataclass(frozen=True, kw_only=True)
class SearchRun(Generic[C]):
    """One search's run from one seed: what it spent and what it found.

    Attributes:
        method: What it is ("cross-entropy search over rollouts", ...).
        seed: Its seed.
        evaluations: What it spent (rollout-equivalents, or evaluations of the laws):
            up to its first counterexample where it stops there, else its whole budget.
        seconds: Its wall-clock seconds, likewise (its share of the closed loops it ran in).
        counterexamples: The counterexamples it confirmed, first found first.
        first_evaluations, first_seconds: Its cost to the first one (None: none found).
        best: The least objective it reached: a trap search's progress fraction, a bound
            search's margin, a deadlock search's residual (None: no rollout gave one).
        visited: The coverage grid's cells its states fell in (None: not counted).
        candidates: Every candidate it replayed, confirmed or not (a deadlock search's).
        drawn: The states it drew, admissible or not (None: not counted).
        iterations: Its solver's iterations (multiple shooting's IPOPT; None: none).
    """

    method: str
    seed: int
    evaluations: int
    seconds: float
    counterexamples: tuple[C, ...] = ()
    first_evaluations: int | None = None
    first_seconds: float | None = None
    best: float | None = None
    visited: np.ndarray | None = dc_field(default=None, repr=False, compare=False)
    candidates: tuple[C, ...] = ()
    drawn: int | None = None
    iterations: int | None = None

    @property
    def counterexample(self) -> C | None:
        """The first counterexample it confirmed (None: none)."""
        return self.counterexamples[0] if self.counterexamples else None

    @classmethod
    def stopping_at(
        cls, method: str, seed: int, evaluations: int, seconds: float, found: C | None, **more: Any
    ) -> SearchRun[C]:
        """The run of a search that stops at its first counterexample ``found`` (or
        spends its budget): its cost to it is its cost."""
        hit = found is not None
        return cls(
            method=method,
            seed=seed,
            evaluations=evaluations,
            seconds=seconds,
            counterexamples=(found,) if found is not None else (),
            first_evaluations=evaluations if hit else None,
            first_seconds=seconds if hit else None,
            **more,
        )


@dataclass(frozen=True, kw_only=True)
class MPCBoundRun:
    """The MPC loop's bounds from one seed's random states
    (:func:`mmopt.verify.mpc_loop.bound_rollouts`).

    Attributes:
        method: How the states were drawn. rollouts: How many ran; unreachable: how many
            starts the arm could not take (skipped).
        worst_band_margin, worst_clearance_margin: The least eq. (14) margin and the least
            clearance over R_L over them [m].
        counterexample: The worst start where either is below 0 (None: none).
    """

    method: str
    seed: int
    rollouts: int
    unreachable: int
    worst_band_margin: float
    worst_clearance_margin: float
    counterexample: MPCBoundCounterexample | None
    seconds: float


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
        cls, runs: Sequence[SearchRun[Any]], budget: int | None = None, method: str | None = None
    ) -> MethodSummary:
        """From a search's runs, a seed each (``method``: its name, if not theirs)."""
        firsts = [r.first_evaluations for r in runs]
        hits = [f for f in firsts if f is not None]
        seconds = [float(r.seconds) for r in runs]
        return cls(
            method=runs[0].method if method is None else method,
            successes=len(hits),
            seeds=len(runs),
            median_evaluations_to_first=float(np.median(hits)) if hits else None,
            evaluations_per_seed=tuple(int(r.evaluations) for r in runs),
            seconds=float(sum(seconds)),
            evaluations_to_first=tuple(None if f is None else int(f) for f in firsts),
            seconds_per_seed=tuple(seconds),
            seconds_to_first=tuple(
                None
                if r.first_evaluations is None
                else float(r.seconds if r.first_seconds is None else r.first_seconds)
                for r in runs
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
        counterexample: The worst state where one is below 0, else None.
    """

    verdict: Verdict
    method: str
    rollouts: int
    worst_band_margin: float
    worst_clearance_margin: float
    counterexample: MPCBoundCounterexample | None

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

    def bounds_violated(self, loop: str) -> list[str]:
        """The bounds (``clearance``, ...) whose verdict in ``loop`` (a loop key) is
        "violated"."""
        return [k for k, b in self.bounds.items() if b.loops[loop].verdict is Verdict.VIOLATED]

    def broken_by_own_run(self, loop: str) -> list[tuple[str, float]]:
        """The bounds the problem's own run in ``loop`` breaks, with its margin (< 0)."""
        margins = ((k, b.loops[loop].own_run.margin) for k, b in self.bounds.items())
        return [(k, m) for k, m in margins if m is not None and m < 0]

    def reaching(self, aim: float) -> list[tuple[str, Ratio]]:
        """:meth:`against_same_prior`'s ratios at ``aim`` or more in both units."""
        return [(w, r) for w, r in self.against_same_prior() if r.reaches(aim)]

    def reaching_in_rollouts_only(self, aim: float) -> list[tuple[str, Ratio]]:
        """:meth:`against_same_prior`'s ratios at ``aim`` or more in rollout-equivalents but
        not in seconds."""
        return [(w, r) for w, r in self.against_same_prior() if r.reaches_in_rollouts_only(aim)]

    def best_against_same_prior(self) -> tuple[str, Ratio] | None:
        """The search whose ratio to "random, same prior" is the best in the weaker of its
        two units, with where it stands (None: no search has a ratio)."""
        known = [(w, r) for w, r in self.against_same_prior() if r.value is not None]
        return max(
            known, key=lambda wr: min(wr[1].value or 0.0, wr[1].seconds or 0.0), default=None
        )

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
