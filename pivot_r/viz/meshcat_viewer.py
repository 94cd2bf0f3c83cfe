"""A meshcat view of a MuJoCo model: live in a notebook, or a replay saved as one self-contained HTML file.

How it fits together
--------------------
* The scene is built ONCE: one meshcat object per MuJoCo geom (in the chosen geom groups), at the path
  ``<root>/<body name>/<geom name>``. After that, ``update(data)`` only moves those paths
  (``set_transform`` from ``data.geom_xpos`` / ``geom_xmat``) and hides or shows bodies that are parked
  off-stage, so a live view costs one small message per geom per frame.
* Every meshcat command goes through ``_SceneRecorder``, an in-process stand-in for meshcat's
  ``ViewerWindow``. It keeps the latest state of every path, which is all a static HTML file needs,
  so ``static_html`` / ``export_replay`` never start a server, open a socket or need a display (CI-safe).
  meshcat's own ``Visualizer.static_html`` asks its zmq server subprocess for the scene instead.
* For a live view, ``jupyter_cell()`` starts meshcat's server (a ``meshcat.servers.zmqserver``
  subprocess on localhost) the first time it is called, replays the recorded scene into it, and from
  then on the recorder forwards every command to it. ``close()`` (or the context manager) stops it;
  meshcat also kills it at interpreter exit.

Frames: a geom's MuJoCo world pose goes straight into ``set_transform``; only the root group is
shifted so that the camera target sits at meshcat's origin (see ``set_camera``).
"""
from __future__ import annotations

import base64
import json
import warnings
from pathlib import Path

import mujoco
import numpy as np
import umsgpack

with warnings.catch_warnings():
    # meshcat 0.3.2 imports pyzmq's deprecated zmq.eventloop.ioloop (harmless with pyzmq >= 17)
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
import meshcat.geometry as mg
from meshcat.animation import Animation

from pivot_r.core.io import write_text

PARKED_X = -1.5  # a body whose world x is below this is parked off-stage (MiniWave parks at x = -3)
DEFAULT_CAMERA_TARGET = (0.45, 0.0, 0.1)  # the table centre, where the work happens
DEFAULT_CAMERA_POSITION = (1.7, -1.15, 1.15)  # front-right of the table, above it, like the "overview" camera
DEFAULT_CAMERA_FOVY = 50.0  # degrees; meshcat's own 75 makes the table look small
PLANE_HALF_SIZE = 3.0  # half-extent drawn for an infinite MuJoCo plane (size 0)
MUJOCO_DEFAULT_RGBA = (0.5, 0.5, 0.5, 1.0)  # geom rgba when none was given; a material then decides

_VIEWER_JS = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
_G = mujoco.mjtGeom


# --------------------------------------------------------------------------------------------------
# The recorder: meshcat's window interface, kept in memory
# --------------------------------------------------------------------------------------------------

class _Lowered:
    """A command that is already lowered to a dict; meshcat windows call ``.lower()`` on what they send."""

    def __init__(self, lowered: dict):
        self._lowered = lowered

    def lower(self) -> dict:
        return self._lowered


class _SceneRecorder:
    """Stands in for ``meshcat.visualizer.ViewerWindow``: remembers the scene, forwards to live windows.

    Only the latest command per (kind, path[, property]) is kept, in first-seen order: that is the
    whole state of a meshcat scene. Order between different paths does not matter to the viewer
    (``set_object`` lands on ``<path>/<object>``, transforms and visibility on ``<path>``), except that
    a ``delete`` must come after what it deletes and before anything re-created there.
    """

    def __init__(self):
        self.commands: dict[tuple, dict] = {}
        self.live: list = []  # meshcat ViewerWindows that also receive every command

    def send(self, command) -> None:
        lowered = command.lower()
        self._remember(lowered)
        for window in self.live:
            window.send(_Lowered(lowered))

    def _remember(self, cmd: dict) -> None:
        kind, path = cmd["type"], cmd.get("path", "")
        if kind == "delete":
            prefix = path.rstrip("/") + "/"
            for key in [k for k in self.commands if k[1] == path or k[1].startswith(prefix)]:
                del self.commands[key]
        key = (kind, path, cmd["property"]) if kind == "set_property" else (kind, path)
        self.commands.pop(key, None)  # a re-sent delete or animation moves to the end
        self.commands[key] = cmd

    def attach(self, window) -> None:
        """Bring a freshly started live window up to date, then keep forwarding to it."""
        for cmd in self.ordered():
            window.send(_Lowered(cmd))
        self.live.append(window)

    def ordered(self) -> list[dict]:
        """The recorded scene in replay order: the animation last, so every path it drives exists."""
        cmds = list(self.commands.values())
        return [c for c in cmds if c["type"] != "set_animation"] + [c for c in cmds if c["type"] == "set_animation"]

    def count(self, kind: str) -> int:
        return sum(1 for k in self.commands if k[0] == kind)


