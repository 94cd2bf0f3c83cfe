"""Figures and tables for notebook 03 (primitive parsing): where each parser's target is in a picture, how a
parser's current primitive follows the simulator's along a rollout, the accuracy per level of
`data/results/parsing.json`, and what the reply reader makes of a list of model replies.

Marks are drawn where the object stands in the scene (its `info["objects"]` position, the door handle's site for
the door), projected with the camera's own pinhole model (`plots.project`), so a mark lands on the object the
parser named, not on a guess of where it might be drawn.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib.patheffects as pe
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
import numpy as np
import pandas as pd

from pivot_r.core.primitives import Primitive
from pivot_r.viz import plots

DOOR_NAMES = ("door", "door handle")
METRICS: dict[str, str] = {"skill_acc": "skill", "target_acc": "target", "primitive_acc": "current primitive"}
# One look per parser, the same in every figure: a ring for the truth and thin line markers for the parsers,
# so the object under a mark stays visible. Parsers not listed get a tab10 colour.
STYLES: dict[str, dict] = {
    "oracle": dict(marker="o", color="#2ca02c", size=520, label="oracle (privileged)"),
    "grounded": dict(marker="x", color="#ff7f0e", size=130, label="grounded (the simulator's object list)"),
    "perceived": dict(marker="^", color="#1f77b4", size=150, label="perceived"),
    "smollm": dict(marker="+", color="#e377c2", size=220, label="smollm"),
    "hf-vlm": dict(marker="1", color="#17becf", size=220, label="hf-vlm"),
}
_STROKE = [pe.withStroke(linewidth=4.5, foreground="black")]


def _style(key: str, i: int) -> dict:
    if key in STYLES:
        return STYLES[key]
    return dict(marker="x", color=plt.get_cmap("tab10").colors[(i + 4) % 10], size=130, label=key)


def target_point(env, name: str, objects: Sequence[dict] | None = None) -> np.ndarray:
    """The world point to mark for a target name: the object's position as `objects` (the env's
    `info["objects"]`) gives it, else the simulator's; the handle's site for "door" and "door handle"."""
    if name in DOOR_NAMES:
        return env.unwrapped.handle_pos()
    for o in objects or ():
        if o["name"] == name:
            return np.asarray(o["position"], float)
    names = list(env.unwrapped.task.object_names)
    if name not in names:
        raise ValueError(f"{name!r} is no object of this scene; its objects are: {', '.join(names)}, door")
    return env.unwrapped.object_pose(name)[0]


def mark_targets(ax, env, targets: Mapping[str, str | None], camera: str = "policy",
                 objects: Sequence[dict] | None = None, legend: bool = True, lift: float = 0.11) -> dict[str, np.ndarray]:
    """Mark each parser's target (`targets`: parser name -> object name, None for "no answer") on the image
    of `camera` already shown in `ax`. The marks do not sit on the object, where they would hide it: the parsers
    that name one object get their marks side by side `lift` of the image's height above it (below it near the
    top edge), and one arrow points from them at where the object stands. Returns the pixel each parser's arrow
    points at (the object's position, projected)."""
    if not ax.images:
        raise ValueError("mark_targets draws on an image: call ax.imshow(...) first")
    h, w = ax.images[0].get_array().shape[:2]
    drawn, handles, by_object = {}, [], {}
    for i, (key, name) in enumerate(targets.items()):
        s = _style(key, i)
        ring = s["marker"] == "o"
        handles.append(Line2D([], [], marker=s["marker"], ls="none", markersize=8, markeredgewidth=2,
                              color=s["color"], markerfacecolor="none" if ring else s["color"],
                              label=f"{s['label']}: {name if name else 'no answer'}"))
        if name is not None:
            by_object.setdefault(name, []).append((i, key, s))
    for name, marks in by_object.items():
        uv = plots.project(env.unwrapped, target_point(env, name, objects), camera, w, h)[0]
        below = uv[1] - lift * h < 0.06 * h            # no room above: the marks go under the object
        row_v = uv[1] + (lift if below else -lift) * h
        step = 0.075 * w
        xs = uv[0] + (np.arange(len(marks)) - (len(marks) - 1) / 2) * step
        ax.annotate("", xy=uv, xytext=(uv[0], row_v), annotation_clip=False,
                    arrowprops=dict(arrowstyle="-|>", color="white", lw=1.4, shrinkA=7, shrinkB=4,
                                    path_effects=[pe.withStroke(linewidth=3, foreground="black")]))
        for x, (i, key, s) in zip(xs, marks):
            ring = s["marker"] == "o"
            # a ring is drawn hollow; line markers ("x", "+") take the colour as their line colour
            kw = dict(facecolors="none", edgecolors=s["color"]) if ring else dict(color=s["color"])
            size = 150 if ring else s["size"]
            ax.scatter([x], [row_v], marker=s["marker"], s=size, linewidths=2.2, zorder=5 + i,
                       **kw).set_path_effects(_STROKE)
            drawn[key] = uv
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    if legend:
        ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.01), frameon=False)
    return drawn


