"""Pretrain SimCLIP on MiniWave frames, with what the simulator knows as targets (docs/design.md §4, issue 7).

    python -m pivot_r.encoders.pretrain --minutes 60 --out data/checkpoints/simclip.pt [--frames N] [--seed S] [--resume]

1. Renders (once; resumable) a frame bank of N frames from seeded expert and random-motion episodes
   (`frames.py`) under data/frames/, or reuses it.
2. Trains for `--minutes` of training time (or `--steps` steps) on
   - the CLIP loss between the mean-pooled image embedding and the frame's generated scene caption
     (frames with the same caption count as positives of each other);
   - dense per-patch targets: which class (object, robot, cabinet, table, background), category and colour
     covers how much of each patch;
   - a spatial-softmax keypoint per catalogue object and for the gripper (and the table point below it):
     cross-entropy on the patch holding it, plus the L1 error of the softmax's expected location (patch
     centres plus predicted sub-patch offsets) to the true one;
   - the gripper's position and opening, regressed from the mean token.
3. Every `--eval-every` seconds: held-out (whole episodes set aside) caption<->frame top-1 retrieval beside
   chance, keypoint error in pixels and gripper error in cm; logged to <out>.log.csv.
4. Saves the encoder to --out and the training state to <out>.resume.pt every few minutes and when stopped
   (Ctrl-C or SIGTERM): `--resume` continues from it. With the same --minutes the schedule continues exactly;
   a larger --minutes extends the run.

The learning rate follows a warm-up and a cosine over the budget: over training time with --minutes (so the
step count depends on the machine), over steps with --steps (fully deterministic for a seed).
"""
from __future__ import annotations

import argparse
import csv
import math
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pivot_r.core.command import recorded_command
from pivot_r.core.io import save_torch
from pivot_r.core.provenance import cpu_has_native_bf16
from pivot_r.core.config import DATA_DIR, smoke_or
from pivot_r.encoders import frames as fb
from pivot_r.encoders.base import GRID, NUM_TOKENS, to_input
from pivot_r.encoders.simclip import DEFAULT_ARCH, SimCLIP, keypoint_readout, model_config, save_checkpoint

LOSS_WEIGHTS = {"clip": 1.0, "classes": 1.0, "category": 0.5, "colour": 0.5, "kp_patch": 1.0, "kp_loc": 2.0,
                "gripper": 1.0}


@dataclass(frozen=True)
class PretrainConfig:
    minutes: float = 60.0
    frames: int = 20000
    seed: int = 0
    arch: str = DEFAULT_ARCH
    batch_size: int = 64
    lr: float = 5e-4
    weight_decay: float = 0.05
    warmup_steps: int = 100
    steps: int | None = None          # a step budget instead of the time budget
    heldout: int = 600                # frames of whole held-out episodes for the retrieval metric
    jitter: float = 0.2               # brightness jitter (x U(1-j, 1+j)): light varies in MiniWave
    eval_every_s: float = 120.0
    save_every_s: float = 300.0
    bank_image_size: int = 224
    bf16: bool | None = None          # bfloat16 autocast (None: where the CPU has native bf16, AMX / AVX-512 BF16;
                                      # 1.3-1.9x faster steps here)
    weights: dict = field(default_factory=lambda: dict(LOSS_WEIGHTS))

    def __post_init__(self):
        if not (self.minutes > 0 or self.steps):
            raise ValueError(f"minutes must be > 0 (or give steps), not {self.minutes}")
        if self.steps is not None and self.steps < 1:
            raise ValueError(f"steps must be >= 1, not {self.steps}")
        if self.batch_size < 2:
            raise ValueError(f"batch_size must be >= 2 (the contrastive loss needs negatives), not {self.batch_size}")
        if self.frames < 2 * self.batch_size:
            raise ValueError(f"frames ({self.frames}) must be at least twice the batch size ({self.batch_size})")
        model_config(self.arch)
        if self.bf16 is None:
            object.__setattr__(self, "bf16", cpu_has_native_bf16())

    # what a resumed run must share with the run it resumes
    def identity(self) -> dict:
        d = asdict(self)
        for k in ("minutes", "steps", "eval_every_s", "save_every_s"):
            d.pop(k)
        return d


