"""The privileged target: where the current primitive's target is, relative to the gripper, read from the simulator.

An ablation input, not part of PIVOT-R. A policy trained with `ModelConfig.privileged_target` sees, beside each
state S_t, the vector from the grip site to the target of the primitive active at t (the object's body origin,
or the door's handle), in metres. It answers one question: do the object-relative skills (pick, push, move
near, knock over) fail because the frozen image tokens do not say precisely where the object is? With the
position handed over, a policy that still fails is limited by its learning, not its perception.

Offline, the vector comes from a demo's stored qpos: every catalogue object is always in the MuJoCo model
(parked far away when unused), so forward kinematics on qpos alone places all of them. Online, the runner
reads the live simulator (it is then privileged, as the oracle parser is; `PolicyRunner.attach`).
"""
from __future__ import annotations

import numpy as np

DOOR_TARGETS = ("door", "door handle")  # primitives on the cabinet act at its handle
SCALE_M = 0.1  # the model reads target offsets in units of 10 cm (table-top distances are 0-5 of them)


def target_position(env, target: str) -> np.ndarray:
    """World position (3,) of a primitive's target in the env's current data."""
    if target in DOOR_TARGETS:
        return env.handle_pos()
    return env.object_pose(target)[0]


def target_offset(env, target: str) -> np.ndarray:
    """Target minus grip site (3,) float32, in metres, in the env's current data (the live env's, in evaluation)."""
    return (target_position(env, target) - env.grip_pos()).astype(np.float32)


def kinematics_env():
    """An env to place a stored qpos in: every catalogue object is in its model (no renderer is opened)."""
    from pivot_r.sim.env import MiniWaveEnv

    return MiniWaveEnv()


def demo_targets(env, qpos: np.ndarray, targets: list[str], primitive: np.ndarray, steps) -> tuple[np.ndarray, ...]:
    """World positions and offsets (n, 3) of a stored demo's targets at `steps`: step t's target is that of its
    primitive, `targets[primitive[t]]`, placed by forward kinematics on `qpos[t]` (the state S_t was recorded
    from). The env's data is overwritten."""
    import mujoco  # here, not at the top: the networks import this module for SCALE_M and load no simulator

    steps = np.asarray(steps, np.int64)
    positions = np.empty((len(steps), 3), np.float64)
    offsets = np.empty((len(steps), 3), np.float32)
    for i, t in enumerate(steps):
        env.data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(env.model, env.data)
        positions[i] = target_position(env, targets[int(primitive[t])])
        offsets[i] = positions[i] - env.grip_pos()
    return positions, offsets
