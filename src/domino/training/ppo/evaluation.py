"""Evaluation: the protocol's test settings and train-split draws after each iteration (``Evaluator``), and
``domino evaluate`` of a PPO run directory's last checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from domino import config as C
from domino.envs.confounders import draw, environment_key
from domino.envs.registry import env_class
from domino.runs import RunDirError
from domino.runs import derive_seed as _seed
from domino.training.ppo.config import PPOConfig, steps_of
from domino.training.ppo.encoder import rebuild_encoder
from domino.training.ppo.learner import PPOLearner
from domino.training.ppo.rundir import load_ppo_checkpoint, load_ppo_config
from domino.training.ppo.runner import evaluate_policy
from domino.training.rollout import evaluation_settings, make_envs, setting_key


def random_train_settings(env_id: str, count: int, seed: int) -> list[dict]:
    """``count`` train-split confounder draws (the same formula and seed as the model-based loop's)."""
    sets = env_class(env_id).space.resolve("train")
    rng = np.random.default_rng(seed)
    return [draw(sets, rng) for _ in range(count)]


def by_setting(env_id: str, fixed: list[dict], returns: list[float], split: str) -> dict[str, float]:
    """Mean return per setting: keyed by ``env_key`` (pinned values) or the group labels (``groups`` settings)."""
    by: dict[str, list[float]] = {}
    for setting, r in zip(fixed, returns):
        pinned = not any(isinstance(v, (tuple, list)) for v in setting.values())
        by.setdefault(environment_key(setting) if pinned else setting_key(env_id, setting, split), []).append(r)
    return {k: float(np.mean(v)) for k, v in by.items()}


class Evaluator:
    """The protocol's eval envs (built once): every test setting × episodes, and the train-split draws."""

    def __init__(self, cfg: PPOConfig) -> None:
        self.cfg = cfg
        self.steps = steps_of(cfg.eval.episode_length, cfg.env)
        self.test_settings = evaluation_settings(cfg.env, "test", cfg.eval.settings)
        self.test_fixed = [s for s in self.test_settings for _ in range(cfg.eval.episodes_per_setting)]
        self.test_envs = make_envs(cfg.env, "test", len(self.test_fixed), self.steps, self.test_fixed)
        self.train_fixed = random_train_settings(cfg.env, cfg.eval.train_episodes, _seed(cfg.seed, 4))
        self.train_envs = make_envs(cfg.env, "train", len(self.train_fixed), self.steps, self.train_fixed) if self.train_fixed else []

    def run(self, learner: PPOLearner, it: int) -> dict[str, Any]:
        """Evaluate after iteration ``it`` (reset seeds from (seed, it), as the model-based loop's)."""
        det = self.cfg.eval.deterministic
        out: dict[str, Any] = {}
        for name, fixed, envs, purpose in (("test", self.test_fixed, self.test_envs, 3), ("train", self.train_fixed, self.train_envs, 5)):
            if not envs:
                out[f"{name}_return"], out[f"{name}_return_by_setting"] = None, {}
                continue
            base = _seed(self.cfg.seed, it, purpose)
            gen = torch.Generator(device=learner.device).manual_seed(_seed(base, 7))
            returns = evaluate_policy(learner, envs, [_seed(base, i) for i in range(len(envs))], self.steps, det, gen)
            out[f"{name}_return"] = float(np.mean(returns))
            out[f"{name}_return_by_setting"] = by_setting(self.cfg.env, fixed, returns, name)
        return out

    def close(self) -> None:
        for env in [*self.test_envs, *self.train_envs]:
            env.close()


def evaluate_ppo_run(run_dir: str | Path, split: str = "test", episodes: int | None = None, seed: int = 12345,
                     progress: bool = False) -> dict[str, Any]:
    """``domino evaluate`` for a PPO run: its last checkpoint on ``split`` (every setting); the same keys as
    ``domino.training.evaluation.evaluate_run`` (``pred_error`` is None: there is no world model)."""
    run_dir = Path(run_dir)
    cfg = load_ppo_config(run_dir)
    if split not in ("test", "train"):
        raise RunDirError(f"unknown split {split!r}; valid splits: test, train")
    ckpt = load_ppo_checkpoint(run_dir)
    if ckpt is None:
        raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
    n = episodes if episodes is not None else cfg.eval.episodes_per_setting
    if n < 1:
        raise RunDirError(f"--episodes must be >= 1, got {n}")
    C.check_device(cfg.device)
    torch.set_num_threads(cfg.torch_threads)
    encoder = rebuild_encoder(cfg, ckpt.get("encoder"))
    steps = steps_of(cfg.eval.episode_length, cfg.env)
    fixed = [s for s in evaluation_settings(cfg.env, split, cfg.eval.settings) for _ in range(n)]
    envs = make_envs(cfg.env, split, len(fixed), steps, fixed)
    space = envs[0].action_space
    learner = PPOLearner(cfg, envs[0].observation_space.shape[0], space.shape[0], encoder, space.low, space.high)
    learner.load_state_dict(ckpt["learner"])
    gen = torch.Generator(device=learner.device).manual_seed(_seed(seed, 7))
    returns = evaluate_policy(learner, envs, [_seed(seed, i) for i in range(len(envs))], steps, cfg.eval.deterministic, gen)
    for env in envs:
        env.close()
    return {"run_dir": str(run_dir), "env": cfg.env, "method": cfg.method, "iteration": int(ckpt["iteration"]),
            "split": split, "episodes_per_setting": n, "mean_return": float(np.mean(returns)),
            "return_by_setting": by_setting(cfg.env, fixed, returns, split), "pred_error": None}
