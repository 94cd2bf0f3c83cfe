"""The whole world-model run, resumable across sessions: `python -m pivot_r.pipeline --preset cpu`.

    collect   the dataset (>= 50 demos per skill and level, 224 px, 10 Hz, training phrasings)
    pretrain  SimCLIP on MiniWave frames (captions + dense simulator targets), the frozen image encoder
    maps      the localiser's maps for that SimCLIP (the perceived parser's object positions)
    probe     does the frozen encoder see where things are? (data/results/encoder_probe.json)
    train     PIVOT-R and the three baselines on the same cached features, data and budget
    evaluate  closed loop, held-out seeds and phrasings: levels 1-4 (main table) and levels 2-4 under each
              variation (generalisation table)
    tables    data/results/main_table_dev.json and generalization_dev.json; with --seed-set test (the run of
              record, on seeds no choice has seen) main_table.json and generalization.json

Every stage is a command of its own (printed before it runs, so any stage can be rerun by hand) and each one
resumes: the dataset is skipped once written, pretraining and training continue from their saved state,
evaluation from its per-episode log. Run the same command again after an interruption. `--dry-run` prints the
commands only; `--stages` picks some.

Every --set is checked against ModelConfig before any stage runs, and a run whose --set settings would change a
model that is trained already (its checkpoint holds other settings: training would resume it in place, and its
evaluations, which name the checkpoint, could never resume) is refused: it needs a --name of its own.

Variants (ablations) of the main run: `--name N` with what it changes, e.g. `--name noise03 --noise 0.3
--variations seen`. A variant keeps its own dataset (data/miniwave-N.hdf5), checkpoints
(data/checkpoints/<preset>-N/) and evaluations, and its tables stage writes data/results/ablation_N.json: its main
table beside the main run's, with both runs' per-skill counts.
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from collections.abc import Collection
from dataclasses import dataclass, field, fields
from pathlib import Path

from pivot_r.core.names import MODEL_NAMES, VARIATION_NAMES
from pivot_r.core.command import recorded_command
from pivot_r.core.io import write_json
from pivot_r.core.outputs import ArgumentParser, one_line
from pivot_r.core.config import DATA_DIR, RESULTS_DIR
from pivot_r.dataset.waypoints import POLICIES
from pivot_r.sim.seeds import SEED_SETS

STAGES = ("collect", "pretrain", "maps", "probe", "train", "evaluate", "tables")
# RunConfig fields that do not change a run's results (where files go, how many processes, what is evaluated)
NOT_RESULTS = ("name", "dataset", "python", "workers", "train_procs", "models", "variations")


@dataclass
class RunConfig:
    preset: str = "cpu"
    dataset: Path | None = None       # default: data/miniwave.hdf5, a variant's data/miniwave-<name>.hdf5
    episodes_per_task: int = 55       # per skill and level; the expert keeps >= 52 of them (README)
    # more for some skills (collect --episodes-per-skill). Empty by default: 200 per level for the five
    # object-relative skills lowered every model's mean at this budget (README, "More demonstrations")
    episodes_per_skill: dict[str, int] = field(default_factory=dict)
    noise: float = 0.0                # collect --noise: DART-style noise on the actions the expert executes
    noise_kind: str = "white"         # collect --noise-kind: white or drift (pivot_r.expert.demonstrator)
    expert_pause: float = 0.0         # collect --expert-pause: seconds the expert holds still after each primitive
    encoder: str = "simclip"
    # train --set KEY=VALUE for every model, MODEL:KEY=VALUE for one (a variant's change of preset)
    model_overrides: tuple[str, ...] = ()
    # train --waypoints for every model: the scene module's target frames (the paper's ablation: "next" against
    # the primitive-completion frames); empty keeps each model's own (PIVOT-R pac+rsc, GR-1 next)
    waypoints: str = ""
    # SimCLIP's budget in steps, not minutes, so the encoder is the same on any machine: 2,943 steps are what the
    # first main run's 30 minutes reached here (README); the whole run (collect ... tables) must fit 3 h on 2 cores
    pretrain_steps: int = 2943
    parser: str = "oracle"
    eval_episodes: int = 50           # per level (main table) and per variation and level (generalisation)
    # the evaluation seeds (pivot_r.sim.seeds): `dev` for every screen, ablation and choice; `test` for the run of
    # record alone, whose evaluations go to a folder of their own and whose tables are the record
    seed_set: str = "dev"
    # train --seed: the initial weights, data order and dropout of every model. One training run per model
    # cannot separate effects of ~10 points (README, "how far one retraining moves a result"); a variant per
    # seed (--name X-s1 --train-seed 1, ...) gives the spread
    train_seed: int = 0
    workers: int = 2                  # evaluation processes, and torch threads of the training process
    train_procs: int = 1              # > 1: train under torchrun with that many processes (see README, Speed)
    models: tuple[str, ...] = MODEL_NAMES
    variations: tuple[str, ...] = VARIATION_NAMES
    python: list[str] = field(default_factory=lambda: [sys.executable])
    # a variant of the main run (an ablation) has a name of its own: its checkpoints and evaluations go to
    # folders of that name, and its table to data/results/ablation_<name>.json beside the main run's
    name: str = ""

    def __post_init__(self):
        if self.name and not self.name.replace("-", "").replace("_", "").isalnum():
            raise ValueError(f"a run name is letters, digits, - and _ only, not {self.name!r}")
        if self.seed_set not in SEED_SETS:
            raise ValueError(f"seed_set must be dev or test, not {self.seed_set!r}")
        if self.dataset is None:
            self.dataset = DATA_DIR / (f"miniwave-{self.name}.hdf5" if self.name else "miniwave.hdf5")
        for kv in self.model_overrides:
            owner, _ = split_setting(kv)
            if owner and owner not in MODEL_NAMES:
                raise ValueError(f"--set {kv}: {owner!r} is not a model; one of: {', '.join(MODEL_NAMES)}")

    def overrides_for(self, model: str) -> list[str]:
        """The train --set KEY=VALUE settings of one model: those for every model, then its own."""
        return [setting for owner, setting in map(split_setting, self.model_overrides) if owner in ("", model)]

    @property
    def run_name(self) -> str:
        return f"{self.preset}-{self.name}" if self.name else self.preset

    def describe(self) -> str:
        """What this run changes from the main one (the fields that differ from their defaults)."""
        main = RunConfig(preset=self.preset)
        changed = [f"{f.name} {getattr(self, f.name)}" for f in fields(self) if f.name not in NOT_RESULTS
                   and f.name != "model_overrides" and getattr(self, f.name) != getattr(main, f.name)]
        changed += [f"train --set {kv}" for kv in self.model_overrides]
        budget = any(setting.split("=")[0].strip() in ("steps", "batch_size")
                     for _, setting in map(split_setting, self.model_overrides))
        kept = ", ".join(k for k, changed in (("encoder", self.encoder != main.encoder), ("preset", False),
                                              ("training budget", budget), ("evaluation seeds", False)) if not changed)
        return (f"the main run with {', '.join(changed) or 'nothing changed'}, on {Path(self.dataset).name}; "
                f"everything else ({kept}) as the main run")

    @property
    def checkpoints(self) -> Path:
        return DATA_DIR / "checkpoints" / self.run_name

    @property
    def evals(self) -> Path:
        return RESULTS_DIR / "eval" / self.run_name

    def ckpt(self, model: str) -> Path:
        return self.checkpoints / model / "last.pt"

    @property
    def eval_seed(self) -> int:
        return SEED_SETS[self.seed_set]

    def eval_dir(self, model: str, variation: str) -> Path:
        test = ("test",) if self.seed_set == "test" else ()
        return self.evals.joinpath(*test, f"{model}-{self.parser}", variation)

    def table_name(self, table: str) -> str:
        """main_table.json and generalization.json are the record's (test seeds); a dev run's tables say dev."""
        return f"{table}.json" if self.seed_set == "test" else f"{table}_dev.json"


def split_setting(kv: str) -> tuple[str, str]:
    """"gr1:steps=3" -> ("gr1", "steps=3"); "steps=3" -> ("", "steps=3"): the model a --set is for, and the setting."""
    key, eq, value = kv.partition("=")
    owner, _, key = key.rpartition(":")
    return owner, key + eq + value


def simclip_checkpoint() -> Path:
    """The pretrain stage's SimCLIP, the encoder `simclip` names (a function: tests move DATA_DIR)."""
    return DATA_DIR / "checkpoints" / "simclip.pt"


