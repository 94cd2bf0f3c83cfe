"""Input sensitivity (`pivot_r.experiments.sensitivity`) of smoke policies trained on real demos and their feature cache."""
from __future__ import annotations

import json

import pytest

from pivot_r.experiments import sensitivity as sens

ENCODER = "simclip:random"


@pytest.fixture(scope="module")
def checkpoints(pick_cache, tmp_path_factory):
    """PIVOT-R trained a few smoke steps with three frames of history and with one."""
    from pivot_r.training import train as tr

    root = tmp_path_factory.mktemp("sensitivity")
    out = {}
    for history in (3, 1):
        out[history] = root / f"h{history}"
        assert tr.main(["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                        "--cache", str(pick_cache["cache"]), "--image-encoder", ENCODER, "--out", str(out[history]),
                        "--steps", "4", "--threads", "1", "--set", f"history={history}"]) == 0
    return {h: p / "last.pt" for h, p in out.items()}


def test_each_condition_changes_its_input_only(checkpoints, pick_cache):
    result = sens.sensitivity(checkpoints[3], batches=1, batch_size=16, cache=pick_cache["cache"])
    assert list(result) == list(sens.CONDITIONS + sens.WAYPOINT_CONDITIONS)  # PIVOT-R reads a predicted waypoint
    real = result["real"]
    assert all(0 <= v < 2 for v in real.values())
    assert result["other_scene"] != real and result["other_state"] != real  # (one valid demo: its prompts are alike)
    # one frame of history: freezing the history changes nothing, so the error is the real one exactly
    single = sens.sensitivity(checkpoints[1], batches=1, batch_size=16, cache=pick_cache["cache"])
    errors = {k: v for k, v in single["real"].items() if k != "waypoint_distance"}
    assert single["state_static"] == errors and single["frames_static"] == errors
    with pytest.raises(ValueError, match="unknown condition"):
        sens.perturb({}, "no_text")


def test_the_waypoint_conditions_replace_only_what_the_action_module_reads(checkpoints, pick_cache, gr1):
    result = sens.sensitivity(checkpoints[3], batches=1, batch_size=16, cache=pick_cache["cache"])
    distance = {c: result[c]["waypoint_distance"] for c in ("real", *sens.WAYPOINT_CONDITIONS)}
    assert distance["waypoint_true"] == 0.0 and all(d > 0 for c, d in distance.items() if c != "waypoint_true")
    assert "waypoint_distance" not in result["other_scene"]
    assert len({result[c]["all"] for c in ("real", *sens.WAYPOINT_CONDITIONS)}) > 1  # the action module reads F_M'
    # GR-1's actions never read the frame it predicts: no waypoint conditions for it
    assert list(sens.sensitivity(gr1, batches=1, batch_size=16, cache=pick_cache["cache"])) == list(sens.CONDITIONS)


@pytest.fixture(scope="module")
def gr1(pick_cache, tmp_path_factory):
    from pivot_r.training import train as tr

    out = tmp_path_factory.mktemp("sensitivity-gr1")
    assert tr.main(["--model", "gr1", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]), "--cache",
                    str(pick_cache["cache"]), "--image-encoder", ENCODER, "--out", str(out), "--steps", "4",
                    "--threads", "1"]) == 0
    return out / "last.pt"


def test_another_files_demos_all_of_them_but_never_the_training_file(checkpoints, pick_cache, small_dataset, tmp_path):
    result = sens.sensitivity(checkpoints[3], batches=1, batch_size=16, dataset=small_dataset,
                              cache=tmp_path / "small.cache.h5")
    assert list(result) == list(sens.CONDITIONS + sens.WAYPOINT_CONDITIONS)
    assert result["waypoint_true"]["waypoint_distance"] == 0.0 and result["real"]["waypoint_distance"] > 0
    with pytest.raises(ValueError, match="is the dataset .* was trained on"):
        sens.sensitivity(checkpoints[3], batches=1, batch_size=16, dataset=pick_cache["dataset"],
                         cache=pick_cache["cache"])


def test_command_line_prints_and_writes_the_table(checkpoints, pick_cache, tmp_path, capsys):
    out = tmp_path / "s.json"
    assert sens.main(["--ckpt", str(checkpoints[1]), "--batches", "1", "--batch-size", "8", "--cache",
                      str(pick_cache["cache"]), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "state_static" in printed and "mean |action error|" in printed
    written = json.loads(out.read_text())
    assert written["command"].startswith("python -m pivot_r.experiments.sensitivity")
    assert set(written["conditions"]) == set(sens.CONDITIONS + sens.WAYPOINT_CONDITIONS)
    assert "distance to M_t" in printed
    with pytest.raises(SystemExit) as exit_:
        sens.main(["--ckpt", str(checkpoints[1]), "--batches", "0"])
    assert exit_.value.code == 2


def test_target_inputs_move_with_the_state_and_the_prompt_they_belong_to():
    """A privileged target offset is part of the state (frozen and swapped with it); the object a perceived
    target names comes from the primitive, so it is swapped with the prompt; no other condition touches them."""
    import torch

    g = torch.Generator().manual_seed(0)
    batch = {"state": torch.randn(4, 3, 7, generator=g), "target_offset": torch.randn(4, 3, 3, generator=g),
             "target_index": torch.arange(4), "obs_tokens": torch.randn(4, 3, 49, 5, generator=g),
             "text_tokens": torch.randn(4, 6, 8, generator=g), "text_mask": torch.ones(4, 6, dtype=torch.bool)}
    other = torch.roll(torch.arange(4), 1)
    static = sens.perturb(batch, "state_static")["target_offset"]
    assert torch.equal(static, batch["target_offset"][:, -1:].expand(-1, 3, -1))
    assert torch.equal(sens.perturb(batch, "other_state")["target_offset"], batch["target_offset"][other])
    assert torch.equal(sens.perturb(batch, "other_prompt")["target_index"], other)
    for condition in sens.CONDITIONS:
        b = sens.perturb(batch, condition)
        if condition not in ("state_static", "other_state"):
            assert b["target_offset"] is batch["target_offset"], condition
        if condition != "other_prompt":
            assert b["target_index"] is batch["target_index"], condition
