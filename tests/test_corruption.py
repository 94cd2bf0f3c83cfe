"""The corruption campaigns (dataset and checkpoint), reduced: a few trials of every attack, none silent or raw."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from pivot_r.dataset import format as dataset_format
from pivot_r.experiments import attacks, corruption
from pivot_r.experiments import corruption_checkpoints as ckpt_campaign


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return corruption.build_inputs(tmp_path_factory.mktemp("campaign"))


def test_reduced_campaign_detects_everything(inputs, tmp_path, monkeypatch, capsys):
    pristine, replacement = inputs
    monkeypatch.setattr(corruption, "build_inputs", lambda workdir: inputs)  # reuse the fixture's collection
    out = tmp_path / "corruption.json"
    rc = corruption.main(["--out", str(out), "--flips", "3", "--zero-blocks", "4", "--truncations", "4"])
    report = json.loads(out.read_text())
    assert report["failures"] == [] and rc == 0, capsys.readouterr().out
    assert report["totals"]["silently_wrong"] == 0 and report["totals"]["raw_exception"] == 0
    expected = {"truncate", "flip_1_byte", "flip_8_bytes", "zero_4k_block", "delete", "actions_shape_T_6",
                "state_shape_T+1_3", "nan_action", "primitive_minus_1", "float_waypoints", "replaced_under_reader"}
    assert set(report["attacks"]) == expected
    for name, c in report["attacks"].items():
        assert c["trials"] == sum(c[o] for o in corruption.OUTCOMES) > 0, name
    for name in ("truncate", "delete", "nan_action", "replaced_under_reader"):
        assert report["attacks"][name]["detected"] == report["attacks"][name]["trials"], name
    assert report["command"].startswith("python -m pivot_r.experiments.corruption --out")
    assert "silently_wrong" in capsys.readouterr().out  # the table was printed


def test_the_classifier_sees_silent_damage(inputs, tmp_path):
    """A plausible action rewritten and re-signed (as a buggy writer would) reads fine but differs:
    the campaign must call that silently_wrong, or its zeros would mean nothing."""
    pristine, _ = inputs
    reference = corruption.full_read(pristine)
    copy = tmp_path / "resigned.hdf5"
    shutil.copy(pristine, copy)
    with h5py.File(copy, "a") as f:
        f["data/demo_0/actions"][0, 0] = 0.123
        dataset_format._sign_demo(f["data/demo_0"])
    assert corruption.classify(lambda: corruption.full_read(copy), reference)[0] == "silently_wrong"
    assert corruption.classify(lambda: corruption.full_read(pristine), reference)[0] == "harmless"


def test_a_crashing_reader_counts_as_raw(inputs, tmp_path):
    pristine, _ = inputs

    def crash(path):
        import os
        os._exit(3)  # as a segfault inside the HDF5 library would end the reader
    trial = attacks.Trial("crash", "test", read=crash)
    outcome, message = attacks.run_trial(trial, pristine, tmp_path, corruption._child)
    assert outcome == "raw_exception" and "died" in message


# ------------------------------------------------------------------------------------ policy checkpoints
@pytest.fixture(scope="module")
def checkpoint_run(tmp_path_factory):
    return ckpt_campaign.build_checkpoint(tmp_path_factory.mktemp("ckpt_campaign"))


def test_reduced_checkpoint_campaign_refuses_everything(checkpoint_run, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ckpt_campaign, "build_checkpoint", lambda workdir: checkpoint_run)
    out = tmp_path / "corruption_checkpoints.json"
    rc = ckpt_campaign.main(["--out", str(out), "--flips", "3", "--zero-blocks", "3", "--truncations", "3",
                             "--cli-checks", "1"])
    report = json.loads(out.read_text())
    assert report["failures"] == [] and rc == 0, capsys.readouterr().out
    assert report["totals"]["silent"] == 0 and report["totals"]["raw_exception"] == 0
    expected = {"truncated", "empty", "zeroed_file", "zeroed_4k_block", "flip_weight_byte", "flip_any_byte",
                "foreign_dict", "foreign_list", "foreign_text", "foreign_hdf5", "foreign_torch_file", "not_a_file",
                "hostile_pickle", "predates_digest", "edited_not_resigned", "other_version"}
    assert set(report["attacks"]) == expected
    for name, c in report["attacks"].items():
        assert c["trials"] == sum(c[o] for o in ckpt_campaign.CKPT_OUTCOMES) > 0, name
        if name != "flip_any_byte":  # a flip in a zip field torch ignores may be harmless; none other may
            assert c["refused"] == c["trials"], name
    assert report["attacks"]["flip_weight_byte"]["trials"] == 3
    cli = report["cli"]
    assert cli["checked"] == cli["ok"] == 2 and set(cli["runs"]) == {"pristine (control)", "truncated"}
    for name in ("truncated",):
        for command in ("evaluate", "train_resume"):
            run = cli["runs"][name][command]
            assert run["rc"] == 1 and len(run["stderr"]) == 1 and "<tmp>/cli_run/last.pt: " in run["stderr"][0]
    assert report["command"].startswith("python -m pivot_r.experiments.corruption_checkpoints --out")
    assert report["runtime_s"] > 0 and report["checkpoint"]["weight_bytes"] > 0
    assert "raw_exception" in capsys.readouterr().out  # the table was printed


def test_the_checkpoint_classifier_sees_silent_loads(checkpoint_run, tmp_path, monkeypatch):
    """With the reader of before issue 29 (a bare torch.load), a flipped weight byte loads: the campaign must call
    that silent, and a file whose unpickling runs code silent too, or its zeros would mean nothing."""
    import torch

    pristine = checkpoint_run["checkpoint"]
    reference = ckpt_campaign.load_checkpoint(pristine)
    weight = next(r for r in ckpt_campaign.tensor_records(pristine, reference)
                  if (r["tensor"] or "").startswith("model_state."))
    trial = attacks.Trial("flip", "test", attacks.xor(weight["offset"] + 1, np.array([0x40], np.uint8)))
    monkeypatch.setattr(ckpt_campaign, "_CKPT_REFERENCE", reference)
    assert ckpt_campaign.run_checkpoint_trial(trial, pristine, tmp_path)[0] == "refused"
    monkeypatch.setattr(ckpt_campaign, "load_checkpoint", lambda p: torch.load(p, weights_only=True))
    assert ckpt_campaign.run_checkpoint_trial(trial, pristine, tmp_path)[0] == "silent"
    assert ckpt_campaign.run_checkpoint_trial(attacks.Trial("none", "pristine"), pristine, tmp_path)[0] == "harmless"
    hostile = attacks.Trial("hostile", "bare", ckpt_campaign._write_bytes(
        ckpt_campaign.pickle.dumps(ckpt_campaign._Hostile(tmp_path / ckpt_campaign.RAN_MARKER), protocol=2)))
    monkeypatch.setattr(ckpt_campaign, "load_checkpoint", lambda p: ckpt_campaign.pickle.loads(Path(p).read_bytes()))
    assert ckpt_campaign.run_checkpoint_trial(hostile, pristine, tmp_path)[0] == "silent"
