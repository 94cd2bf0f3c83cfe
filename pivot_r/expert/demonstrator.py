"""The scripted expert: executes a skill's primitive plan with smooth, bounded end-effector motions.

Each primitive is a Python generator that yields actions until the primitive is complete, so a plan
reads top to bottom like the task it performs ("go above the can, descend, close the fingers, lift").
The expert uses privileged simulator state (object poses, door angle), which is fine for a
demonstrator; it labels every step with the index of the primitive that produced the action, and the
moment a generator returns is a primitive-action-completion (PAC) frame.

Motions: the env's target pose closes the distance to the goal at a rate `approach_rate` (the fraction left
after one second), capped at the env's top speed, so motions start at full speed and decelerate smoothly.
Every gain, speed, tolerance and time-out is in seconds and metres, turned into per-step values with the
env's `dt`, so a demo at 30 Hz takes the same time as at 10 Hz. A primitive ends when its completion check
(`pivot_r.sim.progress`, the same check the env reports progress with) holds, or when its motion is done.

Optional noise is added to the executed action while the recorded label stays the clean expert action
(DART-style), which shows the policy how to recover from deviations. Two kinds:
    white   independent Gaussian noise on the six motion axes at every step.
    drift   a slowly varying bias on the table-plane axes (x, y; an Ornstein-Uhlenbeck process with correlation
            time `drift_time`), only while the hand travels to something ("close to"). A trained policy's typical
            error is of this kind: a few degrees off the expert's heading, held for a whole crossing, which leaves
            the hand centimetres from the object. The labels then show how to steer back, and since the bias
            moves the hand (which the policy sees) rather than jittering the hidden commanded pose step by step,
            they stay a smooth function of what the policy observes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pivot_r.core import primitives as prims
from pivot_r.core.demo import Demo
from pivot_r.sim import grasp, ik, objects as objs, progress, scene, skills
from pivot_r.sim.env import MiniWaveEnv

OPEN, CLOSED = -1.0, 1.0
NOISE_KINDS = ("white", "drift")


@dataclass(frozen=True)
class ExpertConfig:
    remaining_after_1s: float = 1e-4  # fraction of a distance left after 1 s (0.4 per step at 10 Hz)
    min_speed: float = 0.04      # m/s: the last approach does not crawl
    pos_tol: float = 0.006       # metres between goal and measured grip site
    rot_tol: float = 0.06        # radians
    noise: float = 0.0           # std of the noise on executed actions, in action units (0 = clean demos)
    noise_kind: str = "white"    # one of NOISE_KINDS (module docstring)
    drift_time: float = 1.0      # seconds: correlation time of "drift" noise
    seed: int = 0                # noise generator seed
    lift: float = 0.14           # pick: lift the object this far (success needs 10 cm)
    clearance: float = 0.035     # metres above the tallest object when moving across the table
    push_distance: float = 0.14  # push front / aside (success needs 10 cm)
    max_motion_s: float = 6.0    # a single motion that takes longer than this gives up
    slow_speed: float = 0.15     # m/s for lowering, pushing and swinging the door
    # seconds to hold still once each primitive is done, before the next one starts. 0 (the default) moves on at
    # once, so robot-state-change frames (the hand at rest) are rare; > 0 gives every primitive one (the `rsc`
    # ablation's control: the rsc_pause variant of pivot_r/ablate.py)
    pause_s: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.noise) and self.noise >= 0):
            raise ValueError(f"ExpertConfig.noise must be finite and >= 0, not {self.noise!r}")
        if self.noise_kind not in NOISE_KINDS:
            raise ValueError(f"ExpertConfig.noise_kind {self.noise_kind!r} is not one of: {', '.join(NOISE_KINDS)}")
        if not (np.isfinite(self.drift_time) and self.drift_time > 0):
            raise ValueError(f"ExpertConfig.drift_time must be > 0 seconds, not {self.drift_time!r}")
        if not (np.isfinite(self.pause_s) and self.pause_s >= 0):
            raise ValueError(f"ExpertConfig.pause_s must be >= 0 seconds, not {self.pause_s!r}")


class Expert:
    def __init__(self, env: MiniWaveEnv, cfg: ExpertConfig = ExpertConfig()):
        self.env, self.cfg = env.unwrapped, cfg
        self.rng = np.random.default_rng(cfg.seed)

    # ------------------------------------------------------------------------------------- interface
    def reset(self) -> None:
        self.plan = list(self.env.plan)
        self.index = 0
        self._gen = self._controller(self.plan[0])
        self.done = False
        self._paused, self._pause_left = False, 0  # pause_s: whether this primitive has paused, and steps left
        # drift starts from its stationary distribution; white noise draws nothing here, so its stream (and the
        # data collected with it) is what it was before drift existed
        drifting = self.cfg.noise_kind == "drift" and self.cfg.noise > 0
        self._drift = self.rng.normal(0.0, self.cfg.noise, 2) if drifting else np.zeros(2)

    def act(self) -> tuple[np.ndarray, int]:
        """(clean action, primitive index) for the current step. After the plan, the expert holds still."""
        while not self.done:
            if self._pause_left > 0:  # the pause belongs to the primitive just done: its completion frame follows it
                self._pause_left -= 1
                return self._hold(self.env.gripper_cmd), self.index
            try:
                if progress.completed(self.env, self.plan, self.index):
                    raise StopIteration
                return next(self._gen), self.index
            except StopIteration:
                if self.cfg.pause_s > 0 and not self._paused:
                    self._paused, self._pause_left = True, self._steps(self.cfg.pause_s)
                    continue
                self._paused = False
                self.index += 1
                if self.index >= len(self.plan):
                    self.done = True
                else:
                    self._gen = self._controller(self.plan[self.index])
        return self._hold(self.env.gripper_cmd), len(self.plan) - 1

    def noisy(self, action: np.ndarray, index: int) -> np.ndarray:
        """The action to execute for the clean `action` of primitive `index` (itself when noise is off)."""
        if self.cfg.noise <= 0:
            return action
        a = action.copy()
        if self.cfg.noise_kind == "white":
            a[:6] += self.rng.normal(0.0, self.cfg.noise, 6)
        else:
            keep = np.exp(-self.env.dt / self.cfg.drift_time)  # the same drift in seconds at any control rate
            self._drift = keep * self._drift + np.sqrt(1.0 - keep ** 2) * self.rng.normal(0.0, self.cfg.noise, 2)
            if self.plan[index].name == "close to":
                a[:2] += self._drift
        return np.clip(a, -1.0, 1.0)

    # ------------------------------------------------------------------------------ motion helpers
    def _steps(self, seconds: float) -> int:
        return max(1, int(round(seconds / self.env.dt)))

    @property
    def _gain(self) -> float:
        """Fraction of the remaining distance to move this step."""
        return 1.0 - self.cfg.remaining_after_1s ** self.env.dt

    def _action_towards(self, pos: np.ndarray, rot: np.ndarray, gripper: float, max_speed: float | None = None):
        env, cfg = self.env, self.cfg
        err = pos - env.target_pos
        dist = np.linalg.norm(err)
        cap = env.cfg.max_pos_step if max_speed is None else min(max_speed * env.dt, env.cfg.max_pos_step)
        step = min(dist, max(self._gain * dist, cfg.min_speed * env.dt), cap)
        move = err / dist * step if dist > 1e-9 else np.zeros(3)
        turn = self._gain * ik.rotation_error(env.target_rot, rot)
        a = np.zeros(7)
        a[:3] = move / env.cfg.max_pos_step
        a[3:6] = np.clip(turn / env.cfg.max_rot_step, -1, 1)
        a[6] = gripper
        return np.clip(a, -1, 1)

    def _hold(self, gripper: float) -> np.ndarray:
        return self._action_towards(self.env.target_pos, self.env.target_rot, gripper)

    def _reached(self, pos: np.ndarray, rot: np.ndarray, tol: float | None = None) -> bool:
        grip, grip_rot = self.env._grip_pose()
        return (np.linalg.norm(grip - pos) < (tol or self.cfg.pos_tol)
                and np.linalg.norm(ik.rotation_error(grip_rot, rot)) < self.cfg.rot_tol)

    def _move_to(self, pos, yaw: float, gripper: float, tol: float | None = None):
        pos, rot = np.asarray(pos, float), ik.rot_xyz(0, 0, yaw) @ ik.R_DOWN
        trail, window = [], self._steps(0.4)
        for _ in range(self._steps(self.cfg.max_motion_s)):
            grip = self.env._grip_pose()[0]
            trail.append(grip)
            # stalled close to the goal (a contact holds the hand): good enough, move on
            stalled = (len(trail) > window and np.linalg.norm(trail[-window - 1] - grip) < 0.001
                       and np.linalg.norm(grip - pos) < 0.02)
            if self._reached(pos, rot, tol) or stalled:
                return
            yield self._action_towards(pos, rot, gripper)

    def _approach(self, goal, yaw: float, gripper: float, travel_z: float):
        """Rise to `travel_z`, cross the table above everything, then descend onto `goal`."""
        grip = self.env._grip_pose()[0]
        goal = np.asarray(goal, float)
        if np.linalg.norm((grip - goal)[:2]) > 0.03:
            z = max(travel_z, goal[2])
            if grip[2] < z - 0.01:
                yield from self._move_to([grip[0], grip[1], z], self._yaw(), gripper, tol=0.015)
            yield from self._move_to([goal[0], goal[1], z], yaw, gripper, tol=0.01)
        yield from self._move_to(goal, yaw, gripper)

    def _yaw(self) -> float:
        return float(ik.site_pose_rpy(self.env.target_rot)[2])

    def _gripper_settles(self, command: float, min_s: float = 0.3, max_s: float = 1.2):
        """Hold still with the gripper commanded until the fingers stop moving (< 5 mm/s)."""
        env = self.env
        last = None
        for k in range(self._steps(max_s)):
            fingers = env.data.qpos[env._finger_q].sum()
            if k >= self._steps(min_s) and last is not None and abs(fingers - last) < 5e-3 * env.dt:
                return
            last = fingers
            yield self._hold(command)

    # --------------------------------------------------------------------------------- scene facts
    def _obj(self, name: str):
        pos, rot = self.env.object_pose(name)
        return objs.get(name), pos, float(np.arctan2(rot[1, 0], rot[0, 0]))

    @staticmethod
    def _push_dir(prim: prims.Primitive) -> np.ndarray:
        return skills.PUSH_DIRECTIONS[prim.direction]

    def _handle_at(self, angle: float) -> np.ndarray:
        hx, hy = scene.HANDLE_OFFSET
        c, s = np.cos(angle), np.sin(angle)
        z = self.env.handle_pos()[2]
        return np.array([scene.CAB_FRONT_X + c * hx - s * hy, scene.CAB_HINGE_Y + s * hx + c * hy, z])

    def _door_yaw(self, angle: float) -> float:
        """Fingers close along the door's normal: the inner finger sits between post and panel."""
        return grasp.nearest_yaw(angle + np.pi / 2, self._yaw())

    # --------------------------------------------------------------------------------- primitives
    def _controller(self, prim: prims.Primitive):
        task = self.env.task
        if prim.name == "close to":
            if prim.target == "door handle":
                return self._close_to_handle()
            if skills.get(task.skill).push_direction is not None:
                return self._close_to_push(prim)
            if task.skill == "move_near" and prim.target == task.second:
                return self._carry_near(task.target, task.second)
            return self._close_to_grasp(prim.target)
        if prim.name == "grasp":
            return self._gripper_settles(CLOSED, min_s=0.4)
        if prim.name == "move up":
            return self._move_up(prim.target)
        if prim.name == "move down":
            return self._move_down(prim.target)
        if prim.name == "release":
            return self._release()
        if prim.name == "push":
            return self._push(prim)
        if prim.name in ("open", "close"):
            return self._swing_door(open_it=prim.name == "open")
        raise NotImplementedError(f"the expert has no controller for primitive {prim.name!r}")

    def _close_to_grasp(self, name: str):
        spec, pos, obj_yaw = self._obj(name)
        yaw = grasp.grasp_yaw(spec, obj_yaw, self._yaw())
        goal = [pos[0], pos[1], pos[2] - spec.height / 2 + grasp.grasp_height(spec)]
        travel = max(self.env.tallest_top(), pos[2] + spec.height / 2) + self.cfg.clearance
        yield from self._approach(goal, yaw, OPEN, travel)

    def _move_up(self, name: str):
        spec, pos, _ = self._obj(name)
        grip = self.env._grip_pose()[0]
        if self.env.task.skill == "move_near":  # carry high enough that the object clears every other one
            bottom_below_pads = grip[2] - (pos[2] - spec.height / 2)
            z = max(grip[2] + 0.08, self.env.tallest_top(exclude=(name,)) + self.cfg.clearance + bottom_below_pads)
        else:
            z = grip[2] + self.cfg.lift
        yield from self._move_to([grip[0], grip[1], z], self._yaw(), CLOSED, tol=0.01)

    def _carry_near(self, name: str, other: str):
        """Carry the held object A to a free spot beside B, ~8 cm centre to centre (success needs < 10)."""
        spec_a, pos_a, _ = self._obj(name)
        _, pos_b, _ = self._obj(other)
        start = self.env._start[name]
        gap = progress.beside_m(name, other)
        u0 = np.arctan2(start[1] - pos_b[1], start[0] - pos_b[0])
        others = [n for n in self.env.task.object_names if n not in (name, other)]
        spot = None
        for du in np.radians([0, 30, -30, 60, -60, 90, -90, 120, -120, 180]):
            cand = pos_b[:2] + gap * np.array([np.cos(u0 + du), np.sin(u0 + du)])
            ok = all(np.linalg.norm(cand - self.env.object_pose(n)[0][:2])
                     > spec_a.footprint_radius + objs.get(n).footprint_radius + 0.03 for n in others)
            if ok and 0.34 < cand[0] < 0.60 and abs(cand[1]) < 0.28:  # hand clear of the cabinet
                spot = cand
                break
        if spot is None:
            spot = pos_b[:2] + gap * np.array([np.cos(u0), np.sin(u0)])
        grip = self.env._grip_pose()[0]
        offset = pos_a[:2] - grip[:2]  # where the object sits in the hand
        goal = [spot[0] - offset[0], spot[1] - offset[1], grip[2]]
        # turn the hand so its 20 cm long side is across the line to B: lowering A must not hit B's top
        u = pos_b[:2] - spot
        yaw = grasp.nearest_yaw(float(np.arctan2(u[1], u[0])), self._yaw())
        if spec_a.shape == "box" or spec_a.handle:  # a held box keeps its grasp yaw (turning would swing it)
            yaw = self._yaw()
        yield from self._move_to(goal, yaw, CLOSED, tol=0.008)

    def _move_down(self, name: str):
        spec, pos, _ = self._obj(name)
        grip = self.env._grip_pose()[0]
        bottom = pos[2] - spec.height / 2
        goal = np.array([grip[0], grip[1], grip[2] - (bottom - scene.TABLE_TOP) + 0.004])
        rot = ik.rot_xyz(0, 0, self._yaw()) @ ik.R_DOWN
        heights, window = [], self._steps(0.3)
        for _ in range(self._steps(self.cfg.max_motion_s)):
            now = self.env.object_pose(name)[0]
            heights.append(now[2])
            resting = now[2] - spec.height / 2 < scene.TABLE_TOP + 0.006
            blocked = len(heights) > window and heights[-window - 1] - heights[-1] < 0.002  # standing on something
            if self._reached(goal, rot, tol=0.008) or resting or blocked:
                return
            yield self._action_towards(goal, rot, CLOSED, max_speed=self.cfg.slow_speed)

    def _release(self):
        yield from self._gripper_settles(OPEN)
        grip = self.env._grip_pose()[0]
        yield from self._move_to(grip + [0, 0, 0.05], self._yaw(), OPEN, tol=0.015)

    def _close_to_push(self, prim: prims.Primitive):
        push = next(p for p in self.plan if p.name == "push")  # start behind, w.r.t. the push
        goal = progress.push_start(self.env, prim.target, push.direction, skills.get(self.env.task.skill).push_high)
        yaw = skills.push_yaw(push.direction)
        travel = max(self.env.tallest_top(), goal[2]) + self.cfg.clearance
        yield from self._approach(goal, yaw, CLOSED, travel)

    def _push(self, prim: prims.Primitive):
        spec, pos0, _ = self._obj(prim.target)
        d = self._push_dir(prim)
        lateral = np.array([-d[1], d[0]])
        grip0 = self.env._grip_pose()[0]
        knock = skills.get(self.env.task.skill).push_high
        goal_dist = 0.15 if knock else self.cfg.push_distance
        rot = ik.rot_xyz(0, 0, self._yaw()) @ ik.R_DOWN
        for _ in range(self._steps(self.cfg.max_motion_s)):
            _, pos, _ = self._obj(prim.target)
            moved = float((pos - pos0)[:2] @ d)
            if (not knock and moved >= goal_dist) or (knock and self.env.measure().target.tilt > 65):
                return
            grip = self.env._grip_pose()[0]
            ahead = float((grip - grip0)[:2] @ d)
            if ahead > goal_dist + 0.1:
                return
            # stay on the object's centre line so it is pushed straight rather than spun away
            target_xy = grip0[:2] + d * (ahead + 0.03) + lateral * float((pos[:2] - grip0[:2]) @ lateral)
            # a knock rises as it goes, following the top of the tipping object instead of sliding under it
            goal = np.array([target_xy[0], target_xy[1], grip0[2] + (0.3 * max(ahead, 0.0) if knock else 0.0)])
            yield self._action_towards(goal, rot, CLOSED, max_speed=self.cfg.slow_speed)

    def _close_to_handle(self):
        angle = self.env.door_angle()
        goal = self._handle_at(angle)
        yaw = self._door_yaw(angle)
        travel = max(self.env.tallest_top(), scene.HANDLE_TOP) + self.cfg.clearance + 0.01
        yield from self._approach(goal, yaw, OPEN, travel)

    def _swing_door(self, open_it: bool):
        """Follow the handle's arc around the hinge, turning the wrist with the door."""
        goal_angle = np.radians(92 if open_it else -3)
        sign = 1.0 if open_it else -1.0
        radius = np.hypot(*scene.HANDLE_OFFSET)
        commanded = self.env.door_angle()
        for _ in range(self._steps(2 * self.cfg.max_motion_s)):
            angle = self.env.door_angle()
            if (open_it and angle > np.radians(88)) or (not open_it and angle < np.radians(4)):
                return
            # advance a commanded angle along the arc at the slow speed, never far ahead of the real door
            commanded += sign * self.cfg.slow_speed * self.env.dt / radius
            commanded = float(np.clip(commanded, angle - 0.25, angle + 0.25))
            if sign * (commanded - goal_angle) > 0:
                commanded = float(goal_angle)
            goal = self._handle_at(commanded)
            rot = ik.rot_xyz(0, 0, self._door_yaw(commanded)) @ ik.R_DOWN
            yield self._action_towards(goal, rot, CLOSED)


def record_demo(env: MiniWaveEnv, seed: int, options: dict, cfg: ExpertConfig = ExpertConfig()) -> Demo:
    """Reset `env` with (seed, options), run the expert to success or truncation, return the episode."""
    obs, info = env.reset(seed=seed, options=options)
    expert = Expert(env, cfg)
    expert.reset()
    rgb, state, actions, labels = [obs["rgb"]], [obs["state"]], [], []
    qpos = [env.unwrapped.data.qpos.copy()]
    light = [env.unwrapped.light()]
    terminated = truncated = False
    while not (terminated or truncated):
        action, index = expert.act()
        obs, _, terminated, truncated, info = env.step(expert.noisy(action, index))
        actions.append(action.astype(np.float32))
        labels.append(index)
        rgb.append(obs["rgb"])
        state.append(obs["state"])
        qpos.append(env.unwrapped.data.qpos.copy())
        light.append(env.unwrapped.light())
    return Demo(np.stack(rgb), np.stack(state), np.stack(actions), np.array(labels, np.int16), expert.plan,
                np.stack(qpos), np.stack(light), bool(info["success"]), info)
