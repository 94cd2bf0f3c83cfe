"""The meshcat viewer: built once, moved by update(), parked objects hidden, and a replay that a real
browser draws with the arm in it.

The browser test needs Debian's chromium on PATH. `make test` installs it when run as root (CI is), and
fails if root cannot install it, so CI never mistakes a missing browser for a pass. A user who is not root
cannot install it: `make browser` says so, and this test is skipped with the reason (`pytest -rs` shows
it). Set PIVOT_R_SKIP_BROWSER=1 to skip it on purpose.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import pivot_r  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from pivot_r.sim import scene
from pivot_r.core import io
from pivot_r.viz import meshcat_viewer as mv  # before meshcat: it silences meshcat's import warning
from pivot_r.viz import MeshcatViewer, export_replay

import meshcat
import mujoco
from PIL import Image

WIDTH, HEIGHT = 800, 600
# Two arm poses far apart (joint 1 swings the whole arm across the table), both over the table.
POSE_A = np.array([0.6, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8])
POSE_B = np.array([-0.6, 0.3, 0.0, -1.6, 0.0, 1.9, 0.8])


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(scene.build_mjcf())


class RecordingWindow:
    """A stand-in for meshcat's ViewerWindow that keeps every command it is sent."""

    def __init__(self):
        self.sent: list[dict] = []

    def send(self, command):
        self.sent.append(command.lower())

    def kinds(self, kind):
        return [c for c in self.sent if c["type"] == kind]


def _episode(model, n=6):
    """qpos frames: the arm moving from POSE_A to POSE_B, everything else at its initial value."""
    a, b = model.qpos0.copy(), model.qpos0.copy()
    a[:7], b[:7] = POSE_A, POSE_B
    return np.linspace(a, b, n)


def _object_qpos_adr(model, body_name):
    return model.jnt_qposadr[model.body(body_name).jntadr[0]]


def _drawn_geoms(model, groups):
    return [g for g in range(model.ngeom) if model.geom_group[g] in groups and model.geom_rgba[g][3] > 0]


# --------------------------------------------------------------------------------------------------
# Unit tests (no browser)
# --------------------------------------------------------------------------------------------------

def test_builds_each_geom_once_then_update_only_moves(model):
    window = RecordingWindow()
    viewer = MeshcatViewer(model, groups=(0, 2), vis=meshcat.Visualizer(window=window))

    expected = _drawn_geoms(model, (0, 2))
    objects = window.kinds("set_object")
    assert len(objects) == len(expected) == len(viewer.paths)
    assert len({c["path"] for c in objects}) == len(objects), "one meshcat path per geom"
    assert sorted(viewer.paths) == expected
    assert not any(model.geom_group[g] == 3 for g in viewer.paths), "collision meshes must not be drawn"
    assert sum(model.geom_group[g] == 0 for g in viewer.paths) == 11, "the Panda's visual meshes"
    # Paths are grouped by body.
    link7 = [g for g in viewer.paths if model.body(model.geom_bodyid[g]).name == "panda0_link7"]
    assert all(viewer.paths[g].startswith("panda0_link7/") for g in link7) and len(link7) == 2

    window.sent.clear()
    data = mujoco.MjData(model)
    data.qpos[:7] = POSE_A
    mujoco.mj_forward(model, data)
    viewer.update(data)
    viewer.update(data)
    assert {c["type"] for c in window.sent} == {"set_transform"}, "update must not rebuild anything"
    assert len(window.sent) == 2 * len(expected)

    # The transform sent is the geom's world pose (column-major, as three.js reads it), inside the root.
    g = next(g for g in viewer.paths if model.geom_group[g] == 0 and model.geom_bodyid[g] == model.body("panda0_link4").id)
    sent = [c for c in window.sent if c["path"].endswith("/" + viewer.paths[g])][-1]
    matrix = np.array(sent["matrix"]).reshape(4, 4).T
    np.testing.assert_allclose(matrix[:3, 3], data.geom_xpos[g], atol=1e-12)
    np.testing.assert_allclose(matrix[:3, :3], data.geom_xmat[g].reshape(3, 3), atol=1e-12)


def test_parked_objects_are_hidden_and_come_back(model):
    window = RecordingWindow()
    viewer = MeshcatViewer(model, vis=meshcat.Visualizer(window=window))
    visibility = {c["path"]: c["value"] for c in window.kinds("set_property") if c["property"] == "visible"}
    root = viewer.root.path.lower()
    for body, rel in viewer.body_paths.items():
        parked = model.body(body).name.startswith("obj_")  # every object starts parked at x = -3
        assert visibility[f"{root}/{rel}"] is (not parked), model.body(body).name

    can = model.body("obj_cola_can").id
    adr = _object_qpos_adr(model, "obj_cola_can")
    data = mujoco.MjData(model)
    data.qpos[adr:adr + 3] = (0.45, 0.1, 0.07)  # on the table
    mujoco.mj_forward(model, data)
    window.sent.clear()
    viewer.update(data)
    toggles = window.kinds("set_property")
    assert toggles == [{"type": "set_property", "path": f"{root}/{viewer.body_paths[can]}",
                        "property": "visible", "value": True}]

    window.sent.clear()
    viewer.update(data)
    assert not window.kinds("set_property"), "visibility is only sent when it changes"

    data.qpos[adr:adr + 3] = (mv.PARKED_X * 2, 0.3, -0.7)  # back on the floor, far away
    mujoco.mj_forward(model, data)
    window.sent.clear()
    viewer.update(data)
    assert [c["value"] for c in window.kinds("set_property")] == [False]


