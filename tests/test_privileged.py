"""The privileged-target ablation input (`pivot_r.inputs.privileged`): offline from stored qpos, online from the live env."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pivot_r.inputs import privileged
from pivot_r.dataset.hdf5 import _open, read_demo
from pivot_r.training.samples import WaypointDataset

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
    from pivot_r.training import train as tr

    out = tmp_path_factory.mktemp("privileged") / "run"
    assert tr.main(["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", ENCODER, "--out", str(out),
                    "--steps", "4", "--threads", "1", "--set", "privileged_target=true"]) == 0
    return out / "last.pt"


def test_the_model_needs_the_offset_and_reads_it(privileged_ckpt):
    import torch

    from pivot_r.evaluation.policy import PolicyRunner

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
    from pivot_r.evaluation.log import LOG_NAME
    from pivot_r.evaluation.tables import load_summary

    assert ev.main(["--ckpt", str(privileged_ckpt), "--levels", "1", "--skills", "pick", "--episodes", "1",
                    "--workers", "1", "--out", str(tmp_path / "eval")]) == 0
    s = load_summary(tmp_path / "eval")
    assert s["episodes"] == 1 and s["policy"]["privileged"] is True
    record = json.loads((tmp_path / "eval" / LOG_NAME).read_text().splitlines()[-1])
    assert record["policy_privileged"] is True and record["steps"] > 0


def test_the_perceived_target_reads_the_named_objects_keypoint(pick_cache):
    """The perceived offset's parts: the object a primitive names, its keypoint channels, the fitted maps."""
    import torch

    from pivot_r.inputs import perceived as localiser
    from pivot_r.encoders import make_image_encoder
    from pivot_r.encoders.cache import open_cache

    assert localiser.target_index("close to the cola can") == localiser.OBJECTS.index("cola can")
    assert localiser.target_index("open the door") == -1 and localiser.target_index("") == -1
    K = len(localiser.KEYPOINTS)
    tokens = torch.zeros(2, 3, 49, 10 + 3 * K)
    tokens[1, :, :, 10 + 2 * 4: 10 + 2 * 4 + 2] = torch.tensor([0.25, -0.5])  # object 4's (u, v) in every token
    assert torch.equal(localiser.keypoint_uv(tokens, torch.tensor([0, 4]))[1], torch.tensor([[0.25, -0.5]] * 3))
    # a map that reads xyz = (u, v, 1): the offset is that minus the gripper, and zero for a door primitive
    coef = torch.zeros(len(localiser.OBJECTS), localiser.FEATURES, 3)
    coef[:, 1, 0] = coef[:, 2, 1] = coef[:, 0, 2] = 1.0
    grip = torch.full((2, 3, 3), 0.1)
    off = localiser.perceived_offset(tokens, torch.tensor([-1, 4]), grip, coef)
    assert torch.equal(off[0], torch.zeros(3, 3)) and torch.allclose(off[1], torch.tensor([[0.15, -0.6, 0.9]] * 3))
    # fitted on real demos: SimCLIP at random init sees nothing, but the fit runs and reports held-out frames
    frames = open_cache(pick_cache["dataset"], make_image_encoder(ENCODER), pick_cache["cache"], progress=False)
    ds = WaypointDataset(pick_cache["dataset"], demo_split=None)
    names = list(ds.meta)
    maps, report = localiser.fit_on_demos(pick_cache["dataset"], names[:2], names[2:], frames)
    assert maps.shape == (len(localiser.OBJECTS), localiser.FEATURES, 3) and np.isfinite(maps).all()
    assert report["valid_frames"] > 0 and report["median_cm"] > 0


