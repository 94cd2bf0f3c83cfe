"""Mixed precision for training: bf16 autocast where the hardware multiplies bf16 natively, fp32 elsewhere.

Weights, optimizer state and losses stay fp32 either way; only the forward pass runs in bf16.
"""
from __future__ import annotations

import torch

from pivot_r.core.provenance import cpu_has_native_bf16


def resolve_precision(precision: str, device: torch.device) -> str:
    """"auto": bf16 on a GPU that supports it and on a CPU with a native bf16 unit
    (`pivot_r.core.provenance.BF16_UNITS`), fp32 elsewhere."""
    if precision != "auto":
        return precision
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_native_bf16() else "fp32"


def autocast(precision: str, device: torch.device):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")
