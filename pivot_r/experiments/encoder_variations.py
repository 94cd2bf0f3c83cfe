"""Does the frozen encoder still see where things are under the env's variations? (the generalisation table)

    python -m pivot_r.experiments.encoder_variations [--encoder simclip] [--variations seen unseen_table ...]

SimCLIP's pretraining bank renders seen tables, changing light and more distractors, never the two held-out table
appearances (they must stay unseen), and every policy trained on its tokens lost half its success or more on
unseen tables, the doors included (README, generalisation). This measures what the policies' visual inputs lose
under each variation, with no policy involved:

- read-outs are fitted on the probe's training bank (`probe.py`: one frame per episode, drawn like the
  pretraining bank, never an unseen table) and tested, for every variation, on a bank of the same episode seeds
  as the probe's test bank, every episode rendered under that variation (`BankConfig.variation`);
- `keypoint_px`: the median error of the encoder's own keypoint read-out for the objects in view, in pixels of
  a 224-px frame (what the perceived target reads);
- `localiser_cm`: the perceived target's method (`localiser.fit`, a per-object quadratic map from that keypoint to
  the world) fitted on the training bank, its median 3-D error and the share of frames within the grasp's 12 mm;
- `target_cm`, `gripper_cm`: the ridge probe of `probe.py` on the flattened tokens.

Results go to data/results/encoder_variations.json.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from pivot_r.core.io import write_json
from pivot_r.core.command import recorded_command
from pivot_r.inputs import perceived as localiser
from pivot_r.core.config import RESULTS_DIR, smoke_or
from pivot_r.sim.progress import AT_GRASP_M
from pivot_r.sim.tasks import VARIATIONS
from pivot_r.encoders import frames as fb
from pivot_r.encoders.base import NUM_TOKENS
from pivot_r.experiments.encoder_probe import PROBE_FRAMES_PER_EPISODE, PROBE_STRIDE, features, probe


def keypoint_samples(tokens: np.ndarray, bank: fb.FrameBank) -> tuple[np.ndarray, ...]:
    """(keypoint read-out uv in [-1, 1], true image location in [0, 1], world position, object id) for every
    (frame, catalogue object in view) of a bank, from its (N, 49, D) tokens."""
    frame, obj = np.nonzero(bank.kp_present[:, :len(fb.OBJECTS)])
    uv = localiser.keypoint_uv(torch.from_numpy(tokens[frame])[:, None], torch.from_numpy(obj))[:, 0].numpy()
    return uv, bank.keypoints[frame, obj], bank.positions[frame, obj], obj


def readout_errors(train: tuple[np.ndarray, ...], test: tuple[np.ndarray, ...], image_size: int = 224) -> dict:
    """Keypoint error (px) and the localiser's error (cm) on `test`, its maps fitted on `train` (keypoint_samples)."""
    uv, kp, pos, obj = test
    px = np.linalg.norm((uv + 1) / 2 - kp, axis=1) * image_size
    coef = torch.from_numpy(localiser.fit(train[0], train[2], train[3]))
    pred = localiser.locate(torch.from_numpy(uv)[:, None], torch.from_numpy(obj), coef)[:, 0].numpy()
    err = np.linalg.norm(pred - pos, axis=1)
    return {"keypoint_px": round(float(np.median(px)), 2), "localiser_cm": round(100 * float(np.median(err)), 2),
            "localiser_within_grasp": round(float(np.mean(err < AT_GRASP_M)), 3), "samples": int(len(err))}


def measure(encoder, train: fb.FrameBank, tests: dict[str, fb.FrameBank], seed: int = 0) -> dict:
    """Every read-out of one encoder, fitted on `train`, on each variation's bank."""
    train_x = features(encoder, train)
    train_kp = keypoint_samples(train_x.reshape(len(train), NUM_TOKENS, -1), train)
    out = {}
    for variation, bank in tests.items():
        test_x = features(encoder, bank)
        r = probe(encoder, train, bank, seed=seed, train_x=train_x, test_x=test_x)
        test_kp = keypoint_samples(test_x.reshape(len(bank), NUM_TOKENS, -1), bank)
        out[variation] = {"frames": r["frames"], **readout_errors(train_kp, test_kp),
                          "target_cm": r["target_cm"], "gripper_cm": r["gripper_cm"]}
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.encoder_variations", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--encoder", default="simclip", help="a SimCLIP spec: the keypoint read-out is SimCLIP's")
    p.add_argument("--variations", nargs="+", default=list(VARIATIONS), choices=list(VARIATIONS))
    p.add_argument("--train-frames", type=int, default=smoke_or(3000, 40))
    p.add_argument("--test-frames", type=int, default=smoke_or(600, 20))
    p.add_argument("--seed", type=int, default=0, help="seed of the banks (the probe's) and of the ridge split")
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--banks", default=None, help="folder of the frame banks (default: data/frames)")
    p.add_argument("--bank-workers", type=int, default=1)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default=str(RESULTS_DIR / "encoder_variations.json"))
    return p


def main(argv=None) -> int:
    from pivot_r.encoders import make_image_encoder

    argv = list(sys.argv[1:] if argv is None else argv)
    p = _parser()
    args = p.parse_args(argv)
    if not args.encoder.startswith("simclip"):
        p.error(f"--encoder must be a SimCLIP spec (its keypoint channels are read), not {args.encoder!r}")
    if args.threads:
        torch.set_num_threads(args.threads)

    def bank(purpose: str, frames: int, variation: str = "") -> fb.FrameBank:
        cfg = fb.BankConfig(frames=frames, seed=args.seed, purpose=purpose, image_size=args.image_size,
                            stride=PROBE_STRIDE, frames_per_episode=PROBE_FRAMES_PER_EPISODE, variation=variation)
        return fb.load_bank(fb.build_bank(cfg, fb.default_path(cfg, args.banks), workers=args.bank_workers))

    train = bank("probe_train", args.train_frames)
    tests = {v: bank("probe_test", args.test_frames, v) for v in args.variations}
    encoder = make_image_encoder(args.encoder)
    results = measure(encoder, train, tests, seed=args.seed)
    for v, r in results.items():
        print(f"{v:18s} keypoint {r['keypoint_px']:6.2f} px   localiser {r['localiser_cm']:6.2f} cm "
              f"({100 * r['localiser_within_grasp']:4.1f} % within {100 * AT_GRASP_M:.1f} cm)   probe: objects "
              f"{r['target_cm']:6.2f} cm, gripper {r['gripper_cm']:6.2f} cm   ({r['frames']} frames)", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, {"command": recorded_command("pivot_r.experiments.encoder_variations", argv),
                               "encoder": args.encoder, "checkpoint": encoder.checkpoint,
                               "train_bank": str(train.path), "train_frames": len(train),
                               "variations": results}, indent=1)
    print(f"-> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
