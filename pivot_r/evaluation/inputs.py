"""What reaches a policy, and from where: the `inputs` list of every results.json (docs/design.md §15).

Each input is `{"name", "source", "privileged"}`. An input is privileged when anything derived from simulator state
reaches the policy through it. The rule that matters most is the parser's: a policy that reads the parser's
primitive, or the perceived target whose *identity* comes from that primitive's text, inherits every privileged
input of the parser. So PIVOT-R with `oracle` (the simulator's progress) or `grounded` (the simulator's object list)
is privileged, and only `perceived` gives a run that reads nothing but pixels, proprioception and text. A policy
that reads no primitive is not touched by the parser at all: its parser entries are left out.
"""
from __future__ import annotations

from typing import Callable

IMAGE = "the policy camera's RGB frames, through the frozen image encoder {encoder}"
STATE = "proprioception: the end effector's pose and gripper opening (S_t)"
INSTRUCTION = "the episode's instruction text"


def entry(name: str, source: str, privileged: bool) -> dict:
    return {"name": name, "source": source, "privileged": bool(privileged)}


def parser_reads(parser: str) -> tuple[tuple[str, str, bool], ...]:
    """The parser class's declared inputs, read without building it (a language model is slow to load)."""
    from pivot_r.vlm import parser_class

    return parser_class(parser).reads


def model_inputs(cfg: dict, image_encoder: str, parser: str) -> list[dict]:
    """A trained policy's inputs from its resolved ModelConfig (a checkpoint's `preset`)."""
    through = parser_reads(parser)
    via_parser = any(p for _, _, p in through)
    out = [entry("image", IMAGE.format(encoder=image_encoder), False), entry("state", STATE, False),
           entry("instruction", INSTRUCTION, False)]
    if cfg.get("use_primitive"):
        out.append(entry("primitive", f"the {parser} parser's current primitive", via_parser))
    if cfg.get("perceived_target"):
        out.append(entry("perceived_target", f"the image encoder's keypoint of the object the {parser} parser's "
                                             "primitive names, placed by the localiser's maps", via_parser))
    if cfg.get("perceived_objects"):
        out.append(entry("perceived_objects", "the image encoder's keypoints of every catalogue object, placed by "
                                              "the localiser's maps", False))
    if cfg.get("privileged_target"):
        out.append(entry("privileged_target", "the simulator: the true position of the primitive's target", True))
    if cfg.get("use_primitive") or cfg.get("perceived_target"):
        out += [entry(f"parser.{name}", source, privileged) for name, source, privileged in through]
    return out


def policy_inputs(factory: Callable, parser: str, facts=None) -> list[dict]:
    """What the policy a factory builds reads: a checkpoint's from its config, a reference policy's from its class
    (`reads`); a factory of any other kind is assumed to read the simulator, so that nothing is labelled clean
    that was not shown to be. `facts`: the factory's checkpoint facts when the caller has read them already."""
    from pivot_r.evaluation.checkpoints import factory_checkpoint

    facts = facts or factory_checkpoint(factory)
    if facts is not None:
        return model_inputs(facts.config, facts.image_encoder, parser)
    reads = getattr(factory, "reads", None)
    if reads is None:
        return [entry("unknown", f"{getattr(factory, '__qualname__', factory)!s} declares no `reads`: assumed to "
                                 "read the simulator", True)]
    return [entry(*r) for r in reads]


def privileged(inputs: list[dict]) -> bool:
    return any(i["privileged"] for i in inputs)
