"""The closed loop, once (Section 5): N cases of one family on the multi-rate grid.

Time advances on a grid of step ``h = 1 / lcm(arm_hz, base_hz, odometry_hz)`` so that
every loop's ticks fall on grid points (the paper's 65, 2 and 5 Hz give h = 1/130 s). At a
grid point the loops run in the order: odometry sample, base command, arm tick; then each
base moves for h under the command in force (:class:`mmopt.sim.platform.BaseStep`: its lag
and acceleration limit; a differential base by :class:`~mmopt.sim.platform.UnicycleStep`,
its arm carried round as it turns: the arm's commands and readings turned into the base's
frame and back). The N cases of one family (:mod:`mmopt.sim.cases`) advance
together as (N, ...) arrays, with no loop over cases inside a step: the controller's batch
forms (:meth:`mmopt.control.base.Controller.base_batch`, ``arm_batch``), the arms' (the
Puma 560's vectorised IK and servo, or ideal positioners, :mod:`mmopt.sim.arm`), each
case's odometry noise from its own seeded generator. A case leaves the arrays at the arm
tick after its reference reaches the path's end.

``mmopt run`` is this loop at N = 1 (:func:`mmopt.sim.loop.simulate`), the sweeps at N
(:func:`mmopt.sim.batch.simulate_batch`), the verifier's rollouts at N
(:mod:`mmopt.verify.rollouts`), at the problem's own rates or at ideal rates (the problem
as :meth:`~mmopt.problem.Problem.with_ideal_rates` states it: another schedule, the same
loop). What the loop shows goes to observers, at every arm tick (:class:`Tick`) and when
cases finish (:class:`Finish`): the metrics and the trace (:mod:`mmopt.sim.observers`), the
verifier's progress.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from mmopt.control.base import ArmCommand, BaseCommand, Controller
from mmopt.control.reactive import ReactiveController, lift
from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray, spherical_distance
from mmopt.problem import Problem
from mmopt.robot.arm import PumaArm
from mmopt.robot.urdf import UrdfArm
from mmopt.sim.arm import Arm, IdealArm
from mmopt.sim.cases import CaseStack
from mmopt.sim.platform import BaseStep, UnicycleStep

#: The finest time grid the loop accepts [Hz].
MAX_GRID_HZ = 100_000
#: Odometry ticks of noise drawn at a time per case (each case keeps its own generator,
#: seeded with its problem's seed; a block of draws is the same numbers as one at a time).
NOISE_BLOCK = 256


@dataclass(frozen=True)
class Schedule:
    """The multi-rate grid: its rate [Hz] and each loop's period in grid steps."""

    hz: int
    arm_every: int
    base_every: int
    odometry_every: int

    @classmethod
    def of(cls, problem: Problem) -> Schedule:
        """The grid of ``problem``'s ``[rates]``.

        Raises:
            ConfigError: if a rate is not a whole number of hertz or the grid would be
                finer than :data:`MAX_GRID_HZ`.
        """
        rates = problem.rates
        values = {
            "arm_hz": rates.arm_hz,
            "base_hz": rates.base_hz,
            "odometry_hz": rates.odometry_hz,
        }
        for name, v in values.items():
            if v != round(v):
                raise ConfigError(f"rates.{name}", v, "a whole number of hertz")
        ints = [round(v) for v in values.values()]
        hz = math.lcm(*ints)
        if hz > MAX_GRID_HZ:
            raise ConfigError(
                "rates", values, f"rates whose least common multiple is <= {MAX_GRID_HZ} Hz"
            )
        return cls(hz, hz // ints[0], hz // ints[1], hz // ints[2])

    @property
    def h(self) -> float:
        """The grid step [s]."""
        return 1.0 / self.hz

    @property
    def dt_arm(self) -> float:
        """The arm tick [s]."""
        return self.arm_every / self.hz

    @property
    def period(self) -> float:
        """How often the three loops' ticks fall together again [s] (1 s for the paper's)."""
        return math.lcm(self.arm_every, self.base_every, self.odometry_every) / self.hz

    def arm_ticks(self, t_max: float) -> int:
        """How many arm ticks a run of ``t_max`` [s] has at most."""
        return math.ceil(t_max * self.hz) // self.arm_every + 1


class Start(NamedTuple):
    """Where N cases start.

    Attributes:
        s: Path parameters (N,).
        b: Bases (N, 2) [m].
        r_g: Grippers (N, 3) [m], or None: each on its desired point r_dg(s).
        theta: Differential bases' headings (N,) [rad], or None: 0.
    """

    s: FloatArray
    b: FloatArray
    r_g: FloatArray | None = None
    theta: FloatArray | None = None

    @classmethod
    def of(cls, problems: Sequence[Problem]) -> Start:
        """The problems' own starts (``s_start``, ``base_start``, ``gripper_start``)."""
        s = np.array([p.s_start for p in problems], dtype=np.float64)
        r_g = None
        if any(p.gripper_start is not None for p in problems):
            on_path = problems[0].path.position(s)
            r_g = np.array(
                [
                    on_path[i] if p.gripper_start is None else p.gripper_start
                    for i, p in enumerate(problems)
                ],
                dtype=np.float64,
            )
        b = np.array([p.base_start for p in problems], dtype=np.float64)
        theta = None
        if any(p.heading_start != 0.0 for p in problems):
            theta = np.array([p.heading_start for p in problems], dtype=np.float64)
        return cls(s, b, r_g, theta)


class Tick(NamedTuple):
    """One arm tick of the active cases (M of the N), as the observers see it.

    Attributes:
        t: The time [s].
        idx: The active cases' indices among the N (M,).
        cases: Their stacked parameters.
        s: The path parameters at the tick (M,).
        arm: The arm tick's outcome (eq. 10-13): s_dot, s_next, C, the gripper command.
        base: The base command in force (eq. 2-6).
        r_dg, r_gb: Desired gripper (M, 3), gripper from the base measured (M, 3) [m].
        b, b_hat, bv: Bases, as odometry reports them, base velocities (M, 2) [m, m/s].
        err: Tracking errors |r_dg - r_g| (M,) [m].
        diagnostics: The arm's and the controller's per-tick columns, each (M,)
            (:class:`Diagnostics`: gathered when first read, within the tick).
        theta: The bases' headings (M,) [rad] (a holonomic base keeps 0).
    """

    t: float
    idx: np.ndarray
    cases: CaseStack
    s: FloatArray
    arm: ArmCommand
    base: BaseCommand
    r_dg: FloatArray
    r_gb: FloatArray
    b: FloatArray
    b_hat: FloatArray
    bv: FloatArray
    err: FloatArray
    diagnostics: Mapping[str, FloatArray]
    theta: FloatArray | None = None


def turned(r: FloatArray, theta: FloatArray) -> FloatArray:
    """Vectors ``r`` (N, 3) turned by ``theta`` (N,) [rad] about the vertical."""
    c, s = np.cos(theta), np.sin(theta)
    out = np.array(r, dtype=np.float64)
    out[:, 0] = c * r[:, 0] - s * r[:, 1]
    out[:, 1] = s * r[:, 0] + c * r[:, 1]
    return out


class Diagnostics(Mapping[str, FloatArray]):
    """An arm tick's per-tick columns (M,), the arm's then the controller's, gathered from
    them when first read: observers read them during the tick (before the arm moves on);
    a search's rollouts that only fold margins never ask, and never pay for them."""

    def __init__(self, arm: Arm, controller: Controller) -> None:
        self._of = (arm, controller)
        self._columns: dict[str, FloatArray] | None = None

    def _read(self) -> dict[str, FloatArray]:
        if self._columns is None:
            arm, controller = self._of
            self._columns = arm.diagnostics() | controller.diagnostics_batch()
        return self._columns

    def __getitem__(self, key: str) -> FloatArray:
        return self._read()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._read())

    def __len__(self) -> int:
        return len(self._read())


