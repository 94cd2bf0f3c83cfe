"""Frame banks: MiniWave policy-camera frames rendered once, each with what the simulator knows about it.

SimCLIP's pretraining and the encoder probe both read frames from a bank file under data/frames/. A bank
is rendered once (minutes), resumably, and reused by every run; its frames come from seeded episodes:

- expert episodes (`pivot_r.expert.demonstrator`, with a little action noise): grasps, lifts, pushes and the door, so
  the gripper is seen holding things;
- random-motion episodes: the arm wanders to random goals with random gripper commands, so the gripper is
  seen everywhere in the workspace, and not only where the expert takes it.

Every `stride`-th step is kept. Each frame carries, from the simulator:
- `coverage` (49, C): the share of each 32-px patch covered by each class (the 12 catalogue objects, the
  robot, the cabinet, the table, the background), from a segmentation render;
- `keypoints` (K, 2): where each catalogue object's centre, the grip site, and the point on the table below
  the grip site appear in the image (normalised u right, v down; outside [0, 1] when out of view), with
  `kp_present` (K,) saying which exist in this scene;
- `positions` (12, 3): each catalogue object's world position (NaN when not in the scene) and `gripper` (4,):
  the grip site's world position and the fingers' opening in [0, 1];
- `caption`: a scene caption (`captions.py`).

Variations: `seen`, `changing_light` and `more_distractors` only; `unseen_table` stays unseen, so that the
generalisation test still tests generalisation.
"""
from __future__ import annotations

import json
import os
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from pivot_r.core.config import DATA_DIR
from pivot_r.core.workpool import ordered_results
from pivot_r.sim import objects as objs
from pivot_r.encoders import captions
from pivot_r.encoders.base import GRID, NUM_TOKENS, resize_uint8

FORMAT = "pivot_r.framebank"
VERSION = 1
OBJECTS = tuple(o.name for o in objs.CATALOG)
CLASSES = OBJECTS + ("robot", "cabinet", "table", "background")
KEYPOINTS = OBJECTS + ("gripper", "gripper floor")
CATEGORIES = tuple(sorted({o.category for o in objs.CATALOG}))
COLOURS = tuple(sorted({o.color for o in objs.CATALOG}))
VARIATIONS = ("seen", "changing_light", "more_distractors")
# which stream of episode seeds a bank draws from: banks of different purposes never share an episode
PURPOSES = {"pretrain": 0, "probe_train": 1, "probe_test": 2, "test": 3}
MIN_VISIBLE = 6e-4  # share of the image an object must cover to be named in a caption (30 px at 224 px)


@dataclass(frozen=True)
class BankConfig:
    frames: int = 20000              # at least this many frames (whole episodes are kept)
    seed: int = 0
    purpose: str = "pretrain"
    image_size: int = 224            # render size: what datasets hold; encoders resize for themselves
    expert_share: float = 0.5        # share of episodes run by the expert, the rest by random motion
    # Keep every stride-th step. Frames of one episode share its scene layout, so what a model (or a probe) can
    # learn about positions grows with the number of scenes, not of frames: a larger stride trades rendered
    # frames for scenes (about 8 frames per episode at stride 4, 4 at stride 8).
    stride: int = 4
    frames_per_episode: int = 0      # stop an episode after this many frames (0: keep its every stride-th frame)
    random_steps: int = 24           # length of a random-motion episode
    expert_noise: float = 0.15       # action noise of expert episodes: more varied trajectories
    variation_weights: tuple[float, float, float] = (0.6, 0.2, 0.2)   # over VARIATIONS
    # Every episode under this env variation instead (any of them, unseen_table included), with the same episode
    # seeds otherwise: a test bank of the scenes of another bank, under another condition. "" draws by the weights.
    variation: str = ""

    def __post_init__(self):
        if self.purpose not in PURPOSES:
            raise ValueError(f"unknown bank purpose {self.purpose!r}; choose one of: {', '.join(PURPOSES)}")
        if self.frames < 1 or self.stride < 1 or self.random_steps < 1 or self.frames_per_episode < 0:
            raise ValueError(f"frames, stride and random_steps must be >= 1 and frames_per_episode >= 0 (got "
                             f"{self.frames}, {self.stride}, {self.random_steps}, {self.frames_per_episode})")
        if self.image_size % GRID:
            raise ValueError(f"image_size must be a multiple of {GRID}, not {self.image_size}")
        if not 0 <= self.expert_share <= 1:
            raise ValueError(f"expert_share must lie in [0, 1], not {self.expert_share}")
        if self.variation:
            from pivot_r.sim.tasks import get_variation

            get_variation(self.variation)  # an unknown name is refused here, not in a rendering worker

    def to_json(self) -> str:
        d = asdict(self)
        if not d["variation"]:
            del d["variation"]  # the identity of every bank rendered before the field existed stays the same
        return json.dumps(d, sort_keys=True)


