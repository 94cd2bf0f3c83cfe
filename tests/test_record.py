"""The table of record: rows pooled over training seeds with intervals, test seeds only, paired on pooled episodes."""
from __future__ import annotations

import numpy as np
import pytest

from pivot_r.evaluation.record import ci95, markdown, record_table

KEYS = [f"{lv}/pick/{k}" for lv in (1, 2, 3, 4) for k in range(10)]


def run(solved: set[int], parser="oracle", seed_set="test", privileged=True, command="run") -> dict:
    success = [i in solved for i in range(len(KEYS))]
    per_level = {f"level_{lv}": 100 * float(np.mean(success[10 * (lv - 1):10 * lv])) for lv in (1, 2, 3, 4)}
    return {"levels": [1, 2, 3, 4], "episodes_per_level": 10, "seed_set": seed_set, "seed": 20_000,
            "variation": "seen", "parser": {"name": parser, "privileged": parser == "oracle"},
            "policy": {"privileged": False}, "privileged": privileged, "command": command,
            "inputs": [{"name": "primitive", "source": parser, "privileged": privileged}] if privileged else [],
            "success": {**per_level, "mean": float(np.mean(list(per_level.values())))},
            "ms_per_step": {"policy": {"mean": 2.0}}, "outcomes": {"key": KEYS, "success": success}}


def test_rows_pool_their_seeds_and_give_an_interval_over_them():
    seeds = [run(set(range(0, 40, 2))), run(set(range(0, 40, 4))), run(set(range(20)))]
    table = record_table({"pivot_r": seeds, "rt1": [run(set(), privileged=False)],
                          "pivot_r_perceived": [run(set(range(10)), parser="perceived", privileged=False)]},
                         "cpu", "cmd")
    assert table["seed_set"] == "test" and table["condition"] == "paper" and table["parser"] == "per row"
    row = table["models"]["pivot_r"]
    assert row["seeds"] == 3 and row["seed_means"] == [50.0, 25.0, 50.0]
    assert row["level_1"] == round(100 * (5 + 3 + 10) / 30, 2) and row["mean"] == round(100 * 50 / 120, 2)
    lo, hi = row["ci95"]
    assert lo < np.mean(row["seed_means"]) < hi and hi - lo == pytest.approx(2 * 4.303 * np.std([50, 25, 50], ddof=1)
                                                                               / np.sqrt(3), abs=0.02)
    assert "ci95" not in table["models"]["rt1"] and table["models"]["rt1"]["privileged"] is False
    assert table["models"]["pivot_r_perceived"]["parser"] == "perceived"
    # a row of one seed is paired with PIVOT-R's first seed: 20 episodes only PIVOT-R solved there
    assert table["paired_with_pivot_r"]["rt1"] == {"episodes": 40, "seed_pairs": 1, "pivot_r_only": 20,
                                                   "other_only": 0, "p_value": pytest.approx(1.9e-06, rel=0.01)}
    lines = markdown(table).splitlines()
    assert len(lines) == 2 + 3 and lines[0].startswith("| row | parser | privileged | L1 | L2 | L3 | L4 | mean |")
    assert lines[2].startswith("| pivot_r | oracle | yes | 60.0 | ") and "| 3 (50.0, 25.0, 50.0) | " in lines[2]
    assert lines[3].startswith("| rt1 | (reads none) | **no** |") and lines[3].endswith("| 1 |  | 20 / 0, p = 1.9e-06 |")


def test_only_test_runs_known_rows_and_matching_seeds_make_the_record():
    with pytest.raises(ValueError, match="test seeds only; dev-run was not"):
        record_table({"pivot_r": [run(set(), seed_set="dev", command="dev-run")]}, "cpu", "cmd")
    with pytest.raises(ValueError, match="unknown row 'gpt'"):
        record_table({"gpt": [run(set())]}, "cpu", "cmd")
    odd = run(set())
    odd["outcomes"] = {"key": KEYS[:-1], "success": [False] * 39}
    with pytest.raises(ValueError, match="same episodes"):
        record_table({"pivot_r": [run(set()), odd]}, "cpu", "cmd")
    with pytest.raises(ValueError, match="same inputs"):
        record_table({"pivot_r": [run(set()), run(set(), privileged=False)]}, "cpu", "cmd")
    with pytest.raises(ValueError, match="at least two"):
        ci95([1.0])
