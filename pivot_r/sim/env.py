"""`MiniWaveEnv`: the gymnasium environment (registered as `pivot_r/MiniWave-v0`).

Action: (dx, dy, dz, droll, dpitch, dyaw, gripper) in [-1, 1]^7. The first six move a target pose of
the `grip` site by at most `max_speed * dt` metres / `max_turn_rate * dt` radians per step (world frame); the
last is an absolute gripper command, -1 open ... +1 closed. Damped-least-squares IK turns the target
pose into joint targets for the Panda's position servos. The target is clamped to stay within a few
centimetres of the measured pose, so pushing against the table cannot wind it up.
Observation: {"rgb": policy-camera image uint8 HxWx3, "state": float32[7]} with state
S = (x, y, z, roll, pitch, yaw, gripper opening in [0, 1]) of the grip site (angles relative to the
top-down grasp orientation). Control runs at `control_hz` (dt = 1 / control_hz = physics timestep x
frame_skip); every speed and limit is in seconds and metres. `info` reports, besides the task and its success,
the current primitive of the skill's plan from simulator progress checks (`progress.py`), whoever acts.
"""
from __future__ import annotations

import copy
import numbers
from dataclasses import dataclass, field, replace

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from pivot_r.sim import gl, grasp, ik, objects as objs, progress, scene, tasks
from pivot_r.sim import skills as skill_registry
from pivot_r.sim.skills import SKILLS

WORKSPACE_LOW = np.array([0.15, -0.38, 0.005])  # x from 0.15: the retracted home pose lies inside
WORKSPACE_HIGH = np.array([0.80, 0.38, 0.55])
HOME_POS = np.array([0.22, 0.0, 0.30])  # retracted: the arm starts (mostly) out of the policy view
FINGER_OPEN = 0.04
# `changing_light`: the key light's intensity swings by +-60 % (period ~6 s), its azimuth turns 0.5 rad/s and
# it sinks by up to 0.8 rad, so the image's mean brightness changes by more than a quarter within a typical
# episode and the lit side of every object moves.
LIGHT_SWING, LIGHT_RATE, LIGHT_TURN_RATE, LIGHT_DIP = 0.6, 1.0, 0.5, 0.8


