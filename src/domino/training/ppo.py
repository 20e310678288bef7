"""PPO with a frozen, pretrained context encoder (Algorithm 2, appendix D.2); resumable run directories.

π(a | s, c_1..c_N) and V(s, c_1..c_N) are separate 2×64 tanh MLPs (orthogonal init, state-independent
log-std) on ``normalised obs ‖ context``. The context comes from each env's last ``history`` real (Δs, a)
pairs before the current step (zero-filled at reset, newest last, as :class:`~domino.planning.MPCAgent`
keeps them), through the encoder of a model-based run directory (``--encoder RUN_DIR``), frozen and
outside the autograd graph; it is not normalised (release). Without an encoder: plain PPO.

Objectives (``objective``): ``clip`` (the released PPO+CaDM code: clipped surrogate, value clipping, lr and
clip range annealed linearly to 0, no KL term) and ``adaptive_kl`` (Algorithm 2: surrogate − λ·KL[π_old‖π],
λ ← αλ when KL > β_high·KL_target, λ ← λ/α when KL < β_low·KL_target, once per update; the appendix gives
no α, β or KL_target, so these are the PPO paper's: α = 1.5, β_high = 1.5, β_low = 1/1.5, KL_target 0.01).

Actions: an unbounded Gaussian sample; the env gets it clipped to the action box; the log-probability is
that of the unclipped sample (release).

Run directory (same contract as ``domino train``): ``config.yaml`` (``kind: ppo``, every value needed to
rebuild the run, including the encoder's full model-based config), ``metrics.jsonl`` (one line per
*iteration* = the updates between two evaluations, ``eval.every_steps`` env steps), ``checkpoint.pt``
(policy, value, optimiser, observation/reward normalisers, λ, counters, the frozen encoder's weights).
Every iteration starts from freshly reset envs seeded from (seed, iteration) and reseeds every RNG it uses,
so a run killed and resumed at an iteration boundary equals an uninterrupted one. An episode still running
at an iteration's end is cut there (bootstrapped with V, like a time-limit truncation); the presets make an
iteration's steps per env a multiple of the episode length, so nothing is cut.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch
import yaml
from torch import nn

from domino import config as C
from domino.config import ConfigError, parse_overrides  # noqa: F401  (parse_overrides: the --set parser of train-ppo)
from domino import runs
from domino.runs import CHECKPOINT, CONFIG, METRICS, RunDirError, load_checkpoint  # noqa: F401  (the run-directory contract)
from domino.runs import derive_seed as _seed
from domino.utils import append_jsonl, atomic_torch_save, seed_everything

PRESET_DIR = Path(__file__).resolve().parent.parent / "presets" / "ppo"
OBJECTIVES = ("clip", "adaptive_kl")
CLASSIC_FAMILIES = ("CartPoleSwingUp", "Pendulum")  # appendix D.2: 0.5M steps; MuJoCo: 5M


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------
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


def list_ppo_presets() -> list[str]:
    return C.list_presets(PRESET_DIR)


def load_ppo_preset(name: str) -> dict[str, Any]:
    """A PPO preset's dotted overrides (``src/domino/presets/ppo/<name>.yaml``)."""
    return C.load_preset(name, PRESET_DIR, "PPO preset")


_NOT_SETTABLE = ("kind", "env", "method", "preset", "seed", "encoder", "encoder_method", "encoder_iteration", "encoder_config")


def _apply(cfg: PPOConfig, key: str, value: Any) -> None:
    """Set one dotted key (``lr``, ``eval.every_steps``) keeping the field's declared type."""
    section, _, name = key.partition(".")
    target, attr = (cfg.eval, name) if section == "eval" and name else (cfg, key)
    fields_ = {f.name: f for f in dataclasses.fields(target)}
    if attr not in fields_ or attr in _NOT_SETTABLE or attr == "eval" or "." in attr:
        valid = [f for f in fields_ if f not in _NOT_SETTABLE and f != "eval"] + ([] if target is cfg.eval else
                                                                                 [f"eval.{f.name}" for f in dataclasses.fields(PPOEvalConfig)])
        raise ConfigError(f"unknown PPO config key {key!r}; valid keys: {', '.join(valid)}")
    setattr(target, attr, C.coerce(key, str(fields_[attr].type), value))


def resolve_total_steps(value: int | str, env_id: str) -> int:
    """``"paper"`` -> 5M steps (MuJoCo) or 0.5M (CartPole, Pendulum), appendix D.2; an int stays."""
    from domino.envs import env_info

    if value == "paper":
        family = env_info(env_id).id.removeprefix("domino/").split("-")[0]
        return 500_000 if family in CLASSIC_FAMILIES else 5_000_000
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"total_steps must be a positive integer or 'paper', got {value!r}")
    return int(value)


