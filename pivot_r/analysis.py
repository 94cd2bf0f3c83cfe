"""Feature distances along held-out demos: is the predicted waypoint closer to the true one than the present is?

For each frame t of the validation demos, in the layer-normalised token space the scene module predicts in:

    D1_t = ||F_O_t  - F_M_t||    the current observation O_t against the true waypoint frame M_t
    D2_t = ||F_M'_t - F_M_t||    PIVOT-R's predicted waypoint feature F_M'_t against the same M_t

each the root mean square over the 49 tokens' channels (so both read as a distance per number), against the
normalised task progress t / (T - 1). D1 is what a model that predicted "no change" would be off by; a scene module
that has learned something keeps D2 below D1, most of all where the next waypoint is far away (early in each
primitive). The paper draws the same two curves (its feature-distance figure); here they come from our checkpoints.

    python -m pivot_r.analysis --ckpt data/checkpoints/cpu/pivot_r/last.pt --out data/results/feature_distance.json

M_t follows the checkpoint's own waypoint policy (pac+rsc for PIVOT-R, next for the `next` variant), as it was
trained to predict. The expert demos' M_t are the dataset's labels, from the simulator's progress when the demos were
collected: training labels, not an input at test time. (Policy rollouts, whose M_t would have to be labelled after
the fact, are not measured yet.)
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser


def rms(a, b) -> np.ndarray:
    """Per-sample root mean square of a - b over every axis but the first."""
    d = (a - b).reshape(len(a), -1)
    return np.sqrt((d * d).mean(axis=1))


def expert_distances(ckpt: str | Path, dataset: str | Path | None = None, demos: int | None = None,
                     stride: int = 1, batch_size: int = 64, progress: bool = True) -> pd.DataFrame:
    """D1 and D2 at every `stride`-th frame of the first `demos` validation demos of the checkpoint's dataset
    (or `dataset`): one row per frame with demo, skill, level, t, T and progress."""
    import torch
    from tqdm.auto import tqdm

    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.inputs.maps import EncodedFrames
    from pivot_r.models.base import frozen
    from pivot_r.encoders.cache import default_path, open_cache
    from pivot_r.training.samples import WaypointDataset
    from pivot_r.training.train import collate

    runner = PolicyRunner.from_checkpoint(ckpt)
    model, cfg = runner.model, runner.model.cfg
    if not hasattr(model, "predict_waypoint"):
        raise ValueError(f"{ckpt}: a {runner.info.get('model')} checkpoint predicts no waypoint (D2 needs PIVOT-R)")
    path = Path(dataset or runner.info["dataset"]["path"])
    cached = default_path(path, runner.image_encoder)  # the training run's feature cache, when it is here
    frames = open_cache(path, runner.image_encoder, progress=False) if cached.is_file() else \
        EncodedFrames(path, runner.image_encoder)
    data = WaypointDataset(path, runner.info.get("waypoints") or "pac+rsc", cfg.history, "valid", frames)
    if not data.meta:
        raise ValueError(f"{path} has no validation demos to measure on")
    names = list(data.meta)[:demos] if demos else list(data.meta)
    keep = set(names)
    index = [i for i, (name, t) in enumerate(data.index) if name in keep and t % stride == 0]
    lengths = {name: len(data.meta[name]["primitive"]) for name in names}
    prompts = runner.prompts
    rows = []
    model.eval()
    with torch.inference_mode():
        for start in tqdm(range(0, len(index), batch_size), desc="feature distance", unit="batch", disable=not progress):
            items = [data[i] for i in index[start:start + batch_size]]
            batch = collate(items, prompts)
            predicted = model.predict_waypoint(batch).numpy()
            now = frozen(batch["obs_tokens"][:, -1], cfg).numpy()
            truth = frozen(batch["waypoint_tokens"], cfg).numpy()
            for it, d1, d2 in zip(items, rms(now, truth), rms(predicted, truth)):
                T = lengths[it["demo"]]
                rows.append({"demo": it["demo"], "skill": it["skill"], "level": it["level"], "t": it["t"], "T": T,
                             "progress": it["t"] / max(T - 1, 1), "waypoint": it["waypoint_index"],
                             "D1": float(d1), "D2": float(d2)})
    return pd.DataFrame(rows)


def summarise(frame: pd.DataFrame) -> dict:
    """Means and variances of D1 and D2, overall and per skill, and how often the prediction is the closer."""
    def stats(g: pd.DataFrame) -> dict:
        return {"frames": int(len(g)), "D1_mean": round(float(g["D1"].mean()), 4),
                "D2_mean": round(float(g["D2"].mean()), 4), "D1_var": round(float(g["D1"].var(ddof=0)), 5),
                "D2_var": round(float(g["D2"].var(ddof=0)), 5),
                "D2_below_D1": round(float((g["D2"] < g["D1"]).mean()), 3)}

    return {"all": stats(frame), "per_skill": {s: stats(g) for s, g in frame.groupby("skill")}}


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.analysis", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a PIVOT-R training checkpoint (last.pt)")
    p.add_argument("--dataset", default=None, help="default: the dataset the checkpoint was trained on")
    p.add_argument("--demos", type=int, default=None, help="the first N validation demos (default: all)")
    p.add_argument("--stride", type=int, default=1, help="every N-th frame")
    p.add_argument("--out", required=True, help="a .json file: the summary and every frame's D1, D2 and progress")
    args = p.parse_args(argv)
    if args.stride < 1 or (args.demos is not None and args.demos < 1):
        p.error("--stride and --demos must be >= 1")
    if not Path(args.ckpt).is_file():
        p.error(f"--ckpt {args.ckpt}: no such file")
    t0 = time.perf_counter()
    try:
        frame = expert_distances(args.ckpt, args.dataset, args.demos, args.stride)
    except ValueError as e:
        p.error(str(e))
    doc = {"command": recorded_command("pivot_r.analysis", argv), "ckpt": str(args.ckpt),
           "runtime_s": round(time.perf_counter() - t0, 1), **summarise(frame),
           "frames": {c: [round(v, 4) if isinstance(v, float) and math.isfinite(v) else v for v in frame[c].tolist()]
                      for c in ("skill", "progress", "D1", "D2")}}
    write_json(args.out, doc)
    s = doc["all"]
    print(f"{s['frames']} frames: D1 {s['D1_mean']:.3f}, D2 {s['D2_mean']:.3f}; the prediction is closer on "
          f"{100 * s['D2_below_D1']:.0f} % of frames -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
