"""The documented full run (`python -m pivot_r.pipeline`): which commands it runs, and its table restriction."""
import json

import pytest

from pivot_r import pipeline
from pivot_r.evaluation.tables import restrict_levels


def test_dry_run_lists_every_resumable_stage(capsys):
    assert pipeline.main(["--dry-run", "--models", "pivot_r", "rt1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    train = [line for line in lines if line.startswith("[pipeline] train:")]
    evaluate = [line for line in lines if line.startswith("[pipeline] evaluate:")]
    assert len(train) == 2 and all("--resume" in line and "--threads 2" in line for line in train)
    assert not any("torch.distributed.run" in line for line in train)
    assert len(evaluate) == 2 * len(pipeline.VARIATION_NAMES)
    assert all("--parser oracle" in line and "--episodes 50" in line for line in evaluate)
    seen = [line for line in evaluate if "--variation seen" in line]
    assert all("--levels 1 2 3 4" in line for line in seen)
    assert all("--levels 2 3 4" in line for line in evaluate if "--variation seen" not in line)
    assert lines[-1].startswith("[pipeline] tables:")


def test_collect_plans_55_per_task_and_more_for_the_skills_asked(tmp_path):
    [collect] = pipeline.commands(pipeline.RunConfig(dataset=tmp_path / "missing.hdf5"))["collect"]
    assert collect[collect.index("--episodes-per-task") + 1] == "55" and "--episodes-per-skill" not in collect
    cfg = pipeline.RunConfig(dataset=tmp_path / "missing.hdf5", episodes_per_skill={"pick": 200, "knock_over": 90})
    [collect] = pipeline.commands(cfg)["collect"]
    assert collect[collect.index("--episodes-per-skill") + 1:collect.index("--seed")] == ["pick=200", "knock_over=90"]
    assert pipeline.commands(pipeline.RunConfig(dataset=tmp_path))["collect"] == []  # an existing one is kept


def test_generalisation_uses_levels_2_to_4_of_the_seen_run():
    summary = {"levels": [1, 2, 3, 4], "success": {"level_1": 90.0, "level_2": 60.0, "level_3": 40.0,
                                                   "level_4": 20.0, "mean": 52.5}}
    cut = restrict_levels(summary, (2, 3, 4))
    assert cut["levels"] == [2, 3, 4] and cut["success"] == {"level_2": 60.0, "level_3": 40.0, "level_4": 20.0,
                                                             "mean": 40.0}


def test_torchrun_when_asked_for_more_training_processes(capsys):
    assert pipeline.main(["--dry-run", "--models", "bcz", "--train-procs", "2"]) == 0
    train = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[pipeline] train:")]
    assert len(train) == 1 and "torch.distributed.run --standalone --nproc_per_node 2" in train[0]
    assert "--threads 1" in train[0]


def test_every_main_table_run_comes_before_the_generalisation_runs(capsys):
    assert pipeline.main(["--dry-run"]) == 0
    evaluate = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[pipeline] evaluate:")]
    seen = [i for i, line in enumerate(evaluate) if "--variation seen" in line]
    assert seen == list(range(len(pipeline.MODEL_NAMES)))


def _summary(variation, levels, success):
    rates = {f"level_{lv}": success for lv in levels}
    return {"variation": variation, "levels": list(levels), "parser": {"name": "oracle", "privileged": True},
            "success": {**rates, "mean": success}, "ms_per_step": {"policy": {"mean": 2.0}},
            "episodes_per_level": 50}


@pytest.mark.parametrize("seed_set, main_name, gen_name", [("dev", "main_table_dev.json", "generalization_dev.json"),
                                                            ("test", "main_table.json", "generalization.json")])
def test_tables_are_written_from_finished_runs_only(tmp_path, monkeypatch, capsys, seed_set, main_name, gen_name):
    import json
    from pivot_r.evaluation.tables import RESULTS_NAME
    from pivot_r.sim.seeds import SEED_SETS

    monkeypatch.setattr(pipeline, "RESULTS_DIR", tmp_path)
    cfg = pipeline.RunConfig(models=("pivot_r", "rt1"), seed_set=seed_set)
    assert cfg.eval_seed == SEED_SETS[seed_set] and ("test" in cfg.eval_dir("rt1", "seen").parts) == (seed_set == "test")

    def finish(model, variation, levels, success):
        run = cfg.eval_dir(model, variation)
        run.mkdir(parents=True)
        (run / RESULTS_NAME).write_text(json.dumps({**_summary(variation, levels, success), "seed": cfg.eval_seed,
                                                    "seed_set": seed_set}))

    finish("pivot_r", "seen", (1, 2, 3, 4), 80.0)
    assert pipeline.write_tables(cfg, "cmd") == []           # rt1 has not run: no table at all
    assert "rt1-oracle/seen" in capsys.readouterr().err
    finish("rt1", "seen", (1, 2, 3, 4), 40.0)
    assert pipeline.write_tables(cfg, "cmd") == [tmp_path / main_name]
    table = json.loads((tmp_path / main_name).read_text())
    assert table["models"]["pivot_r"]["level_1"] == 80.0 and table["models"]["rt1"]["mean"] == 40.0
    assert table["seed_set"] == seed_set
    assert not (tmp_path / gen_name).exists()
    for model in cfg.models:
        for variation in cfg.variations[1:]:
            finish(model, variation, (2, 3, 4), 30.0)
    assert pipeline.write_tables(cfg, "cmd")[-1] == tmp_path / gen_name
    gen = json.loads((tmp_path / gen_name).read_text())
    assert gen["models"]["rt1"]["unseen_table"] == 30.0 and gen["models"]["pivot_r"]["seen"] == 80.0


def test_only_the_dev_and_test_seed_sets_are_runs():
    with pytest.raises(ValueError, match="seed_set must be dev or test"):
        pipeline.RunConfig(seed_set="training")
    assert "--seed 20000" in " ".join(pipeline.commands(pipeline.RunConfig(seed_set="test"))["evaluate"][0])


def test_a_named_variant_keeps_its_own_files_and_passes_its_change_to_collect(tmp_path):
    cfg = pipeline.RunConfig(name="noise03", noise=0.3)
    assert cfg.dataset.name == "miniwave-noise03.hdf5" and cfg.checkpoints.name == "cpu-noise03"
    assert cfg.eval_dir("rt1", "seen").parts[-3:] == ("cpu-noise03", "rt1-oracle", "seen")
    assert "noise 0.3" in cfg.describe() and "miniwave-noise03.hdf5" in cfg.describe()
    assert "training budget, evaluation seeds) as the main run" in cfg.describe()
    longer = pipeline.RunConfig(name="long", model_overrides=("steps=12000",)).describe()
    assert "train --set steps=12000" in longer and "training budget" not in longer  # the budget is what changed
    [collect] = pipeline.commands(pipeline.RunConfig(dataset=tmp_path / "new.hdf5", noise=0.3))["collect"]
    assert collect[collect.index("--noise") + 1] == "0.3" and collect[collect.index("--noise-kind") + 1] == "white"
    drift = pipeline.RunConfig(dataset=tmp_path / "new.hdf5", noise=0.2, noise_kind="drift")
    [collect] = pipeline.commands(drift)["collect"]
    assert collect[collect.index("--noise-kind") + 1] == "drift" and "noise_kind drift" in drift.describe()
    [collect] = pipeline.commands(pipeline.RunConfig(dataset=tmp_path / "new.hdf5"))["collect"]
    assert "--noise" not in collect and "--expert-pause" not in collect  # the main run: clean, never pausing
    [collect] = pipeline.commands(pipeline.RunConfig(dataset=tmp_path / "new.hdf5", expert_pause=0.5))["collect"]
    assert collect[collect.index("--expert-pause") + 1] == "0.5"
    with pytest.raises(SystemExit):
        pipeline.main(["--dry-run", "--expert-pause", "0.5"])  # other demos need a run (and a dataset) of their own
    with pytest.raises(ValueError, match="run name"):
        pipeline.RunConfig(name="../main")


def test_a_variant_evaluating_seen_only_runs_no_generalisation_and_says_where_its_table_goes(capsys):
    assert pipeline.main(["--dry-run", "--name", "x", "--noise", "0.1", "--variations", "seen"]) == 0
    lines = capsys.readouterr().out.splitlines()
    evaluate = [line for line in lines if line.startswith("[pipeline] evaluate:")]
    assert len(evaluate) == len(pipeline.MODEL_NAMES) and all("--variation seen" in line for line in evaluate)
    assert all("cpu-x" in line for line in evaluate) and lines[-1].endswith("ablation_x.json")
    with pytest.raises(SystemExit):
        pipeline.main(["--dry-run", "--variations", "unseen_table"])  # the main table needs seen


def test_a_variant_table_sits_beside_the_main_run_with_per_skill_counts(tmp_path, monkeypatch):
    import json
    from pivot_r.evaluation.tables import RESULTS_NAME

    monkeypatch.setattr(pipeline, "RESULTS_DIR", tmp_path)
    main, variant = pipeline.RunConfig(models=("pivot_r",)), pipeline.RunConfig(models=("pivot_r",), name="v")
    for cfg, success, picks, solved in ((main, 40.0, 0, [False, False, True]), (variant, 60.0, 5, [True, True, True])):
        run = cfg.eval_dir("pivot_r", "seen")
        run.mkdir(parents=True)
        summary = {**_summary("seen", (1, 2, 3, 4), success), "per_skill": {"pick": {"successes": picks, "episodes": 28}},
                   "seed": 10_000, "outcomes": {"key": ["1/pick/0", "1/pick/1", "2/pick/0"], "success": solved}}
        (run / RESULTS_NAME).write_text(json.dumps(summary))
    assert pipeline.write_tables(variant, "cmd") == [tmp_path / "ablation_v.json"]
    table = json.loads((tmp_path / "ablation_v.json").read_text())
    assert table["models"]["pivot_r"]["mean"] == 60.0 and table["main_run"]["pivot_r"]["mean"] == 40.0
    assert table["per_skill"]["pivot_r"]["pick"] == [5, 28] and table["per_skill_main_run"]["pivot_r"]["pick"] == [0, 28]
    assert table["paired_with_main_run"]["pivot_r"] == {"episodes": 3, "variant_only": 2, "main_run_only": 0,
                                                        "p_value": 0.5}
    assert not (tmp_path / "main_table.json").exists()  # a variant never overwrites the main result


def test_a_variant_can_change_the_preset_of_every_model(capsys):
    assert pipeline.main(["--dry-run", "--name", "kp", "--dataset", "data/miniwave.hdf5",
                          "--set", "state_frame_channels=42", "--set", "label_sigma=0.02"]) == 0
    train = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[pipeline] train:")]
    assert len(train) == len(pipeline.MODEL_NAMES)
    assert all(line.endswith("--set state_frame_channels=42 --set label_sigma=0.02") for line in train)
    from pathlib import Path
    assert all(f"--dataset {Path('data/miniwave.hdf5').resolve()} " in line for line in train)  # made absolute
    cfg = pipeline.RunConfig(name="kp", model_overrides=("state_frame_channels=42",))
    assert "train --set state_frame_channels=42" in cfg.describe()


def test_a_setting_can_be_one_models_own():
    """MODEL:KEY=VALUE reaches that model's training only, after the settings for every model."""
    cfg = pipeline.RunConfig(name="objects", model_overrides=("perceived_objects=true", "gr1:perceived_target=false"))
    train = {line[line.index("--model") + 1]: line for line in pipeline.commands(cfg)["train"]}
    assert train["gr1"][-4:] == ["--set", "perceived_objects=true", "--set", "perceived_target=false"]
    assert train["pivot_r"][-2:] == ["--set", "perceived_objects=true"] and "perceived_target=false" not in train["rt1"]
    assert "train --set gr1:perceived_target=false" in cfg.describe()
    with pytest.raises(ValueError, match="not a model"):
        pipeline.RunConfig(name="x", model_overrides=("gpt:steps=3",))


def test_a_training_seed_is_a_named_variant_with_its_own_checkpoints(capsys):
    assert pipeline.main(["--dry-run", "--models", "gr1", "--name", "s1", "--train-seed", "1"]) == 0
    [train] = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[pipeline] train:")]
    assert "--seed 1 " in train and "checkpoints/cpu-s1/gr1" in train
    assert "train_seed 1" in pipeline.RunConfig(name="s1", train_seed=1).describe()
    with pytest.raises(SystemExit):  # without a name it would resume the main run's checkpoints
        pipeline.main(["--dry-run", "--train-seed", "1"])


def test_a_waypoint_policy_is_a_named_variant_passed_to_training(capsys):
    assert pipeline.main(["--dry-run", "--models", "pivot_r", "--name", "next-frame", "--waypoints", "next",
                          "--variations", "seen"]) == 0
    [train] = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[pipeline] train:")]
    assert "--waypoints next" in train and "checkpoints/cpu-next-frame/pivot_r" in train
    assert "waypoints next" in pipeline.RunConfig(name="next-frame", waypoints="next").describe()
    assert "--waypoints" not in " ".join(pipeline.commands(pipeline.RunConfig())["train"][0])  # each model's own
    with pytest.raises(SystemExit):  # without a name it would resume the main run's checkpoints
        pipeline.main(["--dry-run", "--waypoints", "next"])


def test_the_probe_stage_measures_the_encoder_under_the_variations_until_the_result_is_the_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "RESULTS_DIR", tmp_path)

    def measures() -> bool:
        return any("pivot_r.experiments.encoder_variations" in c for c in pipeline.commands(pipeline.RunConfig())["probe"])

    assert measures()  # no result yet
    result = tmp_path / "encoder_variations.json"
    result.write_text(json.dumps({"encoder": "simclip:data/checkpoints/simclip-700.pt"}))
    assert measures()  # another encoder's
    result.write_text(json.dumps({"encoder": "simclip"}))
    assert not measures()


def test_another_encoder_is_a_variant_that_trains_on_it_and_leaves_the_probes_alone(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "RESULTS_DIR", tmp_path)  # no probe result: the main run would probe
    spec = "simclip:data/checkpoints/simclip-700.pt"
    assert pipeline.main(["--dry-run", "--models", "gr1", "--name", "s700", "--encoder", spec]) == 0
    out = capsys.readouterr().out
    [train] = [line for line in out.splitlines() if line.startswith("[pipeline] train:")]
    assert f"--image-encoder {spec} " in train and "checkpoints/cpu-s700/gr1" in train
    assert "[pipeline] probe:" not in out and f"encoder {spec}" in pipeline.RunConfig(name="s", encoder=spec).describe()
    assert pipeline.commands(pipeline.RunConfig())["probe"]      # the main run does probe
    with pytest.raises(SystemExit):  # without a name it would resume the main run's checkpoints
        pipeline.main(["--dry-run", "--encoder", spec])


def test_a_variant_on_another_encoder_does_not_claim_the_main_runs_encoder():
    text = pipeline.RunConfig(name="s", encoder="simclip:x.pt", model_overrides=("steps=10",)).describe()
    assert text.endswith("everything else (preset, evaluation seeds) as the main run")


def test_training_refuses_a_simclip_whose_pretraining_was_cut_short(tmp_path, monkeypatch, capsys):
    import torch

    monkeypatch.setattr(pipeline, "DATA_DIR", tmp_path)
    (tmp_path / "checkpoints").mkdir()
    torch.save({"train": {"steps": 80}}, tmp_path / "checkpoints" / "simclip.pt")
    assert pipeline.main(["--stages", "train", "--models", "gr1"]) == 2
    assert "pretrained for 80 of 2943 steps" in capsys.readouterr().err
    assert pipeline.unfinished_encoder(pipeline.RunConfig(pretrain_steps=80)) is None
    assert pipeline.unfinished_encoder(pipeline.RunConfig(name="s", encoder="simclip:other.pt")) is None