# --------------------------------------------------------------------------------------------------
# Geometry and colour of one MuJoCo geom
# --------------------------------------------------------------------------------------------------

class _ZUpCylinder(mg.Cylinder):
    """meshcat's Cylinder has its axis along y (three.js convention); MuJoCo's is along z."""

    def intrinsic_transform(self):
        # +90 deg about x takes y to z. meshcat sends this matrix flattened row by row, but three.js
        # reads matrices column by column, so we hand it the transpose.
        rot = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
        return rot.T


def _capsule_mesh(radius: float, half_length: float, n_around: int = 24, n_cap: int = 6) -> mg.TriangularMeshGeometry:
    """A z-axis capsule as triangles (meshcat 0.3.2 has no capsule): a lathe of a stadium profile."""
    # Profile from the bottom pole to the top pole: a quarter circle, the straight side, a quarter circle.
    angles = np.linspace(-np.pi / 2, 0, n_cap + 1)
    bottom = [(radius * np.cos(a), -half_length + radius * np.sin(a)) for a in angles]
    top = [(radius * np.cos(a), half_length + radius * np.sin(a)) for a in -angles[::-1]]
    profile = np.array(bottom + top)  # (rings, 2): (distance from the axis, z)
    phi = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    verts = np.array([(r * np.cos(p), r * np.sin(p), z) for r, z in profile for p in phi])
    faces = []
    for ring in range(len(profile) - 1):
        for k in range(n_around):
            a, b = ring * n_around + k, ring * n_around + (k + 1) % n_around
            faces += [(a, b, b + n_around), (a, b + n_around, a + n_around)]
    return mg.TriangularMeshGeometry(verts, np.array(faces))


def _plane_mesh(half_x: float, half_y: float) -> mg.TriangularMeshGeometry:
    """A MuJoCo plane as a flat quad in its local xy (the material is double-sided)."""
    hx, hy = half_x or PLANE_HALF_SIZE, half_y or PLANE_HALF_SIZE  # size 0 means infinite
    verts = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]])
    return mg.TriangularMeshGeometry(verts, np.array([[0, 1, 2], [0, 2, 3]]))


def _mesh_geometry(model: mujoco.MjModel, mesh_id: int) -> mg.TriangularMeshGeometry:
    """A MuJoCo mesh asset as triangles, in the geom's frame.

    The compiler has already applied the mesh's `scale` to `mesh_vert` (and re-centred the vertices,
    moving the geom frame to match), so the vertices are used as they are; scaling again would be wrong.
    """
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    return mg.TriangularMeshGeometry(model.mesh_vert[v0:v0 + nv], model.mesh_face[f0:f0 + nf])


def geom_geometry(model: mujoco.MjModel, geom_id: int):
    """The meshcat geometry of one geom, or None for a type we do not draw (heightfield, SDF)."""
    kind, size = model.geom_type[geom_id], model.geom_size[geom_id]
    if kind == _G.mjGEOM_MESH:
        return _mesh_geometry(model, model.geom_dataid[geom_id])
    if kind == _G.mjGEOM_BOX:
        return mg.Box(2 * size)  # MuJoCo sizes are half-extents
    if kind == _G.mjGEOM_SPHERE:
        return mg.Sphere(size[0])
    if kind == _G.mjGEOM_CYLINDER:
        return _ZUpCylinder(height=2 * size[1], radius=size[0])
    if kind == _G.mjGEOM_CAPSULE:
        return _capsule_mesh(size[0], size[1])
    if kind == _G.mjGEOM_ELLIPSOID:
        return mg.Ellipsoid(size)
    if kind == _G.mjGEOM_PLANE:
        return _plane_mesh(size[0], size[1])
    return None


