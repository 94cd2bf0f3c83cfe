"""The command-line checks of the checkpoint campaign, and the tiny real checkpoint it attacks.

`cli_checks` puts a damaged copy where a run folder's checkpoint lies and hands it to `python -m pivot_r.evaluate
--ckpt` and `python -m pivot_r.train --resume`: each must exit with status 1 and one stderr line naming the file
(a good file must run). `build_checkpoint` makes the checkpoint with the project's own command lines. Both serve
`python -m pivot_r.experiments.corruption_checkpoints` (`--cli-checks N`: the checks on the first trial of N
attacks), which writes data/results/corruption_checkpoints.json.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from pivot_r.experiments.attacks import Trial, fresh_copy

CKPT_NAME = "last.pt"  # what train writes in its --out folder, and what --resume reads


def _cli(cmd: list[str], path: Path, expect_rc: int, timeout: float = 600) -> dict:
    """Run a command line on a checkpoint; a refusal must be exit status 1 and one stderr line naming the file."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"rc": None, "stderr": [f"no exit within {timeout:.0f} s"], "ok": False}
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    if expect_rc == 0:  # a good file: it runs (its stderr is progress bars; the last line is kept)
        return {"rc": r.returncode, "stderr": lines[-1:], "ok": r.returncode == 0}
    ok = r.returncode == expect_rc and len(lines) == 1 and "Traceback" not in r.stderr and str(path) in lines[0]
    return {"rc": r.returncode, "stderr": lines if len(lines) <= 3 else [*lines[:1], "...", *lines[-2:]], "ok": ok}


def cli_checks(trial: Trial, pristine: Path, run: dict, workdir: Path, expect_rc: int = 1) -> dict:
    """The damaged copy as <out>/last.pt of a run folder: `evaluate --ckpt` on it and `train --resume` of it."""
    folder = workdir / "cli_run"
    folder.mkdir(exist_ok=True)
    copy = folder / CKPT_NAME
    fresh_copy(pristine, copy)
    if trial.damage is not None:
        trial.damage(copy)
    py = [sys.executable, "-m"]
    evaluate = _cli([*py, "pivot_r.evaluate", "--ckpt", str(copy), "--levels", "1", "--skills", "pick", "--episodes",
                     "1", "--workers", "1", "--out", str(workdir / "cli_eval")], copy, expect_rc)
    shutil.rmtree(workdir / "cli_eval", ignore_errors=True)
    resume = _cli([*py, "pivot_r.train", *run["train_args"], "--out", str(folder), "--resume"], copy, expect_rc)
    for check in (evaluate, resume):  # the report names the temporary folder <tmp>
        check["stderr"] = [line.replace(str(workdir), "<tmp>") for line in check["stderr"]]
    return {"trial": trial.label, "evaluate": evaluate, "train_resume": resume,
            "ok": evaluate["ok"] and resume["ok"]}


def train_arguments(dataset: Path, cache: Path, steps: int) -> list[str]:
    return ["--model", "pivot_r", "--preset", "smoke", "--dataset", str(dataset), "--cache", str(cache),
            "--image-encoder", "simclip:random", "--text-encoder", "minilm", "--steps", str(steps), "--threads", "1"]


def build_checkpoint(workdir: Path, steps: int = 2) -> dict:
    """A tiny real policy checkpoint: 3 level-1 pick demos collected at 32 px, then `python -m pivot_r.train`
    (the smoke preset, `steps` steps; it builds the feature cache), in a subprocess as a user runs it. Also the
    foreign files the attacks use: the dataset, the cache, the run's metrics.json and a SimCLIP checkpoint."""
    from pivot_r.dataset.collect import collect
    from pivot_r.encoders.simclip import DEFAULT_ARCH, SimCLIP, save_checkpoint as save_encoder

    workdir = Path(workdir)
    dataset, cache, out = workdir / "ckpt_data.hdf5", workdir / "ckpt_data.cache.h5", workdir / "ckpt_run"
    summary = collect(levels=[1], skills=["pick"], episodes=3, seed=0, out=dataset, image_size=32,
                      valid_fraction=0.34, progress=False)
    if summary["kept"] < 2:
        raise RuntimeError(f"the expert kept fewer than 2 demos for the checkpoint campaign: {summary}")
    args = train_arguments(dataset, cache, steps)
    r = subprocess.run([sys.executable, "-m", "pivot_r.train", *args, "--out", str(out)], capture_output=True,
                       text=True, timeout=1200, env={**os.environ, "OMP_NUM_THREADS": "1"})
    if r.returncode != 0:
        raise RuntimeError(f"training the campaign's checkpoint failed: {r.stderr[-2000:]}")
    encoder = save_encoder(SimCLIP(DEFAULT_ARCH, 0), workdir / "simclip_random.pt")
    return {"checkpoint": out / CKPT_NAME, "train_args": args, "steps": steps,
            "foreign": {"dataset": dataset, "cache": cache, "text": out / "metrics.json", "encoder": encoder}}

