"""Model throughput on this machine, for the `cpu` and `paper` presets (docs/design.md §13):

    python -m pivot_r.bench model [--threads N] [--seconds S] [--out data/results/bench_model.json]

- encoder images/s: the preset's image encoder on batches of 32 policy-camera frames (SimCLIP for cpu,
  ViT-B/32 for paper; weights do not change the cost, so random-init copies are timed when none is trained)
- training samples/s per model: forward + backward + AdamW on random tokens of the preset's shapes, with the
  trainer's autocast (bf16 on CPUs with AMX); no data loading: `python -m pivot_r.train` reports its own
  end-to-end rate in metrics.csv. One process. On this idle 2-core machine one 2-thread training process ran
  1.5x as many steps/s as torchrun's two 1-thread processes (the pipeline's default); while another job held a
  core, 2 threads were the slower choice by far (README, The world model)
- inference latency per module at batch 1 (one control step): encoder, scene module, action module and the
  full step (encoder + scene + action); for the baselines the action column is the whole model
Each figure is the median of repeated timings within a time box of `--seconds` per measurement.
Ratios printed at the end put them beside the paper's RTX 4090 figures (27 ms/step with AHE, 756 ms without,
RT-1 21 ms, BC-Z 12 ms).
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path

import torch

from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, check_output_file
from pivot_r.core.command import recorded_command
from pivot_r.core import config
from pivot_r.core.provenance import cpu_description
from pivot_r.encoders.frames import OBJECTS

ENCODERS = {"cpu": ("simclip", "simclip:random"), "paper": ("openclip:ViT-B-32:random",)}
TEXT_LENGTH = 16 + 14   # primitive positions + a typical instruction in MiniLM tokens
PAPER_MS = {"pivot_r_ahe": 27.0, "pivot_r_sync": 756.0, "rt1": 21.0, "bcz": 12.0}


def timed(fn, seconds: float, min_runs: int = 3, warmup: int = 1) -> float:
    """Median seconds per call of fn(), over at least `min_runs` calls or `seconds` of calls."""
    for _ in range(warmup):
        fn()
    times, start = [], time.perf_counter()
    while len(times) < min_runs or time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def synthetic_batch(cfg, batch: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(batch, TEXT_LENGTH, dtype=torch.bool)
    mask[:, 9:cfg.primitive_tokens] = False  # a primitive text of 9 tokens
    return {"obs_tokens": torch.randn(batch, cfg.history, cfg.num_tokens, cfg.token_dim, generator=g),
            "state": torch.randn(batch, cfg.history, cfg.state_dim, generator=g),
            "text_tokens": torch.randn(batch, TEXT_LENGTH, cfg.text_dim, generator=g), "text_mask": mask,
            "waypoint_tokens": torch.randn(batch, cfg.num_tokens, cfg.token_dim, generator=g),
            "action": torch.rand(batch, cfg.action_dim, generator=g) * 2 - 1,
            # the perceived target's object (cpu preset): a catalogue index, or -1 for the door
            "target_index": torch.randint(-1, len(OBJECTS), (batch,), generator=g)}


def image_encoder(preset: str):
    from pivot_r.encoders import make_image_encoder

    for spec in ENCODERS[preset]:
        try:
            return make_image_encoder(spec)
        except FileNotFoundError:
            continue
    raise RuntimeError(f"no image encoder could be built for preset {preset}")


def bench_preset(preset: str, seconds: float, train_batch: int | None, precision: str) -> dict:
    from pivot_r.models import MODELS, make_model
    from pivot_r.models.config import get_preset
    from pivot_r.training.precision import autocast

    cfg = get_preset(preset)
    enc = image_encoder(preset)
    frames = torch.randint(0, 256, (32, 224, 224, 3), dtype=torch.uint8)
    with torch.no_grad():
        enc_batch = timed(lambda: enc(frames), seconds)
        enc_one = timed(lambda: enc(frames[:1]), seconds)
    result = {"image_encoder": enc.name, "token_dim": enc.dim, "train_precision": precision,
              "encoder_images_per_s": 32 / enc_batch,
              "encoder_ms_batch1": 1000 * enc_one, "models": {}}
    batch_size = train_batch or cfg.batch_size
    for name in MODELS:
        torch.manual_seed(0)
        model = make_model(name, cfg, enc.dim, cfg.text_dim)
        batch = synthetic_batch(model.cfg, batch_size)
        opt = torch.optim.AdamW(model.parameters(), lr=1e-5)

        def step():
            with autocast(precision, torch.device("cpu")):
                out = model(batch)
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            opt.step()

        model.train()
        train_s = timed(step, seconds)
        model.eval()
        one = synthetic_batch(model.cfg, 1)
        with torch.no_grad():
            if hasattr(model, "predict_waypoint"):
                scene_s = timed(lambda: model.predict_waypoint(one), seconds)
                feature = model.predict_waypoint(one)
                action_s = timed(lambda: model.act(one, waypoint_feature=feature), seconds)
            else:
                scene_s, action_s = None, timed(lambda: model.act(one), seconds)
        full_ms = 1000 * (enc_one + (scene_s or 0.0) + action_s)
        result["models"][name] = {
            "trainable_params": model.num_trainable(), "train_batch": batch_size,
            "train_samples_per_s": batch_size / train_s,
            "scene_ms": None if scene_s is None else 1000 * scene_s, "action_ms": 1000 * action_s,
            "full_step_ms": full_ms}
        print(f"  {preset:<5} {name:<8} {model.num_trainable() / 1e6:6.2f} M params  train "
              f"{batch_size / train_s:8.1f} samples/s   scene {_ms(scene_s)}  action {_ms(action_s)}  "
              f"full step {full_ms:7.1f} ms", flush=True)
    print(f"  {preset:<5} encoder {enc.name}: {32 / enc_batch:.1f} images/s (batch 32), "
          f"{1000 * enc_one:.1f} ms for one frame", flush=True)
    return result


def _ms(seconds: float | None) -> str:
    return "    -    " if seconds is None else f"{1000 * seconds:6.2f} ms"


def ratios(results: dict) -> dict:
    cpu, paper = results["cpu"], results["paper"]
    pc, pp = cpu["models"]["pivot_r"], paper["models"]["pivot_r"]
    out = {
        "paper_vs_cpu_train_time_per_sample": pc["train_samples_per_s"] / pp["train_samples_per_s"],
        "paper_vs_cpu_encoder_time_per_image": cpu["encoder_images_per_s"] / paper["encoder_images_per_s"],
    }
    for preset, r in results.items():
        p = r["models"]["pivot_r"]
        out[f"{preset}_scene_vs_action_latency"] = p["scene_ms"] / p["action_ms"]
        # with the asynchronous executor the action module runs every step and the rest less often
        out[f"{preset}_full_step_vs_action_only"] = p["full_step_ms"] / p["action_ms"]
        for base in ("rt1", "bcz", "gr1"):
            out[f"{preset}_pivot_r_vs_{base}_full_step"] = p["full_step_ms"] / r["models"][base]["full_step_ms"]
    out["paper_4090_pivot_r_sync_vs_ahe"] = PAPER_MS["pivot_r_sync"] / PAPER_MS["pivot_r_ahe"]
    out["paper_4090_pivot_r_ahe_vs_rt1"] = PAPER_MS["pivot_r_ahe"] / PAPER_MS["rt1"]
    return out


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.bench model")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own choice)")
    p.add_argument("--seconds", type=float, default=config.smoke_or(3.0, 0.2), help="time box per measurement")
    p.add_argument("--paper-train-batch", type=int, default=config.smoke_or(16, 2),
                   help="batch for the paper preset's training rate (its own 64 takes minutes per step here)")
    p.add_argument("--presets", nargs="+", default=["cpu", "paper"], choices=["cpu", "paper"])
    p.add_argument("--precision", default="auto", choices=["auto", "fp32", "bf16"],
                   help="training steps' autocast, as python -m pivot_r.train --precision (inference is fp32)")
    p.add_argument("--out", default=str(config.RESULTS_DIR / "bench_model.json"))
    args = p.parse_args(argv)
    try:  # everything before the minutes of measuring, the output file included (it is rewritten: a result)
        if args.threads is not None and args.threads < 1:
            raise ValueError(f"--threads must be >= 1, not {args.threads}")
        if not (args.seconds > 0 and args.seconds < float("inf")):
            raise ValueError(f"--seconds must be a finite number > 0, not {args.seconds}")
        if args.paper_train_batch < 1:
            raise ValueError(f"--paper-train-batch must be >= 1, not {args.paper_train_batch}")
        check_output_file(args.out, "--out", force=True, suffixes=(".json",))
    except ValueError as e:
        p.error(str(e))
    if args.threads:
        torch.set_num_threads(args.threads)
    from pivot_r.training.precision import resolve_precision

    precision = resolve_precision(args.precision, torch.device("cpu"))
    results = {}
    for preset in args.presets:
        results[preset] = bench_preset(preset, args.seconds, args.paper_train_batch if preset == "paper" else None,
                                       precision)
    summary = ratios(results) if set(results) == {"cpu", "paper"} else {}
    for k, v in summary.items():
        print(f"  ratio {k:<42} {v:8.2f}")
    doc = {"command": recorded_command("pivot_r.bench", ["model", *(["--threads", args.threads] if args.threads else [])])
                      + (f" --precision {args.precision}" if args.precision != "auto" else ""),
           "machine": f"{cpu_description()}, torch {torch.__version__}, {torch.get_num_threads()} threads",
           "training_precision": precision,
           "smoke": config.SMOKE, "seconds_per_measurement": args.seconds, "presets": results, "ratios": summary,
           "paper_rtx4090_ms_per_step": PAPER_MS}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, _rounded(doc), indent=2)
    print(f"wrote {out}")
    return 0


def _rounded(x):
    if isinstance(x, float):
        return round(x, 3)
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    return x


if __name__ == "__main__":
    raise SystemExit(main())
