"""Feature distances along held-out demos: is the predicted waypoint closer to the true one than the present is?

For each frame t of the validation demos, in the layer-normalised token space the scene module predicts in:

    D1_t = ||F_O_t  - F_M_t||    the current observation O_t against the true waypoint frame M_t
    D2_t = ||F_M'_t - F_M_t||    PIVOT-R's predicted waypoint feature F_M'_t against the same M_t

each the root mean square over the 49 tokens' channels (so both read as a distance per number), against the
normalised task progress t / (T - 1). D1 is what a model that predicted "no change" would be off by; a scene module
that has learned something keeps D2 below D1, most of all where the next waypoint is far away (early in each
primitive). The paper draws the same two curves (its feature-distance figure); here they come from our checkpoints.

    python -m pivot_r.analysis --ckpt data/checkpoints/cpu/pivot_r/last.pt --out data/results/feature_distance.json

M_t follows the checkpoint's own waypoint policy (pac+rsc for PIVOT-R, next for the `next` variant), as it was
trained to predict. The expert demos' M_t are the dataset's labels, from the simulator's progress when the demos were
collected: training labels, not an input at test time.

Along the policy's own rollouts (`policy_distances`, `--rollouts N`) there are no labels, so M_t is labelled after
the episode, by the same rule (`waypoints.label`) applied to the rollout's states and to the primitive the
simulator's progress tracker said was in progress at each step. That tracker is privileged, and so is the oracle
parser that drives the rollout: both serve the measurement, and neither is a claim about a deployable policy.
In a failed rollout the steps after the last completed primitive have the episode's last frame as their M_t.

    python -m pivot_r.analysis --ckpt data/checkpoints/cpu/pivot_r/last.pt --rollouts 10 --out ...
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser


def rms(a, b) -> np.ndarray:
    """Per-sample root mean square of a - b over every axis but the first."""
    d = (a - b).reshape(len(a), -1)
    return np.sqrt((d * d).mean(axis=1))


def expert_distances(ckpt: str | Path, dataset: str | Path | None = None, demos: int | None = None,
                     stride: int = 1, batch_size: int = 64, progress: bool = True) -> pd.DataFrame:
    """D1 and D2 at every `stride`-th frame of the first `demos` validation demos of the checkpoint's dataset
    (or `dataset`): one row per frame with demo, skill, level, t, T and progress."""
    import torch
    from tqdm.auto import tqdm

    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.inputs.maps import EncodedFrames
    from pivot_r.models.base import frozen
    from pivot_r.encoders.cache import default_path, open_cache
    from pivot_r.training.samples import WaypointDataset
    from pivot_r.training.train import collate

    runner = PolicyRunner.from_checkpoint(ckpt)
    model, cfg = runner.model, runner.model.cfg
    if not hasattr(model, "predict_waypoint"):
        raise ValueError(f"{ckpt}: a {runner.info.get('model')} checkpoint predicts no waypoint (D2 needs PIVOT-R)")
    path = Path(dataset or runner.info["dataset"]["path"])
    cached = default_path(path, runner.image_encoder)  # the training run's feature cache, when it is here
    frames = open_cache(path, runner.image_encoder, progress=False) if cached.is_file() else \
        EncodedFrames(path, runner.image_encoder)
    data = WaypointDataset(path, runner.info.get("waypoints") or "pac+rsc", cfg.history, "valid", frames)
    if not data.meta:
        raise ValueError(f"{path} has no validation demos to measure on")
    names = list(data.meta)[:demos] if demos else list(data.meta)
    keep = set(names)
    index = [i for i, (name, t) in enumerate(data.index) if name in keep and t % stride == 0]
    lengths = {name: len(data.meta[name]["primitive"]) for name in names}
    prompts = runner.prompts
    rows = []
    model.eval()
    with torch.inference_mode():
        for start in tqdm(range(0, len(index), batch_size), desc="feature distance", unit="batch", disable=not progress):
            items = [data[i] for i in index[start:start + batch_size]]
            batch = collate(items, prompts)
            predicted = model.predict_waypoint(batch).numpy()
            now = frozen(batch["obs_tokens"][:, -1], cfg).numpy()
            truth = frozen(batch["waypoint_tokens"], cfg).numpy()
            for it, d1, d2 in zip(items, rms(now, truth), rms(predicted, truth)):
                T = lengths[it["demo"]]
                rows.append({"demo": it["demo"], "skill": it["skill"], "level": it["level"], "t": it["t"], "T": T,
                             "progress": it["t"] / max(T - 1, 1), "waypoint": it["waypoint_index"],
                             "D1": float(d1), "D2": float(d2)})
    return pd.DataFrame(rows)


def policy_distances(ckpt: str | Path, levels=(1, 2, 3, 4), episodes: int = 10, seed: int | None = None,
                     progress: bool = True) -> pd.DataFrame:
    """D1 and D2 along `episodes` closed-loop rollouts per level (the `dev` seeds, the test phrasing), one row per
    step with the columns of `expert_distances` and the episode's success. M_t is labelled after each episode
    from its states and the simulator's progress (privileged: see the module docstring)."""
    import torch
    from tqdm.auto import tqdm

    from pivot_r.dataset.waypoints import label
    from pivot_r.evaluation.checkpoints import checkpoint_policy
    from pivot_r.evaluation.episodes import PHRASING, make_episode_jobs
    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.models.base import frozen
    from pivot_r.sim.env import MiniWaveEnv
    from pivot_r.sim.seeds import DEV_SEED_BASE
    from pivot_r.sim.skills import SKILLS

    _, kwargs, _ = checkpoint_policy(ckpt)  # the image size and control rate of its training data
    runner = PolicyRunner.from_checkpoint(ckpt)
    if not runner.has_scene_module:
        raise ValueError(f"{ckpt}: a {runner.info.get('model')} checkpoint predicts no waypoint (D2 needs PIVOT-R)")
    cfg, policy = runner.model.cfg, runner.info.get("waypoints") or "pac+rsc"
    env = MiniWaveEnv(image_size=kwargs["image_size"], control_hz=kwargs["control_hz"], phrasing=PHRASING)
    jobs = make_episode_jobs(levels, SKILLS, episodes, DEV_SEED_BASE if seed is None else seed)
    rows = []
    try:
        for job in tqdm(jobs, desc="policy rollouts", unit="episode", disable=not progress):
            obs, info = env.reset(seed=job.seed, options={"level": job.level, "skill": job.skill,
                                                          "phrasing": PHRASING})
            runner.reset()
            now, predicted, primitive, states, done = [], [], [], [obs["state"]], False
            while not done:
                text, instruction = info["primitive"].text, info["instruction"]
                if runner.privileged:
                    obs = {**obs, "target_offset": runner.target_offset(text)}
                runner.observe(obs)
                batch = runner.batch(instruction, text)
                feature = runner.predict_waypoint(instruction, text, batch)
                action = runner.predict_action(instruction, text, waypoint_feature=feature)
                now.append(frozen(batch["obs_tokens"][:, -1], cfg)[0])
                predicted.append(feature[0])
                primitive.append(info["primitive_index"])
                obs, _, terminated, truncated, info = env.step(action)
                states.append(obs["state"])
                done = terminated or truncated
            runner.observe(obs)  # the last frame: a waypoint of every rollout
            with torch.no_grad():
                frames = torch.stack(now + [frozen(runner.history_now()[0][-1:], cfg)[0]]).numpy()
            T = len(primitive)
            m = label(policy, np.asarray(primitive), np.asarray(states), env.dt)
            d1, d2 = rms(frames[:T], frames[m]), rms(torch.stack(predicted).numpy(), frames[m])
            rows += [{"demo": job.key, "skill": job.skill, "level": job.level, "t": t, "T": T,
                      "progress": t / max(T - 1, 1), "waypoint": int(m[t]), "D1": float(d1[t]), "D2": float(d2[t]),
                      "success": bool(info["success"])} for t in range(T)]
    finally:
        env.close()
    return pd.DataFrame(rows)


