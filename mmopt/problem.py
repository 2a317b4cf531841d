"""Problem files (TOML) -> a validated :class:`Problem`.

A problem file uses the API's parameter names; unknown keys are errors, and every error
names the file, the field, the value and what was expected (:class:`ProblemFileError`).
Files are parsed as data with :mod:`tomllib`, never executed.

Sections (all but ``[path]`` optional, paper values by default)::

    name = "paper_experiment"
    description = "..."
    [bands]      r_min, r_la, r_lg, r_ug, r_ua, r_max            # m
    [field]      r_l, r_u, policy = "nearest" | "capped_sum"      # m
    [gains]      v_max, v0, gamma, gripper = "position" | "velocity",
                 v0_profile = "constant" | "toppra"
    [escape]     enabled, tol, kappa, side = "left" | "right"
    [rates]      profile = "paper" | "ideal", arm_hz, base_hz, odometry_hz
    [path]       kind = "sinusoid" | "polyline" | "spline", its parameters, deliberate = false
    [[obstacles]] kind = "point" (at) | "segment" (from, to) | "polygon" (vertices)
    [start]      base = [x, y], s = 0.0
    [sim]        t_max, seed, odometry_noise, base_lag, base_accel_max
    [robot]      arm = "puma560" | "ideal", servo = "exact" | "pd"
    [qp]         w_track, k_p, w_progress, w_base, w_arm, alpha, sides, solver, eps, yaw_rate_max,
                 base_lag, odometry_noise
    [timeopt]    gripper_speed, gripper_accel, base_accel, grid     # toppra baselines
    [verify]     ranges = [{field, low, high}, ...]    # searched by the bound searches
"""

from __future__ import annotations

import functools
import math
import os
import tomllib
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields, replace
from dataclasses import field as dc_field
from pathlib import Path as FilePath
from typing import Any, Literal, overload

import numpy as np

from mmopt.errors import ConfigError, ProblemFileError
from mmopt.fields import set_field
from mmopt.obstacles import Obstacle, PointObstacle, PolygonObstacle, SegmentObstacle
from mmopt.params import (
    ARMS,
    BASES,
    SERVOS,
    Bands,
    Escape,
    Gains,
    MPCSettings,
    ObstacleField,
    QPSettings,
    Rates,
    TimeOptSettings,
    check_choice,
    check_name,
    check_non_negative,
    check_positive,
)
from mmopt.paths import Path, PolylinePath, SinusoidPath, SplinePath, check_height, raised
from mmopt.ranges import moved_obstacle, parse_ranges
from mmopt.robot.model import MOUNT_HEIGHT
from mmopt.robot.puma560 import QD_MAX, QDD_MAX, Puma560
from mmopt.robot.reach import derived_bands, sampled_reach
from mmopt.robot.urdf import UrdfArmModel
from mmopt.robot.workspace import Reach, check_bands
from mmopt.robot.workspace import reach as puma_reach
from mmopt.timeopt import gripper_profile
from mmopt.values import MAX_MAGNITUDE, is_flag, is_plain_number, is_real, is_whole


@dataclass(frozen=True)
class SimSettings:
    """How a run is simulated.

    Attributes:
        t_max: Simulated time limit [s].
        seed: Seed of the odometry noise.
        odometry_noise: Standard deviation of the odometry's position noise, per axis [m].
        base_lag: Time constant of the base's first-order velocity lag [s]; 0 for none.
        base_accel_max: The base's acceleration limit [m/s^2]; 0 for none.
    """

    t_max: float = 250.0
    seed: int = 0
    odometry_noise: float = 0.0
    base_lag: float = 0.0
    base_accel_max: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_max", check_positive("sim", "t_max", self.t_max))
        for name in ("odometry_noise", "base_lag", "base_accel_max"):
            object.__setattr__(self, name, check_non_negative("sim", name, getattr(self, name)))
        if not is_whole(self.seed) or self.seed < 0:
            raise ConfigError("sim.seed", self.seed, "a whole number >= 0")
        object.__setattr__(self, "seed", int(self.seed))


