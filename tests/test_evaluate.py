"""Closed-loop evaluation (`pivot_r.evaluation.evaluate`), run with real policies in the real simulator.

The policies are the scripted expert in closed loop (privileged, an upper bound: it must score what it
scored when collecting) and the all-zero action (a lower bound), so the harness must tell them apart.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pivot_r.core import workpool
from pivot_r.dataset.collect import OutputLock
from pivot_r.sim.seeds import episode_seed
from pivot_r.evaluate import main
from pivot_r.evaluation.episodes import EvalConfig, make_episode_jobs, training_data
from pivot_r.evaluation.evaluate import evaluate
from pivot_r.evaluation.log import EvaluationError, LOG_NAME, OUTCOME_KEYS, TIMING_FIELDS, open_log, read_log
from pivot_r.evaluation.tables import RESULTS_NAME, generalization_table, main_table, restrict_levels
from pivot_r.expert.policy import ExpertPolicy, ZeroPolicy
from pivot_r.sim.skills import SKILLS

ROOT = Path(__file__).resolve().parent.parent
SMALL = dict(levels=(1, 2), episodes=8, image_size=64, progress=False)  # every skill once per level
ZERO_SKILLS = ("pick", "place", "push_front", "knock_over")


def episodes(out) -> list[dict]:
    """The log's episode records, in file order (duplicates kept, so tests can count them)."""
    lines = (Path(out) / LOG_NAME).read_text().splitlines()
    return [json.loads(line) for line in lines[1:]]


def outcome(record: dict) -> dict:
    """A record without what depends on the machine (timings)."""
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "expert"
    return out, evaluate(ExpertPolicy, out, workers=1, replays=True, **SMALL)


@pytest.fixture(scope="module")
def zero_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "zeros"
    return out, evaluate(ZeroPolicy, out, workers=1, replays=True, skills=ZERO_SKILLS,
                         **{**SMALL, "episodes": 4})


def test_results_shape(expert_run, zero_run):
    out, s = expert_run
    assert set(s["success"]) == {"level_1", "level_2", "mean"}
    assert s["per_level"]["1"]["episodes"] == s["per_level"]["2"]["episodes"] == 8
    assert {k: v["episodes"] for k, v in s["per_skill"].items()} == {k: 2 for k in SKILLS}  # spread evenly
    assert s["episodes"] == 16 and s["episodes_per_level"] == 8 and s["phrasing"] == "test"
    assert s["seed"] == 10_000 and s["seed_set"] == "dev" and s["executor"] == "sync"
    assert s["parser"]["name"] == "oracle" and s["parser"]["privileged"] and "upper bound" in s["parser"]["note"]
    assert s["policy"] == {"name": "expert", "id": "pivot_r.expert.policy.ExpertPolicy", "privileged": True}
    assert zero_run[1]["policy"]["privileged"] is False
    for part in ("policy", "sim", "parser"):
        t = s["ms_per_step"][part]
        assert t["n"] == s["steps"] and 0 <= t["p50"] <= t["p95"], (part, t)
    assert s["ms_per_step"]["sim"]["mean"] > s["ms_per_step"]["policy"]["mean"]  # the expert is cheap, MuJoCo is not
    assert s["ms_per_step"]["policy_modules"]["step"]["n"] == s["steps"]          # the policy's own timings
    assert json.loads((out / RESULTS_NAME).read_text()) == json.loads(json.dumps(s))
    records = episodes(out)
    assert len(records) == 16 and len({r["key"] for r in records}) == 16
    for r in records:
        assert {"seed", "level", "skill", "instruction", "success", "steps", "parser_failures"} <= set(r)
        assert r["steps"] == len(r["ms"]["policy"]) and r["parser_failures"] == 0
        door = r["skill"] in ("open_door", "close_door")  # where the hand ended, w.r.t. the target (none: the door)
        assert (r["hand_offset_cm"] is None) == door == (r["closest_cm"] is None)
        assert 0 <= r["still_steps"] <= r["steps"] and (r["direction"] is not None) == (r["skill"] == "push_aside")
        if not door:
            assert len(r["hand_offset_cm"]) == 3 and 0 <= r["closest_cm"] <= math.hypot(*r["hand_offset_cm"]) + 0.1
    # results.json keeps every episode's outcome, column by column, in the log's order
    assert s["outcomes"] == {k: [r.get(k) for r in records] for k in OUTCOME_KEYS}


