"""A training run's settings: the preset with its --set overrides and the command line's flags, checked
before any work starts, so a bad value is one line, not a traceback hours in (`python -m pivot_r.train`, and the
pipeline's check of every --set before its first stage).
"""
from __future__ import annotations

from dataclasses import replace

import os
from pathlib import Path

import torch

from pivot_r.core.outputs import OutputError, check_output_folder
from pivot_r.models.config import ModelConfig, get_preset


def dataset_meta(path: Path) -> dict:
    from pivot_r.dataset.hdf5 import file_info, open_dataset

    with open_dataset(path) as f:
        info = file_info(path, f)
    return {"content_id": info.content_id, "control_hz": round(1.0 / info.dt, 6)}


# --------------------------------------------------------------------------------------------- CLI
def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _preset(args) -> ModelConfig:
    return preset_config(args.preset, args.set or (), steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                         bin_kind=args.bin_kind, use_primitive=args.use_primitive, token_dim=args.token_dim,
                         text_dim=args.text_dim)


def preset_config(preset: str, settings=(), **flags) -> ModelConfig:
    """A run's ModelConfig: the preset, changed by its `--set KEY=VALUE` settings, then by the flags that name a
    field (steps=, lr=, ...; None: not given). ValueError for an unknown preset or key, or for any value that
    ModelConfig.validate refuses, naming the preset and what changed it (the pipeline checks its --set with this
    before any stage runs)."""
    cfg = get_preset(preset)
    changes = dict(parse_setting(cfg, s) for s in settings)
    try:
        return replace(cfg, **changes).override(**flags)  # a --set of none is a value; a flag's None is "not given"
    except ValueError as e:
        given = [f"--set {s}" for s in settings] + [f"--{k.replace('_', '-')} {v}" for k, v in flags.items()
                                                    if v is not None]
        raise ValueError(f"{e} (preset {preset}{' with ' + ' '.join(given) if given else ''})") from None


# ModelConfig fields that a real run takes from its encoders and its dataset: a --set of one could only fail later
INPUT_FIELDS = ("token_dim", "text_dim", "num_tokens", "state_dim", "action_dim")


def check_settings(preset: str, settings=()) -> ModelConfig:
    """The preset changed by `--set KEY=VALUE` settings as a real run takes them: `preset_config`, and no setting of
    a field the encoders and the dataset fix (INPUT_FIELDS). ValueError otherwise."""
    fixed = [k for k in (str(s).partition("=")[0] for s in settings) if k in INPUT_FIELDS]
    if fixed:
        raise ValueError(f"--set {fixed[0]}: a real run takes {', '.join(INPUT_FIELDS)} from its encoders and "
                         "dataset (a --dry-run takes --token-dim and --text-dim)")
    return preset_config(preset, settings)


def check_arguments(args) -> ModelConfig:
    """Every argument of a real run and every output it will write, checked before any work (no folder made, no
    encoder loaded, no cache built): ValueError (OutputError for an output) in one line. Returns the run's config.

    Outputs: --out must be a folder this process can write, without a last.pt unless --resume; --cache (or the
    default cache path) must be writable and hold nothing but a feature cache (`pivot_r.encoders.cache`)."""
    from pivot_r.dataset.hdf5 import DatasetError
    from pivot_r.encoders.cache import check_cache_path, default_path

    check_settings(args.preset, args.set or ())
    cfg = _preset(args)
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, not {args.threads}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, not {args.seed}")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda was asked for, but torch sees no CUDA device")
    from pivot_r.models import resolve_config

    if resolve_config(args.model, cfg, cfg.token_dim, cfg.text_dim).localises and \
            args.image_encoder.split(":")[0] != "simclip":
        # the localiser reads SimCLIP's keypoint channels; another encoder's last channels would be read as if
        # they were keypoints, silently
        raise ValueError(f"perceived_target (PIVOT-R's in the cpu preset) and perceived_objects read SimCLIP's "
                         f"keypoints, which {args.image_encoder} has none of: use --image-encoder simclip, or --set "
                         "perceived_target=false (and perceived_objects=false) for the paper's inputs")
    dataset = Path(args.dataset)
    try:
        dataset_meta(dataset)
    except (DatasetError, OSError) as e:
        raise ValueError(f"--dataset {e}") from None
    out = check_output_folder(args.out, "--out")
    if (out / "last.pt").exists() and not args.resume:
        raise OutputError(f"{out / 'last.pt'} exists: pass --resume to continue that run, or choose another --out")
    if args.cache:
        check_cache_path(args.cache, dataset, "--cache")
    else:
        check_cache_path(default_path(dataset, None), dataset, "the default --cache")
    return cfg


def parse_setting(cfg: ModelConfig, text: str) -> tuple[str, object]:
    """"action_layers=6" -> ("action_layers", 6), typed like the preset's field (for ablations)."""
    key, sep, value = text.partition("=")
    fields = cfg.to_dict()
    if not sep or key not in fields:
        raise ValueError(f"--set takes KEY=VALUE with KEY one of: {', '.join(fields)} (got {text!r})")
    current = fields[key]
    if isinstance(current, bool) or current is None:
        words = {"true": True, "false": False, "none": None}
        if value.lower() not in words:
            raise ValueError(f"--set {key}= takes true, false or none, not {value!r}")
        return key, words[value.lower()]
    try:
        return key, type(current)(value)
    except ValueError as e:
        raise ValueError(f"--set {key}= needs a {type(current).__name__}, not {value!r}") from e
