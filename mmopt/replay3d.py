"""A run replayed in 3D in the browser: one self-contained HTML file.

The robot on its base, the desired path, the obstacles and the distance bands, animated
over a run's trace with meshcat's WebGL viewer (the ``meshcat`` package, the ``replay``
extra). The file carries the viewer's script and the scene, so it opens offline from disk;
the viewer's Animations panel plays, pauses and scrubs the run.

The scene is written without meshcat's server: each drawing command is packed as
meshcat's own server packs it for its static HTML, and the viewer's script is meshcat's.
The Puma 560 on the XR4000 is drawn as links between its joints from pinocchio's
kinematics of :class:`WholeBody`; a URDF arm by its URDF's own visual meshes and shapes
(:func:`~mmopt.robot.urdf.load_visuals`), placed by pinocchio at each frame's joints, the
base turned by its heading. The bands move with the base, centred on the shoulder.
Identifiers in the scene are derived from the object paths, so a replay of one trace is
the same file byte for byte.
"""

from __future__ import annotations

import base64
import itertools
import math
import uuid
import warnings
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from mmopt.errors import InputError, MmoptError
from mmopt.geometry import FloatArray
from mmopt.io import write_text
from mmopt.obstacles import PointObstacle
from mmopt.problem import Problem
from mmopt.robot.model import WholeBody
from mmopt.robot.urdf import load_visuals
from mmopt.sim.trace import Trace

#: Frames per second of simulated time in the replay (played in real time).
FPS = 5.0
#: The XR4000 base as drawn: a cylinder of this radius [m] up to the arm's mount.
BASE_RADIUS = 0.3
#: Colours (0xRRGGBB): the robot's links, its joints, the base, the gripper, the path,
#: the desired gripper, the obstacles, the bands.
COLOURS = {
    "link": 0xB0B8C0,
    "joint": 0x303840,
    "base": 0xE07020,
    "gripper": 0xD02020,
    "path": 0x20A040,
    "desired": 0x20A040,
    "base_track": 0x2060D0,
    "obstacle": 0x604030,
    "r_l": 0xC04040,
    "band": 0x4080FF,
}
_JOINTS = tuple(f"q{j}" for j in range(1, 7))


def replay_html(problem: Problem, trace: Trace, fps: float = FPS) -> str:
    """The replay of ``trace`` (a run of ``problem`` with the Puma arm or a URDF arm) as
    one HTML page.

    Raises:
        InputError: if the trace has no arm joints (a run with the ideal arm).
    """
    _require_meshcat()
    urdf = problem.robot.arm == "urdf"
    joints = tuple(f"q{j}" for j in range(1, 1 + problem.robot.urdf_arm().dof)) if urdf else _JOINTS
    missing = [c for c in ("t", "b_x", "b_y", "dg_x", *joints) if c not in trace.frame]
    if missing:
        raise InputError(
            "trace",
            f"a 3D replay needs the base position and the arm's joints; the trace lacks "
            f"{', '.join(missing)} (a run with the ideal arm has no joints to draw)",
        )
    scene = _Scene()
    if urdf:
        poses, top = _urdf_scene(scene, problem, trace)
        legend = f"Grey: the {problem.robot.arm_name} (its URDF's meshes); red: the gripper"
    else:
        body = WholeBody(problem.robot.puma())
        top = problem.robot.shoulder_height()
        _static(scene, problem, trace, body, top)
        poses = _puma_poses(trace, body)
        legend = "Orange: the XR4000 base; grey: the Puma 560; red: the\ngripper (wrist centre)"
    _animate(scene, trace, poses, top, fps)
    title = f"mmopt 3D replay: {problem.name}"
    return _page(title, scene.commands, legend)


def _require_meshcat() -> None:
    try:
        with warnings.catch_warnings():  # meshcat's server module imports a deprecated pyzmq
            warnings.simplefilter("ignore", DeprecationWarning)
            import meshcat  # noqa: F401
            import umsgpack  # noqa: F401
    except ImportError:
        raise MmoptError("the 3D replay needs meshcat: pip install 'mmopt[replay]'") from None


def write_replay(problem: Problem, trace: Trace, path: str | Path, fps: float = FPS) -> Path:
    """Write :func:`replay_html` to ``path`` and return it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, replay_html(problem, trace, fps))
    return path


def _path(path: str) -> Any:
    """meshcat's path object for ``"/a/b"``."""
    from meshcat.path import Path as MPath

    return MPath(tuple(path.strip("/").split("/")))


