"""The agents and trainers a run's config builds (both loops and the evaluation of a run use them)."""

from __future__ import annotations

import os
from typing import Sequence

import gymnasium as gym

from domino import config as C
from domino.envs import env_dims, get_model_spec, get_reward_fn, get_termination_fn
from domino.envs.registry import env_class
from domino.planning import MPCAgent, RandomAgent
from domino.planning.oracle import OracleAgent
from domino.runs import RunDirError
from domino.training.trainer import Trainer
from domino.utils import seed_everything


def make_trainer(cfg: C.RunConfig):
    """A fresh Trainer for ``cfg`` (its ModelConfig; weights initialised from ``cfg.seed``)."""
    obs_dim, act_dim = env_dims(cfg.env)  # as registered: no env is built
    seed_everything(cfg.seed)
    return Trainer(cfg.model, obs_dim, act_dim, get_model_spec(cfg.env), seed=cfg.seed, device=cfg.device,
                   num_confounders=len(env_class(cfg.env).space.names))


def make_agent(cfg: C.RunConfig, trainer, num_envs: int, seed: int, random: bool = False,
               envs: Sequence[gym.Env] | None = None):
    """CEM-MPC agent on the trainer's world model, the uniform random agent (``random`` or method
    ``random``), or for method ``oracle`` CEM on the true dynamics of ``envs`` (needs them; no trainer)."""
    if cfg.method == "oracle":
        if envs is None or len(envs) != num_envs:
            raise ValueError("the oracle agent plans on the envs it acts in: pass envs")
        return OracleAgent(envs, cfg.planner.optimizer, seed=seed, threads=cfg.torch_threads)
    if trainer is not None:
        act_dim = trainer.world_model.act_dim
    else:  # a model-free agent: the dims of the envs it acts in (as registered when none are given)
        act_dim = envs[0].action_space.shape[0] if envs else env_dims(cfg.env)[1]
    if random or cfg.method == "random":
        return RandomAgent(act_dim=act_dim, num_envs=num_envs, seed=seed)
    return MPCAgent.from_config(trainer.world_model, get_reward_fn(cfg.env), get_termination_fn(cfg.env),
                                cfg.planner, num_envs=num_envs, act_dim=act_dim, seed=seed)


def load_trainer_state(trainer, ckpt: dict, path: os.PathLike | str) -> None:
    """The checkpoint's trainer state into ``trainer``; RunDirError for a checkpoint of another kind or config."""
    if ckpt.get("kind") == "ppo" or not isinstance(ckpt.get("trainer"), dict) or "num_episodes" not in ckpt:
        raise RunDirError(f"{path} is not a model-based checkpoint (made by another command); rerun with --restart "
                          f"to start over")
    try:
        trainer.load_state_dict(ckpt["trainer"])
    except Exception as exc:  # noqa: BLE001  (shapes, keys: a checkpoint of another run)
        raise RunDirError(f"checkpoint {path} does not fit this run's config (its state does not load into this "
                          f"{trainer.config.method} model, {type(exc).__name__}); it belongs to another run: rerun "
                          f"with --restart to start over") from exc
