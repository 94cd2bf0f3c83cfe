"""The grounded parser's progress tracker (`pivot_r.vlm.tracking`) judges progress with the env's own thresholds.

The tracker sees positions where the env sees contacts, but every distance and angle both of them use must be
one number, in `pivot_r.sim.progress` / `pivot_r.sim.skills`: a copy would let the parser and the env disagree
after a change to one of them, with no error anywhere.
"""
from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from pivot_r.core.primitives import Primitive
from pivot_r.sim import objects as catalogue
from pivot_r.sim import progress, skills
from pivot_r.vlm import tracking
from pivot_r.vlm.base import TaskPlan

VLM = Path(tracking.__file__).parent
SHARED = [(progress, n) for n in ("AT_GRASP_M", "AT_HANDLE_M", "AT_SPOT_M", "BEHIND_M", "CARRIED_M", "CARRY_CLEAR_M",
                                   "CARRY_LIFT_M", "CARRY_SAG_M", "IN_LINE_M", "PUSH_BEGUN_M", "PUSH_STANDOFF_M")]
SHARED += [(skills, n) for n in ("DOOR_CLOSED_DEG", "DOOR_OPEN_DEG", "LIFT_M", "NEAR_M", "PUSH_DIRECTIONS", "PUSH_M")]


def constants(tree: ast.Module) -> set[str]:
    """The upper-case names a module assigns at its top level."""
    out = set()
    for node in tree.body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
            node, ast.AnnAssign) else []
        for t in targets:
            for n in ast.walk(t):
                if isinstance(n, ast.Name) and n.id.isupper():
                    out.add(n.id)
    return out


@pytest.mark.parametrize("module, name", SHARED, ids=[n for _, n in SHARED])
def test_the_tracker_uses_the_envs_threshold(module, name):
    assert getattr(tracking, name) is getattr(module, name), f"tracking.{name} is not {module.__name__}.{name}"


def test_no_vlm_module_retypes_a_sim_threshold():
    sim = set()
    for module in (progress, skills):
        sim |= constants(ast.parse(Path(module.__file__).read_text()))
    retyped = {f"{path.name}: {name}" for path in sorted(VLM.glob("*.py"))
               for name in constants(ast.parse(path.read_text())) & sim}
    assert not retyped, f"defined again instead of imported from sim.progress / sim.skills: {sorted(retyped)}"


def test_the_opening_is_read_as_the_env_reports_it():
    from pivot_r.sim import env

    assert tracking.FINGER_GAP_M == pytest.approx(2 * env.FINGER_OPEN)


class _Env:
    """What `progress.push_start` reads of an env: one object's pose."""

    def __init__(self, name, pos):
        self.name, self.pos = name, np.asarray(pos, float)

    def object_pose(self, name):
        assert name == self.name
        return self.pos, np.eye(3)


@pytest.mark.parametrize("skill, direction", [("push_front", "front"), ("push_aside", "left"),
                                              ("knock_over", "front")])
def test_the_hand_waits_to_push_where_the_env_has_it_wait(skill, direction):
    """close to (push) is done with the hand at `progress.push_start` and not IN_LINE_M beside it."""
    name = "water bottle"
    pos = [0.48, 0.0, catalogue.get(name).height / 2]
    plan = tuple(skills.plan(skill, name, None, direction if skill == "push_aside" else None))
    tracker = tracking.ProgressTracker(TaskPlan(skill, name, None, direction, plan))
    start = progress.push_start(_Env(name, pos), name, direction, skills.get(skill).push_high)
    objects = [{"name": name, "position": pos}]
    opened = 1.0
    assert tracker.update(np.r_[start, 0, 0, 0, opened], objects) == 1
    across = np.r_[-skills.PUSH_DIRECTIONS[direction][1], skills.PUSH_DIRECTIONS[direction][0], 0.0]
    assert tracker.update(np.r_[start + 1.5 * progress.IN_LINE_M * across, 0, 0, 0, opened], objects) == 0


def test_a_new_task_push_is_done_at_the_envs_push_distance():
    name = "toy block"
    z = catalogue.get(name).height / 2
    plan = tuple(Primitive(p, name, d) for p, d in (("close to", None), ("grasp", None), ("move up", None),
                                                     ("push", "left"), ("move down", None), ("release", None)))
    tracker = tracking.ProgressTracker(TaskPlan("new task", name, None, "left", plan))
    tracker.update(np.r_[0.3, 0.3, 0.3, 0, 0, 0, 1.0], [{"name": name, "position": [0.48, 0.0, z]}])
    lifted = z + 0.15
    moved = [{"name": name, "position": [0.48, skills.PUSH_M + 0.001, lifted]}]
    short = [{"name": name, "position": [0.48, skills.PUSH_M - 0.001, lifted]}]
    away = np.r_[0.3, 0.3, 0.3, 0, 0, 0, 1.0]   # the hand elsewhere: only the push's own check can hold
    assert tracker.update(away, moved) == 4
    assert tracker.update(away, short) == 0
