"""`python -m pivot_r.record`: the run of record, the paper's comparison on the sealed `test` seeds.

    python -m pivot_r.record --dry-run     the pipeline commands of every row, in order
    python -m pivot_r.record               run them (each one resumes; run the same command again after a stop)
    python -m pivot_r.record --tables      data/results/main_table.json and generalization.json from the finished runs

It is a list of `python -m pivot_r.pipeline` runs on one dataset and one SimCLIP, all with `--seed-set test`:

    seed 0 (the main run `cpu`)     PIVOT-R, RT-1, BC-Z, GR-1 (main table first, generalisation last)
    seeds 1, 2 (`cpu-s1`, `cpu-s2`) PIVOT-R and GR-1 again, main table only
    perceived (`cpu`, evaluate)     PIVOT-R's seed 0 with the `perceived` parser: nothing privileged
    paper-inputs (`cpu-paper-inputs`) control: PIVOT-R without the perceived target
    object-tokens (`cpu-object-tokens`) control: GR-1 with every perceived object as its own token

No choice is made on these runs: the preset, its budget and every setting were chosen on `dev`
(docs/design.md §15). The rows and their intervals are `pivot_r.evaluation.record`.
"""
from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from dataclasses import dataclass

from pivot_r.core.command import recorded_command
from pivot_r.core.config import DATA_DIR, RESULTS_DIR
from pivot_r.core.io import write_json

SEEDS = (0, 1, 2)   # training seeds of PIVOT-R and GR-1


@dataclass(frozen=True)
class Run:
    """One pipeline run of the record: its name (a variant of the main run unless empty) and arguments."""
    name: str
    args: tuple[str, ...]

    def command(self, python: str = sys.executable) -> list[str]:
        dataset = str(DATA_DIR / "miniwave.hdf5")  # every run trains on the main run's data
        named = ("--name", self.name, "--dataset", dataset) if self.name else ()
        return [python, "-m", "pivot_r.pipeline", "--preset", "cpu", "--seed-set", "test", *named, *self.args]


def runs() -> list[Run]:
    """The record's runs, the main one first (it collects the data and pretrains SimCLIP for all)."""
    # the later runs reuse the main run's data, SimCLIP and maps. No run writes a table: the record's tables are
    # `--tables`, from all of them (a main run's tables stage would write a seed-0 main table under the record's
    # name, and a named run's an ablation file, though ablations are made on dev)
    seen = ("--variations", "seen", "--stages", "train", "evaluate")
    # the main run's seen levels first and its generalisation runs last: a record cut short has its main table
    # (the encoder probes, diagnostics, wait for that last run too)
    out = [Run("", ("--variations", "seen", "--stages", "collect", "pretrain", "maps", "train", "evaluate"))]
    out += [Run(f"s{k}", ("--train-seed", str(k), "--models", "pivot_r", "gr1", *seen)) for k in SEEDS[1:]]
    out.append(Run("", ("--parser", "perceived", "--models", "pivot_r", *seen)))
    out.append(Run("paper-inputs", ("--models", "pivot_r", "--set", "perceived_target=false", *seen)))
    out.append(Run("object-tokens", ("--models", "gr1", "--set", "perceived_objects=true", *seen)))
    out.append(Run("", ("--stages", "probe", "train", "evaluate")))
    return out


def row_runs() -> dict[str, list]:
    """Where each row's evaluations are (`seen`, levels 1-4), from the pipeline's own folder rules."""
    from pivot_r.pipeline import RunConfig

    def run(name: str, model: str, parser: str = "oracle"):
        return RunConfig(preset="cpu", name=name, parser=parser, seed_set="test").eval_dir(model, "seen")

    seeds = ["", *(f"s{k}" for k in SEEDS[1:])]
    return {"pivot_r": [run(n, "pivot_r") for n in seeds], "pivot_r_perceived": [run("", "pivot_r", "perceived")],
            "rt1": [run("", "rt1")], "bcz": [run("", "bcz")], "gr1": [run(n, "gr1") for n in seeds],
            "pivot_r_paper_inputs": [run("paper-inputs", "pivot_r")],
            "gr1_object_tokens": [run("object-tokens", "gr1")]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.record", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--dry-run", action="store_true", help="print the pipeline commands, run nothing")
    p.add_argument("--tables", action="store_true",
                   help="write main_table.json (and generalization.json) from the finished runs only")
    args = p.parse_args(argv)
    if args.tables:
        from pivot_r.evaluation.record import markdown, record_table
        from pivot_r.pipeline import RunConfig, generalization

        rows = row_runs()
        missing = [str(r) for paths in rows.values() for r in paths if not (r / "results.json").is_file()]
        if missing:
            print(f"[record] not finished: {len(missing)} run(s), first {missing[0]}", file=sys.stderr)
            return 1
        command = recorded_command("pivot_r.record", argv)
        table = record_table(rows, "cpu", command)
        print(f"[record] -> {write_json(RESULTS_DIR / 'main_table.json', table)}")
        print(markdown(table))
        seed0 = RunConfig(preset="cpu", seed_set="test")  # the main run (seed 0) under every variation
        if all((seed0.eval_dir(m, v) / "results.json").is_file() for m in seed0.models for v in seed0.variations):
            print(f"[record] -> {write_json(RESULTS_DIR / 'generalization.json', generalization(seed0, command))}")
        else:
            print("[record] generalization.json: the main run's variation runs are not finished", file=sys.stderr)
        return 0
    for run in runs():
        cmd = run.command()
        print(f"[record] {shlex.join(cmd)}", flush=True)
        if not args.dry_run and subprocess.call(cmd) != 0:
            print("[record] stopped; run the same command again to resume (every finished step is kept)",
                  file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
