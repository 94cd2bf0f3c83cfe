"""Training entry point: any model, preset, waypoint policy and encoder, on cached frozen features.

    python -m pivot_r.train --model pivot_r --preset cpu --waypoints pac+rsc --dataset data/X.hdf5         --image-encoder simclip --text-encoder minilm --out data/checkpoints/<run>/ [--steps N] [--seed S]         [--resume] [--dry-run]
    torchrun --standalone --nproc_per_node 2 -m pivot_r.train ...    (same flags; DDP, gloo on CPU)

What it does, in order: build (or reuse) the feature cache of the dataset under the image encoder; index the
demos' samples (train demos to learn from, valid demos for the held-out loss); fit the action bins and the
state standardisation on the train demos; train with AdamW, a linear warm-up then inverse-square-root decay;
write metrics and checkpoints to --out (rank 0 only):
    metrics.csv    one row every `log_every` steps (train losses, lr, samples/s) and at each validation
    metrics.json   the run's description, every row, per-epoch means and the best validation loss
    last.pt        resumable checkpoint (contracts: models); best.pt the lowest validation loss so far

Safety: every argument and output is checked before any work (one line on stderr, exit status 2): the preset's
fields as --set and the flags change them (ModelConfig.validate), the dataset, an --out that cannot be written or
holds a last.pt (without --resume), and a --cache that names anything but a feature cache (the dataset itself, a
text file: never replaced). A lock (`<out>/last.pt.lock`) refuses a second run on the same --out (exit status 1).

Determinism: the data order is a function of (seed, epoch) through DistributedSampler, the dropout generator
is re-seeded from (seed, step, rank) before every step and the learning rate is a function of the step, so
`--resume` from last.pt continues exactly as the uninterrupted run would have (tests check bit equality).
Random crop/shift augmentation is not possible on cached features and is not done.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pivot_r.core.config import smoke_or
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, OutputBusy, OutputError, OutputLock, one_line
from pivot_r.dataset import waypoints as wp
from pivot_r.inputs import perceived as localiser
from pivot_r.models import MODELS, make_model, model_class
from pivot_r.models.config import PRESETS, ModelConfig
from pivot_r.models.prompt import PromptEncoder
from pivot_r.training.checkpoint import (
    FORMAT,
    VERSION,
    CheckpointError,
    _check_resume,
    load_checkpoint,
    resume_warning,
    save_checkpoint,
)
from pivot_r.training.precision import autocast, resolve_precision
from pivot_r.training.settings import _cores, _preset, check_arguments, dataset_meta

CSV_FIELDS = ("step", "epoch", "lr", "loss", "loss_act", "loss_scene", "val_loss", "val_loss_act", "val_loss_scene",
              "val_action_l1", "samples_per_s", "elapsed_s")


# ------------------------------------------------------------------------------------------ schedule
def learning_rate(step: int, cfg: ModelConfig) -> float:
    """Linear warm-up to cfg.lr over warmup_steps, then lr * sqrt(warmup / step) (inverse-sqrt decay)."""
    s = step + 1
    return cfg.lr * min(s / cfg.warmup_steps, math.sqrt(cfg.warmup_steps / s))


def step_seed(seed: int, step: int, rank: int) -> int:
    return ((seed * 1_000_003 + step) * 131 + rank) % (2 ** 63)


# ---------------------------------------------------------------------------------------------- data
def collate(items: list[dict], prompts: PromptEncoder, device="cpu") -> dict:
    """WaypointDataset items (frames as cached tokens) -> a model batch (contracts: models)."""
    text, mask = prompts.encode([it["instruction"] for it in items], [it["primitive"] for it in items])
    batch = {
        "obs_tokens": torch.stack([torch.as_tensor(it["rgb"]) for it in items]).float(),
        "state": torch.stack([it["state"] for it in items]).float(),
        "text_tokens": text, "text_mask": mask,
        "waypoint_tokens": torch.stack([torch.as_tensor(it["waypoint_rgb"]) for it in items]).float(),
        "waypoint_position": torch.stack([it["waypoint_position"] for it in items]).float(),
        "action": torch.stack([it["action"] for it in items]).float(),
    }
    if "target_offset" in items[0]:
        batch["target_offset"] = torch.stack([it["target_offset"] for it in items]).float()
    if "waypoint_pixels" in items[0]:  # uint8 patches -> [0, 1]
        batch["waypoint_pixels"] = torch.stack([it["waypoint_pixels"] for it in items]).float() / 255.0
    batch["target_index"] = torch.tensor([localiser.target_index(it["primitive"]) for it in items])
    return {k: v.to(device) for k, v in batch.items()}


def lag_primitives(items: list[dict], dataset, max_lag: int) -> None:
    """`ModelConfig.primitive_lag`: give each item the primitive text of a frame 0..max_lag steps earlier (uniform,
    from torch's generator, which the training loop seeds per step). Only P_t changes: the action and the
    waypoint stay those of frame t, so a stale "close to" with the hand already behind the object is taught
    to push."""
    for item, lag in zip(items, torch.randint(0, max_lag + 1, (len(items),)).tolist()):
        item["primitive"] = dataset.primitive_at(item["demo"], item["t"] - lag)


class MemoryFrames:
    """Every frame of the given demos read from another frame source once and kept in memory (fp16 tokens):
    a training step then costs no file reads."""

    def __init__(self, source, lengths: dict[str, int]):
        self.frames = {name: np.ascontiguousarray(source.read(name, np.arange(n))) for name, n in lengths.items()}

    def read(self, demo, indices) -> np.ndarray:
        return self.frames[demo][np.asarray(indices, dtype=np.int64)]


# ------------------------------------------------------------------------------------ distributed
class Dist:
    """Rank and world size from torchrun's environment; a single process without it."""

    def __init__(self, device: str = "auto"):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        if device == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda was asked for, but torch sees no CUDA device")
        self.device = torch.device(f"cuda:{local}" if device == "cuda" else "cpu")
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)
        if self.world > 1 and not torch.distributed.is_initialized():
            torch.distributed.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
        self.main = self.rank == 0

    def mean(self, values: list[float]) -> list[float]:
        if self.world == 1:
            return values
        t = torch.tensor(values, dtype=torch.float64)
        torch.distributed.all_reduce(t)
        return (t / self.world).tolist()

    def barrier(self) -> None:
        if self.world > 1:
            torch.distributed.barrier()

    def close(self) -> None:
        if self.world > 1 and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


