"""Parameters of the paper's controller: frozen, validated, paper values as defaults.

Each class checks itself when it is built and raises :class:`mmopt.ConfigError`, naming the
field, the value and what was expected. Lengths are in metres, speeds in metres per second,
rates in hertz.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, fields
from itertools import pairwise
from typing import Any, Literal, TypeVar

import numpy as np

from mmopt.errors import ConfigError
from mmopt.values import MAX_MAGNITUDE, is_flag, is_plain_number, is_real, is_whole

T = TypeVar("T")

ObstaclePolicy = Literal["nearest", "capped_sum"]
EscapeSide = Literal["left", "right"]
GripperForm = Literal["position", "velocity"]
RateProfile = Literal["paper", "ideal"]

OBSTACLE_POLICIES: tuple[str, ...] = ("nearest", "capped_sum")
ESCAPE_SIDES: tuple[str, ...] = ("left", "right")
GRIPPER_FORMS: tuple[str, ...] = ("position", "velocity")
RATE_PROFILES: tuple[str, ...] = ("paper", "ideal")
V0_PROFILES: tuple[str, ...] = ("constant", "toppra")
ARMS: tuple[str, ...] = ("puma560", "ideal", "urdf")
BASES: tuple[str, ...] = ("holonomic", "differential")
SERVOS: tuple[str, ...] = ("exact", "pd")  # the Puma's joint servo


def check_finite(owner: str, name: str, value: object) -> float:
    """``value`` as a float, or ConfigError naming ``owner.name`` unless it is a finite real
    number (Python's or numpy's) of magnitude at most ``MAX_MAGNITUDE``."""
    if not is_real(value):
        raise ConfigError(f"{owner}.{name}", value, "a real number")
    if not is_plain_number(value):
        raise ConfigError(
            f"{owner}.{name}", value, f"a finite number of magnitude <= {MAX_MAGNITUDE:g}"
        )
    return float(value)  # type: ignore[arg-type]


def check_flag(owner: str, name: str, value: object) -> bool:
    """``value`` as a bool (Python's or numpy's), or ConfigError naming ``owner.name``."""
    if not is_flag(value):
        raise ConfigError(f"{owner}.{name}", value, "true or false")
    return bool(value)


def check_whole(owner: str, name: str, value: object, least: int) -> int:
    """``value`` as an int (Python's or numpy's, not a bool) of at least ``least``, or
    ConfigError naming ``owner.name``."""
    if not is_whole(value) or value < least:  # type: ignore[operator]
        raise ConfigError(f"{owner}.{name}", value, f"a whole number >= {least}")
    return int(value)  # type: ignore[call-overload]


def check_positive(owner: str, name: str, value: object) -> float:
    """``value`` as a float, or ConfigError naming ``owner.name`` if it is not > 0."""
    x = check_finite(owner, name, value)
    if x <= 0.0:
        raise ConfigError(f"{owner}.{name}", value, "a positive number")
    return x


def check_non_negative(owner: str, name: str, value: object) -> float:
    """``value`` as a float, or ConfigError naming ``owner.name`` if it is not >= 0."""
    x = check_finite(owner, name, value)
    if x < 0.0:
        raise ConfigError(f"{owner}.{name}", value, "a number >= 0")
    return x


#: What a name used as a folder under ``results/`` may be: one path component of letters,
#: digits, ``_``, ``.`` and ``-``, starting with a letter or digit (so never ``..``).
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")


def check_name(field: str, value: object) -> str:
    """``value`` if it can name an output folder (:data:`NAME_PATTERN`), else ConfigError.

    Problem and sweep names become folders (``results/<name>/``): a name with a separator,
    ``..`` or an absolute path would write outside ``results/``.
    """
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value):
        raise ConfigError(
            field, value, "a name of letters, digits, _ . - (starting with a letter or digit)"
        )
    return value


def check_backend(
    field: str,
    solver: object,
    own: tuple[str, ...],
    expected: str,
    kind: str | None = None,
    hint: str = "",
) -> str:
    """``solver`` if it is one of ``own`` (always there) or an installed qpsolvers backend;
    else ConfigError naming ``field``: ``kind`` (default ``expected``) for a value that is
    not a name, ``expected``, the installed backends and ``hint`` for one not installed."""
    if not isinstance(solver, str):
        raise ConfigError(field, solver, kind or expected)
    if solver not in own:
        import qpsolvers  # only here: a heavy import

        if solver not in qpsolvers.available_solvers:
            installed = ", ".join(sorted(qpsolvers.available_solvers))
            raise ConfigError(field, solver, f"{expected}: {installed}{hint}")
    return solver


def check_choice(owner: str, name: str, value: object, choices: tuple[str, ...]) -> str:
    """``value`` if it is one of ``choices``, else ConfigError naming ``owner.name``."""
    if value not in choices:
        raise ConfigError(f"{owner}.{name}", value, "one of " + ", ".join(map(repr, choices)))
    return str(value)


def _coerce_floats(obj: object, owner: str, names: tuple[str, ...], positive: bool) -> None:
    """Validate and store the named float fields of a frozen dataclass in place."""
    check = check_positive if positive else check_finite
    for name in names:
        object.__setattr__(obj, name, check(owner, name, getattr(obj, name)))


def _assemble(cls: type[T], values: dict[str, Any]) -> T:
    """An instance of the frozen dataclass ``cls`` with ``values`` as its fields, built
    without ``__init__``: for values already validated one case at a time."""
    obj = object.__new__(cls)
    for name, value in values.items():
        object.__setattr__(obj, name, value)
    return obj


def stack(items: Sequence[T], owner: str) -> T:
    """N validated parameter sets (``Bands``, ``Gains``, ...) as one of the same class whose
    numeric fields are (N,) arrays, its other fields shared: what the laws take for N cases
    at once (they broadcast their parameters).

    Raises:
        ConfigError: if a non-numeric field differs between the items (``owner.field``).
    """
    values: dict[str, Any] = {}
    for f in fields(items[0]):  # type: ignore[arg-type]
        column = [getattr(it, f.name) for it in items]
        if all(isinstance(v, float) for v in column):
            values[f.name] = np.array(column, dtype=np.float64)
        elif any(v != column[0] for v in column):
            raise ConfigError(
                f"{owner}.{f.name}", column, "the same value in every case of a batch"
            )
        else:
            values[f.name] = column[0]
    return _assemble(type(items[0]), values)


def concat(parts: Sequence[T]) -> T:
    """Stacks (:func:`stack`) of one class end to end: their cases in order, the shared
    fields the first's."""
    first = parts[0]
    values: dict[str, Any] = {}
    for f in fields(first):  # type: ignore[arg-type]
        v = getattr(first, f.name)
        if isinstance(v, np.ndarray):
            v = np.concatenate([getattr(p, f.name) for p in parts])
        values[f.name] = v
    return _assemble(type(first), values)


