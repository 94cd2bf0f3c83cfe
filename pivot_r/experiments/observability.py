"""What the policy camera really shows: true colours, light that changes the image, a visible grasp.

A model trained on MiniWave images can only learn what those images contain, so these three properties
are measured on rendered frames, with segmentation renders saying which pixel belongs to which geom:

- colour: the median colour of an object's visible pixels must read as its colour word (hue bands below);
- light: under `changing_light` the image's mean brightness must swing within an episode;
- occlusion: during expert demos the target must keep a good share of the pixels it would cover if
  nothing stood between it and the camera (the arm, the hand, other objects).

    python -m pivot_r.experiments.observability --out data/results/observability.json

prints all three and writes them to one JSON file (README's tables come from it).
"""
from __future__ import annotations

import argparse
import colorsys
import sys
import time
from pathlib import Path

import numpy as np

from pivot_r.core.io import write_json
from pivot_r.core.command import recorded_command
from pivot_r.sim import objects as objs
from pivot_r.sim.segmentation import Segmenter, object_geoms

# Hue bands (degrees) for the catalogue's colour words. White is told by low saturation; pink is a
# light, moderately saturated red-magenta, so it is told from red by saturation and hue together.
HUE_BANDS: dict[str, tuple[float, float]] = {
    "red": (-15, 14), "orange": (14, 42), "yellow": (42, 70), "green": (78, 170),
    "blue": (185, 250), "purple": (255, 295),
}
WHITE_MAX_SAT = 0.22
WHITE_MIN_VALUE = 0.35  # a white object in the dimmest changing light is still white, not "unnamed"
PINK_HUE = (295, 355)   # magenta to red: pink when saturation is moderate
PINK_MAX_SAT = 0.65


def colour_word(rgb) -> str:
    """The colour word a person would use for an sRGB colour (0-255), from its hue, saturation, value."""
    r, g, b = (float(c) / 255 for c in rgb)
    h, s, v = colorsys.rgb_to_hsv(r, g, b)
    hue = h * 360
    if s < WHITE_MAX_SAT and v > WHITE_MIN_VALUE:
        return "white"
    if (PINK_HUE[0] <= hue <= PINK_HUE[1] or hue < 10) and s < PINK_MAX_SAT and v > 0.4:
        return "pink"
    signed = hue - 360 if hue > 345 else hue
    for word, (lo, hi) in HUE_BANDS.items():
        if lo <= signed < hi:
            return word
    return "unnamed"


def interior(mask: np.ndarray) -> np.ndarray:
    """A mask without its border pixels: there the RGB render blends the object with what is behind it."""
    inner = mask.copy()
    inner[1:] &= mask[:-1]
    inner[:-1] &= mask[1:]
    inner[:, 1:] &= mask[:, :-1]
    inner[:, :-1] &= mask[:, 1:]
    return inner


def lit_colour(pixels: np.ndarray) -> np.ndarray:
    """Median colour of the brightest quarter of an object's pixels: the faces the light falls on, whose colour
    a person names (a white carton's shaded side is grey, but nobody calls the carton grey)."""
    value = pixels.max(axis=1)
    return np.median(pixels[value >= np.percentile(value, 75)], axis=0)


# ------------------------------------------------------------------------------------------- segmentation
# ------------------------------------------------------------------------------------------------ colours
def measure_colours(env, variations=("seen", "unseen_table", "changing_light"), seeds=range(3)) -> dict:
    """Median visible colour of every catalogue object, alone on the table, per variation and seed."""
    seg = Segmenter(env)
    out: dict = {}
    try:
        for spec in objs.CATALOG:
            rows = []
            skill = "pick"
            for variation in variations:
                for seed in seeds:
                    env.reset(seed=seed, options={"skill": skill, "level": 1, "target": spec.name,
                                                  "variation": variation})
                    # under changing light: near its brightest (1.5 s) and its darkest (4.7 s) moment
                    for t in ((15, 47) if variation == "changing_light" else (0,)):
                        while env.steps < t:
                            env.step(np.zeros(7, np.float32))
                        rgb = env.render_camera()
                        mask = interior(np.isin(seg.geom_ids(), object_geoms(env, spec.name)))
                        colour = lit_colour(rgb[mask]) if mask.any() else np.zeros(3)
                        rows.append({"variation": variation, "seed": seed, "t_s": round(env.steps * env.dt, 2),
                                     "pixels": int(mask.sum()), "rgb": [int(c) for c in colour],
                                     "word": colour_word(colour)})
            out[spec.name] = {"colour": spec.color, "renders": rows,
                              "agree": sum(r["word"] == spec.color for r in rows), "n": len(rows)}
    finally:
        seg.close()
    return out


