"""The asynchronous hierarchical executor: rates, staleness, determinism, faults and clean shutdown, with a real
PIVOT-R (randomly initialised, smoke size), the real `grounded` parser and the real env."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from pivot_r.evaluation.ahe import Rates, SimulatedExecutor, ThreadedExecutor, check_output
from pivot_r.evaluation.ahe_policy import PolicyModules


@pytest.fixture(scope="module")
def runner():
    from pivot_r.encoders import make_image_encoder, make_text_encoder
    from pivot_r.evaluation.policy import PolicyRunner
    from pivot_r.models import get_preset, make_model

    image, text = make_image_encoder("simclip:random"), make_text_encoder("minilm")
    model = make_model("pivot_r", get_preset("smoke"), image.dim, text.dim)
    return PolicyRunner(model, image, text)


def modules(runner, parser="grounded"):
    from pivot_r.vlm import make_parser

    return PolicyModules(runner, make_parser(parser))


def play(env, executor, mods, seed=4, steps=25):
    obs, info = env.reset(seed=seed, options={"level": 2, "skill": "pick"})
    mods.reset()
    actions = []
    for _ in range(steps):
        action = executor.step(obs, info)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return np.array(actions)


def test_rates_rise_down_the_hierarchy():
    assert Rates().as_dict() == pytest.approx({"parser": 1.0, "scene": 10 / 3, "action": 10.0})
    assert Rates.paper().as_dict() == {"parser": 3.0, "scene": 10.0, "action": 30.0}
    with pytest.raises(ValueError, match="rise down the hierarchy"):
        Rates(10.0, 3.0, 30.0)
    with pytest.raises(ValueError, match="finite numbers > 0"):
        Rates(0.0, 3.0, 10.0)


def test_garbage_is_told_from_output():
    expect = {"action": (7,), "scene": (1, 49, 8)}
    assert check_output("action", np.zeros(7), expect) is None
    assert "not finite" in check_output("action", np.full(7, np.nan), expect)
    assert "shape" in check_output("scene", np.zeros((1, 49, 9)), expect)
    assert "not a primitive text" in check_output("parser", 3, expect)


def test_sync_runs_every_module_every_step_with_fresh_inputs(env, runner):
    mods = modules(runner)
    ex = SimulatedExecutor(mods, "sync", expect=mods.expect())
    actions = play(env, ex, mods, steps=12)
    report = ex.report()
    assert report["modules"]["parser"]["calls"] == report["modules"]["scene"]["calls"] == len(actions) == 12
    assert report["modules"]["parser"]["staleness_s_mean"] == 0 and report["modules"]["scene"]["staleness_s_mean"] == 0


def test_ahe_runs_each_module_at_its_rate_and_is_deterministic(env, runner):
    mods = modules(runner)
    runs = []
    for _ in range(2):
        ex = SimulatedExecutor(mods, "ahe", Rates(1.0, 10 / 3, 10.0), expect=mods.expect())
        runs.append((play(env, ex, mods, steps=21), ex.report()))
    (a, report), (b, _) = runs
    assert np.array_equal(a, b), "the simulated clock makes a run reproducible"
    m = report["modules"]
    assert m["action"]["calls"] == len(a) == 21
    assert m["parser"]["calls"] == 3                        # at 0, 1 and 2 s
    assert m["scene"]["calls"] == 7                         # at 0, 0.3, 0.6, 0.9 ... 1.8 s (every 3rd step)
    # a primitive is at most one parser period (plus its latency) old when the action module reads it
    assert 0 < m["parser"]["staleness_s_mean"] <= 1.0 and m["scene"]["staleness_s_mean"] <= 0.3 + 1e-9
    assert all(v == 0 for s in m.values() for v in s["faults"].values())


def test_a_charged_latency_makes_inputs_stale(env, runner):
    """SmolLM2's measured 19 s per call, charged while the fast grounded parser computes the answer: after the
    first (awaited) primitive, the call started at 1 s answers only at 20 s, so every action of a 2 s run reads the
    first, and no third call starts while the second is busy."""
    mods = modules(runner)
    ex = SimulatedExecutor(mods, "ahe", latency_ms={"parser": 19_000}, expect=mods.expect())
    play(env, ex, mods, steps=20)
    m = ex.report()["modules"]
    assert m["parser"]["calls"] == 2
    assert max(ex.stats["parser"].staleness_s) == pytest.approx(1.9)
    with pytest.raises(ValueError, match="charges the parser and the scene"):
        SimulatedExecutor(mods, latency_ms={"action": 1.0})


class Faulty:
    """Real modules with injected faults: the parser's second call raises and its third stalls, and every second
    output of the scene module is NaN."""

    def __init__(self, mods, stall_s: float):
        self.mods, self.stall_s, self.calls = mods, stall_s, {"parse": 0, "scene": 0}
        self.stall_started = threading.Event()

    def observe(self, obs, info):
        return self.mods.observe(obs, info)

    def parse(self, snapshot):
        self.calls["parse"] += 1
        if self.calls["parse"] == 2:
            raise RuntimeError("injected parser error")
        if self.calls["parse"] == 3:
            self.stall_started.set()
            time.sleep(self.stall_s)  # longer than the deadline: the control loop must not wait for it
        return self.mods.parse(snapshot)

    def predict_waypoint(self, snapshot, primitive):
        self.calls["scene"] += 1
        out = self.mods.predict_waypoint(snapshot, primitive)
        return out * float("nan") if self.calls["scene"] % 2 == 0 else out

    def act(self, snapshot, primitive, waypoint):
        return self.mods.act(snapshot, primitive, waypoint)


def test_faults_never_stop_the_loop_and_no_thread_survives_stop(env, runner):
    mods = modules(runner)
    faulty = Faulty(mods, stall_s=1.5)
    ex = ThreadedExecutor(faulty, "ahe", Rates(10.0, 10.0, 10.0), expect=mods.expect(),
                          deadline_s={"parser": 0.5})
    obs, info = env.reset(seed=4, options={"level": 2, "skill": "pick"})
    mods.reset()
    with ex:
        start, steps = time.perf_counter(), 0
        while time.perf_counter() - start < 3.0:
            action = ex.step(obs, info)
            assert action.shape == (7,) and np.isfinite(action).all()
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            if terminated or truncated:
                obs, info = env.reset(seed=5, options={"level": 2, "skill": "pick"})
            time.sleep(0.05)
    faults = ex.report()["modules"]
    assert faulty.stall_started.is_set()
    assert faults["parser"]["faults"]["raised"] == 1
    assert faults["parser"]["faults"]["stalled"] >= 1
    assert faults["scene"]["faults"]["garbage"] >= 1
    assert steps >= 20, "the control loop kept acting while the parser stalled"
    assert not [t for t in threading.enumerate() if t.name.startswith("ahe-")]


def test_stop_names_a_module_that_hangs(runner, env):
    mods = modules(runner)
    faulty = Faulty(mods, stall_s=3.0)
    ex = ThreadedExecutor(faulty, "ahe", Rates(10.0, 10.0, 10.0), expect=mods.expect())
    obs, info = env.reset(seed=4, options={"level": 2, "skill": "pick"})
    mods.reset()
    ex.start()
    ex.step(obs, info)
    assert faulty.stall_started.wait(10)
    with pytest.raises(RuntimeError, match="ahe-parser did not stop"):
        ex.stop(timeout_s=0.2)
    time.sleep(3.0)  # the hung call returns; the thread then sees the stop and ends
    assert not [t for t in threading.enumerate() if t.name.startswith("ahe-")]


def test_the_bench_times_both_modes_in_one_run(tmp_path):
    import json

    from pivot_r.bench import ahe as bench

    out = tmp_path / "bench_ahe.json"
    assert bench.main(["--presets", "cpu", "--parsers", "grounded", "--seconds", "1.5", "--sync-steps", "3",
                       "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    run = doc["results"]["cpu"]["grounded"]
    assert doc["command"].startswith("python -m pivot_r.bench ahe") and "cores" in doc["machine"]
    assert run["sync"]["steps"] == 3 and run["ahe"]["steps"] >= 5
    assert run["sync"]["modules"]["scene"]["calls"] == 3, "sync runs the scene module at every step"
    assert run["ahe"]["modules"]["scene"]["calls"] < run["ahe"]["steps"], "AHE runs it at its own, lower rate"
    assert run["ratio_sync_over_ahe"]["control_step_ms_mean"] > 0


def test_the_bench_caps_its_kernels_at_avx2_when_asked(tmp_path):
    """--isa avx2 runs in a child whose torch dispatches AVX2 kernels, and the result says so."""
    import json

    from pivot_r.bench import ahe as bench

    out = tmp_path / "bench_avx2.json"
    assert bench.main(["--presets", "cpu", "--parsers", "grounded", "--seconds", "0.5", "--sync-steps", "1",
                       "--isa", "avx2", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["isa"] == "avx2" and "(AVX2 kernels)" in doc["machine"]
    assert doc["results"]["cpu"]["grounded"]["ahe"]["steps"] >= 1


def test_evaluate_runs_a_checkpoint_under_ahe_and_records_its_rates(pick_cache, tmp_path):
    """`python -m pivot_r.evaluate --executor ahe`: a trained smoke checkpoint on the simulated clock, the grounded
    parser charged SmolLM2's latency; the log header and every record say what the executor did."""
    import json

    from pivot_r import evaluate as ev
    from pivot_r.evaluation.tables import load_summary
    from pivot_r.training import train as tr

    out = tmp_path / "run"
    assert tr.main(["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", "simclip:random", "--out", str(out),
                    "--steps", "3", "--threads", "1"]) == 0
    args = ["--ckpt", str(out / "last.pt"), "--levels", "1", "--skills", "pick", "--episodes", "1",
            "--parser", "grounded"]
    assert ev.main([*args, "--executor", "ahe", "--parser-latency-ms", "19400", "--out", str(tmp_path / "ahe")]) == 0
    first, *records = [json.loads(line) for line in (tmp_path / "ahe" / "episodes.jsonl").read_text().splitlines()]
    header = first["header"]
    assert header["executor"] == "ahe" and header["parser_latency_ms"] == 19400
    assert header["rates_hz"] == pytest.approx([1.0, 10 / 3, 10.0])
    used = records[0]["executor"]
    assert used["parser"]["calls"] <= 2 < used["action"]["calls"], "charged 19.4 s, the parser answers once"
    assert used["scene"]["calls"] < used["action"]["calls"]
    summary = load_summary(tmp_path / "ahe")
    assert summary["episodes"] == 1 and not summary["parser"]["privileged"]
    with pytest.raises(SystemExit):  # the action module runs at the control rate
        ev.main([*args, "--executor", "ahe", "--rates", "1", "3", "30", "--out", str(tmp_path / "bad")])

    # --dataset none (a clone with only released weights): the same run, its seeds unchecked and said so
    assert ev.main([*args, "--executor", "ahe", "--parser-latency-ms", "19400", "--dataset", "none",
                    "--out", str(tmp_path / "unchecked")]) == 0
    unchecked = load_summary(tmp_path / "unchecked")
    assert unchecked["training_dataset"] is None and summary["training_dataset"]["content_id"]
    assert unchecked["success"] == summary["success"] and unchecked["steps"] == summary["steps"]

    # ahe.json: the same checkpoint and episodes in sync beside AHE, with the bench's step times
    from pivot_r.bench import ahe as bench
    from pivot_r.experiments import ahe_success

    assert ev.main([*args, "--out", str(tmp_path / "sync")]) == 0
    assert bench.main(["--presets", "cpu", "--parsers", "grounded", "--seconds", "1", "--sync-steps", "2",
                       "--out", str(tmp_path / "bench.json")]) == 0
    doc_path = tmp_path / "ahe.json"
    assert ahe_success.main(["--sync", str(tmp_path / "sync"), "--ahe", str(tmp_path / "ahe"), "--bench",
                             str(tmp_path / "bench.json"), "--out", str(doc_path)]) == 0
    doc = json.loads(doc_path.read_text())
    assert set(doc["success"]) == {"sync", "ahe"} and doc["success"]["ahe"]["episodes_per_level"] == 1
    assert doc["rates_hz"] == pytest.approx({"parser": 1.0, "scene": 10 / 3, "action": 10.0})
    assert doc["timing"]["grounded"]["ratio"] > 0 and doc["control_step_p95_ms"] > 0
    assert doc["seed_set"] == "dev" and doc["paired"]["episodes"] == 1
    # ahe_rates.json: each AHE row paired with sync on the same episodes, rows not yet run listed
    from pivot_r.experiments import ahe_rates

    rates = ahe_rates.build({"sync": load_summary(tmp_path / "sync"), "ahe": load_summary(tmp_path / "ahe")}, "cmd")
    assert rates["rows"]["sync"]["rates_hz"] is None and rates["rows"]["ahe"]["rates_hz"]["parser"] == 1.0
    assert rates["rows"]["ahe"]["paired_with_sync"]["only_sync"] + rates["rows"]["ahe"]["paired_with_sync"][
        "only_ahe"] <= 1 and rates["not_finished"] == ["one_tick", "fresh_waypoint", "paper_seconds"]
    with pytest.raises(SystemExit):  # two AHE runs are no comparison
        ahe_success.main(["--sync", str(tmp_path / "ahe"), "--ahe", str(tmp_path / "ahe"), "--bench",
                          str(tmp_path / "bench.json"), "--out", str(tmp_path / "bad.json")])


def test_the_rate_rows_evaluate_one_checkpoint_on_the_dev_seeds(capsys, tmp_path):
    """python -m pivot_r.experiments.ahe_rates --dry-run: sync first, then each AHE row at its own rates, the shipped
    PIVOT-R with the perceived parser on the pipeline's dev episodes; a missing checkpoint is refused."""
    from pivot_r.experiments import ahe_rates

    assert ahe_rates.main(["--dry-run", "--rows", "one_tick"]) == 0
    sync, tick = [line.split(": ", 1) for line in capsys.readouterr().out.splitlines()]
    assert sync[0].endswith("sync") and "--executor sync" in sync[1] and "--rates" not in sync[1]
    assert "--executor ahe --rates 10.0 10.0 10.0" in tick[1] and "--parser perceived" in tick[1]
    assert all("--seed 10000" in c and str(ahe_rates.CKPT) in c for _, c in (sync, tick))
    assert all(r.rates is None or r.rates[-1] == 10.0 for r in ahe_rates.ROWS)  # the action module at 10 Hz
    with pytest.raises(SystemExit):
        ahe_rates.main(["--dry-run", "--ckpt", str(tmp_path / "none.pt")])
