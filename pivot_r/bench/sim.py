"""Simulator throughput: env steps/s with and without rendering, and demos/minute with 1 and 2 workers.

    python -m pivot_r.bench sim [--steps 300] [--episodes 16]
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pivot_r.core import config
from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, check_output_file
from pivot_r.core.provenance import cpu_description


def steps_per_second(render: bool, steps: int, image_size: int = 224, seed: int = 0) -> float:
    from pivot_r.sim.env import MiniWaveEnv

    env = MiniWaveEnv(image_size=image_size, render_obs=render)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed, options={"skill": "pick", "level": 3})
    env.step(np.zeros(7))  # first render allocates the GL context: not part of the steady state
    elapsed = 0.0
    for done in range(steps):  # only step() is timed; resets at truncation are not
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(rng.uniform(-0.3, 0.3, 7))
        elapsed += time.perf_counter() - t0
        if term or trunc:
            env.reset(seed=seed + done, options={"skill": "pick", "level": 3})
    env.close()
    return steps / elapsed


def demos_per_minute(workers: int, episodes: int, image_size: int = 224) -> dict:
    """End to end, as a user sees it: worker start-up, simulation, rendering and HDF5 writing."""
    from pivot_r.dataset.collect import collect

    skills = ["pick", "place", "push_front", "close_door"]
    per_task = max(1, episodes // len(skills))
    with tempfile.TemporaryDirectory() as tmp:
        s = collect([2], skills, per_task, seed=0, out=Path(tmp) / "bench.hdf5", workers=workers,
                    image_size=image_size, progress=False)
    return {"demos_per_minute": s["demos_per_minute"], "demos": s["attempted"], "seconds": s["seconds"],
            "mean_length": s["mean_length"]}


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.bench sim")
    p.add_argument("--steps", type=int, default=config.smoke_or(300, 40))
    p.add_argument("--episodes", type=int, default=config.smoke_or(16, 4))
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--out", default=str(config.RESULTS_DIR / "bench_sim.json"))
    args = p.parse_args(argv)
    try:  # everything before the minutes of measuring, the output file included (it is rewritten: a result)
        if args.steps < 1 or args.episodes < 1:
            raise ValueError(f"--steps and --episodes must be >= 1, not {args.steps} and {args.episodes}")
        from pivot_r.sim.env import EnvConfig

        try:
            EnvConfig(image_size=args.image_size)
        except ValueError as e:
            raise ValueError(f"--image-size: {e}") from None
        check_output_file(args.out, "--out", force=True, suffixes=(".json",))
    except ValueError as e:
        p.error(str(e))

    render = steps_per_second(True, args.steps, args.image_size)
    physics = steps_per_second(False, args.steps, args.image_size)
    one = demos_per_minute(1, args.episodes, args.image_size)
    two = demos_per_minute(2, args.episodes, args.image_size)
    result = {
        "image_size": args.image_size, "steps": args.steps, "episodes": args.episodes,
        "steps_per_s_render": round(render, 1), "steps_per_s_no_render": round(physics, 1),
        "render_cost_ratio": round(physics / render, 2),
        "demos_per_min_1_worker": one["demos_per_minute"], "demos_per_min_2_workers": two["demos_per_minute"],
        "worker_speedup": round(two["demos_per_minute"] / max(one["demos_per_minute"], 1e-9), 2),
        "mean_demo_length": one["mean_length"],
        "machine": f"{cpu_description()}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}",
        "smoke": config.SMOKE,
    }
    print(f"env steps/s at {args.image_size} px, policy camera rendered : {render:8.1f}")
    print(f"env steps/s, no rendering                       : {physics:8.1f}   (x{result['render_cost_ratio']} faster)")
    print(f"demos/min, 1 worker                             : {one['demos_per_minute']:8.1f}")
    print(f"demos/min, 2 workers                            : {two['demos_per_minute']:8.1f}   (x{result['worker_speedup']})")
    print(f"mean demo length {one['mean_length']} steps; {result['machine']}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    command = recorded_command("pivot_r.bench", ["sim", *(sys.argv[1:] if argv is None else argv)])
    write_json(Path(args.out), {**result, "command": command}, indent=2)
    print(f"wrote {args.out}")
    return 0
