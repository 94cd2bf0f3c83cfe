"""The corruption campaign, reduced: a few trials of every attack, and none may be silent or raw."""
from __future__ import annotations

import json
import shutil

import h5py
import pytest

from pivot_r.experiments import corruption
from pivot_r.dataset import format as dataset_format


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
    trial = corruption.Trial("crash", "test", read=crash)
    outcome, message = corruption.run_trial(trial, pristine, tmp_path)
    assert outcome == "raw_exception" and "died" in message
