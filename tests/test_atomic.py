"""Whole-or-nothing writes (pivot_r.core.io)."""
import json
import os

import pytest

from pivot_r.core.io import write_json


def test_write_json_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "r.json"
    path.write_text("old")
    write_json(path, {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1} and oct(path.stat().st_mode & 0o777) == "0o644"
    assert os.listdir(tmp_path) == ["r.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "r.json"
    path.write_text('{"a": 1}')
    with pytest.raises(TypeError):
        write_json(path, {"a": object()})   # not serialisable: fails before anything is written
    assert path.read_text() == '{"a": 1}' and os.listdir(tmp_path) == ["r.json"]
