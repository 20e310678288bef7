"""What the epochs of one ``Trainer.train`` call share, and mbrl-lib's early stopping on held-out episodes."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from domino.data.store import TrajectoryStore
from domino.data.windows import ContrastiveSampler, WindowSampler

if TYPE_CHECKING:  # annotations only: the trainer imports this module
    from domino.training.trainer import Trainer


def improved(best: float, new: float, threshold: float) -> bool:
    """mbrl-lib's rule: a relative decrease (best - new) / |best| > threshold (written without the division,
    so best = 0 needs new < 0); a non-finite ``new`` never improves, anything finite beats a non-finite best."""
    if not math.isfinite(new):
        return False
    if not math.isfinite(best):
        return True
    return best - new > threshold * abs(best)


@dataclasses.dataclass
class EpochSetup:
    """What the epochs of one ``Trainer.train`` call share."""

    sampler: WindowSampler
    contrastive: ContrastiveSampler | None
    boot: torch.Tensor  # [E, W] bootstrap counts
    lengths: np.ndarray  # [n_ep]
    lengths_t: torch.Tensor
    offsets_t: torch.Tensor
    warmup: bool  # the first call: every head trained on every window
    per_member: bool  # head_assignment batch_per_member (after the warm-up)


class EarlyStopping:
    """mbrl-lib's rule on held-out episodes: the score before training is the first best; stop after ``patience``
    epochs without a relative improvement > ``improvement_threshold``; the best weights are restored."""

    def __init__(self, trainer: "Trainer", holdout: TrajectoryStore, warmup: bool) -> None:
        self.trainer, self.holdout, self.warmup = trainer, holdout, warmup
        self.best_nll, self.best_state = trainer.heldout_nll(holdout, warmup), trainer.weights_copy()
        self.best_epoch, self.since_best = 0, 0

    def after_epoch(self, means: dict[str, float], epoch: int) -> bool:
        """Score the epoch (``means["holdout_nll"]``); whether to stop."""
        cfg = self.trainer.config
        nll = self.trainer.heldout_nll(self.holdout, self.warmup)
        means["holdout_nll"] = nll
        if improved(self.best_nll, nll, cfg.improvement_threshold):
            self.best_nll, self.best_state, self.best_epoch, self.since_best = nll, self.trainer.weights_copy(), epoch, 0
        else:
            self.since_best += 1
        return self.since_best >= cfg.patience

    def finish(self, history: list[dict[str, float]]) -> None:
        self.trainer.world_model.load_state_dict(self.best_state)
        for h in history:
            h.update(epochs_run=len(history), best_epoch=self.best_epoch, holdout_nll_best=self.best_nll)
