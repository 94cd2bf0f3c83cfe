"""`python -m pivot_r.record`: the record's pipeline runs, all on the test seeds, and a table only from finished runs."""
from __future__ import annotations

from pivot_r import record
from pivot_r.evaluation.record import ROWS


def test_every_run_is_on_the_test_seeds_and_every_row_has_runs_of_its_own(capsys):
    assert record.main(["--dry-run"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(record.runs()) and all("--seed-set test" in line for line in lines)
    assert sum("--parser perceived" in line for line in lines) == 1
    # only `--tables` writes the record's tables: no run's own tables stage writes a partial one under their names
    assert not any(" tables" in line.split("--stages", 1)[-1] for line in lines if "--stages" in line)
    assert all("--stages" in line for line in lines)
    rows = record.row_runs()
    assert tuple(rows) == ROWS and len(rows["pivot_r"]) == len(rows["gr1"]) == len(record.SEEDS)
    paths = [p for runs in rows.values() for p in runs]
    assert len(set(paths)) == len(paths) and all("test" in p.parts for p in paths)


def test_the_table_waits_for_every_run(tmp_path, monkeypatch, capsys):
    from pivot_r import pipeline

    monkeypatch.setattr(pipeline, "RESULTS_DIR", tmp_path)
    monkeypatch.setattr(record, "RESULTS_DIR", tmp_path)
    assert record.main(["--tables"]) == 1
    assert "not finished: 11 run(s)" in capsys.readouterr().err and not (tmp_path / "main_table.json").exists()
