"""Loss functions: InfoNCE, the decomposed MI objective, Gaussian NLL, multiple-choice head assignment."""

from domino.objectives.heads import multiple_choice_loss, segment_head_assignment, segment_mean
from domino.objectives.infonce import decomposed_nce_loss, info_nce, info_nce_bound
from domino.objectives.likelihood import gaussian_nll, masked_mean

__all__ = [
    "decomposed_nce_loss",
    "gaussian_nll",
    "info_nce",
    "info_nce_bound",
    "masked_mean",
    "multiple_choice_loss",
    "segment_head_assignment",
    "segment_mean",
]
