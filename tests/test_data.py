"""Dataset: HDF5 round trip, the torch Dataset, determinism, and clear errors on broken files."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from pivot_r import data, waypoints
from pivot_r.collect import collect


def test_layout_and_attributes(small_dataset):
    with h5py.File(small_dataset, "r") as f:
        assert f.attrs["format_version"] == data.FORMAT_VERSION
        assert "env_config" in f.attrs and f.attrs["num_demos"] == len(f["data"])
        g = f["data/demo_0"]
        T = g["actions"].shape[0]
        assert g["obs/rgb"].shape == (T + 1, 64, 64, 3) and g["obs/rgb"].compression == "gzip"
        assert g["obs/state"].shape == (T + 1, 7) and g["primitive"].shape == (T,)
        for p in waypoints.POLICIES:
            m = g[f"waypoints/{p}"][()]
            assert m.shape == (T,) and np.all(m > np.arange(T))
        for key in ("instruction", "level", "skill", "target", "seed", "variation", "plan"):
            assert key in g.attrs
        assert len(f["mask/train"]) + len(f["mask/valid"]) == len(f["data"])


@pytest.mark.parametrize("policy", waypoints.POLICIES)
def test_torch_dataset_items(small_dataset, policy):
    ds = data.WaypointDataset(small_dataset, waypoints=policy, history=3, split="train")
    item = ds[0]
    assert tuple(item["rgb"].shape) == (3, 64, 64, 3) and tuple(item["state"].shape) == (3, 7)
    assert tuple(item["action"].shape) == (7,) and tuple(item["waypoint_rgb"].shape) == (64, 64, 3)
    assert isinstance(item["instruction"], str) and item["primitive"].split()[0] in ("close", "grasp", "move", "push")
    # the first history frames are padded by repeating frame 0
    assert np.array_equal(item["rgb"][0].numpy(), item["rgb"][2].numpy())
    # later in a demo: the window ends at t, and A_t and M_t line up with t
    k = next(i for i, (_, t) in enumerate(ds.index) if t == 7)
    item = ds[k]
    demo = data.load_demo(small_dataset, item["demo"])
    assert item["t"] == 7
    assert np.array_equal(item["rgb"].numpy(), demo["obs/rgb"][5:8])
    assert np.array_equal(item["state"].numpy(), demo["obs/state"][5:8])
    assert np.array_equal(item["action"].numpy(), demo["actions"][7])
    m = waypoints.label(policy, demo["primitive"], demo["obs/state"])[7]
    assert item["waypoint_index"] == m and np.array_equal(item["waypoint_rgb"].numpy(), demo["obs/rgb"][m])
    assert item["primitive"] == demo["plan"][demo["primitive"][7]].text


def test_same_seed_gives_byte_identical_demos(tmp_path):
    kw = dict(levels=[2], skills=["place"], episodes=2, seed=5, image_size=48, valid_fraction=0.0, progress=False)
    a = collect(out=tmp_path / "a.hdf5", workers=1, **kw)
    b = collect(out=tmp_path / "b.hdf5", workers=2, **kw)
    assert a["kept"] == b["kept"] == 2
    with h5py.File(tmp_path / "a.hdf5") as fa, h5py.File(tmp_path / "b.hdf5") as fb:
        for name in fa["data"]:
            for key in ("obs/rgb", "obs/state", "actions", "primitive"):
                assert fa["data"][name][key][()].tobytes() == fb["data"][name][key][()].tobytes(), (name, key)
            assert fa["data"][name].attrs["instruction"] == fb["data"][name].attrs["instruction"]


def test_truncated_file_names_the_file(small_dataset, tmp_path):
    broken = tmp_path / "truncated.hdf5"
    raw = small_dataset.read_bytes()
    broken.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(data.DatasetError, match="truncated.hdf5"):
        data.WaypointDataset(broken)


def test_corrupt_demo_names_file_and_demo(small_dataset, tmp_path):
    broken = tmp_path / "corrupt.hdf5"
    shutil.copy(small_dataset, broken)
    with h5py.File(broken, "a") as f:
        del f["data/demo_1/actions"]
    with pytest.raises(data.DatasetError, match=r"corrupt.hdf5: demo_1: missing actions"):
        data.WaypointDataset(broken, split=None)
    with h5py.File(broken, "a") as f:  # a chunk whose bytes are garbage fails on read, loudly
        g = f["data/demo_0/obs/rgb"]
        offset = g.id.get_chunk_info(0).byte_offset
    with open(broken, "r+b") as fh:
        fh.seek(offset)
        fh.write(b"\x00" * 64)
    with pytest.raises(data.DatasetError, match=r"corrupt.hdf5: demo_0: cannot read obs/rgb"):
        data.load_demo(broken, "demo_0")


def test_missing_file_is_a_clear_error(tmp_path, small_dataset):
    with pytest.raises(data.DatasetError, match="no such dataset file"):
        data.WaypointDataset(tmp_path / "nope.hdf5")
    with pytest.raises(data.DatasetError, match="no demo named 'demo_99'"):
        data.load_demo(small_dataset, "demo_99")


def test_bad_waypoints_and_attributes_are_caught(small_dataset, tmp_path):
    broken = tmp_path / "labels.hdf5"
    shutil.copy(small_dataset, broken)
    with h5py.File(broken, "a") as f:
        f["data/demo_0/waypoints/pac"][0] = 0  # a waypoint that is not in the future
        del f["data/demo_1"].attrs["plan"]
    with pytest.raises(data.DatasetError, match=r"labels.hdf5: demo_0: waypoints/pac"):
        data.load_demo(broken, "demo_0")
    with pytest.raises(data.DatasetError, match=r"labels.hdf5: demo_1: missing attribute 'plan'"):
        data.load_demo(broken, "demo_1")


def test_dataset_reopens_its_file_after_a_fork(small_dataset):
    ds = data.WaypointDataset(small_dataset)
    ds[0]  # opens the file in this process
    parent_file = ds._file
    ds._pid = -1  # what a forked DataLoader worker would see
    ds[1]
    assert ds._file is not parent_file and ds._pid == os.getpid()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_collect_leaves_no_file(tmp_path, sig):
    out = tmp_path / "never.hdf5"
    proc = subprocess.Popen([sys.executable, "-m", "pivot_r.collect", "--levels", "1", "--skills", "pick",
                             "--episodes-per-task", "500", "--image-size", "48", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ})
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not any(tmp_path.iterdir()):
            time.sleep(0.2)  # wait until the temporary file exists, i.e. collection has started
        assert any(tmp_path.glob(".never.hdf5.*.tmp")), "collection never started writing"
        time.sleep(2.0)
        assert proc.poll() is None, "collect finished before it could be interrupted"
        proc.send_signal(sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, proc.stderr.read().decode()[-2000:]
    assert list(tmp_path.iterdir()) == [], f"left behind: {list(tmp_path.iterdir())}"


def test_collect_cli_prints_summary(tmp_path):
    out = tmp_path / "cli.hdf5"
    res = subprocess.run([sys.executable, "-m", "pivot_r.collect", "--levels", "1", "--skills", "close_door",
                          "--episodes-per-task", "1", "--image-size", "48", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == "kept=1 attempted=1"
    assert out.exists()
    bad = subprocess.run([sys.executable, "-m", "pivot_r.collect", "--levels", "5", "--out", str(tmp_path / "x.h5")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown instruction level" in bad.stderr
