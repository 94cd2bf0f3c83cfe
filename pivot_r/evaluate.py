r"""Closed-loop evaluation in MiniWave: success per level and per skill, and time per step.

    python -m pivot_r.evaluate --ckpt data/checkpoints/run/last.pt --levels 1 2 3 4 --episodes 50 \
        --parser oracle --variation seen --seed 10000 --workers 2 --out data/results/eval/pivot_r/ [--replays]
    python -m pivot_r.evaluate --policy expert ...     # the privileged scripted expert: a harness check

What one run does
-----------------
* Episodes: each level gets --episodes of them, the skills spread evenly over them (episode k of a level
  is skill k mod len(skills)). Every episode's seed comes from `pivot_r.collect.episode_seed(--seed, level,
  skill, j)`, j counting that skill's episodes in the level, so a seed depends only on what the episode is.
  Instructions use the held-out "test" phrasings (`--phrasing train` plays the training templates instead, to
  tell a policy's motor skill from its language generalisation; such a run cannot go into a table). A run
  refuses (ValueError, before anything starts) any episode whose seed the policy's training dataset holds: the
  seeds of its demos, and every seed its collection attempted. `--training-seeds` does the opposite, a diagnostic
  of fit rather than generalisation: it replays the training demos' own scenes (the collection's seed base, the
  training phrasings), and the table builders refuse such a run. `--push-ready-cm` is a diagnostic too: the
  env's close to (push) completes within that distance of where the push starts, not the expert's 0.8 cm, so
  the oracle names the push sooner (does a policy wait for the primitive to change?).
* Each step (the sync executor of DESIGN §11): the parser reads `Observation.from_env(obs, info, history)`
  and names the current primitive; its text goes to `policy.act(obs, instruction, primitive_text)`; the
  action goes to the env, which runs at the checkpoint's control rate. The policy's, the simulator's
  (physics + rendering) and the parser's milliseconds are timed apart.
* The `oracle` parser reads the simulator's own progress (`info["primitive"]`): privileged, an upper bound.
  The results say which parser ran and whether it was privileged; so does a privileged policy (`--policy
  expert`, which reads the simulator too).

Parallel and resumable
----------------------
Episodes run over worker processes (`pivot_r.workpool.OrderedPool`: a worker that dies has its episode
retried once in a fresh one; a second death fails the run with a clear error, never a hang). Every finished
episode is appended to `<out>/episodes.jsonl` at once, by the process that ran it (one write under an
flock, then fsync), so a killed run loses only the episodes in flight; the same command again skips the
logged ones. The log's first line names the policy and the settings that change results; a log written
for another policy or other settings is refused. A lock on the log refuses a second evaluator on --out.
At the end `<out>/results.json` holds the summary (also printed), and `--replays` writes MeshCat HTML
replays of the first success and the first failure, re-run deterministically from their seeds.

`evaluate(policy_factory, out, ...)` and `evaluate_checkpoint(ckpt, out, ...)` are the same run from Python
(notebooks); `main_table` and `generalization_table` turn several runs' summaries into the README's tables
(data/results/main_table.json, generalization.json).
"""
from __future__ import annotations

import argparse
import fcntl
import functools
import hashlib
import json
import math
import os
import pickle
import shlex
import signal
import sys
import time
from dataclasses import dataclass, replace
from importlib import import_module
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from .atomic import write_json
from .collect import CollectError, OutputLock, check_arguments, episode_seed, planned_seeds, worker_count
from .config import smoke_or
from .paired import has_outcomes, paired
from .sim import progress
from .sim.skills import LEVELS, SKILLS
from .workpool import OrderedPool, PoolError

LOG_NAME = "episodes.jsonl"
RESULTS_NAME = "results.json"
LOG_FORMAT = 1
PHRASING = "test"      # evaluation instructions: the held-out templates, not the training ones (tables need it)
DEFAULT_SEED = 10_000  # the evaluation seed base; collection defaults to 0 (and overlaps are refused anyway)
VARIATION_NAMES = ("seen", "unseen_table", "changing_light", "more_distractors")
TIMING_KEYS = ("policy", "sim", "parser")
# what results.json keeps of every episode (column by column), so its failures can be analysed where the episode
# log, which is not committed, is not there (viz.training.read_episodes)
OUTCOME_KEYS = ("key", "level", "skill", "seed", "target", "direction", "success", "steps", "furthest_primitive",
                "hand_offset_cm", "closest_cm", "still_steps", "final_yaw_deg")
# Fields of an episode record that depend on the machine, not on the episode: left out of comparisons.
TIMING_FIELDS = ("ms", "policy_timings", "seconds")


class EvaluationError(PoolError):
    """The run cannot go on: another evaluator holds --out, its log belongs to another run, or is damaged."""


