"""Trap search by multiple shooting: minimise the progress s(T) - s(0) with IPOPT.

The decision variables are the closed loop's state ``z = (s, b_x, b_y, g_x, g_y, g_z)`` at
``nodes + 1`` shooting nodes over the horizon T; between nodes the state follows the
discretised closed loop at ideal rates (:data:`mmopt.verify.rollouts.IDEAL_RATES`: the
same Euler steps of ``STEP``, the CasADi mirror of the laws, :mod:`mmopt.verify.mirror`),
imposed as equality constraints. The initial node is constrained as the trap search's
states are: the gripper on the desired point, the base in the band annulus about it
(R_min <= rho <= R_max) and outside every point obstacle's R_L. The desired path enters as
a CasADi B-spline interpolant of the path sampled on a fine grid (exact for the path's own
values at the grid, C2 between).

IPOPT starts from a run of that loop from a random admissible state (a feasible
trajectory), one start per restart, seeded. The loop is piecewise smooth (clips and
switches), so IPOPT finds local minima on its plateaus; every solution's initial state is
replayed in the closed loop at ideal rates (:func:`mmopt.verify.trap.replay`) and counts
only if trapped there. The cost is counted in rollout-equivalents, the rollout searches'
unit (one evaluation of the loop over the whole horizon): every evaluation of the
constraints (the horizon's intervals) and of their Jacobian that CasADi's statistics report
(``n_call_nlp_g``, ``n_call_nlp_jac_g``), plus the rollout that built each start's initial
guess, plus one for each start drawn that is not admissible (as the random baseline counts
its draws); a Jacobian costs more than a rollout, which the wall-clock seconds beside show.

The same shooting searches the problem's own loop (:data:`~mmopt.verify.rollouts.PAPER_RATES`)
as a model of it (:func:`search_traps_shooting_in`): a trap of the mirror counts there only
if a run at the problem's rates from its initial state is trapped too.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np

from mmopt.errors import ConfigError
from mmopt.obstacles import PointObstacle
from mmopt.problem import Problem
from mmopt.ranges import moved_obstacle
from mmopt.sim.batch import simulate_batch
from mmopt.verify import mirror
from mmopt.verify.deadlock import symbolic_obstacle_behaviour
from mmopt.verify.results import SearchRun, Stall
from mmopt.verify.rollouts import IDEAL_RATES, PAPER_RATES, Loop, start_problem
from mmopt.verify.search import _sample
from mmopt.verify.states import admissible, in_band, states
from mmopt.verify.trap import HORIZON, STEP, TRAP_FRACTION, replay, score

#: Shooting nodes over the horizon.
NODES = 15
#: IPOPT iterations per start.
MAX_ITER = 60
#: IPOPT's Hessian: quasi-Newton (L-BFGS). The exact Hessian of the loop over the horizon
#: is most of an exact iteration's cost, and on the plateaus of a piecewise smooth loop it
#: buys no better steps.
HESSIAN = "limited-memory"


def _path_functions(problem: Problem) -> tuple[ca.Function, ca.Function]:
    """r_dg(s) and r'_dg(s) as CasADi functions (B-spline interpolants of the sampled path)."""
    s = np.linspace(0.0, problem.path.s_end, 801)
    pos = problem.path.position(s)
    der = problem.path.derivative(s)
    out = []
    for name, values in (("r_dg", pos), ("dr_ds", der)):
        parts = [ca.interpolant(f"{name}{k}", "bspline", [s], values[:, k]) for k in range(3)]
        x = ca.MX.sym("s")
        out.append(ca.Function(name, [x], [ca.vertcat(*(p(x) for p in parts))]))
    return out[0], out[1]


def placements(problem: Problem) -> list[tuple[int, Any]]:
    """The point obstacles whose placement the problem's ``[verify] ranges`` let vary, with
    their ranges: ``(obstacle index, Range)``."""
    out = []
    for r in problem.verify_ranges:
        if (k := moved_obstacle(r.field)) is not None:
            out.append((k, r))
    return out


