"""Closed-loop evaluation in MiniWave: success per level and per skill, and time per step.

    python -m pivot_r.evaluate --ckpt data/checkpoints/run/last.pt --levels 1 2 3 4 --episodes 50 \
        --parser oracle --variation seen --seed 10000 --workers 2 --out data/results/eval/pivot_r/ [--replays]
    python -m pivot_r.evaluate --policy expert ...     # the privileged scripted expert: a harness check

What one run does
-----------------
* Episodes: each level gets --episodes of them, the skills spread evenly over them (episode k of a level
  is skill k mod len(skills)). Every episode's seed comes from `pivot_r.sim.seeds.episode_seed(--seed, level,
  skill, j)`, j counting that skill's episodes in the level, so a seed depends only on what the episode is.
  Instructions use the held-out "test" phrasings (`--phrasing train` plays the training templates instead, to
  tell a policy's motor skill from its language generalisation; such a run cannot go into a table). A run
  refuses (ValueError, before anything starts) any episode whose seed the policy's training dataset holds: the
  seeds of its demos, and every seed its collection attempted. `--training-seeds` does the opposite, a diagnostic
  of fit rather than generalisation: it replays the training demos' own scenes (the collection's seed base, the
  training phrasings), and the table builders refuse such a run. `--push-ready-cm` is a diagnostic too: the
  env's close to (push) completes within that distance of where the push starts, not the expert's 0.8 cm, so
  the oracle names the push sooner (does a policy wait for the primitive to change?).
* Each step (the sync executor, docs/design.md §11): the parser reads `Observation.from_env(obs, info, history)`
  and names the current primitive; its text goes to `policy.act(obs, instruction, primitive_text)`; the
  action goes to the env, which runs at the checkpoint's control rate. The policy's, the simulator's
  (physics + rendering) and the parser's milliseconds are timed apart.
* The `oracle` parser reads the simulator's own progress (`info["primitive"]`): privileged, an upper bound.
  The results say which parser ran and whether it was privileged; so does a privileged policy (`--policy
  expert`, which reads the simulator too).

Parallel and resumable
----------------------
Episodes run over worker processes (`pivot_r.core.workpool.OrderedPool`: a worker that dies has its episode
retried once in a fresh one; a second death fails the run with a clear error, never a hang). Every finished
episode is appended to `<out>/episodes.jsonl` at once, by the process that ran it (one write under an
flock, then fsync), so a killed run loses only the episodes in flight; the same command again skips the
logged ones. The log's first line names the policy and the settings that change results; a log written
for another policy or other settings is refused. A lock on the log refuses a second evaluator on --out.
At the end `<out>/results.json` holds the summary (also printed), and `--replays` writes MeshCat HTML
replays of the first success and the first failure, re-run deterministically from their seeds. A results.json that
summarises episodes this run does not ask for (a finished run of more --episodes, other levels or skills) is not
rewritten unless --force; a log whose records lack fields, or repeat an episode with another outcome, is refused.
Bad input is one line on stderr (exit status 2; a run that cannot go on, 1).

`pivot_r.evaluation` holds the code: `evaluate(policy_factory, out, ...)` and `evaluate_checkpoint(ckpt, out, ...)`
run the same evaluation from Python (notebooks), and `pivot_r.evaluation.tables` turns several runs' summaries into
the tables (data/results/main_table.json, generalization.json).
"""
from __future__ import annotations

import argparse
import math
import signal
import sys
from importlib import import_module
from pathlib import Path
from typing import Callable

from pivot_r.sim.seeds import SEED_SETS
from pivot_r.core.command import recorded_command
from pivot_r.core.config import smoke_or
from pivot_r.core.outputs import ArgumentParser, check_output_folder, one_line
from pivot_r.core.workpool import PoolError
from pivot_r.evaluation.checkpoints import checkpoint_policy
from pivot_r.evaluation.episodes import (
    DEFAULT_SEED,
    PHRASING,
    EvalConfig,
    TrainingData,
    check_seeds,
    make_episode_jobs,
    training_data,
)
from pivot_r.evaluation.evaluate import evaluate, interrupt, interrupted
from pivot_r.evaluation.log import LOG_NAME, EvaluationError
from pivot_r.evaluation.tables import format_summary
from pivot_r.sim.skills import LEVELS, SKILLS


