"""Synchronous against asynchronous execution on this machine, on the real clock (docs/design.md §11, §13):

    python -m pivot_r.bench ahe [--presets cpu paper] [--parsers grounded perceived smollm] [--seconds S]

For each preset and parser: a PIVOT-R of the preset's shapes (random weights when no trained checkpoint is given:
the cost does not depend on them), the preset's image encoder, the real env rendering 224-px frames, and the real
parser. `sync` runs parser, encoder, scene module and action module one after another at every control step; `ahe`
runs the parser and the scene module in threads of their own at their rates (`--rates`) while the control loop
runs the encoder and the action module on their newest outputs. Printed and written to data/results/bench_ahe.json:
the control step (new image -> action, encoder included; the simulator's step is not part of it) p50/p95/mean in
each mode and the sync/AHE ratio, each module's latency p50/p95 and achieved rate, and how old the primitive and
the waypoint feature are when the action module uses them. All in one run, so the ratios compare like with like.
The paper's RTX 4090 figures, for scale: 756 ms per step in sync, 27 ms with AHE (28x).

`--isa avx2` reruns the bench in a child process whose torch, MKL and oneDNN kernels stop at AVX2 (no AVX-512, no
bf16 dot products): the code path of an AVX2-only machine, on this machine's cores and caches. It is not a
measurement of another CPU: an older core is slower per clock as well. The machine field records the kernels used.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys

import torch

from pivot_r.core import config
from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.provenance import cpu_description
from pivot_r.evaluation.ahe import Pacer, Rates, ThreadedExecutor

PAPER_MS = {"sync": 756.0, "ahe": 27.0}
# the switches that cap each kernel library at an instruction set; read when the library first dispatches, so they
# are set before the child process starts
ISA_ENV = {"avx2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}}


def run_mode(modules, env, mode: str, rates: Rates, steps: int, seed: int) -> dict:
    """`steps` control steps, paced at the action rate (sync steps run late when they take longer than a period):
    the executor's report."""
    obs, info = env.reset(seed=seed, options={"level": 2, "skill": "pick"})
    modules.reset()
    ex = ThreadedExecutor(modules, mode, rates, expect=modules.expect())
    pacer = Pacer(rates.action)
    with ex:
        while len(ex.step_ms) < steps:
            action = ex.step(obs, info)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                obs, info = env.reset(seed=seed + len(ex.step_ms), options={"level": 2, "skill": "pick"})
            pacer.wait()
    return ex.report()


def bench(preset: str, parser: str, rates: Rates, seconds: float, sync_steps: int, ckpt: str | None) -> dict:
    from pivot_r.evaluation.ahe_policy import PolicyModules, load_runner
    from pivot_r.sim.env import MiniWaveEnv
    from pivot_r.vlm import make_parser

    runner = load_runner(ckpt, preset)
    env = MiniWaveEnv(image_size=224, control_hz=rates.action)
    modules = PolicyModules(runner, make_parser(parser))
    try:
        run_mode(modules, env, "sync", rates, steps=3, seed=2)  # warm-up: model loads, first calls
        sync = run_mode(modules, env, "sync", rates, steps=sync_steps, seed=3)
        ahe = run_mode(modules, env, "ahe", rates, steps=max(1, round(seconds * rates.action)), seed=3)
    finally:
        env.close()
    ratio = {k: round(sync[k] / ahe[k], 2) for k in ("control_step_ms_mean", "control_step_ms_p50")
             if sync[k] and ahe[k]}
    print(f"{preset:5s} {parser:9s} sync {sync['control_step_ms_mean']:9.1f} ms/step  ahe "
          f"{ahe['control_step_ms_mean']:7.1f} ms/step (p95 {ahe['control_step_ms_p95']:.1f})  "
          f"ratio {ratio.get('control_step_ms_mean', float('nan')):.1f}")
    for m, s in ahe["modules"].items():
        print(f"      ahe {m:6s} {s['calls']:4d} calls {s['rate_hz'] or 0:6.2f} Hz  latency p50 "
              f"{s['latency_ms_p50'] or 0:8.1f} p95 {s['latency_ms_p95'] or 0:8.1f} ms  staleness mean "
              f"{s['staleness_s_mean'] or 0:.3f} s  faults {sum(s['faults'].values())}")
    return {"sync": sync, "ahe": ahe, "ratio_sync_over_ahe": ratio}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.bench ahe", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", nargs="+", default=["cpu", "paper"], choices=["cpu", "paper"])
    p.add_argument("--parsers", nargs="+", default=["grounded", "perceived", "smollm"],
                   choices=["grounded", "perceived", "smollm"])
    p.add_argument("--rates", type=float, nargs=3, default=[1.0, 10 / 3, 10.0], metavar=("PARSER", "SCENE", "ACTION"),
                   help="module rates in Hz (default 1, 3.33, 10: the paper's 3:10:30 at a 10 Hz control rate)")
    p.add_argument("--seconds", type=float, default=config.smoke_or(20.0, 2.0), help="AHE run length per setting, in control steps' time (steps = seconds x action rate)")
    p.add_argument("--sync-steps", type=int, default=config.smoke_or(10, 2), help="control steps in sync mode")
    p.add_argument("--ckpt", help="time a trained checkpoint instead of random weights (its own preset)")
    p.add_argument("--threads", type=int, help="torch threads (default: torch's own choice)")
    p.add_argument("--isa", choices=["native", *ISA_ENV], default="native",
                   help="cap the kernels at this instruction set (a child process; see above)")
    p.add_argument("--out", default=str(config.RESULTS_DIR / "bench_ahe.json"))
    argv = sys.argv[1:] if argv is None else list(argv)
    args = p.parse_args(argv)
    if args.isa != "native" and any(os.environ.get(k) != v for k, v in ISA_ENV[args.isa].items()):
        env = {**os.environ, **ISA_ENV[args.isa]}
        return subprocess.run([sys.executable, "-m", "pivot_r.bench", "ahe", *argv], env=env).returncode
    try:
        rates = Rates(*args.rates)
    except ValueError as e:
        p.error(str(e))
    if args.seconds <= 0 or args.sync_steps < 1:
        p.error("--seconds must be > 0 and --sync-steps >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    results = {preset: {parser: bench(preset, parser, rates, args.seconds, args.sync_steps, args.ckpt)
                        for parser in args.parsers} for preset in args.presets}
    doc = {"command": recorded_command("pivot_r.bench", ["ahe", *argv]),
           "machine": f"{cpu_description()}, torch {torch.__version__} ({torch.backends.cpu.get_cpu_capability()} "
                      f"kernels), {torch.get_num_threads()} threads", "isa": args.isa,
           "smoke": config.SMOKE, "rates_hz": rates.as_dict(), "weights": args.ckpt or "random (cost only)",
           "results": results, "paper_rtx4090_ms_per_step": PAPER_MS}
    write_json(args.out, doc, indent=1)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