def build_ppo_config(env: str, preset: str = "paper", seed: int = 0, overrides: Mapping[str, Any] | None = None,
                     encoder: str | Path | None = None, steps: int | None = None) -> PPOConfig:
    """Defaults <- PPO preset <- ``--set`` overrides (<- ``--steps``), env-dependent values resolved, validated.

    ``encoder``: a model-based run directory (checked here: it must exist, have a context and match the env).
    """
    from domino.envs import env_info

    C.check_seed(seed)
    info = env_info(env)
    cfg = PPOConfig(env=info.id, preset=preset, seed=seed)
    for key, value in {**load_ppo_preset(preset), **(overrides or {})}.items():
        _apply(cfg, key, value)
    if steps is not None:
        _apply(cfg, "total_steps", int(steps))
    cfg.total_steps = resolve_total_steps(cfg.total_steps, cfg.env)
    if encoder is not None:
        loaded = load_encoder(encoder, cfg.env, cfg.device)
        cfg.encoder = str(Path(encoder).resolve())
        cfg.encoder_method, cfg.encoder_iteration = loaded.method, loaded.iteration
        cfg.encoder_config = loaded.config
        cfg.method = f"ppo+{loaded.method}"
    validate_ppo(cfg)
    C.check_device(cfg.device)
    return cfg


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
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{key} must be an integer >= 1, got {value!r}")
    if cfg.eval.train_episodes < 0:
        raise ConfigError(f"eval.train_episodes must be >= 0, got {cfg.eval.train_episodes}")
    if cfg.minibatches > cfg.batch_size:
        raise ConfigError(f"minibatches ({cfg.minibatches}) must be <= num_envs * rollout_steps ({cfg.batch_size})")
    if cfg.total_steps < cfg.batch_size:
        raise ConfigError(f"total_steps ({cfg.total_steps}) must be >= one update's num_envs * rollout_steps ({cfg.batch_size})")
    if cfg.objective not in OBJECTIVES:
        raise ConfigError(f"objective must be one of {', '.join(OBJECTIVES)}, got {cfg.objective!r}")
    if cfg.eval.settings not in ("grid", "corners", "groups"):
        raise ConfigError(f"eval.settings must be one of grid, corners, groups, got {cfg.eval.settings!r}")
    if cfg.device not in ("cpu", "cuda"):
        raise ConfigError(f"device must be cpu or cuda, got {cfg.device!r}")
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
    if not cfg.hidden or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in cfg.hidden):
        raise ConfigError(f"hidden must be a non-empty list of positive integers, got {cfg.hidden!r}")
    for key, value in (("episode_length", cfg.episode_length), ("eval.episode_length", cfg.eval.episode_length)):
        if not ((isinstance(value, int) and not isinstance(value, bool) and value >= 1) or value == "env"):
            raise ConfigError(f"{key} must be a positive integer or 'env', got {value!r}")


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


def steps_of(setting: int | str, env_id: str) -> int:
    from domino.envs import env_info

    return env_info(env_id).max_episode_steps if setting == "env" else int(setting)


# ----------------------------------------------------------------------------------------------
# the frozen encoder and the online history windows
# ----------------------------------------------------------------------------------------------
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
    def __call__(self, history) -> torch.Tensor:
        return self.world_model.encode(history)


def _encoder_from_config(enc_cfg: dict, state: dict | None, device: str):
    """(trainer, RunConfig) of a model-based config dict, with ``state`` (a Trainer state_dict) loaded."""
    from domino.training.loop import make_trainer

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


def load_encoder(run_dir: str | Path, env_id: str, device: str = "cpu") -> FrozenEncoder:
    """The frozen encoder of a model-based run directory, checked against ``env_id`` (RunDirError, one line)."""
    from domino.envs import env_info
    from domino.runs import load_run_config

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


def _env_dims(env_id: str) -> tuple[int, int]:
    import gymnasium as gym

    import domino.envs  # noqa: F401  (registers the envs)

    probe = gym.make(env_id)
    dims = probe.observation_space.shape[0], probe.action_space.shape[0]
    probe.close()
    return dims


