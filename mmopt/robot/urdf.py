"""An arm a URDF describes: its chain to the gripper frame, mounted on the base, in pinocchio.

A robot is data (``[robot]`` of a problem file): an arm of example-robot-data by its loader
name (``model = "ur5"``) or a URDF file (``urdf = "robots/arm.urdf"``), the frame that
follows the path (``gripper_frame``) and where the arm's root sits on the base (``mount``
[m], ``rpy`` [rad]). The joints that carry the gripper frame (its supporting chain) drive;
every other joint (a mobile manipulator's wheels, head and fingers) is locked at the
model's neutral configuration (:func:`pinocchio.buildReducedModel`).

The paper's laws read the gripper from the arm's **shoulder**: the bands are spheres about
it and cylinders about the vertical axis through it. For a URDF arm the shoulder is, by
one rule, the point on the first revolute joint with a vertical axis (at the neutral
configuration, in the base frame) at the height of the next joint's origin; an arm without
one is refused. (For the Puma 560 the rule gives its DH shoulder: joint 1's axis at the
height of joint 2.)

The arm tracks a Cartesian target by damped least-squares differential IK on the gripper
frame's position Jacobian, the joints kept within their limits
(:meth:`UrdfArmModel.ik_step`), for N cases at once: the chain's forward kinematics and
Jacobian (:class:`Chain`, read from pinocchio's model) are compiled to machine code and
mapped over the cases. A redundant arm's null space pulls towards its nominal
configuration.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from mmopt.errors import ConfigError
from mmopt.geometry import FloatArray
from mmopt.native import Bindings, native

#: The damping of the least-squares IK [m] (Nakamura's lambda: where the Jacobian's
#: smallest singular value falls below it, the step is damped rather than amplified).
DAMPING = 0.01
#: The null-space pull towards the nominal configuration, per tick (a fraction of the gap).
NULL_GAIN = 0.05
#: An IK target counts as reached within this distance [m].
REACH_TOL = 1e-6
#: The IK's restarts from drawn configurations, for targets it does not reach from its start.
IK_RESTARTS = 8
#: Joint speed and acceleration limits where the URDF gives none [rad/s, rad/s^2] (or m/s).
DEFAULT_QD_MAX = 1.0
DEFAULT_QDD_MAX = 2.0


def _rpy(rpy: Sequence[float]) -> FloatArray:
    return pin.rpy.rpyToMatrix(*map(float, rpy))


def load_model(model: str | None, urdf: str | Path | None, field: str = "robot") -> pin.Model:
    """The pinocchio model of an example-robot-data robot (``model``, its loader name) or
    of a URDF file; a ConfigError naming the field where neither loads."""
    if (model is None) == (urdf is None):
        raise ConfigError(f"{field}.model", model, "one of robot.model or robot.urdf")
    if urdf is not None:
        try:
            return pin.buildModelFromUrdf(str(urdf))
        except (ValueError, RuntimeError, OSError) as err:
            reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise ConfigError(
                f"{field}.urdf", str(urdf), f"a URDF file that loads ({reason})"
            ) from None
    try:
        import example_robot_data
    except ImportError:
        raise ConfigError(
            f"{field}.model",
            model,
            'a robot of example-robot-data, which is not installed (pip install -e ".[robots]")',
        ) from None
    try:
        return example_robot_data.load(model).model
    except (ValueError, RuntimeError, OSError, KeyError, AttributeError) as err:
        raise ConfigError(
            f"{field}.model", model, f"a loader name of example-robot-data ({err})"
        ) from None


def load_visuals(
    model: str | None, urdf: str | Path | None, arm: UrdfArmModel
) -> tuple[pin.Model, pin.GeometryModel]:
    """The model and visual objects (meshes and shapes) of ``model`` (example-robot-data)
    or ``urdf``, reduced as ``arm``'s: its chain's joints free, in its order, the others
    locked at the neutral configuration (the locked parts drawn where they stand)."""
    if urdf is not None:
        full, visuals = pin.buildModelsFromUrdf(
            str(urdf), [str(Path(urdf).parent)], geometry_types=pin.GeometryType.VISUAL
        )
    else:
        import example_robot_data

        robot = example_robot_data.load(model)
        full, visuals = robot.model, robot.visual_model
    locked = [j for j in range(1, full.njoints) if full.names[j] not in arm.names]
    if not locked:
        return full, visuals
    return pin.buildReducedModel(full, visuals, locked, pin.neutral(full))


@dataclass(frozen=True)
class Chain:
    """A serial chain read from a pinocchio model (:meth:`of`): each joint's placement in
    its parent's frame, its axis in its own frame and whether it turns (revolute) or slides
    (prismatic), and the gripper frame's placement in the last joint's; its kinematics as
    CasADi expressions (:meth:`symbolic`), which :class:`UrdfArmModel` compiles and maps
    over N cases (``tests/test_urdf.py`` holds them to pinocchio's own)."""

    rotations: FloatArray  # (n, 3, 3)
    translations: FloatArray  # (n, 3)
    axes: FloatArray  # (n, 3)
    revolute: np.ndarray  # (n,)
    frame_rotation: FloatArray  # (3, 3)
    frame_translation: FloatArray  # (3,)

    @classmethod
    def of(cls, model: pin.Model, frame: int) -> Chain:
        """The chain of ``model`` (a serial chain: joint j's parent is j - 1) to ``frame``."""
        n = model.njoints - 1
        if list(model.parents)[1:] != list(range(n)) or model.frames[frame].parentJoint != n:
            raise ConfigError(
                "robot.gripper_frame", model.frames[frame].name, "a frame at a serial chain's end"
            )
        axes, revolute = [], []
        for j in range(1, n + 1):
            kind, axis = _joint_axis(model.joints[j])
            axes.append(axis)
            revolute.append(kind == "R")
        placement = model.frames[frame].placement
        return cls(
            np.array([model.jointPlacements[j].rotation for j in range(1, n + 1)]),
            np.array([model.jointPlacements[j].translation for j in range(1, n + 1)]),
            np.array(axes),
            np.array(revolute),
            np.array(placement.rotation),
            np.array(placement.translation),
        )

    def symbolic(self, q: Any) -> tuple[Any, Any]:
        """The frame's position (3,) in the chain's root frame and its position Jacobian
        (3, n) as CasADi expressions of the joints ``q`` (n,) [rad or m]."""
        import casadi as ca

        R, p = ca.DM.eye(3), ca.DM.zeros(3)
        axes, origins = [], []
        for j in range(len(self.axes)):
            p = p + R @ self.translations[j]
            R = R @ self.rotations[j]
            a = self.axes[j]
            axes.append(R @ a)
            origins.append(p)
            if self.revolute[j]:
                K = ca.DM(_skew(a))
                R = R @ (ca.DM.eye(3) + ca.sin(q[j]) * K + (1.0 - ca.cos(q[j])) * (K @ K))
            else:
                p = p + axes[-1] * q[j]
        tip = p + R @ self.frame_translation
        columns = [
            ca.cross(z, tip - o) if turns else z
            for z, o, turns in zip(axes, origins, self.revolute, strict=True)
        ]
        return tip, ca.horzcat(*columns)


def _skew(axis: FloatArray) -> FloatArray:
    """The cross-product matrix (3, 3) of ``axis`` (3,)."""
    return np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])


