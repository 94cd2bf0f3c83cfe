"""How well a primitive parser reads MiniWave: `python -m pivot_r.parse --parser grounded --levels 1 2 3 4`.

Two measurements per level, both on held-out instructions (`phrasing="test"` templates) in scenes from seeds
that no dataset of this project is collected on:

  * skill and target accuracy: the parser's first answer of an episode names a skill and a target; they are
    compared with the task the env drew (`info["skill"]`, `info["target"]`). An answer of "no matching object"
    counts as wrong (every task here has a target);
  * primitive accuracy: the expert acts in closed loop, the parser is asked at every step (or every
    `--every` steps) which primitive should run now, and its answer is compared with the simulator's own
    progress (`info["primitive"]`, privileged ground truth).

Latency is the wall time of each parser call on this machine (p50 / p95). Results merge into
`data/results/parsing.json` under the parser's name, so each parser can be measured by its own command.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, OutputError, check_output_file
from pivot_r.inputs.maps import MapsError
from pivot_r.sim.seeds import episode_seed
from pivot_r.core.config import RESULTS_DIR, smoke_or
from pivot_r.sim import skills as skill_registry

# Seeds of measurement scenes: a base no collection uses (datasets are collected with small --seed values).
SEED_BASE = 900_000


@dataclass
class ParseEvalConfig:
    levels: tuple[int, ...] = (1, 2, 3, 4)
    episodes: int = smoke_or(104, 8)   # instructions per level (a multiple of the 8 skills keeps skills even)
    rollouts: int = smoke_or(16, 2)    # expert rollouts per level for primitive accuracy (skills in turn)
    every: int = 1                     # ask the parser every this many steps of a rollout
    seed: int = 0
    variation: str = "seen"
    control_hz: float = 10.0


def _same(a, b) -> bool:
    return a is not None and b is not None and (a.name, a.target, a.direction) == (b.name, b.target, b.direction)


def _episode(level: int, k: int, seed: int) -> tuple[str, int]:
    skill = skill_registry.SKILLS[k % len(skill_registry.SKILLS)]
    return skill, episode_seed(SEED_BASE + seed, level, skill, k)


def _timed(parser, observation, latencies: list[float]):
    t0 = time.perf_counter()
    out = parser(observation)
    latencies.append(1e3 * (time.perf_counter() - t0))
    return out


def instruction_accuracy(parser, env, level: int, cfg: ParseEvalConfig, latencies: list[float],
                         progress=None) -> dict:
    """Skill and target of the parser's first answer, over `cfg.episodes` held-out instructions."""
    from pivot_r.vlm.base import observe

    skill_ok = target_ok = 0
    examples = []
    for k in range(cfg.episodes):
        skill, seed = _episode(level, k, cfg.seed)
        obs, info = env.reset(seed=seed, options={"level": level, "skill": skill, "phrasing": "test",
                                                  "variation": cfg.variation})
        parser.reset()
        answer = _timed(parser, observe(parser, obs, info), latencies)  # info only for a privileged class
        task = answer.task
        s_ok = task is not None and task.skill == info["skill"]
        t_ok = task is not None and task.target == info["target"]
        skill_ok += s_ok
        target_ok += t_ok
        if not (s_ok and t_ok) and len(examples) < 5:
            examples.append({"instruction": info["instruction"], "skill": info["skill"], "target": info["target"],
                             "parsed": None if task is None else [task.skill, task.target], "note": answer.note})
        if progress is not None:
            progress.update()
    n = cfg.episodes
    return {"skill_acc": 100 * skill_ok / n, "target_acc": 100 * target_ok / n, "n": n, "errors": examples}


def primitive_accuracy(parser, env, level: int, cfg: ParseEvalConfig, latencies: list[float],
                       progress=None) -> dict:
    """Share of expert-rollout steps on which the parser's current primitive is the simulator's."""
    from pivot_r.expert.demonstrator import Expert
    from pivot_r.vlm.base import observe

    right = asked = 0
    for k in range(cfg.rollouts):
        skill, seed = _episode(level, 10_000 + k, cfg.seed)
        obs, info = env.reset(seed=seed, options={"level": level, "skill": skill, "phrasing": "test",
                                                  "variation": cfg.variation})
        parser.reset()
        expert = Expert(env)
        expert.reset()
        history, done, step = [], False, 0
        while not done:
            if step % cfg.every == 0:
                answer = _timed(parser, observe(parser, obs, info, history), latencies)
                right += _same(answer.primitive, info["primitive"])
                asked += 1
            history.append(obs["state"])
            obs, _, terminated, truncated, info = env.step(expert.act()[0])
            done, step = terminated or truncated, step + 1
        if progress is not None:
            progress.update()
    return {"primitive_acc": 100 * right / max(asked, 1), "primitive_steps": asked}


def measure(parser_name: str, cfg: ParseEvalConfig, progress: bool = True, **parser_kwargs) -> dict:
    """One parser's entry of parsing.json (`progress=False`: no progress bar, e.g. in a notebook)."""
    from pivot_r.sim.env import MiniWaveEnv
    from pivot_r.vlm import make_parser

    parser = make_parser(parser_name, **parser_kwargs)
    env = MiniWaveEnv(control_hz=cfg.control_hz)
    latencies: list[float] = []
    levels = {}
    total = len(cfg.levels) * (cfg.episodes + cfg.rollouts)
    with tqdm(total=total, desc=f"parse {parser_name}", unit="episode", disable=not progress) as bar:
        for level in cfg.levels:
            row = instruction_accuracy(parser, env, level, cfg, latencies, bar)
            row.update(primitive_accuracy(parser, env, level, cfg, latencies, bar))
            levels[str(level)] = row
    env.close()
    return {"privileged": bool(parser.privileged or parser.received_info), "levels": levels,
            # what it reads, and whether any of it is derived from simulator state (docs/design.md §15)
            "reads": [{"name": n, "source": src, "privileged": p} for n, src, p in parser.reads],
            "latency_ms": {"p50": float(np.percentile(latencies, 50)), "p95": float(np.percentile(latencies, 95)),
                           "calls": len(latencies)},
            "failures": parser.failures, "calls": parser.calls,
            "config": {"episodes_per_level": cfg.episodes, "rollouts_per_level": cfg.rollouts, "every": cfg.every,
                       "seed": cfg.seed, "seed_base": SEED_BASE, "variation": cfg.variation,
                       "control_hz": cfg.control_hz, "phrasing": "test"}}


