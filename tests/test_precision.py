"""precision.json: one fp32 training beside bf16 trainings of the same configuration, on real tiny runs."""
import json

import pytest


def _train(pick_cache, out, precision, seed):
    from pivot_r.training import train as tr

    assert tr.main(["--model", "pivot_r", "--preset", "smoke", "--dataset", str(pick_cache["dataset"]),
                    "--cache", str(pick_cache["cache"]), "--image-encoder", "simclip:random", "--out", str(out),
                    "--steps", "3", "--threads", "1", "--seed", str(seed), "--precision", precision]) == 0
    return out


def _evaluate(run, out):
    from pivot_r import evaluate as ev

    assert ev.main(["--ckpt", str(run / "last.pt"), "--levels", "1", "--skills", "pick", "--episodes", "2",
                    "--parser", "oracle", "--out", str(out)]) == 0
    return out


def test_precision_compares_fp32_with_the_bf16_seed_spread_and_pairs_the_same_seed(pick_cache, tmp_path):
    from pivot_r.experiments import precision

    fp32 = _train(pick_cache, tmp_path / "fp32", "fp32", 0)
    bf16 = [_train(pick_cache, tmp_path / f"bf16-s{k}", "bf16", k) for k in (0, 1)]
    e32, e16 = _evaluate(fp32, tmp_path / "e32"), _evaluate(bf16[0], tmp_path / "e16")
    out = tmp_path / "precision.json"
    args = ["--fp32", str(fp32), "--fp32-eval", str(e32), "--bf16-eval", str(e16), "--out", str(out)]
    assert precision.main([*args, "--bf16", *map(str, bf16)]) == 0
    doc = json.loads(out.read_text())
    v = doc["validation"]["val_loss"]
    assert v["bf16_seeds"] == [r["val_loss"] for r in doc["runs"]["bf16"]] and len(v["bf16_seeds"]) == 2
    assert v["fp32_minus_same_seed_bf16"] == pytest.approx(v["fp32"] - v["bf16_seeds"][0], abs=1e-6)
    assert v["within_seed_spread"] == (abs(v["fp32_minus_same_seed_bf16"]) <= v["bf16_seed_range"])
    assert doc["success"]["paired"]["episodes"] == 2 and doc["seed_set"] == "dev"
    assert doc["command"].startswith("python -m pivot_r.experiments.precision")

    # refused: the runs' roles swapped, one bf16 run only, an evaluation of another checkpoint
    with pytest.raises(SystemExit):
        precision.main([*args, "--bf16", str(fp32), str(bf16[1])])
    with pytest.raises(SystemExit):
        precision.main([*args, "--bf16", str(bf16[0])])
    with pytest.raises(SystemExit):
        precision.main(["--fp32", str(fp32), "--fp32-eval", str(e16), "--bf16-eval", str(e16), "--out", str(out),
                        "--bf16", *map(str, bf16)])
