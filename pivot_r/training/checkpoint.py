"""Policy checkpoints: their format, saving and loading them safely, and what a resumed run may change.

A checkpoint cannot lie (issue 29): `save_checkpoint` stores a digest of its whole content in it ("digest":
sha256 over every tensor's dtype, shape and bytes and every other value, dict keys in sorted order), and
`load_checkpoint`, the one way any part of the project reads a policy checkpoint (training resume, evaluation,
notebooks), refuses a file whose content no longer matches it. Whatever is wrong with a file (missing, empty,
truncated, zeroed, a foreign file, a pickle that would run code, a flipped byte in a weight, a checkpoint from
before digests), loading it raises `CheckpointError`, whose message is one line naming the file and the fault;
the command lines print it and exit with status 1.
"""
from __future__ import annotations

import hashlib
import pickle
import re
import struct
import warnings
from pathlib import Path

import torch

from pivot_r.core.io import save_torch
from pivot_r.models.config import ModelConfig

FORMAT = "pivot_r.policy_checkpoint"
VERSION = 2  # 2: the "digest" entry; version 1 (before digests) cannot be checked and is refused
DIGEST_KEY = "digest"
DIGEST_PREFIX = "sha256:"
ZIP_MAGIC = b"PK\x03\x04"  # torch.save's archive (every policy checkpoint is one)
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
RETRAIN = "train it again with `python -m pivot_r.train`"
# fields that may differ between a checkpoint and a resumed run (how long to run and how often to write)
RESUMABLE_CHANGES = ("steps", "log_every", "eval_every", "val_batches", "checkpoint_every")


class CheckpointError(ValueError):
    """A policy checkpoint that cannot be used; the message is one line: the file, then what is wrong with it."""

    def __init__(self, path, problem: str):
        self.path, self.problem = Path(path), _one_line(problem)
        super().__init__(f"{self.path}: {self.problem}")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# ------------------------------------------------------------------------------------------- digest
def _feed(h, value) -> None:
    """A canonical, unambiguous byte stream of `value` (a tag and a length before every part)."""
    def put(tag: bytes, data: bytes = b"") -> None:
        h.update(tag + struct.pack("<Q", len(data)) + data)

    if isinstance(value, torch.Tensor):
        t = value.detach()
        if t.layout != torch.strided:
            raise TypeError(f"a checkpoint holds dense tensors only, not a {t.layout} one")
        t = t.cpu().contiguous()
        put(b"T", f"{t.dtype}|{tuple(t.shape)}".encode())
        h.update(struct.pack("<Q", t.numel() * t.element_size()))
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy())
    elif isinstance(value, dict):  # dict and OrderedDict (state dicts) alike; keys in a fixed order
        put(b"D", str(len(value)).encode())
        for k in sorted(value, key=lambda k: (type(k).__name__, repr(k))):
            _feed(h, k)
            _feed(h, value[k])
    elif isinstance(value, (list, tuple)):
        put(b"L" if isinstance(value, list) else b"U", str(len(value)).encode())
        for v in value:
            _feed(h, v)
    elif value is None or isinstance(value, bool):
        put(b"B", repr(value).encode())
    elif isinstance(value, int):
        put(b"I", str(value).encode())
    elif isinstance(value, float):
        put(b"F", value.hex().encode())
    elif isinstance(value, str):
        put(b"S", value.encode("utf-8", "surrogatepass"))
    elif isinstance(value, bytes):
        put(b"Y", value)
    elif isinstance(value, (torch.dtype, torch.device)):
        put(b"O", f"{type(value).__name__}:{value}".encode())
    else:
        raise TypeError(f"a checkpoint holds plain values and tensors only, not {type(value).__name__}")


def content_digest(ck: dict) -> str:
    """"sha256:<hex>" of everything in a checkpoint but its digest entry (see the module docstring)."""
    h = hashlib.sha256(b"pivot_r.policy_checkpoint.digest/1\n")
    _feed(h, {k: v for k, v in ck.items() if k != DIGEST_KEY})
    return DIGEST_PREFIX + h.hexdigest()


# ------------------------------------------------------------------------------------- checkpoints
def save_checkpoint(ck: dict, path: str | Path) -> Path:
    """Write a policy checkpoint (atomically, `save_torch`) with the digest of its content; `ck` is not changed.
    A digest already in `ck` is replaced (an edited checkpoint saved again is signed for its new content)."""
    ck = {k: v for k, v in ck.items() if k != DIGEST_KEY}
    return save_torch({**ck, DIGEST_KEY: content_digest(ck)}, path)


def _sniff(path: Path, size: int) -> str | None:
    """What a file that is not a torch archive is, from its first bytes (None: it looks like one)."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if head.startswith(ZIP_MAGIC):
        return None
    if ZIP_MAGIC.startswith(head):
        return f"is only {size} byte(s), the start of a torch archive: truncated"
    if not head.strip(b"\x00"):
        return (f"its first {len(head)} of {size} bytes are all zero, not a torch archive "
                "(a file lost in a crash or overwritten?)")
    if head.startswith(HDF5_MAGIC):
        return "is an HDF5 file (a dataset or a feature cache?), not a torch archive"
    if head[:1] == b"\x80":
        return "is a bare pickle, not a torch archive (torch.save writes one); it is not unpickled"
    try:
        head.decode("utf-8")
        return "is a text file, not a torch archive"
    except UnicodeDecodeError as e:
        if e.start >= len(head) - 4:  # a multi-byte character cut at the end of the sample
            return "is a text file, not a torch archive"
    return f"is not a torch archive (it starts with {head[:8]!r})"


def _first_sentence(text: str) -> str:
    """torch's message, on one line, without its C++ location, to its first full stop."""
    text = re.sub(r"\[enforce fail at [^\]]*\]\s*\.?\s*", "", _one_line(text))
    return text.split(". ")[0].rstrip(".")[:200]


