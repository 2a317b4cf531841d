"""``mmopt crosscheck``: the reactive, the QP and the MPC controller on the same problem.

Two comparisons. Side by side: the three controllers run in the same simulator and their
metrics are tabled (completion, T_final over the reactive run's time-optimal T*, tracking
error, eq. (14)'s band margin, clearance, the gripper's rho and d from the base, base path
length and effort, stalls, solver failures, each controller's tick time: median and 99th
percentile of its base and arm ticks, timed where the loop calls them); a controller that
refuses the problem's robot is named with its reason. Pointwise: on states sampled
from the reactive run, both base commands are computed from the same state; the reactive
command is tested against the QP's feasible set (its base rows: obstacle half-planes with
their margin, the speed polygon; the band rows do not involve the base), and the states
where the two differ most are listed with what each controller was doing there.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmopt import laws
from mmopt.control.factory import make_controller
from mmopt.control.qp import (
    JointPositionLimit,
    ObstacleBarrier,
    QPController,
    SpeedPolygon,
    solve_qp,
)
from mmopt.control.reactive import ReactiveController
from mmopt.control.timing import TickTimer
from mmopt.errors import ConfigError, SolverFailed
from mmopt.experiment import RunResult, run_problem
from mmopt.htmlpage import write_page
from mmopt.io import save_figure, write_json, write_text
from mmopt.problem import Problem, load_problem
from mmopt.render import render
from mmopt.sim.metrics import RunMetrics
from mmopt.sim.trace import Trace

#: Metrics set side by side, with their units.
COMPARED = {
    "completed": "",
    "t_final": "s",
    "t_final_over_t_star": "",
    "max_tracking_error": "m",
    "median_tracking_error": "m",
    "min_obstacle_clearance": "m",
    "min_rho_gb": "m",
    "max_d_gb": "m",
    "base_path_length": "m",
    "base_effort": "m^2/s",
    "bound14_margin": "m",
    "stall_time": "s",
    "solver_failures": "",
    "max_lateral_speed": "m/s",
    "tick_median": "ms",
    "tick_p99": "ms",
}
#: The controllers compared, in the report's order.
CONTROLLERS = ("reactive", "qp", "mpc")


@dataclass(frozen=True)
class Sample:
    """Both controllers' base commands at one state of the reactive run.

    Attributes:
        t: The state's time in the run [s]; ``x_dg`` the desired gripper's x there [m].
        v_reactive, v_qp: The two base commands (x, y) [m/s] (NaN where the QP failed).
        difference: |v_reactive - v_qp| [m/s] (NaN where the QP failed).
        reactive_in_qp_set: Whether the reactive command satisfies the QP's base rows.
        violation: By how much it does not, at most over the rows [m/s] (0 inside).
        arm_gain: The arm-coordination gain of eq. (2) there (-1 to 1).
        obstacle_push: |v_bo| [m/s]; ``escape`` whether eq. (6) made the command.
        qp_active: The QP's active barrier rows (joint and speed rows left out), or why
            it failed.
        qp_at_speed_limit: Whether a row of the speed polygon is active.
    """

    t: float
    x_dg: float
    v_reactive: tuple[float, float]
    v_qp: tuple[float, float]
    difference: float
    reactive_in_qp_set: bool
    violation: float
    arm_gain: float
    obstacle_push: float
    escape: bool
    qp_active: tuple[str, ...]
    qp_at_speed_limit: bool = False

    def why(self) -> str:
        """A one-line account of what each controller was doing here."""
        parts = []
        g = self.arm_gain
        if g == 0.0:
            parts.append("reactive: dead zone (no arm coordination)")
        elif abs(g) == 1.0:
            parts.append(f"reactive: arm coordination at full speed ({'in' if g < 0 else 'out'})")
        else:
            parts.append(f"reactive: arm-coordination ramp (gain {g:+.2f})")
        if self.obstacle_push > 0:
            parts.append(f"obstacle push {self.obstacle_push:.3f} m/s")
        if self.escape:
            parts.append("eq. (6) escape")
        active = self.qp_active
        qp = "QP: " + (", ".join(active) if active else "no barrier active")
        if self.qp_at_speed_limit:
            qp += ", at the speed limit"
        outside = "" if self.reactive_in_qp_set else " | reactive command outside the QP's set"
        return "; ".join(parts) + " | " + qp + outside

    def to_dict(self) -> dict[str, Any]:
        return asdict(self) | {"why": self.why()}


@dataclass(frozen=True)
class Pointwise:
    """The pointwise comparison (module docstring) over the sampled states.

    Attributes:
        samples: Every sampled state, in the run's order.
        largest: The five where the two commands differ most (the QP solved).
    """

    samples: tuple[Sample, ...]
    largest: tuple[Sample, ...]

    @property
    def fraction_inside_qp_set(self) -> float:
        """Share of the states where the reactive command lies in the QP's set."""
        return float(np.mean([r.reactive_in_qp_set for r in self.samples]))

    @property
    def worst_violation(self) -> float:
        """The largest excursion of the reactive command from the QP's set [m/s]."""
        return float(max(r.violation for r in self.samples))

    @property
    def failed(self) -> tuple[Sample, ...]:
        """The states where the QP had no solution."""
        return tuple(r for r in self.samples if not np.isfinite(r.difference))

    @property
    def median_difference(self) -> float | None:
        """The median |v_reactive - v_qp| where the QP was solved [m/s]."""
        solved = [r.difference for r in self.samples if np.isfinite(r.difference)]
        return float(np.median(solved)) if solved else None

    @property
    def qp_infeasible_x(self) -> tuple[float, float] | None:
        """The range of x_dg over the states the QP could not solve [m]."""
        failed = self.failed
        return (min(r.x_dg for r in failed), max(r.x_dg for r in failed)) if failed else None

    def to_dict(self, samples: bool = False) -> dict[str, Any]:
        """The summary figures, the largest differences, and with ``samples`` every state."""
        x = self.qp_infeasible_x
        out = {
            "fraction_inside_qp_set": self.fraction_inside_qp_set,
            "worst_violation": self.worst_violation,
            "median_difference": self.median_difference,
            "qp_infeasible_samples": len(self.failed),
            "qp_infeasible_x": None if x is None else list(x),
            "largest": [r.to_dict() for r in self.largest],
        }
        return out | ({"samples": [r.to_dict() for r in self.samples]} if samples else {})