class Finish(NamedTuple):
    """Cases leaving the loop, told to the observers before they leave.

    Attributes:
        done: Which of the active cases finish (mask (M,)).
        idx: Their indices among the N (D,).
        cases: The active cases' stacked parameters (all M).
        completed: Whether each reached the path's end (D,).
        t_final: When it did, or the time limit (D,) [s].
    """

    done: np.ndarray
    idx: np.ndarray
    cases: CaseStack
    completed: np.ndarray
    t_final: FloatArray


class Observer(Protocol):
    """What the loop reports to: every arm tick, and every case's end."""

    def tick(self, tick: Tick) -> None: ...

    def finish(self, finish: Finish) -> None:
        """The cases ``finish.done`` end; after this call they leave the active arrays."""
        ...


class LoopEnd(NamedTuple):
    """How each of the N cases ended.

    Attributes:
        completed: The reference reached the path's end (N,).
        t_final: When it did, or the time limit [s] (N,).
        reachable: The arm could take the gripper's start (N,); a case it could not never ran.
        r_gb0: The grippers' starts from the bases (N, 3) [m] (the unreachable ones' too).
    """

    completed: np.ndarray
    t_final: FloatArray
    reachable: np.ndarray
    r_gb0: FloatArray


def make_arm(problem: Problem) -> Arm:
    """The arm a problem asks for (``[robot] arm``): the Puma 560 or an ideal positioner."""
    if problem.robot.arm == "ideal":
        return IdealArm()
    if problem.robot.arm == "urdf":
        return UrdfArm(problem.robot.urdf_arm())
    return PumaArm(problem.robot.puma(), servo=problem.robot.servo)  # type: ignore[arg-type]