# ------------------------------------------------------------------------------------------------ targets
class Targets:
    """Every frame's training targets as tensors, computed once from a bank."""

    def __init__(self, bank: fb.FrameBank, tokenizer):
        n_obj = len(fb.OBJECTS)
        cov = torch.from_numpy(bank.coverage.astype(np.float32))
        self.coverage = cov
        self.category = cov @ self._attribute_map([o.category for o in fb.objs.CATALOG], fb.CATEGORIES, n_obj)
        self.colour = cov @ self._attribute_map([o.color for o in fb.objs.CATALOG], fb.COLOURS, n_obj)
        uv = torch.from_numpy(bank.keypoints) * GRID                      # (N, K, 2) in patch units
        present = torch.from_numpy(bank.kp_present)
        cell = uv.floor().clamp(0, GRID - 1).long()
        self.kp_index = torch.where(present, cell[..., 1] * GRID + cell[..., 0], torch.full_like(cell[..., 0], NUM_TOKENS))
        self.kp_uv = uv.clamp(-1.0, GRID + 1.0)
        self.kp_present = present
        grip = torch.from_numpy(bank.gripper)
        self.grip_mean, self.grip_std = grip.mean(0), grip.std(0).clamp_min(1e-3)
        self.gripper = (grip - self.grip_mean) / self.grip_std
        _, ids = np.unique(np.array(bank.captions), return_inverse=True)
        self.caption_id = torch.from_numpy(ids.astype(np.int64))
        self.text = tokenizer(bank.captions)

    @staticmethod
    def _attribute_map(values: list[str], words: tuple[str, ...], n_obj: int) -> torch.Tensor:
        """(C, len(words) + 1): object classes to their word, every other class to the last column ("none")."""
        m = torch.zeros(len(fb.CLASSES), len(words) + 1)
        for k, v in enumerate(values):
            m[k, words.index(v)] = 1
        m[n_obj:, -1] = 1
        return m

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {k: getattr(self, k)[idx] for k in ("coverage", "category", "colour", "kp_index", "kp_uv",
                                                   "kp_present", "gripper", "caption_id", "text")}


def soft_ce(logits: torch.Tensor, target: torch.Tensor, dim: int = -1) -> torch.Tensor:
    return -(target * logits.log_softmax(dim=dim)).sum(dim=dim).mean()


