"""Batched cross-entropy method (CEM) over action sequences in the [lower, upper] box, B envs at once.

Sampling follows PETS (Chua et al. 2018) after Botev et al. (2013): candidates are drawn from a
normal truncated at ±2 standard deviations, with each coordinate's variance first capped at
min((μ − lb)² / 4, (ub − μ)² / 4), so that every sample lies in the box by construction (2σ ≤
distance to the nearer bound). The truncated normal is sampled exactly by the inverse CDF:
u ~ U(Φ(−2), Φ(2)), z = Φ⁻¹(u) = √2·erfinv(2u − 1). After each iteration the top ``elites``
candidates (per env) refit the distribution with smoothing:
μ ← α·μ + (1 − α)·mean(elites), σ² ← α·σ² + (1 − α)·var(elites) (population variance).
The plan returned is the final mean; the variance restarts at ``init_var`` at every call.

``CEMConfig.kind`` picks the sampler: ``"cem"`` (above, the appendix's) or ``"icem"`` (iCEM, Pinneri et
al. 2020: coloured noise, population decay, kept and shifted elites; see ``icem.py``). :func:`plan` runs
either with one signature and returns a :class:`PlanResult` (final mean, best sequence seen, the
sequence to execute per ``execute``, and the state iCEM carries to the next control step);
:func:`cem_plan` is the CEM search alone, returning its final mean.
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


PLANNER_KINDS = ("cem", "icem")
EXECUTE_MODES = ("auto", "best", "mean")  # auto: "mean" for cem (the appendix), "best" for icem (the paper)


@dataclass
class CEMConfig:
    """Sampling-planner hyper-parameters (reference values: 200 candidates, horizon 30, 5 iterations, 50 elites).

    The iCEM values (used when ``kind`` is ``"icem"``) default to Pinneri et al. (2020)'s: population
    decay γ 1.25 and a kept-elite fraction ξ 0.3 (every experiment of theirs; their code also uses
    10 elites, 3 iterations, horizon 30, α 0.1 and std 0.5 = ``init_var`` 0.25). The coloured-noise
    exponent β is per env there (0.25 HalfCheetah running, 2.0 Humanoid standup, 2.5 Door, 3.0 Fetch
    pick&place, 3.5 Relocate; 3.0 in their default config): 2.0 here. Our budget curve
    (``domino.bench.budget``) favours a low β on our envs: at 64 × 15 × 3, HalfCheetah scores
    0.95 (β 0.25), 0.84-0.95 (β 1) and 0.68 (β 2) of the paper CEM's normalised return, while
    Pendulum and CartPole barely change between β 0.25 and 2.
    """

    population: int = 200
    horizon: int = 30
    iterations: int = 5
    elites: int = 50
    alpha: float = 0.1
    init_var: float = 0.25
    kind: str = "cem"  # "cem" (appendix: truncated normal, fixed population) or "icem"
    noise_beta: float = 2.0  # iCEM: coloured-noise exponent β (power ∝ f^−β; 0 = white), >= 0
    population_decay: float = 1.25  # iCEM: γ, population at iteration i = max(population·γ^−i, 2·elites), >= 1
    keep_elites: float = 0.3  # iCEM: fraction ξ of the elites kept across iterations and control steps, in [0, 1]
    execute: str = "auto"  # "best" (best sequence seen), "mean" (final mean) or "auto" (cem: mean, icem: best)

    def __post_init__(self) -> None:
        check_config(self)


def check_config(config: Any) -> None:
    """Raise ValueError naming the valid range for any planner value that cannot run."""
    for name in ("population", "horizon", "iterations", "elites"):
        if int(getattr(config, name)) < 1:
            raise ValueError(f"CEMConfig.{name} must be >= 1, got {getattr(config, name)}")
    if config.elites > config.population:
        raise ValueError(f"CEMConfig.elites ({config.elites}) must be <= population ({config.population})")
    if not 0.0 <= config.alpha < 1.0:
        raise ValueError(f"CEMConfig.alpha must be in [0, 1), got {config.alpha}")
    if config.init_var <= 0.0:
        raise ValueError(f"CEMConfig.init_var must be > 0, got {config.init_var}")
    kind = getattr(config, "kind", "cem")
    if kind not in PLANNER_KINDS:
        raise ValueError(f"CEMConfig.kind must be one of {', '.join(PLANNER_KINDS)}, got {kind!r}")
    execute = getattr(config, "execute", "auto")
    if execute not in EXECUTE_MODES:
        raise ValueError(f"CEMConfig.execute must be one of {', '.join(EXECUTE_MODES)}, got {execute!r}")
    beta = float(getattr(config, "noise_beta", 0.0))
    if not (beta >= 0.0 and math.isfinite(beta)):
        raise ValueError(f"CEMConfig.noise_beta must be a finite number >= 0 (0 = white noise), got {beta}")
    decay = float(getattr(config, "population_decay", 1.0))
    if not (decay >= 1.0 and math.isfinite(decay)):
        raise ValueError(f"CEMConfig.population_decay must be a finite number >= 1 (1 = no decay), got {decay}")
    keep = float(getattr(config, "keep_elites", 0.0))
    if not 0.0 <= keep <= 1.0:
        raise ValueError(f"CEMConfig.keep_elites must be a fraction in [0, 1], got {keep}")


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


def _check_inputs(init_mean: torch.Tensor, config: Any, lower: float, upper: float) -> None:
    if init_mean.ndim != 3:
        raise ValueError(f"init_mean must be [B, T, A], got shape {tuple(init_mean.shape)}")
    if init_mean.shape[1] != config.horizon:
        raise ValueError(f"init_mean has horizon {init_mean.shape[1]}, config.horizon is {config.horizon}")
    if not lower < upper:
        raise ValueError(f"need lower < upper, got [{lower}, {upper}]")


def _scores(objective: Objective, cand: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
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


def _cem_search(objective: Objective, init_mean: torch.Tensor, config: Any, generator, lower: float,
                upper: float) -> PlanResult:
    mean = init_mean.clamp(lower, upper)  # [B, T, A]
    var = torch.full_like(mean, config.init_var)  # [B, T, A]
    b = mean.shape[0]
    best, best_ret, history = mean.clone(), torch.full((b,), -math.inf, dtype=mean.dtype, device=mean.device), []
    for _ in range(config.iterations):
        cand = sample_candidates(mean, var, config.population, lower, upper, generator)  # [B, P, T, A]
        returns = _scores(objective, cand, mean.dtype)  # [B, P]
        _, elite, best, best_ret = select_elites(cand, returns, config.elites, best, best_ret, history)
        mean, var = refit(mean, var, elite, config.alpha)
    action = best if execute_mode(config) == "best" else mean
    return PlanResult(mean, best, best_ret, action, None, history, config.population * config.iterations)


def cem_plan(
    objective: Objective,
    init_mean: torch.Tensor,
    config: CEMConfig,
    generator: torch.Generator | None = None,
    lower: float = -1.0,
    upper: float = 1.0,
) -> torch.Tensor:
    """Maximise ``objective`` over action sequences for B envs in one batch; returns the final mean [B, T, A]."""
    _check_inputs(init_mean, config, lower, upper)
    return _cem_search(objective, init_mean, config, generator, lower, upper).mean


def plan(
    objective: Objective,
    init_mean: torch.Tensor,
    config: CEMConfig,
    generator: torch.Generator | None = None,
    lower: float = -1.0,
    upper: float = 1.0,
    state: Any = None,
) -> PlanResult:
    """One planning call of ``config.kind`` ("cem" or "icem") for B envs in one batch.

    ``state`` is the previous call's ``PlanResult.state`` after :func:`shift_state` (or None: nothing
    carried; CEM carries nothing). The values are checked here too (``check_config``), so a config
    changed after construction still gets a clear error.
    """
    check_config(config)
    _check_inputs(init_mean, config, lower, upper)
    if getattr(config, "kind", "cem") == "icem":
        from domino.planning.icem import icem_search

        return icem_search(objective, init_mean, config, generator, lower, upper, state)
    return _cem_search(objective, init_mean, config, generator, lower, upper)


def shift_state(state: Any) -> Any:
    """The carried planner state advanced by one control step (None stays None)."""
    if state is None:
        return None
    from domino.planning.icem import shift_elites

    return shift_elites(state)


def reset_state(state: Any, mask: torch.Tensor) -> Any:
    """Forget the carried state of the envs in the bool ``mask`` [B] (None stays None)."""
    if state is None:
        return None
    from domino.planning.icem import forget_elites

    return forget_elites(state, mask)


def sequences_per_iteration(config: Any, steady: bool = True) -> list[int]:
    """Candidate sequences scored per env at each CEM iteration of a control step.

    CEM: ``population`` at every iteration. iCEM: its decaying populations, the first plus the shifted elites
    re-scored when ``steady`` (from the second control step of an episode on).
    """
    if getattr(config, "kind", "cem") == "icem":
        from domino.planning.icem import icem_populations, kept_count

        pops = icem_populations(config)
        return [pops[0] + (kept_count(config) if steady else 0), *pops[1:]]
    return [int(config.population)] * int(config.iterations)


def evaluations_per_step(config: Any, steady: bool = True) -> int:
    """Candidate sequences scored per env per control step (× horizon = model steps, × particles for TS-∞):
    the sum of ``sequences_per_iteration``."""
    return sum(sequences_per_iteration(config, steady))