def label_objects(ax, env, objects: Sequence[dict], camera: str = "policy", fontsize: float = 7) -> None:
    """Write each object's name where it stands in the image shown in `ax`."""
    h, w = ax.images[0].get_array().shape[:2]
    for o in objects:
        u, v = plots.project(env.unwrapped, np.asarray(o["position"], float), camera, w, h)[0]
        ax.text(u, v, o["name"], color="white", fontsize=fontsize, ha="center", va="center",
                path_effects=plots._OUTLINE)


def tag_targets(ax, env, tags: Mapping[str, str | None], camera: str = "policy",
                objects: Sequence[dict] | None = None, fontsize: float = 7) -> dict[str, list[str]]:
    """Point at each tagged target (`tags`: tag -> object name, None for none) in the image shown in `ax`; tags
    naming the same object share one label ("#1 #4"), so none hides another. Returns object -> its tags."""
    h, w = ax.images[0].get_array().shape[:2]
    by_object: dict[str, list[str]] = {}
    for tag, name in tags.items():
        if name is not None:
            by_object.setdefault(name, []).append(tag)
    for name, which in by_object.items():
        u, v = plots.project(env.unwrapped, target_point(env, name, objects), camera, w, h)[0]
        below = v < 0.15 * h                          # near the top edge the label goes under the object
        ax.annotate(" ".join(which), xy=(u, v), xytext=(u, v + (0.12 if below else -0.12) * h), fontsize=fontsize,
                    ha="center", va="top" if below else "bottom", annotation_clip=False,
                    bbox=dict(boxstyle="round,pad=0.2", fc="#ffeb3b", ec="black", lw=0.6),
                    arrowprops=dict(arrowstyle="-|>", color="#ffeb3b", lw=1.5,
                                    path_effects=[pe.withStroke(linewidth=3, foreground="black")]))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    return by_object


def scene_answers(env, picture: np.ndarray, rgb: np.ndarray, targets: Mapping[str, str | None],
                  objects: Sequence[dict] | None = None, title: str = "", size: float = 3.6):
    """One scene, two views (the overview picture and the policy image), each parser's target marked in both."""
    fig, axes = plt.subplots(1, 2, figsize=(size * (picture.shape[1] / picture.shape[0] + 1), size + 0.9),
                             gridspec_kw=dict(width_ratios=[picture.shape[1] / picture.shape[0], 1]))
    for ax, img, camera, legend in ((axes[0], picture, "overview", True), (axes[1], rgb, "policy", False)):
        ax.imshow(img)
        ax.axis("off")
        mark_targets(ax, env, targets, camera, objects, legend)
    axes[0].set_title("overview camera", fontsize=8)
    axes[1].set_title("policy camera (what a VLM would see)", fontsize=8)
    if title:
        fig.suptitle(plots._wrap(title, size * 2.2, 9), fontsize=9)
    fig.tight_layout()
    return fig


# -------------------------------------------------------------------------------------------- progress
def plan_index(plan: Sequence[Primitive], primitive: Primitive | None, previous: int | None = None) -> int | None:
    """Where `primitive` sits in `plan`: the first match at or after `previous` (plans may repeat a primitive),
    else the first match; None when it is not in the plan at all (or there is no primitive)."""
    if primitive is None:
        return None
    hits = [i for i, p in enumerate(plan) if p == primitive]
    later = [i for i in hits if previous is None or i >= previous]
    return (later or hits or [None])[0]