class ContextTracker:
    """Per-env history windows of (Δs, a) [B, Hp, .], newest last, zero-filled at reset; contexts from the encoder."""

    def __init__(self, encoder: FrozenEncoder, num_envs: int, obs_dim: int, act_dim: int, device: torch.device) -> None:
        self.encoder, self.device = encoder, device
        hp = encoder.history
        self.delta = torch.zeros(num_envs, hp, obs_dim, device=device)
        self.act = torch.zeros(num_envs, hp, act_dim, device=device)
        self.mask = torch.zeros(num_envs, hp, device=device)
        self.conf: torch.Tensor | None = None  # [B, k] true confounders (oracle-context only)

    def reset(self, index: int, confounders: Mapping[str, float] | None) -> None:
        """Forget env ``index``'s history; record its new episode's confounders (from the reset info)."""
        self.delta[index], self.act[index], self.mask[index] = 0.0, 0.0, 0.0
        if self.encoder.needs_confounders:
            from domino.data.store import confounder_vector

            if not confounders:
                raise ValueError("an oracle-context encoder needs the env's confounders in its reset info")
            vec = torch.as_tensor(confounder_vector(dict(confounders)), device=self.device)
            if self.conf is None:
                self.conf = torch.zeros(self.mask.shape[0], vec.shape[0], device=self.device)
            self.conf[index] = vec

    def push(self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> None:
        """Append one real transition per env: raw obs [B, o], the applied action [B, a], raw next obs [B, o]."""
        if self.mask.shape[1] == 0:
            return
        self.delta = torch.cat([self.delta[:, 1:], (next_obs - obs).unsqueeze(1)], dim=1)
        self.act = torch.cat([self.act[:, 1:], act.unsqueeze(1)], dim=1)
        self.mask = torch.cat([self.mask[:, 1:], torch.ones_like(self.mask[:, :1])], dim=1)

    def context(self) -> torch.Tensor:
        """[B, C]: the encoder on the current windows (no gradient)."""
        from domino.data.windows import History

        return self.encoder(History(self.delta, self.act, self.mask, self.conf))


# ----------------------------------------------------------------------------------------------
# networks, normalisers, the update
# ----------------------------------------------------------------------------------------------
class RunningMeanStd:
    """Running mean/variance over batches (parallel Welford; count starts at 1e-4 like baselines/SB3)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        b_mean, b_var, n = x.mean(0), x.var(0), x.shape[0]
        delta, total = b_mean - self.mean, self.count + n
        m2 = self.var * self.count + b_var * n + delta ** 2 * self.count * n / total
        self.mean, self.var, self.count = self.mean + delta * n / total, m2 / total, total

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = np.array(state["mean"]), np.array(state["var"]), float(state["count"])


class ActorCritic(nn.Module):
    """Two separate MLPs, the policy mean and the value, 2×64 tanh by default, orthogonal init (√2 hidden, 0.01
    policy out, 1 value out, zero biases), and a state-independent log-std.

    The two networks share no weights, but run as one batched computation: layer l's weights are stacked
    ``[2, d_in, d_out]`` (index 0 = policy, 1 = value) and applied with ``baddbmm``, so a forward pass is 3 kernels
    instead of 6 Linear modules (small-batch acting is per-call overhead bound). Value outputs past the first
    column are zero and unused (their gradient is 0).
    """

    def __init__(self, in_dim: int, act_dim: int, hidden: Sequence[int], log_std_init: float = 0.0) -> None:
        super().__init__()
        self.in_dim, self.act_dim = int(in_dim), int(act_dim)
        sizes = [self.in_dim, *[int(h) for h in hidden]]
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        for d_in, d_out in zip(sizes[:-1], sizes[1:]):
            self.weights.append(nn.Parameter(torch.stack([self._orthogonal(d_in, d_out, math.sqrt(2.0)) for _ in range(2)])))
            self.biases.append(nn.Parameter(torch.zeros(2, 1, d_out)))
        out = torch.zeros(2, sizes[-1], max(self.act_dim, 1))
        out[0, :, : self.act_dim] = self._orthogonal(sizes[-1], self.act_dim, 0.01)
        out[1, :, :1] = self._orthogonal(sizes[-1], 1, 1.0)
        self.weights.append(nn.Parameter(out))
        self.biases.append(nn.Parameter(torch.zeros(2, 1, out.shape[-1])))
        self.log_std = nn.Parameter(torch.full((self.act_dim,), float(log_std_init)))

    @staticmethod
    def _orthogonal(d_in: int, d_out: int, gain: float) -> torch.Tensor:
        w = torch.empty(d_out, d_in)  # nn.Linear's layout, so the init equals orthogonal_ on a Linear weight
        nn.init.orthogonal_(w, gain=gain)
        return w.t().contiguous()  # [d_in, d_out]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [N, in] -> (policy mean [N, a], value [N])."""
        h = x.unsqueeze(0).expand(2, *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.tanh(h)
        return h[0, :, : self.act_dim], h[1, :, 0]

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        return self(x)[0]

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self(x)[1]


_LOG_2PI = math.log(2.0 * math.pi)


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Σ_dims log N(x; mean, exp(log_std)²): [..., a] -> [...]."""
    return (-0.5 * ((x - mean) / log_std.exp()).square() - log_std - 0.5 * _LOG_2PI).sum(-1)


def gaussian_kl(mean_old: torch.Tensor, log_std_old: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL[N_old ‖ N] of diagonal Gaussians, summed over action dims: [..., a] -> [...]."""
    var_old, var = (2 * log_std_old).exp(), (2 * log_std).exp()
    return (log_std - log_std_old + (var_old + (mean_old - mean).square()) / (2 * var) - 0.5).sum(-1)


def adapt_kl_coef(coef: float, kl: float, target: float, alpha: float = 1.5, beta_high: float = 1.5,
                  beta_low: float = 1 / 1.5) -> float:
    """Algorithm 2's rule: λ·α if KL > β_high·KL_target, λ/α if KL < β_low·KL_target, else λ."""
    if kl > beta_high * target:
        return coef * alpha
    if kl < beta_low * target:
        return coef / alpha
    return coef


def gae(rewards: np.ndarray, values: np.ndarray, ended: np.ndarray, last_value: np.ndarray, gamma: float,
        lam: float) -> np.ndarray:
    """GAE(γ, λ) advantages [T, B] from rewards, values V(s_t) [T, B], ``ended`` [T, B] (the episode ended at step t:
    no bootstrap from s_{t+1}) and V(s_T) [B] after the last step."""
    steps = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float32)
    running = np.zeros(rewards.shape[1], np.float32)
    for t in reversed(range(steps)):
        next_v = last_value if t == steps - 1 else values[t + 1]
        nonterminal = 1.0 - ended[t]
        delta = rewards[t] + gamma * next_v * nonterminal - values[t]
        running = delta + gamma * lam * nonterminal * running
        adv[t] = running
    return adv


@dataclass
class Batch:
    """One update's data, flattened over (step, env): [N, .]."""

    x: torch.Tensor  # policy/value input: normalised obs ‖ context
    act: torch.Tensor  # unclipped sampled actions
    logp: torch.Tensor
    mean: torch.Tensor  # π_old's mean (for the exact KL)
    value: torch.Tensor
    adv: torch.Tensor
    ret: torch.Tensor


class PPOLearner:
    """Policy, value, optimiser and normalisers; ``collect`` runs lockstep envs, ``update`` is one PPO update."""

    def __init__(self, cfg: PPOConfig, obs_dim: int, act_dim: int, encoder: FrozenEncoder | None = None,
                 act_low: np.ndarray | float = -1.0, act_high: np.ndarray | float = 1.0) -> None:
        self.cfg, self.obs_dim, self.act_dim, self.encoder = cfg, int(obs_dim), int(act_dim), encoder
        self.device = torch.device(cfg.device)
        self.context_size = encoder.context_size if encoder is not None else 0
        self.net = ActorCritic(self.obs_dim + self.context_size, self.act_dim, cfg.hidden, cfg.log_std_init).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr, eps=cfg.adam_eps, foreach=True)
        self.obs_rms = RunningMeanStd((self.obs_dim,))
        self.ret_rms = RunningMeanStd(())
        self.kl_coef = float(cfg.kl_coef_init)
        self.updates_done = 0
        self.low = np.broadcast_to(np.asarray(act_low, np.float32), (self.act_dim,)).copy()
        self.high = np.broadcast_to(np.asarray(act_high, np.float32), (self.act_dim,)).copy()
        self._low_t, self._high_t = (torch.as_tensor(b, device=self.device) for b in (self.low, self.high))
        self._obs_mean = self._obs_std = None

    # -- acting ----------------------------------------------------------------------------------
    def _refresh_obs_stats(self) -> None:
        """Torch copies of the running mean / std (normalisation runs in torch: small numpy ops cost more)."""
        self._obs_mean = torch.as_tensor(self.obs_rms.mean, dtype=torch.float32, device=self.device)
        self._obs_std = torch.as_tensor(np.sqrt(self.obs_rms.var + 1e-8), dtype=torch.float32, device=self.device)

    def normalise_obs(self, obs: np.ndarray) -> torch.Tensor:
        """Raw obs [B, o] -> normalised, clipped obs [B, o] (a tensor on the learner's device)."""
        x = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        if not self.cfg.norm_obs:
            return x.clone()
        if getattr(self, "_obs_mean", None) is None:
            self._refresh_obs_stats()
        return ((x - self._obs_mean) / self._obs_std).clamp_(-self.cfg.obs_clip, self.cfg.obs_clip)

    def _input(self, obs_n: torch.Tensor, ctx: torch.Tensor | None) -> torch.Tensor:
        return obs_n if ctx is None else torch.cat([obs_n, ctx], dim=-1)

    def _clip_action(self, a: torch.Tensor) -> np.ndarray:
        return torch.minimum(torch.maximum(a, self._low_t), self._high_t).cpu().numpy()

    @torch.no_grad()
    def act(self, obs: np.ndarray, ctx: torch.Tensor | None = None, deterministic: bool = True,
            generator: torch.Generator | None = None) -> np.ndarray:
        """Actions [B, a] for raw observations [B, o] (normalised with the frozen running stats), clipped to the box."""
        mean = self.net.mean(self._input(self.normalise_obs(obs), ctx))
        a = mean if deterministic else mean + self.net.log_std.exp() * torch.randn(mean.shape, generator=generator, device=self.device)
        return self._clip_action(a)

    # -- collection ------------------------------------------------------------------------------
    def collect(self, runner: "VecRunner", steps: int, generator: torch.Generator) -> tuple[Batch, list[float]]:
        """``steps`` lockstep steps of every env of ``runner``; (GAE batch, returns of the episodes completed)."""
        cfg, dev = self.cfg, self.device
        B = runner.num_envs
        xs, acts, logps, means, values = [], [], [], [], []
        rewards = np.zeros((steps, B), np.float32)
        ended = np.zeros((steps, B), np.float32)
        finished: list[float] = []
        log_std = self.net.log_std.detach()
        std = log_std.exp()
        for t in range(steps):
            obs = runner.obs
            if cfg.norm_obs:
                self.obs_rms.update(obs)
                self._refresh_obs_stats()
            with torch.no_grad():
                ctx = runner.context()
                x = self._input(self.normalise_obs(obs), ctx)
                mean, v = self.net(x)
                a = mean + std * torch.randn(mean.shape, generator=generator, device=dev)
                logp = gaussian_log_prob(a, mean, log_std)
            rew, term, trunc, final_obs = runner.step(self._clip_action(a))
            if cfg.norm_reward:
                runner.discounted = runner.discounted * cfg.gamma + rew
                self.ret_rms.update(runner.discounted)
                rew_t = np.minimum(np.maximum(rew / np.sqrt(self.ret_rms.var + 1e-8), -cfg.reward_clip), cfg.reward_clip)
            else:
                rew_t = rew.astype(np.float64)
            if cfg.bootstrap_truncated and (trunc & ~term).any():
                idx = np.flatnonzero(trunc & ~term)
                with torch.no_grad():
                    fctx = runner.final_context
                    fx = self._input(self.normalise_obs(final_obs[idx]), None if fctx is None else fctx[torch.as_tensor(idx, device=dev)])
                    rew_t = rew_t.copy()
                    rew_t[idx] += cfg.gamma * self.net.value(fx).cpu().numpy()
            done = term | trunc
            finished += [float(r) for r in runner.episode_returns_done]
            if cfg.norm_reward:
                runner.discounted[done] = 0.0
            xs.append(x), acts.append(a), logps.append(logp), means.append(mean), values.append(v)
            rewards[t], ended[t] = rew_t, done
        with torch.no_grad():
            last_v = self.net.value(self._input(self.normalise_obs(runner.obs), runner.context())).cpu().numpy()
        val = torch.stack(values).cpu().numpy()  # [T, B]
        adv = gae(rewards, val, ended, last_v, cfg.gamma, cfg.gae_lambda)
        ret = adv + val
        flat = lambda z: z.reshape(steps * B, *z.shape[2:])  # noqa: E731  [T, B, .] -> [T*B, .]
        batch = Batch(
            x=flat(torch.stack(xs)), act=flat(torch.stack(acts)), logp=flat(torch.stack(logps)),
            mean=flat(torch.stack(means)), value=flat(torch.as_tensor(val, device=dev)),
            adv=flat(torch.as_tensor(adv, device=dev)), ret=flat(torch.as_tensor(ret, device=dev)),
        )
        return batch, finished

    # -- the update ------------------------------------------------------------------------------
    def schedule(self) -> tuple[float, float]:
        """(lr, clip range) of the next update: linear annealing to 0 over ``total_updates`` (release)."""
        frac = 1.0 - self.updates_done / self.cfg.total_updates
        lr = self.cfg.lr * (frac if self.cfg.anneal_lr else 1.0)
        clip = self.cfg.clip * (frac if self.cfg.anneal_clip else 1.0)
        return lr, clip

    def update(self, batch: Batch, generator: torch.Generator) -> dict[str, float]:
        """``epochs`` × ``minibatches`` Adam steps on the batch; the adaptive-KL rule once after them."""
        cfg, net = self.cfg, self.net
        lr, clip = self.schedule()
        for group in self.opt.param_groups:
            group["lr"] = lr
        n = batch.x.shape[0]
        log_std_old = net.log_std.detach().clone()
        sums: dict[str, float] = {}
        count = 0
        for _ in range(cfg.epochs):
            perm = torch.randperm(n, generator=generator).to(self.device)
            for idx in torch.tensor_split(perm, cfg.minibatches):
                x, a = batch.x[idx], batch.act[idx]
                mean, v = net(x)
                logp = gaussian_log_prob(a, mean, net.log_std)
                log_ratio = logp - batch.logp[idx]
                ratio = log_ratio.exp()
                adv = batch.adv[idx]
                if cfg.norm_adv:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                kl = gaussian_kl(batch.mean[idx], log_std_old, mean, net.log_std).mean()
                if cfg.objective == "clip":
                    loss_pi = torch.maximum(-adv * ratio, -adv * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()
                else:  # Algorithm 2: −(ratio·A − λ·KL[π_old ‖ π])
                    loss_pi = -(adv * ratio).mean() + self.kl_coef * kl
                ret, v_old = batch.ret[idx], batch.value[idx]
                if cfg.clip_value:
                    v_clip = v_old + (v - v_old).clamp(-clip, clip)
                    loss_v = 0.5 * torch.maximum((v - ret).square(), (v_clip - ret).square()).mean()
                else:
                    loss_v = 0.5 * (v - ret).square().mean()
                entropy = (net.log_std + 0.5 * (1.0 + _LOG_2PI)).sum()  # state-independent std: the same for all rows
                loss = loss_pi - cfg.ent_coef * entropy + cfg.vf_coef * loss_v
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.max_grad_norm > 0:
                    nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                self.opt.step()
                with torch.no_grad():
                    terms = {"loss_policy": loss_pi, "loss_value": loss_v, "entropy": entropy,
                             "approx_kl": 0.5 * log_ratio.square().mean(),
                             "clipfrac": ((ratio - 1.0).abs() > clip).float().mean()}
                for k, t in terms.items():
                    sums[k] = sums.get(k, 0.0) + float(t.detach())
                count += 1
        with torch.no_grad():
            kl_full = float(gaussian_kl(batch.mean, log_std_old, net.mean(batch.x), net.log_std).mean())
        out = {k: v / count for k, v in sums.items()}
        for k, v in out.items():
            if not math.isfinite(v):
                raise FloatingPointError(f"PPO {k} is {v} at update {self.updates_done + 1}; lower lr or check the env")
        if cfg.objective == "adaptive_kl":
            self.kl_coef = adapt_kl_coef(self.kl_coef, kl_full, cfg.kl_target, cfg.kl_alpha, cfg.kl_beta_high, cfg.kl_beta_low)
        var_ret = float(batch.ret.var())
        out.update(kl=kl_full, kl_coef=self.kl_coef, lr=lr, clip_range=clip,
                   explained_variance=float("nan") if var_ret == 0 else 1.0 - float((batch.ret - batch.value).var()) / var_ret,
                   log_std_mean=float(net.log_std.detach().mean()))
        self.updates_done += 1
        return out

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "optimizer": self.opt.state_dict(), "obs_rms": self.obs_rms.state_dict(),
                "ret_rms": self.ret_rms.state_dict(), "kl_coef": self.kl_coef, "updates_done": self.updates_done}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["optimizer"])
        self.obs_rms.load_state_dict(state["obs_rms"])
        self._refresh_obs_stats()
        self.ret_rms.load_state_dict(state["ret_rms"])
        self.kl_coef, self.updates_done = float(state["kl_coef"]), int(state["updates_done"])