@dataclass(frozen=True)
class Crosscheck:
    """What ``mmopt crosscheck`` found.

    Attributes:
        problem: The problem's name.
        runs: Each controller's run metrics (``"reactive"``, ``"qp"``, ``"mpc"``: those
            that ran).
        base_efforts: Each run's base effort [m^2/s] (:func:`base_effort`).
        pointwise: Both commands on states of the reactive run.
        figures: The figure files written, by name.
        lateral_speeds: Each run's largest base speed across its heading [m/s]
            (:meth:`~mmopt.sim.trace.Trace.max_lateral_speed`; None on a holonomic base).
        ticks: Each run's tick times (:meth:`TickTimer.summary`).
        refused: The controllers that did not run, with why (their one-line error).
        t_star: The reactive run's whole-body time-optimal T* [s] (None if not found):
            every run's ``t_final_over_t_star`` is over it, one bound for the three.
    """

    problem: str
    runs: dict[str, RunMetrics]
    base_efforts: dict[str, float]
    pointwise: Pointwise
    figures: tuple[str, ...]
    lateral_speeds: dict[str, float | None] = field(default_factory=dict)
    ticks: dict[str, dict[str, float | None]] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)
    t_star: float | None = None

    def side(self, controller: str) -> dict[str, Any]:
        """The compared metrics (:data:`COMPARED`) of one controller's run."""
        m = self.runs[controller].to_dict() | {"base_effort": self.base_efforts[controller]}
        m["max_lateral_speed"] = self.lateral_speeds.get(controller)
        m["solver_failures"] = m["solver_failures"] or 0  # the reactive controller solves none
        m["t_final_over_t_star"] = None if self.t_star is None else m["t_final"] / self.t_star
        m |= self.ticks.get(controller, {})
        return {k: m.get(k) for k in COMPARED}

    def to_dict(self, samples: bool = False) -> dict[str, Any]:
        """The flat form written to ``crosscheck.json`` (``samples``: every state too)."""
        out: dict[str, Any] = {
            "problem": self.problem,
            "t_star": self.t_star,
            "side_by_side": {name: self.side(name) for name in self.runs},
            "refused": dict(self.refused),
            "pointwise": self.pointwise.to_dict(),
            "figures": list(self.figures),
        }
        if samples:
            out["samples"] = [r.to_dict() for r in self.pointwise.samples]
        return out


