"""Success and step time under the asynchronous executor against sync: data/results/ahe.json (paper §3.4).

    python -m pivot_r.evaluate --ckpt C --executor sync --out S ...     (both on the dev seeds, same episodes)
    python -m pivot_r.evaluate --ckpt C --executor ahe  --out A ...
    python -m pivot_r.experiments.ahe_success --sync S --ahe A --bench data/results/bench_ahe.json

It reads the two evaluations (one checkpoint, one parser, the same episodes; AHE on the simulated clock, so its
staleness is reproducible from the seeds) and the executor bench (`python -m pivot_r.bench ahe`) for the timing, and
writes the issue's format with the paired test of the two runs: how many episodes only sync solved, only AHE.
"""
from __future__ import annotations

from pathlib import Path

from pivot_r.core.command import recorded_command
from pivot_r.core.config import RESULTS_DIR
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser
from pivot_r.core.paired import paired

PAPER = {"sync_ms_per_step": 756.0, "ahe_ms_per_step": 27.0, "success": {"sync": 77.11, "ahe": 74.19}}


def success(summary: dict) -> dict:
    return {**{f"level_{lv}": summary["success"][f"level_{lv}"] for lv in summary["levels"]},
            "mean": summary["success"]["mean"], "episodes_per_level": summary["episodes_per_level"]}


def build(sync: dict, ahe: dict, bench: dict, preset: str = "cpu") -> dict:
    """ahe.json from the two evaluation summaries and the bench document."""
    from pivot_r.evaluation.tables import _table_header

    if (sync.get("executor", "sync"), ahe.get("executor")) != ("sync", "ahe"):
        raise ValueError(f"--sync must be a sync run and --ahe an AHE run, not {sync.get('executor')!r} and "
                         f"{ahe.get('executor')!r}")
    if sync["policy"]["id"] != ahe["policy"]["id"]:
        raise ValueError("sync and AHE must evaluate the same checkpoint")
    header = _table_header([sync, ahe])  # one parser, one seed set, held-out phrasings and scenes
    if header["seed_set"] == "test":
        raise ValueError("the executor comparison is a choice-free screen on the dev seeds; the test seeds are the "
                         "record's alone")
    if preset not in bench["results"]:
        raise ValueError(f"the bench has no {preset!r} preset (it has {', '.join(bench['results'])})")
    timing = {parser: {"sync_ms_per_step": r["sync"]["control_step_ms_mean"],
                       "ahe_ms_per_step": r["ahe"]["control_step_ms_mean"],
                       "ratio": round(r["sync"]["control_step_ms_mean"] / r["ahe"]["control_step_ms_mean"], 2)}
              for parser, r in bench["results"][preset].items()}
    measured = bench["results"][preset].get(header["parser"]) or next(iter(bench["results"][preset].values()))
    return {"preset": preset, "parser": header["parser"], "seed_set": header["seed_set"],
            "rates_hz": dict(zip(("parser", "scene", "action"), ahe["rates_hz"])),
            "parser_latency_ms_charged": ahe.get("parser_latency_ms"),
            "timing": timing, "control_step_p95_ms": measured["ahe"]["control_step_ms_p95"],
            "machine": bench.get("machine"), "bench_command": bench.get("command"),
            "success": {"sync": success(sync), "ahe": success(ahe)},
            "paired": paired(sync, ahe, "sync", "ahe"),
            "commands": {"sync": sync.get("command"), "ahe": ahe.get("command")}, "paper": PAPER}


def main(argv=None) -> int:
    import json

    from pivot_r.evaluation.tables import load_summary

    p = ArgumentParser(prog="python -m pivot_r.experiments.ahe_success", description=__doc__.split("\n\n")[0])
    p.add_argument("--sync", required=True, help="the sync evaluation (its folder or results.json)")
    p.add_argument("--ahe", required=True, help="the AHE evaluation of the same checkpoint and episodes")
    p.add_argument("--bench", default=str(RESULTS_DIR / "bench_ahe.json"), help="python -m pivot_r.bench ahe's file")
    p.add_argument("--preset", default="cpu")
    p.add_argument("--out", default=str(RESULTS_DIR / "ahe.json"))
    args = p.parse_args(argv)
    try:
        doc = build(load_summary(args.sync), load_summary(args.ahe), json.loads(Path(args.bench).read_text()),
                    args.preset)
    except (OSError, ValueError, KeyError) as e:
        p.error(str(e))
    doc["command"] = recorded_command("pivot_r.experiments.ahe_success", argv)
    write_json(args.out, doc, indent=1)
    s = doc["success"]
    print(f"sync {s['sync']['mean']} %, AHE {s['ahe']['mean']} % ({s['ahe']['episodes_per_level']} episodes per "
          f"level; only sync {doc['paired']['sync_only']}, only AHE {doc['paired']['ahe_only']}, "
          f"p = {doc['paired']['p_value']}) -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