class VecRunner:
    """A list of envs stepped in lockstep with auto-reset, their history windows and running episode returns."""

    def __init__(self, envs: Sequence, encoder: FrozenEncoder | None, device: torch.device) -> None:
        self.envs = list(envs)
        self.num_envs = len(self.envs)
        self.obs_dim = self.envs[0].observation_space.shape[0]
        self.act_dim = self.envs[0].action_space.shape[0]
        self.device = device
        self.tracker = None if encoder is None else ContextTracker(encoder, self.num_envs, self.obs_dim, self.act_dim, device)
        self.obs = np.zeros((self.num_envs, self.obs_dim), np.float32)
        self.ep_return = np.zeros(self.num_envs, np.float64)
        self.discounted = np.zeros(self.num_envs, np.float64)  # reward normalisation's running discounted return
        self.episode_returns_done: list[float] = []
        self.final_context: torch.Tensor | None = None
        self.confounders: list[dict] = [{} for _ in self.envs]

    def reset(self, seeds: Sequence[int]) -> None:
        """Reset every env with its seed (the start of an iteration or an evaluation)."""
        for i, (env, s) in enumerate(zip(self.envs, seeds)):
            self._reset_one(i, env.reset(seed=int(s)))
        self.ep_return[:] = 0.0
        self.discounted[:] = 0.0

    def _reset_one(self, i: int, out) -> None:
        obs, info = out
        self.obs[i] = obs
        self.confounders[i] = dict((info or {}).get("confounders") or {})
        if self.tracker is not None:
            self.tracker.reset(i, self.confounders[i])

    def context(self) -> torch.Tensor | None:
        return None if self.tracker is None else self.tracker.context()

    def step(self, actions: np.ndarray, autoreset: bool = True, active: np.ndarray | None = None):
        """Step every env (those of ``active`` only; the others get reward 0 and keep their obs);
        (reward [B], terminated [B], truncated [B], final obs [B, o]); with ``autoreset`` ended envs are reset.

        ``final_context`` is the context after each env's last transition (for the truncation bootstrap).
        """
        B = self.num_envs
        nxt = self.obs.copy()
        rew, term, trunc = np.zeros(B), np.zeros(B, bool), np.zeros(B, bool)
        for i in (range(B) if active is None else np.flatnonzero(active)):
            o, r, te, tr, _ = self.envs[i].step(actions[i])
            nxt[i], rew[i], term[i], trunc[i] = o, r, te, tr
        if self.tracker is not None:
            dev = self.device
            self.tracker.push(torch.as_tensor(self.obs, device=dev), torch.as_tensor(actions, dtype=torch.float32, device=dev),
                              torch.as_tensor(nxt, device=dev))
            self.final_context = self.tracker.context() if (trunc & ~term).any() else None
        self.ep_return += rew
        done = term | trunc
        self.episode_returns_done = [float(self.ep_return[i]) for i in np.flatnonzero(done)]
        final = nxt.copy()  # before the resets overwrite rows of self.obs
        self.obs = nxt
        if autoreset:
            for i in np.flatnonzero(done):
                self._reset_one(i, self.envs[i].reset())
                self.ep_return[i] = 0.0
        return rew, term, trunc, final


