"""Watch PIVOT-R act under the asynchronous executor, live in MeshCat, on the real clock:

    python -m pivot_r.live [--ckpt weights/pivot_r-cpu.pt] [--parser perceived] [--seed 0] [--level 2] [--instruction TEXT]

A scene is drawn from the seed; you type an instruction about it (Enter keeps the scene's own). The parser reads
it into a task, the env is set up for that task on the same objects, and PIVOT-R acts at 10 Hz while the parser
(1 Hz) and the scene module (3.3 Hz) run in threads of their own (`pivot_r.evaluation.ahe`). The MeshCat page
(its address is printed) shows the arm, and a board beside the scene shows the current primitive and how old the
primitive and the waypoint feature are. It ends on success, at the time limit, or on Ctrl-C, and always stops its
threads and the MeshCat server.

The parser is `perceived` by default, the least privileged that exists: it reads the instruction, the image and the
state, and finds the objects with SimCLIP (`pivot_r.vlm.perceived`). `--parser grounded` reads the simulator's object
list instead. The policy is the PIVOT-R released in weights/ (trained, reading nothing privileged with `perceived`);
`--ckpt` names another, `--ckpt random` gives random weights, which move but do not do the task.
"""
from __future__ import annotations

import argparse
import io
import sys
import time

import numpy as np

from pivot_r.core.config import ROOT
from pivot_r.evaluation.ahe import Pacer, Rates, ThreadedExecutor
from pivot_r.evaluation.ahe_policy import PolicyModules, load_runner

BOARD_PATH = "status"
SHIPPED = ROOT / "weights" / "pivot_r-cpu.pt"


def board_png(lines: list[str]) -> bytes:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (640, 40 + 36 * len(lines)), (250, 250, 250))
    draw = ImageDraw.Draw(img)
    for k, line in enumerate(lines):
        draw.text((16, 16 + 36 * k), line, fill=(20, 20, 20), font_size=26)
    out = io.BytesIO()
    img.save(out, format="PNG")
    return out.getvalue()


def show_board(viewer, lines: list[str]) -> None:
    import meshcat.geometry as mg
    import meshcat.transformations as tf

    from pivot_r.viz.meshcat_viewer import DEFAULT_CAMERA_POSITION, DEFAULT_CAMERA_TARGET

    texture = mg.ImageTexture(image=mg.PngImage(board_png(lines)))
    board = viewer.vis[BOARD_PATH]
    board.set_object(mg.Box([0.6, 0.002, 0.04 + 0.034 * len(lines)]), mg.MeshBasicMaterial(map=texture))
    # behind the table's far-left corner, turned to face the default camera (meshcat's origin is the camera target)
    dx, dy = (np.subtract(DEFAULT_CAMERA_POSITION, DEFAULT_CAMERA_TARGET)[:2])
    yaw = np.arctan2(-dx, dy)
    # (and turned half a turn about its face's normal: three.js maps a box's texture upside down on that face)
    board.set_transform(tf.translation_matrix([-0.45, 0.55, 0.45]) @ tf.rotation_matrix(yaw, [0, 0, 1])
                        @ tf.rotation_matrix(np.pi, [0, 1, 0]))


def status(executor, primitive: str | None, t: float) -> list[str]:
    ages = {m: (executor.stats[m].staleness_s or [None])[-1] for m in ("parser", "scene")}
    fmt = {m: "-" if a is None else f"{a:.2f} s" for m, a in ages.items()}
    return [f"t = {t:5.1f} s", f"primitive: {primitive or '(none yet)'}", f"primitive age: {fmt['parser']}",
            f"waypoint feature age: {fmt['scene']}"]


