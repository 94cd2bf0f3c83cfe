"""The registry of results: every file under `data/results/`, what kind of result it is, and what it is compared with.

Kinds (docs/design.md §15):
- `record`: evaluated on the sealed `test` seeds in the paper's condition, over several training seeds
  (`python -m pivot_r.record`).
- `ablation`: a variant of the paper's ablation table, on the `dev` seeds.
- `screen`: a run made to choose something (a preset, an input, a budget) on the `dev` seeds.
- `diagnostic`: a measurement of the harness, the encoder, a parser or a checkpoint, not a success rate to rank by.
- `superseded`: a result kept for the record of how the project got here; a newer run replaces it.

`python -m pivot_r.core.registry` writes `data/results/INDEX.md` from this table and each file's own `command`;
`tests/test_registry.py` fails when a file is missing from the registry, when the index is out of date, or when a
recorded command no longer parses with the current code or writes somewhere else than its file.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

KINDS = ("record", "ablation", "screen", "diagnostic", "superseded")


@dataclass(frozen=True)
class Result:
    path: str                   # under data/results/: a JSON file, or an evaluation folder (ending in "/")
    kind: str
    what: str                   # one line
    compared_with: str | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"{self.path}: kind {self.kind!r} is not one of {', '.join(KINDS)}")


MAIN = "main_table.json"
DEV = "main_table_dev.json"

# The screens and ablations made while choosing the `cpu` preset, and the main runs they compared with, left
# data/results/ on 2026-12-24: their commands no longer reproduced them (an input since removed, a main run since
# retrained, a command written by hand). docs/lab_notebook.md keeps their figures; git keeps the files.
RETIRED_AT = "efed949607e150c73cfe7ed095b316ee5bd137f0"   # `git show <commit>:data/results/<file>`

# What the simulator, expert, dataset, parsers, encoder and machine do, measured without a policy to rank.
_MEASUREMENTS = {
    "expert_success.json": "the expert's success per skill and level at 10 Hz",
    "expert_success_30hz.json": "the expert's success per skill and level at 30 Hz",
    "progress_agreement.json": "the progress checks against the expert's primitive labels",
    "rsc_frames.json": "robot-state-change and completion frames per primitive of the main dataset's demos",
    "observability.json": "colours, light and target visibility in the policy camera",
    "corruption.json": "what reading does with damaged dataset files",
    "corruption_checkpoints.json": "what loading does with damaged and foreign checkpoints",
    "parsing.json": "each parser's skill, target and primitive accuracy per level",
    "encoder_probe.json": "ridge probes from frozen tokens to object and gripper positions",
    "encoder_probe_details.json": "the probes per object, and on their own training frames",
    "encoder_variations.json": "the frozen encoder's read-outs under each variation",
    "bench_sim.json": "simulator and collection throughput",
    "bench_model.json": "encoder and model throughput and latency per preset",
    "bench_ahe.json": "control step, module latency and staleness in sync and under AHE",
    "bench_ahe_avx2.json": "the same for the cpu preset, every kernel library capped at AVX2 (--isa avx2)",
    "feature_distance.json": "D1 = |F_O - F_M| and D2 = |F_M' - F_M| along held-out demos, the cpu PIVOT-R",
}

# The ablation table's training runs (pivot_r.ablate's Variant.run, less "ablate-") that have been evaluated.
ABLATION_RUNS = ("ref", "next", "pac", "rsc", "interval", "final", "no_primitive", "pixel_decoder", "large_action",
                 "paper_inputs", "next_paper_inputs", "final_paper_inputs")

RESULTS: tuple[Result, ...] = (
    Result(MAIN, "record", "the table of record: the cpu preset in the paper's condition on the test seeds, PIVOT-R "
           "and GR-1 over training seeds 0-2, the perceived parser's row and two controls"),
    Result("generalization.json", "record", "the record's seed-0 models on levels 2-4 under each variation (seen, "
           "unseen table, changing light, more distractors), test seeds", MAIN),
    Result(DEV, "screen", "the cpu preset in the paper's condition (only PIVOT-R reads the parser's primitive and "
           "target), 5,000 steps: the four models, oracle parser, dev seeds"),
    Result("eval/cpu/", "screen", "its evaluations, and PIVOT-R with the perceived parser (nothing privileged)", DEV),
    Result("eval/cpu/test/", "record", "the record's seed-0 evaluations on the test seeds", MAIN),
    *(Result(f"eval/cpu-s{k}/test/", "record", f"PIVOT-R and GR-1 trained with seed {k}, test seeds", MAIN)
      for k in (1, 2)),
    Result("eval/cpu-paper-inputs/test/", "record", "control: PIVOT-R without the perceived target, test seeds", MAIN),
    Result("eval/cpu-object-tokens/test/", "record", "control: GR-1 with every perceived object as a token, test seeds",
           MAIN),
    Result("ahe.json", "ablation", "PIVOT-R with the perceived parser under AHE against sync, dev seeds", DEV),
    Result("eval/cpu-ahe/", "ablation", "its AHE evaluation", "ahe.json"),
    Result("ahe_rates.json", "ablation", "where AHE's success goes: the shipped PIVOT-R (perceived parser) in sync and "
           "under AHE at several module rates, dev seeds (python -m pivot_r.experiments.ahe_rates)", "ahe.json"),
    Result("eval/ahe-rates/", "ablation", "its evaluations, one folder a row", "ahe_rates.json"),
    Result("ablations.json", "ablation", "the paper's ablation table: variants of the record configuration at one "
           "2,000-step budget, each paired with its reference on the dev seeds (python -m pivot_r.ablate)"),
    *(Result(f"eval/cpu-ablate-{run}/", "ablation", f"the `{run}` variant's training, evaluated on the dev seeds",
             "ablations.json") for run in ABLATION_RUNS),
    Result("ablations_5000.json", "ablation", "chosen rows at the record's 5,000 steps, paired with the record's "
           "seed-0 PIVOT-R on the dev seeds (python -m pivot_r.ablate --steps 5000)"),
    *(Result(f"eval/cpu-ablate5000-{run}/", "ablation", f"the `{run}` variant at 5,000 steps, dev seeds",
             "ablations_5000.json") for run in ("final", "large_action")),
    *(Result(f"feature_distance_{name}.json", "ablation", f"D1 and D2 along held-out demos and dev rollouts, the "
             f"2,000-step {name} checkpoint of the ablation table", "ablations.json") for name in ("pac_rsc", "next")),
    Result("precision.json", "diagnostic", "bf16 autocast against fp32: an fp32 training of the record PIVOT-R "
           "(seed 0) beside the bf16 seeds' validation losses and its bf16 twin on the same dev episodes", DEV),
    Result("eval/cpu-fp32/", "diagnostic", "the fp32 PIVOT-R's dev evaluation", "precision.json"),
    *(Result(path, "diagnostic", what) for path, what in _MEASUREMENTS.items()),
)
BY_PATH = {r.path: r for r in RESULTS}


def results_dir() -> Path:
    from pivot_r.core.config import RESULTS_DIR

    return RESULTS_DIR


def registered(relative: str) -> Result | None:
    """The entry of a file under data/results/: its own, or that of the deepest registered folder holding it."""
    if relative in BY_PATH:
        return BY_PATH[relative]
    parts = relative.split("/")
    folders = ("/".join(parts[:k]) + "/" for k in range(len(parts) - 1, 0, -1))
    return next((BY_PATH[f] for f in folders if f in BY_PATH), None)


def unregistered(root: Path | None = None) -> list[str]:
    """Files under data/results/ that the registry does not name (INDEX.md aside)."""
    root = root or results_dir()
    files = (p.relative_to(root).as_posix() for p in sorted(root.rglob("*")) if p.is_file())
    return [f for f in files if f != "INDEX.md" and registered(f) is None]


def commands(result: Result, root: Path | None = None) -> list[str]:
    """Every `command` a result records: its file's (or, in a file of entries such as parsing.json, each entry's);
    for a folder, those of each of its results.json."""
    root = root or results_dir()
    path = root / result.path
    found = []
    for f in sorted(path.rglob("results.json")) if result.path.endswith("/") else [path]:
        try:
            doc = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(doc, dict):
            continue
        entries = [doc] if "command" in doc else [e for v in doc.values() if isinstance(v, dict) for e in v.values()]
        found += [e["command"] for e in entries if isinstance(e, dict) and isinstance(e.get("command"), str)]
    return found


def recorded_command(result: Result, root: Path | None = None) -> str | None:
    """The first command a result records (the index shows one)."""
    return next(iter(commands(result, root)), None)


def index_markdown(root: Path | None = None) -> str:
    lines = ["# data/results: the index", "",
             "Generated by `python -m pivot_r.core.registry` from the registry in `pivot_r/core/registry.py`; do not "
             "edit by hand. docs/results.md says what each kind means.",
             f"The screens made while choosing the `cpu` preset were retired on 2026-12-24 (docs/lab_notebook.md has "
             f"their figures): `git show {RETIRED_AT[:12]}:data/results/<file>` gives any of them.", ""]
    for kind in KINDS:
        rows = [r for r in RESULTS if r.kind == kind]
        lines += [f"## {kind} ({len(rows)})", ""]
        if not rows:
            lines += ["none yet", ""]
            continue
        lines += ["| result | what | compared with | command |", "|---|---|---|---|"]
        for r in rows:
            command = recorded_command(r, root)
            cell = f"`{command}`" if command else "not recorded"
            lines.append(f"| `{r.path}` | {r.what} | {f'`{r.compared_with}`' if r.compared_with else ''} | "
                         f"{cell.replace('|', chr(92) + '|')} |")
        lines.append("")
    return "\n".join(lines)


def main() -> int:
    from pivot_r.core.io import write_text

    missing = unregistered()
    if missing:
        print(f"not in the registry (pivot_r/core/registry.py): {', '.join(missing)}", file=sys.stderr)
        return 1
    out = write_text(results_dir() / "INDEX.md", index_markdown())
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
