"""`domino modelbench`: an offline world-model benchmark on fixed datasets.

Every method trains on the SAME fixed dataset with the SAME budget and is scored on fixed evaluation
data, so differences are the models', not the data collection's (the model-based loop's data depend
on each method's own planner).

Data (generated deterministically from a seed and cached, or the buffer of an existing run):

* behaviour policy: half the episodes uniform random actions in [-1, 1] (``RandomAgent``), half
  temporally correlated actions (``CorrelatedAgent``: a_t = ρ a_{t-1} + sqrt(1-ρ²) σ ε_t, ε ~ N(0, 1),
  ρ = 0.9, σ = 0.6, clipped to [-1, 1]); even episode indices are random, odd ones correlated;
* ``train``: train-split episodes (confounders drawn per episode from the train split's sets);
* ``test``: every test setting (``evaluation_settings(env, "test", mode)``, corners by default), a few
  episodes each; ``heldout``: train-split episodes from other seeds than ``train`` (the
  "train settings" row).

Metrics per evaluation setting (see ``evaluate_model``): one-step MSE (``Trainer.one_step_error``:
members' mean, adaptive head, raw obs space) beside the zero-change predictor's (s' = s); NLL of the
adaptive head (normalised target, mean over members); k-step open-loop MSE (k = 5, 15, 30): from
every start t (t ≥ ``model.history``, stride 10) each ensemble member propagates its own mean
prediction with the real actions (no sampling), context fixed to the encoder's output on the real
history before t and the head chosen adaptively from the transitions before t (as the planner does);
the error at step k is that of the members' average. Context methods also get a linear-probe R²
matrix (each context c_i and the whole context → each confounder, fit on half the episodes, scored
on the other half), a nearest-centroid environment accuracy, and the norm of the encoder's gradient
from each loss term.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import torch

from domino import config as C
from domino.data.processing import model_target, next_obs_from_target
from domino.data.store import Episode, TrajectoryStore, confounder_vector
from domino.data.windows import ContrastiveSampler, WindowSampler
from domino.objectives import gaussian_nll
from domino.utils import atomic_write_bytes, atomic_write_text

KS: tuple[int, ...] = (5, 15, 30)  # open-loop horizons (the presets' planning horizons)
DEFAULT_METHODS: tuple[str, ...] = ("vanilla", "cadm", "tmcl", "mino", "domino", "oracle-context")
ORACLE_METHOD = "oracle-context"
DATA_VERSION = 1  # bump when the generation procedure changes (invalidates the cache)
_CHUNK = 4096


# ----------------------------------------------------------------------------------------------
# behaviour policy
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# datasets
# ----------------------------------------------------------------------------------------------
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
    from domino.planning import RandomAgent
    from domino.training.rollout import make_envs, rollout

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
    from domino.envs.registry import env_class

    k = spec.episodes_per_setting
    if k == 1:
        return None
    grid = env_class(spec.env).space.settings("train")
    n = -(-spec.episodes // k)
    pick = np.random.default_rng(_seed(spec.seed, 4)).choice(len(grid), size=n, replace=n > len(grid))
    return [grid[i] for i in pick for _ in range(k)][: spec.episodes]


def generate_datasets(spec: DataSpec) -> dict[str, TrajectoryStore]:
    """{"train", "test", "heldout"}: TrajectoryStores generated from ``spec`` (deterministic)."""
    from domino.training.rollout import evaluation_settings

    spec.validate()
    L = spec.episode_length
    train = _collect(spec.env, "train", spec.episodes, L, spec.seed, 1, spec, repeated_train_settings(spec))
    heldout = _collect(spec.env, "train", spec.heldout_episodes, L, spec.seed, 2, spec)
    settings = evaluation_settings(spec.env, "test", spec.settings)
    fixed = [s for s in settings for _ in range(spec.test_episodes)]
    test = _collect(spec.env, "test", len(fixed), L, spec.seed, 3, spec, fixed)  # setting by setting
    return {"train": TrajectoryStore(train), "test": TrajectoryStore(test), "heldout": TrajectoryStore(heldout)}


def dataset_dir(spec: DataSpec, cache_dir: str | os.PathLike) -> Path:
    from domino.envs import env_info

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
    from domino.runs import BUFFER, RunDirError, load_run_config

    cfg = load_run_config(Path(run_dir))  # RunDirError: missing / not a run directory / corrupt
    buffer = Path(run_dir) / BUFFER
    if not buffer.is_dir() or not any(buffer.glob("episode_*.npz")):
        raise RunDirError(f"{str(run_dir)!r} is not a run directory with data (no episodes in {BUFFER}/)")
    return cfg, buffer


def split_by_setting(store: TrajectoryStore) -> dict[str, TrajectoryStore]:
    """One store per env_key (in order of first appearance)."""
    return {key: TrajectoryStore([store.episodes[i] for i in store.episodes_of(key)]) for key in store.env_keys()}


# ----------------------------------------------------------------------------------------------
# per-window scores, adaptive heads, open-loop errors
# ----------------------------------------------------------------------------------------------
def _offsets(store: TrajectoryStore) -> tuple[np.ndarray, np.ndarray]:
    lengths = np.array([ep.length for ep in store.episodes], dtype=np.int64)
    return lengths, np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)


def _window_index(store: TrajectoryStore) -> tuple[np.ndarray, np.ndarray]:
    """(episode [W], t [W]) of every window of the store in store order."""
    lengths, _ = _offsets(store)
    episode = np.repeat(np.arange(len(lengths)), lengths)
    t = np.concatenate([np.arange(n) for n in lengths]) if len(lengths) else np.zeros(0, np.int64)
    return episode, t


@torch.no_grad()
def window_scores(trainer, store: TrajectoryStore) -> tuple[torch.Tensor, torch.Tensor]:
    """(mse [W, H], nll [W, H]) per window in store order: the raw squared error of the members' mean
    prediction (mean over dims; the quantity ``Trainer.one_step_error`` scores) and the Gaussian NLL of
    the normalised target (mean over dims and members), each with the context of the real history before t."""
    wm, spec, cfg = trainer.world_model, trainer.model_spec, trainer.config
    was = wm.training
    wm.eval()
    sampler = WindowSampler(store, cfg.history, 1, np.random.default_rng(0), trainer.device)
    episode, t = _window_index(store)
    mse, nll = [], []
    for i in range(0, len(t), _CHUNK):
        b = sampler.gather(episode[i : i + _CHUNK], t[i : i + _CHUNK])
        ctx = wm.encode(b.history)
        obs, act = (x[:, :1].unsqueeze(0).expand(wm.ensemble_size, -1, -1, -1) for x in (b.obs, b.act))
        mean_n, logvar = wm.forward_normalised(obs, act, ctx, None)  # [E, B, 1, H, o]
        target = wm.target_norm(model_target(b.obs[:, :1], b.next_obs[:, :1], spec))  # [B, 1, o]
        nll.append(gaussian_nll(mean_n, logvar, target[None, :, :, None].expand_as(mean_n)).mean(0)[:, 0])
        raw = wm.target_norm.inverse(mean_n.mean(0))  # [B, 1, H, o]
        pred = next_obs_from_target(b.obs[:, :1, None].expand_as(raw), raw, spec)
        mse.append((pred - b.next_obs[:, :1, None]).square().mean(-1)[:, 0])
    wm.train(was)
    return torch.cat(mse), torch.cat(nll)


def adaptive_heads(err: torch.Tensor, store: TrajectoryStore, head_window: int = 10) -> torch.Tensor:
    """[W] long: per window the head with the lowest summed error over the episode's previous ``head_window``
    transitions (head 0 where there are none) — the planner's choice and ``Trainer.one_step_error``'s."""
    if err.shape[1] == 1:
        return torch.zeros(err.shape[0], dtype=torch.long, device=err.device)
    err = err.double()
    lengths, offsets = _offsets(store)
    csum = torch.cat([err.new_zeros(1, err.shape[1]), err.cumsum(0)])
    idx = np.arange(offsets[-1])
    start = offsets[np.repeat(np.arange(len(lengths)), lengths)]
    lo = torch.from_numpy(np.maximum(start, idx - head_window)).to(err.device)
    past = csum[torch.from_numpy(idx).to(err.device)] - csum[lo]
    return past.argmin(1)


@torch.no_grad()
def open_loop_errors(
    trainer, store: TrajectoryStore, ks: Iterable[int] = KS, stride: int = 10, start_min: int | None = None,
    head_window: int = 10, heads: torch.Tensor | None = None,
) -> dict[int, float]:
    """{k: MSE at step k} of k-step open-loop predictions, raw obs space, mean over dims and starts.

    Starts: t = start_min, start_min + stride, ... with t + k ≤ T (``start_min`` default: ``model.history``,
    a full history window). Each ensemble member propagates its own mean prediction with the real actions;
    the error is that of the members' average at step k. The context is computed once from the real history
    before t and held fixed; the head is the adaptive choice at t (``heads`` [W], default from
    ``window_scores``). Batched over starts × members; only the k steps loop.
    """
    ks = sorted({int(k) for k in ks})
    if not ks or ks[0] < 1:
        raise ValueError(f"k must be >= 1, got {ks}")
    wm, spec, cfg = trainer.world_model, trainer.model_spec, trainer.config
    start_min = cfg.history if start_min is None else int(start_min)
    if heads is None:
        heads = adaptive_heads(window_scores(trainer, store)[0], store, head_window)
    lengths, offsets = _offsets(store)
    ep_s, t_s = [], []
    for e, T in enumerate(lengths):
        t = np.arange(start_min, T, stride)
        ep_s.append(np.full(len(t), e)), t_s.append(t)
    episode, t0 = np.concatenate(ep_s).astype(np.int64), np.concatenate(t_s).astype(np.int64)
    kmax, E = ks[-1], wm.ensemble_size
    sums = {k: 0.0 for k in ks}
    counts = {k: 0 for k in ks}
    if len(t0) == 0:
        return {k: float("nan") for k in ks}
    was = wm.training
    wm.eval()
    sampler = WindowSampler(store, cfg.history, 1, np.random.default_rng(0), trainer.device)
    obs_all = [torch.from_numpy(ep.obs) for ep in store.episodes]
    act_all = [torch.from_numpy(ep.act) for ep in store.episodes]
    obs_cat = torch.cat(obs_all).to(trainer.device)  # row start[e] + j = obs_j of episode e
    act_cat = torch.cat(act_all).to(trainer.device)
    obs_start = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)
    for i in range(0, len(t0), _CHUNK):
        ep, t = episode[i : i + _CHUNK], t0[i : i + _CHUNK]
        S = len(t)
        b = sampler.gather(ep, t)
        ctx = wm.encode(b.history)  # [S, C], fixed over the horizon
        head = heads[torch.from_numpy(offsets[ep] + t).to(heads.device)].to(trainer.device)  # [S]
        j = t[:, None] + np.arange(kmax)  # [S, kmax] action index
        T = lengths[ep][:, None]
        valid = torch.from_numpy(j < T).to(trainer.device)  # step j+1 exists
        a_rows = torch.from_numpy(offsets[ep][:, None] + np.minimum(j, T - 1)).to(trainer.device)
        o_rows = torch.from_numpy(obs_start[ep][:, None] + np.minimum(j + 1, T)).to(trainer.device)
        acts, truth = act_cat[a_rows], obs_cat[o_rows]  # [S, kmax, a], [S, kmax, o]
        s = b.obs[:, 0][None, :, None, :].expand(E, S, 1, b.obs.shape[-1]).contiguous()  # [E, S, 1, o]
        for step in range(kmax):
            a = acts[:, step][None, :, None, :].expand(E, S, 1, acts.shape[-1])
            mean_n, _ = wm.forward_normalised(s, a, ctx, head)  # [E, S, 1, o]
            s = next_obs_from_target(s, wm.target_norm.inverse(mean_n), spec)
            k = step + 1
            if k in sums:
                err = (s.mean(0)[:, 0] - truth[:, step]).square().mean(-1).double()  # [S]
                ok = valid[:, step]
                sums[k] += float(err[ok].sum())
                counts[k] += int(ok.sum())
    wm.train(was)
    return {k: sums[k] / counts[k] if counts[k] else float("nan") for k in ks}


def zero_change_error(store: TrajectoryStore) -> float:
    """Mean over transitions and dims of (s_{t+1} − s_t)²: the error of predicting no change."""
    d = np.concatenate([np.diff(ep.obs.astype(np.float64), axis=0) for ep in store.episodes])
    return float(np.mean(d**2))


def zero_change_kstep(store: TrajectoryStore, ks: Iterable[int] = KS, stride: int = 10, start_min: int = 10
                      ) -> dict[int, float]:
    """{k: mean of (s_{t+k} − s_t)²} over the open-loop starts of ``open_loop_errors`` (the zero-change line)."""
    out = {}
    for k in sorted({int(k) for k in ks}):
        d = [ep.obs[t + k].astype(np.float64) - ep.obs[t] for ep in store.episodes
             for t in range(start_min, ep.length, stride) if t + k <= ep.length]
        out[k] = float(np.mean(np.square(d))) if d else float("nan")
    return out


def evaluate_model(trainer, store: TrajectoryStore, ks: Iterable[int] = KS, stride: int = 10,
                   head_window: int = 10) -> dict[str, Any]:
    """One evaluation set's numbers: one_step, zero_change, ratio, nll, kstep {k: mse}, transitions."""
    mse, nll = window_scores(trainer, store)
    heads = adaptive_heads(mse, store, head_window)
    one_step = trainer.one_step_error(store, head_window=head_window)
    zero = zero_change_error(store)
    return {
        "one_step": one_step,
        "zero_change": zero,
        "x_zero_change": one_step / zero if zero > 0 else float("nan"),
        "nll": float(nll.gather(1, heads[:, None].to(nll.device))[:, 0].double().mean()),
        "kstep": {str(k): v for k, v in open_loop_errors(trainer, store, ks, stride, None, head_window, heads).items()},
        "kstep_zero_change": {str(k): v for k, v in
                              zero_change_kstep(store, ks, stride, trainer.config.history).items()},
        "transitions": int(store.num_steps),
        "episodes": len(store),
    }


