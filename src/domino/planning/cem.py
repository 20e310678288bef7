"""Batched cross-entropy method (CEM) over action sequences in the [lower, upper] box, B envs at once.

Sampling follows PETS (Chua et al. 2018) after Botev et al. (2013): candidates are drawn from a
normal truncated at ±2 standard deviations, with each coordinate's variance first capped at
min((μ − lb)² / 4, (ub − μ)² / 4), so that every sample lies in the box by construction (2σ ≤
distance to the nearer bound). The truncated normal is sampled exactly by the inverse CDF:
u ~ U(Φ(−2), Φ(2)), z = Φ⁻¹(u) = √2·erfinv(2u − 1). After each iteration the top ``elites``
candidates (per env) refit the distribution with smoothing:
μ ← α·μ + (1 − α)·mean(elites), σ² ← α·σ² + (1 − α)·var(elites) (population variance).
The plan returned is the final mean; the variance restarts at ``init_var`` at every call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

# objective: actions [B, P, T, A] -> returns [B, P] (higher is better)
Objective = Callable[[torch.Tensor], torch.Tensor]

_TRUNC = 2.0  # truncation at ±2 standard deviations
_PHI_LO = 0.5 * (1.0 + math.erf(-_TRUNC / math.sqrt(2.0)))  # Φ(−2)
_PHI_HI = 0.5 * (1.0 + math.erf(_TRUNC / math.sqrt(2.0)))  # Φ(2)


@dataclass
class CEMConfig:
    """CEM hyper-parameters (reference values: 200 candidates, horizon 30, 5 iterations, 50 elites)."""

    population: int = 200
    horizon: int = 30
    iterations: int = 5
    elites: int = 50
    alpha: float = 0.1
    init_var: float = 0.25

    def __post_init__(self) -> None:
        for name in ("population", "horizon", "iterations", "elites"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CEMConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.elites > self.population:
            raise ValueError(f"CEMConfig.elites ({self.elites}) must be <= population ({self.population})")
        if not 0.0 <= self.alpha < 1.0:
            raise ValueError(f"CEMConfig.alpha must be in [0, 1), got {self.alpha}")
        if self.init_var <= 0.0:
            raise ValueError(f"CEMConfig.init_var must be > 0, got {self.init_var}")


def truncated_standard_normal(
    shape: tuple[int, ...], generator: torch.Generator | None = None, device=None, dtype=torch.float32
) -> torch.Tensor:
    """Samples of N(0, 1) truncated to [−2, 2] by the inverse CDF."""
    u = torch.rand(shape, generator=generator, device=device, dtype=dtype)
    u = _PHI_LO + (_PHI_HI - _PHI_LO) * u
    z = math.sqrt(2.0) * torch.erfinv(2.0 * u - 1.0)
    return z.clamp_(-_TRUNC, _TRUNC)


def capped_variance(mean: torch.Tensor, var: torch.Tensor, lower: float, upper: float) -> torch.Tensor:
    """Variance capped at min((μ−lb)²/4, (ub−μ)²/4) so that μ ± 2σ stays in the box."""
    cap = torch.minimum((mean - lower) ** 2, (upper - mean) ** 2) / 4.0
    return torch.minimum(var, cap)


def sample_candidates(
    mean: torch.Tensor, var: torch.Tensor, population: int, lower: float, upper: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Candidates [B, P, T, A] from the box-truncated normal with mean/var [B, T, A]."""
    std = capped_variance(mean, var, lower, upper).sqrt()  # [B, T, A]
    b, t, a = mean.shape
    z = truncated_standard_normal((b, population, t, a), generator, mean.device, mean.dtype)
    return (mean.unsqueeze(1) + std.unsqueeze(1) * z).clamp_(lower, upper)  # [B, P, T, A]


def shift_plan(plan: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """Warm start: the plan [B, T, A] advanced by one step, the last step filled with ``fill``."""
    out = torch.empty_like(plan)
    out[:, :-1] = plan[:, 1:]
    out[:, -1] = fill
    return out


def cem_plan(
    objective: Objective,
    init_mean: torch.Tensor,
    config: CEMConfig,
    generator: torch.Generator | None = None,
    lower: float = -1.0,
    upper: float = 1.0,
) -> torch.Tensor:
    """Maximise ``objective`` over action sequences for B envs in one batch; returns the final mean [B, T, A]."""
    if init_mean.ndim != 3:
        raise ValueError(f"init_mean must be [B, T, A], got shape {tuple(init_mean.shape)}")
    if init_mean.shape[1] != config.horizon:
        raise ValueError(f"init_mean has horizon {init_mean.shape[1]}, config.horizon is {config.horizon}")
    if not lower < upper:
        raise ValueError(f"need lower < upper, got [{lower}, {upper}]")
    mean = init_mean.clamp(lower, upper)  # [B, T, A]
    var = torch.full_like(mean, config.init_var)  # [B, T, A]
    b = mean.shape[0]
    for _ in range(config.iterations):
        cand = sample_candidates(mean, var, config.population, lower, upper, generator)  # [B, P, T, A]
        returns = objective(cand)  # [B, P]
        if returns.shape != (b, config.population):
            raise ValueError(f"objective must return [B, P] = {(b, config.population)}, got {tuple(returns.shape)}")
        returns = torch.nan_to_num(returns.to(mean.dtype), nan=-math.inf)  # NaN never becomes an elite
        idx = returns.topk(config.elites, dim=1).indices  # [B, K]
        elite = torch.take_along_dim(cand, idx[:, :, None, None], dim=1)  # [B, K, T, A]
        e_mean = elite.mean(dim=1)
        e_var = elite.var(dim=1, unbiased=False)
        mean = config.alpha * mean + (1.0 - config.alpha) * e_mean
        var = config.alpha * var + (1.0 - config.alpha) * e_var
    return mean