@dataclass(frozen=True)
class EnvConfig:
    """Everything is in seconds, metres and radians; per-step quantities are derived from `dt`, so an
    episode at 30 Hz moves like one at 10 Hz and gets the same time (collect, train, evaluate at one rate)."""
    image_size: int = 224           # policy camera, square
    control_hz: float = 10.0        # policy rate
    timestep: float = 0.002         # nominal physics step (s); the env uses the nearest one that divides 1/control_hz
                                    # exactly (30 Hz: 17 steps of 1.96 ms), so dt is exactly 1/control_hz
    max_speed: float = 0.2          # m/s of the target pose at |action| = 1 (2 cm a step at 10 Hz)
    max_turn_rate: float = 1.0      # rad/s at |action| = 1
    wrist_camera: bool = False      # add obs["rgb_wrist"]
    render_obs: bool = True         # False skips rendering (obs["rgb"] is black): for benchmarks only
    phrasing: str = "train"         # instruction phrasings: "train" templates or held-out "test" ones
    push_ready_m: float = progress.IN_LINE_M  # close to (push) is done with the hand this close to the push's line
    #                                           and height: the expert's tolerance (evaluate --push-ready-cm
    #                                           loosens it for a diagnostic; collect and tables keep it)
    time_limits: dict = field(default_factory=lambda: {s.name: s.time_limit_s for s in skill_registry.REGISTRY})

    def __post_init__(self):
        for name in ("control_hz", "timestep", "max_speed", "max_turn_rate", "push_ready_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, numbers.Real) and np.isfinite(v) and v > 0):
                raise ValueError(f"EnvConfig.{name} must be a finite number > 0, not {v!r}")
            object.__setattr__(self, name, float(v))  # plain floats: the config is stored as JSON with datasets
        if self.control_hz * self.timestep > 1.0:
            raise ValueError(f"control_hz={self.control_hz} is faster than the physics ({1 / self.timestep:g} Hz "
                             f"at timestep={self.timestep}); use a smaller timestep")
        if self.phrasing not in ("train", "test"):
            raise ValueError(f"phrasing must be 'train' or 'test', not {self.phrasing!r}")
        if isinstance(self.image_size, bool) or not (isinstance(self.image_size, numbers.Integral)
                                                      and 16 <= self.image_size <= 1024):
            raise ValueError(f"image_size must be an int in [16, 1024], not {self.image_size!r}")
        object.__setattr__(self, "image_size", int(self.image_size))
        missing = set(SKILLS) - set(self.time_limits)
        bad = {k: v for k, v in self.time_limits.items() if not (np.isfinite(v) and v > 0)}
        if missing or bad:
            raise ValueError(f"time_limits needs a positive number of seconds for every skill "
                             f"(missing: {sorted(missing)}, bad: {bad})")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz

    @property
    def frame_skip(self) -> int:
        return max(1, int(round(1.0 / (self.control_hz * self.timestep))))

    @property
    def physics_timestep(self) -> float:
        return self.dt / self.frame_skip

    @property
    def max_pos_step(self) -> float:
        """Metres per control step at |action| = 1."""
        return self.max_speed * self.dt

    @property
    def max_rot_step(self) -> float:
        """Radians per control step at |action| = 1."""
        return self.max_turn_rate * self.dt

    def step_limit(self, skill: str) -> int:
        """Truncation in control steps: the skill's time limit at this rate."""
        return int(round(self.time_limits[skill] * self.control_hz))


def _policy_option() -> mujoco.MjvOption:
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [0, 0, 1, 1, 0, 0]  # collision meshes + scene: ~6x cheaper than visual meshes
    return opt


def _picture_option() -> mujoco.MjvOption:
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = [1, 0, 1, 0, 0, 0]
    return opt


class MiniWaveEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, config: EnvConfig | None = None, **overrides):
        cfg = replace(config or EnvConfig(), **overrides)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        self.cfg, self.render_mode = cfg, render_mode
        self.model = mujoco.MjModel.from_xml_string(
            scene.build_mjcf(scene.SceneConfig(timestep=cfg.physics_timestep, image_size=cfg.image_size)))
        self.data = mujoco.MjData(self.model)
        self.frame_skip = cfg.frame_skip
        self.dt = self.model.opt.timestep * self.frame_skip
        m = self.model
        self._arm_q = np.array([m.jnt_qposadr[m.joint(f"robot:panda0_joint{i}").id] for i in range(1, 8)])
        self._arm_d = np.array([m.jnt_dofadr[m.joint(f"robot:panda0_joint{i}").id] for i in range(1, 8)])
        self._finger_q = np.array([m.jnt_qposadr[m.joint(f"robot:panda0_finger_joint{i}").id] for i in (1, 2)])
        self._door_q = m.jnt_qposadr[m.joint("door_hinge").id]
        self._grip = m.site("grip").id
        self._obj_body = {o.name: m.body("obj_" + o.name.replace(" ", "_")).id for o in objs.CATALOG}
        self._obj_q = {o.name: m.jnt_qposadr[m.joint("obj_" + o.name.replace(" ", "_")).id] for o in objs.CATALOG}
        self._finger_geoms = {g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.endswith("finger")}
        self._table_geom = m.geom("table").id
        self._key_light = m.light("key").id
        q_guess = np.array([0.0, -0.3, 0.0, -2.3, 0.0, 0.5, 0.0])
        self.ik = ik.DifferentialIK(m, "grip", self._arm_q, self._arm_d, q_guess, ik.IKConfig(), dt=cfg.dt)
        # a converged solve for poses set directly at reset (home, holding the object for `place`)
        self._ik_reset = ik.DifferentialIK(m, "grip", self._arm_q, self._arm_d, q_guess, ik.IKConfig(iterations=300))
        self.q_home = self._ik_reset.solve(q_guess, HOME_POS, ik.R_DOWN)
        self.ik.q_home = self._ik_reset.q_home = self.q_home
        s = cfg.image_size
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (s, s, 3), np.uint8),
            "state": spaces.Box(np.array([-2, -2, -2, -np.pi, -np.pi, -np.pi, 0], np.float32),
                                np.array([2, 2, 2, np.pi, np.pi, np.pi, 1], np.float32), dtype=np.float32),
            **({"rgb_wrist": spaces.Box(0, 255, (s, s, 3), np.uint8)} if cfg.wrist_camera else {}),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)
        self._renderer: mujoco.Renderer | None = None
        self._picture_renderer: mujoco.Renderer | None = None
        self.task: tasks.Task | None = None

    # ------------------------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        # a reset that fails leaves the env as it was, its random generator included
        saved = copy.deepcopy((self._np_random, self._np_random_seed))
        try:
            return self._reset(seed, dict(options or {}))
        except BaseException:
            self._np_random, self._np_random_seed = saved
            raise

    def _reset(self, seed: int | None, options: dict):
        super().reset(seed=seed)
        unknown = set(options) - {"level", "skill", "variation", "target", "objects", "task", "phrasing"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; use level, skill, variation, target, "
                             "objects, phrasing or task")
        if "task" in options:
            task = tasks.check_task(options["task"])  # before anything changes: a bad task leaves the env as it was
        else:
            rng = self.np_random
            skill = options.get("skill")
            skill = str(rng.choice(SKILLS)) if skill is None else skill
            level = options.get("level")
            level = int(rng.integers(1, 5)) if level is None else level
            task = tasks.sample_task(rng, level, skill, options.get("variation", "seen"),
                                     options.get("phrasing", self.cfg.phrasing), target=options.get("target"),
                                     object_names=options.get("objects"))
        plan = skill_registry.plan(task.skill, task.target, task.second, task.direction)
        self.task, self.plan = task, plan
        self._build_scene(task)
        self.steps = 0
        return self._obs(), self._info()

    def _build_scene(self, task: tasks.Task) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._arm_q] = self.q_home
        d.qpos[self._finger_q] = FINGER_OPEN
        d.qpos[self._door_q] = task.door_angle
        for p in task.placements:  # mj_resetData parked every object; the scene's go on the table
            spec = objs.get(p.name)
            adr = self._obj_q[p.name]
            d.qpos[adr:adr + 3] = (p.x, p.y, scene.TABLE_TOP + spec.height / 2 + 0.002)
            d.qpos[adr + 3:adr + 7] = (np.cos(p.yaw / 2), 0, 0, np.sin(p.yaw / 2))
        m.geom_matid[self._table_geom] = m.mat(f"table{task.table}").id
        self._set_light(0.0)
        self.q_target = self.q_home.copy()
        self.gripper_cmd = -1.0
        if skill_registry.get(task.skill).starts_held:
            self._start_holding(task)
        self.target_pos, self.target_rot = self._grip_pose()
        d.ctrl[:7] = self.q_target
        d.ctrl[7:9] = FINGER_OPEN * (1 - (self.gripper_cmd + 1) / 2)
        mujoco.mj_forward(m, d)
        self._settle(0.3)
        self.target_pos, self.target_rot = self._grip_pose()
        self._start = {n: d.xpos[self._obj_body[n]].copy() for n in task.object_names}

    def _start_holding(self, task: tasks.Task) -> None:
        """`place` starts with the object in the closed gripper, 12 cm above where it will be put."""
        spec = objs.get(task.target)
        p = task.placements[0]
        grip_z = grasp.grasp_height(spec) + 0.12
        yaw = grasp.grasp_yaw(spec, p.yaw, 0.0)
        self.q_target = self._ik_reset.solve(self.q_home, np.array([p.x, p.y, grip_z]),
                                             ik.rot_xyz(0, 0, yaw) @ ik.R_DOWN)
        d = self.data
        d.qpos[self._arm_q] = self.q_target
        adr = self._obj_q[task.target]
        d.qpos[adr:adr + 3] = (p.x, p.y, 0.12 + spec.height / 2 + 0.002)
        self.gripper_cmd = 1.0
        d.qpos[self._finger_q] = min(FINGER_OPEN, spec.grip_width / 2 + 0.002)  # touching, so it cannot drop

    def _settle(self, seconds: float) -> None:
        for _ in range(int(seconds / self.model.opt.timestep)):
            mujoco.mj_step(self.model, self.data)

    def _set_light(self, t: float) -> None:
        intensity, az, el = self.task.light
        if self.task.changing_light:  # brightness and direction drift within one episode (t in seconds)
            intensity = intensity * (1.0 + LIGHT_SWING * np.sin(LIGHT_RATE * t))
            az = az + LIGHT_TURN_RATE * t
            el = el - LIGHT_DIP * (1.0 - np.cos(LIGHT_RATE * t)) / 2  # and sinks: side faces light and darken
        self._apply_light(intensity, (np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), -np.sin(el)))

    def _apply_light(self, intensity: float, direction) -> None:
        m, k = self.model, self._key_light
        m.light_diffuse[k] = intensity
        m.light_dir[k] = direction
        mujoco.mj_camlight(m, self.data)  # the renderer reads the light's world direction from data

    def show_frame(self, qpos: np.ndarray, light: np.ndarray, table: int, camera: str = "policy") -> np.ndarray:
        """Re-render a stored frame from what a dataset keeps (qpos, key light, table): replays show the light
        the demo was recorded under. The env's episode state is overwritten; reset() before stepping again."""
        self.data.qpos[:] = qpos
        self.model.geom_matid[self._table_geom] = self.model.mat(f"table{int(table)}").id
        mujoco.mj_forward(self.model, self.data)
        self._apply_light(float(light[0]), light[1:4])
        return self.render_camera(camera)

    # -------------------------------------------------------------------------------------------- step
    def step(self, action):
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape not in ((7,), (1, 7)):
            raise ValueError(f"an action has 7 numbers (dx, dy, dz, droll, dpitch, dyaw, gripper), got shape {a.shape}")
        a = a.reshape(7)
        if not np.all(np.isfinite(a)):  # refused before anything moves: a NaN target would freeze the arm for good
            raise ValueError(f"action has non-finite values {a.tolist()}; the env state is unchanged")
        a = np.clip(a, -1.0, 1.0)
        cfg = self.cfg
        pos = self.target_pos + a[:3] * cfg.max_pos_step
        rot = ik.rot_xyz(*(a[3:6] * cfg.max_rot_step)) @ self.target_rot
        measured, _ = self._grip_pose()
        lead = pos - measured
        if np.linalg.norm(lead) > 0.04:  # anti wind-up: the target may lead the hand by 4 cm at most
            pos = measured + lead * (0.04 / np.linalg.norm(lead))
        self.target_pos = np.clip(pos, WORKSPACE_LOW, WORKSPACE_HIGH)
        self.target_rot = rot
        self.q_target = self.ik.solve(self.q_target, self.target_pos, self.target_rot)
        self.gripper_cmd = float(a[6])
        d = self.data
        d.ctrl[:7] = self.q_target
        d.ctrl[7:9] = FINGER_OPEN * (1 - (self.gripper_cmd + 1) / 2)
        for _ in range(self.frame_skip):
            mujoco.mj_step(self.model, d)
        # mj_step leaves poses from before its last integration: recompute them, so the image, the state and
        # the stored qpos all describe the same instant (and a replay from qpos renders the same image)
        mujoco.mj_kinematics(self.model, d)
        self.steps += 1
        if self.task.changing_light:
            self._set_light(self.steps * self.dt)
        else:
            mujoco.mj_camlight(self.model, d)
        info = self._info()
        terminated = bool(info["success"])
        truncated = self.steps >= cfg.step_limit(self.task.skill)
        return self._obs(), float(terminated), terminated, truncated, info

    # ------------------------------------------------------------------------------------ measurements
    def _grip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.site_xpos[self._grip].copy(), self.data.site_xmat[self._grip].reshape(3, 3).copy()

    def state(self) -> np.ndarray:
        pos, rot = self._grip_pose()
        opening = self.data.qpos[self._finger_q].sum() / (2 * FINGER_OPEN)
        return np.concatenate([pos, ik.site_pose_rpy(rot), [opening]]).astype(np.float32)

    def light(self) -> np.ndarray:
        """The key light now: (diffuse intensity, direction x, y, z), stored with demos so replays show it."""
        k = self._key_light
        return np.concatenate([[self.model.light_diffuse[k][0]], self.model.light_dir[k]]).astype(np.float32)

    def door_angle(self) -> float:
        return float(self.data.qpos[self._door_q])

    def object_body_id(self, name: str) -> int:
        return self._obj_body[name]

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        b = self._obj_body[name]
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def handle_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.model.site("handle").id].copy()

    def _fingers_on(self, bodies: set[int]) -> set[int]:
        """The finger bodies in contact with any of `bodies`."""
        m, found = self.model, set()
        for c in self.data.contact[: self.data.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            if b1 in bodies and c.geom2 in self._finger_geoms:
                found.add(b2)
            elif b2 in bodies and c.geom1 in self._finger_geoms:
                found.add(b1)
        return found

    def fingers_touching(self, name: str) -> int:
        """How many of the two fingers touch object `name` (2: it is pinched between them)."""
        return len(self._fingers_on({self._obj_body[name]}))

    def touching_gripper(self, name: str) -> bool:
        return self.fingers_touching(name) > 0

    def touching_handle(self) -> bool:
        return bool(self._fingers_on({self.model.body("door").id}))

    def grip_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip].copy()

    def object_start(self, name: str) -> np.ndarray:
        """Where object `name` stood when the episode began (after settling)."""
        return self._start[name].copy()

    def tallest_top(self, exclude: tuple[str, ...] = ()) -> float:
        """Height of the highest object top in the scene (0 when there is none), `exclude` left out."""
        tops = [self.object_pose(n)[0][2] + objs.get(n).height / 2 for n in self.task.object_names if n not in exclude]
        return max(tops, default=0.0)

    def _object_state(self, name: str | None) -> skill_registry.ObjectState | None:
        if name is None or name == "door":
            return None
        pos, rot = self.object_pose(name)
        spec = objs.get(name)
        return skill_registry.ObjectState(pos, rot[:, 2].copy(), self._start[name], spec.height / 2,
                                 self.touching_gripper(name), spec.rolls)

    def measure(self) -> skill_registry.Measurement:
        t = self.task
        return skill_registry.Measurement(self._object_state(t.target), self._object_state(t.second),
                                 float(np.degrees(self.door_angle())), t.direction)

    def scene_objects(self) -> list[dict]:
        """The scene's objects, in catalogue order: the task places its target first (so that later objects keep
        out of its path), and a list in that order would tell a parser which object the instruction means."""
        out = []
        for name in sorted(self.task.object_names, key=objs.CATALOG_INDEX.__getitem__):
            spec = objs.get(name)
            out.append({"name": name, "category": spec.category, "color": spec.color, "shape": spec.shape,
                        "size": spec.size, "position": self.object_pose(name)[0].round(4).tolist(),
                        "functions": list(spec.functions)})
        return out

    def _info(self) -> dict:
        t = self.task
        m = self.measure()
        index = progress.current_index(self, self.plan, m)
        return {
            "instruction": t.instruction, "skill": t.skill, "level": t.level, "target": t.target,
            "second": t.second, "direction": t.direction, "variation": t.variation, "phrasing": t.phrasing,
            "success": skill_registry.success(t.skill, m), "objects": self.scene_objects(),
            # privileged (the simulator's own view of progress): for labels, the oracle parser, evaluation
            "plan": list(self.plan), "primitive_index": index, "primitive": self.plan[index],
            "door_angle": float(np.degrees(self.door_angle())), "table": t.table, "light": self.light().tolist(),
            "steps": self.steps, "time_s": self.steps * self.dt,
        }

    # --------------------------------------------------------------------------------------- rendering
    def _obs(self) -> dict:
        obs = {"rgb": self.render_camera("policy"), "state": self.state()}
        if self.cfg.wrist_camera:
            obs["rgb_wrist"] = self.render_camera("wrist")
        return obs

    @staticmethod
    def policy_scene_option() -> mujoco.MjvOption:
        return _policy_option()

    def render_camera(self, camera: str = "policy") -> np.ndarray:
        """Training cameras draw the low-poly collision meshes (cheap); see `picture` for nicer images."""
        s = self.cfg.image_size
        if not self.cfg.render_obs:
            return np.zeros((s, s, 3), np.uint8)
        if self._renderer is None:
            self._renderer = gl.renderer(self.model, s, s)
            self._policy_opt = _policy_option()
        self._renderer.update_scene(self.data, camera=camera, scene_option=self._policy_opt)
        return self._renderer.render().copy()

    def picture(self, camera: str = "overview", width: int = 480, height: int = 360) -> np.ndarray:
        """A picture with the Panda's visual meshes, for notebooks and README figures."""
        if self._picture_renderer is None or (self._picture_renderer.width, self._picture_renderer.height) != (width, height):
            if self._picture_renderer is not None:
                self._picture_renderer.close()
            self._picture_renderer = gl.renderer(self.model, height, width)
        self._picture_renderer.update_scene(self.data, camera=camera, scene_option=_picture_option())
        return self._picture_renderer.render().copy()

    def render(self):
        if self.render_mode == "rgb_array":
            return self.picture()
        return None

    def close(self):
        for r in (self._renderer, self._picture_renderer):
            if r is not None:
                r.close()
        self._renderer = self._picture_renderer = None