# ---------------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class EvalConfig:
    """What a run evaluates on. Everything here but `workers` and `replays` goes into the log's header:
    the per-episode results depend on it."""
    levels: tuple[int, ...] = LEVELS
    skills: tuple[str, ...] = SKILLS
    episodes: int = smoke_or(50, 2)   # per level, skills spread evenly over them
    parser: str = "oracle"
    variation: str = "seen"
    seed: int = DEFAULT_SEED
    workers: int = 1
    control_hz: float = 10.0          # the checkpoint's rate (the CLI reads it from the checkpoint)
    image_size: int = 224             # the training dataset's (the CLI reads it from the dataset)
    phrasing: str = PHRASING          # "train": the training templates, a diagnostic (tables refuse it)
    replays: bool = False
    training_seeds: bool = False      # the training demos' own scenes: a diagnostic of fit (tables refuse it)
    push_ready_m: float | None = None  # the env's close to (push) tolerance, which the oracle's primitive follows,
    #                                    instead of the expert's 8 mm: a diagnostic (tables refuse it)

    def __post_init__(self):
        from .vlm import PARSERS

        if isinstance(self.episodes, bool) or not isinstance(self.episodes, (int, np.integer)) or self.episodes < 1:
            raise ValueError(f"--episodes (per level) must be an integer >= 1, not {self.episodes!r}")
        if self.parser not in PARSERS:
            raise ValueError(f"unknown parser {self.parser!r}; choose one of: {', '.join(PARSERS)}")
        if self.parser == "hf-vlm":  # it needs a model directory per worker, which evaluation does not pass yet
            raise ValueError("the hf-vlm parser is not wired into evaluation yet; use oracle, grounded or smollm, "
                             "or measure it with python -m pivot_r.parse --parser hf-vlm --model-dir DIR")
        levels, skills = check_arguments(list(self.levels), list(self.skills), int(self.episodes), self.variation,
                                         workers=self.workers, image_size=self.image_size,
                                         control_hz=self.control_hz, phrasing=self.phrasing, seed=self.seed)
        if not levels or not skills:
            raise ValueError("give at least one level and one skill")
        for name, values in (("level", levels), ("skill", skills)):
            if len(set(values)) != len(values):
                raise ValueError(f"a {name} is repeated in {values}")
        object.__setattr__(self, "levels", tuple(levels))
        object.__setattr__(self, "skills", tuple(skills))
        object.__setattr__(self, "episodes", int(self.episodes))
        object.__setattr__(self, "control_hz", float(self.control_hz))
        if self.push_ready_m is not None and not (isinstance(self.push_ready_m, (int, float))
                                                  and 0 < self.push_ready_m <= 0.1):
            raise ValueError(f"--push-ready-cm must be in (0, 10] (push_ready_m in metres), not push_ready_m="
                             f"{self.push_ready_m!r}")

    def identity(self, policy_id: str) -> dict:
        """The log header: what makes two runs' episode results interchangeable."""
        return {"format": LOG_FORMAT, "policy": policy_id, "parser": self.parser, "variation": self.variation,
                "seed": int(self.seed), "phrasing": self.phrasing, "control_hz": self.control_hz,
                "image_size": int(self.image_size), "executor": "sync",
                # only when set, so the logs written before this field existed still resume
                **({"training_seeds": True} if self.training_seeds else {}),
                **({"push_ready_m": self.push_ready_m} if self.push_ready_m is not None else {})}


@dataclass(frozen=True)
class EpisodeJob:
    level: int
    skill: str
    episode: int   # j: this skill's j-th episode in this level
    seed: int

    @property
    def key(self) -> str:
        return f"{self.level}/{self.skill}/{self.episode}"

    def __str__(self) -> str:  # how the worker pool names a job in its messages
        return f"episode (level={self.level}, skill={self.skill}, episode={self.episode}, seed={self.seed})"


def make_episode_jobs(levels, skills, episodes: int, seed: int) -> list[EpisodeJob]:
    """`episodes` per level, skills round robin; seeds as `collect` derives them (so overlaps are checkable)."""
    jobs = []
    for level in levels:
        for k in range(episodes):
            skill = skills[k % len(skills)]
            j = k // len(skills)
            jobs.append(EpisodeJob(level, skill, j, episode_seed(seed, level, skill, j)))
    return jobs


# ------------------------------------------------------------------------------------ held-out seeds
@dataclass(frozen=True)
class TrainingData:
    """What evaluation needs to know about the dataset a policy was trained on."""
    path: Path
    content_id: str
    image_size: int
    control_hz: float
    seeds: frozenset[int]   # every demo's seed, and every seed its collection attempted
    collection_seed: int | None = None  # the seed base the collection ran with, when the file records it
    content_sha256: str | None = None   # what the file holds (data.content_sha256): the same data, the same digest


def training_data(path, content_id: str | None = None) -> TrainingData:
    """Read the training dataset's seeds; refuse one whose content_id is not the one a checkpoint trained on."""
    from .data import content_digest, file_info, open_dataset

    path = Path(path)
    with open_dataset(path) as f:
        info = file_info(path, f)
        if content_id is not None and info.content_id != content_id:
            raise EvaluationError(f"{path} is not the dataset the checkpoint was trained on (content_id "
                                  f"{info.content_id}, the checkpoint's is {content_id}): it was re-collected, "
                                  "so its seeds say nothing about what the policy saw; pass the original --dataset")
        seeds = {int(f["data"][name].attrs["seed"]) for name in info.demos}
        digest = content_digest(path, f, info)
    # Failed demos are dropped from the file, but their scenes were still seen by the collector's seed
    # stream; a dataset that records its collection plan gives every seed it attempted.
    seeds |= planned_seeds(info.env_config)
    return TrainingData(path, info.content_id, info.image_size, 1.0 / info.dt, frozenset(seeds),
                        info.env_config.get("seed"), digest)


def refuse_training_seeds(jobs: list[EpisodeJob], data: TrainingData, base: int) -> None:
    clash = [j for j in jobs if j.seed in data.seeds]
    if clash:
        example = ", ".join(str(j) for j in clash[:3])
        raise ValueError(f"--seed {base}: {len(clash)} of the {len(jobs)} evaluation episodes would use seeds that "
                         f"the training dataset {data.path} holds ({example}); choose another --seed")


def require_training_seeds(jobs: list[EpisodeJob], data: TrainingData) -> None:
    """For a --training-seeds run: every episode must replay a scene the training collection attempted."""
    unseen = [j for j in jobs if j.seed not in data.seeds]
    if unseen:
        raise ValueError(f"--training-seeds: {len(unseen)} of the {len(jobs)} episodes are not scenes of the training "
                         f"dataset {data.path} (first: {unseen[0]}); ask for fewer --episodes per level")


def check_seeds(jobs: list[EpisodeJob], data: TrainingData, cfg: "EvalConfig") -> None:
    """Held-out runs may use none of the training dataset's seeds; --training-seeds runs only those."""
    if cfg.training_seeds:
        require_training_seeds(jobs, data)
    else:
        refuse_training_seeds(jobs, data, cfg.seed)


# ---------------------------------------------------------------------------------------- checkpoints
@dataclass(frozen=True)
class CheckpointFacts:
    path: Path
    sha256: str
    model: str
    control_hz: float
    dataset_path: str
    dataset_content_id: str


