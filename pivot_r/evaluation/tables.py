"""Summaries of runs and the tables built from them: success per level and per skill with intervals, the main
table, ablation tables (paired exact tests against a reference) and the generalisation table.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from pivot_r.core.paired import has_outcomes, paired
from pivot_r.core.names import VARIATION_NAMES
from pivot_r.evaluation.episodes import DEFAULT_SEED, PHRASING, EvalConfig
from pivot_r.sim.seeds import seed_set
from pivot_r.evaluation.log import OUTCOME_KEYS
from pivot_r.evaluation.runner import TIMING_KEYS

RESULTS_NAME = "results.json"


# ------------------------------------------------------------------------------------------ summary
def timing_stats(values) -> dict:
    values = np.asarray(list(values), dtype=float)
    if values.size == 0:
        return {"mean": None, "p50": None, "p95": None, "n": 0}
    return {"mean": round(float(values.mean()), 3), "p50": round(float(np.percentile(values, 50)), 3),
            "p95": round(float(np.percentile(values, 95)), 3), "n": int(values.size)}


def _rate(records: list[dict]) -> dict:
    wins = sum(r["success"] for r in records)
    return {"episodes": len(records), "successes": wins,
            "success": round(100.0 * wins / len(records), 2) if records else None}


def summarize(records: list[dict], cfg: EvalConfig) -> dict:
    """Success in percent per level, per skill and per (level, skill); the mean over levels; ms per step."""
    by_level = {lv: [r for r in records if r["level"] == lv] for lv in cfg.levels}
    per_level = {str(lv): _rate(rs) for lv, rs in by_level.items()}
    skills = [s for s in cfg.skills if any(r["skill"] == s for r in records)]  # fewer episodes than skills: some
    per_skill = {s: _rate([r for r in records if r["skill"] == s]) for s in skills}
    per_level_skill = {str(lv): {s: _rate([r for r in rs if r["skill"] == s]) for s in skills}
                       for lv, rs in by_level.items()}
    level_rates = [v["success"] for v in per_level.values() if v["success"] is not None]
    success = {f"level_{lv}": per_level[str(lv)]["success"] for lv in cfg.levels}
    success["mean"] = round(float(np.mean(level_rates)), 2) if level_rates else None  # the paper's Mean column
    ms = {k: timing_stats(x for r in records for x in r["ms"][k]) for k in TIMING_KEYS}
    modules = sorted({k for r in records for k in r["policy_timings"]})
    ms["policy_modules"] = {k: timing_stats(x for r in records for x in r["policy_timings"].get(k, ())) for k in modules}
    return {"success": success, "per_level": per_level, "per_skill": per_skill, "per_level_skill": per_level_skill,
            "ms_per_step": ms, "episodes": len(records), "steps": sum(r["steps"] for r in records),
            "parser_failures": sum(r["parser_failures"] for r in records),
            "parser_errors": sum(r["parser_errors"] for r in records),
            "first_parser_error": next((r["parser_error"] for r in records if r["parser_error"]), None),
            "outcomes": {k: [r.get(k) for r in records] for k in OUTCOME_KEYS}}


def format_summary(summary: dict) -> str:
    lines = [f"policy {summary['policy']['name']}{' (PRIVILEGED)' if summary['policy']['privileged'] else ''}, "
             f"parser {summary['parser']['name']}{' (PRIVILEGED)' if summary['parser']['privileged'] else ''}, "
             f"variation {summary['variation']}, {summary['episodes']} episodes"]
    for group, label in (("per_level", "level {}"), ("per_skill", "{}")):
        for k, v in summary[group].items():
            rate = "   -" if v["success"] is None else f"{v['success']:6.1f}%"
            lines.append(f"  {label.format(k):14s} {v['successes']:4d}/{v['episodes']:<4d} {rate}")
    for k in TIMING_KEYS:
        s = summary["ms_per_step"][k]
        if s["n"]:
            lines.append(f"  {k:7s} ms/step  mean {s['mean']:8.2f}  p50 {s['p50']:8.2f}  p95 {s['p95']:8.2f}")
    if summary["parser_errors"]:
        lines.append(f"  WARNING: the parser raised {summary['parser_errors']} time(s), first: "
                     f"{summary['first_parser_error']}")
    for kind, replay in (summary.get("replays") or {}).items():
        lines.append(f"  replay of a {kind}: {replay['path'] if replay else 'none (no such episode)'}")
    lines.append(f"success_mean={summary['success']['mean']} episodes={summary['episodes']}")
    return "\n".join(lines)


# -------------------------------------------------------------------------------------------- tables
def load_summary(run) -> dict:
    """A run's summary: the dict itself, its results.json, or the folder holding it."""
    if isinstance(run, Mapping):
        return dict(run)
    path = Path(run)
    path = path / RESULTS_NAME if path.is_dir() else path
    if not path.is_file():
        raise ValueError(f"{run}: no evaluation results there (run `python -m pivot_r.evaluate --out {run}`)")
    try:
        summary = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path}: not an evaluation summary ({e}); rerun its evaluation to rewrite it") from None
    if not isinstance(summary, dict):
        raise ValueError(f"{path}: not an evaluation summary (a JSON {type(summary).__name__}); rerun its evaluation")
    return summary