def interval_function(problem: Problem, steps: int, compiled: bool = True) -> ca.Function:
    """One shooting interval: ``steps`` Euler steps of the loop, ``(z, P) -> z`` (6,), with
    ``P`` the placements of :func:`placements` (2 per obstacle, empty without); the step
    compiled (:func:`_compiled`) unless ``compiled`` is False."""
    p = problem
    r_dg_f, dr_f = _path_functions(p)
    gamma = p.gains.gamma_continuous(p.rates.arm_hz)
    blend = -math.expm1(-gamma * STEP)
    v_max, v0 = p.gains.v_max, p.peak_nominal_speed()
    placed = placements(p)
    z = ca.MX.sym("z", 6)
    P = ca.MX.sym("P", 2 * len(placed))
    at = {k: P[2 * i : 2 * i + 2] for i, (k, _) in enumerate(placed)}
    s, b, g = z[0], z[1:3], z[3:6]
    r_dg = r_dg_f(s)
    r_dgb = r_dg - ca.vertcat(b, 0.0)
    v_ba = mirror.arm_coordination(r_dgb, p.bands, v_max)
    v_bo = symbolic_obstacle_behaviour(b, p, at)
    v_b = mirror.arbitrate(v_ba, v_bo, v_max, p.escape)
    sdot = mirror.reference_rate(dr_f(s), r_dg - g, r_dgb, p.bands, v0)
    s_next = ca.fmin(s + sdot * STEP, p.path.s_end)
    g_next = g + blend * (r_dg_f(s_next) - g)
    b_next = b + v_b[:2] * STEP
    one = ca.Function("step", [z, P], [ca.vertcat(s_next, b_next, g_next)]).expand()
    one = _compiled(one) if compiled else one
    many = one.fold(steps)  # (z, [P P ... P]) -> z after the steps
    return ca.Function("interval", [z, P], [many(z, ca.repmat(P, 1, steps))])


def _compiled(step: ca.Function) -> ca.Function:
    """``step`` compiled to machine code (CasADi's JIT through the shell's C compiler: a
    fraction of a second for one step, where the whole NLP would take minutes), or as it
    is where no compiler works; the iterates are the expanded NLP's (``mmopt bench``
    times one iteration of each)."""
    z, P = ca.SX.sym("z", step.size1_in(0)), ca.SX.sym("P", step.size1_in(1))
    options: dict[str, Any] = {
        "jit": True,
        "compiler": "shell",
        "jit_options": {"flags": ["-O1"], "verbose": False, "directory": tempfile.gettempdir()},
    }
    try:
        compiled = ca.Function("step_compiled", [z, P], [step(z, P)], options)
        compiled(np.zeros(z.numel()), np.zeros(P.numel()))  # compiles now, or fails here
    except RuntimeError:
        return step
    return compiled


def _initial_guesses(
    starts: Sequence[tuple[Problem, np.ndarray]], nodes: int, steps: int
) -> list[np.ndarray]:
    """A feasible trajectory (6, nodes + 1) from each start ``(problem, x0 (3,))``: the
    closed loop at ideal rates from x0 (:mod:`mmopt.verify.rollouts`; the starts' runs in
    one closed loop, each the run it is alone), its state every ``steps`` ticks (the last
    state held where the run ends at the path's end)."""
    runs = []
    for problem, x0 in starts:
        s, b = states(problem, x0[None])
        runs.append(start_problem(problem, IDEAL_RATES, float(s[0]), b[0], nodes * steps * STEP))
    out = []
    for trace in simulate_batch(runs, metrics=False, record=True).traces:
        rows = trace.frame[["s", "b_x", "b_y", "g_x", "g_y", "g_z"]].to_numpy()
        at = np.minimum(np.arange(nodes + 1) * steps, len(rows) - 1)
        out.append(rows[at].T)
    return out


