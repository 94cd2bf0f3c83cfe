"""Does bf16 autocast learn what fp32 learns? data/results/precision.json (design.md §3, training precision).

    python -m pivot_r.train ... --seed 0 --precision fp32 --out data/checkpoints/cpu-fp32/pivot_r
    python -m pivot_r.evaluate --ckpt data/checkpoints/cpu-fp32/pivot_r/last.pt ... --seed 10000 --out E32
    python -m pivot_r.experiments.precision --fp32 data/checkpoints/cpu-fp32/pivot_r --fp32-eval E32 \\
        --bf16 data/checkpoints/cpu/pivot_r data/checkpoints/cpu-s1/pivot_r data/checkpoints/cpu-s2/pivot_r \\
        --bf16-eval data/results/eval/cpu/pivot_r-oracle/seen

One fp32 training beside bf16 trainings of the same configuration: the first bf16 run has the fp32 run's seed, the
others are other seeds. Two questions, each against the noise it has to beat:
- validation losses: is the fp32 run's final loss as far from the same-seed bf16 run's as the bf16 seeds are from
  each other (their range)?
- closed-loop success: the same-seed pair on the same `dev` episodes, paired, with the exact McNemar test.
It also reports each run's training throughput, which is why bf16 is used where the CPU has it.
"""
from __future__ import annotations

import json
import statistics
from pathlib import Path

from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser
from pivot_r.core.paired import paired

LOSSES = ("val_loss", "val_loss_act", "val_loss_scene")


def training(run_dir) -> dict:
    """What one training run's metrics.json says: its settings, final validation losses and throughput."""
    path = Path(run_dir) / "metrics.json"
    if not path.is_file():
        raise ValueError(f"{run_dir}: no metrics.json (a run folder of python -m pivot_r.train)")
    doc = json.loads(path.read_text())
    if not doc.get("finished"):
        raise ValueError(f"{run_dir}: the training has not finished (step {doc.get('step')})")
    val = [h for h in doc["history"] if "val_loss" in h]
    if not val:
        raise ValueError(f"{run_dir}: no validation loss recorded")
    rates = [h["samples_per_s"] for h in doc["history"] if "samples_per_s" in h]
    run = doc["run"]
    return {"dir": str(run_dir), "precision": run["precision"], "seed": run["seed"], "preset": run["preset_name"],
            "model": run["model"], "dataset": run["dataset"]["content_id"], "steps": doc["step"],
            **{k: val[-1][k] for k in LOSSES},
            "samples_per_s_median": round(statistics.median(rates), 1) if rates else None,
            "train_s": round(max(h.get("elapsed_s", 0.0) for h in doc["history"]), 1)}


def build(fp32: dict, bf16: list[dict], fp32_eval: dict, bf16_eval: dict) -> dict:
    """precision.json from the runs' `training` records and the two same-seed evaluations' summaries."""
    if fp32["precision"] != "fp32" or any(r["precision"] != "bf16" for r in bf16):
        raise ValueError(f"--fp32 must be an fp32 run and --bf16 bf16 runs, not {fp32['precision']} and "
                         f"{[r['precision'] for r in bf16]}")
    if len(bf16) < 2:
        raise ValueError("the seed spread needs at least two bf16 runs")
    same = ("preset", "model", "dataset", "steps")
    for r in bf16:
        if any(r[k] != fp32[k] for k in same):
            raise ValueError(f"{r['dir']} differs from the fp32 run in " +
                             ", ".join(k for k in same if r[k] != fp32[k]))
    if bf16[0]["seed"] != fp32["seed"] or len({r["seed"] for r in bf16}) != len(bf16):
        raise ValueError("the first bf16 run must have the fp32 run's seed, and the bf16 seeds must differ")
    from pivot_r.evaluation.checkpoints import read_checkpoint

    for name, summary, run in (("fp32", fp32_eval, fp32), ("bf16", bf16_eval, bf16[0])):
        if summary["policy"]["id"] != f"checkpoint:{read_checkpoint(Path(run['dir']) / 'last.pt').sha256}":
            raise ValueError(f"the {name} evaluation is not of {run['dir']}/last.pt")
    losses = {}
    for k in LOSSES:
        values = [r[k] for r in bf16]
        diff = fp32[k] - bf16[0][k]
        losses[k] = {"fp32": fp32[k], "bf16_seeds": values, "bf16_seed_range": round(max(values) - min(values), 6),
                     "fp32_minus_same_seed_bf16": round(diff, 6),
                     "within_seed_spread": abs(diff) <= max(values) - min(values)}
    test = paired(bf16_eval, fp32_eval, "bf16", "fp32")
    rate32, rate16 = fp32["samples_per_s_median"], bf16[0]["samples_per_s_median"]
    return {"preset": fp32["preset"], "model": fp32["model"], "steps": fp32["steps"], "seed": fp32["seed"],
            "seed_set": fp32_eval["seed_set"], "runs": {"fp32": fp32, "bf16": bf16},
            "validation": losses,
            "success": {"fp32": fp32_eval["success"], "bf16": bf16_eval["success"], "paired": test,
                        "within_noise": test["p_value"] > 0.05},
            "speed": {"bf16_over_fp32_samples_per_s": round(rate16 / rate32, 2) if rate16 and rate32 else None,
                      "note": "medians of each run's own log, two runs apart; python -m pivot_r.bench model "
                              "measures the ratio in one run"},
            "commands": {"fp32_eval": fp32_eval.get("command"), "bf16_eval": bf16_eval.get("command")}}


def main(argv=None) -> int:
    from pivot_r.evaluation.tables import load_summary

    p = ArgumentParser(prog="python -m pivot_r.experiments.precision", description=__doc__.split("\n\n")[0])
    p.add_argument("--fp32", required=True, help="the fp32 training's run folder")
    p.add_argument("--bf16", nargs="+", required=True,
                   help="bf16 run folders of the same configuration, the fp32 run's seed first")
    p.add_argument("--fp32-eval", required=True, help="the fp32 checkpoint's evaluation (folder or results.json)")
    p.add_argument("--bf16-eval", required=True, help="the same-seed bf16 checkpoint's, on the same episodes")
    p.add_argument("--out", default=str(RESULTS_DIR / "precision.json"))
    args = p.parse_args(argv)
    try:
        doc = build(training(args.fp32), [training(d) for d in args.bf16], load_summary(args.fp32_eval),
                    load_summary(args.bf16_eval))
    except (OSError, ValueError, KeyError) as e:
        p.error(str(e))
    doc["command"] = recorded_command("pivot_r.experiments.precision", argv)
    write_json(args.out, doc, indent=1)
    for k, v in doc["validation"].items():
        print(f"{k:15s} fp32 {v['fp32']:.4f}  bf16 seeds {', '.join(f'{x:.4f}' for x in v['bf16_seeds'])}  "
              f"fp32 - same-seed bf16 {v['fp32_minus_same_seed_bf16']:+.4f} (seed range {v['bf16_seed_range']:.4f})")
    s = doc["success"]
    print(f"success fp32 {s['fp32']['mean']} %, bf16 {s['bf16']['mean']} % (only bf16 {s['paired']['bf16_only']}, "
          f"only fp32 {s['paired']['fp32_only']}, p = {s['paired']['p_value']}); bf16/fp32 samples/s "
          f"{doc['speed']['bf16_over_fp32_samples_per_s']} -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
