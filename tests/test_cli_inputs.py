"""Issue 29: what the command lines do with bad input and with outputs that exist already.

Each test is an attack and its outcome: nothing is overwritten without --force (or --resume), every output is checked
before any work starts, one writer per output, and bad input is one line on stderr (exit status 1 or 2), never a
traceback. Everything here is tiny: 32-64 px images, one or two episodes, checks that stop before any training step.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pivot_r import evaluate as ev
from pivot_r import pipeline
from pivot_r.core import outputs
from pivot_r.dataset import collect as col
from pivot_r.evaluation.log import LOG_NAME, read_log
from pivot_r.evaluation.tables import RESULTS_NAME
from pivot_r.experiments import parsing as parse
from pivot_r.training import train as tr

ROOT = Path(__file__).resolve().parent.parent
ENCODER = "simclip:random"
TINY = ["--levels", "1", "--skills", "pick", "--image-size", "32", "--episodes-per-task", "1"]
# a folder no process may write into, root included (os.access says yes to root; /sys refuses the write itself)
UNWRITABLE = Path("/sys/pivot_r_cli_test")
needs_unwritable = pytest.mark.skipif(not Path("/sys").is_dir() or outputs._writable(Path("/sys")),
                                      reason="needs a /sys that refuses writes")


def one_line(capsys) -> str:
    """stderr of the call, which must be exactly one line (no traceback, no usage block)."""
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def refused(capsys, call, code: int = 2) -> str:
    """A command line that refuses: its exit status and its one line."""
    try:
        rc = call()
    except SystemExit as e:
        rc = e.code
    assert rc == code
    return one_line(capsys)


def train_args(data, out, *extra, steps: int = 2) -> list[str]:
    return ["--model", "pivot_r", "--preset", "smoke", "--dataset", str(data["dataset"]), "--cache",
            str(data["cache"]), "--image-encoder", ENCODER, "--text-encoder", "minilm", "--out", str(out),
            "--steps", str(steps), "--threads", "1", *extra]


# ------------------------------------------------------------------------ 1. nothing is overwritten without asking
def test_train_never_replaces_a_file_that_is_not_a_feature_cache(pick_cache, tmp_path, capsys):
    dataset = pick_cache["dataset"]
    before = dataset.read_bytes()
    line = refused(capsys, lambda: tr.main(train_args(pick_cache, tmp_path / "run", "--cache", str(dataset))))
    assert "is the training dataset" in line and dataset.read_bytes() == before
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    line = refused(capsys, lambda: tr.main(train_args(pick_cache, tmp_path / "run", "--cache", str(notes))))
    assert "is not a feature cache, so it is not replaced" in line and notes.read_text() == "my notes\n"
    assert not (tmp_path / "run").exists()  # refused before any folder was made
    # the library refuses it too, whoever calls it
    from pivot_r.core.outputs import OutputError
    from pivot_r.encoders import make_image_encoder
    from pivot_r.encoders.cache import build_cache

    with pytest.raises(OutputError, match="not a feature cache"):
        build_cache(dataset, make_image_encoder(ENCODER), notes, progress=False)
    assert notes.read_text() == "my notes\n"


def test_train_reuses_a_feature_cache_of_its_dataset_and_encoder(pick_cache, tmp_path, capsys):
    cache = pick_cache["cache"]
    stamp = cache.stat().st_mtime_ns
    assert tr.main(train_args(pick_cache, tmp_path / "run")) == 0
    assert cache.stat().st_mtime_ns == stamp  # reused as it was, not rebuilt
    assert (tmp_path / "run" / "last.pt").is_file()
    assert not list((tmp_path / "run").glob("*.lock"))  # the run's lock is gone with it


def test_collect_refuses_an_existing_dataset_unless_forced(tmp_path, capsys, restore_signals):
    out = tmp_path / "demos.hdf5"
    assert col.main([*TINY, "--out", str(out)]) == 0
    before = out.read_bytes()
    capsys.readouterr()
    line = refused(capsys, lambda: col.main([*TINY, "--out", str(out)]))
    assert f"--out {out} exists (a dataset" in line and "pass --force" in line
    assert out.read_bytes() == before
    with pytest.raises(ValueError, match="pass --force"):  # and from Python
        col.collect([1], ["pick"], 1, seed=0, out=out, image_size=32, progress=False)
    summary = tmp_path / "summary.json"
    summary.write_text("{}")
    line = refused(capsys, lambda: col.main([*TINY, "--out", str(tmp_path / "b.hdf5"), "--summary-json", str(summary)]))
    assert "--summary-json" in line and "exists" in line and not (tmp_path / "b.hdf5").exists()
    assert col.main([*TINY, "--out", str(out), "--force"]) == 0  # asked: replaced
    assert out.read_bytes() != before


def test_parse_checks_its_out_before_the_measurement(tmp_path, capsys, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("the measurement ran before --out was checked")

    monkeypatch.setattr(parse, "measure", no_work)
    for name, text in (("list.json", "[1, 2]"), ("other.json", '{"encoders": {"simclip": 1}}'),
                       ("broken.json", "{not json")):
        path = tmp_path / name
        path.write_text(text)
        line = refused(capsys, lambda: parse.main(["--parser", "oracle", "--out", str(path)]))
        assert f"--out {path}" in line and "--force" in line and path.read_text() == text
    monkeypatch.undo()
    other = tmp_path / "other.json"
    assert parse.main(["--parser", "oracle", "--levels", "1", "--episodes", "1", "--rollouts", "1", "--out",
                       str(other), "--force"]) == 0
    assert list(json.loads(other.read_text())) == ["parsers"]  # asked: replaced, not merged


def _fake_checkpoint(path: Path, model: str, preset: str = "cpu", step: int = 0, **changes) -> None:
    """A checkpoint as the pipeline reads it (only its preset and step, with the digest every load checks): the
    preset as `model` resolves it."""
    from pivot_r.models import resolve_config
    from pivot_r.models.config import PRESETS
    from pivot_r.training.checkpoint import FORMAT, VERSION, save_checkpoint

    cfg = resolve_config(model, PRESETS[preset].override(**changes), 340, 384)
    path.parent.mkdir(parents=True)
    save_checkpoint({"format": FORMAT, "version": VERSION, "preset": cfg.to_dict(), "step": step}, path)


def test_a_set_that_changes_a_trained_run_needs_its_own_name(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "DATA_DIR", tmp_path)
    ckpt = pipeline.RunConfig().ckpt("pivot_r")
    _fake_checkpoint(ckpt, "pivot_r")
    before = ckpt.read_bytes()
    line = refused(capsys, lambda: pipeline.main(["--dry-run", "--models", "pivot_r", "--set", "steps=40"]))
    assert "is trained with other settings (steps 5000 there, 40 here)" in line and "its own --name" in line
    assert ckpt.read_bytes() == before
    assert pipeline.main(["--dry-run", "--models", "pivot_r"]) == 0  # its own settings: resumes as before
    assert pipeline.main(["--dry-run", "--models", "pivot_r", "--name", "s40", "--set", "steps=40"]) == 0
    assert "checkpoints/cpu-s40/pivot_r" in capsys.readouterr().out
    # a GR-1 trained before the cpu preset gave the parser's target to PIVOT-R alone is another run now
    _fake_checkpoint(pipeline.RunConfig().ckpt("gr1"), "gr1", perceived_target=True)
    line = refused(capsys, lambda: pipeline.main(["--dry-run", "--models", "gr1"]))
    assert "perceived_target True there, False here" in line


def test_a_finished_training_is_not_run_again(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "DATA_DIR", tmp_path)
    monkeypatch.setattr(pipeline, "unfinished_encoder", lambda cfg: None)  # no SimCLIP is pretrained in tmp_path
    _fake_checkpoint(pipeline.RunConfig().ckpt("pivot_r"), "pivot_r", step=5000)
    _fake_checkpoint(pipeline.RunConfig().ckpt("gr1"), "gr1", step=4000)  # cut short: trains on
    calls = []
    monkeypatch.setattr(pipeline.subprocess, "call", lambda cmd: calls.append(cmd) or 0)
    assert pipeline.main(["--models", "pivot_r", "gr1", "--stages", "train"]) == 0
    assert "finished already, not run again: pivot_r" in capsys.readouterr().out
    assert [c[c.index("--model") + 1] for c in calls] == ["gr1"]


# ------------------------------------------------------------------------------------- 2. one writer per output
def test_a_second_training_run_on_one_out_is_refused(pick_cache, tmp_path, capsys):
    out = tmp_path / "shared"
    cmd = [sys.executable, "-m", "pivot_r.train", *train_args(pick_cache, out, "--no-preload", steps=100_000)]
    first = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.time() + 240
        while not (out / "last.pt.lock").exists():
            assert first.poll() is None and time.time() < deadline, "the first run never took its lock"
            time.sleep(0.2)
        line = refused(capsys, lambda: tr.main(train_args(pick_cache, out, "--resume", "--seed", "1")), code=1)
        assert line == f"train: another training run is writing {out / 'last.pt'} (lock {out / 'last.pt.lock'})"
        assert first.poll() is None  # the first run goes on
    finally:
        first.kill()
        first.wait(timeout=60)


# ------------------------------------------------------------------------- 7. bad input: one line, not a traceback
BAD_TRAIN = [
    (["--steps", "0"], "ModelConfig.steps must be a positive integer, not 0"),
    (["--lr", "nan"], "ModelConfig.lr must be a number in [1e-09, 1.0], not nan"),
    (["--set", "heads=3"], "ModelConfig.d_model (32) must be a multiple of heads (3)"),
    (["--set", "dropout=5"], "ModelConfig.dropout must be a number in [0.0, 0.9], not 5.0"),
    (["--set", "foo=1"], "--set takes KEY=VALUE with KEY one of: scene_layers"),
    (["--set", "num_tokens=3"], "--set num_tokens: a real run takes"),
    (["--threads", "0"], "--threads must be >= 1"),
    (["--dataset", "missing.hdf5"], "--dataset missing.hdf5: no such dataset file"),
]


@pytest.mark.parametrize("extra, message", BAD_TRAIN, ids=[" ".join(a) for a, _ in BAD_TRAIN])
def test_train_bad_input_is_one_line(pick_cache, tmp_path, capsys, extra, message):
    line = refused(capsys, lambda: tr.main(train_args(pick_cache, tmp_path / "run", *extra)))
    assert line.startswith("python -m pivot_r.train: error: ") and message in line
    assert list(tmp_path.iterdir()) == []  # nothing made


@needs_unwritable
def test_train_refuses_an_unwritable_out_and_makes_no_folder(pick_cache, tmp_path, capsys):
    line = refused(capsys, lambda: tr.main(train_args(pick_cache, UNWRITABLE / "run")))
    assert line.endswith(f"--out {UNWRITABLE / 'run'}: folder /sys is not writable")
    (tmp_path / "a_file").write_text("")
    line = refused(capsys, lambda: tr.main(train_args(pick_cache, tmp_path / "a_file")))
    assert "is a file; name a folder" in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into any folder")
def test_train_refuses_a_read_only_out(pick_cache, tmp_path, capsys):
    locked = tmp_path / "read_only"
    locked.mkdir(mode=0o555)
    line = refused(capsys, lambda: tr.main(train_args(pick_cache, locked / "run")))
    assert f"folder {locked} is not writable" in line and list(locked.iterdir()) == []


@pytest.fixture(scope="module")
def zero_eval(tmp_path_factory):
    """A finished evaluation of the zero policy: levels 1 and 2, one pick episode each... and one more each."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    out = tmp_path_factory.mktemp("eval") / "zeros"
    try:
        assert ev.main(eval_args(out)) == 0
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
    return out


