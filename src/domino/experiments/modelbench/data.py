"""The fixed datasets of ``domino modelbench``: the behaviour policy (half the episodes uniform random actions,
half an AR(1) process), the ``DataSpec`` that determines them and names their cache, generation and caching,
and the buffer of an existing run as train data."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from domino import config as C
from domino.data.store import Episode, TrajectoryStore
from domino.envs import env_info
from domino.envs.registry import env_class
from domino.planning import RandomAgent
from domino.runs import BUFFER, RunDirError, load_run_config
from domino.training.rollout import evaluation_settings, make_envs, rollout
from domino.utils import atomic_write_text

DATA_VERSION = 1  # bump when the generation procedure changes (invalidates the cache)


class CorrelatedAgent:
    """Temporally correlated random actions with the rollout Agent API: a Gaussian AR(1) per env and dim.

    a_t = ρ a_{t-1} + sqrt(1 − ρ²) σ ε_t (ε ~ N(0, 1), stationary std σ, a_0 ~ N(0, σ²)), returned clipped to
    [−1, 1] (the unclipped process carries on).
    """

    def __init__(self, act_dim: int, num_envs: int, seed: int = 0, rho: float = 0.9, sigma: float = 0.6) -> None:
        if not 0.0 <= rho < 1.0 or sigma <= 0:
            raise ValueError(f"need 0 <= rho < 1 and sigma > 0, got rho={rho}, sigma={sigma}")
        self.act_dim, self.num_envs, self.rho, self.sigma = int(act_dim), int(num_envs), float(rho), float(sigma)
        self.rng = np.random.default_rng(seed)
        self.plan_ms = 0.0
        self.last_heads = np.full(self.num_envs, -1, dtype=np.int64)
        self._a = self.rng.normal(0.0, self.sigma, size=(self.num_envs, self.act_dim))

    def reset(self, indices: Sequence[int] | np.ndarray | None = None) -> None:
        """Restart the process of these envs (None = all) from its stationary distribution."""
        idx = np.arange(self.num_envs) if indices is None else np.asarray(indices)
        self._a[idx] = self.rng.normal(0.0, self.sigma, size=self._a[idx].shape)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[0] != self.num_envs:
            raise ValueError(f"obs must have shape [{self.num_envs}, o], got {obs.shape}")
        out = np.clip(self._a, -1.0, 1.0).astype(np.float32)
        eps = self.rng.normal(size=self._a.shape)
        self._a = self.rho * self._a + math.sqrt(1.0 - self.rho**2) * self.sigma * eps
        return out

    def observe(self, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> None:
        """Nothing to remember."""


@dataclass(frozen=True)
class DataSpec:
    """Everything that determines the generated datasets (its hash names the cache folder)."""

    env: str  # full id
    episodes: int = 60  # train split, for training
    episode_length: int = 200
    test_episodes: int = 4  # per test setting
    heldout_episodes: int = 16  # train split, held out (the "train settings" row; probe data)
    settings: str = "corners"  # test settings: "corners" or "grid"
    rho: float = 0.9
    sigma: float = 0.6
    seed: int = 0
    episodes_per_setting: int = 1  # train data: 1 = a fresh draw per episode; k = each drawn setting k times

    def key(self) -> str:
        fields = dataclasses.asdict(self)
        if self.episodes_per_setting == 1:  # the caches made before this field existed keep their names
            del fields["episodes_per_setting"]
        blob = json.dumps({**fields, "version": DATA_VERSION}, sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:10]

    def validate(self) -> "DataSpec":
        for name in ("episodes", "episode_length", "test_episodes", "heldout_episodes", "episodes_per_setting"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name.replace('_', '-')} must be an integer >= 1, got {v!r}")
        if self.test_episodes < 2:
            raise ValueError("test-episodes must be >= 2 (the probe and centroid splits need 2 episodes per setting)")
        if self.settings not in ("corners", "grid"):
            raise ValueError(f"settings must be corners or grid, got {self.settings!r}")
        return self


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0] & 0x7FFFFFFF)


def _collect(env_id: str, split: str, count: int, steps: int, seed: int, purpose: int, spec: DataSpec,
             fixed: list[dict] | None = None) -> list[Episode]:
    """``count`` episodes, even indices uniform random actions, odd ones AR(1) actions; deterministic."""
    episodes: list[Episode | None] = [None] * count
    for kind in (0, 1):
        idx = list(range(kind, count, 2))
        if not idx:
            continue
        envs = make_envs(env_id, split, len(idx), steps, [fixed[i] for i in idx] if fixed else None)
        act_dim = envs[0].action_space.shape[0]
        agent_seed = _seed(seed, purpose, 100 + kind)
        agent = (RandomAgent(act_dim, len(idx), seed=agent_seed) if kind == 0
                 else CorrelatedAgent(act_dim, len(idx), seed=agent_seed, rho=spec.rho, sigma=spec.sigma))
        eps = rollout(envs, agent, steps, [_seed(seed, purpose, i) for i in idx])
        for i, ep in zip(idx, eps):
            episodes[i] = ep
        for env in envs:
            env.close()
    return [ep for ep in episodes if ep is not None]


def repeated_train_settings(spec: DataSpec) -> list[dict] | None:
    """None (each episode draws its setting at reset) or, with ``episodes_per_setting`` k > 1, ceil(episodes / k)
    train-split settings drawn without replacement (with, if the split has fewer), each pinned for k consecutive
    episodes, so every env holds k episodes: one random-action and one AR(1) episode for k = 2."""
    k = spec.episodes_per_setting
    if k == 1:
        return None
    grid = env_class(spec.env).space.settings("train")
    n = -(-spec.episodes // k)
    pick = np.random.default_rng(_seed(spec.seed, 4)).choice(len(grid), size=n, replace=n > len(grid))
    return [grid[i] for i in pick for _ in range(k)][: spec.episodes]


def generate_datasets(spec: DataSpec) -> dict[str, TrajectoryStore]:
    """{"train", "test", "heldout"}: TrajectoryStores generated from ``spec`` (deterministic)."""
    spec.validate()
    L = spec.episode_length
    train = _collect(spec.env, "train", spec.episodes, L, spec.seed, 1, spec, repeated_train_settings(spec))
    heldout = _collect(spec.env, "train", spec.heldout_episodes, L, spec.seed, 2, spec)
    settings = evaluation_settings(spec.env, "test", spec.settings)
    fixed = [s for s in settings for _ in range(spec.test_episodes)]
    test = _collect(spec.env, "test", len(fixed), L, spec.seed, 3, spec, fixed)  # setting by setting
    return {"train": TrajectoryStore(train), "test": TrajectoryStore(test), "heldout": TrajectoryStore(heldout)}


def dataset_dir(spec: DataSpec, cache_dir: str | os.PathLike) -> Path:
    return Path(cache_dir) / f"{env_info(spec.env).alias}-{spec.key()}"


def load_or_generate(spec: DataSpec, cache_dir: str | os.PathLike, log: Callable[[str], None] = lambda m: None
                     ) -> tuple[Path, dict[str, TrajectoryStore]]:
    """The cached datasets of ``spec`` (``<cache>/<alias>-<hash>/{train,test,heldout}/``), generated if absent."""
    root = dataset_dir(spec, cache_dir)
    marker = root / "spec.json"
    if marker.exists():
        try:
            return root, {name: TrajectoryStore.load(root / name) for name in ("train", "test", "heldout")}
        except (OSError, ValueError) as exc:
            log(f"modelbench: cached data at {root} unreadable ({exc}); regenerating")
    t0 = time.perf_counter()
    stores = generate_datasets(spec)
    for name, store in stores.items():
        store.save(root / name)
    atomic_write_text(marker, json.dumps({**dataclasses.asdict(spec), "version": DATA_VERSION}, indent=2) + "\n")
    log(f"modelbench: generated {sum(len(s) for s in stores.values())} episodes in {time.perf_counter() - t0:.1f} s "
        f"-> {root}")
    return root, stores


def run_buffer(run_dir: str | os.PathLike) -> tuple[C.RunConfig, Path]:
    """(config, buffer dir) of a run directory made by `domino train`; RunDirError if it is not one."""
    cfg = load_run_config(Path(run_dir))  # RunDirError: missing / not a run directory / corrupt
    buffer = Path(run_dir) / BUFFER
    if not buffer.is_dir() or not any(buffer.glob("episode_*.npz")):
        raise RunDirError(f"{str(run_dir)!r} is not a run directory with data (no episodes in {BUFFER}/)")
    return cfg, buffer


def split_by_setting(store: TrajectoryStore) -> dict[str, TrajectoryStore]:
    """One store per env_key (in order of first appearance)."""
    return {key: TrajectoryStore([store.episodes[i] for i in store.episodes_of(key)]) for key in store.env_keys()}