def test_a_results_file_from_before_the_outcomes_gains_them_from_its_log(zero_run, tmp_path):
    import shutil

    source, summary = zero_run
    out = tmp_path / "older"
    shutil.copytree(source, out)
    older = {k: v for k, v in summary.items() if k != "outcomes"}
    (out / RESULTS_NAME).write_text(json.dumps(older))
    again = evaluate(ZeroPolicy, out, workers=1, replays=True, skills=ZERO_SKILLS, **{**SMALL, "episodes": 4})
    assert again == json.loads((out / RESULTS_NAME).read_text()) == json.loads(json.dumps(summary))
    assert again["seconds"] == summary["seconds"]  # nothing was played again: the run's own timing stays


def test_the_harness_tells_the_expert_from_zeros(expert_run, zero_run):
    # the expert kept 412 of 416 demos when collecting (data/results/expert_success.json): ~99 %
    expert, zeros = expert_run[1], zero_run[1]
    assert expert["success"]["mean"] >= 87.5, expert["per_skill"]
    assert zeros["success"]["mean"] <= 25.0, zeros["per_skill"]
    assert expert["success"]["mean"] - zeros["success"]["mean"] >= 70


def test_replays_of_a_success_and_a_failure(expert_run, zero_run):
    success = expert_run[1]["replays"]["success"]
    assert success["matches_log"] and Path(success["path"]).read_text().startswith("<!DOCTYPE html>")
    assert expert_run[1]["replays"]["failure"] is None  # the expert did not fail here: nothing to show
    failure = zero_run[1]["replays"]["failure"]
    assert failure["matches_log"] and "MeshCat" in Path(failure["path"]).read_text()


def test_tables(expert_run, zero_run):
    table = main_table({"expert": expert_run[0], "zeros": zero_run[1]}, preset="smoke", command="make demo")
    assert set(table) == {"preset", "parser", "parser_privileged", "training_datasets", "seed_set", "command", "models"}
    assert table["parser"] == "oracle" and table["parser_privileged"] is True
    assert table["training_datasets"] == []  # scripted policies: trained on nothing
    trained = {**zero_run[1], "training_dataset": {"path": "d.hdf5", "content_id": "c0ffee"}}
    assert main_table({"zeros": trained}, preset="smoke", command="x")["training_datasets"] == ["c0ffee"]
    row = table["models"]["expert"]
    assert set(row) == {"level_1", "level_2", "mean", "ms_per_step", "episodes_per_level", "parser", "privileged",
                        "inputs"}
    assert row["mean"] == expert_run[1]["success"]["mean"] and row["episodes_per_level"] == 8
    # the expert reads the simulator; the zero policy reads nothing, so the oracle parser does not reach it
    assert row["privileged"] is True and [i["name"] for i in row["inputs"]] == ["simulator"]
    assert table["models"]["zeros"]["privileged"] is False and table["models"]["zeros"]["inputs"] == []
    general = generalization_table({"expert": {"seen": expert_run[1]}}, preset="smoke", command="x")
    assert general["models"]["expert"]["seen"] == general["models"]["expert"]["mean"] == row["mean"]
    with pytest.raises(ValueError, match="evaluated 'seen'"):
        generalization_table({"expert": {"unseen_table": expert_run[1]}}, preset="smoke", command="x")
    other = {**zero_run[1], "parser": {"name": "grounded", "privileged": False}}
    with pytest.raises(ValueError, match="one parser"):
        main_table({"expert": expert_run[1], "zeros": other}, preset="smoke", command="x")


def test_a_table_with_pivot_r_pairs_every_other_model_with_it_episode_by_episode(expert_run):
    s = expert_run[1]
    worse = {**s, "outcomes": {**s["outcomes"], "success": [False] * 4 + s["outcomes"]["success"][4:]}}
    solved = sum(s["outcomes"]["success"][:4])
    table = main_table({"pivot_r": s, "worse": worse}, preset="smoke", command="x")
    assert table["paired_with_pivot_r"] == {"worse": {"episodes": 16, "pivot_r_only": solved, "worse_only": 0,
                                                      "p_value": float(f"{2 * 0.5 ** solved:.3g}")}}
    assert "paired_with_pivot_r" not in main_table({"pivot_r": s}, preset="smoke", command="x")
    # the generalisation table pairs them per variation, on the levels it keeps
    ours, theirs = (restrict_levels(run, (2,)) for run in (s, worse))
    assert set(ours["outcomes"]["level"]) == {2} and len(ours["outcomes"]["key"]) == 8
    general = generalization_table({"pivot_r": {"seen": ours}, "worse": {"seen": theirs}}, preset="smoke", command="x")
    assert general["paired_with_pivot_r"]["worse"]["seen"]["episodes"] == 8