def maps_fitted(simclip: Path) -> bool:
    """Whether the localiser maps beside a SimCLIP checkpoint exist and were fitted for the project's SimCLIP as it
    is now (the same encoder as the checkpoint, when it is the pipeline's: docs/design.md §4)."""
    from pivot_r.encoders import make_image_encoder

    maps = simclip.with_suffix(".maps.json")
    if not (simclip.is_file() and maps.is_file()):
        return False
    try:
        fitted_for = json.loads(maps.read_text())["encoder"]["checkpoint"]
    except (ValueError, KeyError, TypeError):
        return False
    return fitted_for == make_image_encoder("simclip").checkpoint


def unfinished_encoder(cfg: RunConfig) -> str | None:
    """Why the run's SimCLIP is not ready to train on (a pretraining cut short), or None. The pretrain stage saves
    its checkpoint as it goes, so a --stages train alone could otherwise train on a half-pretrained encoder."""
    path = simclip_checkpoint()
    if cfg.encoder != "simclip" or not path.exists():
        return None  # another encoder is the caller's choice; a missing one is train's own error
    import torch

    steps = torch.load(path, map_location="cpu", weights_only=True).get("train", {}).get("steps", 0)
    if steps < cfg.pretrain_steps:
        return (f"{path} is pretrained for {steps} of {cfg.pretrain_steps} steps: run the pretrain stage to finish it "
                "(it resumes), or pass --encoder simclip:<path> to train on another")
    return None


