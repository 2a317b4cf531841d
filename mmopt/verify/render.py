"""The verification report drawn: its Markdown (``verification.md``), its HTML page with
the figure of the feasible free space and any deadlocks, and the files written, from the
typed :class:`~mmopt.verify.results.Verification` that :func:`mmopt.verify.report.verify`
assembles (the pipeline computes, this module draws).
"""

from __future__ import annotations

import base64
import io
from pathlib import Path

import numpy as np

from mmopt.htmlpage import render_page
from mmopt.io import write_json, write_text
from mmopt.problem import Problem
from mmopt.render import render
from mmopt.sim.metrics import STALL_SPEED
from mmopt.verify.bounds import (
    FOCUS_WIDTH,
    GRIPPER_OFFSET,
)
from mmopt.verify.qp_loop import HORIZON as QP_ROLLOUT_HORIZON
from mmopt.verify.results import (
    AIM,
    DeadlockCounterexample,
    Verification,
)
from mmopt.verify.rollouts import LOOPS, toml_value


def write(out: Path, report: Verification, figure: str) -> None:
    """The report's files in ``out``: ``verification.json``, ``.md`` and ``.html`` (with
    ``figure``, a PNG as base64)."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "verification.json", report.to_dict())
    md = markdown(report)
    write_text(out / "verification.md", md)
    write_text(out / "verification.html", page(md, figure))


#: The columns of the ARCH-COMP tables (a method's row: its costs and its ratios).
ARCH_COLUMNS = (
    "method",
    "budget per seed",
    "success",
    "rollouts to the first: mean, median",
    "seconds to the first: mean, median",
    "random, same prior over ours",
    "uniform random over ours",
)


ARCH_NOTE = (
    "ARCH-COMP's form: success over the seeds at a fixed budget per seed, and the mean and "
    "median cost to the first confirmed counterexample over the seeds that found one, in "
    "rollout-equivalents (one evaluation of the loop over the whole horizon; for multiple "
    "shooting every evaluation of its constraints and their Jacobian over the horizon that "
    "CasADi counts, plus the rollout behind each start's initial guess) and in wall-clock "
    "seconds (each search charged its own work and its share of the closed loops it ran "
    "in). A ratio is a baseline's median cost over ours, both over every seed (a seed that "
    'found nothing counts its whole spend), in rollouts / seconds: "at least" where the '
    'baseline found nothing on half its seeds or more; "-" where ours did not find one '
    "on half its seeds or more."
)


def markdown(r: Verification) -> str:
    """The verification as Markdown (``templates/verification.md.j2``): the verdicts, the
    ratios to the baselines, each search's table and counterexample, what is not searched
    yet."""
    return render(
        "verification.md.j2",
        r=r,
        loops=LOOPS,
        aim=AIM,
        arch_columns=list(ARCH_COLUMNS),
        arch_note=ARCH_NOTE,
        focus_width=FOCUS_WIDTH,
        gripper_offset=GRIPPER_OFFSET,
        qp_rollout_horizon=QP_ROLLOUT_HORIZON,
        stall_speed=STALL_SPEED,
        toml_value=toml_value,
    )


def figure(problem: Problem, feas, counterexamples: list[DeadlockCounterexample]) -> str:
    """A PNG (base64) of the path, obstacles, feasibility failures and counterexamples."""
    from matplotlib.figure import Figure

    from mmopt.plots import _draw_obstacles

    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.subplots()
    s = np.linspace(0, problem.path.s_end, 500)
    curve = problem.path.position(s)
    ax.plot(curve[:, 0], curve[:, 1], color="C0", label="desired gripper path")
    if len(feas.failures):
        bad = problem.path.position(feas.failures)
        ax.plot(bad[:, 0], bad[:, 1], "r.", label="infeasible s (no admissible base)")
    for c in counterexamples[:5]:
        dg = problem.path.position(c.s)
        ax.plot(*c.b, "ks")
        ax.plot([c.b[0], dg[0]], [c.b[1], dg[1]], "k--", lw=0.8)
    if counterexamples:
        ax.plot([], [], "ks--", label="deadlock: base, to its desired gripper")
    _draw_obstacles(ax, problem)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("The path, the obstacles and what the verifier found, seen from above")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return base64.b64encode(buf.getvalue()).decode()


def page(md: str, png: str) -> str:
    """verification.html: the Markdown report rendered, its figure above it."""
    caption = "The desired path, the obstacles (R_L, R_U), infeasible s and deadlocks found"
    return render_page("mmopt verification", md, [(caption, png)])
