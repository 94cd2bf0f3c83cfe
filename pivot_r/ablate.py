"""`python -m pivot_r.ablate`: the paper's ablation table, on the `dev` seeds, at one screen budget.

    python -m pivot_r.ablate --set waypoints   pac+rsc (the reference), pac, rsc, next, interval, final
    python -m pivot_r.ablate --set modules     no_primitive, pixel_decoder, large_action, ahe
    python -m pivot_r.ablate --set parsers     grounded, perceived (oracle is the reference)
    python -m pivot_r.ablate --set conditions  pac+rsc, next and final on the paper's inputs (no perceived target)
    python -m pivot_r.ablate --set pausing     rsc on demos of an expert that pauses at each goal (below)
    python -m pivot_r.ablate --set all         all of the above but pausing and smollm (sets of their own: below)
    python -m pivot_r.ablate --dry-run         the commands, in order; run nothing
    python -m pivot_r.ablate --tables          data/results/ablations.json from the finished variants
    python -m pivot_r.ablate --steps 5000 --variants final next   chosen variants at the record's budget (below)

Every variant is the record configuration (the `cpu` preset in the paper's condition) with one change, trained on
the same dataset and SimCLIP, from the same seed, for the same BUDGET_STEPS, and evaluated on the same `dev`
episodes (50 per level). The reference row is the record PIVOT-R trained at that budget, not the 5,000-step run:
a variant is compared with what it differs from by one thing. A variant that changes only how the policy is run
(a parser, the executor) evaluates the reference's checkpoint. Each step is a `python -m pivot_r.pipeline` or
`python -m pivot_r.evaluate` run, which resumes: run the same command again after a stop, and a finished variant
is neither retrained nor re-evaluated.

`--set pausing` is `rsc` once more on demos from an expert that holds still for half a second after every primitive
(collect --expert-pause 0.5), so that every primitive has a robot-state-change frame: it tells a loss of `rsc` that
comes from our expert's sparse rests apart from the paper's reason. It collects a dataset of its own and builds its
feature cache (about 30 min on two cores before it trains), so it is a set of its own as well.

`--steps N` trains the variants for N steps instead, as runs of their own (`ablate<N>-<variant>`), and `--tables`
then writes data/results/ablations_<N>.json. At the record's budget (the `cpu` preset's 5,000 steps) the reference
is the record's own seed-0 PIVOT-R and its `dev` evaluation: the same configuration, data and seed, so it is not
trained again. `--variants` picks rows by name instead of a set (the reference is always added).

`--set smollm` evaluates the reference with the SmolLM2 parser. Its parser call took 7.8 s (p50) on this 2-core CPU
(data/results/parsing.json), and the sync executor calls it at every step: 200 episodes of about 100 steps are days
here, so it is left to a GPU machine.
"""
from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from pivot_r.core.command import recorded_command
from pivot_r.core.config import DATA_DIR, RESULTS_DIR
from pivot_r.core.io import write_json
from pivot_r.models.config import PRESETS

BUDGET_STEPS = 2000          # the screen budget of every variant (the record's is 5,000)
RECORD_STEPS = PRESETS["cpu"].steps
REFERENCE = "pac+rsc"
OUT = RESULTS_DIR / "ablations.json"


@dataclass(frozen=True)
class Variant:
    """One row: the training it needs (`train`: pipeline arguments of a run of its own; None: the reference's
    checkpoint) and how that checkpoint is evaluated (`parser`, `executor`)."""
    name: str
    group: str
    what: str
    train: tuple[str, ...] | None = ()
    parser: str = "oracle"
    executor: str = "sync"
    reference: str = REFERENCE       # the row it is paired with
    paper_delta: float | None = None  # the paper's change of mean from its PIVOT-R (its ablation table)
    own_data: bool = False           # `train` changes the demos: the run collects data/miniwave-<run>.hdf5

    def run(self, steps: int = BUDGET_STEPS) -> str:
        """The pipeline run (`--name`) whose checkpoint it evaluates, at a budget of `steps`; at the record's budget
        the reference is the record's main run (name "")."""
        prefix = "ablate" if steps == BUDGET_STEPS else f"ablate{steps}"
        if self.train is None or self.name == REFERENCE:
            return "" if steps == RECORD_STEPS else f"{prefix}-ref"
        return f"{prefix}-{self.name.replace('+', '-')}"