# -------------------------------------------------------------------------------------------------- light
def lit_side(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Where on an object the light falls: the brightness-weighted centre of its pixels minus their plain
    centre, in pixels (column, row). It moves when the light's direction moves."""
    rows, cols = np.nonzero(mask)
    value = rgb[rows, cols].astype(float).mean(axis=1)
    centre = np.array([cols.mean(), rows.mean()])
    return np.array([cols @ value, rows @ value]) / max(value.sum(), 1e-9) - centre


def measure_light(env, seeds=range(5), steps: int = 60) -> dict:
    """Over an idle episode: the image's mean brightness, and how far the lit side of the target moves (px),
    under `changing_light` and under `seen`; and the brightness of `seen` episodes across resets."""
    seg = Segmenter(env)
    episodes = {"changing_light": [], "seen": []}
    try:
        for variation, rows in episodes.items():
            for seed in seeds:
                env.reset(seed=seed, options={"skill": "pick", "level": 2, "variation": variation})
                geoms = object_geoms(env, env.task.target)
                means, sides = [], []
                for t in range(steps + 1):
                    rgb = env.render_camera() if t == 0 else env.step(np.zeros(7, np.float32))[0]["rgb"]
                    means.append(float(rgb.mean()))
                    mask = interior(np.isin(seg.geom_ids(), geoms))
                    if mask.sum() > 20:
                        sides.append(lit_side(rgb, mask))
                moved = np.linalg.norm(np.array(sides) - sides[0], axis=1).max() if sides else 0.0
                rows.append({"seed": seed, "min": min(means), "max": max(means),
                             "swing": (max(means) - min(means)) / max(means), "lit_side_moves_px": float(moved)})
    finally:
        seg.close()
    seen = [r["max"] for r in episodes["seen"]]  # an idle seen episode keeps its light: max = its brightness
    return {"changing_light": episodes["changing_light"], "seen": episodes["seen"],
            "min_swing": min(r["swing"] for r in episodes["changing_light"]),
            "seen_brightness": seen, "seen_spread": (max(seen) - min(seen)) / max(seen)}


# ---------------------------------------------------------------------------------------------- occlusion
def measure_occlusion(env, skills, episodes: int, seed: int = 0, level: int = 2, min_fraction: float = 0.3) -> dict:
    """Visible share of the target over the frames of expert demos (all primitives, grasp and lift included)."""
    from pivot_r.expert.demonstrator import Expert

    seg = Segmenter(env)
    out: dict = {}
    try:
        for skill in skills:
            fractions: list[float] = []
            for k in range(episodes):
                env.reset(seed=seed + 1000 * k + 7, options={"skill": skill, "level": level})
                geoms = object_geoms(env, env.task.target)
                expert = Expert(env)
                expert.reset()
                done = False
                while not done:
                    fractions.append(seg.visible_fraction(geoms))
                    action, _ = expert.act()
                    *_, terminated, truncated, _ = env.step(action)
                    done = terminated or truncated
                fractions.append(seg.visible_fraction(geoms))
            f = np.array(fractions)
            f = f[~np.isnan(f)]
            out[skill] = {"frames": int(len(f)), "median_visible": float(np.median(f)),
                          "share_of_frames_ok": float(np.mean(f >= min_fraction)),
                          "min_visible": float(f.min())}
    finally:
        seg.close()
    return out


def main(argv=None) -> int:
    from pivot_r.core.config import RESULTS_DIR, smoke_or
    from pivot_r.sim.env import MiniWaveEnv
    from pivot_r.sim.skills import SKILLS

    p = argparse.ArgumentParser(prog="python -m pivot_r.experiments.observability", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(RESULTS_DIR / "observability.json"))
    p.add_argument("--episodes", type=int, default=smoke_or(4, 1), help="expert demos per skill for occlusion")
    p.add_argument("--image-size", type=int, default=224)
    args = p.parse_args(argv)
    if args.episodes < 1 or Path(args.out).is_dir():
        p.error("--episodes must be >= 1 and --out must name a file")
    env = MiniWaveEnv(image_size=args.image_size)
    t0 = time.time()
    colours = measure_colours(env)
    light = measure_light(env)
    occlusion = measure_occlusion(env, SKILLS, args.episodes)
    env.close()
    result = {"command": recorded_command("pivot_r.experiments.observability", argv),
              "image_size": args.image_size, "colours": colours, "light": light, "occlusion": occlusion,
              "seconds": round(time.time() - t0, 1)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json(Path(args.out), result, indent=1)
    for name, c in colours.items():
        words = sorted({r["word"] for r in c["renders"]})
        print(f"{name:13s} {c['colour']:7s} rendered as {','.join(words):16s} {c['agree']}/{c['n']}")
    for variation in ("changing_light", "seen"):
        rows = light[variation]
        print(f"{variation:14s} brightness swing within an episode (%): {[round(100 * r['swing'], 1) for r in rows]}; "
              f"lit side of the target moves (px): {[round(r['lit_side_moves_px'], 1) for r in rows]}")
    print(f"seen episodes differ in brightness by {100 * light['seen_spread']:.1f} % across resets")
    for skill, o in occlusion.items():
        print(f"{skill:11s} target visible >= 30 % in {100 * o['share_of_frames_ok']:5.1f} % of {o['frames']} frames "
              f"(median {100 * o['median_visible']:.0f} %, min {100 * o['min_visible']:.0f} %)")
    print(f"-> {args.out} ({result['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
