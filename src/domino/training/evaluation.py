"""Evaluation of a model-based agent: the protocol the loop runs after an iteration, a run directory's checkpoint.

``evaluate_protocol``: every test setting × ``eval.episodes_per_setting`` (``evaluate_test_split``) plus
``eval.train_episodes`` train-split settings drawn once per run seed (``evaluate_train_split``); ``evaluate_run``: a
run directory's last checkpoint on one split, with the planner's and evaluation's values open to ``--set``;
``plan_check``: imagined vs real return along the plans.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from domino import config as C
from domino.data import Episode, TrajectoryStore
from domino.envs import env_info
from domino.envs.confounders import draw
from domino.envs.registry import env_class
from domino.runs import CHECKPOINT, RunDirError, derive_seed, load_checkpoint, load_run_config
from domino.training import instruments, ppo
from domino.training.build import load_trainer_state, make_agent, make_trainer
from domino.training.rollout import RolloutStats, evaluation_settings, make_envs, rollout, setting_key


@dataclass
class EvalResult:
    mean_return: float
    by_setting: dict[str, float]
    episodes: list[Episode]
    steps: int
    plan_ms_per_step: float


def evaluate_agent(cfg: C.RunConfig, trainer, split: str, episodes_per_setting: int, seed: int,
                   settings: list[dict] | None = None, on_step: Callable[[int], None] | None = None,
                   envs_cache: dict | None = None) -> EvalResult:
    """Return per setting: every setting of ``split`` × ``episodes_per_setting``, all planned in one batch."""
    steps = C.episode_length(cfg.eval.episode_length, cfg.env)
    settings = settings if settings is not None else evaluation_settings(cfg.env, split, cfg.eval.settings)
    fixed = [s for s in settings for _ in range(episodes_per_setting)]
    key = (split, steps, tuple(tuple(sorted(f.items())) for f in fixed))  # envs are pinned to their settings
    envs = (envs_cache or {}).get(key) or make_envs(cfg.env, split, len(fixed), steps, fixed)
    if envs_cache is not None:
        envs_cache[key] = envs
    agent = make_agent(cfg, trainer, len(envs), seed, envs=envs)
    stats = RolloutStats()
    eps = rollout(envs, agent, steps, [derive_seed(seed, i) for i in range(len(envs))], stats, on_step)
    by: dict[str, list[float]] = {}
    for setting, ep in zip(fixed, eps):  # pinned settings: the episode's env_key; groups: e.g. mass=low,length=high
        pinned = not any(isinstance(v, (tuple, list)) for v in setting.values())
        by.setdefault(ep.env_key if pinned else setting_key(cfg.env, setting, split), []).append(float(ep.rew.sum()))
    by_setting = {k: float(np.mean(v)) for k, v in by.items()}
    return EvalResult(float(np.mean([ep.rew.sum() for ep in eps])), by_setting, eps, stats.steps,
                      stats.plan_ms_per_step)


@dataclass
class Evaluated:
    """One evaluation of the protocol: test split (every setting), train split (fixed random draws)."""

    test: EvalResult
    train: EvalResult | None
    pred_error_test: float | None

    def record(self, default_train_return: float | None = None) -> dict[str, Any]:
        """The metrics keys of one iteration's evaluation."""
        return {
            "train_return": self.train.mean_return if self.train else default_train_return,
            "train_return_by_setting": self.train.by_setting if self.train else {},
            "test_return": self.test.mean_return,
            "test_return_by_setting": self.test.by_setting,
            "pred_error_test": self.pred_error_test,
            "eval_plan_ms_per_step": round(self.test.plan_ms_per_step, 3),
        }


def eval_steps(cfg: C.RunConfig, num_test_settings: int) -> int:
    """Env steps of one evaluation (for progress bars)."""
    episodes = num_test_settings * cfg.eval.episodes_per_setting + cfg.eval.train_episodes
    return episodes * C.episode_length(cfg.eval.episode_length, cfg.env)


def evaluate_protocol(cfg: C.RunConfig, trainer, it: int, test_settings: list[dict], envs_cache: dict | None = None,
                      on_step: Callable[..., None] | None = None) -> Evaluated:
    """The evaluation after iteration ``it``: ``evaluate_test_split`` then ``evaluate_train_split``, and the model's
    one-step error on the test episodes."""
    test = evaluate_test_split(cfg, trainer, it, test_settings, envs_cache, on_step)
    train_eval = evaluate_train_split(cfg, trainer, it, on_step)
    pred_error = None if trainer is None else trainer.one_step_error(TrajectoryStore(test.episodes))
    return Evaluated(test, train_eval, pred_error)


