"""MiniWave env: gymnasium API, determinism, camera framing, clear errors, no MuJoCo warnings."""
from __future__ import annotations

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pivot_r.sim import objects, tasks
from pivot_r.sim.env import MiniWaveEnv
from pivot_r.sim.skills import SKILLS


def test_registered_env_passes_check_env():
    env = gymnasium.make("pivot_r/MiniWave-v0", image_size=64)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_seeded_reset_and_steps_are_bit_for_bit_reproducible():
    a, b = MiniWaveEnv(image_size=64), MiniWaveEnv(image_size=64)
    opts = {"level": 3, "skill": "move_near"}
    (oa, ia), (ob, ib) = a.reset(seed=11, options=opts), b.reset(seed=11, options=opts)
    assert ia["instruction"] == ib["instruction"]
    rng = np.random.default_rng(0)
    for _ in range(5):
        act = rng.uniform(-1, 1, 7).astype(np.float32)
        oa, *_ = a.step(act)
        ob, *_ = b.step(act)
        assert np.array_equal(oa["rgb"], ob["rgb"]) and np.array_equal(oa["state"], ob["state"])
    assert np.array_equal(a.data.qpos, b.data.qpos)
    other, _ = b.reset(seed=12, options=opts)
    assert not np.array_equal(other["rgb"], a.reset(seed=11, options=opts)[0]["rgb"])


def test_nothing_carries_over_between_resets():
    """Reset, play other variations (tables, changing light), reset the first seed again: same everything."""
    env = MiniWaveEnv(image_size=64)
    first, _ = env.reset(seed=11, options={"level": 2, "skill": "pick"})
    snapshot = (env.data.qpos.copy(), env.model.geom_matid.copy(), env.model.light_dir.copy(),
                env.model.light_diffuse.copy())
    for i, variation in enumerate(("unseen_table", "changing_light", "more_distractors")):
        env.reset(seed=100 + i, options={"level": 3, "skill": "place", "variation": variation})
        for _ in range(5):
            env.step(np.ones(7))
    again, _ = env.reset(seed=11, options={"level": 2, "skill": "pick"})
    assert np.array_equal(first["rgb"], again["rgb"]) and np.array_equal(first["state"], again["state"])
    for before, after in zip(snapshot, (env.data.qpos, env.model.geom_matid, env.model.light_dir,
                                        env.model.light_diffuse)):
        assert np.array_equal(before, after)
    env.close()


def test_zero_action_keeps_the_arm_still(fast_env):
    obs, _ = fast_env.reset(seed=0, options={"level": 1, "skill": "pick"})
    for _ in range(3):
        nxt, *_ = fast_env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert np.linalg.norm(nxt["state"][:3] - obs["state"][:3]) < 0.003


def test_observation_and_info_contents(env):
    obs, info = env.reset(seed=0, options={"level": 2, "skill": "pick"})
    assert obs["rgb"].shape == (64, 64, 3) and obs["rgb"].dtype == np.uint8
    assert obs["state"].shape == (7,) and obs["state"].dtype == np.float32
    assert obs["rgb"].std() > 5, "the policy image should show a scene, not a flat colour"
    for key in ("instruction", "skill", "target", "success", "objects", "plan"):
        assert key in info
    assert info["target"] in [o["name"] for o in info["objects"]]
    for o in info["objects"]:
        assert set(o) >= {"name", "category", "color", "shape", "size", "position", "functions"}
        assert len(o["functions"]) >= 3
    assert info["success"] is False


def test_policy_camera_frames_the_workspace(env):
    """A 32-px patch of a 224-px image should cover ~8-10 cm of table, and the whole object area is in view."""
    env.reset(seed=0, options={"level": 1, "skill": "pick"})
    m, d = env.model, env.data
    cam = m.camera("policy").id
    fovy = np.radians(m.cam_fovy[cam])
    pos, rot = d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3)
    centre = np.array([np.mean(tasks.X_RANGE), 0.0, 0.0])
    depth = -(rot.T @ (centre - pos))[2]
    patch = 2 * depth * np.tan(fovy / 2) / 7
    assert 0.08 <= patch <= 0.10, f"a 32-px patch covers {100 * patch:.1f} cm"
    for x in tasks.X_RANGE:
        for y in tasks.Y_RANGE:
            p = rot.T @ (np.array([x, y, 0.0]) - pos)
            u, v = p[0] / -p[2], p[1] / -p[2]
            assert max(abs(u), abs(v)) < np.tan(fovy / 2), f"table corner {(x, y)} is outside the policy image"


