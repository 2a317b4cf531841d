"""A problem's robot, described: its joints and limits, its reach about the shoulder, the
bands it uses and those the rule of :mod:`mmopt.robot.reach` derives (``mmopt robot``)."""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmopt.geometry import FloatArray
from mmopt.io import save_figure, write_json
from mmopt.params import Bands
from mmopt.problem import Problem
from mmopt.robot.puma560 import Puma560
from mmopt.robot.reach import sampled_workspace
from mmopt.robot.workspace import Reach, WorkspaceGrid, workspace_grid

#: Joint samples behind a URDF arm's workspace figure.
FIGURE_SAMPLES = 100_000


@dataclass(frozen=True)
class Joint:
    """One driven joint: its limits [rad], [rad/s], [rad/s^2]."""

    name: str
    q_min: float
    q_max: float
    qd_max: float
    qdd_max: float


@dataclass(frozen=True)
class RobotSummary:
    """What ``mmopt robot`` prints and writes (``robot.json``).

    Attributes:
        arm: The arm in words; base: ``"holonomic"`` or ``"differential"`` (with its
            ``lead`` [m] and limits in ``base_details``).
        joints: The driven joints, root first (none for an ideal arm).
        shoulder: The shoulder in the base's frame [m] (None: an ideal arm).
        reach: The reach about the shoulder (the Puma's wrist centre, analytic; a URDF
            arm's gripper frame, sampled).
        bands: The problem's bands; derived: the rule's (None for an ideal arm).
    """

    problem: str
    arm: str
    base: str
    base_details: dict[str, float | None]
    joints: tuple[Joint, ...]
    shoulder: tuple[float, ...] | None
    reach: Reach | None
    bands: Bands
    derived: Bands | None

    def lines(self) -> list[str]:
        """The summary as text, a fact a line."""
        out = [f"{self.problem}: {self.arm} on a {self.base} base"]
        out += [f"  {k} = {v}" for k, v in self.base_details.items() if v is not None]
        if self.joints:
            out.append("joints (q_min, q_max [rad]; qd_max [rad/s]; qdd_max [rad/s^2]):")
            out += [
                f"  {j.name}: [{j.q_min:+.4f}, {j.q_max:+.4f}]; {j.qd_max:g}; {j.qdd_max:g}"
                for j in self.joints
            ]
        if self.shoulder is not None:
            out.append("shoulder in the base's frame [m]: " + _vector(self.shoulder))
        if self.reach is not None:
            r = self.reach
            out.append(
                f"reach about the shoulder: d_max {r.d_max:.4f} m, d_min {r.d_min:.4f} m, "
                f"rho_min {r.rho_min:.4f} m"
            )
        out.append("bands used [m]: " + _bands(self.bands))
        if self.derived is not None:
            out.append("bands derived [m]: " + _bands(self.derived))
        return out

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["reach"] = None if self.reach is None else self.reach._asdict()
        return out


def _vector(v: Any) -> str:
    return "(" + ", ".join(f"{x:.4f}" for x in v) + ")"


def _bands(b: Bands) -> str:
    return ", ".join(f"{k} {v:.4f}" for k, v in asdict(b).items())


def summarise(problem: Problem) -> RobotSummary:
    """The robot of ``problem`` (module docstring)."""
    robot = problem.robot
    joints: tuple[Joint, ...] = ()
    shoulder = None
    if robot.arm == "urdf":
        arm = robot.urdf_arm()
        limits = zip(arm.names, arm.q_min, arm.q_max, arm.qd_max, arm.qdd_max, strict=True)
        joints = tuple(Joint(n, *map(float, rest)) for n, *rest in limits)
        shoulder = tuple(float(x) for x in arm.shoulder)
    elif robot.arm == "puma560":
        puma = robot.puma()
        ranges = zip(puma.q_min, puma.q_max, puma.qd_max, puma.qdd_max, strict=True)
        joints = tuple(Joint(f"q{k + 1}", *map(float, v)) for k, v in enumerate(ranges))
        shoulder = tuple(float(x) for x in puma.shoulder)
    details: dict[str, float | None] = {}
    if robot.base == "differential":
        lead = robot.lead_xy()
        details = {
            "lead_x": lead[0],
            "lead_y": lead[1],
            "base_speed_max": robot.base_speed_max,
            "turn_rate_max": robot.turn_rate_max,
        }
    return RobotSummary(
        problem=problem.name,
        arm=robot.arm_name,
        base=robot.base,
        base_details=details,
        joints=joints,
        shoulder=shoulder,
        reach=robot.reach(),
        bands=problem.bands,
        derived=robot.derived_bands(),
    )


@functools.cache
def _puma_workspace(extent: float) -> WorkspaceGrid:
    """The Puma 560's wrist-centre workspace on :func:`write_robot`'s grid out to
    ``extent`` [m], computed once per process (it depends on the joints' position limits,
    the same for every problem: a process reproducing several Puma problems draws one)."""
    return workspace_grid(*_grid(extent), Puma560())


def _grid(extent: float) -> tuple[FloatArray, FloatArray]:
    """The workspace figure's cell centres out to ``extent`` [m]: rho (45,), z (81,)."""
    return np.linspace(0.0, extent, 45), np.linspace(-extent, extent, 81)


def write_robot(problem: Problem, out: Path) -> tuple[RobotSummary, list[Path]]:
    """Describe ``problem``'s robot into ``out``: ``robot.json`` and, for an arm with
    joints, ``workspace.png`` (its reachable workspace about the shoulder, the bands drawn)."""
    import matplotlib.pyplot as plt

    from mmopt.plots import fig_workspace

    summary = summarise(problem)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / "robot.json"]
    write_json(files[0], summary.to_dict())
    if summary.reach is None:
        return summary, files
    extent = 1.1 * summary.reach.d_max
    robot = problem.robot
    if robot.arm == "urdf":
        grid = sampled_workspace(robot.urdf_arm(), *_grid(extent), samples=FIGURE_SAMPLES)
        title = f"{summary.arm} {robot.gripper_frame}: sampled workspace, bands"
    else:  # (the Puma's: an ideal arm has no reach)
        grid = _puma_workspace(extent)
        title = "Puma 560 wrist centre: workspace, bands"
    fig = fig_workspace(grid, problem.bands, summary.reach, title=title, dextrous=False)
    files.append(out / "workspace.png")
    save_figure(fig, files[-1], 100)
    plt.close(fig)
    return summary, files
