"""Instruments of the loop: is the model exploited by its planner, accurate along the plans, converged?

``plan_check`` replays executed episodes through an agent's own planning rollout (``MPCAgent.imagine``): at
every ``stride``-th step t it scores the actions that were really executed next, a_t … a_{t+H−1}, from the
real s_t with the context and head the agent had at t, and sets that imagined H-step return beside the real
return over the same steps, and the imagined states beside the real ones (k-step error, per observation
dim). Planning picks the actions its model likes, so a model the planner exploits shows as imagined ≫ real
on the very actions it chose. With the true dynamics as the planning model, imagined == real and the error
is 0 (tests/test_instruments.py). An episode that terminated early is scored to its end (the padded actions
after it earn nothing once the imagined rollout is done too); a start whose H steps run past an episode cut
by its time limit is skipped.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from domino.data import Episode
from domino.data.store import confounder_vector

KS = (1, 5)  # k-step errors reported besides k = H (the planning horizon)


def plan_check(agent, episodes: Sequence[Episode], time_limit: int, reward_dims: Sequence[int] = (),
               stride: int = 10) -> dict[str, Any]:
    """Imagined vs real H-step returns and k-step errors of ``agent`` (num_envs = len(episodes)) on ``episodes``.

    Returns ``plan_imagined_return`` / ``plan_real_return`` (means over the scored starts of the H-step
    returns), ``plan_starts``, ``kstep_mse`` {k: MSE over dims}, ``kstep_mse_reward_dims`` {k: MSE over the
    reward's dims} and ``kstep_mse_by_dim`` {k: [o] MSE per dim} for k in (1, 5, H) with k ≤ H; and, over the
    starts with a full history, ``head_share`` / ``head_switch_rate`` (``head_use``) and ``context_within_share``.
    """
    B, H = len(episodes), int(agent.cem.horizon)
    if agent.num_envs != B:
        raise ValueError(f"the agent plans for {agent.num_envs} envs, got {B} episodes")
    lengths = np.array([ep.length for ep in episodes])
    o, a = episodes[0].obs.shape[1], episodes[0].act.shape[1]
    ks = sorted({k for k in (*KS, H) if k <= H})
    agent.reset()
    if hasattr(agent, "set_confounders"):  # as ``rollout`` does: privileged models read the true values
        names = {tuple(sorted(ep.confounders)) for ep in episodes}
        same = len(names) == 1 and bool(next(iter(names)))
        agent.set_confounders(np.stack([confounder_vector(ep.confounders) for ep in episodes]) if same else None)
    imagined, real = [], []
    heads, contexts = [], []  # per scored start with a full history: (env, head), (env, context)
    full_history = int(getattr(agent.model, "history", 0))
    sq = np.zeros((H, o))  # summed squared error per step ahead and dim
    count = np.zeros(H)
    for t in range(int(lengths.max())):
        at = np.minimum(t, lengths - 1)  # finished episodes repeat their last transition (never scored)
        obs_t = np.stack([ep.obs[i] for ep, i in zip(episodes, at)])
        if t % stride == 0:
            n = np.clip(lengths - t, 0, H)  # real steps left within the horizon
            scored = (lengths > t) & ((n == H) | (lengths < time_limit))
            if scored.any():
                acts = np.zeros((B, 1, H, a), np.float32)
                truth = np.zeros((B, H, o), np.float64)
                for b in np.flatnonzero(scored):
                    acts[b, 0, : n[b]] = episodes[b].act[t : t + n[b]]
                    truth[b, : n[b]] = episodes[b].obs[t + 1 : t + 1 + n[b]]
                scores, states = agent.imagine(obs_t, torch.from_numpy(acts))
                scores, states = scores[:, 0].double().cpu().numpy(), states[:, 0].double().cpu().numpy()
                valid = (np.arange(H)[None] < n[:, None]) & scored[:, None]  # [B, H]
                sq += np.einsum("bh,bho->ho", valid, (states - truth) ** 2)
                count += valid.sum(0)
                for b in np.flatnonzero(scored):
                    imagined.append(scores[b])
                    real.append(float(episodes[b].rew[t : t + n[b]].astype(np.float64).sum()))
                if t >= full_history:
                    context = agent.context().double().cpu().numpy()
                    for b in np.flatnonzero(scored):
                        heads.append((b, int(agent.last_heads[b])))
                        contexts.append((b, context[b]))
        act_t = np.stack([ep.act[i] for ep, i in zip(episodes, at)])
        nxt_t = np.stack([ep.obs[i + 1] for ep, i in zip(episodes, at)])
        agent.observe(obs_t, act_t, nxt_t)
    per_dim = sq / np.maximum(count, 1)[:, None]  # [H, o]
    dims = list(reward_dims)
    nan = float("nan")
    return {
        "plan_imagined_return": float(np.mean(imagined)) if imagined else nan,
        "plan_real_return": float(np.mean(real)) if real else nan,
        "plan_starts": len(imagined),
        "kstep_mse": {str(k): float(per_dim[k - 1].mean()) if count[k - 1] else nan for k in ks},
        "kstep_mse_reward_dims": {str(k): float(per_dim[k - 1, dims].mean()) if count[k - 1] and dims else nan
                                  for k in ks},
        "kstep_mse_by_dim": {str(k): [float(f"{v:.4g}") for v in per_dim[k - 1]] for k in (1, H) if count[k - 1]},
        **head_use(heads, int(agent.model.num_heads), agent.head_selection == "adaptive"),
        "context_within_share": context_within_share(contexts),
    }


def head_use(heads: Sequence[tuple[int, int]], num_heads: int, adaptive: bool) -> dict[str, Any]:
    """Which head the adaptive selection planned with, from (env, head) per scored start in time order:
    ``head_share`` [num_heads] (share of starts) and ``head_switch_rate`` (share of an env's consecutive starts
    whose head differs); None with one head or averaged heads."""
    if num_heads < 2 or not adaptive or not heads:
        return {"head_share": None, "head_switch_rate": None}
    chosen = np.array([h for _, h in heads])
    pairs = [(x, y) for hs in _by_env(heads).values() for x, y in zip(hs, hs[1:])]
    return {"head_share": [float(f"{v:.4g}") for v in np.bincount(chosen, minlength=num_heads) / len(chosen)],
            "head_switch_rate": float(np.mean([x != y for x, y in pairs])) if pairs else None}


def context_within_share(contexts: Sequence[tuple[int, np.ndarray]]) -> float | None:
    """How much the inferred context moves within an episode (its confounders are fixed there): the summed
    within-episode variance of the contexts over their total variance across every episode's starts, from (env,
    context) per scored start. 0: each episode's context is constant; about 1: it varies within an episode as
    much as between settings (it tells the settings apart no better than the time within an episode). None
    without a context or with fewer than two starts per episode."""
    runs = [np.stack(cs) for cs in _by_env(contexts).values() if len(cs) >= 2]
    if not runs or runs[0].shape[1] == 0:
        return None
    allc = np.concatenate(runs)
    total = float(((allc - allc.mean(0)) ** 2).sum())
    within = float(sum(((r - r.mean(0)) ** 2).sum() for r in runs))
    return within / total if total > 0 else None


def _by_env(pairs: Sequence[tuple[int, Any]]) -> dict[int, list[Any]]:
    """(env, value) pairs grouped by env, each env's values in their order."""
    out: dict[int, list[Any]] = {}
    for b, v in pairs:
        out.setdefault(b, []).append(v)
    return out
