"""Task sampling (which objects, where, which instruction) and the per-skill success checks.

A `Task` is everything `reset` needs to lay out a scene deterministically; it is drawn from a seeded
generator, so the same seed gives the same task bit for bit. Layout is rejection sampling with
per-skill constraints that keep each skill physically feasible (room behind an object to push it,
room ahead of a tall object to fall, the door's swing kept clear), and the instruction generator is
asked to refer to the target uniquely; scenes where it cannot are redrawn.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pivot_r.sim import instructions as instr
from pivot_r.sim import objects as objs
from pivot_r.sim import scene
from pivot_r.sim import skills
from pivot_r.sim.skills import DOOR_SKILLS, X_RANGE, Y_RANGE, check_level, check_skill, eligible_targets

GRIPPER_CLEARANCE = 0.075  # free gap between objects so open fingers fit between them
DOOR_SWING_RADIUS = scene.DOOR_WIDTH + 0.08


@dataclass(frozen=True)
class Variation:
    name: str
    tables: tuple[int, ...]              # indices into scene.TABLES
    changing_light: bool                 # light intensity/direction drift during the episode
    distractors: tuple[int, int]         # inclusive range of non-target objects at levels 2-4


VARIATIONS: dict[str, Variation] = {
    "seen": Variation("seen", tuple(range(scene.N_TRAIN_TABLES)), False, (2, 3)),
    "unseen_table": Variation("unseen_table", tuple(range(scene.N_TRAIN_TABLES, len(scene.TABLES))), False, (2, 3)),
    "changing_light": Variation("changing_light", tuple(range(scene.N_TRAIN_TABLES)), True, (2, 3)),
    "more_distractors": Variation("more_distractors", tuple(range(scene.N_TRAIN_TABLES)), False, (4, 5)),
}


def get_variation(name: str) -> Variation:
    if name not in VARIATIONS:
        raise ValueError(f"unknown variation {name!r}; choose one of: {', '.join(VARIATIONS)}")
    return VARIATIONS[name]


@dataclass(frozen=True)
class Placement:
    name: str
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Task:
    level: int
    skill: str
    target: str                  # object name, or "door"
    second: str | None           # object B of move_near
    direction: str | None        # "left" | "right" for push_aside
    placements: tuple[Placement, ...]
    instruction: str
    table: int
    light: tuple[float, float, float]   # key-light intensity, azimuth, elevation (rad)
    changing_light: bool
    door_angle: float            # initial hinge angle (rad)
    variation: str = "seen"
    phrasing: str = "train"      # which instruction templates: "train" or held-out "test"

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.placements)


def _keep_outs(skill: str, target: Placement | None, spec: objs.ObjectSpec | None, direction: str | None):
    """Discs (cx, cy, r) that other objects must not overlap: paths the expert's hand or the object takes."""
    discs = []
    if skill in DOOR_SKILLS:
        hinge = np.array([scene.CAB_FRONT_X, scene.CAB_HINGE_Y])
        discs.append((*hinge, DOOR_SWING_RADIUS))
        discs.append((0.62, 0.0, 0.1))  # the hand's approach to the handle
    elif target is not None and spec is not None:
        sk = skills.get(skill)
        if sk.push_direction is not None:  # the swept corridor: behind (hand start) to past the end position
            d = skills.PUSH_DIRECTIONS[sk.push_direction(direction)]
            reach = sk.corridor if sk.corridor is not None else spec.height + 0.05
            for s in np.linspace(-0.12, reach, 7):  # wide enough for the hand, not just the object
                discs.append((target.x + d[0] * s, target.y + d[1] * s, spec.footprint_radius + 0.04))
            # where the hand comes down behind the object: its 20 cm long side must not land on a neighbour
            back = spec.footprint_radius + 0.045
            discs.append((target.x - d[0] * back, target.y - d[1] * back, 0.10))
    return discs


def _free(x, y, r, placed: list[tuple[float, float, float]], discs) -> bool:
    for px, py, pr in placed:
        if np.hypot(x - px, y - py) < r + pr + GRIPPER_CLEARANCE:
            return False
    return all(np.hypot(x - cx, y - cy) >= r + cr for cx, cy, cr in discs)


def _yaw(rng, spec: objs.ObjectSpec) -> float:
    return float(rng.uniform(-np.pi, np.pi)) if (spec.shape == "box" or spec.handle) else 0.0


def _layout(rng, skill, names, target, second, direction) -> list[Placement] | None:
    placed: list[tuple[float, float, float]] = []
    out: list[Placement] = []
    door = skill in DOOR_SKILLS
    discs = _keep_outs(skill, None, None, None) if door else []
    for name in names:
        spec = objs.get(name)
        r = spec.footprint_radius
        if name == target and not door:
            (x0, x1), (y0, y1) = skills.get(skill).target_region(spec, direction)
        else:
            (x0, x1), (y0, y1) = X_RANGE, Y_RANGE
        for _ in range(60):
            x, y = float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))
            # B must leave A room to be set down beside it
            if name == second and np.hypot(x - out[0].x, y - out[0].y) < 0.16:
                continue
            if _free(x, y, r, placed, discs):
                break
        else:
            return None
        p = Placement(name, x, y, _yaw(rng, spec))
        out.append(p)
        placed.append((x, y, r))
        if name == target and not door:  # the target is placed first, so later objects respect its corridor
            discs = _keep_outs(skill, p, spec, direction)
    return out


