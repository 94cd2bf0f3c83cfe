"""Primitive progress from simulator measurements, on expert rollouts and on rollouts the expert never made."""
from __future__ import annotations

import numpy as np

from pivot_r.expert.demonstrator import Expert
from pivot_r.experiments import progress_agreement
from pivot_r.sim import progress
from pivot_r.sim.skills import SKILLS


def test_progress_agrees_with_the_expert(fast_env):
    """On successful expert demos the env's current primitive matches the expert's own label on >= 95 % of
    steps pooled, and on >= 90 % for every skill."""
    rows = progress_agreement.agreement(fast_env, SKILLS, levels=(2,), episodes=1, seed=21)
    assert all(r["demos"] == 1 for r in rows.values()), rows
    assert all(r["agreement"] >= 0.9 for r in rows.values()), rows
    pooled = sum(r["agreement"] * r["steps"] for r in rows.values()) / sum(r["steps"] for r in rows.values())
    assert pooled >= 0.95, pooled


def test_info_reports_the_current_primitive_for_any_actions(fast_env):
    obs, info = fast_env.reset(seed=3, options={"skill": "pick", "level": 1})
    assert info["primitive_index"] == 0 and info["primitive"] == info["plan"][0]
    rng = np.random.default_rng(0)
    for _ in range(10):
        *_, info = fast_env.step(rng.uniform(-1, 1, 7))
        assert 0 <= info["primitive_index"] < len(info["plan"])
        assert info["primitive"] == info["plan"][info["primitive_index"]]


def test_dropping_the_object_mid_lift_steps_progress_back(fast_env):
    env = fast_env
    obs, info = env.reset(seed=4, options={"skill": "pick", "level": 1})
    expert = Expert(env)
    expert.reset()
    while info["primitive_index"] < 2:  # until the lift has begun
        action, _ = expert.act()
        *_, info = env.step(action)
    for _ in range(3):  # lift a little more, then open the fingers
        action, _ = expert.act()
        *_, info = env.step(action)
    assert info["primitive"].name == "move up" and not info["success"]
    for _ in range(8):
        *_, info = env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert info["primitive_index"] < 2, "a dropped object has to be grasped again"
    assert not env.touching_gripper(env.task.target)


def test_progress_reaches_the_last_primitive_when_the_skill_succeeds(fast_env):
    """On the success frame, progress says 'release' for place and move_near (not back to 'close to')."""
    for skill in ("place", "move_near"):
        labels, reported, info = progress_agreement.expert_rollout(fast_env, 21, {"skill": skill, "level": 2})
        assert info["success"], skill
        assert info["primitive_index"] == len(info["plan"]) - 1, (skill, info["primitive"])


def test_hand_offset_is_measured_from_the_push_start_in_the_push_frame(fast_env):
    """For a push: the hand starts above the start (up > 0), the offset is ~0 where the expert's approach ends
    (close to -> push), and pushing moves the hand along the push (along grows, across stays small).
    Elsewhere it is hand minus object; for the door there is none."""
    env = fast_env
    obs, info = env.reset(seed=5, options={"skill": "push_aside", "level": 1})
    assert progress.hand_offset(env)[2] > 0.05
    expert = Expert(env)
    expert.reset()
    while info["primitive"].name == "close to":
        action, _ = expert.act()
        *_, info = env.step(action)
    ready = np.array(progress.hand_offset(env))
    assert np.all(np.abs(ready) < progress.BEHIND_M), ready
    for _ in range(15):
        action, _ = expert.act()
        *_, info = env.step(action)
    along, across, _ = progress.hand_offset(env)
    assert along > ready[0] + 0.01 and abs(across) < progress.BEHIND_M

    env.reset(seed=5, options={"skill": "pick", "level": 1})
    assert np.allclose(progress.hand_offset(env), env.grip_pos() - env.object_pose(env.task.target)[0])
    env.reset(seed=5, options={"skill": "open_door", "level": 1})
    assert progress.hand_offset(env) is None
