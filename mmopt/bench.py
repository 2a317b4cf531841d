"""``mmopt bench``: speed benchmarks, each a ratio measured side by side in one run.

Every benchmark is a function registered with :func:`benchmark`; it returns one or more
:class:`Entry` rows. ``run_benchmarks`` runs them all and writes ``bench.json`` and
``bench.md`` (the machine, the package versions, the table). Timings are the best of a few
repeats (the least disturbed), measured with :func:`time.perf_counter`.
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from mmopt import laws, timeopt
from mmopt.control.mpc import MPCController
from mmopt.control.qp import CHECK_TOL, QPController, max_violation, solve_qp
from mmopt.control.qp.build import FreeIndex, build_qp, held_variables, kept_rows
from mmopt.control.qp.compiled import CompiledBuild
from mmopt.control.qp.compiled_tick import CompiledOSQPTick
from mmopt.control.qp.daqp_solver import DAQPSolver
from mmopt.control.qp.osqp_solver import (
    EPS,
    OSQPSolver,
    WarmStructure,
    structure_key,
)
from mmopt.control.timing import TickTimer
from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray
from mmopt.htmlpage import write_page
from mmopt.io import write_text
from mmopt.params import Bands, Gains
from mmopt.problem import Problem, load_problem
from mmopt.render import render
from mmopt.robot import Puma560
from mmopt.robot.arm import Q_NOMINAL
from mmopt.robot.model import BASE_SPEED, BASE_YAW_RATE, FLANGE, WholeBody
from mmopt.robot.urdf import UrdfArmModel
from mmopt.sim.batch import simulate_batch
from mmopt.sim.loop import simulate
from mmopt.sim.metrics import compute_metrics
from mmopt.sweep.run import run_sweep
from mmopt.sweep.spec import Axis, Sweep
from mmopt.verify import bounds, qp_loop
from mmopt.verify.bounds import PROPERTIES, search_bound, search_bounds
from mmopt.verify.rollouts import IDEAL_RATES, LOOPS
from mmopt.verify.search import _sample, minimise_together
from mmopt.verify.states import states

#: The problem files shipped with mmopt.
PROBLEMS = Path(__file__).resolve().parent.parent / "problems"


@dataclass(frozen=True)
class Entry:
    """One benchmark result.

    Attributes:
        name: What was measured.
        value: The measurement, in ``unit``.
        unit: Its unit.
        baseline: What it was compared with in the same run, if anything.
        baseline_value: The baseline's measurement, in ``unit``.
        ratio: ``baseline_value / value`` (above 1: mmopt's way is faster, or smaller).
        aim: The target an issue sets for the ratio, in words, if any.
        at_least: The ratio that target asks for, at least.
    """

    name: str
    value: float
    unit: str
    baseline: str | None = None
    baseline_value: float | None = None
    ratio: float | None = None
    aim: str | None = None
    at_least: float | None = None

    @classmethod
    def compared(
        cls,
        name: str,
        value: float,
        unit: str,
        baseline: str,
        baseline_value: float,
        at_least: float | None = None,
        why: str = "",
    ) -> Entry:
        """An entry measured against ``baseline`` in the same run; ``at_least``: the ratio
        aimed at (``why``: the aim in the issue's words)."""
        aim = None
        if at_least is not None:
            aim = f"at least {at_least:g}x" + (f" ({why})" if why else "")
        ratio = baseline_value / value
        return cls(name, value, unit, baseline, baseline_value, ratio, aim, at_least)

    @property
    def met(self) -> bool | None:
        """Whether the ratio meets its aim (None without one)."""
        if self.at_least is None or self.ratio is None:
            return None
        return self.ratio >= self.at_least


Benchmark = Callable[[bool], list[Entry]]
_REGISTRY: dict[str, Benchmark] = {}


def benchmark(name: str) -> Callable[[Benchmark], Benchmark]:
    """Register a benchmark function ``f(quick) -> list[Entry]`` under ``name``."""

    def register(fn: Benchmark) -> Benchmark:
        _REGISTRY[name] = fn
        return fn

    return register


def _each(fn: Callable[[Any], object], items: Any) -> list[object]:
    """``fn`` of each of ``items``, one call at a time (the loop a vectorised call saves)."""
    return [fn(x) for x in items]


def _solve_with(solver: str, build: Any) -> object:
    """``build`` solved by ``solver`` through qpsolvers."""
    return solve_qp(build, solver)


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """The least wall time [s] of ``repeats`` calls of ``fn``."""
    return best_times([fn], repeats)[0]


def best_times(fns: Sequence[Callable[[], object]], repeats: int) -> list[float]:
    """The least wall time [s] of each of ``fns`` over ``repeats`` rounds, each round
    calling every one in turn: a side-by-side ratio sees the same drift in the machine."""
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return best


@benchmark("laws")
def bench_laws(quick: bool) -> list[Entry]:
    """eq. (2) and eq. (10) over many points: one vectorised call against a loop of scalar calls."""
    n = 5_000 if quick else 100_000
    rng = np.random.default_rng(0)
    r = rng.uniform(-1.0, 1.0, (n, 3))
    bands, gains = Bands(), Gains()
    entries = []
    cases = {
        "arm_coordination (eq. 2)": lambda x: laws.arm_coordination(x, bands, gains.v_max),
        "coordination_factor (eq. 12)": lambda x: laws.coordination_factor(x, bands),
    }
    for label, law in cases.items():
        vector = best_time(functools.partial(law, r), 5) / n
        loop = best_time(functools.partial(_each, law, r), 1 if not quick else 2) / n
        entries.append(
            Entry.compared(
                f"{label}, vectorised over {n:,} points, per point",
                vector * 1e9,
                "ns",
                "Python loop of scalar calls",
                loop * 1e9,
            )
        )
    return entries


@benchmark("simulator")
def bench_simulator(quick: bool) -> list[Entry]:
    """The closed loop at N = 1 on the paper's problem (``mmopt run``): wall time per
    simulated second, against real time."""

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    entries = []
    for label, p in (
        ("paper rates 65/2/5 Hz", problem),
        ("ideal rates 1 kHz", problem.with_ideal_rates()),
    ):
        t_sim = 10.0 if quick else (60.0 if p is problem else 20.0)
        p = p.with_fields({"sim.t_max": t_sim})
        wall = best_time(functools.partial(simulate, p), 1 if quick else 3)
        entries.append(
            Entry.compared(
                f"simulator, paper_experiment at {label}, wall time per simulated second",
                wall / t_sim,
                "s/s",
                "real time",
                1.0,
            )
        )
    return entries


@benchmark("robot")
def bench_robot(quick: bool) -> list[Entry]:
    """FK, FK + Jacobian and IK per call, each against pinocchio's own FK call."""
    import pinocchio as pin

    puma, body = Puma560(), WholeBody()
    n = 200 if quick else 2000
    rng = np.random.default_rng(0)
    qs = rng.uniform(puma.q_min, puma.q_max, (n, 6))
    pin_qs = [body.configuration(np.zeros(3), q) for q in qs]
    poses = puma.fk(qs)

    def per_call(fn) -> float:
        return best_time(fn, 3) / n * 1e6

    baseline = per_call(lambda: [pin.forwardKinematics(body.model, body.data, q) for q in pin_qs])
    label = "pinocchio forwardKinematics, per call"
    rows = [
        ("Puma560.fk (numpy DH), per call", lambda: [puma.fk(q) for q in qs]),
        (
            "WholeBody.fk + jacobian (pinocchio frame), per call",
            lambda: [(body.fk(q), body.jacobian(q)) for q in pin_qs],
        ),
        ("Puma560.ik, all branches within limits, per call", lambda: [puma.ik(T) for T in poses]),
        (
            f"Puma560.fk vectorised over {n:,} configurations, per configuration",
            lambda: puma.fk(qs),
        ),
    ]
    return [Entry.compared(name, per_call(fn), "us", label, baseline) for name, fn in rows]


#: The URDF arms of :func:`bench_urdf`: (example-robot-data loader, gripper frame).
URDF_ARMS = (("ur5", "tool0"), ("panda", "panda_hand"), ("tiago", "arm_tool_link"))


@benchmark("urdf")
def bench_urdf(quick: bool) -> list[Entry]:
    """A URDF arm's gripper and Jacobian for a batch of cases (a rollout round's), by the
    compiled chain mapped over them (:meth:`UrdfArmModel.kinematics`), against pinocchio
    case by case (``computeFrameJacobian``, the gripper frame placed on the way); and one
    damped least-squares IK step of the batch. Each arm where example-robot-data is here."""
    import importlib.util

    import pinocchio as pin

    if importlib.util.find_spec("example_robot_data") is None:
        return []
    n = 100
    out = []
    for name, frame in URDF_ARMS:
        arm = UrdfArmModel.load(name, gripper_frame=frame)
        q = np.random.default_rng(0).uniform(arm.q_min, arm.q_max, (n, arm.dof))
        data, world = arm.model.createData(), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

        def by_pinocchio(arm=arm, q=q, data=data, world=world) -> None:
            for qk in q:
                pin.computeFrameJacobian(arm.model, data, qk, arm.frame, world)
                _ = data.oMf[arm.frame].translation

        target = arm.fk(q[::-1])
        arm.kinematics(q), arm.ik_step(q, target)  # (compiled before it is timed)
        repeats = 20 if quick else 200
        ours, step, theirs = best_times(
            [
                functools.partial(arm.kinematics, q),
                functools.partial(arm.ik_step, q, target),
                by_pinocchio,
            ],
            repeats,
        )
        label = f"pinocchio computeFrameJacobian, {n} cases one by one"
        out.append(
            Entry.compared(
                f"{name}: gripper + Jacobian, {n} cases at once",
                ours * 1e3,
                "ms",
                label,
                theirs * 1e3,
            )
        )
        out.append(
            Entry.compared(
                f"{name}: one IK step, {n} cases at once", step * 1e3, "ms", label, theirs * 1e3
            )
        )
    return out


def _qp_problem(quick: bool, solver: str) -> Problem:
    """The paper's problem over its first 5 s (quick) or 30 s, with ``[qp] solver``: the
    QP benchmarks' run."""
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    return problem.with_fields({"sim.t_max": 5.0 if quick else 30.0, "qp.solver": solver})


def _qp_ticks(
    quick: bool,
    solver: str = "osqp",
    record: list | None = None,
    pink: _PinkTick | None = None,
    problem: Problem | None = None,
) -> tuple[Problem, QPController, dict[str, float]]:
    """The paper's problem (or ``problem``) run by the QP controller on ``solver``, each
    tick timed from entry to return of base_command/arm_command, and by part: the joints
    and Jacobian (kinematics), the QP's build, the solve; or, for the ticks the compiled
    tick answered, its one evaluation (each per tick, [us]). ``record``, if a list,
    collects every tick's QP (the controller then builds each, not compiling the tick).
    ``pink``, if given (a :class:`_PinkTick`), runs at every arm tick of the loop too,
    before the controller's tick at even ticks and after it at odd ones, and is timed as
    ``"pink"``: the two ticks side by side in the same closed loop."""
    problem = _qp_problem(quick, solver) if problem is None else problem
    ctrl = QPController(problem, record=record)
    spent = {"tick": 0.0, "kinematics": 0.0, "build": 0.0, "solve": 0.0, "pink": 0.0}

    def timed(part: str, fn: Callable) -> Callable:
        def wrapper(*args: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                spent[part] += time.perf_counter() - t0

        return wrapper

    ctrl._state = timed("kinematics", ctrl._state)  # type: ignore[method-assign]
    ctrl.build = timed("build", ctrl.build)  # type: ignore[method-assign]
    if ctrl._warm is not None:
        ctrl._warm.solve = timed("solve", ctrl._warm.solve)  # type: ignore[method-assign]
    ctrl.base_command = timed("tick", ctrl.base_command)  # type: ignore[method-assign]
    ctrl.arm_command = timed("tick", ctrl.arm_command)  # type: ignore[method-assign]
    pink_ticks = 0
    if pink is not None:
        ours, theirs = ctrl.arm_command, timed("pink", pink)

        def both(s: float, *args: Any) -> Any:
            nonlocal pink_ticks
            pink_ticks += 1
            offset = pink.offset(s)  # (the target's arithmetic untimed, as in _pink_tick)
            if pink_ticks % 2:
                command = ours(s, *args)
                theirs(offset)
                return command
            theirs(offset)
            return ours(s, *args)

        ctrl.arm_command = both  # type: ignore[assignment]
    simulate(problem, controller=ctrl)
    per_tick = {k: v / ctrl.solves * 1e6 for k, v in spent.items() if k != "pink"}
    if ctrl.compiled_ticks:
        per_tick = {"tick": per_tick["tick"]}
        per_tick["compiled evaluation (kinematics, QP, solve)"] = (
            ctrl.solve_time / ctrl.solves * 1e6
        )
        per_tick["ticks the compiled tick answered [%]"] = 100.0 * ctrl.compiled_ticks / ctrl.solves
    if pink_ticks:
        per_tick["pink"] = spent["pink"] / pink_ticks * 1e6
    return problem, ctrl, per_tick


def _whole_body(problem: Problem) -> tuple[Any, str, FloatArray]:
    """The pinocchio model of ``problem``'s robot that pink is given: the Puma's 9-DOF
    WholeBody model (a planar base, x, y and yaw, under the arm), or a URDF arm's chain
    mounted on the same planar base; the frame that follows the path; the start's joints."""
    import pinocchio as pin

    base = np.array([problem.base_start[0], problem.base_start[1], 0.0])
    speeds = [BASE_SPEED, BASE_SPEED, BASE_YAW_RATE]
    if problem.robot.arm != "urdf":
        body = WholeBody(problem.robot.puma())
        body.model.velocityLimit[:] = np.r_[speeds, body.puma.qd_max]
        return body.model, FLANGE, body.configuration(base, Q_NOMINAL)
    arm = problem.robot.urdf_arm()
    planar = pin.Model()
    joint = 0
    for name, kind in (("base_x", pin.JointModelPX), ("base_y", pin.JointModelPY)):
        joint = planar.addJoint(joint, kind(), pin.SE3.Identity(), name)
    joint = planar.addJoint(joint, pin.JointModelRZ(), pin.SE3.Identity(), "base_yaw")
    planar.addFrame(pin.Frame("mount", joint, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    placement = pin.SE3(arm.mount_rotation, arm.mount_translation)
    model = pin.appendModel(planar, arm.model, planar.getFrameId("mount"), placement)
    model.velocityLimit[:] = np.r_[speeds, arm.qd_max]
    model.lowerPositionLimit[:3], model.upperPositionLimit[:3] = -1e3, 1e3
    frame = arm.model.frames[arm.frame].name
    return model, frame, np.r_[base, arm.q_nominal]


class _PinkTick:
    """pink's ``solve_ik`` plus integration on the robot's whole-body model
    (:func:`_whole_body`: the paper's 9-DOF WholeBody model, or a URDF arm on a planar
    base), one tick per call at the arm's rate: a position task on the gripper frame at the
    problem's path's offset at ``s`` from its start (as mmopt's gripper tracks it), a
    posture task, configuration and velocity limits (:meth:`available`: whether pink and
    the solver are installed). On a differential base pink is given the planar base: it has
    no nonholonomic constraint (a QP no larger than it would be with one)."""

    def __init__(self, problem: Problem, solver: str) -> None:
        import pink
        import pinocchio as pin
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        model, frame, q0 = _whole_body(problem)
        self.config = pink.Configuration(model, model.createData(), q0)
        self.frame_name = frame
        self.frame = FrameTask(frame, position_cost=1.0, orientation_cost=0.0)
        posture = PostureTask(cost=1e-3)
        posture.set_target(q0)
        self.tasks = [self.frame, posture]
        self.limits = [ConfigurationLimit(model), VelocityLimit(model)]
        self.dt = 1.0 / problem.rates.arm_hz
        self.start = self.config.get_transform_frame_to_world(frame)
        self.path, self.solver = problem.path, solver
        self.origin = problem.path.position(0.0)
        self._pink, self._pin = pink, pin

    @staticmethod
    def available(solver: str) -> bool:
        """Whether pink and the QP solver ``solver`` are installed."""
        try:
            import pink  # noqa: F401
            import qpsolvers
        except ImportError:
            return False
        return solver in qpsolvers.available_solvers

    def offset(self, s: float) -> FloatArray:
        """The target's offset from the flange's start at path parameter ``s`` [m]."""
        return self.path.position(s) - self.origin

    def __call__(self, offset: FloatArray) -> None:
        target = self._pin.SE3(self.start.rotation, self.start.translation + offset)
        self.frame.set_target(target)
        v = self._pink.solve_ik(
            self.config, self.tasks, self.dt, solver=self.solver, limits=self.limits
        )
        self.config.integrate_inplace(v, self.dt)


def _replayed_ticks(quick: bool, solver: str) -> float:
    """The QP controller's ticks back to back, as pink's are run: a run of the paper's
    problem records each tick's arguments, then a fresh controller is called with them in
    turn, nothing between the ticks (its joints and warm starts follow the same sequence)
    [us per tick]."""
    problem = _qp_problem(quick, solver)
    ctrl = QPController(problem)
    calls: list[tuple[int, tuple]] = []

    def recorded(kind: int, fn: Callable) -> Callable:
        def wrapper(*args: Any) -> Any:
            calls.append(
                (kind, tuple(np.copy(a) if isinstance(a, np.ndarray) else a for a in args))
            )
            return fn(*args)

        return wrapper

    ctrl.base_command = recorded(0, ctrl.base_command)  # type: ignore[method-assign]
    ctrl.arm_command = recorded(1, ctrl.arm_command)  # type: ignore[method-assign]
    simulate(problem, controller=ctrl)
    fresh = QPController(problem)
    ticks = (fresh.base_command, fresh.arm_command)
    t0 = time.perf_counter()
    for kind, args in calls:
        ticks[kind](*args)
    return (time.perf_counter() - t0) / len(calls) * 1e6


def _pink_tick(problem: Problem, ticks: int, solver: str) -> float | None:
    """pink's tick (:class:`_PinkTick`) back to back, ``ticks`` of them along the first
    0.3 of the path [us per tick]; None if pink or the solver is not installed."""
    if not _PinkTick.available(solver):
        return None
    tick = _PinkTick(problem, solver)
    offsets = [tick.offset(s) for s in np.linspace(0.0, 0.3, ticks).tolist()]
    t0 = time.perf_counter()
    for offset in offsets:
        tick(offset)
    return (time.perf_counter() - t0) / ticks * 1e6


def _bare_osqp(builds: list) -> Callable[[], None]:
    """A bare ``osqp`` update-and-solve loop over recorded QPs: their data in OSQP's form
    (over the free variables, as the controller poses them) computed beforehand, one
    solver per structure, as OSQP's own examples do."""

    settings = {"eps_abs": EPS, "eps_rel": EPS, "polishing": True, "warm_starting": True}
    settings |= {"max_iter": 200_000, "verbose": False}
    data, solvers = [], {}
    for b in builds:
        key = structure_key(b, kept_rows(b))
        if key not in solvers:
            solvers[key] = WarmStructure(b, FreeIndex(b, key[2]), settings)
        st = solvers[key]
        Px, q, Ax, low, up = st.data(b)
        data.append((st.solver, q, low, up, Px, Ax))
    return _update_and_solve(data)


def _update_and_solve(data: list[tuple]) -> Callable[[], None]:
    """The bare loop: each ``(osqp.OSQP, q, l, u, Px, Ax)`` updated and solved in turn."""

    def run() -> None:
        for solver, q, low, up, px, ax in data:
            solver.update(q=q, l=low, u=up, Px=px, Ax=ax)
            solver.solve(raise_error=False)

    return run


def _tick_osqp_data(quick: bool) -> list[tuple[Any, tuple[np.ndarray, ...]]]:
    """Each tick of the paper's problem run by the QP controller on OSQP (the tick compiled
    up to the solve): its structure's warm OSQP and the compiled function's output, OSQP's
    data in its own order (:class:`~mmopt.control.qp.compiled_tick.CompiledOSQPTick`)."""
    problem = _qp_problem(quick, "osqp")
    ctrl = QPController(problem)
    tick = ctrl._tick
    assert isinstance(tick, CompiledOSQPTick)  # the OSQP tick
    seen: list[tuple[tuple, tuple[np.ndarray, ...]]] = []
    evaluate = tick._evaluate

    def kept(key: tuple, inputs: Sequence[Any]) -> tuple[np.ndarray, ...]:
        parts = evaluate(key, inputs)
        seen.append((key, tuple(a.copy() for a in parts)))
        return parts

    tick._evaluate = kept  # type: ignore[method-assign]
    simulate(problem, controller=ctrl)
    return [(tick.warm[key], out) for key, out in seen]


def _osqp_steps(data: list[tuple[Any, tuple]]) -> None:
    """The OSQP tick's step on each tick's data in turn, each answer dropped as the
    controller drops it after its tick (a list of them all would time the allocator)."""
    for warm, out in data:
        warm.solve(out)


def _bare_tick_osqp(data: list[tuple[Any, tuple]], direct: bool) -> Callable[[], None]:
    """A bare ``osqp`` update-and-solve loop over the OSQP tick's data (split beforehand), on
    the same solvers: through ``osqp.OSQP``'s ``update`` and ``solve``
    (:func:`_update_and_solve`), or (``direct``) the calls of the object it wraps that the
    tick makes (:class:`WarmOSQP`)."""
    osqp_data = [(w, *parts[:5]) for w, parts in data]  # (warm, Px, q, Ax, l, u)
    if not direct:
        loop = [(w.solver, q, low, up, px, ax) for w, px, q, ax, low, up in osqp_data]
        return _update_and_solve(loop)
    calls = [(w.direct, px, q, ax, low, up) for w, px, q, ax, low, up in osqp_data]

    def run() -> None:
        for inner, px, q, ax, low, up in calls:
            inner.update_data_vec(q=q, l=low, u=up)
            inner.update_data_mat(P_x=px, P_i=None, A_x=ax, A_i=None)
            inner.solve()
            _ = inner.solution.x  # (the answer read, as the tick reads it)

    return run


#: Rounds of the QP ticks, ours and pink's in turn (the least of each is reported).
TICK_ROUNDS = 3


@benchmark("qp")
def bench_qp(quick: bool) -> list[Entry]:
    """The QP controller's tick (whole and by part) against pink's on the same model; the
    warm OSQP path against qpsolvers' OSQP and a bare osqp loop on recorded QPs; OSQP's
    tolerance against the accuracy gate; the other backends."""

    record: list = []
    problem, _, _ = _qp_ticks(quick, "osqp", record)  # the QPs the solves below are timed on
    return (
        _bench_qp_ticks(quick, problem)
        + _bench_qp_solves(quick, record)
        + _bench_qp_build(quick)
        + _bench_qp_robots(quick)
    )


def _bench_qp_ticks(quick: bool, problem: Problem) -> list[Entry]:
    """The QP controller's tick, whole and by part, in its closed loop and back to back,
    against pink's on the same model, in turn."""
    import qpsolvers

    ours = {"OSQP warm, the tick compiled up to the solve": "osqp"}
    if "daqp" in qpsolvers.available_solvers:
        ours["DAQP, the tick compiled"] = "daqp"
    # ours and pink's in turn, each round all of them, the least of each over the rounds:
    # a ratio side by side sees the machine's drift on both sides. pink twice: back to
    # back on its own (its best case: nothing between its ticks), and at every arm tick of
    # the QP controller's closed loop beside the controller's own tick (the same loop, the
    # same caches disturbed by the simulator between ticks)
    tick_parts: dict[str, dict[str, float]] = {}
    pink: dict[str, float] = {}
    pink_loop: dict[str, float] = {}
    back: dict[str, float] = {}  # ours, a run's ticks replayed back to back
    pink_solvers = [k for k in ("quadprog", "daqp") if _PinkTick.available(k)]
    beside_solvers: list[str | None] = [*pink_solvers] or [None]
    for _ in range(1 if quick else TICK_ROUNDS):
        for how, solver in ours.items():
            for pink_solver in beside_solvers:
                beside = None if pink_solver is None else _PinkTick(problem, pink_solver)
                parts = _qp_ticks(quick, solver, pink=beside)[2]
                if pink_solver is not None:
                    us = parts.pop("pink")
                    pink_loop[pink_solver] = min(pink_loop.get(pink_solver, math.inf), us)
                best = tick_parts.setdefault(how, parts)
                if parts["tick"] < best["tick"]:
                    tick_parts[how] = parts
        for how, solver in ours.items():
            back[how] = min(back.get(how, math.inf), _replayed_ticks(quick, solver))
        for solver in pink_solvers:
            pink_us = _pink_tick(problem, 200 if quick else 2000, solver)
            if pink_us is not None:
                pink[solver] = min(pink.get(solver, math.inf), pink_us)
    return _tick_entries(tick_parts, back, pink, pink_loop)


def _tick_entries(
    tick_parts: dict[str, dict[str, float]],
    back: dict[str, float],
    pink: dict[str, float],
    pink_loop: dict[str, float],
) -> list[Entry]:
    """:func:`_bench_qp_ticks`' entries from its timings [us]: ours by part in the closed
    loop (``tick_parts``, by solver) and back to back (``back``), pink's back to back
    (``pink``) and in the loop (``pink_loop``, by backend); the two like-for-like pairs
    carry the aim."""
    entries = [
        Entry(f"QP controller tick, {k.removesuffix(' [%]')} ({how})", v, "%")
        if k.endswith("[%]")
        else Entry(f"QP controller tick, {k} (per tick, {how})", v, "us")
        for how, parts in tick_parts.items()
        for k, v in parts.items()
    ]
    in_loop = {how: parts["tick"] for how, parts in tick_parts.items()}
    entries += [
        Entry(f"QP controller tick, {how}, back to back (a run's ticks replayed)", us, "us")
        for how, us in back.items()
    ]
    entries += [
        Entry(f"pink solve_ik + integrate, {solver}, same WholeBody model, back to back", us, "us")
        for solver, us in pink.items()
    ]
    entries += [
        Entry(
            f"pink solve_ik + integrate, {solver}, same WholeBody model, in the QP "
            "controller's closed loop (beside its ticks)",
            us,
            "us",
        )
        for solver, us in pink_loop.items()
    ]
    whole = "QP controller tick, whole (kinematics, build, solve)"
    aim: dict[str, Any] = {"at_least": 2.0, "why": "a tick at most half of pink's"}
    # the two like-for-like pairs (in the closed loop; back to back) carry the aim; ours in
    # the loop against pink's back to back is shown beside them
    pairs = [
        ("in the closed loop", in_loop, pink_loop, "beside it in the same closed loop", aim),
        ("back to back (a run's ticks replayed)", back, pink, "back to back", aim),
        ("in the closed loop", in_loop, pink, "back to back (nothing between its ticks)", {}),
    ]
    for ours_where, times_ours, times, where, goal in pairs:
        if times:
            fastest = min(times, key=lambda k: times[k])
            entries += [
                Entry.compared(
                    f"{whole}, {how}, {ours_where}",
                    us,
                    "us",
                    f"pink's fastest backend ({fastest}) {where}, same WholeBody model",
                    times[fastest],
                    **goal,
                )
                for how, us in times_ours.items()
            ]
    return entries


def _bench_qp_solves(quick: bool, record: list) -> list[Entry]:
    """The QP solves on the QPs ``record`` holds: OSQP kept warm against qpsolvers' OSQP
    and bare osqp loops, OSQP's tolerance against the accuracy gate, the other backends."""
    import qpsolvers

    entries: list[Entry] = []
    ticks = record[:: max(1, len(record) // (50 if quick else 400))]
    label = f"{len(ticks)} recorded ticks"
    exact = "daqp" if "daqp" in qpsolvers.available_solvers else "quadprog"
    truth = [solve_qp(b, exact).x for b in ticks]

    def warm(eps: float | None) -> tuple[float, float, float, int]:
        solver = OSQPSolver(eps)
        for b in ticks:  # set the structures up first: the controller does so once
            solver.solve(b)
        t = best_time(lambda: [solver.solve(b) for b in ticks], 3) / len(ticks) * 1e6
        results = [solver.solve(b) for b in ticks]
        worst = max(max_violation(b, r.x) for b, r in zip(ticks, results, strict=True))
        diff = max(float(np.abs(r.x - x).max()) for r, x in zip(results, truth, strict=True))
        return t, worst, diff, sum(r.fallback for r in results)

    ours = warm(None)[0]
    via = best_time(lambda: [solve_qp(b, "osqp") for b in ticks], 3) / len(ticks) * 1e6
    bare_run = _bare_osqp(ticks)
    bare_run()
    bare = best_time(bare_run, 3) / len(ticks) * 1e6
    name = f"QP solve, OSQP kept warm, the built QP (default eps, polished; {label})"
    at_most: dict[str, Any] = {"at_least": 1 / 1.3, "why": "at most 1.3x the bare loop"}
    entries += _bench_tick_osqp(quick, via, label, at_most)
    entries += [
        Entry.compared(
            name, ours, "us", "qpsolvers.solve_qp(solver='osqp'), eps 1e-9", via, at_least=5.0
        ),
        Entry.compared(
            name, ours, "us", "bare osqp update-and-solve of the same QPs", bare, **at_most
        ),
    ]
    for eps in (1e-3, 1e-5, 1e-7, 1e-9):
        t, w, d, fb = warm(eps)
        gate = "meets" if w <= CHECK_TOL and d <= CHECK_TOL else "misses"
        entries.append(
            Entry(
                f"QP solve, OSQP warm at eps {eps:g}: worst violation {w:.1e}, worst difference "
                f"from {exact} {d:.1e}, {fb} fallbacks ({gate} the 1e-6 gate)",
                t,
                "us",
            )
        )
    return entries + _bench_qp_backends(ticks, label, ours)


def _bench_tick_osqp(quick: bool, via: float, label: str, at_most: dict) -> list[Entry]:
    """The controller's own OSQP step (the tick compiled up to the solve, OSQP's data in
    its order, the warm solver updated, solved and its answer checked) against bare loops
    of the same calls and against qpsolvers' OSQP (``via`` [us] a solve)."""
    data = _tick_osqp_data(quick)
    data = data[:: max(1, len(data) // (50 if quick else 400))]
    tick_ours, tick_bare, tick_direct = (
        t / len(data) * 1e6
        for t in best_times(
            [
                functools.partial(_osqp_steps, data),
                _bare_tick_osqp(data, direct=False),
                _bare_tick_osqp(data, direct=True),
            ],
            3,
        )
    )
    tick_name = f"QP solve, OSQP kept warm, the tick's (default eps, polished; {len(data)} ticks)"
    return [
        Entry.compared(
            tick_name,
            tick_ours,
            "us",
            "bare loop of the same calls on the same data (the object osqp.OSQP wraps)",
            tick_direct,
            **at_most,
        ),
        Entry.compared(
            tick_name,
            tick_ours,
            "us",
            "bare osqp.OSQP update-and-solve of the same data",
            tick_bare,
            **at_most,
        ),
        Entry.compared(
            tick_name,
            tick_ours,
            "us",
            f"qpsolvers.solve_qp(solver='osqp'), eps 1e-9 ({label})",
            via,
            at_least=5.0,
        ),
    ]


def _bench_qp_backends(ticks: list, label: str, ours: float) -> list[Entry]:
    """DAQP called directly and every installed qpsolvers backend on the recorded QPs
    ``ticks``, against OSQP kept warm (``ours`` [us] a solve)."""
    import qpsolvers

    entries: list[Entry] = []
    if "daqp" in qpsolvers.available_solvers:
        direct = DAQPSolver()
        t = best_time(lambda: [direct.solve(b) for b in ticks], 3) / len(ticks) * 1e6
        entries.append(
            Entry.compared(
                f"QP solve, DAQP called directly ({label})", t, "us", "OSQP kept warm", ours
            )
        )
    for solver in ("daqp", "quadprog", "clarabel", "proxqp", "piqp"):
        if solver in qpsolvers.available_solvers:
            solve_all = functools.partial(_each, functools.partial(_solve_with, solver), ticks)
            t = best_time(solve_all, 3) / len(ticks) * 1e6
            entries.append(
                Entry.compared(
                    f"QP solve, {solver} via qpsolvers ({label})", t, "us", "OSQP kept warm", ours
                )
            )
    return entries


#: The committed problems whose robots the per-robot QP benchmark times.
ROBOT_PROBLEMS = ("ur5_holonomic", "panda_holonomic", "tiago_differential")


def _bench_qp_robots(quick: bool) -> list[Entry]:
    """The QP controller's tick on each robot of :data:`ROBOT_PROBLEMS` (the tick compiled:
    OSQP kept warm, and DAQP where installed) against pink's on the same model
    (:class:`_PinkTick`), both at every arm tick of the controller's closed loop, the least
    of :data:`TICK_ROUNDS` rounds each."""
    import qpsolvers

    pink_solvers = [k for k in ("quadprog", "daqp") if _PinkTick.available(k)]
    if not pink_solvers:
        return []
    ours_solvers = [k for k in ("osqp", "daqp") if k in qpsolvers.available_solvers]
    entries = []
    for name in ROBOT_PROBLEMS:
        problem = load_problem(PROBLEMS / f"{name}.toml")
        problem = problem.with_fields({"sim.t_max": 5.0 if quick else 20.0})
        ours: dict[str, float] = {}
        pink: dict[str, float] = {}
        for _ in range(1 if quick else TICK_ROUNDS):
            for solver in ours_solvers:
                run = problem.with_fields({"qp.solver": solver})
                for pink_solver in pink_solvers:
                    beside = _PinkTick(run, pink_solver)
                    parts = _qp_ticks(quick, solver, pink=beside, problem=run)[2]
                    pink[pink_solver] = min(pink.get(pink_solver, math.inf), parts["pink"])
                    ours[solver] = min(ours.get(solver, math.inf), parts["tick"])
        fastest = min(pink, key=lambda k: pink[k])
        robot = problem.robot
        entries += [
            Entry.compared(
                f"QP controller tick, whole, {name} ({robot.arm_name}, {robot.base} base; "
                f"{solver.upper()}, the tick compiled), in the closed loop",
                us,
                "us",
                f"pink's fastest backend ({fastest}) beside it in the same closed loop, the "
                "same model (the arm on a planar base)",
                pink[fastest],
                at_least=2.0,
                why="a tick at most 0.5x pink's on the same model",
            )
            for solver, us in ours.items()
        ]
    return entries


def _bench_qp_build(quick: bool) -> list[Entry]:
    """One tick's QP built by the tasks' and limits' numpy methods (``build_qp``) against
    the same QP compiled (:mod:`mmopt.control.qp.compiled`), on the states of the paper's
    run (the same QPs to 1e-12, tests/test_qp.py)."""
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    problem = problem.with_fields({"sim.t_max": 5.0 if quick else 20.0})
    ctrl = QPController(problem, compiled=False)
    recorded: list = []
    build = ctrl.build

    def recording(state: Any) -> Any:
        recorded.append(state)
        return build(state)

    ctrl.build = recording  # type: ignore[method-assign]
    simulate(problem, controller=ctrl)
    helds = [held_variables(st, ctrl.settings.yaw_rate_max) for st in recorded]
    compiled = CompiledBuild(ctrl.tasks, ctrl.limits)
    pairs = list(zip(recorded, helds, strict=True))
    [compiled(st, h) for st, h in pairs]  # each structure compiled before the timing

    def objects() -> None:
        for st, h in pairs:
            build_qp(st, ctrl.tasks, ctrl.limits, h)

    def compiled_all() -> None:
        for st, h in pairs:
            compiled(st, h)

    t_obj, t_comp = best_times([objects, compiled_all], 3)
    n = len(pairs)
    return [
        Entry.compared(
            f"QP build, compiled (one CasADi function a structure; {n} ticks of the paper's run)",
            t_comp / n * 1e6,
            "us",
            "build_qp: the tasks' and limits' numpy methods",
            t_obj / n * 1e6,
        )
    ]


#: The MPC tick's aims (issue: a median of at most 5 ms, a 99th percentile under the
#: arm's period at 65 Hz) [ms].
MPC_MEDIAN_AIM = 5.0


@benchmark("mpc")
def bench_mpc(quick: bool) -> list[Entry]:
    """The MPC controller's tick, median and 99th percentile, beside the QP controller's
    (DAQP where installed, else OSQP: its fastest) on the same problem and rates: the
    paper's, each tick timed where the loop calls it (:class:`~mmopt.control.timing.TickTimer`),
    both runs in turn, the least of :data:`TICK_ROUNDS` rounds each (the MPC's full run:
    18 s simulated; the QP's over the same 18 s)."""
    import qpsolvers

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    problem = problem.with_fields({"sim.t_max": 5.0 if quick else 20.0})
    qp_solver = "daqp" if "daqp" in qpsolvers.available_solvers else "osqp"
    qp_problem = problem.with_fields({"qp.solver": qp_solver})
    MPCController(problem)  # (its horizon compiled once, outside the timing)
    best: dict[str, dict[str, float]] = {}
    for _ in range(1 if quick else TICK_ROUNDS):
        for name, make in (
            ("mpc", lambda: MPCController(problem)),
            ("qp", lambda: QPController(qp_problem)),
        ):
            timer = TickTimer()
            simulate(problem if name == "mpc" else qp_problem, controller=timer.timing(make()))
            ticks = {k: float(v or math.nan) for k, v in timer.summary().items()}
            if name not in best or ticks["tick_median"] < best[name]["tick_median"]:
                best[name] = ticks
    mpc, qp = best["mpc"], best["qp"]
    period = 1e3 / float(problem.rates.hz()[0])
    what = "the paper's problem at its rates, each base and arm tick timed in the loop"
    return [
        Entry.compared(
            f"MPC controller tick, median ({what})",
            mpc["tick_median"],
            "ms",
            f"the aim: {MPC_MEDIAN_AIM:g} ms",
            MPC_MEDIAN_AIM,
            at_least=1.0,
            why=f"a median of at most {MPC_MEDIAN_AIM:g} ms",
        ),
        Entry.compared(
            f"MPC controller tick, 99th percentile ({what})",
            mpc["tick_p99"],
            "ms",
            f"the arm's period ({period:.1f} ms at 65 Hz)",
            period,
            at_least=1.0,
            why="under the arm's period",
        ),
        Entry.compared(
            f"MPC controller tick, median ({what})",
            mpc["tick_median"],
            "ms",
            f"the QP controller's tick median ({qp_solver.upper()}, the tick compiled), the "
            "same problem and rates",
            qp["tick_median"],
        ),
        Entry.compared(
            f"MPC controller tick, 99th percentile ({what})",
            mpc["tick_p99"],
            "ms",
            f"the QP controller's tick 99th percentile ({qp_solver.upper()})",
            qp["tick_p99"],
        ),
    ]


@benchmark("verifier")
def bench_verifier(quick: bool) -> list[Entry]:
    """Closed-loop evaluations (v_b and C at a state, eq. 2-6 and 12): numpy against CasADi."""
    import casadi as ca

    from mmopt.verify.deadlock import residual_function, residual_numpy

    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    n = 2000 if quick else 50_000
    rng = np.random.default_rng(0)
    b, s = rng.uniform(-1.0, 2.0, (n, 2)), rng.uniform(0.0, problem.path.s_end, n)
    r_dg = problem.path.position(s)
    f = residual_function(problem)
    numpy_time = best_time(lambda: residual_numpy(problem, b, s), 3) / n
    entries = [
        Entry("closed-loop evaluation, numpy laws vectorised, per state", numpy_time * 1e9, "ns")
    ]
    variants = {"CasADi virtual machine (map)": f}
    bs, rs = ca.SX.sym("b", 2), ca.SX.sym("r", 3)
    try:  # compiled with the system's C compiler
        opts: dict[str, Any] = {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"]}}
        variants["CasADi compiled (jit, map)"] = ca.Function(
            "residual_jit", [bs, rs], list(f(bs, rs)), opts
        )
    except RuntimeError as err:  # no C compiler: say so, measure the rest
        import sys

        print(f"mmopt bench: CasADi jit unavailable: {str(err).splitlines()[0]}", file=sys.stderr)
    for label, fn in variants.items():
        mapped = fn.map(n)
        mapped(b.T, r_dg.T)
        t = best_time(functools.partial(mapped, b.T, r_dg.T), 3) / n
        entries.append(
            Entry.compared(
                f"closed-loop evaluation, {label}, per state",
                t * 1e9,
                "ns",
                "numpy laws vectorised",
                numpy_time * 1e9,
            )
        )
    return entries


@benchmark("searches")
def bench_searches(quick: bool) -> list[Entry]:
    """The verifier's rollout searches in step (one closed loop a round for every seed,
    method and property) against the same searches one after another, on the paper's
    problem in each loop: the same results (tests/test_verify.py), side by side."""
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    budget, seeds = (30, [0]) if quick else (300, [0, 1, 2])
    props = ["clearance"] if quick else list(PROPERTIES)
    entries = []
    for loop in LOOPS.values():
        keys = list(search_bounds(problem, 10, seeds, loop, props))  # every search, warmed up

        def alone(keys=keys, loop=loop) -> None:
            for prop, method, seed in keys:
                search_bound(problem, prop, budget, seed, method=method, loop=loop)

        def together(loop=loop) -> None:
            search_bounds(problem, budget, seeds, loop, props)

        n = len(keys)
        n_props = len({prop for prop, _, _ in keys})
        one, both = best_times([alone, together], 1)
        entries.append(
            Entry.compared(
                f"bound searches at {loop.title}: {n} searches ({len(seeds)} seeds x {n_props} "
                f"properties x 2 methods, {budget} rollouts each) in step",
                both,
                "s",
                "the same searches one after another",
                one,
                at_least=2.0,
            )
        )
    more = _bench_qp_rollouts(problem, quick) + _bench_shooting(problem, quick)
    return entries + _bench_replays(quick) + more


def _bench_replays(quick: bool) -> list[Entry]:
    """The bound searches with each round's confirmation replays run in one closed loop
    (the prefetch of :func:`~mmopt.verify.search.minimise_together`) against each search
    replaying its own: the same outcomes (tests/test_verify.py), side by side, at ideal
    rates (their replays at ``REPLAY_HZ``) on the obstacle-placement fault, whose
    clearance searches confirm often."""
    problem = load_problem(PROBLEMS / "fault_obstacle_placement.toml")
    budget, seeds = (200, [0, 1]) if quick else (600, [0, 1, 2, 3, 4])
    keys = [(p, m, s) for s in seeds for p in PROPERTIES for m in ("cross-entropy", "random")]

    def searches(prefetch: bool) -> Callable[[], None]:
        def run() -> None:
            bounds.REPLAYED.clear()
            each = [
                bounds._minimisation(problem, p, budget, s, m, IDEAL_RATES, 100, 10)
                for p, m, s in keys
            ]
            fetch = bounds.replay_candidates(IDEAL_RATES) if prefetch else None
            minimise_together(each, bounds.measure(IDEAL_RATES), fetch)

        return run

    together, alone = best_times([searches(True), searches(False)], 1)
    return [
        Entry.compared(
            f"bound searches at ideal rates on fault_obstacle_placement ({len(keys)} searches, "
            f"{budget} rollouts each), a round's confirmation replays in one closed loop",
            together,
            "s",
            "each search replaying its own candidates",
            alone,
        )
    ]


def _bench_qp_rollouts(problem: Problem, quick: bool) -> list[Entry]:
    """QP-loop rollouts (15 s each) through the one closed loop at once, the QP controller
    serving the cases together, against the same rollouts one run each."""
    import qpsolvers

    if "daqp" not in qpsolvers.available_solvers:
        return []
    n = 8 if quick else 64
    s0, b0 = states(problem, _sample(problem, 4 * n, np.random.default_rng(0)))
    keep = np.flatnonzero(qp_loop._admit(problem, s0, b0))[:n]
    s0, b0 = s0[keep], b0[keep]

    def together() -> None:
        qp_loop.rollouts(problem, s0, b0, solver="daqp")

    def alone() -> None:
        for s, b in zip(s0, b0, strict=True):
            qp_loop._rollout(problem, float(s), b, qp_loop.HORIZON, qp_loop.WINDOW, "daqp")

    both, one = best_times([together, alone], 1)
    return [
        Entry.compared(
            f"QP-loop rollouts, {len(s0)} at once (the QP controller serving them together), "
            "per rollout",
            both / len(s0),
            "s",
            "the same rollouts one run each",
            one / len(s0),
        )
    ]


def _bench_shooting(problem: Problem, quick: bool) -> list[Entry]:
    """Multiple shooting's IPOPT iteration with the compiled Euler step against the whole
    NLP expanded for CasADi's virtual machine (the same iterates)."""
    from mmopt.verify.shooting import build_shooting, search_traps_shooting

    budget = 30 if quick else 360  # rollout-equivalents (about 2.7 an iteration)
    per_iteration = []
    for compiled in (True, False):
        nlp = build_shooting(problem, compiled=compiled)
        t0 = time.perf_counter()
        run = search_traps_shooting(problem, budget, 0, nlp=nlp)
        per_iteration.append((time.perf_counter() - t0) / max(run.iterations or 0, 1) * 1e3)
    return [
        Entry.compared(
            "multiple shooting, one IPOPT iteration (the loop over 30 s), the Euler step compiled",
            per_iteration[0],
            "ms",
            "the whole NLP expanded on CasADi's virtual machine",
            per_iteration[1],
        )
    ]


def _bench_sweep_spec(n: int, quick: bool):
    """``n`` cases of the paper's problem (gamma x V_max x obstacle x base start)."""
    import tomllib

    base = tomllib.loads((PROBLEMS / "paper_experiment.toml").read_text(encoding="utf-8"))
    if quick:  # the first 0.6 m of the path: the benchmark still runs, in seconds
        base["path"]["x1"] = 0.6
        base["sim"]["t_max"] = 30.0
    k = round(n**0.25)
    axes = (
        Axis("gains.gamma", tuple(np.linspace(0.03, 0.08, k).round(6).tolist())),
        Axis("gains.v_max", tuple(np.linspace(0.15, 0.3, k).round(6).tolist())),
        Axis("obstacles[0].at", tuple([x, -0.2] for x in np.linspace(0.9, 1.1, k).round(6))),
        Axis("start.base", tuple([0.0, y] for y in np.linspace(-0.6, -0.55, k).round(6))),
    )
    chunk = -(-(k**4) // 2) if quick else max(1, k**4 // 10)  # (quick: a chunk a worker)
    return Sweep(name="bench", base=base, axes=axes, chunk_size=chunk)


@benchmark("sweep")
def bench_sweep(quick: bool) -> list[Entry]:
    """A sweep of the paper's problem at the paper's rates over its full duration: wall time,
    memory per case, against single runs (``mmopt run``'s), the bare loop, and one worker."""
    import tempfile
    import tracemalloc

    sweep = _bench_sweep_spec(81 if quick else 10_000, quick)
    n = len(sweep)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        frame = run_sweep(
            sweep, Path(tmp) / "one", workers=1, progress=False, summary=False, confirm=True
        )
        one = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_sweep(sweep, Path(tmp) / "two", workers=2, progress=False, summary=False, confirm=True)
        two = time.perf_counter() - t0
    failed = int((frame["status"] != "ok").sum())
    chunks = [list(range(i, min(i + sweep.chunk_size, n))) for i in range(0, n, sweep.chunk_size)]
    t0 = time.perf_counter()
    for chunk in chunks:  # the laws alone on the same arrays: no metrics, no storage
        simulate_batch([sweep.problem(i) for i in chunk], metrics=False)
    bare = time.perf_counter() - t0
    sample = [0, n // 2, n - 1][: 1 if quick else 3]
    t0 = time.perf_counter()
    for i in sample:
        p = sweep.problem(i)
        compute_metrics(simulate(p), p)
    scalar = (time.perf_counter() - t0) / len(sample)
    tracemalloc.start()
    simulate_batch([sweep.problem(i) for i in chunks[0]])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    what = f"{n:,} cases of paper_experiment{' (quick: 0.6 m of path)' if quick else ''}"
    per_case = one / n
    return [
        Entry(f"sweep of {what}, 1 worker, wall time ({failed} failed)", one, "s"),
        Entry.compared(
            f"sweep of {what}, 1 worker, per case",
            per_case * 1e3,
            "ms",
            f"single runs (N = 1, with a trace), {len(sample)} of the cases one by one",
            scalar * 1e3,
            at_least=200.0,
        ),
        Entry.compared(
            f"sweep of {what}, 1 worker, per case (metrics, Parquet)",
            per_case * 1e3,
            "ms",
            "bare batch loop (laws and plant, no metrics or storage)",
            bare / n * 1e3,
            at_least=0.5,
            why="within 2x",
        ),
        Entry.compared(
            f"sweep of {what}, 2 workers, wall time",
            two,
            "s",
            "1 worker",
            one,
            at_least=1.8,
        ),
        Entry(
            f"sweep chunk memory per case (tracemalloc peak over {len(chunks[0])} cases)",
            peak / len(chunks[0]) / 1024,
            "KiB",
        ),
    ]


@benchmark("timeopt")
def bench_timeopt(quick: bool) -> list[Entry]:
    """The toppra baselines of the paper's run: time per retiming, against the run itself."""
    problem = load_problem(PROBLEMS / "paper_experiment.toml")
    if quick:
        problem = problem.with_fields({"path.x1": 0.6})
    t0 = time.perf_counter()
    trace = simulate(problem)
    run = time.perf_counter() - t0
    grid = problem.timeopt.grid
    whole = best_time(lambda: timeopt.whole_body(trace, problem), 1 if quick else 3)
    grip = best_time(lambda: timeopt.gripper_alone(problem), 1 if quick else 3)
    label = f"the run it retimes (one run, {trace.info['t_final']:.0f} s simulated)"
    return [
        Entry.compared(
            f"toppra, whole-body path of the paper's run ({grid} grid points), per retiming",
            whole,
            "s",
            label,
            run,
        ),
        Entry.compared(
            f"toppra, gripper path alone ({grid} grid points), per retiming", grip, "s", label, run
        ),
    ]


def machine() -> dict[str, object]:
    """What the benchmarks ran on: CPU, cores, Python and package versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    versions = {}
    for pkg in (
        "mmopt",
        "numpy",
        "scipy",
        "pandas",
        "casadi",
        "osqp",
        "qpsolvers",
        "pin",
        "toppra",
    ):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            continue
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": versions,
    }


@dataclass(frozen=True)
class BenchReport:
    """What ``mmopt bench`` measured: the machine, the variant, every entry."""

    machine: dict[str, Any]
    quick: bool
    entries: tuple[Entry, ...]

    def to_dict(self) -> dict[str, Any]:
        """The form written to ``bench.json``."""
        return {
            "machine": self.machine,
            "quick": self.quick,
            "benchmarks": [asdict(e) for e in self.entries],
        }


def run_benchmarks(
    out: Path, quick: bool = False, only: list[str] | None = None, progress: bool = False
) -> BenchReport:
    """Run the registered benchmarks (or ``only`` those), write bench.json and bench.md;
    ``progress`` shows a bar of the benchmarks, named as each starts (tqdm)."""
    names = only or list(_REGISTRY)
    unknown = [n for n in names if n not in _REGISTRY]
    if unknown:
        raise ConfigError("bench", unknown, "one of " + ", ".join(_REGISTRY))
    entries: list[Entry] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(names), unit="benchmark", desc="bench", leave=False)
    try:
        for name in names:
            if bar is not None:
                bar.set_postfix_str(name)
            entries.extend(_REGISTRY[name](quick))
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()
    report = BenchReport(machine(), quick, tuple(entries))
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "bench.json", json.dumps(report.to_dict(), indent=2) + "\n")
    md = markdown(report)
    write_text(out / "bench.md", md)
    write_page(out / "bench.html", "mmopt bench", md)
    return report


def markdown(report: BenchReport) -> str:
    """The report as a Markdown page (``templates/bench.md.j2``): the machine, then one table
    row per entry."""
    return render("bench.md.j2", report=report, m=report.machine)