@dataclass(slots=True)
class _Running:
    """The loop's state of the cases still running (each array's first axis a case), kept
    together so that the cases that end leave every array at once (:meth:`keep`).

    Attributes:
        idx: Each case's index among all the loop's cases.
        cases: Their problems, stacked.
        s, b, bv, theta: The path parameter, the base's position (N, 2) [m] and velocity
            (N, 2) [m/s] and heading (N,) [rad].
        b_hat: The odometry's base position (N, 2) [m].
        completed, t_final: Whether each reached the path's end, and when [s].
        noise, rngs: The odometry noise drawn ahead (N, NOISE_BLOCK, 2) [m], each case's
            generator (empty without noise).
        cmd: The base command in force.
        step: The base's step (:class:`~mmopt.sim.platform.BaseStep`) of these cases.
    """

    idx: np.ndarray
    cases: CaseStack
    s: FloatArray
    b: FloatArray
    bv: FloatArray
    theta: FloatArray
    b_hat: FloatArray
    completed: np.ndarray
    t_final: FloatArray
    noise: FloatArray
    rngs: list[np.random.Generator]
    cmd: BaseCommand | None
    step: BaseStep

    @classmethod
    def of(
        cls,
        cases: CaseStack,
        s: FloatArray,
        b: FloatArray,
        theta: FloatArray,
        t_max: float,
        h: float,
    ) -> _Running:
        """Every case at its start, at rest, not ended (``t_final`` = ``t_max``)."""
        n = len(cases)
        noisy = bool(np.any(cases.noise > 0.0))
        return cls(
            idx=np.arange(n),
            cases=cases,
            s=s,
            b=b,
            bv=np.zeros((n, 2)),
            theta=theta,
            b_hat=b.copy(),
            completed=np.zeros(n, dtype=bool),
            t_final=np.full(n, t_max),
            noise=np.zeros((n, NOISE_BLOCK if noisy else 0, 2)),  # (drawn only if noisy)
            rngs=[np.random.default_rng(seed) for seed in cases.seeds] if noisy else [],
            cmd=None,
            step=BaseStep.of(h, cases.lag, cases.accel_max),
        )

    def keep(self, keep: np.ndarray, h: float) -> None:
        """Keep the cases ``keep`` (a mask) only."""
        self.idx, self.cases, self.s = self.idx[keep], self.cases.take(keep), self.s[keep]
        self.b, self.bv, self.theta, self.b_hat = (
            self.b[keep],
            self.bv[keep],
            self.theta[keep],
            self.b_hat[keep],
        )
        self.completed, self.t_final, self.noise = (
            self.completed[keep],
            self.t_final[keep],
            self.noise[keep],
        )
        self.step = BaseStep.of(h, self.cases.lag, self.cases.accel_max)
        if self.rngs:
            self.rngs = [r for r, k in zip(self.rngs, keep, strict=True) if k]
        if self.cmd is not None:
            self.cmd = BaseCommand(*(np.asarray(v)[keep] for v in self.cmd))

    def odometry(self, n: int, every: int) -> None:
        """The odometry's sample at tick ``n`` (one each ``every`` ticks): the base's
        position, plus each case's noise where it has some (drawn NOISE_BLOCK at a time)."""
        self.b_hat = self.b.copy()
        if not self.rngs:
            return
        k = (n // every) % NOISE_BLOCK
        if k == 0:
            self.noise = np.stack(
                [
                    r.normal(0.0, sigma, (NOISE_BLOCK, 2))
                    for r, sigma in zip(self.rngs, self.cases.noise, strict=True)
                ]
            )
        self.b_hat = self.b + self.noise[:, k]


class _Loop:
    """What drives the running cases (:class:`_Running`) through their arm ticks and
    ends: the arm, the controller, the observers, ``until``, a differential base's step
    (None: holonomic), and how every case ended (``done_all``, ``t_all``, all the cases')."""

    def __init__(
        self,
        running: _Running,
        arm: Arm,
        controller: Controller,
        observers: Sequence[Observer],
        until: Callable[[Tick], np.ndarray] | None,
        unicycle: UnicycleStep | None,
        schedule: Schedule,
    ) -> None:
        self.r, self.arm, self.controller = running, arm, controller
        self.observers, self.until, self.unicycle = observers, until, unicycle
        self.schedule, self.h, self.dt_arm = schedule, schedule.h, schedule.dt_arm
        self.path = running.cases.path
        self.done_all, self.t_all = running.completed.copy(), running.t_final.copy()

    def measured(self) -> FloatArray:
        """The grippers as the arm measures them, in the world's frame (N, 3) [m]."""
        r_gb = self.arm.measure()
        return r_gb if self.unicycle is None else turned(r_gb, self.r.theta)

    def keep_only(self, keep: np.ndarray) -> None:
        """Keep the cases ``keep`` only, in the state, the arm and the controller."""
        self.r.keep(keep, self.h)
        self.arm.take(keep)
        self.controller.take(keep)

    def finish(self, done: np.ndarray) -> None:
        """End the cases ``done``: recorded, the observers told, dropped."""
        r = self.r
        end = Finish(done, r.idx[done], r.cases, r.completed[done], r.t_final[done])
        self.done_all[end.idx], self.t_all[end.idx] = end.completed, end.t_final
        for o in self.observers:
            o.finish(end)
        self.keep_only(~done)

    def arm_tick(self, t: float, cmd: BaseCommand) -> None:
        """The arm's tick at ``t`` [s]: its command, the observers told, the cases that
        reached the path's end (or that ``until`` stops) finished after it."""
        r, arm, controller, dt_arm = self.r, self.arm, self.controller, self.dt_arm
        r_gb = self.measured()
        out = controller.arm_batch(r.cases, r.s, r.b_hat, r_gb, cmd.v_b, dt_arm)
        r_dg = self.path.position(r.s)
        err = spherical_distance(r_dg - lift(r.b) - r_gb)
        if self.observers or self.until is not None:
            diagnostics = Diagnostics(arm, controller)
            tick = Tick(
                t, r.idx, r.cases, r.s, out, cmd, r_dg, r_gb, r.b, r.b_hat, r.bv, err,
                diagnostics, r.theta,
            )  # fmt: skip
            for o in self.observers:
                o.tick(tick)
        was_done = r.completed  # a case that has ended runs this last tick, then leaves
        ending = bool(was_done.any())
        r.s = np.where(was_done, r.s, out.s_next) if ending else out.s_next
        target = out.r_gb_target
        arm.command(target if self.unicycle is None else turned(target, -r.theta), dt_arm)
        reached = r.s >= self.path.s_end
        if reached.any():
            newly = reached & ~was_done
            r.completed = was_done | newly
            r.t_final = np.where(newly, t + dt_arm, r.t_final)
        if self.until is not None and (stop := self.until(tick) & ~was_done).any():
            r.t_final = np.where(stop & ~r.completed, t + dt_arm, r.t_final)
            was_done, ending = was_done | stop, True
        if ending:
            self.finish(was_done)

    def go(self, t_max: float, progress: str | None) -> None:
        """Tick until every case has ended or ``t_max`` [s] has passed (those still running
        then end there, not completed); ``progress``: a bar's label (:func:`_bar`)."""
        r, sch, unicycle, controller = self.r, self.schedule, self.unicycle, self.controller
        hz = sch.hz
        bar = _bar(t_max, progress)
        for n in range(math.ceil(t_max * hz) + 1):
            if not len(r.idx):
                break
            if n % sch.odometry_every == 0:
                r.odometry(n, sch.odometry_every)
            if unicycle is not None and (n % sch.base_every == 0 or n % sch.arm_every == 0):
                controller.headings(r.theta)
            if n % sch.base_every == 0:
                r.cmd = controller.base_batch(r.cases, r.s, r.b_hat, self.measured())
            cmd = r.cmd
            assert cmd is not None
            if n % sch.arm_every == 0:
                self.arm_tick(n * sch.h, cmd)
                if not len(r.idx):
                    break
                cmd = r.cmd  # (the cases that ended gone from it)
                assert cmd is not None
            if unicycle is None:
                r.b, r.bv = r.step(r.b, r.bv, cmd.v_b[:, :2])
            else:
                r.b, r.theta, r.bv = unicycle(r.b, r.theta, cmd.v_b[:, :2])
            if bar is not None and n % hz == 0:
                bar.update(1)
        if bar is not None:  # every case ended before t_max: the bar ends where they did
            bar.total = bar.n
            bar.refresh()
            bar.close()
        if len(r.idx):
            self.finish(np.ones(len(r.idx), dtype=bool))


def run(
    cases: CaseStack,
    start: Start,
    *,
    controller: Controller | None = None,
    arm: Arm | None = None,
    observers: Sequence[Observer] = (),
    t_max: float | None = None,
    progress: str | None = None,
    until: Callable[[Tick], np.ndarray] | None = None,
) -> LoopEnd:
    """Run the closed loop of ``cases`` from ``start`` until each case's reference reaches
    the path's end or ``t_max`` passes (module docstring).

    Args:
        cases: The cases (:meth:`CaseStack.of`).
        start: Their starts.
        controller: Defaults to the paper's (:class:`~mmopt.control.ReactiveController`).
        arm: Defaults to the family's (:func:`make_arm`).
        observers: Told every arm tick and every case's end.
        t_max: The time limit [s]; defaults to the family's ``sim.t_max``.
        progress: A progress bar (tqdm) of simulated time with this label, after 2 s.
        until: Asked every arm tick (after the observers) which active cases need not run
            on (M,): those end after that tick, not completed, ``t_final`` the tick's end
            (a search that only asks whether a rollout stays below a threshold it has
            passed for good).

    Returns:
        How each case ended (:class:`LoopEnd`); a case whose gripper start the arm cannot
        take is never run (``reachable`` False).

    Raises:
        ConfigError: if the family's rates make no grid (:meth:`Schedule.of`).
    """
    p0 = cases.first
    schedule = Schedule.of(p0)
    t_max = p0.sim.t_max if t_max is None else t_max
    controller = ReactiveController(p0) if controller is None else controller
    arm = make_arm(p0) if arm is None else arm
    h = schedule.h
    path = cases.path
    n_all = len(cases)

    s = np.array(start.s, dtype=np.float64)
    b = np.array(start.b, dtype=np.float64)
    theta = np.zeros(n_all) if start.theta is None else np.array(start.theta, dtype=np.float64)
    r_g = path.position(s) if start.r_g is None else np.asarray(start.r_g, dtype=np.float64)
    r_gb0 = r_g - lift(b)
    # a differential base carries its arm round as it turns: the arm's commands and
    # measurements in the base's frame, the loop's in the world's
    unicycle = None
    if p0.robot.base == "differential":
        robot = p0.robot
        unicycle = UnicycleStep.of(h, robot.lead_xy(), robot.base_speed_max, robot.turn_rate_max)
    reachable = np.asarray(
        arm.reset(r_gb0 if unicycle is None else turned(r_gb0, -theta)), dtype=bool
    )
    run_ = _Running.of(cases, s, b, theta, t_max, h)
    loop = _Loop(run_, arm, controller, observers, until, unicycle, schedule)
    if not reachable.all():
        loop.keep_only(reachable)
    loop.go(t_max, progress)
    return LoopEnd(loop.done_all, loop.t_all, reachable, r_gb0)


def _bar(t_max: float, label: str | None) -> Any:
    """A progress bar (tqdm) of ``t_max`` simulated seconds labelled ``label``, shown
    after 2 s; None without a label."""
    if label is None:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=round(t_max), unit="s simulated", desc=label, delay=2.0)
