"""Primitive parsing, the paper's VLM stage (docs/design.md §10): `make_parser(name)` returns a `PrimitiveParser`.

    oracle    privileged: the simulator's own current primitive (upper bound)
    grounded  instruction + object list (perfect perception) + robot state; MiniLM for meaning, rules for space
    perceived grounded's grammar over the objects SimCLIP sees in the image: nothing privileged
    smollm    the paper's three-round dialogue with the bundled SmolLM2-135M (text only)
    hf-vlm    the same prompts with the image, for a local transformers vision-language model directory

The modules, one concept each (read a parser's module first; it names the others it uses):

    base          Observation, Parse, TaskPlan, NoMatchingObject; PrimitiveParser counts failures; `observe`,
                  the one way a parser is shown a step (the env's info only for a privileged class)
    isolated      the evaluation's parser on a thread of its own, and what a parser received or reached
    oracle        the privileged upper bound
    grounded      the grounded parser: read, ground, track
      phrases       the instruction's clauses and noun phrases
      reading       which skill, object phrases and direction an instruction asks for
      grounding     which scene object a referring expression means
        lexicon       the words the grammar knows, and the tokenizer
        expressions   the grammar: a phrase read into a Description
        things        scene objects (info["objects"]) with the catalogue's knowledge of them
        relations     side / size selectors and relations to an anchor object
        encoder       the bundled MiniLM sentence encoder, for meaning
      tracking      progress through the plan from observations, with sim.progress's thresholds
    perceived     grounded on the objects the frozen image encoder sees (inputs.maps places them)
    llm           smollm and hf-vlm: the paper's three-round dialogue
      prompts       the rounds' prompts
      reply         a model's answer read as a primitive, or a reason
        reply_json    the JSON in a reply, repaired; keys under any alias
        reply_actions action words to primitives and directions
        reply_targets target text to a scene object
"""
from __future__ import annotations

from importlib import import_module

from pivot_r.vlm.base import NoMatchingObject, Observation, Parse, PrimitiveParser, TaskPlan, is_privileged, observe

# name -> "module:class"; imported on demand so `oracle` never loads a language model
PARSERS: dict[str, str] = {
    "oracle": "oracle:OracleParser",
    "grounded": "grounded:GroundedParser",
    "perceived": "perceived:PerceivedParser",
    "smollm": "llm:SmolLMParser",
    "hf-vlm": "llm:HFVLMParser",
}


def parser_class(name: str) -> type[PrimitiveParser]:
    """A parser's class by name, without building it (its `privileged` and `reads` can be read at no cost)."""
    if name not in PARSERS:
        raise ValueError(f"unknown parser {name!r}; choose one of: {', '.join(PARSERS)}")
    module, cls = PARSERS[name].split(":")
    return getattr(import_module(f".{module}", __name__), cls)


def make_parser(name: str, **kwargs) -> PrimitiveParser:
    """A fresh parser by name; keyword arguments go to its constructor (e.g. `model_dir=` for hf-vlm)."""
    return parser_class(name)(**kwargs)


__all__ = ["PARSERS", "make_parser", "parser_class", "NoMatchingObject", "Observation", "Parse", "PrimitiveParser", "TaskPlan",
           "is_privileged", "observe"]
