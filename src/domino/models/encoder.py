"""Context encoder g(tau; phi): MLP over the flattened (Δs, a) history with N linear heads (appendix D.1)."""

from __future__ import annotations

import copy
import math

import torch
from torch import nn


def _init_linear(layer: nn.Linear, generator: torch.Generator | None) -> None:
    """PyTorch's default Linear init, drawn from ``generator`` (so model init never touches the global RNG)."""
    bound = 1.0 / math.sqrt(layer.in_features)
    with torch.no_grad():
        layer.weight.uniform_(-bound, bound, generator=generator)
        layer.bias.uniform_(-bound, bound, generator=generator)


class ContextEncoder(nn.Module):
    """[B, in_dim] flattened normalised history -> [B, num_heads, head_dim] contexts."""

    def __init__(
        self,
        in_dim: int,
        num_heads: int,
        head_dim: int,
        hidden: tuple[int, ...] = (256, 128, 64),
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        if num_heads < 1 or head_dim < 1:
            raise ValueError(f"encoder needs num_heads >= 1 and head_dim >= 1, got {num_heads}, {head_dim}")
        self.in_dim, self.num_heads, self.head_dim = in_dim, num_heads, head_dim
        layers: list[nn.Module] = []
        width = in_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        # the N single-layer heads as one Linear: rows [i * head_dim, (i + 1) * head_dim) are head i
        self.heads = nn.Linear(width, num_heads * head_dim)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                _init_linear(m, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [..., in_dim] -> [..., num_heads, head_dim]."""
        out = self.heads(self.trunk(x))
        return out.unflatten(-1, (self.num_heads, self.head_dim))


class MomentumEncoder(nn.Module):
    """A query encoder and its key copy updated by EMA: key <- m * key + (1 - m) * query (Algorithm 3)."""

    def __init__(self, query: ContextEncoder) -> None:
        super().__init__()
        self.query = query
        self.key = copy.deepcopy(query)
        for p in self.key.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, momentum: float) -> None:
        """One EMA step of the key encoder towards the query encoder."""
        kp = [p for p in self.key.parameters()]
        qp = [p.detach() for p in self.query.parameters()]
        torch._foreach_mul_(kp, momentum)
        torch._foreach_add_(kp, qp, alpha=1.0 - momentum)
