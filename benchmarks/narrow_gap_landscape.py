"""The clearance bound's landscape on fault_narrow_gap, and two searches tried on it, measured.

1. ``landscape``: ``N`` draws of the obstacle bounds' prior ("random, same prior": bases
   within 5 cm of R_L) rolled out at ideal rates (:func:`mmopt.verify.bounds.rollout_margins`):
   how many break R_L and where, and the median of two scores by normalised distance from
   the violators' centre: the clearance margin, and the margin over the start's own
   clearance (negative: the rollout ended nearer R_L than it began, past it).
2. ``searches``: over ``SEEDS`` seeds at the verifier's bound budget, the cross-entropy
   search ranked by that ratio, the cross-entropy search following its rollouts (each
   round after the first starts 15 rollouts at the state of the least clearance, 1 s on, of
   the last round's lowest), and random, same prior (:mod:`mmopt.verify.search`); success
   and the median rollouts to the first confirmed violation.

    python benchmarks/narrow_gap_landscape.py landscape [N]
    python benchmarks/narrow_gap_landscape.py searches [SEEDS]
"""

import sys
from dataclasses import replace

import numpy as np

from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import load_problem
from mmopt.sim.cases import CaseStack
from mmopt.sim.engine import Tick
from mmopt.sim.observers import MetricsObserver
from mmopt.verify import bounds
from mmopt.verify.rollouts import IDEAL_RATES, rollout
from mmopt.verify.search import (
    CrossEntropy,
    Minimisation,
    _sample,
    minimise_together,
    settings_of,
    successor_samples,
)
from mmopt.verify.states import admissible, near_r_l, states

PROBLEM = load_problem("problems/fault_narrow_gap.toml")
BUDGET = 2000


def _clearance(b0: np.ndarray) -> np.ndarray:
    p = PROBLEM
    return obstacle_behaviour(b0, p.obstacles, p.field, p.gains.v_max)[1] - p.field.r_l


def landscape(n: int) -> None:
    p = PROBLEM
    x = _sample(p, 30 * n, np.random.default_rng(0))
    s0, b0 = states(p, x)
    keep = np.flatnonzero(near_r_l(p, {}, b0, bounds.FOCUS_WIDTH) & admissible(p, s0, b0))[:n]
    x, s0, b0 = x[keep], s0[keep], b0[keep]
    c = bounds.rollout_margins(CaseStack.repeat(p, len(s0)), IDEAL_RATES, s0, b0)["clearance"]
    ratio = c / _clearance(b0)
    bad = c < -bounds.MARGIN_TOL
    print(f"{bad.sum()} of {len(c)} draws break R_L ({bad.mean():.2e} of the prior):")
    for k in np.flatnonzero(bad):
        print(f"  s0 {x[k, 0]:.3f}, radius {x[k, 1]:.3f}, angle {x[k, 2]:+.3f}: margin {c[k]:.2e}")
    if not bad.any():
        return
    folded = np.c_[x[:, :2], np.abs(x[:, 2])]  # the two clusters mirror each other
    centre = folded[bad].mean(axis=0)
    dist = np.linalg.norm((folded - centre) / np.array([0.3, 0.2, 0.3]), axis=1)
    print("normalised distance from them: draws, median margin [m], median margin / start's")
    for lo, hi in ((0, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 0.8), (0.8, 9)):
        k = (dist >= lo) & (dist < hi)
        if k.any():
            print(f"  {lo}-{hi}: {k.sum()}, {np.median(c[k]):.4f}, {np.median(ratio[k]):.3f}")
    others = ~bad & (dist >= 0.8)
    print(f"least ratio away from them: {ratio[others].min():.4f}")


class _Nearest:
    """Each rollout's state at its least clearance, from ``after`` seconds on."""

    def __init__(self, n: int, after: float = 1.0) -> None:
        self.c = np.full(n, np.inf)
        self.s, self.b, self.after = np.full(n, np.nan), np.full((n, 2), np.nan), after

    def tick(self, tick: Tick) -> None:
        if tick.t < self.after:
            return
        c = _clearance(tick.b)
        nearer = c < self.c[tick.idx]
        i = tick.idx[nearer]
        self.c[i], self.s[i], self.b[i] = c[nearer], tick.s[nearer], tick.b[nearer]

    def finish(self, finish) -> None:
        pass


def _measure(cases, s0, b0, gripper):
    margins = MetricsObserver(len(s0), margins_only=True)
    nearest = _Nearest(len(s0))
    rollout(cases, IDEAL_RATES, s0, b0, bounds.HORIZON, [margins, nearest], gripper)
    return margins.margins | {"near_s": nearest.s, "near_b": nearest.b}


def searches(seeds: int) -> None:
    p = PROBLEM
    ours = CrossEntropy(
        batch=100,
        elite=10,
        stall_batches=bounds.STALL_BATCHES,
        stall_gain=bounds.STALL_GAIN,
        explore=bounds.EXPLORE,
    )
    variants = {
        "cross-entropy, ranked by margin / start's clearance": (ours, "ratio"),
        "cross-entropy, following its rollouts' nearest approach": (
            replace(ours, follow=15, opening=20),
            "follow",
        ),
        "random, same prior": (settings_of("random-prior", ours), "plain"),
    }
    for name, (settings, how) in variants.items():
        runs = []
        for seed in range(seeds):
            admit, judge0, confirm, focus = bounds._search(p, "clearance", IDEAL_RATES)

            def judge(batch, measured, judge0=judge0, how=how):
                e = judge0(batch, measured)
                if how == "ratio":
                    e = e._replace(rank=e.objective / np.maximum(_clearance(batch.b0), 1e-9))
                ends = successor_samples(batch, measured["near_s"], measured["near_b"])
                return e._replace(successors=ends)

            search = Minimisation(
                p, BUDGET, seed, settings, admit, -bounds.MARGIN_TOL, confirm, focus
            )
            runs.append((search, judge))
        out = minimise_together(runs, _measure, bounds.replay_candidates(IDEAL_RATES))
        found = sum(o.found is not None for o in out)
        median = np.median([o.evaluations for o in out])
        print(f"{name}: {found}/{seeds} found, median rollouts {median:.0f} (budget {BUDGET})")


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "landscape"
    count = int(sys.argv[2]) if len(sys.argv) > 2 else (20000 if what == "landscape" else 10)
    landscape(count) if what == "landscape" else searches(count)
