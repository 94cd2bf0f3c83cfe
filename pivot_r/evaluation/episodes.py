"""What an evaluation plays: its settings (`EvalConfig`), its episodes and their seeds, and the check that no
episode replays a scene of the policy's training data.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pivot_r.core.config import smoke_or
from pivot_r.dataset.collect import check_arguments, planned_seeds
from pivot_r.sim.seeds import DEV_SEED_BASE, episode_seed
from pivot_r.evaluation.log import LOG_FORMAT, EvaluationError
from pivot_r.sim.skills import LEVELS, SKILLS

PHRASING = "test"      # evaluation instructions: the held-out templates, not the training ones (tables need it)
DEFAULT_SEED = DEV_SEED_BASE  # the evaluation seed base (collection's is TRAINING_SEED_BASE; overlaps are refused)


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
    executor: str = "sync"            # "sync": every module every step; "ahe": pivot_r.evaluation.ahe, simulated clock
    rates: tuple[float, float, float] = (1.0, 10.0 / 3.0, 10.0)   # AHE: parser, scene module, action module (Hz)
    parser_latency_ms: float | None = None  # AHE: the latency charged to the parser (None: ahe.FAST_LATENCY_MS)

    def __post_init__(self):
        from pivot_r.vlm import PARSERS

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
        if self.executor not in ("sync", "ahe"):
            raise ValueError(f"--executor must be sync or ahe, not {self.executor!r}")
        if self.executor == "ahe":
            from pivot_r.evaluation.ahe import Rates

            rates = Rates(*self.rates)
            if abs(rates.action - self.control_hz) > 1e-9:
                raise ValueError(f"the action module runs at the control rate, {self.control_hz:g} Hz, not {rates.action:g}")
            object.__setattr__(self, "rates", tuple(float(r) for r in self.rates))
        if self.parser_latency_ms is not None and not (self.executor == "ahe" and self.parser_latency_ms >= 0):
            raise ValueError("a charged parser latency needs --executor ahe and is >= 0 ms")
        if self.push_ready_m is not None and not (isinstance(self.push_ready_m, (int, float))
                                                  and 0 < self.push_ready_m <= 0.1):
            raise ValueError(f"--push-ready-cm must be in (0, 10] (push_ready_m in metres), not push_ready_m="
                             f"{self.push_ready_m!r}")

    def identity(self, policy_id: str) -> dict:
        """The log header: what makes two runs' episode results interchangeable."""
        return {"format": LOG_FORMAT, "policy": policy_id, "parser": self.parser, "variation": self.variation,
                "seed": int(self.seed), "phrasing": self.phrasing, "control_hz": self.control_hz,
                "image_size": int(self.image_size), "executor": self.executor,
                **({"rates_hz": list(self.rates), "parser_latency_ms": self.parser_latency_ms}
                   if self.executor == "ahe" else {}),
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
    from pivot_r.dataset.hdf5 import content_digest, file_info, open_dataset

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