# ------------------------------------------------------------------------------------------ metrics
class Metrics:
    """metrics.csv (appended, so a resumed run continues the file) and metrics.json (rewritten)."""

    def __init__(self, out: Path, run: dict, resume_step: int):
        self.csv, self.json = out / "metrics.csv", out / "metrics.json"
        self.run = run
        self.rows: list[dict] = []
        if resume_step > 0 and self.json.exists():
            old = json.loads(self.json.read_text())
            self.rows = [r for r in old.get("history", []) if r["step"] <= resume_step]
        # rows logged after the checkpoint by a run that was then killed are dropped: they will be redone
        with open(self.csv, "w", newline="") as f:
            w = csv.DictWriter(f, CSV_FIELDS)
            w.writeheader()
            for r in self.rows:
                w.writerow({k: r.get(k, "") for k in CSV_FIELDS})

    def add(self, row: dict) -> None:
        row = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items()}
        self.rows.append(row)
        with open(self.csv, "a", newline="") as f:
            csv.DictWriter(f, CSV_FIELDS).writerow({k: row.get(k, "") for k in CSV_FIELDS})

    def write_json(self, extra: dict) -> None:
        epochs: dict[int, list[float]] = {}
        for r in self.rows:
            if "loss" in r:
                epochs.setdefault(int(r["epoch"]), []).append(r["loss"])
        per_epoch = [{"epoch": e, "mean_loss": round(float(np.mean(v)), 6)} for e, v in sorted(epochs.items())]
        write_json(self.json, {"run": self.run, **extra, "epochs": per_epoch, "history": self.rows})


# ------------------------------------------------------------------------------------------ training
@torch.no_grad()
def validate(model, dataset, prompts: PromptEncoder, batch_size: int, batches: int, seed: int,
             precision: str = "fp32") -> dict:
    """Mean losses (and mean |action error|) over a fixed random subset of the held-out demos' samples."""
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))
    order = order[:batches * batch_size].tolist()
    device = next(model.parameters()).device
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    n = 0
    for i in range(0, len(order), batch_size):
        batch = collate([dataset[j] for j in order[i:i + batch_size]], prompts, device)
        with autocast(precision, device):
            out = model(batch)
            l1 = (model.act(batch) - batch["action"].clamp(-1, 1)).abs().mean()
        for k, v in [*out.items(), ("action_l1", l1)]:
            sums[k] = sums.get(k, 0.0) + float(v) * len(batch["action"])
        n += len(batch["action"])
    model.train(was_training)
    return {f"val_{k}": v / n for k, v in sums.items()}


def param_groups(model, weight_decay: float) -> list[dict]:
    """Weight decay on matrices only (nanoGPT): biases, norms and single vectors are left alone."""
    decay = [p for p in model.parameters() if p.requires_grad and p.ndim >= 2]
    rest = [p for p in model.parameters() if p.requires_grad and p.ndim < 2]
    return [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]


