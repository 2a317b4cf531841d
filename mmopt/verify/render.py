"""The verification report drawn: its Markdown (``verification.md``), its HTML page with
the figure of the feasible free space and any deadlocks, and the files written, from the
typed :class:`~mmopt.verify.results.Verification` that :func:`mmopt.verify.report.verify`
assembles (the pipeline computes, this module draws).
"""

from __future__ import annotations

import base64
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.htmlpage import render_page
from mmopt.io import cell, write_json, write_text
from mmopt.problem import Problem
from mmopt.sim.metrics import STALL_SPEED
from mmopt.verify.bounds import (
    FOCUS_WIDTH,
    GRIPPER_OFFSET,
)
from mmopt.verify.qp_loop import HORIZON as QP_ROLLOUT_HORIZON
from mmopt.verify.results import (
    AIM,
    UNITS,
    Coverage,
    Deadlock,
    DeadlockCounterexample,
    Enumeration,
    MethodSummary,
    QPTrapVerdict,
    Ratio,
    TrapVerdict,
    Verification,
)
from mmopt.verify.rollouts import LOOPS


def _other_seeds(t: TrapVerdict) -> list[str]:
    """The methods of ``t`` that ran another number of seeds than its search, with theirs."""
    return [f"{m.method}: {m.seeds}" for m in t.methods() if m.seeds != t.seeds]


def write(out: Path, report: Verification, figure: str) -> None:
    """The report's files in ``out``: ``verification.json``, ``.md`` and ``.html`` (with
    ``figure``, a PNG as base64)."""
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "verification.json", report.to_dict())
    md = markdown(report)
    write_text(out / "verification.md", md)
    write_text(out / "verification.html", page(md, figure))


def _num(x: float | None, unit: str = "") -> str:
    return "-" if x is None else f"{x:.3g}{unit}"


def _ratio_cells(r: Ratio | None) -> tuple[str, str]:
    """A ratio in rollouts and in seconds, a cell each: "-" where ours has no known median,
    "at least" where the baseline's median is only a lower bound."""
    if r is None or r.value is None:
        return "-", "-"
    at = "at least " if r.lower_bound else ""
    return f"{at}{r.value:.3g}x", "-" if r.seconds is None else f"{at}{r.seconds:.3g}x"


def _ratio_cell(r: Ratio | None) -> str:
    """:func:`_ratio_cells` in one cell, rollouts / seconds ("-" where there is none)."""
    cells = _ratio_cells(r)
    return "-" if cells == ("-", "-") else " / ".join(cells)


def _costs(m: MethodSummary) -> tuple[str, str]:
    """A method's mean and median cost to its first counterexample, a cell per unit."""
    return tuple(  # type: ignore[return-value]
        f"{_num(m.mean_to_first(u))}, {_num(m.median_to_first(u))}" for u in UNITS
    )


#: The columns of :func:`_arch_row`.
ARCH_COLUMNS = (
    "method",
    "budget per seed",
    "success",
    "rollouts to the first: mean, median",
    "seconds to the first: mean, median",
    "random, same prior over ours",
    "uniform random over ours",
)