@pytest.mark.parametrize("options, message", [
    ({"skill": "fly"}, "unknown skill"),
    ({"skill": "pick", "phrasing": "val"}, "phrasing"),
    ({"skill": "pick", "level": 5}, "unknown instruction level"),
    ({"skill": "pick", "variation": "underwater"}, "unknown variation"),
    ({"skill": "pick", "target": "banana"}, "unknown object"),
    ({"skill": "pick", "level": 2, "target": "apple", "objects": ["milk carton", "cola can"]}, "not in the scene"),
    ({"skill": "knock_over", "target": "apple"}, "cannot be used"),
    ({"skil": "pick"}, "unknown reset option"),
    ({"skill": "pick", "level": 0}, "unknown instruction level"),
    ({"skill": "knock_over", "objects": ["apple", "sponge"]}, "none of"),
    ({"skill": "move_near", "objects": ["apple"]}, "at least two objects"),
    ({"skill": "pick", "objects": ["cola can", "cola can"]}, "once"),
])
def test_bad_arguments_raise_clear_errors(env, options, message):
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)


def test_pinned_scene_uses_given_objects(env):
    names = ["milk carton", "cola can", "sponge"]
    _, info = env.reset(seed=1, options={"skill": "pick", "level": 2, "target": "cola can", "objects": names})
    assert sorted(o["name"] for o in info["objects"]) == sorted(names) and info["target"] == "cola can"


@pytest.mark.parametrize("variation", list(tasks.VARIATIONS))
def test_variations_change_what_they_say(env, variation):
    _, info = env.reset(seed=4, options={"skill": "pick", "level": 2, "variation": variation})
    task = env.task
    var = tasks.VARIATIONS[variation]
    assert task.table in var.tables
    assert var.distractors[0] <= len(task.placements) - 1 <= var.distractors[1]
    if var.changing_light:
        before = env.model.light_diffuse[env._key_light].copy()
        for _ in range(5):
            env.step(np.zeros(7))
        assert not np.allclose(before, env.model.light_diffuse[env._key_light])


@pytest.mark.parametrize("skill", SKILLS)
def test_random_control_raises_no_mujoco_warning(fast_env, skill):
    """Menagerie's habit: every scene survives random control without a single MuJoCo warning."""
    env = fast_env
    env.reset(seed=5, options={"skill": skill, "level": 3})
    rng = np.random.default_rng(1)
    for _ in range(10):  # 1 s of simulated time
        env.step(rng.uniform(-1, 1, 7))
    counts = {mujoco.mjtWarning(i).name: int(env.data.warning[i].number) for i in range(len(env.data.warning))}
    assert not any(counts.values()), counts


def test_catalogue_has_words_for_every_level():
    assert len(objects.CATALOG) >= 12
    for o in objects.CATALOG:
        assert len(o.functions) >= 3 and len(o.appearance) >= 2, o.name
        assert o.grip_width <= 0.066, f"{o.name} is too wide for the Panda's fingers"


def test_optional_wrist_camera():
    env = MiniWaveEnv(image_size=48, wrist_camera=True)
    obs, _ = env.reset(seed=0, options={"skill": "pick", "level": 1})
    assert obs["rgb_wrist"].shape == (48, 48, 3) and env.observation_space.contains(obs)
    assert not np.array_equal(obs["rgb_wrist"], obs["rgb"])
    env.close()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_is_refused_and_changes_nothing(fast_env, bad):
    fast_env.reset(seed=1, options={"skill": "pick", "level": 1})
    before = (fast_env.data.qpos.copy(), fast_env.target_pos.copy(), fast_env.q_target.copy(), fast_env.steps)
    action = np.zeros(7)
    action[2] = bad
    with pytest.raises(ValueError, match="non-finite"):
        fast_env.step(action)
    after = (fast_env.data.qpos, fast_env.target_pos, fast_env.q_target, fast_env.steps)
    assert all(np.array_equal(a, b) for a, b in zip(before, after))
    *_, info = fast_env.step(np.zeros(7))  # and the env still works
    assert np.all(np.isfinite(fast_env.state()))