VARIANTS = (
    Variant("pac+rsc", "waypoints", "PIVOT-R: the primitive-completion and robot-state-change frames"),
    Variant("next", "waypoints", "the next frame", ("--waypoints", "next"), paper_delta=-29.7),
    Variant("pac", "waypoints", "primitive-completion frames only", ("--waypoints", "pac"), paper_delta=-5.09),
    Variant("rsc", "waypoints", "robot-state-change frames only", ("--waypoints", "rsc"), paper_delta=-30.54),
    Variant("interval", "waypoints", "the frame five steps ahead", ("--waypoints", "interval"), paper_delta=-25.7),
    Variant("final", "waypoints", "the demo's final frame", ("--waypoints", "final"), paper_delta=-12.8),
    Variant("no_primitive", "modules", "P_t without the primitive (and so without the perceived target it names)",
            ("--set", "use_primitive=false")),
    Variant("pixel_decoder", "modules", "the scene module predicts the waypoint's pixels, MAE-style",
            ("--set", "scene_target=pixels"), paper_delta=-7.8),
    Variant("large_action", "modules", "an action module of 6 layers instead of 2",
            ("--set", "action_layers=6"), paper_delta=-2.9),
    Variant("ahe", "modules", "the asynchronous executor: parser, scene and action module at 1, 3.33 and 10 Hz",
            None, executor="ahe", paper_delta=-2.9),
    Variant("grounded", "parsers", "the grounded parser (reads the simulator's object list)", None,
            parser="grounded"),
    Variant("perceived", "parsers", "the perceived parser (reads nothing privileged)", None, parser="perceived"),
    Variant("paper_inputs", "conditions", "pac+rsc on the paper's inputs: no perceived target",
            ("--set", "perceived_target=false")),
    Variant("next_paper_inputs", "conditions", "next on the paper's inputs: no perceived target",
            ("--waypoints", "next", "--set", "perceived_target=false"), reference="paper_inputs", paper_delta=-29.7),
    Variant("final_paper_inputs", "conditions", "final on the paper's inputs: no perceived target",
            ("--waypoints", "final", "--set", "perceived_target=false"), reference="paper_inputs", paper_delta=-12.8),
    Variant("rsc_pause", "pausing", "rsc frames only, on demos of an expert that pauses after every primitive",
            ("--expert-pause", "0.5", "--waypoints", "rsc"), reference="rsc", own_data=True),
    Variant("smollm", "smollm", "the SmolLM2-135M parser", None, parser="smollm", paper_delta=None),
)
BY_NAME = {v.name: v for v in VARIANTS}
SETS = ("waypoints", "modules", "parsers", "conditions", "pausing", "smollm", "all")
APART = ("pausing", "smollm")  # sets that `all` leaves out (module docstring)


def chosen(which: str, names=()) -> list[Variant]:
    """The variants of a set, or those `names`d, the reference first (every other row is paired with it)."""
    unknown = set(names) - set(BY_NAME)
    if unknown:
        raise ValueError(f"no variant {', '.join(sorted(unknown))}; the variants: {', '.join(BY_NAME)}")
    rows = ([BY_NAME[n] for n in names] if names else
            [v for v in VARIANTS if (v.group not in APART if which == "all" else v.group == which)])
    needs = {BY_NAME[REFERENCE]} | {BY_NAME[v.reference] for v in rows}
    return [v for v in VARIANTS if v in needs or v in rows]


