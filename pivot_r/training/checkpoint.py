"""Policy checkpoints: their format, loading them safely (weights only), and what a resumed run may change.
"""
from __future__ import annotations

from pathlib import Path

import torch

from pivot_r.models.config import ModelConfig

FORMAT = "pivot_r.policy_checkpoint"
VERSION = 1
# fields that may differ between a checkpoint and a resumed run (how long to run and how often to write)
RESUMABLE_CHANGES = ("steps", "log_every", "eval_every", "val_batches", "checkpoint_every")


# ------------------------------------------------------------------------------------- checkpoints
def load_checkpoint(path: str | Path, device="cpu") -> dict:
    """A policy checkpoint, loaded with weights_only=True (plain types and tensors only), checked for format."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint (train one with `python -m pivot_r.train`)")
    ck = torch.load(path, map_location=device, weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != FORMAT or ck.get("version") != VERSION:
        raise ValueError(f"{path}: not a pivot_r policy checkpoint of version {VERSION}")
    return ck


def _check_resume(ck: dict, run: dict, cfg: ModelConfig, path: Path) -> None:
    problems = [f"{k}: checkpoint {ck.get(k)!r}, this run {v!r}" for k, v in run.items() if ck.get(k) != v]
    saved = ModelConfig.from_dict(ck["preset"]).to_dict()  # a field added since takes its default (the old behaviour)
    for k, v in cfg.to_dict().items():
        if k not in RESUMABLE_CHANGES and saved.get(k) != v:
            problems.append(f"preset.{k}: checkpoint {saved.get(k)!r}, this run {v!r}")
    if problems:
        raise ValueError(f"{path} cannot be resumed by this run; it differs in: " + "; ".join(problems))


def resume_warning(ck: dict, world_size: int) -> str | None:
    """A resume with another process count is allowed (the global batch stays the same), but each process then
    draws other samples than the unbroken run would have: say so rather than let it pass as bit-exact.
    Checkpoints from before world_size was saved say nothing."""
    saved = ck.get("world_size")
    if saved is None or saved == world_size:
        return None
    return (f"resuming a run trained with {saved} process(es) in {world_size}: training continues with the same "
            "global batch, but its sample order differs from the unbroken run's, so it is not bit-exact")