#: The shooting's starts drawn, and their initial guesses run, this many at a time.
GUESS_BATCH = 8


def _starts(
    problem: Problem, nlp: ShootingNLP, rng: np.random.Generator
) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
    """The shooting's starts in the order they are drawn from ``rng``: ``(the obstacle
    placements, the initial guess)``, the guess None where the start is not admissible.
    They are drawn :data:`GUESS_BATCH` at a time, the admissible ones' initial guesses run
    together (:func:`_initial_guesses`): the same starts and guesses as one at a time
    (nothing else draws from ``rng``)."""
    n_z = 6 * (nlp.nodes + 1)
    while True:
        drawn = []
        for _ in range(GUESS_BATCH):
            x0 = _sample(problem, 1, rng)
            placed0 = rng.uniform(nlp.lbx[n_z:], nlp.ubx[n_z:]) if nlp.placed else np.zeros(0)
            start = _placed_problem(problem, nlp, placed0)
            ok = bool(admissible(start, *states(start, x0))[0])
            drawn.append((x0, placed0, start if ok else None))
        kept = [(one, x0[0]) for x0, _, one in drawn if one is not None]
        guesses = iter(_initial_guesses(kept, nlp.nodes, nlp.steps))
        for _, placed0, one in drawn:
            yield placed0, None if one is None else next(guesses)


@dataclass(frozen=True)
class ShootingNLP:
    """The multiple-shooting problem of one verification problem, built once: IPOPT on
    ``x = (vec(Z), P)`` (Z the (6, nodes + 1) node states, P the obstacle placements of
    :func:`placements`), with its bounds."""

    solver: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    nodes: int
    steps: int
    placed: tuple[tuple[int, Any], ...]


def build_shooting(
    problem: Problem, nodes: int = NODES, horizon: float = HORIZON, compiled: bool = True
) -> ShootingNLP:
    """The NLP of the module docstring: continuity between nodes, the initial node as the
    trap search's states (gripper on the desired point, base in the band annulus and
    outside every point obstacle's R_L), the placements within their ranges, progress
    ``s(T) - s(0)`` minimised. ``compiled`` False: the whole NLP expanded for CasADi's
    virtual machine instead of calling the compiled step (the bench's baseline)."""
    p = problem
    steps = max(1, round(horizon / nodes / STEP))
    F = interval_function(p, steps, compiled)
    r_dg_f, _ = _path_functions(p)
    placed = tuple(placements(p))
    Z = ca.MX.sym("Z", 6, nodes + 1)
    P = ca.MX.sym("P", 2 * len(placed))
    at = {k: P[2 * i : 2 * i + 2] for i, (k, _) in enumerate(placed)}
    s_0, b_0, g_0 = Z[0, 0], Z[1:3, 0], Z[3:6, 0]
    rel = r_dg_f(s_0)[:2] - b_0
    points = {k: ob for k, ob in enumerate(p.obstacles) if isinstance(ob, PointObstacle)}
    g = [Z[:, k + 1] - F(Z[:, k], P) for k in range(nodes)]
    g += [g_0 - r_dg_f(s_0), ca.dot(rel, rel)]
    g += [ca.sumsqr(b_0 - at.get(k, ca.DM(ob.at))) for k, ob in points.items()]
    equal = 6 * nodes + 3
    lbg = np.r_[np.zeros(equal), p.bands.r_min**2, np.full(len(points), p.field.r_l**2)]
    ubg = np.r_[np.zeros(equal), p.bands.r_max**2, np.full(len(points), np.inf)]
    lbx, ubx = np.full((6, nodes + 1), -np.inf), np.full((6, nodes + 1), np.inf)
    lbx[0, 0], ubx[0, 0] = p.s_start, p.path.s_end
    low = [v for _, r in placed for v in r.low]
    high = [v for _, r in placed for v in r.high]
    solver = ca.nlpsol(
        "shooting",
        "ipopt",
        {"x": ca.vertcat(ca.vec(Z), P), "f": Z[0, nodes] - s_0, "g": ca.vertcat(*g)},
        {
            "print_time": False,
            "expand": not compiled,  # (compiled: the intervals call the compiled step)
            "error_on_fail": False,
            "ipopt": {
                "print_level": 0,
                "max_iter": MAX_ITER,
                "sb": "yes",
                "tol": 1e-8,
                "hessian_approximation": HESSIAN,
            },
        },
    )
    return ShootingNLP(
        solver,
        lbg,
        ubg,
        np.r_[lbx.ravel(order="F"), low],
        np.r_[ubx.ravel(order="F"), high],
        nodes,
        steps,
        placed,
    )


