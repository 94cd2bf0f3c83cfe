"""On-policy agreement with the expert: where, along its own rollout, does a policy stop acting like the expert?

    python -m pivot_r.experiments.agreement --ckpt data/checkpoints/cpu/pivot_r/last.pt --levels 1 --skills pick --episodes 4

Behaviour cloning learns from the states the expert visits; in closed loop a policy visits its own, and small
errors take it where no demonstration went. This follows a policy's rollout and, at every state it reaches,
asks the scripted expert (privileged: it reads the simulator) what it would do there, as DAgger's labeller
would. Per step it compares the translation's direction (cosine of the xyz parts), its size (mean |policy -
expert| over xyz) and the gripper command (open or closed), and marks where the primitive plan stood.

Small angles matter: a heading 8 degrees off (cosine 0.99) held over an 18-step crossing at 2 cm a step leaves the
hand 5 cm from where the expert would put it, more than the grasp allows. So the summary also gives the median
heading error, in degrees, over the first primitive's comparable steps before the divergence: how well the policy
aims while it still tracks the expert on the travel to the first object.

An episode's `diverged_at` is the first step of the first run of `run` steps whose cosine is below
`min_cos` (steps where the expert barely moves are skipped: a direction is undefined there). A policy that
tracks the expert while it crosses the table and loses it on the final approach shows a late divergence during
the plan's first primitive; one that closes its fingers before reaching the object shows gripper disagreement
there.

The policy is given the simulator's current primitive (the `oracle` parser), as in the main table. Episodes use
the evaluation's held-out seeds and phrasings (`pivot_r.evaluation.evaluate.make_episode_jobs`); `--phrasing train` plays the
same scenes with the training templates, to tell what the held-out wording changes.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pivot_r.core.io import write_json
from pivot_r.core.command import recorded_command
from pivot_r.evaluation.checkpoints import checkpoint_policy
from pivot_r.evaluation.episodes import DEFAULT_SEED, PHRASING, make_episode_jobs
from pivot_r.expert.policy import ExpertPolicy
from pivot_r.sim.skills import LEVELS, SKILLS


@dataclass(frozen=True)
class AgreementConfig:
    min_cos: float = 0.5        # a step "disagrees" in direction below this cosine
    run: int = 3                # ... and divergence needs this many disagreeing steps in a row
    min_expert_move: float = 0.05   # |expert xyz| below this (1 mm a step at 10 Hz): no direction to compare


def compare(policy_action, expert_action, cfg: AgreementConfig = AgreementConfig()) -> dict:
    """One step's agreement: cosine of the xyz parts (None when the expert barely moves), mean |difference| over
    xyz, and whether both command the gripper the same way (the sign of the 7th number)."""
    a, e = np.asarray(policy_action, np.float64), np.asarray(expert_action, np.float64)
    ne = np.linalg.norm(e[:3])
    cos = None if ne < cfg.min_expert_move else float(a[:3] @ e[:3] / (ne * max(np.linalg.norm(a[:3]), 1e-9)))
    return {"cos_xyz": cos, "l1_xyz": float(np.abs(a[:3] - e[:3]).mean()), "gripper_agrees": bool((a[6] > 0) == (e[6] > 0))}


def divergence(steps: list[dict], cfg: AgreementConfig = AgreementConfig()) -> int | None:
    """The first step of the first `cfg.run` consecutive comparable steps with cosine < cfg.min_cos, or None."""
    streak = []
    for t, s in enumerate(steps):
        if s["cos_xyz"] is None:
            continue
        streak = streak + [t] if s["cos_xyz"] < cfg.min_cos else []
        if len(streak) >= cfg.run:
            return streak[0]
    return None


def follow(policy, env, job, cfg: AgreementConfig = AgreementConfig(), phrasing: str = PHRASING) -> dict:
    """Roll `policy` out for one evaluation job and compare it with the expert at every state it reaches."""
    expert = ExpertPolicy()
    expert.attach(env)
    obs, info = env.reset(seed=job.seed, options={"level": job.level, "skill": job.skill, "phrasing": phrasing})
    policy.reset()
    expert.reset()
    steps, done = [], False
    while not done:
        text = info["primitive"].text
        action = policy.act(obs, info["instruction"], text)
        steps.append({"primitive": int(info["primitive_index"]),
                      **compare(action, expert.act(obs, info["instruction"], text), cfg)})
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    at = divergence(steps, cfg)
    return {"key": job.key, "level": job.level, "skill": job.skill, "seed": job.seed,
            "instruction": info["instruction"], "success": bool(info["success"]), "steps": len(steps),
            "plan": [p.text for p in info["plan"]], "diverged_at": at,
            "primitive_at_divergence": None if at is None else steps[at]["primitive"],
            "gripper_agreement": round(float(np.mean([s["gripper_agrees"] for s in steps])), 3), "per_step": steps}


def agreement(policy_factory: Callable, levels=(1,), skills=SKILLS, episodes: int = 8, seed: int = DEFAULT_SEED,
              image_size: int = 224, control_hz: float = 10.0, cfg: AgreementConfig = AgreementConfig(),
              phrasing: str = PHRASING) -> list[dict]:
    """`follow` over the evaluation's jobs (`episodes` per level, skills round robin), in this process."""
    from pivot_r.sim.env import MiniWaveEnv

    env = MiniWaveEnv(image_size=image_size, control_hz=control_hz, phrasing=phrasing)
    policy = policy_factory()
    if getattr(policy, "privileged", False):
        policy.attach(env)  # a privileged policy reads the simulator, as in evaluate
    try:
        return [follow(policy, env, job, cfg, phrasing) for job in make_episode_jobs(levels, list(skills), episodes, seed)]
    finally:
        env.close()