def _texture_mean_rgb(model: mujoco.MjModel, tex_id: int) -> np.ndarray:
    """The average colour of a texture: meshcat gets no MuJoCo texture here, but its tint is kept."""
    n_pixels = model.tex_width[tex_id] * model.tex_height[tex_id]
    n_ch = model.tex_nchannel[tex_id]
    pixels = model.tex_data[model.tex_adr[tex_id]:model.tex_adr[tex_id] + n_pixels * n_ch].reshape(-1, n_ch)
    return pixels[:, :3].mean(axis=0) / 255.0


def geom_rgba(model: mujoco.MjModel, geom_id: int) -> np.ndarray:
    """A geom's colour as MuJoCo draws it: its own rgba, unless it has a material and left rgba at default."""
    rgba = np.array(model.geom_rgba[geom_id], dtype=float)
    mat = model.geom_matid[geom_id]
    if mat < 0 or not np.allclose(rgba, MUJOCO_DEFAULT_RGBA):
        return rgba
    rgba = np.array(model.mat_rgba[mat], dtype=float)
    tex = model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]
    if tex >= 0:
        rgba[:3] *= _texture_mean_rgb(model, tex)
    return rgba


def _material(rgba) -> mg.MeshPhongMaterial:
    r, g, b = (int(round(255 * np.clip(c, 0, 1))) for c in rgba[:3])
    return mg.MeshPhongMaterial(color=(r << 16) | (g << 8) | b, opacity=float(rgba[3]))


def _pose(xpos, xmat) -> np.ndarray:
    """A 4x4 homogeneous transform from MuJoCo's position and row-major 3x3 rotation."""
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(xmat).reshape(3, 3)
    pose[:3, 3] = xpos
    return pose


