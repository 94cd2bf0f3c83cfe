"""SimCLIP: a small open_clip model pretrained in this project on MiniWave frames (docs/design.md §4).

Architecture: the open_clip configs in `model_configs/` ("SimCLIP": a 4-layer, width-256 ViT on 112-px
input with 16-px patches, so 7 x 7 = 49 tokens like ViT-B/32 at 224 px, at about a twelfth of its cost;
a 2-layer text tower), registered with open_clip so `open_clip.create_model("SimCLIP")` builds it.
Two departures from CLIP, both measured to matter here (docs/design.md §4): the image embedding is the mean of the
patch tokens (not a class token), and the mean training image is subtracted from every input (MiniWave
frames share most of their pixels; without it every image embedding started at cosine 0.998).

Beside the contrastive towers sit dense heads trained on what the simulator knows (`pretrain.py`):
per-patch class, category and colour coverage, a keypoint head per catalogue object and for the gripper,
and the gripper's position. The keypoint head is a spatial softmax: one logit per patch and keypoint, plus
an "absent" logit, softmaxed over the 49 patches and "absent", and a sub-patch offset per patch.

The tokens the frozen encoder hands to policies are each patch's final ViT features followed by a keypoint
readout (the "keypoint-style readout" of issue 7), for every keypoint:
- per patch: the patch's softmax weight p, and p times its predicted sub-patch offset (du, dv): spatial maps
  aligned with the tokens, for attention to find things by;
- per frame, the same in every token: the softmax's expected image location (u, v), scaled to [-1, 1], and the
  probability that the keypoint is in view. An object's table position is then an almost affine function of
  two numbers of any token (an affine map of the true image location is 0.8 cm off). Without these, a ridge
  probe of all 49 x d numbers, fitted on a few hundred scenes, could not find that sum by itself: 10 cm, where
  the keypoint head it would have had to imitate was 1.8 cm off (SimCLIP after 8 minutes).
"""
from __future__ import annotations

import json
from pathlib import Path

import open_clip
import torch
import torch.nn as nn

from pivot_r.core.io import save_torch
from pivot_r.core.config import DATA_DIR, ROOT
from pivot_r.encoders import frames as fb
from pivot_r.encoders.base import GRID, NUM_TOKENS, ImageEncoder, quiet_logging, to_input

CONFIG_DIR = Path(__file__).resolve().parent / "model_configs"
ARCHES = tuple(sorted(p.stem for p in CONFIG_DIR.glob("*.json")))
DEFAULT_ARCH = "SimCLIP"
DEFAULT_CHECKPOINT = DATA_DIR / "checkpoints" / "simclip.pt"
# the image side of the pipeline's SimCLIP, committed (`python -m pivot_r.encoders.release`): what "simclip" loads on
# a clone that has not pretrained its own. It is the same encoder: its identity is the image side's digest
RELEASE = ROOT / "weights" / "simclip-image.pt"
TRAIN_COMMAND = "python -m pivot_r.pipeline --stages collect pretrain (or python -m pivot_r.encoders.pretrain)"
FORMAT = "pivot_r.simclip"
IMAGE_FORMAT = "pivot_r.simclip_image"
# the state the frozen image encoder computes with: its ViT, its dense heads and its input statistics
IMAGE_PREFIXES = ("clip.visual.", "heads.", "mean_image", "pixel_std")
KP_SCALE = float(GRID)  # keypoint channels x 7: a softmax spread evenly over 49 patches reads as 1/7, not 1/49


def register() -> None:
    """Register this package's SimCLIP configs with open_clip (idempotent)."""
    if not set(ARCHES) <= set(open_clip.list_models()):
        open_clip.add_model_config(CONFIG_DIR)


def model_config(arch: str) -> dict:
    if arch not in ARCHES:
        raise ValueError(f"unknown SimCLIP architecture {arch!r}; choose one of: {', '.join(ARCHES)}")
    return json.loads((CONFIG_DIR / f"{arch}.json").read_text())