@dataclass(frozen=True)
class RobotSettings:
    """Which arm the simulator drives.

    Attributes:
        arm: ``"puma560"`` (the paper's robot: IK, joint servo, limits, FK), ``"ideal"``
            (an ideal Cartesian positioner) or ``"urdf"`` (an arm a URDF describes,
            :mod:`mmopt.robot.urdf`; what ``model`` or ``urdf`` makes it).
        servo: The Puma's joint servo: ``"exact"`` within a tick (speed-limited) or
            ``"pd"`` (a 1 kHz PD loop).
        qd_max: The joint speed limits [rad/s], one per joint (the Puma's default
            :data:`mmopt.robot.puma560.QD_MAX`, assumed values: set the rated ones here;
            a URDF arm's from its URDF).
        qdd_max: The joint acceleration limits [rad/s^2] (the time-optimal baselines';
            the Puma's default :data:`mmopt.robot.puma560.QDD_MAX`, assumed likewise).
        model: An example-robot-data robot by its loader name (``"ur5"``), or
        urdf: a URDF file (relative to the problem file).
        gripper_frame: The frame of ``model``/``urdf`` that follows the path.
        mount: The arm's root on the base [m]; ``rpy``: its roll, pitch, yaw [rad]. On a
            differential base both are in the base's own frame, which turns with it.
        base: ``"holonomic"`` or ``"differential"`` (a unicycle whose point ``lead`` ahead
            of its axle the laws drive: :class:`mmopt.sim.platform.UnicycleStep`,
            docs/differential_base.md).
        lead: How far ahead of a differential base's axle its driven point lies [m]: the
            base position r_b the laws, the bands and the obstacles see, and the arm's
            axis (default: a URDF arm's shoulder, where the URDF puts it; else
            :data:`LEAD`; :meth:`lead_xy`).
        base_speed_max: A differential base's forward speed limit [m/s] (None: none).
        turn_rate_max: A differential base's turn-rate limit [rad/s] (None: none).
    """

    arm: str = "puma560"
    servo: str = "exact"
    qd_max: tuple[float, ...] | None = None
    qdd_max: tuple[float, ...] | None = None
    model: str | None = None
    urdf: str | None = None
    gripper_frame: str | None = None
    mount: tuple[float, ...] = (0.0, 0.0, 0.0)
    rpy: tuple[float, ...] = (0.0, 0.0, 0.0)
    base: str = "holonomic"
    lead: float | None = None
    base_speed_max: float | None = None
    turn_rate_max: float | None = None
    #: The joint limits the settings were given (the others are the arm's own).
    given_limits: tuple[str, ...] = dc_field(default=(), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        given = tuple(n for n in ("qd_max", "qdd_max") if getattr(self, n) is not None)
        object.__setattr__(self, "given_limits", given)
        check_choice("robot", "arm", self.arm, ARMS)
        check_choice("robot", "servo", self.servo, SERVOS)
        check_choice("robot", "base", self.base, BASES)
        for name in ("lead", "base_speed_max", "turn_rate_max"):
            if (value := getattr(self, name)) is None:
                continue
            if self.base != "differential":
                needs = 'no value unless robot.base = "differential"'
                raise ConfigError(f"robot.{name}", value, needs)
            object.__setattr__(self, name, check_positive("robot", name, value))
        if self.lead is not None and not MIN_LEAD <= self.lead <= MAX_LEAD:
            raise ConfigError("robot.lead", self.lead, f"a lead in [{MIN_LEAD:g}, {MAX_LEAD:g}] m")
        for name in ("mount", "rpy"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) and abs(v) <= 1e9 for v in value):
                raise ConfigError(f"robot.{name}", list(value), "three finite numbers")
            object.__setattr__(self, name, tuple(float(v) for v in value))
        described = self.model is not None or self.urdf is not None
        if described and self.arm == "puma560":
            object.__setattr__(self, "arm", "urdf")
        if self.arm == "urdf" and not described:
            raise ConfigError("robot.arm", "urdf", "robot.model or robot.urdf beside it")
        if self.arm == "urdf" or described:
            arm = self.urdf_arm()  # loads and checks the arm, its frame and its limits
            limits = (arm.qd_max, arm.qdd_max)
        else:
            puma = self.puma()  # checks the limits
            limits = (puma.qd_max, puma.qdd_max)
        object.__setattr__(self, "qd_max", tuple(limits[0].tolist()))
        object.__setattr__(self, "qdd_max", tuple(limits[1].tolist()))
        if self.base == "differential":
            self.lead_xy()  # refuses a shoulder too close to the axle to steer by

    @property
    def arm_name(self) -> str:
        """The arm in words: "the Puma 560", "an ideal arm", "ur5", or the URDF file."""
        if self.arm == "urdf":
            return self.model or FilePath(self.urdf or "").name
        return "the Puma 560" if self.arm == "puma560" else "an ideal arm"

    def reach(self) -> Reach | None:
        """The arm's reach about its shoulder (:mod:`mmopt.robot.reach`): the Puma's
        analytic one (its wrist centre), a URDF arm's sampled one (its gripper frame, worked
        out once per process and settings); None for an ideal arm."""
        if self.arm == "puma560":
            return puma_reach(self.puma())
        if self.arm == "urdf":
            return _sampled_reach(self)
        return None

    def derived_bands(self) -> Bands | None:
        """The bands :func:`mmopt.robot.reach.derived_bands` gives for this arm (None for
        an ideal arm): a URDF arm's default bands."""
        r = self.reach()
        return None if r is None else derived_bands(r)

    def lead_xy(self) -> tuple[float, float]:
        """A differential base's driven point in its frame, from the axle midpoint [m]:
        ``(lead, 0)`` where ``lead`` is set; else a URDF arm's shoulder (the point the laws
        move is the arm's axis; the URDF's base frame on the axle midpoint); else
        ``(LEAD, 0)``.

        Raises:
            ConfigError: if the shoulder is less than :data:`MIN_LEAD` ahead of the axle.
        """
        if self.lead is not None:
            return (self.lead, 0.0)
        if self.arm != "urdf":
            return (LEAD, 0.0)
        x, y = (float(v) for v in self.urdf_arm().shoulder[:2])
        if x < MIN_LEAD:
            raise ConfigError(
                "robot.lead",
                None,
                f"a lead >= {MIN_LEAD:g} m here (or the arm mounted ahead of the axle, "
                f"robot.mount's x): its shoulder is {x:.4g} m ahead, too little to steer by",
            )
        return (x, y)

    def puma(self) -> Puma560:
        """The Puma 560 with these joint limits (a ConfigError names a bad limit)."""
        if self.arm == "urdf":
            raise ConfigError("robot.arm", "urdf", "the Puma 560 here (this needs the paper's arm)")
        return Puma560(
            QD_MAX if self.qd_max is None else self.qd_max,
            QDD_MAX if self.qdd_max is None else self.qdd_max,
        )

    def shoulder_height(self) -> float:
        """The shoulder's height above the floor [m]: a URDF arm's where its mount puts it
        (the base frame's origin on the floor); the Puma's (and the ideal positioner's in
        its place) d1 above its mounting surface, :data:`~mmopt.robot.model.MOUNT_HEIGHT`
        above the floor."""
        if self.arm == "urdf":
            return float(self.urdf_arm().shoulder[2])
        return MOUNT_HEIGHT + float(Puma560().d[0])

    def urdf_arm(self) -> UrdfArmModel:
        """The URDF arm of ``model`` or ``urdf`` (:class:`~mmopt.robot.urdf.UrdfArmModel`),
        loaded once per process and settings."""
        limits = []
        for name in ("qd_max", "qdd_max"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, list | tuple):
                raise ConfigError(f"robot.{name}", value, "one positive number a joint")
            limits.append(None if value is None else tuple(value))
        return _urdf_arm(self.model, self.urdf, self.gripper_frame, self.mount, self.rpy, *limits)