def check_settings(cfg: RunConfig) -> None:
    """Every model's train --set settings against ModelConfig (an unknown key, a value it refuses), before any stage
    runs: otherwise they fail at the train stage, after hours of collect and pretrain. ValueError."""
    from pivot_r.training.settings import check_settings as check_train_settings

    for m in cfg.models:
        try:
            check_train_settings(cfg.preset, cfg.overrides_for(m))
        except ValueError as e:
            raise ValueError(f"train {m}: {e}") from None


def trained_states(cfg: RunConfig) -> dict[str, tuple[list[str], bool]]:
    """Per model with a readable checkpoint: the preset fields in which this run's settings (its preset, as its --set
    settings make it, resolved as the model resolves it) differ from the checkpoint's, and whether the checkpoint
    has run its whole budget."""
    from pivot_r.models import resolve_config
    from pivot_r.models.config import ModelConfig
    from pivot_r.training.checkpoint import load_checkpoint
    from pivot_r.training.settings import check_settings as check_train_settings

    states = {}
    for m in cfg.models:
        path = cfg.ckpt(m)
        if not path.is_file():
            continue
        try:
            ck = load_checkpoint(path)  # checked against its digest, as everywhere a policy checkpoint is read
            saved = ModelConfig.from_dict(ck["preset"]).to_dict()
        except Exception:
            continue  # a checkpoint that cannot be read: the train stage says why, in one line
        # as the model resolves it (its prompt and perceived-target defaults), which is what its checkpoint records
        new = resolve_config(m, check_train_settings(cfg.preset, cfg.overrides_for(m)), saved["token_dim"],
                             saved["text_dim"]).to_dict()
        differ = [f"{k} {saved.get(k)!r} there, {new[k]!r} here" for k in new
                  if k not in ("token_dim", "text_dim") and new[k] != saved.get(k)]
        states[m] = (differ, int(ck.get("step", 0)) >= int(saved["steps"]))
    return states


def changed_runs(cfg: RunConfig, states: dict | None = None) -> list[str]:
    """The trained models whose checkpoint this run's training would change: its preset, as this run's --set
    settings make it, is not the one the checkpoint was trained with. Training would resume such a checkpoint in
    place (a new budget of steps is a legal resume) and its evaluations, which name the checkpoint, could then
    never resume: such a run needs its own --name. One line per model."""
    states = trained_states(cfg) if states is None else states
    return [f"{cfg.ckpt(m).parent} is trained with other settings ({', '.join(differ)}): a --set that changes a "
            "trained run needs its own --name (its own checkpoints and evaluations), or give the settings it was "
            "trained with" for m, (differ, _) in states.items() if differ]


