"""What the policy image shows, measured with segmentation renders: true colours, changing light, a visible grasp."""
from __future__ import annotations

import numpy as np
import pytest

from pivot_r.experiments import observability as ob
from pivot_r.sim import objects


@pytest.fixture(scope="module")
def env112():
    from pivot_r.sim.env import MiniWaveEnv

    e = MiniWaveEnv(image_size=112)
    yield e
    e.close()


@pytest.mark.parametrize("rgb, word", [((240, 120, 10), "orange"), ((240, 205, 25), "yellow"),
                                       ((120, 200, 40), "green"), ((60, 160, 70), "green"),
                                       ((80, 140, 230), "blue"), ((130, 60, 200), "purple"),
                                       ((235, 140, 175), "pink"), ((200, 25, 25), "red"), ((220, 220, 215), "white")])
def test_colour_words(rgb, word):
    assert ob.colour_word(rgb) == word


def test_every_object_renders_its_colour_word(env112):
    """Each object alone on the table, on seen and unseen tables and under changing light."""
    result = ob.measure_colours(env112, seeds=range(2))
    wrong = {name: [(r["variation"], r["rgb"], r["word"]) for r in c["renders"] if r["word"] != c["colour"]]
             for name, c in result.items()}
    assert not any(wrong.values()), wrong
    assert set(result) == {o.name for o in objects.CATALOG}
    assert all(r["pixels"] > 20 for c in result.values() for r in c["renders"]), "every object is in view"


def test_orange_and_yellow_green_and_yellow_are_told_apart(env112):
    c = ob.measure_colours(env112, variations=("seen",), seeds=[0])
    hues = {name: c[name]["renders"][0]["word"] for name in c}
    assert hues["juice bottle"] == "orange" and hues["chips tube"] == "yellow" == hues["sponge"]
    assert hues["tennis ball"] == "green" == hues["toy block"]


def test_changing_light_changes_the_image(env112):
    light = ob.measure_light(env112, seeds=range(3), steps=60)
    assert light["min_swing"] >= 0.25, light["changing_light"]
    assert light["seen_spread"] > 0.02, "seen episodes differ in light as their tasks say"
    # the lit side of the target moves under changing light, and stays put under a fixed one
    assert min(r["lit_side_moves_px"] for r in light["changing_light"]) > 0.1  # px of a 112-px image
    assert max(r["lit_side_moves_px"] for r in light["seen"]) < 0.1


def test_seen_episodes_are_lit_as_their_task_says(env112):
    """The same scene under a dimmer and a brighter key light (a task's light parameters) looks dimmer and brighter."""
    from dataclasses import replace

    env112.reset(seed=4, options={"skill": "pick", "level": 2})
    task = env112.task
    means = []
    for intensity in (0.3, 0.45):
        _, info = env112.reset(options={"task": replace(task, light=(intensity, *task.light[1:]))})
        assert info["light"][0] == pytest.approx(intensity)
        means.append(env112.render_camera().astype(float).mean())
    assert means[1] > 1.08 * means[0], means


def test_key_light_matters(env112):
    """Turning the key light off must darken the table: the image depends on the light we vary."""
    env112.reset(seed=0, options={"skill": "pick", "level": 1})
    before = env112.render_camera().astype(float).mean()
    k = env112.model.light("key").id
    saved = env112.model.light_diffuse[k].copy()
    env112.model.light_diffuse[k] = 0
    try:
        after = env112.render_camera().astype(float).mean()
    finally:
        env112.model.light_diffuse[k] = saved
    assert after < 0.8 * before


def test_the_target_stays_in_view_during_the_demos(env112):
    """Grasp and lift included: >= 30 % of the target's unoccluded area visible in >= 90 % of all demo frames, and
    of every skill's frames but push_aside's (pushed to the right, the hand stands between camera and object:
    README says so; measured 62 %)."""
    from pivot_r.sim.skills import SKILLS

    result = ob.measure_occlusion(env112, SKILLS, episodes=1)
    frames = sum(r["frames"] for r in result.values())
    ok = sum(r["share_of_frames_ok"] * r["frames"] for r in result.values())
    assert ok / frames >= 0.9, result
    assert all(r["share_of_frames_ok"] >= 0.9 for skill, r in result.items() if skill != "push_aside"), result


def test_a_stored_frame_replays_with_its_light(env112):
    """qpos + the stored key light + the table re-render the recorded policy image exactly."""
    from pivot_r.expert.demonstrator import record_demo

    demo = record_demo(env112, seed=2, options={"skill": "pick", "level": 2, "variation": "changing_light"})
    assert np.ptp(demo.light[:, 0]) > 0.05, "the light changed during the demo"
    table = demo.info["table"]
    for t in (0, len(demo.qpos) // 2, len(demo.qpos) - 1):
        again = env112.show_frame(demo.qpos[t], demo.light[t], table)
        assert np.array_equal(again, demo.rgb[t]), t
