"""Policy checkpoints that cannot lie (issue 29): a digest of the whole content is saved in every checkpoint and
checked at every load, and every damaged, foreign or hostile file ends in one clear line (CheckpointError), and in
exit status 1 with one stderr line from the command lines, never in a torch traceback or a silent load.

One real checkpoint (`python -m pivot_r.train`, smoke preset, 2 steps, on the shared pick_cache fixture) is
damaged in each way; the loader under test is the real one (`pivot_r.training.checkpoint.load_checkpoint`).
"""
from __future__ import annotations

import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from pivot_r.core.io import save_torch
from pivot_r.experiments.corruption_checkpoints import tensor_records
from pivot_r.training import train as tr
from pivot_r.training.checkpoint import (DIGEST_KEY, FORMAT, VERSION, CheckpointError, content_digest,
                                         load_checkpoint, save_checkpoint)

ENCODER = "simclip:random"


def train_args(data, out: Path, steps: int) -> list[str]:
    return ["--model", "pivot_r", "--preset", "smoke", "--dataset", str(data["dataset"]), "--cache", str(data["cache"]),
            "--image-encoder", ENCODER, "--text-encoder", "minilm", "--out", str(out), "--steps", str(steps),
            "--threads", "1"]


@pytest.fixture(scope="module")
def good(pick_cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "run"
    assert tr.main(train_args(pick_cache, out, steps=2)) == 0
    return out / "last.pt"


class Hostile:
    """Unpickled, it creates the marker file (any other code would be as easy to run)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


def weight_records(path: Path) -> list[dict]:
    """Where the bytes of each of the model's weights (model_state tensors) lie in the file, largest first."""
    records = tensor_records(path, torch.load(path, weights_only=True))
    return sorted([r for r in records if (r["tensor"] or "").startswith("model_state.")], key=lambda r: -r["bytes"])


def weight_offset(path: Path) -> tuple[int, str]:
    """A file offset inside the largest weight's bytes, and that weight's name."""
    r = weight_records(path)[0]
    return r["offset"] + r["bytes"] // 2 + 1, r["tensor"]


def flip(path: Path, offset: int, mask: int = 0x40) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= mask
    path.write_bytes(bytes(data))


# every attack class: (name, damage(copy, good, tmp), a phrase the one-line message holds)
def _truncated(p, good, tmp):
    p.write_bytes(good.read_bytes()[:good.stat().st_size // 2])


def _empty(p, good, tmp):
    p.write_bytes(b"")


def _zeroed(p, good, tmp):
    p.write_bytes(bytes(good.stat().st_size))


def _zeroed_block(p, good, tmp):
    data = bytearray(good.read_bytes())
    r = weight_records(good)[0]  # a 4 KB block (or the whole weight) of one weight's bytes
    n = min(4096, r["bytes"])
    data[r["offset"]:r["offset"] + n] = bytes(n)
    p.write_bytes(bytes(data))


def _dict(p, good, tmp):
    save_torch({"weights": torch.ones(3)}, p)


def _state_dict_alone(p, good, tmp):
    save_torch(torch.load(good, weights_only=True)["model_state"], p)


def _list(p, good, tmp):
    save_torch([torch.ones(3), torch.zeros(2)], p)


def _text(p, good, tmp):
    p.write_text('{"step": 2, "finished": true}\n')


def _hdf5(p, good, tmp):
    import h5py

    with h5py.File(p, "w") as f:
        f["x"] = np.arange(10)


def _hostile_archive(p, good, tmp):
    save_torch({**torch.load(good, weights_only=True), "extra": Hostile(tmp / "ran")}, p)


def _hostile_bare(p, good, tmp):
    p.write_bytes(pickle.dumps(Hostile(tmp / "ran"), protocol=2))


def _weight_flip(p, good, tmp):
    flip(p, weight_offset(good)[0])


def _predates_digest(p, good, tmp):
    ck = torch.load(good, weights_only=True)
    del ck[DIGEST_KEY]
    save_torch({**ck, "version": 1}, p)


ATTACKS = [
    ("truncated", _truncated, "truncated or damaged"),
    ("empty", _empty, "is empty (0 bytes)"),
    ("zeroed", _zeroed, "are all zero"),
    ("zeroed_block", _zeroed_block, "does not match the digest"),
    ("dict", _dict, "is not a pivot_r policy checkpoint"),
    ("state_dict_alone", _state_dict_alone, "is not a pivot_r policy checkpoint"),
    ("list", _list, "holds a list"),
    ("text", _text, "is a text file"),
    ("hdf5", _hdf5, "is an HDF5 file"),
    ("hostile_archive", _hostile_archive, "refused by the weights-only loader"),
    ("hostile_bare_pickle", _hostile_bare, "is a bare pickle"),
    ("weight_byte_flip", _weight_flip, "does not match the digest"),
    ("predates_digest", _predates_digest, "predates weight digests"),
]


def attacked(good: Path, tmp: Path, name: str) -> Path:
    damage = dict((n, d) for n, d, _ in ATTACKS)[name]
    p = tmp / "run" / "last.pt"
    p.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(good, p)
    damage(p, good, tmp)
    return p


def one_line_error(path: Path) -> str:
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    assert isinstance(e.value, ValueError)
    return message


# ------------------------------------------------------------------------------------------ the digest
def test_a_good_checkpoint_carries_its_digest_loads_and_resumes(good, pick_cache, tmp_path):
    ck = load_checkpoint(good)
    assert ck["format"] == FORMAT and ck["version"] == VERSION == 2
    assert ck[DIGEST_KEY].startswith("sha256:") and ck[DIGEST_KEY] == content_digest(ck)
    run = tmp_path / "run"
    shutil.copytree(good.parent, run)
    assert tr.main(train_args(pick_cache, run, steps=3) + ["--resume"]) == 0
    resumed = load_checkpoint(run / "last.pt")
    assert resumed["step"] == 3 and resumed[DIGEST_KEY] == content_digest(resumed) != ck[DIGEST_KEY]


def test_the_digest_covers_values_dtypes_shapes_and_not_the_key_order():
    a = {"format": FORMAT, "w": torch.arange(6, dtype=torch.float32), "n": 1, "s": {"b": 2.0, "a": (1, None)}}
    same_in_other_order = {"s": {"a": (1, None), "b": 2.0}, "n": 1, "w": torch.arange(6, dtype=torch.float32),
                           "format": FORMAT}
    assert content_digest(a) == content_digest(same_in_other_order)
    assert content_digest(a) == content_digest({**a, DIGEST_KEY: "sha256:whatever"})  # the entry itself is left out
    nudged = a["w"].clone()
    nudged[5] += 1e-3
    for changed in ({**a, "w": a["w"].view(torch.int32)},  # same bytes, another dtype
                    {**a, "w": a["w"].reshape(2, 3)},      # same bytes, another shape
                    {**a, "w": nudged},                    # one value
                    {**a, "n": 2}, {**a, "s": {"b": 2.0, "a": [1, None]}},  # a plain value; a list for a tuple
                    {("x" if k == "n" else k): v for k, v in a.items()}):   # a key renamed
        assert content_digest(changed) != content_digest(a)


def test_save_checkpoint_signs_the_content_and_leaves_the_argument_alone(tmp_path):
    ck = {"format": FORMAT, "version": VERSION, "w": torch.ones(4)}
    save_checkpoint(ck, tmp_path / "a.pt")
    assert DIGEST_KEY not in ck
    back = load_checkpoint(tmp_path / "a.pt")
    back["w"][0] = 2.0
    save_checkpoint(back, tmp_path / "b.pt")  # an edit saved through save_checkpoint is signed for its new content
    assert load_checkpoint(tmp_path / "b.pt")["w"][0] == 2.0


# --------------------------------------------------------------------------------------------- attacks
@pytest.mark.parametrize("name, phrase", [(n, p) for n, _, p in ATTACKS], ids=[n for n, _, _ in ATTACKS])
def test_every_attack_ends_in_one_clear_line(good, tmp_path, name, phrase):
    path = attacked(good, tmp_path, name)
    message = one_line_error(path)
    assert phrase in message, message
    assert not (tmp_path / "ran").exists()  # no hostile code ran


def test_missing_files_and_folders_are_one_line_too(tmp_path):
    assert "no such checkpoint" in one_line_error(tmp_path / "nothing.pt")
    (tmp_path / "folder.pt").mkdir()
    assert "is not a file" in one_line_error(tmp_path / "folder.pt")


def test_the_attacks_are_real(good, tmp_path):
    """Without the checks, the hostile pickles run their code and a flipped weight byte loads silently
    (torch.load itself does not notice: issue 29 saw 6 of 6 flips load, one weight changed by 1.4e37)."""
    bare = attacked(good, tmp_path, "hostile_bare_pickle")
    pickle.loads(bare.read_bytes()).close()
    assert (tmp_path / "ran").exists()
    (tmp_path / "ran").unlink()
    offset, name = weight_offset(good)
    flipped = attacked(good, tmp_path, "weight_byte_flip")
    raw = torch.load(flipped, weights_only=True)  # loads without a word
    key = name.removeprefix("model_state.")
    before = torch.load(good, weights_only=True)["model_state"][key]
    assert not torch.equal(raw["model_state"][key], before)
    assert raw[DIGEST_KEY] != content_digest(raw)


@pytest.mark.parametrize("seed", range(6))
def test_one_byte_flips_anywhere_in_the_weights_are_detected(good, tmp_path, seed):
    records = weight_records(good)
    rng = np.random.default_rng(seed)
    r = records[int(rng.integers(len(records)))]
    p = tmp_path / "last.pt"
    shutil.copy(good, p)
    flip(p, r["offset"] + int(rng.integers(r["bytes"])), int(rng.integers(1, 256)))
    assert "does not match the digest" in one_line_error(p)


def test_every_reader_of_a_policy_checkpoint_checks_it(good, tmp_path):
    """Evaluation's reader and the policy runner (what notebooks use) go through load_checkpoint."""
    from pivot_r.evaluation.checkpoints import checkpoint_policy, read_checkpoint
    from pivot_r.evaluation.policy import PolicyRunner

    path = attacked(good, tmp_path, "weight_byte_flip")
    for read in (read_checkpoint, checkpoint_policy, PolicyRunner.from_checkpoint):
        with pytest.raises(CheckpointError, match="does not match the digest"):
            read(path)
    assert read_checkpoint(good).model == "pivot_r"


# ------------------------------------------------------------------------------------- command lines
def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def assert_one_line_exit_1(r: subprocess.CompletedProcess, prefix: str, path: Path, phrase: str) -> None:
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 1, r.stderr[-3000:]
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr[-3000:]
    assert lines[0].startswith(f"{prefix}: {path}: ") and phrase in lines[0], lines[0]


@pytest.mark.parametrize("name", ["weight_byte_flip", "truncated", "hostile_archive", "hdf5"])
def test_evaluate_refuses_with_one_line_and_exit_1(good, tmp_path, name):
    path = attacked(good, tmp_path, name)
    r = run_cli("pivot_r.evaluate", "--ckpt", str(path), "--levels", "1", "--skills", "pick", "--episodes", "1",
                "--out", str(tmp_path / "eval"))
    assert_one_line_exit_1(r, "evaluate", path, dict((n, p) for n, _, p in ATTACKS)[name])
    assert not (tmp_path / "eval").exists() and not (tmp_path / "ran").exists()


@pytest.mark.parametrize("name", ["weight_byte_flip", "zeroed", "predates_digest"])
def test_train_resume_refuses_with_one_line_and_exit_1(good, pick_cache, tmp_path, name):
    path = attacked(good, tmp_path, name)
    before = path.read_bytes()
    r = run_cli("pivot_r.train", *train_args(pick_cache, path.parent, steps=3), "--resume")
    assert_one_line_exit_1(r, "train", path, dict((n, p) for n, _, p in ATTACKS)[name])
    assert path.read_bytes() == before  # left as it was, for whoever looks into it
