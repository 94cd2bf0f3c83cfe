"""`python -m pivot_r.ablate`: one budget and the dev seeds for every variant, and a table that pairs each finished
variant with its reference."""
from __future__ import annotations

import json

from pivot_r import ablate
from pivot_r.evaluation.evaluate import evaluate
from pivot_r.expert.policy import ExpertPolicy, ZeroPolicy


def test_every_variant_runs_at_one_budget_on_the_dev_seeds(capsys):
    assert ablate.main(["--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    pipelines = [line for line in lines if "pivot_r.pipeline" in line]
    assert all("--seed-set dev" in line and f"--set steps={ablate.BUDGET_STEPS}" in line for line in pipelines)
    assert not any("test" in line.split() for line in lines) and "--seed 10000" in next(
        line for line in lines if "--executor ahe" in line)
    named = [line.split(": ", 1)[0].removeprefix("[ablate] ") for line in lines]
    apart = {v.name for v in ablate.VARIANTS if v.group in ablate.APART}
    assert named[0] == ablate.REFERENCE and apart == {"smollm", "rsc_pause"} and not apart & set(named)
    assert set(named) == {v.name for v in ablate.VARIANTS} - apart
    # a variant that only changes how the policy runs evaluates the reference's checkpoint, and trains nothing
    for v in ablate.VARIANTS:
        if v.train is None:
            assert v.run == "ablate-ref" and "train" not in " ".join(ablate.commands(v)[0])
    assert ablate.chosen("parsers")[0].name == ablate.REFERENCE
    assert [v.name for v in ablate.chosen("conditions")] == ["pac+rsc", "paper_inputs", "next_paper_inputs"]
    # the pausing expert's rsc collects demos of its own and is paired with rsc on the record's demos
    assert [v.name for v in ablate.chosen("pausing")] == ["pac+rsc", "rsc", "rsc_pause"]
    [pausing] = ablate.commands(ablate.BY_NAME["rsc_pause"])
    assert "--dataset" not in pausing and pausing[pausing.index("--expert-pause") + 1] == "0.5"
    assert pausing[pausing.index("--stages") + 1:] == ["collect", "train", "evaluate"]


def test_the_table_pairs_each_finished_variant_with_its_reference(tmp_path, monkeypatch):
    folders = {"pac+rsc": tmp_path / "ref", "next": tmp_path / "next"}
    monkeypatch.setattr(ablate, "eval_dir", lambda v: folders.get(v.name, tmp_path / "missing" / v.name))
    for name, policy in (("pac+rsc", ExpertPolicy), ("next", ZeroPolicy)):
        evaluate(policy, folders[name], levels=(1,), episodes=2, parser="oracle", workers=1, image_size=64,
                 control_hz=10.0, policy_name=name, progress=False)
    out = tmp_path / "ablations.json"
    monkeypatch.setattr(ablate, "OUT", out)
    assert ablate.main(["--tables"]) == 0
    t = json.loads(out.read_text())
    assert t["seeds"] == "dev" and t["budget_steps"] == ablate.BUDGET_STEPS and set(t["variants"]) == {"pac+rsc", "next"}
    ref, nxt = t["variants"]["pac+rsc"], t["variants"]["next"]
    assert "paired_with_reference" not in ref and nxt["reference"] == "pac+rsc" and nxt["paper_delta"] == -29.7
    pair = nxt["paired_with_reference"]
    assert pair["only_variant"] == 0 and pair["only_ref"] == round(ref["level_1"] / 50) and 0 < pair["p_value"] <= 1
    assert nxt["delta"] == nxt["mean"] - ref["mean"] and "interval" in t["not_finished"]


def test_the_wilson_interval_stays_inside_0_and_100():
    from pivot_r.viz.ablations import wilson

    lo, hi = wilson(0, 4)
    assert lo == 0 and 48 < hi < 50            # no success in 4 is still compatible with about half
    lo, hi = wilson(50, 100)
    assert abs(lo - 40.4) < 0.1 and abs(hi - 59.6) < 0.1
    assert wilson(200, 200)[1] <= 100
