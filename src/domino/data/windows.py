"""History windows, prediction windows and env-grouped contrastive sampling (Algorithm 1), all vectorised."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Iterator

import numpy as np
import torch

from domino.data.store import TrajectoryStore, confounder_vector

POSITIVE_MODES = ("any", "other_window", "other_episode")  # the valid model.positive (domino.methods imports it)


def _to(obj, device: torch.device | str):
    """Copy of a tensor dataclass with every tensor field moved to ``device`` (None fields stay None)."""
    return type(obj)(**{f.name: None if (v := getattr(obj, f.name)) is None else v.to(device) for f in fields(obj)})


@dataclass
class History:
    """The H_past (Δs, a) pairs before t, zero-padded at the episode start (padding at the oldest end)."""

    delta: torch.Tensor  # [..., Hp, o]  s_{k+1} - s_k (raw)
    act: torch.Tensor  # [..., Hp, a]
    mask: torch.Tensor  # [..., Hp] float, 1 = real pair, 0 = padding
    # [..., k] raw confounder values of the window's episode (sorted-name order; constant over the window);
    # None where unknown. Only the privileged oracle-context method reads them.
    confounders: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> "History":
        return _to(self, device)

    def features(self) -> torch.Tensor:
        """[..., Hp, o + a]: (Δs, a) concatenated per step (padding rows are zeros)."""
        return torch.cat([self.delta, self.act], dim=-1)

    def __getitem__(self, index) -> "History":
        """Index the leading (batch) dims."""
        conf = None if self.confounders is None else self.confounders[index]
        return History(self.delta[index], self.act[index], self.mask[index], conf)

    def reshape(self, *lead: int) -> "History":
        """The same windows with the leading (batch) dims reshaped, e.g. [E*B, Hp, .] -> [E, B, Hp, .]."""
        return History(
            self.delta.reshape(*lead, *self.delta.shape[-2:]),
            self.act.reshape(*lead, *self.act.shape[-2:]),
            self.mask.reshape(*lead, self.mask.shape[-1]),
            None if self.confounders is None else self.confounders.reshape(*lead, self.confounders.shape[-1]),
        )

    @property
    def length(self) -> int:
        return int(self.mask.shape[-1])


class ContextWindow:
    """Per-env rolling windows of the last ``length`` real (Δs, a) pairs [B, Hp, .], newest last, zero-filled
    (mask 0) after a reset: what a context encoder reads while acting (the MPC agent, PPO on a frozen encoder),
    the same windows the training batches cut from stored episodes (``WindowSampler``)."""

    def __init__(self, num_envs: int, length: int, obs_dim: int, act_dim: int, device: torch.device | str) -> None:
        self.delta = torch.zeros(num_envs, length, obs_dim, device=device)
        self.act = torch.zeros(num_envs, length, act_dim, device=device)
        self.mask = torch.zeros(num_envs, length, device=device)

    def reset(self, envs: torch.Tensor | int | slice) -> None:
        """Forget the windows of ``envs`` (a bool mask [B], an index or a slice), in place."""
        self.delta[envs], self.act[envs], self.mask[envs] = 0.0, 0.0, 0.0

    def push(self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> None:
        """Append one real transition per env: raw obs [B, o], the applied action [B, a], raw next obs [B, o]."""
        if self.mask.shape[1] == 0:
            return
        self.delta = torch.cat([self.delta[:, 1:], (next_obs - obs).unsqueeze(1)], dim=1)
        self.act = torch.cat([self.act[:, 1:], act.unsqueeze(1)], dim=1)
        self.mask = torch.cat([self.mask[:, 1:], torch.ones_like(self.mask[:, :1])], dim=1)

    def history(self, confounders: torch.Tensor | None = None) -> History:
        """The windows as the encoder's input [B, Hp, ...] (``confounders`` [B, k]: oracle-context's)."""
        return History(delta=self.delta, act=self.act, mask=self.mask, confounders=confounders)


@dataclass
class WindowBatch:
    """A batch of (history before t, next H_future transitions from t) windows."""

    history: History  # [B, Hp, ...]
    obs: torch.Tensor  # [B, Hf, o]  s_{t+j}
    act: torch.Tensor  # [B, Hf, a]  a_{t+j}
    next_obs: torch.Tensor  # [B, Hf, o]  s_{t+j+1}
    future_mask: torch.Tensor  # [B, Hf] float, 0 where t+j is past the episode end
    env_index: torch.Tensor  # [B] long, index into store.env_keys()
    episode: torch.Tensor  # [B] long
    t: torch.Tensor  # [B] long

    def to(self, device: torch.device | str) -> "WindowBatch":
        out = {f.name: getattr(self, f.name).to(device) for f in fields(self)}
        return WindowBatch(**out)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def rows(self, index) -> "WindowBatch":
        """The windows at ``index`` (a slice, index tensor or mask over the batch rows)."""
        out = {f.name: getattr(self, f.name)[index] for f in fields(self)}
        return WindowBatch(**out)


@dataclass
class ContrastiveBatch:
    """Anchor windows, a positive from the same env_key, and K-1 negatives from other env_keys."""

    anchor: History  # [B, Hp, ...]
    positive: History  # [B, Hp, ...]
    negatives: History  # [B, K-1, Hp, ...]
    anchor_env: torch.Tensor  # [B] long
    positive_env: torch.Tensor  # [B] long
    negative_env: torch.Tensor  # [B, K-1] long
    anchor_episode: torch.Tensor  # [B] long (where each window came from: episode index and its t)
    anchor_t: torch.Tensor  # [B] long
    positive_episode: torch.Tensor  # [B] long
    positive_t: torch.Tensor  # [B] long
    negative_episode: torch.Tensor  # [B, K-1] long
    negative_t: torch.Tensor  # [B, K-1] long

    def to(self, device: torch.device | str) -> "ContrastiveBatch":
        out = {f.name: getattr(self, f.name).to(device) for f in fields(self)}
        return ContrastiveBatch(**out)


def history_from_arrays(obs: np.ndarray, act: np.ndarray, t: int, length: int) -> History:
    """One history window (shapes [length, ...]) of the pairs k = t-length..t-1 from obs [>=t+1, o], act [>=t, a]."""
    obs = np.asarray(obs, dtype=np.float32)
    act = np.asarray(act, dtype=np.float32)
    if obs.ndim != 2 or act.ndim != 2:
        raise ValueError(f"history_from_arrays wants obs [T+1, o] and act [T, a], got {obs.shape}, {act.shape}")
    if t < 0 or obs.shape[0] < t + 1 or act.shape[0] < t:
        raise ValueError(f"t={t} needs obs with >= {t + 1} rows and act with >= {t} rows; got {obs.shape[0]}, {act.shape[0]}")
    if length < 1:
        raise ValueError(f"history length must be >= 1, got {length}")
    n = min(t, length)  # real pairs available
    delta = np.zeros((length, obs.shape[1]), dtype=np.float32)
    acts = np.zeros((length, act.shape[1]), dtype=np.float32)
    mask = np.zeros(length, dtype=np.float32)
    if n > 0:
        delta[length - n :] = obs[t - n + 1 : t + 1] - obs[t - n : t]
        acts[length - n :] = act[t - n : t]
        mask[length - n :] = 1.0
    return History(torch.from_numpy(delta), torch.from_numpy(acts), torch.from_numpy(mask))


class _FlatData:
    """All episodes of a store concatenated once (rebuilt when the store grows), for index-only sampling.

    History pairs live in a table with ``pad`` zero rows before each episode, so a window is one
    ``index_select`` of contiguous rows and the episode-start padding is zeros by construction.
    """

    def __init__(self, store: TrajectoryStore, device: torch.device | str, pad: int) -> None:
        if len(store) == 0:
            raise ValueError("the trajectory store is empty; collect episodes before sampling")
        eps = store.episodes
        self.pad = pad
        self.device = torch.device(device)
        self.num_episodes = len(eps)
        self.obs_dim = eps[0].obs.shape[1]
        self.lengths = np.array([ep.length for ep in eps], dtype=np.int64)  # [E] transitions T_e
        self.start = np.concatenate([[0], np.cumsum(self.lengths + 1)[:-1]]).astype(np.int64)  # [E] row of obs[0]
        act_dim = eps[0].act.shape[1]
        zero_act = np.zeros((1, act_dim), dtype=np.float32)
        obs = np.concatenate([ep.obs for ep in eps], axis=0)  # [M, o], M = Σ (T_e + 1)
        act = np.concatenate([a for ep in eps for a in (ep.act, zero_act)], axis=0)  # [M, a], aligned with obs rows
        zero_pairs = np.zeros((pad, self.obs_dim + act_dim), dtype=np.float32)
        pairs = np.concatenate(
            [p for ep in eps for p in (zero_pairs, np.concatenate([np.diff(ep.obs, axis=0), ep.act], axis=1))], axis=0
        )  # [P, o + a], P = Σ (pad + T_e): row pair_start[e] + k = (s_{k+1} - s_k, a_k)
        self.pair_start = (np.cumsum(pad + self.lengths) - self.lengths).astype(np.int64)  # [E]
        self.obs = torch.from_numpy(obs).to(self.device)
        self.act = torch.from_numpy(act).to(self.device)
        self.pairs = torch.from_numpy(pairs).to(self.device)
        # windows t = 0..T_e-1 of each episode, flattened
        self.window_offset = np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)  # [E+1]
        self.num_windows = int(self.window_offset[-1])
        # env grouping: episodes sorted by env index
        self.env_of_episode = store.env_index_per_episode()  # [E]
        self.num_envs = len(store.env_keys())
        self.env_order = np.argsort(self.env_of_episode, kind="stable")  # [E]
        counts = np.bincount(self.env_of_episode, minlength=self.num_envs)
        self.env_count = counts.astype(np.int64)  # [V]
        self.env_first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)  # [V]
        self.rank_in_env = np.empty(self.num_episodes, dtype=np.int64)  # [E] position of each episode in its env
        self.rank_in_env[self.env_order] = np.arange(self.num_episodes) - self.env_first[self.env_of_episode[self.env_order]]
        # [E, k] confounder values per episode (sorted-name order); None unless every episode has the same names
        names = {tuple(sorted(ep.confounders)) for ep in eps}
        self.confounders: torch.Tensor | None = None
        if len(names) == 1 and names != {()}:
            table = np.stack([confounder_vector(ep.confounders) for ep in eps])
            self.confounders = torch.from_numpy(table).to(self.device)

    def _idx(self, a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.int64)).to(self.device)

    def _rows(self, table: torch.Tensor, rows: np.ndarray) -> torch.Tensor:
        """table[rows] for any index shape [...] -> [..., d] (index_select is far faster than fancy indexing)."""
        return table.index_select(0, self._idx(rows.reshape(-1))).reshape(*rows.shape, table.shape[1])

    def history(self, episode: np.ndarray, t: np.ndarray, length: int) -> History:
        """Histories before t for any index shape [...] -> [..., Hp, ...]."""
        if length > self.pad:
            raise ValueError(f"history length {length} exceeds the padding {self.pad} of this sampler")
        k = t[..., None] - length + np.arange(length)  # [..., Hp] pair index within the episode (>= -pad)
        both = self._rows(self.pairs, self.pair_start[episode][..., None] + k)  # [..., Hp, o + a]
        mask = torch.from_numpy((k >= 0).astype(np.float32)).to(self.device)
        conf = None if self.confounders is None else self._rows(self.confounders, np.asarray(episode))  # [..., k]
        return History(both[..., : self.obs_dim], both[..., self.obs_dim :], mask, conf)

    def future(self, episode: np.ndarray, t: np.ndarray, length: int):
        """(obs, act, next_obs [B, Hf, .], mask [B, Hf]); steps past the end repeat the last transition."""
        j = t[:, None] + np.arange(length)  # [B, Hf]
        last = self.lengths[episode][:, None] - 1
        valid = j <= last
        rows = self.start[episode][:, None] + np.minimum(j, last)
        mask = torch.from_numpy(valid.astype(np.float32)).to(self.device)
        return self._rows(self.obs, rows), self._rows(self.act, rows), self._rows(self.obs, rows + 1), mask

    def random_episode_of_env(self, env: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A uniformly drawn episode of each given env index (any shape)."""
        pick = (rng.random(env.shape) * self.env_count[env]).astype(np.int64)
        return self.env_order[self.env_first[env] + pick]

    def random_other_episode_of_env(self, episode: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Another episode of each given episode's env, uniformly (the episode itself if it is its env's only one)."""
        env = self.env_of_episode[episode]
        count = self.env_count[env]
        pick = (rng.random(episode.shape) * np.maximum(count - 1, 1)).astype(np.int64)
        pick = np.where(count > 1, pick + (pick >= self.rank_in_env[episode]), 0)
        return self.env_order[self.env_first[env] + pick]

    def random_t(self, episode: np.ndarray, history: int, rng: np.random.Generator) -> np.ndarray:
        """A uniform t in [min(history, T_e), T_e] per episode: a full history window where the episode allows."""
        T = self.lengths[episode]
        lo = np.minimum(history, T)
        return lo + (rng.random(episode.shape) * (T - lo + 1)).astype(np.int64)

    def random_t_apart(
        self, episode: np.ndarray, t_anchor: np.ndarray, history: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """(t, ok): a t of ``episode`` as ``random_t`` draws it but with |t - t_anchor| >= history, i.e. a window
        sharing no (Δs, a) pair with the window before ``t_anchor``; uniform over those t. Where none exists
        (``ok`` False) the farthest t of the range from ``t_anchor``."""
        T = self.lengths[episode]
        lo = np.minimum(history, T)
        x0 = np.maximum(lo, t_anchor - history + 1)  # excluded (overlapping) t: [x0, x1] within [lo, T]
        x1 = np.minimum(T, t_anchor + history - 1)
        excluded = np.maximum(x1 - x0 + 1, 0)
        n_ok = T - lo + 1 - excluded
        t = lo + (rng.random(episode.shape) * np.maximum(n_ok, 1)).astype(np.int64)
        t = np.where((excluded > 0) & (t >= x0), t + excluded, t)
        farthest = np.where(np.abs(lo - t_anchor) >= np.abs(T - t_anchor), lo, T)
        ok = n_ok > 0
        return np.where(ok, t, farthest), ok


def _as_index(x) -> np.ndarray:
    """Episode / time indices (numpy, list or torch on any device) as a flat int64 array."""
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.int64).reshape(-1)


def _default_rng(generator: np.random.Generator | None) -> np.random.Generator:
    # tie an unseeded sampler to domino.utils.seed_everything (which seeds NumPy's global RNG)
    return generator if generator is not None else np.random.default_rng(np.random.randint(0, 2**31 - 1))


class _StoreView:
    """Keeps a ``_FlatData`` of the store, rebuilt whenever the store has grown."""

    def __init__(self, store: TrajectoryStore, device: torch.device | str, pad: int) -> None:
        self.store = store
        self.device = device
        self.pad = pad
        self._flat: _FlatData | None = None

    @property
    def flat(self) -> _FlatData:
        if self._flat is None or self._flat.num_episodes != len(self.store):
            self._flat = _FlatData(self.store, self.device, self.pad)
        return self._flat


class WindowSampler:
    """Uniform (episode, t) windows: the H_past pairs before t and the H_future transitions from t."""

    def __init__(
        self,
        store: TrajectoryStore,
        history: int = 10,
        future: int = 5,
        generator: np.random.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        if history < 1 or future < 1:
            raise ValueError(f"history and future must be >= 1, got {history}, {future}")
        self.store = store
        self.history = history
        self.future = future
        self.rng = _default_rng(generator)
        self._view = _StoreView(store, device, history)

    @property
    def num_windows(self) -> int:
        """Number of distinct (episode, t) windows: Σ T_e."""
        return self._view.flat.num_windows

    def gather(self, episode: np.ndarray, t: np.ndarray) -> WindowBatch:
        """The windows at the given (episode [B], t [B]) (numpy or torch), t in 0..T_e-1 (deterministic)."""
        flat = self._view.flat
        episode, t = _as_index(episode), _as_index(t)
        if episode.shape != t.shape:
            raise ValueError(f"episode and t must have the same length, got {episode.shape} and {t.shape}")
        if episode.size and (episode.min() < 0 or episode.max() >= flat.num_episodes):
            raise ValueError(f"episode index out of range [0, {flat.num_episodes})")
        if t.size and (t.min() < 0 or np.any(t >= flat.lengths[episode])):
            raise ValueError("t out of range: windows start at t in 0..T_e-1")
        hist = flat.history(episode, t, self.history)
        obs, act, next_obs, mask = flat.future(episode, t, self.future)
        return WindowBatch(
            history=hist,
            obs=obs,
            act=act,
            next_obs=next_obs,
            future_mask=mask,
            env_index=flat._idx(flat.env_of_episode[episode]),
            episode=flat._idx(episode),
            t=flat._idx(t),
        )

    def _split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        flat = self._view.flat
        episode = np.searchsorted(flat.window_offset, w, side="right") - 1
        return episode, w - flat.window_offset[episode]

    def sample(self, batch_size: int) -> WindowBatch:
        """``batch_size`` windows drawn uniformly over all (episode, t), with replacement."""
        w = self.rng.integers(0, self._view.flat.num_windows, size=batch_size)
        return self.gather(*self._split(w))

    def epoch(self, batch_size: int, drop_last: bool = False) -> Iterator[WindowBatch]:
        """Every (episode, t) exactly once, shuffled, in batches of ``batch_size`` (the last may be smaller)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        perm = self.rng.permutation(self._view.flat.num_windows)
        stop = len(perm) - (len(perm) % batch_size if drop_last else 0)
        for i in range(0, stop, batch_size):
            yield self.gather(*self._split(perm[i : i + batch_size]))


