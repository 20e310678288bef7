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
    reward's dims} and ``kstep_mse_by_dim`` {k: [o] MSE per dim} for k in (1, 5, H) with k ≤ H.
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
    }
