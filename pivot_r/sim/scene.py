"""MiniWave's MJCF: a Franka Panda on a table, a cabinet with a hinged door, and the object catalogue.

The Panda (MJCF + meshes) comes from the `gymnasium-robotics` wheel (Apache-2.0), found with
`importlib.util.find_spec`, so nothing is downloaded. Its files are `<mujocoinclude>` fragments; we splice
their contents into one scene string instead of using `<include>`, whose paths are resolved against
the working directory when a model is compiled from a string.

Frames. World x points away from the robot base ("forward", "far", "behind" as seen from the policy
camera), y to the robot's left (= the left of the policy image), z up; the table top is z = 0.
Geom groups: 0 = Panda visual meshes, 3 = Panda collision meshes, 2 = everything else. The policy
camera renders groups 2+3 (low-poly, about 6x cheaper); pictures and the viewer use groups 0+2.
"""
from __future__ import annotations

import functools
import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pivot_r.sim import objects as objs

TABLE_TOP = 0.0
FLOOR_Z = -0.75
PARK_X = -40.0  # objects not in the current scene rest on the floor here, far out of every camera

# Table appearances: (name, rgb1, rgb2, builtin texture). The first three are seen in training,
# the last two only in the "unseen background" variation.
TABLES: tuple[tuple[str, tuple, tuple, str], ...] = (
    ("light wood", (0.78, 0.66, 0.5), (0.72, 0.6, 0.45), "gradient"),
    ("grey laminate", (0.55, 0.56, 0.58), (0.5, 0.51, 0.53), "flat"),
    ("beige cloth", (0.85, 0.8, 0.68), (0.8, 0.75, 0.63), "checker"),
    ("dark walnut", (0.3, 0.2, 0.13), (0.25, 0.16, 0.1), "gradient"),  # unseen
    ("blue check", (0.35, 0.45, 0.75), (0.85, 0.85, 0.9), "checker"),   # unseen
)
N_TRAIN_TABLES = 3

# Lighting. The key light carries most of the light, so changing it changes the image (its intensity is
# the task's, see Task.light); headlight and fill only keep shadowed faces from going black. Their sum at the
# brightest key light (0.45 x 1.6 under changing light) stays below 1, so no colour channel clips and an orange
# bottle stays orange. No shadows (the software renderer's shadow maps show acne) and no reflections (they
# mirrored the arm into the table and cost half the render time).
HEADLIGHT_AMBIENT = 0.15
HEADLIGHT_DIFFUSE = 0.15
FILL_DIFFUSE = 0.08

# Cabinet: its front face (the closed door) is the plane x = CAB_FRONT_X; the hinge is the door's
# right edge seen from the camera, so the opening door swings toward the robot on the right side.
CAB_FRONT_X = 0.74
CAB_HINGE_Y = -0.14
DOOR_WIDTH = 0.24
DOOR_HEIGHT = 0.21  # below the hand when it holds the handle: the door swings under it
HANDLE_OFFSET = (-0.09, DOOR_WIDTH - 0.03)  # handle post in the door frame: (out of the face, along);
# 9 cm out, so one finger fits between post and panel and the grasp pulls the door by form closure
HANDLE_TOP = 0.22


# The policy camera stands at the robot's front left, above the table's left edge, and looks down at the
# workspace at about 60 degrees. Chosen by measurement (`python -m pivot_r.experiments.observability`): a camera
# looking straight down, or from behind the robot, sees the hand instead of the object it grasps; a camera
# across the table (in front of the robot) sees the cabinet's back instead of its door. From here the fingers
# of a top-down grasp stand beside the object, not in front of it, and the door's face is in view.
POLICY_CAMERA_POS = (0.72, 0.62, 1.10)
POLICY_CAMERA_LOOKAT = (0.47, 0.02, 0.0)
PATCH_METRES = 0.09  # table width one 32-px patch of a 224-px image covers at the look-at point