def progress_figure(plan: Sequence[Primitive], simulator: Sequence[int],
                    parsers: Mapping[str, tuple[Sequence[int], Sequence[int | None]]], dt: float | None = None,
                    width: float = 9.0):
    """The simulator's current primitive (index into `plan`) at every step, and each parser's answer
    (`parsers`: name -> (steps it was asked at, its answer's index into `plan`, None if not in the plan)).
    Answers outside the plan are drawn on an extra row below it."""
    n = len(plan)
    fig, ax = plt.subplots(figsize=(width, 0.32 * (n + 1) + 1.3))
    t = np.arange(len(simulator))
    x = t * dt if dt else t
    ax.step(x, simulator, where="post", color="black", lw=2.5, label="simulator (info['primitive'], privileged)")
    for i, (key, (steps, answers)) in enumerate(parsers.items()):
        s = _style(key, i)
        steps = np.asarray(steps)
        y = np.array([-1 if a is None else a for a in answers], float)
        xs = steps * dt if dt else steps
        if len(steps) > 20:     # asked at every step: a line
            ax.step(xs, y, where="post", color=s["color"], lw=1.5, ls="--", label=s["label"])
        else:
            ax.scatter(xs, y, marker=s["marker"], color=s["color"], s=0.6 * s["size"], linewidths=2.2, zorder=4,
                       label=s["label"]).set_path_effects(_STROKE)
    ax.set_yticks(range(-1, n), ["(not in the plan)"] + [p.text for p in plan], fontsize=7)
    ax.set_ylim(n - 0.5, -1.5)
    ax.set_xlabel("time (s)" if dt else "step")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)
    fig.tight_layout()
    return fig, ax


# ------------------------------------------------------------------------------------------- accuracy
def reads_simulator(name: str, entry: Mapping) -> bool:
    """Whether a parser reads anything derived from simulator state: its class's declared `reads` (the `grounded`
    and `smollm` object list counts, docs/design.md §15), or its entry's `privileged` for a parser not known here."""
    from pivot_r.evaluation.inputs import entry, parser_reads, privileged
    from pivot_r.vlm import PARSERS

    if name in PARSERS:
        return privileged([entry(*r) for r in parser_reads(name)])
    return bool(entry.get("privileged"))


def accuracy_table(parsers: Mapping[str, dict], source: str = "") -> pd.DataFrame:
    """parsing.json's `parsers` (or a `measure()` entry per name) as one row per parser and level; "simulator
    input" says whether the parser reads anything derived from simulator state."""
    rows = []
    for name, entry in parsers.items():
        for level, r in sorted(entry["levels"].items()):
            rows.append({"parser": name + (" (privileged)" if entry.get("privileged") else ""), "level": int(level),
                         "simulator input": "yes" if reads_simulator(name, entry) else "no",
                         **{label: r.get(key) for key, label in METRICS.items()},
                         "instructions": r.get("n"), "rollout steps": r.get("primitive_steps"),
                         **({"source": source} if source else {})})
    if not rows:
        raise ValueError("no parser entries to tabulate")
    return pd.DataFrame(rows).set_index(["parser", "level"])


def latency_table(parsers: Mapping[str, dict], source: str = "") -> pd.DataFrame:
    """Latency per parser call (ms) and the share of calls whose reply could not be used."""
    rows = []
    for name, entry in parsers.items():
        lat = entry["latency_ms"]
        calls = entry.get("calls") or lat.get("calls")
        rows.append({"parser": name + (" (privileged)" if entry.get("privileged") else ""),
                     "p50 ms": lat["p50"], "p95 ms": lat["p95"], "calls": calls,
                     "unusable %": 100 * entry.get("failures", 0) / calls if calls else None,
                     **({"source": source} if source else {})})
    return pd.DataFrame(rows).set_index("parser")


