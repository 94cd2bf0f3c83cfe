"""Primitive parsing, the paper's VLM stage (DESIGN §10): `make_parser(name)` returns a `PrimitiveParser`.

    oracle    privileged: the simulator's own current primitive (upper bound)
    grounded  instruction + object list (perfect perception) + robot state; MiniLM for meaning, rules for space
    smollm    the paper's three-round dialogue with the bundled SmolLM2-135M (text only)
    hf-vlm    the same prompts with the image, for a local transformers vision-language model directory
"""
from __future__ import annotations

from importlib import import_module

from .base import NoMatchingObject, Observation, Parse, PrimitiveParser, TaskPlan

# name -> "module:class"; imported on demand so `oracle` never loads a language model
PARSERS: dict[str, str] = {
    "oracle": "oracle:OracleParser",
    "grounded": "grounded:GroundedParser",
    "smollm": "llm:SmolLMParser",
    "hf-vlm": "llm:HFVLMParser",
}


def make_parser(name: str, **kwargs) -> PrimitiveParser:
    """A fresh parser by name; keyword arguments go to its constructor (e.g. `model_dir=` for hf-vlm)."""
    if name not in PARSERS:
        raise ValueError(f"unknown parser {name!r}; choose one of: {', '.join(PARSERS)}")
    module, cls = PARSERS[name].split(":")
    return getattr(import_module(f".{module}", __name__), cls)(**kwargs)


__all__ = ["PARSERS", "make_parser", "NoMatchingObject", "Observation", "Parse", "PrimitiveParser", "TaskPlan"]
