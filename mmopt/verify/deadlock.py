"""Deadlock search: equilibria of the reactive closed loop short of the path's end.

A deadlock of the paper's controller (Theorem 4.3's negation) is a state where the virtual
vehicle stops (s_dot = 0, i.e. C(r_dgb) = 0: the desired gripper outside (R_min, R_max))
and the base stands still (v_b = 0), with s short of its end; the gripper then settles on
the desired point, so the search takes it there (e = 0). For a path parameter s, such base
positions b are the zeros of

    f(b) = (|v_b(b, s)| / V_max)^2 + C(r_dg(s) - b)^2,

built from the CasADi mirror of the laws and minimised by IPOPT from many starts (half
near the obstacles, half in the band annulus about the desired gripper). A zero below
``ZERO`` is a candidate; it counts only when the exact numpy simulator, started there at
ideal rates, shows it: over ``REPLAY_HORIZON`` the reference moves less than
``REPLAY_PROGRESS`` and the base never gets ``REPLAY_MOTION`` from where it started.

Baselines with the same budget of objective evaluations and fixed seeds: uniform random
sampling of (b, s), and scipy's dual annealing, on the numpy laws; their zeros are replayed
in the same way before they count.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import casadi as ca
import numpy as np

from mmopt import laws
from mmopt.control.reactive import base_law_at, lift
from mmopt.errors import ConfigError
from mmopt.obstacles import PointObstacle, PolygonObstacle, SegmentObstacle
from mmopt.problem import Problem
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Finish, Tick
from mmopt.verify import mirror
from mmopt.verify.results import DeadlockCounterexample, Replay, SearchRun
from mmopt.verify.rollouts import IDEAL_RATES, rollout

ZERO = 1e-14
REPLAY_HORIZON = 20.0
REPLAY_PROGRESS = 1e-6
#: An equilibrium stops the base: over the horizon it may move no more than this [m]. (A
#: state next to the saddle, its cancellation missing the escape's tolerance by a little,
#: creeps at ~1e-9 m/s and leaves eventually: it is no equilibrium and must not count.)
REPLAY_MOTION = 1e-9
REPLAY_HZ = 200.0
#: Equilibria are sought with the desired gripper at most this far beyond R_max [m]: the
#: arm coordination keeps the base near R_max, so states much farther are not visited.
REACH_SLACK = 0.1


def REACH_SLACK_MAX(problem: Problem) -> float:
    """The largest d(r_dgb) searched [m]: R_max + REACH_SLACK."""
    return problem.bands.r_max + REACH_SLACK


def _symbolic_obstacles(b, problem: Problem, at: dict | None = None):
    """Per obstacle, (distance, repulsion) as CasADi expressions of the base position b;
    ``at`` maps a point obstacle's index to a symbolic position replacing its own."""
    v_max = problem.gains.v_max
    out = []
    segments = []
    for k, ob in enumerate(problem.obstacles):
        if isinstance(ob, PointObstacle):
            o = (at or {}).get(k, ob.at)
            r_ob = ca.vertcat(o[0] - b[0], o[1] - b[1], 0.0)
            out.append(
                (mirror._norm(r_ob[:2]), mirror.obstacle_repulsion(r_ob, problem.field, v_max))
            )
        elif isinstance(ob, SegmentObstacle):
            segments.append([(ob.start, ob.end)])
        elif isinstance(ob, PolygonObstacle):  # from outside: its nearest edge
            v = ob.vertices
            segments.append([(v[i], v[(i + 1) % len(v)]) for i in range(len(v))])
    for edges in segments:
        best = None
        for a, c in edges:
            ax, ay, cx, cy = a[0], a[1], c[0], c[1]
            length2 = (cx - ax) ** 2 + (cy - ay) ** 2
            t = ca.fmin(
                ca.fmax(((b[0] - ax) * (cx - ax) + (b[1] - ay) * (cy - ay)) / length2, 0.0), 1.0
            )
            r_ob = ca.vertcat(ax + t * (cx - ax) - b[0], ay + t * (cy - ay) - b[1], 0.0)
            dist = mirror._norm(r_ob[:2])
            rep = mirror.obstacle_repulsion(r_ob, problem.field, v_max)
            best = (
                (dist, rep)
                if best is None
                else (
                    ca.if_else(dist < best[0], dist, best[0]),
                    ca.if_else(dist < best[0], rep, best[1]),
                )
            )
        assert best is not None  # (an obstacle has an edge)
        out.append(best)
    return out


