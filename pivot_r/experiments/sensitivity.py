"""Which inputs does a trained policy use? Its validation action error when one input is frozen or swapped.

    python -m pivot_r.experiments.sensitivity --ckpt data/checkpoints/cpu/pivot_r/last.pt --batches 10

Teacher-forced, on the held-out demos of the checkpoint's own dataset and feature cache (the file's valid split,
which `train` validates on), a seeded random subset of their samples. Each condition changes one input of every
sample and keeps the rest:

    real            the samples as they are
    state_static    the states S_{t-h+1..t} replaced by h copies of S_t: no velocity to read the last action off
                    (a privileged target offset, part of the state, likewise)
    frames_static   the frames likewise, h copies of O_t
    other_scene     every frame taken from another sample of the batch (the batch rolled by one)
    other_state     the states (and privileged target offsets) of another sample
    other_prompt    the instruction and primitive of another sample (and the object a perceived target names)

PIVOT-R's action module also reads the waypoint feature F_M' its scene module predicts (GR-1's actions never
read the frame it predicts: there the world model is only a training signal). For it, three more conditions
hand the action module something else in place of F_M', and every row with F_M' or a stand-in says how far
that feature is from the true waypoint's tokens M_t (`waypoint_distance`, the scene loss's squared distance):

    waypoint_true      M_t itself: what a perfect scene module would give
    waypoint_current   O_t, the newest frame: a scene module predicting "nothing changes"
    waypoint_other     another sample's F_M': a waypoint of another scene and moment

`--dataset F` runs the same on every demo of another file, e.g. one collected under `--variation unseen_table`
with a seed no training run used: how the inputs' use changes on scenes the encoder has not seen.

A policy that leans on an input loses accuracy without it. With one frame of history (`--set history=1`) the
static conditions are the real samples, so they must score the same.
"""
from __future__ import annotations

from pivot_r.core.io import write_json
from pivot_r.core.command import recorded_command

import argparse
from pathlib import Path

import torch

CONDITIONS = ("real", "state_static", "frames_static", "other_scene", "other_state", "other_prompt")
WAYPOINT_CONDITIONS = ("waypoint_true", "waypoint_current", "waypoint_other")


