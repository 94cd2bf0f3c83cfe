"""Control is time-based: the expert at 10 Hz and at 30 Hz does the same thing in the same time."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pivot_r.core import config
from pivot_r.dataset import hdf5 as data
from pivot_r.dataset.collect import collect
from pivot_r.sim import skills
from pivot_r.sim.env import EnvConfig, MiniWaveEnv


@pytest.fixture(scope="module")
def two_rates(tmp_path_factory):
    out = {}
    for hz in (10, 30):
        path = tmp_path_factory.mktemp(f"hz{hz}") / "demos.hdf5"
        summary = collect([1], list(skills.SKILLS), 3, seed=11, out=path, workers=2, image_size=16,
                          valid_fraction=0.0, progress=False, control_hz=hz)
        out[hz] = (summary, path)
    return out


def _by_seed(path):
    with data.open_dataset(path) as f:
        names = data.demo_names(f)
    demos = [data.load_demo(path, n) for n in names]
    return {int(d["attrs"]["seed"]): d for d in demos}


def test_expert_succeeds_at_both_rates(two_rates):
    for hz, (summary, _) in two_rates.items():
        assert summary["kept"] >= 0.95 * summary["attempted"], (hz, summary["per_skill"])


def test_same_durations_and_primitives_at_both_rates(two_rates):
    p10, p30 = two_rates[10][1], two_rates[30][1]
    d10, d30 = _by_seed(p10), _by_seed(p30)
    common = sorted(set(d10) & set(d30))
    assert len(common) >= 0.9 * len(d10)
    secs10 = np.mean([len(d10[s]["actions"]) / 10 for s in common])
    secs30 = np.mean([len(d30[s]["actions"]) / 30 for s in common])
    assert abs(secs30 - secs10) <= 0.15 * secs10, (secs10, secs30)
    diffs = []
    for s in common:  # one PAC frame per primitive, the same primitives in the same order, taking the same time
        runs10, runs30 = _runs(d10[s]["primitive"]), _runs(d30[s]["primitive"])
        assert [k for k, _ in runs10] == [k for k, _ in runs30], (d10[s]["attrs"]["skill"], runs10, runs30)
        for (_, n10), (_, n30) in zip(runs10, runs30):
            a, b = n10 / 10, n30 / 30
            diffs.append(abs(a - b) <= max(0.3, 0.25 * a))
    assert np.mean(diffs) >= 0.95, f"{np.mean(diffs):.2f} of primitives take the same time (0.3 s or 25 %)"


def _runs(labels):
    out = []
    for k in labels:
        if not out or out[-1][0] != k:
            out.append([k, 0])
        out[-1][1] += 1
    return out


def test_per_step_quantities_follow_dt():
    slow, fast = EnvConfig(control_hz=10), EnvConfig(control_hz=30)
    assert fast.max_pos_step == pytest.approx(slow.max_pos_step / 3)
    assert fast.step_limit("pick") == 3 * slow.step_limit("pick")
    env = MiniWaveEnv(render_obs=False, control_hz=30)
    assert env.dt == pytest.approx(1 / 30) and env.frame_skip * env.model.opt.timestep == pytest.approx(1 / 30)
    env.close()


@pytest.mark.parametrize("kwargs", [{"control_hz": 0}, {"control_hz": -10}, {"control_hz": float("nan")},
                                    {"timestep": 0}, {"timestep": -0.002}, {"control_hz": 1000},
                                    {"max_speed": float("inf")}])
def test_bad_rates_raise_clear_errors(kwargs):
    with pytest.raises(ValueError, match="control_hz|timestep|max_speed"):
        EnvConfig(**kwargs)


@pytest.mark.parametrize("name", ["expert_success.json", "expert_success_30hz.json"])
def test_time_limits_leave_room_over_the_longest_measured_demo(name):
    """Step limits are >= 1.5x the longest successful demo of the committed expert measurement."""
    summary = json.loads((config.RESULTS_DIR / name).read_text())
    for skill, row in summary["per_skill"].items():
        limit = skills.get(skill).time_limit_s
        assert limit >= 1.5 * row["max_seconds"], f"{skill}: limit {limit} s, longest demo {row['max_seconds']} s"
