"""An arm's reach about its shoulder, and the gripper-base bands derived from it.

The bands of Section 2.1 are cylinders (``r_min < r_la < r_lg``, about the arm's vertical
axis) and spheres (``r_ug < r_ua < r_max``, about the shoulder) that keep the desired
gripper inside the arm's workspace with room to spare. For any arm mmopt derives them by
one rule (:func:`derived_bands`) from its reach (:class:`~mmopt.robot.workspace.Reach`):

- ``r_max = MAX_SHARE d_max``: a tenth of the outer reach kept back for the wrist and the
  tracking error;
- ``r_min = max(INNER_MARGIN inner, r_max / 2)`` with ``inner = max(d_min, rho_min)``: clear
  of the inner boundary and the axis, and at least half of ``r_max`` so that the six bands
  have room;
- ``r_la``, ``r_lg``, ``r_ug``, ``r_ua`` equally spaced between them.

On the Puma 560 (its analytic reach, :func:`mmopt.robot.workspace.reach`: ``d_max`` 0.877 m,
``inner`` 0.346 m) the rule gives 0.398, 0.476, 0.554, 0.633, 0.711 and 0.789 m: each band
within 0.012 m of the paper's 0.40 ... 0.80 (``tests/test_reach.py`` holds it). A URDF arm's
reach is sampled (:func:`sampled_reach`): forward kinematics over uniform joints within their
limits, the extremes refined by L-BFGS-B on the FK's own Jacobian. The arm's links are not
checked against each other, so the inner reach of an arm that folds onto itself (the
UR5's, the Panda's) can be near 0: the rule's ``r_max / 2`` then sets ``r_min``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

from mmopt.geometry import FloatArray
from mmopt.params import Bands
from mmopt.robot.urdf import UrdfArmModel
from mmopt.robot.workspace import Reach, WorkspaceGrid

#: ``r_max`` over the outer reach ``d_max``.
MAX_SHARE = 0.9
#: ``r_min`` over the inner reach, at least.
INNER_MARGIN = 1.15
#: Joint samples of :func:`sampled_reach`.
SAMPLES = 20_000
#: The samples each extreme is refined from.
REFINED = 5


def derived_bands(reach: Reach) -> Bands:
    """The bands the module docstring's rule gives for ``reach``."""
    r_max = MAX_SHARE * reach.d_max
    r_min = max(INNER_MARGIN * max(reach.d_min, reach.rho_min), 0.5 * r_max)
    if not r_min < r_max:
        raise ValueError(f"the reach {reach} leaves no room for bands")
    values = np.linspace(r_min, r_max, 6)
    return Bands(*(float(v) for v in values))


def _refined(arm: UrdfArmModel, q: FloatArray, sign: float, planar: bool) -> float:
    """The extreme of ``sign * |fk|^2`` (of x, y alone with ``planar``) near each start in
    ``q`` (k, n), by L-BFGS-B within the joint limits: the least value's square root."""
    keep = slice(0, 2) if planar else slice(0, 3)

    def cost(x: FloatArray) -> tuple[float, FloatArray]:
        p, J = arm.kinematics(x[None])
        r = p[0, keep]
        return sign * float(r @ r), sign * 2.0 * r @ J[0, keep]

    bounds = list(zip(arm.q_min, arm.q_max, strict=True))
    best = math.inf
    for q0 in q:
        found = minimize(cost, q0, jac=True, method="L-BFGS-B", bounds=bounds)
        best = min(best, float(found.fun))
    return math.sqrt(max(sign * best, 0.0))


def _samples(arm: UrdfArmModel, samples: int, seed: int) -> tuple[FloatArray, FloatArray]:
    """Uniform joints within the limits (samples, n) and their grippers from the shoulder."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(arm.q_min, arm.q_max, (samples, arm.dof))
    return q, arm.fk(q)


def sampled_reach(arm: UrdfArmModel, samples: int = SAMPLES, seed: int = 0) -> Reach:
    """The reach of ``arm``'s gripper frame about its shoulder (module docstring)."""
    q, p = _samples(arm, samples, seed)
    d, rho = np.linalg.norm(p, axis=1), np.hypot(p[:, 0], p[:, 1])
    return Reach(
        d_max=_refined(arm, q[np.argsort(-d)[:REFINED]], -1.0, planar=False),
        d_min=_refined(arm, q[np.argsort(d)[:REFINED]], 1.0, planar=False),
        rho_min=_refined(arm, q[np.argsort(rho)[:REFINED]], 1.0, planar=True),
    )


def sampled_workspace(
    arm: UrdfArmModel,
    rho: FloatArray,
    z: FloatArray,
    samples: int = SAMPLES,
    seed: int = 0,
    azimuths: int = 8,
) -> WorkspaceGrid:
    """The gripper's reachable workspace on a (rho, z) grid of cell centres, from sampled
    joints: a cell's value is the share of ``azimuths`` sectors about the vertical axis in
    which some sample fell (the Puma's :func:`~mmopt.robot.workspace.workspace_grid` asks
    the IK at that many azimuths). No orientations are sampled: ``dextrous`` is zeros."""
    _, p = _samples(arm, samples, seed)
    r, h = np.hypot(p[:, 0], p[:, 1]), p[:, 2]
    sector = ((np.arctan2(p[:, 1], p[:, 0]) + math.pi) / (2 * math.pi) * azimuths).astype(int)
    i = np.round((h - z[0]) / (z[1] - z[0])).astype(int)
    j = np.round((r - rho[0]) / (rho[1] - rho[0])).astype(int)
    inside = (i >= 0) & (i < len(z)) & (j >= 0) & (j < len(rho))
    hit = np.zeros((len(z), len(rho), azimuths), dtype=bool)
    hit[i[inside], j[inside], np.minimum(sector[inside], azimuths - 1)] = True
    return WorkspaceGrid(rho, z, hit.mean(axis=2), np.zeros((len(z), len(rho))))