def restack(stacked: T, shared: T, columns: dict[str, Any]) -> T:
    """A stack (:func:`stack`) of N cases with its numeric fields from ``columns`` ((N,)
    arrays, by name) where given, else its own, and its other fields from ``shared`` (one
    validated parameter set: the first case's)."""
    values: dict[str, Any] = {}
    for f in fields(stacked):  # type: ignore[arg-type]
        v = getattr(stacked, f.name)
        values[f.name] = (
            columns.get(f.name, v) if isinstance(v, np.ndarray) else getattr(shared, f.name)
        )
    return _assemble(type(stacked), values)


def take(stacked: T, keep: Any) -> T:
    """The cases ``keep`` (an index array or a mask) of a :func:`stack`."""
    values = {f.name: getattr(stacked, f.name) for f in fields(stacked)}  # type: ignore[arg-type]
    return _assemble(
        type(stacked),
        {k: v[keep] if isinstance(v, np.ndarray) else v for k, v in values.items()},
    )


@dataclass(frozen=True)
class Bands:
    """The six gripper–base distance bands of Section 2.1 [m].

    ``r_min``, ``r_la`` and ``r_lg`` bound the cylindrical distance rho (from the arm's
    vertical axis); ``r_ug``, ``r_ua`` and ``r_max`` bound the spherical distance d (from the
    shoulder). They must be positive and strictly increasing. Paper values (Section 6):
    0.40 < 0.48 < 0.56 < 0.64 < 0.72 < 0.80.
    """

    r_min: float = 0.40
    r_la: float = 0.48
    r_lg: float = 0.56
    r_ug: float = 0.64
    r_ua: float = 0.72
    r_max: float = 0.80

    def __post_init__(self) -> None:
        names = tuple(f.name for f in fields(self))
        _coerce_floats(self, "bands", names, positive=True)
        for lower, upper in pairwise(names):
            lo, hi = getattr(self, lower), getattr(self, upper)
            if not lo < hi:
                raise ConfigError(
                    f"bands.{upper}", hi, f"a value greater than bands.{lower} = {lo!r}"
                )

    @property
    def z_limit(self) -> float:
        """The paper's height restriction ``sqrt(r_ug^2 - r_lg^2)`` [m] (Section 2.1).

        A desired gripper height within it (measured from the shoulder) keeps the lower and
        upper cases of eq. (2) and eq. (12) disjoint.
        """
        return math.sqrt(self.r_ug**2 - self.r_lg**2)


