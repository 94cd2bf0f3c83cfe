"""Damped-least-squares differential IK on the `grip` site, and the rotation helpers it needs.

The policy acts in end-effector space; the Panda is driven by joint position servos. Each control step
the env moves a target pose by the action and solves for joint targets here: a few DLS iterations on a
scratch MjData (so the simulated state is never touched), with a null-space pull toward the home
posture so the redundant 7th degree of freedom does not drift over long episodes.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

# Reference "gripper pointing down" orientation of the grip site (columns = site axes in world):
# fingers along world -z, finger-closing axis along world -y. State angles are relative to it,
# so (roll, pitch, yaw) = 0 is the canonical top-down grasp pose.
R_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def rot_xyz(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """World-frame rotation Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def euler_xyz(rot: np.ndarray) -> np.ndarray:
    """Inverse of `rot_xyz`: (roll, pitch, yaw) of a rotation matrix."""
    pitch = np.arcsin(np.clip(-rot[2, 0], -1.0, 1.0))
    roll = np.arctan2(rot[2, 1], rot[2, 2])
    yaw = np.arctan2(rot[1, 0], rot[0, 0])
    return np.array([roll, pitch, yaw])


def site_pose_rpy(rot_world: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of a site orientation relative to `R_DOWN`."""
    return euler_xyz(rot_world @ R_DOWN.T)


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) that rotates `current` onto `target`."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).ravel())
    err = np.zeros(3)
    mujoco.mju_quat2Vel(err, quat, 1.0)
    return err


@dataclass(frozen=True)
class IKConfig:
    iterations: int = 6        # DLS iterations per control step (the target moves <= 2 cm a step)
    damping: float = 0.03      # lambda: keeps steps bounded near singularities
    rot_weight: float = 0.5    # metres per radian when mixing position and orientation error
    nullspace_gain: float = 0.1  # pull toward home posture inside the Jacobian's null space, per iteration at
                                 # 10 Hz; scaled by dt so the pull per second is the same at any control rate
    max_dq: float = 0.2        # rad per iteration


class DifferentialIK:
    def __init__(self, model: mujoco.MjModel, site: str, arm_qpos_adr: np.ndarray, arm_dof_adr: np.ndarray,
                 q_home: np.ndarray, cfg: IKConfig = IKConfig(), dt: float = 0.1):
        self.model, self.cfg = model, cfg
        self.nullspace_gain = cfg.nullspace_gain * dt / 0.1
        self.site_id = model.site(site).id
        self.qadr, self.dadr = np.asarray(arm_qpos_adr), np.asarray(arm_dof_adr)
        self.q_home = np.asarray(q_home, dtype=float)
        jr = model.jnt_range[[model.dof_jntid[d] for d in self.dadr]]
        self.q_low, self.q_high = jr[:, 0] + 1e-3, jr[:, 1] - 1e-3
        self.scratch = mujoco.MjData(model)
        self._jp = np.zeros((3, model.nv))
        self._jr = np.zeros((3, model.nv))

    def forward(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site position and rotation for arm joints `q_arm` (other joints as in the scratch data)."""
        d = self.scratch
        d.qpos[self.qadr] = q_arm
        mujoco.mj_kinematics(self.model, d)
        return d.site_xpos[self.site_id].copy(), d.site_xmat[self.site_id].reshape(3, 3).copy()

    def solve(self, q_start: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Arm joint targets that bring the site to (pos, rot), starting the iteration from q_start."""
        cfg, q = self.cfg, np.array(q_start, dtype=float)
        for _ in range(cfg.iterations):
            p, r = self.forward(q)
            err = np.concatenate([pos - p, cfg.rot_weight * rotation_error(r, rot)])
            mujoco.mj_comPos(self.model, self.scratch)  # Jacobians need com-based quantities
            mujoco.mj_jacSite(self.model, self.scratch, self._jp, self._jr, self.site_id)
            jac = np.vstack([self._jp[:, self.dadr], cfg.rot_weight * self._jr[:, self.dadr]])
            jjt = jac @ jac.T + cfg.damping ** 2 * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, err)
            null = np.eye(len(q)) - jac.T @ np.linalg.solve(jjt, jac)
            dq += null @ (self.nullspace_gain * (self.q_home - q))
            q = np.clip(q + np.clip(dq, -cfg.max_dq, cfg.max_dq), self.q_low, self.q_high)
        return q