def base_effort(trace: Trace) -> float:
    """The integral of the squared base speed over the run [m^2/s]."""
    dt = 1.0 / float(trace.info["rates_hz"]["arm"])
    v = trace.xyz("bv")
    return float((v**2).sum() * dt)


def _row_state(trace: Trace, i: int) -> tuple[float, np.ndarray, np.ndarray, float]:
    f = trace.frame.iloc[i]
    b_hat = np.array([f.bhat_x, f.bhat_y])
    r_gb = np.array([f.g_x - f.b_x, f.g_y - f.b_y, f.g_z])
    return float(f.s), b_hat, r_gb, float(getattr(f, "b_theta", 0.0))


def pointwise(trace: Trace, problem: Problem, samples: int = 200) -> Pointwise:
    """Both base commands on ``samples`` states of a (reactive) trace; see the module doc."""
    reactive = ReactiveController(problem)
    qp = QPController(problem)
    hold = 1.0 / problem.rates.base_hz
    rows = []
    for i in np.linspace(0, len(trace) - 1, samples).astype(int):
        s, b_hat, r_gb, theta = _row_state(trace, i)
        cmd = reactive.base_command(s, b_hat, r_gb)
        qp.headings(np.array([theta]))
        state = qp._state(s, b_hat, r_gb, np.zeros(3), 1.0 / problem.rates.arm_hz, hold)
        build = qp.build(state)
        base_rows = build.rows_of(ObstacleBarrier, SpeedPolygon)
        x = np.zeros(build.problem.P.shape[0])
        x[:3] = qp.base_variables(cmd.v_b[:2])
        G, h = build.problem.G[base_rows], build.problem.h[base_rows]
        violation = float(np.max(G @ x - h, initial=0.0))
        try:
            sol = solve_qp(build, qp.settings.solver, qp.settings.eps)
            v_qp = qp.driven_velocity(sol.x)
            slack = build.problem.h - build.problem.G @ sol.x
            tight = [(int(k), build.limit_of_row(int(k))) for k in np.flatnonzero(slack < 1e-7)]
            active = [
                build.rows[k]
                for k, lim in tight
                if not isinstance(lim, JointPositionLimit | SpeedPolygon)
            ]
            at_speed = any(isinstance(lim, SpeedPolygon) for _, lim in tight)
        except SolverFailed as err:
            v_qp, active = np.full(2, np.nan), [f"solver failed: {err.status}"]
            at_speed = False
        r_dgb = state.r_dg - np.r_[b_hat, 0.0]
        rho = float(np.hypot(r_dgb[0], r_dgb[1]))
        gain = float(
            laws.arm_coordination_gain(
                np.asarray(rho), np.asarray(np.linalg.norm(r_dgb)), problem.bands
            )
        )
        rows.append(
            Sample(
                t=float(trace.col("t")[i]),
                x_dg=float(state.r_dg[0]),
                v_reactive=(float(cmd.v_b[0]), float(cmd.v_b[1])),
                v_qp=(float(v_qp[0]), float(v_qp[1])),
                difference=float(np.linalg.norm(cmd.v_b[:2] - v_qp)),
                reactive_in_qp_set=violation <= 1e-9,
                violation=violation,
                arm_gain=gain,
                obstacle_push=float(np.linalg.norm(cmd.v_bo[:2])),
                escape=bool(cmd.escape),
                qp_active=tuple(active),
                qp_at_speed_limit=at_speed,
            )
        )
    diffs = np.array([r.difference for r in rows])
    solved = np.flatnonzero(np.isfinite(diffs))
    order = solved[np.argsort(-diffs[solved])][:5]
    return Pointwise(tuple(rows), tuple(rows[k] for k in order))


