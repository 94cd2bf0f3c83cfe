"""Notebook 04/05's figures and tables, drawn from real outputs: a few steps of `python -m pivot_r.train`, a
few steps of SimCLIP pretraining, and closed-loop evaluations of the scripted expert and the zero policy.
Each check compares what is drawn or tabulated with the numbers in the files it was drawn from."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from pivot_r.viz import training as vt  # noqa: E402

ENCODER = "simclip:random"


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    saved = torch.get_num_threads()
    torch.set_num_threads(1)  # two cores that other jobs keep busy: one thread is faster
    yield
    torch.set_num_threads(saved)


@pytest.fixture(scope="module")
def runs(pick_cache, tmp_path_factory):
    """metrics of PIVOT-R (both losses) and RT-1 (action loss only), trained a few smoke steps."""
    from pivot_r.training import train as tr

    root = tmp_path_factory.mktemp("viz_train")
    data, cache = pick_cache["dataset"], pick_cache["cache"]
    out = {}
    for model, steps in (("pivot_r", 6), ("rt1", 4)):
        out[model] = root / model
        assert tr.main(["--model", model, "--preset", "smoke", "--dataset", str(data), "--cache", str(cache),
                        "--image-encoder", ENCODER, "--out", str(out[model]), "--steps", str(steps),
                        "--threads", "1", "--set", "eval_every=3"]) == 0
    return out


@pytest.fixture(scope="module")
def evaluations(tmp_path_factory):
    """Closed-loop runs of the expert (privileged) and of zeros on levels 1-2, two episodes each (pick, place)."""
    from pivot_r.evaluation.evaluate import evaluate
    from pivot_r.expert.policy import ExpertPolicy, ZeroPolicy

    root = tmp_path_factory.mktemp("viz_eval")
    small = dict(levels=(1, 2), episodes=2, image_size=64, workers=1, progress=False)
    return {"expert": (root / "expert", evaluate(ExpertPolicy, root / "expert", policy_name="expert", **small)),
            "zeros": (root / "zeros", evaluate(ZeroPolicy, root / "zeros", policy_name="zeros", **small))}


# ------------------------------------------------------------------------------------------- training
def test_loss_curves_draw_the_logged_losses(runs):
    pivot = vt.read_metrics(runs["pivot_r"])
    rt1 = vt.read_metrics(runs["rt1"] / "metrics.csv")
    assert pivot["loss_scene"].notna().any() and rt1["loss_scene"].isna().all()
    fig = vt.loss_curves({"pivot_r": runs["pivot_r"], "rt1": rt1})
    pivot_act, rt1_act, scene = fig.axes          # one L_act panel per model, then L_scene
    assert pivot_act.get_shared_y_axes().joined(pivot_act, rt1_act)   # one scale: heights compare across panels
    lines = {line.get_label(): line for line in pivot_act.lines}
    assert set(lines) == {"PIVOT-R (train)", "PIVOT-R (valid)", "chance: ln 256 = 5.55"}
    assert {line.get_label() for line in rt1_act.lines} == {"RT-1 (train)", "RT-1 (valid)", "chance: ln 256 = 5.55"}
    train = pivot[pivot["loss"].notna()]
    np.testing.assert_allclose(lines["PIVOT-R (train)"].get_ydata(), train["loss_act"])
    np.testing.assert_allclose(lines["PIVOT-R (train)"].get_xdata(), train["step"])
    val = pivot[pivot["val_loss"].notna()]
    assert len(val) == 2  # at step 3 and at the end (eval_every=3)
    np.testing.assert_allclose(lines["PIVOT-R (valid)"].get_ydata(), val["val_loss_act"])
    assert f"train {train['loss_act'].iloc[-1]:.2f}" in pivot_act.get_title()
    # RT-1 has no scene prediction: the L_scene panel shows PIVOT-R only, on a log scale
    assert {line.get_label() for line in scene.lines} == {"PIVOT-R (train)", "PIVOT-R (valid)"}
    assert scene.get_yscale() == "log"
    smoothed = vt.loss_curves({"pivot_r": pivot}, smooth=3).axes[0].lines[0].get_ydata()
    np.testing.assert_allclose(smoothed[2], train["loss_act"].iloc[:3].mean())


def test_loss_summary_holds_the_numbers_behind_the_curves(runs):
    pivot = vt.read_metrics(runs["pivot_r"])
    table = vt.loss_summary({"pivot_r": runs["pivot_r"], "rt1": runs["rt1"]})
    assert list(table.index) == ["PIVOT-R", "RT-1"]
    row = table.loc["PIVOT-R"]
    assert row["L_act first"] == pivot["loss_act"].dropna().iloc[0]
    assert row["L_act last"] == pivot["loss_act"].dropna().iloc[-1]
    assert row["L_scene valid last"] == pivot["val_loss_scene"].dropna().iloc[-1]
    assert row["steps"] == 6 and np.isnan(table.loc["RT-1", "L_scene first"])
    with pytest.raises(ValueError, match="at least one run"):
        vt.loss_summary({})


def test_read_metrics_and_loss_curves_refuse_missing_runs(tmp_path):
    with pytest.raises(ValueError, match="no metrics.csv"):
        vt.read_metrics(tmp_path)
    with pytest.raises(ValueError, match="at least one run"):
        vt.loss_curves({})


def test_pretrain_curves_from_a_real_pretraining_log(tmp_path):
    from pivot_r.encoders.pretrain import PretrainConfig, log_path, pretrain

    cfg = PretrainConfig(steps=3, frames=32, batch_size=16, heldout=4, warmup_steps=1, eval_every_s=0.0,
                         bank_image_size=56)
    pretrain(cfg, tmp_path / "tiny.pt", bank_path=tmp_path / "bank.h5", progress=False)
    log = pd.read_csv(log_path(tmp_path / "tiny.pt"))
    assert len(log) == 3
    fig = vt.pretrain_curves(log_path(tmp_path / "tiny.pt"))
    retrieval, keypoints, gripper = fig.axes
    np.testing.assert_allclose(retrieval.lines[0].get_ydata(), 100 * log["retrieval_top1"])
    np.testing.assert_allclose(retrieval.lines[1].get_ydata(), 100 * log["chance"])
    np.testing.assert_allclose(keypoints.lines[0].get_ydata(), log["kp_px"])
    np.testing.assert_allclose(gripper.lines[0].get_xdata(), log["train_seconds"] / 60)
    with pytest.raises(ValueError, match="no rows"):
        vt.pretrain_curves(log.iloc[:0])
    summary = vt.pretrain_summary(log_path(tmp_path / "tiny.pt"))
    grip = summary.loc["gripper position (cm)"]
    assert (grip["first"], grip["last"]) == (log["grip_cm"].iloc[0], log["grip_cm"].iloc[-1])
    assert grip["change"] == grip["last"] - grip["first"] and grip["better"] == "down"
    assert summary.loc["caption <-> frame retrieval (%)", "last"] == 100 * log["retrieval_top1"].iloc[-1]
    with pytest.raises(ValueError, match="no rows"):
        vt.pretrain_summary(log.iloc[:0])


# --------------------------------------------------------------------------------------------- probes
def test_probe_table_and_bars():
    result = {"command": "python -m pivot_r.experiments.encoder_probe", "default": "simclip",
              "encoders": {"simclip": {"target_cm": 3.5, "gripper_cm": 5.3, "frames": 600},
                           "simclip:random": {"target_cm": 12.3, "gripper_cm": 9.0, "frames": 600}}}
    table = vt.probe_table(result, "committed")
    assert list(table.index) == ["simclip", "simclip:random"]
    assert list(table.columns) == ["objects cm", "gripper cm", "held-out frames", "source"]
    assert table.loc["simclip:random", "objects cm"] == 12.3 and table.loc["simclip", "held-out frames"] == 600
    live = vt.probe_table({"encoders": {"simclip:random": {"target_cm": 15.0, "gripper_cm": 11.0, "frames": 40}}}, "live")
    fig = vt.probe_bars(pd.concat([table, live]), goal_cm=2.0)
    ax = fig.axes[0]
    heights = [p.get_height() for p in ax.patches]
    assert heights == [3.5, 12.3, 15.0, 5.3, 9.0, 11.0]  # objects bars, then gripper bars
    assert [t.get_text() for t in ax.get_xticklabels()][2] == "simclip:random\n[live]"
    goal = [line for line in ax.lines if line.get_label().startswith("goal")]
    assert len(goal) == 1 and set(goal[0].get_ydata()) == {2.0}
    with pytest.raises(ValueError, match="no encoders"):
        vt.probe_table({"encoders": {}})


# ------------------------------------------------------------------------------------------ model sizes
def test_preset_sizes_explain_the_paper_preset():
    from pivot_r.models import make_model
    from pivot_r.models.config import PRESETS

    paper = PRESETS["paper"]
    table = vt.preset_sizes({"paper": paper, "smoke": PRESETS["smoke"]}, models=("pivot_r", "rt1"))
    assert list(table.index) == [("paper", "PIVOT-R"), ("paper", "RT-1"), ("smoke", "PIVOT-R"), ("smoke", "RT-1")]
    model = make_model("pivot_r", paper, paper.token_dim, paper.text_dim)
    row = table.loc[("paper", "PIVOT-R")]
    assert row["total M"] == pytest.approx(model.num_trainable() / 1e6)
    # 15 blocks x (self- and cross-attention) x (q, k, v, out: 4 d^2 weights + 4 d biases) at d = 512: 31.5 M
    d = paper.d_model
    assert vt.attention_parameters(model) == 15 * 2 * (4 * d * d + 4 * d)
    assert row["attention M"] == pytest.approx(31.51872)
    assert row["scene module M"] + row["action module M"] < row["total M"]
    assert np.isnan(table.loc[("paper", "RT-1"), "scene module M"])
    sizes = vt.module_sizes(model)
    assert {"scene_module", "action_module", "stem", "action_queries"} <= set(sizes)
    assert sum(sizes.values()) == model.num_trainable()


# ------------------------------------------------------------------------------------------- tables
def test_main_frame_beside_the_paper_and_bars(evaluations):
    from pivot_r.evaluation.tables import main_table

    table = main_table({name: out for name, (out, _) in evaluations.items()}, "smoke", "test")
    ours = vt.main_frame(table)
    assert list(ours.index) == ["expert (privileged)", "zeros"]
    assert list(ours.columns) == ["Level 1", "Level 2", "Mean", "ms/step", "episodes/level", "privileged"]
    assert list(ours["privileged"]) == ["yes", "no"]
    expert = evaluations["expert"][1]
    assert ours.loc["expert (privileged)", "Level 2"] == expert["success"]["level_2"]
    assert ours.loc["zeros", "ms/step"] == evaluations["zeros"][1]["ms_per_step"]["policy"]["mean"]
    paper = vt.paper_frame()
    assert paper.loc["PIVOT-R", "Mean"] == 74.19 and paper.loc["Surfer", "Mean"] == 54.74
    both = vt.beside(ours, paper)
    assert list(both.columns[:2]) == [("Level 1", "ours"), ("Level 1", "paper")]
    assert list(both.index[:2]) == ["expert (privileged)", "zeros"] and "PIVOT-R" in both.index
    assert both.loc["PIVOT-R", ("Mean", "paper")] == 74.19 and np.isnan(both.loc["PIVOT-R", ("Mean", "ours")])
    fig = vt.success_bars({"ours": ours, "paper": paper.loc[["PIVOT-R"]]}, ["level_1", "level_2", "mean"])
    ax = fig.axes[0]
    assert len(ax.patches) == 3 * 3  # (2 of ours + 1 of the paper's) x 3 columns
    zeros = sum(v == 0 for v in ours.loc["zeros", ["Level 1", "Level 2", "Mean"]])
    assert sum(t.get_text() == "0" for t in ax.texts) == zeros  # empty bars are labelled
    heights = [p.get_height() for p in ax.patches]
    assert heights[:3] == [expert["success"]["level_1"], expert["success"]["level_2"], expert["success"]["mean"]]
    assert heights[6:] == [88.06, 77.55, 74.19]
    assert ax.patches[6].get_hatch() == "//" and ax.patches[0].get_hatch() is None


def test_generalization_frame_and_restricted_levels(evaluations):
    from pivot_r.evaluation.tables import generalization_table, restrict_levels

    expert = evaluations["expert"][1]
    level2 = restrict_levels(expert, [2])
    assert level2["levels"] == [2] and level2["success"] == {"level_2": expert["success"]["level_2"],
                                                             "mean": expert["success"]["level_2"]}
    with pytest.raises(ValueError, match="none of"):
        restrict_levels(expert, [4])
    table = generalization_table({"expert": {"seen": level2}}, "smoke", "test")
    frame = vt.generalization_frame(table)
    assert list(frame.columns) == ["Seen", "Mean", "ms/step", "episodes/level"]
    assert frame.loc["expert (privileged)", "Seen"] == expert["success"]["level_2"]
    paper = vt.paper_frame(vt.PAPER_GENERALIZATION)
    assert list(paper.columns) == ["Seen", "Unseen table", "Changing light", "More distractors"]
    assert vt.beside(frame, paper).loc["PIVOT-R", ("Seen", "paper")] == 69.57


def test_timing_frame_reads_the_measured_milliseconds(evaluations):
    expert, zeros = evaluations["expert"][1], evaluations["zeros"][1]
    frame = vt.timing_frame({"expert": expert, "zeros": zeros})
    assert frame.loc["expert (privileged)", "sim mean"] == expert["ms_per_step"]["sim"]["mean"]
    assert frame.loc["zeros", "policy p95"] == zeros["ms_per_step"]["policy"]["p95"]
    # the expert times its whole step but has no encoder or modules; zeros times nothing of its own
    assert np.isnan(frame.loc["expert (privileged)", "encoder mean"]) and np.isnan(frame.loc["zeros", "scene mean"])
    with pytest.raises(ValueError, match="no evaluation"):
        vt.timing_frame({})


# ------------------------------------------------------------------------------------------- failures
def test_per_skill_and_failure_tables(evaluations):
    zeros_out, zeros = evaluations["zeros"]
    records = vt.read_episodes(zeros_out)
    assert len(records) == zeros["episodes"] == 4
    skills = vt.per_skill_frame({"zeros": zeros, "expert": evaluations["expert"][1]})
    for skill, r in zeros["per_skill"].items():
        assert skills.loc[skill, ("zeros", "success %")] == r["success"]
        assert skills.loc[skill, ("zeros", "n")] == f"{r['successes']}/{r['episodes']}"
    table = vt.failure_table(records)
    failed = [r for r in records if not r["success"]]
    assert table["failures"].sum() == len(failed) and len(failed) >= 2
    counts = table.drop(columns=["failures", "plan"])
    assert (counts.sum(axis=1) == table["failures"]).all()
    assert list(counts.columns) == sorted(counts.columns, key=lambda c: int(c.split(".")[0]))
    pick = [r for r in failed if r["skill"] == "pick"]
    assert pick and all(vt.stopped_at(r) == "1/3 close to" for r in pick)  # the still arm never reaches it
    assert table.loc["pick", "1. close to"] == len(pick)
    assert table.loc["pick", "plan"] == "close to > grasp > move up"
    assert vt.failure_table([r for r in records if r["success"]]).empty
    with pytest.raises(ValueError, match="outside its plan"):
        vt.stopped_at({**pick[0], "furthest_primitive": 7})


def test_committed_results_alone_give_the_same_failure_tables(evaluations, tmp_path):
    """Episode logs are not committed: results.json keeps each episode's outcome, and the tables read it."""
    import shutil

    from pivot_r.evaluation.tables import RESULTS_NAME

    source, _ = evaluations["zeros"]
    committed = tmp_path / "committed"
    committed.mkdir()
    shutil.copy(source / RESULTS_NAME, committed / RESULTS_NAME)
    logged, kept = vt.read_episodes(source), vt.read_episodes(committed)
    assert [r["key"] for r in kept] == [r["key"] for r in logged]
    assert vt.failure_table(kept).equals(vt.failure_table(logged))
    assert vt.approach_failures(kept).equals(vt.approach_failures(logged))
    (committed / RESULTS_NAME).write_text('{"success": {}}')  # a results.json from before the outcomes
    with pytest.raises(ValueError, match="no results.json with episode outcomes"):
        vt.read_episodes(committed)