def _unpickling_detail(e: Exception) -> str:
    """The line of torch's long weights_only refusal that says what was refused."""
    lines = [l.strip() for l in str(e).splitlines() if l.strip()]
    for line in lines:
        m = re.search(r"(Trying to load unsupported .*|Unsupported .*|WeightsUnpickler error: .+)", line)
        if m:
            return _first_sentence(m.group(1))
    boiler = ("Weights only load failed", "Please file an issue", "Check the documentation")
    rest = [l for l in lines if not l.startswith(boiler)]
    return rest[0] if rest else (lines[0] if lines else type(e).__name__)


def _torch_load(path: Path, device):
    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4": the error below says it all
            warnings.simplefilter("ignore")
            return torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as e:
        raise CheckpointError(path, "refused by the weights-only loader, it holds more than plain values and "
                                    f"tensors ({_unpickling_detail(e)}): damaged, or a file that would run code "
                                    "when loaded; it was not loaded") from None
    except MemoryError:
        raise CheckpointError(path, "cannot be read: it asks for more memory than there is (damaged?)") from None
    except Exception as e:  # torch's reader: RuntimeError (zip), EOFError, KeyError, ValueError, ...
        detail = _first_sentence(str(e)) or "no message"
        raise CheckpointError(path, f"cannot be read as a torch archive, truncated or damaged "
                                    f"({type(e).__name__}: {detail})") from None


def load_checkpoint(path: str | Path, device="cpu") -> dict:
    """A policy checkpoint, loaded with weights_only=True (plain types and tensors only), checked for format,
    version and digest. Raises CheckpointError (one line) for any file that is not an intact checkpoint."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(path, f"no such checkpoint ({RETRAIN})")
    if not path.is_file():
        raise CheckpointError(path, "is not a file (a folder? name its last.pt)")
    try:
        size = path.stat().st_size
        if size == 0:
            raise CheckpointError(path, "is empty (0 bytes), not a checkpoint (a write that never finished?)")
        foreign = _sniff(path, size)
    except OSError as e:
        raise CheckpointError(path, f"cannot be read: {e.strerror or e}") from None
    if foreign:
        raise CheckpointError(path, foreign)
    ck = _torch_load(path, device)
    if not isinstance(ck, dict):
        raise CheckpointError(path, f"holds a {type(ck).__name__}, not a pivot_r policy checkpoint "
                                    f"(a dict with format {FORMAT!r})")
    if ck.get("format") != FORMAT:
        what = f"format {ck['format']!r}" if "format" in ck else f"no format; keys {', '.join(map(str, list(ck)[:6]))}"
        raise CheckpointError(path, f"is not a pivot_r policy checkpoint ({what}; a policy checkpoint has format "
                                    f"{FORMAT!r})")
    if DIGEST_KEY not in ck:
        raise CheckpointError(path, f"is a policy checkpoint of version {ck.get('version')!r}, which predates weight "
                                    f"digests: its weights cannot be checked, so it is not used; {RETRAIN}")
    if ck.get("version") != VERSION:
        raise CheckpointError(path, f"is a policy checkpoint of version {ck.get('version')!r}; this code reads "
                                    f"version {VERSION}")
    try:
        actual = content_digest(ck)
    except TypeError as e:
        raise CheckpointError(path, f"holds what no checkpoint holds ({e})") from None
    if actual != ck[DIGEST_KEY]:
        stored = ck[DIGEST_KEY]
        stored = f"{stored[:19]}..." if isinstance(stored, str) else repr(type(stored).__name__)
        raise CheckpointError(path, f"its content does not match the digest stored in it (stored {stored}, content "
                                    f"{actual[:19]}...): damaged since it was written; restore a good copy or "
                                    f"{RETRAIN}")
    return ck


def _check_resume(ck: dict, run: dict, cfg: ModelConfig, path: Path) -> None:
    if "optimizer" not in ck:
        raise ValueError(f"{path} is a released policy (weights only, `python -m pivot_r.training.release`): it "
                         "can be evaluated, not resumed; train into another --out")
    problems = [f"{k}: checkpoint {ck.get(k)!r}, this run {v!r}" for k, v in run.items() if ck.get(k) != v]
    saved = ModelConfig.from_dict(ck["preset"]).to_dict()  # a field added since takes its default (the old behaviour)
    for k, v in cfg.to_dict().items():
        if k not in RESUMABLE_CHANGES and saved.get(k) != v:
            problems.append(f"preset.{k}: checkpoint {saved.get(k)!r}, this run {v!r}")
    if problems:
        raise ValueError(f"{path} cannot be resumed by this run; it differs in: " + "; ".join(problems))


def resume_warning(ck: dict, world_size: int) -> str | None:
    """A resume with another process count is allowed (the global batch stays the same), but each process then
    draws other samples than the unbroken run would have: say so rather than let it pass as bit-exact.
    Checkpoints from before world_size was saved say nothing."""
    saved = ck.get("world_size")
    if saved is None or saved == world_size:
        return None
    return (f"resuming a run trained with {saved} process(es) in {world_size}: training continues with the same "
            "global batch, but its sample order differs from the unbroken run's, so it is not bit-exact")