def check_fps(fps) -> float:
    """A replay's frame rate: a finite number > 0 (0 or NaN would give the player no time axis)."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise ValueError(f"fps must be a number, not {fps!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"fps must be finite and > 0, not {fps}")
    return value


def check_qpos_frames(model: mujoco.MjModel, qpos_frames) -> np.ndarray:
    """Replay frames as a (T, nq) float array with T >= 1, all finite: else a ValueError saying what is wrong.

    NaN or inf positions would otherwise become NaN transforms that three.js draws as nothing, silently.
    """
    try:
        frames = np.asarray(qpos_frames, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"qpos frames must be a (T, {model.nq}) array of numbers: {e}") from None
    if frames.ndim != 2 or frames.shape[1] != model.nq or len(frames) == 0:
        raise ValueError(f"expected qpos frames of shape (T, {model.nq}) with T >= 1, got {frames.shape}")
    bad = ~np.isfinite(frames)
    if bad.any():
        t, i = np.argwhere(bad)[0]
        raise ValueError(f"qpos frames must be finite: frame {t}, qpos[{i}] is {frames[t, i]} "
                         f"({int(bad.any(axis=1).sum())} of {len(frames)} frames affected)")
    return frames


def _safe(name: str) -> str:
    return name.replace("/", "_").replace(" ", "_")


# --------------------------------------------------------------------------------------------------
# The viewer
# --------------------------------------------------------------------------------------------------

class MeshcatViewer:
    """The geoms of `model` in meshcat, built once; `update(data)` moves them.

    groups: the geom groups to draw (MiniWave: 0 = Panda visual meshes, 2 = table, cabinet, objects).
    vis:    an existing ``meshcat.Visualizer`` to draw into as well (a live server, or a test double);
            by default the viewer only records, and a live server starts on the first ``jupyter_cell()``.
    """

    def __init__(self, model: mujoco.MjModel, groups=(0, 2), vis: meshcat.Visualizer | None = None,
                 root: str = "mujoco"):
        self.model = model
        self.groups = tuple(groups)
        self._recorder = _SceneRecorder()
        self._live = None  # the Visualizer whose server we started (so close() stops it)
        if vis is not None:
            self._recorder.live.append(vis.window)
        self.vis = meshcat.Visualizer(window=self._recorder)
        if vis is not None:
            self.vis.path = vis.path  # draw where the caller's visualizer points
        self.root = self.vis[root]
        self.paths: dict[int, str] = {}  # geom id -> meshcat path, relative to root
        self.body_paths: dict[int, str] = {}  # body id -> the path of its group (parent of its geoms)
        self._geom_vis: dict[int, meshcat.Visualizer] = {}
        self._body_vis: dict[int, meshcat.Visualizer] = {}
        self._body_visible: dict[int, bool] = {}  # last visibility sent, so update() only sends changes
        self._scratch = mujoco.MjData(model)  # forward kinematics for replays, never the caller's data
        self._build()
        self._tidy_default_scene()
        self.set_camera()
        self.update(self._kinematics(model.qpos0))

    # -- building, once ------------------------------------------------------------------------------

    def _build(self) -> None:
        m = self.model
        for g in range(m.ngeom):
            if m.geom_group[g] not in self.groups or m.geom_rgba[g][3] == 0:
                continue  # rgba alpha 0 is MuJoCo's "invisible"
            geometry = geom_geometry(m, g)
            if geometry is None:
                continue
            body = int(m.geom_bodyid[g])
            body_name = _safe(m.body(body).name or f"body{body}")
            rel = f"{body_name}/{_safe(m.geom(g).name or f'geom{g}')}"
            self.paths[g] = rel
            self._geom_vis[g] = self.root[rel]
            if body not in self.body_paths:
                self.body_paths[body] = body_name
                self._body_vis[body] = self.root[body_name]
            self._geom_vis[g].set_object(geometry, _material(geom_rgba(m, g)))

    def _tidy_default_scene(self) -> None:
        # meshcat's grid lies at z = 0, exactly the table top, where it would flicker through it; the
        # scene has its own floor. Its axes sit inside the robot base.
        self.vis["/Grid"].set_property("visible", False)
        self.vis["/Axes"].set_property("visible", False)

    def set_camera(self, position=DEFAULT_CAMERA_POSITION, target=DEFAULT_CAMERA_TARGET,
                   fovy: float = DEFAULT_CAMERA_FOVY) -> None:
        """Look at `target` from `position` (both in MuJoCo world coordinates), with a vertical field of view.

        meshcat 0.3.2 cannot move its orbit target: the camera always looks at (and orbits) meshcat's
        world origin. So instead of moving the camera's target we move our scene: the root group is
        shifted by -target, which puts `target` at meshcat's origin. Geoms keep MuJoCo world poses
        inside the root. The camera itself lives in the frame /Cameras/default/rotated, turned +90 deg
        about x (three.js cameras are y-up), where a z-up offset (x, y, z) reads (x, z, -y).
        """
        target = np.asarray(target, dtype=float)
        offset = np.asarray(position, dtype=float) - target
        shift = np.eye(4)
        shift[:3, 3] = -target
        self.root.set_transform(shift)
        self.vis["/Cameras/default"].set_transform(np.eye(4))
        camera = self.vis["/Cameras/default/rotated/<object>"]
        camera.set_property("position", [float(offset[0]), float(offset[2]), float(-offset[1])])
        camera.set_property("fov", float(fovy))  # the viewer re-derives the projection every frame

    # -- moving, every frame -------------------------------------------------------------------------

    def update(self, data: mujoco.MjData) -> None:
        """Move every geom to its pose in `data` (after mj_forward / mj_kinematics); hide parked bodies."""
        for g, node in self._geom_vis.items():
            node.set_transform(_pose(data.geom_xpos[g], data.geom_xmat[g]))
        for body, node in self._body_vis.items():
            visible = not self._is_parked(data, body)
            if self._body_visible.get(body) != visible:
                node.set_property("visible", visible)
                self._body_visible[body] = visible

    @staticmethod
    def _is_parked(data: mujoco.MjData, body: int) -> bool:
        return bool(data.xpos[body, 0] < PARKED_X)

    def _kinematics(self, qpos) -> mujoco.MjData:
        """The scratch data at `qpos`, with geom poses computed (kinematics only: no contacts, no forces)."""
        self._scratch.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self._scratch)
        return self._scratch

    # -- replay --------------------------------------------------------------------------------------

    def animate(self, qpos_frames, fps: float = 10, play: bool = True, repetitions: int = 1) -> Animation:
        """Turn an episode (a sequence of qpos arrays) into a meshcat animation and set it on the scene.

        Only what moves gets keyframes (static furniture and objects that stay parked keep their scene
        pose), which keeps the HTML small. Bodies that enter or leave the stage get a visibility track.
        The still scene is left at the first frame, which is what a viewer shows before pressing play.
        """
        fps = check_fps(fps)
        frames = check_qpos_frames(self.model, qpos_frames)
        poses, visible = self._episode_poses(frames)
        anim = Animation(default_framerate=fps)
        moving = [g for g in self._geom_vis if not np.allclose(poses[g], poses[g][0], atol=1e-6)]
        blinking = [b for b in self._body_vis if visible[b].min() != visible[b].max()]
        for i in range(len(frames)):
            with anim.at_frame(self.root, i) as frame:
                for g in moving:
                    frame[self.paths[g]].set_transform(poses[g][i])
                for b in blinking:
                    frame[self.body_paths[b]].set_property("visible", "boolean", bool(visible[b][i]))
        self.update(self._kinematics(frames[0]))
        self.vis.set_animation(anim, play=play, repetitions=repetitions)
        return anim

    def _episode_poses(self, frames: np.ndarray):
        """Per geom: (T, 4, 4) world poses; per body: (T,) visibility, from forward kinematics."""
        poses = {g: np.empty((len(frames), 4, 4)) for g in self._geom_vis}
        visible = {b: np.empty(len(frames), dtype=bool) for b in self._body_vis}
        for i, qpos in enumerate(frames):
            data = self._kinematics(qpos)
            for g in poses:
                poses[g][i] = _pose(data.geom_xpos[g], data.geom_xmat[g])
            for b in visible:
                visible[b][i] = not self._is_parked(data, b)
        return poses, visible

    # -- output --------------------------------------------------------------------------------------

    def static_html(self, path) -> Path:
        """Write the scene (and its animation, if one was set) as one HTML file that needs no server or network.

        It inlines meshcat's viewer bundle and replays the recorded commands synchronously on load
        (meshcat's own export decodes them with fetch(), whose promises need not resolve in order).
        Written to a temporary file first and renamed, so a reader never sees half a file.
        """
        return write_text(path, scene_html(self._recorder.ordered()))

    def jupyter_cell(self, height: int = 400):
        """A live view for a notebook (the last expression of a cell); starts meshcat's server if needed."""
        if self._live is None and not self._recorder.live:
            self._live = meshcat.Visualizer()  # spawns meshcat's zmq/websocket server on localhost
            self._recorder.attach(self._live.window)
        window = self._recorder.live[0]
        return meshcat.Visualizer(window=window).jupyter_cell(height=height)

    def close(self) -> None:
        """Stop the meshcat server this viewer started (a caller's own visualizer is left alone)."""
        if self._live is None:
            return
        window = self._live.window
        self._recorder.live.remove(window)
        window.zmq_socket.close(linger=0)
        if window.server_proc is not None:
            window.server_proc.kill()
            window.server_proc.wait()
        self._live = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --------------------------------------------------------------------------------------------------
# Static HTML
# --------------------------------------------------------------------------------------------------

_HTML = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>{viewer_js}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
// Each command is a msgpack message in base64, replayed in order, synchronously.
var commands = {commands};
for (var i = 0; i < commands.length; i++) {{
  var bytes = atob(commands[i]), buf = new Uint8Array(bytes.length);
  for (var j = 0; j < bytes.length; j++) buf[j] = bytes.charCodeAt(j);
  viewer.handle_command_bytearray(buf);
}}
</script>
</body>
</html>
"""


def scene_html(commands: list[dict], title: str = "MiniWave") -> str:
    """A self-contained page that draws the given lowered meshcat commands."""
    encoded = [base64.b64encode(umsgpack.packb(cmd)).decode("ascii") for cmd in commands]
    viewer_js = _VIEWER_JS.read_text(encoding="utf-8")
    if "</script" in viewer_js.lower():  # it would end the inline <script> early
        raise RuntimeError(f"{_VIEWER_JS} cannot be inlined")
    return _HTML.format(title=title, viewer_js=viewer_js, commands=json.dumps(encoded))


def export_replay(model: mujoco.MjModel, qpos_frames, path, fps: float = 10, groups=(0, 2)) -> Path:
    """Write an episode (a sequence of qpos arrays) as a self-contained, playable HTML replay.

    Raises ValueError, before building anything, for fps that is not finite and > 0 and for qpos frames
    that are not a finite (T, model.nq) array.
    """
    fps = check_fps(fps)
    qpos_frames = check_qpos_frames(model, qpos_frames)
    viewer = MeshcatViewer(model, groups=groups)
    viewer.animate(qpos_frames, fps=fps)
    return viewer.static_html(path)
