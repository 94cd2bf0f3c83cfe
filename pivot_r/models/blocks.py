"""The transformer pieces every model here is built from.

`Block` is the paper's layer (Figure 2 b, c): self-attention over the queries, cross-attention from the
queries to a context, then a feed-forward layer. Each sub-layer is pre-norm with a residual (GPT-2 style),
which trains stably at any depth without a learning-rate dance. `cross=False` gives a plain self-attention
block for the baselines that have no separate context (RT-1, GR-1).

Masks are boolean with True on tokens that may be attended to (padding is False).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention of queries `x` (B, Lq, d) over `context` (B, Lk, d); self-attention without one."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.heads = heads
        self.query = nn.Linear(d, d)
        self.key_value = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        context = x if context is None else context
        B, Lq, d = x.shape
        Lk, H = context.shape[1], self.heads
        q = self.query(x).view(B, Lq, H, d // H).transpose(1, 2)                      # (B, H, Lq, d/H)
        k, v = self.key_value(context).view(B, Lk, 2, H, d // H).permute(2, 0, 3, 1, 4)  # 2 x (B, H, Lk, d/H)
        attn_mask = None if mask is None else mask[:, None, None, :]                  # broadcast over heads, queries
        # no dropout on the attention weights: on a CPU it costs a fifth of a training step (a random mask
        # per head, query and key); dropout stays on every residual branch
        if q.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
            # bf16 autocast speeds up the linear layers on CPUs with AMX, but torch's bf16 CPU attention
            # kernel is slower than its fp32 one: attend in fp32
            with torch.autocast("cpu", enabled=False):
                y = F.scaled_dot_product_attention(q.float(), k.float(), v.float(), attn_mask=attn_mask)
        else:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)
        return self.drop(self.out(y.transpose(1, 2).reshape(B, Lq, d)))


class FeedForward(nn.Module):
    def __init__(self, d: int, hidden: int, dropout: float):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, d), nn.Dropout(dropout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class Block(nn.Module):
    """[self-attention, cross-attention, feed-forward] (cross-attention left out when cross=False)."""

    def __init__(self, d: int, heads: int, ffn_hidden: int, dropout: float, cross: bool = True):
        super().__init__()
        self.norm_self = nn.LayerNorm(d)
        self.self_attention = Attention(d, heads, dropout)
        self.cross = cross
        if cross:
            self.norm_query = nn.LayerNorm(d)
            self.norm_context = nn.LayerNorm(d)
            self.cross_attention = Attention(d, heads, dropout)
        self.norm_ffn = nn.LayerNorm(d)
        self.ffn = FeedForward(d, ffn_hidden, dropout)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None,
                context_mask: torch.Tensor | None = None, self_mask: torch.Tensor | None = None) -> torch.Tensor:
        h = self.norm_self(x)
        x = x + self.self_attention(h, mask=self_mask)
        if self.cross:
            if context is None:
                raise ValueError("this Block has cross-attention and needs a context")
            x = x + self.cross_attention(self.norm_query(x), self.norm_context(context), context_mask)
        return x + self.ffn(self.norm_ffn(x))


def stack(n: int, d: int, heads: int, ffn_hidden: int, dropout: float, cross: bool = True) -> nn.ModuleList:
    return nn.ModuleList(Block(d, heads, ffn_hidden, dropout, cross) for _ in range(n))


def init_weights(module: nn.Module) -> None:
    """GPT-2's initialisation: small normal weights, zero biases; LayerNorm starts as the identity."""
    if isinstance(module, nn.Linear):
        nn.init.normal_(module.weight, std=0.02)
        if module.bias is not None:
            nn.init.zeros_(module.bias)
    elif isinstance(module, nn.LayerNorm):
        nn.init.ones_(module.weight)
        nn.init.zeros_(module.bias)