class DenseHeads(nn.Module):
    """The simulator-supervised heads on the ViT's patch tokens (width w)."""

    def __init__(self, width: int):
        super().__init__()
        k = len(fb.KEYPOINTS)
        self.classes = nn.Linear(width, len(fb.CLASSES))
        self.category = nn.Linear(width, len(fb.CATEGORIES) + 1)   # + "no object"
        self.colour = nn.Linear(width, len(fb.COLOURS) + 1)
        self.kp_logit = nn.Linear(width, k)
        self.kp_absent = nn.Linear(width, k)                        # from the mean token
        self.kp_offset = nn.Linear(width, 2 * k)
        self.gripper = nn.Linear(width, 4)                          # from the mean token: normalised x, y, z, opening

    def forward(self, tokens: torch.Tensor) -> dict[str, torch.Tensor]:
        b, n, _ = tokens.shape
        mean = tokens.mean(dim=1)
        logits = torch.cat([self.kp_logit(tokens), self.kp_absent(mean)[:, None]], dim=1)  # (B, 50, K)
        return {"classes": self.classes(tokens), "category": self.category(tokens), "colour": self.colour(tokens),
                "kp_logits": logits, "kp_offset": self.kp_offset(tokens).view(b, n, -1, 2),    # (B, 49, K, 2)
                "gripper": self.gripper(mean)}


def patch_centres(device=None) -> torch.Tensor:
    """(49, 2) patch centres in patch units (u, v), row-major like the tokens."""
    r, c = torch.meshgrid(torch.arange(GRID, device=device), torch.arange(GRID, device=device), indexing="ij")
    return torch.stack([c.flatten(), r.flatten()], dim=1).float() + 0.5


