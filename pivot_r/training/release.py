"""`python -m pivot_r.training.release`: a trained policy as a file to commit (weights/<name>.pt).

A training checkpoint (last.pt) carries the optimizer's state, twice the model's size, which only a resumed run
needs. The release keeps what evaluation reads: the model's weights, in float16 for every tensor of more than
`SMALL` numbers (the matrices, nearly all of the bytes) and float32 for the rest (statistics, biases, the
localiser's maps), with everything else of the checkpoint (config, encoders' identities, dataset, step). It is a
policy checkpoint of its own, with its own digest, evaluated as itself: the float16 rounding can change an action,
so its results are its own, not last.pt's. It cannot be resumed.
"""
from __future__ import annotations

from pathlib import Path

import torch

from pivot_r.core.outputs import ArgumentParser

SMALL = 4096        # tensors with at most this many numbers stay float32
DROPPED = ("optimizer",)


def release(src: str | Path, out: str | Path) -> dict:
    """Write the weights-only, half-precision release of the training checkpoint `src` to `out`."""
    from pivot_r.training.checkpoint import DIGEST_KEY, load_checkpoint, save_checkpoint

    ck = load_checkpoint(src)  # checked against its digest before anything is copied
    state = {k: (v.half() if v.is_floating_point() and v.numel() > SMALL else v) for k, v in ck["model_state"].items()}
    released = {k: v for k, v in ck.items() if k not in DROPPED and k != DIGEST_KEY}
    released.update(model_state=state, released_from={"path": str(src), "digest": ck[DIGEST_KEY],
                                                      "step": ck.get("step"), "half_above": SMALL})
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(released, out)
    return {"out": str(out), "bytes": Path(out).stat().st_size, "step": ck.get("step"), "model": ck.get("model")}


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m pivot_r.training.release", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a training checkpoint (last.pt)")
    p.add_argument("--out", required=True, help="the release, e.g. weights/pivot_r-cpu.pt")
    args = p.parse_args(argv)
    from pivot_r.training.checkpoint import CheckpointError

    try:
        done = release(args.ckpt, args.out)
    except CheckpointError as e:
        p.error(str(e))
    print(f"{done['model']} at step {done['step']} -> {done['out']} ({done['bytes'] / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
