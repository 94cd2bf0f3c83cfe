"""Pictures and tables of the asynchronous executor (`pivot_r.evaluation.ahe`) for notebook 06."""
from __future__ import annotations

from typing import Mapping

import matplotlib.pyplot as plt
import pandas as pd

from pivot_r.evaluation.ahe import MODULES

COLOURS = {"parser": "tab:purple", "scene": "tab:orange", "action": "tab:blue"}
LANES = {"parser": 2, "scene": 1, "action": 0}


def plot_timeline(executor, until_s: float | None = None, ax=None, title: str | None = None):
    """When each module ran (bars, clock seconds), and for each control step which primitive and which F_M' it
    acted on (a line from the step back to the time of the snapshot each was computed from)."""
    ax = ax or plt.subplots(figsize=(11, 3.2))[1]
    end = until_s if until_s is not None else max((e for _, _, e in executor.timeline), default=1.0)
    for module, start, stop in executor.timeline:
        if start > end:
            continue
        lane = LANES[module]
        if module == "action":
            ax.plot([start], [lane], "|", color=COLOURS[module], markersize=14)
        else:
            ax.broken_barh([(start, max(stop - start, end / 400))], (lane - 0.3, 0.6), color=COLOURS[module], alpha=0.8)
    for now, primitive_seen, waypoint_seen in executor.uses:
        if now > end:
            continue
        for seen, lane, colour in ((primitive_seen, 2, COLOURS["parser"]), (waypoint_seen, 1, COLOURS["scene"])):
            if seen is not None:
                ax.plot([seen, now], [lane - 0.3, 0.15], color=colour, lw=0.6, alpha=0.5)
    ax.set_yticks([0, 1, 2], ["action module", "scene module", "parser"])
    ax.set_xlim(0, end)
    ax.set_ylim(-0.6, 2.6)
    ax.set_xlabel("clock time (s)")
    ax.set_title(title or f"{executor.mode}: when each module ran, and which outputs each action used")
    return ax


def latency_table(bench: Mapping) -> pd.DataFrame:
    """One row per (preset, parser, mode) of a `python -m pivot_r.bench ahe` result."""
    rows = []
    for preset, parsers in bench["results"].items():
        for parser, run in parsers.items():
            for mode in ("sync", "ahe"):
                r = run[mode]
                rows.append({"preset": preset, "parser": parser, "mode": mode,
                             "control step p50 (ms)": r["control_step_ms_p50"],
                             "control step p95 (ms)": r["control_step_ms_p95"],
                             **{f"{m} p50 (ms)": r["modules"][m]["latency_ms_p50"] for m in ("parser", "scene", "action")},
                             **{f"{m} rate (Hz)": r["modules"][m]["rate_hz"] for m in ("parser", "scene")},
                             "primitive age (s)": r["modules"]["parser"]["staleness_s_mean"],
                             "F_M' age (s)": r["modules"]["scene"]["staleness_s_mean"],
                             "sync / AHE": run["ratio_sync_over_ahe"].get("control_step_ms_mean") if mode == "ahe" else None})
    return pd.DataFrame(rows).set_index(["preset", "parser", "mode"])


def rates_frame(doc: Mapping) -> pd.DataFrame:
    """One row per executor setting of `python -m pivot_r.experiments.ahe_rates` (data/results/ahe_rates.json):
    the rates, success per level and mean with its 95% Wilson interval, and the paired test against sync."""
    from pivot_r.viz.ablations import LEVELS, wilson

    rows = {}
    for name, r in doc["rows"].items():
        n = 4 * r["episodes_per_level"]
        lo, hi = wilson(r["mean"] * n / 100, n)
        rates = r["rates_hz"] or {}
        pair = r.get("paired_with_sync") or {}
        rows[name] = {"parser / scene / action (Hz)": " / ".join(f"{rates[m]:.3g}" for m in MODULES)
                      if rates else "every step", **{lv.replace("_", " ").title(): r[lv] for lv in LEVELS},
                      "Mean": r["mean"], "95% lo": lo, "95% hi": hi, "delta": r.get("delta"),
                      "only sync / only AHE": f"{pair['only_sync']} / {pair['only_ahe']}" if pair else "",
                      "p (paired)": pair.get("p_value")}
    return pd.DataFrame.from_dict(rows, orient="index")



def rates_bars(df: pd.DataFrame, paper: tuple[float, float] | None = (77.11, 74.19)):
    """Each setting's mean success with its 95% interval, sync's as a dashed line; the paper's AHE drop from sync
    (77.11 -> 74.19) drawn from ours as a hollow marker on the `ahe` bar."""
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    x = range(len(df))
    ax.bar(x, df["Mean"], color=["grey" if n == "sync" else "tab:blue" for n in df.index], alpha=0.8)
    ax.errorbar(x, df["Mean"], yerr=[df["Mean"] - df["95% lo"], df["95% hi"] - df["Mean"]], fmt="none",
                ecolor="black", capsize=3, lw=1)
    if "sync" in df.index:
        ref = df.loc["sync", "Mean"]
        ax.axhline(ref, color="grey", ls="--", lw=1, label=f"sync ({ref:.1f} %)")
        if paper and "ahe" in df.index:
            ax.scatter([list(df.index).index("ahe")], [ref + paper[1] - paper[0]], facecolors="none",
                       edgecolors="red", zorder=3, label="sync + the paper's AHE change (-2.9)")
    ax.set_xticks(list(x), [f"{n}\n{r}" for n, r in zip(df.index, df["parser / scene / action (Hz)"])], fontsize=8)
    ax.set_ylabel("success, mean of 4 levels (%)")
    ax.set_ylim(0, 100)
    ax.set_title("one PIVOT-R, the same dev episodes, each executor (bars: 95% Wilson intervals)", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig
