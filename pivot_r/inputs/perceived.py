"""The perceived target: where the current primitive's target is, read from SimCLIP's keypoint of that object.

The perceived counterpart of `pivot_r.inputs.privileged`, for `ModelConfig.perceived_target`. The privileged
ablation showed that the pushes, *move near* and the knock-over work once the policy knows where the target is
(docs/lab_notebook.md). The position never comes from the simulator; the identity comes from the parser: the target
is the catalogue object the primitive's text names (`target_index`). So with the `oracle` parser this input is
privileged (docs/design.md §15), and with the `perceived` parser it is not. The target's image location (u, v) is
the keypoint SimCLIP's frozen tokens carry for that object (the frame-level channels of every token,
`pivot_r.encoders.simclip`), and a per-object quadratic map,
fitted on the training demos' frames, takes (u, v) to a world position. The gripper's own position is the
proprioceptive state S_t[:3]. Primitives on the door have no keypoint: their offset is zero, and the primitive
text tells the policy so.

The map is a ridge fit of xyz on (1, u, v, u², uv, v²) per object: the camera is fixed and objects stand on the
table, so the image location decides the position almost alone (an affine map of the *true* image location is
0.8 cm off; the learned keypoints add their own error, measured by `fit_on_demos` on the validation demos).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pivot_r.encoders.frames import KEYPOINTS, OBJECTS
from pivot_r.sim.progress import AT_GRASP_M

FEATURES = 6            # 1, u, v, u^2, uv, v^2
MIN_SAMPLES = 20        # an object seen in fewer training frames uses the map pooled over all objects
RIDGE = 1e-4
STRIDE = 3              # every 3rd frame of a demo: neighbouring frames are near-copies


def target_index(primitive_text: str) -> int:
    """The catalogue index of the object a primitive's text ends with ('close to the cola can' -> cola can), or
    -1 (the door, the door handle, no text yet)."""
    for k, name in enumerate(OBJECTS):
        if primitive_text.endswith("the " + name):
            return k
    return -1


def frame_keypoints(tokens: torch.Tensor) -> torch.Tensor:
    """(B, h, 49, D) SimCLIP tokens -> (B, h, 3K): their frame-level channels, the last 3K of every token,
    (u_0, v_0, ..., u_{K-1}, v_{K-1}, in-view_0, ..., in-view_{K-1})."""
    return tokens[:, :, 0, tokens.shape[-1] - 3 * len(KEYPOINTS):].float()


def keypoint_uv(tokens: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(B, h, 49, D) SimCLIP tokens and (B,) object indices (>= 0) -> (B, h, 2) that object's image location."""
    frame = frame_keypoints(tokens)
    cols = 2 * index[:, None] + torch.arange(2, device=tokens.device)[None]               # (B, 2)
    return torch.gather(frame, 2, cols[:, None].expand(-1, frame.shape[1], -1))


def features(uv: torch.Tensor) -> torch.Tensor:
    u, v = uv[..., 0], uv[..., 1]
    return torch.stack([torch.ones_like(u), u, v, u * u, u * v, v * v], -1)


def locate(uv: torch.Tensor, index: torch.Tensor, coef: torch.Tensor) -> torch.Tensor:
    """World positions (..., 3) of objects `index` (...,) >= 0 seen at image locations `uv` (..., n, 2)."""
    return torch.einsum("...nf,...fc->...nc", features(uv), coef[index])


def perceived_offset(tokens: torch.Tensor, index: torch.Tensor, grip: torch.Tensor, coef: torch.Tensor) -> torch.Tensor:
    """Perceived target minus gripper (B, h, 3) in metres; zero where `index` is -1.

    tokens (B, h, 49, D), index (B,) long, grip (B, h, 3) the states' positions, coef (len(OBJECTS), 6, 3)."""
    k = index.clamp(min=0)
    return (locate(keypoint_uv(tokens, k), k, coef) - grip) * (index >= 0)[:, None, None]


