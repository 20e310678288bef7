"""One gradient step's objective, term by term (``loss_terms``; ``Trainer._step`` sums and steps it): the
prediction NLL of the multi-head ensemble (and CaDM's backward model), the regularisers, the InfoNCE terms
(decomposed for DOMINO), RIA's terms."""

from __future__ import annotations

import dataclasses
import math

import torch

from domino.data.processing import model_target
from domino.data.windows import ContrastiveSampler, WindowBatch
from domino.envs.registry import ModelSpec
from domino.methods import ModelConfig
from domino.models.world_model import WorldModel
from domino.objectives import decomposed_nce_parts, gaussian_nll, info_nce, info_nce_bound, multiple_choice_loss
from domino.objectives.heads import member_segment_assignment
from domino.objectives.ria import ria_terms


@dataclasses.dataclass
class LossTerms:
    """One gradient step's objective (``loss_terms``): weighted terms with graph, and the logged values."""

    dynamics: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # summed, in order, for Adam 1
    relation: torch.Tensor | None = None  # ria: the relational term (Adam 2)
    parts: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # decomposed NCE's two parts
    log: dict[str, torch.Tensor] = dataclasses.field(default_factory=dict)  # detached, the metrics keys


def loss_terms(
    cfg: ModelConfig,
    wm: WorldModel,
    spec: ModelSpec,
    batch: WindowBatch,
    boot: torch.Tensor,  # [E, B] bootstrap counts of the batch's windows
    heads: torch.Tensor | None,  # [B, Hf] (shared) or [E, B, Hf] (per member) head per future step; None = all heads
    contrastive: ContrastiveSampler | None,
    batch_heads: bool = False,
    pairs: WindowBatch | None = None,
) -> LossTerms:
    """Every term of one gradient step's objective on ``batch`` (with graph), weighted as the step adds them.

    ``dynamics`` (in the order the step sums them; Adam 1 steps their sum): ``pred`` = E·L_pred (multiple-choice
    NLL; members' losses summed, PETS), ``backward`` = w_b·E·L_back (cadm), ``weight_decay``, ``logvar_bound`` =
    coef·bound, ``nce`` = w·L_NCE, ``ria_dist`` = w_d·E·(mean same-episode intervention distance).
    ``relation`` = w_r·(relational BCE) (ria: Adam 2, encoder + relational head). ``parts``: ``nce_traj`` =
    −w·Σ_i I(c_i; T) and ``nce_cross`` = +w·(the cross penalty of ``model.cross_mi``) of decomposed NCE.
    ``log``: the detached values the metrics record (``loss_pred``, ``loss_nce``, ...).

    ``pairs`` (ria; ``pair_batch``): the pair batch of the RIA terms (``domino.objectives.ria.ria_terms``,
    labelled by episode only). ``batch_heads`` (``head_assignment: batch_per_member``; ``heads`` is ignored):
    every member picks, per segment (episode, (t + j) // segment_length) present in the batch, its own
    lowest-NLL head from this batch's detached NLL (rows weighted by bootstrap count x validity).
    ``anchor_padding: full``: the NCE term is the mean over the batch rows with t >= history only (no separate
    anchors are drawn; a batch without such rows adds 0).
    """
    E = cfg.ensemble_size
    out = LossTerms()
    query = wm.encode_heads(batch.history) if wm.context_size > 0 else None  # [B, Nh, Dh]
    ctx = None if query is None else query.flatten(-2)  # [B, C]
    weight = boot[:, :, None] * batch.future_mask[None]  # [E, B, Hf]
    row_w = (weight / weight.sum((1, 2), keepdim=True).clamp_min(1e-12)).reshape(-1)  # each member sums to 1
    _prediction_terms(cfg, wm, spec, out, batch, ctx, weight, row_w, heads, batch_heads)
    if contrastive is not None and query is not None:
        _nce_terms(cfg, wm, out, batch, query, contrastive)
    if pairs is not None and wm.relation is not None and len(pairs) < 2:  # ria_group 0, a 1-row last batch
        zero = out.dynamics["pred"].new_zeros(())
        out.log.update({k: zero for k in ("loss_ria_dist", "loss_ria_relation", "ria_weight_mean",
                                          "ria_same_fraction")})
        pairs = None
    if pairs is not None and wm.relation is not None:
        rt = ria_terms(wm, pairs, pairs.episode, cfg)
        out.dynamics["ria_dist"] = cfg.ria_dist_weight * E * rt["dist"]
        out.relation = cfg.ria_relation_weight * rt["relation"]
        out.log.update(loss_ria_dist=rt["dist"].detach(), loss_ria_relation=rt["relation"].detach(),
                       ria_weight_mean=rt["weight_mean"].detach(), ria_same_fraction=rt["same_fraction"].detach())
    return out

