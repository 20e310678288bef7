"""The env table: ids, aliases, step limits, planning reward/termination fns and model specs."""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

import torch

# (obs [..., o], act [..., a], next_obs [..., o]) -> [...]
RewardFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
TerminationFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


class UnknownEnvError(KeyError):
    """An env id or alias that is not registered."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it one readable line
        return str(self.args[0])


@dataclass(frozen=True)
class ModelSpec:
    """How a world model treats this env's observations."""

    absolute_target_dims: tuple[int, ...] = ()  # predicted as the next value, not as a Δ
    angle_dims: tuple[int, ...] = ()  # replaced by (sin, cos) in the model input
    dropped_input_dims: tuple[int, ...] = ()  # left out of the model input


@dataclass(frozen=True)
class EnvInfo:
    """One registered env family: ``domino/<Name>-<confounders>-v0``."""

    id: str
    entry_point: str  # "module:Class"
    max_episode_steps: int
    reward_fn: RewardFn
    termination_fn: TerminationFn | None = None
    model_spec: ModelSpec = field(default_factory=ModelSpec)
    kwargs: dict = field(default_factory=dict)
    reward_dims: tuple[int, ...] = ()  # the observation dims the reward reads (the instruments' k-step error)
    obs_dim: int = 0  # the observation and action sizes, declared (0: read from an instance, ``env_dims``)
    act_dim: int = 0

    @property
    def alias(self) -> str:
        """Short CLI name, e.g. ``pendulum-m-l`` for ``domino/Pendulum-m-l-v0``."""
        return self.id.removeprefix("domino/").removesuffix("-v0").lower()


ENVS: dict[str, EnvInfo] = {}


def add(info: EnvInfo) -> None:
    """Register one env family (called by the env modules at import)."""
    ENVS[info.id] = info


def env_info(env_id: str) -> EnvInfo:
    """Look an env up by full id (``domino/Pendulum-m-l-v0``) or alias (``pendulum-m-l``)."""
    if env_id in ENVS:
        return ENVS[env_id]
    for info in ENVS.values():
        if env_id.lower() in (info.alias, info.id.lower()):
            return info
    names = [i.alias for i in ENVS.values()] + [i.id.lower() for i in ENVS.values()]
    close = difflib.get_close_matches(env_id.lower(), names, n=1, cutoff=0.6)
    hint = f"did you mean {close[0]!r}? " if close else ""
    raise UnknownEnvError(
        f"unknown env {env_id!r}; {hint}valid ids: {', '.join(ENVS)} (or aliases: {', '.join(i.alias for i in ENVS.values())})"
    )


def get_reward_fn(env_id: str) -> RewardFn:
    """Batched torch reward ``(obs, act, next_obs) -> [...]``, equal to the env's own reward."""
    return env_info(env_id).reward_fn


def get_termination_fn(env_id: str) -> TerminationFn | None:
    """Batched torch termination flag ``(obs, act, next_obs) -> bool [...]``, or None if the env never terminates."""
    return env_info(env_id).termination_fn


def get_model_spec(env_id: str) -> ModelSpec:
    return env_info(env_id).model_spec


def env_dims(env_id: str) -> tuple[int, int]:
    """(obs_dim, act_dim) of an id or alias as registered, without building the env (one that declares none:
    from an instance of its class)."""
    info = env_info(env_id)
    if info.obs_dim and info.act_dim:
        return info.obs_dim, info.act_dim
    env = env_class(info.id)(**info.kwargs)
    try:
        return int(env.observation_space.shape[0]), int(env.action_space.shape[0])
    finally:
        env.close()


def env_class(env_id: str) -> type:
    """The env class named by the entry point (``module:Class``) of an id or alias."""
    module, _, name = env_info(env_id).entry_point.partition(":")
    return getattr(importlib.import_module(module), name)


def describe(env_id: str) -> dict[str, Any]:
    """A JSON-ready summary: id, alias, obs/act dims, step limit, confounder names and every split's sets."""
    info = env_info(env_id)
    cls = env_class(info.id)
    env = cls(**info.kwargs)
    try:
        obs_dim = int(env.observation_space.shape[0])
        act_dim = int(env.action_space.shape[0])
    finally:
        env.close()
    space = cls.space
    return {
        "id": info.id,
        "alias": info.alias,
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "max_episode_steps": info.max_episode_steps,
        "confounders": list(space.names),
        "splits": {
            split: {name: [float(v) for v in values] for name, values in sets.items()}
            for split, sets in space.splits.items()
        },
    }


def describe_all() -> list[dict[str, Any]]:
    """``describe`` of every registered env, in registration order."""
    return [describe(env_id) for env_id in ENVS]
