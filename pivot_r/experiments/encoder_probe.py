"""Does a frozen encoder see where things are? A ridge probe from its tokens to positions (issue 7, item 2).

    python -m pivot_r.experiments.encoder_probe --encoders simclip simclip:random [--train-frames 3000] [--test-frames 600]

Frames come from two frame banks (`frames.py`), one frame per episode, from episode seeds that neither share
with each other nor with SimCLIP's pretraining bank: the probe is trained on one and tested on the other. For
every encoder, each frame's 49 tokens are flattened into one feature vector, and a ridge regression (features
z-scored on the training frames; its strength chosen on a fifth of the training episodes, then refit on all)
predicts
- for each catalogue object, its table position (x, y), on the frames where it is in the scene;
- the grip site's position (x, y, z), on every frame.
`target_cm` is the median over objects of each object's median error on the held-out frames, `gripper_cm` the
median gripper error, `frames` the number of held-out frames. Results go to data/results/encoder_probe.json
(`--out`; a committed result is not overwritten without `--force`) and, per object and with the errors on
the probe's own training frames (how much it overfits), to <out stem>_details.json. The details also give, per
object, the share of held-out frames located within the 12 mm a grasp needs (`pivot_r.sim.progress.AT_GRASP_M`,
the progress check's tolerance), and the median of those shares as `within_grasp_tolerance`: how often a linear
read-out of one frame is precise enough to grasp by.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pivot_r.core.io import write_json
from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR, ROOT, smoke_or
from pivot_r.sim.progress import AT_GRASP_M
from pivot_r.encoders import frames as fb

RIDGE_GRID = tuple(10.0 ** np.arange(-3, 3.01, 0.5))  # strengths, relative to the mean kernel diagonal
MIN_TRAIN = 3000
MIN_TEST = 600
# One frame per episode, at a random step of its first 32: a probe learns from as many scene layouts as there are
# episodes, and frames of one episode are near-copies of its layout. Measured on SimCLIP after 8 minutes: 722
# layouts gave 5.9 cm with 4 frames each and 5.6 cm with 1; 361 gave 7.6 cm, 180 gave 9.9 cm.
PROBE_STRIDE, PROBE_FRAMES_PER_EPISODE = 32, 1


# -------------------------------------------------------------------------------------------------- ridge
class KernelRidge:
    """Ridge regression in its dual form (features >> frames): everything comes from Gram matrices, so one
    pair of matrix products per encoder serves every object's probe (each is a subset of the frames)."""

    def __init__(self, train: np.ndarray, test: np.ndarray, standardise: bool = True):
        mu = train.mean(axis=0)
        if standardise:
            sd = train.std(axis=0)
            sd[sd < 1e-6 * max(sd.max(), 1e-12)] = 1.0  # constant features: leave them (centred to 0)
        else:
            sd = np.ones_like(mu)
        a = torch.from_numpy((train - mu) / sd).float()
        b = torch.from_numpy((test - mu) / sd).float()
        self.k_train = (a @ a.T).double()          # (n, n)
        self.k_test = (b @ a.T).double()           # (m, n)

    @staticmethod
    def _centred(k_rows: torch.Tensor, k_sub: torch.Tensor) -> torch.Tensor:
        """Kernel rows against a subset, centred on that subset's feature mean (a per-probe intercept)."""
        return k_rows - k_rows.mean(dim=1, keepdim=True) - k_sub.mean(dim=0)[None] + k_sub.mean()

    def _fit(self, fit: np.ndarray, y: np.ndarray, lam: float, rows: torch.Tensor) -> np.ndarray:
        k = self.k_train[np.ix_(fit, fit)]
        kc = self._centred(k, k)
        yc = torch.from_numpy(y - y.mean(axis=0)).double()
        scale = kc.diagonal().mean().clamp_min(1e-12)
        alpha = torch.linalg.solve(kc + lam * scale * torch.eye(len(fit), dtype=kc.dtype), yc)
        return (self._centred(rows, k) @ alpha).numpy() + y.mean(axis=0)

    def fit_predict(self, train: np.ndarray, y: np.ndarray, test: np.ndarray, groups: np.ndarray,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        """Predictions on `test` (indices into the test frames) and on `train` (in-sample), and the strength
        chosen by the median error on a fifth of the training groups (episodes) held out."""
        ids = np.unique(groups)
        if len(ids) >= 2:
            val = np.isin(groups, rng.choice(ids, size=max(1, len(ids) // 5), replace=False))
        else:  # one episode only (tiny banks): a random fifth of its frames
            val = rng.random(len(train)) < 0.2
        best = (np.inf, 1.0)  # too few frames to choose: a middle strength
        for lam in RIDGE_GRID if 2 <= val.sum() < len(val) - 2 else ():
            pred = self._fit(train[~val], y[~val], lam, self.k_train[np.ix_(train[val], train[~val])])
            err = float(np.median(np.linalg.norm(pred - y[val], axis=1)))
            if err < best[0]:
                best = (err, lam)
        lam = best[1]
        on_test = self._fit(train, y, lam, self.k_test[np.ix_(test, train)])
        on_train = self._fit(train, y, lam, self.k_train[np.ix_(train, train)])
        return on_test, on_train, lam


# -------------------------------------------------------------------------------------------------- probe
def features(encoder, bank: fb.FrameBank, batch_size: int = 64) -> np.ndarray:
    """(N, 49 * dim) flattened frozen tokens."""
    return encoder.encode_numpy(bank.rgb, batch_size).reshape(len(bank), -1)


def probe(encoder, train: fb.FrameBank, test: fb.FrameBank, seed: int = 0, min_frames: int = smoke_or(20, 5),
          train_x: np.ndarray | None = None, test_x: np.ndarray | None = None) -> dict:
    """Median held-out errors (cm) of the object and gripper probes of one encoder, with details. `train_x` and
    `test_x` are the banks' `features`, when the caller has them already."""
    t0 = time.time()
    ridge = KernelRidge(features(encoder, train) if train_x is None else train_x,
                        features(encoder, test) if test_x is None else test_x)
    rng = np.random.default_rng(seed)
    objects = {}
    for k, name in enumerate(fb.OBJECTS):
        tr, te = np.nonzero(train.kp_present[:, k])[0], np.nonzero(test.kp_present[:, k])[0]
        if len(tr) < min_frames or len(te) < 1:
            continue
        pred, fit, lam = ridge.fit_predict(tr, train.positions[tr, k, :2], te, train.episode[tr], rng)
        error = np.linalg.norm(pred - test.positions[te, k, :2], axis=1)
        objects[name] = {"median_cm": 100 * float(np.median(error)),
                         "within_grasp_tolerance": round(float(np.mean(error < AT_GRASP_M)), 3),
                         "train_median_cm": 100 * float(np.median(np.linalg.norm(fit - train.positions[tr, k, :2], axis=1))),
                         "train_frames": int(len(tr)), "test_frames": int(len(te)), "ridge": lam}
    if not objects:
        raise ValueError(f"no catalogue object is in >= {min_frames} training frames; render larger banks")
    tr, te = np.arange(len(train)), np.arange(len(test))
    pred, fit, lam = ridge.fit_predict(tr, train.gripper[:, :3], te, train.episode, rng)
    gripper = {"median_cm": 100 * float(np.median(np.linalg.norm(pred - test.gripper[:, :3], axis=1))),
               "train_median_cm": 100 * float(np.median(np.linalg.norm(fit - train.gripper[:, :3], axis=1))),
               "ridge": lam}
    return {"target_cm": round(float(np.median([o["median_cm"] for o in objects.values()])), 2),
            "gripper_cm": round(gripper["median_cm"], 2), "frames": int(len(test)),
            "details": {"objects": objects, "gripper": gripper, "train_frames": int(len(train)),
                        "within_grasp_tolerance": float(np.median([o["within_grasp_tolerance"]
                                                                   for o in objects.values()])),
                        "token_dim": encoder.dim, "checkpoint": encoder.checkpoint,
                        "seconds": round(time.time() - t0, 1)}}


# --------------------------------------------------------------------------------------------------- CLI
def is_committed(path: Path) -> bool:
    """Whether git tracks `path` (an existing file counts as committed when git cannot tell)."""
    try:
        r = subprocess.run(["git", "ls-files", "--error-unmatch", str(path)], cwd=ROOT, capture_output=True, timeout=20)
        return r.returncode == 0
    except (OSError, subprocess.SubprocessError):
        return path.exists()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.encoder_probe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--encoders", nargs="+", default=["simclip", "simclip:random"], help="image encoder specs")
    p.add_argument("--default", default="simclip", help="the encoder the cpu preset uses (recorded in the result)")
    p.add_argument("--train-frames", type=int, default=smoke_or(MIN_TRAIN, 60))
    p.add_argument("--test-frames", type=int, default=smoke_or(MIN_TEST, 30))
    p.add_argument("--seed", type=int, default=0, help="seed of the probe banks and of the ridge validation split")
    p.add_argument("--image-size", type=int, default=224, help="render size of the probe frames")
    p.add_argument("--banks", default=None, help="folder of the probe frame banks (default: data/frames)")
    p.add_argument("--out", default=str(RESULTS_DIR / "encoder_probe.json"))
    p.add_argument("--force", action="store_true", help="overwrite a committed result")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    p.add_argument("--bank-workers", type=int, default=1, help="processes rendering the probe frame banks")
    return p


def main(argv=None) -> int:
    from pivot_r.encoders import make_image_encoder

    argv = list(sys.argv[1:] if argv is None else argv)
    p = _parser()
    args = p.parse_args(argv)
    out = Path(args.out)
    if out.is_dir():
        p.error(f"--out must name a file, not the folder {out}")
    if out.exists() and is_committed(out) and not args.force:
        p.error(f"{out} is a committed result: pass --force to overwrite it, or --out another file")
    if args.train_frames < 1 or args.test_frames < 1:
        p.error("--train-frames and --test-frames must be >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.train_frames < MIN_TRAIN or args.test_frames < MIN_TEST:
        print(f"note: the issue's probe trains on >= {MIN_TRAIN} and tests on >= {MIN_TEST} frames; this one uses "
              f"{args.train_frames} / {args.test_frames}")
    banks = {}
    for purpose, n in (("probe_train", args.train_frames), ("probe_test", args.test_frames)):
        cfg = fb.BankConfig(frames=n, seed=args.seed, purpose=purpose, image_size=args.image_size, stride=PROBE_STRIDE,
                            frames_per_episode=PROBE_FRAMES_PER_EPISODE)
        banks[purpose] = fb.load_bank(fb.build_bank(cfg, fb.default_path(cfg, args.banks), workers=args.bank_workers))
    results, details = {}, {}
    for spec in args.encoders:
        encoder = make_image_encoder(spec)
        r = probe(encoder, banks["probe_train"], banks["probe_test"], seed=args.seed)
        details[spec] = r.pop("details")
        results[spec] = r
        print(f"{spec:40s} objects {r['target_cm']:6.2f} cm   gripper {r['gripper_cm']:6.2f} cm   "
              f"({r['frames']} held-out frames, {details[spec]['train_frames']} training; in-sample objects "
              f"{np.median([o['train_median_cm'] for o in details[spec]['objects'].values()]):.2f} cm; within the "
              f"grasp's {100 * AT_GRASP_M:.1f} cm: {100 * details[spec]['within_grasp_tolerance']:.0f} % of frames)",
              flush=True)
    command = recorded_command("pivot_r.experiments.encoder_probe", argv)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, {"command": command, "default": args.default, "encoders": results}, indent=1)
    detail_file = out.with_name(out.stem + "_details.json")
    write_json(detail_file, {"command": command, "banks": {k: str(b.path) for k, b in banks.items()},
                                       "encoders": details}, indent=1)
    print(f"-> {out} and {detail_file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