def train(args) -> dict:
    """One training run of the command line's arguments (`parser()`). Everything is checked first
    (`check_arguments`); then the run holds its --out folder's lock (`<out>/last.pt.lock`, rank 0 under torchrun), so
    a second run on the same folder is refused (OutputBusy) instead of interleaving its metrics and checkpoints with
    this one's."""
    check_arguments(args)
    lock = None
    if int(os.environ.get("RANK", "0")) == 0:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        lock = OutputLock(out / "last.pt", holder="another training run").acquire()
    try:
        return _train(args)
    finally:
        if lock is not None:
            lock.release()


def _train(args) -> dict:
    from tqdm.auto import tqdm

    from pivot_r.encoders import make_image_encoder, make_text_encoder
    from pivot_r.encoders.cache import open_cache
    from pivot_r.training.samples import WaypointDataset

    dist = Dist(args.device)
    device = dist.device
    precision = resolve_precision(args.precision, device)
    torch.set_num_threads(args.threads or max(1, _cores() // dist.world))
    cfg0 = _preset(args)
    waypoints = args.waypoints or model_class(args.model).default_waypoints
    dataset_path = Path(args.dataset)
    out = Path(args.out)
    last = out / "last.pt"
    if last.exists() and not args.resume:  # every rank checks, so none is left waiting for the others
        # (checked again here, under the lock: a run on the same --out may have finished since check_arguments)
        raise OutputError(f"{last} exists: pass --resume to continue that run, or choose another --out")
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)

    image_encoder = make_image_encoder(args.image_encoder)
    text_encoder = make_text_encoder(args.text_encoder)
    frames = open_cache(dataset_path, image_encoder, args.cache, progress=dist.main)
    meta = dataset_meta(dataset_path)
    train_set, val_set = (WaypointDataset(dataset_path, waypoints, cfg0.history, split, frames, cfg0.privileged_target)
                          for split in ("train", "valid"))
    pixels = None
    if cfg0.scene_target == "pixels":  # the pixel-decoder ablation's targets come from the dataset's own frames
        from pivot_r.dataset.frame_source import HDF5Frames
        from pivot_r.dataset.pixels import PixelFrames

        pixels = PixelFrames(HDF5Frames(dataset_path, train_set.content_id))
    if args.preload:
        lengths = {n: len(m["state"]) for d in (train_set, val_set) for n, m in d.meta.items()}
        train_set.frames = val_set.frames = MemoryFrames(frames, lengths)
        if pixels is not None:
            pixels = MemoryFrames(pixels, lengths)
    train_set.waypoint_pixels = val_set.waypoint_pixels = pixels

    torch.manual_seed(args.seed)  # the initial weights
    model = make_model(args.model, cfg0, image_encoder.dim, text_encoder.dim)
    cfg = model.cfg
    if cfg.batch_size % dist.world:
        raise ValueError(f"batch size {cfg.batch_size} must be a multiple of the {dist.world} processes")
    per_rank = cfg.batch_size // dist.world
    steps_per_epoch = len(train_set) // cfg.batch_size
    if steps_per_epoch < 1:
        raise ValueError(f"{dataset_path}: {len(train_set)} training samples are fewer than one batch of "
                         f"{cfg.batch_size}; collect more demos or pass a smaller --batch-size")
    model.fit_statistics(np.concatenate([m["actions"] for m in train_set.meta.values()]),
                         np.concatenate([m["state"] for m in train_set.meta.values()]))
    localiser_report = None
    if cfg.localises:  # deterministic (a least-squares fit), so a resumed run fits the same maps again
        coef, localiser_report = localiser.fit_on_demos(dataset_path, list(train_set.meta), list(val_set.meta), frames)
        model.fit_localiser(coef)
        if dist.main:
            print(f"perceived target: {localiser_report}", file=sys.stderr)
    model.to(device)
    prompts = PromptEncoder(text_encoder, cfg.primitive_tokens)
    optimizer = torch.optim.AdamW(param_groups(model, cfg.weight_decay), lr=cfg.lr, betas=(0.9, 0.95))

    run = {"model": args.model, "waypoints": waypoints, "history": cfg.history, "seed": args.seed,
           "precision": precision,
           "image_encoder": {"name": image_encoder.name, "checkpoint": image_encoder.checkpoint},
           "text_encoder": {"name": text_encoder.name, "checkpoint": text_encoder.checkpoint},
           "dataset": {"path": str(dataset_path), "content_id": meta["content_id"]}}
    step, best = 0, math.inf
    if args.resume and last.exists():
        ck = load_checkpoint(last, device)
        _check_resume(ck, run, cfg, last)
        warning = resume_warning(ck, dist.world)
        if warning and dist.main:
            print(f"warning: {warning}", file=sys.stderr)
        model.load_state_dict(ck["model_state"])
        model.tokenizer.load_state_dict(ck["tokenizer"])
        optimizer.load_state_dict(ck["optimizer"])
        step, best = int(ck["step"]), float(ck.get("best_val_loss", math.inf))
        if dist.main:
            print(f"resuming {last} at step {step}", file=sys.stderr)
    elif args.resume and dist.main:
        print(f"no {last} yet: starting a new run", file=sys.stderr)

    net = model
    if dist.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device] if device.type == "cuda" else None)
    sampler = torch.utils.data.DistributedSampler(train_set, num_replicas=dist.world, rank=dist.rank,
                                                  shuffle=True, seed=args.seed, drop_last=True)
    description = {**run, "preset_name": args.preset, "preset": cfg.to_dict(), "world_size": dist.world,
                   "train_samples": len(train_set), "valid_samples": len(val_set),
                   "train_demos": len(train_set.meta), "valid_demos": len(val_set.meta),
                   "steps_per_epoch": steps_per_epoch, "trainable_params": model.num_trainable(),
                   "control_hz": meta["control_hz"], "device": str(device), "threads": torch.get_num_threads(),
                   **({"localiser": localiser_report} if localiser_report else {})}
    metrics = Metrics(out, description, step) if dist.main else None

    def checkpoint(path: Path) -> None:
        save_checkpoint({"format": FORMAT, "version": VERSION, **run, "preset_name": args.preset,
                         "preset": cfg.to_dict(), "token_dim": cfg.token_dim, "text_dim": cfg.text_dim,
                         "model_state": model.state_dict(), "tokenizer": model.tokenizer.state_dict(),
                         "control_hz": meta["control_hz"], "world_size": dist.world, "step": step,
                         "optimizer": optimizer.state_dict(),
                         # no generator state: every step reseeds from (seed, step, rank), so a resumed run
                         # draws what an unbroken one would (tests/test_train.py checks)
                         "rng": {"seed": args.seed}, "best_val_loss": best}, path)

    def evaluate_and_save(final: bool) -> None:
        nonlocal best
        if not dist.main:
            return
        row = {"step": step, "epoch": step // steps_per_epoch, "lr": learning_rate(max(step - 1, 0), cfg)}
        if len(val_set) and step > 0 and (final or step % cfg.eval_every == 0):
            row.update(validate(model, val_set, prompts, per_rank, cfg.val_batches, args.seed, precision))
            metrics.add(row)
            if row["val_loss"] < best:
                best = row["val_loss"]
                checkpoint(out / "best.pt")
        checkpoint(last)
        metrics.write_json({"step": step, "best_val_loss": best if best < math.inf else None, "finished": final})

    model.train()
    start_step = step
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train {args.model}", unit="step", disable=not dist.main)
    window, t_window, t0 = [], time.perf_counter(), time.perf_counter()
    while step < cfg.steps:
        epoch, offset = divmod(step, steps_per_epoch)
        sampler.set_epoch(epoch)
        order = list(sampler)
        for b in range(offset, steps_per_epoch):
            if step >= cfg.steps:
                break
            torch.manual_seed(step_seed(args.seed, step, dist.rank))
            items = [train_set[i] for i in order[b * per_rank:(b + 1) * per_rank]]
            if cfg.primitive_lag:
                lag_primitives(items, train_set, cfg.primitive_lag)
            batch = collate(items, prompts, device)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(step, cfg)
            with autocast(precision, device):
                losses = net(batch)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            step += 1
            window.append([losses[k].item() for k in ("loss", "loss_act")] +
                          [losses["loss_scene"].item() if "loss_scene" in losses else float("nan")])
            if step % cfg.log_every == 0 or step == cfg.steps:
                mean = dist.mean(np.mean(window, axis=0).tolist())
                now = time.perf_counter()
                if dist.main:
                    row = {"step": step, "epoch": epoch, "lr": learning_rate(step - 1, cfg), "loss": mean[0],
                           "loss_act": mean[1], "samples_per_s": len(window) * cfg.batch_size / (now - t_window),
                           "elapsed_s": now - t0}
                    if not math.isnan(mean[2]):
                        row["loss_scene"] = mean[2]
                    metrics.add(row)
                    bar.set_postfix(loss=f"{mean[0]:.3f}", act=f"{mean[1]:.3f}")
                window, t_window = [], now
            bar.update(1)
            if step < cfg.steps and (step % cfg.eval_every == 0 or step % cfg.checkpoint_every == 0):
                evaluate_and_save(final=False)
    bar.close()
    if step > start_step or not last.exists():  # a finished run resumed again leaves its files as they are
        evaluate_and_save(final=True)
    dist.barrier()
    dist.close()
    return {"step": step, "best_val_loss": best, "out": str(out)}


def dry_run(args) -> int:
    """Build the model from the preset alone (no dataset, no weights) and report its size."""
    cfg = _preset(args)
    model = make_model(args.model, cfg, cfg.token_dim, cfg.text_dim)
    print(f"model={args.model} preset={args.preset} token_dim={model.cfg.token_dim} text_dim={model.cfg.text_dim} "
          f"use_primitive={model.use_primitive}")
    for name, child in model.named_children():
        print(f"  {name:<16} {sum(p.numel() for p in child.parameters() if p.requires_grad):>12,}")
    for name, p in model.named_parameters(recurse=False):
        print(f"  {name:<16} {p.numel():>12,}")
    print(f"trainable_params={model.num_trainable()}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m pivot_r.train", description=__doc__.split("\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="pivot_r", choices=list(MODELS))
    p.add_argument("--preset", default=smoke_or("cpu", "smoke"), choices=list(PRESETS))
    p.add_argument("--waypoints", default=None, choices=list(wp.POLICIES),
                   help="scene target labelling (default: the model's own: pac+rsc, GR-1 next)")
    p.add_argument("--dataset", help="demonstration dataset (.hdf5), from python -m pivot_r.collect")
    p.add_argument("--image-encoder", default="simclip")
    p.add_argument("--text-encoder", default="minilm")
    p.add_argument("--cache", default=None, help="feature cache path (default data/cache/<dataset>.<encoder>.h5)")
    p.add_argument("--out", help="run folder for metrics and checkpoints")
    p.add_argument("--steps", type=int, default=None, help="override the preset's steps")
    p.add_argument("--batch-size", type=int, default=None, help="override the preset's (global) batch size")
    p.add_argument("--lr", type=float, default=None, help="override the preset's peak learning rate")
    p.add_argument("--bin-kind", default=None, choices=["uniform", "quantile"])
    p.add_argument("--use-primitive", default=None, action=argparse.BooleanOptionalAction,
                   help="primitive text in the prompt (default: the model's own: PIVOT-R yes, baselines no)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override any preset field, e.g. --set action_layers=6 (repeatable; for ablations)")
    p.add_argument("--token-dim", type=int, default=None, help="dry run only: image token width")
    p.add_argument("--text-dim", type=int, default=None, help="dry run only: text token width")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads per process (default: cores / processes)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                   help="auto: CUDA when torch sees a GPU (process i of torchrun uses GPU i), else CPU")
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                   help="bf16 autocast of the forward pass; auto: bf16 on CPUs with AMX or AVX-512 BF16 and on GPUs with bf16")
    p.add_argument("--preload", action=argparse.BooleanOptionalAction, default=True,
                   help="hold the cached tokens of the dataset in memory (default on)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/last.pt (a fresh run if missing)")
    p.add_argument("--dry-run", action="store_true", help="build the model, print trainable_params=N, exit")
    return p


def main(argv=None) -> int:
    """The command line. Bad arguments, a missing or foreign --dataset or --cache and an --out that cannot or may
    not be written are one line with exit status 2, before any work; a run that cannot go on (another run holds
    --out, a checkpoint that cannot be resumed) is one line with exit status 1."""
    from pivot_r.dataset.hdf5 import DatasetError

    p = parser()
    args = p.parse_args(argv)
    if args.dry_run:
        try:
            return dry_run(args)
        except ValueError as e:
            p.error(str(e))
    missing = [f"--{k}" for k in ("dataset", "out") if not getattr(args, k)]
    if missing:
        p.error(f"{' and '.join(missing)} required (unless --dry-run)")
    if (args.token_dim or args.text_dim):
        p.error("--token-dim/--text-dim are for --dry-run; a real run takes them from the encoders")
    try:
        check_arguments(args)
    except ValueError as e:
        p.error(str(e))
    try:
        result = train(args)
    except CheckpointError as e:  # a damaged or foreign --resume checkpoint: one line, not a traceback
        print(f"train: {e}", file=sys.stderr)
        return 1
    except (ValueError, OutputBusy, DatasetError, OSError) as e:  # the run cannot go on: one line, exit status 1
        print(f"train: {one_line(e)}", file=sys.stderr)
        return 1
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