@dataclass(frozen=True)
class ObstacleField:
    """The repulsive field of eq. (3)–(4) around each obstacle.

    Attributes:
        r_l: Inside this distance the repulsion is V_max [m]. Paper: 0.3.
        r_u: Beyond this distance there is no repulsion [m]. Paper: 0.6.
        policy: How several obstacles combine: ``"nearest"`` (the paper's assumption that
            one obstacle at a time influences the base: only the nearest counts) or
            ``"capped_sum"`` (the vector sum, its norm capped at V_max; it can deadlock).
    """

    r_l: float = 0.3
    r_u: float = 0.6
    policy: ObstaclePolicy = "nearest"

    def __post_init__(self) -> None:
        _coerce_floats(self, "field", ("r_l", "r_u"), positive=True)
        if not self.r_l < self.r_u:
            raise ConfigError(
                "field.r_u", self.r_u, f"a value greater than field.r_l = {self.r_l!r}"
            )
        check_choice("field", "policy", self.policy, OBSTACLE_POLICIES)


@dataclass(frozen=True)
class Gains:
    """Speeds and gains of the base, the virtual vehicle and the gripper.

    Attributes:
        v_max: Top base speed of eq. (2) and (4) [m/s]. Paper: 0.2.
        v0: Nominal speed of the virtual vehicle, eq. (10) [m/s]. The paper gives none;
            0.05 matches its Fig. 7.
        gamma: Gripper gain of eq. (13). In the ``"position"`` form (Section 6, the paper's
            robot) it is the dimensionless blend per arm tick, in (0, 1); paper: 0.05. In
            the ``"velocity"`` form it is the continuous gain [1/s].
        gripper: Which form of eq. (13) ``gamma`` belongs to.
        v0_profile: ``"constant"``: eq. (10) with v0; ``"toppra"``: v0(s) is the
            time-optimal speed profile of the desired gripper path under the Cartesian
            limits of ``[timeopt]`` (:func:`mmopt.timeopt.gripper_profile`), the law's
            structure (exp(-|e|), C) kept; ``v0`` is then unused.
    """

    v_max: float = 0.2
    v0: float = 0.05
    gamma: float = 0.05
    gripper: GripperForm = "position"
    v0_profile: str = "constant"

    def __post_init__(self) -> None:
        _coerce_floats(self, "gains", ("v_max", "v0", "gamma"), positive=True)
        check_choice("gains", "gripper", self.gripper, GRIPPER_FORMS)
        check_choice("gains", "v0_profile", self.v0_profile, V0_PROFILES)
        if self.gripper == "position" and not self.gamma < 1.0:
            raise ConfigError(
                "gains.gamma", self.gamma, "a value in (0, 1) for the position form of eq. (13)"
            )

    def gamma_continuous(self, arm_hz: float) -> Any:
        """The continuous gain [1/s] equivalent to ``gamma`` at an arm rate of ``arm_hz``.

        ``-ln(1 - gamma) * arm_hz`` for the position form (3.33 1/s for the paper's 0.05 at
        65 Hz), ``gamma`` itself for the velocity form; for N cases stacked (:func:`stack`),
        the (N,) gains.
        """
        if self.gripper == "velocity":
            return self.gamma
        rate = check_positive("rates", "arm_hz", arm_hz)
        if isinstance(self.gamma, np.ndarray):
            return -np.log1p(-self.gamma) * rate
        return -math.log1p(-self.gamma) * rate


