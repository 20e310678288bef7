"""The prediction metrics of ``domino modelbench``: per-window one-step scores, the adaptive head choice,
k-step open-loop errors, the zero-change predictor's errors, and one evaluation set's numbers."""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np
import torch

from domino.data.processing import model_target, next_obs_from_target
from domino.data.store import TrajectoryStore
from domino.data.windows import WindowSampler
from domino.objectives import gaussian_nll

KS: tuple[int, ...] = (5, 15, 30)  # open-loop horizons (the presets' planning horizons)
_CHUNK = 4096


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
