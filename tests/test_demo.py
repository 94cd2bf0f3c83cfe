"""`make demo` at smoke size: collect, train two models, evaluate them in closed loop, print the table, replays."""
import json

from pivot_r import demo
from pivot_r.core import config


def test_demo_runs_the_whole_job_at_smoke_size(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(config, "DATA_DIR", tmp_path)
    monkeypatch.setattr(config, "SMOKE", True)
    # the sizes are make demo's smaller ones (3 and 4 per level), smaller still: the test checks the job, not a number
    assert demo.main(shipped_episodes=1, episodes=2) == 0
    out = capsys.readouterr().out
    table = json.loads((tmp_path / "demo_smoke" / "main_table.json").read_text())
    assert table["parser"] == "oracle" and table["parser_privileged"] is True
    assert set(table["models"]) == set(demo.MODELS)
    for row in table["models"].values():
        assert row["episodes_per_level"] == 2 and all(0 <= row[f"level_{lv}"] <= 100 for lv in (1, 2, 3, 4))
        assert row["ms_per_step"] > 0
    assert "Level 1" in out and "PIVOT-R" in out
    replays = list((tmp_path / "demo_smoke" / "eval").glob("*/replay_*.html"))
    assert len(replays) >= len(demo.MODELS)   # one success or failure each, at least
    # first, the PIVOT-R released in weights/ acts: its own closed-loop summary, with the perceived parser
    shipped = json.loads((tmp_path / "demo_smoke" / "shipped" / "results.json").read_text())
    assert shipped["episodes_per_level"] == 1 and shipped["parser"]["name"] == "perceived"
    assert shipped["privileged"] is False and "released PIVOT-R" in out