# ----------------------------------------------------------------------------------------------
# evaluation
# ----------------------------------------------------------------------------------------------
def evaluate_policy(learner: PPOLearner, envs: Sequence, seeds: Sequence[int], steps: int,
                    deterministic: bool = True, generator: torch.Generator | None = None) -> list[float]:
    """One episode per env (lockstep, at most ``steps`` long); their undiscounted returns."""
    runner = VecRunner(envs, learner.encoder, learner.device)
    runner.reset(seeds)
    returns = np.zeros(len(envs))
    active = np.ones(len(envs), bool)
    for _ in range(steps):
        a = learner.act(runner.obs, runner.context(), deterministic=deterministic, generator=generator)
        rew, term, trunc, _ = runner.step(a, autoreset=False, active=active)
        returns += rew
        active &= ~(term | trunc)
        if not active.any():
            break
    return [float(r) for r in returns]


def _random_train_settings(env_id: str, count: int, seed: int) -> list[dict]:
    """``count`` train-split confounder draws (the same formula and seed as the model-based loop's)."""
    from domino.envs.confounders import draw
    from domino.envs.registry import env_class

    sets = env_class(env_id).space.resolve("train")
    rng = np.random.default_rng(seed)
    return [draw(sets, rng) for _ in range(count)]


def by_setting(env_id: str, fixed: list[dict], returns: list[float], split: str) -> dict[str, float]:
    """Mean return per setting: keyed by ``env_key`` (pinned values) or the group labels (``groups`` settings)."""
    from domino.envs.confounders import environment_key
    from domino.training.rollout import setting_key

    by: dict[str, list[float]] = {}
    for setting, r in zip(fixed, returns):
        pinned = not any(isinstance(v, (tuple, list)) for v in setting.values())
        by.setdefault(environment_key(setting) if pinned else setting_key(env_id, setting, split), []).append(r)
    return {k: float(np.mean(v)) for k, v in by.items()}


