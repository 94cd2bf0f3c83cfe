"""Feature distances (python -m pivot_r.analysis) on a real, tiny PIVOT-R checkpoint and its validation demo."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pivot_r import analysis
from pivot_r.training import train as tr


def trained(pick_cache, tmp_path, model="pivot_r"):
    out = tmp_path / model
    assert tr.main(["--model", model, "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", "simclip:random", "--out", str(out),
                    "--steps", "3", "--threads", "1"]) == 0
    return out / "last.pt"


def test_d1_and_d2_along_the_validation_demo(pick_cache, tmp_path):
    ckpt = trained(pick_cache, tmp_path)
    out = tmp_path / "fd.json"
    assert analysis.main(["--ckpt", str(ckpt), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    frames = doc["frames"]
    n = doc["all"]["frames"]
    assert n == len(frames["D1"]) == len(frames["progress"]) > 10 and set(doc["per_skill"]) == {"pick"}
    assert frames["progress"][0] == 0.0 and frames["progress"][-1] == 1.0
    d1, d2 = np.array(frames["D1"]), np.array(frames["D2"])
    assert (d1 >= 0).all() and (d2 > 0).all()
    # D1 of the first frame, from the cached tokens themselves: the frame against its waypoint frame
    import torch

    from pivot_r.encoders import make_image_encoder
    from pivot_r.encoders.cache import open_cache
    from pivot_r.models.base import normalise_tokens

    rows = analysis.expert_distances(ckpt, progress=False)
    first = rows.iloc[0]
    tokens = open_cache(pick_cache["dataset"], make_image_encoder("simclip:random"), pick_cache["cache"],
                        progress=False).read(first["demo"], [first["t"], first["waypoint"]])
    a, b = normalise_tokens(torch.as_tensor(tokens)).numpy()
    assert first["waypoint"] > first["t"] and first["D1"] == pytest.approx(float(np.sqrt(((a - b) ** 2).mean())), rel=1e-4)
    assert doc["all"]["D1_var"] == pytest.approx(float(d1.var()), rel=1e-2)
    assert doc["command"].startswith("python -m pivot_r.analysis --ckpt")


def test_a_model_without_a_scene_module_is_refused(pick_cache, tmp_path):
    with pytest.raises(SystemExit):
        analysis.main(["--ckpt", str(trained(pick_cache, tmp_path, "rt1")), "--out", str(tmp_path / "x.json")])


def test_the_curves_and_the_variance_table(pick_cache, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from pivot_r.viz import distances as vd

    rows = analysis.expert_distances(trained(pick_cache, tmp_path), progress=False)
    fig = vd.distance_curves({"PIVOT-R": rows, "copy": rows}, n_boot=20)
    assert len(fig.axes) == 2 and len(fig.axes[0].lines) == 2  # a fitted curve for D1 and one for D2
    table = vd.variance_table({"PIVOT-R": rows})
    assert table.loc[("PIVOT-R", "all"), "frames"] == len(rows)
    assert table.loc[("PIVOT-R", "pick"), "D1 var"] == pytest.approx(rows["D1"].var(ddof=0))


def test_d1_and_d2_along_a_policy_rollout(pick_cache, tmp_path):
    ckpt = trained(pick_cache, tmp_path)
    out = tmp_path / "fd.json"
    assert analysis.main(["--ckpt", str(ckpt), "--rollouts", "1", "--demos", "1", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())["rollouts"]
    assert doc["episodes_per_level"] == 1 and doc["seeds"] == "dev" and "oracle" in doc["privileged"]
    rows = analysis.policy_distances(ckpt, levels=(1,), episodes=1, progress=False)
    T = int(rows["T"].iloc[0])
    assert len(rows) == T and rows["t"].tolist() == list(range(T))  # one row per action of the episode
    assert (rows["waypoint"] > rows["t"]).all() and (rows["waypoint"] <= T).all()
    assert rows["waypoint"].iloc[-1] == T  # the last action aims at the episode's last frame
    assert (rows["D1"] >= 0).all() and (rows["D2"] > 0).all() and rows["success"].dtype == bool
    # the same seed, the same rollout: the measurement is reproducible
    again = analysis.policy_distances(ckpt, levels=(1,), episodes=1, progress=False)
    assert np.allclose(again["D2"], rows["D2"]) and again["waypoint"].tolist() == rows["waypoint"].tolist()
    frames = analysis.read(out)
    assert set(frames) == {"expert demos", "policy rollouts"} and len(frames["policy rollouts"]) == doc["all"]["frames"]