@dataclass(frozen=True)
class Escape:
    """The perpendicular escape of eq. (6).

    Attributes:
        enabled: Whether eq. (6) replaces eq. (5) at exact cancellation.
        tol: Relative tolerance (of V_max) within which ``v_ba = -v_bo`` and
            ``|v_ba| = V_max`` count as holding. Wider values give an escape cone.
        kappa: Escape speed as a fraction of V_max, in (0, 1) (the paper: ``|eps| < V_max``).
        side: ``"left"`` turns ``v_ba`` by +90 degrees about z, ``"right"`` by -90 degrees.
    """

    enabled: bool = True
    tol: float = 1e-9
    kappa: float = 0.5
    side: EscapeSide = "left"

    def __post_init__(self) -> None:
        object.__setattr__(self, "enabled", check_flag("escape", "enabled", self.enabled))
        _coerce_floats(self, "escape", ("tol", "kappa"), positive=True)
        if not self.kappa < 1.0:
            raise ConfigError("escape.kappa", self.kappa, "a value in (0, 1)")
        if not self.tol < 1.0:
            raise ConfigError("escape.tol", self.tol, "a value in (0, 1)")
        check_choice("escape", "side", self.side, ESCAPE_SIDES)


_PROFILE_RATES: dict[str, tuple[float, float, float]] = {
    # arm command, base command, odometry [Hz]
    "paper": (65.0, 2.0, 5.0),
    "ideal": (1000.0, 1000.0, 1000.0),
}


@dataclass(frozen=True)
class Rates:
    """Loop rates of the closed loop [Hz].

    ``profile="paper"`` is the paper's robot (Section 5): arm commands at 65 Hz, base
    commands at 2 Hz, odometry at 5 Hz. ``profile="ideal"`` runs every loop at 1 kHz, to
    check the theorems as stated. Any rate given explicitly overrides the profile's.
    """

    profile: RateProfile = "paper"
    # (None, the default, is "the profile's": set in __post_init__, a float from then on)
    arm_hz: float = None  # type: ignore[assignment]
    base_hz: float = None  # type: ignore[assignment]
    odometry_hz: float = None  # type: ignore[assignment]

    def hz(self) -> tuple[float, float, float]:
        """The arm's, the base's and the odometry's rates [Hz]."""
        return (float(self.arm_hz), float(self.base_hz), float(self.odometry_hz))

    def __post_init__(self) -> None:
        check_choice("rates", "profile", self.profile, RATE_PROFILES)
        defaults = dict(
            zip(("arm_hz", "base_hz", "odometry_hz"), _PROFILE_RATES[self.profile], strict=True)
        )
        for name, default in defaults.items():
            value = getattr(self, name)
            object.__setattr__(
                self, name, default if value is None else check_positive("rates", name, value)
            )


