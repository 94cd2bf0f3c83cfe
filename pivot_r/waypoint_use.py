"""Does PIVOT-R's action module act on the waypoint its scene module predicts?

    python -m pivot_r.waypoint_use --ckpt data/checkpoints/cpu/pivot_r/last.pt

What sets PIVOT-R apart from GR-1 is that its action module reads the predicted waypoint feature F_M' (paper
§3.3); GR-1's actions never read the next frame it predicts, so there the world model is only a training signal.
If PIVOT-R's action module ignored F_M', the two would differ only in which frame the auxiliary loss predicts.
This hands the trained action module other features in place of F_M', on held-out demos' samples, and measures
its action loss (cross-entropy over the bins, L_act) and the mean |error| of its decoded actions:

    predicted   F_M' as in training and closed loop
    true        the waypoint frame's own tokens M_t: what a perfect scene module would give
    current     O_t, the newest frame: a scene module that predicts "nothing changes"
    shuffled    another sample's F_M': a waypoint of another scene and moment

If `shuffled` and `current` cost it little, the action module does not use the waypoint; if `true` gains a lot,
a better scene module would help. Beside it, how far each feature is from M_t (the scene loss's distance):
whether F_M' predicts the waypoint better than copying the current frame does.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from .atomic import write_json

FEATURES = ("predicted", "true", "current", "shuffled")


def _features(model, batch: dict) -> dict[str, torch.Tensor]:
    from .models.base import frozen

    predicted = model.predict_waypoint(batch)
    return {"predicted": predicted, "true": frozen(batch["waypoint_tokens"], model.cfg),
            "current": frozen(batch["obs_tokens"], model.cfg)[:, -1], "shuffled": predicted.roll(1, 0)}


def _sums(model, prompts, held_out, batches: int, batch_size: int, seed: int, progress: bool):
    from tqdm.auto import tqdm

    from .train import collate

    order = torch.randperm(len(held_out), generator=torch.Generator().manual_seed(seed))[:batches * batch_size]
    sums = {k: {"loss_act": 0.0, "action_l1": 0.0, "distance": 0.0} for k in FEATURES}
    n = 0
    for i in tqdm(range(0, len(order), batch_size), desc="waypoint use", disable=not progress):
        batch = collate([held_out[j] for j in order[i:i + batch_size].tolist()], prompts)
        target = batch["action"]
        features = _features(model, batch)
        for name, feature in features.items():
            logits = model.action_logits(batch, feature)
            row = sums[name]
            row["loss_act"] += float(model.action_loss(logits, target)) * len(target)
            decoded = model.tokenizer.decode(logits.argmax(-1))
            row["action_l1"] += float((decoded - target.clamp(-1, 1)).abs().mean()) * len(target)
            row["distance"] += float(F.mse_loss(feature, features["true"])) * len(target)
        n += len(target)
    return sums, n


@torch.no_grad()
def measure(ckpt, batches: int = 16, batch_size: int = 64, seed: int = 0, dataset=None, cache=None,
            progress: bool = True) -> dict:
    """The action module's loss and error with each of FEATURES in place of F_M', and each feature's distance to
    M_t, over `batches` x `batch_size` samples of the held-out demos (a fixed random subset: `seed`)."""
    from .dataset import WaypointDataset
    from .encoders.cache import open_cache
    from .policy import PolicyRunner
    from .train import dataset_meta

    runner = PolicyRunner.from_checkpoint(ckpt)
    model, info = runner.model, runner.info
    if not hasattr(model, "predict_waypoint"):
        raise ValueError(f"{ckpt}: a {info['model']} checkpoint has no scene module whose waypoint the action "
                         "module reads (only PIVOT-R's does)")
    path = Path(dataset or info["dataset"]["path"])
    if dataset_meta(path)["content_id"] != info["dataset"]["content_id"]:
        raise ValueError(f"{path} is not the dataset {ckpt} was trained on (content ids differ): its held-out demos "
                         "would not be held out")
    frames = open_cache(path, runner.image_encoder, cache, progress=progress)
    try:
        sums, n = _sums(model, runner.prompts, WaypointDataset(path, info["waypoints"], model.cfg.history, "valid",
                                                               frames, model.cfg.privileged_target),
                        batches, batch_size, seed, progress)
    finally:
        frames.close()  # explicitly: at interpreter exit its file handle would be closed too late
    return {"checkpoint": str(ckpt), "waypoints": info["waypoints"], "samples": n, "seed": seed,
            "features": {k: {m: round(v / n, 4) for m, v in row.items()} for k, row in sums.items()}}


def format_result(result: dict) -> str:
    lines = [f"{result['checkpoint']} ({result['waypoints']} waypoints), {result['samples']} held-out samples",
             f"{'feature in place of F_Mprime':>30}  {'L_act':>7}  {'|action error|':>14}  {'distance to M_t':>15}"]
    for name, row in result["features"].items():
        lines.append(f"{name:>30}  {row['loss_act']:7.3f}  {row['action_l1']:14.4f}  {row['distance']:15.3f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.waypoint_use", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--ckpt", required=True, help="a PIVOT-R checkpoint (python -m pivot_r.train)")
    p.add_argument("--dataset", type=Path, default=None, help="default: the one it was trained on")
    p.add_argument("--cache", type=Path, default=None, help="its feature cache (default: the dataset's)")
    p.add_argument("--batches", type=int, default=16)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--seed", type=int, default=0, help="which held-out samples")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None, help="also write the result as JSON there")
    args = p.parse_args(argv)
    if min(args.batches, args.batch_size, args.threads) < 1:
        p.error("--batches, --batch-size and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    try:
        result = measure(args.ckpt, args.batches, args.batch_size, args.seed, args.dataset, args.cache)
    except (ValueError, FileNotFoundError) as e:
        print(f"waypoint_use: {e}", file=sys.stderr)
        return 2
    result["command"] = "python -m pivot_r.waypoint_use " + " ".join(sys.argv[1:] if argv is None else argv)
    print(format_result(result))
    if args.out:
        write_json(args.out, result)
        print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
