"""InfoNCE (appendix D.3, Algorithm 3) and the decomposed MI objective of Algorithm 1."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from domino.objectives.dependence import context_cka


def _check_temperature(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")


def info_nce(
    query: torch.Tensor,
    positive: torch.Tensor,
    negatives: torch.Tensor,
    temperature: float,
    normalize: bool = True,
    reduction: str = "mean",
) -> torch.Tensor:
    """InfoNCE cross-entropy with the positive at index 0 (Algorithm 3); the MI bound is ``log K - loss``.

    query [B, D], positive [B, D], negatives [B, K-1, D] (per-sample) or [K-1, D] (a shared queue).
    Logits are q·k / temperature; with ``normalize`` (default, MoCo practice) q and k are L2-normalised
    first, i.e. the critic is cosine similarity / temperature (with τ = 0.004 raw dot products explode).
    ``normalize=False`` uses raw dot products (e.g. for a learned bilinear critic). Gradients flow into
    every argument that requires them: pass detached keys when keys get no gradient (MoCo).
    ``reduction``: "mean" -> scalar, "none" -> [B].
    """
    _check_temperature("temperature", temperature)
    if query.ndim != 2 or positive.shape != query.shape:
        raise ValueError(f"info_nce wants query and positive [B, D], got {tuple(query.shape)}, {tuple(positive.shape)}")
    if negatives.ndim not in (2, 3) or negatives.shape[-1] != query.shape[-1]:
        raise ValueError(f"info_nce wants negatives [B, K-1, D] or [K-1, D], got {tuple(negatives.shape)}")
    if negatives.ndim == 3 and negatives.shape[0] != query.shape[0]:
        raise ValueError(f"negatives batch {negatives.shape[0]} != query batch {query.shape[0]}")
    if normalize:
        query, positive, negatives = (F.normalize(x, dim=-1) for x in (query, positive, negatives))
    l_pos = (query * positive).sum(-1, keepdim=True)  # [B, 1]
    if negatives.ndim == 3:
        l_neg = torch.einsum("bd,bkd->bk", query, negatives)  # [B, K-1]
    else:
        l_neg = query @ negatives.T  # [B, K-1]
    logits = torch.cat([l_pos, l_neg], dim=1) / temperature  # [B, K]
    loss = torch.logsumexp(logits, dim=1) - logits[:, 0]  # [B] = CE with label 0
    if reduction == "mean":
        return loss.mean()
    if reduction == "none":
        return loss
    raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")


def info_nce_bound(loss: torch.Tensor, num_candidates_K: int) -> torch.Tensor:
    """The InfoNCE lower bound on MI: ``log K - loss`` (never above log K, appendix Lemma 1)."""
    if num_candidates_K < 2:
        raise ValueError(f"InfoNCE needs K >= 2 candidates (1 positive + >= 1 negative), got {num_candidates_K}")
    return math.log(num_candidates_K) - loss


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


def decomposed_nce_parts(
    query: torch.Tensor,
    positive: torch.Tensor,
    negatives: torch.Tensor,
    tau_traj: float = 0.004,
    tau_cross: float = 0.1,
    cross_mi: str = "clamp",
) -> dict[str, torch.Tensor]:
    """The two sides of the decomposed objective for one batch; the loss to minimise is ``penalty − traj``.

    query / positive [B, N, D] (anchor contexts, positive keys), negatives [B, K-1, N, D]; same pairs and
    temperatures as ``decomposed_nce_loss``. ``traj`` = Σ_i I_NCE(c_i; T). ``penalty`` by ``cross_mi``:
    "paper" Σ_{i≠j} I_NCE(c_i; c_j) (Algorithm 1), "clamp" Σ_{i≠j} max(I_NCE(c_i; c_j), 0), "hsic"
    log K · Σ_{i≠j} CKA(c_i, c_j) of the anchors' contexts over the batch (``dependence.context_cka``: sees
    any dependence, a rotated copy included, which the dot-product critic cannot; log K = the largest value
    an I_NCE bound can take, so a fully dependent pair costs what a fully informative context earns).
    Detached reports: ``mi_cross`` = Σ_{i≠j} I_NCE(c_i; c_j) (the paper's estimate, whatever the mode) and,
    for "hsic", ``dependence`` = Σ_{i≠j} CKA. With N = 1 the penalty is 0.
    """
    B, N, D = query.shape
    K = negatives.shape[1] + 1
    q, p, n = query.transpose(0, 1), positive.transpose(0, 1), negatives.permute(2, 0, 1, 3)  # [N, B, D], [N, B, K-1, D]
    ce_traj = info_nce(q.reshape(N * B, D), p.reshape(N * B, D), n.reshape(N * B, K - 1, D), tau_traj, reduction="none")
    traj = info_nce_bound(ce_traj.view(N, B).mean(1), K).sum()
    out = {"traj": traj, "penalty": traj.new_zeros(()), "mi_cross": traj.new_zeros(())}
    if N == 1:
        return out
    i, j = torch.triu_indices(N, N, 1, device=q.device)
    i, j = torch.cat([i, j]), torch.cat([j, i])  # every ordered pair i != j
    P = i.numel()
    with torch.set_grad_enabled(torch.is_grad_enabled() and cross_mi != "hsic"):  # hsic: a report only
        ce_cross = info_nce(q[i].reshape(P * B, D), p[j].reshape(P * B, D), n[j].reshape(P * B, K - 1, D), tau_cross,
                            reduction="none")
        cross = info_nce_bound(ce_cross.view(P, B).mean(1), K)  # [P]
    out["mi_cross"] = cross.sum().detach()
    if cross_mi == "paper":
        out["penalty"] = cross.sum()
    elif cross_mi == "clamp":
        out["penalty"] = cross.clamp_min(0).sum()
    elif cross_mi == "hsic":
        cka = context_cka(q)[i, j] if B >= 2 else q.new_zeros(P)  # [P]; one window has no dependence to measure
        out["penalty"] = math.log(K) * cka.sum()
        out["dependence"] = cka.sum().detach()
    else:
        raise ValueError(f"cross_mi must be 'clamp', 'paper' or 'hsic', got {cross_mi!r}")
    return out
