r"""Collect expert demonstrations into one HDF5 file, in parallel.

    python -m pivot_r.collect --levels 1 2 3 4 --skills all --episodes-per-task 10 --seed 0 \
        --workers 2 --out data/miniwave.hdf5

`--episodes-per-skill pick=200 ...` gives some skills more episodes per level than --episodes-per-task.

Each (level, skill, k) episode gets its own seed derived from --seed, so the same --seed gives the same
demos whatever the number of workers or their scheduling. Failed demos are dropped and counted; the
summary's last line is `kept=K attempted=A`.

Safety: every argument is checked before anything starts, --out and --summary-json included: an existing
dataset is refused unless --force (checkpoints trained on it name its content, and could no longer be evaluated),
and so is a level or skill named twice; a lock (`<out>.lock`) refuses a second collector on the same --out;
temporary files left by killed runs are removed; a worker that dies (killed for memory, say) has its episode
retried once in a fresh worker, and a second death fails the run. The file is published only when complete and
holding at least one demo (exit status 1 otherwise). Bad input is one line on stderr, exit status 2.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import signal
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, OutputError, check_output_file, one_line
from pivot_r.core.outputs import OutputLock as _OutputLock
from pivot_r.sim.seeds import TRAINING_SEED_BASE, episode_seed
from pivot_r.sim.skills import LEVELS, SKILLS, check_level, check_skill
from pivot_r.sim.tasks import get_variation
from pivot_r.core.workpool import PoolError, ordered_results, say as _say

OUT_SUFFIXES = (".hdf5", ".h5")


class CollectError(PoolError):
    """The run cannot go on (a worker died twice, an episode raised, another collector holds --out)."""


@dataclass(frozen=True)
class Job:
    level: int
    skill: str
    episode: int
    seed: int

    def describe(self) -> str:
        return f"episode (level={self.level}, skill={self.skill}, episode={self.episode}, seed={self.seed})"

    def __str__(self) -> str:  # how the worker pool names a job in its messages
        return self.describe()


def make_jobs(levels, skills, episodes: int, seed: int, per_skill: dict[str, int] | None = None) -> list[Job]:
    """Every episode to run: `episodes` per (level, skill), or `per_skill[skill]` for the skills it names.
    A skill's first n episodes are the same whatever the count, so a larger dataset holds a smaller one."""
    jobs = []
    for level in levels:
        for skill in skills:
            for k in range((per_skill or {}).get(skill, episodes)):
                jobs.append(Job(level, skill, k, episode_seed(seed, level, skill, k)))
    return jobs


def planned_seeds(env_config: dict) -> set[int]:
    """Every episode seed a dataset's collection attempted, kept or not, from the plan its env_config records
    (empty for a file that records none)."""
    if not all(k in env_config for k in ("seed", "levels", "skills", "episodes_per_task")):
        return set()
    jobs = make_jobs(env_config["levels"], env_config["skills"], env_config["episodes_per_task"], env_config["seed"],
                     env_config.get("episodes_per_skill"))
    return {j.seed for j in jobs}