def accuracy_bars(tables: Sequence[pd.DataFrame] | pd.DataFrame, goals: Mapping[str, Mapping[int, float]] | None = None,
                  size: float = 3.4, goal_label: str = "goal"):
    """One panel per metric: accuracy per level, one bar per (parser, source) row group; a bar of height 0 is
    marked "0" so that it reads as measured, not missing. `goals`: metric label -> {level: percent}, drawn as
    short dashed lines, each with its value under its level's name and one legend entry (`goal_label`). The
    legend sits above the panels, clear of every bar."""
    table = pd.concat(list(tables)) if isinstance(tables, (list, tuple)) else tables
    table = table.reset_index()
    table["who"] = table["parser"] + (" · " + table["source"] if "source" in table else "")
    groups = list(dict.fromkeys(table["who"]))
    levels = sorted(table["level"].unique())
    labels = list(METRICS.values())
    fig, axes = plt.subplots(1, len(labels), figsize=(size * len(labels), size + 0.5), sharey=True)
    width = 0.8 / max(len(groups), 1)
    goal_handle = None
    for ax, label in zip(axes, labels):
        for g, who in enumerate(groups):
            rows = table[table["who"] == who].set_index("level")
            vals = [rows[label].get(lv, np.nan) for lv in levels]
            base = who.split(" ")[0]
            color = _style(base, g)["color"]
            hatch = "//" if "live" in who else None
            x = np.arange(len(levels)) + (g - (len(groups) - 1) / 2) * width
            ax.bar(x, vals, width, color=color, hatch=hatch, edgecolor="black", lw=0.5, label=who)
            for xi, v in zip(x, vals):
                if v == 0:
                    ax.text(xi, 1, "0", ha="center", va="bottom", fontsize=7)
        ticks = [f"level {lv}" for lv in levels]
        for lv, goal in (goals or {}).get(label, {}).items():
            if lv in levels:
                i = levels.index(lv)
                goal_handle = ax.hlines(goal, i - 0.45, i + 0.45, colors="black", linestyles="--", lw=1.2)
                ticks[i] += f"\ngoal ≥ {goal:g}"
        ax.set_xticks(range(len(levels)), ticks, fontsize=8)
        ax.set_title(f"{label} accuracy", fontsize=9)
        ax.set_ylim(0, 110)
    axes[0].set_ylabel("% right")
    handles, names = axes[0].get_legend_handles_labels()
    if goal_handle is not None:
        handles.append(Line2D([], [], color="black", ls="--", lw=1.2))
        names.append(goal_label)
    fig.legend(handles, names, fontsize=7, loc="upper center", ncol=len(handles), frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / fig.get_figheight()))
    return fig


# --------------------------------------------------------------------------------------------- replies
def reading_table(replies: Sequence[tuple[str, object]], objects: Sequence[dict], width: int = 58) -> pd.DataFrame:
    """What `reply.read_do_action` makes of each (what is wrong with it, reply): the primitive, or the reason it
    counts as a failure. The reader never raises, so neither does this."""
    from pivot_r.vlm import reply as rp

    rows = []
    for case, text in replies:
        got = rp.read_do_action(text, objects)
        shown = repr(text) if not isinstance(text, str) else text.replace("\n", "⏎")
        rows.append({"case": case, "reply": shown if len(shown) <= width else shown[: width - 1] + "…",
                     "read as": got.primitive.text if got.ok else "FAILURE (kept previous): " + got.reason[:70]})
    return pd.DataFrame(rows).set_index("case")


__all__ = ["STYLES", "METRICS", "target_point", "mark_targets", "label_objects", "tag_targets", "scene_answers", "plan_index",
           "progress_figure", "accuracy_table", "latency_table", "accuracy_bars", "reading_table"]


def perception_table(seen: Sequence[Mapping], truth: Sequence[Mapping]) -> pd.DataFrame:
    """What the `perceived` parser lists (`PerceivedParser.see`) against the simulator's object list: for every
    object in either, whether it is in the scene, whether it was seen (with the head's in-view probability) and
    how far the perceived position is from the true one (cm)."""
    seen_by = {o["name"]: o for o in seen}
    rows = []
    for o in truth:
        s = seen_by.pop(o["name"], None)
        rows.append({"object": o["name"], "in the scene": "yes", "seen": "yes" if s else "no",
                     "in view p": s["in_view"] if s else np.nan,
                     "error cm": 100 * float(np.linalg.norm(np.subtract(s["position"], o["position"]))) if s
                     else np.nan})
    for name, s in seen_by.items():  # seen, but not there: a false detection
        rows.append({"object": name, "in the scene": "no", "seen": "yes", "in view p": s["in_view"],
                     "error cm": np.nan})
    return pd.DataFrame(rows).set_index("object")