@dataclass(frozen=True)
class QPSettings:
    """The QP whole-body velocity controller's weights and settings (``[qp]`` in a problem).

    Attributes:
        w_track: Weight of the gripper's velocity error ``|v_g - (r'_dg s_dot + k_p e)|^2``
            [1/(m/s)^2].
        k_p: Proportional feedback on the gripper error [1/s] (3.33 matches the paper's
            gamma = 0.05 per 65 Hz tick).
        w_progress: Reward per m/s of the reference's speed along the path.
        w_base: Regularisation of the base velocity [1/(m/s)^2].
        w_arm: Regularisation of the arm's joint speeds [1/(rad/s)^2].
        alpha: Decay rate of the control-barrier inequalities [1/s]: each barrier g may
            shrink by at most ``alpha dt`` of itself per tick.
        sides: Sides of the polygon inside the disc |v_b| <= V_max.
        solver: The qpsolvers backend (``"osqp"`` by default, kept warm, the tick compiled
            up to its solve; ``"daqp"`` compiles the whole tick, solve and all:
            :mod:`mmopt.control.qp.compiled_tick`).
        eps: Absolute and relative tolerance asked of the solver; None: the one the
            accuracy gate chose (OSQP: 1e-5 with polishing, 1e-9 where polishing fails,
            :mod:`mmopt.control.qp.osqp_solver`; the other backends 1e-9).
        yaw_rate_max: Bound on the base's yaw rate [rad/s]; 0 holds the yaw, as the
            paper's controller does (the simulated base does not turn).
        base_lag: The base's velocity lag the controller allows for in its obstacle
            margin [s] (:func:`mmopt.control.qp.limits.obstacle_margin`).
        odometry_noise: The odometry noise (one standard deviation) it allows for there
            [m]. Both are the controller's own assumptions: ``[sim]`` holds the plant's
            truth, which a controller cannot know, and the QP controller does not read it.
        escape: Eq. (6) carried into the QP: where the reference has stalled over a base
            period with the base within a period's travel of an obstacle's barrier, that
            base tick asks the base for ``kappa V_max`` at least (eq. (6)'s speed, from
            ``[escape]``) along the obstacle's tangent, on the side the path runs
            (:class:`~mmopt.control.qp.limits.EscapeSpeed`).
    """

    w_track: float = 1.0
    k_p: float = 3.33
    w_progress: float = 0.05
    w_base: float = 1e-3
    w_arm: float = 1e-2
    alpha: float = 2.0
    sides: int = 16
    solver: str = "osqp"
    eps: float | None = None
    yaw_rate_max: float = 0.0
    base_lag: float = 0.0
    odometry_noise: float = 0.0
    escape: bool = True

    def __post_init__(self) -> None:
        _coerce_floats(self, "qp", ("w_track", "k_p", "w_base", "w_arm", "alpha"), positive=True)
        object.__setattr__(self, "escape", check_flag("qp", "escape", self.escape))
        for name in ("base_lag", "odometry_noise"):
            object.__setattr__(self, name, check_non_negative("qp", name, getattr(self, name)))
        if self.eps is not None:
            object.__setattr__(self, "eps", check_positive("qp", "eps", self.eps))
        object.__setattr__(
            self, "w_progress", check_non_negative("qp", "w_progress", self.w_progress)
        )
        object.__setattr__(
            self, "yaw_rate_max", check_non_negative("qp", "yaw_rate_max", self.yaw_rate_max)
        )
        object.__setattr__(self, "sides", check_whole("qp", "sides", self.sides, 4))
        check_backend(  # osqp is a dependency; another must be installed
            "qp.solver",
            self.solver,
            ("osqp",),
            "an installed qpsolvers backend",
            "the name of a qpsolvers backend",
            " (pip install 'mmopt[qp]' adds daqp, quadprog and clarabel)",
        )


#: The longest MPC horizon, in stages (``[mpc] horizon / step``).
MAX_MPC_STAGES = 200
#: The MPC's QP backends: DAQP (CasADi's), OSQP kept warm, or an installed qpsolvers one.
MPC_SOLVERS_NOTE = "daqp, osqp or an installed qpsolvers backend"


