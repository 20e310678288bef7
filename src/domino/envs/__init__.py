"""The multi-confounded environment suite; importing it registers ``domino/*-v0`` with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from domino.envs import classic, locomotion  # noqa: F401  (each adds its EnvInfo rows)
from domino.envs.confounders import ConfounderError, ConfounderSpace, environment_key
from domino.envs.registry import (
    ENVS,
    EnvInfo,
    ModelSpec,
    UnknownEnvError,
    describe,
    describe_all,
    env_dims,
    env_info,
    get_model_spec,
    get_reward_fn,
    get_termination_fn,
)

for _info in ENVS.values():
    if _info.id not in gym.registry:
        gym.register(
            id=_info.id,
            entry_point=_info.entry_point,
            max_episode_steps=_info.max_episode_steps,
            kwargs=dict(_info.kwargs),
            disable_env_checker=True,
        )

ENV_IDS: tuple[str, ...] = tuple(ENVS)


def make(env_id: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` that also accepts aliases (``pendulum-m-l``)."""
    return gym.make(env_info(env_id).id, **kwargs)


__all__ = [
    "ENV_IDS", "ENVS", "ConfounderError", "ConfounderSpace", "EnvInfo", "ModelSpec",
    "UnknownEnvError", "env_dims", "env_info", "environment_key", "get_model_spec", "get_reward_fn",
    "get_termination_fn", "make", "describe", "describe_all",
]