def test_same_seed_same_episodes_whatever_the_workers(expert_run, tmp_path):
    s = evaluate(ExpertPolicy, tmp_path / "w2", workers=2, **{**SMALL, "levels": (1,)})
    again = {r["key"]: outcome(r) for r in episodes(tmp_path / "w2")}
    first = {r["key"]: outcome(r) for r in episodes(expert_run[0]) if r["level"] == 1}
    assert again == first and s["workers"] == 2
    seeds = [j.seed for j in make_episode_jobs((1, 2), SKILLS, 8, 10_000)]
    assert len(set(seeds)) == 16
    assert not set(seeds) & {j.seed for j in make_episode_jobs((1, 2), SKILLS, 8, 10_001)}


def _cli(out, *extra) -> list[str]:
    return [sys.executable, "-m", "pivot_r.evaluate", "--policy", "expert", "--levels", "1", "2", "--episodes", "8",
            "--image-size", "64", "--workers", "2", "--out", str(out), *extra]


def _wait_for_records(out, n: int, proc, timeout: float = 90.0) -> int:
    deadline = time.time() + timeout
    while time.time() < deadline:
        log = Path(out) / LOG_NAME
        count = len(log.read_text().splitlines()) - 1 if log.exists() else 0
        if count >= n:
            return count
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"fewer than {n} episodes logged in {timeout} s")


