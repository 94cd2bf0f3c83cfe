"""The released SimCLIP (weights/simclip-image.pt): the image side alone, the same encoder by its digest, refused
when its weights are not the ones it names; "simclip" loads it on a clone that has not pretrained its own."""
from __future__ import annotations

import pytest
import torch

from pivot_r.encoders import make_image_encoder, simclip
from pivot_r.encoders.release import main as release_main


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    path = tmp_path_factory.mktemp("simclip") / "simclip.pt"
    simclip.save_checkpoint(simclip.SimCLIP(seed=3), path, {"steps": 7})
    return path


def test_the_release_is_the_same_encoder_at_a_third_of_the_size(pretrained, tmp_path):
    out = tmp_path / "simclip-image.pt"
    assert release_main(["--src", str(pretrained), "--out", str(out)]) == 0
    full, released = make_image_encoder(f"simclip:{pretrained}"), make_image_encoder(f"simclip:{out}")
    assert full.checkpoint == released.checkpoint and len(full.checkpoint) == 64
    frames = torch.randint(0, 256, (2, 112, 112, 3), dtype=torch.uint8)
    assert torch.equal(full(frames), released(frames))
    assert out.stat().st_size < pretrained.stat().st_size / 2
    assert simclip.load_checkpoint(out)[1] == {"steps": 7}


def test_a_release_whose_weights_differ_from_its_digest_is_refused(pretrained, tmp_path):
    out = tmp_path / "r.pt"
    release_main(["--src", str(pretrained), "--out", str(out)])
    blob = torch.load(out, weights_only=True)
    blob["state_dict"]["heads.classes.bias"][0] += 1e-3
    torch.save(blob, tmp_path / "edited.pt")
    with pytest.raises(ValueError, match="do not match the digest"):
        simclip.load_checkpoint(tmp_path / "edited.pt")
    del blob["state_dict"]["mean_image"]
    torch.save(blob, tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="other tensors"):
        simclip.load_checkpoint(tmp_path / "missing.pt")


def test_simclip_means_the_pretraining_checkpoint_else_the_release(pretrained, tmp_path, monkeypatch):
    monkeypatch.setattr(simclip, "DEFAULT_CHECKPOINT", tmp_path / "absent.pt")
    monkeypatch.setattr(simclip, "RELEASE", tmp_path / "release.pt")
    assert simclip.default_checkpoint() == tmp_path / "absent.pt"  # neither: the pretraining path, to name in errors
    release_main(["--src", str(pretrained), "--out", str(tmp_path / "release.pt")])
    assert simclip.default_checkpoint() == tmp_path / "release.pt"
    monkeypatch.setattr(simclip, "DEFAULT_CHECKPOINT", pretrained)
    assert simclip.default_checkpoint() == pretrained


def test_a_released_policy_is_half_the_size_acts_like_its_checkpoint_and_is_not_resumed(pick_cache, tmp_path, capsys):
    import numpy as np

    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.sim.env import MiniWaveEnv
    from pivot_r.training import release, train as tr

    out = tmp_path / "run"
    args = ["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]), "--cache",
            str(pick_cache["cache"]), "--image-encoder", "simclip:random", "--out", str(out), "--threads", "1"]
    assert tr.main([*args, "--steps", "3"]) == 0
    shipped = tmp_path / "weights" / "pivot_r.pt"
    assert release.main(["--ckpt", str(out / "last.pt"), "--out", str(shipped)]) == 0
    assert shipped.stat().st_size < (out / "last.pt").stat().st_size / 2
    env = MiniWaveEnv(image_size=64)
    obs, info = env.reset(seed=3, options={"level": 1, "skill": "pick"})
    actions = []
    for path in (out / "last.pt", shipped):
        runner = PolicyRunner.from_checkpoint(path)
        runner.reset()
        actions.append(runner.act(obs, info["instruction"], info["primitive"].text))
    env.close()
    assert np.abs(actions[0] - actions[1]).max() < 0.05  # float16 weights: the same policy, up to rounding
    again = tmp_path / "resume"
    again.mkdir()
    (again / "last.pt").write_bytes(shipped.read_bytes())
    assert tr.main([*[a if a != str(out) else str(again) for a in args], "--steps", "6", "--resume"]) != 0
    assert "is a released policy" in capsys.readouterr().err
