"""Trajectory data: the per-environment store, history windows, env-grouped sampling, normalisers."""

from domino.data.normalizer import Normalizer
from domino.data.processing import input_obs_dim, model_input_obs, model_target, next_obs_from_target
from domino.data.store import Episode, TrajectoryStore
from domino.data.windows import (
    ContrastiveBatch,
    ContrastiveSampler,
    History,
    WindowBatch,
    WindowSampler,
    history_from_arrays,
)

__all__ = [
    "ContrastiveBatch",
    "ContrastiveSampler",
    "Episode",
    "History",
    "Normalizer",
    "TrajectoryStore",
    "WindowBatch",
    "WindowSampler",
    "history_from_arrays",
    "input_obs_dim",
    "model_input_obs",
    "model_target",
    "next_obs_from_target",
]