def test_resume_after_the_run_is_killed(expert_run, tmp_path):
    out = tmp_path / "cli"
    env = {**os.environ, "PIVOT_R_SMOKE": "1", "MUJOCO_GL": "egl"}
    sessions = []
    try:
        # 1. SIGKILL the whole run: no clean-up at all, its workers are orphaned mid-episode
        first = subprocess.Popen(_cli(out), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 start_new_session=True)
        sessions.append(first.pid)
        _wait_for_records(out, 2, first)
        first.kill()
        first.wait()
        killed_at = len(episodes(out))
        assert killed_at < 16
        # 2. restart at once (the orphans are still finishing their episodes), then SIGTERM it: it stops at the
        #    next finished episode and says how to resume
        second = subprocess.Popen(_cli(out), cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  start_new_session=True)
        sessions.append(second.pid)
        _wait_for_records(out, killed_at + 2, second)
        second.send_signal(signal.SIGTERM)
        _, err = second.communicate(timeout=120)
        assert second.returncode == 130 and "run the same command again to resume" in err.decode()
        stopped_at = len(episodes(out))
        # 3. the same command finishes the rest
        third = subprocess.run(_cli(out), cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert third.returncode == 0, third.stderr
        assert "success_mean=" in third.stdout.splitlines()[-1]
    finally:
        for pid in sessions:  # any orphan of the killed run still alive (it logs nothing, see evaluate)
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    records = episodes(out)
    assert len(records) == 16 and len({r["key"] for r in records}) == 16  # nothing lost, nothing twice
    assert {r["key"]: outcome(r) for r in records} == {r["key"]: outcome(r) for r in episodes(expert_run[0])}
    results = json.loads((out / RESULTS_NAME).read_text())
    assert results["resumed_episodes"] == stopped_at and results["success"] == expert_run[1]["success"]
    assert results["command"].startswith("python -m pivot_r.evaluate --policy expert")
    # 4. once more over the finished log: nothing is played and the summary (its timing too) stays as it was
    written = (out / RESULTS_NAME).read_bytes()
    again = subprocess.run(_cli(out), cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert (out / RESULTS_NAME).read_bytes() == written and len(episodes(out)) == 16


def test_a_killed_worker_is_retried_with_the_same_results(expert_run, tmp_path, monkeypatch):
    marker = tmp_path / "killed-once"
    monkeypatch.setenv(workpool.KILL_EPISODE_ENV, "1")
    monkeypatch.setenv(workpool.KILL_MARKER_ENV, str(marker))
    evaluate(ExpertPolicy, tmp_path / "retry", workers=2, **{**SMALL, "levels": (2,), "episodes": 3})
    assert marker.exists()  # a worker really was SIGKILLed on the second episode
    records = {r["key"]: outcome(r) for r in episodes(tmp_path / "retry")}
    assert records == {k: outcome(r) for r in episodes(expert_run[0]) if (k := r["key"]) in records}
    assert len(records) == 3


def test_a_worker_that_keeps_dying_is_a_clear_error_not_a_hang(tmp_path):
    env = {**os.environ, "PIVOT_R_SMOKE": "1", "MUJOCO_GL": "egl", workpool.KILL_EPISODE_ENV: "0"}
    res = subprocess.run(_cli(tmp_path / "dead"), cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=180)  # a hang raises TimeoutExpired
    assert res.returncode == 1
    assert "evaluate: a worker died twice on episode (level=1, skill=pick" in res.stderr
    assert "signal SIGKILL" in res.stderr


def test_seeds_of_the_training_dataset_are_refused(small_dataset, tmp_path, capsys):
    # small_dataset was collected with --seed 3 over levels 1-2, pick and push_front, one episode each
    data = training_data(small_dataset)
    assert episode_seed(3, 1, "pick", 0) in data.seeds
    from pivot_r.dataset.hdf5 import content_sha256
    assert data.content_sha256 == content_sha256(small_dataset)  # what evaluation records of the training data
    with pytest.raises(ValueError, match="seeds that the training dataset .* holds"):
        evaluate(ExpertPolicy, tmp_path / "clash", levels=(1,), skills=("pick",), episodes=1, seed=3,
                 dataset=small_dataset, progress=False)
    assert not (tmp_path / "clash").exists()  # refused before anything was written
    with pytest.raises(EvaluationError, match="re-collected"):
        training_data(small_dataset, content_id="0" * 32)
    # a checkpoint names its dataset: the command line refuses the clash before it needs the model
    from pivot_r.training.checkpoint import FORMAT, VERSION, save_checkpoint

    ckpt = tmp_path / "last.pt"
    save_checkpoint({"format": FORMAT, "version": VERSION, "model": "pivot_r", "control_hz": 10.0,
                     "dataset": {"path": str(small_dataset), "content_id": data.content_id}}, ckpt)
    with pytest.raises(SystemExit) as exit_:
        main(["--ckpt", str(ckpt), "--levels", "1", "--skills", "pick", "--episodes", "1", "--seed", "3",
              "--out", str(tmp_path / "cli")])
    assert exit_.value.code == 2 and "holds (episode (level=1, skill=pick" in capsys.readouterr().err
    # a checkpoint whose dataset is gone is refused, unless told there is none to check (released weights)
    from pivot_r.evaluation.checkpoints import checkpoint_policy

    save_checkpoint({"format": FORMAT, "version": VERSION, "model": "pivot_r", "control_hz": 10.0,
                     "dataset": {"path": str(tmp_path / "gone.hdf5"), "content_id": data.content_id}}, ckpt)
    with pytest.raises(ValueError, match="is missing"):
        checkpoint_policy(ckpt)
    _, kwargs, unchecked = checkpoint_policy(ckpt, "none")
    assert unchecked is None and "dataset" not in kwargs and kwargs["control_hz"] == 10.0
    save_checkpoint({"format": FORMAT, "version": VERSION, "model": "pivot_r"}, ckpt)
    assert main(["--ckpt", str(ckpt), "--out", str(tmp_path / "cli")]) == 1
    assert "lacks control_hz, dataset" in capsys.readouterr().err


def test_training_seeds_replay_the_demos_scenes_and_no_table_takes_them(small_dataset, expert_run, tmp_path, capsys):
    """--training-seeds: a diagnostic of fit. The episodes are the demos' own scenes and instructions."""
    import h5py

    with h5py.File(small_dataset, "r") as f:
        demos = {int(g.attrs["seed"]): g.attrs["instruction"].decode() for g in f["data"].values()}
    out = tmp_path / "fit"
    assert main(["--policy", "expert", "--dataset", str(small_dataset), "--training-seeds", "--levels", "1", "2",
                 "--skills", "pick", "push_front", "--episodes", "2", "--out", str(out)]) == 0
    replayed = episodes(out)
    assert len(replayed) == 4 and {r["seed"] for r in replayed} <= training_data(small_dataset).seeds
    kept = [r for r in replayed if r["seed"] in demos]
    assert len(kept) >= 3 and all(r["instruction"] == demos[r["seed"]] for r in kept)  # the training phrasings
    s = json.loads((out / RESULTS_NAME).read_text())
    assert s["training_seeds"] and s["seed"] == 3 and s["phrasing"] == "train"
    with pytest.raises(ValueError, match="replayed the training seeds"):
        main_table({"expert": expert_run[1], "fit": {**s, "phrasing": "test"}}, preset="smoke", command="x")
    capsys.readouterr()
    for extra, message in ((["--seed", "3"], "drop --seed"), (["--episodes", "4"], "not scenes of the training")):
        with pytest.raises(SystemExit) as exit_:
            main(["--policy", "expert", "--dataset", str(small_dataset), "--training-seeds", "--levels", "1",
                  "--skills", "pick", "push_front", "--out", str(tmp_path / "x"), *extra])
        assert exit_.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(ValueError, match="needs the policy's training dataset"):
        evaluate(ExpertPolicy, tmp_path / "y", training_seeds=True, **SMALL)


def test_a_log_of_another_run_is_refused(expert_run):
    out = expert_run[0]
    with pytest.raises(EvaluationError, match=r"different evaluation \(policy: log 'pivot_r.expert.policy"):
        evaluate(ZeroPolicy, out, **SMALL)
    with pytest.raises(EvaluationError, match="seed: log 10000, this run 7"):
        evaluate(ExpertPolicy, out, seed=7, **SMALL)
    with OutputLock(out / LOG_NAME):
        with pytest.raises(EvaluationError, match="another evaluation is writing"):
            evaluate(ExpertPolicy, out, **SMALL)


def record(key: str = "1/pick/0", **changes) -> dict:
    """A complete episode record (the fields summaries read, as EpisodeRunner writes them)."""
    level, skill, episode = key.split("/")
    return {"key": key, "level": int(level), "skill": skill, "episode": int(episode), "seed": 1, "success": True,
            "steps": 10, "parser_failures": 0, "parser_errors": 0, "parser_error": None, "policy_privileged": False,
            "ms": {"policy": [1.0], "sim": [1.0], "parser": [0.1]}, "policy_timings": {}, **changes}


def test_a_torn_last_line_is_cut_off_and_a_damaged_one_refused(tmp_path):
    log = tmp_path / LOG_NAME
    header = EvalConfig(levels=(1,), episodes=1).identity("p")
    assert open_log(log, header) == {}
    good = log.read_bytes() + json.dumps(record()).encode() + b"\n"
    log.write_bytes(good + b'{"key": "1/pla')          # a write cut off by a crash
    assert list(open_log(log, header)) == ["1/pick/0"]
    assert log.read_bytes() == good                    # the next record starts on its own line
    log.write_bytes(good + b"garbage\n" + json.dumps(record("1/place/0")).encode() + b"\n")
    with pytest.raises(EvaluationError, match="line 3 is not JSON"):
        read_log(log)


@pytest.mark.parametrize("kwargs, message", [
    ({"parser": "gpt"}, "unknown parser 'gpt'; choose one of: oracle, grounded"),
    ({"parser": "hf-vlm"}, "hf-vlm parser is not wired into evaluation yet"),
    ({"variation": "dark"}, "unknown variation 'dark'"),
    ({"levels": (5,)}, "unknown instruction level 5"),
    ({"skills": ("fly",)}, "unknown skill 'fly'"),
    ({"episodes": 0}, "--episodes .* must be an integer >= 1, not 0"),
    ({"workers": 0}, "--workers must be an integer >= 1"),
    ({"seed": -1}, "--seed must be an integer >= 0"),
])
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EvalConfig(**kwargs)


def test_training_phrasings_are_a_diagnostic_that_no_table_takes(expert_run, tmp_path):
    from pivot_r.sim import instructions as I

    s = evaluate(ExpertPolicy, tmp_path / "train", phrasing="train", levels=(1,), episodes=8, image_size=64,
                 progress=False)
    assert s["phrasing"] == "train"

    def opens_with(split, record):  # level 1 templates are "verb {slot} ...": the words before the first slot
        return any(record["instruction"].startswith(t.split("{")[0]) for t in I.TEMPLATES[1][split][record["skill"]])

    trained = episodes(tmp_path / "train")
    held_out = [r for r in episodes(expert_run[0]) if r["level"] == 1]
    assert all(opens_with("train", r) and not opens_with("test", r) for r in trained), trained
    assert all(opens_with("test", r) and not opens_with("train", r) for r in held_out), held_out
    with pytest.raises(ValueError, match="used the training ones"):
        main_table({"expert": expert_run[1], "trained": s}, preset="smoke", command="x")
    with pytest.raises(EvaluationError, match="phrasing"):  # a log of held-out phrasings is not resumed
        evaluate(ExpertPolicy, expert_run[0], phrasing="train", **SMALL)
    with pytest.raises(ValueError, match="phrasing"):
        EvalConfig(phrasing="casual")


def test_a_looser_push_tolerance_is_a_diagnostic_that_no_table_takes(expert_run, tmp_path):
    """--push-ready-cm: the env (so the oracle) calls close to (push) done sooner; the run says so, its log is
    not another run's, and no table takes it."""
    from pivot_r.expert.demonstrator import Expert
    from pivot_r.sim.env import MiniWaveEnv

    def approach_steps(env):
        obs, info = env.reset(seed=7, options={"skill": "push_front", "level": 1})
        expert = Expert(env)
        expert.reset()
        n = 0
        while info["primitive"].name == "close to":
            action, _ = expert.act()
            *_, info = env.step(action)
            n += 1
        return n

    strict, loose = MiniWaveEnv(render_obs=False), MiniWaveEnv(render_obs=False, push_ready_m=0.03)
    try:
        assert approach_steps(loose) < approach_steps(strict)
    finally:
        strict.close(), loose.close()
    s = evaluate(ZeroPolicy, tmp_path / "loose", push_ready_m=0.03, levels=(1,), skills=("push_front",),
                 episodes=1, image_size=64, progress=False)
    assert s["push_ready_m"] == 0.03
    with pytest.raises(ValueError, match="loosened close to"):
        main_table({"expert": expert_run[1], "loose": s}, preset="smoke", command="x")
    with pytest.raises(ValueError, match="push-ready-cm"):
        EvalConfig(push_ready_m=0.5)


def test_grounded_parser_runs_in_the_loop(tmp_path):
    s = evaluate(ExpertPolicy, tmp_path / "grounded", parser="grounded", levels=(2,), episodes=2, image_size=64,
                 progress=False)
    assert s["parser"]["name"] == "grounded" and not s["parser"]["privileged"]
    assert s["ms_per_step"]["parser"]["n"] == s["steps"] and s["parser_errors"] == 0


def test_episode_runners_use_one_torch_thread_and_the_caller_keeps_its_own(tmp_path, monkeypatch):
    import torch

    seen = []
    real = torch.set_num_threads
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (seen.append(n), real(n)))
    before = torch.get_num_threads()
    real(2)
    try:
        evaluate(ExpertPolicy, tmp_path / "threads", workers=1, replays=True, levels=(1,), skills=("place",),
                 episodes=1, image_size=64)
        assert seen[0] == 1                       # the in-process runner: one thread, as each worker has
        assert torch.get_num_threads() == 2       # given back to the caller afterwards
    finally:
        real(before)


def test_seed_sets_are_named_and_a_table_of_record_takes_only_test_runs(expert_run, tmp_path, capsys):
    from pivot_r.sim.seeds import SEED_SETS, seed_set

    assert SEED_SETS == {"dev": 10_000, "test": 20_000}
    assert [seed_set(b) for b in (10_000, 20_000, 3)] == ["dev", "test", "other"]
    out, _ = expert_run
    assert main_table({"expert": out}, "cpu", "x")["seed_set"] == "dev"
    with pytest.raises(ValueError, match="test seeds only"):
        main_table({"expert": out}, "cpu", "x", record=True)
    with pytest.raises(SystemExit):
        main(["--policy", "expert", "--seed-set", "test", "--seed", "5", "--out", str(tmp_path / "both")])
    assert "--seed-set or --seed, not both" in capsys.readouterr().err
    assert main(["--policy", "expert", "--seed-set", "test", "--levels", "1", "--skills", "pick", "--episodes", "1",
                 "--out", str(tmp_path / "test")]) == 0
    s = json.loads((tmp_path / "test" / RESULTS_NAME).read_text())
    assert s["seed"] == 20_000 and s["seed_set"] == "test"
    assert main_table({"expert": tmp_path / "test"}, "cpu", "x", record=True)["seed_set"] == "test"