def _placed_problem(problem: Problem, nlp: ShootingNLP, values: np.ndarray) -> Problem:
    """``problem`` with the placements ``values`` (2 per placed obstacle) set."""
    placed = {r.field: values[2 * i : 2 * i + 2].tolist() for i, (_, r) in enumerate(nlp.placed)}
    return problem.with_values(placed)


#: The NLPs built in this process, by problem (its data, :meth:`Problem.to_data`): the
#: seeds of one problem run in one worker build its NLP once.
_BUILT: dict[str, ShootingNLP] = {}


def shooting_nlp(problem: Problem) -> ShootingNLP:
    """The problem's :func:`build_shooting`, built once per process."""
    key = json.dumps(problem.to_data(), sort_keys=True, default=str)
    if key not in _BUILT:
        _BUILT[key] = build_shooting(problem)
    return _BUILT[key]


def rollout_equivalents(stats: dict[str, Any]) -> int:
    """One IPOPT solve's cost in rollout-equivalents (module docstring), from its
    statistics: its evaluations of the constraints and of their Jacobian, and the rollout
    that built its initial guess."""
    return int(stats.get("n_call_nlp_g", 0)) + int(stats.get("n_call_nlp_jac_g", 0)) + 1


#: The shooting's method, by the loop its candidates are replayed in.
METHOD = {
    IDEAL_RATES.key: "multiple shooting (IPOPT on the CasADi mirror)",
    PAPER_RATES.key: "multiple shooting on the ideal-rate mirror, replayed at the problem's rates",
}


def search_traps_shooting(
    problem: Problem,
    budget: int = 3000,
    seed: int = 0,
    nlp: ShootingNLP | None = None,
) -> SearchRun[Stall]:
    """Multiple-shooting trap search (module docstring), restarted until ``budget``
    rollout-equivalents are spent or a trap is confirmed at ideal rates, over
    initial states
    and the obstacle placements the problem's ``[verify] ranges`` allow. ``nlp`` is the
    problem's :func:`build_shooting` (default: :func:`shooting_nlp`, built once per
    process)."""
    return search_traps_shooting_in(problem, (IDEAL_RATES,), budget, seed, nlp)[IDEAL_RATES.key]