def losses(model: SimCLIP, x01: torch.Tensor, t: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    emb, tokens = model.visual(x01)
    out = model.heads(tokens)
    img = F.normalize(emb, dim=-1)
    txt = F.normalize(model.encode_text(t["text"]), dim=-1)
    logits = model.clip.logit_scale.exp().clamp(max=100) * img @ txt.T
    same = (t["caption_id"][:, None] == t["caption_id"][None]).float()   # equal captions are positives
    same = same / same.sum(dim=1, keepdim=True)
    present = t["kp_present"]
    _, _, loc = keypoint_readout(out)
    return {
        "clip": (soft_ce(logits, same) + soft_ce(logits.T, same)) / 2,
        "classes": soft_ce(out["classes"], t["coverage"]),
        "category": soft_ce(out["category"], t["category"]),
        "colour": soft_ce(out["colour"], t["colour"]),
        "kp_patch": F.cross_entropy(out["kp_logits"], t["kp_index"]),
        "kp_loc": F.smooth_l1_loss(loc[present], t["kp_uv"][present], beta=0.1),
        "gripper": F.mse_loss(out["gripper"], t["gripper"]),
    }


def total(parts: dict[str, torch.Tensor], weights: dict[str, float]) -> torch.Tensor:
    return sum(weights[k] * v for k, v in parts.items())


# --------------------------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate(model: SimCLIP, rgb: np.ndarray, targets: Targets, idx: np.ndarray, batch: int = 200) -> dict:
    """Held-out metrics: caption<->frame top-1 retrieval (a hit when the retrieved item has the query's caption)
    beside its chance level, keypoint error (pixels of a 224-px frame), gripper error (cm)."""
    model.eval()
    embs, txts, kp_err, grip_err = [], [], [], []
    for i in range(0, len(idx), batch):
        j = torch.from_numpy(idx[i:i + batch])
        t = targets.batch(j)
        emb, tokens = model.visual(to_input(torch.from_numpy(rgb[j.numpy()]), model.image_size))
        out = model.heads(tokens)
        embs.append(F.normalize(emb, dim=-1))
        txts.append(F.normalize(model.encode_text(t["text"]), dim=-1))
        _, _, loc = keypoint_readout(out)
        present = t["kp_present"][:, :len(fb.OBJECTS)]
        kp_err.append(((loc - t["kp_uv"])[:, :len(fb.OBJECTS)][present]).norm(dim=-1) * (224 / GRID))
        pred = out["gripper"][:, :3] * targets.grip_std[:3] + targets.grip_mean[:3]
        true = t["gripper"][:, :3] * targets.grip_std[:3] + targets.grip_mean[:3]
        grip_err.append((pred - true).norm(dim=-1) * 100)
    model.train()
    sim = torch.cat(embs) @ torch.cat(txts).T
    cid = targets.caption_id[torch.from_numpy(idx)]
    i2t = (cid[sim.argmax(dim=1)] == cid).float().mean().item()
    t2i = (cid[sim.argmax(dim=0)] == cid).float().mean().item()
    chance = (cid[:, None] == cid[None]).float().mean().item()
    return {"retrieval_top1": (i2t + t2i) / 2, "retrieval_i2t": i2t, "retrieval_t2i": t2i, "chance": chance,
            "heldout": len(idx), "kp_px": torch.cat(kp_err).median().item(),
            "grip_cm": torch.cat(grip_err).median().item()}


def split_heldout(bank: fb.FrameBank, heldout: int) -> tuple[np.ndarray, np.ndarray]:
    """Whole episodes from the end of the bank until `heldout` frames (at most a tenth of the bank) are set aside."""
    want = min(heldout, len(bank) // 10)
    episodes = np.unique(bank.episode)[::-1]
    chosen, count = [], 0
    for e in episodes:
        if count >= want:
            break
        chosen.append(e)
        count += int((bank.episode == e).sum())
    held = np.isin(bank.episode, chosen)
    return np.nonzero(~held)[0], np.nonzero(held)[0]


# ---------------------------------------------------------------------------------------------- training
def resume_path(out: Path) -> Path:
    return out.with_name(out.stem + ".resume.pt")


def log_path(out: Path) -> Path:
    return out.with_name(out.stem + ".log.csv")


def _lr(cfg: PretrainConfig, step: int, progress: float) -> float:
    warm = min(1.0, (step + 1) / cfg.warmup_steps)
    return cfg.lr * warm * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


class _Stop:
    """Turns SIGTERM into a clean stop at the next step (Ctrl-C too), so the state is saved."""

    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):
        self.requested = True


def pretrain(cfg: PretrainConfig, out: str | Path, resume: bool = False, bank_path: str | Path | None = None,
             progress: bool = True, command: str = "", session_s: float | None = None,
             session_steps: int | None = None, bank_workers: int = 1) -> dict:
    """Train SimCLIP; returns the last held-out evaluation and the run's summary.

    `session_s` / `session_steps` end this session early (saving the state, as a SIGTERM would), so that a long
    run can be spread over several sessions with `resume=True`; the result is the same as one uninterrupted run.
    """
    from tqdm.auto import tqdm

    out = Path(out)
    bank_cfg = fb.BankConfig(frames=cfg.frames, seed=cfg.seed, purpose="pretrain", image_size=cfg.bank_image_size)
    bank_file = fb.build_bank(bank_cfg, bank_path, progress=progress, workers=bank_workers)
    model = SimCLIP(cfg.arch, cfg.seed)
    bank = fb.load_bank(bank_file, size=model.image_size)
    train_idx, held_idx = split_heldout(bank, cfg.heldout)
    targets = Targets(bank, model.tokenizer)
    # The captions use a few dozen of the tokenizer's 49408 tokens: random, fixed token embeddings serve them as
    # well as learnt ones, and leaving them out of the optimiser halves the cost of its step.
    model.clip.token_embedding.weight.requires_grad_(False)
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                                  weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    step, elapsed, log = 0, 0.0, []
    state_file = resume_path(out)
    if resume and state_file.exists():
        state = torch.load(state_file, map_location="cpu", weights_only=True)
        if state["config"] != cfg.identity() or state["bank_content_id"] != bank.content_id:
            raise ValueError(f"{state_file} was saved by a run with other settings or another frame bank "
                             f"({state['config']}); start afresh without --resume or match them")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        gen.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])
        step, elapsed, log = int(state["step"]), float(state["elapsed_s"]), list(state["log"])
    else:
        with torch.no_grad():  # input statistics of the training frames (docs/design.md §4: subtract the mean image)
            mean = np.zeros((model.image_size, model.image_size, 3))
            for i in range(0, len(train_idx), 1024):
                mean += bank.rgb[train_idx[i:i + 1024]].astype(np.float64).sum(axis=0)
            mean_image = torch.from_numpy(mean / len(train_idx) / 255.0).float().permute(2, 0, 1)
            sample = bank.rgb[train_idx[:: max(1, len(train_idx) // 2000)]]
            model.mean_image.copy_(mean_image)
            model.pixel_std.copy_((to_input(torch.from_numpy(sample), model.image_size) - mean_image).std())
    budget_s = cfg.minutes * 60.0

    def progress_now() -> float:
        return step / cfg.steps if cfg.steps else elapsed / budget_s

    def summary(ev: dict) -> dict:
        return {"command": command, "arch": cfg.arch, "steps": step, "train_seconds": round(elapsed, 1),
                "frames": len(bank), "train_frames": len(train_idx), "bank": str(bank_file),
                "bank_content_id": bank.content_id, "batch_size": cfg.batch_size, "seed": cfg.seed, **ev}

    def save(ev: dict) -> None:
        out.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(model, out, summary(ev))
        save_torch({"config": cfg.identity(), "bank_content_id": bank.content_id, "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(), "generator": gen.get_state(), "torch_rng": torch.get_rng_state(),
                    "step": step, "elapsed_s": elapsed, "log": log}, state_file)

    stop = _Stop()
    # both explicitly: a process started in the background ignores SIGINT, and Ctrl-C should save too
    old_handlers = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    fields = ["step", "train_seconds", "loss", *LOSS_WEIGHTS, "retrieval_top1", "chance", "kp_px", "grip_cm", "img_per_s"]
    bar = tqdm(total=cfg.steps or int(budget_s), initial=min(step if cfg.steps else int(elapsed), cfg.steps or int(budget_s)),
               unit="step" if cfg.steps else "s", desc="SimCLIP pretraining", disable=not progress)
    ev = log[-1] if log else {}
    running: dict[str, float] = {}
    seen, last_eval, last_save = 0, elapsed, elapsed
    session_start_s, session_start_step = elapsed, step

    def session_over() -> bool:
        return ((session_s is not None and elapsed - session_start_s >= session_s)
                or (session_steps is not None and step - session_start_step >= session_steps))

    model.train()
    try:
        while progress_now() < 1.0 and not stop.requested and not session_over():
            t0 = time.perf_counter()
            j = train_idx[torch.randint(len(train_idx), (cfg.batch_size,), generator=gen).numpy()]
            x = to_input(torch.from_numpy(bank.rgb[j]), model.image_size)
            if cfg.jitter:
                gain = 1 + cfg.jitter * (2 * torch.rand(len(j), 1, 1, 1, generator=gen) - 1)
                x = (x * gain).clamp_(0, 1)
            for group in optimizer.param_groups:
                group["lr"] = _lr(cfg, step, progress_now())
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bf16):  # weights stay float32
                parts = {k: v.float() for k, v in losses(model, x, targets.batch(torch.from_numpy(j))).items()}
            loss = total(parts, cfg.weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
            dt = time.perf_counter() - t0
            step, elapsed, seen = step + 1, elapsed + dt, seen + len(j)
            for k, v in {"loss": loss.item(), **{k: v.item() for k, v in parts.items()}}.items():
                running[k] = v if k not in running else 0.95 * running[k] + 0.05 * v
            bar.update(1 if cfg.steps else max(0, min(int(elapsed), bar.total) - bar.n))
            bar.set_postfix(step=step, loss=f"{running['loss']:.3f}", img_s=f"{len(j) / dt:.0f}")
            if elapsed - last_eval >= cfg.eval_every_s or progress_now() >= 1.0:
                ev = {"step": step, "train_seconds": round(elapsed, 1), **{k: round(v, 4) for k, v in running.items()},
                      **evaluate(model, bank.rgb, targets, held_idx), "img_per_s": round(seen / (elapsed - last_eval), 1)}
                log.append(ev)
                _append_csv(log_path(out), fields, ev)
                bar.write(f"step {step} ({elapsed / 60:.1f} min): loss {running['loss']:.3f}, held-out retrieval "
                          f"{100 * ev['retrieval_top1']:.1f}% (chance {100 * ev['chance']:.1f}%), keypoints "
                          f"{ev['kp_px']:.1f} px, gripper {ev['grip_cm']:.1f} cm, {ev['img_per_s']:.0f} img/s")
                seen, last_eval = 0, elapsed
            if elapsed - last_save >= cfg.save_every_s:
                save(ev)
                last_save = elapsed
    finally:
        bar.close()
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
    # interrupted: stopped by a signal, not by a session budget; the command then exits non-zero, so nothing
    # chained after it (the pipeline's training) runs on a half-pretrained encoder
    ended = {"stopped_early": progress_now() < 1.0, "interrupted": stop.requested}
    if step == session_start_step and log and Path(out).exists():  # nothing trained: leave the files as they are
        return summary(log[-1]) | ended
    if not log or log[-1].get("step") != step:
        ev = {"step": step, "train_seconds": round(elapsed, 1), **{k: round(v, 4) for k, v in running.items()},
              **evaluate(model, bank.rgb, targets, held_idx)}
        log.append(ev)
        _append_csv(log_path(out), fields, ev)
    save(ev)
    return summary(ev) | ended


def _append_csv(path: Path, fields: list[str], row: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


# --------------------------------------------------------------------------------------------------- CLI
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pivot_r.encoders.pretrain", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=smoke_or(60.0, 0.3), help="training time budget")
    p.add_argument("--out", default=str(DATA_DIR / "checkpoints" / "simclip.pt"))
    p.add_argument("--frames", type=int, default=smoke_or(20000, 160), help="frames in the frame bank")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from <out>.resume.pt")
    p.add_argument("--session-minutes", type=float, default=None,
                   help="stop this session after this much training time (the state is saved; --resume continues)")
    p.add_argument("--steps", type=int, default=None, help="a step budget instead of --minutes")
    p.add_argument("--batch-size", type=int, default=smoke_or(64, 16))
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--arch", default=DEFAULT_ARCH, help="a config in pivot_r/encoders/model_configs/")
    p.add_argument("--heldout", type=int, default=smoke_or(600, 16), help="held-out frames for retrieval")
    p.add_argument("--eval-every", type=float, default=smoke_or(120.0, 10.0), help="seconds between evaluations")
    p.add_argument("--bank", default=None, help="frame bank file (default: data/frames/pretrain_<N>_s<seed>_224px_stride4.h5)")
    p.add_argument("--bank-image-size", type=int, default=224)
    p.add_argument("--bank-workers", type=int, default=1, help="processes rendering the frame bank")
    p.add_argument("--no-bf16", action="store_true", help="train in float32 (default: bfloat16 autocast)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's choice; 1 is faster on a machine other jobs keep busy)")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    out = Path(args.out)
    if out.is_dir():
        _parser().error(f"--out must name a file, not the folder {out}")
    if out.exists() and not args.resume and resume_path(out).exists():
        _parser().error(f"{out} has a saved training state ({resume_path(out)}): pass --resume to continue it, "
                        "or delete both files to start again")
    try:
        cfg = PretrainConfig(minutes=args.minutes, frames=args.frames, seed=args.seed, arch=args.arch,
                             batch_size=args.batch_size, lr=args.lr, steps=args.steps, heldout=args.heldout,
                             eval_every_s=args.eval_every, bank_image_size=args.bank_image_size, bf16=False if args.no_bf16 else None)
    except ValueError as e:
        _parser().error(str(e))
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.resume:
        log_path(out).unlink(missing_ok=True)
    result = pretrain(cfg, out, args.resume, args.bank, command=recorded_command("pivot_r.encoders.pretrain", argv),
                      session_s=None if args.session_minutes is None else 60 * args.session_minutes,
                      bank_workers=args.bank_workers)
    print(f"SimCLIP: {result['steps']} steps in {result['train_seconds'] / 60:.1f} min on {result['train_frames']} frames; "
          f"held-out caption<->frame top-1 {100 * result['retrieval_top1']:.1f}% among {result['heldout']} "
          f"(chance {100 * result['chance']:.1f}%), keypoints {result['kp_px']:.1f} px, gripper {result['grip_cm']:.1f} cm"
          f"{' (stopped early: --resume continues)' if result['stopped_early'] else ''} -> {out}")
    return 130 if result["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
