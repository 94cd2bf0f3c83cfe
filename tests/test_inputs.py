"""What reaches a policy (results.json "inputs"): the parser's privilege reaches exactly the models that read its
primitive, and in the cpu preset only PIVOT-R does."""
from __future__ import annotations

import pytest

from pivot_r.evaluation.inputs import model_inputs, policy_inputs, privileged
from pivot_r.expert.policy import ExpertPolicy, ZeroPolicy
from pivot_r.models import resolve_config
from pivot_r.models.config import PRESETS


def cpu(model: str) -> dict:
    return resolve_config(model, PRESETS["cpu"], 340, 384).to_dict()


def test_in_the_cpu_preset_only_pivot_r_reads_the_primitive_and_the_target_derived_from_it():
    assert cpu("pivot_r")["use_primitive"] and cpu("pivot_r")["perceived_target"]
    for baseline in ("rt1", "bcz", "gr1"):
        assert not cpu(baseline)["use_primitive"] and not cpu(baseline)["perceived_target"]
    # a control that gives a baseline the parser's choice of target still can: True is True for any model
    assert resolve_config("gr1", PRESETS["cpu"].override(perceived_target=True), 340, 384).perceived_target


@pytest.mark.parametrize("parser, expected", [("oracle", True), ("grounded", True), ("smollm", True),
                                              ("perceived", False)])
def test_a_model_that_reads_the_primitive_inherits_the_parsers_privilege(parser, expected):
    inputs = model_inputs(cpu("pivot_r"), "simclip", parser)
    names = [i["name"] for i in inputs]
    assert names[:5] == ["image", "state", "instruction", "primitive", "perceived_target"]
    assert any(n.startswith("parser.") for n in names)
    assert privileged(inputs) is expected
    by_name = {i["name"]: i for i in inputs}
    assert by_name["primitive"]["privileged"] is by_name["perceived_target"]["privileged"] is expected
    assert not by_name["image"]["privileged"] and parser in by_name["primitive"]["source"]


def test_a_baseline_is_not_touched_by_the_parser():
    for parser in ("oracle", "perceived"):
        inputs = model_inputs(cpu("gr1"), "simclip", parser)
        assert [i["name"] for i in inputs] == ["image", "state", "instruction"] and not privileged(inputs)


def test_the_simulators_own_inputs_are_privileged_and_unknown_policies_are_assumed_so():
    assert privileged(model_inputs({**cpu("rt1"), "privileged_target": True}, "simclip", "perceived"))
    assert privileged(policy_inputs(ExpertPolicy, "oracle")) and policy_inputs(ZeroPolicy, "oracle") == []
    [unknown] = policy_inputs(lambda: None, "perceived")
    assert unknown["privileged"] and "declares no `reads`" in unknown["source"]