@dataclass(frozen=True)
class SceneConfig:
    timestep: float = 0.002      # physics step (s); 2 ms keeps finger contacts stable
    image_size: int = 224        # policy camera resolution (square); sizes the offscreen buffer


def look_at_xyaxes(pos, lookat, up_hint=(1.0, 0.0, 0.0)) -> tuple[float, ...]:
    """MJCF `xyaxes` of a camera at `pos` looking at `lookat`, rolled so that `up_hint` points up in the image.

    The policy camera's image up is world +x (away from the robot), so the image's left is the robot's left:
    the words "left", "right", "behind" mean the same in the instructions and in the picture."""
    pos, lookat, hint = (np.asarray(v, float) for v in (pos, lookat, up_hint))
    back = (pos - lookat) / np.linalg.norm(pos - lookat)  # a MuJoCo camera looks along its -z
    up = hint - (hint @ back) * back
    up /= np.linalg.norm(up)
    right = np.cross(up, back)
    return tuple(float(v) for v in np.concatenate([right, up]))


def policy_view(point) -> np.ndarray:
    """Where a world point appears in the policy image, as (up, left) in metres of table at the look-at point:
    the pinhole projection of the policy camera, scaled by its distance to the look-at point. Up is away from the
    robot and left is the robot's left, the frame the instructions' spatial words use, so the words are judged on
    what the image shows: a tall object's centre leans toward the image's right, and this says by how much."""
    right, up, back, dist = _policy_frame()
    rel = np.asarray(point, float) - np.asarray(POLICY_CAMERA_POS)
    return np.array([rel @ up, -(rel @ right)]) * dist / -float(rel @ back)


@functools.lru_cache(maxsize=1)
def _policy_frame() -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The policy camera's right, up and back axes and its distance to the look-at point (fixed: computed once)."""
    xy = look_at_xyaxes(POLICY_CAMERA_POS, POLICY_CAMERA_LOOKAT)
    right, up = np.array(xy[:3]), np.array(xy[3:])
    return right, up, np.cross(right, up), float(np.linalg.norm(np.subtract(POLICY_CAMERA_POS, POLICY_CAMERA_LOOKAT)))


def policy_fovy() -> float:
    """Vertical field of view (degrees) that makes 7 patches span 7 * PATCH_METRES at the look-at distance."""
    return float(np.degrees(2 * np.arctan(7 * PATCH_METRES / 2 / _policy_frame()[3])))


def franka_assets_dir() -> Path:
    # find_spec locates the wheel without importing it (its import registers ~100 envs and warns).
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError("gymnasium-robotics is not installed; it ships the Panda model MiniWave uses")
    path = Path(spec.submodule_search_locations[0]) / "envs/assets/kitchen_franka/franka_assets"
    if not (path / "chain.xml").exists():
        raise FileNotFoundError(f"Panda assets not found at {path}; is gymnasium-robotics installed?")
    return path


def _inner(xml: str) -> str:
    """Contents of a `<mujocoinclude>` fragment, comments and compiler tag dropped."""
    xml = re.sub(r"<!--.*?-->", "", xml, flags=re.S)
    xml = re.sub(r"<compiler[^>]*/>", "", xml)
    m = re.search(r"<mujocoinclude>(.*)</mujocoinclude>", xml, flags=re.S)
    return m.group(1) if m else xml


def _panda_parts() -> tuple[str, str, str]:
    d = franka_assets_dir()
    assets = _inner((d / "assets.xml").read_text())
    assets = re.sub(r"<option[^>]*/>", "", assets)
    assets = re.sub(r"<size[^>]*/>", "", assets)
    # Opaque finger capsules: transparent geoms are depth-sorted and blended, which costs the software
    # renderer more than the rest of the policy image together.
    assets = assets.replace('rgba="0.5 0.6 0.7 .4"', 'rgba="0.5 0.6 0.7 1"')
    chain = _inner((d / "chain.xml").read_text())
    # Gravity compensation: joint position servos then track IK targets without a sag that depends
    # on the pose, which keeps the end-effector step size what the action says it is.
    chain = chain.replace('<body name="panda0_', '<body gravcomp="1" name="panda0_')
    # The fingertip pad centre: where grasps are planned (the shipped site sits 3.5 cm higher).
    chain = chain.replace(
        "<site name='end_effector'",
        "<site name='grip' pos='0 0 0.245' size='0.008' rgba='1 0 0 0' euler='0 0 -0.785398' group='5'/>\n"
        "<camera name='wrist' pos='0.06 0 0.13' xyaxes='0 -1 0 0.6 0 0.8' fovy='70'/>\n<site name='end_effector'",
    )
    actuators = _inner((d / "actuator.xml").read_text())
    return assets, chain, actuators


