"""`python -m pivot_r.encoders.release`: the pipeline's SimCLIP as a file to commit (weights/simclip-image.pt).

Pretraining writes the whole model (data/checkpoints/simclip.pt, 41 MB: two thirds of it the text tower's token
embedding, which no policy reads). The release keeps the image side only, in float32 (14 MB), so that it is the
same encoder: the same `image_digest`, the same features, the same policies and localiser maps. A clone without
`data/` then has the encoder without pretraining it again (`make_image_encoder("simclip")` loads the release when
no pretraining checkpoint is there), and a machine lost after pretraining loses nothing.
"""
from __future__ import annotations

from pathlib import Path

from pivot_r.core.outputs import ArgumentParser


def release(src: str | Path, out: str | Path) -> dict:
    """Write the image side of the SimCLIP checkpoint `src` to `out`; returns what was written."""
    from pivot_r.encoders.simclip import image_digest, load_checkpoint, save_image_checkpoint

    model, train = load_checkpoint(src)
    save_image_checkpoint(model, out, train)
    return {"src": str(src), "out": str(out), "image_digest": image_digest(model), "bytes": Path(out).stat().st_size,
            "steps": train.get("steps")}


def main(argv=None) -> int:
    from pivot_r.encoders.simclip import DEFAULT_CHECKPOINT, RELEASE

    p = ArgumentParser(prog="python -m pivot_r.encoders.release", description=__doc__.split("\n\n")[0])
    p.add_argument("--src", default=str(DEFAULT_CHECKPOINT), help="a pretraining checkpoint (default: the pipeline's)")
    p.add_argument("--out", default=str(RELEASE))
    args = p.parse_args(argv)
    if not Path(args.src).is_file():
        p.error(f"--src {args.src}: no such file (pretrain first: python -m pivot_r.pipeline --stages collect pretrain)")
    try:
        done = release(args.src, args.out)
    except ValueError as e:
        p.error(str(e))
    print(f"{done['src']} ({done['steps']} steps) -> {done['out']}: {done['bytes'] / 1e6:.1f} MB, image digest "
          f"{done['image_digest'][:16]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
