"""The parsing measurement (`python -m pivot_r.parse`): its file format, merging and argument checks."""
import json

import pytest

from pivot_r.experiments import parsing as parse
from pivot_r.vlm import NoMatchingObject, Observation, Parse, PrimitiveParser, make_parser


def test_oracle_entry_has_the_issue_format_and_other_parsers_survive(tmp_path):
    out = tmp_path / "parsing.json"
    out.write_text(json.dumps({"parsers": {"someone": {"levels": {}}}}))
    assert parse.main(["--parser", "oracle", "--levels", "1", "3", "--episodes", "3", "--rollouts", "1",
                       "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert "someone" in result["parsers"]
    entry = result["parsers"]["oracle"]
    assert entry["privileged"] is True and set(entry["levels"]) == {"1", "3"}
    for row in entry["levels"].values():
        assert row["n"] == 3 and row["skill_acc"] == row["target_acc"] == row["primitive_acc"] == 100.0
        assert row["primitive_steps"] > 5
    assert entry["latency_ms"]["p95"] >= entry["latency_ms"]["p50"] >= 0
    assert entry["command"].startswith("python -m pivot_r.parse --parser oracle")


class _Nothing(PrimitiveParser):
    """A real parser that can never find its target: what a wrong answer looks like to the measurement."""
    name = "nothing"

    def parse(self, obs: Observation) -> Parse:
        raise NoMatchingObject(f"nothing in the scene fits {obs.instruction!r}")


def test_no_matching_object_counts_as_wrong_and_as_a_failure():
    from pivot_r.sim.env import MiniWaveEnv

    env, parser, lat = MiniWaveEnv(render_obs=False), _Nothing(), []
    cfg = parse.ParseEvalConfig(levels=(2,), episodes=2, rollouts=1)
    row = parse.instruction_accuracy(parser, env, 2, cfg, lat)
    env.close()
    assert row["target_acc"] == row["skill_acc"] == 0.0 and parser.failures == 2 and len(lat) == 2
    assert "no matching object" in row["errors"][0]["note"]


@pytest.mark.parametrize("argv", [["--parser", "nope"], ["--parser", "oracle", "--episodes", "0"],
                                  ["--parser", "hf-vlm"], ["--parser", "oracle", "--levels", "5"]])
def test_bad_arguments_are_refused_before_any_work(argv, tmp_path):
    with pytest.raises(SystemExit) as e:
        parse.main(argv + ["--out", str(tmp_path / "p.json")])
    assert e.value.code == 2 and not (tmp_path / "p.json").exists()


def test_make_parser_names_the_choices():
    with pytest.raises(ValueError, match="grounded"):
        make_parser("gpt")


def test_a_parser_that_is_not_privileged_never_receives_the_simulators_info():
    seen = []

    class Peek(PrimitiveParser):
        name = "peek"

        def parse(self, obs: Observation) -> Parse:
            seen.append(obs.info)
            return Parse(None)

    Peek()(Observation("pick the apple", [], info={"primitive": "secret"}))
    assert seen == [None]
