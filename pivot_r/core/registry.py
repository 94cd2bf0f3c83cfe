"""The registry of results: every file under `data/results/`, what kind of result it is, and what it is compared with.

Kinds (docs/design.md §15):
- `record`: evaluated on the sealed `test` seeds in the paper's condition, over several training seeds
  (`python -m pivot_r.record`). None yet.
- `ablation`: a variant of the paper's ablation table, on the `dev` seeds.
- `screen`: a run made to choose something (a preset, an input, a budget) on the `dev` seeds. The current main
  table is one: every choice behind it was made on its own episodes, and its models read a privileged input.
- `diagnostic`: a measurement of the harness, the encoder, a parser or a checkpoint, not a success rate to rank by.
- `superseded`: a result kept for the record of how the project got here; a newer run replaces it.

`python -m pivot_r.core.registry` writes `data/results/INDEX.md` from this table and each file's own `command`;
`tests/test_registry.py` fails when a file is missing from the registry, or the index is out of date.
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
PAPER_INPUTS = "ablation_paper-inputs.json"
S700 = "ablation_s700-control.json"

# The `cpu` preset's screens before the s700 screens compared with the main run of their day: PAPER_INPUTS until
# the preset took the perceived target, then the perceived runs (docs/lab_notebook.md has the dates).
_SCREENS = {
    "noise03": "DART-style action noise 0.3 while collecting", "drift02": "drift noise 0.2 while collecting",
    "kpstate": "keypoint locations in the state MLP", "kponly": "the keypoint readout alone as image tokens",
    "hist1": "one frame and one state of history", "long": "PIVOT-R trained 12,000 steps",
    "privileged": "the privileged target offset as an input (reads the simulator)",
    "perceived": "the perceived target offset as an input", "perceived-noscene": "perceived target, no scene loss",
    "perceived-rebuilt": "perceived target, rebuilt cache", "perceived-actprompt": "perceived target, action prompt",
    "perceived-la4": "perceived target, 2 scene and 4 action layers", "perceived-s1": "perceived target, seed 1",
    "perceived-s0": "perceived target, seed 0", "perceived-r4": "perceived target, a retraining",
    "perceived-wpos": "perceived target, waypoint position loss",
    "perceived-lag10": "perceived target and primitive_lag 10: the cpu preset's main run itself",
}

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
    "feature_distance.json": "D1 = |F_O - F_M| and D2 = |F_M' - F_M| along held-out demos, the cpu PIVOT-R",
}

RESULTS: tuple[Result, ...] = (
    Result(MAIN, "superseded", "the cpu preset until 2026-12-24: the four models, every one reading the parser's "
           "choice of target (privileged), dev seeds"),
    Result("generalization.json", "superseded", "that run on levels 2-4 under each variation", MAIN),
    Result("eval/cpu-shared-target/", "superseded", "that run's evaluations", MAIN),
    Result(DEV, "screen", "the cpu preset in the paper's condition (only PIVOT-R reads the parser's primitive and "
           "target), 5,000 steps: the four models, oracle parser, dev seeds"),
    Result("eval/cpu/", "screen", "its evaluations, and PIVOT-R with the perceived parser (nothing privileged)", DEV),
    Result("ahe.json", "ablation", "PIVOT-R with the perceived parser under AHE against sync, dev seeds", DEV),
    Result("eval/cpu-ahe/", "ablation", "its AHE evaluation", "ahe.json"),
    Result(PAPER_INPUTS, "superseded", "the main run until 2026-12-21: the four models on the paper's inputs", MAIN),
    Result("generalization_paper-inputs.json", "superseded", "its generalisation table", PAPER_INPUTS),
    Result("eval/cpu-paper-inputs/", "superseded", "its evaluations", PAPER_INPUTS),
    Result("ablation_next-frame.json", "ablation", "the paper's next-frame waypoint ablation (PIVOT-R predicts t+1)",
           MAIN),
    Result("eval/cpu-next-frame/", "ablation", "its evaluations", "ablation_next-frame.json"),
    *(r for name, what in _SCREENS.items() for r in (
        Result(f"ablation_{name}.json", "screen", what, PAPER_INPUTS if not name.startswith("perceived") else MAIN),
        Result(f"eval/cpu-{name}/", "screen", "its evaluations", f"ablation_{name}.json"))),
    Result("ablation_label_sigma.json", "screen", "soft bin targets (label_sigma 0.02)", PAPER_INPUTS),
    Result("eval/cpu-soft-labels/", "screen", "its evaluations", "ablation_label_sigma.json"),
    Result("ablation_more_demos.json", "screen", "200 demos per object-relative skill (4,598 demos)", PAPER_INPUTS),
    Result("eval/cpu-demos200/", "screen", "its evaluations", "ablation_more_demos.json"),
    Result(S700, "screen", "700-step SimCLIP, 1,500 steps: PIVOT-R and GR-1 with the primitive's target"),
    Result("eval/cpu-s700-control/", "screen", "its evaluations", S700),
    Result("ablation_s700-paper.json", "screen", "the same budget: GR-1 on the paper's inputs", S700),
    Result("eval/cpu-s700-paper/", "screen", "its evaluations", "ablation_s700-paper.json"),
    Result("ablation_s700-objects.json", "screen", "the same budget: GR-1 with every object's perceived offset", S700),
    Result("eval/cpu-s700-objects/", "screen", "its evaluations", "ablation_s700-objects.json"),
    Result("ablation_s700-both.json", "screen", "the same budget: GR-1 with both perceived inputs", S700),
    Result("eval/cpu-s700-both/", "screen", "its evaluations", "ablation_s700-both.json"),
    *(Result(f"sensitivity_{name}.json", "diagnostic", f"teacher-forced action error with an input swapped: {name}")
      for name in ("cpu_pivot_r", "cpu-next-frame_pivot_r", "cpu_pivot_r_seen", "cpu_pivot_r_unseen_table",
                   "cpu_gr1_seen", "cpu_gr1_unseen_table")),
    *(Result(path, "diagnostic", what) for path, what in _MEASUREMENTS.items()),
)
BY_PATH = {r.path: r for r in RESULTS}


def results_dir() -> Path:
    from pivot_r.core.config import RESULTS_DIR

    return RESULTS_DIR


def registered(relative: str) -> Result | None:
    """The entry of a file under data/results/ (a file in an evaluation folder belongs to the folder's entry)."""
    if relative in BY_PATH:
        return BY_PATH[relative]
    parts = relative.split("/")
    return BY_PATH.get("/".join(parts[:2]) + "/") if parts[0] == "eval" and len(parts) > 2 else None


def unregistered(root: Path | None = None) -> list[str]:
    """Files under data/results/ that the registry does not name (INDEX.md aside)."""
    root = root or results_dir()
    files = (p.relative_to(root).as_posix() for p in sorted(root.rglob("*")) if p.is_file())
    return [f for f in files if f != "INDEX.md" and registered(f) is None]


def recorded_command(result: Result, root: Path | None = None) -> str | None:
    """The `command` a result file records; for a folder, that of its first results.json."""
    root = root or results_dir()
    path = root / result.path
    files = sorted(path.rglob("results.json")) if result.path.endswith("/") else [path]
    for f in files:
        try:
            doc = json.loads(f.read_text())
        except (OSError, ValueError):
            return None
        if isinstance(doc, dict) and isinstance(doc.get("command"), str):
            return doc["command"]
    return None


def index_markdown(root: Path | None = None) -> str:
    lines = ["# data/results: the index", "",
             "Generated by `python -m pivot_r.core.registry` from the registry in `pivot_r/core/registry.py`; do not "
             "edit by hand.", "No result here is of kind `record` yet: see docs/results.md.", ""]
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
