"""Multi-head probabilistic ensemble: E members as one batched op, H Gaussian heads each (appendix D.1, D.4)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def _trunc_normal(shape: tuple[int, ...], fan_in: int, generator: torch.Generator | None) -> torch.Tensor:
    """PETS init: truncated normal, std 1 / (2 sqrt(fan_in)), cut at 2 std."""
    std = 1.0 / (2.0 * math.sqrt(fan_in))
    w = torch.empty(shape)
    nn.init.trunc_normal_(w, std=std, a=-2 * std, b=2 * std, generator=generator)
    return w


def soft_bound_logvar(logvar: torch.Tensor, min_lv: torch.Tensor, max_lv: torch.Tensor) -> torch.Tensor:
    """PETS soft bound: max - softplus(max - lv), then min + softplus(lv - min)."""
    logvar = max_lv - F.softplus(max_lv - logvar)
    return min_lv + F.softplus(logvar - min_lv)


class MultiHeadEnsemble(nn.Module):
    """f(y | x, c): input x (obs ‖ act, [.., in_dim]) and context c ([.., ctx_dim]) -> H Gaussians over [.., out_dim].

    Parameters are stacked over members: ``weights[l]`` is [E, fan_in, fan_out]; the first layer's rows
    are (x rows ‖ context rows) so the context part can be computed once per env and broadcast.
    """

    def __init__(
        self,
        ensemble_size: int,
        in_dim: int,
        context_dim: int,
        out_dim: int,
        hidden_size: int = 200,
        num_layers: int = 4,
        num_heads: int = 1,
        logvar_max_init: float = 0.5,
        logvar_min_init: float = -10.0,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        E, H = ensemble_size, num_heads
        self.ensemble_size, self.num_heads = E, H
        self.in_dim, self.context_dim, self.out_dim, self.hidden_size = in_dim, context_dim, out_dim, hidden_size
        dims = [in_dim + context_dim] + [hidden_size] * num_layers
        self.weights = nn.ParameterList(
            [nn.Parameter(_trunc_normal((E, a, b), a, generator)) for a, b in zip(dims[:-1], dims[1:])]
        )
        self.biases = nn.ParameterList([nn.Parameter(torch.zeros(E, 1, b)) for b in dims[1:]])
        # per head: mean and log-variance linear layers, stored together as [.., 2 * out_dim]
        self.out_weight = nn.Parameter(_trunc_normal((E, H, hidden_size, 2 * out_dim), hidden_size, generator))
        self.out_bias = nn.Parameter(torch.zeros(E, H, 1, 2 * out_dim))
        self.max_logvar = nn.Parameter(torch.full((out_dim,), float(logvar_max_init)))
        self.min_logvar = nn.Parameter(torch.full((out_dim,), float(logvar_min_init)))

    # ---- pieces ------------------------------------------------------------------------------
    def context_part(self, context: torch.Tensor | None, num_envs: int) -> torch.Tensor:
        """The first layer's context contribution plus its bias, once per env: context [B, C] -> [E, B, 1, hidden]."""
        w0, b0 = self.weights[0], self.biases[0]  # [E, in + C, hidden], [E, 1, hidden]
        if self.context_dim == 0 or context is None:
            return b0.unsqueeze(1).expand(-1, num_envs, -1, -1)
        return (torch.einsum("bc,ech->ebh", context, w0[:, self.in_dim :]) + b0).unsqueeze(2)

    def trunk(self, x: torch.Tensor, context: torch.Tensor | None) -> torch.Tensor:
        """x [E, B, R, in_dim], context [B, C] (shared by the R rows of env b) -> features [E, B, R, hidden]."""
        E, B, R, _ = x.shape
        h = torch.bmm(x.reshape(E, B * R, self.in_dim), self.weights[0][:, : self.in_dim]).view(E, B, R, -1)
        ctx = self.context_part(context, B)  # [E, B, 1, hidden]
        return self.hidden(h.add_(ctx) if not torch.is_grad_enabled() else h + ctx)

    def hidden(self, pre: torch.Tensor) -> torch.Tensor:
        """The first layer's pre-activation [E, B, R, hidden] (context part included) -> the last features, same shape."""
        E, B, R, _ = pre.shape
        inplace = not torch.is_grad_enabled()
        h = F.silu(pre, inplace=inplace).view(E, B * R, -1)
        for w, b in zip(self.weights[1:], self.biases[1:]):
            h = F.silu(torch.baddbmm(b, h, w), inplace=inplace)
        return h.view(E, B, R, -1)

    def heads_all(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """h [E, B, R, hidden] -> (mean, logvar) of every head, each [E, B, R, H, out]."""
        E, B, R, K = h.shape
        out = torch.einsum("enk,ehko->enho", h.reshape(E, B * R, K), self.out_weight)
        out = out + self.out_bias.squeeze(2).unsqueeze(1)  # [E, B*R, H, 2o]
        out = out.view(E, B, R, self.num_heads, 2 * self.out_dim)
        mean, logvar = out.split(self.out_dim, dim=-1)
        return mean, soft_bound_logvar(logvar, self.min_logvar, self.max_logvar)

    def selected_heads(self, head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """head [B] long -> (weight [E, B, hidden, 2o], bias [E, B, 1, 2o]) of head[b]; B = 1 (broadcast) for one head."""
        if self.num_heads == 1:
            return self.out_weight[:, 0].unsqueeze(1), self.out_bias[:, 0].unsqueeze(1)
        return self.out_weight.index_select(1, head), self.out_bias.index_select(1, head)  # (advanced indexing: 19x slower)

    def head_select(self, h: torch.Tensor, head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """h [E, B, R, hidden], head [B] long -> (mean, logvar) of head[b] only, each [E, B, R, out]."""
        w, b = self.selected_heads(head)
        mean, logvar = (torch.matmul(h, w) + b).split(self.out_dim, dim=-1)  # [E, B, R, 2o]
        return mean, soft_bound_logvar(logvar, self.min_logvar, self.max_logvar)

    def forward(
        self, x: torch.Tensor, context: torch.Tensor | None, head: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """x [E, B, R, in], context [B, C] -> (mean, logvar): [E, B, R, H, out] if head is None else [E, B, R, out]."""
        h = self.trunk(x, context)
        return self.heads_all(h) if head is None else self.head_select(h, head)

    # ---- regularisers -----------------------------------------------------------------------
    def weight_decay_loss(self, decays: tuple[float, ...]) -> torch.Tensor:
        """Σ_l decay_l · ||W_l||² / 2 over the hidden layers and the output layer (PETS; summed over members)."""
        params = list(self.weights) + [self.out_weight]
        if len(decays) != len(params):
            raise ValueError(f"need {len(params)} weight-decay values (num_layers + 1), got {len(decays)}")
        return sum(d * 0.5 * p.pow(2).sum() for d, p in zip(decays, params))

    def logvar_bound_loss(self) -> torch.Tensor:
        """Σ max_logvar − Σ min_logvar (times the coefficient, by the caller)."""
        return self.max_logvar.sum() - self.min_logvar.sum()
