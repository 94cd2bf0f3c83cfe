"""How often the progress checks (`pivot_r.sim.progress`) name the primitive the expert is executing.

`python -m pivot_r.experiments.progress_agreement` runs the expert on every skill and level, and compares, step by
step, the current primitive that the env reports (`info["primitive_index"]`, from the progress checks alone) with
the expert's own label. Writes `data/results/progress_agreement.json`.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR
from pivot_r.core.io import write_json
from pivot_r.sim.seeds import episode_seed
from pivot_r.expert.demonstrator import Expert
from pivot_r.sim import skills
from pivot_r.sim.env import MiniWaveEnv


def expert_rollout(env, seed: int, options: dict) -> tuple[np.ndarray, np.ndarray, dict]:
    """Run the expert; return its labels, the current primitive these checks reported before each of its
    actions, and the last info."""
    _, info = env.reset(seed=seed, options=options)
    expert = Expert(env)
    expert.reset()
    labels, reported, done = [], [], False
    while not done:
        action, index = expert.act()
        labels.append(index)
        reported.append(info["primitive_index"])
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return np.array(labels), np.array(reported), info


def agreement(env, skills_, levels=(1, 2, 3, 4), episodes: int = 3, seed: int = 0) -> dict:
    """How often the current primitive from these checks equals the expert's own label, on successful demos."""
    out = {}
    for skill in skills_:
        agree = steps = demos = 0
        for level in levels:
            for k in range(episodes):
                labels, reported, info = expert_rollout(env, episode_seed(seed, level, skill, k),
                                                        {"skill": skill, "level": level})
                if info["success"]:
                    agree += int((labels == reported).sum())
                    steps += len(labels)
                    demos += 1
        out[skill] = {"agreement": agree / max(steps, 1), "steps": steps, "demos": demos}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.progress_agreement",
                                description="Agreement of the progress checks with the expert's labels.")
    p.add_argument("--episodes", type=int, default=3, help="per skill and level")
    p.add_argument("--control-hz", type=float, nargs="+", default=[10.0, 30.0])
    p.add_argument("--out", default=str(RESULTS_DIR / "progress_agreement.json"))
    args = p.parse_args(argv)
    if args.episodes < 1 or Path(args.out).is_dir():
        p.error("--episodes must be >= 1 and --out must name a file")
    result = {"command": recorded_command("pivot_r.experiments.progress_agreement", argv)}
    for hz in args.control_hz:
        env = MiniWaveEnv(render_obs=False, control_hz=hz)
        rows = agreement(env, skills.SKILLS, episodes=args.episodes)
        env.close()
        pooled = sum(r["agreement"] * r["steps"] for r in rows.values()) / sum(r["steps"] for r in rows.values())
        result[f"{hz:g}hz"] = {"per_skill": rows, "pooled": pooled}
        for skill, r in rows.items():
            print(f"{hz:4g} Hz {skill:11s} {100 * r['agreement']:5.1f} % of {r['steps']} steps ({r['demos']} demos)")
        print(f"{hz:4g} Hz pooled      {100 * pooled:5.1f} %")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
