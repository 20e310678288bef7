"""The decomposed objective in its [N, B, D] layout, a reference for the tests (src computes it with
``domino.objectives.decomposed_nce_parts``, whose results these tests compare against this one)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from domino.objectives.infonce import _check_temperature


def decomposed_nce_loss(
    query: torch.Tensor,
    positive: torch.Tensor,
    negatives: torch.Tensor,
    tau_traj: float = 0.004,
    tau_cross: float = 0.1,
    normalize: bool = True,
    cross_positive: torch.Tensor | None = None,
    cross_floor: float | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Loss to MINIMISE, −L_NCE, with L_NCE = Σ_i I_NCE(c_i; T) − Σ_j Σ_{i≠j} I_NCE(c_i; c_j) (Algorithm 1).

    query [N, B, D]: the N contexts c_i of the anchor windows (online encoder); positive [N, B, D]: the
    keys of a positive window from the same env; negatives [N, B, K-1, D] (or a shared [N, K-1, D]):
    the keys of K-1 windows from other envs. Each I_NCE is ``log K - info_nce`` (so L_NCE is a sum of bounds).

    * I_NCE(c_i; T), temperature ``tau_traj``: query c_i, positive c_i of the positive window,
      negatives c_i of the negative windows (the same head on both sides).
    * I_NCE(c_i; c_j), i ≠ j, temperature ``tau_cross``: query c_i of the anchor, positive c_j of the
      positive window (or of ``cross_positive`` [N, B, D] if given, e.g. the key encoder on the anchor
      window itself), negatives c_j of the negative windows. It estimates how much c_i tells about the
      environment's c_j; minimising it pushes c_i away from the same-env c_j, towards other envs' c_j.

    ``cross_floor`` (default None = the paper's plain form): minimise max(I_NCE(c_i; c_j), floor) instead,
    e.g. floor 0: an estimate below 0 (c_i anti-aligned with the same env's c_j) still carries information
    about c_j, and without a floor the objective keeps pushing towards it. Reported terms are unclamped.

    With N = 1 the cross sum is empty and the loss is MINO's: ``info_nce(c_1) - log K``.
    Returns (loss, terms) with detached terms: ``mi_traj`` [N], ``mi_cross`` [N, N] (zero diagonal),
    ``mi_traj_sum``, ``mi_cross_sum``, ``l_nce``.
    """
    _check_temperature("tau_traj", tau_traj)
    _check_temperature("tau_cross", tau_cross)
    if query.ndim != 3 or positive.shape != query.shape:
        raise ValueError(
            f"decomposed_nce_loss wants query and positive [N, B, D], got {tuple(query.shape)}, {tuple(positive.shape)}"
        )
    n, b, d = query.shape
    if negatives.ndim == 3:
        if negatives.shape[0] != n or negatives.shape[-1] != d:
            raise ValueError(f"shared negatives must be [N={n}, K-1, D={d}], got {tuple(negatives.shape)}")
        negatives = negatives[:, None].expand(n, b, *negatives.shape[1:])
    if negatives.ndim != 4 or negatives.shape[:2] != (n, b) or negatives.shape[-1] != d:
        raise ValueError(f"negatives must be [N={n}, B={b}, K-1, D={d}], got {tuple(negatives.shape)}")
    k_total = negatives.shape[2] + 1
    cross_pos = positive if cross_positive is None else cross_positive
    if cross_pos.shape != query.shape:
        raise ValueError(f"cross_positive must be [N, B, D] = {tuple(query.shape)}, got {tuple(cross_pos.shape)}")
    if normalize:
        query, positive, cross_pos, negatives = (F.normalize(x, dim=-1) for x in (query, positive, cross_pos, negatives))
    # all ordered head pairs (i = query head, j = key head) at once
    pos = torch.einsum("ibd,jbd->ijb", query, cross_pos)  # [N, N, B]
    if cross_positive is not None:  # the diagonal (I(c_i; T)) always uses the positive window
        diag = (query * positive).sum(-1)  # [N, B]
        eye = torch.eye(n, dtype=torch.bool, device=query.device)[:, :, None]
        pos = torch.where(eye, diag[:, None, :], pos)
    neg = torch.einsum("ibd,jbkd->ijbk", query, negatives)  # [N, N, B, K-1]
    eye = torch.eye(n, dtype=query.dtype, device=query.device)
    inv_tau = (eye / tau_traj + (1 - eye) / tau_cross)[:, :, None, None]  # [N, N, 1, 1]
    logits = torch.cat([pos[..., None], neg], dim=-1) * inv_tau  # [N, N, B, K]
    ce = (torch.logsumexp(logits, dim=-1) - logits[..., 0]).mean(-1)  # [N, N]
    bounds = math.log(k_total) - ce  # [N, N]
    off = 1 - eye
    mi_traj = torch.diagonal(bounds)  # [N]
    mi_cross = bounds * off  # [N, N]
    cross_opt = mi_cross if cross_floor is None else torch.clamp(bounds, min=cross_floor) * off
    l_nce = mi_traj.sum() - cross_opt.sum()
    terms = {
        "mi_traj": mi_traj.detach(),
        "mi_cross": mi_cross.detach(),
        "mi_traj_sum": mi_traj.sum().detach(),
        "mi_cross_sum": mi_cross.sum().detach(),
        "l_nce": (mi_traj.sum() - mi_cross.sum()).detach(),
    }
    return -l_nce, terms
