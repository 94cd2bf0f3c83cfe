"""Each skill's success check, driven by real rollouts: the expert's (passes) and a wrong one (fails)."""
from __future__ import annotations

import numpy as np
import pytest

from pivot_r.expert.demonstrator import ExpertConfig, record_demo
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
    from pivot_r.sim.skills import success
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


def _executed(env, cfg: ExpertConfig, seed: int = 4, skill: str = "pick"):
    """(clean labels, executed actions, primitive names) of one expert episode."""
    from pivot_r.expert.demonstrator import Expert

    env.reset(seed=seed, options={"skill": skill, "level": 1})
    expert = Expert(env, cfg)
    expert.reset()
    clean, executed, names = [], [], []
    for _ in range(env.cfg.step_limit(skill)):
        action, index = expert.act()
        a = expert.noisy(action, index)
        clean.append(action), executed.append(a), names.append(expert.plan[index].name)
        *_, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            break
    return np.array(clean), np.array(executed), names


def test_drift_noise_is_a_slow_xy_bias_while_travelling(fast_env):
    clean, executed, names = _executed(fast_env, ExpertConfig(noise=0.2, noise_kind="drift", seed=1))
    travel = np.array([n == "close to" for n in names])
    assert travel.sum() > 5 and (~travel).sum() > 5
    diff = executed - clean
    assert np.array_equal(diff[~travel], np.zeros_like(diff[~travel])), "no noise outside 'close to'"
    assert np.array_equal(diff[:, 2:], np.zeros_like(diff[:, 2:])), "only x and y are perturbed"
    unclipped = travel & np.all(np.abs(executed[:, :2]) < 1, axis=1)
    steps = np.flatnonzero(unclipped)
    pairs = steps[np.isin(steps + 1, steps)]
    x, y = diff[pairs, :2].ravel(), diff[pairs + 1, :2].ravel()
    assert np.corrcoef(x, y)[0, 1] > 0.7, "consecutive steps share their bias (white noise: about 0)"
    again = _executed(fast_env, ExpertConfig(noise=0.2, noise_kind="drift", seed=1))[1]
    assert np.array_equal(executed, again), "drift noise is seeded"
    with pytest.raises(ValueError, match="noise_kind"):
        ExpertConfig(noise=0.2, noise_kind="pink")
    with pytest.raises(ValueError, match="drift_time"):
        ExpertConfig(noise=0.2, noise_kind="drift", drift_time=0.0)


def test_drift_noise_demos_succeed(fast_env):
    for skill in ("pick", "push_front", "open_door"):
        demo = record_demo(fast_env, seed=6, options={"skill": skill, "level": 1},
                           cfg=ExpertConfig(noise=0.2, noise_kind="drift", seed=2))
        assert demo.success, f"{skill}: the expert steers back from its drift"


# ------------------------------------------------------------------------------------------------------------
# Each success threshold pushed to its edge, on a measurement taken from a real scene: moving a threshold
# (dropping place's upright check, knocking over at 30 degrees, "near" at 30 cm) fails one of these.

def _measured(env, skill, **options):
    env.reset(seed=5, options={"skill": skill, "level": 2, **options})
    return env.measure()


def _tilted(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([np.sin(a), 0.0, np.cos(a)])


def test_pick_threshold(fast_env):
    from pivot_r.sim import skills
    m = _measured(fast_env, "pick")
    m.target.pos = m.target.start + [0, 0, 0.095]
    assert not skills.success("pick", m)
    m.target.pos = m.target.start + [0, 0, 0.105]
    assert skills.success("pick", m)


def test_place_needs_upright_on_table_and_released(fast_env):
    from pivot_r.sim import skills
    m = _measured(fast_env, "place", target="milk carton")
    m.target.pos = np.array([0.5, 0.0, m.target.rest_z])
    m.target.touched_by_gripper = False
    m.target.up = _tilted(10)
    assert skills.success("place", m)
    m.target.up = _tilted(40)
    assert not skills.success("place", m), "lying on its side is not placed"
    m.target.up = _tilted(10)
    m.target.touched_by_gripper = True
    assert not skills.success("place", m), "still in the hand is not placed"
    m.target.touched_by_gripper = False
    m.target.pos = m.target.pos + [0, 0, 0.05]
    assert not skills.success("place", m), "in the air is not placed"


def test_move_near_distance_threshold(fast_env):
    from pivot_r.sim import skills
    m = _measured(fast_env, "move_near")
    m.target.touched_by_gripper = False
    for gap, ok in ((0.09, True), (0.12, False), (0.3, False)):
        m.target.pos = m.second.pos + np.array([gap, 0.0, 0.0])
        m.target.pos[2] = m.target.rest_z
        assert skills.success("move_near", m) is ok, gap
    m.target.pos = m.target.start.copy()
    m.second.pos = m.target.start + [0.05, 0, 0]
    assert not skills.success("move_near", m), "A must have moved"


def test_knock_over_threshold(fast_env):
    from pivot_r.sim import skills
    m = _measured(fast_env, "knock_over")
    m.target.pos = m.target.start - [0, 0, 0.03]
    for tilt, ok in ((30, False), (55, False), (75, True)):
        m.target.up = _tilted(tilt)
        assert skills.success("knock_over", m) is ok, tilt


@pytest.mark.parametrize("skill, angle, ok", [("open_door", 79, False), ("open_door", 81, True),
                                               ("close_door", 11, False), ("close_door", 9, True)])
def test_door_thresholds(fast_env, skill, angle, ok):
    from pivot_r.sim import skills
    m = _measured(fast_env, skill)
    m.door_angle_deg = angle
    assert skills.success(skill, m) is ok


@pytest.mark.parametrize("skill", ["push_front", "push_aside"])
def test_push_threshold(fast_env, skill):
    from pivot_r.sim import skills
    m = _measured(fast_env, skill)
    d = {"push_front": [1, 0, 0], "left": [0, 1, 0], "right": [0, -1, 0]}[m.direction or "push_front"]
    m.target.pos = m.target.start + 0.09 * np.array(d)
    assert not skills.success(skill, m)
    m.target.pos = m.target.start + 0.11 * np.array(d)
    assert skills.success(skill, m)


@pytest.mark.parametrize("skill", ["pick", "push_front"])
def test_a_pausing_expert_rests_after_every_primitive(fast_env, skill):
    """ExpertConfig.pause_s: the hand comes to rest at the end of each primitive (a robot-state-change frame), the
    pause is labelled with the primitive it ends, and the task still succeeds."""
    from pivot_r.dataset.waypoints import pac_frames, rsc_frames

    options = {"skill": skill, "level": 1}
    plain = record_demo(fast_env, seed=5, options=options)
    paused = record_demo(fast_env, seed=5, options=options, cfg=ExpertConfig(pause_s=0.5))
    assert plain.success and paused.success and paused.length > plain.length
    dt = fast_env.unwrapped.dt
    rests = rsc_frames(paused.state, dt)
    for end in pac_frames(paused.primitive)[:-1]:  # every completion but the last (the episode ends on success)
        before = paused.primitive[end - 5:end]
        assert (before == paused.primitive[end - 1]).all()  # the pause is the primitive's own last steps
        assert ((rests > end - 6) & (rests <= end)).any(), f"no rest before the completion frame {end}"
    assert len(rests) > len(rsc_frames(plain.state, dt))
    with pytest.raises(ValueError, match="pause_s"):
        ExpertConfig(pause_s=-1.0)