def sample_task(rng: np.random.Generator, level: int, skill: str, variation: str = "seen", phrasing: str = "train",
                target: str | None = None, object_names: list[str] | None = None, max_tries: int = 200) -> Task:
    """Draw a feasible task. `target` / `object_names` pin the target and the scene's objects."""
    level, skill, var = check_level(level), check_skill(skill), get_variation(variation)
    sk = skills.get(skill)
    if phrasing not in ("train", "test"):
        raise ValueError(f"phrasing must be 'train' or 'test', not {phrasing!r}")
    door = skill in DOOR_SKILLS
    if door and target not in (None, "door"):
        raise ValueError(f"{skill!r} acts on the cabinet door: give no target (not {target!r})")
    if target is not None and not door:
        objs.get(target)
        if target not in eligible_targets(skill):
            raise ValueError(f"{target!r} cannot be used for {skill!r}; eligible: {', '.join(eligible_targets(skill))}")
    if object_names is not None:
        for n in object_names:
            objs.get(n)
        if len(set(object_names)) != len(object_names):
            raise ValueError(f"each object can be in a scene once: {list(object_names)}")
        if target is not None and not door and target not in object_names:
            raise ValueError(f"target {target!r} is not in the scene: its objects are {', '.join(object_names)}")
        if not door and not set(object_names) & set(eligible_targets(skill)):
            raise ValueError(f"none of {list(object_names)} can be used for {skill!r}; eligible: "
                             f"{', '.join(eligible_targets(skill))}")
        if sk.needs_second and len(object_names) < 2:
            raise ValueError(f"{skill} needs at least two objects in the scene (A and B)")
    for _ in range(max_tries):
        tgt, second, direction = ("door" if door else target), None, None
        if object_names is not None:
            names = list(object_names)
            if not door and tgt is None:
                tgt = str(rng.choice([n for n in names if n in eligible_targets(skill)]))
            if not door:  # the target is laid out first (see _layout)
                names = [tgt] + [n for n in names if n != tgt]
        else:
            if not door and tgt is None:
                tgt = str(rng.choice(eligible_targets(skill)))
            others = [o.name for o in objs.CATALOG if o.name != tgt]
            n_more = 0 if level == 1 else int(rng.integers(var.distractors[0], var.distractors[1] + 1))
            if sk.needs_second:
                n_more = max(n_more, 1)
            if door and level == 1:
                n_more = 0
            names = ([] if door else [tgt]) + [str(n) for n in rng.choice(others, size=n_more, replace=False)]
        if sk.needs_second:
            second = names[1] if object_names is None else str(rng.choice([n for n in names if n != tgt]))
            if objs.get(tgt).footprint_radius + objs.get(second).footprint_radius > 0.075:
                if object_names is not None:
                    raise ValueError(f"{tgt!r} and {second!r} are too wide to stand within 10 cm of each other")
                continue
            names = [tgt, second] + [n for n in names if n not in (tgt, second)]
        if sk.needs_direction:
            direction = str(rng.choice(["left", "right"]))
        placements = _layout(rng, skill, names, tgt, second, direction)
        if placements is None:
            continue
        scene_objects = [instr.SceneObject(objs.get(p.name), np.array([p.x, p.y, objs.get(p.name).height / 2]))
                         for p in placements]
        try:
            text = instr.make_instruction(level, skill, scene_objects, rng, phrasing,
                                          target=None if door else tgt, second=second, direction=direction)
        except instr.InstructionError:
            if object_names is not None and level <= 2:
                raise
            continue
        light = (float(rng.uniform(0.3, 0.45)), float(rng.uniform(-np.pi, np.pi)), float(rng.uniform(1.0, 1.35)))
        door_angle = float(rng.uniform(1.45, 1.62)) if sk.door_starts_open else float(rng.uniform(0.0, 0.05))
        return Task(level, skill, tgt, second, direction, tuple(placements), text, int(rng.choice(var.tables)),
                    light, var.changing_light, door_angle, var.name, phrasing)
    raise RuntimeError(f"could not sample a feasible {skill!r} task at level {level} in {max_tries} tries")


def check_task(task) -> Task:
    """A `Task` built by hand (replays, tests) checked as `sample_task` would have made it: ValueError if not."""
    if not isinstance(task, Task):
        raise ValueError(f"a task must be a pivot_r.sim.tasks.Task, not {type(task).__name__}")
    check_level(task.level)
    skill = skills.get(task.skill)
    names = list(task.object_names)
    for n in names:
        objs.get(n)
    if len(set(names)) != len(names):
        raise ValueError(f"each object can be in a scene once: {names}")
    if skill.door:
        if task.target != "door":
            raise ValueError(f"{task.skill!r} acts on the door: its target is 'door', not {task.target!r}")
    elif task.target not in names or task.target not in eligible_targets(task.skill):
        raise ValueError(f"target {task.target!r} must be in the scene ({', '.join(names)}) and usable for "
                         f"{task.skill!r}")
    if skill.needs_second and (task.second not in names or task.second == task.target):
        raise ValueError(f"{task.skill!r} needs a second object in the scene, not {task.second!r}")
    if not 0 <= task.table < len(scene.TABLES):
        raise ValueError(f"table must be an index in [0, {len(scene.TABLES)}), not {task.table!r}")
    if len(task.light) != 3 or not np.all(np.isfinite(task.light)) or task.light[0] < 0:
        raise ValueError(f"light must be (intensity >= 0, azimuth, elevation), finite, not {task.light!r}")
    if not all(np.isfinite([p.x, p.y, p.yaw]).all() for p in task.placements) or not np.isfinite(task.door_angle):
        raise ValueError("placements and the door angle must be finite")
    skills.plan(task.skill, task.target, task.second, task.direction)  # direction and second, as the plan needs
    return task
