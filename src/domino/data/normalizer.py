"""Per-dimension mean/std normaliser kept as module buffers (saved with the model's state_dict)."""

from __future__ import annotations

import torch


class Normalizer(torch.nn.Module):
    """(x - mean) / std per feature; dims whose std is below ``min_std`` keep std = 1 (left unscaled)."""

    def __init__(self, dim: int, min_std: float = 1e-6) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"Normalizer dim must be >= 1, got {dim}")
        self.dim = dim
        self.min_std = min_std
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> "Normalizer":
        """Set mean/std from x [..., d] (rows with mask [...] == 0 are ignored); returns self."""
        x = torch.as_tensor(x)
        if x.shape[-1] != self.dim:
            raise ValueError(f"Normalizer.fit wants [..., {self.dim}], got {tuple(x.shape)}")
        x = x.reshape(-1, self.dim).to(torch.float64)
        if mask is not None:
            keep = torch.as_tensor(mask).reshape(-1).to(x.device) > 0
            x = x[keep]
        if x.shape[0] == 0:
            raise ValueError("Normalizer.fit got no rows")
        mean = x.mean(0)
        std = x.std(0, unbiased=False) if x.shape[0] > 1 else torch.zeros_like(mean)
        std = torch.where(std < self.min_std, torch.ones_like(std), std)
        self.mean.copy_(mean.to(self.mean))
        self.std.copy_(std.to(self.std))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised x [..., d]."""
        return (x - self.mean) / self.std

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        """Un-normalised x [..., d]."""
        return x * self.std + self.mean

    def extra_repr(self) -> str:
        return f"dim={self.dim}"
