"""Gaussian negative log-likelihood for the probabilistic prediction network."""

from __future__ import annotations

import math

import torch

_LOG_2PI = math.log(2 * math.pi)


def gaussian_nll(
    mean: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Per-sample −log N(target; mean, exp(logvar)) averaged over D: [..., D] -> [...].

    ``mask`` (broadcastable to [...], 1 = real, 0 = padding) zeroes the padded samples, even if their inputs are nan.
    """
    if mean.shape != target.shape or logvar.shape != target.shape:
        raise ValueError(
            f"gaussian_nll wants equal shapes, got mean {tuple(mean.shape)}, logvar {tuple(logvar.shape)}, target {tuple(target.shape)}"
        )
    nll = 0.5 * (logvar + (target - mean) ** 2 * torch.exp(-logvar) + _LOG_2PI)  # [..., D]
    nll = nll.mean(-1)  # [...]
    if mask is None:
        return nll
    mask = torch.as_tensor(mask, device=nll.device)
    if mask.shape != nll.shape:
        mask = mask.expand_as(nll)
    # where, not multiply: padded steps may hold anything (even inf/nan) and must not leak into the sum
    return torch.where(mask > 0, nll * mask.to(nll.dtype), torch.zeros_like(nll))


def masked_mean(values: torch.Tensor, mask: torch.Tensor | None = None, dim=None) -> torch.Tensor:
    """Mean of ``values`` over the entries with mask > 0 (all of them when mask is None); 0 if none."""
    if mask is None:
        return values.mean() if dim is None else values.mean(dim)
    mask = torch.as_tensor(mask, device=values.device).to(values.dtype).expand_as(values)
    vals = torch.where(mask > 0, values, torch.zeros_like(values)) * mask
    if dim is None:
        return vals.sum() / mask.sum().clamp_min(1e-12)
    return vals.sum(dim) / mask.sum(dim).clamp_min(1e-12)