class ContrastiveSampler:
    """Algorithm 1's contrastive draws: positive from the SAME env_key, K-1 negatives from OTHER env_keys.

    Env-grouped by construction (the released code's bug 1 drew both at random). Anchors of ``sample``:
    env uniform, then episode uniform in it, then t uniform with a full history window where possible;
    positives and negatives are drawn the same way (negative envs uniform over the other envs).
    ``positive`` (``ModelConfig.positive``): "any" = any episode of the env (the anchor's own included) and
    any full window of it, as in Algorithm 1; "other_window" = as "any", but a draw from the anchor's own
    episode takes a t with |t - t_anchor| >= history (no shared (Δs, a) pair), or, where the episode has no
    such t, another episode of the env; "other_episode" = another episode of the env whenever it has one,
    else a non-overlapping window of the anchor's episode. Where neither exists (a one-episode env whose
    episode is too short) the window farthest from the anchor is taken. ``stats`` counts, over every
    positive drawn: ``positives``, ``same_episode`` (from the anchor's episode), ``overlap`` (sharing pairs
    with the anchor's window) and ``fallback`` (the farthest-window case). ``positive_other_episode=True``
    is the older spelling of ``positive="other_episode"``.
    """

    def __init__(
        self,
        store: TrajectoryStore,
        history: int = 10,
        num_negatives: int = 15,
        generator: np.random.Generator | None = None,
        device: torch.device | str = "cpu",
        positive_other_episode: bool = False,
        positive: str = "any",
    ) -> None:
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        if num_negatives < 1:
            raise ValueError(f"num_negatives (K-1) must be >= 1, got {num_negatives}")
        if positive not in POSITIVE_MODES:
            raise ValueError(f"positive must be one of {', '.join(POSITIVE_MODES)}, got {positive!r}")
        if positive_other_episode and positive == "any":
            positive = "other_episode"
        self.store = store
        self.history = history
        self.num_negatives = num_negatives
        self.positive = positive
        self.positive_other_episode = positive == "other_episode"
        self.stats = {"positives": 0, "same_episode": 0, "overlap": 0, "fallback": 0}
        self.rng = _default_rng(generator)
        self._view = _StoreView(store, device, history)
        self._check()

    def _check(self) -> _FlatData:
        flat = self._view.flat
        if flat.num_envs < 2:
            raise ValueError(
                f"contrastive sampling needs episodes from >= 2 env_keys (negatives come from other environments); "
                f"the store has {flat.num_envs}: {self.store.env_keys()}"
            )
        return flat

    def sample_for(self, episode: np.ndarray, t: np.ndarray) -> ContrastiveBatch:
        """Positives and negatives for the anchor windows at (episode [B], t [B]) (e.g. a WindowBatch's rows)."""
        flat = self._check()
        episode, t = _as_index(episode), _as_index(t)
        if episode.shape != t.shape:
            raise ValueError(f"episode and t must have the same length, got {episode.shape} and {t.shape}")
        if episode.size and (episode.min() < 0 or episode.max() >= flat.num_episodes):
            raise ValueError(f"episode index out of range [0, {flat.num_episodes})")
        if t.size and (t.min() < 0 or np.any(t > flat.lengths[episode])):
            raise ValueError("t out of range: history windows end at t in 0..T_e")
        rng = self.rng
        anchor_env = flat.env_of_episode[episode]  # [B]
        pos_ep, pos_t, fallback = self._positives(flat, episode, t, anchor_env, rng)
        # negative envs uniform over the other V-1 envs: draw r in [0, V-2], skip the anchor's env
        r = rng.integers(0, flat.num_envs - 1, size=(episode.size, self.num_negatives))  # [B, K-1]
        neg_env = r + (r >= anchor_env[:, None])
        neg_ep = flat.random_episode_of_env(neg_env, rng)
        neg_t = flat.random_t(neg_ep, self.history, rng)
        return ContrastiveBatch(
            anchor=flat.history(episode, t, self.history),
            positive=flat.history(pos_ep, pos_t, self.history),
            negatives=flat.history(neg_ep, neg_t, self.history),
            anchor_env=flat._idx(anchor_env),
            positive_env=flat._idx(flat.env_of_episode[pos_ep]),
            negative_env=flat._idx(flat.env_of_episode[neg_ep]),
            anchor_episode=flat._idx(episode),
            anchor_t=flat._idx(t),
            positive_episode=flat._idx(pos_ep),
            positive_t=flat._idx(pos_t),
            negative_episode=flat._idx(neg_ep),
            negative_t=flat._idx(neg_t),
        )

    def _positives(
        self, flat: _FlatData, episode: np.ndarray, t: np.ndarray, anchor_env: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(episode, t, fallback) of each anchor's positive under ``self.positive``; updates ``self.stats``."""
        Hp = self.history
        fallback = np.zeros(episode.shape, dtype=bool)
        if self.positive == "any":
            pos_ep = flat.random_episode_of_env(anchor_env, rng)
            pos_t = flat.random_t(pos_ep, Hp, rng)
        elif self.positive == "other_window":
            pos_ep = flat.random_episode_of_env(anchor_env, rng)
            other = flat.random_other_episode_of_env(episode, rng)  # drawn for every row: fixed RNG use
            t_any = flat.random_t(pos_ep, Hp, rng)
            t_other = flat.random_t(other, Hp, rng)
            t_apart, ok = flat.random_t_apart(episode, t, Hp, rng)
            same = pos_ep == episode
            switch = same & ~ok & (other != episode)  # own episode too short: another episode of the env
            fallback = same & ~ok & (other == episode)  # a one-episode env: the farthest window
            pos_ep = np.where(switch, other, pos_ep)
            pos_t = np.where(switch, t_other, np.where(same, t_apart, t_any))  # t_apart: the farthest where not ok
        else:  # other_episode
            other = flat.random_other_episode_of_env(episode, rng)  # the episode itself only in a one-episode env
            t_other = flat.random_t(other, Hp, rng)
            t_apart, ok = flat.random_t_apart(episode, t, Hp, rng)
            same = other == episode
            fallback = same & ~ok
            pos_ep, pos_t = other, np.where(same, t_apart, t_other)
        same_ep = pos_ep == episode
        st = self.stats
        st["positives"] += int(episode.size)
        st["same_episode"] += int(same_ep.sum())
        st["overlap"] += int((same_ep & (np.abs(pos_t - t) < Hp)).sum())
        st["fallback"] += int(fallback.sum())
        return pos_ep, pos_t, fallback

    def sample(self, batch_size: int) -> ContrastiveBatch:
        """``batch_size`` anchors (env uniform, then episode, then t) with their positives and negatives."""
        flat = self._check()
        env = self.rng.integers(0, flat.num_envs, size=batch_size)
        episode = flat.random_episode_of_env(env, self.rng)
        t = flat.random_t(episode, self.history, self.rng)
        return self.sample_for(episode, t)
