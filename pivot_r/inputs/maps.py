"""The localiser's maps as a file of their own: what the `perceived` parser needs to place what SimCLIP sees.

A policy that reads the perceived target fits these maps while it trains (`pivot_r.training.train`) and keeps them
in its checkpoint. The parser has no policy, so the same fit (`perceived.fit_on_demos`: every 3rd frame of the
training demos, the validation demos for the error) is made here and written beside the encoder:

    python -m pivot_r.inputs.maps --dataset data/miniwave.hdf5 --encoder simclip
        -> weights/simclip-image.maps.json (committed beside the released SimCLIP)

The fit needs the true positions of the demos' targets, which the dataset stores (its states replayed by forward
kinematics): training data, as for any learned detector. At test time the maps take image locations to positions
and read nothing else. The file names the encoder's digest, and maps fitted for one encoder are refused for any
other: the keypoints of two encoders are not the same numbers.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, OutputError, check_output_file

FORMAT = "pivot_r.localiser_maps"


class MapsError(ValueError):
    """A maps file that cannot be used: missing, damaged, or fitted for another encoder."""


def default_path(encoder) -> Path:
    """Where an encoder's maps live: beside its checkpoint file, and for the project's SimCLIP beside its committed
    release (weights/simclip-image.maps.json, which serves the pretraining checkpoint too: the same encoder); a
    random-init encoder's under data/checkpoints/ by its spec."""
    from pivot_r.core.config import DATA_DIR
    from pivot_r.encoders.simclip import RELEASE

    kind, _, where = encoder.name.partition(":")
    if kind == "simclip" and not where:
        return RELEASE.with_suffix(".maps.json")
    if where and not where.startswith("random") and Path(where).suffix:
        return Path(where).with_suffix(".maps.json")
    return DATA_DIR / "checkpoints" / (encoder.name.replace(":", "_").replace("/", "_") + ".maps.json")


class EncodedFrames:
    """A dataset's frames through a frozen encoder, read like a feature cache: `read(demo, steps) -> tokens`."""

    def __init__(self, dataset_path: str | Path, encoder):
        from pivot_r.dataset.frame_source import HDF5Frames

        self.frames, self.encoder = HDF5Frames(dataset_path), encoder

    def read(self, demo: str, steps) -> np.ndarray:
        return self.encoder.encode_numpy(self.frames.read(demo, np.asarray(steps)))


def fit(dataset_path: str | Path, encoder, progress: bool = True) -> dict:
    """The maps of `encoder` fitted on a dataset's training demos, with their error on its validation demos."""
    import torch

    from pivot_r.dataset.hdf5 import content_sha256, demo_names, open_dataset
    from pivot_r.inputs import perceived

    with open_dataset(dataset_path) as f:
        train, valid = demo_names(f, "train"), demo_names(f, "valid")
    with torch.inference_mode():
        coef, report = perceived.fit_on_demos(dataset_path, train, valid, EncodedFrames(dataset_path, encoder))
    return {"format": FORMAT, "version": 1, "encoder": {"name": encoder.name, "checkpoint": encoder.checkpoint},
            "dataset": {"path": str(dataset_path), "content_sha256": content_sha256(dataset_path)},
            "report": report, "coef": np.asarray(coef, float).round(7).tolist()}


def load(path: str | Path, encoder) -> np.ndarray:
    """The maps (len(OBJECTS), 6, 3) float32 of a file fitted for `encoder`; MapsError names what is wrong."""
    import json

    from pivot_r.encoders.frames import OBJECTS

    path = Path(path)
    if not path.is_file():
        raise MapsError(f"no localiser maps at {path}: fit them with `python -m pivot_r.inputs.maps --dataset "
                        f"data/miniwave.hdf5 --encoder {encoder.name} --out {path}`")
    try:
        blob = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise MapsError(f"{path} cannot be read as JSON ({e}); fit the maps again") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise MapsError(f"{path} is not a localiser maps file (format {FORMAT!r})")
    fitted_for = blob.get("encoder", {}).get("checkpoint")
    if fitted_for != encoder.checkpoint:
        raise MapsError(f"{path} was fitted for the encoder {fitted_for!r}, not {encoder.name!r} "
                        f"({encoder.checkpoint}): fit the maps again for this encoder")
    try:
        coef = np.asarray(blob["coef"], np.float32)
    except (KeyError, TypeError, ValueError) as e:
        raise MapsError(f"{path}: its coef is not an array of numbers ({e})") from None
    want = (len(OBJECTS), 6, 3)
    if coef.shape != want or not np.isfinite(coef).all():
        raise MapsError(f"{path}: coef must be {want} finite numbers, not {coef.shape}")
    return coef


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.inputs.maps", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", required=True, help="a dataset file (its training demos fit, its validation demos test)")
    p.add_argument("--encoder", default="simclip", help="the frozen image encoder (default: simclip)")
    p.add_argument("--out", default=None, help="default: beside the encoder's checkpoint (<checkpoint>.maps.json)")
    args = p.parse_args(argv)
    if not Path(args.dataset).is_file():
        p.error(f"--dataset {args.dataset}: no such file")
    from pivot_r.encoders import make_image_encoder

    encoder = make_image_encoder(args.encoder)
    out = Path(args.out) if args.out else default_path(encoder)
    try:
        check_output_file(out, "--out", force=True, suffixes=(".json",))
    except OutputError as e:
        p.error(str(e))
    blob = fit(args.dataset, encoder)
    blob["command"] = recorded_command("pivot_r.inputs.maps", argv)
    write_json(out, blob)
    err = blob["report"].get("median_cm", math.nan)
    print(f"maps for {encoder.name} -> {out} (validation median error {err} cm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
