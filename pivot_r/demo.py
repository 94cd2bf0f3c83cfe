"""`make demo` (python -m pivot_r.demo): a trained PIVOT-R acting, then the project's main job end to end, small.

    0. shipped    the PIVOT-R released in weights/ (trained by the pipeline, on the released SimCLIP) in closed
                  loop: a few held-out episodes per level, its success table, a MeshCat replay of a success
    1. collect    expert demonstrations over every skill and level (training phrasings)
    2. train      PIVOT-R and the RT-1 baseline on the frozen SimCLIP tokens of that dataset
    3. evaluate   both in closed loop on held-out seeds and phrasings (oracle parser), and print the
                  paper's main table: success per level, mean, the policy's ms per step
    4. replays    MeshCat HTML replays of one success and one failure per model (open them in a browser)

Smoke size (PIVOT_R_SMOKE=1, what `make demo` sets unless told otherwise): 1 demo per skill and level at 96 px, a
randomly initialised SimCLIP, the `smoke` preset for 100 steps, 4 episodes per level. Such a policy is not meant
to succeed: the demo shows the whole job running, the numbers come from `python -m pivot_r.pipeline` (README).
Full size (PIVOT_R_SMOKE=0): 10 demos per skill and level at 224 px, the pretrained SimCLIP when
data/checkpoints/simclip.pt exists (random otherwise, and it says so), the `cpu` preset for 1,000 steps,
8 episodes per level. Everything goes to data/demo[_smoke]/; a second run reuses what the first one finished.
"""
from __future__ import annotations

import json
import os
import time

import torch

from pivot_r.core.io import write_json
from pivot_r.core import config
from pivot_r.training import train
from pivot_r.dataset.collect import collect, format_summary
from pivot_r.encoders import make_image_encoder, simclip
from pivot_r.encoders.cache import build_cache
from pivot_r.evaluation.evaluate import evaluate_checkpoint
from pivot_r.evaluation.tables import main_table
from pivot_r.sim.skills import LEVELS, SKILLS
from pivot_r.viz.training import main_frame

MODELS = ("pivot_r", "rt1")
SHIPPED = config.ROOT / "weights" / "pivot_r-cpu.pt"
SHIPPED_PARSER = "perceived"  # nothing privileged: pixels, proprioception and text (docs/design.md §15)


def shipped(work, episodes: int, workers: int) -> dict | None:
    """The released PIVOT-R on `episodes` dev episodes per level, or None when this clone has none. Its training
    dataset is not on a fresh clone, so the seeds are not checked against it: the dev seeds are drawn from their own
    base (pivot_r.sim.seeds), never the collection's."""
    import functools

    from pivot_r.evaluation.checkpoints import load_policy_runner
    from pivot_r.evaluation.evaluate import evaluate
    from pivot_r.evaluation.tables import format_summary

    t0 = time.time()
    if not SHIPPED.exists():
        print(f"[0/4] no released PIVOT-R at {SHIPPED}: skipped (python -m pivot_r.training.release makes one)")
        return None
    print(f"[0/4] the released PIVOT-R ({SHIPPED.name}) in closed loop: {episodes} episodes per level, the "
          f"{SHIPPED_PARSER} parser", flush=True)
    summary = evaluate(functools.partial(load_policy_runner, str(SHIPPED)), work / "shipped", levels=LEVELS,
                       episodes=episodes, parser=SHIPPED_PARSER, workers=workers, replays=True, image_size=224,
                       control_hz=10.0, policy_name="pivot_r (released)", progress=False,
                       command="python -m pivot_r.demo")
    print(format_summary(summary))
    print(f"  ({time.time() - t0:.0f} s) open the replay of a success in a browser to watch it act")
    return summary


def main(shipped_episodes: int | None = None, episodes: int | None = None) -> int:
    """The demo; `shipped_episodes` and `episodes` per level (the released PIVOT-R's, the small run's) default to
    the sizes above (a test runs it smaller)."""
    t0 = time.time()
    smoke = config.SMOKE
    work = config.DATA_DIR / ("demo_smoke" if smoke else "demo")
    work.mkdir(parents=True, exist_ok=True)
    workers = min(2, os.cpu_count() or 1)
    # small models acting on one frame at a time: one torch thread is faster than two (README, Speed)
    torch.set_num_threads(1)
    shipped(work, shipped_episodes or config.smoke_or(5, 3), workers)

    dataset = work / "demos.hdf5"
    print(f"[1/4] collecting expert demonstrations -> {dataset}  (PIVOT_R_SMOKE={int(smoke)})", flush=True)
    if not dataset.exists():
        summary = collect(levels=LEVELS, skills=SKILLS, episodes=config.smoke_or(10, 1), seed=0, out=dataset,
                          workers=workers, image_size=config.smoke_or(224, 96), phrasing="train")
        print(format_summary(summary))
        if summary["kept"] == 0:
            print("the expert failed every episode: nothing to train on")
            return 1
    else:
        print("  (already collected: reused)")

    encoder = "simclip" if not smoke and simclip.default_checkpoint().exists() else "simclip:random"
    if not smoke and encoder == "simclip:random":
        print(f"  {simclip.DEFAULT_CHECKPOINT} does not exist: training on a RANDOMLY INITIALISED SimCLIP "
              "(`python -m pivot_r.encoders.pretrain` makes the real one)")
    print(f"[2/4] training {', '.join(MODELS)} on frozen {encoder} tokens", flush=True)
    cache = build_cache(dataset, make_image_encoder(encoder), work / f"demos.{encoder.replace(':', '_')}.h5",
                        progress=not smoke)
    preset, steps = ("smoke", 100) if smoke else ("cpu", 1000)
    ckpts = {}
    for name in MODELS:
        out = work / "runs" / f"{name}-{encoder.replace(':', '_')}"
        ckpts[name] = out / "last.pt"
        rc = train.main(["--model", name, "--preset", preset, "--steps", str(steps), "--dataset", str(dataset),
                         "--cache", str(cache), "--image-encoder", encoder, "--out", str(out), "--threads", "1",
                         "--resume"])
        if rc:
            return rc

    episodes = episodes or config.smoke_or(8, 4)
    print(f"[3/4] closed-loop evaluation: {episodes} episodes per level and model, oracle parser", flush=True)
    runs = {}
    for name in MODELS:
        runs[name] = work / "eval" / f"{name}-{encoder.replace(':', '_')}"
        evaluate_checkpoint(ckpts[name], runs[name], levels=LEVELS, episodes=episodes, parser="oracle",
                            workers=workers, replays=True, progress=not smoke)
    table = main_table(runs, preset, "python -m pivot_r.demo")
    write_json((work / "main_table.json"), table, indent=1)
    print(f"\nsuccess (%), {preset} preset, {steps} training steps, parser {table['parser']} (privileged: the "
          "simulator's primitive)")
    print(main_frame(table).round(2).to_string())

    print("[4/4] replays")
    for name, run in runs.items():
        for kind, replay in (json.loads((run / "results.json").read_text()).get("replays") or {}).items():
            print(f"  {name} {kind}: {replay['path'] if replay else 'none (no such episode)'}")
    print(f"done in {time.time() - t0:.0f} s; the real numbers: python -m pivot_r.pipeline --preset cpu (README)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