def eval_args(out, episodes: int = 2, *extra) -> list[str]:
    return ["--policy", "zeros", "--levels", "1", "2", "--skills", "pick", "--episodes", str(episodes),
            "--image-size", "32", "--out", str(out), *extra]


def _edit_log(out: Path, edit) -> None:
    lines = (out / LOG_NAME).read_text().splitlines()
    header, records = lines[0], [json.loads(line) for line in lines[1:]]
    (out / LOG_NAME).write_text("\n".join([header, *(json.dumps(r) for r in edit(records))]) + "\n")


def test_evaluate_refuses_a_log_record_with_fields_missing(zero_eval, tmp_path, capsys, restore_signals):
    out = tmp_path / "damaged"
    shutil.copytree(zero_eval, out)

    def strip(records):
        for k in ("success", "ms"):
            del records[1][k]
        return records

    _edit_log(out, strip)
    capsys.readouterr()
    line = refused(capsys, lambda: ev.main(eval_args(out)), code=1)
    assert line == (f"evaluate: {out / LOG_NAME}: line 3 is not a complete episode record (lacks success, ms); "
                    "the log is damaged (delete it to start over)")


@needs_unwritable
def test_evaluate_refuses_an_unwritable_out(capsys):
    line = refused(capsys, lambda: ev.main(eval_args(UNWRITABLE / "eval")))
    assert line.endswith(f"--out {UNWRITABLE / 'eval'}: folder /sys is not writable")


