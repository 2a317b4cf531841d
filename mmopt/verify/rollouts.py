"""The loops the verifier covers, and its rollouts through the one closed loop.

Every trap and bound verdict says which loop it covers, and each is searched in two:

- :data:`PAPER_RATES`: the problem as it is, its ``[rates]`` and ``[sim]``: the arm, base
  and odometry loops at their own rates on the multi-rate grid, the arm it names (the
  Puma 560's IK and servo), the base's lag and acceleration limit, the odometry's noise.
  This is the loop ``mmopt run`` runs; a counterexample's replay is that run.
- :data:`IDEAL_RATES`: the problem as the theorems state it
  (:meth:`~mmopt.problem.Problem.with_ideal_rates`): every loop at ``search_hz``, exact
  odometry, a base whose velocity is its command, an ideal arm, the continuous gripper
  law exactly discretised. The same closed loop with another schedule; a violation found
  at ``search_hz`` is confirmed at ``replay_hz``, where the discretisation's own O(h^2)
  excursions have shrunk below the margins' tolerance.

A rollout is the closed loop (:func:`mmopt.sim.engine.run`) of N sampled starts at once,
each its own case (its own parameters under ``[verify] ranges``), measured by the run
metrics' reducers (:class:`~mmopt.sim.observers.MetricsObserver`) or by the progress of
its reference (:class:`Progress`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from mmopt.problem import Problem, ideal_rates_settings
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Finish, LoopEnd, Observer, Schedule, Start, Tick, run
from mmopt.sim.loop import simulate
from mmopt.sim.trace import Trace

#: The ideal-rate loop's searches step every loop at this rate [Hz].
IDEAL_SEARCH_HZ = 20.0


@dataclass(frozen=True)
class Loop:
    """A loop the verifier covers (module docstring).

    Attributes:
        key: ``"paper_rates"`` or ``"ideal_rates"`` (the report's and ``--loop``'s name).
        title: How the reports name it.
        ideal_hz: The rate of every loop for the ideal loop [Hz], or None: the problem's.
    """

    key: str
    title: str
    ideal_hz: float | None = None

    def of(self, problem: Problem, hz: float | None = None) -> Problem:
        """``problem`` as this loop runs it (at ``hz`` instead of ``ideal_hz`` if given)."""
        if self.ideal_hz is None:
            return problem
        settings = problem.ideal_rates_settings(hz or self.ideal_hz)
        return problem.with_values(settings | {"robot.arm": "ideal"})

    def stack(self, cases: CaseStack, hz: float | None = None) -> CaseStack:
        """N cases (each a problem as it is) as this loop runs them: :meth:`of` case by
        case, at once."""
        if self.ideal_hz is None:
            return cases
        settings = ideal_rates_settings(cases.gains, cases.arm_hz, hz or self.ideal_hz)
        return cases.with_values(settings | {"robot.arm": "ideal"})

    def describe(self, problem: Problem, replay_hz: float | None = None) -> str:
        """The loop in words, with ``problem``'s rates: what a verdict covers."""
        if self.ideal_hz is None:
            r, sim = problem.rates, problem.sim
            parts = [
                f"arm {r.arm_hz:g} Hz, base {r.base_hz:g} Hz, odometry {r.odometry_hz:g} Hz",
                f"the {problem.robot.arm} arm"
                + (f" ({problem.robot.servo} servo)" if problem.robot.arm != "ideal" else ""),
                f"base lag {sim.base_lag:g} s, acceleration limit "
                + (f"{sim.base_accel_max:g} m/s^2" if sim.base_accel_max else "none"),
                f"odometry noise {sim.odometry_noise:g} m",
            ]
            return ", ".join(parts) + "; replays are runs of this loop"
        text = (
            f"every loop at {self.ideal_hz:g} Hz, exact odometry, no base lag, "
            "an ideal arm, the continuous gripper law"
        )
        return text + (f"; violations replayed at {replay_hz:g} Hz" if replay_hz else "")


PAPER_RATES = Loop("paper_rates", "the problem's rates")
IDEAL_RATES = Loop("ideal_rates", "ideal rates", IDEAL_SEARCH_HZ)
#: The loops every trap and bound verdict is searched in, by key.
LOOPS: dict[str, Loop] = {loop.key: loop for loop in (PAPER_RATES, IDEAL_RATES)}


def start_problem(
    problem: Problem,
    loop: Loop,
    s0: float,
    b0: Any,
    horizon: float,
    gripper: Any = None,
    hz: float | None = None,
) -> Problem:
    """``problem`` in ``loop`` (at ``hz`` if given) started from path parameter ``s0``, base
    ``b0`` and gripper ``gripper`` (None: on the desired point), for ``horizon`` seconds:
    a counterexample's replay as one run."""
    p = loop.of(problem, hz)
    return replace(
        p,
        base_start=(float(b0[0]), float(b0[1])),
        s_start=float(s0),
        gripper_start=None
        if gripper is None
        else (float(gripper[0]), float(gripper[1]), float(gripper[2])),
        sim=replace(p.sim, t_max=horizon),
    )


