"""The paper's reactive controller: eq. (2)-(6) for the base, eq. (10)-(13) for the arm.

:func:`base_law` and :func:`arm_law` are the controller's two ticks as pure vectorised
functions: they take the path parameters (N,), base estimates (N, 2) and gripper
measurements (N, 3) of any number of cases at once, and parameters that are either one
problem's or stacked per case (:class:`mmopt.sim.cases.CaseStack`).
:class:`ReactiveController` is the same two functions behind the
:class:`~mmopt.control.base.Controller` interface, for one case and, in its batch forms,
for the N cases the closed loop (:mod:`mmopt.sim.engine`) runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mmopt import laws
from mmopt.control.base import ArmCommand, BaseCommand, Controller
from mmopt.geometry import FloatArray, as_scalars, as_vectors
from mmopt.obstacles import obstacle_behaviour
from mmopt.problem import Problem


def lift(r_b: FloatArray) -> FloatArray:
    """Planar base positions (..., 2) as vectors (..., 3) at the shoulder's height."""
    r_b = np.asarray(r_b, dtype=np.float64)
    return np.concatenate([r_b, np.zeros((*r_b.shape[:-1], 1))], axis=-1)


def base_law(p: Any, s: FloatArray | np.float64, r_b_hat: FloatArray) -> BaseCommand:
    """The base tick, eq. (2)-(6): ``v_b = arbitrate(v_ba, v_bo)`` from the odometry.

    Args:
        p: A :class:`~mmopt.problem.Problem`, or anything with its ``path``, ``bands``,
            ``field``, ``gains``, ``escape``, ``obstacles`` (numbers or (N,) arrays) and
            ``nominal_speed(s)`` (v0 of eq. 10).
        s: Path parameters (...).
        r_b_hat: Base positions from odometry (..., 2) [m].

    Returns:
        The command (..., 3) [m/s], the two behaviours and where eq. (6) made it.
    """
    return base_law_at(p, p.path.position(s), r_b_hat)


def base_law_at(p: Any, r_dg: FloatArray, r_b_hat: FloatArray) -> BaseCommand:
    """:func:`base_law` for desired gripper positions ``r_dg`` (..., 3) [m] given as they
    are, not as a point of the path (the verifier's equilibria, at any point in space)."""
    # the inputs checked once; the laws chained in their unchecked forms (mmopt.laws)
    v_max = laws.positive(p.gains.v_max, "v_max")
    b = as_vectors(r_b_hat, "r_b_hat", dim=2)
    r_dgb = as_vectors(r_dg, "r_dg") - lift(b)
    v_ba = laws.arm_coordination_unchecked(r_dgb, p.bands, v_max)
    v_bo, _ = obstacle_behaviour(b, p.obstacles, p.field, v_max)
    v_b, escape = laws.arbitration_unchecked(v_ba, v_bo, v_max, p.escape)
    return BaseCommand(v_b, v_ba, v_bo, escape)


def arm_law(
    p: Any,
    s: FloatArray | np.float64,
    r_b_hat: FloatArray,
    r_gb: FloatArray,
    v_b: FloatArray,
    dt: float,
) -> ArmCommand:
    """The arm tick, eq. (10)-(13): advance the virtual vehicle, command the gripper.

    The virtual vehicle advances by explicit Euler on eq. (10) (Section 6: "discretized the
    standard way"). In the ``"position"`` form the gripper command is Section 6's
    ``(1 - gamma) r_gb + gamma r_dgb``; in the ``"velocity"`` form it realises eq. (13)
    ``v_g = gamma r_g,err`` in the inertial frame, exactly discretised (blend
    ``1 - exp(-gamma dt)``), the arm compensating the commanded base motion.

    Args:
        p: As for :func:`base_law`.
        s: Path parameters (...).
        r_b_hat: Base positions from odometry (..., 2) [m].
        r_gb: Gripper positions from the base, measured (..., 3) [m].
        v_b: The base commands in force (..., 3) [m/s].
        dt: The arm tick [s].
    """
    # the inputs checked once; the laws chained in their unchecked forms (mmopt.laws)
    as_scalars(s, "s")  # (s itself taken as given: one point stays a number)
    b = lift(as_vectors(r_b_hat, "r_b_hat", dim=2))
    r_gb = as_vectors(r_gb, "r_gb")
    r_dgb = p.path.position(s) - b
    v0 = laws.positive(p.nominal_speed(s), "v0")
    coordination = laws.coordination_factor_unchecked(r_dgb, p.bands)
    s_dot = laws.reference_rate_unchecked(p.path.derivative(s), r_dgb - r_gb, v0, coordination)
    s_next = np.minimum(s + s_dot * dt, p.path.s_end)
    r_dgb_next = p.path.position(s_next) - b
    if p.gains.gripper == "position":
        gamma = laws.blend(p.gains.gamma)
        target = laws.gripper_position_command_unchecked(r_gb, r_dgb_next, gamma)
    else:
        gamma = laws.blend(-np.expm1(-np.asarray(p.gains.gamma) * dt))
        v_b = as_vectors(v_b, "v_b")
        target = laws.gripper_position_command_unchecked(r_gb, r_dgb_next, gamma) - v_b * dt
    return ArmCommand(s_dot, s_next, coordination, target)


class ReactiveController(Controller):
    """The controller of the paper for one case: :func:`base_law` and :func:`arm_law`."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem

    def base_command(self, s: float, r_b_hat: FloatArray, r_gb: FloatArray) -> BaseCommand:
        cmd = base_law(self.problem, np.float64(s), r_b_hat)
        return cmd._replace(escape=bool(cmd.escape))

    def arm_command(
        self, s: float, r_b_hat: FloatArray, r_gb: FloatArray, v_b: FloatArray, dt: float
    ) -> ArmCommand:
        out = arm_law(self.problem, np.float64(s), r_b_hat, r_gb, v_b, dt)
        return ArmCommand(
            float(out.s_dot), float(out.s_next), float(out.coordination), out.r_gb_target
        )

    def base_batch(
        self, cases: Any, s: FloatArray, r_b_hat: FloatArray, r_gb: FloatArray
    ) -> BaseCommand:
        """:func:`base_law` of the loop's cases, vectorised (any N); a subclass that
        overrides :meth:`base_command` (and not this) is served through it, one case."""
        if type(self).base_command is not ReactiveController.base_command:
            return super().base_batch(cases, s, r_b_hat, r_gb)
        return base_law(cases, s, r_b_hat)

    def arm_batch(
        self,
        cases: Any,
        s: FloatArray,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        v_b: FloatArray,
        dt: float,
    ) -> ArmCommand:
        """:func:`arm_law` of the loop's cases, vectorised (any N); a subclass that
        overrides :meth:`arm_command` (and not this) is served through it, one case."""
        if type(self).arm_command is not ReactiveController.arm_command:
            return super().arm_batch(cases, s, r_b_hat, r_gb, v_b, dt)
        return arm_law(cases, s, r_b_hat, r_gb, v_b, dt)