def _object_body(spec: objs.ObjectSpec, index: int) -> str:
    size = " ".join(f"{s:.4f}" for s in spec.half_size)
    name = spec.name.replace(" ", "_")
    rgba = " ".join(f"{c:.3f}" for c in spec.rgba)
    z = FLOOR_Z + spec.height / 2 + 0.001
    # spheres get rolling friction: real apples and balls settle instead of rolling forever
    rolling = ' condim="6" friction="1.0 0.01 0.004"' if spec.rolls else ""
    geoms = (f'<geom name="{name}" type="{spec.shape}" size="{size}" rgba="{rgba}" mass="{spec.mass}" '
             f'class="object"{rolling}/>')
    if spec.handle:
        r, hz = spec.half_size
        geoms += (f'<geom name="{name}_handle" type="box" size="0.006 0.012 {hz * 0.6:.4f}" pos="0 {r + 0.01:.4f} 0" '
                  f'rgba="{rgba}" mass="0.01" class="object"/>')
    return (f'<body name="obj_{name}" pos="{PARK_X} {index * 0.15:.2f} {z:.4f}">'
            f'<freejoint name="obj_{name}"/>{geoms}</body>')


def _cabinet() -> str:
    depth, wall, height = 0.22, 0.012, DOOR_HEIGHT + 0.02
    cx = CAB_FRONT_X + depth / 2
    cy = CAB_HINGE_Y + DOOR_WIDTH / 2
    w = DOOR_WIDTH / 2
    hx, hy = HANDLE_OFFSET
    return f"""
    <body name="cabinet" pos="{cx:.4f} {cy:.4f} 0" childclass="furniture">
      <geom name="cab_back" type="box" size="{wall} {w + wall} {height / 2}" pos="{depth / 2} 0 {height / 2}"/>
      <geom name="cab_left" type="box" size="{depth / 2} {wall} {height / 2}" pos="0 {w + wall} {height / 2}"/>
      <geom name="cab_right" type="box" size="{depth / 2} {wall} {height / 2}" pos="0 {-w - wall} {height / 2}"/>
      <geom name="cab_top" type="box" size="{depth / 2 + wall} {w + 2 * wall} {wall}" pos="0 0 {height + wall}"/>
      <geom name="cab_shelf" type="box" size="{depth / 2} {w} {wall / 2}" pos="0 0 {height / 2}"/>
    </body>
    <body name="door" pos="{CAB_FRONT_X:.4f} {CAB_HINGE_Y:.4f} 0">
      <joint name="door_hinge" type="hinge" axis="0 0 1" range="0 1.75" damping="0.4" frictionloss="0.02"
             armature="0.01"/>
      <geom name="door_panel" type="box" size="0.008 {w} {DOOR_HEIGHT / 2}" pos="-0.008 {w} {DOOR_HEIGHT / 2 + 0.005}"
            rgba="0.62 0.42 0.25 1" mass="0.6" class="furniture"/>
      <geom name="door_standoff" type="box" size="{-hx / 2:.4f} 0.006 0.006" pos="{hx / 2:.4f} {hy} {HANDLE_TOP - 0.07}"
            rgba="0.75 0.75 0.78 1" mass="0.02" class="furniture"/>
      <geom name="door_handle" type="cylinder" size="0.009 0.04" pos="{hx} {hy} {HANDLE_TOP - 0.04}"
            rgba="0.75 0.75 0.78 1" mass="0.03" class="furniture"/>
      <site name="handle" pos="{hx} {hy} {HANDLE_TOP - 0.025}" size="0.005" group="5"/>
    </body>"""


