"""Gradient falsification of the clearance bound on fault_narrow_gap, measured.

IPOPT minimises a soft minimum (temperature 1 mm) of the clearance margin over a
single-shooting rollout of the ideal-rate CasADi mirror (the Euler steps of
:mod:`mmopt.verify.shooting`, 20 s) after its first ``SKIP`` seconds (the start's own
clearance left out, so that "start at R_L" is no minimum), over the start (s0, base), the
start kept in the band annulus and outside each obstacle's R_L; each start is a draw of the
obstacle bounds' prior ("random, same prior": bases within 5 cm of R_L). Every solution is
replayed at 200 Hz (:func:`mmopt.verify.bounds.replay_many`) and counts only if its start
is outside R_L and the replay breaks R_L.

    python benchmarks/narrow_gap_gradient.py [STARTS]
"""

import sys
import time

import casadi as ca
import numpy as np

from mmopt.problem import load_problem
from mmopt.verify.bounds import MARGIN_TOL, replay_many
from mmopt.verify.rollouts import IDEAL_RATES
from mmopt.verify.search import _sample
from mmopt.verify.shooting import _path_functions, interval_function
from mmopt.verify.states import admissible, near_r_l, outside, states
from mmopt.verify.trap import STEP

TAU, HORIZON, SKIP = 1e-3, 20.0, 2.0


def main(starts: int) -> None:
    p = load_problem("problems/fault_narrow_gap.toml")
    n = round(HORIZON / STEP)
    step, (r_dg, _) = interval_function(p, 1), _path_functions(p)
    x = ca.MX.sym("x", 3)
    z0 = ca.vertcat(x[0], x[1:3], r_dg(x[0]))
    Z = ca.horzcat(z0, step.mapaccum(n)(z0, ca.DM.zeros(0, n)))[:, round(SKIP / STEP) :]
    obs = [np.asarray(o.at) for o in p.obstacles]
    g = ca.vertcat(*[ca.sqrt((Z[1, :] - o[0]) ** 2 + (Z[2, :] - o[1]) ** 2).T for o in obs])
    g = g - p.field.r_l
    soft = ca.mmin(g) - TAU * ca.log(ca.sum1(ca.exp(-(g - ca.mmin(g)) / TAU)))
    rel = r_dg(x[0])[:2] - x[1:3]
    cons = ca.vertcat(ca.dot(rel, rel), *[ca.sumsqr(x[1:3] - o) for o in obs])
    lbg = np.r_[p.bands.r_min**2, np.full(len(obs), p.field.r_l**2)]
    ubg = np.r_[p.bands.r_max**2, np.full(len(obs), np.inf)]
    options = {"print_level": 0, "max_iter": 30, "sb": "yes", "tol": 1e-8}
    options["hessian_approximation"] = "limited-memory"
    solver = ca.nlpsol(
        "clearance", "ipopt", {"x": x, "f": soft, "g": cons},
        {"print_time": False, "error_on_fail": False, "ipopt": options},
    )  # fmt: skip
    rng = np.random.default_rng(0)
    drawn = _sample(p, 200 * starts, rng)
    s0, b0 = states(p, drawn[:, :3])
    keep = near_r_l(p, {}, b0, 0.05) & admissible(p, s0, b0)
    s0, b0 = s0[keep][:starts], b0[keep][:starts]
    evaluations, found, t0 = 0, 0, time.perf_counter()
    for k in range(len(s0)):
        box = {"lbx": [p.s_start, -np.inf, -np.inf], "ubx": [p.path.s_end, np.inf, np.inf]}
        sol = solver(x0=np.r_[s0[k], b0[k]], lbg=lbg, ubg=ubg, **box)
        stats = solver.stats()
        evaluations += stats["n_call_nlp_f"] + stats["n_call_nlp_grad_f"]
        xo = np.array(sol["x"]).ravel()
        valid = bool(outside(p, xo[None, 1:3])[0])
        margin = replay_many([p], IDEAL_RATES, xo[:1], xo[None, 1:3])["clearance"][0]
        found += valid and margin < -MARGIN_TOL
        print(f"start {k}: {stats['return_status']}, replayed margin {margin:.3g}, "
              f"start outside R_L {valid}")  # fmt: skip
    seconds = time.perf_counter() - t0
    each = seconds / evaluations * 1e3
    print(f"{found} violations confirmed from {len(s0)} starts; {evaluations} objective and "
          f"gradient evaluations, {seconds:.1f} s ({each:.1f} ms each)")  # fmt: skip


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 25)