class _Scene:
    """meshcat drawing commands, packed, with identifiers derived from their paths."""

    def __init__(self) -> None:
        self.commands: list[bytes] = []

    def add(self, command: Any) -> None:
        import umsgpack

        data = command.lower()
        _stable_ids(data, data.get("path", ""))
        self.commands.append(umsgpack.packb(data))

    def object(self, path: str, geometry: Any, material: Any, transform: FloatArray) -> None:
        from meshcat.commands import SetObject, SetTransform
        from meshcat.geometry import Mesh

        where = _path(path)
        self.add(SetObject(Mesh(geometry, material), path=where))
        self.add(SetTransform(transform, where))

    def line(self, path: str, points: FloatArray, colour: int, loop: bool = False) -> None:
        from meshcat.commands import SetObject
        from meshcat.geometry import Line, LineBasicMaterial, LineLoop, PointsGeometry

        kind = LineLoop if loop else Line
        geometry = PointsGeometry(np.asarray(points, dtype=np.float32).T)
        self.add(SetObject(kind(geometry, LineBasicMaterial(color=colour)), path=_path(path)))


def _stable_ids(data: Any, path: str) -> None:
    """Replace meshcat's random uuids in ``data`` by ones derived from ``path`` and their
    order of appearance (the same scene, the same bytes)."""
    seen: dict[str, str] = {}

    def walk(x: Any) -> Any:
        if isinstance(x, dict):
            for k, v in x.items():
                if k in ("uuid", "geometry", "material") and isinstance(v, str):
                    if v not in seen:
                        seen[v] = str(uuid.uuid5(uuid.NAMESPACE_URL, f"{path}#{len(seen)}"))
                    x[k] = seen[v]
                else:
                    walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(data)


def _material(colour: int, opacity: float = 1.0, wireframe: bool = False) -> Any:
    from meshcat.geometry import MeshLambertMaterial

    return MeshLambertMaterial(color=colour, opacity=opacity, wireframe=wireframe)


