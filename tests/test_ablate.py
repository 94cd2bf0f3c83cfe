"""`python -m pivot_r.ablate`: one budget and the dev seeds for every variant, and a table that pairs each finished
variant with its reference."""
from __future__ import annotations

import json

import pytest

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
            assert v.run() == "ablate-ref" and "train" not in " ".join(ablate.commands(v)[0])
    assert ablate.chosen("parsers")[0].name == ablate.REFERENCE
    assert [v.name for v in ablate.chosen("conditions")] == ["pac+rsc", "paper_inputs", "next_paper_inputs",
                                                            "final_paper_inputs"]
    # the pausing expert's rsc collects demos of its own and is paired with rsc on the record's demos
    assert [v.name for v in ablate.chosen("pausing")] == ["pac+rsc", "rsc", "rsc_pause"]
    [pausing] = ablate.commands(ablate.BY_NAME["rsc_pause"])
    assert "--dataset" not in pausing and pausing[pausing.index("--expert-pause") + 1] == "0.5"
    assert pausing[pausing.index("--stages") + 1:] == ["collect", "train", "evaluate"]


def test_at_the_records_budget_the_reference_is_the_record_run_and_variants_run_apart(capsys):
    """--steps 5000: the reference is the record's seed-0 PIVOT-R (the main run: no --name, no budget of its own,
    its own dev evaluation), each chosen variant a run of its own; a variant that does not exist is refused."""
    assert ablate.RECORD_STEPS == 5000
    assert ablate.main(["--dry-run", "--steps", "5000", "--variants", "final"]) == 0
    ref, final = [line.split(": ", 1) for line in capsys.readouterr().out.splitlines()]
    assert ref[0].endswith("pac+rsc") and "--name" not in ref[1] and "steps=" not in ref[1]
    assert "--name ablate5000-final" in final[1] and "steps=" not in final[1] and "--waypoints final" in final[1]
    assert ablate.eval_dir(ablate.BY_NAME["pac+rsc"], 5000).parts[-4:] == ("eval", "cpu", "pivot_r-oracle", "seen")
    assert ablate.out_path(5000).name == "ablations_5000.json" and ablate.out_path() == ablate.OUT
    assert ablate.main(["--dry-run", "--steps", "3000", "--variants", "next"]) == 0
    assert all("--set steps=3000" in line and "--name ablate3000-" in line
               for line in capsys.readouterr().out.splitlines())
    with pytest.raises(SystemExit):
        ablate.main(["--dry-run", "--variants", "nope"])


def test_the_table_pairs_each_finished_variant_with_its_reference(tmp_path, monkeypatch):
    folders = {"pac+rsc": tmp_path / "ref", "next": tmp_path / "next"}
    monkeypatch.setattr(ablate, "eval_dir", lambda v, steps=2000: folders.get(v.name, tmp_path / "missing" / v.name))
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
    assert ref["training_data"] is None and t["training_data"] == []  # the expert was trained on no demos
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


def test_a_finished_variant_is_not_run_again_but_the_reference_is_when_a_variant_needs_its_checkpoint(capsys):
    """A fresh clone holds the committed results.json, not the checkpoints: a finished variant is skipped, and the
    reference is trained again only when a variant still to run evaluates the reference's checkpoint."""
    rows = ablate.chosen("conditions")
    done = {"pac+rsc": {}, "paper_inputs": {}, "next_paper_inputs": {}}
    assert [v.name for v in ablate.to_run(rows, done)] == ["final_paper_inputs"]
    assert "not run again: pac+rsc, paper_inputs, next_paper_inputs" in capsys.readouterr().out
    parsers = ablate.chosen("parsers")
    assert [v.name for v in ablate.to_run(parsers, {"pac+rsc": {}, "grounded": {}})] == ["pac+rsc", "perceived"]
    assert ablate.to_run(parsers, {v.name: {} for v in parsers}) == []
