"""Each skill's success check, driven by real rollouts: the expert's (passes) and a wrong one (fails)."""
from __future__ import annotations

import numpy as np
import pytest

from pivot_r.expert import ExpertConfig, record_demo
from pivot_r.sim.skills import SKILLS


@pytest.mark.parametrize("skill", SKILLS)
def test_expert_rollout_succeeds(fast_env, skill):
    demo = record_demo(fast_env, seed=21, options={"skill": skill, "level": 2})
    assert demo.success, f"{skill}: expert failed ({demo.length} steps, primitives {np.bincount(demo.primitive)})"
    assert demo.primitive[0] == 0 and np.all(np.diff(demo.primitive) >= 0), "primitives run in plan order"


@pytest.mark.parametrize("skill", SKILLS)
def test_idle_rollout_fails(fast_env, skill):
    """Holding still (gripper as it starts) for 2 s must never count as a success."""
    fast_env.reset(seed=21, options={"skill": skill, "level": 2})
    hold = np.zeros(7)
    hold[6] = fast_env.gripper_cmd
    for _ in range(20):
        *_, terminated, _, info = fast_env.step(hold)
        assert not terminated and not info["success"], skill


def test_partial_lift_is_not_a_pick(fast_env):
    """Lift by 5 cm only (below the 10 cm threshold): the pick check must say no."""
    env = fast_env
    demo = record_demo(env, seed=3, options={"skill": "pick", "level": 1}, cfg=ExpertConfig(lift=0.05))
    assert not demo.success
    m = env.measure()
    assert 0.02 < m.target.pos[2] - m.target.rest_z < 0.10


def test_pushing_the_wrong_way_is_not_push_aside(fast_env):
    env = fast_env
    env.reset(seed=8, options={"skill": "push_aside", "level": 1})
    wrong = "right" if env.task.direction == "left" else "left"
    m = env.measure()
    m.target.pos = m.target.start + np.array([0, 0.12 if wrong == "left" else -0.12, 0])
    from pivot_r.sim.tasks import success
    assert not success("push_aside", m)
    m.direction = wrong
    assert success("push_aside", m)


def test_place_starts_with_every_object_held(fast_env):
    from pivot_r.sim import objects

    for o in objects.CATALOG:
        fast_env.reset(seed=2, options={"skill": "place", "level": 1, "target": o.name})
        pos, _ = fast_env.object_pose(o.name)
        assert fast_env.touching_gripper(o.name) and pos[2] > o.height / 2 + 0.08, o.name


def test_noise_injection_is_seeded_and_recovered_from(fast_env):
    clean = record_demo(fast_env, seed=4, options={"skill": "pick", "level": 1})
    noisy = record_demo(fast_env, seed=4, options={"skill": "pick", "level": 1},
                        cfg=ExpertConfig(noise=0.3, seed=1))
    again = record_demo(fast_env, seed=4, options={"skill": "pick", "level": 1},
                        cfg=ExpertConfig(noise=0.3, seed=1))
    assert noisy.success, "the expert recovers from noise in its own actions"
    assert clean.state.shape != noisy.state.shape or not np.array_equal(clean.state, noisy.state)
    assert np.array_equal(noisy.state, again.state), "noise is seeded"