@pytest.mark.parametrize("extra, message", [
    (["--variation", "moon"], "unknown variation 'moon'; choose one of: seen"),
    (["--control-hz", "0"], "--control-hz: EnvConfig.control_hz must be a finite number > 0, not 0.0"),
    (["--levels", "1", "1"], "--levels names a level more than once"),
    (["--out", "results.txt"], "--out must end in .json"),
])
def test_parse_bad_input_is_one_line(tmp_path, capsys, monkeypatch, extra, message):
    monkeypatch.setattr(parse, "measure", lambda *a, **k: pytest.fail("measured with bad input"))
    line = refused(capsys, lambda: parse.main(["--parser", "oracle", "--out", str(tmp_path / "p.json"), *extra]))
    assert line.startswith("python -m pivot_r.parse: error: ") and message in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("setting, message", [
    ("foo=1", "train pivot_r: --set takes KEY=VALUE with KEY one of"),
    ("gr1:heads=3", "train gr1: ModelConfig.d_model (128) must be a multiple of heads (3)"),
    ("dropout=5", "ModelConfig.dropout must be a number in [0.0, 0.9], not 5.0"),
])
def test_pipeline_checks_every_set_before_any_stage(tmp_path, monkeypatch, capsys, setting, message):
    monkeypatch.setattr(pipeline, "DATA_DIR", tmp_path)
    monkeypatch.setattr(pipeline.subprocess, "call", lambda cmd: pytest.fail(f"a stage ran: {cmd}"))
    line = refused(capsys, lambda: pipeline.main(["--name", "x", "--set", setting]))
    assert line.startswith("python -m pivot_r.pipeline: error: ") and message in line