def perceived_objects(tokens: torch.Tensor, grip: torch.Tensor, coef: torch.Tensor) -> torch.Tensor:
    """Every catalogue object, perceived: (B, h, len(OBJECTS), 4) = (offset from the gripper in metres, the
    probability that it is in view). The offset is zero where that probability is below one half, so an object
    that is not in the scene adds nothing but its flag.

    The same perception as `perceived_offset` without the choice of target: for a model that reads no primitive
    (`ModelConfig.perceived_objects`), which object matters must come from the instruction."""
    K, n = len(KEYPOINTS), len(OBJECTS)
    frame = frame_keypoints(tokens)
    uv = frame[..., :2 * n].unflatten(-1, (n, 1, 2))                                    # (B, h, n, 1, 2)
    in_view = frame[..., 2 * K:2 * K + n]                                               # (B, h, n)
    xyz = locate(uv, torch.arange(n, device=tokens.device), coef)[..., 0, :]            # (B, h, n, 3)
    offset = (xyz - grip[:, :, None]) * (in_view >= 0.5)[..., None]
    return torch.cat([offset, in_view[..., None]], -1)


def fit(uv: np.ndarray, position: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """Per-object ridge maps (len(OBJECTS), 6, 3) from samples: uv (N, 2), world positions (N, 3), object ids (N,)."""
    x = features(torch.as_tensor(uv, dtype=torch.float64)).numpy()

    def solve(rows):
        a = x[rows]
        return np.linalg.solve(a.T @ a + RIDGE * len(a) * np.eye(FEATURES), a.T @ position[rows])

    pooled = solve(np.ones(len(uv), bool))
    return np.stack([solve(objects == k) if np.sum(objects == k) >= MIN_SAMPLES else pooled
                     for k in range(len(OBJECTS))]).astype(np.float32)


def samples(path: str | Path, names: list[str], frames, stride: int = STRIDE) -> tuple[np.ndarray, ...]:
    """(uv, true world position, object id) of the active primitive's target on every `stride`-th frame of the
    given demos whose primitive names a catalogue object; positions by forward kinematics on the stored qpos."""
    from pivot_r.inputs import privileged
    from pivot_r.dataset.hdf5 import _open, read_demo

    env = privileged.kinematics_env()
    uv, pos, obj = [], [], []
    with _open(Path(path)) as (f, info):
        for name in names:
            d = read_demo(Path(path), f, name, info)
            steps = np.arange(0, d["T"], stride)
            index = np.array([target_index(d["plan"][int(d["primitive"][t])].text) for t in steps], np.int64)
            steps, index = steps[index >= 0], index[index >= 0]
            if not len(steps):
                continue
            tokens = torch.as_tensor(np.asarray(frames.read(name, steps)))[:, None]      # (n, 1, 49, D)
            uv.append(keypoint_uv(tokens, torch.from_numpy(index))[:, 0].numpy())
            pos.append(privileged.demo_targets(env, d["states"], [p.target for p in d["plan"]], d["primitive"],
                                               steps)[0])
            obj.append(index)
    env.close()
    if not uv:
        return np.zeros((0, 2), np.float32), np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(uv).astype(np.float32), np.concatenate(pos), np.concatenate(obj)


def fit_on_demos(path, train_names, valid_names, frames) -> tuple[np.ndarray, dict]:
    """The maps fitted on the training demos, and their error on the validation demos' frames (cm)."""
    coef = fit(*samples(path, train_names, frames))
    report = {"train_demos": len(train_names)}
    if valid_names:
        uv, pos, obj = samples(path, valid_names, frames, stride=1)
        if len(uv):
            pred = locate(torch.as_tensor(uv)[:, None], torch.as_tensor(obj), torch.as_tensor(coef))[:, 0].numpy()
            err = np.linalg.norm(pred - pos, axis=1)
            report.update(valid_frames=int(len(err)), median_cm=round(100 * float(np.median(err)), 2),
                          xy_median_cm=round(100 * float(np.median(np.linalg.norm((pred - pos)[:, :2], axis=1))), 2),
                          within_grasp_tolerance=round(float(np.mean(err < AT_GRASP_M)), 3))
    return coef, report
