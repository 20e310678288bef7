"""Kernel dependence between the N contexts over a batch: the ``cross_mi=hsic`` alternative to the NCE cross term.

The paper's I_NCE(c_i; c_j) scores c_i against c_j with a dot-product critic, which cannot see a
dependence such as c_j = R c_i (a rotated copy: the critic's positive and negatives all move together).
Centred kernel alignment (normalised HSIC, Gretton et al. 2005; Kornblith et al. 2019) with a Gaussian
kernel measures any dependence between c_i and c_j across the batch's windows: 1 for any
distance-preserving map of one onto the other, → 0 for independent contexts as the batch grows.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def gaussian_gram(x: torch.Tensor) -> torch.Tensor:
    """[..., B, D] -> [..., B, B] Gaussian kernel exp(−‖x_a − x_b‖² / m), m = the median off-diagonal ‖x_a − x_b‖².

    The bandwidth (median heuristic) is detached: it rescales the kernel, it is not a thing to optimise.
    """
    if x.ndim < 2 or x.shape[-2] < 2:
        raise ValueError(f"gaussian_gram wants [..., B >= 2, D], got {tuple(x.shape)}")
    d2 = torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist").square()  # [..., B, B], exact
    b = x.shape[-2]
    off = ~torch.eye(b, dtype=torch.bool, device=x.device)
    med = d2.detach()[..., off].quantile(0.5, dim=-1).clamp_min(1e-12)  # [...], numpy's median
    return torch.exp(-d2 / med[..., None, None])


def _centred(gram: torch.Tensor) -> torch.Tensor:
    """H K H with H = I − 11ᵀ/B, for [..., B, B]."""
    return gram - gram.mean(-1, keepdim=True) - gram.mean(-2, keepdim=True) + gram.mean((-2, -1), keepdim=True)


def hsic(k: torch.Tensor, l: torch.Tensor) -> torch.Tensor:
    """Biased HSIC estimate tr(K H L H) / (B − 1)² of two [..., B, B] Gram matrices."""
    b = k.shape[-1]
    return (_centred(k) * l).sum((-2, -1)) / (b - 1) ** 2


def context_cka(contexts: torch.Tensor, normalize: bool = True) -> torch.Tensor:
    """[N, B, D] contexts of B windows -> [N, N] CKA(c_i, c_j) = HSIC(K_i, K_j) / √(HSIC(K_i, K_i) HSIC(K_j, K_j)).

    Gaussian kernels (``gaussian_gram``) on the contexts, L2-normalised first when ``normalize`` (the space
    the cosine InfoNCE critic sees). The diagonal is 1 (up to rounding); every entry lies in [0, 1].
    """
    if contexts.ndim != 3:
        raise ValueError(f"context_cka wants contexts [N, B, D], got {tuple(contexts.shape)}")
    x = F.normalize(contexts, dim=-1) if normalize else contexts
    k = gaussian_gram(x)  # [N, B, B]
    h = hsic(k[:, None], k[None])  # [N, N]
    scale = torch.diagonal(h).clamp_min(1e-24).sqrt()
    return h / (scale[:, None] * scale[None])
