"""PPO speed: env steps/s of ``domino.training.ppo`` against stable-baselines3's PPO, same work, same machine.

Both learn on 10 lockstep copies of the train-split env (ours: a list of envs; SB3: ``DummyVecEnv``, which is the
same loop) with the same sizes: policy and value 2×64 tanh MLPs (separate, orthogonal init), 200-step
rollouts, 8 epochs × 4 minibatches (batch 500), Adam 5e-4, clip 0.2 with value clipping 0.2, entropy 0.01,
GAE 0.99 / 0.95, grad-norm 0.5, running observation normalisation (SB3: ``VecNormalize(norm_reward=False)``),
time-limit bootstrapping (both). Timed: collection + updates for ``steps`` env steps, no evaluation, one torch
thread; runs alternate ours / SB3 ``repeats`` times (ABBA order) and the median of each is reported. Also timed: the env
alone (random actions, the same 10 envs), the floor of any learner. stable-baselines3 is a benchmark-only
dependency: without it only our numbers are reported (``sb3`` = None, with the reason).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from domino.envs import env_info
from domino.training import ppo
from domino.training.rollout import make_envs
ENV = "halfcheetah-m-d"


def _envs(env: str, count: int):
    return make_envs(env, "train", count, _episode_steps(env))


def _episode_steps(env: str) -> int:
    return env_info(env).max_episode_steps


def time_env_only(env: str, steps: int, num_envs: int = 10, seed: int = 0) -> float:
    """Env steps/s of ``num_envs`` envs stepped in lockstep with uniform random actions (auto-reset)."""
    envs = _envs(env, num_envs)
    rng = np.random.default_rng(seed)
    for i, e in enumerate(envs):
        e.reset(seed=seed + i)
    act_dim = envs[0].action_space.shape[0]
    t0 = time.perf_counter()
    for _ in range(steps // num_envs):
        acts = rng.uniform(-1, 1, (num_envs, act_dim)).astype(np.float32)
        for e, a in zip(envs, acts):
            _, _, te, tr, _ = e.step(a)
            if te or tr:
                e.reset()
    dt = time.perf_counter() - t0
    for e in envs:
        e.close()
    return (steps // num_envs) * num_envs / dt


def time_ours(env: str, steps: int, seed: int = 0, encoder: str | Path | None = None) -> float:
    """Env steps/s of our PPO (paper sizes) over ``steps`` env steps (collection + updates)."""
    cfg = ppo.build_ppo_config(env, "paper", seed, {"total_steps": steps}, encoder=encoder)
    enc = ppo.load_encoder(encoder, cfg.env) if encoder is not None else None
    envs = _envs(env, cfg.num_envs)
    space = envs[0].action_space
    torch.manual_seed(seed)
    learner = ppo.PPOLearner(cfg, envs[0].observation_space.shape[0], space.shape[0], enc, space.low, space.high)
    runner = ppo.VecRunner(envs, enc, learner.device)
    runner.reset([seed + i for i in range(cfg.num_envs)])
    gen = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for _ in range(cfg.total_updates):
        batch, _ = learner.collect(runner, cfg.rollout_steps, gen)
        learner.update(batch, gen)
    dt = time.perf_counter() - t0
    for e in envs:
        e.close()
    return cfg.total_updates * cfg.batch_size / dt


def sb3_available() -> str | None:
    """None if stable-baselines3 imports, else the reason."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError as exc:
        return f"stable-baselines3 not installed ({exc}); `pip install stable-baselines3==2.9.2` to compare"
    return None