def keypoint_readout(out: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(patch weights (B, 49, K), offsets (B, 49, K, 2), expected location (B, K, 2) in patch units)."""
    weights = out["kp_logits"].softmax(dim=1)[:, :NUM_TOKENS]
    where = (patch_centres(weights.device)[None, :, None] + out["kp_offset"])
    norm = weights / weights.sum(dim=1, keepdim=True).clamp_min(1e-6)
    return weights, out["kp_offset"], (norm[..., None] * where).sum(dim=1)


class SimCLIP(nn.Module):
    """The open_clip model, its dense heads, and the input statistics it normalises with."""

    def __init__(self, arch: str = DEFAULT_ARCH, seed: int = 0):
        super().__init__()
        register()
        self.arch = arch
        cfg = model_config(arch)
        # a seeded init that leaves the caller's generator alone; open_clip's "no pretrained weights" is expected
        with torch.random.fork_rng(devices=[]), quiet_logging():
            torch.manual_seed(seed)
            self.clip = open_clip.create_model(arch, pretrained=None, pretrained_text=False)
            width = cfg["vision_cfg"]["width"]
            self.heads = DenseHeads(width)
        self.clip.visual.output_tokens = True
        self.image_size = int(cfg["vision_cfg"]["image_size"])
        self.width = width
        self.tokenizer = open_clip.get_tokenizer(arch)
        # mean training image and pixel scale (set by pretraining; grey and 0.25 for a random copy)
        self.register_buffer("mean_image", torch.full((3, self.image_size, self.image_size), 0.5))
        self.register_buffer("pixel_std", torch.tensor(0.25))

    @property
    def token_dim(self) -> int:
        return self.width + 6 * len(fb.KEYPOINTS)

    def visual(self, x01: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs in [0, 1] at `image_size` -> (image embedding (B, E), patch tokens (B, 49, width))."""
        x = (x01 - self.mean_image) / self.pixel_std
        return self.clip.visual(x)

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.clip.encode_text(tokens)

    def encoder_tokens(self, x01: torch.Tensor) -> torch.Tensor:
        """What the frozen encoder outputs: (B, 49, width + 6K) = patch features, then the keypoint readout
        (per patch: weight, weighted offsets; per frame: expected location, in-view probability)."""
        _, tokens = self.visual(x01)
        out = self.heads(tokens)
        weights, offset, loc = keypoint_readout(out)
        maps = torch.cat([weights, weights * offset[..., 0], weights * offset[..., 1]], dim=-1) * KP_SCALE
        in_view = 1 - out["kp_logits"].softmax(dim=1)[:, NUM_TOKENS]                   # (B, K)
        where = ((loc - GRID / 2) / (GRID / 2)).flatten(1)                             # (B, 2K) in [-1, 1]
        frame = torch.cat([where, in_view], dim=-1)[:, None].expand(-1, tokens.shape[1], -1)
        return torch.cat([tokens, maps, frame], dim=-1)


# --------------------------------------------------------------------------------------------- checkpoints
def image_state(model: "SimCLIP") -> dict[str, torch.Tensor]:
    """The image side of the model's state (IMAGE_PREFIXES), float32, in name order."""
    state = model.state_dict()
    return {k: state[k].float() for k in sorted(state) if k.startswith(IMAGE_PREFIXES)}


def image_digest(model: "SimCLIP") -> str:
    """The encoder's identity: sha256 over the image side's names, shapes and float32 bytes. The full pretraining
    checkpoint and its released image side have the same one, so features cached, policies trained and maps fitted
    on either are valid for the other; any changed weight gives another."""
    import hashlib

    h = hashlib.sha256(model.arch.encode())
    for k, v in image_state(model).items():
        h.update(f"{k}:{tuple(v.shape)}".encode())
        h.update(v.contiguous().numpy().tobytes())
    return h.hexdigest()


def save_image_checkpoint(model: "SimCLIP", path: str | Path, train: dict | None = None) -> Path:
    """The released encoder: the image side only (the text tower, a third of the file, is not needed to encode
    frames), float32 so that it is the same encoder, with its digest to check on loading."""
    blob = {"format": IMAGE_FORMAT, "version": 1, "arch": model.arch, "model_cfg": model_config(model.arch),
            "state_dict": image_state(model), "image_digest": image_digest(model), "train": train or {}}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return save_torch(blob, path)


def save_checkpoint(model: SimCLIP, path: str | Path, train: dict | None = None) -> Path:
    """The encoder file: plain types and tensors only (loads with weights_only=True). Written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": FORMAT, "version": 1, "arch": model.arch, "model_cfg": model_config(model.arch),
            "state_dict": model.state_dict(), "train": train or {}}
    return save_torch(blob, path)  # the encoder's identity is this file's hash: save_torch's bytes are stable


def load_checkpoint(path: str | Path) -> tuple[SimCLIP, dict]:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no SimCLIP checkpoint at {path}; train one with `{TRAIN_COMMAND}`")
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") not in (FORMAT, IMAGE_FORMAT):
        raise ValueError(f"{path} is not a SimCLIP checkpoint (format {FORMAT!r} or {IMAGE_FORMAT!r})")
    if blob["model_cfg"] != model_config(blob["arch"]):
        raise ValueError(f"{path}: its {blob['arch']} config differs from model_configs/{blob['arch']}.json")
    model = SimCLIP(blob["arch"])
    if blob["format"] == FORMAT:
        model.load_state_dict(blob["state_dict"])
        return model, blob.get("train", {})
    # the released image side: every image tensor must be there, and they must be the ones its digest names
    want = set(image_state(model))
    if set(blob["state_dict"]) != want:
        raise ValueError(f"{path}: its image state has other tensors than a {blob['arch']} image side "
                         f"(missing {sorted(want - set(blob['state_dict']))[:3]}, extra "
                         f"{sorted(set(blob['state_dict']) - want)[:3]})")
    model.load_state_dict(blob["state_dict"], strict=False)
    if image_digest(model) != blob.get("image_digest"):
        raise ValueError(f"{path}: its weights do not match the digest it records (a damaged or edited file); "
                         "release it again with `python -m pivot_r.encoders.release`")
    return model, blob.get("train", {})


class SimCLIPEncoder(ImageEncoder):
    """The frozen SimCLIP image encoder: (B, H, W, 3) uint8 -> (B, 49, width + 3K) tokens."""

    def __init__(self, model: SimCLIP, name: str, checkpoint: str):
        super().__init__(name, checkpoint, model.token_dim)
        self.model = model
        self.freeze()

    def tokens(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.model.encoder_tokens(to_input(rgb, self.model.image_size))


def make_simclip_encoder(spec: str, where: str | None, device="cpu") -> SimCLIPEncoder:
    """`where`: None (the project's SimCLIP: the pipeline's pretraining checkpoint, or its committed release when
    this clone has not pretrained one), "random" (random init, seed 0), "random:<seed>", or a path. The encoder's
    `checkpoint` is its image side's digest (`image_digest`)."""
    if where is not None and (where == "random" or where.startswith("random:")):
        seed = int(where.split(":", 1)[1]) if ":" in where else 0
        return SimCLIPEncoder(SimCLIP(DEFAULT_ARCH, seed), spec, f"random:{seed}").to(device)
    path = Path(where) if where is not None else default_checkpoint()
    model, _ = load_checkpoint(path)
    return SimCLIPEncoder(model, spec, image_digest(model)).to(device)


def default_checkpoint() -> Path:
    """What "simclip" loads: the pretraining checkpoint made here, else the committed release (the same encoder
    when both are the pipeline's, by `image_digest`)."""
    return DEFAULT_CHECKPOINT if DEFAULT_CHECKPOINT.exists() or not RELEASE.exists() else RELEASE