def to_run(variants: list[Variant], done: dict) -> list[Variant]:
    """The variants still to run: those without an evaluation, and the reference when a variant still to run
    evaluates its checkpoint. A finished variant is skipped even where its checkpoint is gone (a fresh clone holds
    the committed results.json, not the weights), so that a clone carries on the table instead of retraining it."""
    todo = [v for v in variants if v.name not in done]
    if any(v.train is None for v in todo):
        todo = [v for v in variants if v in todo or v.name == REFERENCE]
    skipped = [v.name for v in variants if v not in todo]
    if skipped:
        print(f"[ablate] finished already (results.json), not run again: {', '.join(skipped)}", flush=True)
    return todo


def out_path(steps: int = BUDGET_STEPS) -> Path:
    return OUT if steps == BUDGET_STEPS else OUT.with_name(f"ablations_{steps}.json")


def eval_dir(v: Variant, steps: int = BUDGET_STEPS) -> Path:
    from pivot_r.pipeline import RunConfig

    folder = RunConfig(preset="cpu", name=v.run(steps), parser=v.parser, seed_set="dev").eval_dir("pivot_r", "seen")
    return folder.parent.with_name(folder.parent.name + "-ahe") / "seen" if v.executor == "ahe" else folder


def commands(v: Variant, python: str = sys.executable, steps: int = BUDGET_STEPS) -> list[list[str]]:
    """The pipeline run that trains and evaluates a variant with a training of its own; for one without, the
    evaluation of the reference's checkpoint with its parser and executor."""
    from pivot_r.pipeline import RunConfig

    name = v.run(steps)
    if v.train is not None:
        # every variant trains on the record's data, but one that changes the demos; the record's main run (the
        # reference at its budget) is named by no --name and no budget of its own
        dataset = [] if v.own_data or not name else ["--dataset", str(DATA_DIR / "miniwave.hdf5")]
        budget = ["--set", f"steps={steps}"] if steps != RECORD_STEPS else []
        return [[python, "-m", "pivot_r.pipeline", "--preset", "cpu", "--seed-set", "dev",
                 *(["--name", name] if name else []), *dataset, "--models", "pivot_r", "--variations", "seen",
                 *budget, *v.train, "--stages", *(["collect"] if v.own_data else []), "train", "evaluate"]]
    run = RunConfig(preset="cpu", name=name, seed_set="dev")  # the pipeline's episodes, seeds and workers
    return [[python, "-m", "pivot_r.evaluate", "--ckpt", str(run.ckpt("pivot_r")), "--levels", "1", "2", "3", "4",
             "--episodes", str(run.eval_episodes), "--parser", v.parser, "--executor", v.executor, "--seed",
             str(run.eval_seed), "--workers", str(run.workers), "--out", str(eval_dir(v, steps)), "--replays"]]


def small_run(names, dataset, cache, encoder: str, work, steps: int, episodes: int, preset: str = "smoke") -> dict:
    """Variants at a size that runs in a notebook: trained with `preset` for `steps` on `dataset` (its feature
    `cache` of `encoder`), each evaluated on `episodes` dev episodes per level. A finished step is reused.
    Returns each variant's summary (results.json), the reference's first."""
    from pivot_r.evaluation.evaluate import evaluate_checkpoint
    from pivot_r.training import train

    work = Path(work)
    variants = [BY_NAME[REFERENCE]] + [BY_NAME[n] for n in names if n != REFERENCE]
    out = {}
    for v in variants:
        run = work / v.run()  # --resume: a run cut short goes on, a finished one is only read
        rc = train.main(["--model", "pivot_r", "--preset", preset, "--steps", str(steps), "--dataset", str(dataset),
                         "--cache", str(cache), "--image-encoder", encoder, "--out", str(run), "--threads", "1",
                         "--resume", *(v.train or ())])
        if rc:
            raise RuntimeError(f"training {v.name} stopped with exit status {rc}")
        out[v.name] = evaluate_checkpoint(run / "last.pt", work / "eval" / v.name, levels=(1, 2, 3, 4),
                                          episodes=episodes, parser=v.parser, executor=v.executor, workers=1,
                                          progress=False)
    return out


