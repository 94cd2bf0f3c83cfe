"""Shared fixtures. Everything here is built by the project itself (no downloads)."""
from __future__ import annotations

import os

os.environ.setdefault("PIVOT_R_SMOKE", "1")

import signal

import pytest

import pivot_r  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)


@pytest.fixture(scope="session")
def env():
    from pivot_r.sim.env import MiniWaveEnv

    e = MiniWaveEnv(image_size=64)
    yield e
    e.close()


@pytest.fixture(scope="session")
def fast_env():
    """No rendering: for rollouts whose images nobody looks at."""
    from pivot_r.sim.env import MiniWaveEnv

    e = MiniWaveEnv(render_obs=False)
    yield e
    e.close()


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    from pivot_r.dataset.collect import collect

    out = tmp_path_factory.mktemp("data") / "small.hdf5"
    summary = collect([1, 2], ["pick", "push_front"], 1, seed=3, out=out, workers=1, image_size=64,
                      valid_fraction=0.0, progress=False)
    assert summary["kept"] >= 3, summary
    return out


@pytest.fixture(scope="session")
def pick_cache(tmp_path_factory):
    """3 level-1 pick demos at 64 px (one of them valid) and their feature cache under SimCLIP's random init: what
    the training tests and the training plots train on."""
    from pivot_r.dataset.collect import collect
    from pivot_r.encoders import make_image_encoder
    from pivot_r.encoders.cache import build_cache

    root = tmp_path_factory.mktemp("pick_cache")
    path = root / "x.hdf5"
    summary = collect(levels=[1], skills=["pick"], episodes=3, seed=0, out=path, workers=1, image_size=64,
                      valid_fraction=0.34, progress=False)
    assert summary["kept"] == 3, summary
    cache = build_cache(path, make_image_encoder("simclip:random"), root / "x.cache.h5", progress=False)
    return {"dataset": path, "cache": cache, "root": root}


@pytest.fixture
def restore_signals():
    """collect and evaluate install SIGINT/SIGTERM handlers; put pytest's back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)