def test_animation_keyframes_only_what_moves(model):
    frames = _episode(model, n=5)
    adr = _object_qpos_adr(model, "obj_cola_can")
    frames[3:, adr:adr + 3] = (0.45, 0.1, 0.07)  # the can appears on the table at frame 3
    viewer = MeshcatViewer(model)
    anim = viewer.animate(frames, fps=10)

    clips = {path.lower(): clip for path, clip in anim.clips.items()}
    root = viewer.root.path.lower()
    arm_link6 = next(g for g in viewer.paths if model.body(model.geom_bodyid[g]).name == "panda0_link6")
    clip = clips[f"{root}/{viewer.paths[arm_link6]}"]
    assert clip.fps == 10 and clip.tracks["position"].frames == list(range(5))
    table = next(g for g in viewer.paths if model.geom(g).name == "table")
    assert f"{root}/{viewer.paths[table]}" not in clips, "static geoms get no keyframes"
    can_track = clips[f"{root}/obj_cola_can"].tracks["visible"]
    assert can_track.values == [False, False, False, True, True]
    assert f"{root}/obj_apple" not in clips, "an object that stays parked needs no track"

    with pytest.raises(ValueError):
        viewer.animate(frames[:, :5])


def test_static_html_is_self_contained_and_atomic(model, tmp_path):
    out = export_replay(model, _episode(model, n=3), tmp_path / "sub" / "replay.html", fps=5)
    assert out == tmp_path / "sub" / "replay.html"
    assert [p.name for p in out.parent.iterdir()] == ["replay.html"], "no temp file left behind"
    html = out.read_text()
    assert html.startswith("<!DOCTYPE html>") and "new MeshCat.Viewer" in html
    # Nothing to fetch: no external scripts, styles or frames.
    for needle in ("<script src", "<link", "<iframe"):
        assert needle not in html
    assert out.stat().st_mode & 0o777 == 0o666 & ~io._umask(), "permissions like any file written with open()"


@pytest.mark.parametrize("fps", [0, -5, float("nan"), float("inf"), "fast", None])
def test_export_replay_refuses_a_bad_frame_rate(model, tmp_path, fps):
    with pytest.raises(ValueError, match="fps must be"):
        export_replay(model, _episode(model, n=2), tmp_path / "r.html", fps=fps)
    assert list(tmp_path.iterdir()) == [], "nothing is written for a refused replay"


def test_export_replay_refuses_bad_qpos(model, tmp_path):
    good = _episode(model, n=3)
    with_nan, with_inf = good.copy(), good.copy()
    with_nan[1, 4] = np.nan
    with_inf[2, 0] = np.inf
    cases = [(good[0], r"shape \(T, %d\)" % model.nq),          # one frame, not a sequence: 1-D
             (good[:, :-1], r"shape \(T, %d\)" % model.nq),     # one position short
             (good[None], r"shape \(T, %d\)" % model.nq),       # 3-D
             (good[:0], "T >= 1"),                                # no frame at all
             (with_nan, r"finite: frame 1, qpos\[4\] is nan"),
             (with_inf, r"finite: frame 2, qpos\[0\] is inf"),
             ([[0.0] * model.nq, [0.0]], "array of numbers"),     # ragged
             ([["a"] * model.nq], "array of numbers")]
    for frames, message in cases:
        with pytest.raises(ValueError, match=message):
            export_replay(model, frames, tmp_path / "r.html")
    with pytest.raises(ValueError, match="finite"):
        MeshcatViewer(model).animate(with_nan)  # the viewer's own entry point checks the same
    assert list(tmp_path.iterdir()) == []
    assert export_replay(model, [list(f) for f in good], tmp_path / "r.html", fps=2.5).exists(), "lists are fine"


def test_live_cell_starts_and_stops_the_server(model):
    # The live path: meshcat's zmq/websocket server runs as a subprocess on localhost.
    viewer = MeshcatViewer(model)
    try:
        cell = viewer.jupyter_cell(height=300)
        proc = viewer._live.window.server_proc
        assert "<iframe src=\"http://127.0.0.1:" in cell.data and "height: 300px" in cell.data
        # The server received the recorded scene: its own export holds every geom.
        assert len(viewer._live.static_html()) > 1_000_000
    finally:
        viewer.close()
    assert proc.poll() is not None, "close() must stop the server process"
    viewer.close()  # a second close is harmless


