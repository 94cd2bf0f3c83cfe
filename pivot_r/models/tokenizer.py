"""`ActionTokenizer`: continuous actions in [-1, 1]^7 <-> 256 bins per dimension (RT-1's action vocabulary).

Two ways to place the bin edges:
    uniform    equal width, 2 / 256 (RT-1). Works without data.
    quantile   equal mass: each bin holds 1/256 of the training actions of its dimension (what the paper
               means by "the bins' value distribution is uniform"). Needs `fit(actions)`.

Decoding returns a value per bin. Before `fit` it is the bin's midpoint; `fit` replaces it by the median of
the training actions that fell in the bin, which makes the common exact values decode exactly: the gripper's
+-1 and the zero of an unused rotation axis (with 256 uniform bins 0 is an edge, and a midpoint would
decode it as 1/256, a slow drift the policy would execute at every step).

Everything is kept in plain tensors, ints and strings, so a checkpoint holding `state_dict()` loads with
`torch.load(weights_only=True)`.
"""
from __future__ import annotations

import torch

from pivot_r.models.config import BIN_KINDS


class ActionTokenizer:
    def __init__(self, bins: int = 256, kind: str = "uniform", dim: int = 7):
        if kind not in BIN_KINDS:
            raise ValueError(f"unknown bin kind {kind!r}; choose one of: {', '.join(BIN_KINDS)}")
        if isinstance(bins, bool) or not isinstance(bins, int) or bins < 2:
            raise ValueError(f"bins must be an integer >= 2, not {bins!r}")
        self.bins, self.kind, self.dim = bins, kind, dim
        self.edges = torch.linspace(-1.0, 1.0, bins + 1).repeat(dim, 1)   # (dim, bins + 1)
        self.centres = 0.5 * (self.edges[:, 1:] + self.edges[:, :-1])      # (dim, bins)
        self.fitted = False

    # ------------------------------------------------------------------------------------------ fitting
    def fit(self, actions) -> "ActionTokenizer":
        """Place the edges (quantile kind) and the decoded values (both kinds) from training actions (N, dim)."""
        a = torch.as_tensor(actions, dtype=torch.float64).clamp(-1.0, 1.0)
        if a.ndim != 2 or a.shape[1] != self.dim or len(a) == 0:
            raise ValueError(f"fit needs a non-empty (N, {self.dim}) array of actions, got shape {tuple(a.shape)}")
        if self.kind == "quantile":
            q = torch.linspace(0.0, 1.0, self.bins + 1, dtype=torch.float64)
            edges = torch.quantile(a, q, dim=0).T.contiguous()             # (dim, bins + 1), non-decreasing
            edges[:, 0], edges[:, -1] = -1.0, 1.0                          # cover the whole action range
            self.edges = edges.float()
        self.fitted = True  # encode() below may now be used by the quantile kind too
        centres = 0.5 * (self.edges[:, 1:] + self.edges[:, :-1])
        for d in range(self.dim):
            values = torch.sort(a[:, d].float()).values
            index = self.encode(values[:, None].expand(-1, self.dim))[:, d]   # non-decreasing, as values are
            counts = torch.bincount(index, minlength=self.bins)
            starts = torch.cumsum(counts, 0) - counts
            filled = counts > 0
            # the median of the bin's training values: exact for a value that fills most of its bin
            centres[d, filled] = values[(starts + (counts - 1) // 2)[filled]]
        self.centres = centres.float()
        return self

    # --------------------------------------------------------------------------------- encode / decode
    def encode(self, actions: torch.Tensor) -> torch.Tensor:
        """(..., dim) float in [-1, 1] (clamped) -> (..., dim) int64 bin indices in [0, bins)."""
        if self.kind == "quantile" and not self.fitted:
            raise RuntimeError("a quantile ActionTokenizer must be fit(actions) before it can encode")
        a = torch.as_tensor(actions)
        if a.shape[-1] != self.dim:
            raise ValueError(f"actions must end in {self.dim} dimensions, got shape {tuple(a.shape)}")
        flat = a.reshape(-1, self.dim).clamp(-1.0, 1.0).T.contiguous()     # (dim, N)
        inner = self.edges[:, 1:-1].to(flat.device, flat.dtype).contiguous()
        # right=True: a value on an edge belongs to the bin above it, so -1 -> bin 0 and +1 -> the last bin
        index = torch.searchsorted(inner, flat, right=True).clamp_(0, self.bins - 1)
        return index.T.reshape(a.shape)

    def soft_targets(self, actions: torch.Tensor, sigma: float) -> torch.Tensor:
        """(..., dim) actions -> (..., dim, bins) probabilities, a Gaussian of width `sigma` (action units) over
        the bins' decoded values, centred on the decoded value of the action's own bin (HL-Gauss, Farebrother et
        al. 2024). One-hot targets treat the bin next to the right one as as wrong as the farthest; these say that
        bins are ordered. Centring on the own bin's value keeps that bin the most likely one, also for a value on
        an edge (0 of an unused axis is one), so argmax decoding returns it exactly, as with one-hot targets."""
        own = self.decode(self.encode(torch.as_tensor(actions).float()))    # (..., dim)
        centres = self.centres.to(own.device)                               # (dim, bins)
        return torch.softmax(-0.5 * ((centres - own[..., None]) / sigma) ** 2, dim=-1)

    def decode(self, index: torch.Tensor) -> torch.Tensor:
        """(..., dim) bin indices -> (..., dim) float32 actions (each bin's decoded value)."""
        i = torch.as_tensor(index, dtype=torch.int64)
        if i.shape[-1] != self.dim:
            raise ValueError(f"bin indices must end in {self.dim} dimensions, got shape {tuple(i.shape)}")
        if len(i.reshape(-1)) and (int(i.min()) < 0 or int(i.max()) >= self.bins):
            raise ValueError(f"bin indices must lie in [0, {self.bins}), got [{int(i.min())}, {int(i.max())}]")
        flat = i.reshape(-1, self.dim)
        centres = self.centres.to(flat.device)
        out = torch.gather(centres, 1, flat.T.contiguous())                # (dim, N)
        return out.T.reshape(i.shape).float()

    # ---------------------------------------------------------------------------------------- storage
    def state_dict(self) -> dict:
        return {"bins": self.bins, "kind": self.kind, "dim": self.dim, "fitted": self.fitted,
                "edges": self.edges.clone(), "centres": self.centres.clone()}

    def load_state_dict(self, state: dict) -> "ActionTokenizer":
        if state.get("bins") != self.bins or state.get("kind") != self.kind or state.get("dim") != self.dim:
            raise ValueError(f"tokenizer state is for {state.get('bins')} {state.get('kind')} bins x "
                             f"{state.get('dim')} dims; this tokenizer has {self.bins} {self.kind} x {self.dim}")
        edges, centres = state["edges"], state["centres"]
        if tuple(edges.shape) != (self.dim, self.bins + 1) or tuple(centres.shape) != (self.dim, self.bins):
            raise ValueError(f"tokenizer state has edges {tuple(edges.shape)} and centres {tuple(centres.shape)}")
        self.edges, self.centres, self.fitted = edges.float().clone(), centres.float().clone(), bool(state["fitted"])
        return self

    @classmethod
    def from_state_dict(cls, state: dict) -> "ActionTokenizer":
        return cls(int(state["bins"]), str(state["kind"]), int(state["dim"])).load_state_dict(state)

    def __repr__(self) -> str:
        return f"ActionTokenizer(bins={self.bins}, kind={self.kind!r}, dim={self.dim}, fitted={self.fitted})"
