"""Run, or resume, one closed-loop evaluation into a folder: the episodes over worker processes, the log, the
summary in `<out>/results.json`, and MeshCat replays of a success and a failure.

`evaluate(policy_factory, out, ...)` and `evaluate_checkpoint(ckpt, out, ...)` are what notebooks call;
`python -m pivot_r.evaluate` is the command line (its help explains a run in full).
"""
from __future__ import annotations

import json
import math
import pickle
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from pivot_r.sim.seeds import seed_set
from pivot_r.core.io import write_json
from pivot_r.dataset.collect import CollectError, OutputLock, worker_count
from pivot_r.evaluation.inputs import policy_inputs, privileged
from pivot_r.evaluation.checkpoints import checkpoint_policy, describe_factory, factory_checkpoint
from pivot_r.evaluation.episodes import EpisodeJob, EvalConfig, check_seeds, make_episode_jobs, training_data
from pivot_r.evaluation.log import LOG_NAME, EvaluationError, open_log, read_log
from pivot_r.evaluation.runner import EpisodeRunner
from pivot_r.evaluation.tables import RESULTS_NAME, summarize
from pivot_r.evaluation.workers import play


def evaluate_checkpoint(ckpt, out, config: EvalConfig | None = None, *, dataset=None, command: str | None = None,
                        progress: bool = True, **overrides) -> dict:
    """`evaluate` for a training checkpoint: its PolicyRunner, at its control rate, on seeds its dataset lacks."""
    factory, kwargs, _ = checkpoint_policy(ckpt, dataset)
    hz = overrides.pop("control_hz", kwargs["control_hz"])
    if not math.isclose(hz, kwargs["control_hz"]):
        raise ValueError(f"control_hz={hz}: the checkpoint was trained at {kwargs['control_hz']} Hz and evaluates "
                         "at its own rate")
    return evaluate(factory, out, config, command=command, progress=progress, **{**kwargs, **overrides})


# ------------------------------------------------------------------------------------------- replays
def write_replays(records: dict[str, dict], jobs: list[EpisodeJob], settings: dict, out: Path) -> dict:
    """Re-run the first success and the first failure (job order) from their seeds, recording qpos, and
    export each as a MeshCat HTML replay. The re-run is deterministic for a deterministic policy; whether it
    matched the logged episode is recorded beside the file."""
    from pivot_r.viz.meshcat_viewer import export_replay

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


def _parser_privileged(name: str, records=()) -> bool:
    """Whether the run's parser is labelled privileged: its class says so (read without building it: a
    language-model parser is slow to load), or any episode record says the parser was handed the env's info
    (or reached for the process's objects: `vlm.isolated`). The records decide what a parser received, so a
    parser that made itself privileged during the run is labelled so."""
    from pivot_r.vlm import parser_class
    from pivot_r.vlm.base import is_privileged

    return is_privileged(parser_class(name)) or any(
        bool(r.get("parser_privileged")) for r in records)


def _parser_kwargs(parser: str, facts) -> dict:
    """What the parser is built with in every runner. `perceived` sees with the policy's own image encoder (a
    checkpoint's; SimCLIP's for any other policy), and its localiser maps are checked here, before any episode."""
    if parser != "perceived":
        return {}
    from pivot_r.encoders import make_image_encoder
    from pivot_r.inputs import maps

    encoder = facts.image_encoder if facts is not None else "simclip"
    built = make_image_encoder(encoder)
    maps.load(maps.default_path(built), built)  # MapsError (a ValueError) if they are missing or another encoder's
    return {"encoder": encoder}