@functools.lru_cache(maxsize=32)
def _sampled_reach(robot: RobotSettings) -> Reach:
    return sampled_reach(robot.urdf_arm())


#: A differential base's default lead: its driven point this far ahead of the axle [m].
LEAD = 0.2
#: The least lead a differential base is steered by [m].
MIN_LEAD = 0.05
#: The longest lead accepted [m].
MAX_LEAD = 2.0


@functools.lru_cache(maxsize=32)
def _urdf_arm(
    model: str | None,
    urdf: str | None,
    frame: str | None,
    mount: tuple[float, ...],
    rpy: tuple[float, ...],
    qd_max: tuple[float, ...] | None,
    qdd_max: tuple[float, ...] | None,
) -> UrdfArmModel:
    return UrdfArmModel.load(model, urdf, frame, mount, rpy, qd_max, qdd_max)


#: The problem file's settings sections, by table name, and the class each is read into
#: (its fields the table's keys; the docs' problem-file reference is made from them).
SETTINGS_SECTIONS: dict[str, type] = {
    "bands": Bands,
    "field": ObstacleField,
    "gains": Gains,
    "escape": Escape,
    "rates": Rates,
    "robot": RobotSettings,
    "qp": QPSettings,
    "mpc": MPCSettings,
    "timeopt": TimeOptSettings,
    "sim": SimSettings,
}


