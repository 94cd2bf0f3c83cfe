"""P_t as the models read it: text tokens of (primitive + target) then of the instruction, with a mask.

    positions  0 .. primitive_tokens-1       the primitive + target ("grasp the red mug"), padded or cut
               primitive_tokens .. L-1       the instruction, padded to the longest in the batch

The two parts are encoded separately (each string once: the text encoder memoises them) and laid out at
fixed positions, so a model knows which part a token belongs to from its position alone
(`InputStem.text_segment`), and can drop the primitive part for the instruction-only baselines.
Training (`pivot_r.training.train`) and acting (`pivot_r.evaluation.policy`) both build prompts here, so they cannot drift apart.
"""
from __future__ import annotations

import torch


class PromptEncoder:
    def __init__(self, text_encoder, primitive_tokens: int):
        self.text_encoder, self.primitive_tokens = text_encoder, int(primitive_tokens)

    def encode(self, instructions: list[str], primitives: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """-> text_tokens (B, primitive_tokens + L_instruction, dim) float32, text_mask (B, same) bool."""
        if len(instructions) != len(primitives):
            raise ValueError(f"{len(instructions)} instructions but {len(primitives)} primitive texts")
        P = self.primitive_tokens
        prim, prim_mask = self.text_encoder.encode(list(primitives))
        prim, prim_mask = prim[:, :P], prim_mask[:, :P]  # a longer primitive text keeps its first P tokens
        pad = P - prim.shape[1]
        if pad > 0:
            prim = torch.cat([prim, prim.new_zeros(len(prim), pad, prim.shape[2])], 1)
            prim_mask = torch.cat([prim_mask, prim_mask.new_zeros(len(prim), pad)], 1)
        instr, instr_mask = self.text_encoder.encode(list(instructions))
        return torch.cat([prim, instr], 1), torch.cat([prim_mask, instr_mask], 1)