# ------------------------------------------------------------------------------------------ arguments
def _finite(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, not {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, not {value}")
    return value


def check_out(out, force: bool = False) -> Path:
    """Refuse an --out that could only fail at the end of the run, when the demos would be lost, and an existing
    dataset unless `force`: checkpoints trained on it name its content, and could no longer be evaluated."""
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"--out {out} is an existing directory; name a file inside it, e.g. {out / 'demos.hdf5'}")
    # The parent may not exist yet (we create it), but its nearest existing ancestor must be a folder
    # we can write into.
    return check_output_file(out, "--out", force=force, suffixes=OUT_SUFFIXES,
                             exists=" (a dataset: policies trained on it are evaluated against its content)")


def _once(flag: str, values: list) -> None:
    repeated = sorted({str(v) for v in values if values.count(v) > 1})
    if repeated:
        raise ValueError(f"{flag} names {', '.join(repeated)} more than once; give each once (a repeat runs the same "
                         "seeds again: the same demos twice, in train and valid alike)")


def check_arguments(levels, skills, episodes: int, variation: str, *, workers: int = 1, noise: float = 0.0,
                    noise_kind: str = "white", pause_s: float = 0.0, valid_fraction: float = 0.0, image_size: int = 224,
                    control_hz: float = 10.0, phrasing: str = "train", out=None, seed: int = 0,
                    per_skill: dict[str, int] | None = None, force: bool = False):
    """Raise ValueError, saying what is allowed, for any bad argument; return the checked levels and skills.

    Called before anything starts (no worker, no file), so a typo never costs a run.
    """
    levels = [check_level(int(lv)) for lv in levels]
    skills = [check_skill(s) for s in skills]
    _once("--levels", levels)
    _once("--skills", skills)
    get_variation(variation)
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"--episodes-per-task must be an integer >= 1, not {episodes}")
    for skill, n in (per_skill or {}).items():
        if skill not in skills:
            raise ValueError(f"--episodes-per-skill names {skill!r}, which is not among the collected skills: "
                             f"{', '.join(skills)}")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"--episodes-per-skill {skill}= must be an integer >= 1, not {n!r}")
    if int(seed) != seed or seed < 0:  # SeedSequence, which derives the episode seeds, takes no negatives
        raise ValueError(f"--seed must be an integer >= 0, not {seed}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"--workers must be an integer >= 1, not {workers}")
    if _finite("--noise", noise) < 0:
        raise ValueError(f"--noise must be >= 0 (a standard deviation), not {noise}")
    from pivot_r.expert.demonstrator import NOISE_KINDS

    if noise_kind not in NOISE_KINDS:
        raise ValueError(f"--noise-kind must be one of: {', '.join(NOISE_KINDS)}; not {noise_kind!r}")
    if _finite("--expert-pause", pause_s) < 0:
        raise ValueError(f"--expert-pause must be >= 0 seconds, not {pause_s}")
    if not 0.0 <= _finite("--valid-fraction", valid_fraction) < 1.0:
        raise ValueError(f"--valid-fraction must be in [0, 1), not {valid_fraction}")
    from pivot_r.sim.env import EnvConfig

    for flag, name, value in (("--image-size", "image_size", image_size), ("--control-hz", "control_hz", control_hz),
                              ("--phrasing", "phrasing", phrasing)):
        try:  # the env's own rules, one option at a time so the message names it
            EnvConfig(**{name: value})
        except (TypeError, ValueError) as e:
            raise ValueError(f"{flag}: {e}") from None
    if out is not None:
        check_out(out, force)
    return levels, skills


def worker_count(requested: int, n_jobs: int) -> int:
    """More workers than jobs or cores only costs memory (each holds a simulator and a renderer)."""
    # sched_getaffinity counts the cores this process may use (a container or taskset may allow fewer
    # than os.cpu_count() reports).
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = max(1, min(requested, n_jobs, cores))
    if n < requested:
        _say(f"using {n} worker(s), not {requested}: {n_jobs} job(s), {cores} core(s)")
    return n


# ------------------------------------------------------------------------------------ the output file
class OutputLock(_OutputLock):
    """An exclusive, non-blocking flock on `<out>.lock`, held for the whole run (`pivot_r.core.outputs.OutputLock`):
    a second collector on the same --out is refused with a CollectError."""

    error = CollectError
    holder = "another collector"


def remove_stale_temp_files(out: Path) -> int:
    """Delete the temporary files (`.{out.name}.<random>.tmp`) of collectors that were killed.

    Call only while holding the OutputLock: then no live collector of `out` exists, so they are all dead
    runs' leftovers. The random part has no dot, so `.a.hdf5.h5.x.tmp` (a temp of `a.hdf5.h5`) is not
    taken for a temp of `a.hdf5`.
    """
    pattern = re.compile(rf"\.{re.escape(out.name)}\.[A-Za-z0-9_]+\.tmp")
    removed = 0
    for path in out.parent.iterdir():
        if pattern.fullmatch(path.name) and path.is_file():
            path.unlink(missing_ok=True)
            removed += 1
    return removed


# -------------------------------------------------------------------------------------- running jobs
class DemoWorker:
    """Records expert demos in one env, built once per worker process."""

    def __init__(self, settings: dict):
        from pivot_r.sim.env import MiniWaveEnv

        self.settings = settings
        self.env = MiniWaveEnv(image_size=settings["image_size"], phrasing=settings["phrasing"],
                               control_hz=settings["control_hz"])

    def run(self, job: Job):
        from pivot_r.expert.demonstrator import ExpertConfig, record_demo

        s = self.settings
        cfg = ExpertConfig(noise=s["noise"], noise_kind=s["noise_kind"], pause_s=s["pause_s"], seed=job.seed)
        return record_demo(self.env, job.seed, {"level": job.level, "skill": job.skill, "variation": s["variation"]},
                           cfg)

    def close(self) -> None:
        self.env.close()


def run_jobs(jobs: list[Job], settings: dict, workers: int):
    """Yield (job, demo) in job order. If this process is killed, the next run removes its temporary file."""
    yield from ordered_results(jobs, DemoWorker, (settings,), workers)


# ------------------------------------------------------------------------------------------ collecting
def collect(levels, skills, episodes: int, seed: int, out: str | Path, workers: int = 1, image_size: int = 224,
            variation: str = "seen", phrasing: str = "train", noise: float = 0.0, valid_fraction: float = 0.1,
            progress: bool = True, control_hz: float = 10.0, per_skill: dict[str, int] | None = None,
            noise_kind: str = "white", pause_s: float = 0.0, force: bool = False) -> dict:
    """Collect and write the dataset; returns the summary (per skill / level attempted and kept).

    Raises ValueError for a bad argument (before starting anything), an existing `out` among them unless `force`,
    and CollectError when the run cannot finish (another collector holds `out`, a worker died twice, an episode
    raised). Nothing is written then, nor when no episode succeeds (the summary says "written": False).
    """
    from pivot_r.dataset.hdf5 import content_sha256
    from pivot_r.dataset.writer import DatasetWriter
    from pivot_r.sim.env import EnvConfig

    levels, skills = check_arguments(levels, skills, episodes, variation, workers=workers, noise=noise,
                                     noise_kind=noise_kind, pause_s=pause_s, valid_fraction=valid_fraction,
                                     image_size=image_size,
                                     control_hz=control_hz, phrasing=phrasing, out=out, seed=seed,
                                     per_skill=per_skill, force=force)
    out = Path(out)
    jobs = make_jobs(levels, skills, episodes, seed, per_skill)
    workers = worker_count(workers, len(jobs))
    settings = {"image_size": image_size, "phrasing": phrasing, "noise": noise, "noise_kind": noise_kind,
                "pause_s": pause_s, "variation": variation, "control_hz": control_hz}
    env_config = {**asdict(EnvConfig(image_size=image_size, phrasing=phrasing, control_hz=control_hz)),
                  "variation": variation, "noise": noise,
                  # only with noise, so a clean collection records (and identifies its content) as before
                  **({"noise_kind": noise_kind} if noise else {}),
                  **({"expert_pause_s": pause_s} if pause_s else {}),
                  "seed": seed, "levels": levels, "skills": skills,
                  "episodes_per_task": episodes, **({"episodes_per_skill": dict(per_skill)} if per_skill else {})}
    stats = {"skill": defaultdict(lambda: [0, 0]), "level": defaultdict(lambda: [0, 0])}
    lengths = []
    durations: dict[str, list[float]] = defaultdict(list)  # seconds of each kept demo, per skill
    rng = np.random.default_rng(seed)
    t0 = time.time()
    out.parent.mkdir(parents=True, exist_ok=True)  # the lock file lives next to the dataset
    with OutputLock(out):
        if out.exists() and not force:  # published by a collector that finished after the check above
            raise CollectError(f"{out} was written by another collector meanwhile; pass --force to replace it")
        removed = remove_stale_temp_files(out)
        if removed:
            _say(f"removed {removed} temporary file(s) left next to {out} by killed runs")
        writer = DatasetWriter(out, env_config)
        results = run_jobs(jobs, settings, workers)
        try:
            for job, demo in tqdm(results, total=len(jobs), desc="collect", unit="demo", disable=not progress):
                if _INTERRUPTED:  # set by main()'s signal handler
                    raise KeyboardInterrupt
                for key, value in (("skill", job.skill), ("level", job.level)):
                    stats[key][value][0] += 1
                    stats[key][value][1] += int(demo.success)
                if not demo.success:
                    continue
                lengths.append(demo.length)
                durations[job.skill].append(demo.length / control_hz)
                info = demo.info
                meta = {"instruction": info["instruction"], "level": job.level, "skill": job.skill,
                        "target": info["target"], "second": info["second"], "direction": info["direction"],
                        "seed": job.seed, "variation": variation, "phrasing": phrasing, "table": info["table"]}
                writer.add(demo, meta, "valid" if rng.random() < valid_fraction else "train")
            written = bool(lengths)
            if written:
                writer.close()
            else:
                writer.abort()  # an empty dataset would only fail later, in training
        except BaseException:
            writer.abort()
            raise
        finally:
            results.close()  # stops the workers now, whatever happened, not when the generator is collected
    elapsed = time.time() - t0
    kept = sum(v[1] for v in stats["skill"].values())
    return {"out": str(out), "written": written, "attempted": len(jobs), "kept": kept,
            # the same seed on the same machine gives the same digest
            "content_sha256": content_sha256(out) if written else None,
            "seconds": round(elapsed, 1), "demos_per_minute": round(60 * len(jobs) / max(elapsed, 1e-9), 1),
            "workers": workers, "mean_length": round(float(np.mean(lengths)), 1) if lengths else 0.0,
            "control_hz": control_hz,
            "per_skill": {k: {"attempted": a, "kept": s, "mean_seconds": _rounded_mean(durations[k]),
                              "max_seconds": round(max(durations[k], default=0.0), 2)}
                          for k, (a, s) in stats["skill"].items()},
            "per_level": {str(k): {"attempted": a, "kept": s} for k, (a, s) in stats["level"].items()}}


def _rounded_mean(values) -> float:
    return round(float(np.mean(values)), 2) if values else 0.0


def format_summary(summary: dict) -> str:
    lines = [f"{'':12s} {'attempted':>9s} {'kept':>6s} {'success':>8s} {'mean s':>7s} {'max s':>6s}"]
    for group in ("per_skill", "per_level"):
        for k, v in summary[group].items():
            name = k if group == "per_skill" else f"level {k}"
            row = f"{name:12s} {v['attempted']:9d} {v['kept']:6d} {100 * v['kept'] / v['attempted']:7.1f}%"
            if "max_seconds" in v:
                row += f" {v['mean_seconds']:7.1f} {v['max_seconds']:6.1f}"
            lines.append(row)
    where = summary["out"] if summary.get("written", True) else "nothing written"
    lines.append(f"{summary['seconds']:.0f} s, {summary['demos_per_minute']} demos/min with {summary['workers']} "
                 f"worker(s), mean length {summary['mean_length']} steps -> {where}")
    if summary.get("content_sha256"):
        lines.append(f"content_sha256 {summary['content_sha256']}")
    lines.append(f"kept={summary['kept']} attempted={summary['attempted']}")
    return "\n".join(lines)


_INTERRUPTED = False


def _interrupt(signum, frame):
    """Ctrl-C or kill: stop at the next episode boundary, where no library call is under way (an exception
    raised inside MuJoCo's renderer or HDF5 can leave them unable to clean up). A second signal stops at once."""
    global _INTERRUPTED
    if _INTERRUPTED:
        raise KeyboardInterrupt
    _INTERRUPTED = True


def _parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m pivot_r.collect", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--levels", type=int, nargs="+", default=list(LEVELS))
    p.add_argument("--skills", nargs="+", default=["all"], help=f"'all' or some of: {' '.join(SKILLS)}")
    p.add_argument("--episodes-per-task", type=int, default=10, help="episodes per (level, skill)")
    p.add_argument("--episodes-per-skill", nargs="+", default=[], metavar="SKILL=N",
                   help="more (or fewer) episodes per level for the skills named, e.g. pick=200")
    p.add_argument("--seed", type=int, default=TRAINING_SEED_BASE)
    p.add_argument("--workers", type=int, default=1, help="worker processes (capped at the jobs and the cores)")
    p.add_argument("--out", required=True, help="the dataset file to write (.hdf5 or .h5)")
    p.add_argument("--image-size", type=int, default=224, help="policy image side, 16..1024 px")
    p.add_argument("--control-hz", type=float, default=10.0, help="policy (action) rate of the env")
    p.add_argument("--variation", default="seen")
    p.add_argument("--phrasing", default="train", choices=("train", "test"),
                   help="instruction phrasings: the training templates or the held-out test ones")
    p.add_argument("--noise", type=float, default=0.0, help="std of action noise the expert executes (>= 0)")
    p.add_argument("--noise-kind", default="white", choices=("white", "drift"),
                   help="white: independent per step on the motion axes; drift: a slow bias on x, y while travelling "
                        "to something (pivot_r.expert.demonstrator)")
    p.add_argument("--expert-pause", type=float, default=0.0, metavar="SECONDS",
                   help="the expert holds still this long after each primitive (0: it moves on at once)")
    p.add_argument("--valid-fraction", type=float, default=0.1, help="share of demos in the valid mask, [0, 1)")
    p.add_argument("--summary-json", help="also write the summary here (e.g. data/results/expert_success.json)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing --out (and --summary-json): checkpoints trained on the old dataset can "
                        "then no longer be evaluated")
    return p


