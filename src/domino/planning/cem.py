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
al. 2020: coloured noise, population decay, kept and shifted elites; see ``icem.py``). :func:`domino.planning.search.plan`
runs either with one signature and returns a :class:`~domino.planning.optimizer.PlanResult` (final mean,
best sequence seen, the sequence to execute per ``execute``, and the state iCEM carries to the next
control step); :func:`cem_plan` is the CEM search alone, returning its final mean.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from domino.planning.optimizer import (
    EXECUTE_MODES,
    Objective,
    PlanResult,
    check_inputs,
    execute_mode,
    refit,
    sample_candidates,
    scores,
    select_elites,
)

PLANNER_KINDS = ("cem", "icem")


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
        self.validate()

    def validate(self) -> "CEMConfig":
        """Raise ValueError naming the field and its valid range for a value that cannot run; return self."""
        check_config(self)
        return self


def check_config(config: Any) -> None:
    """Raise ValueError naming the valid range for any planner value that cannot run (``PLANNER_KINDS``,
    ``EXECUTE_MODES``); the messages name the field alone (``alpha must be in [0, 1)``), a run config adds
    its section (``planner.alpha ...``)."""
    for name in ("population", "horizon", "iterations", "elites"):
        if int(getattr(config, name)) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(config, name)}")
    if config.elites > config.population:
        raise ValueError(f"elites ({config.elites}) must be <= population ({config.population})")
    if not 0.0 <= config.alpha < 1.0:
        raise ValueError(f"alpha must be in [0, 1), got {config.alpha}")
    if not config.init_var > 0.0:
        raise ValueError(f"init_var must be > 0, got {config.init_var}")
    kind = getattr(config, "kind", "cem")
    if kind not in PLANNER_KINDS:
        raise ValueError(f"kind must be one of {', '.join(PLANNER_KINDS)}, got {kind!r}")
    execute = getattr(config, "execute", "auto")
    if execute not in EXECUTE_MODES:
        raise ValueError(f"execute must be one of {', '.join(EXECUTE_MODES)}, got {execute!r}")
    beta = float(getattr(config, "noise_beta", 0.0))
    if not (beta >= 0.0 and math.isfinite(beta)):
        raise ValueError(f"noise_beta must be a finite number >= 0 (0 = white noise), got {beta}")
    decay = float(getattr(config, "population_decay", 1.0))
    if not (decay >= 1.0 and math.isfinite(decay)):
        raise ValueError(f"population_decay must be a finite number >= 1 (1 = no decay), got {decay}")
    keep = float(getattr(config, "keep_elites", 0.0))
    if not 0.0 <= keep <= 1.0:
        raise ValueError(f"keep_elites must be a fraction in [0, 1], got {keep}")


def cem_search(objective: Objective, init_mean: torch.Tensor, config: Any, generator, lower: float,
                upper: float) -> PlanResult:
    mean = init_mean.clamp(lower, upper)  # [B, T, A]
    var = torch.full_like(mean, config.init_var)  # [B, T, A]
    b = mean.shape[0]
    best, best_ret, history = mean.clone(), torch.full((b,), -math.inf, dtype=mean.dtype, device=mean.device), []
    for _ in range(config.iterations):
        cand = sample_candidates(mean, var, config.population, lower, upper, generator)  # [B, P, T, A]
        returns = scores(objective, cand, mean.dtype)  # [B, P]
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
    check_inputs(init_mean, config, lower, upper)
    return cem_search(objective, init_mean, config, generator, lower, upper).mean
