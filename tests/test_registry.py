"""The results registry names every committed result, and data/results/INDEX.md is what it generates."""
from __future__ import annotations

import argparse
import importlib
import shlex
from pathlib import Path

import pytest

from pivot_r.core import registry


def test_every_result_file_is_registered_and_every_entry_exists():
    assert registry.unregistered() == []
    absent = [r.path for r in registry.RESULTS if not (registry.results_dir() / r.path).exists()]
    assert absent == []


def test_compared_with_names_a_registered_result():
    for r in registry.RESULTS:
        assert r.compared_with is None or r.compared_with in registry.BY_PATH, r


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="is not one of"):
        registry.Result("x.json", "main", "a kind the protocol does not know")


def test_a_new_file_is_reported_until_registered(tmp_path):
    (tmp_path / "eval" / "cpu").mkdir(parents=True)
    (tmp_path / "eval" / "cpu" / "results.json").write_text("{}")
    (tmp_path / "mystery.json").write_text("{}")
    assert registry.unregistered(tmp_path) == ["mystery.json"]


def test_the_index_is_up_to_date():
    index = registry.results_dir() / "INDEX.md"
    assert index.read_text() == registry.index_markdown(), "run `python -m pivot_r.core.registry`"


class _Parsed(Exception):
    def __init__(self, namespace):
        self.namespace = namespace


def _parsed(words, monkeypatch):
    """The argparse namespace `python -m <words>` gets from the current code, without running it."""
    module = importlib.import_module(words[0])
    if hasattr(module, "__path__"):  # a package run with -m: its __main__
        module = importlib.import_module(words[0] + ".__main__")
    original = argparse.ArgumentParser.parse_args

    def parse_only(self, args=None, namespace=None):
        raise _Parsed(original(self, args, namespace))

    with monkeypatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", parse_only)
        try:
            module.main(words[1:])
        except _Parsed as parsed:
            return parsed.namespace
    raise AssertionError(f"{shlex.join(words)}: main() returned without parsing its arguments")


def _under_results(path: Path) -> Path:
    """`path` in this checkout's data/results/: a command recorded in another checkout names its own absolute path."""
    parts = path.parts
    tail = next((parts[k + 2:] for k in range(len(parts) - 1) if parts[k:k + 2] == ("data", "results")), None)
    if tail is None:
        raise AssertionError(f"{path} is not under data/results/")
    return registry.results_dir().resolve().joinpath(*tail)


@pytest.mark.parametrize("result", [r for r in registry.RESULTS if r.kind != "superseded"], ids=lambda r: r.path)
def test_every_recorded_command_parses_and_writes_its_own_file(result, monkeypatch, capsys):
    """A committed command must still run with the current code (its arguments parse) and write where the result
    is: a `--out` inside the result, or the pipeline's tables naming it."""
    commands = registry.commands(result)
    if not commands:
        pytest.skip(f"{result.path} records no command")
    own = (registry.results_dir() / result.path).resolve()
    for command in commands:
        words = shlex.split(command)
        assert words[:2] == ["python", "-m"], command
        if words[2] == "pivot_r.pipeline":  # its dry run parses the command and names the tables it writes
            from pivot_r import pipeline

            assert pipeline.main([*words[3:], "--dry-run"]) == 0
            tables = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[pipeline] tables:")]
            assert tables and str(own) in tables[0], (command, tables)
            continue
        ns = _parsed(words[2:], monkeypatch)
        written = getattr(ns, "summary_json", None) or getattr(ns, "out", None)  # collect's result: its summary
        if written:
            out = _under_results(Path(written))
            companion = own.parent == out.parent and own.stem.startswith(out.stem + "_")  # encoder_probe's _details
            assert out == own or own in out.parents or companion, (command, out)
