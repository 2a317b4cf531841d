"""How long the robot stalls by eq. (6)'s saddle, against the escape's tolerance.

Eq. (6) turns the base off at exact cancellation (``v_ba = -v_bo``, ``|v_ba| = V_max``).
mmopt takes both equalities within ``[escape] tol`` of V_max (default 1e-9): next to the
saddle, just outside that cone, the two behaviours nearly cancel and the base creeps, so
the reference stands still for a long time though it is no deadlock. For each tolerance,
multiple shooting (:mod:`mmopt.verify.shooting`) looks for states from which the reference
stalls for 30 s at ideal rates, and each one found is run for ``LONG_REPLAY`` seconds in
both loops the verifier covers (:mod:`mmopt.verify.rollouts`), measuring its longest stall
(the run metrics' ``longest_stall``). The study says, for each loop, the least tolerance at
which no stall found lasts longer than ``within`` seconds.

A stall is only as long as the search found it: "none found" is over the seeds and budget
given, not a proof.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from mmopt.errors import ConfigError
from mmopt.parallel import Job, run_all
from mmopt.problem import Problem
from mmopt.render import render
from mmopt.verify.results import LONG_REPLAY
from mmopt.verify.rollouts import LOOPS, replay_command
from mmopt.verify.shooting import search_traps_shooting
from mmopt.verify.trap import replay

#: The tolerances studied by default (relative to V_max): mmopt's default, then wider.
TOLERANCES = (1e-9, 1e-6, 1e-3, 1e-2)


@dataclass(frozen=True)
class EscapeStall:
    """One tolerance and seed of the study.

    Attributes:
        tol: ``[escape] tol``. seed: the shooting search's seed.
        found: Whether the search found a 30 s stall (at ideal rates).
        s, b, parameters: Its state (path parameter, base [m], the ranges' values).
        stall_s: Its longest stall in each loop over ``LONG_REPLAY`` [s], by loop key
            (None where that loop cannot start there: the Puma out of reach).
        command: The replay command at the problem's rates.
    """

    tol: float
    seed: int
    found: bool
    s: float | None = None
    b: tuple[float, float] | None = None
    parameters: dict[str, Any] | None = None
    stall_s: dict[str, float | None] | None = None
    command: str | None = None


@dataclass(frozen=True)
class EscapeStudy:
    """The stalls found at each tolerance, and what that takes (module docstring)."""

    problem: str
    tolerances: tuple[float, ...]
    seeds: int
    budget: int
    long_replay_s: float
    within_s: float
    stalls: tuple[EscapeStall, ...]

    def longest(self, tol: float, loop: str) -> float:
        """The longest stall found at ``tol`` in ``loop`` [s] (0 if none found)."""
        found = [
            s
            for x in self.stalls
            if x.tol == tol and x.found and x.stall_s and (s := x.stall_s[loop]) is not None
        ]
        return max(found, default=0.0)

    def needed(self, loop: str) -> float | None:
        """The least tolerance studied from which on no stall found in ``loop`` lasts more
        than ``within_s`` (None: not within the tolerances studied)."""
        ok = [(self.longest(t, loop) or 0.0) <= self.within_s for t in self.tolerances]
        for k, t in enumerate(self.tolerances):
            if all(ok[k:]):
                return t
        return None

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["longest_stall_s"] = {
            key: {f"{t:g}": self.longest(t, key) for t in self.tolerances} for key in LOOPS
        }
        out["tolerance_needed"] = {key: self.needed(key) for key in LOOPS}
        return out


def _one(problem: Problem, tol: float, seed: int, budget: int, horizon: float) -> EscapeStall:
    case = problem.with_fields({"escape.tol": tol})
    c = search_traps_shooting(case, budget, seed).counterexample
    if c is None:
        return EscapeStall(tol, seed, False)
    params = dict(c.parameters)
    at = case.with_fields(params) if params else case
    stall: dict[str, float | None] = {}
    for key, loop in LOOPS.items():
        try:
            stall[key] = replay(at, loop, c.s, np.array(c.b), horizon).longest_stall
        except ConfigError:  # the arm cannot take that start in this loop
            stall[key] = None
    sets = f" --set escape.tol={tol:g}" + "".join(
        f" --set '{k}={list(v)}'" for k, v in params.items()
    )
    command = replay_command(
        problem, LOOPS["paper_rates"], c.s, c.b, None, sets, f" --horizon {horizon:g}"
    )
    return EscapeStall(tol, seed, True, c.s, c.b, params, stall, command)


def escape_study(
    problem: Problem,
    tolerances: Sequence[float] = TOLERANCES,
    seeds: int = 3,
    budget: int = 1000,
    within: float = 5.0,
    horizon: float = LONG_REPLAY,
    workers: int | None = None,
) -> EscapeStudy:
    """The study of the module docstring: ``seeds`` shooting searches of ``budget``
    rollout-equivalents (:mod:`mmopt.verify.shooting`) at each of ``tolerances``, each
    stall found replayed ``horizon`` seconds in both loops; a search a job on ``workers``
    local processes (:mod:`mmopt.parallel`)."""
    jobs = [
        Job(_one, (problem, float(t), seed, budget, horizon))
        for t in tolerances
        for seed in range(seeds)
    ]
    stalls = run_all(jobs, workers)
    return EscapeStudy(
        problem.name, tuple(map(float, tolerances)), seeds, budget, horizon, within, tuple(stalls)
    )


def markdown(study: EscapeStudy) -> str:
    """The study as a Markdown page (``templates/escape.md.j2``)."""
    return render("escape.md.j2", study=study, loops=LOOPS)


def figure(study: EscapeStudy):
    """The longest stall against the tolerance, one line per loop (a matplotlib Figure)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 3.6), layout="constrained")
    ax = fig.subplots()
    for key, loop in LOOPS.items():
        ax.plot(
            study.tolerances,
            [study.longest(t, key) for t in study.tolerances],
            "o-",
            label=f"{loop.title}",
        )
    ax.axhline(study.within_s, color="0.4", ls="--", lw=0.8, label=f"{study.within_s:g} s")
    ax.set_xscale("log")
    ax.set_xlabel("[escape] tol, relative to V_max")
    ax.set_ylabel("longest stall found [s]")
    ax.set_title("Stalls by eq. (6)'s saddle against the escape's tolerance", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig
