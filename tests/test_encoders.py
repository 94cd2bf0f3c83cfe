"""Frozen encoders, frame banks, the feature cache, SimCLIP pretraining and the position probe (issue 7)."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from pivot_r.dataset.hdf5 import DatasetError
from pivot_r.encoders import frames as fb
from pivot_r.encoders import make_image_encoder, make_text_encoder


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """One torch thread: on a machine whose two cores other jobs keep busy, two threads run 10x slower."""
    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(saved)


@pytest.fixture(scope="module")
def simclip_random():
    return make_image_encoder("simclip:random")


@pytest.fixture(scope="module")
def tiny_bank(tmp_path_factory):
    cfg = fb.BankConfig(frames=24, seed=5, purpose="test", image_size=112, random_steps=16)
    return fb.build_bank(cfg, tmp_path_factory.mktemp("banks") / "tiny.h5", progress=False)


def _frames(n=2, size=64, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8))


# ------------------------------------------------------------------------------------------ image encoders
def test_simclip_config_is_registered_with_open_clip():
    import open_clip

    from pivot_r.encoders import simclip

    simclip.register()
    assert {"SimCLIP", "SimCLIP-L6"} <= set(open_clip.list_models())
    model = open_clip.create_model("SimCLIP", pretrained=None)
    assert model.visual.grid_size == (7, 7)            # 49 patch tokens, as ViT-B/32 at 224 px
    assert model.visual.pool_type == "avg"             # mean-pooled embedding (docs/design.md §4)


def test_simclip_random_shapes_frozen_and_seeded(simclip_random):
    enc = simclip_random
    assert (enc.name, enc.checkpoint, enc.num_tokens) == ("simclip:random", "random:0", 49)
    out = enc(_frames(3))
    assert out.shape == (3, 49, enc.dim) and out.dtype == torch.float32 and not out.requires_grad
    assert all(not p.requires_grad for p in enc.parameters())
    enc.train()
    assert not enc.training and not enc.model.training  # frozen encoders stay in eval mode
    np.testing.assert_allclose(enc.encode_numpy(_frames(3).numpy(), batch_size=2), out.numpy(), rtol=1e-5, atol=1e-5)
    # any input size: 224-px frames are resized like 64-px ones
    assert enc(_frames(1, 224)).shape == (1, 49, enc.dim)
    again = make_image_encoder("simclip:random")
    other = make_image_encoder("simclip:random:1")
    assert torch.equal(again(_frames(2)), enc(_frames(2)))
    assert other.checkpoint == "random:1" and not torch.allclose(other(_frames(2)), enc(_frames(2)))


def test_image_encoder_refuses_bad_input_and_specs(simclip_random):
    with pytest.raises(ValueError, match="uint8"):
        simclip_random(torch.zeros(1, 64, 64, 3))
    with pytest.raises(ValueError, match="uint8"):
        simclip_random(torch.zeros(1, 3, 64, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="unknown image encoder"):
        make_image_encoder("resnet")
    with pytest.raises(ValueError, match="unsupported open_clip architecture"):
        make_image_encoder("openclip:ViT-L-14:random")
    with pytest.raises(FileNotFoundError, match="pivot_r.encoders.pretrain"):
        make_image_encoder("simclip:/nonexistent/simclip.pt")
    with pytest.raises(FileNotFoundError, match="not in the local cache"):  # a tag is looked up, never downloaded
        make_image_encoder("openclip:ViT-B-32:laion2b_s34b_b79k")


def test_openclip_vit_b32_loads_weights_from_a_file(tmp_path):
    import open_clip

    torch.manual_seed(3)
    model = open_clip.create_model("ViT-B-32", pretrained=None)
    path = tmp_path / "vit_b32_random.pt"
    torch.save(model.state_dict(), path)
    enc = make_image_encoder(f"openclip:ViT-B-32:{path}")
    assert enc.checkpoint == hashlib.sha256(path.read_bytes()).hexdigest()
    assert torch.equal(enc.visual.conv1.weight, model.visual.conv1.weight)  # the file's weights, not a fresh init
    assert all(not p.requires_grad for p in enc.parameters())
    out = enc(_frames(1, 96))
    assert out.shape == (1, 49, 768) and enc.dim == 768
    text = make_text_encoder(f"openclip-text:ViT-B-32:{path}")
    tokens, mask = text.encode(["pick up the red can", "open the door"])
    assert text.dim == 512 and tokens.shape[0] == 2 and tokens.shape[2] == 512
    # start token, the words, end token: "pick up the red can" is 5 words
    assert mask.sum(dim=1).tolist() == [7, 5] and tokens.shape[1] == 7
    assert torch.all(tokens[1, 5:] == 0)


# ------------------------------------------------------------------------------------------- text encoder
def test_minilm_tokens_mask_and_memo():
    text = make_text_encoder("minilm")
    assert (text.name, text.dim) == ("minilm", 384) and len(text.checkpoint) == 64
    assert all(not p.requires_grad for p in text.parameters())
    long = " ".join(["pick up the red can"] * 40)
    tokens, mask = text.encode(["pick up the red can", "open", long])
    assert tokens.shape == (3, text.max_tokens, 384) and mask.dtype == torch.bool
    assert mask[2].all() and 3 <= mask[1].sum() < mask[0].sum() < text.max_tokens
    assert torch.all(tokens[~mask] == 0) and torch.all(tokens[mask].abs().sum(-1) > 0)
    memo = len(text._memo)
    again, mask2 = text.encode(["open", "pick up the red can"])
    assert len(text._memo) == memo == 3                          # nothing new was encoded
    assert torch.equal(again[1, :mask2[1].sum()], tokens[0, :mask[0].sum()])
    with pytest.raises(ValueError):
        text.encode("not a list")
    with pytest.raises(ValueError, match="unknown text encoder"):
        make_text_encoder("bert")


def test_minilm_loads_without_a_progress_bar_and_leaves_the_setting_alone(capfd):
    from transformers.utils import logging as hf_logging

    from pivot_r.encoders.text import MiniLMTextEncoder

    assert hf_logging.is_progress_bar_enabled()
    MiniLMTextEncoder()
    assert "Loading weights" not in capfd.readouterr().err
    assert hf_logging.is_progress_bar_enabled()


# ----------------------------------------------------------------------------------------------- frame bank
def test_frame_bank_labels_agree_with_the_images(tiny_bank):
    bank = fb.load_bank(tiny_bank)
    n = len(bank)
    assert n >= 24 and bank.rgb.shape == (n, 112, 112, 3)
    np.testing.assert_allclose(bank.coverage.astype(np.float32).sum(-1), 1.0, atol=0.01)
    assert bank.kp_present[:, -2:].all()  # the gripper and its table point exist in every frame
    rows, cols = np.divmod(np.arange(49), 7)
    checked = 0
    for i in range(n):
        for k, name in enumerate(fb.OBJECTS):
            cov = bank.coverage[i, :, k].astype(np.float64)
            assert bank.kp_present[i, k] == np.isfinite(bank.positions[i, k]).all()
            if cov.sum() > 0.3:  # well visible: its keypoint lies where its pixels are
                centre = np.array([(cols + 0.5) @ cov, (rows + 0.5) @ cov]) / cov.sum() / 7
                assert np.abs(centre - bank.keypoints[i, k]).max() < 1.5 / 7, (i, name)
                assert name in bank.captions[i]
                checked += 1
            if not bank.kp_present[i, k]:
                assert cov.sum() == 0 and name not in bank.captions[i]
    assert checked > 5
    assert all(c.endswith(".") and "gripper" in c for c in bank.captions)


def test_frame_bank_is_seeded_and_resumes(tmp_path, tiny_bank, monkeypatch):
    cfg = fb.BankConfig(frames=24, seed=5, purpose="test", image_size=112, random_steps=16)
    calls = {"n": 0}
    real = fb.episode_frames

    def interrupted(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt  # killed while rendering the second episode
        return real(*args, **kwargs)

    path = tmp_path / "resumed.h5"
    monkeypatch.setattr(fb, "episode_frames", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fb.build_bank(cfg, path, progress=False)
    assert not path.exists() and path.with_name(f".{path.name}.partial").exists()
    monkeypatch.setattr(fb, "episode_frames", real)
    fb.build_bank(cfg, path, progress=False)
    a, b = fb.load_bank(path), fb.load_bank(tiny_bank)
    assert np.array_equal(a.rgb, b.rgb) and a.captions == b.captions and np.array_equal(a.episode, b.episode)
    with pytest.raises(fb.BankError, match="rendered with"):
        fb.build_bank(fb.BankConfig(frames=30, seed=5, purpose="test", image_size=112), path, progress=False)
    with pytest.raises(ValueError, match="purpose"):
        fb.BankConfig(purpose="nope")


def test_frame_bank_is_the_same_with_two_rendering_processes(tmp_path, tiny_bank):
    cfg = fb.BankConfig(frames=24, seed=5, purpose="test", image_size=112, random_steps=16)
    a, b = fb.load_bank(fb.build_bank(cfg, tmp_path / "two.h5", progress=False, workers=2)), fb.load_bank(tiny_bank)
    assert np.array_equal(a.rgb, b.rgb) and a.captions == b.captions and np.array_equal(a.episode, b.episode)


# ---------------------------------------------------------------------------------------------- the cache
def test_cache_round_trip_into_waypoint_dataset(small_dataset, simclip_random, tmp_path):
    from pivot_r.dataset.frame_source import HDF5Frames
    from pivot_r.training.samples import WaypointDataset
    from pivot_r.encoders.cache import CachedFrames, build_cache, content_id_of, open_cache

    enc = simclip_random
    path = build_cache(small_dataset, enc, tmp_path / "c.h5", batch_size=16, progress=False)
    cid = content_id_of(small_dataset)
    cached = CachedFrames(path, cid, enc.name, enc.checkpoint)
    pixels = HDF5Frames(small_dataset)
    want = enc.encode_numpy(pixels.read("demo_0", np.array([0, 2, 5])))
    got = cached.read("demo_0", [5, 0, 2, 2])
    assert got.dtype == np.float16 and got.shape == (4, 49, enc.dim)
    np.testing.assert_allclose(got[[1, 2, 0]].astype(np.float32), want, rtol=1e-2, atol=1e-2)
    ds = WaypointDataset(small_dataset, history=3, demo_split=None, frames=cached)
    item = ds[4]
    assert item["rgb"].shape == (3, 49, enc.dim) and item["rgb"].dtype == torch.float16
    assert item["waypoint_rgb"].shape == (49, enc.dim)
    np.testing.assert_array_equal(item["rgb"].numpy(), cached.read(item["demo"], item["history_index"].numpy()))
    np.testing.assert_array_equal(item["waypoint_rgb"].numpy(), cached.read(item["demo"], [item["waypoint_index"]])[0])
    with pytest.raises(IndexError):
        cached.read("demo_0", [10_000])
    # a second build finds the cache current and leaves it alone; open_cache returns a reader of it
    mtime = path.stat().st_mtime_ns
    reader = open_cache(small_dataset, enc, out_path=path, progress=False)
    assert path.stat().st_mtime_ns == mtime and reader.read("demo_0", [0]).shape == (1, 49, enc.dim)


def test_cache_refuses_stale_and_resumes(small_dataset, simclip_random, tmp_path):
    from pivot_r.encoders.cache import CachedFrames, build_cache, content_id_of

    from pivot_r.dataset.hdf5 import demo_names, load_demo, open_dataset

    enc = simclip_random
    cid = content_id_of(small_dataset)
    with open_dataset(small_dataset) as f:
        names = demo_names(f)
    lengths = [len(load_demo(small_dataset, n)["obs/rgb"]) for n in names]
    path = tmp_path / "c.h5"
    real = enc.encode_numpy
    counted = {"frames": 0}

    def counting(rgb, batch_size=64):  # the real encoder, with a frame count
        counted["frames"] += len(rgb)
        return real(rgb, batch_size)

    enc.encode_numpy = counting
    try:
        build_cache(small_dataset, enc, path, progress=False, max_demos=1)  # interrupted after one demo
        assert not path.exists() and path.with_name(f".{path.name}.partial").exists()
        assert counted["frames"] == lengths[0]
        build_cache(small_dataset, enc, path, progress=False)
        assert counted["frames"] == sum(lengths)  # the other demos, and demo_0 only once
    finally:
        del enc.encode_numpy
    fresh = build_cache(small_dataset, enc, tmp_path / "fresh.h5", progress=False)
    a, b = CachedFrames(path, cid, enc.name, enc.checkpoint), CachedFrames(fresh, cid, enc.name, enc.checkpoint)
    np.testing.assert_array_equal(a.read("demo_1", range(lengths[1])), b.read("demo_1", range(lengths[1])))
    for wrong in ({"encoder_name": "simclip"}, {"checkpoint": "random:1"}, {"dataset_content_id": "0" * 32}):
        kwargs = {"dataset_content_id": cid, "encoder_name": enc.name, "checkpoint": enc.checkpoint, **wrong}
        with pytest.raises(DatasetError, match="stale"):
            CachedFrames(path, **kwargs)
    with pytest.raises(DatasetError, match="no such feature cache"):
        CachedFrames(tmp_path / "missing.h5", cid, enc.name, enc.checkpoint)


# ---------------------------------------------------------------------------------------------- pretraining
def test_tiny_pretrain_lowers_its_loss_and_resumes_exactly(tmp_path):
    from pivot_r.encoders import pretrain as pt
    from pivot_r.encoders.simclip import SimCLIP, load_checkpoint

    cfg = pt.PretrainConfig(frames=40, seed=5, batch_size=8, steps=24, heldout=4, warmup_steps=4, lr=2e-3,
                            eval_every_s=1e9, bank_image_size=112)
    one = pt.pretrain(cfg, tmp_path / "a.pt", bank_path=tmp_path / "bank.h5", progress=False)
    assert one["steps"] == 24 and not one["stopped_early"] and 0 <= one["retrieval_top1"] <= 1
    trained, info = load_checkpoint(tmp_path / "a.pt")
    assert info["steps"] == 24
    fresh = SimCLIP("SimCLIP", seed=5)
    fresh.mean_image.copy_(trained.mean_image)
    fresh.pixel_std.copy_(trained.pixel_std)
    bank = fb.load_bank(tmp_path / "bank.h5", size=112)
    targets = pt.Targets(bank, trained.tokenizer)
    idx = torch.arange(16)
    x = torch.from_numpy(bank.rgb[:16]).permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        before = pt.total(pt.losses(fresh, x, targets.batch(idx)), cfg.weights).item()
        after = pt.total(pt.losses(trained, x, targets.batch(idx)), cfg.weights).item()
    assert after < 0.8 * before, (before, after)
    # stopped after 10 steps and resumed: the same weights as the uninterrupted run
    part = pt.pretrain(cfg, tmp_path / "b.pt", bank_path=tmp_path / "bank.h5", progress=False, session_steps=10)
    assert part["steps"] == 10 and part["stopped_early"]
    pt.pretrain(cfg, tmp_path / "b.pt", resume=True, bank_path=tmp_path / "bank.h5", progress=False)
    resumed, _ = load_checkpoint(tmp_path / "b.pt")
    for (k, v), w in zip(trained.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(v, w), k
    # a finished run resumed again must not rewrite its file
    before = (tmp_path / "b.pt").read_bytes()
    pt.pretrain(cfg, tmp_path / "b.pt", resume=True, bank_path=tmp_path / "bank.h5", progress=False)
    assert (tmp_path / "b.pt").read_bytes() == before
    with pytest.raises(ValueError, match="other settings"):
        pt.pretrain(pt.PretrainConfig(**{**cfg.__dict__, "lr": 1e-3}), tmp_path / "b.pt", resume=True,
                    bank_path=tmp_path / "bank.h5", progress=False)
    # the encoder's identity is its image side's digest: the same for the resumed run, whose weights are the same
    from pivot_r.encoders.simclip import image_digest

    enc = make_image_encoder(f"simclip:{tmp_path / 'a.pt'}")
    assert enc.checkpoint == image_digest(trained) == make_image_encoder(f"simclip:{tmp_path / 'b.pt'}").checkpoint
    assert enc(_frames(1)).shape == (1, 49, enc.dim)


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_killed_pretraining_saves_and_exits_non_zero(tmp_path, sig):
    """So that `pretrain && train` (the pipeline) never trains a policy on a half-pretrained encoder."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "enc.pt"
    cmd = [sys.executable, "-m", "pivot_r.encoders.pretrain", "--steps", "100000", "--frames", "24", "--batch-size",
           "8", "--heldout", "4", "--eval-every", "0.5", "--bank", str(tmp_path / "bank.h5"), "--bank-image-size", "112",
           "--threads", "1", "--out", str(out)]
    # started the way the pipeline's background runs are: SIGINT ignored until the process handles it itself
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    log = out.with_name("enc.log.csv")
    deadline = time.time() + 180
    while not (log.exists() and log.read_text().count("\n") >= 2) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.2)  # until training has logged a step
    proc.send_signal(getattr(signal, sig))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "stopped early: --resume continues" in stdout and out.exists()
    assert out.with_name("enc.resume.pt").exists()


