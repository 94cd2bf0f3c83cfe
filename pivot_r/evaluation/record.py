"""The table of record: the paper's comparison on the sealed `test` seeds, with training seeds (docs/design.md §15).

A row is one model and condition, made of one or more training seeds, each evaluated on the same `test` episodes:

    pivot_r               PIVOT-R, `oracle` parser (3 seeds)
    pivot_r_perceived     PIVOT-R, `perceived` parser: reads nothing privileged
    rt1, bcz              the baselines: images, state and instruction (1 seed each)
    gr1                   GR-1, the strongest baseline (3 seeds)
    pivot_r_paper_inputs  control: PIVOT-R without the perceived target (the world model by itself)
    gr1_object_tokens     control: GR-1 with every perceived object as a token (perception without the choice)

A row's success per level and mean are over its pooled episodes (every seed's); where it has several seeds, it
also has each seed's mean (`seed_means`) and a 95 % t-interval of the mean over seeds (`ci95`): the spread that a
retraining brings, which a single run cannot show. `paired_with_pivot_r` pairs episodes of the same test scene
and the same seed index (seed k of PIVOT-R with seed k of the other row; a row of one seed with PIVOT-R's first)
and gives the exact McNemar test on the pooled pairs.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from pivot_r.core.paired import mcnemar_p
from pivot_r.evaluation.tables import _table_header, load_summary, row_privilege

ROWS = ("pivot_r", "pivot_r_perceived", "rt1", "bcz", "gr1", "pivot_r_paper_inputs", "gr1_object_tokens")
# two-sided 95 % quantiles of Student's t for 1..30 degrees of freedom (more seeds than 31 use the last)
T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def ci95(values: Sequence[float]) -> list[float]:
    """The 95 % t-interval of the mean of `values` (at least two)."""
    if len(values) < 2:
        raise ValueError("an interval over seeds needs at least two seeds")
    v = np.asarray(values, float)
    half = T975[min(len(v) - 1, len(T975)) - 1] * v.std(ddof=1) / math.sqrt(len(v))
    return [round(float(v.mean() - half), 2), round(float(v.mean() + half), 2)]


def _outcomes(s: Mapping) -> dict[str, bool]:
    out = s.get("outcomes")
    if not out:
        raise ValueError(f"{s.get('command') or 'a run'}: its results.json keeps no episode outcomes")
    return dict(zip(out["key"], out["success"]))


def pooled_row(seeds: Sequence[Mapping]) -> dict:
    """One row from its seeds' summaries: success per level and mean over the pooled episodes, and with several
    seeds each seed's mean and the interval over them. The seeds must have played the same episodes."""
    keys = [sorted(_outcomes(s)) for s in seeds]
    if any(k != keys[0] for k in keys):
        raise ValueError("the seeds of one row must play the same episodes (levels, skills, episodes, seed set)")
    levels = seeds[0]["levels"]
    row = {}
    for lv in levels:
        hits = [ok for s in seeds for k, ok in _outcomes(s).items() if k.split("/")[0] == str(lv)]
        row[f"level_{lv}"] = round(100 * float(np.mean(hits)), 2)
    row["mean"] = round(float(np.mean([row[f"level_{lv}"] for lv in levels])), 2)
    row.update(episodes_per_level=seeds[0]["episodes_per_level"], seeds=len(seeds),
               ms_per_step=round(float(np.mean([s["ms_per_step"]["policy"]["mean"] for s in seeds])), 3))
    if len(seeds) > 1:
        row["seed_means"] = [s["success"]["mean"] for s in seeds]
        row["ci95"] = ci95(row["seed_means"])
    flags = {row_privilege(s)["privileged"] for s in seeds}
    if len(flags) != 1:
        raise ValueError("the seeds of one row must read the same inputs (one is privileged, another is not)")
    row.update(row_privilege(seeds[0]))
    return row


def paired_pooled(ours: Sequence[Mapping], other: Sequence[Mapping]) -> dict:
    """PIVOT-R's seeds against another row's: episode pairs of the same scene and seed index, pooled."""
    n = min(len(ours), len(other))
    a_only = b_only = episodes = 0
    for a, b in zip(ours[:n], other[:n]):
        sa, sb = _outcomes(a), _outcomes(b)
        if sa.keys() != sb.keys():
            raise ValueError("a paired comparison needs the same episodes in both rows")
        a_only += sum(sa[k] and not sb[k] for k in sa)
        b_only += sum(sb[k] and not sa[k] for k in sa)
        episodes += len(sa)
    return {"episodes": episodes, "seed_pairs": n, "pivot_r_only": a_only, "other_only": b_only,
            "p_value": float(f"{mcnemar_p(a_only, b_only):.3g}")}


def record_table(rows: Mapping[str, Sequence[object]], preset: str, command: str) -> dict:
    """main_table.json of record from `rows[name]` = that row's runs (summaries, results.json files or their
    folders), one per training seed. Every run must be on the `test` seeds."""
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        raise ValueError(f"unknown row {unknown[0]!r}; the table of record has rows {', '.join(ROWS)}")
    if not rows or any(not runs for runs in rows.values()):
        raise ValueError("every row of the table of record needs at least one run")
    loaded = {name: [load_summary(r) for r in runs] for name, runs in rows.items()}
    every = [s for runs in loaded.values() for s in runs]
    elsewhere = [s.get("command") or name for name, runs in loaded.items() for s in runs if s.get("seed_set") != "test"]
    if elsewhere:
        raise ValueError(f"a table of record is made on the test seeds only; {elsewhere[0]} was not")
    table = {"preset": preset, "condition": "paper", **_table_header(every, mixed_parsers=True), "command": command,
             "models": {name: pooled_row(runs) for name, runs in loaded.items()}}
    if "pivot_r" in loaded:
        table["paired_with_pivot_r"] = {name: paired_pooled(loaded["pivot_r"], runs)
                                        for name, runs in loaded.items() if name != "pivot_r"}
    return table


def _p(p: float) -> str:
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def markdown(table: Mapping) -> str:
    """The table of record as a markdown table (what README and docs/results.md show): a row per model and
    condition, its parser and privilege, success per level and mean over pooled episodes, the seeds' means and
    interval, and the paired test against PIVOT-R."""
    models, pairs = table["models"], table.get("paired_with_pivot_r", {})
    levels = [k for k in next(iter(models.values())) if k.startswith("level_")]
    head = ["row", "parser", "privileged", *(f"L{k.split('_')[1]}" for k in levels), "mean", "seeds (means)",
            "95 % CI", "PIVOT-R only / row only, p"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, row in models.items():
        seeds = (f"{row['seeds']} ({', '.join(f'{m:.1f}' for m in row['seed_means'])})" if row.get("seed_means")
                 else str(row["seeds"]))
        ci = f"{row['ci95'][0]:.1f} to {row['ci95'][1]:.1f}" if row.get("ci95") else ""
        pair = pairs.get(name)
        test = f"{pair['pivot_r_only']} / {pair['other_only']}, p = {_p(pair['p_value'])}" if pair else ""
        reads = any(i["name"] == "primitive" for i in row.get("inputs") or [])  # the baselines run one, read none
        out.append("| " + " | ".join([name, row["parser"] if reads else "(reads none)",
                                      "yes" if row["privileged"] else "**no**",
                                      *(f"{row[k]:.1f}" for k in levels), f"**{row['mean']:.1f}**", seeds, ci,
                                      test]) + " |")
    return "\n".join(out)


__all__ = ["ROWS", "ci95", "pooled_row", "paired_pooled", "record_table", "markdown"]