def _figure(
    runs: dict[str, RunResult], point: Pointwise, problem: Problem, out: Path
) -> list[Path]:
    import matplotlib.pyplot as plt

    from mmopt.plots import _draw_obstacles

    fig, ax = plt.subplots(figsize=(9, 4.6))
    s = np.linspace(0.0, problem.path.s_end, 600)
    curve = problem.path.position(s)
    ax.plot(curve[:, 0], curve[:, 1], color="0.6", lw=2.5, alpha=0.5, label="gripper curve")
    colors = {"reactive": "C3", "qp": "C2", "mpc": "C0"}
    for name, res in runs.items():
        b = res.trace.xyz("b")
        ax.plot(b[:, 0], b[:, 1], color=colors.get(name, "C4"), label=f"base, {name}")
    _draw_obstacles(ax, problem)
    ax.set_aspect("equal")
    ax.legend(fontsize=8)
    ax.set_title(f"{problem.name}: base paths of the controllers")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    paths = out / "base_paths.png"
    save_figure(fig, paths, 110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 3.4))
    x = [r.x_dg for r in point.samples]
    ax.plot(x, [r.difference for r in point.samples], ".-", lw=0.8, label="|v_reactive - v_qp|")
    bad = [r for r in point.samples if not r.reactive_in_qp_set]
    if bad:
        ax.plot(
            [r.x_dg for r in bad],
            [r.difference for r in bad],
            "rx",
            label="reactive outside the QP's set",
        )
    ax.set_xlabel("x of the desired gripper [m]")
    ax.set_ylabel("base command difference [m/s]")
    ax.set_title("both controllers' base commands from the same states")
    ax.legend(fontsize=8)
    fig.tight_layout()
    commands = out / "command_difference.png"
    save_figure(fig, commands, 110)
    plt.close(fig)
    return [paths, commands]


def crosscheck(
    problem: Problem | str | Path, out: Path, samples: int = 200, progress: bool = False
) -> Crosscheck:
    """Run the three controllers on ``problem``, compare them, write
    ``out/crosscheck.{md,json}`` and figures; returns what was found (:class:`Crosscheck`).
    A controller that refuses the problem's robot (a ConfigError at its making) is
    recorded with its reason; the reactive one never does."""
    if not isinstance(problem, Problem):
        problem = load_problem(problem)
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, RunResult] = {}
    timers: dict[str, TickTimer] = {}
    refused: dict[str, str] = {}
    for name in CONTROLLERS:
        try:
            controller = make_controller(problem, name)
        except ConfigError as err:
            refused[name] = str(err)
            continue
        timers[name] = TickTimer()
        controller = timers[name].timing(controller)
        runs[name] = run_problem(
            problem, out / name, figures=False, progress=progress, controller=controller
        )
    point = pointwise(runs["reactive"].trace, problem, samples)
    figures = _figure(runs, point, problem, out)
    report = Crosscheck(
        problem=problem.name,
        runs={name: res.metrics for name, res in runs.items()},
        base_efforts={name: base_effort(res.trace) for name, res in runs.items()},
        pointwise=point,
        figures=tuple(f.name for f in figures),
        lateral_speeds={name: res.trace.max_lateral_speed() for name, res in runs.items()},
        ticks={name: t.summary() for name, t in timers.items()},
        refused=refused,
        t_star=runs["reactive"].metrics.t_star,
    )
    write_json(out / "crosscheck.json", report.to_dict(samples=True))
    md = _markdown(report)
    write_text(out / "crosscheck.md", md)
    write_page(
        out / "crosscheck.html",
        f"mmopt cross-check: {problem.name}",
        md,
        [(f.stem, f) for f in figures],
    )
    return report


def _markdown(report: Crosscheck) -> str:
    """The report as Markdown (``templates/crosscheck.md.j2``)."""
    side = {name: report.side(name) for name in report.runs}
    point = report.pointwise
    return render("crosscheck.md.j2", report=report, point=point, side=side, compared=COMPARED)