def commands(cfg: RunConfig, trained: Collection[str] = ()) -> dict[str, list[list[str]]]:
    """The command lines of every stage, in order; none to train the models in `trained` (finished already)."""
    py = [*cfg.python, "-m"]
    simclip = simclip_checkpoint()
    out: dict[str, list[list[str]]] = {s: [] for s in STAGES}
    if not cfg.dataset.exists():
        per_skill = [f"{k}={n}" for k, n in cfg.episodes_per_skill.items()]
        out["collect"].append([*py, "pivot_r.collect", "--levels", "1", "2", "3", "4", "--skills", "all",
                               "--episodes-per-task", str(cfg.episodes_per_task),
                               *(["--episodes-per-skill", *per_skill] if per_skill else []),
                               *(["--noise", f"{cfg.noise:g}", "--noise-kind", cfg.noise_kind] if cfg.noise else []),
                               *(["--expert-pause", f"{cfg.expert_pause:g}"] if cfg.expert_pause else []),
                               "--seed", "0",
                               "--workers", str(cfg.workers), "--image-size", "224", "--out", str(cfg.dataset)])
    from pivot_r.encoders.simclip import RELEASE

    if cfg.encoder == "simclip" and (simclip.exists() or not RELEASE.exists()):
        # (a clone with the committed release and no pretraining of its own has the encoder already: no stage)
        # every core: the stages run one at a time. The frame bank is the same with any number of rendering
        # processes (on a 2-core AMD EPYC about 11 frames/s in one, 20 in two), and two threads trained 2.3x
        # faster than one there (1.6 against 3.7 s per step, each measured with nothing else running)
        out["pretrain"].append([*py, "pivot_r.encoders.pretrain", "--steps", str(cfg.pretrain_steps),
                                "--frames", "20000", "--bank-workers", str(cfg.workers), "--threads",
                                str(cfg.workers), "--out", str(simclip), "--resume"])
        # its image side, to commit: the same encoder (docs/design.md §4), so a lost machine loses no pretraining
        out["pretrain"].append([*py, "pivot_r.encoders.release", "--src", str(simclip), "--out", str(RELEASE)])
    if cfg.encoder == "simclip" and not maps_fitted(RELEASE):
        # the perceived parser's localiser maps, fitted for this SimCLIP (again whenever SimCLIP changes)
        out["maps"].append([*py, "pivot_r.inputs.maps", "--dataset", str(cfg.dataset), "--encoder", "simclip",
                            "--out", str(RELEASE.with_suffix(".maps.json"))])
    probe = RESULTS_DIR / "encoder_probe.json"
    # the probes are the main run's results: a variant (its own --encoder included) never rewrites them
    if not cfg.name and (not probe.exists() or cfg.encoder not in json.loads(probe.read_text()).get("encoders", {})):
        # (re)probe until the result holds the encoder this run trains on, not an earlier checkpoint
        out["probe"].append([*py, "pivot_r.experiments.encoder_probe", "--encoders", cfg.encoder, f"{cfg.encoder}:random",
                             "--default", cfg.encoder, "--threads", "1", "--force"])
    variations = RESULTS_DIR / "encoder_variations.json"
    if not cfg.name and cfg.encoder == "simclip" and (not variations.exists()
                                     or json.loads(variations.read_text()).get("encoder") != cfg.encoder):
        # the same read-outs under every env variation: what the generalisation table's inputs lose
        out["probe"].append([*py, "pivot_r.experiments.encoder_variations", "--bank-workers", str(cfg.workers), "--threads",
                             str(cfg.workers)])
    # one process with a thread per core trained the cpu preset 1.5x faster here than torchrun's two one-thread
    # processes (their gradient all-reduce and half batches cost more than the second thread does)
    if cfg.train_procs > 1:
        trainer = [*cfg.python, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
                   str(cfg.train_procs), "-m", "pivot_r.train", "--threads", "1"]
    else:
        trainer = [*py, "pivot_r.train", "--threads", str(cfg.workers)]
    for m in (m for m in cfg.models if m not in trained):
        out["train"].append([*trainer, "--model", m, "--preset", cfg.preset, "--dataset", str(cfg.dataset),
                             "--image-encoder", cfg.encoder, "--seed", str(cfg.train_seed),
                             "--out", str(cfg.ckpt(m).parent), "--resume",
                             *(["--waypoints", cfg.waypoints] if cfg.waypoints else []),
                             *[a for kv in cfg.overrides_for(m) for a in ("--set", kv)]])
    # every model's main-table run first, then the generalisation runs: a run cut short still has a main table
    for variation, levels in [("seen", ["1", "2", "3", "4"])] + [(v, ["2", "3", "4"]) for v in cfg.variations
                                                                 if v != "seen"]:
        for m in cfg.models:
            out["evaluate"].append([*py, "pivot_r.evaluate", "--ckpt", str(cfg.ckpt(m)), "--levels", *levels,
                                    "--episodes", str(cfg.eval_episodes), "--parser", cfg.parser, "--variation",
                                    variation, "--seed", str(cfg.eval_seed), "--workers", str(cfg.workers),
                                    "--out", str(cfg.eval_dir(m, variation)), "--replays"])
    return out