@dataclass(frozen=True)
class Problem:
    """Everything a run needs: parameters, path, obstacles, start and simulation settings.

    Attributes:
        name: Short identifier, used for output folders.
        description: What the problem shows.
        path: The desired gripper path r_dg(s).
        obstacles: The obstacles in the plane.
        base_start: The base's starting position (x, y) [m].
        s_start: The starting path parameter.
        gripper_start: The gripper's start (x, y, z) [m] (z from the shoulder's height, as
            r_dg), or None: on the desired point r_dg(s_start) (zero tracking error).
        heading_start: A differential base's starting heading [rad] (0: along +x).
        deliberate: True if the path is meant to break the height restriction.
        from_floor: The path and the gripper's start as a file with ``[path] heights =
            "floor"`` gives them, their heights from the floor (None: from the shoulder,
            the paper's). Then ``path`` and ``gripper_start`` are made from them, lowered
            by the robot's shoulder height (:meth:`RobotSettings.shoulder_height`): the
            task stays where it is in the room when the mount moves.
        source: The file the problem was read from, if any.
        verify_ranges: Parameter ranges and obstacle placements the bound searches may vary
            (``[verify] ranges``; :mod:`mmopt.ranges`).
    """

    name: str
    path: Path
    description: str = ""
    bands: Bands = dc_field(default_factory=Bands)
    field: ObstacleField = dc_field(default_factory=ObstacleField)
    gains: Gains = dc_field(default_factory=Gains)
    escape: Escape = dc_field(default_factory=Escape)
    rates: Rates = dc_field(default_factory=Rates)
    obstacles: tuple[Obstacle, ...] = ()
    base_start: tuple[float, float] = (0.0, -0.6)
    s_start: float = 0.0
    gripper_start: tuple[float, float, float] | None = None
    heading_start: float = 0.0
    sim: SimSettings = dc_field(default_factory=SimSettings)
    robot: RobotSettings = dc_field(default_factory=RobotSettings)
    qp: QPSettings = dc_field(default_factory=QPSettings)
    mpc: MPCSettings = dc_field(default_factory=MPCSettings)
    timeopt: TimeOptSettings = dc_field(default_factory=TimeOptSettings)
    verify_ranges: tuple = ()
    deliberate: bool = False
    from_floor: tuple[Path, tuple[float, float, float] | None] | None = None
    source: str | None = None
    _v0_table: list = dc_field(default_factory=list, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_name("name", self.name)
        if self.from_floor is not None:  # (the shoulder's frame made from the floor's)
            path, gripper = self.from_floor
            dz = -self.robot.shoulder_height()
            object.__setattr__(self, "path", raised(path, dz))
            if gripper is not None:
                object.__setattr__(self, "gripper_start", (gripper[0], gripper[1], gripper[2] + dz))
        check_height(self.path, self.bands, self.deliberate)
        if self.robot.arm == "puma560":
            check_bands(self.bands)
        elif self.robot.arm == "urdf":
            reach = self.robot.reach()
            assert reach is not None  # (a URDF arm has one)
            check_bands(self.bands, arm=(self.robot.arm_name, reach))
        if not 0.0 <= self.s_start < self.path.s_end:
            raise ConfigError("start.s", self.s_start, f"a value in [0, {self.path.s_end:.4g})")
        if not math.isfinite(self.heading_start) or abs(self.heading_start) > 1e3:
            raise ConfigError("start.heading", self.heading_start, "a finite angle [rad]")
        if self.heading_start != 0.0 and self.robot.base != "differential":
            raise ConfigError(
                "start.heading", self.heading_start, '0 unless robot.base = "differential"'
            )
        if self.robot.base == "differential":
            for name in ("base_lag", "base_accel_max"):
                if (value := getattr(self.sim, name)) > 0.0:
                    needs = '0 on a differential base (robot.base = "differential")'
                    raise ConfigError(f"sim.{name}", value, needs)

    def v0_table(self) -> tuple[Any, Any]:
        """The toppra speed profile (s grid, v0 [m/s]) of ``gains.v0_profile = "toppra"``,
        computed on first use (:func:`mmopt.timeopt.gripper_profile`)."""
        if not self._v0_table:
            self._v0_table.append(gripper_profile(self))
        return self._v0_table[0]

    def nominal_speed(self, s: Any) -> Any:
        """v0 of eq. (10) at path parameters ``s`` [m/s]: ``gains.v0``, or the profile."""
        if self.gains.v0_profile == "constant":
            return self.gains.v0
        grid, speed = self.v0_table()
        return np.interp(s, grid, speed)

    def peak_nominal_speed(self) -> float:
        """The largest v0 the law can use [m/s] (eq. 15's bound takes it)."""
        if self.gains.v0_profile == "constant":
            return self.gains.v0
        return float(max(self.v0_table()[1]))

    def with_fields(self, settings: Mapping[str, Any]) -> Problem:
        """This problem with each field of ``settings`` set, parsed and validated as its file
        would be: ``problem.with_fields({"gains.v_max": 0.25, "obstacles[0].at": [1, -0.2]})``.

        Field paths are :mod:`mmopt.fields`'s, the problem file's own keys.

        Raises:
            ProblemFileError: naming the field and what was expected, if a path leads
                nowhere or a value makes the problem invalid.
        """
        data = self.to_data()
        file = self.source or "<problem>"
        for field, value in settings.items():
            set_field(data, field, value, file)
        return parse_problem(data, file)

    def with_values(self, settings: Mapping[str, Any]) -> Problem:
        """:meth:`with_fields` for the verifier's own cases of an already checked problem:
        the same problem, validated by the same constructors, made by
        :func:`dataclasses.replace` instead of writing out and parsing the file's data (a
        search makes one per sample). It keeps the problem's checked
        ``[verify] ranges`` and warns of nothing. Fields it takes: a section's number,
        string or flag (``"gains.v_max"``, ``"rates.profile"``, ``"robot.arm"``) and a point
        obstacle's position (``"obstacles[0].at"``); any other goes through
        :meth:`with_fields`.

        Raises:
            ProblemFileError: naming the field, as :meth:`with_fields` does.
        """
        changed: dict[str, dict[str, Any]] = {}
        obstacles = list(self.obstacles)
        for field, value in settings.items():
            numbers = value if isinstance(value, list | tuple) else [value]
            for v in numbers:  # the files' limit on every number that enters
                if is_real(v) and not is_plain_number(v):
                    raise ProblemFileError(
                        self.source or "<problem>",
                        field,
                        value,
                        f"finite numbers of magnitude <= {MAX_MAGNITUDE:g}",
                    )
            if (k := moved_obstacle(field)) is not None:
                if k < len(obstacles) and isinstance(obstacles[k], PointObstacle):
                    try:
                        obstacles[k] = PointObstacle(at=value)
                    except ConfigError as err:
                        where = self.source or "<problem>"
                        raise ProblemFileError(where, field, value, err.expected) from None
                    continue
                return self.with_fields(settings)
            section, _, name = field.partition(".")
            table = getattr(self, section, None) if section in SETTINGS_SECTIONS else None
            old = getattr(table, name, None) if table is not None and "." not in name else None
            if isinstance(old, bool) and is_flag(value):
                changed.setdefault(section, {})[name] = bool(value)
            elif isinstance(old, float) and is_real(value):
                changed.setdefault(section, {})[name] = float(value)
            elif isinstance(old, str) and isinstance(value, str):
                changed.setdefault(section, {})[name] = value
            else:
                return self.with_fields(settings)
        try:
            parts = {key: replace(getattr(self, key), **kw) for key, kw in changed.items()}
            return replace(self, obstacles=tuple(obstacles), **parts)
        except ConfigError as err:
            raise _in_file(self.source or "<problem>", err) from None

    def to_data(self) -> dict[str, Any]:
        """The problem as a problem file's data (what :func:`read_toml` gives), every
        section written out: ``parse_problem(p.to_data()) == p``. Made afresh from the
        fields, so a problem changed with :func:`dataclasses.replace` writes its changes."""
        data: dict[str, Any] = {"name": self.name}
        if self.description:
            data["description"] = self.description
        for key in ("bands", "field", "gains", "escape", "rates", "robot", "qp", "mpc", "timeopt"):
            data[key] = _table(getattr(self, key))
        if self.robot.arm == "urdf":  # a URDF arm's own limits stay its URDF's, not data
            for limit in {"qd_max", "qdd_max"} - set(self.robot.given_limits):
                data["robot"].pop(limit, None)
        data["sim"] = _table(self.sim)
        path, gripper = (
            (self.path, self.gripper_start) if self.from_floor is None else self.from_floor
        )
        data["path"] = {"kind": _PATH_KINDS[type(path)], **_table(path)}
        if self.from_floor is not None:
            data["path"]["heights"] = "floor"
        if self.deliberate:
            data["path"]["deliberate"] = True
        data["obstacles"] = [_obstacle_data(o) for o in self.obstacles]
        data["start"] = {"base": list(self.base_start), "s": self.s_start}
        if gripper is not None:
            data["start"]["gripper"] = list(gripper)
        if self.heading_start != 0.0:
            data["start"]["heading"] = self.heading_start
        if self.verify_ranges:
            data["verify"] = {"ranges": [r.to_data() for r in self.verify_ranges]}
        return data

    def with_ideal_rates(self, hz: float = 1000.0) -> Problem:
        """The problem as the theorems state it: every loop at ``hz``, exact odometry, a base
        whose velocity is its command (no lag, no acceleration limit), and the gripper law
        in its continuous form with the continuous equivalent of this problem's gain
        (:meth:`ideal_rates_settings`)."""
        return self.with_values(self.ideal_rates_settings(hz))

    def ideal_rates_settings(self, hz: float = 1000.0) -> dict[str, Any]:
        """The fields :meth:`with_ideal_rates` sets, by field path."""
        return ideal_rates_settings(self.gains, self.rates.arm_hz, hz)


def ideal_rates_settings(gains: Gains, arm_hz: float, hz: float) -> dict[str, Any]:
    """The fields :meth:`Problem.with_ideal_rates` sets, by field path, for a problem's
    ``gains`` at its arm rate ``arm_hz`` [Hz], or N cases' stacked (their gains then an (N,)
    column: :meth:`mmopt.sim.cases.CaseStack.with_values` takes them)."""
    return {
        "rates.profile": "ideal",
        "rates.arm_hz": hz,
        "rates.base_hz": hz,
        "rates.odometry_hz": hz,
        "gains.gamma": gains.gamma_continuous(arm_hz),
        "gains.gripper": "velocity",
        "sim.odometry_noise": 0.0,
        "sim.base_lag": 0.0,
        "sim.base_accel_max": 0.0,
    }


# ------------------------------------------------------------------------------------ writing
_PATH_KINDS = {SinusoidPath: "sinusoid", PolylinePath: "polyline", SplinePath: "spline"}


def _plain(v: Any) -> Any:
    """A field's value as TOML data: tuples (points, point lists) as lists."""
    return [_plain(x) for x in v] if isinstance(v, tuple | list) else v


def _table(obj: Any) -> dict[str, Any]:
    """A section's dataclass as its table: each init field, unset ones (None) left out."""
    return {
        f.name: _plain(getattr(obj, f.name))
        for f in fields(obj)
        if f.init and getattr(obj, f.name) is not None
    }


def _obstacle_data(o: Obstacle) -> dict[str, Any]:
    if isinstance(o, PointObstacle):
        return {"kind": "point", "at": list(o.at)}
    if isinstance(o, SegmentObstacle):
        return {"kind": "segment", "from": list(o.start), "to": list(o.end)}
    if isinstance(o, PolygonObstacle):
        return {"kind": "polygon", "vertices": _plain(o.vertices)}
    raise TypeError(f"no problem-file form for {type(o).__name__}")


# ------------------------------------------------------------------------------------ parsing
def _is_point(v: Any, dim: int) -> bool:
    return isinstance(v, list) and len(v) == dim and all(is_plain_number(c) for c in v)


class _Reader:
    """Takes a TOML table key by key, checking types; unknown keys left over are errors."""

    def __init__(self, file: str, section: str, table: Any) -> None:
        self.file, self.section = file, section
        if not isinstance(table, dict):
            raise ProblemFileError(file, section, table, "a table")
        self.table = dict(table)
        self.known: list[str] = []

    def _take(self, key: str) -> bool:
        """Note ``key`` as known here; True if the table has it."""
        if key not in self.known:
            self.known.append(key)
        return key in self.table

    def _name(self, key: str) -> str:
        return f"{self.section}.{key}" if self.section else key

    def error(self, key: str, value: Any, expected: str) -> ProblemFileError:
        return ProblemFileError(self.file, self._name(key), value, expected)

    def number(self, key: str) -> float | None:
        if not self._take(key):
            return None
        v = self.table.pop(key)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(key, v, "a number")
        if not math.isfinite(v):
            raise self.error(key, v, "a finite number")
        if abs(v) > MAX_MAGNITUDE:
            raise self.error(key, v, f"a number of magnitude <= {MAX_MAGNITUDE:g}")
        return float(v)

    def integer(self, key: str) -> int | None:
        if not self._take(key):
            return None
        v = self.table.pop(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, v, "a whole number")
        return v

    @overload
    def string(self, key: str, required: Literal[True]) -> str: ...
    @overload
    def string(self, key: str, required: bool = False) -> str | None: ...
    def string(self, key: str, required: bool = False) -> str | None:
        if not self._take(key):
            if required:
                raise self.error(key, None, "a string (the key is missing)")
            return None
        v = self.table.pop(key)
        if not isinstance(v, str):
            raise self.error(key, v, "a string")
        return v

    def boolean(self, key: str) -> bool | None:
        if not self._take(key):
            return None
        v = self.table.pop(key)
        if not isinstance(v, bool):
            raise self.error(key, v, "true or false")
        return v

    def points(self, key: str, dim: int) -> list[list[float]]:
        """A required list of points, each a list of ``dim`` finite numbers [m]."""
        shape = f"[{', '.join('xyz'[:dim])}]"
        if not self._take(key):
            raise self.error(key, None, f"a list of {shape} points (the key is missing)")
        v = self.table.pop(key)
        if not (isinstance(v, list) and all(_is_point(p, dim) for p in v)):
            raise self.error(
                key, v, f"a list of points, each {shape} in finite metres, |x| <= {MAX_MAGNITUDE:g}"
            )
        return [[float(c) for c in p] for p in v]

    @overload
    def point(self, key: str, dim: int, required: Literal[True] = True) -> list[float]: ...
    @overload
    def point(self, key: str, dim: int, required: bool) -> list[float] | None: ...
    def point(self, key: str, dim: int, required: bool = True) -> list[float] | None:
        """A point: a list of ``dim`` finite numbers [m]."""
        shape = f"[{', '.join('xyz'[:dim])}]"
        if not self._take(key):
            if required:
                raise self.error(key, None, f"a point {shape} (the key is missing)")
            return None
        v = self.table.pop(key)
        if not _is_point(v, dim):
            raise self.error(key, v, f"a point {shape} in finite metres, |x| <= {MAX_MAGNITUDE:g}")
        return [float(c) for c in v]

    def sub(self, key: str) -> _Reader | None:
        if not self._take(key):
            return None
        return _Reader(self.file, self._name(key), self.table.pop(key))

    def done(self) -> None:
        if self.table:
            key = sorted(self.table)[0]
            known = ", ".join(self.known) or "none"
            raise self.error(
                key, self.table[key], f"a known key here (unknown keys are errors): {known}"
            )

    def kwargs(
        self,
        numbers: tuple[str, ...] = (),
        strings: tuple[str, ...] = (),
        booleans: tuple[str, ...] = (),
    ) -> dict[str, Any]:
        """The given keys that are present, typed, as keyword arguments."""
        out: dict[str, Any] = {}
        for k in numbers:
            if (v := self.number(k)) is not None:
                out[k] = v
        for k in strings:
            if (text := self.string(k)) is not None:
                out[k] = text
        for k in booleans:
            if (v := self.boolean(k)) is not None:
                out[k] = v
        return out

    def build(self, cls: type, **kwargs: Any) -> Any:
        """``cls(**kwargs)``, a ConfigError turned into one that names the file."""
        self.done()
        try:
            return cls(**kwargs)
        except ConfigError as err:
            raise _in_file(self.file, err) from None


def _in_file(file: str, err: ConfigError) -> ProblemFileError:
    if isinstance(err, ProblemFileError):
        return err
    return ProblemFileError(file, err.field, err.value, err.expected)


#: Where a path's heights are measured from (``[path] heights``).
HEIGHTS = ("shoulder", "floor")


def _read_path(r: _Reader) -> tuple[Path, bool]:
    kind = r.string("kind", required=True)
    deliberate = bool(r.boolean("deliberate"))
    if kind == "sinusoid":
        kw = r.kwargs(numbers=("x0", "x1", "y0", "amplitude", "wavelength", "phase", "z"))
        return r.build(SinusoidPath, **kw), deliberate
    if kind == "polyline":
        return r.build(PolylinePath, points=tuple(map(tuple, r.points("points", 3)))), deliberate
    if kind == "spline":
        return r.build(
            SplinePath, waypoints=tuple(map(tuple, r.points("waypoints", 3)))
        ), deliberate
    raise r.error("kind", kind, "one of 'sinusoid', 'polyline', 'spline'")


def _read_obstacle(r: _Reader) -> Obstacle:
    kind = r.string("kind", required=True)
    if kind == "point":
        return r.build(PointObstacle, at=tuple(r.point("at", 2)))
    if kind == "segment":
        a, b = r.point("from", 2), r.point("to", 2)
        return r.build(SegmentObstacle, start=tuple(a), end=tuple(b))
    if kind == "polygon":
        return r.build(PolygonObstacle, vertices=tuple(map(tuple, r.points("vertices", 2))))
    raise r.error("kind", kind, "one of 'point', 'segment', 'polygon'")


def _read_settings(top: _Reader, file: str) -> dict[str, Any]:
    """The problem file's settings sections (``[bands]`` ... ``[sim]``), each built and
    checked, by the Problem field each sets; a URDF arm's bands derived where the file
    gives none."""
    parts: dict[str, Any] = {}
    sections = {
        "bands": (Bands, ("r_min", "r_la", "r_lg", "r_ug", "r_ua", "r_max"), (), ()),
        "field": (ObstacleField, ("r_l", "r_u"), ("policy",), ()),
        "gains": (Gains, ("v_max", "v0", "gamma"), ("gripper", "v0_profile"), ()),
        "escape": (Escape, ("tol", "kappa"), ("side",), ("enabled",)),
        "rates": (Rates, ("arm_hz", "base_hz", "odometry_hz"), ("profile",), ()),
        "robot": (
            RobotSettings,
            ("lead", "base_speed_max", "turn_rate_max"),
            ("arm", "servo", "model", "urdf", "gripper_frame", "base"),
            (),
        ),
    }
    for key, (cls, nums, strs, bools) in sections.items():
        if (r := top.sub(key)) is not None:
            kw = r.kwargs(nums, strs, bools)
            if key == "robot":  # the joint limits, a number a joint
                for limit in ("qd_max", "qdd_max"):
                    if r._take(limit):  # checked by RobotSettings: one positive number a joint
                        kw[limit] = r.table.pop(limit)
                for place in ("mount", "rpy"):
                    if (value := r.point(place, 3, required=False)) is not None:
                        kw[place] = tuple(value)
                if kw.get("urdf") is not None:  # relative to the problem file
                    kw["urdf"] = str(FilePath(file).parent / kw["urdf"])
            parts[key] = r.build(cls, **kw)
    if "bands" not in parts and "robot" in parts and parts["robot"].arm == "urdf":
        parts["bands"] = parts["robot"].derived_bands()  # (the rule of mmopt.robot.reach)
    if (r := top.sub("qp")) is not None:
        nums = ("w_track", "k_p", "w_progress", "w_base", "w_arm", "alpha", "eps", "yaw_rate_max")
        nums += ("base_lag", "odometry_noise")
        kw = r.kwargs(numbers=nums, strings=("solver",), booleans=("escape",))
        if (sides := r.integer("sides")) is not None:
            kw["sides"] = sides
        parts["qp"] = r.build(QPSettings, **kw)
    if (r := top.sub("mpc")) is not None:
        nums = ("horizon", "step", "w_track", "w_progress", "w_arm", "w_base", "margin")
        nums += ("base_lag", "base_accel", "turn_rate_max", "eps")
        kw = r.kwargs(numbers=nums, strings=("solver",))
        parts["mpc"] = r.build(MPCSettings, **kw)
    if (r := top.sub("timeopt")) is not None:
        kw = r.kwargs(numbers=("gripper_speed", "gripper_accel", "base_accel"))
        if (n := r.integer("grid")) is not None:
            kw["grid"] = n
        parts["timeopt"] = r.build(TimeOptSettings, **kw)
    if (r := top.sub("sim")) is not None:
        kw = r.kwargs(numbers=("t_max", "odometry_noise", "base_lag", "base_accel_max"))
        if (seed := r.integer("seed")) is not None:
            kw["seed"] = seed
        parts["sim"] = r.build(SimSettings, **kw)
    return parts


def _read_start(top: _Reader) -> dict[str, Any]:
    """The ``[start]`` section's values, by the Problem field each sets."""
    parts: dict[str, Any] = {}
    if (r := top.sub("start")) is not None:
        if (base := r.point("base", 2, required=False)) is not None:
            parts["base_start"] = tuple(base)
        if (s := r.number("s")) is not None:
            parts["s_start"] = s
        if (gripper := r.point("gripper", 3, required=False)) is not None:
            parts["gripper_start"] = tuple(gripper)
        if (heading := r.number("heading")) is not None:
            parts["heading_start"] = heading
        r.done()
    return parts


def parse_problem(
    data: dict[str, Any], file: str = "<problem>", *, ranges: tuple | None = None
) -> Problem:
    """A validated Problem from the parsed TOML ``data`` (``file`` names it in errors).

    ``ranges``, if given, are the problem's ``verify_ranges`` instead of its ``[verify]``
    section, and a start near an obstacle is not warned of: the verifier's own cases of an
    already checked problem (:func:`mmopt.ranges.cases`).
    """
    top = _Reader(file, "", data)
    name = top.string("name", required=True)
    description = top.string("description") or ""
    parts = _read_settings(top, file)
    r = top.sub("path")
    if r is None:
        raise ProblemFileError(file, "path", None, "a [path] table (the desired gripper path)")
    heights = r.string("heights") or "shoulder"
    if heights not in HEIGHTS:
        raise r.error("heights", heights, "one of 'shoulder' (the paper's), 'floor'")
    path, deliberate = _read_path(r)
    obstacles = top.table.pop("obstacles", []) if top._take("obstacles") else []
    if not isinstance(obstacles, list):
        raise ProblemFileError(file, "obstacles", obstacles, "an array of tables [[obstacles]]")
    parts["obstacles"] = tuple(
        _read_obstacle(_Reader(file, f"obstacles[{i}]", o)) for i, o in enumerate(obstacles)
    )
    items = None
    if (r := top.sub("verify")) is not None:
        if r._take("ranges"):
            items = r.table.pop("ranges")
        r.done()
    parts |= _read_start(top)
    top.done()
    if heights == "floor":
        parts["from_floor"] = (path, parts.get("gripper_start"))
    try:
        problem = Problem(
            name=name,
            description=description,
            path=path,
            deliberate=deliberate,
            source=file,
            **parts,
        )
        if ranges is not None:
            return replace(problem, verify_ranges=ranges)
        _check_duration(problem, file)
        _check_start(problem, file)
        _check_plausible(problem, file)
        if items is not None:  # each range's ends checked on the problem without them
            problem = replace(problem, verify_ranges=parse_ranges(items, problem))
        return problem
    except ConfigError as err:
        raise _in_file(file, err) from None


def implausible(problem: Problem) -> Iterator[tuple[str, float, str]]:
    """``(field, value, what was expected)`` for each value of ``problem`` that is legal
    but beyond what a mobile manipulator like the paper's makes sense of."""
    g = problem.gains
    if g.v_max > 2.0:
        yield "gains.v_max", g.v_max, "at most 2 m/s, a mobile base's top speed"
    if g.v0 > g.v_max:
        yield "gains.v0", g.v0, f"at most gains.v_max = {g.v_max:g} m/s (the base keeps up)"
    for section, s in (("sim", problem.sim), ("qp", problem.qp)):
        if s.base_lag > 5.0:
            yield f"{section}.base_lag", s.base_lag, "at most 5 s of velocity lag"
        if s.odometry_noise > 0.1:
            yield f"{section}.odometry_noise", s.odometry_noise, "at most 0.1 m of noise"


def _check_plausible(problem: Problem, file: str) -> None:
    """A legal but implausible value (:func:`implausible`) is warned of, naming the field."""
    for field, value, expected in implausible(problem):
        warnings.warn(
            f"{file}: {field} = {value:g} is legal but suspicious: expected {expected}",
            stacklevel=3,
        )


def _check_duration(problem: Problem, file: str) -> None:
    """A run shorter than one arm period runs no tick: refused, naming the period."""
    period = 1.0 / float(problem.rates.arm_hz)
    if problem.sim.t_max < period:
        raise ProblemFileError(
            file,
            "sim.t_max",
            problem.sim.t_max,
            f"at least one arm period, 1 / rates.arm_hz = {period:.6g} s (no tick runs in less)",
        )


def _check_start(problem: Problem, file: str) -> None:
    """A file's start inside an obstacle is refused; one within an obstacle's R_L (legal:
    Theorem 2.1's case) is warned of."""
    base = np.asarray(problem.base_start, dtype=np.float64)
    for k, ob in enumerate(problem.obstacles):
        distance = float(ob.offset(base).distance)
        if distance <= 0.0:
            raise ProblemFileError(
                file,
                "start.base",
                list(problem.base_start),
                f"a base position outside every obstacle (it is inside obstacles[{k}])",
            )
        if distance < problem.field.r_l:
            warnings.warn(
                f"{file}: start.base = {list(problem.base_start)} is {distance:.3g} m from "
                f"obstacles[{k}], within its R_L = {problem.field.r_l} m",
                stacklevel=3,
            )
    s = np.array([problem.s_start])
    gripper = (
        problem.path.position(s)[0] if problem.gripper_start is None else problem.gripper_start
    )
    r_gb = np.asarray(gripper, dtype=np.float64) - np.r_[base, 0.0]
    rho, d, bands = float(np.hypot(r_gb[0], r_gb[1])), float(np.linalg.norm(r_gb)), problem.bands
    if rho < bands.r_min - START_TOL or d > bands.r_max + START_TOL:
        warnings.warn(
            f"{file}: start.base = {list(problem.base_start)} puts the gripper's start outside "
            f"the bands (rho {rho:.4g} m, R_min {bands.r_min:.4g} m; d {d:.4g} m, R_max "
            f"{bands.r_max:.4g} m): eq. (14) is broken from t = 0",
            stacklevel=3,
        )


#: How far outside the bands a start may lie and count as on them [m] (a state a search
#: found on R_max, written out to 17 digits, is on it).
START_TOL = 1e-6
#: The largest problem or sweep file read [bytes] (a 10^4-vertex polygon is about 0.3 MB).
MAX_FILE_BYTES = 8 * 1024 * 1024


def read_toml(path: str | FilePath, what: str = "problem file") -> dict[str, Any]:
    """The parsed TOML of ``path`` (``what`` it is, for the message).

    Raises:
        ProblemFileError: if the file cannot be read, is not UTF-8 or is not valid TOML.
    """
    if not isinstance(path, str | os.PathLike):
        raise ConfigError("path", path, f"the path of a {what} (a str or a pathlib.Path)")
    file = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ProblemFileError(file, "file", file, f"a readable {what} ({err.strerror})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ProblemFileError(
            file, "file", f"more than {MAX_FILE_BYTES} bytes", f"a {what} of at most that size"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ProblemFileError(
            file, "file", f"byte {err.start}", f"a {what} in UTF-8 text ({err.reason})"
        ) from None
    return parse_toml(text, file)


def parse_toml(text: str, file: str) -> dict[str, Any]:
    """``text`` parsed as TOML; :class:`ProblemFileError` naming ``file`` for anything that
    is not (a syntax error, an integer literal past Python's digit limit, nesting too deep).
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProblemFileError(file, "toml", str(err), "valid TOML") from None
    except (ValueError, RecursionError, MemoryError) as err:  # what tomllib lets through
        reason = str(err).split(";")[0] or type(err).__name__
        raise ProblemFileError(file, "toml", reason, "valid TOML within Python's limits") from None


def load_problem(path: str | FilePath) -> Problem:
    """Read and validate a problem file.

    Raises:
        ProblemFileError: if the file cannot be read, is not valid TOML, or any field is
            invalid; the message names the file, the field, the value and what was expected.
    """
    return parse_problem(read_toml(path), str(path))
