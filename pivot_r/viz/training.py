"""Figures and tables for notebooks 04 (encoders, the world model, training) and 05 (closed-loop evaluation).

Everything here reads what the commands write, or the same dicts in memory, so a notebook shows a committed
result and a small live run the same way:
    metrics.csv            `python -m pivot_r.train`            -> read_metrics, loss_curves
    <out>.log.csv          `python -m pivot_r.encoders.pretrain` -> pretrain_curves
    encoder_probe.json     `python -m pivot_r.experiments.encoder_probe`    -> probe_table, probe_bars
    the presets            `pivot_r.models.config.PRESETS`       -> preset_sizes, module_sizes, attention_parameters
    results.json, episodes.jsonl, main_table.json, generalization.json   `python -m pivot_r.evaluate`, the
                           pipeline -> main_frame, generalization_frame, beside, success_bars, timing_frame,
                           per_skill_frame, failure_table, read_episodes, replay_frames (frame_strip)

`PAPER_MAIN` and `PAPER_GENERALIZATION` are the paper's own numbers (SeaWave; its main results table and its
generalisation table), kept to be shown beside ours; nothing here measures them.
"""
from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Callable, Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from pivot_r.core.names import MODEL_NAMES, VARIATION_NAMES

# ------------------------------------------------------------------------------------ the paper's numbers
LEVEL_COLUMNS = ("level_1", "level_2", "level_3", "level_4")
VARIATION_COLUMNS = VARIATION_NAMES
# Success (%) per instruction level, their mean, and the time to execute one step (ms, RTX 4090): the paper's
# main results table, for the models this project rebuilds and for Surfer, the best baseline there (our
# gr1 is a GR-1 / Surfer-style model: a world model of the next frame).
PAPER_MAIN: dict[str, dict[str, float]] = {
    "pivot_r": {"level_1": 88.06, "level_2": 77.55, "level_3": 73.33, "level_4": 57.82, "mean": 74.19, "ms_per_step": 27},
    "rt1": {"level_1": 67.38, "level_2": 49.47, "level_3": 38.95, "level_4": 34.74, "mean": 47.64, "ms_per_step": 21},
    "bcz": {"level_1": 41.05, "level_2": 32.63, "level_3": 23.16, "level_4": 25.26, "mean": 30.53, "ms_per_step": 12},
    "gr1": {"level_1": 77.08, "level_2": 55.56, "level_3": 37.31, "level_4": 34.33, "mean": 51.07, "ms_per_step": 35},
    "surfer": {"level_1": 74.74, "level_2": 61.05, "level_3": 45.26, "level_4": 37.89, "mean": 54.74, "ms_per_step": 24},
}
# Success (%) on levels 2-4 under each variation: the paper's generalisation table (it gives no mean column).
PAPER_GENERALIZATION: dict[str, dict[str, float]] = {
    "pivot_r": {"seen": 69.57, "unseen_table": 59.17, "changing_light": 61.67, "more_distractors": 55.83},
    "rt1": {"seen": 41.05, "unseen_table": 38.33, "changing_light": 40.83, "more_distractors": 35.00},
    "bcz": {"seen": 27.02, "unseen_table": 19.17, "changing_light": 18.33, "more_distractors": 21.67},
    "gr1": {"seen": 42.40, "unseen_table": 40.83, "changing_light": 35.00, "more_distractors": 37.50},
    "surfer": {"seen": 48.07, "unseen_table": 46.67, "changing_light": 45.83, "more_distractors": 40.83},
}
LABELS = {"pivot_r": "PIVOT-R", "rt1": "RT-1", "bcz": "BC-Z", "gr1": "GR-1", "surfer": "Surfer",
          "expert": "expert (privileged)", "zeros": "zeros", "pivot_r_perceived": "PIVOT-R, perceived parser",
          "pivot_r_paper_inputs": "PIVOT-R, paper's inputs", "gr1_object_tokens": "GR-1, object tokens"}
COLORS = {"pivot_r": "#d62728", "rt1": "#1f77b4", "bcz": "#2ca02c", "gr1": "#9467bd", "surfer": "#8c564b",
          "expert": "#7f7f7f", "zeros": "#bcbd22", "pivot_r_perceived": "#ff7f0e", "pivot_r_paper_inputs": "#e377c2",
          "gr1_object_tokens": "#17becf"}
COLUMN_TITLES = {"level_1": "Level 1", "level_2": "Level 2", "level_3": "Level 3", "level_4": "Level 4",
                 "mean": "Mean", "ms_per_step": "ms/step", "episodes_per_level": "episodes/level", "seen": "Seen",
                 "unseen_table": "Unseen table", "changing_light": "Changing light",
                 "more_distractors": "More distractors"}


