"""The collector cannot hang or lose work: argument checks, worker deaths, the --out lock, stale temp files.

Collections here are tiny (level 1, pick, 32-px images, 1-2 episodes): what is tested is the machinery.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from pivot_r.dataset import collect as col
from pivot_r.core import workpool
from pivot_r.dataset.hdf5 import load_demo

TINY = ["--levels", "1", "--skills", "pick", "--image-size", "32"]
CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
needs_two_cores = pytest.mark.skipif(CORES < 2, reason="worker processes start only with 2 or more cores")


def _cli(*args, timeout=300, env=None):
    return subprocess.run([sys.executable, "-m", "pivot_r.collect", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})})


def _start(out: Path, episodes: int = 500):
    """A collector that runs long enough to be caught in the act."""
    return subprocess.Popen([sys.executable, "-m", "pivot_r.collect", *TINY, "--episodes-per-task", str(episodes),
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for(predicate, what: str, timeout: float = 120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _stop(proc):
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)


# ------------------------------------------------------------------------------------------- arguments
BAD_CLI = [
    (["--workers", "0"], "--workers must be an integer >= 1"),
    (["--seed", "-1"], "--seed must be an integer >= 0"),
    (["--episodes-per-task", "0"], "--episodes-per-task must be an integer >= 1"),
    (["--noise", "nan"], "--noise must be finite"),
    (["--noise", "-1"], "--noise must be >= 0"),
    (["--valid-fraction", "1"], "--valid-fraction must be in [0, 1)"),
    (["--valid-fraction", "2"], "--valid-fraction must be in [0, 1)"),
    (["--valid-fraction", "inf"], "--valid-fraction must be finite"),
    (["--image-size", "8"], "--image-size: image_size must be an int in [16, 1024]"),
    (["--image-size", "5000"], "--image-size: image_size must be an int in [16, 1024]"),
    (["--control-hz", "0"], "--control-hz: EnvConfig.control_hz must be a finite number > 0"),
    (["--control-hz", "nan"], "--control-hz: EnvConfig.control_hz must be a finite number > 0"),
    (["--control-hz", "-10"], "--control-hz: EnvConfig.control_hz must be a finite number > 0"),
    (["--control-hz", "1000"], "--control-hz: control_hz=1000.0 is faster than the physics"),
    (["--variation", "bogus"], "bogus"),
    (["--skills", "juggle"], "juggle"),
    (["--summary-json", "/tmp"], "--summary-json must name a .json file"),
    (["--episodes-per-skill", "pick3"], "--episodes-per-skill takes SKILL=N"),
    (["--episodes-per-skill", "pick=0"], "--episodes-per-skill pick= must be an integer >= 1"),
    (["--skills", "pick", "--episodes-per-skill", "place=3"], "names 'place', which is not among the collected"),
]


@pytest.mark.parametrize("args, message", BAD_CLI, ids=[" ".join(a) for a, _ in BAD_CLI])
def test_bad_arguments_are_refused_before_anything_starts(tmp_path, capsys, args, message):
    out = tmp_path / "x.hdf5"
    with pytest.raises(SystemExit) as exit_:
        col.main(["--levels", "1", "--out", str(out), *args])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [], "nothing may be created for a refused run"


def test_bad_out_is_refused_before_the_run(tmp_path, capsys):
    (tmp_path / "folder.hdf5").mkdir()
    (tmp_path / "a_file").write_text("")
    cases = [(tmp_path / "folder.hdf5", "is an existing directory"),
             (tmp_path, "is an existing directory"),
             (tmp_path / "demos.txt", "--out must end in .hdf5 or .h5"),
             (tmp_path / "a_file" / "demos.hdf5", "is a file")]
    for out, message in cases:
        with pytest.raises(SystemExit) as exit_:
            col.main([*TINY, "--out", str(out)])
        assert exit_.value.code == 2, out
        assert message in capsys.readouterr().err, out
    with pytest.raises(SystemExit):
        col.main([*TINY, "--phrasing", "val", "--out", str(tmp_path / "p.hdf5")])
    assert "invalid choice" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder")
def test_an_unwritable_folder_is_refused(tmp_path, capsys):
    locked = tmp_path / "read_only"
    locked.mkdir(mode=0o555)
    with pytest.raises(SystemExit) as exit_:
        col.main([*TINY, "--out", str(locked / "sub" / "demos.hdf5")])
    assert exit_.value.code == 2 and f"folder {locked} is not writable" in capsys.readouterr().err


@pytest.mark.parametrize("kwargs, message", [
    ({"workers": 0}, "--workers"), ({"episodes": 0}, "--episodes-per-task"), ({"noise": float("nan")}, "--noise"),
    ({"noise": -1.0}, "--noise"), ({"valid_fraction": 2.0}, "--valid-fraction"), ({"image_size": 4}, "--image-size"),
    ({"control_hz": 0.0}, "--control-hz"), ({"control_hz": float("inf")}, "--control-hz"),
    ({"phrasing": "val"}, "--phrasing"), ({"out": "somewhere.txt"}, "--out"), ({"noise_kind": "pink"}, "--noise-kind"),
    ({"pause_s": -0.5}, "--expert-pause"),
])
def test_collect_raises_value_error_for_the_same(tmp_path, kwargs, message):
    kw = dict(levels=[1], skills=["pick"], episodes=1, seed=0, out=tmp_path / "x.hdf5", progress=False)
    kw.update(kwargs)
    with pytest.raises(ValueError, match=message):
        col.collect(**kw)
    assert list(tmp_path.iterdir()) == []


def test_episodes_per_skill_extends_a_smaller_plan_and_its_seeds():
    small = col.make_jobs([1, 2], ["pick", "place"], 2, seed=4)
    big = col.make_jobs([1, 2], ["pick", "place"], 2, seed=4, per_skill={"pick": 5})
    count = {(lv, sk): sum(j.level == lv and j.skill == sk for j in big) for lv in (1, 2) for sk in ("pick", "place")}
    assert count == {(1, "pick"): 5, (1, "place"): 2, (2, "pick"): 5, (2, "place"): 2}
    assert set(small) < set(big)  # the same first episodes: a larger dataset holds the smaller one
    plan = {"seed": 4, "levels": [1, 2], "skills": ["pick", "place"], "episodes_per_task": 2}
    assert col.planned_seeds(plan) == {j.seed for j in small}
    assert col.planned_seeds({**plan, "episodes_per_skill": {"pick": 5}}) == {j.seed for j in big}
    assert col.planned_seeds({"seed": 4}) == set()


def test_workers_are_capped_at_jobs_and_cores(capsys):
    assert col.worker_count(64, 2) == min(2, CORES)
    assert f"using {min(2, CORES)} worker(s), not 64: 2 job(s), {CORES} core(s)" in capsys.readouterr().err
    assert col.worker_count(64, 1000) == CORES and "not 64" in capsys.readouterr().err
    assert col.worker_count(1, 5) == 1 and capsys.readouterr().err == "", "no note when nothing is capped"


# ---------------------------------------------------------------------------------- what a run writes
def test_phrasing_and_control_rate_reach_env_and_file(tmp_path):
    out = tmp_path / "p.hdf5"
    summary = col.collect([1], ["pick"], 1, seed=1, out=out, image_size=32, phrasing="test", control_hz=10.0,
                          valid_fraction=0.0, progress=False)
    assert summary["written"] and summary["kept"] == 1
    assert load_demo(out, "demo_0")["attrs"]["phrasing"] == "test"
    with h5py.File(out) as f:
        config = json.loads(f.attrs["env_config"])
    assert config["phrasing"] == "test" and config["control_hz"] == 10.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.hdf5"], "no lock or temp file left"
    # The rate is handed to the env each worker builds.
    worker = col.DemoWorker({"image_size": 32, "phrasing": "test", "control_hz": 20.0, "noise": 0.0,
                             "noise_kind": "white", "variation": "seen"})
    try:
        assert worker.env.unwrapped.cfg.control_hz == 20.0 and worker.env.unwrapped.cfg.phrasing == "test"
    finally:
        worker.close()


def test_no_successful_episode_means_no_file_and_exit_1(tmp_path, capsys, monkeypatch, restore_signals):
    from dataclasses import replace

    real_run = col.DemoWorker.run
    monkeypatch.setattr(col.DemoWorker, "run", lambda self, job: replace(real_run(self, job), success=False))
    out = tmp_path / "empty.hdf5"
    assert col.main([*TINY, "--episodes-per-task", "1", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert captured.out.strip().splitlines()[-1] == "kept=0 attempted=1"
    assert "every one of the 1 episode(s) failed: nothing was written" in captured.err
    assert list(tmp_path.iterdir()) == [], "an empty dataset must not be published"


# --------------------------------------------------------------------------------------- dead workers
@needs_two_cores
def test_a_killed_worker_is_retried_and_the_demos_are_unchanged(tmp_path):
    out, marker = tmp_path / "retried.hdf5", tmp_path / "killed-once"
    res = _cli(*TINY, "--episodes-per-task", "2", "--workers", "2", "--valid-fraction", "0", "--out", str(out),
               env={workpool.KILL_EPISODE_ENV: "1", workpool.KILL_MARKER_ENV: str(marker)}, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert marker.exists(), "the test hook never fired"
    assert "died, signal SIGKILL" in res.stderr and "retrying it once in a fresh worker" in res.stderr
    assert res.stdout.strip().splitlines()[-1] == "kept=2 attempted=2"
    # The retried episode is the same demo, in the same place, as in an undisturbed one-worker run.
    clean = tmp_path / "clean.hdf5"
    col.collect([1], ["pick"], 2, seed=0, out=clean, image_size=32, valid_fraction=0.0, progress=False)
    with h5py.File(out) as fa, h5py.File(clean) as fb:
        assert list(fa["data"]) == list(fb["data"])
        for name in fa["data"]:
            for key in ("obs/rgb", "actions", "states"):
                assert fa["data"][name][key][()].tobytes() == fb["data"][name][key][()].tobytes(), (name, key)
            assert fa["data"][name].attrs["seed"] == fb["data"][name].attrs["seed"]


@needs_two_cores
def test_a_worker_that_dies_twice_fails_the_run_and_writes_nothing(tmp_path):
    out = tmp_path / "dead.hdf5"
    t0 = time.time()
    res = _cli(*TINY, "--episodes-per-task", "2", "--workers", "2", "--out", str(out),
               env={workpool.KILL_EPISODE_ENV: "1"}, timeout=180)  # a hang would raise TimeoutExpired
    assert res.returncode == 1, res.stderr[-3000:]
    job = col.make_jobs([1], ["pick"], 2, seed=0)[1]
    assert (f"a worker died twice on episode (level=1, skill=pick, episode=1, seed={job.seed})" in res.stderr
            and "nothing was written" in res.stderr), \
        res.stderr[-3000:]
    assert list(tmp_path.iterdir()) == [], f"left behind: {list(tmp_path.iterdir())}"
    assert time.time() - t0 < 180


# ----------------------------------------------------------------------------- the lock and temp files
def test_lock_is_exclusive_and_removed_on_release(tmp_path):
    out = tmp_path / "x.hdf5"
    with col.OutputLock(out) as lock:
        assert lock.path == tmp_path / "x.hdf5.lock" and lock.path.exists()
        with pytest.raises(col.CollectError, match=r"another collector is writing .*x\.hdf5 \(lock .*x\.hdf5\.lock\)"):
            col.OutputLock(out).acquire()  # a second open file: flock refuses it even in one process
    assert not lock.path.exists()
    with col.OutputLock(out):  # and it can be taken again
        pass


def test_a_second_collector_on_the_same_out_is_refused(tmp_path):
    out = tmp_path / "shared.hdf5"
    first = _start(out)
    try:
        _wait_for(lambda: any(tmp_path.glob(".shared.hdf5.*.tmp")), "the first collector to start writing")
        t0 = time.time()
        second = _cli(*TINY, "--episodes-per-task", "1", "--out", str(out), timeout=120)
        assert second.returncode == 1, second.stderr[-2000:]
        assert f"another collector is writing {out} (lock {out}.lock)" in second.stderr
        assert time.time() - t0 < 60, "refused at once, not after waiting or collecting"
        assert first.poll() is None and any(tmp_path.glob(".shared.hdf5.*.tmp")), "the first run must be untouched"
        first.send_signal(signal.SIGTERM)
        assert first.wait(timeout=60) == 130
    finally:
        _stop(first)
    assert list(tmp_path.iterdir()) == [], f"left behind: {list(tmp_path.iterdir())}"


def test_temp_files_of_a_killed_run_are_removed_by_the_next(tmp_path):
    out = tmp_path / "again.hdf5"
    first = _start(out)
    try:
        _wait_for(lambda: any(tmp_path.glob(".again.hdf5.*.tmp")), "the first collector to start writing")
    finally:
        first.kill()  # kill -9: no cleanup runs
        first.wait(timeout=30)
    assert len(list(tmp_path.glob(".again.hdf5.*.tmp"))) == 1
    res = _cli(*TINY, "--episodes-per-task", "1", "--out", str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    assert "removed 1 temporary file(s)" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.hdf5"]


def test_only_this_outputs_temp_files_are_removed(tmp_path):
    out = tmp_path / "a.hdf5"
    stale = [".a.hdf5.k3j_x9q2.tmp", ".a.hdf5.zzzzzzzz.tmp"]
    others = [".a.hdf5.h5.k3j_x9q2.tmp",  # a temp of a.hdf5.h5
              ".b.hdf5.k3j_x9q2.tmp", "a.hdf5.k3j_x9q2.tmp", ".a.hdf5.k3j_x9q2.tmp.bak", "a.hdf5"]
    for name in stale + others:
        (tmp_path / name).write_text("")
    assert col.remove_stale_temp_files(out) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(others)
