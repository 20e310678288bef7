"""Env stepping speed: every registered env vs a bare ``mujoco.mj_step`` loop on the same model."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

import domino.envs as envs
from domino.utils import seed_everything


def _env_steps_per_s(env: gym.Env, actions: np.ndarray) -> float:
    """Steps/s of ``env.step`` over ``actions`` [T, A] after a seeded reset (resets at episode ends are timed)."""
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - start)


def _bare_steps_per_s(env: Any, actions: np.ndarray) -> tuple[float, bool]:
    """Steps/s of ``data.ctrl[:] = ctrl; mj_step(model, data, nstep=frame_skip)`` on the env's own model.

    Replays the env's last episode (it must have run ``actions`` from a ``reset(seed=0)`` with no
    reset in between): same model, same start state, same applied controls, so the same contacts;
    also returns whether it ended in exactly the env's final state.
    """
    import mujoco

    final_qpos = env.data.qpos.copy()
    model = env.model
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = env.episode_start_state
    mujoco.mj_forward(model, data)
    ctrls = env.to_ctrl(env.applied_action(np.clip(actions, -1.0, 1.0)))  # [T, nu], outside the timed loop
    nstep = env.frame_skip
    start = time.perf_counter()
    for c in ctrls:
        data.ctrl[:] = c
        mujoco.mj_step(model, data, nstep=nstep)
    sps = len(actions) / (time.perf_counter() - start)
    return sps, bool(np.array_equal(data.qpos, final_qpos))


def run(steps: int = 2000, repeats: int = 3) -> list[dict]:
    """One row per registered env: env steps/s, and for MuJoCo envs the bare-loop steps/s and their ratio.

    MuJoCo envs run one ``steps``-long episode (step limit lifted) that the bare loop replays
    exactly; env and bare loops alternate ``repeats`` times and the best of each is kept, so that
    load from other processes hits both alike. Classic envs reset at episode ends as usual.
    """
    if steps < 1 or repeats < 1:
        raise ValueError(f"steps and repeats must be positive integers, got steps={steps}, repeats={repeats}")
    rows = []
    for env_id in envs.ENV_IDS:
        seed_everything(0)
        probe = gym.make(env_id).unwrapped
        is_mujoco = hasattr(probe, "model") and hasattr(probe, "frame_skip")
        env = gym.make(env_id, max_episode_steps=steps + 1) if is_mujoco else gym.make(env_id)
        raw = env.unwrapped
        actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(steps, *env.action_space.shape))
        _env_steps_per_s(env, actions[: min(50, steps)])  # warm-up
        env_sps, bare_sps, same = 0.0, 0.0, True
        for _ in range(repeats):
            env_sps = max(env_sps, _env_steps_per_s(env, actions))
            if is_mujoco:
                sps, ok = _bare_steps_per_s(raw, actions)
                bare_sps, same = max(bare_sps, sps), same and ok
        row: dict[str, Any] = {
            "env": env_id,
            "obs_dim": int(env.observation_space.shape[0]),
            "act_dim": int(env.action_space.shape[0]),
            "steps": steps,
            "repeats": repeats,
            "env_steps_per_s": env_sps,
            "frame_skip": None,
            "bare_steps_per_s": None,
            "env_over_bare": None,
            "overhead_us_per_step": None,
            "bare_replays_env_exactly": None,
        }
        if is_mujoco:
            row.update(
                frame_skip=int(raw.frame_skip),
                bare_steps_per_s=bare_sps,
                env_over_bare=env_sps / bare_sps,
                overhead_us_per_step=1e6 * (1.0 / env_sps - 1.0 / bare_sps),
                bare_replays_env_exactly=same,
            )
        rows.append(row)
        env.close()
    return rows


def format_table(rows: list[dict]) -> str:
    """A markdown table of ``run``'s rows."""

    def num(v: Any, fmt: str) -> str:
        return "–" if v is None else format(v, fmt)

    lines = [
        "| env | obs | act | frame skip | env steps/s | bare mj_step steps/s | env / bare | overhead µs/step |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['obs_dim']} | {r['act_dim']} | {num(r['frame_skip'], 'd')} | "
            f"{num(r['env_steps_per_s'], ',.0f')} | {num(r['bare_steps_per_s'], ',.0f')} | "
            f"{num(r['env_over_bare'], '.2f')} | {num(r['overhead_us_per_step'], '.1f')} |"
        )
    return "\n".join(lines)
