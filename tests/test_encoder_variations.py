"""The frozen encoder under the env's variations: paired banks of the same scenes, and what its read-outs lose."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pivot_r.encoders import frames as fb
from pivot_r.experiments import encoder_variations as variations


def test_a_bank_of_one_variation_keeps_the_identity_of_every_bank_before_it():
    plain = fb.BankConfig(frames=10, purpose="probe_test")
    assert "variation" not in json.loads(plain.to_json())  # banks rendered before the field still match
    unseen = fb.BankConfig(frames=10, purpose="probe_test", variation="unseen_table")
    assert json.loads(unseen.to_json())["variation"] == "unseen_table"
    assert fb.default_path(unseen).name == fb.default_path(plain).name.replace(".h5", "_unseen_table.h5")
    with pytest.raises(ValueError, match="unknown variation 'dark'"):
        fb.BankConfig(variation="dark")


def test_the_localiser_read_out_is_exact_when_the_keypoints_are():
    rng = np.random.default_rng(0)
    n, objects = 400, 3
    kp = rng.uniform(0.1, 0.9, size=(n, 2))                              # true image locations in [0, 1]
    obj = rng.integers(0, objects, size=n)
    pos = np.stack([0.5 * kp[:, 0] + 0.1 * obj, 0.3 * kp[:, 1] ** 2, np.full(n, 0.42)], 1)  # quadratic in (u, v)
    uv = (2 * kp - 1).astype(np.float32)                                  # the read-out's [-1, 1]
    train, test = (uv[:300], kp[:300], pos[:300], obj[:300]), (uv[300:], kp[300:], pos[300:], obj[300:])
    exact = variations.readout_errors(train, test)
    assert exact["keypoint_px"] < 1e-3 and exact["localiser_cm"] < 0.05 and exact["localiser_within_grasp"] == 1.0
    off = (uv[300:] + 0.1, kp[300:], pos[300:], obj[300:])                 # every keypoint 5 % of the frame off
    worse = variations.readout_errors(train, off)
    assert worse["keypoint_px"] == pytest.approx(224 * 0.05 * np.sqrt(2), rel=1e-3) and worse["localiser_cm"] > 1


def test_the_command_measures_each_variation_on_the_same_scenes(tmp_path):
    out = tmp_path / "variations.json"
    assert variations.main(["--encoder", "simclip:random", "--train-frames", "40", "--test-frames", "10",
                            "--image-size", "112", "--banks", str(tmp_path), "--variations", "seen", "unseen_table",
                            "--out", str(out), "--threads", "1"]) == 0
    seen, unseen = (fb.load_bank(p) for p in sorted(tmp_path.glob("probe_test_*_s*.h5")))
    assert seen.path.name.endswith("_seen.h5") and unseen.path.name.endswith("_unseen_table.h5")
    # the same episodes, objects and robot: only the table differs
    assert np.array_equal(seen.episode, unseen.episode) and np.array_equal(seen.kp_present, unseen.kp_present)
    np.testing.assert_array_equal(np.nan_to_num(seen.positions), np.nan_to_num(unseen.positions))
    assert np.abs(seen.rgb.astype(int) - unseen.rgb).mean() > 10
    result = json.loads(out.read_text())
    assert result["encoder"] == "simclip:random" and result["checkpoint"] == "random:0"
    assert set(result["variations"]) == {"seen", "unseen_table"}
    for r in result["variations"].values():
        assert r["frames"] == len(seen) and r["samples"] > 0
        assert 0 < r["keypoint_px"] < 224 and 0 < r["localiser_cm"] < 100 and 0 < r["target_cm"] < 100


def test_only_a_simclip_encoder_has_keypoints_to_read(capsys):
    with pytest.raises(SystemExit):
        variations.main(["--encoder", "openclip:ViT-B-32:random"])
    assert "must be a SimCLIP spec" in capsys.readouterr().err