def test_pipeline_tables_of_a_damaged_results_file_are_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "RESULTS_DIR", tmp_path)
    run = pipeline.RunConfig(models=("pivot_r",)).eval_dir("pivot_r", "seen")
    run.mkdir(parents=True)
    (run / RESULTS_NAME).write_text("{not json")
    line = refused(capsys, lambda: pipeline.main(["--stages", "tables", "--models", "pivot_r"]), code=1)
    assert line.startswith(f"[pipeline] tables: {run / RESULTS_NAME}: not an evaluation summary")


@pytest.mark.parametrize("argv, message", [
    (["sim", "--steps", "0"], "--steps and --episodes must be >= 1"),
    (["sim", "--image-size", "5"], "--image-size: image_size must be an int in [16, 1024]"),
    (["model", "--threads", "0"], "--threads must be >= 1"),
    (["model", "--seconds", "nan"], "--seconds must be a finite number > 0"),
    (["model", "--out", "bench.txt"], "--out must end in .json"),
    (["juggle"], "invalid choice: 'juggle'"),
])
def test_bench_bad_input_is_one_line(capsys, argv, message):
    from pivot_r.bench.__main__ import main as bench

    line = refused(capsys, lambda: bench(argv))
    assert line.startswith("python -m pivot_r.bench") and message in line


@needs_unwritable
def test_bench_refuses_an_unwritable_out_before_measuring(capsys):
    from pivot_r.bench.__main__ import main as bench

    for name in ("sim", "model"):
        line = refused(capsys, lambda: bench([name, "--out", str(UNWRITABLE / "b.json")]))
        assert line.endswith("folder /sys is not writable")