def _joint_axis(joint: pin.JointModel) -> tuple[str, FloatArray]:
    """A one-dof joint's kind (``"R"``, ``"P"``) and unit axis in its own frame."""
    name = joint.shortname()
    for kind in ("R", "P"):
        for letter, axis in (
            ("X", (1.0, 0.0, 0.0)),
            ("Y", (0.0, 1.0, 0.0)),
            ("Z", (0.0, 0.0, 1.0)),
        ):
            if name == f"JointModel{kind}{letter}":
                return kind, np.array(axis)
    unaligned = {"JointModelRevoluteUnaligned": "R", "JointModelPrismaticUnaligned": "P"}
    if name in unaligned:
        unit = np.asarray(joint.extract().axis, dtype=np.float64)
        return unaligned[name], unit / np.linalg.norm(unit)
    raise ConfigError("robot.gripper_frame", name, "a chain of revolute and prismatic joints")


@dataclass(frozen=True)
class UrdfArmModel:
    """The arm's chain to its gripper frame, in the base frame (module docstring).

    Attributes:
        model: The reduced pinocchio model (the chain's joints free, the rest locked).
        frame: The gripper frame's index in it.
        names: The chain's joint names, root first.
        mount: The arm root's placement on the base (rotation (3, 3), translation (3,) [m]).
        shoulder: The shoulder in the base frame (3,) [m] (module docstring).
        q_min, q_max: Joint position limits (n,) [rad or m].
        qd_max, qdd_max: Joint speed and acceleration limits (n,) [/s, /s^2].
        q_nominal: Where the IK starts and a redundant arm's null space pulls (n,).
    """

    model: pin.Model
    frame: int
    names: tuple[str, ...]
    mount_rotation: FloatArray
    mount_translation: FloatArray
    shoulder: FloatArray
    q_min: FloatArray
    q_max: FloatArray
    qd_max: FloatArray
    qdd_max: FloatArray
    q_nominal: FloatArray
    chain: Chain

    @property
    def dof(self) -> int:
        return int(self.model.nq)

    @classmethod
    def load(
        cls,
        model: str | None = None,
        urdf: str | Path | None = None,
        gripper_frame: str | None = None,
        mount: Sequence[float] = (0.0, 0.0, 0.0),
        rpy: Sequence[float] = (0.0, 0.0, 0.0),
        qd_max: Sequence[float] | None = None,
        qdd_max: Sequence[float] | None = None,
    ) -> UrdfArmModel:
        """The arm of ``model`` (example-robot-data) or ``urdf``, to ``gripper_frame``,
        mounted at ``mount`` with ``rpy`` on the base; limits from the URDF unless given."""
        full = load_model(model, urdf)
        found = None if gripper_frame is None else _frame(full, gripper_frame)
        if found is None:
            some = ", ".join(f.name for f in list(full.frames)[-8:])
            raise ConfigError(
                "robot.gripper_frame", gripper_frame, f"a frame of the model (its last: {some})"
            )
        parent = full.frames[found].parentJoint
        chain = [j for j in full.supports[parent] if j > 0]
        for j in chain:
            if full.joints[j].nq != 1 or full.joints[j].nv != 1:
                kind = full.joints[j].shortname()
                if full.joints[j].nq == 2 and full.joints[j].nv == 1:
                    kind += ", a continuous joint (cos, sin coordinates), not driven yet"
                raise ConfigError(
                    "robot.gripper_frame",
                    gripper_frame,
                    f"a frame on a chain of revolute and prismatic joints ({full.names[j]} is "
                    f"a {kind})",
                )
        locked = [j for j in range(1, full.njoints) if j not in chain]
        reduced = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        n = reduced.nq
        if n < 3:
            raise ConfigError(
                "robot.gripper_frame",
                gripper_frame,
                f"a frame on a chain of 3 joints or more ({n})",
            )
        q_min = np.asarray(reduced.lowerPositionLimit, dtype=np.float64).copy()
        q_max = np.asarray(reduced.upperPositionLimit, dtype=np.float64).copy()
        unbounded = ~(np.isfinite(q_min) & np.isfinite(q_max)) | (q_max <= q_min)
        q_min[unbounded], q_max[unbounded] = -math.pi, math.pi
        speed = np.asarray(reduced.velocityLimit, dtype=np.float64).copy()
        speed[~(np.isfinite(speed) & (speed > 0))] = DEFAULT_QD_MAX
        qd = _limits("robot.qd_max", qd_max, n, speed)
        qdd = _limits("robot.qdd_max", qdd_max, n, np.full(n, DEFAULT_QDD_MAX))
        names = tuple(reduced.names[j] for j in range(1, reduced.njoints))
        R, t = _rpy(rpy), np.asarray(mount, dtype=np.float64)
        shoulder = _shoulder(reduced, pin.neutral(reduced), R, t)
        nominal = np.asarray(pin.neutral(reduced), dtype=np.float64).copy()
        edge = 0.05 * (q_max - q_min)  # a neutral joint at or past a limit: the middle
        off = (nominal < q_min + edge) | (nominal > q_max - edge)
        nominal[off] = 0.5 * (q_min + q_max)[off]
        frame = _frame(reduced, full.frames[found].name)
        assert frame is not None  # (the reduced model keeps the chain's frames)
        return cls(
            reduced,
            frame,
            names,
            R,
            t,
            shoulder,
            q_min,
            q_max,
            qd,
            qdd,
            nominal,
            Chain.of(reduced, frame),
        )

    def fk(self, q: FloatArray) -> FloatArray:
        """The gripper frame's positions (N, 3) from the shoulder, in the base frame [m],
        for joints ``q`` (N, n)."""
        return self.kinematics(q)[0]

    def jacobian(self, q: FloatArray) -> FloatArray:
        """The position Jacobians (N, 3, n) of :meth:`fk` [m per unit of each joint]."""
        return self.kinematics(q)[1]

    def kinematics(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`fk` and :meth:`jacobian` of joints ``q`` (N, n), every case at once: the
        chain's kinematics (:meth:`_symbolic`) compiled to machine code
        (:func:`mmopt.native.native`), mapped over the N cases (:meth:`_mapped`)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        n = len(q)
        out = self._mapped("kinematics", q)
        J = out[:, 3:].reshape(n, self.dof, 3).transpose(0, 2, 1)
        return out[:, :3].copy(), J.copy()

    def _mapped(self, name: str, arg: FloatArray) -> FloatArray:
        """The compiled function ``name`` (:meth:`_functions`) of each row of ``arg``
        (N, inputs), through a buffer bound once per N: its rows (N, outputs), rewritten
        by the next call."""
        bound = self._bound.get(name, lambda: self._functions[name], len(arg))
        evaluate, arg_buffer, out, _ = bound
        arg_buffer[:] = arg
        evaluate()
        return out

    @functools.cached_property
    def _bound(self) -> Bindings:
        """The compiled functions bound, by name and cases' number (the last few)."""
        return Bindings()

    def kinematics_expr(self, q: Any) -> tuple[Any, Any]:
        """:meth:`kinematics` of one case as CasADi expressions of the joints ``q`` (n,):
        the gripper from the shoulder in the base frame (3,) and its Jacobian (3, n)."""
        return self._symbolic(q)

    def ik_step_expr(self, q: Any, target: Any, null_gain: float = NULL_GAIN) -> Any:
        """:meth:`ik_step` of one case as a CasADi expression of the joints ``q`` (n,) and
        the ``target`` (3,), without a speed limit: the joints after the step (n,)."""
        import casadi as ca

        room = ca.DM.inf(self.dof)
        return self._step_function()(ca.vertcat(q, target, room, null_gain))

    def _symbolic(self, q: Any) -> tuple[Any, Any]:
        """The gripper from the shoulder in the base frame (3,) and its Jacobian (3, n), as
        CasADi expressions of the joints ``q`` (:meth:`Chain.symbolic`, mounted)."""
        import casadi as ca

        tip, J = self.chain.symbolic(q)
        R = ca.DM(self.mount_rotation)
        return R @ tip + self.mount_translation - self.shoulder, R @ J

    @functools.cached_property
    def _functions(self) -> dict[str, Any]:
        """The compiled functions, built on first use: ``"kinematics"``, q (n,) -> (the
        gripper from the shoulder (3,), then its Jacobian's columns end to end (3 n,));
        ``"ik_step"``, :meth:`ik_step` of one case, ``(q (n), target (3), room (n),
        null_gain)`` end to end -> q after the step (n,)."""
        import casadi as ca

        d = self.dof
        q = ca.SX.sym("q", d)
        p, J = self._symbolic(q)
        kinematics = ca.Function("urdf_kinematics", [q], [ca.vertcat(p, ca.vec(J))])
        return {"kinematics": native(kinematics), "ik_step": native(self._step_function())}

    def ik_step(
        self,
        q: FloatArray,
        target: FloatArray,
        room: FloatArray | None = None,
        null_gain: float = NULL_GAIN,
    ) -> FloatArray:
        """One damped least-squares step of the joints ``q`` (N, n) towards gripper
        ``target`` (N, 3) from the shoulder [m]: ``dq = J' (J J' + lambda^2 I)^-1 e``, plus
        a redundant arm's null-space pull to ``q_nominal`` with ``null_gain``; a joint at a
        limit that the step would push past it is held there, its column out of J (the
        others take the whole error); each joint's step within ``room`` (N, n) if given
        (the speed limit over a tick), the joints within their limits. Every case at once,
        compiled like :meth:`kinematics` (:meth:`_step_function`, :meth:`_mapped`)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        d = self.dof
        arg = np.empty((len(q), 2 * d + 4))
        arg[:, :d] = q
        arg[:, d : d + 3] = target
        arg[:, d + 3 : 2 * d + 3] = np.inf if room is None else room
        arg[:, -1] = null_gain
        return self._mapped("ik_step", arg).copy()

    def _step_function(self) -> Any:
        """:meth:`ik_step` of one case as a CasADi Function of ``(q (n), target (3), room
        (n), null_gain)`` end to end -> q after the step (n,)."""
        import casadi as ca

        d = self.dof
        x = ca.SX.sym("x", 2 * d + 4)
        q, target, room, gain = x[:d], x[d : d + 3], x[d + 3 : 2 * d + 3], x[-1]
        p, J = self._symbolic(q)
        e = target - p

        def dls(J: Any) -> Any:
            inverse = ca.inv(J @ J.T + DAMPING**2 * ca.DM.eye(3))
            step = J.T @ (inverse @ e)
            if d > 3:  # the null space pulls to the nominal joints
                step = step + (ca.DM.eye(d) - J.T @ inverse @ J) @ (gain * (self.q_nominal - q))
            return step

        dq = dls(J)
        at_low, at_high = q <= self.q_min, q >= self.q_max
        blocked = ca.logic_or(ca.logic_and(at_low, dq < 0), ca.logic_and(at_high, dq > 0))
        free = 1.0 - blocked
        dq = dls(J @ ca.diag(free)) * free
        dq = ca.fmin(ca.fmax(dq, -room), room)
        q_next = ca.fmin(ca.fmax(q + dq, self.q_min), self.q_max)
        return ca.Function("urdf_ik_step", [x], [q_next])

    def ik(
        self,
        target: FloatArray,
        q0: FloatArray | None = None,
        steps: int = 200,
        restarts: int = IK_RESTARTS,
    ) -> tuple[FloatArray, np.ndarray]:
        """Joints (N, n) placing the gripper at ``target`` (N, 3) from the shoulder, by
        :meth:`ik_step` from ``q0`` (default: nominal), and which reach it within
        :data:`REACH_TOL`. Those not reached are tried again from up to ``restarts``
        joint configurations drawn within the limits (seeded: the same every call), each
        keeping the closest it came."""
        target = np.atleast_2d(np.asarray(target, dtype=np.float64))
        q = np.tile(self.q_nominal, (len(target), 1)) if q0 is None else np.atleast_2d(q0).copy()
        q, err = self._descend(q, target, steps)
        for start in self._restarts[:restarts]:  # each case's own, whatever the batch
            missed = np.flatnonzero(err >= REACH_TOL)
            if not len(missed):
                break
            q_new, err_new = self._descend(np.tile(start, (len(missed), 1)), target[missed], steps)
            better = err_new < err[missed]
            q[missed[better]], err[missed[better]] = q_new[better], err_new[better]
        return q, err < REACH_TOL

    @functools.cached_property
    def _restarts(self) -> FloatArray:
        """The IK's restart configurations (:data:`IK_RESTARTS`, n), drawn once within the
        limits (seeded): every case tries the same ones in the same order, so that a case's
        IK is the same alone as in any batch."""
        rng = np.random.default_rng(0)
        return rng.uniform(self.q_min, self.q_max, (IK_RESTARTS, self.dof))

    def _descend(
        self, q: FloatArray, target: FloatArray, steps: int
    ) -> tuple[FloatArray, FloatArray]:
        """``steps`` steps of :meth:`ik_step` from ``q`` (the null space's pull in the first
        half, the task alone in the second), every case all of them, so that each comes out
        the same alone as in any batch: the joints and their errors [m]."""
        for k in range(steps):
            q = self.ik_step(q, target, None, NULL_GAIN if k < steps // 2 else 0.0)
        return q, np.linalg.norm(self.fk(q) - target, axis=1)


def _frame(model: pin.Model, name: str) -> int | None:
    """The index of ``model``'s frame ``name`` (None: none): where a URDF names a link and
    a joint alike (several frames of one name), the link's (the body frame)."""
    ids = [i for i, f in enumerate(model.frames) if f.name == name]
    bodies = [i for i in ids if model.frames[i].type == pin.FrameType.BODY]
    return (bodies or ids)[0] if ids else None


def _limits(field: str, given: Sequence[float] | None, n: int, default: FloatArray) -> FloatArray:
    if given is None:
        return default
    values = np.asarray(given, dtype=np.float64)
    if values.shape != (n,) or not (np.isfinite(values) & (values > 0)).all():
        raise ConfigError(field, list(given), f"{n} positive numbers, one per joint of the chain")
    return values


def _shoulder(model: pin.Model, q: FloatArray, R: FloatArray, t: FloatArray) -> FloatArray:
    """The shoulder by the module docstring's rule, in the base frame (3,) [m]."""
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    for j in range(1, model.njoints):
        if "R" not in model.joints[j].shortname():  # a prismatic joint: not a shoulder
            continue
        M = data.oMi[j]
        axis = R @ M.rotation @ _axis(model.joints[j].shortname())
        if abs(abs(axis[2]) - 1.0) > 1e-9:
            continue
        origin = R @ M.translation + t
        height = R @ data.oMi[j + 1].translation + t if j + 1 < model.njoints else origin
        return np.array([origin[0], origin[1], height[2]])
    raise ConfigError(
        "robot.gripper_frame", None, "a chain with a vertical revolute joint (the shoulder's axis)"
    )


def _axis(shortname: str) -> FloatArray:
    """A revolute joint's axis in its own frame, from pinocchio's joint type."""
    for letter, axis in (("X", (1.0, 0.0, 0.0)), ("Y", (0.0, 1.0, 0.0)), ("Z", (0.0, 0.0, 1.0))):
        if shortname.endswith("R" + letter):
            return np.array(axis)
    return np.array([np.nan, np.nan, np.nan])  # an unaligned axis: never vertical here


class UrdfArm:
    """A URDF arm behind the simulator's :class:`~mmopt.sim.arm.Arm` interface, for N cases
    at once (one arm per case; every array has the cases as its first axis).

    Each arm tick's gripper command (from the shoulder, in the base frame) is tracked by
    :data:`STEPS_PER_TICK` damped least-squares steps (:meth:`UrdfArmModel.ik_step`), the
    joints' motion over the tick within their speed limits ("exact" servo: what the steps
    ask is reached within the tick unless a limit stops it). The gripper is the forward
    kinematics of the joints reached. A target the steps do not reach within
    :data:`~mmopt.robot.urdf.REACH_TOL` at the end of the tick counts as unreachable when a
    joint limit, not the speed limit, held it back.
    """

    def __init__(self, arm: UrdfArmModel) -> None:
        self.arm = arm
        self.q = arm.q_nominal[None].copy()
        self.unreachable = np.zeros(1)
        self.speed_limited = np.zeros(1, dtype=bool)
        self._at = arm.fk(self.q)

    def reset(self, r_gb: FloatArray) -> np.ndarray:
        """Joints placing each gripper at ``r_gb`` (N, 3) [m] (:meth:`UrdfArmModel.ik`);
        which it can reach (N,)."""
        self.q, ok = self.arm.ik(np.atleast_2d(r_gb))
        self.unreachable = np.zeros(len(self.q))
        self.speed_limited = np.zeros(len(self.q), dtype=bool)
        self._at = self.arm.fk(self.q)
        return ok

    def measure(self) -> FloatArray:
        return self._at

    def command(self, r_gb_target: FloatArray, dt: float) -> None:
        q0 = q = self.q
        room = np.tile(self.arm.qd_max * dt, (len(q0), 1))
        for _ in range(STEPS_PER_TICK):
            q = self.arm.ik_step(q, r_gb_target, room - np.abs(q - q0), NULL_GAIN)
        p = self.arm.fk(q)
        self.speed_limited = np.any(np.abs(q - q0) >= self.arm.qd_max * dt * (1 - 1e-9), axis=1)
        self.q = q
        self._at = p
        missed = np.linalg.norm(self._at - r_gb_target, axis=1) > REACH_TOL
        at_limit = np.any((q <= self.arm.q_min) | (q >= self.arm.q_max), axis=1)
        self.unreachable = self.unreachable + (missed & at_limit & ~self.speed_limited)

    def take(self, keep: np.ndarray) -> None:
        self.q, self._at = self.q[keep], self._at[keep]
        self.unreachable, self.speed_limited = self.unreachable[keep], self.speed_limited[keep]

    def diagnostics(self) -> dict[str, FloatArray]:
        """The joints (``q1`` ...), unreachable targets so far and whether a speed limit
        acted, each (N,)."""
        out = {f"q{i + 1}": self.q[:, i] for i in range(self.arm.dof)}
        out["ik_unreachable"] = self.unreachable.astype(np.float64)
        out["joint_speed_limited"] = self.speed_limited.astype(np.float64)
        return out


#: Damped least-squares steps per arm tick.
STEPS_PER_TICK = 3
