"""`python -m pivot_r.train` on a tiny real MiniWave dataset: losses fall, checkpoints load with
weights_only=True and drive the policy runner, --resume is bit-exact, torchrun with 2 gloo processes works.

One dataset (3 level-1 pick demos at 64 px) and one feature cache (SimCLIP at random init: the machinery is
under test here, not the encoder) serve every test; each training run is a few smoke-preset steps.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pivot_r.training import train as tr
from pivot_r.training.settings import parse_setting
from pivot_r.models import MODELS, make_model
from pivot_r.models.config import PRESETS

ENCODER = "simclip:random"
CHECKPOINT_KEYS = {"model", "preset", "model_state", "tokenizer", "image_encoder", "text_encoder", "waypoints",
                   "history", "control_hz", "dataset", "step", "optimizer", "rng"}


@pytest.fixture(scope="module")
def data(pick_cache):
    return pick_cache


def args_for(data, out: Path, *extra: str, model: str = "pivot_r", steps: int = 4) -> list[str]:
    return ["--model", model, "--preset", "smoke", "--dataset", str(data["dataset"]), "--cache", str(data["cache"]),
            "--image-encoder", ENCODER, "--text-encoder", "minilm", "--out", str(out), "--steps", str(steps),
            "--threads", "1", *extra]


def rows(out: Path) -> list[dict]:
    return json.loads((out / "metrics.json").read_text())["history"]


def test_dry_run_prints_the_paper_size_last_without_data_or_weights():
    r = subprocess.run([sys.executable, "-m", "pivot_r.train", "--preset", "paper", "--dry-run"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("trainable_params=")
    n = int(last.split("=")[1])
    paper = PRESETS["paper"]
    assert n == make_model("pivot_r", paper, paper.token_dim, paper.text_dim).num_trainable()
    assert 25e6 < n < 40e6  # the paper: 30 M
    assert "scene_module" in r.stdout and "action_module" in r.stdout


def test_preset_fields_can_be_overridden_for_ablations(capsys):
    def size(*extra):
        assert tr.main(["--preset", "cpu", "--dry-run", *extra]) == 0
        return int(capsys.readouterr().out.strip().splitlines()[-1].split("=")[1])

    base = size()
    assert size("--set", "action_layers=4") > base
    assert parse_setting(PRESETS["cpu"], "scene_residual=false") == ("scene_residual", False)
    assert parse_setting(PRESETS["cpu"], "use_primitive=none") == ("use_primitive", None)
    with pytest.raises(ValueError, match="KEY one of: scene_layers"):
        parse_setting(PRESETS["cpu"], "layers=3")
    with pytest.raises(ValueError, match="needs a int"):
        parse_setting(PRESETS["cpu"], "action_layers=two")


def test_training_lowers_both_losses_and_writes_metrics_and_a_weights_only_checkpoint(data):
    out = data["root"] / "pivot"
    assert tr.main(args_for(data, out, "--lr", "3e-3", steps=40)) == 0
    history = [r for r in rows(out) if "loss" in r]
    first, last = history[:5], history[-5:]
    for key in ("loss_act", "loss_scene"):
        assert np.mean([r[key] for r in last]) < 0.8 * np.mean([r[key] for r in first]), key
    val = [r for r in rows(out) if "val_loss" in r]
    assert val and all(np.isfinite(r["val_loss"]) and "val_loss_scene" in r and "val_action_l1" in r for r in val)
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"step", "loss", "loss_act", "loss_scene", "val_loss", "lr"} <= set(header)
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["finished"] and meta["run"]["valid_demos"] >= 1 and meta["run"]["train_demos"] >= 1
    ck = torch.load(out / "last.pt", weights_only=True)
    assert CHECKPOINT_KEYS <= set(ck)
    assert ck["model"] == "pivot_r" and ck["step"] == 40 and ck["waypoints"] == "pac+rsc" and ck["history"] == 3
    assert ck["image_encoder"]["name"] == ENCODER and ck["image_encoder"]["checkpoint"] == "random:0"
    assert ck["preset"]["use_primitive"] is True and ck["control_hz"] == 10.0
    assert (out / "best.pt").exists()


def test_a_checkpoint_drives_the_policy_runner_in_miniwave(data):
    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.sim.env import MiniWaveEnv

    out = data["root"] / "runner"
    tr.main(args_for(data, out, steps=2))
    runner = PolicyRunner.from_checkpoint(out / "last.pt")
    env = MiniWaveEnv(image_size=64)
    try:
        obs, info = env.reset(seed=123, options={"level": 1, "skill": "pick"})
        runner.reset()
        for _ in range(4):
            a = runner.act(obs, info["instruction"], info["primitive"].text)
            assert a.shape == (7,) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
            obs, _, _, _, info = env.step(a)
    finally:
        env.close()
    assert all(len(runner.timings[k]) == 4 for k in ("encoder", "scene", "action", "step"))
    # the history pads with the first frame, as the dataset does
    runner.reset()
    runner.observe(obs)
    frames = runner.batch("x", "y")["obs_tokens"][0]
    assert torch.equal(frames[0], frames[-1])
    from pivot_r.encoders import make_image_encoder

    with pytest.raises(ValueError, match="was trained on the image encoder simclip:random"):
        PolicyRunner.from_checkpoint(out / "last.pt", image_encoder=make_image_encoder("simclip:random:1"))


@pytest.mark.parametrize("model", [m for m in MODELS if m != "pivot_r"])
def test_every_baseline_trains_and_acts(data, model):
    out = data["root"] / model
    assert tr.main(args_for(data, out, model=model, steps=3)) == 0
    ck = torch.load(out / "last.pt", weights_only=True)
    assert ck["model"] == model and ck["step"] == 3
    assert ck["waypoints"] == ("next" if model == "gr1" else "pac+rsc")
    assert ck["preset"]["use_primitive"] is False
    history = [r for r in rows(out) if "loss" in r]
    assert len(history) == 3 and all(np.isfinite(r["loss"]) for r in history)
    assert ("loss_scene" in history[0]) == (model == "gr1")


def test_waypoint_position_trains_validates_and_acts(data):
    """The `waypoint_position` ablation end to end: its loss is validated on held-out demos, its checkpoint
    records the option, and the runner acts with it."""
    from pivot_r.evaluation.policy import PolicyRunner

    out = data["root"] / "waypoint_position"
    assert tr.main(args_for(data, out, "--set", "waypoint_position=true", steps=3)) == 0
    validated = [r for r in rows(out) if "val_loss" in r]
    assert validated and np.isfinite(validated[-1]["val_loss_position"]) and validated[-1]["val_loss_position"] > 0
    runner = PolicyRunner.from_checkpoint(out / "last.pt")
    assert runner.model.cfg.waypoint_position
    a = runner.act({"rgb": np.zeros((64, 64, 3), np.uint8), "state": np.zeros(7, np.float32)}, "pick the apple",
                   "close to the apple")
    assert a.shape == (7,) and np.all(np.abs(a) <= 1)


def test_the_pixel_decoder_learns_the_waypoint_pixels_and_acts(data):
    """The `pixel_decoder` ablation (scene_target=pixels): F_M' is M_t's pixel patches, its loss falls, and the
    runner acts on a prediction in pixel space."""
    from pivot_r.evaluation.policy import PolicyRunner

    out = data["root"] / "pixel_decoder"
    assert tr.main(args_for(data, out, "--set", "scene_target=pixels", "--lr", "3e-3", steps=30)) == 0
    history = [r for r in rows(out) if "loss" in r]
    assert np.mean([r["loss_scene"] for r in history[-5:]]) < 0.8 * np.mean([r["loss_scene"] for r in history[:5]])
    runner = PolicyRunner.from_checkpoint(out / "last.pt")
    assert runner.model.cfg.scene_target == "pixels"
    a = runner.act({"rgb": np.zeros((64, 64, 3), np.uint8), "state": np.zeros(7, np.float32)}, "pick the apple",
                   "close to the apple")
    assert a.shape == (7,) and np.all(np.abs(a) <= 1)
    assert runner.model.predict_waypoint(runner.batch("pick the apple", "close to the apple")).shape[-1] == 192


def test_primitive_lag_shows_an_earlier_frames_primitive_and_is_seeded(data):
    """`primitive_lag`: P_t is the primitive of a frame 0..lag steps back, never a later one; the action stays
    frame t's; the draw follows torch's seed (so a resumed run draws the same)."""
    from pivot_r.training.samples import WaypointDataset

    ds = WaypointDataset(data["dataset"], history=3, demo_split="train")
    name = next(iter(ds.meta))
    primitive = ds.meta[name]["primitive"]
    switch = int(np.flatnonzero(np.diff(primitive))[0]) + 1      # the first frame of the second primitive
    items = [ds[ds.index.index((name, switch))] for _ in range(64)]
    action = items[0]["action"].clone()

    def lagged(seed, lag):
        copies = [dict(it) for it in items]
        torch.manual_seed(seed)
        tr.lag_primitives(copies, ds, lag)
        return [it["primitive"] for it in copies]

    plan = ds.meta[name]["plan_text"]
    texts = lagged(0, 5)
    assert set(texts) == {plan[primitive[switch - 1]], plan[primitive[switch]]}  # stale or current, never later
    assert lagged(0, 5) == texts and lagged(1, 5) != texts
    assert set(lagged(0, 0)) == {plan[primitive[switch]]}
    assert torch.equal(items[0]["action"], action)
    assert ds.primitive_at(name, -3) == plan[primitive[0]]
    with pytest.raises(ValueError, match="primitive_lag"):
        PRESETS["cpu"].override(primitive_lag=-1)


def test_the_perceived_target_refuses_an_encoder_without_keypoints(data, capsys):
    args = args_for(data, data["root"] / "no_keypoints", "--set", "perceived_target=true", steps=1)
    args[args.index(ENCODER)] = "openclip:ViT-B-32:random"
    with pytest.raises(SystemExit) as exit_:
        tr.main(args)
    assert exit_.value.code == 2 and "SimCLIP's keypoints" in capsys.readouterr().err
    assert not (data["root"] / "no_keypoints").exists()  # refused before any folder is made


def test_training_with_primitive_lag_records_it(data):
    out = data["root"] / "primitive_lag"
    assert tr.main(args_for(data, out, "--set", "primitive_lag=4", steps=2)) == 0
    assert torch.load(out / "last.pt", weights_only=True)["preset"]["primitive_lag"] == 4


def test_resume_continues_bit_for_bit(data):
    straight, halves = data["root"] / "straight", data["root"] / "halves"
    tr.main(args_for(data, straight, steps=8))
    tr.main(args_for(data, halves, steps=5))        # stops after 5 steps (inside the second epoch)
    tr.main(args_for(data, halves, "--resume", steps=8))
    a = torch.load(straight / "last.pt", weights_only=True)
    b = torch.load(halves / "last.pt", weights_only=True)
    assert a["step"] == b["step"] == 8
    for k, v in a["model_state"].items():
        assert torch.equal(v, b["model_state"][k]), k
    for (ka, va), (kb, vb) in zip(a["optimizer"]["state"].items(), b["optimizer"]["state"].items()):
        assert all(torch.equal(va[n], vb[n]) for n in va), ka
    la = [r["loss"] for r in rows(straight) if "loss" in r]
    lb = [r["loss"] for r in rows(halves) if "loss" in r]
    assert la == lb and len(la) == 8
    # a finished run resumed again (the pipeline reruns every stage) leaves its checkpoint byte for byte
    before = (halves / "last.pt").read_bytes()
    tr.main(args_for(data, halves, "--resume", steps=8))
    assert (halves / "last.pt").read_bytes() == before


def test_refuses_to_overwrite_or_to_resume_a_different_run(data, capsys):
    out = data["root"] / "guarded"
    tr.main(args_for(data, out, steps=2))
    with pytest.raises(SystemExit) as exit_:
        tr.main(args_for(data, out, steps=2))
    assert exit_.value.code == 2 and "--resume" in capsys.readouterr().err
    for extra, model, field in ((["--bin-kind", "quantile"], "pivot_r", "bin_kind"), ([], "rt1", "model"),
                                (["--set", "label_sigma=0.02"], "pivot_r", "label_sigma")):
        assert tr.main(args_for(data, out, "--resume", *extra, model=model, steps=3)) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("train: ") and field in err[0], err  # one line, no traceback
    # a checkpoint written before a preset field existed resumes: the field takes its default, the old behaviour
    ck = torch.load(out / "last.pt", weights_only=True)
    del ck["preset"]["label_sigma"]
    from pivot_r.training.checkpoint import save_checkpoint

    save_checkpoint(ck, out / "last.pt")
    tr.main(args_for(data, out, "--resume", steps=3))
    assert torch.load(out / "last.pt", weights_only=True)["step"] == 3


def test_two_processes_under_torchrun_with_gloo(data, capsys):
    out = data["root"] / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "pivot_r.train", *args_for(data, out, steps=3)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    ck = torch.load(out / "last.pt", weights_only=True)
    assert ck["step"] == 3
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["run"]["world_size"] == 2 and meta["finished"]
    assert len([r for r in meta["history"] if "loss" in r]) == 3  # rank 0 alone wrote the metrics
    # resumed in one process: it goes on, and says that the sample order is no longer the unbroken run's
    assert ck["world_size"] == 2
    capsys.readouterr()
    tr.main(args_for(data, out, "--resume", steps=4))
    assert "not bit-exact" in capsys.readouterr().err
    assert torch.load(out / "last.pt", weights_only=True)["world_size"] == 1


def test_a_trained_checkpoint_is_evaluated_closed_loop_end_to_end(data):
    """The smoke preset trained, then `python -m pivot_r.evaluate --ckpt` through worker processes: the real
    checkpoint path, with seeds its dataset lacks and the held-out phrasings."""
    from pivot_r import evaluate as ev
    from pivot_r.evaluation.tables import load_summary

    out = data["root"] / "e2e"
    tr.main(args_for(data, out, steps=3))
    assert ev.main(["--ckpt", str(out / "last.pt"), "--levels", "1", "--skills", "pick", "--episodes", "2",
                    "--workers", "2", "--out", str(out / "eval")]) == 0
    s = load_summary(out / "eval")
    assert s["episodes"] == 2 and s["parser"]["name"] == "oracle" and s["parser"]["privileged"]
    assert 0 <= s["success"]["level_1"] <= 100 and s["ms_per_step"]["policy"]["mean"] > 0