# ----------------------------------------------------------------------------------------------
# context probes
# ----------------------------------------------------------------------------------------------
def context_groups(trainer) -> list[tuple[str, slice]]:
    """Named column groups of the context: c_1..c_N (domino), one column per confounder (oracle-context),
    or none (one entangled context: tmcl, cadm, mino). The whole context is added by the probe."""
    cfg, width = trainer.config, int(trainer.world_model.context_size)
    if cfg.method == "domino" and cfg.num_contexts > 1:
        d = cfg.context_dim
        return [(f"c{i + 1}", slice(i * d, (i + 1) * d)) for i in range(cfg.num_contexts)]
    if getattr(cfg, "uses_true_confounders", False) and width > 1:
        return [(f"c{i + 1}", slice(i, i + 1)) for i in range(width)]
    return []


def probe_split(store: TrajectoryStore) -> np.ndarray:
    """[num_episodes] bool, True = the probe's fit half. An env with several episodes: its first half (in store
    order) fits, the rest is scored; envs with one episode (random train-split draws) alternate in pairs
    (fit, fit, score, score, ...). Consecutive episodes alternate random / correlated actions, so both halves
    hold both behaviour policies."""
    fit = np.zeros(len(store), dtype=bool)
    singles = []
    for key in store.env_keys():
        idx = store.episodes_of(key)
        if len(idx) == 1:
            singles.append(idx[0])
        else:
            fit[idx[: len(idx) // 2]] = True
    for k, i in enumerate(singles):
        fit[i] = (k // 2) % 2 == 0
    return fit


def _r2(y: np.ndarray, pred: np.ndarray) -> float:
    ss_tot = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / ss_tot if ss_tot > 0 else float("nan")


RIDGE_ALPHAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)  # relative to the number of fit rows


def _ridge_fit(x: np.ndarray, y: np.ndarray, alpha: float):
    """Ridge y ~ x on features standardised on ``x`` (bias unpenalised); returns predict(x_new)."""
    mu, sd = x.mean(0), x.std(0)
    sd = np.where(sd > 1e-8, sd, 1.0)
    design = lambda z: np.concatenate([(z - mu) / sd, np.ones((len(z), 1))], 1)  # noqa: E731
    xf = design(x)
    reg = alpha * len(xf) * np.eye(xf.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(xf.T @ xf + reg, xf.T @ y)
    return lambda z: design(z) @ w


def ridge_r2(x_fit: np.ndarray, y_fit: np.ndarray, x_score: np.ndarray, y_score: np.ndarray,
             groups_fit: np.ndarray | None = None, alphas: Sequence[float] = RIDGE_ALPHAS) -> np.ndarray:
    """R² [k] on (x_score, y_score) of ridge regressions y ~ x fitted on (x_fit, y_fit), one per target column.

    The ridge strength is chosen per target from ``alphas`` by 2-fold cross-validation on the fit half, the folds
    split by ``groups_fit`` (episode ids: alternate episodes), so a probe cannot win by memorising episodes.
    """
    y_fit, y_score = np.asarray(y_fit, np.float64), np.asarray(y_score, np.float64)
    best = np.full(y_fit.shape[1], alphas[0])
    if groups_fit is not None and len(alphas) > 1:
        uniq = np.unique(groups_fit)
        fold = np.isin(groups_fit, uniq[::2])
        if fold.any() and (~fold).any():
            cv = np.zeros((len(alphas), y_fit.shape[1]))
            for a_i, alpha in enumerate(alphas):
                for hold in (fold, ~fold):
                    pred = _ridge_fit(x_fit[~hold], y_fit[~hold], alpha)(x_fit[hold])
                    cv[a_i] += ((pred - y_fit[hold]) ** 2).sum(0)
            best = np.asarray(alphas)[cv.argmin(0)]
    out = []
    for j in range(y_fit.shape[1]):
        pred = _ridge_fit(x_fit, y_fit[:, j : j + 1], float(best[j]))(x_score)[:, 0]
        out.append(_r2(y_score[:, j], pred))
    return np.array(out)


@torch.no_grad()
def probe_data(trainer, stores: Sequence[TrajectoryStore], min_t: int | None = None) -> dict[str, np.ndarray]:
    """Contexts [W, C] of every window with t ≥ ``min_t`` (default ``model.history``: a full history) of the
    stores, with their episode id (unique over the stores) [W], env id [W] and confounders [W, k] (sorted names)."""
    min_t = trainer.config.history if min_t is None else min_t
    ctx, env, epi, conf, fit = [], [], [], [], []
    n_ep, env_ids = 0, {}
    names = None
    for store in stores:
        c, _ = trainer.contexts(store)
        ep, t = _window_index(store)
        keep = t >= min_t
        ctx.append(c.double().cpu().numpy()[keep])
        epi.append(ep[keep] + n_ep)
        fit.append(probe_split(store)[ep[keep]])
        keys = [store.episodes[e].env_key for e in ep[keep]]
        env.append(np.array([env_ids.setdefault(k, len(env_ids)) for k in keys], dtype=np.int64))
        table = np.stack([confounder_vector(e.confounders) for e in store.episodes]) if store.episodes else None
        conf.append(table[ep[keep]].astype(np.float64))
        names = names or sorted(store.episodes[0].confounders)
        n_ep += len(store)
    return {"context": np.concatenate(ctx), "episode": np.concatenate(epi), "env": np.concatenate(env),
            "confounders": np.concatenate(conf), "fit": np.concatenate(fit), "names": np.array(names or [])}


def probe_scores(trainer, stores: Sequence[TrajectoryStore], centroid_store: TrajectoryStore | None = None
                 ) -> dict[str, Any] | None:
    """Linear-probe R² matrices and nearest-centroid env accuracy; None for a method without context.

    Probe: ridge regression (strength by grouped CV on the fit half) of each confounder (raw and log) on each
    context group and on the whole context,
    fitted on the windows of one half of the episodes and scored on the other (``probe_split``: by episode, so
    the probe cannot memorise an episode).
    Centroids: per env of ``centroid_store`` (default the first store) the mean context of the first half of
    its windows; the second half is classified by the nearest centroid (Euclidean).
    """
    if int(trainer.world_model.context_size) == 0:
        return None
    d = probe_data(trainer, stores)
    x, y, names = d["context"], d["confounders"], [str(n) for n in d["names"]]
    fit = d["fit"]
    groups = context_groups(trainer) + [("whole", slice(0, x.shape[1]))]
    out: dict[str, Any] = {"rows": [g for g, _ in groups], "confounders": names, "windows": int(len(x))}
    targets = {"raw": y}
    if (y > 0).all():
        targets["log"] = np.log(y)
    for tname, yy in targets.items():
        out[f"r2_{tname}"] = r2_matrix(x, yy, [sl for _, sl in groups], fit, d["episode"]).tolist()
    raw = np.array(out["r2_raw"])
    out["r2_whole"] = float(np.nanmean(raw[-1]))
    # per confounder the best single context c_i (None for a method with one entangled context)
    out["r2_best_ci"] = float(np.nanmean(np.nanmax(raw[:-1], 0))) if len(groups) > 1 else None
    cd = probe_data(trainer, [centroid_store if centroid_store is not None else stores[0]])
    out["centroid_acc"], out["centroid_chance"] = centroid_accuracy(cd["context"], cd["env"])
    return out


def r2_matrix(x: np.ndarray, y: np.ndarray, groups: Sequence[slice], fit: np.ndarray, episode: np.ndarray
              ) -> np.ndarray:
    """The probe's R² matrix [len(groups), k]: per column group of ``x`` [W, C] (a context c_i, or the whole
    context) and per target column of ``y`` [W, k] (a confounder), ``ridge_r2`` fitted on the rows ``fit``
    (grouped CV by ``episode``) and scored on the others. R² ≤ 1; below 0 = worse than the score half's mean."""
    fit = np.asarray(fit, dtype=bool)
    return np.array([ridge_r2(x[fit][:, sl], y[fit], x[~fit][:, sl], y[~fit], np.asarray(episode)[fit])
                     for sl in groups]).reshape(len(groups), y.shape[1])


def centroid_accuracy(x: np.ndarray, env: np.ndarray) -> tuple[float, float]:
    """(accuracy, chance) of nearest-centroid env classification: per env the mean of the first half of its
    rows (in order) is the centroid; the second halves are classified by the nearest one (Euclidean)."""
    first = np.zeros(len(env), dtype=bool)
    for v in np.unique(env):
        idx = np.flatnonzero(env == v)
        first[idx[: len(idx) // 2]] = True
    envs = np.unique(env)
    cent = np.stack([x[first & (env == v)].mean(0) for v in envs])
    dist = ((x[~first][:, None, :] - cent[None]) ** 2).sum(-1)
    return float((envs[dist.argmin(1)] == env[~first]).mean()), 1.0 / len(envs)


# ----------------------------------------------------------------------------------------------
# encoder gradient norm per loss term
# ----------------------------------------------------------------------------------------------
def encoder_grad_norms(trainer, store: TrajectoryStore, num_batches: int = 4, seed: int = 0) -> dict[str, float] | None:
    """L2 norm of ∂(term)/∂(encoder parameters) per loss term, mean over ``num_batches`` fixed batches.

    The terms are the trainer's own (``Trainer.loss_terms``), weighted as its step adds them: ``pred`` = E·L_pred
    (multiple-choice NLL with the head assignment the next training call would use, per ``model.head_assignment``;
    uniform member weights instead of bootstrap counts; positives per ``model.positive``, anchors per
    ``model.anchor_padding``), ``backward`` = w_b·E·L_back (cadm), ``nce`` = w_nce·L_NCE, and for domino its parts
    ``nce_traj`` (−w·Σ_i I(c_i; T)) and ``nce_cross`` (+w·the cross penalty of ``model.cross_mi``); for ria
    ``ria_dist`` = w_d·E·(mean same-episode intervention distance, in the dynamics loss) and ``ria_relation`` =
    w_r·(relational BCE, its own optimiser), on a pair batch drawn as the trainer draws it (``Trainer.pair_batch``)
    from this function's RNG. ``ratio_nce_pred`` = |∇nce| / |∇pred|. No optimiser step. None without a learned
    encoder.
    """
    cfg, wm = trainer.config, trainer.world_model
    if wm.encoder is None:
        return None
    params = [p for p in wm.encoder.parameters() if p.requires_grad]
    if not params:
        return None
    rng = np.random.default_rng(seed)
    sampler = WindowSampler(store, cfg.history, cfg.future, rng, trainer.device)
    contrastive = None
    if cfg.nce != "none" and len(store.env_keys()) >= 2:
        contrastive = ContrastiveSampler(store, cfg.history, cfg.num_negatives, rng, trainer.device,
                                         positive=cfg.positive)
    assigned = cfg.num_heads > 1 and trainer.train_calls > 0  # the next train() call is not the warm-up
    per_member = assigned and cfg.head_assignment == "batch_per_member"
    was = wm.training
    wm.train()
    head_of_window = trainer.head_of_window(store) if assigned and not per_member else None
    lengths, offsets = trainer.window_offsets(store)
    lengths_t, offsets_t = torch.from_numpy(lengths).to(trainer.device), torch.from_numpy(offsets).to(trainer.device)
    sums: dict[str, float] = {}
    for _ in range(num_batches):
        batch = sampler.sample(cfg.batch_size)
        step_index, _ = trainer.window_index(batch, lengths_t, offsets_t)
        heads = None if head_of_window is None else head_of_window[step_index]
        pairs = trainer.pair_batch(sampler, lengths, batch, rng) if cfg.uses_relation else None
        boot = torch.ones(cfg.ensemble_size, len(batch), device=trainer.device)
        lt = trainer.loss_terms(batch, boot, heads, contrastive, batch_heads=per_member, pairs=pairs)
        terms = {"pred": lt.dynamics["pred"], **{k: lt.dynamics[k] for k in ("backward", "nce", "ria_dist")
                                                  if k in lt.dynamics}, **lt.parts}
        if cfg.backward_weight == 0:
            terms.pop("backward", None)
        if lt.relation is not None:
            terms["ria_relation"] = lt.relation
        for name, term in terms.items():
            grads = torch.autograd.grad(term, params, retain_graph=True, allow_unused=True)
            norm = math.sqrt(sum(float(g.double().square().sum()) for g in grads if g is not None))
            sums[name] = sums.get(name, 0.0) + norm
    wm.train(was)
    trainer.optimizer.zero_grad(set_to_none=True)
    out = {k: v / num_batches for k, v in sums.items()}
    if "nce" in out and out.get("pred", 0) > 0:
        out["ratio_nce_pred"] = out["nce"] / out["pred"]
    return out


# ----------------------------------------------------------------------------------------------
# one (method, seed)
# ----------------------------------------------------------------------------------------------
def split_epochs(epochs: int, calls: int) -> list[int]:
    """``epochs`` spread over ``calls`` train() calls as evenly as possible (earlier calls get the extra)."""
    if calls < 1:
        raise ValueError(f"--calls must be >= 1, got {calls}")
    return [epochs // calls + (1 if i < epochs % calls else 0) for i in range(calls)]


def bench_trainer(trainer, train_store: TrajectoryStore, test_store: TrajectoryStore,
                  heldout_store: TrajectoryStore | None = None, calls: int = 2, ks: Iterable[int] = KS,
                  stride: int = 10, grad_batches: int = 4) -> dict[str, Any]:
    """Train ``trainer`` on ``train_store`` (``model.epochs`` over ``calls`` train() calls) and score it.

    Returns {"train": {...}, "settings": {env_key: metrics}, "test_mean": metrics averaged over the test
    settings (each weighs the same), "train_settings": metrics on ``heldout_store``, "probe", "grad_norms"}.
    """
    ks = tuple(ks)
    t0 = time.perf_counter()
    losses = []
    for n in split_epochs(trainer.config.epochs, calls):
        hist = trainer.train(train_store, epochs=n)
        if hist:
            losses.append(hist[-1])
    train_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    settings = {key: evaluate_model(trainer, s, ks, stride) for key, s in split_by_setting(test_store).items()}
    result: dict[str, Any] = {
        "train": {"seconds": train_s, "epochs": trainer.epochs_done, "calls": trainer.train_calls,
                  "steps": trainer.steps_done, "last_epoch_losses": losses},
        "settings": settings,
        "test_mean": mean_metrics(list(settings.values())),
        "train_settings": evaluate_model(trainer, heldout_store, ks, stride) if heldout_store is not None else None,
    }
    probe_stores = [test_store] + ([heldout_store] if heldout_store is not None else [])
    result["probe"] = probe_scores(trainer, probe_stores, centroid_store=test_store)
    result["grad_norms"] = encoder_grad_norms(trainer, train_store, grad_batches)
    result["eval_seconds"] = time.perf_counter() - t1
    return result


def mean_metrics(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-key mean of metric dicts (nested kstep too)."""
    out: dict[str, Any] = {}
    for key in ("one_step", "zero_change", "x_zero_change", "nll"):
        out[key] = float(np.mean([r[key] for r in rows]))
    for key in ("kstep", "kstep_zero_change"):
        out[key] = {k: float(np.mean([r[key][k] for r in rows])) for k in rows[0][key]}
    out["transitions"] = int(sum(r["transitions"] for r in rows))
    out["episodes"] = int(sum(r["episodes"] for r in rows))
    return out


def _job(args: dict) -> dict:
    """Worker: one (method, seed) on the datasets in ``args`` (spawned process, one torch thread)."""
    from domino.training.loop import make_trainer

    torch.set_num_threads(int(args.get("threads", 1)))
    cfg = C.from_dict(args["cfg"])
    t0 = time.perf_counter()
    train = TrajectoryStore.load(args["train_dir"])
    test = TrajectoryStore.load(args["test_dir"])
    heldout = TrajectoryStore.load(args["heldout_dir"])
    trainer = make_trainer(cfg)
    res = bench_trainer(trainer, train, test, heldout, calls=args["calls"], ks=args["ks"], stride=args["stride"])
    res.update(method=cfg.method, seed=cfg.seed, wall_s=time.perf_counter() - t0)
    return res


# ----------------------------------------------------------------------------------------------
# the whole benchmark
# ----------------------------------------------------------------------------------------------
def parse_seeds(text: str) -> list[int]:
    """"0-2" -> [0, 1, 2]; "0,3,5-6" -> [0, 3, 5, 6]."""
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part[1:]:
                lo, hi = part.split("-", 1) if not part.startswith("-") else (part, part)
                if int(hi) < int(lo):
                    raise ValueError
                seeds += list(range(int(lo), int(hi) + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"malformed --seeds {text!r}; expected e.g. 0-2 or 0,1,2") from None
    if not seeds:
        raise ValueError(f"--seeds {text!r} names no seed")
    if min(seeds) < 0:
        raise ValueError(f"malformed --seeds {text!r}: seeds are >= 0")
    return sorted(dict.fromkeys(seeds))


def parse_methods(text: str | Sequence[str]) -> list[str]:
    from domino.config import closest
    from domino.methods import METHODS

    items = [m.strip() for m in (text.split(",") if isinstance(text, str) else text) if m.strip()]
    if not items:
        raise ValueError(f"no method given for modelbench; valid: {', '.join(METHODS)}")
    return list(dict.fromkeys(closest(m, tuple(METHODS), "method") for m in items))  # case-insensitive


def default_methods() -> list[str]:
    from domino.methods import METHODS

    return [m for m in DEFAULT_METHODS if m in METHODS]


def job_file(out: Path, job: dict[str, Any], data_id: str) -> Path:
    """``out/jobs/<method>-s<seed>-<hash>.json``: one (method, seed) result, named by everything that determines
    it (the data's key, or the buffer's path and size; the full config; the train calls, k-step horizons, stride)."""
    keyed = {"data": data_id, "version": DATA_VERSION, **{k: job[k] for k in ("cfg", "calls", "ks", "stride")}}
    digest = hashlib.sha256(json.dumps(keyed, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return Path(out) / "jobs" / f"{job['cfg']['method']}-s{job['cfg']['seed']}-{digest}.json"


def run_modelbench(
    env: str | None = None,
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    preset: str = "fast",
    overrides: dict[str, Any] | None = None,
    data: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    episodes: int = 60,
    episode_length: int = 200,
    test_episodes: int = 4,
    heldout_episodes: int = 16,
    settings: str = "corners",
    data_seed: int = 0,
    cache_dir: str | os.PathLike = "runs/modelbench/_data",
    jobs: int | None = None,
    calls: int = 2,
    episodes_per_setting: int = 1,
    ks: Sequence[int] = KS,
    stride: int = 10,
    log: Callable[[str], None] = lambda m: print(m, file=sys.stderr, flush=True),
    reuse: bool = True,
) -> dict[str, Any]:
    """Build the datasets, train/score every (method, seed), write modelbench.{json,md,png}; returns the JSON.

    Each finished (method, seed) is written to ``out/jobs/`` at once (see ``job_file``), so a killed benchmark
    resumes and a rerun with more seeds or methods into the same ``out`` trains only what is new; ``reuse=False``
    retrains everything.
    """
    from domino.envs import env_info

    t_start = time.perf_counter()
    methods = parse_methods(methods) if methods is not None else default_methods()
    overrides = dict(overrides or {})
    run_env = None
    if data is not None:
        run_cfg, buffer = run_buffer(data)
        run_env = run_cfg.env
        if env is not None and env_info(env).id != run_env:
            raise ValueError(f"--env {env} differs from the run's env {run_env} (--data {data})")
    if env is None and run_env is None:
        raise ValueError("--env is required (or --data RUN_DIR, whose env is used)")
    env_id = env_info(env if env is not None else run_env).id
    alias = env_info(env_id).alias
    configs = {(m, s): C.build_config(env_id, m, preset, s, overrides) for m in methods for s in seeds}  # validate first
    spec = DataSpec(env_id, episodes, episode_length, test_episodes, heldout_episodes, settings, seed=data_seed,
                    episodes_per_setting=episodes_per_setting).validate()
    if calls < 1:
        raise ValueError(f"--calls must be >= 1, got {calls}")
    history = max(int(c.model.get("history", 0)) for c in configs.values())
    if ks and spec.episode_length < history + max(ks):  # no k-step start in an episode: nan scores, a failing plot
        raise ValueError(f"--episode-length {spec.episode_length} is too short for the {max(ks)}-step errors: need at "
                         f"least model.history + {max(ks)} = {history + max(ks)} steps")
    root, stores = load_or_generate(spec, cache_dir, log)
    train_dir = root / "train"
    if data is not None:
        train_dir = buffer
        n_train = len(TrajectoryStore.load(buffer))
    else:
        n_train = len(stores["train"])
    out = Path(out) if out is not None else Path("runs/modelbench") / alias
    jobs = max(1, min(jobs if jobs is not None else min(2, os.cpu_count() or 1), len(configs)))
    any_cfg = next(iter(configs.values()))
    log(f"modelbench: {alias}, methods {', '.join(methods)}, seeds {list(seeds)}, preset {preset}, "
        f"epochs {any_cfg.model['epochs']} in {calls} train() call(s), train data {n_train} episodes "
        f"({'run buffer ' + str(buffer) if data is not None else root}), {jobs} process(es) x 1 thread")
    # longest jobs first (ria's P x P intervention, cadm's backward model, the contrastive methods, then tmcl),
    # so the pool ends together
    cost = {"ria": 0, "cadm": 1, "domino": 2, "mino": 3, "tmcl": 4}
    ordered = sorted(configs.values(), key=lambda c: (cost.get(c.method, 5), c.seed))
    args = [dict(cfg=C.to_dict(cfg), train_dir=str(train_dir), test_dir=str(root / "test"),
                 heldout_dir=str(root / "heldout"), calls=calls, ks=tuple(ks), stride=stride, threads=1)
            for cfg in ordered]
    results: list[dict] = []
    data_id = spec.key() if data is None else f"{Path(train_dir).resolve()}:{n_train}"
    files = {(a["cfg"]["method"], a["cfg"]["seed"]): job_file(out, a, data_id) for a in args}
    reused = [f for f in files.values() if f.exists()] if reuse else []
    if reused:
        log(f"modelbench: reusing {len(reused)} finished (method, seed) result(s) from {out / 'jobs'} "
            "(same data, config and budget; --fresh retrains them)")
    args = [a for a, f in zip(args, files.values()) if f not in reused]

    def done(res: dict, cached: bool = False) -> None:
        if not cached:
            atomic_write_text(files[(res["method"], res["seed"])], json.dumps(res))
        results.append(res)
        tm = res["test_mean"]
        log(f"modelbench: [{len(results)}/{len(files)}] {res['method']} seed {res['seed']}{' (reused)' if cached else ''}: "
            f"train {res['train']['seconds']:.0f} s, eval {res['eval_seconds']:.0f} s; one-step test {tm['one_step']:.4g} "
            f"({tm['x_zero_change']:.3g} x zero-change), {max(ks)}-step {tm['kstep'][str(max(ks))]:.4g}")

    for f in reused:
        done(json.loads(f.read_text()), cached=True)
    if jobs == 1 or len(args) <= 1:
        for a in args:
            done(_job(a))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(jobs) as pool:
            for res in pool.imap_unordered(_job, args):
                done(res)
    order = {(m, s): i for i, (m, s) in enumerate(configs)}
    results.sort(key=lambda r: order[(r["method"], r["seed"])])
    summary = summarise(results, methods, ks)
    payload = {
        "env": env_id, "alias": alias, "methods": methods, "seeds": list(seeds), "preset": preset,
        "overrides": overrides, "calls": calls, "ks": list(ks), "stride": stride,
        "data": {**dataclasses.asdict(spec), "dir": str(root), "train_source": str(train_dir),
                 "train_episodes": n_train,
                 "behaviour_policy": "even episodes uniform random in [-1, 1]; odd episodes AR(1) "
                                     f"a_t = {spec.rho} a_(t-1) + sqrt(1-{spec.rho}^2) {spec.sigma} eps, clipped"},
        "model": {m: configs[(m, seeds[0])].model for m in methods},
        "wall_s": time.perf_counter() - t_start, "jobs": jobs, "reused": len(reused),
        "summary": summary, "runs": results,
    }
    write_outputs(payload, out)
    payload["out"] = str(out)
    return payload


# ----------------------------------------------------------------------------------------------
# summary, markdown, plot
# ----------------------------------------------------------------------------------------------
def _ms(values: Sequence[float | None]) -> tuple[float, float, int]:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if len(v) == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)


def summarise(results: list[dict], methods: Sequence[str], ks: Sequence[int]) -> dict[str, Any]:
    """Per method: mean / std over seeds of the headline numbers, per-setting one-step, probe matrices."""
    out: dict[str, Any] = {}
    for m in methods:
        rs = [r for r in results if r["method"] == m]
        if not rs:
            continue
        row: dict[str, Any] = {"seeds": [r["seed"] for r in rs]}
        row["one_step_test"] = _ms([r["test_mean"]["one_step"] for r in rs])
        row["x_zero_change_test"] = _ms([r["test_mean"]["x_zero_change"] for r in rs])
        row["nll_test"] = _ms([r["test_mean"]["nll"] for r in rs])
        for k in ks:
            row[f"kstep_{k}_test"] = _ms([r["test_mean"]["kstep"][str(k)] for r in rs])
        if rs[0]["train_settings"] is not None:
            row["one_step_train"] = _ms([r["train_settings"]["one_step"] for r in rs])
            row["x_zero_change_train"] = _ms([r["train_settings"]["x_zero_change"] for r in rs])
            for k in ks:
                row[f"kstep_{k}_train"] = _ms([r["train_settings"]["kstep"][str(k)] for r in rs])
        row["one_step_by_setting"] = {s: _ms([r["settings"][s]["one_step"] for r in rs]) for s in rs[0]["settings"]}
        probes = [r["probe"] for r in rs if r["probe"] is not None]
        if probes:
            row["probe_best_ci"] = _ms([p["r2_best_ci"] for p in probes]) if probes[0]["r2_best_ci"] is not None else None
            row["probe_whole"] = _ms([p["r2_whole"] for p in probes])
            row["centroid_acc"] = _ms([p["centroid_acc"] for p in probes])
            row["centroid_chance"] = probes[0]["centroid_chance"]
            row["probe_rows"], row["probe_confounders"] = probes[0]["rows"], probes[0]["confounders"]
            for t in ("raw", "log"):
                if all(f"r2_{t}" in p for p in probes):
                    row[f"probe_r2_{t}_mean"] = np.nanmean(np.array([p[f"r2_{t}"] for p in probes]), 0).tolist()
        grads = [r["grad_norms"] for r in rs if r["grad_norms"] is not None]
        if grads:
            row["grad_norms"] = {k: _ms([g.get(k) for g in grads]) for k in grads[0]}
        row["train_seconds"] = _ms([r["train"]["seconds"] for r in rs])
        out[m] = row
    first = results[0]
    out["_zero_change"] = {
        "test": first["test_mean"]["zero_change"],
        "kstep_test": first["test_mean"]["kstep_zero_change"],
        "train": first["train_settings"]["zero_change"] if first["train_settings"] is not None else None,
        "by_setting": {s: v["zero_change"] for s, v in first["settings"].items()},
    }
    return out


def _fmt(v: float, digits: int = 3) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"


def _pm(cell: tuple[float, float, int] | None, digits: int = 3) -> str:
    if cell is None or cell[2] == 0:
        return "–"
    m, s, n = cell
    return _fmt(m, digits) if n < 2 else f"{_fmt(m, digits)} ± {_fmt(s, 2)}"


def markdown(payload: dict[str, Any]) -> str:
    """The report: headline table, per-setting one-step, probe matrices (seed-mean)."""
    S, ks = payload["summary"], payload["ks"]
    zc = S["_zero_change"]
    methods = [m for m in payload["methods"] if m in S]
    oracle = S.get(ORACLE_METHOD, {}).get("one_step_test")
    d = payload["data"]
    per = d.get("episodes_per_setting", 1)
    repeat = "" if per == 1 else f"; {per} episodes per train setting"
    lines = [
        f"# modelbench: {payload['alias']}",
        "",
        f"{len(payload['seeds'])} seed(s) {payload['seeds']}, preset `{payload['preset']}`, overrides "
        f"`{json.dumps(payload['overrides'])}`; every method: {next(iter(payload['model'].values()))['epochs']} epochs "
        f"in {payload['calls']} `train()` call(s) (the first call is the multiple-choice warm-up). Train data: "
        f"{d['train_episodes']} episodes ({d['train_source']}{repeat}); test: {len(zc['by_setting'])} test settings "
        f"({d['settings']}) x {d['test_episodes']} episodes; train settings: {d['heldout_episodes']} held-out "
        f"train-split episodes; {d['episode_length']} steps each. Behaviour policy: {d['behaviour_policy']}. "
        f"Wall time {payload['wall_s']:.0f} s with {payload['jobs']} process(es)"
        + (f" ({payload['reused']} (method, seed) results reused from earlier runs into this folder)." if payload.get("reused") else "."),
        "",
        f"Zero-change predictor (s' = s), one-step MSE: test {_fmt(zc['test'], 4)}, train settings "
        f"{_fmt(zc['train'], 4) if zc['train'] is not None else '–'}; k-step test "
        + ", ".join(f"{k}: {_fmt(zc['kstep_test'][str(k)], 4)}" for k in ks) + ". Errors are MSE in raw observation space "
        f"(mean over dims); test numbers are the mean over the test settings (× zero-change: the mean of the "
        f"per-setting ratios); ± = std over seeds. k-step: open loop from every 10th step t ≥ H_past, each member "
        f"propagating its own mean with the real actions, context and head fixed from the history before t; "
        f"the members' average is scored.",
        "",
        "| method | one-step test | × zero-change | × oracle-context | " + " | ".join(f"{k}-step test" for k in ks)
        + " | NLL test | one-step train settings (× zero-change) | probe R² best c_i / whole (mean over confounders) | centroid acc | ‖∇nce‖/‖∇pred‖ |",
        "|---|" + "---:|" * (6 + len(ks) + 2),
    ]
    for m in methods:
        r = S[m]
        x_or = "–"
        if oracle is not None and np.isfinite(oracle[0]) and oracle[0] > 0:
            x_or = _fmt(r["one_step_test"][0] / oracle[0], 3)
        train = "–"
        if "one_step_train" in r:
            train = f"{_pm(r['one_step_train'])} ({_fmt(r['x_zero_change_train'][0], 2)})"
        probe = "–"
        if "probe_whole" in r:
            best = _fmt(r["probe_best_ci"][0], 2) if r["probe_best_ci"] is not None else "–"
            probe = f"{best} / {_fmt(r['probe_whole'][0], 2)}"
        cent = f"{_fmt(r['centroid_acc'][0], 2)} (chance {_fmt(r['centroid_chance'], 2)})" if "centroid_acc" in r else "–"
        g = r.get("grad_norms", {}).get("ratio_nce_pred")
        lines.append(
            f"| {m} | {_pm(r['one_step_test'])} | {_pm(r['x_zero_change_test'], 2)} | {x_or} | "
            + " | ".join(_pm(r[f"kstep_{k}_test"]) for k in ks)
            + f" | {_pm(r['nll_test'])} | {train} | {probe} | {cent} | {_pm(g, 2) if g else '–'} |"
        )
    settings = list(zc["by_setting"])
    lines += ["", "One-step MSE per test setting (mean ± std over seeds):", "",
              "| method | " + " | ".join(settings) + " |", "|---|" + "---:|" * len(settings),
              "| zero-change | " + " | ".join(_fmt(zc["by_setting"][s], 4) for s in settings) + " |"]
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(_pm(S[m]["one_step_by_setting"][s]) for s in settings) + " |")
    grad_rows = [m for m in methods if "grad_norms" in S[m]]
    if grad_rows:
        terms = sorted({t for m in grad_rows for t in S[m]["grad_norms"] if t != "ratio_nce_pred"},
                       key=lambda t: (_GRAD_TERMS.index(t) if t in _GRAD_TERMS else 99, t))
        lines += ["", "Encoder gradient norm per loss term (trained model, 4 fixed batches of the train data; "
                  "terms weighted as in the trainer's total):", "",
                  "| method | " + " | ".join(terms) + " |", "|---|" + "---:|" * len(terms)]
        for m in grad_rows:
            lines.append(f"| {m} | " + " | ".join(_pm(S[m]["grad_norms"].get(t), 3) for t in terms) + " |")
    probe_rows = [m for m in methods if "probe_r2_raw_mean" in S[m]]
    if probe_rows:
        conf = S[probe_rows[0]]["probe_confounders"]
        has_log = all("probe_r2_log_mean" in S[m] for m in probe_rows)
        cols = list(conf) + ([f"log {c}" for c in conf] if has_log else [])
        lines += ["", "Linear-probe R² of each confounder (columns) from each context c_i and the whole context (rows), "
                  "seed mean: ridge on the windows (t ≥ H_past) of the test-setting and held-out train-split episodes, "
                  "fit on half the episodes, scored on the other half:", "",
                  "| method | context | " + " | ".join(cols) + " |", "|---|---|" + "---:|" * len(cols)]
        for m in probe_rows:
            r = S[m]
            for i, name in enumerate(r["probe_rows"]):
                vals = list(r["probe_r2_raw_mean"][i]) + (list(r["probe_r2_log_mean"][i]) if has_log else [])
                lines.append(f"| {m if i == 0 else ''} | {name} | " + " | ".join(_fmt(v, 3) for v in vals) + " |")
    return "\n".join(lines) + "\n"


_GRAD_TERMS = ["pred", "backward", "nce", "nce_traj", "nce_cross", "ria_dist", "ria_relation"]  # column order


def plot(payload: dict[str, Any]) -> bytes:
    """PNG bytes: one-step and k-step test MSE per method (log scale) with zero-change and oracle-context lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S, ks = payload["summary"], payload["ks"]
    methods = [m for m in payload["methods"] if m in S]
    cols = ["one_step_test"] + [f"kstep_{k}_test" for k in ks]
    labels = ["1-step"] + [f"{k}-step" for k in ks]
    fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols), 3.6))
    for ax, col, lab in zip(np.atleast_1d(axes), cols, labels):
        means = [S[m][col][0] for m in methods]
        stds = [S[m][col][1] for m in methods]
        ax.bar(range(len(methods)), means, yerr=stds, color=["C%d" % i for i in range(len(methods))], capsize=3)
        zero = S["_zero_change"]["test"] if col == "one_step_test" else S["_zero_change"]["kstep_test"][col.split("_")[1]]
        ax.axhline(zero, color="k", ls="--", lw=1, label="zero-change")
        if col == "one_step_test":
            ax.legend(fontsize=7)
        if ORACLE_METHOD in S:
            ax.axhline(S[ORACLE_METHOD][col][0], color="grey", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xticks(range(len(methods)), methods, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{lab} MSE (test)", fontsize=9)
    fig.suptitle(f"modelbench {payload['alias']}: mean ± std over {len(payload['seeds'])} seed(s)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_outputs(payload: dict[str, Any], out: str | os.PathLike) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "modelbench.json", json.dumps(_jsonable(payload), indent=1) + "\n")
    atomic_write_text(out / "modelbench.md", markdown(payload))
    atomic_write_bytes(out / "modelbench.png", plot(payload))