def test_approach_failures_tell_a_stall_a_freeze_and_a_wrong_turn(tmp_path):
    """The still arm fails every approach far from its target and ends still; a record that came within 1 cm
    counts as near, one whose hand is turned 90 degrees off the push's yaw as turned for another push."""
    from pivot_r.evaluation.evaluate import evaluate
    from pivot_r.expert.policy import ZeroPolicy

    out = tmp_path / "zeros"
    evaluate(ZeroPolicy, out, levels=(1,), skills=("pick", "push_front", "open_door"), episodes=3, image_size=64,
             progress=False)
    records = vt.read_episodes(out)
    table = vt.approach_failures(records)
    assert set(table.index) == {"pick", "push_front"}  # the door has no object target
    assert (table["failed at close to"] == 1).all() and (table["came within 2.5 cm"] == 0).all()
    assert (table["ended still"] == 1).all()
    column = table["turned for another push"]
    assert column["push_front"] == 0 and pd.isna(column["pick"])  # blank where the skill is no push
    front = next(r for r in records if r["skill"] == "push_front")
    assert table.loc["push_front", "closest cm"] == front["closest_cm"] > 2.5
    near = {**front, "closest_cm": 1.0, "still_steps": 0}
    turned = {**front, "final_yaw_deg": front["final_yaw_deg"] + 90}
    table = vt.approach_failures([near, turned])
    assert table.loc["push_front"].to_dict() == {
        "failed at close to": 2, "came within 2.5 cm": 1, "ended still": 1, "turned for another push": 1,
        "closest cm": (1.0 + front["closest_cm"]) / 2}
    assert vt.approach_failures([{**front, "success": True}]).empty
    # place starts with *move down* of the object in the hand: no approach, so no row, though it failed at step 0
    place = {**front, "skill": "place", "direction": None, "closest_cm": 0.3}
    assert vt.approach_failures([place]).empty
    assert list(vt.approach_failures([place, near]).index) == ["push_front"]


