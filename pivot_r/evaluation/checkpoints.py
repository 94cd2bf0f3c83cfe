"""A training checkpoint as evaluation sees it: what it was trained on, and a factory that builds its policy in
every worker process.
"""
from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from pivot_r.evaluation.episodes import TrainingData, training_data


# ---------------------------------------------------------------------------------------- checkpoints
@dataclass(frozen=True)
class CheckpointFacts:
    path: Path
    sha256: str
    model: str
    control_hz: float
    dataset_path: str
    dataset_content_id: str
    config: dict          # the model's resolved ModelConfig, as trained
    image_encoder: str    # the frozen image encoder's spec


def read_checkpoint(path) -> CheckpointFacts:
    """The facts evaluation needs from a training checkpoint (contracts: `pivot_r.training.train`'s last.pt),
    read through `load_checkpoint` (format, version and weight digest checked). Raises CheckpointError."""
    from pivot_r.training.checkpoint import CheckpointError, load_checkpoint  # torch: only when a checkpoint is read

    path = Path(path)
    ckpt = load_checkpoint(path, "cpu")
    missing = [k for k in ("model", "control_hz", "dataset") if k not in ckpt]
    dataset = ckpt.get("dataset") if isinstance(ckpt.get("dataset"), dict) else {}
    missing += [f"dataset.{k}" for k in ("path", "content_id") if k not in dataset]
    if missing:
        raise CheckpointError(path, f"is not a pivot_r training checkpoint: it lacks {', '.join(missing)}")
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return CheckpointFacts(path, digest.hexdigest(), str(ckpt["model"]), float(ckpt["control_hz"]),
                           str(dataset["path"]), str(dataset["content_id"]), dict(ckpt.get("preset") or {}),
                           str((ckpt.get("image_encoder") or {}).get("name", "")))


def load_policy_runner(path: str):
    """The trained policy of a checkpoint (a picklable factory for the workers: partial(load_policy_runner, p))."""
    try:
        from pivot_r.evaluation.policy import PolicyRunner
    except ImportError as e:
        raise RuntimeError("pivot_r.evaluation.policy.PolicyRunner is needed to evaluate a checkpoint and cannot be "
                           f"imported: {e}") from e
    return PolicyRunner.from_checkpoint(path, device="cpu")


NO_DATASET = "none"          # `--dataset none`: evaluate without the training dataset (its seeds go unchecked)
UNCHECKED_IMAGE_SIZE = 224   # the frame size every pipeline dataset is collected at, when no dataset says so


def checkpoint_policy(ckpt, dataset=None) -> tuple[Callable, dict, TrainingData]:
    """A checkpoint's policy factory, evaluate()'s keywords for it (its id and name, its training dataset, its
    control rate, the dataset's image size) and that dataset's seeds. `dataset` overrides the path the
    checkpoint names (a moved file); its content must still be the one trained on. `dataset="none"` (NO_DATASET)
    evaluates without it: the training data is then None."""
    facts = read_checkpoint(ckpt)
    if str(dataset) == NO_DATASET:
        # a clone that holds only released weights: nothing to check the seeds against. The dev and test seeds are
        # drawn from bases of their own (pivot_r.sim.seeds), never a collection's; results.json then records no
        # training dataset, so the run says that its seeds went unchecked
        return (functools.partial(load_policy_runner, str(facts.path)),
                {"policy_id": f"checkpoint:{facts.sha256}", "policy_name": facts.model,
                 "control_hz": facts.control_hz, "image_size": UNCHECKED_IMAGE_SIZE}, None)
    dataset = Path(dataset or facts.dataset_path)
    if not dataset.exists():
        raise ValueError(f"the checkpoint's training dataset {dataset} is missing, so the evaluation seeds cannot be "
                         "checked against it; restore it or name where it is now (--dataset)")
    data = training_data(dataset, facts.dataset_content_id)
    kwargs = {"policy_id": f"checkpoint:{facts.sha256}", "policy_name": facts.model, "dataset": data.path,
              "dataset_content_id": facts.dataset_content_id, "control_hz": facts.control_hz,
              "image_size": data.image_size}
    return functools.partial(load_policy_runner, str(facts.path)), kwargs, data


def factory_checkpoint(factory: Callable) -> CheckpointFacts | None:
    """The facts of the checkpoint a `checkpoint_policy` factory loads, or None for any other factory."""
    if isinstance(factory, functools.partial) and factory.func is load_policy_runner:
        return read_checkpoint(factory.args[0])
    return None


def describe_factory(factory: Callable) -> str:
    """A stable name for a policy factory, for the log header when no checkpoint digest names it."""
    if isinstance(factory, functools.partial):
        args = ", ".join([repr(a) for a in factory.args] + [f"{k}={v!r}" for k, v in factory.keywords.items()])
        return f"{describe_factory(factory.func)}({args})"
    module = getattr(factory, "__module__", None) or type(factory).__module__
    name = getattr(factory, "__qualname__", None) or type(factory).__qualname__
    return f"{module}.{name}"