def symbolic_obstacle_behaviour(b, problem: Problem, at: dict | None = None):
    """v_bo (eq. 3-4 under the field's policy) as a CasADi expression of the base b (2,);
    ``at`` as for :func:`_symbolic_obstacles` (obstacle placements as variables)."""
    v_max = problem.gains.v_max
    obs = _symbolic_obstacles(b, problem, at)
    if not obs:
        return ca.DM.zeros(3)
    if problem.field.policy == "nearest":
        dist, v_bo = obs[0]
        for d_k, v_k in obs[1:]:
            v_bo = ca.if_else(d_k < dist, v_k, v_bo)
            dist = ca.fmin(dist, d_k)
        return v_bo
    total = sum((v for _, v in obs), ca.DM.zeros(3))  # capped_sum
    return total * (v_max / ca.fmax(mirror._norm(total), v_max))  # min(1, v_max/|total|)


def residual_function(problem: Problem) -> ca.Function:
    """``f(b, r_dg) -> (f, v_b, C)`` of the module docstring, as a CasADi Function."""
    b = ca.SX.sym("b", 2)
    r_dg = ca.SX.sym("r_dg", 3)
    v_max = problem.gains.v_max
    r_dgb = r_dg - ca.vertcat(b, 0.0)
    v_ba = mirror.arm_coordination(r_dgb, problem.bands, v_max)
    v_bo = symbolic_obstacle_behaviour(b, problem)
    v_b = mirror.arbitrate(v_ba, v_bo, v_max, problem.escape)
    c = mirror.coordination_factor(r_dgb, problem.bands)
    f = ca.dot(v_b, v_b) / v_max**2 + c**2
    return ca.Function(
        "deadlock_residual", [b, r_dg], [f, v_b, c], ["b", "r_dg"], ["f", "v_b", "C"]
    )


