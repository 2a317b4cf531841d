"""Deadlock search by enumerating the laws' regions.

Eq. (2), (4) and (12) are piecewise linear in the distances they read: the arm coordination's
gain in rho (the lower bands) or d (the upper bands), the repulsion's gain in the obstacle's
distance, C in rho and d. A deadlock (``v_b = 0`` and ``C = 0`` with the gripper on the
desired point, see :mod:`mmopt.verify.deadlock`) needs the two behaviours to cancel, and
both are radial: ``v_ba`` along the line from the base to the desired gripper, ``v_bo``
along the line from the obstacle's closest point to the base. They cancel, with both
non-zero, only where the base lies on the line through the desired gripper (its horizontal
projection ``g``) and that closest point ``o``. On that line, ``b = o + mu u`` with
``u = (g - o)/|g - o|``, every law is a function of the single unknown ``mu``, and the
breakpoints of the bands and of the field cut it into pieces on which

    h(mu) = sign(D - mu) g_a + sign(mu) g_o          (D = |g - o|)

and ``v_b = V_max h u / 2`` under eq. (5). Only pieces where C = 0 can hold a deadlock; the
others are counted and skipped (there the virtual vehicle moves). Where C = 0 the arm's gain
is saturated or on the lower ramp (the upper ramp ends at R_UA < R_max), linear in
``rho = |D - mu|``, and the repulsion's gain is linear in ``|mu|``: on each piece h is
``alpha + beta mu``, a linear equation solved in closed form (no root, one root, or zero on
the whole piece: an interval of equilibria). The remaining case, both behaviours zero,
needs g_a = 0 with C = 0: the circle rho = R_LG where d >= R_max, which exists only above
the height restriction. Every candidate is then evaluated with the exact numpy laws (all
obstacles, the field's policy, eq. (6)'s escape): it counts as an equilibrium only if the
laws give ``|v_b| <= EQUILIBRIUM_TOL * V_max`` and C = 0 there, and as a counterexample only
when the simulator's replay shows it (:func:`mmopt.verify.deadlock.replay`).

What the enumeration does not cover, and says so: equilibria where two obstacles' fields act
at once (the capped-sum policy; under it the repulsion need not be radial from one point),
and bases inside a polygon. Where the height restriction holds and the escape is on, every
C = 0 region has ``|v_ba| = V_max`` and any zero of eq. (5) there meets eq. (6)'s condition
exactly, so those equilibria cannot exist whatever the obstacles; the result records
whether that argument applies (``saturated_argument``).

The enumeration is exact in the base position at each of ``s_samples`` path parameters.
Between them it proves nothing by itself; the saturated-gain argument, where it applies
along the whole path, does (:func:`every_s_proof`): the path's largest |z| is exact for
every kind of path (``Path.max_abs_z``), so "below the height restriction" holds for every
s in [0, s_end], and with it "no deadlock" for every s, whatever the obstacles.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from mmopt.obstacles import PointObstacle, PolygonObstacle, SegmentObstacle
from mmopt.problem import Problem
from mmopt.verify.deadlock import (
    base_command_and_c,
    path_parameters,
    replay,
    replays,
    search_run,
)
from mmopt.verify.results import DeadlockCounterexample, Enumeration, SearchRun, Verdict

#: A candidate is an equilibrium when the exact laws give |v_b| below this fraction of V_max.
EQUILIBRIUM_TOL = 1e-12
#: Points checked inside a piece on which h vanishes identically (an interval of equilibria).
INTERVAL_CHECKS = (0.1, 0.3, 0.5, 0.7, 0.9)
#: Points checked on the circle rho = R_LG.
CIRCLE_POINTS = 64


@dataclass(frozen=True)
class Equilibrium:
    """A deadlock the enumeration found, as the exact numpy laws confirm it.

    Attributes:
        s: Path parameter.
        b: Base position (2,) [m] (an interval's or arc's midpoint).
        kind: ``"point"`` (a root of a piece), ``"interval"`` (a piece on which h vanishes),
            ``"boundary"`` (a breakpoint) or ``"circle"`` (rho = R_LG, no repulsion).
        region: The pieces' names, e.g. ``"U_sat/O_in"``.
        extent: For an interval, its end points ((2,), (2,)) [m]; else None.
        speed: |v_b| / V_max from the exact laws at ``b``.
        feature: Which obstacle point the line passes through (``"obstacles[0]"``,
            ``"obstacles[1].foot"``, ...; ``""`` for the circle).
    """

    s: float
    b: tuple[float, float]
    kind: str
    region: str
    extent: tuple[tuple[float, float], tuple[float, float]] | None
    speed: float
    feature: str


#: The deadlocks an enumeration keeps as records, besides the first of each kind and region
#: (the rest are counted): at a million values of s a faulty problem's are millions.
KEPT = 10_000


@dataclass
class RegionEnumeration:
    """What the enumeration examined and found: ``found`` deadlocks, ``by_region`` of them
    by kind and region, the first :data:`KEPT` of them and the first of each kind and
    region as records (``deadlocks``)."""

    s_samples: int
    lines: int = 0
    pieces: int = 0
    pieces_c_zero: int = 0
    candidates: int = 0
    found: int = 0
    by_region: dict[str, int] = field(default_factory=dict)
    deadlocks: list[Equilibrium] = field(default_factory=list)
    not_covered: list[str] = field(default_factory=list)
    saturated_argument: bool = False
    seconds: float = 0.0

    def add(self, d: Equilibrium) -> None:
        """Count the deadlock ``d``, and keep it if it is among the first."""
        key = f"{d.kind} {d.region}"
        first = key not in self.by_region
        self.by_region[key] = self.by_region.get(key, 0) + 1
        self.found += 1
        if first or len(self.deadlocks) < KEPT:
            self.deadlocks.append(d)


def _features(problem: Problem, g: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The obstacle points a cancelling line can pass through, for desired gripper ``g``."""
    out = []
    for k, ob in enumerate(problem.obstacles):
        name = f"obstacles[{k}]"
        if isinstance(ob, PointObstacle):
            out.append((name, np.asarray(ob.at, dtype=float)))
            continue
        if isinstance(ob, SegmentObstacle):
            edges = [(np.asarray(ob.start), np.asarray(ob.end))]
        elif isinstance(ob, PolygonObstacle):
            v = np.asarray(ob.vertices)
            edges = [(v[i], v[(i + 1) % len(v)]) for i in range(len(v))]
        else:  # pragma: no cover - every obstacle kind is listed above
            raise TypeError(f"unknown obstacle {ob!r}")
        for i, (a, c) in enumerate(edges):
            edge = name if len(edges) == 1 else f"{name}.edge{i}"
            out.append((f"{edge}.start", a))
            t = float(np.dot(g - a, c - a) / np.dot(c - a, c - a))
            if 0.0 < t < 1.0:  # the perpendicular from g meets the edge: its foot
                out.append((f"{edge}.foot", a + t * (c - a)))
        if isinstance(ob, SegmentObstacle):
            out.append((f"{name}.end", np.asarray(ob.end)))
    return out