def evaluate_test_split(cfg: C.RunConfig, trainer, it: int, test_settings: list[dict], envs_cache: dict | None = None,
                        on_step: Callable[[int], None] | None = None) -> EvalResult:
    """Every test setting × ``eval.episodes_per_setting``, reset seeds varying with ``it``; ``on_step`` counts env steps."""
    advance = on_step or (lambda n: None)
    per = len(test_settings) * cfg.eval.episodes_per_setting
    return evaluate_agent(cfg, trainer, "test", cfg.eval.episodes_per_setting, derive_seed(cfg.seed, it, 3),
                          test_settings, on_step=lambda n: advance(n * per), envs_cache=envs_cache)


def evaluate_train_split(cfg: C.RunConfig, trainer, it: int,
                         on_step: Callable[[int], None] | None = None) -> EvalResult | None:
    """``eval.train_episodes`` train-split settings drawn once per run seed (the same settings at every iteration and
    for the oracle/random rows, so train-split returns compare per setting); None when there are none."""
    n_train = cfg.eval.train_episodes
    if not n_train:
        return None
    advance = on_step or (lambda n: None)
    settings = random_train_settings(cfg, n_train, derive_seed(cfg.seed, 4))
    return evaluate_agent(cfg, trainer, "train", 1, derive_seed(cfg.seed, it, 5), settings,
                          on_step=lambda n: advance(n * n_train))


def random_train_settings(cfg: C.RunConfig, count: int, seed: int) -> list[dict]:
    """``count`` confounder draws from the train split (the train-split evaluation episodes)."""
    sets = env_class(cfg.env).space.resolve("train")
    rng = np.random.default_rng(seed)
    return [draw(sets, rng) for _ in range(count)]


def plan_check(cfg: C.RunConfig, trainer, episodes: list[Episode], seed: int, time_limit: int) -> dict[str, Any]:
    """``instruments.plan_check`` of the loop's MPC agent on the trainer's model (a fresh agent seeded ``seed``)."""
    agent = make_agent(cfg, trainer, len(episodes), seed)
    return instruments.plan_check(agent, episodes, time_limit, env_info(cfg.env).reward_dims)


EVAL_OVERRIDABLE = ("planner.", "eval.", "torch_threads", "device")  # what a checkpoint leaves open at evaluation


def evaluate_run(run_dir: str | Path, split: str = "test", episodes: int | None = None, seed: int = 12345,
                 progress: bool = False, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate a run directory's last checkpoint on ``split`` (every setting); a JSON-able summary.

    ``overrides``: ``planner.*`` / ``eval.*`` values (``{"planner.horizon": 30}``) to plan with the trained model
    under another planner budget; the model, method and env are the checkpoint's (ConfigError otherwise)."""
    run_dir = Path(run_dir)
    if ppo.is_ppo_run(run_dir):  # `kind: ppo` in config.yaml: a `domino train-ppo` run
        if overrides:
            raise C.ConfigError("--set applies to model-based runs only (a PPO policy has no planner)")
        return ppo.evaluate_ppo_run(run_dir, split, episodes, seed, progress)
    cfg = _with_overrides(load_run_config(run_dir), overrides or {})
    if split not in ("test", "train"):
        raise RunDirError(f"unknown split {split!r}; valid splits: test, train")
    C.check_device(cfg.device)
    torch.set_num_threads(cfg.torch_threads)
    if C.is_baseline(cfg.method):  # oracle / random: no model to load
        trainer, iteration = None, 0
    else:
        ckpt = load_checkpoint(run_dir)
        if ckpt is None:
            raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
        trainer = make_trainer(cfg)
        load_trainer_state(trainer, ckpt, run_dir / CHECKPOINT)
        iteration = ckpt["iteration"]
    n = episodes if episodes is not None else cfg.eval.episodes_per_setting
    if n < 1:
        raise RunDirError(f"--episodes must be >= 1, got {n}")
    result = evaluate_agent(cfg, trainer, split, n, seed)
    return {
        "run_dir": str(run_dir), "env": cfg.env, "method": cfg.method, "iteration": iteration,
        "split": split, "episodes_per_setting": n, "overrides": dict(overrides or {}), "mean_return": result.mean_return,
        "return_by_setting": result.by_setting,
        "pred_error": None if trainer is None else trainer.one_step_error(TrajectoryStore(result.episodes)),
        "instruments": None if trainer is None else plan_check(cfg, trainer, result.episodes, seed,
                                                                C.episode_length(cfg.eval.episode_length, cfg.env)),
    }


def _with_overrides(cfg: C.RunConfig, overrides: Mapping[str, Any]) -> C.RunConfig:
    """``cfg`` with planner/eval values replaced, validated like a fresh config (``C.from_dict``)."""
    closed = [k for k in overrides if not k.startswith(EVAL_OVERRIDABLE)]
    if closed:
        raise C.ConfigError(f"cannot override {', '.join(closed)} at evaluation: the checkpoint fixes the model, "
                            f"method and env; planner.*, eval.*, torch_threads and device can be set")
    data = C.to_dict(cfg)
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if name:
            data[section] = {**data[section], name: value}
        else:
            data[key] = value
    return C.from_dict(data)