def base_command_and_c(
    problem: Problem, b: np.ndarray, r_dg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(v_b, C)`` of the exact numpy laws for bases ``b`` (n, 2) and desired grippers
    ``r_dg`` (n, 3) or (3,), the gripper on the desired point: eq. (1)-(6) and eq. (12)."""
    r_dgb = r_dg - lift(b)
    return base_law_at(problem, r_dg, b).v_b, laws.coordination_factor(r_dgb, problem.bands)


def residual_numpy(problem: Problem, b: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The same residual with the numpy laws, for points b (n, 2) at parameters s (n,)."""
    v_b, c = base_command_and_c(problem, b, problem.path.position(s))
    return np.einsum("ni,ni->n", v_b, v_b) / problem.gains.v_max**2 + c**2


def path_parameters(problem: Problem, s_samples: int, rng: np.random.Generator) -> Iterator[float]:
    """The path parameters a deadlock search visits: ``s_samples`` evenly from the start to
    just short of the end, in a random order, then uniform draws over the same interval for
    as long as its budget lasts (so that the budget is the work it does, whatever the
    grid)."""
    lo, hi = problem.s_start, problem.path.s_end
    yield from rng.permutation(np.linspace(lo, hi, s_samples, endpoint=False)).tolist()
    while True:
        yield float(rng.uniform(lo, hi))


def _starts(problem: Problem, s: float, n: int, rng: np.random.Generator) -> np.ndarray:
    r_dg = problem.path.position(s)
    starts = []
    centres = [ob.outline().mean(axis=0) for ob in problem.obstacles]
    for k in range(n):
        if centres and k % 2 == 0:
            c = centres[(k // 2) % len(centres)]
            radius = problem.field.r_u * math.sqrt(rng.uniform())
        else:
            c = r_dg[:2]
            radius = rng.uniform(problem.bands.r_min, problem.bands.r_max + problem.field.r_l)
        angle = rng.uniform(0, 2 * math.pi)
        starts.append(c + radius * np.array([math.cos(angle), math.sin(angle)]))
    return np.array(starts)


def replay(problem: Problem, b: np.ndarray, s: float, whole: bool = False) -> Replay:
    """Run the exact numpy simulator from base ``b`` at path parameter ``s`` (gripper on the
    desired point, ideal rates, ideal arm: the laws' closed loop as the theorems state it);
    how far the reference and the base moved.

    A deadlock keeps the reference within ``REPLAY_PROGRESS`` and the base within
    ``REPLAY_MOTION`` of their starts over the whole ``REPLAY_HORIZON``; once either has
    left, the state is no deadlock whatever follows, and the run stops there
    (``seconds`` says when; the progress and motion are then those so far), unless
    ``whole`` asks for the whole horizon (``mmopt replay`` does). A deadlock runs it whole.
    """
    return replays(problem, np.asarray(b, dtype=float)[None, :], np.array([s]), whole)[0]


def replays(problem: Problem, b: np.ndarray, s: np.ndarray, whole: bool = False) -> list[Replay]:
    """:func:`replay` of N starts at once, bases ``b`` (N, 2) at path parameters ``s``
    (N,): one closed loop of N cases, each leaving it when it has left its start (unless
    ``whole``); each case's record is the one its own replay gives (the laws are the same
    arithmetic case by case)."""
    b, s = np.asarray(b, dtype=float).reshape(-1, 2), np.asarray(s, dtype=float).reshape(-1)
    if not len(s):
        return []
    last = _Last(b, s)

    def left(tick: Tick) -> np.ndarray:  # (after the observers: ``last`` has this tick)
        i = tick.idx
        return (last.s[i] - s[i] >= REPLAY_PROGRESS) | (last.farthest[i] >= REPLAY_MOTION)

    until = None if whole else left
    cases = CaseStack.repeat(problem, len(s))
    end = rollout(cases, IDEAL_RATES, s, b, REPLAY_HORIZON, [last], until=until, hz=REPLAY_HZ)
    if not end.reachable.all():
        k = int(np.argmin(end.reachable))
        raise ConfigError(
            "start", np.round(end.r_gb0[k], 4).tolist(), "a gripper start the arm can reach"
        )
    records = []
    for k in range(len(s)):
        progress = float(last.s[k] - s[k])
        bk, farthest = b[k], float(last.farthest[k])
        records.append(
            Replay(
                progress=progress,
                base_motion=float(np.hypot(*(last.b[k] - bk))),
                base_farthest=farthest,
                seconds=float(last.t[k]),
                confirmed=progress < REPLAY_PROGRESS and farthest < REPLAY_MOTION,
                command=f"mmopt replay {problem.source or problem.name} "
                f"--base {bk[0]:.17g} {bk[1]:.17g} --s {s[k]:.17g}",
            )
        )
    return records


class _Last:
    """N rollouts' path parameters (N,) and bases (N, 2) at their last arm tick (the
    trace's last row), when it was [s], and each base's farthest from its start so far [m]."""

    def __init__(self, b: np.ndarray, s: np.ndarray) -> None:
        self.start = b.copy()
        self.s, self.b = s.copy(), b.copy()
        self.t, self.farthest = np.zeros(len(s)), np.zeros(len(s))

    def tick(self, tick: Tick) -> None:
        i = tick.idx
        self.s[i], self.b[i], self.t[i] = tick.s, tick.b, tick.t
        d = self.b[i] - self.start[i]
        self.farthest[i] = np.maximum(self.farthest[i], np.hypot(d[:, 0], d[:, 1]))

    def finish(self, finish: Finish) -> None:
        pass


def search_equilibria(
    problem: Problem, budget: int = 4000, seed: int = 0, s_samples: int = 24, starts: int = 8
) -> SearchRun[DeadlockCounterexample]:
    """Multistart IPOPT for deadlock equilibria, ``starts`` starts at each path parameter
    of :func:`path_parameters`, until the ``budget`` of objective evaluations is spent or
    five zeros are found. Returns candidates, confirmed counterexamples and the cost."""
    f = residual_function(problem)
    b = ca.SX.sym("b", 2)
    p = ca.SX.sym("p", 3)
    r_dgb = p - ca.vertcat(b, 0.0)
    solver = ca.nlpsol(
        "deadlock",
        "ipopt",
        {"x": b, "p": p, "f": f(b, p)[0], "g": ca.dot(r_dgb, r_dgb)},
        {
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "max_iter": 60,
                "tol": 1e-16,
                "acceptable_tol": 1e-16,
                "sb": "yes",
            },
        },
    )
    rng = np.random.default_rng(seed)
    evaluations, found = 0, []
    t0 = time.perf_counter()
    for s in path_parameters(problem, s_samples, rng):
        r_dg = problem.path.position(s)
        for x0 in _starts(problem, s, starts, rng):
            sol = solver(x0=x0, p=r_dg, ubg=REACH_SLACK_MAX(problem) ** 2)
            evaluations += int(solver.stats().get("n_call_nlp_f", 0)) or 1
            value = float(sol["f"])
            if value < ZERO:
                bx = np.array(sol["x"]).ravel()
                found.append((float(s), bx, value, evaluations, time.perf_counter() - t0))
            if evaluations >= budget:
                break
        if evaluations >= budget or len(found) >= 5:
            break
    chosen = found[:5]  # their replays in one closed loop
    reps = replays(problem, np.array([c[1] for c in chosen]), np.array([c[0] for c in chosen]))
    candidates = [
        DeadlockCounterexample(
            s=s, b=(b[0], b[1]), residual=value, evaluations=n, at_seconds=at, replay=rep
        )
        for (s, b, value, n, at), rep in zip(chosen, reps, strict=True)
    ]
    method = "multistart IPOPT on the CasADi mirror"
    return search_run(method, evaluations, t0, seed, candidates)


def search_run(
    method: str,
    evaluations: int,
    t0: float,
    seed: int,
    candidates: list[DeadlockCounterexample],
) -> SearchRun[DeadlockCounterexample]:
    """A deadlock search's run: its cost (``evaluations``, and the seconds since ``t0``),
    the zeros it found, each replayed (``candidates``), and those their replay confirms
    (each carries the evaluations and the seconds, ``at_seconds``, spent when it was
    found)."""
    confirmed = tuple(c for c in candidates if c.confirmed)
    first = confirmed[0] if confirmed else None
    return SearchRun(
        method=method,
        seed=seed,
        evaluations=evaluations,
        seconds=time.perf_counter() - t0,
        counterexamples=confirmed,
        candidates=tuple(candidates),
        first_evaluations=None if first is None else first.evaluations,
        first_seconds=None if first is None else first.at_seconds,
    )


def _box(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    dg = problem.path.position(np.linspace(0, problem.path.s_end, 200))
    pad = problem.bands.r_max + problem.field.r_u
    lo = np.r_[dg[:, :2].min(axis=0) - pad, problem.s_start]
    hi = np.r_[dg[:, :2].max(axis=0) + pad, problem.path.s_end]
    return lo, hi


def baseline_random(
    problem: Problem, budget: int = 4000, seed: int = 0
) -> SearchRun[DeadlockCounterexample]:
    """Uniform random sampling of (b, s) over the search box, on the numpy laws."""
    t0 = time.perf_counter()
    lo, hi = _box(problem)
    x = np.random.default_rng(seed).uniform(lo, hi, (budget, 3))
    values = residual_numpy(problem, x[:, :2], x[:, 2])
    hits = np.flatnonzero(values < ZERO)
    seconds = time.perf_counter() - t0
    first = int(hits[0]) + 1 if len(hits) else None
    return SearchRun(
        method="uniform random sampling",
        seed=seed,
        evaluations=budget,
        seconds=seconds,
        best=float(values.min()),
        first_evaluations=first,
        # the samples' evaluation is one array: charged up to the first, in proportion
        first_seconds=None if first is None else seconds * first / budget,
    )


def baseline_annealing(
    problem: Problem, budget: int = 4000, seed: int = 0
) -> SearchRun[DeadlockCounterexample]:
    """scipy's dual annealing on (b, s), on the numpy laws, with the same budget of
    evaluations (its iteration limit raised so that the budget, not the iterations, ends it)."""
    from scipy.optimize import dual_annealing

    t0 = time.perf_counter()
    lo, hi = _box(problem)
    count = {"n": 0}
    hits: list[tuple[int, np.ndarray, float]] = []

    def objective(x: np.ndarray) -> float:
        count["n"] += 1
        value = float(residual_numpy(problem, x[None, :2], np.array([x[2]]))[0])
        if value < ZERO and len(hits) < 5:
            hits.append((count["n"], x.copy(), time.perf_counter() - t0))
        return value

    bounds = list(zip(lo, hi, strict=True))  # its iterations as many as the budget: it is spent
    res = dual_annealing(objective, bounds, maxiter=budget, maxfun=budget, seed=seed)
    first = next((h for h in hits if replay(problem, h[1][:2], h[1][2]).confirmed), None)
    return SearchRun(
        method="dual annealing (scipy)",
        seed=seed,
        evaluations=count["n"],
        seconds=time.perf_counter() - t0,
        best=float(res.fun),
        first_evaluations=None if first is None else first[0],
        first_seconds=None if first is None else first[2],
    )