def default_path(cfg: BankConfig, folder: str | Path | None = None) -> Path:
    """data/frames/<purpose>_<frames>_s<seed>_<size>px_stride<stride>.h5 (or the same name in `folder`)."""
    per = f"x{cfg.frames_per_episode}" if cfg.frames_per_episode else ""
    variation = f"_{cfg.variation}" if cfg.variation else ""
    name = f"{cfg.purpose}_{cfg.frames}_s{cfg.seed}_{cfg.image_size}px_stride{cfg.stride}{per}{variation}.h5"
    return Path(folder or DATA_DIR / "frames") / name


def bank_episode_seed(cfg: BankConfig, episode: int) -> int:
    """A bank's episode seed: banks of different purposes or seeds never share an episode."""
    return int(np.random.SeedSequence([PURPOSES[cfg.purpose], cfg.seed, episode]).generate_state(1)[0])


# ----------------------------------------------------------------------------------------------- labelling
class SceneLabeler:
    """Renders the policy camera of an env and labels the frame from the simulator's state."""

    def __init__(self, env):
        from pivot_r.sim import gl
        from pivot_r.sim.segmentation import Segmenter, object_geoms

        self.env = env.unwrapped
        m = self.env.model
        s = self.env.cfg.image_size
        self.size = s
        self.renderer = gl.renderer(m, s, s)  # the package's one way to make a renderer (see sim/gl.py)
        self.option = self.env.policy_scene_option()
        self.segmenter = Segmenter(self.env)
        # geom id -> class index; the last class (background) also takes "no geom" (-1, the sky)
        lookup = np.full(m.ngeom + 1, CLASSES.index("background"), np.int64)
        for k, name in enumerate(OBJECTS):
            lookup[object_geoms(self.env, name)] = k
        for g in range(m.ngeom):
            body = m.body(m.geom_bodyid[g]).name
            if body.startswith("panda0_"):
                lookup[g] = CLASSES.index("robot")
            elif body in ("cabinet", "door"):
                lookup[g] = CLASSES.index("cabinet")
            elif m.geom(g).name in ("table", "table_leg"):
                lookup[g] = CLASSES.index("table")
        self.lookup = lookup
        cam = m.camera("policy").id
        self.cam_pos = self.env.data.cam_xpos[cam].copy()
        self.cam_rot = self.env.data.cam_xmat[cam].reshape(3, 3).copy()
        self.focal = (s / 2) / np.tan(np.radians(m.cam_fovy[cam]) / 2)
        patch = np.arange(s) // (s // GRID)
        self.patch_of_pixel = (patch[:, None] * GRID + patch[None, :]).ravel()

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) -> normalised image coordinates (n, 2): u to the right, v down."""
        rel = (np.asarray(points, float) - self.cam_pos) @ self.cam_rot  # camera frame: x right, y up, z back
        depth = np.maximum(-rel[:, 2], 1e-6)
        u = 0.5 + self.focal * rel[:, 0] / depth / self.size
        v = 0.5 - self.focal * rel[:, 1] / depth / self.size
        return np.stack([u, v], axis=1)

    def render(self) -> np.ndarray:
        self.renderer.update_scene(self.env.data, camera="policy", scene_option=self.option)
        return self.renderer.render().copy()

    def coverage(self) -> np.ndarray:
        """(49, C) share of each patch's pixels covered by each class."""
        cls = self.lookup[self.segmenter.geom_ids().ravel()]  # -1 indexes the last entry: background
        counts = np.bincount(self.patch_of_pixel * len(CLASSES) + cls, minlength=NUM_TOKENS * len(CLASSES))
        return (counts.reshape(NUM_TOKENS, len(CLASSES)) / (self.size // GRID) ** 2).astype(np.float16)

    def label(self, rng: np.random.Generator) -> dict:
        env = self.env
        in_scene = set(env.task.object_names)
        positions = np.full((len(OBJECTS), 3), np.nan, np.float32)
        for k, name in enumerate(OBJECTS):
            if name in in_scene:
                positions[k] = env.object_pose(name)[0]
        state = env.state()
        grip = state[:3].astype(np.float64)
        points = np.concatenate([np.nan_to_num(positions), [grip, [grip[0], grip[1], 0.0]]])
        keypoints = self.project(points).astype(np.float32)
        present = np.array([n in in_scene for n in OBJECTS] + [True, True])
        cover = self.coverage()
        visible = cover.astype(np.float32).sum(axis=0) / NUM_TOKENS
        held = next((n for n in env.task.object_names if env.fingers_touching(n) == 2
                     and env.object_pose(n)[0][2] > objs.get(n).height / 2 + 0.01), None)
        named = [(n, objs.get(n).color, *keypoints[k]) for k, n in enumerate(OBJECTS)
                 if n in in_scene and visible[k] >= MIN_VISIBLE]
        gu, gv = keypoints[len(OBJECTS)]
        uv = (float(gu), float(gv)) if 0 <= gu <= 1 and 0 <= gv <= 1 else None
        caption = captions.scene_caption(named, (float(state[6]), float(grip[2]), uv, held),
                                         env.door_angle() > 0.5, rng)
        return {"rgb": self.render(), "coverage": cover, "keypoints": keypoints, "kp_present": present,
                "positions": positions, "gripper": np.append(grip, state[6]).astype(np.float32), "caption": caption}

    def close(self) -> None:
        self.renderer.close()
        self.segmenter.close()


# ------------------------------------------------------------------------------------------------ episodes
def _random_motion(env, rng: np.random.Generator, steps: int):
    """Smooth wandering to random goals in the workspace, with random gripper commands and wrist turns."""
    def goal():
        return np.array([rng.uniform(0.30, 0.72), rng.uniform(-0.32, 0.32), rng.uniform(0.01, 0.35)])

    target, gripper, yaw_rate = goal(), float(rng.choice([-1.0, 1.0])), float(rng.uniform(-0.6, 0.6))
    for _ in range(steps):
        pos = env.grip_pos()
        if np.linalg.norm(target - pos) < 0.03 or rng.random() < 0.05:
            target, yaw_rate = goal(), float(rng.uniform(-0.6, 0.6))
        if rng.random() < 0.08:
            gripper = -gripper
        a = np.zeros(7)
        a[:3] = np.clip((target - pos) / env.cfg.max_pos_step * 0.5, -1, 1)
        a[5] = yaw_rate
        a[6] = gripper
        yield a


def _expert_motion(env, cfg: BankConfig, seed: int):
    from pivot_r.expert.demonstrator import Expert, ExpertConfig

    expert = Expert(env, ExpertConfig(noise=cfg.expert_noise, seed=seed % 2**31))
    expert.reset()
    for _ in range(env.cfg.step_limit(env.task.skill)):
        action, index = expert.act()
        yield expert.noisy(action, index)
        if expert.done:
            return


def episode_frames(env, labeler: SceneLabeler, cfg: BankConfig, episode: int) -> tuple[list[dict], dict]:
    """The labelled frames of one seeded episode, and what the episode was."""
    from pivot_r.sim.skills import SKILLS

    seed = bank_episode_seed(cfg, episode)
    rng = np.random.default_rng(seed)
    options = {"level": int(rng.integers(1, 5)), "skill": str(rng.choice(SKILLS)),
               "variation": str(rng.choice(VARIATIONS, p=np.asarray(cfg.variation_weights) / sum(cfg.variation_weights)))}
    if cfg.variation:  # drawn above all the same, so that every later draw is the one the weighted bank makes
        options["variation"] = cfg.variation
    expert = bool(rng.random() < cfg.expert_share)
    env.reset(seed=seed, options=options)
    phase = int(rng.integers(cfg.stride))
    motion = _expert_motion(env, cfg, seed) if expert else _random_motion(env, rng, cfg.random_steps)
    frames = [labeler.label(rng)] if phase == 0 else []
    limit = cfg.frames_per_episode or np.inf
    for t, action in enumerate(motion, start=1):
        if len(frames) >= limit:
            break
        _, _, terminated, truncated, _ = env.step(action)
        if t % cfg.stride == phase:
            frames.append(labeler.label(rng))
        if terminated or truncated:
            break
    return frames, {**options, "seed": seed, "mode": "expert" if expert else "random"}


# ---------------------------------------------------------------------------------------------- bank file
_ARRAYS = {  # name: (dtype, per-frame shape)
    "coverage": (np.float16, (NUM_TOKENS, len(CLASSES))),
    "keypoints": (np.float32, (len(KEYPOINTS), 2)),
    "kp_present": (np.bool_, (len(KEYPOINTS),)),
    "positions": (np.float32, (len(OBJECTS), 3)),
    "gripper": (np.float32, (4,)),
    "episode": (np.int32, ()),
    "level": (np.int8, ()),
    "expert": (np.bool_, ()),
}
CAPTION_BYTES = 320


class BankError(RuntimeError):
    """A frame bank is missing, incomplete, or was made with other settings."""


def _create(f: h5py.File, cfg: BankConfig) -> None:
    s = cfg.image_size
    f.attrs.update({"format": FORMAT, "version": VERSION, "config": cfg.to_json(), "content_id": uuid.uuid4().hex,
                    "classes": json.dumps(CLASSES), "keypoints": json.dumps(KEYPOINTS), "episodes_done": 0,
                    "frames_done": 0, "complete": False})
    f.create_dataset("rgb", (0, s, s, 3), np.uint8, maxshape=(None, s, s, 3), chunks=(1, s, s, 3),
                     compression="gzip", compression_opts=4)
    f.create_dataset("caption", (0,), f"S{CAPTION_BYTES}", maxshape=(None,), chunks=(1024,))
    for name, (dtype, shape) in _ARRAYS.items():
        f.create_dataset(name, (0, *shape), dtype, maxshape=(None, *shape), chunks=(256, *shape))


def _append(f: h5py.File, frames: list[dict], episode: int, meta: dict) -> None:
    n0, n = int(f.attrs["frames_done"]), len(frames)
    columns = {
        "rgb": np.stack([x["rgb"] for x in frames]),
        "caption": np.array([x["caption"].encode()[:CAPTION_BYTES] for x in frames], f"S{CAPTION_BYTES}"),
        **{k: np.stack([x[k] for x in frames]) for k in ("coverage", "keypoints", "kp_present", "positions", "gripper")},
        "episode": np.full(n, episode), "level": np.full(n, meta["level"]), "expert": np.full(n, meta["mode"] == "expert"),
    }
    for name, value in columns.items():
        ds = f[name]
        ds.resize(n0 + n, axis=0)
        ds[n0:] = value
    f.attrs["frames_done"] = n0 + n
    f.attrs["episodes_done"] = episode + 1


class BankWorker:
    """Renders and labels a bank's episodes in one env, built once per worker process."""

    def __init__(self, cfg_json: str):
        import multiprocessing as mp

        import torch

        from pivot_r.sim.env import MiniWaveEnv

        if mp.parent_process() is not None:  # a pool's worker: one thread each, the pool is the parallelism
            torch.set_num_threads(1)
        d = json.loads(cfg_json)
        self.cfg = BankConfig(**{**d, "variation_weights": tuple(d["variation_weights"])})
        self.env = MiniWaveEnv(image_size=self.cfg.image_size, render_obs=False)
        self.env.reset(seed=0)
        self.labeler = SceneLabeler(self.env)

    def run(self, episode: int) -> tuple[list[dict], dict]:
        return episode_frames(self.env, self.labeler, self.cfg, episode)

    def close(self) -> None:
        self.labeler.close()
        self.env.close()


def _episodes(cfg: BankConfig, first: int, workers: int):
    """(episode, frames, meta) from episode `first` on, in episode order (so the bank is the same with any number
    of workers); the pool runs at most 2 x workers episodes ahead of the one it hands over next."""
    # more episodes than the bank can need (every episode gives at least one frame): the caller stops when it is full
    episodes = range(first, first + 2 * cfg.frames + 100)
    for episode, (frames, meta) in ordered_results(episodes, BankWorker, (cfg.to_json(),), workers):
        yield episode, frames, meta


def build_bank(cfg: BankConfig, path: str | Path | None = None, progress: bool = True, workers: int = 1) -> Path:
    """Render a bank (or finish one that was interrupted: whole episodes are kept, so the frames are the same
    as in a run that was never stopped, with any number of workers). Returns its path; an existing complete
    bank of this config is returned as it is."""
    from tqdm.auto import tqdm

    if workers < 1:
        raise ValueError(f"workers must be >= 1, not {workers}")
    path = Path(path) if path is not None else default_path(cfg)
    if path.exists():
        check_bank(path, cfg)
        return path
    partial = path.with_name(f".{path.name}.partial")
    path.parent.mkdir(parents=True, exist_ok=True)
    if partial.exists():
        try:
            with h5py.File(partial, "r") as f:
                stale = f.attrs.get("config") != cfg.to_json()
        except OSError:
            stale = True  # killed before its first flush: unreadable
        if stale:
            partial.unlink()
    with h5py.File(partial, "a") as f:
        if "rgb" not in f:
            _create(f, cfg)
        # a run killed between writing frames and counting them leaves uncounted rows: drop them
        done = int(f.attrs["frames_done"])
        for name in ("rgb", "caption", *_ARRAYS):
            f[name].resize(done, axis=0)
        f.flush()
        bar = tqdm(total=cfg.frames, initial=min(done, cfg.frames), unit="frame", desc=f"frame bank {path.name}",
                   disable=not progress)
        first = int(f.attrs["episodes_done"])
        episodes = _episodes(cfg, first, workers)
        try:
            if done < cfg.frames:  # (a run killed after its last episode has nothing left to render)
                for episode, frames, meta in episodes:
                    if frames:
                        _append(f, frames, episode, meta)
                        bar.update(len(frames))
                    else:
                        f.attrs["episodes_done"] = episode + 1
                    f.flush()
                    if int(f.attrs["frames_done"]) >= cfg.frames:
                        break
        finally:
            episodes.close()
            bar.close()
        f.attrs["complete"] = True
    os.replace(partial, path)
    return path


def check_bank(path: Path, cfg: BankConfig | None = None) -> dict:
    """A bank's attributes, after checking it is a complete bank (of `cfg`, when given)."""
    if not Path(path).exists():
        raise BankError(f"{path}: no such frame bank")
    with h5py.File(path, "r") as f:
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    if attrs.get("format") != FORMAT or attrs.get("version") != VERSION or not attrs.get("complete"):
        raise BankError(f"{path}: not a complete frame bank of version {VERSION}; delete it and render it again")
    if cfg is not None and attrs["config"] != cfg.to_json():
        raise BankError(f"{path}: was rendered with {attrs['config']}, not {cfg.to_json()}; delete it or pass another path")
    if json.loads(attrs["classes"]) != list(CLASSES) or json.loads(attrs["keypoints"]) != list(KEYPOINTS):
        raise BankError(f"{path}: was rendered with another class or keypoint list; render it again")
    return attrs


@dataclass
class FrameBank:
    """A bank in memory. `rgb` is resized to `size` when loaded with one."""
    path: Path
    content_id: str
    config: dict
    rgb: np.ndarray
    coverage: np.ndarray
    keypoints: np.ndarray
    kp_present: np.ndarray
    positions: np.ndarray
    gripper: np.ndarray
    episode: np.ndarray
    level: np.ndarray
    expert: np.ndarray
    captions: list[str]

    def __len__(self) -> int:
        return len(self.rgb)


def load_bank(path: str | Path, size: int | None = None, chunk: int = 512) -> FrameBank:
    """Read a whole bank; frames are resized to `size` chunk by chunk, so memory holds only the small copy."""
    path = Path(path)
    attrs = check_bank(path)
    with h5py.File(path, "r") as f:
        n = len(f["rgb"])
        s = size or f["rgb"].shape[1]
        rgb = np.empty((n, s, s, 3), np.uint8)
        for i in range(0, n, chunk):
            rgb[i:i + chunk] = resize_uint8(f["rgb"][i:i + chunk], s)
        arrays = {k: f[k][()] for k in _ARRAYS}
        texts = [c.decode() for c in f["caption"][()]]
    return FrameBank(path, attrs["content_id"], json.loads(attrs["config"]), rgb, captions=texts, **arrays)
