"""The planning call, dispatched by config in one place: CEM or iCEM, and what either carries between steps.

Both agents (``MPCAgent`` on a learned model, ``OracleAgent`` on the true dynamics) plan through
:func:`search`; the searches themselves live in ``cem.py`` and ``icem.py`` over the shared core
``optimizer.py``.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
import torch

from domino.planning.cem import CEMConfig, cem_plan, cem_search, check_config
from domino.planning.icem import forget_elites, icem_populations, icem_search, kept_count, shift_elites
from domino.planning.optimizer import Objective, PlanResult, check_inputs, execute_mode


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
    check_inputs(init_mean, config, lower, upper)
    if getattr(config, "kind", "cem") == "icem":
        return icem_search(objective, init_mean, config, generator, lower, upper, state)
    return cem_search(objective, init_mean, config, generator, lower, upper)


def shift_state(state: Any) -> Any:
    """The carried planner state advanced by one control step (None stays None)."""
    return None if state is None else shift_elites(state)


def reset_state(state: Any, mask: torch.Tensor) -> Any:
    """Forget the carried state of the envs in the bool ``mask`` [B] (None stays None)."""
    return None if state is None else forget_elites(state, mask)


def sequences_per_iteration(config: Any, steady: bool = True) -> list[int]:
    """Candidate sequences scored per env at each CEM iteration of a control step.

    CEM: ``population`` at every iteration. iCEM: its decaying populations, the first plus the shifted elites
    re-scored when ``steady`` (from the second control step of an episode on).
    """
    if getattr(config, "kind", "cem") == "icem":
        pops = icem_populations(config)
        return [pops[0] + (kept_count(config) if steady else 0), *pops[1:]]
    return [int(config.population)] * int(config.iterations)


def evaluations_per_step(config: Any, steady: bool = True) -> int:
    """Candidate sequences scored per env per control step (× horizon = model steps, × particles for TS-∞):
    the sum of ``sequences_per_iteration``."""
    return sum(sequences_per_iteration(config, steady))


def search(objective: Callable[[torch.Tensor], torch.Tensor], init_mean: torch.Tensor, config: CEMConfig,
           generator: torch.Generator | None, lower: float, upper: float, state=None) -> PlanResult:
    """The planning call both agents make: the appendix's CEM executing its mean is :func:`cem_plan` itself
    (unchanged); everything else (iCEM, ``execute: best``) is :func:`plan`."""
    if getattr(config, "kind", "cem") == "cem" and execute_mode(config) == "mean":
        mean = cem_plan(objective, init_mean, config, generator, lower, upper)
        return PlanResult(mean, mean, torch.full(mean.shape[:1], float("nan")), mean, None, [],
                          config.population * config.iterations)
    return plan(objective, init_mean, config, generator, lower, upper, state)


def index_mask(indices: Sequence[int] | np.ndarray | None, n: int) -> np.ndarray:
    """Boolean mask [n] from None (all), a bool mask [n] or integer indices."""
    if indices is None:
        return np.ones(n, dtype=bool)
    idx = np.asarray(indices)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise ValueError(f"boolean indices must have shape ({n},), got {idx.shape}")
        return idx
    idx = idx.astype(np.int64).reshape(-1)
    if idx.size and (idx.min() < -n or idx.max() >= n):
        raise ValueError(f"env indices {idx.tolist()} out of range for {n} envs")
    mask = np.zeros(n, dtype=bool)
    mask[idx] = True
    return mask
