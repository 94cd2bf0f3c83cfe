"""The privileged-target ablation input (`pivot_r.privileged`): offline from stored qpos, online from the live env."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pivot_r import privileged
from pivot_r.data import _open, read_demo
from pivot_r.dataset import WaypointDataset

ENCODER = "simclip:random"


def test_offline_offsets_match_the_live_simulator_at_the_demo_start(pick_cache, fast_env):
    """The offsets come from forward kinematics on the stored qpos; replaying the demo's own scene in a live env
    must give the same vector at t = 0, and the state recorded with that qpos must be the grip site's."""
    path = pick_cache["dataset"]
    ds = WaypointDataset(path, history=3, demo_split=None, privileged_target=True)
    with _open(path) as (f, info):
        for name, meta in ds.meta.items():
            d = read_demo(path, f, name, info)
            a = d["attrs"]
            fast_env.reset(seed=int(a["seed"]), options={"level": int(a["level"]), "skill": str(a["skill"])})
            assert np.allclose(fast_env.state(), d["obs/state"][0], atol=1e-5)
            live = privileged.target_offset(fast_env, d["plan"][0].target)
            assert np.allclose(meta["target_offset"][0], live, atol=1e-5)
            off = meta["target_offset"]
            assert off.shape == (d["T"], 3)
            # pick: the gripper closes on its object, so the offset shrinks to the object's centre height
            assert np.linalg.norm(off[0]) > 0.1 and np.linalg.norm(off[-1]) < 0.03
    item = ds[4]
    assert item["target_offset"].shape == (3, 3)
    assert "target_offset" not in WaypointDataset(path, history=3, demo_split=None)[4]


@pytest.fixture(scope="module")
def privileged_ckpt(pick_cache, tmp_path_factory):
    from pivot_r import train as tr

    out = tmp_path_factory.mktemp("privileged") / "run"
    assert tr.main(["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", ENCODER, "--out", str(out),
                    "--steps", "4", "--threads", "1", "--set", "privileged_target=true"]) == 0
    return out / "last.pt"


def test_the_model_needs_the_offset_and_reads_it(privileged_ckpt):
    import torch

    from pivot_r.policy import PolicyRunner

    runner = PolicyRunner.from_checkpoint(privileged_ckpt)
    assert runner.privileged and runner.model.cfg.privileged_target
    runner.observe({"rgb": np.zeros((64, 64, 3), np.uint8), "state": np.zeros(7, np.float32),
                    "target_offset": np.zeros(3, np.float32)})
    batch = runner.batch("pick up the apple", "close to the apple")
    assert batch["state"].shape == (1, 3, 7) and batch["target_offset"].shape == (1, 3, 3)
    near = runner.model.action_logits(batch)
    far = runner.model.action_logits({**batch, "target_offset": torch.full((1, 3, 3), 0.3)})
    assert not torch.equal(near, far)
    with pytest.raises(ValueError, match="target_offset"):
        runner.model.act({k: v for k, v in batch.items() if k != "target_offset"})
    with pytest.raises(RuntimeError, match="attach"):
        runner.act({"rgb": np.zeros((64, 64, 3), np.uint8), "state": np.zeros(7, np.float32)}, "x", "close to the apple")


def test_a_privileged_checkpoint_runs_closed_loop_and_the_results_say_so(privileged_ckpt, tmp_path):
    from pivot_r import evaluate as ev

    assert ev.main(["--ckpt", str(privileged_ckpt), "--levels", "1", "--skills", "pick", "--episodes", "1",
                    "--workers", "1", "--out", str(tmp_path / "eval")]) == 0
    s = ev.load_summary(tmp_path / "eval")
    assert s["episodes"] == 1 and s["policy"]["privileged"] is True
    record = json.loads((tmp_path / "eval" / ev.LOG_NAME).read_text().splitlines()[-1])
    assert record["policy_privileged"] is True and record["steps"] > 0
