"""GAE, the PPO objectives (clipped surrogate, or surrogate − λ·KL with Algorithm 2's adaptive λ) and one update:
``epochs`` × ``minibatches`` Adam steps on a collected batch."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from domino.training.ppo.config import PPOConfig
from domino.training.ppo.networks import ActorCritic, gaussian_entropy, gaussian_kl, gaussian_log_prob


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


def adapt_kl_coef(coef: float, kl: float, target: float, alpha: float = 1.5, beta_high: float = 1.5,
                  beta_low: float = 1 / 1.5) -> float:
    """Algorithm 2's rule: λ·α if KL > β_high·KL_target, λ/α if KL < β_low·KL_target, else λ."""
    if kl > beta_high * target:
        return coef * alpha
    if kl < beta_low * target:
        return coef / alpha
    return coef


def annealed(cfg: PPOConfig, updates_done: int) -> tuple[float, float]:
    """(lr, clip range) of the next update: linear annealing to 0 over ``total_updates`` (release)."""
    frac = 1.0 - updates_done / cfg.total_updates
    lr = cfg.lr * (frac if cfg.anneal_lr else 1.0)
    clip = cfg.clip * (frac if cfg.anneal_clip else 1.0)
    return lr, clip


def minibatch_loss(net: ActorCritic, cfg: PPOConfig, batch: Batch, idx: torch.Tensor, log_std_old: torch.Tensor,
                   clip: float, kl_coef: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """(loss, its logged terms) on the rows ``idx`` of ``batch``: the policy objective, the (clipped) value loss and
    the entropy bonus."""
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
        loss_pi = -(adv * ratio).mean() + kl_coef * kl
    ret, v_old = batch.ret[idx], batch.value[idx]
    if cfg.clip_value:
        v_clip = v_old + (v - v_old).clamp(-clip, clip)
        loss_v = 0.5 * torch.maximum((v - ret).square(), (v_clip - ret).square()).mean()
    else:
        loss_v = 0.5 * (v - ret).square().mean()
    entropy = gaussian_entropy(net.log_std)
    loss = loss_pi - cfg.ent_coef * entropy + cfg.vf_coef * loss_v
    with torch.no_grad():
        terms = {"loss_policy": loss_pi, "loss_value": loss_v, "entropy": entropy,
                 "approx_kl": 0.5 * log_ratio.square().mean(), "clipfrac": ((ratio - 1.0).abs() > clip).float().mean()}
    return loss, terms


def run_epochs(net: ActorCritic, opt: torch.optim.Optimizer, cfg: PPOConfig, batch: Batch, generator: torch.Generator,
               clip: float, kl_coef: float) -> tuple[dict[str, float], float]:
    """``epochs`` passes over ``batch`` in ``minibatches`` shuffled minibatches, one Adam step each; (the mean of each
    logged term over the steps, KL[π_old ‖ π_new] over the whole batch after them)."""
    device = batch.x.device
    n = batch.x.shape[0]
    log_std_old = net.log_std.detach().clone()
    sums: dict[str, float] = {}
    count = 0
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=generator).to(device)
        for idx in torch.tensor_split(perm, cfg.minibatches):
            loss, terms = minibatch_loss(net, cfg, batch, idx, log_std_old, clip, kl_coef)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm > 0:
                nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            opt.step()
            for k, t in terms.items():
                sums[k] = sums.get(k, 0.0) + float(t.detach())
            count += 1
    with torch.no_grad():
        kl_full = float(gaussian_kl(batch.mean, log_std_old, net.mean(batch.x), net.log_std).mean())
    return {k: v / count for k, v in sums.items()}, kl_full


def check_finite(terms: dict[str, float], update: int) -> None:
    """FloatingPointError naming the first non-finite term of update number ``update`` (1-based)."""
    for k, v in terms.items():
        if not math.isfinite(v):
            raise FloatingPointError(f"PPO {k} is {v} at update {update}; lower lr or check the env")


def explained_variance(batch: Batch) -> float:
    """1 − Var[return − V] / Var[return] of the batch (nan where the returns are constant)."""
    var_ret = float(batch.ret.var())
    return float("nan") if var_ret == 0 else 1.0 - float((batch.ret - batch.value).var()) / var_ret