def set_up(env, parser, seed: int, level: int, instruction: str | None, ask) -> tuple[dict, dict, str]:
    """The scene, the typed instruction, and the env reset for the task the parser reads from it."""
    obs, info = env.reset(seed=seed, options={"level": level})
    names = [o["name"] for o in info["objects"]]
    print(f"scene (seed {seed}): {', '.join(names)}")
    print(f"its own instruction: {info['instruction']}")
    if instruction is None:
        try:
            instruction = ask("your instruction (Enter keeps it): ").strip()
        except EOFError:  # no terminal (a pipe, CI): keep the scene's own
            instruction = ""
    text = instruction or info["instruction"]
    # the objects the parser grounds the instruction on: what it sees, for a parser that perceives
    objects = parser.see(obs["rgb"]) if hasattr(parser, "see") else info["objects"]
    task = parser.plan_for(text, objects)
    options = {"level": level, "skill": task.skill, "objects": names}
    if task.target and task.target in names:
        options["target"] = task.target
    obs, info = env.reset(seed=seed, options=options)
    print(f"the parser reads: {task.skill} {task.target or ''}".rstrip())
    return obs, {**info, "instruction": text}, text


def run(args, ask=input) -> int:
    from pivot_r.sim.env import MiniWaveEnv
    from pivot_r.viz.meshcat_viewer import MeshcatViewer
    from pivot_r.vlm import NoMatchingObject, make_parser

    rates = Rates()
    env = MiniWaveEnv(image_size=224, control_hz=rates.action)
    viewer = executor = None
    try:
        modules = PolicyModules(load_runner(args.ckpt, preset="cpu"), make_parser(args.parser))
        try:
            obs, info, text = set_up(env, modules.parser, args.seed, args.level, args.instruction, ask)
        except NoMatchingObject as e:
            print(f"pivot_r.live: the parser cannot ground that instruction: {e}", file=sys.stderr)
            return 1
        modules.reset()
        viewer = MeshcatViewer(env.model)
        if not args.no_server:
            viewer.jupyter_cell()  # starts MeshCat's server on localhost
            print(f"open {viewer._live.url()} in a browser")
        reads = ", ".join(f"{name}{' (privileged)' if privileged else ''}" for name, _, privileged in modules.parser.reads)
        print(f"parser: {args.parser}, reading {reads}; weights: "
              f"{args.ckpt or 'random (the policy does not do the task)'}")
        executor = ThreadedExecutor(modules, "ahe", rates, expect=modules.expect())
        executor.start()
        start, pacer, outcome = time.perf_counter(), Pacer(rates.action), "time limit"
        while time.perf_counter() - start < args.seconds:
            action = executor.step(obs, info)
            obs, _, terminated, truncated, step_info = env.step(action)
            info = {**step_info, "instruction": text}
            viewer.update(env.data)
            if len(executor.step_ms) % 5 == 1:
                primitive = executor.buffers["parser"].value if executor.buffers["parser"] else None
                lines = status(executor, primitive, time.perf_counter() - start)
                show_board(viewer, lines)
                print(" | ".join(lines), end="\r", flush=True)
            if step_info["success"]:
                outcome = "success"
                break
            if terminated or truncated:
                outcome = "the episode's step limit"
                break
            pacer.wait()
        print(f"\nended: {outcome} after {time.perf_counter() - start:.1f} s, {len(executor.step_ms)} control steps")
        executor.stop()
        if not args.no_server and sys.stdin.isatty():  # leave the last frame on screen until the reader is done
            ask("press Enter to close the viewer ")
        return 0
    except KeyboardInterrupt:
        print("\nended: Ctrl-C")
        return 130
    finally:
        if executor is not None:
            executor.stop()
        if viewer is not None:
            viewer.close()
        env.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.live", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", default=str(SHIPPED) if SHIPPED.exists() else None,
                   help="a trained PIVOT-R checkpoint (default: the release in weights/); 'random' for random weights")
    p.add_argument("--parser", default="perceived", choices=["perceived", "grounded"],
                   help="perceived (default): the objects SimCLIP sees; grounded: the simulator's object list")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--level", type=int, default=2, choices=[1, 2, 3, 4])
    p.add_argument("--instruction", help="the instruction (default: ask for one)")
    p.add_argument("--seconds", type=float, default=60.0, help="time limit")
    p.add_argument("--no-server", action="store_true", help="no MeshCat server: record the scene only (tests)")
    args = p.parse_args(argv)
    if args.ckpt == "random":
        args.ckpt = None
    if not (args.seconds > 0 and np.isfinite(args.seconds)):
        p.error("--seconds must be a number > 0")
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())
