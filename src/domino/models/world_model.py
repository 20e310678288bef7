"""Context-aware world model: encoder (+ momentum key copy), multi-head ensemble(s) and normalisers."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from domino.data.normalizer import Normalizer
from domino.data.processing import (
    delta_mask, input_obs_dim, input_selection, model_input_obs, model_target, raw_model_input,
)
from domino.data.windows import History
from domino.envs.registry import ModelSpec
from domino.methods import ModelConfig
from domino.models.encoder import ContextEncoder, MomentumEncoder
from domino.models.ensemble import MultiHeadEnsemble
from domino.objectives.ria import RelationHead


class FixedParts(NamedTuple):
    """What a planning call holds fixed over its imagined steps, computed once per call by ``WorldModel.fixed_parts``.

    The normalisers are folded into the weights: the first layer acts on raw (obs ‖ sin, cos of the angles ‖ act)
    minus the input normalisers' means (subtracted before the matmul, not folded into the bias, so that a large
    mean over a small std cancels in fp32, not inside a bf16 matmul), with the scales folded into its weight and
    zero rows for the dims the model does not read; its per-env bias is the context part; each env's head outputs
    the raw target mean and ``logvar − max_logvar``, whose soft-bounded variance (``soft_bound_logvar``) in raw
    units is, exactly, var_floor + var_span · sigmoid(·) (e^lv2 = e^min + e^lv1, e^lv1 = e^max · sigmoid(lv − max)).
    """

    input_shift: torch.Tensor  # [o + 2·angles + a]: the normalisers' means at their raw columns, 0 elsewhere
    first_weight: torch.Tensor  # [E, o + 2·angles + a, hidden]: the first layer over the normalisers' stds
    first_bias: torch.Tensor  # [E, B, 1, hidden]: the context part
    head_weight: torch.Tensor | None  # [E, B or 1, hidden, 2o]; None = every head (the mixture, unfolded)
    head_bias: torch.Tensor | None  # [E, B or 1, 1, 2o]
    var_floor: torch.Tensor  # [o]: e^min_logvar · target std²
    var_span: torch.Tensor  # [o]: e^max_logvar · target std²
    delta_mask: torch.Tensor  # [o]: next = target + obs · delta_mask


class WorldModel(nn.Module):
    """g(τ; φ) and f_φ(s' | s, a, c_1..c_N) with every normaliser as a buffer (so state_dict holds them)."""

    def __init__(
        self,
        config: ModelConfig,
        obs_dim: int,
        act_dim: int,
        model_spec: ModelSpec,
        generator: torch.Generator | None = None,
        num_confounders: int = 0,
    ) -> None:
        """``num_confounders``: the env's k, used only by oracle-context (its context width; ValueError if 0)."""
        super().__init__()
        config.validate()
        self.config = config
        self.spec = model_spec
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.ensemble_size = config.ensemble_size
        self.num_heads = config.num_heads
        self.history = config.history
        self.context_size = config.context_width(num_confounders)
        self.num_confounders = num_confounders if config.uses_true_confounders else 0
        in_obs = input_obs_dim(obs_dim, model_spec)
        # normalisers: model input obs, action, forward target, encoder Δs (backward target below)
        self.obs_norm = Normalizer(in_obs)
        self.act_norm = Normalizer(act_dim)
        self.target_norm = Normalizer(obs_dim)
        self.delta_norm = Normalizer(obs_dim)
        self.encoder: ContextEncoder | None = None
        self.momentum: MomentumEncoder | None = None
        if config.uses_true_confounders:
            self.conf_norm = Normalizer(self.num_confounders)  # normalised true confounders = the context
        elif config.uses_context:
            self.encoder = ContextEncoder(
                config.history * (obs_dim + act_dim), config.encoder_heads, config.encoder_head_dim,
                tuple(config.encoder_hidden), generator=generator,
            )
            if config.uses_momentum_encoder:
                self.momentum = MomentumEncoder(self.encoder)
        ens_kw = dict(
            hidden_size=config.hidden_size, num_layers=config.num_layers,
            logvar_max_init=config.logvar_max_init, logvar_min_init=config.logvar_min_init, generator=generator,
        )
        self.forward_model = MultiHeadEnsemble(
            config.ensemble_size, in_obs + act_dim, self.context_size, obs_dim, num_heads=config.num_heads, **ens_kw
        )
        self.backward_model: MultiHeadEnsemble | None = None
        if config.backward_weight > 0:
            # CaDM: predict s_t from (s_{t+1}, a_t, c); one head
            self.backward_model = MultiHeadEnsemble(
                config.ensemble_size, in_obs + act_dim, self.context_size, obs_dim, num_heads=1, **ens_kw
            )
            self.back_target_norm = Normalizer(obs_dim)
        self.relation: nn.Module | None = None
        if config.uses_relation:
            # RIA's relational head on pairs of contexts (built last: the other parts' init equals cadm's)
            self.relation = RelationHead(self.context_size, config.ria_head, generator=generator)

    # ---- normalisers ------------------------------------------------------------------------
    @torch.no_grad()
    def fit_normalizers(
        self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor, delta: torch.Tensor,
        confounders: torch.Tensor | None = None,
    ) -> None:
        """Fit every normaliser on transitions obs/act/next_obs [N, .] and encoder Δs [M, o].

        ``confounders`` [N, k]: each transition's true confounder values (needed by oracle-context only).
        A confounder constant over the data keeps std 1 (Normalizer's ``min_std`` rule): its context is 0.
        """
        self.obs_norm.fit(model_input_obs(obs, self.spec))
        self.act_norm.fit(act)
        self.target_norm.fit(model_target(obs, next_obs, self.spec))
        self.delta_norm.fit(delta)
        if self.backward_model is not None:
            self.back_target_norm.fit(model_target(next_obs, obs, self.spec))
        if self.config.uses_true_confounders:
            if confounders is None:
                raise ValueError(f"method {self.config.method!r} needs the transitions' confounders to fit its normaliser")
            self.conf_norm.fit(confounders)

    def model_input(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Raw obs [..., o], act [..., a] -> normalised model input [..., in_obs + a]."""
        return torch.cat([self.obs_norm(model_input_obs(obs, self.spec)), self.act_norm(act)], dim=-1)

    # ---- encoder ----------------------------------------------------------------------------
    def encoder_input(self, history: History) -> torch.Tensor:
        """History [..., Hp, .] -> flattened normalised (Δs, a) [..., Hp * (o + a)], zeros at padding."""
        feats = torch.cat([self.delta_norm(history.delta), self.act_norm(history.act)], dim=-1)
        return (feats * history.mask.unsqueeze(-1)).flatten(-2)

    def encode_heads(self, history: History, key: bool = False) -> torch.Tensor:
        """History [..., Hp, .] -> contexts [..., encoder_heads, head_dim]; ``key`` = the momentum encoder.

        oracle-context: the normalised true confounders as one head, [..., 1, k].
        """
        if self.config.uses_true_confounders:
            if key:
                raise ValueError(f"method {self.config.method!r} has no momentum key encoder (only mino, domino)")
            if history.confounders is None:
                raise ValueError(
                    f"method {self.config.method!r} reads the true confounders, but this history has none "
                    "(History.confounders is None: episodes without confounders, or an agent never given "
                    "set_confounders)"
                )
            if history.confounders.shape[-1] != self.num_confounders:
                raise ValueError(
                    f"history confounders must be [..., {self.num_confounders}], got {tuple(history.confounders.shape)}"
                )
            return self.conf_norm(history.confounders).unsqueeze(-2)
        if self.encoder is None:
            lead = history.mask.shape[:-1]
            return history.mask.new_zeros(*lead, 0, 0)
        enc = self.encoder
        if key:
            if self.momentum is None:
                raise ValueError(f"method {self.config.method!r} has no momentum key encoder (only mino, domino)")
            enc = self.momentum.key
        return enc(self.encoder_input(history))

    def encode(self, history: History) -> torch.Tensor:
        """History [B, Hp, .] -> context [B, context_size] (the N contexts concatenated; [B, 0] for vanilla)."""
        if self.context_size == 0:
            return history.mask.new_zeros(history.mask.shape[0], 0)
        return self.encode_heads(history).flatten(-2)

    def momentum_update(self, momentum: float | None = None) -> None:
        """EMA step of the key encoder (no-op without one)."""
        if self.momentum is not None:
            self.momentum.update(self.config.momentum if momentum is None else momentum)

    # ---- prediction -------------------------------------------------------------------------
    def _ctx(self, context: torch.Tensor | None) -> torch.Tensor | None:
        if self.context_size == 0 or context is None:
            return None
        if context.shape[-1] != self.context_size:
            raise ValueError(f"context must be [B, {self.context_size}], got {tuple(context.shape)}")
        return context

    def forward_normalised(
        self, obs: torch.Tensor, act: torch.Tensor, context: torch.Tensor | None, head: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw obs/act [E, B, R, .], context [B, C] -> (mean, logvar) of the normalised target.

        Shapes: [E, B, R, H, o] for head None (every head), else [E, B, R, o].
        """
        return self.forward_model(self.model_input(obs, act), self._ctx(context), head)

    def backward_normalised(
        self, next_obs: torch.Tensor, act: torch.Tensor, context: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """CaDM backward model: raw s_{t+1}, a_t [E, B, R, .], context [B, C] -> (mean, logvar) [E, B, R, o]."""
        if self.backward_model is None:
            raise ValueError("this model has no backward model (set backward_weight > 0, as the cadm preset does)")
        x = self.model_input(next_obs, act)
        head = torch.zeros(x.shape[1], dtype=torch.long, device=x.device)
        return self.backward_model(x, self._ctx(context), head)

    def fixed_parts(self, context: torch.Tensor | None, head: torch.Tensor | None, num_envs: int) -> FixedParts:
        """:class:`FixedParts` for context [B, C] and head [B] long (None = the equal-weight mixture of the heads),
        computed in fp32 even under autocast (a bf16 fold would round the input means, e.g. 30 ± 0.1)."""
        with torch.autocast(self.forward_model.out_weight.device.type, enabled=False):  # folded in fp32
            return self._fixed_parts(context, head, num_envs)

    def _fixed_parts(self, context: torch.Tensor | None, head: torch.Tensor | None, num_envs: int) -> FixedParts:
        ens = self.forward_model
        w_in = ens.weights[0][:, : ens.in_dim]  # [E, in_obs + a, hidden], rows in model_input's order
        mu = torch.cat([self.obs_norm.mean, self.act_norm.mean])
        sd = torch.cat([self.obs_norm.std, self.act_norm.std])
        sel = input_selection(self.obs_dim, self.act_dim, self.spec).to(w_in)
        first_weight = sel @ (w_in / sd[:, None])  # raw input row -> its model-input row (0/1 placement: exact)
        first_bias = ens.context_part(self._ctx(context), num_envs)
        ts, tm = self.target_norm.std, self.target_norm.mean
        if head is None and self.num_heads == 1:
            head = torch.zeros(num_envs, dtype=torch.long, device=w_in.device)
        head_weight = head_bias = None
        if head is not None:
            w, b = ens.selected_heads(head)
            o = self.obs_dim
            head_weight = torch.cat([w[..., :o] * ts, w[..., o:]], dim=-1)
            head_bias = torch.cat([b[..., :o] * ts + tm, b[..., o:] - ens.max_logvar], dim=-1)
        var = ts.square()
        return FixedParts(sel @ mu, first_weight, first_bias, head_weight, head_bias, ens.min_logvar.exp() * var,
                          ens.max_logvar.exp() * var, delta_mask(self.obs_dim, self.spec).to(ts))

    def predict_fixed(self, obs: torch.Tensor, act: torch.Tensor, fixed: FixedParts) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-observation Gaussian in raw space: obs [E, B, R, o], act [E, B, R, a] -> (mean, std), each [E, B, R, o]."""
        ens = self.forward_model
        E, B, R, _ = obs.shape
        z = raw_model_input(obs, act, self.spec) - fixed.input_shift
        pre = torch.bmm(z.view(E, B * R, -1), fixed.first_weight).view(E, B, R, -1)
        h = ens.hidden(pre.add_(fixed.first_bias) if not torch.is_grad_enabled() else pre + fixed.first_bias)
        if fixed.head_weight is None:  # every head, normalised: the mixture's moments, then raw units
            mean_n, logvar = ens.heads_all(h)  # [E, B, R, H, o]
            var = logvar.exp()
            mix_mean = mean_n.mean(-2)
            mix_var = (var + mean_n.square()).mean(-2) - mix_mean.square()
            target, std = self.target_norm.inverse(mix_mean), mix_var.clamp_min(0).sqrt() * self.target_norm.std
        else:
            # the bias (raw target means) is added in fp32: inside a bf16 baddbmm it would be rounded
            target, shifted_logvar = (torch.matmul(h, fixed.head_weight) + fixed.head_bias).split(self.obs_dim, dim=-1)
            std = torch.addcmul(fixed.var_floor, fixed.var_span, torch.sigmoid(shifted_logvar)).sqrt_()
        return torch.addcmul(target, obs, fixed.delta_mask), std

    def predict(
        self, obs: torch.Tensor, act: torch.Tensor, context: torch.Tensor, head: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-observation Gaussian in raw space (``predict_fixed`` of ``fixed_parts``).

        obs [E, B, R, o], act [E, B, R, a], context [B, C] (shared by the R rows of env b), head [B] long
        (None = the equal-weight mixture of the heads) -> (mean, std), each [E, B, R, o].
        """
        return self.predict_fixed(obs, act, self.fixed_parts(context, head, obs.shape[1]))