def read_results(out: Path, force: bool = False) -> dict:
    """The parsing.json at `out` that this measurement merges its entry into: {} when there is none (or with
    `force`). Checked before any work, so a file that is not a parsing result is refused (OutputError) at once: a
    JSON list, another tool's JSON (which would gain a "parsers" key), a damaged file."""
    check_output_file(out, "--out", force=True, suffixes=(".json",))  # the folder can be written; a merge is allowed
    if force or not out.exists():
        return {}
    try:
        old = json.loads(out.read_text())
    except (OSError, ValueError) as e:
        raise OutputError(f"--out {out} cannot be read as JSON ({e}): pass --force to replace it, or choose "
                          "another --out") from None
    if not (isinstance(old, dict) and isinstance(old.get("parsers", {}), dict) and ("parsers" in old or not old)):
        raise OutputError(f"--out {out} is not a parsing result (a JSON object with a \"parsers\" entry), so this "
                          "parser's entry is not merged into it: pass --force to replace it, or choose another --out")
    return old


def main(argv=None) -> int:
    from pivot_r.vlm import PARSERS

    d = ParseEvalConfig()
    p = ArgumentParser(prog="python -m pivot_r.parse", description=__doc__.split("\n\n")[0])
    p.add_argument("--parser", required=True, choices=sorted(PARSERS))
    p.add_argument("--levels", type=int, nargs="+", default=list(d.levels), choices=skill_registry.LEVELS)
    p.add_argument("--episodes", type=int, default=d.episodes, help="held-out instructions per level")
    p.add_argument("--rollouts", type=int, default=d.rollouts, help="expert rollouts per level (primitive accuracy)")
    p.add_argument("--every", type=int, default=d.every, help="ask the parser every N steps of a rollout")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--variation", default=d.variation)
    p.add_argument("--control-hz", type=float, default=d.control_hz)
    p.add_argument("--model-dir", default=None, help="hf-vlm: a local transformers VLM directory")
    p.add_argument("--encoder", default=None, help="perceived: the frozen image encoder (default: simclip)")
    p.add_argument("--maps", default=None, help="perceived: its localiser maps (default: beside its checkpoint)")
    p.add_argument("--out", default=str(RESULTS_DIR / "parsing.json"),
                   help="results file; this parser's entry is replaced, other parsers' entries are kept")
    p.add_argument("--force", action="store_true",
                   help="replace an --out that is not a parsing result (another tool's JSON), instead of refusing it")
    args = p.parse_args(argv)
    if min(args.episodes, args.rollouts, args.every) < 1 or args.seed < 0:
        p.error("--episodes, --rollouts and --every must be >= 1 and --seed >= 0")
    if args.parser == "hf-vlm" and not args.model_dir:
        p.error("--parser hf-vlm needs --model-dir (a local transformers vision-language model directory)")
    if (args.encoder or args.maps) and args.parser != "perceived":
        p.error("--encoder and --maps are the perceived parser's")
    if args.model_dir and not Path(args.model_dir).is_dir():
        p.error(f"--model-dir {args.model_dir}: no such directory")
    if len(set(args.levels)) != len(args.levels):
        p.error(f"--levels names a level more than once: {' '.join(map(str, args.levels))}")
    from pivot_r.sim.env import EnvConfig
    from pivot_r.sim.tasks import get_variation

    try:  # the env's own rules, so a bad value fails now, not when the env is built
        get_variation(args.variation)
        try:
            EnvConfig(control_hz=args.control_hz)
        except ValueError as e:
            raise ValueError(f"--control-hz: {e}") from None
        out = Path(args.out)
        if out.is_dir():
            raise OutputError(f"--out {out} is a directory; name a .json file")
        old = read_results(out, args.force)  # read first: a file that is no parsing result fails before the work
    except ValueError as e:
        p.error(str(e))
    cfg = ParseEvalConfig(tuple(args.levels), args.episodes, args.rollouts, args.every, args.seed, args.variation,
                          args.control_hz)
    kwargs = {k: v for k, v in (("model_dir", args.model_dir), ("encoder", args.encoder), ("maps", args.maps)) if v}
    try:
        entry = measure(args.parser, cfg, **kwargs)
    except (MapsError, FileNotFoundError) as e:  # the perceived parser's encoder or maps are not there yet
        p.error(str(e))
    entry["command"] = recorded_command("pivot_r.parse", argv)
    old.setdefault("parsers", {})[args.parser] = entry
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, old)
    for level, r in entry["levels"].items():
        print(f"{args.parser} level {level}: skill {r['skill_acc']:5.1f} %  target {r['target_acc']:5.1f} %  "
              f"(n={r['n']})  primitive {r['primitive_acc']:5.1f} % of {r['primitive_steps']} steps")
    lat = entry["latency_ms"]
    print(f"{args.parser} latency per call: p50 {lat['p50']:.1f} ms, p95 {lat['p95']:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