def test_frame_strip_renders_the_recorded_states(env):
    from pivot_r.expert.demonstrator import Expert

    env.reset(seed=2, options={"level": 1, "skill": "pick"})
    first = env.picture("overview", width=160, height=120)
    expert = Expert(env)
    expert.reset()
    qpos = [env.data.qpos.copy()]
    for _ in range(12):
        env.step(expert.act()[0])
        qpos.append(env.data.qpos.copy())
    last = env.picture("overview", width=160, height=120)
    steps, images = vt.frame_strip(env, qpos, count=3, width=160, height=120)
    assert steps == [0, 6, 12] and all(im.shape == (120, 160, 3) for im in images)
    assert np.abs(images[0].astype(int) - first).mean() < 1.0
    assert np.abs(images[-1].astype(int) - last).mean() < 1.0
    assert np.abs(images[0].astype(int) - images[-1]).mean() > 0.5  # the arm moved
    steps2, both = vt.frame_strip(env, qpos, count=3, cameras=("overview", "policy"), width=160, height=120)
    assert steps2 == steps and len(both) == 6
    np.testing.assert_array_equal(both[2], images[2])                      # overview row first ...
    assert np.abs(both[3].astype(int) - both[0]).mean() > 5                # ... then the policy camera's
    with pytest.raises(ValueError, match="count"):
        vt.frame_strip(env, qpos, count=0)
    held = qpos + [qpos[-1]] * 20                    # the arm then holds still for 20 steps
    changed, pictures = vt.frame_strip(env, held, count=4, width=160, height=120, spacing="change")
    assert changed[0] == 0 and changed[-1] == len(held) - 1 and 2 <= len(changed) <= 4
    assert sum(s > 12 for s in changed) == 1          # the still stretch appears once: as the last frame
    assert len(pictures) == len(changed)
    with pytest.raises(ValueError, match="spacing"):
        vt.frame_strip(env, qpos, count=3, spacing="motion")


