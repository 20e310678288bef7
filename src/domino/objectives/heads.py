"""Trajectory-wise multiple-choice learning (T-MCL): assign each segment to its best prediction head."""

from __future__ import annotations

import torch


def segment_mean(losses: torch.Tensor, segment: torch.Tensor, num_segments: int) -> torch.Tensor:
    """[M, H] per-transition losses grouped by segment id [M] -> [S, H] mean per segment (0 for empty ones)."""
    if losses.ndim != 2 or segment.shape != losses.shape[:1]:
        raise ValueError(f"segment_mean wants losses [M, H] and segment [M], got {tuple(losses.shape)}, {tuple(segment.shape)}")
    segment = segment.to(device=losses.device, dtype=torch.long)
    total = torch.zeros(num_segments, losses.shape[1], dtype=losses.dtype, device=losses.device)
    total.index_add_(0, segment, losses)
    count = torch.bincount(segment, minlength=num_segments).to(losses.dtype).clamp_min(1)
    return total / count[:, None]


def segment_head_assignment(segment_losses: torch.Tensor) -> torch.Tensor:
    """[S, H] loss of each head on each segment -> [S] long: the lowest-loss head."""
    if segment_losses.ndim != 2:
        raise ValueError(f"segment_head_assignment wants [S, H], got {tuple(segment_losses.shape)}")
    return segment_losses.argmin(dim=1)


def multiple_choice_loss(
    per_head_loss: torch.Tensor, assignment: torch.Tensor | None, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """Scalar loss from [B, H] per-head losses: only the assigned head [B] per sample, or all heads (None = warm-up).

    ``weight`` [B] (e.g. a validity mask) weights samples; the result is the weighted mean over samples.
    """
    if per_head_loss.ndim != 2:
        raise ValueError(f"multiple_choice_loss wants per_head_loss [B, H], got {tuple(per_head_loss.shape)}")
    if assignment is None:
        per_sample = per_head_loss.mean(dim=1)  # [B]
    else:
        assignment = assignment.to(device=per_head_loss.device, dtype=torch.long)
        if assignment.shape != per_head_loss.shape[:1]:
            raise ValueError(f"assignment must be [B={per_head_loss.shape[0]}], got {tuple(assignment.shape)}")
        if assignment.numel() and (assignment.min() < 0 or assignment.max() >= per_head_loss.shape[1]):
            raise ValueError(f"assignment heads must be in [0, {per_head_loss.shape[1]})")
        per_sample = per_head_loss.gather(1, assignment[:, None])[:, 0]  # [B]
    if weight is None:
        return per_sample.mean()
    weight = weight.to(per_sample)
    return (per_sample * weight).sum() / weight.sum().clamp_min(1e-12)