def parse_per_skill(items: list[str]) -> dict[str, int]:
    """["pick=200", ...] -> {"pick": 200, ...}; ValueError saying the form for anything else."""
    out = {}
    for item in items:
        skill, sep, n = item.partition("=")
        if not sep or not n.strip().isdigit():
            raise ValueError(f"--episodes-per-skill takes SKILL=N with N a whole number, e.g. pick=200 (got {item!r})")
        if skill.strip() in out:
            raise ValueError(f"--episodes-per-skill names {skill.strip()} more than once; give each skill once")
        out[skill.strip()] = int(n)
    return out


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    skills = list(SKILLS) if args.skills == ["all"] else args.skills
    try:
        per_skill = parse_per_skill(args.episodes_per_skill)
        check_arguments(args.levels, skills, args.episodes_per_task, args.variation, workers=args.workers,
                        noise=args.noise, noise_kind=args.noise_kind, pause_s=args.expert_pause,
                        valid_fraction=args.valid_fraction,
                        image_size=args.image_size, control_hz=args.control_hz, phrasing=args.phrasing, out=args.out,
                        seed=args.seed, per_skill=per_skill, force=args.force)
        if args.summary_json and (Path(args.summary_json).is_dir() or Path(args.summary_json).suffix != ".json"):
            raise ValueError(f"--summary-json must name a .json file, not {args.summary_json!r}")
        if args.summary_json:  # written after the run: checked now, so a bad path never costs the demos
            check_output_file(args.summary_json, "--summary-json", force=args.force)
    except ValueError as e:
        p.error(str(e))
    # Ctrl-C and `kill` both clean up: no temporary file left, no workers left running. SIGINT is set
    # explicitly because a process started in the background inherits it ignored.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)
    try:
        summary = collect(args.levels, skills, args.episodes_per_task, args.seed, args.out, args.workers,
                          args.image_size, args.variation, args.phrasing, args.noise, args.valid_fraction,
                          control_hz=args.control_hz, per_skill=per_skill, noise_kind=args.noise_kind,
                          pause_s=args.expert_pause,
                          force=args.force)
    except BaseException as e:  # collect() has cleaned up (no file, no worker) whatever ended it
        if _INTERRUPTED or isinstance(e, KeyboardInterrupt):
            print("interrupted: no dataset was written", file=sys.stderr)
            return 130
        if isinstance(e, PoolError):  # CollectError, or a worker that died twice
            print(f"collect: {e}: nothing was written", file=sys.stderr)
            return 1
        if isinstance(e, (ValueError, OSError)):  # a full disk, a folder removed under the run
            print(f"collect: {one_line(e)}: nothing was written", file=sys.stderr)
            return 1
        raise
    if args.summary_json:
        Path(args.summary_json).parent.mkdir(parents=True, exist_ok=True)
        write_json(Path(args.summary_json), {**summary, "command": recorded_command("pivot_r.collect", argv)}, indent=2)
    if not summary["written"]:
        print(f"collect: every one of the {summary['attempted']} episode(s) failed: nothing was written to "
              f"{args.out}", file=sys.stderr)
    print(format_summary(summary))
    return 0 if summary["written"] else 1


if __name__ == "__main__":
    sys.exit(main())