def _breakpoints(problem: Problem, dist_g: float, z: float) -> list[float]:
    """Values of mu where a law changes piece, within the field's reach |mu| <= R_U."""
    bands, fld = problem.bands, problem.field
    rhos = [bands.r_min, bands.r_la, bands.r_lg]
    rhos += [math.sqrt(r * r - z * z) for r in (bands.r_ug, bands.r_ua, bands.r_max) if r > abs(z)]
    pts = {0.0, dist_g, -fld.r_l, fld.r_l, -fld.r_u, fld.r_u}
    pts |= {dist_g + sign * r for r in rhos for sign in (-1.0, 1.0)}
    return sorted(m for m in pts if -fld.r_u <= m <= fld.r_u)


def _labels(problem: Problem, rho: float, d: float, dist: float) -> tuple[str, str, bool]:
    """Names of the arm's and the obstacle's pieces at a point, and whether C = 0 there."""
    bands, fld = problem.bands, problem.field
    if rho <= bands.r_lg:  # the lower case wins (eq. 2; docs/reading_of_the_paper.md)
        arm = "L_sat" if rho <= bands.r_la else "L_ramp"
    elif d <= bands.r_ug:
        arm = "dead"
    else:
        arm = "U_ramp" if d < bands.r_ua else "U_sat"
    obs = "O_in" if dist <= fld.r_l else ("O_ramp" if dist < fld.r_u else "O_out")
    return arm, obs, rho <= bands.r_min or d >= bands.r_max