def test_replay_frames_reruns_the_logged_episode(evaluations):
    from pivot_r.expert.policy import ExpertPolicy

    out, summary = evaluations["expert"]
    record = vt.read_episodes(out)[0]
    again, steps, images = vt.replay_frames(ExpertPolicy, record, image_size=64, control_hz=10.0, count=4,
                                            width=160, height=120)
    assert (again["success"], again["steps"], again["seed"]) == (record["success"], record["steps"], record["seed"])
    assert steps[0] == 0 and steps[-1] == record["steps"] and len(images) == 4


def test_shown_path_is_relative_inside_the_repository(tmp_path):
    from pivot_r.core import config

    assert str(vt.shown_path(config.ROOT / "data" / "results" / "x.json")) == "data/results/x.json"
    assert vt.shown_path(tmp_path / "x.json") == tmp_path / "x.json"  # PIVOT_R_DATA outside the repository


def test_paired_columns_read_the_tables_episode_by_episode_comparison():
    pair = {"episodes": 200, "pivot_r_only": 25, "gr1_only": 28, "p_value": 0.784}
    table = {"models": {"pivot_r": {"mean": 67.5}, "gr1": {"mean": 69.0}}, "paired_with_pivot_r": {"gr1": pair}}
    frame = vt.paired_frame(table)
    assert list(frame.index) == ["GR-1"] and frame.loc["GR-1"].to_dict() == {
        "episodes": 200, "PIVOT-R only": 25, "baseline only": 28, "p (paired)": 0.784}
    assert vt.paired_frame({"models": table["models"]}).empty
    per_variation = vt.paired_frame({"paired_with_pivot_r": {"gr1": {"seen": pair, "unseen_table": {
        "episodes": 150, "pivot_r_only": 12, "gr1_only": 25, "p_value": 0.047}}}})  # generalization.json's
    assert per_variation.index.names == ["baseline", "variation"]
    assert per_variation.loc[("GR-1", "Unseen table"), "p (paired)"] == 0.047
    record = vt.paired_frame({"paired_with_pivot_r": {"gr1": {"episodes": 600, "seed_pairs": 3, "pivot_r_only": 90,
                                                               "other_only": 40, "p_value": 1e-5}}})
    assert record.loc["GR-1", "baseline only"] == 40  # the table of record's pooled pairs


