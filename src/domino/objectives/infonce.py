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
    temperatures as the reference layout ``decomposed_nce_loss`` of tests/nce_reference.py. ``traj`` = Σ_i I_NCE(c_i; T). ``penalty`` by ``cross_mi``:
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