class Evaluator:
    """The protocol's eval envs (built once): every test setting × episodes, and the train-split draws."""

    def __init__(self, cfg: PPOConfig) -> None:
        from domino.training.rollout import evaluation_settings, make_envs

        self.cfg = cfg
        self.steps = steps_of(cfg.eval.episode_length, cfg.env)
        self.test_settings = evaluation_settings(cfg.env, "test", cfg.eval.settings)
        self.test_fixed = [s for s in self.test_settings for _ in range(cfg.eval.episodes_per_setting)]
        self.test_envs = make_envs(cfg.env, "test", len(self.test_fixed), self.steps, self.test_fixed)
        self.train_fixed = _random_train_settings(cfg.env, cfg.eval.train_episodes, _seed(cfg.seed, 4))
        self.train_envs = make_envs(cfg.env, "train", len(self.train_fixed), self.steps, self.train_fixed) if self.train_fixed else []

    def run(self, learner: PPOLearner, it: int, split: str | None = None, seed: int | None = None,
            episodes: int | None = None) -> dict[str, Any]:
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


# ----------------------------------------------------------------------------------------------
# the run directory
# ----------------------------------------------------------------------------------------------
def is_ppo_run(run_dir: str | Path) -> bool:
    """True where ``run_dir/config.yaml`` says ``kind: ppo``."""
    path = Path(run_dir) / CONFIG
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return False
    return isinstance(data, dict) and data.get("kind") == "ppo"


def load_ppo_config(run_dir: str | Path) -> PPOConfig:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"run directory {str(run_dir)!r} does not exist")
    path = run_dir / CONFIG
    if not path.exists():
        raise RunDirError(f"{str(run_dir)!r} is not a run directory (no {CONFIG})")
    try:
        data = yaml.safe_load(path.read_text())
        if isinstance(data, dict) and data.get("kind") is None and C.is_baseline(str(data.get("method"))):
            raise RunDirError(f"{str(run_dir)!r} is a {data['method']!r} reference-agent run directory (made by "
                              f"`domino baseline`), not a PPO one; give `domino train-ppo` another --out")
        if isinstance(data, dict) and data.get("kind") is None and "method" in data and "planner" in data:
            raise RunDirError(f"{str(run_dir)!r} is a model-based run directory (made by `domino train` or `domino "
                              f"baseline`), not a PPO one: resume it with `domino train --out {run_dir}`; to condition "
                              f"PPO on its encoder, give it as `domino train-ppo --env ENV --encoder {run_dir}` with "
                              f"another --out")
        if not isinstance(data, dict) or data.get("kind") != "ppo":
            raise ValueError("not a PPO run config (no `kind: ppo`)")
        return ppo_from_dict(data)
    except (yaml.YAMLError, ValueError, UnicodeDecodeError) as exc:
        raise RunDirError(f"corrupt {path}: {str(exc).splitlines()[0]}") from exc
    except OSError as exc:
        raise RunDirError(f"cannot read {path}: {exc.strerror or exc}") from exc


def _load_ckpt(run_dir: Path) -> dict | None:
    ckpt = load_checkpoint(run_dir)
    if ckpt is not None and (ckpt.get("kind") != "ppo" or not isinstance(ckpt.get("learner"), dict)):
        raise RunDirError(f"{run_dir / CHECKPOINT} is not a PPO checkpoint; rerun with --restart to start over")
    return ckpt