def _along(a: FloatArray, b: FloatArray) -> FloatArray:
    """The pose placing meshcat's cylinder (its axis y, centred) from ``a`` to ``b``."""
    axis = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    length = float(np.linalg.norm(axis))
    T = np.eye(4)
    T[:3, 3] = (np.asarray(a) + np.asarray(b)) / 2.0
    if length > 0.0:
        y = axis / length
        helper = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
        x = np.cross(y, helper)
        x /= np.linalg.norm(x)
        T[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    return T


def _upright() -> FloatArray:
    """Rotation turning meshcat's cylinder axis (y) to the vertical (z)."""
    T = np.eye(4)
    T[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    return T


def _at(x: float, y: float, z: float, rotation: FloatArray | None = None) -> FloatArray:
    T = np.eye(4) if rotation is None else rotation.copy()
    T[:3, 3] = (x, y, z)
    return T


def _static(scene: _Scene, problem: Problem, trace: Trace, body: WholeBody, top: float) -> None:
    """What does not move with the robot (:func:`_world`) and the Puma's parts fixed to
    moving frames (the base's body, the bands, the links' shapes)."""
    from meshcat.geometry import Cylinder, Sphere

    _world(scene, problem, trace, top)
    base_height = body.mount_height
    scene.object(
        "/mmopt/base/body",
        Cylinder(base_height, BASE_RADIUS),
        _material(COLOURS["base"]),
        _at(0.0, 0.0, base_height / 2.0, _upright()),
    )
    _bands(scene, problem, (0.0, 0.0, top))
    model = body.model
    for j in range(2, model.njoints):  # the arm's joints: a link to the next joint's origin
        end = (
            model.jointPlacements[j + 1].translation
            if j + 1 < model.njoints
            else model.frames[body.flange_id].placement.translation
        )
        scene.object(
            f"/mmopt/arm/link{j - 1}/joint",
            Sphere(0.06),
            _material(COLOURS["joint"]),
            np.eye(4),
        )
        if np.linalg.norm(end) > 1e-9:
            scene.object(
                f"/mmopt/arm/link{j - 1}/shape",
                Cylinder(float(np.linalg.norm(end)), 0.045),
                _material(COLOURS["link"]),
                _along(np.zeros(3), end),
            )
    _markers(scene)


def _markers(scene: _Scene) -> None:
    """The gripper's and the desired gripper's spheres (placed by the animation)."""
    from meshcat.geometry import Sphere

    scene.object("/mmopt/gripper/shape", Sphere(0.05), _material(COLOURS["gripper"]), np.eye(4))
    scene.object("/mmopt/desired/shape", Sphere(0.035), _material(COLOURS["desired"]), np.eye(4))


def _bands(scene: _Scene, problem: Problem, centre: tuple[float, float, float]) -> None:
    """The bands R_max (a sphere) and R_min (a cylinder) about the shoulder at ``centre``
    in the base's frame, moving with it."""
    from meshcat.geometry import Cylinder, Sphere

    bands = problem.bands
    scene.object(
        "/mmopt/base/bands/r_max",
        Sphere(bands.r_max),
        _material(COLOURS["band"], opacity=0.12, wireframe=True),
        _at(*centre),
    )
    scene.object(
        "/mmopt/base/bands/r_min",
        Cylinder(2.0 * bands.r_max, bands.r_min),
        _material(COLOURS["band"], opacity=0.2),
        _at(*centre, _upright()),
    )


def _world(scene: _Scene, problem: Problem, trace: Trace, top: float) -> None:
    """What does not move with the robot: the path (its heights from the shoulder, at
    ``top`` [m] above the floor), the base's track, the obstacles and their R_L."""
    from meshcat.geometry import Cylinder

    s = np.linspace(0.0, problem.path.s_end, 400)
    path = problem.path.position(s)
    path[:, 2] += top
    scene.line("/mmopt/path", path, COLOURS["path"])
    f = trace.frame
    track = np.column_stack([f["b_x"], f["b_y"], np.full(len(f), 0.005)])
    scene.line("/mmopt/base_track", track, COLOURS["base_track"])
    r_l = problem.field.r_l
    for k, ob in enumerate(problem.obstacles):
        where = f"/mmopt/obstacles/{k}"
        pts = ob.outline()
        if isinstance(ob, PointObstacle):
            x, y = pts[0]
            scene.object(
                f"{where}/post",
                Cylinder(1.0, 0.04),
                _material(COLOURS["obstacle"]),
                _at(x, y, 0.5, _upright()),
            )
            scene.object(
                f"{where}/r_l",
                Cylinder(0.01, r_l),
                _material(COLOURS["r_l"], opacity=0.25),
                _at(x, y, 0.005, _upright()),
            )
            continue
        for j, (a, b) in enumerate(itertools.pairwise(pts)):
            length = float(np.hypot(*(b - a)))
            wall = _along(np.r_[a, 0.5], np.r_[b, 0.5])
            scene.object(
                f"{where}/wall{j}",
                Cylinder(length, 0.03),
                _material(COLOURS["obstacle"]),
                wall,
            )
            scene.line(f"{where}/r_l{j}", _offset_outline(a, b, r_l), COLOURS["r_l"], loop=True)


def _offset_outline(a: FloatArray, b: FloatArray, r: float, n: int = 16) -> FloatArray:
    """The outline at distance ``r`` around the segment ``a``-``b``, at the floor."""
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    heading = math.atan2(d[1], d[0])
    left = np.linspace(heading + math.pi / 2, heading + 3 * math.pi / 2, n)
    right = left + math.pi
    arc_b = np.column_stack([b[0] + r * np.cos(right), b[1] + r * np.sin(right)])
    arc_a = np.column_stack([a[0] + r * np.cos(left), a[1] + r * np.sin(left)])
    pts = np.vstack([arc_a, arc_b])
    return np.column_stack([pts, np.full(len(pts), 0.005)])


def _puma_poses(trace: Trace, body: WholeBody) -> Callable[[int], dict[str, FloatArray]]:
    """The Puma's moving frames at row ``i`` of the trace: the base, each link."""
    f = trace.frame
    model, data = body.model, body.data
    q_all = f[list(_JOINTS)].to_numpy()

    def poses(i: int) -> dict[str, FloatArray]:
        bx, by = float(f["b_x"].iat[i]), float(f["b_y"].iat[i])
        out = {"/mmopt/base": _at(bx, by, 0.0)}
        pin.forwardKinematics(model, data, body.configuration((bx, by, 0.0), q_all[i]))
        pin.updateFramePlacements(model, data)
        for j in range(2, model.njoints):
            out[f"/mmopt/arm/link{j - 1}"] = data.oMi[j].homogeneous
        out["/mmopt/gripper"] = data.oMf[body.flange_id].homogeneous
        return out

    return poses


def _animate(
    scene: _Scene,
    trace: Trace,
    poses_at: Callable[[int], dict[str, FloatArray]],
    top: float,
    fps: float,
) -> None:
    """The moving frames at ``fps`` frames per second of simulated time: the robot's
    (``poses_at`` of a trace row) and the desired gripper (its height from the shoulder,
    ``top`` [m] above the floor)."""
    from meshcat.animation import Animation
    from meshcat.commands import SetAnimation, SetTransform

    f = trace.frame
    t = f["t"].to_numpy()
    times = np.arange(t[0], t[-1] + 0.5 / fps, 1.0 / fps)
    rows = np.minimum(np.searchsorted(t, times), len(t) - 1)
    anim = Animation(default_framerate=fps)
    clips: dict[str, list] = {}
    for k, i in enumerate(rows):
        poses = poses_at(int(i))
        dg = (float(f["dg_x"].iat[i]), float(f["dg_y"].iat[i]), float(f["dg_z"].iat[i]) + top)
        poses["/mmopt/desired"] = _at(*dg)
        for path, T in poses.items():
            clips.setdefault(path, []).append((k, T))
    for path, frames in clips.items():
        where = _path(path)
        scene.add(SetTransform(np.asarray(frames[0][1]), where))  # the first frame's pose
        for k, T in frames:
            anim.at_frame(_Root(where), k).set_transform(np.asarray(T))
    scene.add(SetAnimation(anim, play=True, repetitions=1))
    _camera(scene, f)


def _urdf_scene(
    scene: _Scene, problem: Problem, trace: Trace
) -> tuple[Callable[[int], dict[str, FloatArray]], float]:
    """A URDF arm's scene: the world (:func:`_world`), a pedestal under an arm mounted
    above the floor, the bands at the shoulder, each of the URDF's visual objects (its
    mesh, or its box, cylinder or sphere; :func:`~mmopt.robot.urdf.load_visuals`); and the
    function of a trace row that poses them, with the shoulder's height [m]."""
    from meshcat.geometry import Cylinder

    robot = problem.robot
    arm = robot.urdf_arm()
    model, visuals = load_visuals(robot.model, robot.urdf, arm)
    shoulder = arm.shoulder
    top = robot.shoulder_height()
    _world(scene, problem, trace, top)
    mount = arm.mount_translation
    if mount[2] > PEDESTAL_MIN:  # the arm on a pedestal of the mount's height
        scene.object(
            "/mmopt/base/body",
            Cylinder(float(mount[2]), BASE_RADIUS),
            _material(COLOURS["base"]),
            _at(float(mount[0]), float(mount[1]), float(mount[2]) / 2.0, _upright()),
        )
    _bands(scene, problem, (float(shoulder[0]), float(shoulder[1]), top))
    names = []
    for k, g in enumerate(visuals.geometryObjects):
        geometry = _visual_geometry(g)
        if geometry is None:
            continue
        path = f"/mmopt/arm/{k}"
        colour = (
            _rgb(g.meshColor) if g.overrideMaterial or not g.meshPath.endswith(".dae") else None
        )
        material = _material(COLOURS["link"] if colour is None else colour)
        scene.object(f"{path}/shape", geometry, material, _scaled(g))
        names.append((k, path))
    data, gdata = model.createData(), visuals.createData()
    mounted = pin.SE3(arm.mount_rotation, arm.mount_translation)
    f = trace.frame
    q_all = f[[f"q{j}" for j in range(1, arm.dof + 1)]].to_numpy()
    heading = f["b_theta"].to_numpy() if "b_theta" in f else np.zeros(len(f))
    gripper = f[["g_x", "g_y", "g_z"]].to_numpy()

    def poses(i: int) -> dict[str, FloatArray]:
        c, s_ = math.cos(heading[i]), math.sin(heading[i])
        turn = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        origin = np.array([f["b_x"].iat[i], f["b_y"].iat[i], 0.0])  # the shoulder's foot
        origin -= turn @ np.array([shoulder[0], shoulder[1], 0.0])
        base = pin.SE3(turn, origin)
        out = {"/mmopt/base": base.homogeneous}
        pin.forwardKinematics(model, data, q_all[i])
        pin.updateGeometryPlacements(model, data, visuals, gdata)
        for k, path in names:
            out[path] = (base * mounted * gdata.oMg[k]).homogeneous
        out["/mmopt/gripper"] = _at(gripper[i, 0], gripper[i, 1], gripper[i, 2] + top)
        return out

    _markers(scene)
    return poses, top


#: An arm mounted higher than this [m] above its base frame stands on a drawn pedestal.
PEDESTAL_MIN = 0.05


def _visual_geometry(g: Any) -> Any:
    """meshcat's geometry of a pinocchio visual object: its mesh file (DAE, STL or OBJ,
    embedded), or its box, cylinder (turned upright by :func:`_scaled`) or sphere; None
    for another shape."""
    from meshcat import geometry as mg

    loaders = {".dae": mg.DaeMeshGeometry, ".stl": mg.StlMeshGeometry, ".obj": mg.ObjMeshGeometry}
    loader = loaders.get(Path(g.meshPath).suffix.lower())
    if loader is not None:
        return loader.from_file(g.meshPath)
    shape = g.geometry
    kind = type(shape).__name__
    if kind == "Box":
        return mg.Box(2.0 * np.asarray(shape.halfSide))
    if kind == "Cylinder":
        return mg.Cylinder(2.0 * float(shape.halfLength), float(shape.radius))
    if kind == "Sphere":
        return mg.Sphere(float(shape.radius))
    return None


def _scaled(g: Any) -> FloatArray:
    """The pose of a visual object's shape in its own frame: its mesh's scale, and a
    cylinder's axis turned from meshcat's y to the URDF's z."""
    T = np.diag(np.r_[np.asarray(g.meshScale, dtype=float), 1.0])
    if type(g.geometry).__name__ == "Cylinder" and not Path(g.meshPath).suffix:
        T = _upright()
    return T


def _rgb(rgba: Any) -> int:
    """``0xRRGGBB`` of an RGBA colour in [0, 1]."""
    r, g, b = (round(255 * min(1.0, max(0.0, float(v)))) for v in list(rgba)[:3])
    return (r << 16) | (g << 8) | b


class _Root:
    """What meshcat's ``Animation.at_frame`` needs of a visualiser: its path."""

    def __init__(self, path: Any) -> None:
        self.path = path


def _camera(scene: _Scene, frame: Any) -> None:
    """The default camera looking at the run's area from the south-east, above."""
    from meshcat.commands import SetProperty, SetTransform

    cx, cy = float(frame["b_x"].mean()), float(frame["b_y"].mean())
    scene.add(SetTransform(_at(cx, cy, 0.0), _path("/Cameras/default")))
    eye = [1.6, 2.2, 2.6]  # meshcat's camera frame: y is up
    scene.add(SetProperty("position", eye, _path("/Cameras/default/rotated/<object>")))


def _page(title: str, commands: list[bytes], legend: str) -> str:
    """The HTML page: meshcat's viewer script and the scene's commands, as meshcat's own
    static export writes them."""
    script = resources.files("meshcat").joinpath("viewer/dist/main.min.js").read_text("utf-8")
    blobs = ",\n".join(f'"{base64.b64encode(c).decode("ascii")}"' for c in commands)
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#caption {{ position: absolute; left: 8px; bottom: 8px; font: 13px sans-serif; color: #222;
background: rgba(255, 255, 255, 0.8); padding: 4px 8px; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="caption">{title}. Controls: drag to orbit, scroll to zoom; Open Controls,
Animations: play or scrub the run. {legend}; green: the desired path and gripper;
blue: the base's track and the bands R_min and R_max; brown: obstacles, their R_L in
red.</div>
<script>{script}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var commands = [{blobs}];
for (const c of commands) {{
  const bytes = Uint8Array.from(atob(c), ch => ch.charCodeAt(0));
  viewer.handle_command_bytearray(bytes);
}}
document.body.dataset.replayCommands = String(commands.length);
</script>
</body>
</html>
"""