def test_wrong_action_shape_is_refused(fast_env):
    fast_env.reset(seed=1, options={"skill": "pick", "level": 1})
    with pytest.raises(ValueError, match="7 numbers"):
        fast_env.step(np.zeros(6))


def test_bad_task_option_leaves_the_env_as_it_was(fast_env):
    obs, info = fast_env.reset(seed=1, options={"skill": "pick", "level": 1})
    task = fast_env.task
    from dataclasses import replace

    for bad in ("garbage", replace(task, skill="fly"), replace(task, target="banana"),
                replace(task, table=9), replace(task, light=(float("nan"), 0.0, 1.0))):
        with pytest.raises(ValueError):
            fast_env.reset(options={"task": bad})
        assert fast_env.task is task
        fast_env.step(np.zeros(7))


def test_image_left_is_the_robots_left_and_image_up_is_far():
    """The spatial words are in the robot's frame; the rolled policy camera shows them the same way."""
    from pivot_r.sim.env import MiniWaveEnv

    env = MiniWaveEnv(image_size=224)
    env.reset(seed=0, options={"skill": "pick", "level": 1})
    m, d = env.model, env.data
    cam = m.camera("policy").id
    pos, rot = d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3)

    def pixel(p):
        q = rot.T @ (np.asarray(p) - pos)
        return np.array([q[0] / -q[2], -q[1] / -q[2]])  # (column, row) directions, row grows downward

    for x in tasks.X_RANGE:
        for y in tasks.Y_RANGE:
            here = pixel([x, y, 0.0])
            left = pixel([x, y + 0.05, 0.0]) - here
            far = pixel([x + 0.05, y, 0.0]) - here
            assert left[0] < 0 and abs(left[1]) < 0.5 * abs(left[0]), "robot's left is image left"
            assert far[1] < 0 and abs(far[0]) < 0.5 * abs(far[1]), "away from the robot is image up"
    env.close()


def test_a_failed_reset_leaves_the_random_generator_as_it_was(fast_env):
    fast_env.reset(seed=3, options={"skill": "pick", "level": 1})
    state = fast_env.np_random.bit_generator.state
    for bad in ({"phrasing": "val"}, {"skill": "fly"}, {"skill": "open_door", "target": "cola can"}):
        with pytest.raises(ValueError):
            fast_env.reset(seed=5, options=bad)
        assert fast_env.np_random.bit_generator.state == state, bad


def test_torch_compiler_imports_after_rendering():
    """Mesa's llvmpipe and Triton each bring an LLVM: Triton imported after a render context crashed the process
    (transformers imports it lazily when it loads a model). `sim.gl` orders them; run it in a fresh process."""
    import subprocess
    import sys

    code = ("from pivot_r.sim.env import MiniWaveEnv\n"
            "env = MiniWaveEnv(); env.reset(seed=0)\n"
            "import torch._dynamo\n"
            "print('ok')")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]


def test_the_object_list_does_not_give_the_target_away(fast_env):
    """info["objects"] is in catalogue order on every scene: its order says nothing about which object the
    instruction means (the task places the target first, and a parser returning objects[0] used to score
    every multi-object episode)."""
    first_is_target = scenes = 0
    for seed in range(24):
        skill = SKILLS[seed % len(SKILLS)]
        _, info = fast_env.reset(seed=seed, options={"skill": skill, "level": 2 + seed % 3})
        names = [o["name"] for o in info["objects"]]
        assert names == sorted(names, key=objects.CATALOG_INDEX.__getitem__)
        if len(names) > 1 and info["target"] in names:
            scenes += 1
            first_is_target += names[0] == info["target"]
    assert scenes >= 12 and first_is_target < scenes, (first_is_target, scenes)
