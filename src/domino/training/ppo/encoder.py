"""The frozen context encoder: a model-based run's world model read only through ``encode``, loaded from its run
directory (checked against the PPO env) or rebuilt from the copy a PPO checkpoint keeps."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import torch
from torch import nn

from domino import config as C
from domino.data.windows import History
from domino.envs import env_info
from domino.runs import RunDirError, load_checkpoint, load_run_config
from domino.training.build import make_trainer
from domino.training.ppo.config import PPOConfig
from domino.training.ppo.rundir import is_ppo_run


@dataclass
class FrozenEncoder:
    """A model-based run's world model used only for ``encode(History) -> [B, C]`` (no gradients, eval mode)."""

    world_model: nn.Module
    method: str
    iteration: int | None
    config: dict  # the model-based run's full config (domino.config.to_dict)

    def __post_init__(self) -> None:
        self.world_model.eval()
        for p in self.world_model.parameters():
            p.requires_grad_(False)

    @property
    def history(self) -> int:
        return int(self.world_model.history)

    @property
    def context_size(self) -> int:
        return int(self.world_model.context_size)

    @property
    def needs_confounders(self) -> bool:
        return bool(self.world_model.config.uses_true_confounders)

    @torch.no_grad()
    def __call__(self, history: History) -> torch.Tensor:
        return self.world_model.encode(history)


def _encoder_from_config(enc_cfg: dict, state: dict | None, device: str):
    """(trainer, RunConfig) of a model-based config dict, with ``state`` (a Trainer state_dict) loaded."""
    cfg = C.from_dict(enc_cfg)
    cfg.device = device
    trainer = make_trainer(cfg)
    if state is not None:
        current, saved = dataclasses.asdict(trainer.config), dict(state.get("config") or {})
        if set(saved) < set(current) and all(saved[k] == current[k] for k in saved):
            # a checkpoint written before ModelConfig gained fields (at their defaults here): same model
            state = {**state, "config": current}
        trainer.load_state_dict(state)
    return trainer, cfg


def _env_dims(env_id: str) -> tuple[int, int]:
    probe = gym.make(env_id)
    dims = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    return dims


def load_encoder(run_dir: str | Path, env_id: str, device: str = "cpu") -> FrozenEncoder:
    """The frozen encoder of a model-based run directory, checked against ``env_id`` (RunDirError, one line)."""
    run_dir = Path(run_dir)
    if is_ppo_run(run_dir):
        raise RunDirError(f"{str(run_dir)!r} is a PPO run, not a model-based run: --encoder takes a `domino train` run directory")
    cfg = load_run_config(run_dir)
    if C.is_baseline(cfg.method):
        raise RunDirError(f"{str(run_dir)!r} is a {cfg.method!r} reference-agent run: it has no encoder")
    target = env_info(env_id).id
    obs_dim, act_dim = _env_dims(target)
    if cfg.env != target:
        o, a = _env_dims(cfg.env)
        raise RunDirError(f"encoder run {str(run_dir)!r} was trained on {cfg.env} (obs {o}, act {a}), not on {target} "
                          f"(obs {obs_dim}, act {act_dim}); use an encoder trained on {target}")
    ckpt = load_checkpoint(run_dir)
    if ckpt is None:
        raise RunDirError(f"encoder run {str(run_dir)!r} has no checkpoint yet (no completed iteration)")
    try:
        trainer, _ = _encoder_from_config(C.to_dict(cfg), ckpt["trainer"], device)
    except (KeyError, ValueError, RuntimeError) as exc:
        raise RunDirError(f"cannot load the encoder of {str(run_dir)!r}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from exc
    wm = trainer.world_model
    if (wm.obs_dim, wm.act_dim) != (obs_dim, act_dim):
        raise RunDirError(f"encoder run {str(run_dir)!r} has obs {wm.obs_dim}, act {wm.act_dim}; {target} has obs "
                          f"{obs_dim}, act {act_dim}")
    if wm.context_size == 0:
        raise RunDirError(f"encoder run {str(run_dir)!r} is method {cfg.method!r}, which has no context; use a run of "
                          f"domino, mino, tmcl, cadm or oracle-context (or leave --encoder out for plain PPO)")
    return FrozenEncoder(wm, cfg.method, int(ckpt["iteration"]), C.to_dict(cfg))


def rebuild_encoder(cfg: PPOConfig, state: dict | None) -> FrozenEncoder | None:
    """A PPO run's frozen encoder: from the PPO checkpoint's copy (``state``) or, for a fresh run, its run directory."""
    if cfg.encoder_config is None:
        return None
    if state is None:
        enc = load_encoder(cfg.encoder, cfg.env, cfg.device)
        if enc.config != cfg.encoder_config:
            raise RunDirError(f"encoder run {cfg.encoder!r} changed since this PPO run's config was written; start a new run")
        return enc
    trainer, _ = _encoder_from_config(cfg.encoder_config, None, cfg.device)
    trainer.world_model.load_state_dict(state)
    return FrozenEncoder(trainer.world_model, cfg.encoder_method, cfg.encoder_iteration, cfg.encoder_config)