def summarize(records: list[dict]) -> dict:
    """Per skill: episodes, successes, how many diverged, the median divergence step, the share of steps before
    it whose direction agreed, and the gripper agreement."""
    out = {}
    for skill in dict.fromkeys(r["skill"] for r in records):
        rs = [r for r in records if r["skill"] == skill]
        at = [r["diverged_at"] for r in rs if r["diverged_at"] is not None]
        before = [s["cos_xyz"] >= 0.5 for r in rs for s in r["per_step"][:r["diverged_at"] or r["steps"]]
                  if s["cos_xyz"] is not None]
        first = [s["cos_xyz"] for r in rs for s in r["per_step"][:r["diverged_at"] or r["steps"]]
                 if s["primitive"] == 0 and s["cos_xyz"] is not None]
        heading = np.degrees(np.arccos(np.clip(first, -1.0, 1.0))) if first else None
        out[skill] = {"episodes": len(rs), "successes": sum(r["success"] for r in rs), "diverged": len(at),
                      "median_diverged_at": float(np.median(at)) if at else None,
                      "agree_before_divergence": round(float(np.mean(before)), 3) if before else None,
                      "first_primitive_heading_deg": None if heading is None else round(float(np.median(heading)), 1),
                      "gripper_agreement": round(float(np.mean([r["gripper_agreement"] for r in rs])), 3)}
    return out


def format_summary(summary: dict) -> str:
    lines = [f"{'skill':12s} {'success':>8s} {'diverged':>9s} {'at step':>8s} {'agree before':>13s} {'gripper':>8s} "
             f"{'heading error':>14s}"]
    for skill, s in summary.items():
        at = "-" if s["median_diverged_at"] is None else f"{s['median_diverged_at']:.0f}"
        before = "-" if s["agree_before_divergence"] is None else f"{100 * s['agree_before_divergence']:.0f}%"
        heading = "-" if s["first_primitive_heading_deg"] is None else f"{s['first_primitive_heading_deg']:.1f} deg"
        lines.append(f"{skill:12s} {s['successes']:>3d}/{s['episodes']:<4d} {s['diverged']:>4d}/{s['episodes']:<4d} "
                     f"{at:>8s} {before:>13s} {100 * s['gripper_agreement']:>7.0f}% {heading:>14s}")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.agreement", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--ckpt", required=True, help="a training checkpoint (data/checkpoints/<run>/last.pt)")
    p.add_argument("--levels", type=int, nargs="+", default=[1], choices=LEVELS)
    p.add_argument("--skills", nargs="+", default=list(SKILLS), choices=SKILLS)
    p.add_argument("--episodes", type=int, default=8, help="per level, skills round robin")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--phrasing", default=PHRASING, choices=["train", "test"],
                   help="instruction templates (default: the held-out ones, as in evaluation)")
    p.add_argument("--out", type=Path, help="also write the records and the summary here (JSON)")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    import torch

    torch.set_num_threads(1)  # a small policy, one frame at a time (evaluate does the same)
    factory, kwargs, _ = checkpoint_policy(args.ckpt)
    records = agreement(factory, args.levels, args.skills, args.episodes, args.seed, kwargs["image_size"],
                        kwargs["control_hz"], phrasing=args.phrasing)
    summary = summarize(records)
    print(format_summary(summary))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        command = recorded_command("pivot_r.experiments.agreement", argv)
        write_json(args.out, {"command": command,
                                        "summary": summary, "episodes": records})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