@functools.lru_cache(maxsize=4)
def build_mjcf(cfg: SceneConfig = SceneConfig()) -> str:
    """The whole MiniWave scene as one MJCF string (cached: building it reads the Panda files)."""
    assets, chain, actuators = _panda_parts()
    meshdir = franka_assets_dir() / "meshes"
    table_assets = "\n".join(
        f'<texture name="tex_table{i}" type="2d" builtin="{b}" rgb1="{" ".join(map(str, c1))}" '
        f'rgb2="{" ".join(map(str, c2))}" width="256" height="256" mark="none"/>'
        f'<material name="table{i}" texture="tex_table{i}" texrepeat="6 6"/>'
        for i, (_, c1, c2, b) in enumerate(TABLES)
    )
    object_bodies = "\n".join(_object_body(s, i) for i, s in enumerate(objs.CATALOG))
    return f"""<mujoco model="miniwave">
  <compiler angle="radian" meshdir="{meshdir}" autolimits="true"/>
  <option timestep="{cfg.timestep}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual><global offwidth="{max(640, cfg.image_size)}" offheight="{max(480, cfg.image_size)}"/><quality shadowsize="0" numslices="12" numstacks="6"/>
    <headlight ambient="{HEADLIGHT_AMBIENT} {HEADLIGHT_AMBIENT} {HEADLIGHT_AMBIENT}" diffuse="{HEADLIGHT_DIFFUSE} {HEADLIGHT_DIFFUSE} {HEADLIGHT_DIFFUSE}" specular="0 0 0"/></visual>
  <statistic center="0.45 0 0.2" extent="1.0"/>
  {assets}
  <default>
    <default class="object"><geom group="2" friction="1.0 0.01 0.001" condim="4" solref="0.01 1"/></default>
    <default class="furniture"><geom group="2" rgba="0.85 0.82 0.76 1"/></default>
  </default>
  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.8 0.85" rgb2="0.95 0.95 0.95" width="64" height="64"/>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.4 0.42 0.45" rgb2="0.35 0.37 0.4" width="128" height="128"/>
    <material name="floor" texture="floor" texrepeat="8 8"/>
    {table_assets}
  </asset>
  <worldbody>
    <light name="key" pos="0.4 0.4 1.6" dir="0 -0.25 -1" directional="true" diffuse="0.5 0.5 0.5" specular="0.05 0.05 0.05" castshadow="false"/>
    <light name="fill" pos="0.6 -0.6 1.2" dir="-0.2 0.5 -1" directional="true" diffuse="{FILL_DIFFUSE} {FILL_DIFFUSE} {FILL_DIFFUSE}" specular="0 0 0" castshadow="false"/>
    <geom name="floor" type="plane" size="6 6 0.1" pos="0 0 {FLOOR_Z}" material="floor" group="2"/>
    <geom name="table" type="box" size="0.62 0.5 0.025" pos="0.42 0 -0.025" material="table0" group="2"/>
    <geom name="table_leg" type="box" size="0.5 0.4 {(-FLOOR_Z - 0.05) / 2}" pos="0.42 0 {(FLOOR_Z - 0.05) / 2}" rgba="0.3 0.3 0.32 1" group="2"/>
    <camera name="policy" pos="{' '.join(map(str, POLICY_CAMERA_POS))}" xyaxes="{' '.join(f'{v:.5f}' for v in look_at_xyaxes(POLICY_CAMERA_POS, POLICY_CAMERA_LOOKAT))}" fovy="{policy_fovy():.3f}"/>
    <camera name="overview" pos="1.45 -0.95 0.85" xyaxes="0.55 0.835 0 -0.33 0.22 0.92" fovy="45"/>
    {chain}
    {_cabinet()}
    {object_bodies}
  </worldbody>
  {actuators}
</mujoco>"""