def shown_path(path) -> Path:
    """A path as a notebook prints it: relative to the repository when it lies inside (PIVOT_R_DATA may move
    data/ elsewhere)."""
    from pivot_r.core.config import ROOT

    path = Path(path)
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def label(model: str) -> str:
    return LABELS.get(model, model)


def model_key(title: str) -> str:
    """`label`'s inverse: a table row's title back to the model's key (for its colour)."""
    return next((k for k, v in LABELS.items() if v == title), title)


def color(model: str, i: int = 0) -> str:
    return COLORS.get(model, plt.get_cmap("tab10").colors[(i + 5) % 10])


# ------------------------------------------------------------------------------------------- training
@contextlib.contextmanager
def quiet_progress():
    """Progress bars off for the calls inside, for a notebook: `python -m pivot_r.train` draws a tqdm bar and
    refreshes it at every logged step, which a notebook keeps as hundreds of output lines. Inside this context
    every tqdm bar is created disabled (what the run prints besides its bar, and its files, are unchanged); a
    terminal run, outside it, keeps its live bar."""
    from tqdm import std

    saved = std.tqdm.__dict__["__init__"]   # restored as it was (tqdm wraps it to read TQDM_* variables)
    original = std.tqdm.__init__

    def init(self, *args, **kwargs):
        kwargs["disable"] = True
        original(self, *args, **kwargs)

    std.tqdm.__init__ = init
    try:
        yield
    finally:
        std.tqdm.__init__ = saved


def read_metrics(source) -> pd.DataFrame:
    """A run's metrics.csv (the run folder or the file) as numbers; empty cells (a training row has no
    validation loss, a baseline no scene loss) become NaN."""
    path = Path(source)
    path = path / "metrics.csv" if path.is_dir() else path
    if not path.is_file():
        raise ValueError(f"{source}: no metrics.csv there (train with `python -m pivot_r.train --out {source}`)")
    return pd.read_csv(path).apply(pd.to_numeric, errors="coerce")


def _frame(source) -> pd.DataFrame:
    return source if isinstance(source, pd.DataFrame) else read_metrics(source)


def loss_curves(runs: Mapping[str, object], smooth: int = 1, panel: float = 2.7, bins: int = 256):
    """L_act with one panel per model (the panels share their y axis, so heights compare across panels, and
    curves that fall alike do not hide one another), the chance level ln(bins) dashed; then one panel of
    L_scene for the models that predict a scene, on a log scale (PIVOT-R's waypoint and GR-1's next frame are
    targets of very different difficulty). Lines are the training losses (a rolling mean over `smooth`
    logged rows), dots the validation losses on held-out demos. `runs`: model name -> run folder, metrics.csv
    or its DataFrame. Axes: the L_act panels in the order of `runs`, then the L_scene panel."""
    if not runs:
        raise ValueError("loss_curves needs at least one run")
    frames = {name: _frame(source) for name, source in runs.items()}
    fig, axes = plt.subplots(1, len(frames) + 1, figsize=(panel * (len(frames) + 1.3), panel + 0.5),
                             gridspec_kw=dict(width_ratios=[1] * len(frames) + [1.3]))
    act_axes, scene = axes[:-1], axes[-1]
    for ax in act_axes[1:]:
        ax.sharey(act_axes[0])
    for i, ((name, df), ax) in enumerate(zip(frames.items(), act_axes)):
        train = df[df["loss"].notna()] if "loss" in df else df.iloc[:0]
        val = df[df["val_loss"].notna()] if "val_loss" in df else df.iloc[:0]
        c = color(name, i)
        for key, target in (("loss_act", ax), ("loss_scene", scene)):
            if key not in train or train[key].isna().all():
                continue  # a model without a scene prediction has no L_scene
            y = train[key].rolling(max(1, smooth), min_periods=1).mean()
            target.plot(train["step"], y, color=c, lw=1.4, label=f"{label(name)} (train)")
            vkey = f"val_{key}"
            if vkey in val and val[vkey].notna().any():
                target.plot(val["step"], val[vkey], "o", color=c, ms=4, mec="black", mew=0.5,
                            label=f"{label(name)} (valid)")
        last = [f"{what} {df[k].dropna().iloc[-1]:.2f}" for what, k in (("train", "loss_act"), ("valid", "val_loss_act"))
                if k in df and df[k].notna().any()]
        ax.set_title(f"{label(name)}: L_act\n(last: {', '.join(last) or 'none logged'})", fontsize=9)
        ax.set_xlabel("training step")
    chance = np.log(bins)
    for ax in act_axes:
        ax.axhline(chance, color="black", ls="--", lw=0.8, label=f"chance: ln {bins} = {chance:.2f}")
        ax.legend(fontsize=7, loc="best")
    act_axes[0].set_ylabel(f"L_act: cross-entropy over 7 x {bins} bins")
    scene.set_title("L_scene: MSE of the predicted tokens\nto the target frame's (log scale)", fontsize=9)
    scene.set_xlabel("training step")
    if scene.lines:
        scene.set_yscale("log")
        scene.legend(fontsize=7)
    else:
        scene.text(0.5, 0.5, "no run with this loss", ha="center", va="center", transform=scene.transAxes)
    fig.tight_layout()
    return fig