def write_tables(cfg: RunConfig, command: str) -> list[Path]:
    """main_table.json from the level 1-4 runs under `seen`, generalization.json from levels 2-4 under each
    variation (`seen` is then its levels 2-4 only, as in the paper). A table whose runs are not all finished
    is not written (and says so); the other one still is."""
    from pivot_r.evaluation.tables import RESULTS_NAME, ablation_table, main_table

    def finished(variations):
        missing = [cfg.eval_dir(m, v) for m in cfg.models for v in variations
                   if not (cfg.eval_dir(m, v) / RESULTS_NAME).is_file()]
        for run in missing:
            print(f"[pipeline] not finished: {run}", file=sys.stderr)
        return not missing

    written = []
    if cfg.name:  # a variant: its main-table runs beside the main run's
        if finished(["seen"]):
            main = RunConfig(preset=cfg.preset, parser=cfg.parser, models=cfg.models)
            table = ablation_table({m: cfg.eval_dir(m, "seen") for m in cfg.models},
                                   {m: main.eval_dir(m, "seen") for m in cfg.models}, cfg.describe(), cfg.preset,
                                   command)
            written.append(write_json(RESULTS_DIR / f"ablation_{cfg.name}.json", table))
        return written
    if finished(["seen"]):
        table = main_table({m: cfg.eval_dir(m, "seen") for m in cfg.models}, cfg.preset, command,
                           record=cfg.seed_set == "test")
        written.append(write_json(RESULTS_DIR / cfg.table_name("main_table"), table))
    if len(cfg.variations) > 1 and finished(cfg.variations):  # seen alone is no generalisation table
        written.append(write_json(RESULTS_DIR / cfg.table_name("generalization"), generalization(cfg, command)))
    return written


def generalization(cfg: RunConfig, command: str) -> dict:
    """The generalisation table of a run's finished evaluations: levels 2-4 under each variation."""
    from pivot_r.evaluation.tables import generalization_table, load_summary, restrict_levels

    runs = {m: {v: restrict_levels(load_summary(cfg.eval_dir(m, v)), (2, 3, 4)) for v in cfg.variations}
            for m in cfg.models}
    return generalization_table(runs, cfg.preset, command)