def _coefficients(
    problem: Problem, arm: str, obs: str, s1: float, s2: float, dist_g: float
) -> tuple[float, float]:
    """``(alpha, beta)`` of h on a piece where C = 0 (module docstring)."""
    bands, fld = problem.bands, problem.field
    alpha = beta = 0.0
    if arm == "L_sat":
        alpha -= s1
    elif arm == "L_ramp":  # s1 g with g = (rho - R_LG)/w and rho = s1 (D - mu)
        w = bands.r_lg - bands.r_la
        alpha += (dist_g - s1 * bands.r_lg) / w
        beta -= 1.0 / w
    elif arm == "U_sat":
        alpha += s1
    else:  # dead zone and upper ramp: d < R_UA < R_max, so C > 0 there
        raise AssertionError(f"piece {arm} has C > 0")
    if obs == "O_in":
        alpha += s2
    elif obs == "O_ramp":  # s2 g_o with g_o = (R_U - |mu|)/w and |mu| = s2 mu
        w = fld.r_u - fld.r_l
        alpha += s2 * fld.r_u / w
        beta -= 1.0 / w
    return alpha, beta


def _roots(alpha: float, beta: float, lo: float, hi: float) -> list[float] | None:
    """The root of ``alpha + beta mu`` in the open piece (lo, hi); None where it vanishes on
    all of it (alpha and beta are then exact zeros: sums of +-1)."""
    if beta == 0.0:
        return None if alpha == 0.0 else []
    root = -alpha / beta
    return [root] if lo < root < hi else []


