"""The toy store shared by the trainer tests: nonlinear dynamics whose action gain k depends on the env."""

from __future__ import annotations

import numpy as np

from domino.data import Episode, TrajectoryStore
from domino.envs.registry import ModelSpec

OBS, ACT = 4, 2
SPEC = ModelSpec(absolute_target_dims=(3,))  # dim 3 is predicted absolutely, the others as a difference


def _toy_envs(envs: list[tuple[str, dict, np.ndarray]], episodes: int, T: int, seed: int) -> TrajectoryStore:
    """s' = s + 0.1 tanh(W s) + 0.2 [M a, M a] with each env's action map M [ACT, ACT] (env_key, confounders, M),
    ``episodes`` uniform-random-action episodes per env, in env order."""
    W = np.random.default_rng(1234).normal(size=(OBS, OBS)) * 0.5  # the same dynamics for every seed
    rng = np.random.default_rng(seed)
    store = TrajectoryStore()
    for key, confounders, gain in envs:
        for _ in range(episodes):
            s = rng.normal(size=OBS)
            obs, act = [s], []
            for _ in range(T):
                a = rng.uniform(-1, 1, ACT)
                s = s + 0.1 * np.tanh(W @ s) + 0.2 * np.concatenate([gain @ a, gain @ a])
                obs.append(s)
                act.append(a)
            store.add(Episode(np.array(obs, np.float32), np.array(act, np.float32), np.zeros(T, np.float32),
                              key, confounders))
    return store


def toy_store(num_envs: int = 3, episodes: int = 2, T: int = 25, seed: int = 0) -> TrajectoryStore:
    """``num_envs`` envs (env_key ``k=...``, confounder k = 0.5, 1.5, ...) × ``episodes`` random-action episodes;
    the action gain is k."""
    ks = [0.5 + v for v in range(num_envs)]
    return _toy_envs([(f"k={k}", {"k": k}, k * np.eye(ACT)) for k in ks], episodes, T, seed)


def rotation_store(num_envs: int = 12, episodes: int = 3, T: int = 40, seed: int = 0) -> TrajectoryStore:
    """The toy dynamics with the action ROTATED by an env angle φ_v = 2π v / ``num_envs`` instead of scaled by k
    (env_key ``phi=...``, confounder ``angle`` = φ). The angles cover the circle, so a few multiple-choice heads
    (each one fixed rotation) cannot stand in for a context."""
    phis = [2 * np.pi * v / num_envs for v in range(num_envs)]
    rot = [np.array([[np.cos(p), -np.sin(p)], [np.sin(p), np.cos(p)]]) for p in phis]
    return _toy_envs([(f"phi={p:.4f}", {"angle": float(p)}, r) for p, r in zip(phis, rot)], episodes, T, seed)