def main(argv=None) -> int:
    d = RunConfig()
    p = ArgumentParser(prog="python -m pivot_r.pipeline", description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--preset", default=d.preset, choices=["cpu", "smoke", "paper"])
    p.add_argument("--dataset", type=Path, default=None,
                   help="default data/miniwave.hdf5; with --name, data/miniwave-<name>.hdf5")
    p.add_argument("--name", default=d.name,
                   help="a variant of the main run (an ablation): its own dataset, data/checkpoints/<preset>-<name>/, "
                        "evaluations, and table data/results/ablation_<name>.json")
    p.add_argument("--noise", type=float, default=d.noise,
                   help="DART-style noise on the actions the expert executes while collecting (collect --noise)")
    p.add_argument("--noise-kind", default=d.noise_kind, choices=["white", "drift"],
                   help="collect --noise-kind: white (every step, every motion axis) or drift (a slow x, y bias "
                        "while travelling to something)")
    p.add_argument("--expert-pause", type=float, default=d.expert_pause, metavar="SECONDS",
                   help="the expert holds still this long after each primitive while collecting (collect "
                        "--expert-pause)")
    p.add_argument("--set", dest="model_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a preset field for every model's training (train --set), e.g. label_sigma=0.02; "
                        "MODEL:KEY=VALUE for one model's, e.g. gr1:perceived_target=false")
    p.add_argument("--waypoints", default=d.waypoints or None, choices=POLICIES,
                   help="every model's waypoint policy (train --waypoints); default each model's own")
    p.add_argument("--variations", nargs="+", default=list(d.variations), choices=VARIATION_NAMES,
                   help="evaluation conditions (seen: the main table; the rest: the generalisation table)")
    p.add_argument("--parser", default=d.parser, choices=["oracle", "grounded", "perceived"])
    p.add_argument("--seed-set", default=d.seed_set, choices=["dev", "test"],
                   help="evaluation seeds: dev (default) for every screen and choice; test for the run of record only "
                        "(its tables are main_table.json and generalization.json)")
    p.add_argument("--encoder", default=d.encoder,
                   help="the frozen image encoder (train --image-encoder); default simclip, the pretrain stage's "
                        "data/checkpoints/simclip.pt; another is a variant (e.g. simclip:data/checkpoints/x.pt)")
    p.add_argument("--pretrain-steps", type=int, default=d.pretrain_steps, help="SimCLIP pretraining steps")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--train-seed", type=int, default=d.train_seed,
                   help="every model's training seed (weights, data order, dropout); give each seed its own --name")
    p.add_argument("--models", nargs="+", default=list(d.models), choices=MODEL_NAMES)
    p.add_argument("--train-procs", type=int, default=d.train_procs,
                   help="training processes; > 1 runs torchrun (default 1 process with a thread per core)")
    p.add_argument("--stages", nargs="+", default=list(STAGES), choices=STAGES)
    p.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    args = p.parse_args(argv)
    if min(args.eval_episodes, args.pretrain_steps, args.train_procs) < 1 \
            or min(args.noise, args.train_seed, args.expert_pause) < 0:
        p.error("--eval-episodes, --pretrain-steps and --train-procs must be >= 1; --noise, --train-seed and "
                "--expert-pause >= 0")
    if args.train_seed != d.train_seed and not args.name:
        p.error("another --train-seed is a variant of the main run: give it a --name (e.g. --name s1), so its "
                "checkpoints do not resume the main run's")
    if args.encoder != d.encoder and not args.name:
        p.error("another --encoder is a variant of the main run: give it a --name, so its checkpoints do not resume "
                "the main run's")
    if args.waypoints and not args.name:
        p.error("another --waypoints is a variant of the main run: give it a --name (e.g. --name next-frame), so "
                "its checkpoints do not resume the main run's")
    if args.expert_pause and not args.name:
        p.error("--expert-pause changes the demos: give the run a --name, so that it collects "
                "data/miniwave-<name>.hdf5 of its own")
    if "seen" not in args.variations:
        p.error("--variations must include seen: the main table, and the generalisation table's levels 2-4 of it")
    try:
        cfg = RunConfig(preset=args.preset, dataset=args.dataset and args.dataset.resolve(), parser=args.parser,
                        pretrain_steps=args.pretrain_steps, eval_episodes=args.eval_episodes,
                        models=tuple(args.models), train_procs=args.train_procs, noise=args.noise,
                        noise_kind=args.noise_kind, expert_pause=args.expert_pause, train_seed=args.train_seed,
                        variations=tuple(v for v in VARIATION_NAMES if v in args.variations), name=args.name,
                        model_overrides=tuple(args.model_overrides), waypoints=args.waypoints or "",
                        encoder=args.encoder, seed_set=args.seed_set)
        check_settings(cfg)  # every --set, before any stage runs
        states = trained_states(cfg) if "train" in args.stages else {}
        changed = changed_runs(cfg, states)
        if changed:
            raise ValueError(changed[0])
    except ValueError as e:
        p.error(str(e))
    command = recorded_command("pivot_r.pipeline", argv)
    # a finished training's train command would only load the data to say so (a minute a model with the cpu
    # preset's feature cache): skipped, and said (a dry run lists every command, whatever this machine holds)
    done = [] if args.dry_run else [m for m, (differ, finished) in states.items() if finished and not differ]
    if done:
        print(f"[pipeline] train: finished already, not run again: {', '.join(done)}", flush=True)
    plan = commands(cfg, done)
    for stage in STAGES:
        if stage not in args.stages:
            continue
        if stage == "tables":
            tables = ([f"ablation_{cfg.name}.json"] if cfg.name
                      else [cfg.table_name("main_table"), cfg.table_name("generalization")])
            print(f"[pipeline] tables: {', '.join(str(RESULTS_DIR / t) for t in tables)}", flush=True)
            if not args.dry_run:
                try:
                    write_tables(cfg, command)
                except ValueError as e:  # a damaged results.json, runs that one table cannot put together
                    print(f"[pipeline] tables: {one_line(e)}", file=sys.stderr)
                    return 1
            continue
        problem = unfinished_encoder(cfg) if stage == "train" and not args.dry_run else None
        if problem:
            print(f"[pipeline] train: {problem}", file=sys.stderr)
            return 2
        for cmd in plan[stage]:
            print(f"[pipeline] {stage}: {shlex.join(cmd)}", flush=True)
            if args.dry_run:
                continue
            rc = subprocess.call(cmd)
            if rc != 0:
                print(f"[pipeline] {stage} stopped with exit status {rc}; fix it and run the same command again "
                      "(every finished step is kept)", file=sys.stderr)
                return rc
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