def perturb(batch: dict, condition: str) -> dict:
    """A copy of `batch` with one input changed (module docstring)."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; choose one of: {', '.join(CONDITIONS)}")
    b = dict(batch)
    other = torch.roll(torch.arange(len(b["state"])), 1)
    # a privileged target offset belongs to the state; the perceived target's object index to the prompt
    state = [k for k in ("state", "target_offset") if k in b]
    prompt = [k for k in ("text_tokens", "text_mask", "target_index") if k in b]
    if condition == "state_static":
        b.update({k: b[k][:, -1:].expand_as(b[k]).clone() for k in state})
    elif condition == "frames_static":
        b["obs_tokens"] = b["obs_tokens"][:, -1:].expand_as(b["obs_tokens"]).clone()
    elif condition == "other_scene":
        b["obs_tokens"] = b["obs_tokens"][other]
    elif condition == "other_state":
        b.update({k: b[k][other] for k in state})
    elif condition == "other_prompt":
        b.update({k: b[k][other] for k in prompt})
    return b


def waypoint_features(model, batch: dict) -> dict[str, torch.Tensor]:
    """F_M' (under "real") and what each waypoint condition hands PIVOT-R's action module in its place."""
    from pivot_r.models.base import frozen

    predicted = model.predict_waypoint(batch)
    return {"real": predicted, "waypoint_true": frozen(batch["waypoint_tokens"], model.cfg),
            "waypoint_current": frozen(batch["obs_tokens"], model.cfg)[:, -1], "waypoint_other": predicted.roll(1, 0)}


def sensitivity(ckpt, batches: int = 10, batch_size: int = 64, seed: int = 0, cache=None, dataset=None) -> dict:
    """{condition: {"xyz": e, "rotation": e, "gripper": e, "all": e}}: mean |predicted - demonstrated action| over
    the same `batches` x `batch_size` held-out samples (fewer if the split holds fewer). For a model whose action
    module reads a predicted waypoint, also WAYPOINT_CONDITIONS, and `waypoint_distance` in those rows and "real".
    `dataset`: another file's demos, all of them (say, collected under another variation with a seed training
    never used), in place of the held-out demos of the checkpoint's own."""
    from pivot_r.training.samples import WaypointDataset
    from pivot_r.encoders.cache import open_cache
    from pivot_r.models.prompt import PromptEncoder
    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.training.train import collate

    runner = PolicyRunner.from_checkpoint(ckpt)
    facts = runner.info  # what the checkpoint records of its run: dataset, waypoint policy, ...
    model = runner.model.eval()
    own = dataset is None
    dataset = Path(facts["dataset"]["path"] if own else dataset)
    frames = open_cache(dataset, runner.image_encoder, cache, progress=not own)  # another file's: built now
    valid = WaypointDataset(dataset, facts["waypoints"], model.cfg.history, "valid" if own else None, frames,
                            privileged_target=model.cfg.privileged_target)
    trained_on = valid.content_id == facts["dataset"]["content_id"]
    if own and not trained_on:
        raise ValueError(f"{dataset} is not the dataset {ckpt} was trained on (content_id {valid.content_id}, "
                         f"the checkpoint's {facts['dataset']['content_id']})")
    if not own and trained_on:
        raise ValueError(f"{dataset} is the dataset {ckpt} was trained on: leave --dataset out to use its held-out "
                         "demos (all of its demos would include the training ones)")
    prompts = PromptEncoder(runner.text_encoder, model.cfg.primitive_tokens)
    order = torch.randperm(len(valid), generator=torch.Generator().manual_seed(seed))[:batches * batch_size].tolist()
    reads_waypoint = hasattr(model, "predict_waypoint")
    extra = WAYPOINT_CONDITIONS if reads_waypoint else ()
    errors: dict[str, list[torch.Tensor]] = {c: [] for c in CONDITIONS + extra}
    distances: dict[str, list[torch.Tensor]] = {c: [] for c in ("real", *extra)} if reads_waypoint else {}
    with torch.no_grad():
        for i in range(0, len(order), batch_size):
            batch = collate([valid[j] for j in order[i:i + batch_size]], prompts)
            for condition in CONDITIONS:
                b = perturb(batch, condition)
                errors[condition].append((model.act(b) - b["action"].clamp(-1, 1)).abs())
            if reads_waypoint:
                features = waypoint_features(model, batch)
                for condition, feature in features.items():
                    if condition != "real":
                        acted = model.act(batch, waypoint_feature=feature)
                        errors[condition].append((acted - batch["action"].clamp(-1, 1)).abs())
                    distances[condition].append((feature - features["waypoint_true"]).pow(2).mean((1, 2)))
    out = {}
    for condition, parts in errors.items():
        e = torch.cat(parts).mean(0).double()
        out[condition] = {"xyz": round(float(e[:3].mean()), 4), "rotation": round(float(e[3:6].mean()), 4),
                          "gripper": round(float(e[6]), 4), "all": round(float(e.mean()), 4)}
        if condition in distances:
            out[condition]["waypoint_distance"] = round(float(torch.cat(distances[condition]).mean()), 4)
    return out


def format_table(result: dict) -> str:
    distance = any("waypoint_distance" in e for e in result.values())
    lines = [f"{'condition':16s} {'xyz':>7s} {'rotation':>9s} {'gripper':>8s} {'all':>7s}   mean |action error|"
             + ("   distance to M_t" if distance else "")]
    for condition, e in result.items():
        lines.append(f"{condition:16s} {e['xyz']:7.4f} {e['rotation']:9.4f} {e['gripper']:8.4f} {e['all']:7.4f}"
                     + (f"   {e['waypoint_distance']:20.4f}" if "waypoint_distance" in e else ""))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.sensitivity", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--ckpt", required=True, help="a training checkpoint (data/checkpoints/<run>/last.pt)")
    p.add_argument("--batches", type=int, default=10, help="batches of held-out samples")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--seed", type=int, default=0, help="which held-out samples")
    p.add_argument("--cache", help="the feature cache (default: the one next to the dataset)")
    p.add_argument("--dataset", type=Path, help="all demos of another file (e.g. collected with --variation "
                   "unseen_table and a new --seed) instead of the checkpoint's own held-out demos")
    p.add_argument("--out", type=Path, help="also write the result here (JSON)")
    args = p.parse_args(argv)
    if args.batches < 1 or args.batch_size < 2:
        p.error("--batches must be >= 1 and --batch-size >= 2 (other_* conditions swap within a batch)")
    torch.set_num_threads(1)
    try:
        result = sensitivity(args.ckpt, args.batches, args.batch_size, args.seed, args.cache, args.dataset)
    except (ValueError, FileNotFoundError) as e:
        p.error(str(e))
    print(format_table(result))
    if args.out:
        command = recorded_command("pivot_r.experiments.sensitivity", argv)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json(args.out, {"command": command, "conditions": result}, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