def time_sb3(env: str, steps: int, seed: int = 0) -> float:
    """Env steps/s of stable-baselines3's PPO with the same sizes over ``steps`` env steps."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    info = env_info(env)
    venv = DummyVecEnv([lambda: gym.make(info.id, split="train") for _ in range(10)])
    venv = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=0.99)
    model = PPO(
        "MlpPolicy", venv, learning_rate=5e-4, n_steps=200, batch_size=500, n_epochs=8, gamma=0.99, gae_lambda=0.95,
        clip_range=0.2, clip_range_vf=0.2, ent_coef=0.01, vf_coef=0.5, max_grad_norm=0.5, seed=seed, device="cpu",
        policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh, ortho_init=True),
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    dt = time.perf_counter() - t0
    venv.close()
    done = model.num_timesteps
    return done / dt


def run(steps: int = 20_000, repeats: int = 2, env: str = ENV, encoder: str | Path | None = None,
        log: Callable[[str], None] | None = None, quick: bool = False) -> dict[str, Any]:
    """Alternate ours / SB3 ``repeats`` times on ``env``; medians, the ratio, and the env-only floor."""
    if quick:
        steps, repeats = min(steps, 4_000), 1
    torch.set_num_threads(1)
    say = log or (lambda m: None)
    missing = sb3_available()
    ours, sb3, ours_enc = [], [], []
    def _ours(r: int) -> None:
        ours.append(time_ours(env, steps, seed=r))
        say(f"ours  run {r}: {ours[-1]:.0f} steps/s")
        if encoder is not None:
            ours_enc.append(time_ours(env, steps, seed=r, encoder=encoder))
            say(f"ours+encoder run {r}: {ours_enc[-1]:.0f} steps/s")

    def _sb3(r: int) -> None:
        if missing is None:
            sb3.append(time_sb3(env, steps, seed=r))
            say(f"sb3   run {r}: {sb3[-1]:.0f} steps/s")

    for r in range(repeats):  # ABBA order: a drifting machine load biases neither side
        for fn in ((_ours, _sb3) if r % 2 == 0 else (_sb3, _ours)):
            fn(r)
    env_only = time_env_only(env, steps)
    med = lambda xs: float(statistics.median(xs)) if xs else None  # noqa: E731
    out = {
        "env": env, "steps": steps, "repeats": repeats, "torch_threads": 1,
        "ours_steps_per_s": med(ours), "ours_runs": ours,
        "ours_encoder_steps_per_s": med(ours_enc), "ours_encoder_runs": ours_enc, "encoder": None if encoder is None else str(encoder),
        "sb3_steps_per_s": med(sb3), "sb3_runs": sb3, "sb3_missing": missing,
        "env_only_steps_per_s": env_only,
    }
    for key in ("ours", "ours_encoder", "sb3"):  # learner time on top of the env: 1/rate - 1/env_rate
        rate = out[f"{key}_steps_per_s"]
        out[f"{key}_overhead_ms_per_1k_steps"] = None if rate is None else 1e6 * (1.0 / rate - 1.0 / env_only)
    if sb3:
        import stable_baselines3

        out["sb3_version"] = stable_baselines3.__version__
        out["ratio_ours_over_sb3"] = out["ours_steps_per_s"] / out["sb3_steps_per_s"]
    out["torch_version"] = torch.__version__
    return out


def format_table(result: dict[str, Any]) -> str:
    f = lambda v: "n/a" if v is None else f"{v:,.0f}"  # noqa: E731
    lines = [f"PPO env steps/s on {result['env']} ({result['steps']} steps per run, median of {result['repeats']}, 1 torch thread)",
             "| learner | env steps/s | runs | learner ms per 1k steps (beyond the env) |", "|---|---:|---|---:|",
             f"| domino PPO | {f(result['ours_steps_per_s'])} | {', '.join(f(x) for x in result['ours_runs'])} | "
             f"{f(result.get('ours_overhead_ms_per_1k_steps'))} |"]
    if result.get("ours_encoder_runs"):
        lines.append(f"| domino PPO + encoder | {f(result['ours_encoder_steps_per_s'])} | "
                     f"{', '.join(f(x) for x in result['ours_encoder_runs'])} | {f(result.get('ours_encoder_overhead_ms_per_1k_steps'))} |")
    if result["sb3_runs"]:
        lines.append(f"| stable-baselines3 {result.get('sb3_version', '')} PPO | {f(result['sb3_steps_per_s'])} | "
                     f"{', '.join(f(x) for x in result['sb3_runs'])} | {f(result.get('sb3_overhead_ms_per_1k_steps'))} |")
    lines.append(f"| env alone (random actions) | {f(result['env_only_steps_per_s'])} | | 0 |")
    if result.get("ratio_ours_over_sb3") is not None:
        lines.append(f"\nours / SB3 = {result['ratio_ours_over_sb3']:.2f}x env steps/s; learner time beyond the env: SB3 / ours = "
                     f"{result['sb3_overhead_ms_per_1k_steps'] / result['ours_overhead_ms_per_1k_steps']:.2f}x")
    elif result.get("sb3_missing"):
        lines.append(f"\nSB3 skipped: {result['sb3_missing']}")
    return "\n".join(lines)