def _arg_parser() -> argparse.ArgumentParser:
    from pivot_r.expert.policy import REFERENCE_POLICIES
    from pivot_r.sim.tasks import VARIATIONS
    from pivot_r.vlm import PARSERS

    p = ArgumentParser(prog="python -m pivot_r.evaluate", description=__doc__,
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
    p.add_argument("--seed-set", choices=sorted(SEED_SETS),
                   help="the dev seeds (default; every screen and choice) or the test seeds (the run of record only)")
    p.add_argument("--seed", type=int, help=f"an evaluation seed base of your own (default: the dev set's, "
                                            f"{DEFAULT_SEED}); results record it as seed set 'other'")
    p.add_argument("--training-seeds", action="store_true",
                   help="replay the training demos' own scenes instead (the collection's seeds): does the policy fit "
                        "what it was taught? A diagnostic; tables refuse it")
    p.add_argument("--push-ready-cm", type=float,
                   help="a diagnostic: close to (push) completes, and the oracle names the push, with the hand this "
                        "close to the push's line and height instead of the expert's 0.8 cm (tables refuse it)")
    p.add_argument("--executor", choices=["sync", "ahe"], default="sync",
                   help="sync: parser, scene and action module at every step; ahe: each at its own rate, on the "
                        "simulated clock (pivot_r.evaluation.ahe)")
    p.add_argument("--rates", type=float, nargs=3, metavar=("PARSER", "SCENE", "ACTION"),
                   help="with --executor ahe: the modules' rates in Hz (default 1, 3.33 and the control rate)")
    p.add_argument("--parser-latency-ms", type=float,
                   help="with --executor ahe: the latency charged to the parser (default 1 ms: ready by the next control tick)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (capped at the episodes and the cores)")
    p.add_argument("--out", required=True, help="folder for episodes.jsonl, results.json and replays")
    p.add_argument("--replays", action="store_true", help="MeshCat HTML replays of one success and one failure")
    p.add_argument("--dataset", help="the training dataset (default with --ckpt: the checkpoint's); its seeds are "
                                     "refused. `none`, with --ckpt: a clone that holds only released weights; the "
                                     "seeds go unchecked (results.json records no training dataset)")
    p.add_argument("--control-hz", type=float, help="with --policy only (default 10); a checkpoint sets its own")
    p.add_argument("--image-size", type=int, help="policy image side (default: the training dataset's, else 224)")
    p.add_argument("--force", action="store_true",
                   help="rewrite an --out/results.json that summarises other episodes (more --episodes, other levels "
                        "or skills); without it such a run is refused")
    return p


def _resolve(args) -> tuple[Callable, dict, TrainingData | None]:
    """The policy factory, evaluate()'s keywords and the training data for the parsed command line.
    Raises ValueError when the arguments do not fit together."""
    from pivot_r.expert.policy import REFERENCE_POLICIES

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
    if args.seed is not None and args.seed_set is not None:
        raise ValueError("give --seed-set or --seed, not both")
    if not args.training_seeds:
        base = args.seed if args.seed is not None else SEED_SETS[args.seed_set or "dev"]
        return base, (args.phrasing or PHRASING)
    if args.seed_set is not None:
        raise ValueError("--training-seeds takes the seed base from the training dataset; drop --seed-set")
    if data is None:
        raise ValueError("--training-seeds replays a training dataset's scenes: give --ckpt (or --dataset)")
    if args.seed is not None:
        raise ValueError("--training-seeds takes the seed base from the training dataset; drop --seed")
    if data.collection_seed is None:
        raise ValueError(f"--training-seeds: {data.path} does not record the seed base it was collected with")
    return int(data.collection_seed), (args.phrasing or "train")


def _is_checkpoint_error(e: Exception) -> bool:
    from pivot_r.training.checkpoint import CheckpointError  # imported here: it loads torch

    return isinstance(e, CheckpointError)


def main(argv=None) -> int:
    from pivot_r.dataset.hdf5 import DatasetError

    p = _arg_parser()
    args = p.parse_args(argv)
    skills = list(SKILLS) if args.skills == ["all"] else args.skills
    command = recorded_command("pivot_r.evaluate", argv)
    try:
        check_output_folder(args.out, "--out")  # a file, or a folder that cannot be written: refused now
        factory, kwargs, data = _resolve(args)
        seed, phrasing = _seed_and_phrasing(args, data)
        hz = kwargs["control_hz"]  # the action module's rate under --executor ahe
        config = EvalConfig(levels=tuple(args.levels), skills=tuple(skills), episodes=args.episodes,
                            parser=args.parser, variation=args.variation, seed=seed, workers=args.workers,
                            control_hz=kwargs.pop("control_hz"), image_size=kwargs.pop("image_size"),
                            phrasing=phrasing, replays=args.replays, training_seeds=args.training_seeds,
                            push_ready_m=None if args.push_ready_cm is None else args.push_ready_cm / 100,
                            executor=args.executor, parser_latency_ms=args.parser_latency_ms,
                            rates=tuple(args.rates) if args.rates else (1.0, 10.0 / 3.0, hz))
        if data is not None:  # checked here too, so a clash is a usage error (exit 2) before anything starts
            check_seeds(make_episode_jobs(config.levels, config.skills, config.episodes, config.seed), data, config)
        if args.ckpt:  # fail now, not in every worker, when the runtime policy is missing
            try:
                import_module("pivot_r.evaluation.policy")
            except ImportError as e:
                raise ValueError(f"--ckpt needs pivot_r.evaluation.policy.PolicyRunner, which cannot be imported: {e}") from None
    except (ValueError, EvaluationError, DatasetError) as e:
        if args.ckpt and _is_checkpoint_error(e):  # a damaged or foreign file, not a usage error: one line, exit 1
            print(f"evaluate: {e}", file=sys.stderr)
            return 1
        p.error(str(e))
    for sig in (signal.SIGINT, signal.SIGTERM):  # explicit: a process started in the background ignores SIGINT
        signal.signal(sig, interrupt)
    try:
        summary = evaluate(factory, args.out, config, command=command, force=args.force, **kwargs)
    except BaseException as e:  # evaluate() has stopped its workers whatever ended it
        if interrupted() or isinstance(e, KeyboardInterrupt):
            print(f"interrupted: finished episodes are in {Path(args.out) / LOG_NAME}; run the same command "
                  "again to resume", file=sys.stderr)
            return 130
        if isinstance(e, (EvaluationError, ValueError, OSError)):  # a damaged log, a folder removed under the run
            print(f"evaluate: {one_line(e)}", file=sys.stderr)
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