def summarise(frame: pd.DataFrame) -> dict:
    """Means and variances of D1 and D2, overall and per skill, and how often the prediction is the closer."""
    def stats(g: pd.DataFrame) -> dict:
        return {"frames": int(len(g)), "D1_mean": round(float(g["D1"].mean()), 4),
                "D2_mean": round(float(g["D2"].mean()), 4), "D1_var": round(float(g["D1"].var(ddof=0)), 5),
                "D2_var": round(float(g["D2"].var(ddof=0)), 5),
                "D2_below_D1": round(float((g["D2"] < g["D1"]).mean()), 3)}

    return {"all": stats(frame), "per_skill": {s: stats(g) for s, g in frame.groupby("skill")}}


def read(path: str | Path) -> dict[str, pd.DataFrame]:
    """A written analysis (`--out`) as frames: "expert demos", and "policy rollouts" when it was measured."""
    doc = json.loads(Path(path).read_text())
    out = {"expert demos": pd.DataFrame(doc["frames"])}
    if "rollouts" in doc:
        out["policy rollouts"] = pd.DataFrame(doc["rollouts"]["frames"])
    return out


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.analysis", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a PIVOT-R training checkpoint (last.pt)")
    p.add_argument("--dataset", default=None, help="default: the dataset the checkpoint was trained on")
    p.add_argument("--demos", type=int, default=None, help="the first N validation demos (default: all)")
    p.add_argument("--stride", type=int, default=1, help="every N-th frame")
    p.add_argument("--rollouts", type=int, default=0,
                   help="also N closed-loop rollouts per level on the dev seeds (oracle parser: privileged)")
    p.add_argument("--out", required=True, help="a .json file: the summary and every frame's D1, D2 and progress")
    args = p.parse_args(argv)
    if args.stride < 1 or (args.demos is not None and args.demos < 1) or args.rollouts < 0:
        p.error("--stride and --demos must be >= 1, --rollouts >= 0")
    if not Path(args.ckpt).is_file():
        p.error(f"--ckpt {args.ckpt}: no such file")
    t0 = time.perf_counter()
    try:
        frame = expert_distances(args.ckpt, args.dataset, args.demos, args.stride)
        rollouts = policy_distances(args.ckpt, episodes=args.rollouts) if args.rollouts else None
    except ValueError as e:
        p.error(str(e))
    doc = {"command": recorded_command("pivot_r.analysis", argv), "ckpt": str(args.ckpt),
           "runtime_s": round(time.perf_counter() - t0, 1), **summarise(frame), "frames": _columns(frame)}
    if rollouts is not None:
        doc["rollouts"] = {"episodes_per_level": args.rollouts, "seeds": "dev", "privileged": "oracle parser, labels",
                           **summarise(rollouts), "frames": _columns(rollouts, ("success",))}
    write_json(args.out, doc)
    for name, s in (("expert demos", doc["all"]), ("policy rollouts", doc.get("rollouts", {}).get("all"))):
        if s:
            print(f"{name}: {s['frames']} frames, D1 {s['D1_mean']:.3f}, D2 {s['D2_mean']:.3f}; the prediction is "
                  f"closer on {100 * s['D2_below_D1']:.0f} % of frames")
    print(f"-> {args.out}")
    return 0


def _columns(frame: pd.DataFrame, extra: tuple[str, ...] = ()) -> dict:
    """The per-frame columns a plot needs, floats rounded."""
    return {c: [round(v, 4) if isinstance(v, float) and math.isfinite(v) else v for v in frame[c].tolist()]
            for c in ("skill", "progress", "D1", "D2", *extra)}


if __name__ == "__main__":
    raise SystemExit(main())
