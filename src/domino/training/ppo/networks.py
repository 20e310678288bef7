"""The actor-critic (two stacked tanh MLPs), its diagonal-Gaussian log-probability and KL, and the running
mean/variance that normalises observations and rewards."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import nn

LOG_2PI = math.log(2.0 * math.pi)


class RunningMeanStd:
    """Running mean/variance over batches (parallel Welford; count starts at 1e-4 like baselines/SB3)."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)
        b_mean, b_var, n = x.mean(0), x.var(0), x.shape[0]
        delta, total = b_mean - self.mean, self.count + n
        m2 = self.var * self.count + b_var * n + delta ** 2 * self.count * n / total
        self.mean, self.var, self.count = self.mean + delta * n / total, m2 / total, total

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = np.array(state["mean"]), np.array(state["var"]), float(state["count"])


class ActorCritic(nn.Module):
    """Two separate MLPs, the policy mean and the value, 2×64 tanh by default, orthogonal init (√2 hidden, 0.01
    policy out, 1 value out, zero biases), and a state-independent log-std.

    The two networks share no weights, but run as one batched computation: layer l's weights are stacked
    ``[2, d_in, d_out]`` (index 0 = policy, 1 = value) and applied with ``baddbmm``, so a forward pass is 3 kernels
    instead of 6 Linear modules (small-batch acting is per-call overhead bound). Value outputs past the first
    column are zero and unused (their gradient is 0).
    """

    def __init__(self, in_dim: int, act_dim: int, hidden: Sequence[int], log_std_init: float = 0.0) -> None:
        super().__init__()
        self.in_dim, self.act_dim = int(in_dim), int(act_dim)
        sizes = [self.in_dim, *[int(h) for h in hidden]]
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        for d_in, d_out in zip(sizes[:-1], sizes[1:]):
            self.weights.append(nn.Parameter(torch.stack([self._orthogonal(d_in, d_out, math.sqrt(2.0)) for _ in range(2)])))
            self.biases.append(nn.Parameter(torch.zeros(2, 1, d_out)))
        out = torch.zeros(2, sizes[-1], max(self.act_dim, 1))
        out[0, :, : self.act_dim] = self._orthogonal(sizes[-1], self.act_dim, 0.01)
        out[1, :, :1] = self._orthogonal(sizes[-1], 1, 1.0)
        self.weights.append(nn.Parameter(out))
        self.biases.append(nn.Parameter(torch.zeros(2, 1, out.shape[-1])))
        self.log_std = nn.Parameter(torch.full((self.act_dim,), float(log_std_init)))

    @staticmethod
    def _orthogonal(d_in: int, d_out: int, gain: float) -> torch.Tensor:
        w = torch.empty(d_out, d_in)  # nn.Linear's layout, so the init equals orthogonal_ on a Linear weight
        nn.init.orthogonal_(w, gain=gain)
        return w.t().contiguous()  # [d_in, d_out]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x [N, in] -> (policy mean [N, a], value [N])."""
        h = x.unsqueeze(0).expand(2, *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.tanh(h)
        return h[0, :, : self.act_dim], h[1, :, 0]

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        return self(x)[0]

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self(x)[1]


def gaussian_log_prob(x: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Σ_dims log N(x; mean, exp(log_std)²): [..., a] -> [...]."""
    return (-0.5 * ((x - mean) / log_std.exp()).square() - log_std - 0.5 * LOG_2PI).sum(-1)


def gaussian_kl(mean_old: torch.Tensor, log_std_old: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL[N_old ‖ N] of diagonal Gaussians, summed over action dims: [..., a] -> [...]."""
    var_old, var = (2 * log_std_old).exp(), (2 * log_std).exp()
    return (log_std - log_std_old + (var_old + (mean_old - mean).square()) / (2 * var) - 0.5).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Σ_dims entropy of N(·, exp(log_std)²) (state-independent std: the same for every row)."""
    return (log_std + 0.5 * (1.0 + LOG_2PI)).sum()
