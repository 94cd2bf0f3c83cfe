"""Dataset: HDF5 round trip, the torch Dataset, determinism, and clear errors on broken files.

Most format rules are tested on small synthetic files written by `DatasetWriter` (no simulator). A
rule test damages a copy and, where it says `resign=True`, recomputes the file's digests afterwards,
as a buggy writer would: then only that rule stands between the damage and the reader, so each of
these tests fails if its rule is removed.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from pivot_r.core.demo import Demo
from pivot_r.dataset import hdf5 as data
from pivot_r.dataset import format as dataset_format
from pivot_r.dataset.writer import DatasetWriter
from pivot_r.dataset.frame_source import HDF5Frames
from pivot_r.training.samples import WaypointDataset
from pivot_r.dataset import waypoints
from pivot_r.core import primitives as prims

PLAN = [prims.Primitive("close to", "cola can"), prims.Primitive("grasp", "cola can"),
        prims.Primitive("move up", "cola can")]
ENV = {"image_size": 16, "control_hz": 10.0, "timestep": 0.002}
META = {"instruction": "pick up the cola can", "level": 1, "skill": "pick", "target": "cola can",
        "second": None, "direction": None, "seed": 7, "variation": "seen", "phrasing": "train", "table": 0}
T = 20  # actions per synthetic demo


def synthetic_demo(seed: int = 0, length: int = T, size: int = 16, nq: int = 9) -> Demo:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (length + 1, size, size, 3), dtype=np.uint8)
    pos = np.cumsum(rng.normal(0, 0.01, (length + 1, 3)), axis=0)
    grip = np.linspace(1, 0, length + 1)[:, None]
    state = np.concatenate([pos, np.zeros((length + 1, 3)), grip], axis=1).astype(np.float32)
    actions = rng.uniform(-1, 1, (length, 7)).astype(np.float32)
    primitive = (np.arange(length) * len(PLAN) // length).astype(np.int16)  # 0.. | 1.. | 2..
    qpos = rng.normal(size=(length + 1, nq))
    light = rng.uniform(0, 1, (length + 1, 4)).astype(np.float32)
    return Demo(rgb, state, actions, primitive, PLAN, qpos, light, True, {})


def write_synthetic(path: Path, demos: int = 2, env: dict = ENV, seed: int = 0) -> Path:
    with DatasetWriter(path, env) as w:
        for k in range(demos):
            w.add(synthetic_demo(seed + k), META, "train" if k % 2 == 0 else "valid")
    return path


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    return write_synthetic(tmp_path_factory.mktemp("synthetic") / "synthetic.hdf5")


def tampered(src: Path, dst: Path, edit, resign: bool = True) -> Path:
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        edit(f)
        if resign:
            dataset_format.resign(f)
    return dst


def replace(key: str, make, **options):
    """An edit replacing dataset `key` of demo_0 by make(old), with the checksum filter."""
    def edit(f):
        old = f[f"data/demo_0/{key}"][()]
        del f[f"data/demo_0/{key}"]
        f.create_dataset(f"data/demo_0/{key}", data=make(old), **{"fletcher32": True, **options})
    return edit


def setitem(key: str, index, value):
    def edit(f):
        f[key][index] = value
    return edit


# ----------------------------------------------------------------------------------------- collected data
def test_layout_and_attributes(small_dataset):
    with h5py.File(small_dataset, "r") as f:
        assert f.attrs["format_version"] == data.FORMAT_VERSION
        assert re.fullmatch(rb"[0-9a-f]{32}", f.attrs["content_id"])
        assert "env_config" in f.attrs and f.attrs["num_demos"] == len(f["data"])
        thresholds = json.loads(f.attrs["waypoint_thresholds"])
        assert thresholds["dt"] == pytest.approx(0.1) and thresholds["rest_speed"] == 0.05
        g = f["data/demo_0"]
        T = g["actions"].shape[0]
        rgb = g["obs/rgb"]
        assert rgb.shape == (T + 1, 64, 64, 3) and rgb.compression == "gzip" and rgb.chunks == (1, 64, 64, 3)
        assert g["obs/state"].shape == (T + 1, 7) and g["primitive"].shape == (T,)
        assert g["light"].shape == (T + 1, 4) and g["light"].dtype == np.float32
        for p in waypoints.POLICIES:
            m = g[f"waypoints/{p}"][()]
            assert m.shape == (T,) and np.all(m > np.arange(T))
        for key in ("instruction", "level", "skill", "target", "seed", "variation", "phrasing", "plan"):
            assert key in g.attrs
        assert len(f["mask/train"]) + len(f["mask/valid"]) == len(f["data"])
        unchecked = []
        f.visititems(lambda k, o: unchecked.append(k) if isinstance(o, h5py.Dataset) and not o.fletcher32 else None)
        assert unchecked == [], f"written without fletcher32: {unchecked}"


@pytest.mark.parametrize("policy", waypoints.POLICIES)
def test_torch_dataset_items(small_dataset, policy):
    ds = WaypointDataset(small_dataset, waypoints=policy, history=3, demo_split="train")
    item = ds[0]
    assert tuple(item["rgb"].shape) == (3, 64, 64, 3) and tuple(item["state"].shape) == (3, 7)
    assert tuple(item["action"].shape) == (7,) and tuple(item["waypoint_rgb"].shape) == (64, 64, 3)
    assert isinstance(item["instruction"], str) and item["primitive"].split()[0] in ("close", "grasp", "move", "push")
    # the first history frames are padded by repeating frame 0
    assert np.array_equal(item["rgb"][0].numpy(), item["rgb"][2].numpy())
    assert item["history_index"].tolist() == [0, 0, 0] and item["history_index"].dtype == torch.int64
    # later in a demo: the window ends at t, and A_t and M_t line up with t
    k = next(i for i, (_, t) in enumerate(ds.index) if t == 7)
    item = ds[k]
    demo = data.load_demo(small_dataset, item["demo"])
    assert item["t"] == 7 and item["history_index"].tolist() == [5, 6, 7]
    assert np.array_equal(item["rgb"].numpy(), demo["obs/rgb"][5:8])
    assert np.array_equal(item["state"].numpy(), demo["obs/state"][5:8])
    assert np.array_equal(item["action"].numpy(), demo["actions"][7])
    thresholds, dt = data.read_thresholds(small_dataset)
    m = waypoints.label(policy, demo["primitive"], demo["obs/state"], dt, thresholds)[7]
    assert item["waypoint_index"] == m and np.array_equal(item["waypoint_rgb"].numpy(), demo["obs/rgb"][m])
    assert np.array_equal(item["waypoint_position"].numpy(), demo["obs/state"][m, :3])  # the gripper at M_t
    assert item["primitive"] == demo["plan"][demo["primitive"][7]].text
    assert item["level"] == int(demo["attrs"]["level"]) and item["skill"] == demo["attrs"]["skill"]


def test_same_seed_gives_byte_identical_demos(tmp_path):
    from pivot_r.dataset.collect import collect

    kw = dict(levels=[2], skills=["place"], episodes=2, seed=5, image_size=48, valid_fraction=0.0, progress=False)
    a = collect(out=tmp_path / "a.hdf5", workers=1, **kw)
    b = collect(out=tmp_path / "b.hdf5", workers=2, **kw)
    assert a["kept"] == b["kept"] == 2
    with h5py.File(tmp_path / "a.hdf5") as fa, h5py.File(tmp_path / "b.hdf5") as fb:
        for name in fa["data"]:
            for key in ("obs/rgb", "obs/state", "actions", "primitive", "light"):
                assert fa["data"][name][key][()].tobytes() == fb["data"][name][key][()].tobytes(), (name, key)
            assert fa["data"][name].attrs["instruction"] == fb["data"][name].attrs["instruction"]
        assert fa.attrs["content_id"] != fb.attrs["content_id"]  # two collections...
    assert a["content_sha256"] == b["content_sha256"] == data.content_sha256(tmp_path / "b.hdf5")  # ...one content


def test_truncated_file_names_the_file(small_dataset, tmp_path):
    broken = tmp_path / "truncated.hdf5"
    raw = small_dataset.read_bytes()
    broken.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(data.DatasetError, match="truncated.hdf5"):
        WaypointDataset(broken)


def test_corrupt_demo_names_file_and_demo(small_dataset, tmp_path):
    broken = tmp_path / "corrupt.hdf5"
    shutil.copy(small_dataset, broken)
    with h5py.File(broken, "a") as f:
        del f["data/demo_1/actions"]
    with pytest.raises(data.DatasetError, match=r"corrupt.hdf5: demo_1: missing actions"):
        WaypointDataset(broken, demo_split=None)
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
        WaypointDataset(tmp_path / "nope.hdf5")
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
    ds = WaypointDataset(small_dataset)
    ds[0]  # opens the file in this process
    parent_file = ds.frames._file
    ds.frames._pid = -1  # what a forked DataLoader worker would see
    ds[1]
    assert ds.frames._file is not parent_file and ds.frames._pid == os.getpid()


def test_dataloader_workers_read_the_same_items(synthetic):
    ds = WaypointDataset(synthetic, demo_split=None)
    ds[0]  # the parent has the file open when the workers fork
    loader = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=2)
    rgb = torch.cat([batch["rgb"] for batch in loader])
    assert torch.equal(rgb, torch.stack([ds[i]["rgb"] for i in range(len(ds))]))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_collect_leaves_no_file(tmp_path, sig):
    out = tmp_path / "never.hdf5"
    proc = subprocess.Popen([sys.executable, "-m", "pivot_r.collect", "--levels", "1", "--skills", "pick",
                             "--episodes-per-task", "500", "--image-size", "48", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ})
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not any(tmp_path.glob(".never.hdf5.*.tmp")):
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
    assert not list(tmp_path.glob("*never.hdf5*")), f"left behind: {list(tmp_path.iterdir())}"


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


# ------------------------------------------------------------------------------------ without the simulator
def test_reading_data_does_not_import_mujoco():
    res = subprocess.run([sys.executable, "-c", "import pivot_r.dataset.hdf5, sys; assert 'mujoco' not in sys.modules"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr


def test_synthetic_round_trip(synthetic):
    demo = synthetic_demo(0)
    d = data.load_demo(synthetic, "demo_0")
    for key, value in (("obs/rgb", demo.rgb), ("obs/state", demo.state), ("actions", demo.actions),
                       ("primitive", demo.primitive), ("states", demo.qpos), ("light", demo.light)):
        assert np.array_equal(d[key], value), key
    assert d["plan"] == PLAN and d["attrs"]["instruction"] == META["instruction"] and d["attrs"]["second"] == ""
    assert "sha256" not in d["attrs"] and "attrs_sha256" not in d["attrs"]
    with data.open_dataset(synthetic) as f:
        assert data.demo_names(f) == ["demo_0", "demo_1"]
        assert data.demo_names(f, demo_split="train") == ["demo_0"]
        assert data.demo_names(f, demo_split="valid") == ["demo_1"]
        with pytest.raises(data.DatasetError, match="no demo split 'test'"):
            data.demo_names(f, demo_split="test")
    assert len(WaypointDataset(synthetic, demo_split="valid")) == T


def test_content_digest_names_the_data_not_the_collection(synthetic, tmp_path):
    again = write_synthetic(tmp_path / "again.hdf5")
    assert data.content_sha256(again) == data.content_sha256(synthetic)
    other = data.content_sha256(write_synthetic(tmp_path / "other.hdf5", seed=1))
    action = data.content_sha256(tampered(synthetic, tmp_path / "action.hdf5", setitem("data/demo_1/actions", (0, 0), 0.5)))

    def swap_split(f):  # the same demos, the train and valid masks swapped
        masks = {s: f[f"mask/{s}"][()] for s in data.DEMO_SPLITS}
        for s, other in zip(data.DEMO_SPLITS, reversed(data.DEMO_SPLITS)):
            del f[f"mask/{s}"]
            f.create_dataset(f"mask/{s}", data=masks[other], fletcher32=True)
    split = data.content_sha256(tampered(synthetic, tmp_path / "split.hdf5", swap_split))
    assert len({data.content_sha256(synthetic), other, action, split}) == 4

    def elsewhere(f):  # the same demos, collected on another machine with other library versions
        made = json.loads(f.attrs["made_with"])
        assert made["numpy"] == np.__version__ and "machine" in made
        f.attrs["made_with"] = json.dumps({**made, "machine": "another CPU", "numpy": "0.0"})
    assert data.content_sha256(tampered(synthetic, tmp_path / "elsewhere.hdf5", elsewhere)) == data.content_sha256(synthetic)


def test_thresholds_follow_the_control_rate(tmp_path):
    path = write_synthetic(tmp_path / "hz30.hdf5", demos=1, env={**ENV, "control_hz": 30.0, "timestep": 1 / 300})
    thresholds, dt = data.read_thresholds(path)
    assert dt == pytest.approx(1 / 30) and thresholds == waypoints.DEFAULT_THRESHOLDS
    d = data.load_demo(path, "demo_0")
    assert d["waypoints"]["interval"][0] == 15  # 0.5 s at 30 Hz
    expected = waypoints.label("pac+rsc", d["primitive"], d["obs/state"], dt=1 / 30)
    assert np.array_equal(d["waypoints"]["pac+rsc"], expected)


def test_swappable_frame_source(synthetic):
    class Numbered:  # a frame source whose frame k is filled with k: shows which frames were asked for
        def read(self, demo, indices):
            return np.stack([np.full((2, 2, 3), k, np.uint8) for k in indices])

    ds = WaypointDataset(synthetic, demo_split=None, history=4, frames=Numbered())
    item = ds[5]
    assert item["history_index"].tolist() == [2, 3, 4, 5]
    assert item["rgb"][:, 0, 0, 0].tolist() == [2, 3, 4, 5]
    assert int(item["waypoint_rgb"][0, 0, 0]) == item["waypoint_index"] > 5
    frames = HDF5Frames(synthetic)
    assert np.array_equal(frames.read("demo_1", [3, 0, 3]), synthetic_demo(1).rgb[[3, 0, 3]])
    frames.close()


def test_frame_source_keeps_few_demos_open(tmp_path):
    # every open h5py dataset keeps a chunk cache: one handle per demo once held a whole 4,600-demo dataset's
    # decoded frames in memory (24 GB) while its feature cache was built
    path = write_synthetic(tmp_path / "five.hdf5", demos=5)
    frames = HDF5Frames(path)
    frames.open_handles = 2
    for k in (0, 1, 2, 1, 3, 4, 1):
        assert np.array_equal(frames.read(f"demo_{k}", [2, 0]), synthetic_demo(k).rgb[[2, 0]])
        assert len(frames._rgb) <= 2
    assert list(frames._rgb) == ["demo_4", "demo_1"]  # the least recently read are closed first
    frames.close()


# ------------------------------------------------------------------------------------------ writer checks
@pytest.mark.parametrize("env, match", [
    ({"image_size": 16}, "control_hz"),
    ({**ENV, "control_hz": 0}, "control_hz"),
    ({**ENV, "control_hz": float("nan")}, "control_hz"),
    ({**ENV, "timestep": -0.002}, "timestep"),
    ({**ENV, "image_size": 0}, "image_size"),
])
def test_writer_refuses_a_bad_env_config(tmp_path, env, match):
    with pytest.raises(ValueError, match=match):
        DatasetWriter(tmp_path / "x.hdf5", env)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("field, value, match", [
    ("actions", lambda d: np.full_like(d.actions, np.nan), "non-finite"),
    ("actions", lambda d: d.actions * 2, r"\[-1, 1\]"),
    ("primitive", lambda d: d.primitive + 1, "primitive"),
    ("light", lambda d: d.light[:, :3], "light"),
    ("rgb", lambda d: d.rgb[:, :8], "rgb"),
    ("rgb", lambda d: d.rgb.astype(np.float32), "uint8"),
])
def test_writer_refuses_a_malformed_demo(tmp_path, field, value, match):
    demo = synthetic_demo()
    setattr(demo, field, value(demo))
    with DatasetWriter(tmp_path / "x.hdf5", ENV) as w:
        with pytest.raises(ValueError, match=match):
            w.add(demo, META)
        with pytest.raises(ValueError, match="demo_split"):
            w.add(synthetic_demo(), META, "test")
        with pytest.raises(ValueError, match="reserved"):
            w.add(synthetic_demo(), {**META, "plan": "x"})


# ------------------------------------------------------------------------------------------- read rules
SPECS = data.array_specs(T, ENV["image_size"], 9)


@pytest.mark.parametrize("key, dtype", [
    ("obs/rgb", np.uint16), ("obs/rgb_crc32", np.int64), ("obs/state", np.float64), ("actions", np.float64),
    ("primitive", np.int32), ("states", np.float32), ("light", np.float64), ("waypoints/pac", np.float64),
])
def test_rule_dtypes(synthetic, tmp_path, key, dtype):
    broken = tampered(synthetic, tmp_path / "dtype.hdf5", replace(key, lambda a: a.astype(dtype)))
    with pytest.raises(data.DatasetError, match=rf"dtype.hdf5: demo_0: {re.escape(key)} has dtype"):
        data.load_demo(broken, "demo_0")


@pytest.mark.parametrize("key, cut", [
    ("actions", np.s_[:, :6]), ("obs/state", np.s_[:, :3]), ("obs/rgb", np.s_[:, :8]), ("obs/rgb", np.s_[:-1]),
    ("obs/rgb_crc32", np.s_[:-1]), ("states", np.s_[:, :-1]), ("light", np.s_[:, :3]), ("primitive", np.s_[:-1]),
    ("waypoints/rsc", np.s_[:-1]),
])
def test_rule_full_shapes(synthetic, tmp_path, key, cut):
    broken = tampered(synthetic, tmp_path / "shape.hdf5", replace(key, lambda a: a[cut]))
    with pytest.raises(data.DatasetError, match=rf"shape.hdf5: demo_0: {re.escape(key)} has shape"):
        data.load_demo(broken, "demo_0")


def test_rule_image_size_comes_from_env_config(synthetic, tmp_path):
    def edit(f):
        f.attrs["env_config"] = json.dumps({**ENV, "image_size": 32})
    broken = tampered(synthetic, tmp_path / "size.hdf5", edit)
    with pytest.raises(data.DatasetError, match=r"obs/rgb has shape \(21, 16, 16, 3\), expected \(21, 32, 32, 3\)"):
        data.load_demo(broken, "demo_0")


@pytest.mark.parametrize("key, index, value, match", [
    ("actions", (3, 2), np.nan, "actions has non-finite values"),
    ("actions", (0, 0), np.inf, "actions has non-finite values"),
    ("actions", (0, 0), 1.5, r"actions outside \[-1, 1\]"),
    ("actions", (4, 6), -1.01, r"actions outside \[-1, 1\]"),
    ("obs/state", (2, 0), np.nan, "obs/state has non-finite values"),
    ("states", (2, 0), np.nan, "states has non-finite values"),
    ("light", (0, 0), np.inf, "light has non-finite values"),
    ("primitive", 0, -1, r"primitive has indices outside \[0, 3\)"),
    ("primitive", T - 1, 3, r"primitive has indices outside \[0, 3\)"),
    ("waypoints/pac", 4, 4, r"waypoints/pac is not a frame in \(t, T\]"),
    ("waypoints/next", T - 1, T + 1, r"waypoints/next is not a frame in \(t, T\]"),
])
def test_rule_value_ranges(synthetic, tmp_path, key, index, value, match):
    broken = tampered(synthetic, tmp_path / "value.hdf5", setitem(f"data/demo_0/{key}", index, value))
    with pytest.raises(data.DatasetError, match=rf"value.hdf5: demo_0: {match}"):
        data.load_demo(broken, "demo_0")
    with pytest.raises(data.DatasetError, match=match):  # caught when indexing, before any item is served
        WaypointDataset(broken, demo_split=None)


def test_rule_every_array_has_a_checksum(synthetic, tmp_path):
    broken = tampered(synthetic, tmp_path / "nochecksum.hdf5", replace("actions", lambda a: a, fletcher32=False))
    with pytest.raises(data.DatasetError, match="demo_0: actions was written without the fletcher32 checksum"):
        data.load_demo(broken, "demo_0")


@pytest.mark.parametrize("key", sorted(SPECS))
def test_rule_every_array_must_exist(synthetic, tmp_path, key):
    def edit(f):
        del f[f"data/demo_0/{key}"]
    broken = tampered(synthetic, tmp_path / "missing.hdf5", edit)
    with pytest.raises(data.DatasetError, match=rf"missing.hdf5: demo_0: missing {re.escape(key)}$"):
        data.load_demo(broken, "demo_0")


def test_rule_array_digests(synthetic, tmp_path):
    # a plausible value, in range and finite: only the digest can tell that it is not what was written
    broken = tampered(synthetic, tmp_path / "digest.hdf5", setitem("data/demo_0/actions", (5, 1), 0.25), resign=False)
    with pytest.raises(data.DatasetError, match=r"digest.hdf5: demo_0: actions fails its checksum"):
        data.load_demo(broken, "demo_0")


def test_rule_attribute_digests(synthetic, tmp_path):
    def edit(f):
        f["data/demo_1"].attrs["instruction"] = "pick up the milk carton"
    broken = tampered(synthetic, tmp_path / "attrs.hdf5", edit, resign=False)
    with pytest.raises(data.DatasetError, match=r"attrs.hdf5: demo_1: attributes fail their checksum"):
        data.load_demo(broken, "demo_1")

    def file_edit(f):
        f.attrs["env_config"] = json.dumps({**ENV, "variation": "unseen"})
    broken = tampered(synthetic, tmp_path / "fileattrs.hdf5", file_edit, resign=False)
    with pytest.raises(data.DatasetError, match=r"fileattrs.hdf5: file attributes or masks fail their checksum"):
        WaypointDataset(broken)


def test_rule_frame_checksums_when_items_are_read(synthetic, tmp_path):
    # a frame that decodes fine but is not the one written: caught by load_demo, and by __getitem__
    broken = tampered(synthetic, tmp_path / "frame.hdf5", setitem("data/demo_0/obs/rgb", 2, 0), resign=False)
    with pytest.raises(data.DatasetError, match=r"frame.hdf5: demo_0: obs/rgb frames \[2\] fail their checksum"):
        data.load_demo(broken, "demo_0")
    ds = WaypointDataset(broken, demo_split=None, history=3)
    ds[0]  # frames 0 and the waypoint: fine
    with pytest.raises(data.DatasetError, match=r"demo_0: obs/rgb frames \[2\] fail their checksum"):
        ds[3]


def test_rule_reads_come_back_as_asked():
    class Mislocated:  # what a dataset with a corrupt chunk index could serve
        shape, dtype = (5, 4, 4, 3), np.dtype(np.uint8)

        def __getitem__(self, index):
            return np.zeros((4, 3), np.uint8)
    with pytest.raises(data.DatasetError, match=r"x: obs/rgb read back as uint8\(4, 3\), expected uint8\(4, 4, 3\)"):
        data._read("x", Mislocated(), "obs/rgb", 1)


@pytest.mark.parametrize("edit, match", [
    (lambda f: f.attrs.__setitem__("format_version", 1), "format version 2"),
    (lambda f: f.attrs.__setitem__("content_id", "x" * 32), "content_id"),
    (lambda f: f.attrs.__setitem__("env_config", json.dumps({"image_size": 16})), "control_hz"),
    (lambda f: f.attrs.__setitem__("env_config", "{not json"), "env_config' is not valid JSON"),
    (lambda f: f.attrs.__setitem__("waypoint_thresholds", '{"dt": 0.5}'), "applied at dt=0.5"),
    (lambda f: f.attrs.__setitem__("waypoint_thresholds", '{"dt": 0.1, "rest_speed": -1}'), "waypoint_thresholds"),
    (lambda f: f.attrs.__setitem__("num_demos", 3), "expected demo_0..demo_2"),
    (lambda f: f.move("data/demo_1", "data/demo_01"), r"/data holds"),
    (lambda f: f["mask/valid"].__setitem__(0, b"demo_0"), "each in one mask"),
    (lambda f: f.__delitem__("mask/valid"), "missing mask/valid"),
])
def test_rule_file_attributes_and_masks(synthetic, tmp_path, edit, match):
    broken = tampered(synthetic, tmp_path / "file.hdf5", edit)
    with pytest.raises(data.DatasetError, match=rf"file.hdf5: .*{match}"):
        WaypointDataset(broken)


@pytest.mark.parametrize("key, value, match", [
    ("level", "one", "attribute 'level' is 'one', expected a int"),
    ("skill", 3, "attribute 'skill' is 3, expected a str"),
    ("num_samples", T + 1, r"obs/rgb has shape \(21, 16, 16, 3\), expected \(22, 16, 16, 3\)"),
    ("num_samples", 0, "attribute 'num_samples' is 0"),
    ("plan", "[]", "empty 'plan'"),
    ("plan", '[{"name": "fly", "target": "x"}]', "unreadable 'plan'"),
])
def test_rule_demo_attributes(synthetic, tmp_path, key, value, match):
    def edit(f):
        f["data/demo_0"].attrs[key] = value
    broken = tampered(synthetic, tmp_path / "demo.hdf5", edit)
    with pytest.raises(data.DatasetError, match=rf"demo.hdf5: demo_0: {match}"):
        data.load_demo(broken, "demo_0")


# ------------------------------------------------------------------------------------------ replaced files
def test_a_replaced_file_is_refused(tmp_path):
    path = write_synthetic(tmp_path / "live.hdf5")
    other = write_synthetic(tmp_path / "other.hdf5", seed=10)  # another collection: a new content id
    ds = WaypointDataset(path, demo_split=None)
    os.replace(other, path)
    with pytest.raises(data.DatasetError, match="live.hdf5: was replaced since this dataset indexed it"):
        ds[0]


def test_a_replaced_file_is_refused_by_a_forked_worker(tmp_path):
    path = write_synthetic(tmp_path / "live.hdf5")
    ds = WaypointDataset(path, demo_split=None)
    ds[0]  # open in this process: it keeps reading the file it opened
    os.replace(write_synthetic(tmp_path / "other.hdf5", seed=10), path)
    ds[1]
    ds.frames._pid = -1  # a DataLoader worker forked now reopens the path: it must not mix the two
    with pytest.raises(data.DatasetError, match="was replaced since this dataset indexed it"):
        ds[2]
