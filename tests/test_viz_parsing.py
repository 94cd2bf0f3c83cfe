"""Notebook 03's figures and tables: a parser's mark lands on the object it named (checked on a segmentation
render), plans are indexed as the progress plot needs, and parsing.json entries become the tables and bars."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from pivot_r.core.primitives import Primitive  # noqa: E402
from pivot_r.viz import parsing as vp  # noqa: E402


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def scene(env):
    obs, info = env.reset(seed=4, options={"level": 2, "skill": "pick"})
    return obs, info


def _marks(ax):
    """Pixel positions of the points drawn by scatter in `ax` (legend proxies are not drawn)."""
    return [c.get_offsets()[0] for c in ax.collections if len(c.get_offsets())]


def test_a_mark_lands_on_the_object_it_names(env, scene):
    from pivot_r.sim.segmentation import Segmenter, object_geoms

    obs, info = scene
    seg = Segmenter(env)
    try:
        ids = seg.geom_ids()
    finally:
        seg.close()
    for o in info["objects"]:
        fig, ax = plt.subplots()
        ax.imshow(obs["rgb"])
        drawn = vp.mark_targets(ax, env, {"grounded": o["name"]}, "policy", info["objects"])
        u, v = np.round(drawn["grounded"]).astype(int)
        window = ids[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]   # the mark's pixel and its neighbours
        assert np.isin(window, object_geoms(env, o["name"])).any(), o["name"]
        arrow = next(t for t in ax.texts if hasattr(t, "xy"))      # the arrow points at the object ...
        np.testing.assert_allclose(arrow.xy, drawn["grounded"])
        mark = _marks(ax)[0]                                       # ... from the mark, off the object
        assert mark[0] == pytest.approx(drawn["grounded"][0]) and abs(mark[1] - drawn["grounded"][1]) > 5
        plt.close(fig)


def test_marks_on_one_object_sit_side_by_side_and_clear_of_it(env, scene):
    obs, info = scene
    fig, ax = plt.subplots()
    ax.imshow(obs["rgb"])
    drawn = vp.mark_targets(ax, env, {"oracle": info["target"], "grounded": info["target"]}, "policy", info["objects"])
    (u0, v0), (u1, v1) = _marks(ax)
    np.testing.assert_allclose(drawn["oracle"], drawn["grounded"])
    assert v0 == v1 and u0 < u1                                    # one row, in the order given
    assert (u0 + u1) / 2 == pytest.approx(drawn["oracle"][0])      # centred over the object
    assert len([t for t in ax.texts if hasattr(t, "xy")]) == 1     # one arrow for the object


def test_door_targets_and_unknown_names(env, scene):
    obs, info = scene
    np.testing.assert_allclose(vp.target_point(env, "door"), env.handle_pos())
    np.testing.assert_allclose(vp.target_point(env, "door handle"), env.handle_pos())
    with pytest.raises(ValueError, match="banana"):
        vp.target_point(env, "banana", info["objects"])
    fig, ax = plt.subplots()
    with pytest.raises(ValueError, match="imshow"):
        vp.mark_targets(ax, env, {"oracle": info["target"]})


def test_no_answer_is_listed_but_not_drawn(env, scene):
    obs, info = scene
    fig, ax = plt.subplots()
    ax.imshow(obs["rgb"])
    drawn = vp.mark_targets(ax, env, {"oracle": info["target"], "smollm": None}, "policy", info["objects"])
    assert set(drawn) == {"oracle"} and len(_marks(ax)) == 1
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == [f"oracle (privileged): {info['target']}", "smollm: no answer"]


def test_tags_on_one_object_share_a_label(env, scene):
    obs, info = scene
    a, b = info["objects"][0]["name"], info["objects"][1]["name"]
    fig, ax = plt.subplots()
    ax.imshow(obs["rgb"])
    grouped = vp.tag_targets(ax, env, {"#1": a, "#2": b, "#3": a, "#4": None}, "policy", info["objects"])
    assert grouped == {a: ["#1", "#3"], b: ["#2"]}
    assert sorted(t.get_text() for t in ax.texts) == ["#1 #3", "#2"]


def test_scene_answers_draws_both_cameras(env, scene):
    obs, info = scene
    fig = vp.scene_answers(env, env.picture(width=160, height=120), obs["rgb"],
                           {"oracle": info["target"], "grounded": info["target"]}, info["objects"], title="t")
    assert [len(_marks(ax)) for ax in fig.axes] == [2, 2]


def test_plan_index_follows_repeats_forward():
    a, b = Primitive("close to", "apple"), Primitive("grasp", "apple")
    plan = [a, b, Primitive("move up", "apple"), a, b]
    assert vp.plan_index(plan, b) == 1
    assert vp.plan_index(plan, b, previous=2) == 4          # the repeat after where we were
    assert vp.plan_index(plan, a, previous=4) == 0          # no match later: the first one
    assert vp.plan_index(plan, Primitive("push", "apple", "left")) is None
    assert vp.plan_index(plan, None) is None


def test_progress_figure_rows_and_lines():
    plan = [Primitive("close to", "apple"), Primitive("grasp", "apple")]
    sim = [0] * 30 + [1] * 10
    fig, ax = vp.progress_figure(plan, sim, {"grounded": (range(40), sim), "smollm": ([0, 30], [None, 1])}, dt=0.1)
    assert [t.get_text() for t in ax.get_yticklabels()] == ["(not in the plan)", "close to the apple",
                                                            "grasp the apple"]
    assert len(ax.lines) == 2                                # simulator and grounded as step lines
    np.testing.assert_allclose(ax.collections[0].get_offsets(), [[0.0, -1.0], [3.0, 1.0]])  # smollm as points


@pytest.fixture(scope="module")
def oracle_entry():
    """A real measurement: the oracle on level 1, two instructions and one expert rollout."""
    from pivot_r.experiments.parsing import ParseEvalConfig, measure

    return measure("oracle", ParseEvalConfig(levels=(1,), episodes=2, rollouts=1))


def test_tables_from_a_measurement(oracle_entry):
    fake = {"privileged": False, "levels": {"2": {"skill_acc": 50.0, "target_acc": 75.0, "primitive_acc": 90.0,
                                                  "n": 4, "primitive_steps": 20}},
            "latency_ms": {"p50": 2.0, "p95": 9.0, "calls": 10}, "failures": 3, "calls": 10}
    acc = vp.accuracy_table({"oracle": oracle_entry, "grounded": fake}, "live")
    assert list(acc.index) == [("oracle (privileged)", 1), ("grounded", 2)]
    assert acc.loc[("oracle (privileged)", 1), "current primitive"] == 100.0   # the oracle is its own truth
    assert acc.loc[("grounded", 2), "target"] == 75.0 and (acc["source"] == "live").all()
    # grounded never receives info, but its object list is the simulator's: a simulator input all the same
    assert list(acc["simulator input"]) == ["yes", "yes"]
    assert vp.accuracy_table({"perceived": fake})["simulator input"].tolist() == ["no"]
    lat = vp.latency_table({"oracle": oracle_entry, "grounded": fake})
    assert lat.loc["grounded", "unusable %"] == pytest.approx(30.0)
    assert lat.loc["oracle (privileged)", "calls"] == oracle_entry["calls"] > 0
    with pytest.raises(ValueError, match="no parser"):
        vp.accuracy_table({})


def test_accuracy_bars_heights_and_goals():
    entry = {"levels": {"1": {"skill_acc": 100.0, "target_acc": 80.0, "primitive_acc": 95.0},
                        "2": {"skill_acc": 60.0, "target_acc": 40.0, "primitive_acc": 20.0}}}
    tables = [vp.accuracy_table({"grounded": entry}, "committed"), vp.accuracy_table({"smollm": entry}, "live")]
    fig = vp.accuracy_bars(tables, goals={"target": {2: 95}})
    skill, target, _ = fig.axes
    heights = [p.get_height() for p in target.patches]
    assert heights == [80.0, 40.0, 80.0, 40.0]               # grounded's two levels, then smollm's
    assert len(target.collections) == 1 and len(skill.collections) == 0     # the one goal line
    assert [t.get_text() for t in target.get_xticklabels()] == ["level 1", "level 2\ngoal ≥ 95"]
    assert "goal" in [t.get_text() for t in fig.legends[0].get_texts()]      # the legend names the goal line
    assert not skill.get_legend() and not target.get_legend()                # above the panels, off the bars
    zero = vp.accuracy_bars([vp.accuracy_table({"smollm": {"levels": {"1": {"skill_acc": 0.0, "target_acc": 10.0,
                                                                          "primitive_acc": 0.0}}}})])
    assert [t.get_text() for t in zero.axes[0].texts] == ["0"]               # a measured zero reads as one


def test_reading_table_never_raises():
    objects = [{"name": "apple", "position": [0.5, 0.0, 0.04]}, {"name": "cola can", "position": [0.5, 0.1, 0.06]}]
    table = vp.reading_table([("ok", '{"do_action": {"action": "clamp", "target": "the apple"}}'),
                              ("garbage", "}{]["), ("none", None), ("number", 3.5), ("long", "x" * 10_000)], objects)
    assert table.loc["ok", "read as"] == "grasp the apple"
    assert all(table.loc[k, "read as"].startswith("FAILURE") for k in ("garbage", "none", "number", "long"))
    assert table["reply"].str.len().max() <= 58


def test_the_perception_table_counts_misses_false_detections_and_errors():
    truth = [{"name": "apple", "position": [0.0, 0.0, 0.8]}, {"name": "cola can", "position": [0.1, 0.0, 0.8]}]
    seen = [{"name": "apple", "position": [0.0, 0.03, 0.84], "in_view": 0.9},
            {"name": "tennis ball", "position": [0.2, 0.0, 0.8], "in_view": 0.6}]
    t = vp.perception_table(seen, truth)
    assert list(t.index) == ["apple", "cola can", "tennis ball"]
    assert t.loc["apple", "error cm"] == pytest.approx(5.0) and t.loc["cola can", "seen"] == "no"
    assert t.loc["tennis ball", "in the scene"] == "no" and np.isnan(t.loc["tennis ball", "error cm"])
