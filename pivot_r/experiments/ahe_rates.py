"""Where AHE's success goes: one checkpoint on the same `dev` episodes in sync and under AHE at several module rates,
data/results/ahe_rates.json (paper §3.4, notebook 06).

    python -m pivot_r.experiments.ahe_rates             run the evaluations still missing (each resumes), then the table
    python -m pivot_r.experiments.ahe_rates --dry-run   the evaluation commands, in order; run nothing

Under AHE the action module reads two inputs that may be old: the primitive (renewed at the parser's rate) and the
predicted waypoint feature F_M' (at the scene module's). On the simulated clock an output is visible from the next
control tick, so even a module at the action module's rate hands on what it computed one step before. The rows take
the loss apart: `one_tick` is that delay alone; `fresh_waypoint` renews F_M' every step, so only the primitive is
stale; `paper_seconds` runs the parser and the scene module at the paper's rates in Hz (3 and 10), the staleness in
seconds of the paper's executor, with the action module at this env's 10 Hz.

The checkpoint is the released PIVOT-R (`weights/pivot_r-cpu.pt`, what a clone has) with the `perceived` parser, so
that no row reads anything privileged, evaluated with `--dataset none`, as a clone holding only the weights can (its
training dataset is not committed; the dev seeds have a base of their own). Each row is paired with sync on the
same episodes.
"""
from __future__ import annotations

import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR, ROOT
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser
from pivot_r.core.paired import paired

CKPT = ROOT / "weights" / "pivot_r-cpu.pt"
PARSER = "perceived"
EVAL_DIR = RESULTS_DIR / "eval" / "ahe-rates"
OUT = RESULTS_DIR / "ahe_rates.json"


@dataclass(frozen=True)
class Row:
    name: str
    rates: tuple[float, float, float] | None   # parser, scene, action (Hz); None: sync
    what: str


ROWS = (
    Row("sync", None, "every module at every step, on that step's observation"),
    Row("ahe", (1.0, 10 / 3, 10.0), "the paper's proportions at this env's control rate (3 : 10 : 30)"),
    Row("one_tick", (10.0, 10.0, 10.0), "every module at every step, each output one step late"),
    Row("fresh_waypoint", (1.0, 10.0, 10.0), "F_M' renewed every step: only the primitive is stale (1 Hz)"),
    Row("paper_seconds", (3.0, 10.0, 10.0), "the paper's parser and scene rates in Hz; the action module at 10 Hz"),
)


def command(row: Row, ckpt: Path = CKPT, python: str = sys.executable) -> list[str]:
    """The evaluation of one row: the pipeline's dev episodes, seed and workers."""
    from pivot_r.pipeline import RunConfig

    run = RunConfig(preset="cpu", seed_set="dev")
    rates = ["--rates", *map(str, row.rates)] if row.rates else []  # exact: 3.33333 would drift the schedule
    return [python, "-m", "pivot_r.evaluate", "--ckpt", str(ckpt), "--levels", "1", "2", "3", "4",
            "--episodes", str(run.eval_episodes), "--parser", PARSER, "--executor", "ahe" if row.rates else "sync",
            *rates, "--seed", str(run.eval_seed), "--workers", str(run.workers), "--dataset", "none",
            "--out", str(EVAL_DIR / row.name)]


def build(summaries: dict[str, dict], command_line: str) -> dict:
    """ahe_rates.json from each row's evaluation summary (results.json), sync's first."""
    from pivot_r.evaluation.ahe import MODULES
    from pivot_r.evaluation.tables import _table_header, success_row

    sync = summaries["sync"]
    if any(s["policy"]["id"] != sync["policy"]["id"] for s in summaries.values()):
        raise ValueError("every row must evaluate the same checkpoint")
    header = _table_header(list(summaries.values()))  # one parser, one seed set, the same episodes
    if header["seed_set"] == "test":
        raise ValueError("the rates are a screen on the dev seeds; the test seeds are the record's alone")
    rows = {}
    for row in ROWS:
        if row.name not in summaries:
            continue
        s = summaries[row.name]
        out = {**success_row(s), "executor": s.get("executor", "sync"), "what": row.what,
               "rates_hz": dict(zip(MODULES, s["rates_hz"])) if row.rates else None}
        if row.name != "sync":
            pair = paired(sync, s, "sync", "ahe")
            out.update(delta=round(s["success"]["mean"] - sync["success"]["mean"], 2),
                       paired_with_sync={"only_sync": pair["sync_only"], "only_ahe": pair["ahe_only"],
                                         "p_value": pair["p_value"]})
        rows[row.name] = out
    return {"preset": "cpu", "parser": header["parser"], "seed_set": header["seed_set"],
            "checkpoint": sync["policy"]["id"], "clock": "simulated: every module's output visible at the next tick",
            "command": command_line, "rows": rows,
            "not_finished": [r.name for r in ROWS if r.name not in summaries]}


def main(argv=None) -> int:
    from pivot_r.evaluation.tables import load_summary

    p = ArgumentParser(prog="python -m pivot_r.experiments.ahe_rates", description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", type=Path, default=CKPT, help="the PIVOT-R checkpoint or release (default: the shipped one)")
    p.add_argument("--rows", nargs="+", default=[r.name for r in ROWS], choices=[r.name for r in ROWS],
                   help="which rows to run (default all; sync is always run: every row is paired with it)")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    if not args.ckpt.is_file():
        p.error(f"{args.ckpt}: no such checkpoint")
    chosen = [r for r in ROWS if r.name == "sync" or r.name in args.rows]
    for row in chosen:
        cmd = command(row, args.ckpt)
        print(f"[ahe_rates] {row.name}: {shlex.join(cmd)}", flush=True)
        finished = (EVAL_DIR / row.name / "results.json").is_file()
        if args.dry_run or finished:
            continue
        if subprocess.call(cmd) != 0:
            print(f"[ahe_rates] {row.name} stopped; run the same command again to resume", file=sys.stderr)
            return 1
    if args.dry_run:
        return 0
    summaries = {r.name: load_summary(EVAL_DIR / r.name) for r in chosen}
    try:
        doc = build(summaries, recorded_command("pivot_r.experiments.ahe_rates", argv))
    except ValueError as e:
        p.error(str(e))
    write_json(args.out, doc, indent=1)
    for name, r in doc["rows"].items():
        extra = (f"  {r['delta']:+.1f} (only sync {r['paired_with_sync']['only_sync']}, only AHE "
                 f"{r['paired_with_sync']['only_ahe']}, p = {r['paired_with_sync']['p_value']})") if name != "sync" else ""
        print(f"{name:15s} {r['mean']:5.1f} %{extra}")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