def table_of(summaries: dict, command: str, steps: int = BUDGET_STEPS) -> dict:
    """ablations.json's layout from summaries in memory (`small_run`'s): the table a notebook shows."""
    return _table([BY_NAME[n] for n in summaries], summaries, command, steps)


def finished(variants=VARIANTS, steps: int = BUDGET_STEPS) -> dict:
    """The evaluation summary (results.json) of each variant that has one at that budget, by name."""
    from pivot_r.evaluation.tables import load_summary

    return {v.name: load_summary(eval_dir(v, steps)) for v in variants
            if (eval_dir(v, steps) / "results.json").is_file()}


def _data_digest(summary: dict) -> str | None:
    """The first 12 hex digits of the content digest of a run's training demos (None: not recorded)."""
    data = summary.get("training_dataset") or {}
    return (data.get("content_sha256") or "")[:12] or None


def table(command: str, steps: int = BUDGET_STEPS) -> dict:
    """ablations.json (or ablations_<steps>.json): each finished variant's success per level, and its paired test
    against its reference. At the screen budget every variant is a row; at another, the rows that were run."""
    done = finished(VARIANTS, steps)
    rows = list(VARIANTS) if steps == BUDGET_STEPS else [v for v in VARIANTS if v.name in done]
    return _table(rows, done, command, steps)


def _table(variants: list[Variant], done: dict, command: str, steps: int) -> dict:
    from pivot_r.core.paired import paired
    from pivot_r.evaluation.tables import success_row

    rows = {}
    for v in variants:
        if v.name not in done:
            continue
        s = done[v.name]
        row = {**success_row(s), "group": v.group, "what": v.what, "paper_delta": v.paper_delta,
               "training_data": _data_digest(s)}
        ref = done.get(v.reference)
        if v.name != REFERENCE and ref is not None:
            pair = paired(ref, s, "ref", "variant")
            row.update(reference=v.reference, delta=round(s["success"]["mean"] - ref["success"]["mean"], 2),
                       paired_with_reference={"only_ref": pair["ref_only"], "only_variant": pair["variant_only"],
                                              "p_value": pair["p_value"]})
        rows[v.name] = row
    # the same collection command re-run on another machine can give other demos (MuJoCo's floating point differs
    # between CPUs: docs/dataset.md): each row names the content digest of the demos it was trained on
    return {"preset": "cpu", "budget_steps": steps, "seeds": "dev", "reference": REFERENCE,
            "training_data": sorted({r["training_data"] for r in rows.values() if r["training_data"]}),
            "command": command, "variants": rows,
            "not_finished": [v.name for v in variants if v.name not in done]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m pivot_r.ablate", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--set", dest="which", default="all", choices=SETS, help="which variants (default all)")
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    p.add_argument("--variants", nargs="+", default=(), metavar="NAME", help="these variants instead of a --set")
    p.add_argument("--steps", type=int, default=BUDGET_STEPS,
                   help=f"the training budget of every variant (default {BUDGET_STEPS}; see above)")
    p.add_argument("--tables", action="store_true", help=f"write {OUT.name} (or ablations_<steps>.json) from the "
                                                          "finished variants only")
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps must be >= 1, not {args.steps}")
    try:
        variants = chosen(args.which, args.variants)
    except ValueError as e:
        p.error(str(e))
    if args.tables:
        out = table(recorded_command("pivot_r.ablate", argv), args.steps)
        print(f"[ablate] {len(out['variants'])} variants finished, not yet: {', '.join(out['not_finished']) or 'none'}")
        print(f"[ablate] -> {write_json(out_path(args.steps), out)}")
        return 0
    done = {} if args.dry_run else finished(variants, args.steps)
    for v in to_run(variants, done):
        for cmd in commands(v, steps=args.steps):
            print(f"[ablate] {v.name}: {shlex.join(cmd)}", flush=True)
            if not args.dry_run and subprocess.call(cmd) != 0:
                print(f"[ablate] {v.name} stopped; run the same command again to resume (finished steps are kept)",
                      file=sys.stderr)
                return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
