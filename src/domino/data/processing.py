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


_TENSOR_CACHE: dict[tuple, torch.Tensor] = {}


def _cached(key: tuple, make) -> torch.Tensor:
    """A small index/mask tensor built once per (spec, obs_dim, device) (these run inside the planner's loop)."""
    t = _TENSOR_CACHE.get(key)
    if t is None:
        t = _TENSOR_CACHE[key] = make()
    return t


def model_input_obs(obs: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """[..., o] -> [..., input_obs_dim]: kept dims in order, then sin(angles), then cos(angles)."""
    o = obs.shape[-1]
    plain, angles = _input_layout(spec, o)
    if not angles and len(plain) == o:
        return obs
    parts = []
    if plain:
        if plain == tuple(range(plain[0], plain[0] + len(plain))):  # a contiguous run: a slice, no gather
            parts.append(obs[..., plain[0] : plain[0] + len(plain)])
        else:
            idx = _cached(("plain", spec, o, obs.device), lambda: torch.tensor(plain, device=obs.device))
            parts.append(obs.index_select(-1, idx))
    if angles:
        parts += _sin_cos(obs, spec, angles)
    return torch.cat(parts, dim=-1)


def _sin_cos(obs: torch.Tensor, spec: ModelSpec, angles: tuple[int, ...]) -> list[torch.Tensor]:
    """[sin, cos] of the angle dims of obs [..., o], each [..., n_angles]."""
    idx = _cached(("angle", spec, obs.shape[-1], obs.device), lambda: torch.tensor(angles, device=obs.device))
    a = obs.index_select(-1, idx)
    return [torch.sin(a), torch.cos(a)]


def raw_model_input(obs: torch.Tensor, act: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """obs [..., o], act [..., a] -> [..., o + 2·n_angles + a]: obs itself, sin and cos of its angle dims, act (one
    cat, no gather of the kept dims); ``cat(model_input_obs(obs), act) == raw_model_input @ input_selection``."""
    _, angles = _input_layout(spec, obs.shape[-1])
    if not angles:
        return torch.cat([obs, act], dim=-1)
    return torch.cat([obs, *_sin_cos(obs, spec, angles), act], dim=-1)


def input_selection(obs_dim: int, act_dim: int, spec: ModelSpec) -> torch.Tensor:
    """0/1 matrix [o + 2·n_angles + a, input_obs_dim + a] placing ``raw_model_input``'s columns in the order of
    ``cat(model_input_obs(obs), act)``."""
    plain, angles = _input_layout(spec, obs_dim)
    raw_obs = obs_dim + 2 * len(angles)
    rows = list(plain) + [obs_dim + i for i in range(2 * len(angles))] + [raw_obs + j for j in range(act_dim)]
    sel = torch.zeros(raw_obs + act_dim, len(rows))  # model input column j <- raw column rows[j]
    sel[rows, range(len(rows))] = 1.0
    return sel


def delta_mask(obs_dim: int, spec: ModelSpec) -> torch.Tensor:
    """[o]: 1 where the target is Δs, 0 where it is the next value (``absolute_target_dims``), so that
    ``next_obs_from_target(obs, target) == target + obs * delta_mask``."""
    _check_dims(spec, obs_dim)
    mask = torch.ones(obs_dim)
    mask[list(set(spec.absolute_target_dims))] = 0.0
    return mask


def _absolute_index(spec: ModelSpec, obs: torch.Tensor) -> torch.Tensor | None:
    if not spec.absolute_target_dims:
        return None
    o = obs.shape[-1]

    def make() -> torch.Tensor:
        _check_dims(spec, o)
        return torch.tensor(sorted(set(spec.absolute_target_dims)), device=obs.device)

    return _cached(("absolute", spec, o, obs.device), make)


def model_target(obs: torch.Tensor, next_obs: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """[..., o]: Δs = next_obs - obs, except ``absolute_target_dims`` which take the next value."""
    delta = next_obs - obs
    idx = _absolute_index(spec, obs)
    if idx is None:
        return delta
    return delta.index_copy(-1, idx, next_obs.index_select(-1, idx).expand(*delta.shape[:-1], idx.numel()))


def next_obs_from_target(obs: torch.Tensor, target: torch.Tensor, spec: ModelSpec) -> torch.Tensor:
    """Inverse of ``model_target``: [..., o] next observation."""
    nxt = obs + target
    idx = _absolute_index(spec, obs)
    if idx is None:
        return nxt
    return nxt.index_copy(-1, idx, target.index_select(-1, idx).expand(*nxt.shape[:-1], idx.numel()))
