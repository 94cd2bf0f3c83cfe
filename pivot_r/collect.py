"""Collect expert demonstrations into one HDF5 file, in parallel.

    python -m pivot_r.collect --levels 1 2 3 4 --skills all --episodes-per-task 10 --seed 0 \
        --workers 2 --out data/miniwave.hdf5

Each (level, skill, k) episode gets its own seed derived from --seed, so the same --seed gives the same
demos whatever the number of workers or their scheduling. Failed demos are dropped and counted; the
summary's last line is `kept=K attempted=A`.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import signal
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .sim.skills import LEVELS, SKILLS, check_level, check_skill
from .sim.tasks import get_variation


@dataclass(frozen=True)
class Job:
    level: int
    skill: str
    episode: int
    seed: int


def episode_seed(base: int, level: int, skill: str, episode: int) -> int:
    """A seed per episode that depends only on what the episode is, not on when or where it runs."""
    return int(np.random.SeedSequence([base, level, SKILLS.index(skill), episode]).generate_state(1)[0])


def make_jobs(levels, skills, episodes: int, seed: int) -> list[Job]:
    jobs = []
    for level in levels:
        for skill in skills:
            for k in range(episodes):
                jobs.append(Job(level, skill, k, episode_seed(seed, level, skill, k)))
    return jobs


_ENV = None
_SETTINGS: dict = {}


def _init_worker(settings: dict, is_subprocess: bool = True) -> None:
    global _ENV, _SETTINGS
    from .sim.env import MiniWaveEnv

    if is_subprocess:  # Ctrl-C is the main process's to handle: it terminates the pool and cleans up
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _SETTINGS = settings
    _ENV = MiniWaveEnv(image_size=settings["image_size"], split=settings["split"])


def _close_worker() -> None:
    global _ENV
    if _ENV is not None:
        _ENV.close()
        _ENV = None


def _run(job: Job):
    from .expert import ExpertConfig, record_demo

    cfg = ExpertConfig(noise=_SETTINGS["noise"], seed=job.seed)
    demo = record_demo(_ENV, job.seed, {"level": job.level, "skill": job.skill,
                                        "variation": _SETTINGS["variation"]}, cfg)
    return job, demo


def check_arguments(levels, skills, episodes: int, variation: str):
    """Raise ValueError, with what is allowed, for a bad level, skill, episode count or variation."""
    levels = [check_level(int(lv)) for lv in levels]
    skills = [check_skill(s) for s in skills]
    get_variation(variation)
    if episodes < 1:
        raise ValueError(f"--episodes-per-task must be >= 1, not {episodes}")
    return levels, skills


def collect(levels, skills, episodes: int, seed: int, out: str | Path, workers: int = 1, image_size: int = 224,
            variation: str = "seen", split: str = "train", noise: float = 0.0, valid_fraction: float = 0.1,
            progress: bool = True) -> dict:
    """Collect and write the dataset; returns the summary (per skill / level attempted and kept)."""
    from .data import DatasetWriter
    from .sim.env import EnvConfig

    levels, skills = check_arguments(levels, skills, episodes, variation)
    jobs = make_jobs(levels, skills, episodes, seed)
    settings = {"image_size": image_size, "split": split, "noise": noise, "variation": variation}
    env_config = {**asdict(EnvConfig(image_size=image_size, split=split)), "variation": variation,
                  "noise": noise, "seed": seed, "levels": levels, "skills": skills, "episodes_per_task": episodes}
    stats = {"skill": defaultdict(lambda: [0, 0]), "level": defaultdict(lambda: [0, 0])}
    lengths = []
    rng = np.random.default_rng(seed)
    t0 = time.time()
    with DatasetWriter(out, env_config) as writer:
        if workers > 1:
            pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(settings,))
            results = pool.imap(_run, jobs)  # ordered: the file's demo order never depends on timing
        else:
            pool = None
            _init_worker(settings, is_subprocess=False)
            results = map(_run, jobs)
        try:
            for job, demo in tqdm(results, total=len(jobs), desc="collect", unit="demo", disable=not progress):
                for key, value in (("skill", job.skill), ("level", job.level)):
                    stats[key][value][0] += 1
                    stats[key][value][1] += int(demo.success)
                if not demo.success:
                    continue
                lengths.append(demo.length)
                info = demo.info
                meta = {"instruction": info["instruction"], "level": job.level, "skill": job.skill,
                        "target": info["target"], "second": info["second"], "direction": info["direction"],
                        "seed": job.seed, "variation": variation, "split": split, "table": info["table"]}
                writer.add(demo, meta, "valid" if rng.random() < valid_fraction else "train")
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
            else:
                _close_worker()
    elapsed = time.time() - t0
    kept = sum(v[1] for v in stats["skill"].values())
    return {"out": str(out), "attempted": len(jobs), "kept": kept, "seconds": round(elapsed, 1),
            "demos_per_minute": round(60 * len(jobs) / max(elapsed, 1e-9), 1), "workers": workers,
            "mean_length": round(float(np.mean(lengths)), 1) if lengths else 0.0,
            "per_skill": {k: {"attempted": a, "kept": s} for k, (a, s) in stats["skill"].items()},
            "per_level": {str(k): {"attempted": a, "kept": s} for k, (a, s) in stats["level"].items()}}


def format_summary(summary: dict) -> str:
    lines = [f"{'':12s} {'attempted':>9s} {'kept':>6s} {'success':>8s}"]
    for group in ("per_skill", "per_level"):
        for k, v in summary[group].items():
            name = k if group == "per_skill" else f"level {k}"
            lines.append(f"{name:12s} {v['attempted']:9d} {v['kept']:6d} {100 * v['kept'] / v['attempted']:7.1f}%")
    lines.append(f"{summary['seconds']:.0f} s, {summary['demos_per_minute']} demos/min with {summary['workers']} "
                 f"worker(s), mean length {summary['mean_length']} steps -> {summary['out']}")
    lines.append(f"kept={summary['kept']} attempted={summary['attempted']}")
    return "\n".join(lines)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.collect", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--levels", type=int, nargs="+", default=list(LEVELS))
    p.add_argument("--skills", nargs="+", default=["all"], help=f"'all' or some of: {' '.join(SKILLS)}")
    p.add_argument("--episodes-per-task", type=int, default=10, help="episodes per (level, skill)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", required=True)
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--variation", default="seen")
    p.add_argument("--split", default="train", choices=["train", "test"], help="instruction phrasings")
    p.add_argument("--noise", type=float, default=0.0, help="std of action noise the expert executes")
    p.add_argument("--valid-fraction", type=float, default=0.1)
    p.add_argument("--summary-json", help="also write the summary here (e.g. data/results/expert_success.json)")
    args = p.parse_args(argv)
    skills = list(SKILLS) if args.skills == ["all"] else args.skills
    # Ctrl-C and `kill` both clean up: no temporary file left, no workers left running. SIGINT is set
    # explicitly because a process started in the background inherits it ignored.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    try:
        check_arguments(args.levels, skills, args.episodes_per_task, args.variation)
    except ValueError as e:
        p.error(str(e))
    try:
        summary = collect(args.levels, skills, args.episodes_per_task, args.seed, args.out, args.workers,
                          args.image_size, args.variation, args.split, args.noise, args.valid_fraction)
    except KeyboardInterrupt:
        print("interrupted: no dataset was written", file=sys.stderr)
        return 130
    if args.summary_json:
        Path(args.summary_json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    print(format_summary(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
