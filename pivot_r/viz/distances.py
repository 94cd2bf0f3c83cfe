"""Plots and tables of the feature distances D1 = ||F_O - F_M|| and D2 = ||F_M' - F_M|| (`pivot_r.analysis`)."""
from __future__ import annotations

from typing import Mapping

import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

CURVES = (("D1", "tab:blue", "D1 = ‖F_O − F_M‖ (the present)"), ("D2", "tab:red", "D2 = ‖F_M' − F_M‖ (the prediction)"))


def distance_curves(frames: Mapping[str, pd.DataFrame], order: int = 3, n_boot: int = 200, seed: int = 0):
    """One panel per model: every frame's D1 and D2 against task progress, and a polynomial fit of each (degree
    `order`) with its bootstrapped 95 % band (seaborn's regplot, seeded)."""
    if not frames:
        raise ValueError("distance_curves needs at least one model's frames")
    fig, axes = plt.subplots(1, len(frames), figsize=(5.2 * len(frames), 3.6), sharey=True, squeeze=False)
    for ax, (name, f) in zip(axes[0], frames.items()):
        for column, colour, label in CURVES:
            ax.scatter(f["progress"], f[column], s=3, alpha=0.12, color=colour, rasterized=True)
            sns.regplot(data=f, x="progress", y=column, order=order, scatter=False, ci=95, n_boot=n_boot, seed=seed,
                        color=colour, label=label, ax=ax, truncate=True)
        ax.set(title=f"{name} ({len(f)} frames)", xlabel="task progress t / (T − 1)", ylabel="feature distance (RMS)")
        ax.set_xlim(0, 1)
    axes[0][0].legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def variance_table(frames: Mapping[str, pd.DataFrame]) -> pd.DataFrame:
    """Mean and variance of D1 and D2 per model and skill (and over all skills), and the share of frames on which
    the prediction is the closer to the true waypoint."""
    rows = []
    for name, f in frames.items():
        for skill, g in [("all", f), *f.groupby("skill")]:
            rows.append({"model": name, "skill": skill, "frames": len(g), "D1 mean": g["D1"].mean(),
                         "D2 mean": g["D2"].mean(), "D1 var": g["D1"].var(ddof=0), "D2 var": g["D2"].var(ddof=0),
                         "D2 < D1 (%)": 100 * (g["D2"] < g["D1"]).mean()})
    return pd.DataFrame(rows).set_index(["model", "skill"])