@pytest.mark.parametrize("module", ["collect", "train", "evaluate", "parse", "pipeline"])
def test_a_malformed_option_is_one_line_too(module, capsys):
    """argparse's own errors (a word where a number goes): one line, not the usage block."""
    main = {"collect": col.main, "train": tr.main, "evaluate": ev.main, "parse": parse.main,
            "pipeline": pipeline.main}[module]
    flag = {"collect": "--workers", "train": "--steps", "evaluate": "--episodes", "parse": "--episodes",
            "pipeline": "--eval-episodes"}[module]
    line = refused(capsys, lambda: main([flag, "many"]))
    assert line.startswith(f"python -m pivot_r.{module}: error: ") and "invalid int value: 'many'" in line


# --------------------------------------------------------------------------------------------------- 8. in part
def test_collect_refuses_repeated_levels_and_skills(tmp_path, capsys):
    out = tmp_path / "x.hdf5"
    for args, message in ((["--levels", "1", "1", "--skills", "pick"], "--levels names 1 more than once"),
                          (["--levels", "1", "--skills", "pick", "pick"], "--skills names pick more than once"),
                          (["--levels", "1", "--skills", "pick", "--episodes-per-skill", "pick=1", "pick=2"],
                           "--episodes-per-skill names pick more than once")):
        line = refused(capsys, lambda: col.main([*args, "--image-size", "32", "--out", str(out)]))
        assert message in line
    assert list(tmp_path.iterdir()) == []


def test_a_rerun_with_fewer_episodes_keeps_the_finished_results(zero_eval, tmp_path, capsys, restore_signals):
    out = tmp_path / "finished"
    shutil.copytree(zero_eval, out)
    written = (out / RESULTS_NAME).read_bytes()
    assert json.loads(written)["episodes"] == 4
    capsys.readouterr()
    line = refused(capsys, lambda: ev.main(eval_args(out, 1)), code=1)
    assert line.startswith(f"evaluate: {out / RESULTS_NAME} summarises a finished run of 4 episodes (levels [1, 2], "
                           "2 per level), 2 of which this run of 2 does not ask for") and "--force" in line
    assert (out / RESULTS_NAME).read_bytes() == written
    assert ev.main(eval_args(out)) == 0 and (out / RESULTS_NAME).read_bytes() == written  # the same run: kept
    assert ev.main(eval_args(out, 1, "--force")) == 0  # asked: rewritten with the episodes asked for
    assert json.loads((out / RESULTS_NAME).read_text())["episodes"] == 2


def test_a_repeated_episode_with_another_outcome_is_refused(zero_eval, tmp_path, capsys, restore_signals):
    out = tmp_path / "twice"
    shutil.copytree(zero_eval, out)
    # the same outcome twice (a worker killed after logging its episode, retried) is fine: other timings only
    _edit_log(out, lambda rs: rs + [{**rs[0], "seconds": 99.0, "ms": {k: [9.9] for k in rs[0]["ms"]}}])
    assert len(read_log(out / LOG_NAME)[1]) == 4
    _edit_log(out, lambda rs: rs + [{**rs[0], "success": not rs[0]["success"], "steps": 3}])
    first = json.loads((out / LOG_NAME).read_text().splitlines()[1])
    capsys.readouterr()
    line = refused(capsys, lambda: ev.main(eval_args(out)), code=1)
    assert line == (f"evaluate: {out / LOG_NAME}: line 7 logs episode 1/pick/0 again, with another outcome than line 2 "
                    f"(steps {first['steps']} then 3; success {first['success']} then {not first['success']}); the log "
                    "is damaged or two runs wrote it (delete it to start over)")


SHUTDOWN = """
import sys
from pivot_r.dataset.frame_source import HDF5Frames
import pivot_r.dataset.frame_source as module

frames = HDF5Frames(sys.argv[1])
frames.read("demo_0", [0, 1])
if sys.argv[2] == "torn-down":  # what interpreter exit does to a module that outlives the collector: its names go
    for name in list(vars(module)):
        if name != "__builtins__":
            setattr(module, name, None)
    del frames
else:  # left for the interpreter to collect at exit
    module.kept = frames
"""


@pytest.mark.parametrize("how", ["torn-down", "kept"])
def test_hdf5_frames_close_quietly_at_interpreter_exit(small_dataset, how):
    r = subprocess.run([sys.executable, "-c", SHUTDOWN, str(small_dataset), how], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 0 and r.stderr == "", r.stderr
