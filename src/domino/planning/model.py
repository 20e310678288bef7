"""What the planner needs from a dynamics model (the real WorldModel and oracle models both fit)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch

from domino.data import History  # the (Δs, a) history windows [..., Hp, .]


@runtime_checkable
class PlanningModel(Protocol):
    """A (context-conditioned, multi-head) ensemble dynamics model in raw observation space.

    A model may also offer ``fixed_parts(context, head, num_envs)`` and ``predict_fixed(obs, act, fixed)``
    (``WorldModel`` does): the agent then computes what a planning call's imagined steps share once per
    call instead of once per step; ``predict`` must equal ``predict_fixed`` of ``fixed_parts``.
    """

    ensemble_size: int
    num_heads: int
    history: int  # H_past: how many (Δs, a) pairs ``encode`` reads
    context_size: int  # 0 for models without context

    def encode(self, history: History) -> torch.Tensor:
        """Contexts [B, context_size] from history windows [B, Hp, ...]."""
        ...

    def predict(
        self, obs: torch.Tensor, act: torch.Tensor, context: torch.Tensor, head: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std) of the next observation, each [E, B, R, o], from obs [E, B, R, o], act [E, B, R, a],
        context [B, C] (shared by the R rows of env b) and head [B] (None = average over heads)."""
        ...


def check_model(model: object) -> None:
    """Raise a ValueError naming what is missing if ``model`` does not fit :class:`PlanningModel`."""
    missing = [n for n in ("ensemble_size", "num_heads", "history", "context_size", "encode", "predict")
               if not hasattr(model, n)]
    if missing:
        raise ValueError(f"model {type(model).__name__} lacks {', '.join(missing)} (see domino.planning.PlanningModel)")
    for n in ("ensemble_size", "num_heads"):
        if int(getattr(model, n)) < 1:
            raise ValueError(f"model.{n} must be >= 1, got {getattr(model, n)}")
    for n in ("history", "context_size"):
        if int(getattr(model, n)) < 0:
            raise ValueError(f"model.{n} must be >= 0, got {getattr(model, n)}")