def read_checkpoint(path) -> CheckpointFacts:
    """The facts evaluation needs from a training checkpoint (contracts: `pivot_r.train`'s last.pt)."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--ckpt {path}: no such file (train one with `python -m pivot_r.train`)")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    missing = [k for k in ("model", "control_hz", "dataset") if k not in ckpt]
    dataset = ckpt.get("dataset") or {}
    missing += [f"dataset.{k}" for k in ("path", "content_id") if k not in dataset]
    if missing:
        raise ValueError(f"--ckpt {path} is not a pivot_r training checkpoint: it lacks {', '.join(missing)}")
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return CheckpointFacts(path, digest.hexdigest(), str(ckpt["model"]), float(ckpt["control_hz"]),
                           str(dataset["path"]), str(dataset["content_id"]))


def load_policy_runner(path: str):
    """The trained policy of a checkpoint (a picklable factory for the workers: partial(load_policy_runner, p))."""
    try:
        from .policy import PolicyRunner
    except ImportError as e:
        raise RuntimeError("pivot_r.policy.PolicyRunner is needed to evaluate a checkpoint and cannot be "
                           f"imported: {e}") from e
    return PolicyRunner.from_checkpoint(path, device="cpu")


def checkpoint_policy(ckpt, dataset=None) -> tuple[Callable, dict, TrainingData]:
    """A checkpoint's policy factory, evaluate()'s keywords for it (its id and name, its training dataset, its
    control rate, the dataset's image size) and that dataset's seeds. `dataset` overrides the path the
    checkpoint names (a moved file); its content must still be the one trained on."""
    facts = read_checkpoint(ckpt)
    dataset = Path(dataset or facts.dataset_path)
    if not dataset.exists():
        raise ValueError(f"the checkpoint's training dataset {dataset} is missing, so the evaluation seeds cannot be "
                         "checked against it; restore it or name where it is now (--dataset)")
    data = training_data(dataset, facts.dataset_content_id)
    kwargs = {"policy_id": f"checkpoint:{facts.sha256}", "policy_name": facts.model, "dataset": data.path,
              "dataset_content_id": facts.dataset_content_id, "control_hz": facts.control_hz,
              "image_size": data.image_size}
    return functools.partial(load_policy_runner, str(facts.path)), kwargs, data


def evaluate_checkpoint(ckpt, out, config: EvalConfig | None = None, *, dataset=None, command: str | None = None,
                        progress: bool = True, **overrides) -> dict:
    """`evaluate` for a training checkpoint: its PolicyRunner, at its control rate, on seeds its dataset lacks."""
    factory, kwargs, _ = checkpoint_policy(ckpt, dataset)
    hz = overrides.pop("control_hz", kwargs["control_hz"])
    if not math.isclose(hz, kwargs["control_hz"]):
        raise ValueError(f"control_hz={hz}: the checkpoint was trained at {kwargs['control_hz']} Hz and evaluates "
                         "at its own rate")
    return evaluate(factory, out, config, command=command, progress=progress, **{**kwargs, **overrides})


def describe_factory(factory: Callable) -> str:
    """A stable name for a policy factory, for the log header when no checkpoint digest names it."""
    if isinstance(factory, functools.partial):
        args = ", ".join([repr(a) for a in factory.args] + [f"{k}={v!r}" for k, v in factory.keywords.items()])
        return f"{describe_factory(factory.func)}({args})"
    module = getattr(factory, "__module__", None) or type(factory).__module__
    name = getattr(factory, "__qualname__", None) or type(factory).__qualname__
    return f"{module}.{name}"


# ----------------------------------------------------------------------------------------- the log
def append_record(path, record: dict) -> None:
    """Append one episode as one JSON line: a single write under an exclusive flock, then fsync, so lines
    from several workers never interleave and a finished episode survives any later kill."""
    line = (json.dumps(record, separators=(",", ":")) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        view = memoryview(line)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the flock


def read_log(path) -> tuple[dict | None, dict[str, dict], int]:
    """(header, records by episode key, bytes of complete lines). A torn last line (a write cut off by a
    crash) is not counted; a damaged line before it is an error. A repeated episode keeps its first record."""
    path = Path(path)
    if not path.exists():
        return None, {}, 0
    raw = path.read_bytes()
    header, records, good = None, {}, 0
    lines = raw.split(b"\n")
    for number, line in enumerate(lines, 1):
        last = number == len(lines)  # the text after the final newline: empty, or a torn write
        if last and line:
            break
        if not line:
            continue
        try:
            entry = json.loads(line)
        except ValueError:
            raise EvaluationError(f"{path}: line {number} is not JSON; the log is damaged (delete it to start over)")
        if number == 1:
            if not isinstance(entry, dict) or "header" not in entry:
                raise EvaluationError(f"{path}: its first line is not an evaluation log header")
            header = entry["header"]
        elif isinstance(entry, dict) and isinstance(entry.get("key"), str):
            records.setdefault(entry["key"], entry)
        else:
            raise EvaluationError(f"{path}: line {number} is not an episode record; the log is damaged")
        good += len(line) + 1
    return header, records, good


def open_log(path, header: dict) -> dict[str, dict]:
    """Start a log with `header`, or resume one written with the same header; returns its records.

    Call while holding the output lock (no writer is running): it cuts off a torn last line so the
    next record starts on a line of its own.
    """
    path = Path(path)
    found, records, good = read_log(path)
    if found is None:
        if path.exists() and path.stat().st_size:
            raise EvaluationError(f"{path}: holds no complete header line; delete it to start over")
        with open(path, "wb") as f:
            f.write((json.dumps({"header": header}) + "\n").encode())
            f.flush()
            os.fsync(f.fileno())
        return {}
    if found != header:
        differ = sorted(k for k in set(found) | set(header) if found.get(k) != header.get(k))
        detail = "; ".join(f"{k}: log {found.get(k)!r}, this run {header.get(k)!r}" for k in differ)
        raise EvaluationError(f"{path} was written by a different evaluation ({detail}); use another --out, or "
                              "delete the log to start over")
    if path.stat().st_size > good:
        os.truncate(path, good)
    return records


# ------------------------------------------------------------------------------------ running episodes
STILL_M = 0.001  # a hand that moves less than this in a step stands still (episode records' still_steps)


def _ms(seconds: float) -> float:
    return round(1000.0 * seconds, 3)


class EpisodeRunner:
    """One env, parser and policy, built once per process; `run(job)` plays one episode."""

    def __init__(self, settings: dict):
        from .sim.env import MiniWaveEnv
        from .vlm import make_parser

        self.settings = settings
        loosened = {"push_ready_m": settings["push_ready_m"]} if settings.get("push_ready_m") else {}
        self.env = MiniWaveEnv(image_size=settings["image_size"], control_hz=settings["control_hz"],
                               phrasing=settings["phrasing"], **loosened)
        self.parser = make_parser(settings["parser"])
        self.policy = settings["policy_factory"]()
        self.privileged = bool(getattr(self.policy, "privileged", False))
        if self.privileged:
            self.policy.attach(self.env)  # a privileged policy reads the simulator (the expert does)
        threads = settings.get("torch_threads")
        if threads and "torch" in sys.modules:  # workers share the cores: one pool of threads each, not all
            sys.modules["torch"].set_num_threads(threads)

    def run(self, job: EpisodeJob, record_qpos: bool = False) -> tuple[dict, list | None]:
        from .vlm import Observation

        env, parser, policy = self.env, self.parser, self.policy
        start = time.perf_counter()
        obs, info = env.reset(seed=job.seed, options={"level": job.level, "skill": job.skill,
                                                      "phrasing": self.settings["phrasing"],
                                                      "variation": self.settings["variation"]})
        parser.reset()
        policy.reset()  # after the env's reset: a privileged policy reads the new task
        timings = getattr(policy, "timings", None) or {}
        marks = {k: len(v) for k, v in timings.items()}
        ms = {k: [] for k in TIMING_KEYS}
        history, text, failures, errors, first_error = [], "", 0, 0, None
        furthest = info["primitive_index"]
        closest = math.inf  # the hand's nearest approach to the target (progress.hand_offset), metres
        hand, still = env.grip_pos(), 0  # still: the steps since the hand last moved 1 mm in one step
        qpos = [env.data.qpos.copy()] if record_qpos else None
        done = False
        while not done:
            t0 = time.perf_counter()
            try:
                parse = parser(Observation.from_env(obs, info, history))
                failures += int(parse.failed)
                if parse.primitive is not None:
                    text = parse.primitive.text
            except Exception as e:  # a parser bug costs this step's primitive, never the run; it is surfaced
                errors += 1
                first_error = first_error or f"{type(e).__name__}: {e}"
            t1 = time.perf_counter()
            action = policy.act(obs, info["instruction"], text)
            t2 = time.perf_counter()
            history.append(obs["state"])
            obs, _, terminated, truncated, info = env.step(action)
            t3 = time.perf_counter()
            ms["parser"].append(_ms(t1 - t0))
            ms["policy"].append(_ms(t2 - t1))
            ms["sim"].append(_ms(t3 - t2))
            furthest = max(furthest, info["primitive_index"])
            offset, grip = progress.hand_offset(env), env.grip_pos()
            still = still + 1 if np.linalg.norm(grip - hand) < STILL_M else 0
            hand = grip
            if offset is not None:
                closest = min(closest, math.hypot(*offset))
            if record_qpos:
                qpos.append(env.data.qpos.copy())
            done = terminated or truncated
        record = {
            "key": job.key, "level": job.level, "skill": job.skill, "episode": job.episode, "seed": job.seed,
            "variation": self.settings["variation"], "phrasing": self.settings["phrasing"],
            "instruction": info["instruction"], "target": info["target"], "direction": info["direction"],
            "success": bool(info["success"]), "steps": int(info["steps"]), "parser_failures": failures,
            "parser_errors": errors, "parser_error": first_error, "policy_privileged": self.privileged,
            # where the episode got to (privileged progress, for the failure analysis of notebook 05)
            "final_primitive": info["primitive"].text, "furthest_primitive": int(furthest),
            "plan_length": len(info["plan"]),
            # where the hand ended and how near it came (cm; progress.hand_offset says in which frame)
            "hand_offset_cm": None if offset is None else [round(100 * x, 1) for x in offset],
            "closest_cm": None if offset is None else round(100 * closest, 1),
            "final_yaw_deg": round(math.degrees(float(obs["state"][5])), 1), "still_steps": still,
            "seconds": round(time.perf_counter() - start, 3), "ms": ms,
            "policy_timings": {k: [round(float(x), 3) for x in v[marks.get(k, 0):]] for k, v in timings.items()},
        }
        return record, qpos

    def close(self) -> None:
        self.env.close()


_RUNNER: EpisodeRunner | None = None
_LOG: str | None = None
_PARENT: int | None = None


def _init_worker(settings: dict) -> None:
    global _RUNNER, _LOG, _PARENT
    _PARENT = os.getppid()
    _LOG = settings["log"]
    _RUNNER = EpisodeRunner(settings)


def _run_logged(job: EpisodeJob) -> dict:
    record, _ = _RUNNER.run(job)
    # A worker whose parent was killed is adopted by another process: its run is over, and a restarted
    # run may be playing this very episode, so it must not log it a second time.
    if _PARENT is None or os.getppid() == _PARENT:
        append_record(_LOG, record)
    return record


def _close_worker() -> None:
    global _RUNNER
    if _RUNNER is not None:
        _RUNNER.close()
        _RUNNER = None


def _play(jobs: list[EpisodeJob], settings: dict, workers: int):
    """Yield each job's record once it is logged. One worker runs here, in this process."""
    if workers > 1:
        with OrderedPool(jobs, _init_worker, _run_logged, _close_worker, (settings,), workers) as pool:
            for _, record in pool.results():
                yield record
        return
    global _RUNNER, _LOG, _PARENT
    _RUNNER, _LOG, _PARENT = EpisodeRunner(settings), settings["log"], None
    try:
        for job in jobs:
            yield _run_logged(job)
    finally:
        _close_worker()


# ------------------------------------------------------------------------------------------ summary
def timing_stats(values) -> dict:
    values = np.asarray(list(values), dtype=float)
    if values.size == 0:
        return {"mean": None, "p50": None, "p95": None, "n": 0}
    return {"mean": round(float(values.mean()), 3), "p50": round(float(np.percentile(values, 50)), 3),
            "p95": round(float(np.percentile(values, 95)), 3), "n": int(values.size)}


def _rate(records: list[dict]) -> dict:
    wins = sum(r["success"] for r in records)
    return {"episodes": len(records), "successes": wins,
            "success": round(100.0 * wins / len(records), 2) if records else None}


def summarize(records: list[dict], cfg: EvalConfig) -> dict:
    """Success in percent per level, per skill and per (level, skill); the mean over levels; ms per step."""
    by_level = {lv: [r for r in records if r["level"] == lv] for lv in cfg.levels}
    per_level = {str(lv): _rate(rs) for lv, rs in by_level.items()}
    skills = [s for s in cfg.skills if any(r["skill"] == s for r in records)]  # fewer episodes than skills: some
    per_skill = {s: _rate([r for r in records if r["skill"] == s]) for s in skills}
    per_level_skill = {str(lv): {s: _rate([r for r in rs if r["skill"] == s]) for s in skills}
                       for lv, rs in by_level.items()}
    level_rates = [v["success"] for v in per_level.values() if v["success"] is not None]
    success = {f"level_{lv}": per_level[str(lv)]["success"] for lv in cfg.levels}
    success["mean"] = round(float(np.mean(level_rates)), 2) if level_rates else None  # the paper's Mean column
    ms = {k: timing_stats(x for r in records for x in r["ms"][k]) for k in TIMING_KEYS}
    modules = sorted({k for r in records for k in r["policy_timings"]})
    ms["policy_modules"] = {k: timing_stats(x for r in records for x in r["policy_timings"].get(k, ())) for k in modules}
    return {"success": success, "per_level": per_level, "per_skill": per_skill, "per_level_skill": per_level_skill,
            "ms_per_step": ms, "episodes": len(records), "steps": sum(r["steps"] for r in records),
            "parser_failures": sum(r["parser_failures"] for r in records),
            "parser_errors": sum(r["parser_errors"] for r in records),
            "first_parser_error": next((r["parser_error"] for r in records if r["parser_error"]), None),
            "outcomes": {k: [r.get(k) for r in records] for k in OUTCOME_KEYS}}


def format_summary(summary: dict) -> str:
    lines = [f"policy {summary['policy']['name']}{' (PRIVILEGED)' if summary['policy']['privileged'] else ''}, "
             f"parser {summary['parser']['name']}{' (PRIVILEGED)' if summary['parser']['privileged'] else ''}, "
             f"variation {summary['variation']}, {summary['episodes']} episodes"]
    for group, label in (("per_level", "level {}"), ("per_skill", "{}")):
        for k, v in summary[group].items():
            rate = "   -" if v["success"] is None else f"{v['success']:6.1f}%"
            lines.append(f"  {label.format(k):14s} {v['successes']:4d}/{v['episodes']:<4d} {rate}")
    for k in TIMING_KEYS:
        s = summary["ms_per_step"][k]
        if s["n"]:
            lines.append(f"  {k:7s} ms/step  mean {s['mean']:8.2f}  p50 {s['p50']:8.2f}  p95 {s['p95']:8.2f}")
    if summary["parser_errors"]:
        lines.append(f"  WARNING: the parser raised {summary['parser_errors']} time(s), first: "
                     f"{summary['first_parser_error']}")
    for kind, replay in (summary.get("replays") or {}).items():
        lines.append(f"  replay of a {kind}: {replay['path'] if replay else 'none (no such episode)'}")
    lines.append(f"success_mean={summary['success']['mean']} episodes={summary['episodes']}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------- replays
def write_replays(records: dict[str, dict], jobs: list[EpisodeJob], settings: dict, out: Path) -> dict:
    """Re-run the first success and the first failure (job order) from their seeds, recording qpos, and
    export each as a MeshCat HTML replay. The re-run is deterministic for a deterministic policy; whether it
    matched the logged episode is recorded beside the file."""
    from .viz.meshcat_viewer import export_replay

    chosen = {}
    for job in jobs:
        outcome = "success" if records[job.key]["success"] else "failure"
        chosen.setdefault(outcome, job)
    replays: dict = {"success": None, "failure": None}
    if not chosen:
        return replays
    runner = EpisodeRunner(settings)
    try:
        for outcome, job in chosen.items():
            record, qpos = runner.run(job, record_qpos=True)
            logged = records[job.key]
            # the env leaves the table's material set for this episode: the viewer reads colours from the model
            path = export_replay(runner.env.model, np.stack(qpos), out / f"replay_{outcome}.html",
                                 fps=settings["control_hz"])
            replays[outcome] = {"path": str(path), "key": job.key, "seed": job.seed,
                                "instruction": record["instruction"],
                                "matches_log": record["success"] == logged["success"]
                                and record["steps"] == logged["steps"]}
    finally:
        runner.close()
    return replays


# ------------------------------------------------------------------------------------------- evaluate
_INTERRUPTED = False


def _parser_privileged(name: str) -> bool:
    """From the parser's class, without building it (a language-model parser is slow to load)."""
    from .vlm import PARSERS

    module, cls = PARSERS[name].split(":")
    return bool(getattr(getattr(import_module(f"pivot_r.vlm.{module}"), cls), "privileged", False))


def evaluate(policy_factory: Callable, out, config: EvalConfig | None = None, *, policy_id: str | None = None,
             policy_name: str | None = None, dataset=None, dataset_content_id: str | None = None,
             command: str | None = None, progress: bool = True, **overrides) -> dict:
    """Run (or resume) an evaluation into folder `out`; returns the summary, also written to out/results.json.

    policy_factory: builds the policy in each process (no arguments); it must pickle for workers > 1 (a
        class, a top-level function, or functools.partial of one). `policy_id` names it in the log header
        (default: the factory's dotted name); a log written under another id or config is refused.
    config / overrides: an EvalConfig, or its fields as keywords (levels=, episodes=, parser=, ...).
    dataset: the policy's training dataset (optionally with the content_id the policy was trained on):
        episodes whose seeds it holds are refused with a ValueError before anything runs.
    Raises ValueError for bad arguments, EvaluationError / PoolError when the run cannot go on.
    """
    cfg = replace(config or EvalConfig(), **overrides)
    policy_id = policy_id or describe_factory(policy_factory)
    jobs = make_episode_jobs(cfg.levels, cfg.skills, cfg.episodes, cfg.seed)
    trained_on = None
    if dataset is not None:
        trained_on = training_data(dataset, dataset_content_id)
        check_seeds(jobs, trained_on, cfg)
    elif cfg.training_seeds:
        raise ValueError("training_seeds=True needs the policy's training dataset (dataset=)")
    if cfg.workers > 1:
        try:
            pickle.dumps(policy_factory)
        except Exception as e:
            raise ValueError(f"policy_factory {policy_id} cannot be sent to worker processes ({e}); use a class, a "
                             "top-level function or functools.partial of one, or workers=1") from None
    parser_privileged = _parser_privileged(cfg.parser)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / LOG_NAME
    header = cfg.identity(policy_id)
    t0 = time.time()
    try:
        lock = OutputLock(log).acquire()
    except CollectError:
        raise EvaluationError(f"another evaluation is writing {out} (lock {log}.lock)") from None
    # a runner in this process (one worker, replays) sets torch's threads: the caller gets its own back
    threads_before = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
    try:
        done = open_log(log, header)
        todo = [j for j in jobs if j.key not in done]
        workers = worker_count(cfg.workers, len(todo)) if todo else 0
        settings = {"image_size": cfg.image_size, "control_hz": cfg.control_hz, "parser": cfg.parser,
                    "variation": cfg.variation, "phrasing": cfg.phrasing, "policy_factory": policy_factory,
                    "log": str(log), "push_ready_m": cfg.push_ready_m,
                    # one thread per episode runner, however many workers: the policies are small (a second
                    # thread saves little), and two threads on a core another job holds made a step 60x slower
                    "torch_threads": 1}
        if todo:
            results = _play(todo, settings, workers)
            try:
                bar = tqdm(results, total=len(jobs), initial=len(jobs) - len(todo), desc="evaluate", unit="episode",
                           disable=not progress)
                for _ in bar:
                    if _INTERRUPTED:  # set by main()'s signal handler: stop between episodes
                        raise KeyboardInterrupt
            finally:
                results.close()  # stops the workers now, whatever happened
        _, logged, _ = read_log(log)
        missing = [j for j in jobs if j.key not in logged]
        if missing:
            raise EvaluationError(f"{len(missing)} episode(s) are missing from {log} after the run (first: "
                                  f"{missing[0]}); was the log edited while it ran?")
        records = [logged[j.key] for j in jobs]
        summary = summarize(records, cfg)
        finished = _finished_summary(out / RESULTS_NAME, summary, cfg.replays) if not todo else None
        if finished is not None:
            # nothing was played: the summary on disk is this log's, with the timing of the run that played it
            return finished
        summary.update({
            "policy": {"name": policy_name or getattr(policy_factory, "name", None) or policy_id, "id": policy_id,
                       "privileged": any(r["policy_privileged"] for r in records)},
            "parser": {"name": cfg.parser, "privileged": parser_privileged,
                       "note": ("reads the simulator's own current primitive (info['primitive']): an upper bound"
                                if parser_privileged else "")},
            "variation": cfg.variation, "phrasing": cfg.phrasing, "executor": "sync", "seed": cfg.seed,
            "levels": list(cfg.levels), "skills": list(cfg.skills), "episodes_per_level": cfg.episodes,
            "control_hz": cfg.control_hz, "image_size": cfg.image_size, "workers": cfg.workers,
            "training_seeds": cfg.training_seeds, "push_ready_m": cfg.push_ready_m,
            "resumed_episodes": len(jobs) - len(todo), "seconds": round(time.time() - t0, 1),
            "training_dataset": ({"path": str(trained_on.path), "content_id": trained_on.content_id,
                                  "content_sha256": trained_on.content_sha256}
                                 if trained_on else None),
            "command": command, "log": str(log),
        })
        if cfg.replays:
            # in this process, with the workers' thread count: the re-run then matches the logged episode
            summary["replays"] = write_replays(logged, jobs, settings, out)
        write_json(out / RESULTS_NAME, summary, indent=2)
    finally:
        lock.release()
        if threads_before is not None:
            sys.modules["torch"].set_num_threads(threads_before)
    return summary


def _finished_summary(path: Path, summary: dict, replays: bool) -> dict | None:
    """The results.json already at `path` if it summarises the same episodes as `summary` (a rerun over a
    finished log, as every pipeline pass makes) and has replays if they are asked for; None otherwise. One
    written before results.json kept the episodes' outcomes gains them, from the same log."""
    try:
        previous = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    same = all(previous.get(k) == summary[k] for k in ("success", "per_level_skill", "episodes", "steps"))
    if not same or (replays and not previous.get("replays")):
        return None
    if "outcomes" not in previous:
        previous["outcomes"] = summary["outcomes"]
        write_json(path, previous, indent=2)
    return previous


# -------------------------------------------------------------------------------------------- tables
def load_summary(run) -> dict:
    """A run's summary: the dict itself, its results.json, or the folder holding it."""
    if isinstance(run, Mapping):
        return dict(run)
    path = Path(run)
    path = path / RESULTS_NAME if path.is_dir() else path
    if not path.is_file():
        raise ValueError(f"{run}: no evaluation results there (run `python -m pivot_r.evaluate --out {run}`)")
    return json.loads(path.read_text())


def restrict_levels(summary: Mapping, levels: Sequence[int]) -> dict:
    """A summary whose success keeps only some levels, its mean recomputed over them (the generalisation table
    uses levels 2-4 of a run that also has level 1)."""
    keep = [lv for lv in summary["levels"] if lv in levels]
    if not keep:
        raise ValueError(f"the run evaluated levels {summary['levels']}, none of {list(levels)}")
    success = {f"level_{lv}": summary["success"][f"level_{lv}"] for lv in keep}
    rates = [v for v in success.values() if v is not None]
    success["mean"] = round(float(np.mean(rates)), 2) if rates else None
    restricted = {**summary, "levels": keep, "success": success}
    if summary.get("outcomes"):  # the episodes of the kept levels only
        rows = [i for i, lv in enumerate(summary["outcomes"]["level"]) if lv in keep]
        restricted["outcomes"] = {k: [column[i] for i in rows] for k, column in summary["outcomes"].items()}
    return restricted


def _table_header(summaries) -> dict:
    """The one parser every run of a table used, and the content ids of the datasets its models were trained on
    (one, when they share their data as the pipeline's do). Runs of the training phrasings, or of mixed parsers,
    are refused."""
    trained = [s.get("command") or "a run" for s in summaries if s.get("phrasing", PHRASING) != PHRASING]
    if trained:
        raise ValueError(f"a table is of held-out phrasings; {trained[0]} used the training ones")
    replayed = [s.get("command") or "a run" for s in summaries if s.get("training_seeds")]
    if replayed:
        raise ValueError(f"a table is of held-out scenes; {replayed[0]} replayed the training seeds")
    loosened = [s.get("command") or "a run" for s in summaries if s.get("push_ready_m") is not None]
    if loosened:
        raise ValueError(f"a table is of the env's own progress checks; {loosened[0]} loosened close to (push)")
    parsers = {(s["parser"]["name"], s["parser"]["privileged"]) for s in summaries}
    if len(parsers) != 1:
        raise ValueError(f"one table, one parser: these runs used {sorted(p for p, _ in parsers)}")
    name, privileged = parsers.pop()
    datasets = sorted({s["training_dataset"]["content_id"] for s in summaries if s.get("training_dataset")})
    return {"parser": name, "parser_privileged": privileged, "training_datasets": datasets}


def main_table(runs: Mapping[str, object], preset: str, command: str) -> dict:
    """The paper's main table from one run per model: success (%) per level, mean, the policy's ms per step
    (mean, as the paper's "average time for the model to execute one step") and episodes per level."""
    summaries = {name: load_summary(run) for name, run in runs.items()}
    if not summaries:
        raise ValueError("main_table needs at least one run")
    models = {}
    for name, s in summaries.items():
        row = {f"level_{lv}": s["success"][f"level_{lv}"] for lv in s["levels"]}
        row.update(mean=s["success"]["mean"], ms_per_step=s["ms_per_step"]["policy"]["mean"],
                   episodes_per_level=s["episodes_per_level"])
        models[name] = row
    table = {"preset": preset, **_table_header(summaries.values()), "command": command, "models": models}
    ours = summaries.get("pivot_r")
    if ours is not None and len(summaries) > 1 and has_outcomes(*summaries.values()):
        # the models played the same episodes: say how many each solved that PIVOT-R did not, and the other way
        table["paired_with_pivot_r"] = {name: paired(ours, s, "pivot_r", name) for name, s in summaries.items()
                                        if name != "pivot_r"}
    return table


def ablation_table(runs: Mapping[str, object], reference: Mapping[str, object], description: str, preset: str,
                   command: str) -> dict:
    """A variant of the main run beside it: the variant's main table, the reference run's success per level, and
    both runs' per-skill counts ([successes, episodes]), which say where a change of mean comes from."""
    runs = {m: load_summary(run) for m, run in runs.items()}               # each results.json read once
    reference = {m: load_summary(run) for m, run in reference.items()}
    table = main_table(runs, preset, command)
    base = main_table(reference, preset, "reference")
    if base["parser"] != table["parser"]:
        raise ValueError(f"an ablation compares like with like: parser {table['parser']!r} against "
                         f"{base['parser']!r}")

    def per_skill(group):
        return {m: {k: [v["successes"], v["episodes"]] for k, v in s["per_skill"].items()} for m, s in group.items()}

    success = [k for k in next(iter(base["models"].values())) if k.startswith("level_") or k == "mean"]
    if has_outcomes(*runs.values(), *reference.values()):  # the change, episode by episode
        table["paired_with_main_run"] = {m: paired(s, reference[m], "variant", "main_run") for m, s in runs.items()}
    return {"ablation": description, **table, "reference_datasets": base["training_datasets"],
            "main_run": {m: {k: row[k] for k in success} for m, row in base["models"].items()},
            "per_skill": per_skill(runs), "per_skill_main_run": per_skill(reference)}


def generalization_table(runs: Mapping[str, Mapping[str, object]], preset: str, command: str) -> dict:
    """The generalisation table: runs[model][variation] is one run; each cell is that run's mean success over
    its levels (the paper uses levels 2-4); "mean" averages the variations."""
    if not runs:
        raise ValueError("generalization_table needs at least one model")
    models, every, levels = {}, [], set()
    loaded: dict[str, dict[str, dict]] = {}  # each results.json read once, for the rows and the pairs
    for name, by_variation in runs.items():
        row, ms, episodes = {}, [], set()
        for variation, run in by_variation.items():
            if variation not in VARIATION_NAMES:
                raise ValueError(f"unknown variation {variation!r}; choose from: {', '.join(VARIATION_NAMES)}")
            s = loaded.setdefault(name, {})[variation] = load_summary(run)
            if s["variation"] != variation:
                raise ValueError(f"{name}: the run given for {variation!r} evaluated {s['variation']!r}")
            row[variation] = s["success"]["mean"]
            ms.append(s["ms_per_step"]["policy"]["mean"])
            episodes.add(s["episodes_per_level"])
            levels.add(tuple(s["levels"]))
            every.append(s)
        row["mean"] = round(float(np.mean(list(row.values()))), 2) if row else None
        ms = [m for m in ms if m is not None]
        row["ms_per_step"] = round(float(np.mean(ms)), 3) if ms else None
        row["episodes_per_level"] = min(episodes) if episodes else 0
        models[name] = row
    if len(levels) > 1:
        raise ValueError(f"the runs evaluated different levels: {sorted(levels)}")
    table = {"preset": preset, **_table_header(every), "command": command,
             "levels": list(levels.pop()) if levels else [], "models": models}
    ours = loaded.get("pivot_r")
    if ours is not None and len(loaded) > 1 and has_outcomes(*every):  # as main_table's, per variation
        table["paired_with_pivot_r"] = {name: {v: paired(ours[v], s, "pivot_r", name)
                                               for v, s in by_variation.items() if v in ours}
                                        for name, by_variation in loaded.items() if name != "pivot_r"}
    return table


# ------------------------------------------------------------------------------------------------ CLI
def _interrupt(signum, frame):
    """Ctrl-C or kill: stop at the next finished episode (it is logged; the one in flight is lost). A second
    signal stops at once."""
    global _INTERRUPTED
    if _INTERRUPTED:
        raise KeyboardInterrupt
    _INTERRUPTED = True


def _arg_parser() -> argparse.ArgumentParser:
    from .expert_policy import REFERENCE_POLICIES
    from .sim.tasks import VARIATIONS
    from .vlm import PARSERS

    p = argparse.ArgumentParser(prog="python -m pivot_r.evaluate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--ckpt", help="a training checkpoint (data/checkpoints/<run>/last.pt)")
    which.add_argument("--policy", choices=sorted(REFERENCE_POLICIES),
                       help="a reference policy instead: expert (PRIVILEGED upper bound) or zeros (lower bound)")
    p.add_argument("--levels", type=int, nargs="+", default=list(LEVELS))
    p.add_argument("--skills", nargs="+", default=["all"], help=f"'all' or some of: {' '.join(SKILLS)}")
    p.add_argument("--episodes", type=int, default=smoke_or(50, 2), help="episodes per level")
    p.add_argument("--parser", default="oracle", help=f"one of: {', '.join(PARSERS)} (oracle is privileged)")
    p.add_argument("--variation", default="seen", help=f"one of: {', '.join(VARIATIONS)}")
    p.add_argument("--phrasing", choices=["test", "train"],
                   help="instruction templates: the held-out test ones (default; with --training-seeds the training "
                        "ones) or the training ones, to tell motor skill from language generalisation (not for tables)")
    p.add_argument("--seed", type=int, help=f"evaluation seed base (default {DEFAULT_SEED}, disjoint from training)")
    p.add_argument("--training-seeds", action="store_true",
                   help="replay the training demos' own scenes instead (the collection's seeds): does the policy fit "
                        "what it was taught? A diagnostic; tables refuse it")
    p.add_argument("--push-ready-cm", type=float,
                   help="a diagnostic: close to (push) completes, and the oracle names the push, with the hand this "
                        "close to the push's line and height instead of the expert's 0.8 cm (tables refuse it)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (capped at the episodes and the cores)")
    p.add_argument("--out", required=True, help="folder for episodes.jsonl, results.json and replays")
    p.add_argument("--replays", action="store_true", help="MeshCat HTML replays of one success and one failure")
    p.add_argument("--dataset", help="the training dataset (default with --ckpt: the checkpoint's); its seeds are "
                                     "refused")
    p.add_argument("--control-hz", type=float, help="with --policy only (default 10); a checkpoint sets its own")
    p.add_argument("--image-size", type=int, help="policy image side (default: the training dataset's, else 224)")
    return p


def _resolve(args) -> tuple[Callable, dict, TrainingData | None]:
    """The policy factory, evaluate()'s keywords and the training data for the parsed command line.
    Raises ValueError when the arguments do not fit together."""
    from .expert_policy import REFERENCE_POLICIES

    if args.ckpt:
        factory, kwargs, data = checkpoint_policy(args.ckpt, args.dataset)
        if args.control_hz is not None and not math.isclose(args.control_hz, kwargs["control_hz"]):
            raise ValueError(f"--control-hz {args.control_hz}: the checkpoint was trained at {kwargs['control_hz']} "
                             "Hz and evaluates at its own rate")
        if args.image_size is not None and args.image_size != kwargs.get("image_size", args.image_size):
            raise ValueError(f"--image-size {args.image_size}: the checkpoint's features were cached from "
                             f"{kwargs['image_size']}-px frames, and it is evaluated on frames of that size")
    else:
        factory = REFERENCE_POLICIES[args.policy]
        data = training_data(args.dataset) if args.dataset else None
        kwargs = {"policy_name": args.policy, "control_hz": 10.0 if args.control_hz is None else args.control_hz,
                  "image_size": data.image_size if data else 224}
        if data is not None:
            kwargs["dataset"] = data.path
    if args.image_size is not None:
        kwargs["image_size"] = args.image_size
    return factory, kwargs, data


def _seed_and_phrasing(args, data: TrainingData | None) -> tuple[int, str]:
    """--seed and --phrasing, or with --training-seeds the training collection's seed base and its phrasings."""
    if not args.training_seeds:
        return (DEFAULT_SEED if args.seed is None else args.seed), (args.phrasing or PHRASING)
    if data is None:
        raise ValueError("--training-seeds replays a training dataset's scenes: give --ckpt (or --dataset)")
    if args.seed is not None:
        raise ValueError("--training-seeds takes the seed base from the training dataset; drop --seed")
    if data.collection_seed is None:
        raise ValueError(f"--training-seeds: {data.path} does not record the seed base it was collected with")
    return int(data.collection_seed), (args.phrasing or "train")


def main(argv=None) -> int:
    from .data import DatasetError

    p = _arg_parser()
    args = p.parse_args(argv)
    skills = list(SKILLS) if args.skills == ["all"] else args.skills
    command = "python -m pivot_r.evaluate " + shlex.join(sys.argv[1:] if argv is None else [str(a) for a in argv])
    try:
        if Path(args.out).exists() and not Path(args.out).is_dir():
            raise ValueError(f"--out {args.out} is a file; name a folder")
        factory, kwargs, data = _resolve(args)
        seed, phrasing = _seed_and_phrasing(args, data)
        config = EvalConfig(levels=tuple(args.levels), skills=tuple(skills), episodes=args.episodes,
                            parser=args.parser, variation=args.variation, seed=seed, workers=args.workers,
                            control_hz=kwargs.pop("control_hz"), image_size=kwargs.pop("image_size"),
                            phrasing=phrasing, replays=args.replays, training_seeds=args.training_seeds,
                            push_ready_m=None if args.push_ready_cm is None else args.push_ready_cm / 100)
        if data is not None:  # checked here too, so a clash is a usage error (exit 2) before anything starts
            check_seeds(make_episode_jobs(config.levels, config.skills, config.episodes, config.seed), data, config)
        if args.ckpt:  # fail now, not in every worker, when the runtime policy is missing
            try:
                import_module("pivot_r.policy")
            except ImportError as e:
                raise ValueError(f"--ckpt needs pivot_r.policy.PolicyRunner, which cannot be imported: {e}") from None
    except (ValueError, EvaluationError, DatasetError) as e:
        p.error(str(e))
    for sig in (signal.SIGINT, signal.SIGTERM):  # explicit: a process started in the background ignores SIGINT
        signal.signal(sig, _interrupt)
    try:
        summary = evaluate(factory, args.out, config, command=command, **kwargs)
    except BaseException as e:  # evaluate() has stopped its workers whatever ended it
        if _INTERRUPTED or isinstance(e, KeyboardInterrupt):
            print(f"interrupted: finished episodes are in {Path(args.out) / LOG_NAME}; run the same command "
                  "again to resume", file=sys.stderr)
            return 130
        if isinstance(e, EvaluationError):
            print(f"evaluate: {e}", file=sys.stderr)
            return 1
        if isinstance(e, PoolError):  # a worker died twice or an episode raised; what finished is logged
            print(f"evaluate: {e}\nthe episodes finished before are in "
                  f"{Path(args.out) / LOG_NAME}: the same command resumes from them", file=sys.stderr)
            return 1
        raise
    print(format_summary(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