# --------------------------------------------------------------------------------------------------
# Browser test: the exported replay, rendered by headless Chromium
# --------------------------------------------------------------------------------------------------

# Flags. Headless Chromium has no GPU here, so WebGL runs on SwiftShader (CPU). With --disable-gpu,
# Chromium 156 still falls back to SwiftShader on its own but logs that this fallback "has been
# deprecated"; --enable-unsafe-swiftshader opts in explicitly so a later Chromium keeps drawing,
# and --use-angle=swiftshader picks that backend directly. Without WebGL the canvas would stay empty
# and the checks below fail. The rest keeps Chromium off the network and quiet.
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--hide-scrollbars", f"--window-size={WIDTH},{HEIGHT}",
    # Virtual time runs the page's timers and animation frames as fast as the CPU allows, so the
    # 0.6 s replay has finished (and holds its last frame) long before the screenshot.
    "--virtual-time-budget=3000",
]


def _screenshot(html: Path, tmp_path: Path) -> np.ndarray:
    png = html.with_suffix(".png")
    profile = tmp_path / f"profile-{html.stem}"
    cmd = [shutil.which("chromium"), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}",
           html.as_uri()]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and png.exists(), f"chromium failed:\n{result.stderr[-2000:]}"
    image = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    assert image.shape == (HEIGHT, WIDTH, 3)
    return image


def _project(points, position, target, fovy):
    """Pixel (column, row) of world points seen by a pinhole camera at `position` looking at `target`, z up."""
    position, target = np.asarray(position, float), np.asarray(target, float)
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, (0, 0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    focal = (HEIGHT / 2) / np.tan(np.radians(fovy) / 2)
    rel = np.asarray(points, float) - position
    x, y, z = rel @ right, rel @ up, rel @ forward
    return np.stack([WIDTH / 2 + focal * x / z, HEIGHT / 2 - focal * y / z], axis=1)


def _table_pixels(image) -> float:
    """Fraction of pixels with the table's warm brown (the sky is blue, the floor and legs grey)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return float(np.mean((r > g) & (g > b) & (r - b > 40)))


def test_browser_draws_the_arm_in_the_replay(model, tmp_path):
    if os.environ.get("PIVOT_R_SKIP_BROWSER") == "1":
        pytest.skip("PIVOT_R_SKIP_BROWSER=1")
    if shutil.which("chromium") is None:
        # `make browser` installs it for root (and fails the build if it cannot), so under `make test` this
        # skip only happens for users who cannot install it.
        pytest.skip("chromium not found on PATH: run `make browser` as root (apt-get install chromium) "
                    "to run this test")

    frames = _episode(model)
    with_arm = _screenshot(export_replay(model, frames, tmp_path / "replay.html"), tmp_path)
    no_arm = _screenshot(export_replay(model, frames, tmp_path / "no_arm.html", groups=(2,)), tmp_path)
    paused = MeshcatViewer(model)  # the same replay, not started: it shows the first frame
    paused.animate(frames, play=False)
    still = _screenshot(paused.static_html(tmp_path / "paused.html"), tmp_path)

    # 1. WebGL drew the scene at all: a blank or failed canvas has no table in it.
    assert _table_pixels(no_arm) > 0.05, "no table in the screenshot: WebGL did not render (SwiftShader flags?)"

    # 2. The arm is drawn, where the camera puts it. The two pages differ only by the Panda's meshes,
    #    so the pixels that change are the arm; if the meshes were lost, mis-scaled, or placed
    #    elsewhere, the difference would be empty or off the projected base column and this fails.
    arm = np.abs(with_arm - no_arm).sum(axis=2) > 60
    assert arm.mean() > 0.02, f"only {arm.mean():.2%} of the image changed when the arm was added"
    base_column = [(0.0, 0.0, z) for z in (0.05, 0.12, 0.2, 0.28)]  # links 0-1: the same in every pose
    for (col, row), point in zip(_project(base_column, mv.DEFAULT_CAMERA_POSITION, mv.DEFAULT_CAMERA_TARGET,
                                          mv.DEFAULT_CAMERA_FOVY).round().astype(int), base_column):
        window = arm[max(row - 4, 0):row + 5, max(col - 4, 0):col + 5]
        assert window.mean() > 0.5, f"the arm is missing at {point} (pixel {col}, {row})"
    # The Panda is near-white; its shaded pixels are light and grey, unlike the sky, floor or table.
    arm_rgb = np.median(with_arm[arm], axis=0)
    assert arm_rgb.min() > 110 and np.ptp(arm_rgb) < 45, f"arm pixels have colour {arm_rgb}, not the Panda's"

    # 3. The replay played: its last frame differs from the paused replay's first frame.
    moved = np.abs(with_arm - still).sum(axis=2) > 60
    assert moved.mean() > 0.01, "the replay shows the first frame: the animation did not play"