def _arch_header(*lead: str) -> list[str]:
    """The header and rule of a table of :func:`_arch_row` rows after ``lead`` columns."""
    columns = (*lead, *ARCH_COLUMNS)
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _arch_row(m: MethodSummary, ratios: Sequence[Ratio | None] = (None, None)) -> str:
    """One method's cells of :data:`ARCH_COLUMNS` (ratios: to the same prior, to uniform)."""
    rollouts, seconds = _costs(m)
    return (
        f"{m.method} | {'-' if m.budget is None else m.budget} | {m.success} | {rollouts} | "
        f"{seconds} | {_ratio_cell(ratios[0])} | {_ratio_cell(ratios[1])}"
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


def toml_value(v: Any) -> str:
    """A parameter value as the command line's ``--set`` takes it (TOML)."""
    if isinstance(v, list):
        return "[" + ", ".join(f"{x:.17g}" for x in v) + "]"
    return f"{v:.17g}"


def _cover(c: Coverage) -> str:
    return (
        f"{100 * c.fraction:.1f} % of the {c.admissible_cells} admissible cells of a "
        f"{c.grid} grid over ({c.axes})"
    )


def _enumeration_lines(e: Enumeration) -> list[str]:
    """Markdown of the region enumeration's result."""
    lines = [
        "### Region enumeration",
        "",
        f"**{e.verdict}**: at {e.s_samples} values of s, {e.lines} cancelling lines cut "
        f"into {e.pieces} pieces ({e.pieces_c_zero} with C = 0, each solved in closed "
        f"form); {e.candidates} candidates checked with the exact laws, {e.deadlocks} "
        f"deadlocks; {e.seconds:.1f} s.",
    ]
    if e.deadlocks_by_region:
        lines += ["", "| kind, region | deadlocks |", "|---|---|"]
        lines += [f"| {k} | {n} |" for k, n in e.deadlocks_by_region.items()]
    if e.replayed:
        lines.append("")
    for c in e.replayed:
        lines.append(
            f"- {c.kind} {c.region} at s = {c.s:.6g}, base ({c.b[0]:.6g}, "
            f"{c.b[1]:.6g}): replay {'confirms' if c.confirmed else 'refutes'} it "
            f"(progress {c.progress:.3g}, base motion {c.base_motion:.3g} m): "
            f"`{c.command}`"
        )
    head, _, body = e.proof.partition(": " if e.proof.startswith("not proven") else ", ")
    lines += ["", f"**{head.capitalize()}** for every s: {body}."]
    return lines


def _deadlock_lines(d: Deadlock) -> list[str]:
    """The deadlock searches: the ARCH-COMP table without ratios, and why none."""
    lines = [
        "",
        "## Deadlock search",
        "",
        "| method | budget per seed | success | evaluations to the first: mean, median "
        "| seconds to the first: mean, median |",
        "|---|---|---|---|---|",
    ]
    for m in (*d.searches(), *d.baselines):
        evaluations, seconds = _costs(m)
        lines.append(f"| {m.method} | {m.budget} | {m.success} | {evaluations} | {seconds} |")
    rand = d.baselines[0]
    lines += [
        "",
        "An evaluation is one of the laws at one state (for IPOPT, of its objective; its "
        "gradients and the enumeration's closed-form steps on each line are not counted).",
        "",
        "No ratio to random sampling: a deadlock is a point or a segment of the (s, base) "
        "space, a set of measure zero, so uniform sampling hits one with probability zero "
        f"whatever its budget (here {rand.success} seeds of {rand.budget} evaluations), and a "
        "ratio to it would be the budget chosen. The region enumeration does not sample: at "
        "each of its values of s it takes every cancelling line (through the desired gripper "
        "and each obstacle's closest point, where the two behaviours can cancel), cuts it at "
        "the bands' and the field's breakpoints into pieces on which the laws are linear, "
        "solves each piece with C = 0 in closed form and checks every root, breakpoint and "
        "zero interval with the exact numpy laws; as a search it visits the values of s in a "
        "seeded order.",
        "",
        f"Best residual any baseline reached: {d.best_baseline_residual:.3g} "
        "(a deadlock is a zero; every zero is replayed before it counts).",
        "",
        *_enumeration_lines(d.enumeration),
    ]
    return lines


def _bound_lines(r: Verification) -> list[str]:
    """The bound searches: the verdicts with their own runs, then the ARCH-COMP table."""
    lines = [
        "",
        "## Bound-violation searches",
        "",
        "Each property is searched in two loops: "
        + "; ".join(
            f"**{LOOPS[k].title}** ({v.loop})"
            for k, v in next(iter(r.bounds.values())).loops.items()
        )
        + ". Eq. (15) is searched from initial tracking errors up to "
        f"{GRIPPER_OFFSET * 100:g} cm per axis, and its margin is taken over t > 0 (at t = 0 "
        "the bound is the error itself). Beside each verdict stands the margin of the "
        "problem's own run in that loop (one run, not a search; < 0: broken there).",
        "",
        "| property | loop | verdict | worst margin found | the problem's own run in this "
        "loop | own run restarted | search space covered |",
        "|---|---|---|---|---|---|---|",
    ]
    for b in r.bounds.values():
        for key, v in b.loops.items():
            own = v.own_run.margin
            own_text = "n/a" if own is None else f"{own:.3g}" + (" (**broken**)" if own < 0 else "")
            lines.append(
                f"| {b.name} | {LOOPS[key].title} | **{v.verdict}** | {_num(v.worst_margin)} | "
                f"{own_text} | {v.baselines[2].success} | {_cover(v.coverage)} |"
            )
            c = v.counterexample
            if c is not None:
                params, grip = c.parameters, c.gripper
                lines.append(
                    f"| | | replayed margin {c.replayed_margin:.3g} from s = {c.s:.6g}, "
                    f"base ({c.b[0]:.6g}, {c.b[1]:.6g})"
                    + ("" if grip is None else f", gripper ({', '.join(f'{g:.4g}' for g in grip)})")
                    + (
                        f", with {', '.join(f'{k} = {toml_value(x)}' for k, x in params.items())}"
                        if params
                        else ""
                    )
                    + f": `{c.command}` | | | |"
                )
    lines += [
        "",
        "### The searches against the baselines",
        "",
        'Costs and ratios as under "Against random, same prior" above. The baselines draw '
        "as the search's first round does, with no refits: "
        '"random, same prior" from the search\'s own prior (for the obstacle bounds bases '
        f"within {FOCUS_WIDTH * 100:g} cm of the nearest obstacle's R_L, the draws outside "
        "that band free for both; for the others the whole space, so it is uniform random "
        "there), uniform random from the whole space.",
        "",
        *_arch_header("property", "loop"),
    ]
    for b in r.bounds.values():
        for key, v in b.loops.items():
            lines.append(f"| {b.name} | {LOOPS[key].title} | {_arch_row(v.search, v.ratios)} |")
            lines += [f"| | | {_arch_row(m)} |" for m in v.baselines[:2]]
    return lines


def _trap_lines(r: Verification) -> list[str]:
    """The trap searches in each loop: the ARCH-COMP table and the trap found."""
    lines: list[str] = []
    for key, t in r.no_trap.items():
        replayed = LOOPS[key].ideal_hz is None  # (the shooting's own loop: ideal rates)
        lines += [
            "",
            f"## Trap search against the baseline: {LOOPS[key].title}",
            "",
            f"The loop: {t.loop}; {t.seeds} seeds"
            + (f" ({', '.join(others)})." if (others := _other_seeds(t)) else ".")
            + f" The searches' prior: {t.prior}."
            + (
                " Multiple shooting runs on the ideal-rate mirror; each trap it finds there "
                "is replayed in this loop and counts only if trapped here."
                if replayed and t.shooting is not None
                else ""
            ),
            "",
            'Costs and ratios as under "Against random, same prior" above.',
            "",
            *_arch_header(),
        ]
        ratios = dict(zip((m.method for m in (t.search, t.shooting) if m), t.ratios, strict=True))
        for m in t.methods():
            same = ratios.get(m.method)
            lines.append(f"| {_arch_row(m, (same, same))} |")
        if t.counterexample is not None:
            c = t.counterexample
            lines += [
                "",
                f"Trap (replayed): s = {c.s:.6g}, base at ({c.b[0]:.6g}, {c.b[1]:.6g}) m"
                + "".join(f", {k} = {toml_value(v)}" for k, v in c.parameters.items())
                + "; "
                f"the loop advanced the reference {c.progress:.3g} m in 30 s while the "
                f"base moved {c.base_motion:.3g} m.",
                f"Replay it: `{c.command}`",
                "",
                f"Replayed for {c.long_replay_s:g} s (the command above), the stall "
                + (
                    f"ends: a long stall, not a permanent trap. The reference stood still "
                    f"(slower than {STALL_SPEED:g} m/s) for {c.stall_s:.1f} s."
                    if c.ends_within_long_replay
                    else "does not end within that time."
                ),
                "",
                f"Stalls of 30 s found over all seeds and methods: {t.stalls_found}, of "
                f"which {t.stalls_ending} end within {c.long_replay_s:g} s; the longest "
                f"lasts {t.longest_stall_s:.1f} s (the one above).",
            ]
    return lines


def _aim_lines(r: Verification) -> list[str]:
    """Each search's ratio to "random, same prior", and whether the aim is reached."""
    ratios = r.against_same_prior()
    lines = [
        "",
        "## Against random, same prior",
        "",
        f"The aim: each search at least {AIM:g}x cheaper than random sampling from the same "
        "prior, in rollout-equivalents and in seconds (the median cost to the first "
        "counterexample over every seed).",
        "",
        ARCH_NOTE,
        "",
    ]
    if not ratios:
        return [*lines, "Nothing was found by any search or baseline: there is no ratio."]
    lines += ["| where | search | rollouts | seconds | aim reached |", "|---|---|---|---|---|"]
    for where, x in ratios:
        rollouts, seconds = _ratio_cells(x)
        lines.append(
            f"| {where} | {x.method} | {rollouts} | {seconds} | "
            f"{'yes' if x.reaches(AIM) else 'no'} |"
        )
    met = [w for w, x in ratios if x.reaches(AIM)]
    lines += [
        "",
        f"Reached in both units by: {', '.join(met)}."
        if met
        else f"Not reached: no search is {AIM:g}x cheaper than random, same prior, in both units "
        "on this problem.",
    ]
    half = [f"{w} ({x.method})" for w, x in ratios if x.reaches_in_rollouts_only(AIM)]
    if half:
        lines += [
            "",
            f"{AIM:g}x or more in rollout-equivalents but not in seconds: {'; '.join(half)}. "
            "The seconds are each search's share of the closed loops it ran in, by the "
            "simulated time of its rollouts; random's trap rollouts stop once past the "
            "threshold, so each costs a fraction of one run over the whole horizon.",
        ]
    return lines


def _verdict_table(r: Verification) -> list[str]:
    """The report's table of every property's verdict."""
    f, d, qp = r.feasible_path, r.no_deadlock, r.no_qp_trap
    e = d.enumeration
    return [
        "| property | verdict | details |",
        "|---|---|---|",
        f"| feasible path ({f.definition}) | **{f.verdict}** | "
        + (
            f"least free cells {f.least_cells} on a {f.grid_step} m grid"
            if f.failures_s is None
            else "fails for s in [{:.3f}, {:.3f}]".format(*f.failures_s)
        )
        + " |",
        f"| no deadlock: no state with v_b = 0 and C = 0 short of the path's end (the "
        f"equilibria of the reactive laws) | **{d.verdict}** | seeds {len(d.seeds)}, budget "
        f"{d.budget_per_seed} evaluations each; region enumeration: {e.verdict} "
        f"({e.s_samples} values of s); "
        + ("proven: the premises below hold" if e.proven_for_every_s else e.proof)
        + " |",
        *(
            f"| no trap (Theorem 4.3: s_dot never stays 0), {LOOPS[key].title} | "
            f"**{t.verdict}** | searched, not proven: {r.trap_definition}; initial states "
            f"tried in {_cover(t.coverage)} |"
            for key, t in r.no_trap.items()
        ),
        f"| no trap of the QP controller's loop | **{qp.verdict}** | "
        + (
            f"{qp.definition}; least progress fraction {qp.best_score:.3g}; states tried in "
            f"{_cover(qp.coverage)}"
            + (
                ""
                if (plain := qp.without_escape) is None
                else f"; without `[qp] escape` the same searches: {plain.verdict}"
            )
            + " |"
            if qp.search.seeds
            else "not searched |"
        ),
        *(
            [
                f"| no trap of the MPC controller's loop | **{m.verdict}** | {m.definition}; "
                f"least progress fraction {m.best_score:.3g}; small budget |",
                f"| the MPC loop keeps eq. (14) and R_L | **{mb.verdict}** | {mb.method}: "
                f"least eq. (14) margin {mb.worst_band_margin:.3g} m, least clearance over "
                f"R_L {mb.worst_clearance_margin:.3g} m |",
            ]
            if (m := r.no_mpc_trap) is not None and (mb := r.mpc_bounds) is not None
            else [f"| the MPC controller's loop | not run | {cell(r.mpc_not_run or '')} |"]
        ),
    ]


def _deadlock_counterexample(c: DeadlockCounterexample | None) -> list[str]:
    """The deadlock found, replayed (none: no lines)."""
    if c is None:
        return []
    return [
        "",
        "### Counterexample (replayed in the numpy simulator)",
        "",
        f"- s = {c.s:.6g}, base at ({c.b[0]:.6g}, {c.b[1]:.6g}) m, "
        + (
            f"residual {c.residual:.3g}"
            if c.residual is not None
            else f"found by the region enumeration ({c.kind}, {c.region})"
        ),
        f"- replay: {c.progress:.3g} progress in s and {c.base_motion:.3g} m of "
        "base motion over 20 s at ideal rates",
        f"- replay it: `{c.command}`",
    ]


def markdown(r: Verification) -> str:
    """The verification as Markdown: the verdicts, the ratios to the baselines, each
    search's table and counterexample, what is not searched yet."""
    d, qp = r.no_deadlock, r.no_qp_trap
    lines = [
        f"# Verification: `{r.problem}`",
        "",
        f"Written by `mmopt verify {r.source}`; packages "
        + ", ".join(f"{k} {v}" for k, v in r.versions.items())
        + f"; {r.seconds:.1f} s on {r.workers} process{'es' if r.workers > 1 else ''}"
        + (
            f" ({sum(r.search_seconds.values()):.0f} s of searches: "
            + ", ".join(f"{k} {v:.0f} s" for k, v in r.search_seconds.items())
            + ")."
            if r.search_seconds
            else "."
        ),
        "",
    ]
    lines += _verdict_table(r)
    lines += _aim_lines(r)
    lines += _deadlock_lines(d)
    lines += _deadlock_counterexample(d.counterexample)
    lines += _bound_lines(r)
    lines += _trap_lines(r)
    if qp.search.seeds:
        lines += _qp_trap_lines(qp)
    lines += _mpc_lines(r)
    lines += [
        "",
        f"Candidates that failed their replay (not counted): {d.candidates_failing_replay}.",
        "",
        "## Not yet searched",
        "",
        *[f"- {x}" for x in r.not_yet_searched],
        "",
    ]
    return "\n".join(lines)


def _mpc_lines(r: Verification) -> list[str]:
    """The MPC controller's loop: its trap search against random states, its bounds from
    random states; or why it was not run on this robot."""
    lines = ["", "## The MPC controller's loop", ""]
    if r.mpc_not_run is not None:
        return [*lines, f"Not run on this robot: {r.mpc_not_run}."]
    t, b = r.no_mpc_trap, r.mpc_bounds
    if t is None or b is None:
        return []
    lines += [
        "The loop: the problem's rates with the MPC controller (`--controller mpc`) in "
        "place of the laws, rolled out from states inside the QP's obstacle margin (the QP "
        "loop's prior). These are small budgets (an MPC rollout is one loop of a horizon "
        "QP a tick): read a clean verdict as what these rollouts saw, no more. Each has a "
        "positive control in the suite, on infeasible_path: the trap search finds the "
        "MPC's loop stopped short of a path the arm cannot follow, and the bound check "
        "finds R_L broken by an MPC whose base model leaves out the plant's lag.",
        "",
        f"### Traps: {t.definition}",
        *_qp_search_lines(t, "####", False)[:7],
        "",
        f"### Bounds: eq. (14) and R_L, {b.method}",
        "",
        f"Verdict: {b.verdict}. Least eq. (14) margin {b.worst_band_margin:.4g} m, least "
        f"clearance over R_L {b.worst_clearance_margin:.4g} m (each rollout "
        f"{QP_ROLLOUT_HORIZON:g} s at the problem's rates, exact odometry).",
    ]
    if (c := b.counterexample) is not None:
        lines += [
            "",
            f"Broken from s = {c['s']:.6g}, base at ({c['b'][0]:.6g}, {c['b'][1]:.6g}) m: "
            f"eq. (14) margin {c['band_margin']:.3g} m, clearance over R_L "
            f"{c['clearance_margin']:.3g} m. Replay it: `{c['command']}`",
        ]
    return lines


def _qp_trap_lines(qp: QPTrapVerdict) -> list[str]:
    """The QP controller's loop: its searches against the baselines, and its stop; where
    the QP has eq. (6)'s escape, the same searches on the QP without it beside them (the
    positive control)."""
    escape = qp.without_escape is not None
    lines = [
        "",
        "## Trap search of the QP controller's loop",
        "",
        f"The loop: the problem's rates with the QP controller in place of the laws; "
        f"{qp.definition}."
        + (
            " The QP has eq. (6)'s escape (`[qp] escape`): where the reference has stalled "
            "over a base period at an obstacle's barrier, the base is asked along the "
            "obstacle's tangent at kappa V_max at least."
            if escape
            else ""
        ),
        *_qp_search_lines(qp, "###", escape),
    ]
    if qp.without_escape is not None:
        lines += [
            "",
            "### The positive control: the same searches on the QP without the escape",
            "",
            "`[qp] escape = false`, every other setting the problem's: what these searches "
            "find where the escape is not there to leave a stop.",
            *_qp_search_lines(qp.without_escape, "####", False),
        ]
    return lines


def _qp_search_lines(qp: QPTrapVerdict, level: str, escape: bool) -> list[str]:
    """One QP-loop verdict's searches, its stop (replayed) and why it stops."""
    lines = [
        "",
        f"Verdict: {qp.verdict}. States tried in {_cover(qp.coverage)}; least progress "
        f"fraction {qp.best_score:.3g}.",
        "",
        *_arch_header(),
        *(f"| {_arch_row(m)} |" for m in (qp.search, *qp.baselines)),
    ]
    c = qp.counterexample
    if c is not None:
        lines += [
            "",
            f"Stop (replayed): s = {c.s:.6g}, base at ({c.b[0]:.6g}, {c.b[1]:.6g}) m; over "
            f"the replay's last 10 s the reference advanced {c.fraction_of_allowed:.3g} of "
            f"what they allow while the base moved {c.base_motion:.3g} m in all, with "
            f"{c.solver_failures} solver failures.",
            f"Replay it: `{c.command}`",
        ]
    if (w := qp.stop) is not None:
        active = ", ".join(f"{k} ({100 * v:.0f} %)" for k, v in w.active.items()) or "none"
        bounds = ", ".join(f"{k} ({100 * v:.0f} %)" for k, v in w.at_bounds.items()) or "none"
        joints = ", ".join(f"{q:.3g}" for q in w.joints)
        lines += [
            "",
            f"{level} Why it stops",
            "",
            f"Where it stops: s = {w.s:.6g}, the base at ({w.b[0]:.4g}, {w.b[1]:.4g}) m, the "
            f"gripper at rho = {w.rho_gb:.4g} m and d = {w.d_gb:.4g} m from the base, "
            + (
                "no obstacle"
                if w.clearance is None
                else f"the nearest obstacle {w.clearance:.3g} m away"
            )
            + f", the joints at ({joints}) rad.",
            "",
            f"The last second's {w.ticks} QPs of the replay, each solved again: the largest "
            f"s_dot any chose is {w.sdot:.3g} 1/s. Rows active at their optima (share of those "
            f"QPs): {active}. Variables at a bound: {bounds}.",
            "",
            "Progress stops because the QP's optimum sits at s_dot = 0 with these rows active: "
            "moving the reference on would move the gripper's target, and the active rows "
            "leave no direction in which the tracking task and the progress reward together "
            "gain more than they cost, so the one-step QP holds still. It is a boundary "
            "equilibrium of a QP with hard barrier rows (known for control-barrier-function "
            "QPs), "
            + (
                "which the escape does not leave: it acts only where the base is within a "
                "base period's travel of an obstacle's barrier."
                if escape
                else "and this QP has nothing like eq. (6)'s perpendicular escape to leave "
                "it (`[qp] escape` adds it)."
            ),
        ]
    return lines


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
