"""`python -m pivot_r.live` end to end without a browser: the typed instruction is grounded, PIVOT-R acts under AHE
on the real clock, and the run ends at its time limit with every thread stopped."""
from __future__ import annotations

import threading

from pivot_r import live


def test_live_runs_to_its_time_limit_and_stops_cleanly(capsys):
    assert live.main(["--instruction", "Push the chips tube to the left.", "--seconds", "2", "--no-server",
                      "--parser", "grounded", "--ckpt", "random"]) == 0
    out = capsys.readouterr().out
    assert "the parser reads: push_aside chips tube" in out
    assert "primitive: close to the chips tube" in out and "ended: time limit" in out
    assert "objects (privileged)" in out, "the run says what its parser reads"
    assert not [t for t in threading.enumerate() if t.name.startswith("ahe-")]


def test_by_default_the_released_pivot_r_acts_on_what_the_perceived_parser_sees(capsys):
    assert live.main(["--instruction", "", "--seconds", "2", "--no-server"]) == 0
    out = capsys.readouterr().out
    assert "parser: perceived, reading instruction, image, state;" in out and "(privileged)" not in out
    assert "weights/pivot_r-cpu.pt" in out and "ended:" in out
    assert not [t for t in threading.enumerate() if t.name.startswith("ahe-")]


def test_an_instruction_about_nothing_in_the_scene_is_one_line(capsys):
    assert live.main(["--instruction", "Pick up the apple.", "--seconds", "1", "--no-server", "--parser", "grounded"]) == 1
    assert "cannot ground that instruction" in capsys.readouterr().err


def test_the_status_board_is_an_image():
    png = live.board_png(["t = 1.0 s", "primitive: grasp the apple"])
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