def test_seed_frame_and_dots_show_each_training_seed_and_the_interval():
    table = {"models": {"pivot_r": {"mean": 66.0, "seed_means": [67.5, 63.0, 67.5], "ci95": [59.6, 72.4]},
                        "rt1": {"mean": 37.5}}}
    frame = vt.seed_frame(table)
    assert list(frame.index) == ["PIVOT-R"]  # one seed: no row
    assert frame.loc["PIVOT-R"].tolist() == [67.5, 63.0, 67.5, 66.0, 59.6, 72.4]
    fig = vt.seed_dots(frame)
    assert len(fig.axes[0].lines) == 3
    with pytest.raises(ValueError, match="several seeds"):
        vt.seed_frame({"models": {"rt1": {"mean": 37.5}}})


def test_distinct_steps_pick_the_pictures_that_differ():
    still_then_move = [np.zeros((2, 2))] * 50 + [np.full((2, 2), 5.0 * t) for t in range(1, 11)]
    steps = vt.distinct_steps(still_then_move, 4)
    assert steps[0] == 0 and steps[-1] == 59 and len(steps) == 4
    assert all(s >= 50 for s in steps[1:])              # the still stretch is shown once, at its start
    moved_once = [np.zeros((2, 2))] * 5 + [np.full((2, 2), 9.0)] * 20
    assert vt.distinct_steps(moved_once, 6) == [0, 24]   # two different pictures: two frames, not six
    creeping = [np.full((2, 2), 0.1 * t) for t in range(10)]   # under half a grey level from one to the next
    assert len(vt.distinct_steps(creeping, 6)) < 6
    assert vt.distinct_steps([np.zeros((2, 2))] * 10, 3) == [0, 9]
    assert vt.distinct_steps([np.zeros((2, 2))], 3) == [0]
    with pytest.raises(ValueError, match="count"):
        vt.distinct_steps(still_then_move, 0)


def test_quiet_progress_switches_bars_off_inside_only(capsys):
    from tqdm import std
    from tqdm.auto import tqdm

    saved = std.tqdm.__dict__["__init__"]
    with vt.quiet_progress():
        bar = tqdm(total=3, disable=False, desc="inside")   # even a bar asked to show, as train.py's is
        bar.set_postfix(loss="1.0")                            # a refresh that ignores mininterval
        bar.update(3)
        bar.close()
    assert "inside" not in capsys.readouterr().err
    assert std.tqdm.__dict__["__init__"] is saved           # tqdm as it was afterwards
    bar = tqdm(total=1, desc="outside")
    bar.update(1)
    bar.close()
    assert "outside" in capsys.readouterr().err