def test_a_perceived_target_model_trains_and_is_not_privileged(pick_cache, tmp_path, capsys):
    from pivot_r.inputs import perceived as localiser
    from pivot_r.training import train as tr
    from pivot_r.evaluation.policy import PolicyRunner

    out = tmp_path / "run"
    assert tr.main(["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", ENCODER, "--out", str(out),
                    "--steps", "3", "--threads", "1", "--set", "perceived_target=true"]) == 0
    assert "localiser" in json.loads((out / "metrics.json").read_text())["run"]
    runner = PolicyRunner.from_checkpoint(out / "last.pt")
    assert not runner.privileged and runner.model.stem.localiser_maps.abs().sum() > 0
    runner.observe({"rgb": np.zeros((64, 64, 3), np.uint8), "state": np.zeros(7, np.float32)})
    assert runner.batch("x", "close to the apple")["target_index"].tolist() == [localiser.OBJECTS.index("apple")]
    with pytest.raises(SystemExit) as exit_:  # one line, as every bad setting
        tr.main(["--model", "pivot_r", "--preset", "smoke", "--dry-run", "--set", "perceived_target=true",
                 "--set", "privileged_target=true"])
    assert exit_.value.code == 2 and "choose one" in capsys.readouterr().err


def test_perceived_objects_place_every_object_in_view_and_zero_the_rest():
    """Every catalogue object's offset from the gripper through the same maps, kept only where it is in view."""
    import torch

    from pivot_r.inputs import perceived as localiser

    K, n = len(localiser.KEYPOINTS), len(localiser.OBJECTS)
    tokens = torch.zeros(1, 2, 49, 10 + 3 * K)
    tokens[0, :, :, 10 + 2 * 4: 10 + 2 * 4 + 2] = torch.tensor([0.25, -0.5])  # object 4 at (0.25, -0.5)...
    tokens[0, :, :, 10 + 2 * K + 4] = 0.9                                     # ...and in view
    tokens[0, :, :, 10 + 2 * 7: 10 + 2 * 7 + 2] = torch.tensor([0.5, 0.5])    # object 7 located, but not in view
    tokens[0, :, :, 10 + 2 * K + 7] = 0.2
    coef = torch.zeros(n, localiser.FEATURES, 3)
    coef[:, 1, 0] = coef[:, 2, 1] = coef[:, 0, 2] = 1.0                       # xyz = (u, v, 1)
    seen = localiser.perceived_objects(tokens, torch.full((1, 2, 3), 0.1), coef)
    assert seen.shape == (1, 2, n, 4)
    assert torch.allclose(seen[0, :, 4], torch.tensor([[0.15, -0.6, 0.9, 0.9]] * 2))
    assert torch.equal(seen[0, :, 7, :3], torch.zeros(2, 3)) and torch.allclose(seen[0, :, 7, 3], torch.tensor(0.2))
    # object 4's entry is the perceived target's offset when a primitive names it
    off = localiser.perceived_offset(tokens, torch.tensor([4]), torch.full((1, 2, 3), 0.1), coef)
    assert torch.allclose(seen[0, :, 4, :3], off[0])


def test_a_baseline_with_perceived_objects_trains_and_reads_them(pick_cache, tmp_path):
    """GR-1 without the primitive's choice of target: its state reads every object, and no target index."""
    import torch

    from pivot_r.inputs import perceived as localiser
    from pivot_r.training import train as tr
    from pivot_r.evaluation.policy import PolicyRunner

    out = tmp_path / "run"
    assert tr.main(["--model", "gr1", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", ENCODER, "--out", str(out),
                    "--steps", "3", "--threads", "1", "--set", "perceived_objects=true"]) == 0
    runner = PolicyRunner.from_checkpoint(out / "last.pt")
    assert runner.model.cfg.perceived_objects and not runner.model.cfg.perceived_target
    assert runner.model.stem.localiser_maps.abs().sum() > 0
    runner.observe({"rgb": np.zeros((64, 64, 3), np.uint8), "state": np.zeros(7, np.float32)})
    batch = runner.batch("pick up the apple", "close to the apple")
    assert "target_index" not in batch
    # the state token reads the frames' keypoint channels (without perceived_objects it reads only S_t)
    moved = batch["obs_tokens"].clone()
    moved[..., -3 * len(localiser.KEYPOINTS):] = 0.75     # every keypoint elsewhere, every object in view
    with torch.no_grad():
        assert not torch.allclose(runner.model.stem.state(batch), runner.model.stem.state({**batch, "obs_tokens": moved}))
