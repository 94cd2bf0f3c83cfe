"""`python -m pivot_r.waypoint_use`: the action module of a real (tiny) PIVOT-R checkpoint given other features in
place of its predicted waypoint, on the held-out demo of the training tests' dataset."""
from __future__ import annotations

import json

import pytest

from pivot_r import train as tr
from pivot_r import waypoint_use as wu


def trained(data, model: str) -> str:
    out = data["root"] / f"wuse-{model}"
    if not (out / "last.pt").exists():
        assert tr.main(["--model", model, "--preset", "smoke", "--dataset", str(data["dataset"]), "--cache",
                        str(data["cache"]), "--image-encoder", "simclip:random", "--text-encoder", "minilm", "--out",
                        str(out), "--steps", "20", "--threads", "1"]) == 0
    return str(out / "last.pt")


def test_each_feature_in_place_of_the_predicted_waypoint(pick_cache, tmp_path, capsys):
    ckpt = trained(pick_cache, "pivot_r")
    out = tmp_path / "use.json"
    assert wu.main(["--ckpt", ckpt, "--cache", str(pick_cache["cache"]), "--batches", "2", "--batch-size", "8",
                    "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["samples"] == 16 and result["waypoints"] == "pac+rsc" and "--batches 2" in result["command"]
    rows = result["features"]
    assert list(rows) == list(wu.FEATURES)
    assert rows["true"]["distance"] == 0.0                      # M_t against itself
    assert all(rows[k]["distance"] > 0 for k in ("predicted", "current", "shuffled"))
    assert len({rows[k]["loss_act"] for k in rows}) > 1         # the action module reads what it is given
    assert all(0 <= row["action_l1"] <= 2 for row in rows.values())
    printed = capsys.readouterr().out
    assert "16 held-out samples" in printed and all(k in printed for k in wu.FEATURES)
    again = wu.measure(ckpt, 2, 8, cache=pick_cache["cache"], progress=False)
    assert again["features"] == rows                            # the same seed, the same samples


def test_a_model_without_a_waypoint_input_or_another_dataset_is_refused(pick_cache, small_dataset, capsys):
    assert wu.main(["--ckpt", trained(pick_cache, "gr1"), "--cache", str(pick_cache["cache"])]) == 2
    assert "no scene module whose waypoint the action module reads" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not the dataset"):
        wu.measure(trained(pick_cache, "pivot_r"), 1, 4, dataset=small_dataset, progress=False)