def search_traps_shooting_in(
    problem: Problem,
    loops: Sequence[Loop],
    budget: int = 3000,
    seed: int = 0,
    nlp: ShootingNLP | None = None,
) -> dict[str, SearchRun[Stall]]:
    """:func:`search_traps_shooting` for a trap of each of ``loops`` (the first the
    mirror's own, ideal rates), by loop key: the shooting runs on the ideal-rate mirror
    whatever the loop, and each candidate (a solution trapped in the mirror) is replayed in
    every loop that has no trap yet, so that one shooting serves them all. It stops as
    :func:`search_traps_shooting` does, once the first loop has a trap or the budget is
    spent (its result is that function's); another loop's result is what the search had
    spent, and found, when its trap came. A trap of the mirror that the problem's rates
    keep (their replay is a run of that loop, its IK, servo and multi-rate schedule) is
    one of the problem's loop."""
    if not loops or loops[0] != IDEAL_RATES:
        raise ValueError("search_traps_shooting_in: the first loop must be IDEAL_RATES")
    p = problem
    nlp = shooting_nlp(p) if nlp is None else nlp
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    used, iterations, best = 0, 0, math.inf
    out: dict[str, SearchRun[Stall]] = {}

    def result(loop: Loop, found: Stall | None) -> SearchRun[Stall]:
        seconds = time.perf_counter() - t0
        more = {"best": best if math.isfinite(best) else None, "iterations": iterations}
        return SearchRun.stopping_at(METHOD[loop.key], seed, used, seconds, found, **more)

    drawn = _starts(p, nlp, rng)
    while used < budget and loops[0].key not in out:
        placed0, guess = next(drawn)
        if guess is None:  # not admissible
            used += 1
            continue
        z, case, stats = _solve(p, nlp, guess, placed0)
        iterations += int(stats["iter_count"])
        used += rollout_equivalents(stats)
        s_start, b_start = float(np.clip(z[0, 0], p.s_start, p.path.s_end)), z[1:3, 0]
        s_b = (np.array([s_start]), b_start[None])
        if (
            s_start >= p.path.s_end - 1e-6
            or not admissible(case, *s_b)[0]
            or not in_band(case, *s_b)[0]
        ):  # at the path's end (IPOPT's bound tolerance), or not a valid start (an
            continue  # iterate short of convergence may leave the band annulus)
        progress = float(z[0, -1] - z[0, 0])
        fraction = float(score(p, np.array([s_start]), np.array([max(progress, 0.0)]))[0])
        best = min(best, fraction)
        if fraction >= TRAP_FRACTION:
            continue
        for loop in loops:
            if loop.key not in out:
                found = _trapped_in(loop, case, nlp, s_start, b_start, progress)
                if found is not None:
                    out[loop.key] = result(loop, replace(found, evaluations=used))
    return {loop.key: out.get(loop.key) or result(loop, None) for loop in loops}


def _solve(
    problem: Problem, nlp: ShootingNLP, guess: np.ndarray, placed0: np.ndarray
) -> tuple[np.ndarray, Problem, dict[str, Any]]:
    """One IPOPT solve from ``guess`` (6, nodes + 1) and the placements ``placed0``: the
    node states (6, nodes + 1), the problem with the placements it ended at (clipped to
    their ranges), and IPOPT's statistics. Short of convergence within MAX_ITER, the last
    iterate is taken all the same."""
    n_z = 6 * (nlp.nodes + 1)
    x0 = np.r_[guess.ravel(order="F"), placed0]
    sol = nlp.solver(x0=x0, lbg=nlp.lbg, ubg=nlp.ubg, lbx=nlp.lbx, ubx=nlp.ubx)
    x = np.array(sol["x"]).ravel()
    z = x[:n_z].reshape(6, nlp.nodes + 1, order="F")
    case = _placed_problem(problem, nlp, np.clip(x[n_z:], nlp.lbx[n_z:], nlp.ubx[n_z:]))
    return z, case, nlp.solver.stats()


def _trapped_in(
    loop: Loop, case: Problem, nlp: ShootingNLP, s: float, b: np.ndarray, progress: float
) -> Stall | None:
    """A trap of the mirror from (s, b) replayed in ``loop`` (:func:`~.trap.replay`): its
    record if trapped there too, None if not (or if the loop's arm cannot take the start:
    not a state the loop can be in)."""
    try:
        rep = replay(case, loop, s, b)
    except ConfigError:
        return None
    if not rep.confirmed:
        return None
    placed = {r.field: case.obstacles[k] for k, r in nlp.placed}
    parameters = {f: list(ob.at) for f, ob in placed.items() if isinstance(ob, PointObstacle)}
    return Stall(s=s, b=(b[0], b[1]), parameters=parameters, search_progress=progress, replay=rep)
