"""Matplotlib helpers the notebooks call: primitive timelines, waypoint strips, segment statistics."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .. import primitives as prims
from .. import waypoints as wp

PRIMITIVE_COLORS = dict(zip(prims.NAMES, plt.get_cmap("tab10").colors))


def image_grid(images, titles=(), cols: int = 4, size: float = 2.6, suptitle: str | None = None):
    """Show a list of HxWx3 images in a grid with optional titles."""
    rows = int(np.ceil(len(images) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols, size * rows + 0.4 * bool(titles)), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, img, title in zip(axes.ravel(), images, list(titles) + [""] * len(images)):
        ax.imshow(img)
        ax.set_title(title, fontsize=8, wrap=True)
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    return fig


def primitive_timeline(ax, primitive: np.ndarray, plan, label: str = ""):
    """One horizontal bar per primitive segment, coloured by primitive name, PAC frames marked."""
    primitive = np.asarray(primitive)
    edges = np.concatenate([[0], wp.pac_frames(primitive)])
    for start, end in zip(edges[:-1], edges[1:]):
        p = plan[int(primitive[start])]
        ax.barh(0, end - start, left=start, color=PRIMITIVE_COLORS[p.name], edgecolor="white", height=0.8)
        if end - start >= 4:
            ax.text((start + end) / 2, 0, p.name, ha="center", va="center", fontsize=7)
    ax.set_yticks([0], [label])
    return ax


def waypoint_policies(primitive: np.ndarray, state: np.ndarray, axes=None):
    """For every labelling policy, M_t against t: where each step's waypoint target lies."""
    T = len(primitive)
    if axes is None:
        _, axes = plt.subplots(1, 1, figsize=(9, 3.2))
    for k, policy in enumerate(wp.POLICIES):
        m = wp.label(policy, primitive, state)
        axes.step(np.arange(T), m + 0.15 * k, where="post", label=policy, lw=1.4)
    axes.plot([0, T], [0, T], "k:", lw=0.8, label="t (now)")
    axes.set_xlabel("step t")
    axes.set_ylabel("waypoint frame M_t")
    axes.legend(fontsize=7, ncol=4)
    return axes


def waypoint_frames_figure(rgb: np.ndarray, primitive: np.ndarray, state: np.ndarray, max_cols: int = 8):
    """Rows = labelling policies; columns = the distinct waypoint frames each policy trains toward."""
    fig, axes = plt.subplots(len(wp.POLICIES), max_cols, figsize=(1.5 * max_cols, 1.6 * len(wp.POLICIES)))
    for row, policy in enumerate(wp.POLICIES):
        frames = np.unique(wp.label(policy, primitive, state))
        if len(frames) > max_cols:  # "next" and "interval" have many: show an even subsample
            frames = frames[np.linspace(0, len(frames) - 1, max_cols).round().astype(int)]
        for col in range(max_cols):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col < len(frames):
                ax.imshow(rgb[frames[col]])
                ax.set_title(f"frame {frames[col]}", fontsize=7)
            else:
                ax.axis("off")
        axes[row, 0].set_ylabel(policy, fontsize=9)
    fig.tight_layout()
    return fig


def segment_lengths(demos) -> dict[str, list[int]]:
    """Length in steps of every primitive segment, grouped by primitive name (demos: load_demo dicts)."""
    out: dict[str, list[int]] = {}
    for d in demos:
        primitive, plan = d["primitive"], d["plan"]
        edges = np.concatenate([[0], wp.pac_frames(primitive)])
        for start, end in zip(edges[:-1], edges[1:]):
            out.setdefault(plan[int(primitive[start])].name, []).append(int(end - start))
    return out