def restrict_levels(summary: Mapping, levels: Sequence[int]) -> dict:
    """A summary whose success keeps only some levels, its mean recomputed over them (the generalisation table
    uses levels 2-4 of a run that also has level 1)."""
    keep = [lv for lv in summary["levels"] if lv in levels]
    if not keep:
        raise ValueError(f"the run evaluated levels {summary['levels']}, none of {list(levels)}")
    success = {f"level_{lv}": summary["success"][f"level_{lv}"] for lv in keep}
    rates = [v for v in success.values() if v is not None]
    success["mean"] = round(float(np.mean(rates)), 2) if rates else None
    restricted = {**summary, "levels": keep, "success": success}
    if summary.get("outcomes"):  # the episodes of the kept levels only
        rows = [i for i, lv in enumerate(summary["outcomes"]["level"]) if lv in keep]
        restricted["outcomes"] = {k: [column[i] for i in rows] for k, column in summary["outcomes"].items()}
    return restricted


def _table_header(summaries, mixed_parsers: bool = False) -> dict:
    """The one parser every run of a table used, and the content ids of the datasets its models were trained on
    (one, when they share their data as the pipeline's do). Runs of the training phrasings, or of mixed parsers
    (unless `mixed_parsers`: each row then names its own), are refused."""
    trained = [s.get("command") or "a run" for s in summaries if s.get("phrasing", PHRASING) != PHRASING]
    if trained:
        raise ValueError(f"a table is of held-out phrasings; {trained[0]} used the training ones")
    replayed = [s.get("command") or "a run" for s in summaries if s.get("training_seeds")]
    if replayed:
        raise ValueError(f"a table is of held-out scenes; {replayed[0]} replayed the training seeds")
    loosened = [s.get("command") or "a run" for s in summaries if s.get("push_ready_m") is not None]
    if loosened:
        raise ValueError(f"a table is of the env's own progress checks; {loosened[0]} loosened close to (push)")
    parsers = {(s["parser"]["name"], s["parser"]["privileged"]) for s in summaries}
    if len(parsers) != 1 and not mixed_parsers:
        raise ValueError(f"one table, one parser: these runs used {sorted(p for p, _ in parsers)}")
    name, privileged = parsers.pop() if len(parsers) == 1 else ("per row", None)
    datasets = sorted({s["training_dataset"]["content_id"] for s in summaries if s.get("training_dataset")})
    seed_sets = {s.get("seed_set", seed_set(s.get("seed", DEFAULT_SEED))) for s in summaries}
    if len(seed_sets) != 1:
        raise ValueError(f"one table, one seed set: these runs used {sorted(seed_sets)}")
    return {"parser": name, "parser_privileged": privileged, "training_datasets": datasets,
            "seed_set": seed_sets.pop()}


def row_privilege(s: Mapping) -> dict:
    """A row's inputs and whether any is privileged (docs/design.md §15). A summary written before results listed
    their inputs has `inputs: None`, and is privileged if its policy or its parser was."""
    inputs = s.get("inputs")
    flag = s.get("privileged")
    if flag is None:
        flag = bool((s.get("policy") or {}).get("privileged") or s["parser"].get("privileged"))
    return {"parser": s["parser"]["name"], "privileged": bool(flag), "inputs": inputs}


def success_row(s: Mapping, **extra) -> dict:
    """A table row of one run: success (%) per level, mean, `extra`, episodes per level, parser, inputs, privilege."""
    row = {f"level_{lv}": s["success"][f"level_{lv}"] for lv in s["levels"]}
    row.update(mean=s["success"]["mean"], **extra, episodes_per_level=s["episodes_per_level"], **row_privilege(s))
    return row


