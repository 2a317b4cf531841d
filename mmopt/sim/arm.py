"""The arm as the closed loop sees it: N arms (one per case) taking gripper position
commands relative to their bases and reporting where the grippers are, from their joints.

:class:`IdealArm` is an ideal Cartesian positioner: each command is reached within the arm
tick. The Puma 560 (:class:`mmopt.robot.arm.PumaArm`) plugs in behind the same
:class:`Arm` interface.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from mmopt.geometry import FloatArray


class Arm(Protocol):
    """N manipulators, one on each case's base, commanded in Cartesian positions."""

    def reset(self, r_gb: FloatArray) -> np.ndarray:
        """Place the grippers at ``r_gb`` (N, 3) from the bases [m]; which it can (N,)."""
        ...

    def measure(self) -> FloatArray:
        """The grippers from the bases (N, 3) [m], from the joint sensors."""
        ...

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        """Move towards ``r_gb_target`` (N, 3) [m] over the next ``dt`` [s]."""
        ...

    def take(self, keep: np.ndarray) -> None:
        """Keep only the arms of the cases ``keep`` (an index array or a mask)."""
        ...

    def diagnostics(self) -> dict[str, FloatArray]:
        """Per-tick trace columns, each (N,): empty for an arm without joints. An arm
        with joints reports ``sing_shoulder``, ``sing_elbow``, ``sing_wrist``,
        ``ik_unreachable`` and ``joint_speed_limited``, which the metrics read."""
        ...


class IdealArm:
    """Ideal Cartesian positioners: every command is reached exactly within its tick."""

    def __init__(self) -> None:
        self._r_gb = np.zeros((1, 3))

    def reset(self, r_gb: FloatArray) -> np.ndarray:
        self._r_gb = np.atleast_2d(np.array(r_gb, dtype=np.float64))
        return np.ones(len(self._r_gb), dtype=bool)

    def measure(self) -> FloatArray:
        return self._r_gb

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        self._r_gb = np.array(r_gb_target, dtype=np.float64)

    def take(self, keep: np.ndarray) -> None:
        self._r_gb = self._r_gb[keep]

    def diagnostics(self) -> dict[str, FloatArray]:
        return {}
