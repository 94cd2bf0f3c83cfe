"""The documented full run (`python -m pivot_r.pipeline`): which commands it runs, and its table restriction."""
from pivot_r import pipeline
from pivot_r.evaluate import restrict_levels


def test_dry_run_lists_every_resumable_stage(capsys):
    assert pipeline.main(["--dry-run", "--models", "pivot_r", "rt1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    train = [line for line in lines if line.startswith("[pipeline] train:")]
    evaluate = [line for line in lines if line.startswith("[pipeline] evaluate:")]
    assert len(train) == 2 and all("--resume" in line and "torch.distributed.run" in line for line in train)
    assert len(evaluate) == 2 * len(pipeline.VARIATIONS)
    assert all("--parser oracle" in line and "--episodes 50" in line for line in evaluate)
    seen = [line for line in evaluate if "--variation seen" in line]
    assert all("--levels 1 2 3 4" in line for line in seen)
    assert all("--levels 2 3 4" in line for line in evaluate if "--variation seen" not in line)
    assert lines[-1].startswith("[pipeline] tables:")


def test_generalisation_uses_levels_2_to_4_of_the_seen_run():
    summary = {"levels": [1, 2, 3, 4], "success": {"level_1": 90.0, "level_2": 60.0, "level_3": 40.0,
                                                   "level_4": 20.0, "mean": 52.5}}
    cut = restrict_levels(summary, (2, 3, 4))
    assert cut["levels"] == [2, 3, 4] and cut["success"] == {"level_2": 60.0, "level_3": 40.0, "level_4": 20.0,
                                                             "mean": 40.0}