def _prepare(cfg: PPOConfig, run_dir: Path) -> PPOConfig | None:
    """The saved config of ``run_dir`` (None: a fresh run); RunDirError for another one (``total_steps`` may
    differ: more extends, fewer is refused by the caller). Writes nothing."""
    if not (run_dir / CONFIG).exists():
        return None
    saved_cfg = load_ppo_config(run_dir)
    saved, wanted = ppo_to_dict(saved_cfg), ppo_to_dict(cfg)
    diff = runs.config_diff({**saved, "total_steps": None}, {**wanted, "total_steps": None}, opaque=("encoder_config",))
    if diff:
        raise RunDirError(f"run directory {str(run_dir)!r} was made with another PPO config ({len(diff)} difference(s), "
                          f"saved vs requested: {'; '.join(diff)}); use another --out, or `--out {run_dir}` alone to resume it")
    return saved_cfg


def _rebuild_encoder(cfg: PPOConfig, state: dict | None) -> FrozenEncoder | None:
    """The run's frozen encoder: from the PPO checkpoint's copy (``state``) or, for a fresh run, its run directory."""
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


def _make_learner(cfg: PPOConfig, encoder: FrozenEncoder | None) -> tuple[PPOLearner, list]:
    from domino.training.rollout import make_envs

    envs = make_envs(cfg.env, "train", cfg.num_envs, steps_of(cfg.episode_length, cfg.env))
    space = envs[0].action_space
    seed_everything(_seed(cfg.seed, 0x990))  # network init
    learner = PPOLearner(cfg, envs[0].observation_space.shape[0], space.shape[0], encoder, space.low, space.high)
    return learner, envs


TIMING_KEYS = ("wall_s", "collect_s", "train_s", "eval_s", "steps_per_s")


def train_ppo(cfg: PPOConfig, run_dir: str | Path, progress: bool = True, log: Callable[[str], None] = print,
              stop_after: int | None = None, restart: bool = False) -> list[dict]:
    """Run (or resume) PPO in ``run_dir``; every metrics record of the run. ``stop_after``: return after that
    many iterations of this call (a test hook standing in for a kill at an iteration boundary). The run
    directory's rules (lock, strict metrics, resume or refuse): domino.runs; ``restart``: start over."""
    validate_ppo(cfg)
    C.check_device(cfg.device)
    run_dir = runs.check_out_dir(run_dir)
    fresh = not run_dir.exists()
    runs.make_dir(run_dir)
    try:
        with runs.locked(run_dir):
            return _train_ppo(cfg, run_dir, progress, log, stop_after, restart)
    finally:
        if fresh and run_dir.is_dir() and not any(run_dir.iterdir()):
            run_dir.rmdir()  # refused before anything was written: leave nothing behind


def _train_ppo(cfg: PPOConfig, run_dir: Path, progress: bool, log: Callable[[str], None], stop_after: int | None,
               restart: bool) -> list[dict]:
    torch.set_num_threads(cfg.torch_threads)
    saved = _prepare(cfg, run_dir)
    if restart:
        runs.restart_run_dir(run_dir)
        log(f"{run_dir}: --restart: deleted its metrics and checkpoint; starting over")
    metrics = runs.scan_metrics(run_dir)
    ckpt = _load_ckpt(run_dir)
    done = runs.check_resume(metrics, None if ckpt is None else ckpt["iteration"], cfg.iterations)
    if saved is not None and cfg.total_steps < saved.total_steps:
        raise RunDirError(f"total_steps={cfg.total_steps} is fewer than run directory {str(run_dir)!r} already has "
                          f"({saved.total_steps}); a run is never shortened: give --steps >= {saved.total_steps}, or another --out")
    runs.check_iterations(run_dir, None, cfg.iterations, done if ckpt is not None else 0, key="iterations (total_steps)")
    if ckpt is None and done:  # every iteration's metrics and no checkpoint: a results tree
        log(f"{run_dir}: all {cfg.iterations} iterations ({cfg.total_updates} updates) already complete")
        return metrics.records
    encoder = _rebuild_encoder(cfg, None if ckpt is None else ckpt.get("encoder"))
    learner, envs = _make_learner(cfg, encoder)
    start, wall_before, env_steps = 0, 0.0, 0
    if ckpt is not None:
        try:
            learner.load_state_dict(ckpt["learner"])
        except Exception as exc:  # noqa: BLE001  (shapes, keys: a checkpoint of another run)
            detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise RunDirError(f"checkpoint {run_dir / CHECKPOINT} does not fit this run's config ({detail[:200]}); "
                              f"rerun with --restart to start over") from exc
        start = done
        wall_before, env_steps = ckpt["record"]["wall_s"], ckpt["record"]["env_steps"]
    records = runs.repair_metrics(metrics, ckpt)
    if saved is None:
        runs.write_config(run_dir, ppo_to_dict(cfg))  # a fresh run: its config before its first iteration
    if start >= cfg.iterations:
        log(f"{run_dir}: all {cfg.iterations} iterations ({cfg.total_updates} updates) already complete")
        return records
    if start > 0:
        log(f"{run_dir}: resuming after iteration {start - 1} ({env_steps} env steps)")
    extend = saved is not None and ppo_to_dict(saved) != ppo_to_dict(cfg)  # config.yaml says so once an iteration is done
    runner = VecRunner(envs, encoder, learner.device)
    evaluator = Evaluator(cfg)
    bar = _PPOProgress(progress, cfg, env_steps, log)
    t_run = time.perf_counter()
    done_here = 0
    try:
        for it in range(start, cfg.iterations):
            seed_everything(_seed(cfg.seed, it, 0))
            act_gen = torch.Generator(device=learner.device).manual_seed(_seed(cfg.seed, it, 1))
            perm_gen = torch.Generator().manual_seed(_seed(cfg.seed, it, 6))
            runner.reset([_seed(cfg.seed, it, 2, i) for i in range(cfg.num_envs)])
            n_updates = min(cfg.updates_per_iteration, cfg.total_updates - learner.updates_done)
            collect_s = train_s = 0.0
            finished: list[float] = []
            stats: list[dict] = []
            for _ in range(n_updates):
                t0 = time.perf_counter()
                batch, eps = learner.collect(runner, cfg.rollout_steps, act_gen)
                t1 = time.perf_counter()
                stats.append(learner.update(batch, perm_gen))
                collect_s += t1 - t0
                train_s += time.perf_counter() - t1
                finished += eps
                env_steps += cfg.batch_size
                bar.advance(cfg.batch_size)
            t0 = time.perf_counter()
            evaluated = evaluator.run(learner, it)
            eval_s = time.perf_counter() - t0
            record: dict[str, Any] = {
                "iteration": it,
                "updates": learner.updates_done,
                "env_steps": env_steps,
                "wall_s": round(wall_before + time.perf_counter() - t_run, 3),
                "collect_return": float(np.mean(finished)) if finished else None,
                "collect_episodes": len(finished),
                **evaluated,
                "pred_error_test": None,  # no world model (report compatibility)
                **{k: float(np.mean([s[k] for s in stats])) for k in stats[0] if k not in ("kl_coef", "lr", "clip_range", "log_std_mean")},
                **{k: stats[-1][k] for k in ("kl_coef", "lr", "clip_range", "log_std_mean")},
                "collect_s": round(collect_s, 3),
                "train_s": round(train_s, 3),
                "eval_s": round(eval_s, 3),
                "steps_per_s": round(n_updates * cfg.batch_size / max(collect_s + train_s, 1e-9), 1),
            }
            atomic_torch_save({"kind": "ppo", "iteration": it, "learner": learner.state_dict(), "record": record,
                               "encoder": None if encoder is None else encoder.world_model.state_dict(),
                               "config": ppo_to_dict(cfg)}, run_dir / CHECKPOINT)
            append_jsonl(run_dir / METRICS, record)
            records.append(record)
            if extend:
                runs.write_config(run_dir, ppo_to_dict(cfg))
                extend = False
            bar.done(it, record)
            done_here += 1
            if stop_after is not None and done_here >= stop_after:
                break
    finally:
        bar.close()
        for env in [*envs, *evaluator.test_envs, *evaluator.train_envs]:
            env.close()
    return records