def _prediction_terms(cfg: ModelConfig, wm: WorldModel, spec: ModelSpec, out: LossTerms, batch: WindowBatch, ctx: torch.Tensor | None, weight: torch.Tensor,
                      row_w: torch.Tensor, heads: torch.Tensor | None, batch_heads: bool) -> None:
    """``pred``, ``backward``, ``weight_decay`` and ``logvar_bound`` of ``loss_terms``."""
    E, H = cfg.ensemble_size, cfg.num_heads
    B, Hf = batch.obs.shape[:2]

    def expand(x: torch.Tensor) -> torch.Tensor:
        return x.unsqueeze(0).expand(E, -1, -1, -1)  # [B, Hf, d] -> [E, B, Hf, d]

    obs, act, nxt = expand(batch.obs), expand(batch.act), expand(batch.next_obs)
    target = wm.target_norm(model_target(batch.obs, batch.next_obs, spec))  # [B, Hf, o]
    mean, logvar = wm.forward_normalised(obs, act, ctx, None)  # [E, B, Hf, H, o]
    nll = gaussian_nll(mean, logvar, expand(target).unsqueeze(-2).expand_as(mean))  # [E, B, Hf, H]
    if batch_heads and H > 1:
        L = cfg.segment_length
        step = batch.t[:, None] + torch.arange(Hf, device=batch.t.device)  # [B, Hf]
        per_ep = int(batch.t.max()) // L + Hf // L + 2 if B else 1  # > any (t + j) // L of the batch
        seg = (batch.episode[:, None] * per_ep + step // L).reshape(-1)  # [B * Hf]
        heads = member_segment_assignment(nll.detach().reshape(E, B * Hf, H), seg, weight.reshape(E, -1))
        heads = heads.view(E, B, Hf)
    if heads is None or H == 1:
        assign = None
    else:
        assign = (heads if heads.ndim == 3 else heads.unsqueeze(0).expand(E, -1, -1)).reshape(-1)
    # multiple_choice_loss is the weighted mean over rows; rows of member e weigh 1/E in total -> mean over members
    loss_pred = multiple_choice_loss(nll.reshape(-1, H), assign, row_w)
    out.dynamics["pred"] = E * loss_pred  # PETS: members' losses are summed
    out.log["loss_pred"] = loss_pred.detach()
    wd = wm.forward_model.weight_decay_loss(cfg.weight_decay)
    bound = wm.forward_model.logvar_bound_loss()
    if wm.backward_model is not None:
        b_target = wm.back_target_norm(model_target(batch.next_obs, batch.obs, spec))  # [B, Hf, o]
        b_mean, b_logvar = wm.backward_normalised(nxt, act, ctx)  # [E, B, Hf, o]
        b_nll = gaussian_nll(b_mean, b_logvar, expand(b_target))  # [E, B, Hf]
        loss_back = multiple_choice_loss(b_nll.reshape(-1, 1), None, row_w)
        out.dynamics["backward"] = cfg.backward_weight * E * loss_back
        out.log["loss_backward"] = loss_back.detach()
        wd = wd + wm.backward_model.weight_decay_loss(cfg.weight_decay)
        bound = bound + wm.backward_model.logvar_bound_loss()
    out.dynamics["weight_decay"] = wd
    out.dynamics["logvar_bound"] = cfg.logvar_bound_coef * bound
    out.log["loss_weight_decay"] = wd.detach()
    out.log["loss_logvar_bound"] = bound.detach()

def _nce_terms(cfg: ModelConfig, wm: WorldModel, out: LossTerms, batch: WindowBatch, query: torch.Tensor,
               contrastive: ContrastiveSampler) -> None:
    """``nce`` (and its decomposed ``parts``) of ``loss_terms``: positives and negatives by environment."""
    episode_np, t_np = batch.episode.cpu().numpy(), batch.t.cpu().numpy()
    if cfg.anchor_padding == "full":  # NCE anchors: only the rows whose history window is full
        keep = t_np >= cfg.history
        episode_np, t_np = episode_np[keep], t_np[keep]
        query = query[torch.from_numpy(keep).to(query.device)]
    if query.shape[0] == 0:  # nothing to contrast in this batch
        empty = ("nce_bound_traj", "nce_cross", "loss_nce") if cfg.nce == "decomposed" else ("nce_bound_traj", "loss_nce")
        empty += ("cross_dependence",) if cfg.nce == "decomposed" and cfg.cross_mi == "hsic" else ()
        zero = out.dynamics["pred"].new_zeros(())
        out.log.update({k: zero for k in empty})
        return
    cb = contrastive.sample_for(episode_np, t_np)
    with torch.no_grad():
        pos = wm.encode_heads(cb.positive, key=True)  # [B, Nh, Dh]
        neg = wm.encode_heads(cb.negatives, key=True)  # [B, K-1, Nh, Dh]
    K = neg.shape[1] + 1
    if cfg.nce == "decomposed":
        parts = decomposed_nce_parts(query, pos, neg, cfg.tau_traj, cfg.tau_cross, cfg.cross_mi)
        loss_nce = parts["penalty"] - parts["traj"]
        out.parts["nce_traj"] = -cfg.nce_weight * parts["traj"]
        if query.shape[1] > 1:
            out.parts["nce_cross"] = cfg.nce_weight * parts["penalty"]
        out.log["nce_bound_traj"], out.log["nce_cross"] = parts["traj"].detach(), parts["mi_cross"]
        if "dependence" in parts:
            out.log["cross_dependence"] = parts["dependence"]
    else:  # infonce on the one entangled context
        ce = info_nce(query[:, 0], pos[:, 0], neg[:, :, 0], cfg.tau_traj)
        loss_nce = ce - math.log(K)  # = -I_NCE, like the decomposed loss with N = 1
        out.log["nce_bound_traj"] = info_nce_bound(ce.detach(), K)
    out.dynamics["nce"] = cfg.nce_weight * loss_nce
    out.log["loss_nce"] = loss_nce.detach()
