"""Multilevel splitting for the clearance bound on fault_narrow_gap, measured.

A population of ``N`` draws of the obstacle bounds' prior ("random, same prior": bases within
5 cm of R_L) is rolled out at ideal rates (:func:`mmopt.verify.bounds.rollout_margins`);
each level keeps the ``P0`` quantile by clearance margin and moves each kept sample by a
Gaussian random walk over (s0, radius, angle), a move kept if its margin is within the
level (its parent's state otherwise), the walk's scale adapted to the acceptance. Every
rollout counts; a seed ends at its first margin below ``-MARGIN_TOL`` or after ``BUDGET``.

    python benchmarks/narrow_gap_splitting.py [SEEDS] [N] [P0]
"""

import math
import sys
import time

import numpy as np

from mmopt.problem import load_problem
from mmopt.sim.cases import CaseStack
from mmopt.verify.bounds import MARGIN_TOL, rollout_margins
from mmopt.verify.rollouts import IDEAL_RATES
from mmopt.verify.search import _sample
from mmopt.verify.states import admissible, near_r_l, outside, states

BUDGET = 8000


def main(seeds: int, n: int, p0: float) -> None:
    p = load_problem("problems/fault_narrow_gap.toml")
    lo = np.array([p.s_start, p.bands.r_min, -math.pi])
    hi = np.array([p.path.s_end, p.bands.r_max, math.pi])

    def measure(x: np.ndarray) -> np.ndarray:
        s0, b0 = states(p, x)
        ok = admissible(p, s0, b0) & outside(p, b0)
        m = np.full(len(x), np.inf)
        if ok.any():
            cases = CaseStack.repeat(p, int(ok.sum()))
            m[ok] = rollout_margins(cases, IDEAL_RATES, s0[ok], b0[ok])["clearance"]
        return m

    def prior(k: int, rng: np.random.Generator) -> np.ndarray:
        out: list[np.ndarray] = []
        while sum(map(len, out)) < k:
            x = _sample(p, 20 * k, rng)[:, :3]
            s0, b0 = states(p, x)
            out.append(x[near_r_l(p, {}, b0, 0.05) & admissible(p, s0, b0)])
        return np.vstack(out)[:k]

    costs = []
    for seed in range(seeds):
        rng, t0 = np.random.default_rng(seed), time.perf_counter()
        x = prior(n, rng)
        m = measure(x)
        used, found = n, None
        if (m < -MARGIN_TOL).any():
            found = 1 + int(np.argmax(m < -MARGIN_TOL))
        scale = 0.1 * (hi - lo)
        while found is None and used < BUDGET:
            k = max(1, round(p0 * n))
            idx = np.argsort(m)[:k]
            level, kept, kept_m = m[idx[-1]], x[idx], m[idx]
            parent = np.repeat(np.arange(k), math.ceil((n - k) / k))[: n - k]
            moved = np.clip(kept[parent] + rng.normal(size=(len(parent), 3)) * scale, lo, hi)
            mm = measure(moved)
            used += len(moved)
            if (hit := np.flatnonzero(mm < -MARGIN_TOL)).size:
                found = used - len(moved) + 1 + int(hit[0])
                break
            accept = mm <= level
            rate = accept.mean()
            scale *= 0.6 if rate < 0.2 else 1.5 if rate > 0.5 else 1.0
            scale = np.maximum(scale, 1e-4 * (hi - lo))
            x = np.vstack([kept, np.where(accept[:, None], moved, kept[parent])])
            m = np.r_[kept_m, np.where(accept, mm, kept_m[parent])]
        costs.append(BUDGET if found is None else found)
        print(f"seed {seed}: first violation at rollout {found}, last level {m.min():.2g}, "
              f"{time.perf_counter() - t0:.1f} s")  # fmt: skip
    hits = sum(c < BUDGET for c in costs)
    print(f"found on {hits} of {seeds} seeds within {BUDGET} rollouts; median {np.median(costs)}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(int(args[0]) if args else 10, int(args[1]) if len(args) > 1 else 100,
         float(args[2]) if len(args) > 2 else 0.1)  # fmt: skip
