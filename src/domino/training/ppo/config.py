"""The PPO run's config: its fields (``PPOConfig``), presets, ``--set`` overrides, validation, the dict of ``config.yaml``.

Values are coerced and type-checked by the model-based config's helpers (``domino.config.coerce`` /
``check_types`` / ``load_preset``), so ``domino train-ppo --set`` takes the same values as ``domino train --set``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

from domino import config as C
from domino.config import ConfigError
from domino.envs import env_info
from domino.presets import PPO_PRESET_DIR
from domino.training.rollout import SETTING_MODES

OBJECTIVES = ("clip", "adaptive_kl")
EVAL_SETTINGS = SETTING_MODES  # the valid eval.settings: domino.training.rollout.evaluation_settings's
DEVICES = C.DEVICES
CLASSIC_FAMILIES = ("CartPoleSwingUp", "Pendulum")  # appendix D.2: 0.5M steps; MuJoCo: 5M


@dataclass
class PPOEvalConfig:
    """Evaluation every ``every_steps`` env steps: every test setting (deterministic policy mean) + train split."""

    every_steps: int = 10_000  # appendix D.2 / release: every 10k steps
    episodes_per_setting: int = 10  # release: 10-20 test episodes per setting
    episode_length: int | str = 200  # steps; "env" = the env's step limit (200: the model-based paper protocol)
    train_episodes: int = 4  # train-split episodes (settings drawn once per run seed, as the model-based loop)
    settings: str = "corners"  # grid | corners | groups (domino.training.rollout.evaluation_settings)
    deterministic: bool = True  # act with the policy mean (the release sampled)


@dataclass
class PPOConfig:
    """Everything that defines a PPO run; ``config.yaml`` of a PPO run directory is this, resolved."""

    kind: str = "ppo"
    env: str = "domino/Pendulum-m-l-v0"
    method: str = "ppo"  # "ppo" (no context) or "ppo+<encoder method>", e.g. "ppo+domino"
    preset: str = "paper"
    seed: int = 0
    encoder: str | None = None  # model-based run directory whose encoder is used (frozen)
    encoder_method: str | None = None
    encoder_iteration: int | None = None  # the encoder run's last completed iteration when this run started
    encoder_config: dict | None = None  # the encoder run's full config (rebuilds the encoder without its directory)
    total_steps: int | str = "paper"  # env steps; "paper": 5M (MuJoCo), 0.5M (CartPole, Pendulum)
    num_envs: int = 10
    rollout_steps: int = 200  # per env per update
    episode_length: int | str = "env"  # training episodes' step limit
    epochs: int = 8
    minibatches: int = 4
    lr: float = 5e-4
    adam_eps: float = 1e-5
    anneal_lr: bool = True  # linearly to 0 over the run (release)
    clip: float = 0.2
    anneal_clip: bool = True  # linearly to 0 over the run (release)
    clip_value: bool = True  # value clipping (release)
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    max_grad_norm: float = 0.5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    norm_adv: bool = True  # per-minibatch advantage normalisation
    objective: str = "clip"  # "clip" (release) | "adaptive_kl" (Algorithm 2)
    kl_target: float = 0.01
    kl_alpha: float = 1.5
    kl_beta_high: float = 1.5
    kl_beta_low: float = 1.0 / 1.5
    kl_coef_init: float = 1.0  # λ at the start
    hidden: list = field(default_factory=lambda: [64, 64])
    log_std_init: float = 0.0
    norm_obs: bool = True  # running observation normalisation
    obs_clip: float = 10.0
    norm_reward: bool = False  # scale rewards by the running std of the discounted return (not in the release)
    reward_clip: float = 10.0
    bootstrap_truncated: bool = True  # time-limit ends: r += γ·V(s_final) (the release treated them as terminal)
    torch_threads: int = 1
    device: str = "cpu"
    eval: PPOEvalConfig = field(default_factory=PPOEvalConfig)

    # -- derived sizes ----------------------------------------------------------------------------
    @property
    def batch_size(self) -> int:
        return self.num_envs * self.rollout_steps

    @property
    def total_updates(self) -> int:
        return max(1, int(self.total_steps) // self.batch_size)

    @property
    def updates_per_iteration(self) -> int:
        return max(1, round(self.eval.every_steps / self.batch_size))

    @property
    def iterations(self) -> int:
        return math.ceil(self.total_updates / self.updates_per_iteration)


# ----------------------------------------------------------------------------------------------
# presets and overrides
# ----------------------------------------------------------------------------------------------
def load_ppo_preset(name: str) -> dict[str, Any]:
    """A PPO preset's dotted overrides (``src/domino/presets/ppo/<name>.yaml``)."""
    return C.load_preset(name, PPO_PRESET_DIR, "PPO preset")


NOT_SETTABLE = ("kind", "env", "method", "preset", "seed", "encoder", "encoder_method", "encoder_iteration", "encoder_config")


_SETTABLE = {f.name: str(f.type) for f in dataclasses.fields(PPOConfig) if f.name not in NOT_SETTABLE and f.name != "eval"}
_EVAL_KEYS = {f.name: str(f.type) for f in dataclasses.fields(PPOEvalConfig)}
# the settable keys, resolved and coerced by the model-based config's path (domino.config.group)
PPO_KEYS = C.Keys(_SETTABLE, {"eval": _EVAL_KEYS}, "PPO config", (*_SETTABLE, *(f"eval.{k}" for k in _EVAL_KEYS)))