def main_table(runs: Mapping[str, object], preset: str, command: str, record: bool = False) -> dict:
    """The paper's main table from one run per model: success (%) per level, mean, the policy's ms per step
    (mean, as the paper's "average time for the model to execute one step"), episodes per level, and the row's
    parser, inputs and privilege. A table of `record` takes only runs on the `test` seeds (docs/design.md §15),
    and its rows may use different parsers (PIVOT-R with `oracle` and with `perceived`)."""
    summaries = {name: load_summary(run) for name, run in runs.items()}
    if not summaries:
        raise ValueError("main_table needs at least one run")
    if record:
        elsewhere = [s.get("command") or name for name, s in summaries.items() if s.get("seed_set") != "test"]
        if elsewhere:
            raise ValueError(f"a table of record is made on the test seeds only; {elsewhere[0]} was not")
    models = {}
    for name, s in summaries.items():
        models[name] = success_row(s, ms_per_step=s["ms_per_step"]["policy"]["mean"])
    table = {"preset": preset, **_table_header(summaries.values(), mixed_parsers=record), "command": command,
             "models": models}
    ours = summaries.get("pivot_r")
    if ours is not None and len(summaries) > 1 and has_outcomes(*summaries.values()):
        # the models played the same episodes: say how many each solved that PIVOT-R did not, and the other way
        table["paired_with_pivot_r"] = {name: paired(ours, s, "pivot_r", name) for name, s in summaries.items()
                                        if name != "pivot_r"}
    return table


def ablation_table(runs: Mapping[str, object], reference: Mapping[str, object], description: str, preset: str,
                   command: str) -> dict:
    """A variant of the main run beside it: the variant's main table, the reference run's success per level, and
    both runs' per-skill counts ([successes, episodes]), which say where a change of mean comes from."""
    runs = {m: load_summary(run) for m, run in runs.items()}               # each results.json read once
    reference = {m: load_summary(run) for m, run in reference.items()}
    table = main_table(runs, preset, command)
    base = main_table(reference, preset, "reference")
    if base["parser"] != table["parser"]:
        raise ValueError(f"an ablation compares like with like: parser {table['parser']!r} against "
                         f"{base['parser']!r}")

    def per_skill(group):
        return {m: {k: [v["successes"], v["episodes"]] for k, v in s["per_skill"].items()} for m, s in group.items()}

    success = [k for k in next(iter(base["models"].values())) if k.startswith("level_") or k == "mean"]
    if has_outcomes(*runs.values(), *reference.values()):  # the change, episode by episode
        table["paired_with_main_run"] = {m: paired(s, reference[m], "variant", "main_run") for m, s in runs.items()}
    return {"ablation": description, **table, "reference_datasets": base["training_datasets"],
            "main_run": {m: {k: row[k] for k in success} for m, row in base["models"].items()},
            "per_skill": per_skill(runs), "per_skill_main_run": per_skill(reference)}


def generalization_table(runs: Mapping[str, Mapping[str, object]], preset: str, command: str) -> dict:
    """The generalisation table: runs[model][variation] is one run; each cell is that run's mean success over
    its levels (the paper uses levels 2-4); "mean" averages the variations."""
    if not runs:
        raise ValueError("generalization_table needs at least one model")
    models, every, levels = {}, [], set()
    loaded: dict[str, dict[str, dict]] = {}  # each results.json read once, for the rows and the pairs
    for name, by_variation in runs.items():
        row, ms, episodes = {}, [], set()
        for variation, run in by_variation.items():
            if variation not in VARIATION_NAMES:
                raise ValueError(f"unknown variation {variation!r}; choose from: {', '.join(VARIATION_NAMES)}")
            s = loaded.setdefault(name, {})[variation] = load_summary(run)
            if s["variation"] != variation:
                raise ValueError(f"{name}: the run given for {variation!r} evaluated {s['variation']!r}")
            row[variation] = s["success"]["mean"]
            ms.append(s["ms_per_step"]["policy"]["mean"])
            episodes.add(s["episodes_per_level"])
            levels.add(tuple(s["levels"]))
            every.append(s)
        row["mean"] = round(float(np.mean(list(row.values()))), 2) if row else None
        ms = [m for m in ms if m is not None]
        row["ms_per_step"] = round(float(np.mean(ms)), 3) if ms else None
        row["episodes_per_level"] = min(episodes) if episodes else 0
        models[name] = row
    if len(levels) > 1:
        raise ValueError(f"the runs evaluated different levels: {sorted(levels)}")
    table = {"preset": preset, **_table_header(every), "command": command,
             "levels": list(levels.pop()) if levels else [], "models": models}
    ours = loaded.get("pivot_r")
    if ours is not None and len(loaded) > 1 and has_outcomes(*every):  # as main_table's, per variation
        table["paired_with_pivot_r"] = {name: {v: paired(ours[v], s, "pivot_r", name)
                                               for v, s in by_variation.items() if v in ours}
                                        for name, by_variation in loaded.items() if name != "pivot_r"}
    return table