# ---------------------------------------------------------------------------------------------------- probe
def test_ridge_probe_beats_the_mean_on_a_learnable_target():
    from pivot_r.experiments.encoder_probe import KernelRidge

    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 60))
    w = rng.normal(size=(60, 2)) * 0.01
    y = x @ w + 0.3 + rng.normal(scale=0.002, size=(300, 2))  # a linear read-out of the features, a little noise
    train, test = np.arange(200), np.arange(200, 300)
    ridge = KernelRidge(x[train], x[test])
    pred, fit, lam = ridge.fit_predict(train, y[train], np.arange(100), np.arange(200) // 10, rng)
    err = np.linalg.norm(pred - y[test], axis=1).mean()
    mean_err = np.linalg.norm(y[train].mean(0) - y[test], axis=1).mean()
    assert err < 0.1 * mean_err, (err, mean_err, lam)
    # pure noise cannot be learnt: the probe is no better than the mean there
    noise = rng.normal(size=(300, 2))
    pred, _, _ = KernelRidge(x[train], x[test]).fit_predict(train, noise[train], np.arange(100), np.arange(200) // 10, rng)
    assert np.linalg.norm(pred - noise[test], axis=1).mean() > 0.9 * np.linalg.norm(noise[test], axis=1).mean()


def test_probe_command_writes_the_issue_format(tmp_path):
    import json

    from pivot_r.experiments import encoder_probe as probe

    out = tmp_path / "probe.json"
    assert probe.main(["--encoders", "simclip:random", "--train-frames", "40", "--test-frames", "20",
                       "--image-size", "112", "--banks", str(tmp_path), "--out", str(out), "--threads", "1"]) == 0
    result = json.loads(out.read_text())
    assert set(result) == {"command", "default", "encoders"} and result["default"] == "simclip"
    r = result["encoders"]["simclip:random"]
    assert set(r) == {"target_cm", "gripper_cm", "frames"} and r["frames"] >= 20
    assert 0 < r["target_cm"] < 100 and 0 < r["gripper_cm"] < 100
    details = json.loads((tmp_path / "probe_details.json").read_text())
    assert details["encoders"]["simclip:random"]["objects"]
    objects = details["encoders"]["simclip:random"]["objects"].values()
    shares = [o["within_grasp_tolerance"] for o in objects]
    assert all(0 <= x <= 1 for x in shares)
    assert details["encoders"]["simclip:random"]["within_grasp_tolerance"] == float(np.median(shares))
    with pytest.raises(SystemExit):  # a committed result is not overwritten without --force
        probe.main(["--out", "README.md"])


def test_the_cpu_and_smoke_presets_expect_simclips_token_width():
    """The presets size `--dry-run` models by SimCLIP's token width; it must be the encoder's real one."""
    from pivot_r.encoders import make_image_encoder
    from pivot_r.models.config import PRESETS

    width = make_image_encoder("simclip:random").dim
    assert PRESETS["cpu"].token_dim == PRESETS["smoke"].token_dim == width