def apply_override(cfg: PPOConfig, key: str, value: Any) -> None:
    """Set one dotted key (``lr``, ``eval.every_steps``) keeping the field's declared type: the key resolved and
    the value coerced as a ``domino train --set`` one (``domino.config.group`` with ``PPO_KEYS``)."""
    scalars, sections = C.group({key: value}, PPO_KEYS)
    for name, v in scalars.items():
        setattr(cfg, name, v)
    for name, v in sections["eval"].items():
        setattr(cfg.eval, name, v)


def resolve_total_steps(value: int | str, env_id: str) -> int:
    """``"paper"`` -> 5M steps (MuJoCo) or 0.5M (CartPole, Pendulum), appendix D.2; an int stays."""
    if value == "paper":
        family = env_info(env_id).id.removeprefix("domino/").split("-")[0]
        return 500_000 if family in CLASSIC_FAMILIES else 5_000_000
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"total_steps must be a positive integer or 'paper', got {value!r}")
    return int(value)


def steps_of(setting: int | str, env_id: str) -> int:
    """An episode-length setting in steps (``"env"``: the env's step limit)."""
    return env_info(env_id).max_episode_steps if setting == "env" else int(setting)


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------
def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def validate_ppo(cfg: PPOConfig) -> None:
    """Raise ConfigError for values that cannot run (wrong types first, each naming its key)."""
    C.check_types(cfg)
    C.check_seed(cfg.seed)
    if cfg.kind != "ppo":
        raise ConfigError(f"kind must be 'ppo', got {cfg.kind!r}")
    positive = {"total_steps": cfg.total_steps, "num_envs": cfg.num_envs, "rollout_steps": cfg.rollout_steps,
                "epochs": cfg.epochs, "minibatches": cfg.minibatches, "torch_threads": cfg.torch_threads,
                "eval.every_steps": cfg.eval.every_steps, "eval.episodes_per_setting": cfg.eval.episodes_per_setting}
    for key, value in positive.items():
        if not _is_count(value):
            raise ConfigError(f"{key} must be an integer >= 1, got {value!r}")
    if cfg.eval.train_episodes < 0:
        raise ConfigError(f"eval.train_episodes must be >= 0, got {cfg.eval.train_episodes}")
    if cfg.minibatches > cfg.batch_size:
        raise ConfigError(f"minibatches ({cfg.minibatches}) must be <= num_envs * rollout_steps ({cfg.batch_size})")
    if cfg.total_steps < cfg.batch_size:
        raise ConfigError(f"total_steps ({cfg.total_steps}) must be >= one update's num_envs * rollout_steps ({cfg.batch_size})")
    for key, value, valid in (("objective", cfg.objective, OBJECTIVES), ("eval.settings", cfg.eval.settings, EVAL_SETTINGS)):
        if value not in valid:
            raise ConfigError(f"{key} must be one of {', '.join(valid)}, got {value!r}")
    if cfg.device not in DEVICES:
        raise ConfigError(f"device must be cpu or cuda, got {cfg.device!r}")
    _validate_numbers(cfg)
    if not cfg.hidden or not all(_is_count(h) for h in cfg.hidden):
        raise ConfigError(f"hidden must be a non-empty list of positive integers, got {cfg.hidden!r}")
    for key, value in (("episode_length", cfg.episode_length), ("eval.episode_length", cfg.eval.episode_length)):
        if not (_is_count(value) or value == "env"):
            raise ConfigError(f"{key} must be a positive integer or 'env', got {value!r}")


def _validate_numbers(cfg: PPOConfig) -> None:
    """The ranges of the float hyperparameters."""
    for key in ("lr", "adam_eps", "kl_target", "obs_clip", "reward_clip"):
        if not getattr(cfg, key) > 0:
            raise ConfigError(f"{key} must be > 0, got {getattr(cfg, key)}")
    for key in ("clip", "vf_coef", "ent_coef", "max_grad_norm", "kl_coef_init"):
        if not getattr(cfg, key) >= 0:
            raise ConfigError(f"{key} must be >= 0, got {getattr(cfg, key)}")
    for key in ("gamma", "gae_lambda"):
        if not 0.0 <= getattr(cfg, key) <= 1.0:
            raise ConfigError(f"{key} must be in [0, 1], got {getattr(cfg, key)}")
    if not cfg.kl_alpha > 1.0 or not cfg.kl_beta_high >= 1.0 or not 0.0 < cfg.kl_beta_low <= 1.0:
        raise ConfigError(f"need kl_alpha > 1, kl_beta_high >= 1 and 0 < kl_beta_low <= 1, got "
                          f"{cfg.kl_alpha}, {cfg.kl_beta_high}, {cfg.kl_beta_low}")


# ----------------------------------------------------------------------------------------------
# to and from config.yaml
# ----------------------------------------------------------------------------------------------
def ppo_to_dict(cfg: PPOConfig) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def ppo_from_dict(data: Mapping[str, Any]) -> PPOConfig:
    """Inverse of ``ppo_to_dict`` (for ``config.yaml``); unknown keys are an error."""
    data = dict(data)
    try:
        cfg = PPOConfig(**{**data, "eval": PPOEvalConfig(**(data.pop("eval", None) or {}))})
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"invalid PPO config: {exc}") from exc
    validate_ppo(cfg)
    return cfg
