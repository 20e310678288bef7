"""The sampling-planner core that CEM (``cem.py``) and iCEM (``icem.py``) share, B envs at once.

Candidates are action sequences [B, P, T, A] in the [lower, upper] box; an objective maps them to scores
[B, P] (higher is better). Here: the box-truncated normal sampler (PETS, after Botev et al. 2013), the
warm-start shift, the elite selection and smoothed refit, the scoring guard (NaN never wins) and
:class:`PlanResult`, what one planning call returns. Which search runs is decided in one place,
:func:`domino.planning.search.plan`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import torch

# objective: actions [B, P, T, A] -> returns [B, P] (higher is better)
Objective = Callable[[torch.Tensor], torch.Tensor]

_TRUNC = 2.0  # truncation at ±2 standard deviations
_PHI_LO = 0.5 * (1.0 + math.erf(-_TRUNC / math.sqrt(2.0)))  # Φ(−2)
_PHI_HI = 0.5 * (1.0 + math.erf(_TRUNC / math.sqrt(2.0)))  # Φ(2)


EXECUTE_MODES = ("auto", "best", "mean")  # auto: "mean" for cem (the appendix), "best" for icem (the paper)


def execute_mode(config: Any) -> str:
    """``config.execute`` with ``auto`` resolved: ``mean`` for CEM, ``best`` for iCEM."""
    mode = getattr(config, "execute", "auto")
    if mode == "auto":
        return "best" if getattr(config, "kind", "cem") == "icem" else "mean"
    return mode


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


@dataclass
class PlanResult:
    """What one planning call found, per env (all [B, T, A] / [B])."""

    mean: torch.Tensor  # final mean of the sampling distribution (the next warm start, shifted)
    best: torch.Tensor  # the best sequence evaluated in this call
    best_return: torch.Tensor  # its score
    action: torch.Tensor  # the sequence to execute: ``best`` or ``mean`` per ``execute_mode(config)``
    state: Any = None  # what the planner carries to the next control step (iCEM: kept elites), else None
    best_by_iteration: list[torch.Tensor] = field(default_factory=list)  # [B] best score in each iteration's pool
    evaluations: int = 0  # candidate sequences scored per env in this call (× horizon = model steps)


def check_inputs(init_mean: torch.Tensor, config: Any, lower: float, upper: float) -> None:
    if init_mean.ndim != 3:
        raise ValueError(f"init_mean must be [B, T, A], got shape {tuple(init_mean.shape)}")
    if init_mean.shape[1] != config.horizon:
        raise ValueError(f"init_mean has horizon {init_mean.shape[1]}, config.horizon is {config.horizon}")
    if not lower < upper:
        raise ValueError(f"need lower < upper, got [{lower}, {upper}]")


def scores(objective: Objective, cand: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """objective(cand) [B, n] checked, NaN -> −inf (a NaN never becomes an elite or the best)."""
    b, n = cand.shape[:2]
    returns = objective(cand)
    if returns.shape != (b, n):
        raise ValueError(f"objective must return [B, P] = {(b, n)}, got {tuple(returns.shape)}")
    return torch.nan_to_num(returns.to(dtype), nan=-math.inf)


def select_elites(cand: torch.Tensor, returns: torch.Tensor, k: int, best: torch.Tensor, best_ret: torch.Tensor,
                  history: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The top-``k`` candidates of [B, n, T, A] by ``returns`` [B, n], best first: (their returns [B, K], elites
    [B, K, T, A], the best sequence seen [B, T, A] and its return [B], both updated); appends the best return."""
    top = returns.topk(k, dim=1)
    elite = torch.take_along_dim(cand, top.indices[:, :, None, None], dim=1)  # [B, K, T, A]
    better = top.values[:, 0] > best_ret
    best = torch.where(better[:, None, None], elite[:, 0], best)
    best_ret = torch.where(better, top.values[:, 0], best_ret)
    history.append(top.values[:, 0].clone())
    return top.values, elite, best, best_ret


def refit(mean: torch.Tensor, var: torch.Tensor, elite: torch.Tensor, alpha: float) -> tuple[torch.Tensor, torch.Tensor]:
    """μ ← α·μ + (1 − α)·mean(elites), σ² ← α·σ² + (1 − α)·var(elites) (population variance); [B, T, A]."""
    mean = alpha * mean + (1.0 - alpha) * elite.mean(dim=1)
    var = alpha * var + (1.0 - alpha) * elite.var(dim=1, unbiased=False)
    return mean, var