class _PPOProgress:
    """A rich bar over env steps in a terminal; one plain line per iteration (evaluation) otherwise."""

    def __init__(self, enabled: bool, cfg: PPOConfig, done_steps: int, log: Callable[[str], None]) -> None:
        from domino.envs import env_info

        self.enabled, self.cfg, self.log = enabled, cfg, log
        self.tty = enabled and sys.stderr.isatty()
        self.total = cfg.total_updates * cfg.batch_size
        self.t0, self.steps0 = time.perf_counter(), done_steps
        if self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
                                     TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                     TextColumn("{task.fields[info]}"), console=Console(stderr=True))
            self.progress.start()
            self.task = self.progress.add_task(f"{cfg.method} {env_info(cfg.env).alias} env steps", total=self.total,
                                               completed=done_steps, info="")

    def advance(self, n: int) -> None:
        if self.tty:
            self.progress.update(self.task, advance=n)

    def done(self, it: int, r: dict) -> None:
        if not self.enabled:
            return
        fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
        line = (f"iteration {it} (of 0-{self.cfg.iterations - 1}) done: {r['env_steps']} env steps  test_return "
                f"{fmt(r['test_return'])}  train_return {fmt(r['train_return'])}  collect_return {fmt(r['collect_return'])}  "
                f"kl {r['kl']:.4f}  ({r['steps_per_s']:.0f} steps/s, {r['eval_s']:.1f}s eval)")
        left = self.total - r["env_steps"]
        rate = (r["env_steps"] - self.steps0) / max(time.perf_counter() - self.t0, 1e-9)
        if left > 0 and rate > 0:
            line += f", ETA {left / rate / 60:.1f} min"
        if self.tty:
            self.progress.update(self.task, info=f"test {fmt(r['test_return'])}")
            self.progress.console.print(line, soft_wrap=True)
        else:
            self.log(line)

    def close(self) -> None:
        if self.tty:
            self.progress.stop()


def evaluate_ppo_run(run_dir: str | Path, split: str = "test", episodes: int | None = None, seed: int = 12345,
                     progress: bool = False) -> dict[str, Any]:
    """``domino evaluate`` for a PPO run: its last checkpoint on ``split`` (every setting); the same keys as
    ``domino.training.loop.evaluate_run`` (``pred_error`` is None: there is no world model)."""
    run_dir = Path(run_dir)
    cfg = load_ppo_config(run_dir)
    if split not in ("test", "train"):
        raise RunDirError(f"unknown split {split!r}; valid splits: test, train")
    ckpt = _load_ckpt(run_dir)
    if ckpt is None:
        raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
    n = episodes if episodes is not None else cfg.eval.episodes_per_setting
    if n < 1:
        raise RunDirError(f"--episodes must be >= 1, got {n}")
    C.check_device(cfg.device)
    torch.set_num_threads(cfg.torch_threads)
    encoder = _rebuild_encoder(cfg, ckpt.get("encoder"))
    from domino.training.rollout import evaluation_settings, make_envs

    steps = steps_of(cfg.eval.episode_length, cfg.env)
    settings = evaluation_settings(cfg.env, split, cfg.eval.settings)
    fixed = [s for s in settings for _ in range(n)]
    envs = make_envs(cfg.env, split, len(fixed), steps, fixed)
    space = envs[0].action_space
    learner = PPOLearner(cfg, envs[0].observation_space.shape[0], space.shape[0], encoder, space.low, space.high)
    learner.load_state_dict(ckpt["learner"])
    gen = torch.Generator(device=learner.device).manual_seed(_seed(seed, 7))
    returns = evaluate_policy(learner, envs, [_seed(seed, i) for i in range(len(envs))], steps, cfg.eval.deterministic, gen)
    for env in envs:
        env.close()
    by = by_setting(cfg.env, fixed, returns, split)
    return {"run_dir": str(run_dir), "env": cfg.env, "method": cfg.method, "iteration": int(ckpt["iteration"]),
            "split": split, "episodes_per_setting": n, "mean_return": float(np.mean(returns)),
            "return_by_setting": by, "pred_error": None}