def loss_summary(runs: Mapping[str, object]) -> pd.DataFrame:
    """The numbers behind `loss_curves`, one row per model: the first and last logged training L_act, the
    last validation L_act, and the same for L_scene where the model has it (NaN where it has not). A notebook
    quotes these rather than reading them off the figure."""
    if not runs:
        raise ValueError("loss_summary needs at least one run")
    rows = {}
    for name, source in runs.items():
        df = _frame(source)
        row = {}
        for key, short in (("loss_act", "L_act"), ("loss_scene", "L_scene")):
            train = df[key].dropna() if key in df else pd.Series(dtype=float)
            val = df[f"val_{key}"].dropna() if f"val_{key}" in df else pd.Series(dtype=float)
            row[f"{short} first"] = train.iloc[0] if len(train) else np.nan
            row[f"{short} last"] = train.iloc[-1] if len(train) else np.nan
            row[f"{short} valid last"] = val.iloc[-1] if len(val) else np.nan
        row["steps"] = df["step"].max()
        rows[label(name)] = row
    return pd.DataFrame.from_dict(rows, orient="index").astype(float)


def pretrain_curves(log, size: tuple[float, float] = (11.0, 3.0)):
    """SimCLIP's pretraining log (<out>.log.csv, or its DataFrame): held-out caption<->frame top-1 retrieval beside
    its chance level, the keypoint head's error (pixels of a 224-px frame) and the gripper head's (cm), over
    training minutes."""
    df = log if isinstance(log, pd.DataFrame) else pd.read_csv(log)
    if df.empty:
        raise ValueError(f"{log}: the pretraining log has no rows yet")
    minutes = df["train_seconds"] / 60.0
    fig, axes = plt.subplots(1, 3, figsize=size)
    axes[0].plot(minutes, 100 * df["retrieval_top1"], "o-", color="#d62728", ms=3, label="held-out top-1")
    axes[0].plot(minutes, 100 * df["chance"], "--", color="black", lw=1, label="chance")
    axes[0].set_ylabel("%")
    axes[0].set_title("caption <-> frame retrieval", fontsize=9)
    axes[0].legend(fontsize=7)
    axes[1].plot(minutes, df["kp_px"], "o-", color="#1f77b4", ms=3)
    axes[1].set_title("object keypoints: median error (px of 224)", fontsize=9)
    axes[2].plot(minutes, df["grip_cm"], "o-", color="#2ca02c", ms=3)
    axes[2].set_title("gripper position: median error (cm)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("training minutes")
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
    fig.tight_layout()
    return fig


def pretrain_summary(log) -> pd.DataFrame:
    """The numbers behind `pretrain_curves`: each held-out read-out at the first and the last evaluation of a
    pretraining log (<out>.log.csv or its DataFrame), and the change, with the direction that is better (retrieval
    up, errors down). A notebook quotes these rather than reading them off the figure."""
    df = log if isinstance(log, pd.DataFrame) else pd.read_csv(log)
    if df.empty:
        raise ValueError(f"{log}: the pretraining log has no rows yet")
    first, last = df.iloc[0], df.iloc[-1]
    rows = {"caption <-> frame retrieval (%)": (100 * first["retrieval_top1"], 100 * last["retrieval_top1"], "up"),
            "chance (%)": (100 * first["chance"], 100 * last["chance"], ""),
            "object keypoints (px of 224)": (first["kp_px"], last["kp_px"], "down"),
            "gripper position (cm)": (first["grip_cm"], last["grip_cm"], "down")}
    frame = pd.DataFrame.from_dict(rows, orient="index", columns=["first", "last", "better"])
    frame.insert(2, "change", frame["last"] - frame["first"])
    frame.attrs["steps"] = (int(first["step"]), int(last["step"]))
    frame.columns.name = f"evaluations at steps {int(first['step'])} and {int(last['step'])}"
    return frame


# --------------------------------------------------------------------------------------------- probes
def probe_table(result, source: str = "") -> pd.DataFrame:
    """encoder_probe.json (a path or its dict) as one row per encoder: median held-out errors in cm."""
    if not isinstance(result, Mapping):
        import json

        result = json.loads(Path(result).read_text())
    encoders = result.get("encoders") or {}
    if not encoders:
        raise ValueError("the probe result holds no encoders")
    rows = [{"encoder": name, "objects cm": r["target_cm"], "gripper cm": r["gripper_cm"], "held-out frames": r["frames"],
             **({"source": source} if source else {})} for name, r in encoders.items()]
    return pd.DataFrame(rows).set_index("encoder")


def probe_bars(table: pd.DataFrame, goal_cm: float = 2.0, size: tuple[float, float] = (8.0, 3.2)):
    """Objects and gripper error per encoder (lower is better), with the goal as a dashed line."""
    if table.empty:
        raise ValueError("probe_bars needs at least one encoder")
    sources = table["source"] if "source" in table.columns else [""] * len(table)
    names = [f"{name}\n[{source}]" if source else str(name) for name, source in zip(table.index, sources)]
    x = np.arange(len(table))
    fig, ax = plt.subplots(figsize=size)
    ax.bar(x - 0.2, table["objects cm"], 0.4, color="#1f77b4", edgecolor="black", lw=0.5, label="objects (median over objects)")
    ax.bar(x + 0.2, table["gripper cm"], 0.4, color="#ff7f0e", edgecolor="black", lw=0.5, label="gripper")
    ax.axhline(goal_cm, color="black", ls="--", lw=1, label=f"goal: {goal_cm:g} cm")
    ax.set_xticks(x, names, fontsize=7)
    ax.set_ylabel("median held-out error (cm)")
    ax.set_title("ridge probe from frozen tokens to table positions", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------------ model sizes
def trainable(module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def attention_parameters(model) -> int:
    """Trainable weights inside the attention layers (query, key/value and output projections) of a model."""
    from pivot_r.models.blocks import Attention

    return sum(trainable(m) for m in model.modules() if isinstance(m, Attention))


def module_sizes(model) -> dict[str, int]:
    """Trainable parameters per top-level part of a policy (what `python -m pivot_r.train --dry-run` lists)."""
    sizes = {name: trainable(child) for name, child in model.named_children()}
    sizes.update({name: p.numel() for name, p in model.named_parameters(recurse=False) if p.requires_grad})
    return {k: v for k, v in sizes.items() if v}


def preset_sizes(presets: Mapping[str, object], models: Sequence[str] = MODEL_NAMES) -> pd.DataFrame:
    """Trainable parameters (millions) of each model under each preset, at the preset's default token widths,
    with PIVOT-R's scene and action modules and the share of all weights that sit in attention layers."""
    from pivot_r.models import make_model

    rows = []
    for preset_name, cfg in presets.items():
        for name in models:
            model = make_model(name, cfg, cfg.token_dim, cfg.text_dim)
            sizes = module_sizes(model)
            total = model.num_trainable()
            rows.append({"preset": preset_name, "model": label(name), "d_model": cfg.d_model,
                         "LS + LA": f"{cfg.scene_layers} + {cfg.action_layers}", "ffn_mult": cfg.ffn_mult,
                         "total M": total / 1e6,
                         "scene module M": sizes.get("scene_module", 0) / 1e6 if name == "pivot_r" else np.nan,
                         "action module M": sizes.get("action_module", 0) / 1e6 if name == "pivot_r" else np.nan,
                         "attention M": attention_parameters(model) / 1e6})
    return pd.DataFrame(rows).set_index(["preset", "model"])


# ------------------------------------------------------------------------------------------- tables
def _titled(df: pd.DataFrame) -> pd.DataFrame:
    return df.rename(columns=COLUMN_TITLES)


def main_frame(table: Mapping, columns: Sequence[str] | None = None) -> pd.DataFrame:
    """main_table.json (or `evaluate.main_table`'s dict) as a DataFrame: one row per model, success in %.
    `columns` default: the levels any model has, then mean, ms_per_step and episodes_per_level. A table whose rows
    say whether they read anything privileged gets a last column, "privileged" ("yes" / "no")."""
    models = table.get("models") or {}
    if not models:
        raise ValueError("the table holds no models")
    if columns is None:
        levels = [c for c in LEVEL_COLUMNS if any(c in row for row in models.values())]
        columns = (*levels, "mean", "ms_per_step", "episodes_per_level")
    rows = {label(m): {c: (np.nan if row.get(c) is None else row[c]) for c in columns} for m, row in models.items()}
    frame = _titled(pd.DataFrame.from_dict(rows, orient="index")[list(columns)].astype(float))
    if any("privileged" in row for row in models.values()):
        frame["privileged"] = ["yes" if row.get("privileged") else "no" for row in models.values()]
    return frame


def generalization_frame(table: Mapping) -> pd.DataFrame:
    """generalization.json (or `evaluate.generalization_table`'s dict): one row per model, one column per
    variation (mean success over the table's levels), their mean and the policy's ms per step."""
    models = table.get("models") or {}
    if not models:
        raise ValueError("the table holds no models")
    present = [v for v in VARIATION_COLUMNS if any(v in row for row in models.values())]
    return main_frame(table, (*present, "mean", "ms_per_step", "episodes_per_level"))


def paired_frame(table: Mapping) -> pd.DataFrame:
    """main_table.json's `paired_with_pivot_r`: one row per baseline, the episodes only PIVOT-R solved, those only
    the baseline solved, and the exact McNemar p-value of that split (`pivot_r.core.paired`). generalization.json
    keeps one such split per variation: then one row per (baseline, variation). Empty when the table has no such
    entry (no PIVOT-R, or runs from before results.json kept their outcomes)."""
    def row(m: str, p: Mapping) -> dict:
        other = p["other_only"] if "other_only" in p else p[f"{m}_only"]  # the record's rows / a pipeline table
        return {"episodes": p["episodes"], "PIVOT-R only": p["pivot_r_only"], "baseline only": other,
                "p (paired)": p["p_value"]}

    rows = {}
    for m, p in (table.get("paired_with_pivot_r") or {}).items():
        if "episodes" in p:
            rows[label(m)] = row(m, p)
        else:  # per variation
            rows.update({(label(m), COLUMN_TITLES.get(v, v)): row(m, pv) for v, pv in p.items()})
    frame = pd.DataFrame.from_dict(rows, orient="index")
    if isinstance(frame.index, pd.MultiIndex):
        frame.index.names = ["baseline", "variation"]
    return frame


def seed_frame(table: Mapping) -> pd.DataFrame:
    """The table of record's rows trained on several seeds: each seed's mean success, their mean and the 95 %
    interval over seeds (`pivot_r.evaluation.record`)."""
    rows = {label(m): {**{f"seed {k}": v for k, v in enumerate(row["seed_means"])}, "mean of seeds":
                       float(np.mean(row["seed_means"])), "ci95 low": row["ci95"][0], "ci95 high": row["ci95"][1]}
            for m, row in (table.get("models") or {}).items() if row.get("seed_means")}
    if not rows:
        raise ValueError("no row of the table was trained on several seeds")
    return pd.DataFrame.from_dict(rows, orient="index")


def seed_dots(frame: pd.DataFrame, size: tuple[float, float] = (7.0, 2.2)):
    """`seed_frame` drawn: a dot per training seed, the 95 % interval over seeds as a bar, | the mean of seeds."""
    seeds = [c for c in frame.columns if c.startswith("seed ")]
    fig, ax = plt.subplots(figsize=size)
    for y, model in enumerate(frame.index):
        row, c = frame.loc[model], color(model_key(model), y)
        ax.plot([row["ci95 low"], row["ci95 high"]], [y, y], color=c, lw=6, alpha=0.3)
        ax.plot(row[seeds], [y] * len(seeds), "o", color=c)
        ax.plot(row["mean of seeds"], y, "|", color="black", ms=14)
    ax.set_yticks(range(len(frame)), frame.index)
    ax.set_xlabel("mean success over the 4 levels (%): a dot per training seed, the bar its 95 % interval")
    ax.invert_yaxis()
    fig.tight_layout()
    return fig


def paper_frame(paper: Mapping[str, Mapping[str, float]] = PAPER_MAIN) -> pd.DataFrame:
    """One of the paper's tables (PAPER_MAIN or PAPER_GENERALIZATION) as a DataFrame like `main_frame`'s."""
    rows = {label(m): dict(v) for m, v in paper.items()}
    return _titled(pd.DataFrame.from_dict(rows, orient="index").astype(float))


def beside(ours: pd.DataFrame, paper: pd.DataFrame, ours_name: str = "ours") -> pd.DataFrame:
    """Each column of ours next to the paper's same column (columns both share), every model of either."""
    shared = [c for c in ours.columns if c in paper.columns]
    if not shared:
        raise ValueError(f"no column in common between {list(ours.columns)} and {list(paper.columns)}")
    both = pd.concat({ours_name: ours[shared], "paper": paper[shared]}, axis=1)
    both = both.swaplevel(axis=1)[shared]
    order = list(ours.index) + [m for m in paper.index if m not in ours.index]
    return both.reindex(order)


def success_bars(frames: Mapping[str, pd.DataFrame], columns: Sequence[str], title: str = "",
                 size: tuple[float, float] = (10.0, 3.4)):
    """Grouped bars: one group per column (levels or variations), one bar per (source, model). The first
    source is drawn solid, later ones (e.g. "paper") hatched and lighter. `frames`: source -> a table from
    `main_frame` / `paper_frame` (titled columns or raw keys)."""
    cols = [COLUMN_TITLES.get(c, c) for c in columns]
    bars = []
    for s, (source, df) in enumerate(frames.items()):
        for model in df.index:
            bars.append((source, s, model, model_key(model), [df.loc[model].get(c, np.nan) for c in cols]))
    if not bars:
        raise ValueError("success_bars needs at least one table with a model")
    width = 0.84 / len(bars)
    fig, ax = plt.subplots(figsize=size)
    for i, (source, s, model, key, values) in enumerate(bars):
        ax.bar(np.arange(len(cols)) + (i - (len(bars) - 1) / 2) * width, values, width, color=color(key, i),
               alpha=1.0 if s == 0 else 0.45, hatch=None if s == 0 else "//", edgecolor="black", lw=0.5,
               label=f"{model} ({source})")
    for patch in ax.patches:  # a bar of height 0 is invisible: say it is there
        if patch.get_height() == 0:
            ax.text(patch.get_x() + patch.get_width() / 2, 1, "0", ha="center", va="bottom", fontsize=6)
    ax.set_xticks(range(len(cols)), cols)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return fig


def timing_frame(summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Milliseconds per control step, measured apart (mean and p95): the policy's whole `act` call, the
    simulator's step (physics and rendering), the parser's call; and, within the policy, its own stages
    (`PolicyRunner.timings`: image encoder, scene module, action module). `summaries`: model -> results.json."""
    rows = {}
    for model, s in summaries.items():
        ms = s["ms_per_step"]
        row = {f"{part} {stat}": ms[part][stat] for part in ("policy", "sim", "parser") for stat in ("mean", "p95")}
        for stage in ("encoder", "scene", "action"):
            stats = ms.get("policy_modules", {}).get(stage) or {}
            row[f"{stage} mean"] = stats.get("mean") if stats.get("n") else None
        rows[label(model)] = row
    if not rows:
        raise ValueError("no evaluation summaries to tabulate")
    return pd.DataFrame.from_dict(rows, orient="index").astype(float)


# ------------------------------------------------------------------------------------------- failures
def per_skill_frame(summaries: Mapping[str, Mapping]) -> pd.DataFrame:
    """Success (%) per skill, one column per model (`summaries`: model -> results.json dict), with the
    episode count of each cell as 'successes/episodes' in a second column level."""
    rows: dict[str, dict] = {}
    for model, s in summaries.items():
        for skill, r in s["per_skill"].items():
            rows.setdefault(skill, {})[(label(model), "success %")] = r["success"]
            rows[skill][(label(model), "n")] = f"{r['successes']}/{r['episodes']}"
    if not rows:
        raise ValueError("no per-skill results to tabulate")
    df = pd.DataFrame.from_dict(rows, orient="index")
    df.columns = pd.MultiIndex.from_tuples(df.columns)
    return df


def _plan_names(skill: str) -> list[str]:
    from pivot_r.sim import skills

    return [p.name for p in skills.plan(skill, "X", second="B", direction="left")]


def _furthest(record: Mapping) -> tuple[int, list[str]]:
    names = _plan_names(record["skill"])
    k = int(record["furthest_primitive"])
    if not 0 <= k < len(names):
        raise ValueError(f"episode {record.get('key')}: furthest primitive {k} is outside its plan of {len(names)}")
    return k, names


def stopped_at(record: Mapping) -> str:
    """Where a failed episode got to: 'k/n name', the plan's furthest current primitive (so k - 1 primitives
    were completed and the k-th never was)."""
    k, names = _furthest(record)
    return f"{k + 1}/{len(names)} {names[k]}"


def failure_table(records: Sequence[Mapping]) -> pd.DataFrame:
    """Failed episodes counted by skill and by the primitive they stopped at ('k. name': the k-th primitive of
    the skill's plan, never completed), from episode records (evaluate's episodes.jsonl), with each skill's plan;
    a row per skill that failed at least once."""
    failed = [r for r in records if not r["success"]]
    if not failed:
        return pd.DataFrame(columns=["failures", "plan"])
    where = []
    for r in failed:
        k, names = _furthest(r)
        where.append((k, f"{k + 1}. {names[k]}"))
    df = pd.DataFrame({"skill": [r["skill"] for r in failed], "stopped at": [w for _, w in where]})
    table = pd.crosstab(df["skill"], df["stopped at"])
    table = table[sorted(table.columns, key=lambda c: (int(c.split(".")[0]), c))]
    table.columns.name = "stopped at"
    table.insert(0, "failures", table.sum(axis=1))
    table["plan"] = [" > ".join(_plan_names(skill)) for skill in table.index]
    return table


def approach_failures(records: Sequence[Mapping], near_cm: float = 2.5, still_steps: int = 10) -> pd.DataFrame:
    """How the failures that never finished the first primitive, *close to*, ended, from episode records
    (evaluate's `closest_cm`, `still_steps`, `final_yaw_deg`, `direction`), per skill whose plan starts with
    *close to* an object (not the doors, whose target is the handle, and not *place*, whose plan starts with
    *move down* of an object already in the hand: its failures are in `failure_table`):
    - *came within near_cm*: the hand got that close to the target (for a push, to where the push starts) and
      the primitive still did not change (its check asks for 8-12 mm);
    - *ended still*: the hand stood still for the last `still_steps` steps or more, however far away;
    - *turned for another push* (pushes only): the final yaw is more than 45 degrees from the push's, as for
      the push the other way.
    `closest cm` is the median of the nearest approach."""
    from pivot_r.sim import skills as sk

    rows = {}
    for r in records:
        if (r["success"] or int(r["furthest_primitive"]) != 0 or r["target"] == "door"
                or _plan_names(r["skill"])[0] != "close to"):
            continue
        if r.get("closest_cm") is None:
            raise ValueError(f"episode {r.get('key')}: no closest_cm (its log predates it): evaluate again")
        skill = sk.get(r["skill"])
        row = rows.setdefault(r["skill"], {"failed at close to": 0, f"came within {near_cm:g} cm": 0,
                                           "ended still": 0, "turned for another push": None, "closest cm": []})
        row["failed at close to"] += 1
        row[f"came within {near_cm:g} cm"] += int(r["closest_cm"] <= near_cm)
        row["ended still"] += int(r["still_steps"] >= still_steps)
        if skill.push_direction is not None:
            push = np.degrees(sk.push_yaw(skill.push_direction(r["direction"])))
            yaw_error = (r["final_yaw_deg"] - push + 180) % 360 - 180
            row["turned for another push"] = (row["turned for another push"] or 0) + int(abs(yaw_error) > 45)
        row["closest cm"].append(r["closest_cm"])
    for row in rows.values():
        row["closest cm"] = float(np.median(row["closest cm"]))
    table = pd.DataFrame.from_dict(rows, orient="index")
    if len(table):
        table["turned for another push"] = table["turned for another push"].astype("Int64")  # blank off the pushes
    table.index.name = "skill"
    return table


def read_episodes(run) -> list[dict]:
    """The episode records of an evaluation folder: its episodes.jsonl in log order, or where that log is not
    there (logs are not committed), the outcome columns its results.json keeps (`evaluate.OUTCOME_KEYS`)."""
    from pivot_r.evaluation.log import LOG_NAME, read_log
    from pivot_r.evaluation.tables import RESULTS_NAME

    path = Path(run)
    log = path / LOG_NAME if path.is_dir() else path
    if log.is_file():
        _, records, _ = read_log(log)
        return list(records.values())
    results = path / RESULTS_NAME if path.is_dir() else path.with_name(RESULTS_NAME)
    outcomes = json.loads(results.read_text()).get("outcomes") if results.is_file() else None
    if not outcomes:
        raise ValueError(f"{run}: no evaluation log there, and no results.json with episode outcomes")
    return [dict(zip(outcomes, row)) for row in zip(*outcomes.values())]


def distinct_steps(thumbnails: Sequence[np.ndarray], count: int, min_change: float = 0.15,
                   min_levels: float = 0.5) -> list[int]:
    """Up to `count` steps of an episode whose pictures differ (`thumbnails`: one small image per step): the first
    and the last, then again and again the step whose picture is furthest (mean absolute pixel difference) from
    every step already chosen, as long as that distance is at least `min_change` of the largest change from the
    first picture and at least `min_levels` grey levels (of 255; the arm moving a few centimetres changes an 80 x 60
    overview by about one). A policy that moves early and then stands still is shown where it moved and once standing
    still, in fewer than `count` frames if fewer differ, not in six copies of its stillness."""
    T = len(thumbnails)
    if count < 1 or T == 0:
        raise ValueError(f"distinct_steps needs count >= 1 and at least one picture (got {count}, {T})")
    flat = np.asarray(thumbnails, np.float32).reshape(T, -1)
    chosen = sorted({0, T - 1})[:count]
    nearest = np.min([np.abs(flat - flat[c]).mean(axis=1) for c in chosen], axis=0)
    largest = float(np.abs(flat - flat[0]).mean(axis=1).max())
    while len(chosen) < min(count, T):
        t = int(np.argmax(nearest))
        if nearest[t] < max(min_change * largest, min_levels, 1e-6):  # what is left looks like one already shown
            break
        chosen.append(t)
        nearest = np.minimum(nearest, np.abs(flat - flat[t]).mean(axis=1))
    return sorted(set(chosen))


def frame_strip(env, qpos: Sequence[np.ndarray], count: int = 6, cameras: Sequence[str] = ("overview",),
                width: int = 320, height: int = 240, spacing: str = "time") -> tuple[list[int], list[np.ndarray]]:
    """`count` frames of a recorded episode (its qpos per step), rendered with the visual meshes from each camera in
    turn: (steps, images), the images camera by camera (one grid row per camera with cols=len(steps)). Which
    frames: spacing "time", `count` evenly spaced in time; "change", up to `count` whose pictures differ
    (`distinct_steps`, judged on small renders of every step from the first camera). The env's episode state is overwritten (reset it before
    stepping again)."""
    import mujoco

    if count < 1 or len(qpos) == 0 or not cameras:
        raise ValueError(f"frame_strip needs count >= 1, a non-empty qpos list and a camera (got {count}, "
                         f"{len(qpos)} states, cameras {list(cameras)})")
    if spacing not in ("time", "change"):
        raise ValueError(f"spacing must be 'time' or 'change', not {spacing!r}")
    env = env.unwrapped

    def pose(t):
        env.data.qpos[:] = qpos[t]
        mujoco.mj_forward(env.model, env.data)

    if spacing == "change":
        thumbnails = []
        for t in range(len(qpos)):
            pose(t)
            thumbnails.append(env.picture(cameras[0], width=80, height=60))
        steps = distinct_steps(thumbnails, count)
    else:
        steps = sorted({int(round(t)) for t in np.linspace(0, len(qpos) - 1, count)})
    images = {camera: [] for camera in cameras}
    for t in steps:
        pose(t)
        for camera in cameras:
            images[camera].append(env.picture(camera, width=width, height=height))
    return steps, [im for camera in cameras for im in images[camera]]


def replay_frames(policy_factory: Callable, record: Mapping, *, image_size: int, control_hz: float,
                  parser: str = "oracle", count: int = 6, **picture) -> tuple[dict, list[int], list[np.ndarray]]:
    """Re-run one logged episode from its seed (evaluation is deterministic for a deterministic policy) and
    render `count` frames of it: (the re-run's record, steps, images). Compare the record with the logged one
    to check it is the same episode."""
    from pivot_r.evaluation.episodes import EpisodeJob, PHRASING
    from pivot_r.evaluation.runner import EpisodeRunner

    runner = EpisodeRunner({"image_size": image_size, "control_hz": control_hz, "parser": parser,
                            "variation": record["variation"], "phrasing": record.get("phrasing", PHRASING),
                            "policy_factory": policy_factory})
    try:
        job = EpisodeJob(record["level"], record["skill"], record["episode"], record["seed"])
        again, qpos = runner.run(job, record_qpos=True)
        steps, images = frame_strip(runner.env, qpos, count, **picture)
    finally:
        runner.close()
    return again, steps, images


__all__ = ["PAPER_MAIN", "PAPER_GENERALIZATION", "LEVEL_COLUMNS", "VARIATION_COLUMNS", "shown_path", "label", "color",
           "read_metrics", "loss_curves", "pretrain_curves", "probe_table", "probe_bars", "attention_parameters",
           "module_sizes", "preset_sizes", "main_frame", "generalization_frame", "paper_frame", "beside",
           "success_bars", "timing_frame", "per_skill_frame", "stopped_at", "failure_table", "read_episodes",
           "frame_strip", "distinct_steps", "replay_frames", "loss_summary", "pretrain_summary", "quiet_progress",
           "paired_frame", "seed_frame", "seed_dots", "approach_failures"]
