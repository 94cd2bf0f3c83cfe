"""Notebook 07's tables and plots: the ablation table (`python -m pivot_r.ablate`) beside the paper's."""
from __future__ import annotations

import math
from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from pivot_r.ablate import SETS

LEVELS = ("level_1", "level_2", "level_3", "level_4")


def wilson(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson interval of a success rate, in %: honest at 0 and 100 % too, where the normal one collapses."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (100 * (centre - half), 100 * (centre + half))


def frame(table: Mapping) -> pd.DataFrame:
    """One row per finished variant: success per level, mean, its 95% interval, the change from its reference
    with the paired test, and the paper's change where it has the variant."""
    rows = {}
    for name, r in table["variants"].items():
        n = 4 * r["episodes_per_level"]
        lo, hi = wilson(r["mean"] * n / 100, n)
        pair = r.get("paired_with_reference") or {}
        rows[name] = {"group": r["group"], **{lv.replace("_", " ").title(): r[lv] for lv in LEVELS}, "Mean": r["mean"],
                      "95% lo": lo, "95% hi": hi, "vs": r.get("reference", ""), "delta": r.get("delta", np.nan),
                      "only ref / only variant": f"{pair['only_ref']} / {pair['only_variant']}" if pair else "",
                      "p (paired)": pair.get("p_value", np.nan), "paper delta": r.get("paper_delta"),
                      "privileged": r.get("privileged")}
    return pd.DataFrame.from_dict(rows, orient="index").astype({"paper delta": float})


def bars(df: pd.DataFrame, title: str = "", size: tuple[float, float] = (9.0, 3.4)):
    """Each variant's mean with its 95% interval; the reference's mean as a line, the paper's change from it as a
    hollow marker (where the paper has the variant)."""
    fig, ax = plt.subplots(figsize=size)
    x = np.arange(len(df))
    ax.bar(x, df["Mean"], color=[f"C{SETS.index(g)}" for g in df["group"]], alpha=0.8)  # a colour per group
    ax.errorbar(x, df["Mean"], yerr=[df["Mean"] - df["95% lo"], df["95% hi"] - df["Mean"]], fmt="none",
                ecolor="black", capsize=3, lw=1)
    if "pac+rsc" in df.index:
        ref = df.loc["pac+rsc", "Mean"]
        ax.axhline(ref, color="grey", ls="--", lw=1, label=f"reference pac+rsc ({ref:.1f} %)")
        paper = (ref + df["paper delta"]).clip(0, 100)
        ax.scatter(x[paper.notna()], paper[paper.notna()], facecolors="none", edgecolors="red", zorder=3,
                   label="reference + the paper's change")
    ax.set_xticks(x, df.index, rotation=30, ha="right")
    ax.set_ylabel("success, mean of 4 levels (%)")
    ax.set_ylim(0, 100)
    ax.set_title(title or "ablations on the dev seeds (bars: 95% Wilson intervals)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def rsc_frame(report: Mapping) -> pd.DataFrame:
    """rsc_frames.json per primitive: how many RSC frames it has and how many fall away from its completion."""
    df = pd.DataFrame.from_dict(report["per_primitive"], orient="index")
    return df[["primitives", "pac", "rsc", "rsc_only", "rsc_per_primitive", "share_without_rsc"]]
