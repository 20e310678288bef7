"""Loss functions: InfoNCE, the decomposed MI objective, kernel dependence (CKA), Gaussian NLL, multiple-choice head assignment."""

from domino.objectives.heads import multiple_choice_loss, segment_head_assignment, segment_mean
from domino.objectives.dependence import context_cka
from domino.objectives.infonce import decomposed_nce_parts, info_nce, info_nce_bound
from domino.objectives.likelihood import gaussian_nll, masked_mean

__all__ = [
    "context_cka",
    "decomposed_nce_parts",
    "gaussian_nll",
    "info_nce",
    "info_nce_bound",
    "masked_mean",
    "multiple_choice_loss",
    "segment_head_assignment",
    "segment_mean",
]
