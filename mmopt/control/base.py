"""The Controller interface: what the multi-rate loop asks of a controller, and when.

The loop calls :meth:`Controller.base_command` at each base tick and
:meth:`Controller.arm_command` at each arm tick, giving each only what the real robot's
controller knows: the odometry's estimate of the base, the arm's own measurement of the
gripper relative to the base, the path parameter s, and the base command in force.

The closed loop (:mod:`mmopt.sim.engine`) runs N cases at once and calls the batch forms,
:meth:`Controller.base_batch` and :meth:`Controller.arm_batch`, with (N, ...) arrays and
the cases' stacked parameters. By default they serve one case through the scalar methods;
a controller whose laws are vectorised (the paper's,
:class:`~mmopt.control.reactive.ReactiveController`) overrides them and runs any N, and
one with per-case state (the QP controller's joint estimates, served at once by its
compiled tick) keeps it per case, dropping the cases that end (:meth:`Controller.take`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, NamedTuple

import numpy as np

from mmopt.geometry import FloatArray


class BaseCommand(NamedTuple):
    """A base command and how it was made.

    Attributes:
        v_b: The commanded base velocity (3,), horizontal [m/s]; (N, 3) for N cases.
        v_ba: The arm-coordination behaviour (3,) [m/s] (eq. 2).
        v_bo: The obstacle behaviour (3,) [m/s] (eq. 3-4).
        escape: Whether the perpendicular escape of eq. (6) made ``v_b``; (N,) for N cases.
    """

    v_b: FloatArray
    v_ba: FloatArray
    v_bo: FloatArray
    escape: Any


class ArmCommand(NamedTuple):
    """The outcome of one arm tick.

    Attributes (numbers for one case, (N, ...) arrays for N):
        s_dot: The virtual vehicle's rate this tick (eq. 10) [1/s in units of s].
        s_next: The path parameter after the tick.
        coordination: The coordination factor C this tick (eq. 12).
        r_gb_target: The gripper position command relative to the base (3,) [m].
    """

    s_dot: Any
    s_next: Any
    coordination: Any
    r_gb_target: FloatArray


class Controller(ABC):
    """A controller of the base, the virtual vehicle and the gripper."""

    @abstractmethod
    def base_command(self, s: float, r_b_hat: FloatArray, r_gb: FloatArray) -> BaseCommand:
        """The base velocity to hold until the next base tick.

        Args:
            s: The path parameter now.
            r_b_hat: The base position as the odometry last reported it (2,) [m].
            r_gb: The gripper relative to the base, from the arm's joint sensors (3,) [m].
        """

    @abstractmethod
    def arm_command(
        self, s: float, r_b_hat: FloatArray, r_gb: FloatArray, v_b: FloatArray, dt: float
    ) -> ArmCommand:
        """Advance the virtual vehicle by one arm tick and command the gripper.

        Args:
            s: The path parameter now.
            r_b_hat: The base position from odometry (2,) [m].
            r_gb: The gripper relative to the base, from the arm's joint sensors (3,) [m].
            v_b: The base command in force (3,) [m/s].
            dt: The arm tick [s].
        """

    def headings(self, theta: FloatArray) -> None:
        """The bases' headings (N,) [rad], told before each base and arm tick on a
        differential base (its wheels' odometry knows them; the arm's readings and
        commands are turned by them). Nothing is done with them by default: the paper's
        laws see the world's axes only."""
        return None

    def diagnostics(self) -> dict[str, float]:
        """Per-tick columns the trace records (the QP's solver counts, say); none here."""
        return {}

    # ------------------------------------------------------------- the loop's batch forms
    def base_batch(
        self, cases: Any, s: FloatArray, r_b_hat: FloatArray, r_gb: FloatArray
    ) -> BaseCommand:
        """:meth:`base_command` for N cases ((N,), (N, 2), (N, 3) arrays); ``cases`` their
        stacked parameters (:class:`mmopt.sim.cases.CaseStack`). One case by default."""
        _one_case(s)
        c = self.base_command(float(s[0]), r_b_hat[0], r_gb[0])
        return BaseCommand(
            np.asarray(c.v_b)[None],
            np.asarray(c.v_ba)[None],
            np.asarray(c.v_bo)[None],
            np.array([bool(c.escape)]),
        )

    def arm_batch(
        self,
        cases: Any,
        s: FloatArray,
        r_b_hat: FloatArray,
        r_gb: FloatArray,
        v_b: FloatArray,
        dt: float,
    ) -> ArmCommand:
        """:meth:`arm_command` for N cases, as :meth:`base_batch`. One case by default."""
        _one_case(s)
        c = self.arm_command(float(s[0]), r_b_hat[0], r_gb[0], v_b[0], dt)
        return ArmCommand(
            np.array([c.s_dot]),
            np.array([c.s_next]),
            np.array([c.coordination]),
            np.asarray(c.r_gb_target)[None],
        )

    def take(self, keep: np.ndarray) -> None:
        """Keep the state of the cases ``keep`` only (a mask): the loop calls it when
        cases end. Nothing to keep by default (a controller without per-case state)."""
        return None

    def diagnostics_batch(self) -> dict[str, FloatArray]:
        """:meth:`diagnostics` as (N,) columns. One case by default."""
        return {k: np.array([v]) for k, v in self.diagnostics().items()}


def _one_case(s: FloatArray) -> None:
    if len(s) != 1:
        raise ValueError(
            f"this controller runs one case at a time (it was given {len(s)}); "
            "override base_batch and arm_batch to run a batch"
        )
