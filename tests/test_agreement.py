"""On-policy agreement with the expert (pivot_r.experiments.agreement), on the two reference policies."""
from pivot_r.experiments.agreement import AgreementConfig, agreement, compare, divergence, format_summary, summarize
from pivot_r.expert.policy import ExpertPolicy, ZeroPolicy

SMALL = dict(levels=(1,), skills=("pick", "push_front"), episodes=2, image_size=64)


def test_compare_and_divergence():
    same = compare([0.5, 0, 0, 0, 0, 0, -1], [0.5, 0, 0, 0, 0, 0, -1])
    assert same == {"cos_xyz": 1.0, "l1_xyz": 0.0, "gripper_agrees": True}
    opposite = compare([-0.5, 0, 0, 0, 0, 0, 1], [0.5, 0, 0, 0, 0, 0, -1])
    assert opposite["cos_xyz"] == -1.0 and not opposite["gripper_agrees"]
    assert compare([1, 0, 0, 0, 0, 0, 0], [0.01, 0, 0, 0, 0, 0, 0])["cos_xyz"] is None   # the expert barely moves
    steps = [{"cos_xyz": c} for c in (0.9, 0.2, None, 0.1, 0.9, 0.1, 0.0, -0.5)]
    assert divergence(steps, AgreementConfig(run=3)) == 5   # 0.2, 0.1 is broken by 0.9; 0.1, 0.0, -0.5 is not
    assert divergence(steps, AgreementConfig(run=2)) == 1   # the None step is skipped, not a break


def test_the_expert_agrees_with_itself_and_zeros_do_not():
    expert = agreement(ExpertPolicy, **SMALL)
    assert all(r["success"] and r["diverged_at"] is None and r["gripper_agreement"] == 1.0 for r in expert)
    assert all(s["cos_xyz"] is None or s["cos_xyz"] > 0.999 for r in expert for s in r["per_step"])
    zeros = agreement(ZeroPolicy, **SMALL)
    assert all(not r["success"] and r["diverged_at"] is not None for r in zeros)
    assert [r["seed"] for r in zeros] == [r["seed"] for r in expert]   # the same held-out episodes
    summary = summarize(zeros)
    assert summary["pick"]["episodes"] == 1 and summary["pick"]["diverged"] == 1
    assert summarize(expert)["pick"]["first_primitive_heading_deg"] < 1.0   # the expert heads where it would
    assert all(s["first_primitive_heading_deg"] in (None, 90.0) for s in summary.values())  # zeros: cosine 0
    assert "pick" in format_summary(summary)


def test_the_training_phrasing_plays_the_same_scenes_with_other_words():
    test = agreement(ZeroPolicy, **SMALL)
    train = agreement(ZeroPolicy, **SMALL, phrasing="train")
    assert [r["seed"] for r in train] == [r["seed"] for r in test]
    pick = [(a["instruction"], b["instruction"]) for a, b in zip(test, train) if a["skill"] == "pick"]
    assert pick and all(a.startswith("grasp ") and not b.startswith("grasp ") for a, b in pick)  # level 1 templates