def _speed_and_c(
    problem: Problem, b: np.ndarray, r_dg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """|v_b| / V_max and C from the exact numpy laws at bases ``b`` (n, 2)."""
    v_b, c = base_command_and_c(problem, b, r_dg)
    return np.linalg.norm(v_b, axis=-1) / problem.gains.v_max, c


def _confirm(problem: Problem, b: np.ndarray, r_dg: np.ndarray) -> tuple[bool, float]:
    speed, c = _speed_and_c(problem, b, r_dg)
    return bool(((speed <= EQUILIBRIUM_TOL) & (c == 0.0)).all()), float(speed.max())


def _point(b: np.ndarray) -> tuple[float, float]:
    return (float(b[0]), float(b[1]))


#: What the proof of :func:`every_s_proof` proves, in words.
PROVES = (
    "no state with v_b = 0 and C = 0 (an equilibrium of eq. (5)-(6) and eq. (10): "
    f"|v_b| <= {EQUILIBRIUM_TOL:g} V_max by the verifier's test, C exactly 0), at any s"
)


def every_s_proof(problem: Problem) -> tuple[bool, str]:
    """Whether the saturated-gain argument (module docstring) proves that no equilibrium
    (v_b = 0 and C = 0) exists for any s in [0, s_end], and the proof in words with its
    premises and their values, or "not proven: " and the premise that failed.

    An equilibrium needs C = 0 (elsewhere the virtual vehicle moves). C = 0 means rho <=
    R_min (eq. 2's gain saturated: R_min < R_LA) or d >= R_max; the latter with rho <= R_LG,
    where the lower ramp could give |g_a| < 1, needs z^2 >= R_max^2 - R_LG^2. Below that
    height along the whole path, |v_ba| = V_max wherever C = 0, so v_b = 0 under eq. (5)
    needs v_bo = -v_ba: eq. (6)'s condition, and the escape (when on) moves the base.

    In floating point the escape's test holds within ``escape.tol * V_max``
    (:func:`mmopt.laws.escape_condition`): ``|v_ba + v_bo| <= tol V_max`` and
    ``||v_ba| - V_max| <= tol V_max``. A state the equilibrium test accepts under eq. (5)
    has ``|v_ba + v_bo| = 2 |v_b| <= 2 EQUILIBRIUM_TOL V_max``, and ``|v_ba|`` is V_max to a
    few roundings (``V_max n`` with ``|n| = 1`` to 2 ulps, 8 eps bounds it), so the escape
    fires at every such state only if ``tol >= max(2 EQUILIBRIUM_TOL, 8 eps)``: the third
    premise. Below it a state can pass the equilibrium test and not the escape's, and the
    argument does not close (with ``tol = 1e-15``, thousands of the cancelling lines'
    points are such equilibria).

    The property proved is the equilibrium's, not Theorem 4.3's "s_dot never stays 0": the
    trap searches search that, with their own verdicts."""
    bands, esc = problem.bands, problem.escape
    limit = math.sqrt(max(bands.r_max**2 - bands.r_lg**2, 0.0))
    z = problem.path.max_abs_z()
    floor = max(2.0 * EQUILIBRIUM_TOL, 8.0 * float(np.finfo(np.float64).eps))
    premises = [
        (
            esc.enabled,
            "the escape of eq. (6) is on",
            f"escape.enabled = {str(esc.enabled).lower()}",
        ),
        (
            z < limit,
            "the path stays below the height where eq. (2)'s lower ramp meets C = 0",
            f"its largest |z| is {z:.4g} m (exact), against sqrt(R_max^2 - R_LG^2) = {limit:.4g} m",
        ),
        (
            esc.tol >= floor,
            "the escape's tolerance covers the equilibrium test's in floating point",
            f"escape.tol = {esc.tol:.3g}, against max(2 x {EQUILIBRIUM_TOL:g}, 8 eps) = "
            f"{floor:.3g}",
        ),
    ]
    failed = [(what, value) for ok, what, value in premises if not ok]
    if failed:
        return False, "not proven: " + "; ".join(
            f"the premise that {what} fails ({value})" for what, value in failed
        )
    listed = "; ".join(f"({k}) {what}: {value}" for k, (_, what, value) in enumerate(premises, 1))
    return True, (
        f"proven, for s in [0, {problem.path.s_end:g}] and the file's values: {PROVES}. "
        f"Premises: {listed}. Wherever C = 0 the arm's gain is then saturated (|v_ba| = "
        "V_max), so a zero of eq. (5) meets eq. (6)'s condition, which the escape removes, "
        'whatever the obstacles. This is not Theorem 4.3\'s "s_dot never stays 0" (a trap), '
        "searched on its own"
    )


@dataclass(frozen=True)
class Candidate:
    """A place the enumeration checks with the exact laws: one point or a piece's points.

    Attributes:
        kind, region, feature: As :class:`Equilibrium`'s. points: The bases (k, 2) [m].
        extent: For an interval, its end points; else None.
    """

    kind: str
    region: str
    feature: str
    points: np.ndarray
    extent: tuple[tuple[float, float], tuple[float, float]] | None = None

    def equilibrium(self, s: float, speed: float) -> Equilibrium:
        """The deadlock this candidate is, at ``s``, its laws' speed ``speed``."""
        mid = _point(self.points[len(self.points) // 2])
        return Equilibrium(s, mid, self.kind, self.region, self.extent, speed, self.feature)


def candidates_at(
    problem: Problem, r_dg: np.ndarray, tally: RegionEnumeration | None = None
) -> list[Candidate]:
    """The candidates of one path point ``r_dg`` (module docstring): on every cancelling
    line its breakpoints, its pieces' roots and the pieces on which h vanishes, and above
    the height restriction the circle rho = R_LG. ``tally`` counts lines and pieces."""
    bands = problem.bands
    g, z = r_dg[:2], float(r_dg[2])
    out: list[Candidate] = []
    for name, o in _features(problem, g):
        dist_g = float(np.hypot(*(g - o)))
        if dist_g == 0.0:  # the desired gripper over the obstacle: no single line
            continue
        if tally is not None:
            tally.lines += 1
        u = (g - o) / dist_g
        cuts = _breakpoints(problem, dist_g, z)
        # the breakpoints themselves (the laws' closed cases)
        out += [Candidate("boundary", "breakpoint", name, np.atleast_2d(o + m * u)) for m in cuts]
        for lo, hi in itertools.pairwise(cuts):
            mid = 0.5 * (lo + hi)
            rho = abs(dist_g - mid)
            arm, obs, c_zero = _labels(problem, rho, math.hypot(rho, z), abs(mid))
            if tally is not None:
                tally.pieces += 1
                tally.pieces_c_zero += c_zero
            if not c_zero:
                continue
            s1, s2 = math.copysign(1.0, dist_g - mid), math.copysign(1.0, mid)
            alpha, beta = _coefficients(problem, arm, obs, s1, s2, dist_g)
            roots = _roots(alpha, beta, lo, hi)
            region = f"{arm}/{obs}"
            if roots is None:
                pts = [lo + f * (hi - lo) for f in INTERVAL_CHECKS]
                extent = (_point(o + lo * u), _point(o + hi * u))
                out.append(Candidate("interval", region, name, o + np.outer(pts, u), extent))
            else:
                out += [Candidate("point", region, name, np.atleast_2d(o + m * u)) for m in roots]
    if bands.r_max**2 - z * z <= bands.r_lg**2:  # only above the height restriction
        angles = np.linspace(0.0, 2.0 * math.pi, CIRCLE_POINTS, endpoint=False)
        ring = g + bands.r_lg * np.c_[np.cos(angles), np.sin(angles)]
        out += [
            Candidate("circle", "rho=R_LG/O_out", "", ring[k : k + 1]) for k in range(len(ring))
        ]
    return out


def enumerate_regions(problem: Problem, s_samples: int = 1000) -> RegionEnumeration:
    """Enumerate the laws' pieces on every cancelling line at ``s_samples`` values of s
    (evenly from the start to just short of the end) and return the deadlocks found."""
    t0 = time.perf_counter()
    out = RegionEnumeration(s_samples=s_samples)
    bands = problem.bands
    s_grid = np.linspace(problem.s_start, problem.path.s_end, s_samples, endpoint=False)
    positions = problem.path.position(s_grid)
    above = np.abs(positions[:, 2]) > math.sqrt(max(bands.r_max**2 - bands.r_lg**2, 0.0))
    out.saturated_argument = bool(problem.escape.enabled and not above.any())
    if problem.field.policy == "capped_sum" and len(problem.obstacles) > 1:
        out.not_covered.append(
            "equilibria where two obstacles' fields act at once under the capped-sum policy"
            + (
                " (excluded by the saturated-gain argument: the height restriction holds and "
                "the escape is on)"
                if every_s_proof(problem)[0]  # (its floating-point premise too)
                else ""
            )
        )
    if any(isinstance(ob, PolygonObstacle) for ob in problem.obstacles):
        out.not_covered.append("bases inside a polygon")
    for s, r_dg in zip(s_grid, positions, strict=True):
        for cand in candidates_at(problem, r_dg, out):
            out.candidates += 1
            ok, speed = _confirm(problem, cand.points, r_dg)
            if ok:
                out.add(cand.equilibrium(float(s), speed))
    out.seconds = time.perf_counter() - t0
    return out


def search_by_regions(
    problem: Problem, budget: int = 4000, seed: int = 0, s_samples: int = 1000
) -> SearchRun[DeadlockCounterexample]:
    """The enumeration as a search with a budget: the path parameters of
    :func:`~mmopt.verify.deadlock.path_parameters` (``s_samples`` of them evenly in a
    random order, ``seed``, then uniform draws), each one's candidates checked with the
    exact laws until one is a deadlock whose replay confirms it. Its cost is counted as the
    other deadlock searches count theirs: evaluations of the laws at a state (a candidate
    interval's points each count), not the closed-form arithmetic on the lines; it stops at
    the budget."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    evaluations, found = 0, []
    visits = itertools.islice(path_parameters(problem, s_samples, rng), s_samples + budget)
    for s in visits:  # (at most as many values of s as evaluations: some have no candidate)
        r_dg = problem.path.position(s)
        for cand in candidates_at(problem, r_dg):
            if evaluations >= budget:
                break
            evaluations += len(cand.points)
            ok, speed = _confirm(problem, cand.points, r_dg)
            if not ok:
                continue
            eq = cand.equilibrium(float(s), speed)
            at_seconds = time.perf_counter() - t0  # the find's, before its replay
            rep = replay(problem, np.array(eq.b), eq.s)
            found.append(
                DeadlockCounterexample(
                    s=eq.s,
                    b=eq.b,
                    kind=eq.kind,
                    region=eq.region,
                    evaluations=evaluations,
                    replay=rep,
                    at_seconds=at_seconds,
                )
            )
            if rep.confirmed:
                break
        if (found and found[-1].confirmed) or evaluations >= budget:
            break
    method = "region enumeration, s in a random order"
    return search_run(method, evaluations, t0, seed, found)


#: How many of the deadlocks found are replayed in the simulator: the first of each kind and
#: region, intervals and roots before breakpoints.
REPLAYS = 3


def enumeration_report(problem: Problem, s_samples: int = 1000) -> Enumeration:
    """:func:`enumerate_regions` with its deadlocks replayed, as the report's account."""
    res = enumerate_regions(problem, s_samples)
    firsts: dict[str, Equilibrium] = {}
    for d in res.deadlocks:
        firsts.setdefault(f"{d.kind} {d.region}", d)
    order = ("interval", "point", "circle", "boundary")
    chosen = sorted(firsts.values(), key=lambda d: order.index(d.kind))[:REPLAYS]
    reps = replays(problem, np.array([d.b for d in chosen]), np.array([d.s for d in chosen]))
    replayed = tuple(
        DeadlockCounterexample(
            s=d.s,
            b=d.b,
            kind=d.kind,
            region=d.region,
            feature=d.feature,
            extent=d.extent,
            speed=d.speed,
            replay=rep,
        )
        for d, rep in zip(chosen, reps, strict=True)
    )
    confirmed = [c for c in replayed if c.confirmed]
    proven, proof = every_s_proof(problem)
    if confirmed:  # no proof sentence beside a confirmed deadlock
        verdict = Verdict.VIOLATED
        proof = (
            f"not proven: {res.found} equilibria found at the sampled s, "
            f"{len(confirmed)} of those replayed confirmed"
            + (
                " (the argument's premises hold, so one of its steps fails here: a defect "
                "to report)"
                if proven
                else f" ({proof.removeprefix('not proven: ')})"
            )
        )
    elif proven:
        verdict = Verdict.NONE_PROVEN
    else:
        verdict = Verdict.NONE_SAMPLED
    return Enumeration(
        method="region enumeration (closed form per piece, exact numpy laws)",
        verdict=verdict,
        proven_for_every_s=proven and not confirmed,
        proof=proof,
        s_samples=res.s_samples,
        lines=res.lines,
        pieces=res.pieces,
        pieces_c_zero=res.pieces_c_zero,
        candidates=res.candidates,
        deadlocks=res.found,
        deadlocks_by_region=dict(res.by_region),
        replayed=replayed,
        failing_replay=len(replayed) - len(confirmed),
        saturated_argument=res.saturated_argument,
        not_covered=tuple(res.not_covered),
        seconds=res.seconds,
    )
