"""The privileged upper bound: the simulator's own current primitive (`info["primitive"]`)."""
from __future__ import annotations

from pivot_r.vlm.base import Observation, Parse, PrimitiveParser, TaskPlan


class OracleParser(PrimitiveParser):
    name = "oracle"
    privileged = True
    reads = (("progress", "info['plan'] and info['primitive']: the simulator's own plan and progress", True),)

    def parse(self, obs: Observation) -> Parse:
        info = obs.info
        if info is None or "primitive" not in info:
            raise ValueError("the oracle parser needs the env's info dict (Observation.info)")
        if self.task is None:
            self.task = TaskPlan(info["skill"], info["target"], info.get("second"), info.get("direction"),
                                 tuple(info["plan"]))
        return Parse(info["primitive"], self.task, int(info["primitive_index"]))

    def resolve_target(self, instruction: str, objects: list[dict]) -> str:
        raise NotImplementedError("the oracle reads the target from the simulator, not from the instruction")