def evaluate(policy_factory: Callable, out, config: EvalConfig | None = None, *, policy_id: str | None = None,
             policy_name: str | None = None, dataset=None, dataset_content_id: str | None = None,
             command: str | None = None, progress: bool = True, force: bool = False, **overrides) -> dict:
    """Run (or resume) an evaluation into folder `out`; returns the summary, also written to out/results.json.

    policy_factory: builds the policy in each process (no arguments); it must pickle for workers > 1 (a
        class, a top-level function, or functools.partial of one). `policy_id` names it in the log header
        (default: the factory's dotted name); a log written under another id or config is refused.
    config / overrides: an EvalConfig, or its fields as keywords (levels=, episodes=, parser=, ...).
    dataset: the policy's training dataset (optionally with the content_id the policy was trained on):
        episodes whose seeds it holds are refused with a ValueError before anything runs.
    force: rewrite an out/results.json that summarises episodes this run does not ask for (a finished run of
        more --episodes, or of other levels or skills); without it such a run is refused before anything is played.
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
    facts = factory_checkpoint(policy_factory)  # read once: the checkpoint's inputs and its encoder
    inputs = policy_inputs(policy_factory, cfg.parser, facts)
    parser_kwargs = _parser_kwargs(cfg.parser, facts)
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
        check_results_file(out / RESULTS_NAME, jobs, force)
        reseeded = [j for j in jobs if j.key in done and done[j.key]["seed"] != j.seed]
        if reseeded:
            job = reseeded[0]
            raise EvaluationError(f"{log}: episode {job.key} is logged with seed {done[job.key]['seed']}, not its seed "
                                  f"{job.seed}; the log is damaged (delete it to start over)")
        todo = [j for j in jobs if j.key not in done]
        workers = worker_count(cfg.workers, len(todo)) if todo else 0
        settings = {"image_size": cfg.image_size, "control_hz": cfg.control_hz, "parser": cfg.parser,
                    "variation": cfg.variation, "phrasing": cfg.phrasing, "policy_factory": policy_factory,
                    "log": str(log), "push_ready_m": cfg.push_ready_m, "executor": cfg.executor,
                    "rates": cfg.rates, "parser_latency_ms": cfg.parser_latency_ms, "parser_kwargs": parser_kwargs,
                    # one thread per episode runner, however many workers: the policies are small (a second
                    # thread saves little), and two threads on a core another job holds made a step 60x slower
                    "torch_threads": 1}
        if todo:
            results = play(todo, settings, workers)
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
        parser_privileged = _parser_privileged(cfg.parser, records)  # what the parser received, episode by episode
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
            # every input that reaches the policy, and whether any of it comes from simulator state
            "inputs": inputs, "privileged": privileged(inputs) or any(r["policy_privileged"] for r in records),
            "variation": cfg.variation, "phrasing": cfg.phrasing, "seed": cfg.seed, "seed_set": seed_set(cfg.seed),
            "executor": cfg.executor, **({"rates_hz": list(cfg.rates), "parser_latency_ms": cfg.parser_latency_ms}
                                         if cfg.executor == "ahe" else {}),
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


def check_results_file(path: Path, jobs: list[EpisodeJob], force: bool = False) -> None:
    """Refuse (EvaluationError) to rewrite a results.json that summarises episodes these `jobs` do not include: a
    rerun with fewer --episodes (or other levels or skills) over a finished log would otherwise replace a 120-episode
    summary with an 8-episode one. A file that is no summary is refused too. `force` rewrites either."""
    if force or not path.exists():
        return
    try:
        previous = json.loads(path.read_text())
        keys = (previous.get("outcomes") or {}).get("key")
        if keys is None:  # written before summaries kept their episodes' outcomes
            keys = [j.key for j in make_episode_jobs(previous["levels"], previous["skills"],
                                                     previous["episodes_per_level"], previous["seed"])]
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        raise EvaluationError(f"{path} exists and is not an evaluation summary: pass --force to replace it, or "
                              "choose another --out") from None
    asked = {j.key for j in jobs}
    extra = [k for k in keys if k not in asked]
    if extra:
        raise EvaluationError(
            f"{path} summarises a finished run of {len(keys)} episodes (levels {previous.get('levels')}, "
            f"{previous.get('episodes_per_level')} per level), {len(extra)} of which this run of {len(jobs)} does not "
            f"ask for (first: {extra[0]}): rerun with its --levels, --skills and --episodes to see it, pass --force to "
            "rewrite it with this run's episodes, or choose another --out")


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


# ------------------------------------------------------------------------------------------- signals
def interrupted() -> bool:
    """Whether a signal asked the run to stop (`interrupt`)."""
    return _INTERRUPTED


def interrupt(signum, frame):
    """Ctrl-C or kill: stop at the next finished episode (it is logged; the one in flight is lost). A second
    signal stops at once."""
    global _INTERRUPTED
    if _INTERRUPTED:
        raise KeyboardInterrupt
    _INTERRUPTED = True