@dataclass(frozen=True)
class MPCSettings:
    """The model-predictive controller's horizon, weights and solver (``[mpc]`` in a
    problem; :mod:`mmopt.control.mpc`).

    Attributes:
        horizon: How far ahead it plans [s].
        step: Its stages' length after the first, which is one arm tick [s].
        w_track: Weight of the gripper's distance from the path's linearisation at each
            stage, ``|r_dg(s_k) - r_g,k|^2`` [1/m^2].
        w_progress: Reward per metre of path the horizon's end reaches [1/m].
        w_arm: Regularisation of the joint speeds [1/(rad/s)^2].
        w_base: Regularisation of the base commands [1/(m/s)^2].
        margin: How far inside the bands and the obstacles' R_L the plan keeps [m] (the
            linearisations' error and a base tick's surprise).
        base_lag: The base's first-order velocity lag the controller assumes [s] (its
            model of the base between odometry samples; ``[sim]`` holds the plant's
            truth, which the controller does not read).
        base_accel: The base's acceleration limit the plan keeps [m/s^2] (0: none); the
            XR4000's assumed figure by default, the time-optimal baselines'
            (:data:`mmopt.robot.model.BASE_ACCEL_MAX`). The joints keep their
            ``qdd_max``.
        turn_rate_max: On a differential base, the turn rate the plan keeps within
            [rad/s] (the arm turns with the base: at 0.2 rad/s a gripper 0.6 m out is
            carried at 0.12 m/s, which the arm takes up; on tiago_differential 0.5 rad/s
            left 5.3 cm of tracking error, 0.2 rad/s 0.31 cm), and the robot's own
            ``turn_rate_max`` where lower.
        solver: ``"daqp"`` (CasADi's plugin, in the compiled call), ``"osqp"`` (kept
            warm) or an installed qpsolvers backend.
        eps: OSQP's absolute and relative tolerance.
    """

    horizon: float = 2.0
    step: float = 0.2
    w_track: float = 1e4
    w_progress: float = 0.3
    w_arm: float = 1e-3
    w_base: float = 1e-2
    margin: float = 0.005
    base_lag: float = 0.0
    base_accel: float = 0.5
    turn_rate_max: float = 0.2
    solver: str = "daqp"
    eps: float = 1e-5

    def __post_init__(self) -> None:
        _coerce_floats(self, "mpc", ("horizon", "step", "eps"), positive=True)
        names = ("w_track", "w_progress", "w_arm", "w_base", "margin", "base_lag", "base_accel")
        object.__setattr__(
            self, "turn_rate_max", check_positive("mpc", "turn_rate_max", self.turn_rate_max)
        )
        for name in names:
            object.__setattr__(self, name, check_non_negative("mpc", name, getattr(self, name)))
        if self.step > self.horizon:
            raise ConfigError("mpc.step", self.step, f"at most the horizon ({self.horizon:g} s)")
        if self.stages > MAX_MPC_STAGES:
            raise ConfigError(
                "mpc.horizon",
                self.horizon,
                f"at most {MAX_MPC_STAGES} stages of mpc.step = {self.step:g} s",
            )
        check_backend("mpc.solver", self.solver, ("daqp", "osqp"), MPC_SOLVERS_NOTE)

    @property
    def stages(self) -> int:
        """The horizon's stages: one arm tick, then ``step`` after step to ``horizon``."""
        return 1 + math.ceil(self.horizon / self.step - 1e-9)


#: The finest time-optimal grid a problem may ask for (the default is 400).
MAX_TIMEOPT_GRID = 100_000


@dataclass(frozen=True)
class TimeOptSettings:
    """Limits of the time-optimal baselines (``[timeopt]`` in a problem; toppra).

    Attributes:
        gripper_speed: Cartesian speed limit of the desired gripper path alone [m/s];
            twice the paper's v0 by default (an assumption: the paper gives none).
        gripper_accel: Its Cartesian acceleration limit [m/s^2] (assumed).
        base_accel: The base's acceleration limit [m/s^2]; 0 takes ``sim.base_accel_max``
            if set, else the XR4000's assumed figure (:data:`mmopt.robot.model.BASE_ACCEL_MAX`).
        grid: Grid points of the time-optimal parametrisation.
    """

    gripper_speed: float = 0.1
    gripper_accel: float = 0.02
    base_accel: float = 0.0
    grid: int = 400

    def __post_init__(self) -> None:
        _coerce_floats(self, "timeopt", ("gripper_speed", "gripper_accel"), positive=True)
        object.__setattr__(
            self, "base_accel", check_non_negative("timeopt", "base_accel", self.base_accel)
        )
        object.__setattr__(self, "grid", check_whole("timeopt", "grid", self.grid, 10))
        if self.grid > MAX_TIMEOPT_GRID:
            raise ConfigError(
                "timeopt.grid",
                self.grid,
                f"at most {MAX_TIMEOPT_GRID} points (toppra's memory and time grow with the "
                "grid: 1e8 points take 1.5 GiB)",
            )