def replay_command(
    problem: Problem,
    loop: Loop,
    s0: float,
    b0: Any,
    gripper: Any = None,
    sets: str = "",
    more: str = "",
) -> str:
    """The ``mmopt replay`` command line that replays a counterexample."""
    cmd = (
        f"mmopt replay {problem.source or problem.name} --loop {loop.key} "
        f"--base {b0[0]:.17g} {b0[1]:.17g} --s {s0:.17g}"
    )
    if gripper is not None:
        cmd += f" --gripper {gripper[0]:.17g} {gripper[1]:.17g} {gripper[2]:.17g}"
    return cmd + sets + more


def toml_value(v: Any) -> str:
    """A parameter value as the command line's ``--set`` takes it (TOML)."""
    if isinstance(v, list | tuple):
        return "[" + ", ".join(f"{x:.17g}" for x in v) + "]"
    return f"{v:.17g}"


def set_options(parameters: Mapping[str, Any]) -> str:
    """A counterexample's ``[verify] ranges`` values as ``mmopt replay``'s ``--set``
    options."""
    return "".join(f" --set '{k}={toml_value(v)}'" for k, v in parameters.items())


#: The problem's own run is restarted at least this often [s] (:func:`own_run_starts`).
RESTART_EVERY = 1.0


def own_run_starts(
    problem: Problem, loop: Loop, trace: Trace | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States ``(s0, b0, gripper)`` of ``loop``'s own run of ``problem`` (its own start;
    ``trace`` if already run), every :data:`RESTART_EVERY` seconds rounded up to when the
    loops' ticks fall together again, so that a rollout from one resumes that run (up to
    the base's velocity, which starts at rest)."""
    p = loop.of(problem)
    trace = simulate(p) if trace is None else trace
    period = Schedule.of(p).period
    every = period * max(1, math.ceil(RESTART_EVERY / period - 1e-9))
    t = trace.col("t")
    phase = t / every
    rows = np.flatnonzero(np.abs(phase - np.round(phase)) < 1e-9)
    rows = rows[trace.col("s")[rows] < p.path.s_end]
    return trace.col("s")[rows], trace.xyz("b")[rows], trace.xyz("g")[rows]


class Replays:
    """Replays kept by their start (a hashable key: the problem, the loop, the horizon and
    the start's numbers), the oldest dropped first past ``kept``: a start replayed before in
    this process is not run again (the clearance and Theorem 2.1 searches of a seed start
    alike, and a round's candidates are replayed together before the searches confirm
    them one by one: :data:`~mmopt.verify.search.Prefetch`)."""

    def __init__(self, kept: int) -> None:
        self.kept = kept
        self._known: dict[Hashable, Any] = {}

    def many(
        self, keys: Sequence[Hashable], run: Callable[[list[int]], Sequence[Any]]
    ) -> list[Any]:
        """The replays of ``keys``, in order: those not kept are run at once by ``run``,
        given their indices in ``keys`` (each distinct start once), and kept."""
        new: dict[Hashable, int] = {}
        for k, key in enumerate(keys):
            if key not in self._known:
                new.setdefault(key, k)
        found = dict(zip(new, run(list(new.values())), strict=True)) if new else {}
        out = [found[key] if key in found else self._known[key] for key in keys]
        for key, value in found.items():
            if len(self._known) >= self.kept:
                self._known.pop(next(iter(self._known)))
            self._known[key] = value
        return out

    def clear(self) -> None:
        """Forget every replay kept."""
        self._known.clear()


class Progress:
    """How far each rollout's reference moved along the path [m of arc]: ``s_dot |r'(s)|``
    summed over the arm ticks, the Euler step the loop takes; and where each was at its
    last arm tick: ``s`` (N,) and the base ``b`` (N, 2) [m]."""

    def __init__(self, n: int) -> None:
        self.arc = np.zeros(n)
        self.s = np.full(n, np.nan)
        self.b = np.full((n, 2), np.nan)
        self.simulated = np.zeros(n)  # [s] each ran (set by whoever runs the loop)

    def tick(self, tick: Tick) -> None:
        speed = np.linalg.norm(tick.cases.path.derivative(tick.s), axis=-1)
        self.arc[tick.idx] += tick.arm.s_dot * speed / tick.cases.arm_hz
        self.s[tick.idx], self.b[tick.idx] = tick.arm.s_next, tick.b

    def finish(self, finish: Finish) -> None:
        pass


def rollout(
    cases: CaseStack,
    loop: Loop,
    s0: np.ndarray,
    b0: np.ndarray,
    horizon: float,
    observers: Sequence[Observer],
    gripper: np.ndarray | None = None,
    until: Callable[[Tick], np.ndarray] | None = None,
    hz: float | None = None,
) -> LoopEnd:
    """N rollouts of ``loop`` (at ``hz`` if given: :meth:`Loop.stack`) from (s0, b0,
    gripper), case k in ``cases``' (the problems as they are, stacked), for ``horizon``
    seconds, reported to ``observers``; ``until`` as the engine's
    (:func:`~mmopt.sim.engine.run`). A differential base starts at the problem's heading,
    as :func:`start_problem`'s replays do."""
    heading = cases.first.heading_start
    start = Start(s0, b0, gripper, None if heading == 0.0 else np.full(len(s0), heading))
    return run(loop.stack(cases, hz), start, observers=observers, t_max=horizon, until=until)
