"""One closed-loop episode: the parser names the current primitive, the policy acts, the env steps; policy,
simulator and parser time are measured apart (the sync executor, docs/design.md §11).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from pivot_r.evaluation.episodes import EpisodeJob
from pivot_r.sim import progress

TIMING_KEYS = ("policy", "sim", "parser")


# ------------------------------------------------------------------------------------ running episodes
STILL_M = 0.001  # a hand that moves less than this in a step stands still (episode records' still_steps)


def _ms(seconds: float) -> float:
    return round(1000.0 * seconds, 3)


class EpisodeRunner:
    """One env, parser and policy, built once per process; `run(job)` plays one episode."""

    def __init__(self, settings: dict):
        from pivot_r.sim.env import MiniWaveEnv
        from pivot_r.vlm.isolated import IsolatedParser

        self.settings = settings
        loosened = {"push_ready_m": settings["push_ready_m"]} if settings.get("push_ready_m") else {}
        self.env = MiniWaveEnv(image_size=settings["image_size"], control_hz=settings["control_hz"],
                               phrasing=settings["phrasing"], **loosened)
        # on a thread of its own: the parser's call stack never holds this runner's frames (its env, its info)
        self.parser = IsolatedParser(settings["parser"], **settings.get("parser_kwargs", {}))
        self.policy = settings["policy_factory"]()
        self.privileged = bool(getattr(self.policy, "privileged", False))
        if self.privileged:
            self.policy.attach(self.env)  # a privileged policy reads the simulator (the expert does)
        self.executor = self._executor(settings) if settings.get("executor", "sync") == "ahe" else None
        threads = settings.get("torch_threads")
        if threads and "torch" in sys.modules:  # workers share the cores: one pool of threads each, not all
            sys.modules["torch"].set_num_threads(threads)

    def _executor(self, settings: dict):
        """AHE on the simulated clock (`pivot_r.evaluation.ahe`): reproducible from the episode's seed."""
        from pivot_r.evaluation.ahe import Rates, SimulatedExecutor
        from pivot_r.evaluation.ahe_policy import PolicyModules

        if not hasattr(self.policy, "history_now"):
            raise ValueError("--executor ahe runs a trained checkpoint's modules; a reference policy has none")
        self.modules = PolicyModules(self.policy, self.parser)
        latency = settings.get("parser_latency_ms")
        return SimulatedExecutor(self.modules, "ahe", Rates(*settings["rates"]), expect=self.modules.expect(),
                                 latency_ms=None if latency is None else {"parser": float(latency)})

    def run(self, job: EpisodeJob, record_qpos: bool = False) -> tuple[dict, list | None]:
        env, parser, policy = self.env, self.parser, self.policy
        start = time.perf_counter()
        obs, info = env.reset(seed=job.seed, options={"level": job.level, "skill": job.skill,
                                                      "phrasing": self.settings["phrasing"],
                                                      "variation": self.settings["variation"]})
        parser.reset()
        policy.reset()  # after the env's reset: a privileged policy reads the new task
        if self.executor is not None:
            self.modules.reset()
            self.executor.reset()
            self.executor.reset_stats()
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
            if self.executor is not None:  # the parser and the scene module run at their own rates inside it
                action = self.executor.step(obs, info)
                t1 = t0
            else:
                try:
                    parse = parser.step(obs, info, history)  # the observation is built there: info only if privileged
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
            # from what the parser was handed (or reached for) this episode, not from its class
            "parser_privileged": parser.privileged_episode,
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
        if self.executor is not None:  # how often each module ran, how old its output was when used, its faults
            report = self.executor.report()
            record["executor"] = {m: {k: s[k] for k in ("calls", "staleness_s_mean", "staleness_s_p95", "faults")}
                                  for m, s in report["modules"].items()}
        return record, qpos

    def close(self) -> None:
        self.parser.close()
        self.env.close()
