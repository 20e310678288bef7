"""Per-env observation treatment for world models (``ModelSpec``): model inputs and prediction targets."""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:  # only attributes are read; keeps domino.data from importing the env suite
    from domino.envs.registry import ModelSpec


def _check_dims(spec: ModelSpec, obs_dim: int) -> None:
    for name in ("absolute_target_dims", "angle_dims", "dropped_input_dims"):
        bad = [d for d in getattr(spec, name) if not 0 <= d < obs_dim]
        if bad:
            raise ValueError(f"ModelSpec.{name} has dims {bad} outside an observation of size {obs_dim}")


@lru_cache(maxsize=256)
def _input_layout(spec: ModelSpec, obs_dim: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(kept plain dims, angle dims) of the model input, both in ascending order."""
    _check_dims(spec, obs_dim)
    dropped = set(spec.dropped_input_dims)
    angles = tuple(sorted(set(spec.angle_dims) - dropped))
    plain = tuple(d for d in range(obs_dim) if d not in dropped and d not in angles)
    return plain, angles


def input_obs_dim(obs_dim: int, spec: ModelSpec) -> int:
    """Size of ``model_input_obs`` for an observation of size ``obs_dim``."""
    plain, angles = _input_layout(spec, obs_dim)
    return len(plain) + 2 * len(angles)


def model_input_obs(obs: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """[..., o] -> [..., input_obs_dim]: kept dims in order, then sin(angles), then cos(angles)."""
    plain, angles = _input_layout(spec, obs.shape[-1])
    if not angles and len(plain) == obs.shape[-1]:
        return obs
    parts = [obs[..., list(plain)]] if plain else []
    if angles:
        a = obs[..., list(angles)]
        parts += [torch.sin(a), torch.cos(a)]
    return torch.cat(parts, dim=-1)


def _absolute_mask(spec: ModelSpec, obs: torch.Tensor) -> torch.Tensor | None:
    if not spec.absolute_target_dims:
        return None
    _check_dims(spec, obs.shape[-1])
    mask = torch.zeros(obs.shape[-1], dtype=torch.bool, device=obs.device)
    mask[list(spec.absolute_target_dims)] = True
    return mask


def model_target(obs: torch.Tensor, next_obs: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """[..., o]: Δs = next_obs - obs, except ``absolute_target_dims`` which take the next value."""
    delta = next_obs - obs
    mask = _absolute_mask(spec, obs)
    return delta if mask is None else torch.where(mask, next_obs, delta)


def next_obs_from_target(obs: torch.Tensor, target: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """Inverse of ``model_target``: [..., o] next observation."""
    nxt = obs + target
    mask = _absolute_mask(spec, obs)
    return nxt if mask is None else torch.where(mask, target, nxt)
