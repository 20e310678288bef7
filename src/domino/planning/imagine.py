"""Imagined rollouts of candidate action sequences through a planning model (the MPC agent's objective).

``ModelRollout`` owns how a candidate is imagined: ``particles`` and ``propagation`` (``ts_inf``: PETS's
particles fixed to one member each, next = mean + std·ε; ``mean``: one deterministic rollout per member;
``average``: one rollout on the members' average), the matmul ``precision`` (``bf16``: the model's step
under bfloat16 autocast, the imagined state in fp32), the termination fn (a rollout's rewards after its
terminating step do not count) and an optionally compiled step. What every imagined step of one plan
shares (``model.fixed_parts``: contexts, heads, folded normalisers) is computed once per planning call.
"""

from __future__ import annotations

import warnings
from typing import Callable

import torch

from domino.envs.registry import RewardFn, TerminationFn
from domino.planning.model import PlanningModel


class ModelRollout:
    """Scores candidate sequences [B, P, T, A] by imagined rollouts from obs [B, o] (``objective``)."""

    def __init__(self, model: PlanningModel, reward_fn: RewardFn, termination_fn: TerminationFn | None,
                 particles: int, propagation: str, precision: str, generator: torch.Generator,
                 compile: bool = False) -> None:
        self.model, self.reward_fn, self.termination_fn = model, reward_fn, termination_fn
        self.particles, self.propagation, self.precision = int(particles), propagation, precision
        self.generator = generator  # the agent's: candidates and particle noise draw from one stream
        self._step_fn = self._imagine_step
        self.compiled = False
        if compile:
            try:
                self._step_fn = torch.compile(self._imagine_step, dynamic=False)
                self.compiled = True
            except Exception as exc:  # noqa: BLE001 - any compile failure falls back to eager
                warnings.warn(f"torch.compile unavailable ({type(exc).__name__}: {exc}); planning runs eagerly")

    @property
    def evaluations_per_candidate_step(self) -> int:
        """Model evaluations (one member's MLP on one row) per candidate per imagined step: ``particles``
        for ``ts_inf``, E for ``mean`` and ``average``."""
        return self.particles if self.propagation == "ts_inf" else int(self.model.ensemble_size)

    def fixed_parts(self, ctx: torch.Tensor, head: torch.Tensor | None, num_envs: int):
        """What every imagined step of one plan shares: the model's ``fixed_parts`` (computed once per plan) if it
        has them, else (context, head) for ``predict``."""
        if hasattr(self.model, "predict_fixed"):
            return self.model.fixed_parts(ctx, head, num_envs)
        return ctx, head

    def _predict(self, s: torch.Tensor, a: torch.Tensor, fixed) -> tuple[torch.Tensor, torch.Tensor]:
        if hasattr(self.model, "predict_fixed"):
            return self.model.predict_fixed(s, a, fixed)
        return self.model.predict(s, a, *fixed)

    def _imagine_step(
        self, s: torch.Tensor, a: torch.Tensor, fixed, eps: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One imagined step of s [E', B, R, o] (E' = E, or 1 for ``average``) under a [E', B, R, a];
        ``fixed``: :meth:`fixed_parts` of the plan's contexts and heads."""
        e = int(self.model.ensemble_size)
        average = self.propagation == "average"
        s_in = s.expand(e, *s.shape[1:]).contiguous() if average else s
        a_in = a.expand(e, *a.shape[1:]) if average else a
        if self.precision == "bf16":
            with torch.autocast(device_type=s.device.type, dtype=torch.bfloat16):
                mean, std = self._predict(s_in, a_in, fixed)  # [E, B, R, o]
            mean, std = mean.float(), std.float()  # the imagined state itself stays fp32
        else:
            mean, std = self._predict(s_in, a_in, fixed)  # [E, B, R, o]
        if average:
            nxt = mean.mean(dim=0, keepdim=True)  # [1, B, R, o]: the members' average prediction
        elif eps is None:
            nxt = mean  # "mean": each member's deterministic prediction
        else:
            nxt = torch.addcmul(mean, std, eps)
        rew = self.reward_fn(s, a, nxt)  # [E', B, R]
        done = None if self.termination_fn is None else self.termination_fn(s, a, nxt).bool()
        return nxt, rew, done

    def _step(self, *args):
        try:
            return self._step_fn(*args)
        except Exception as exc:  # noqa: BLE001 - e.g. no C++ compiler for inductor
            if not self.compiled:
                raise
            warnings.warn(f"compiled planning step failed ({type(exc).__name__}: {exc}); falling back to eager")
            self._step_fn, self.compiled = self._imagine_step, False
            return self._step_fn(*args)

    def objective(
        self, obs: torch.Tensor, ctx: torch.Tensor, head: torch.Tensor | None, states: list | None = None
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """Scores [B, P] of candidates [B, P, T, A]; ``states`` (``imagine``) receives each step's [B, P, o] mean state."""
        # rollouts per candidate: ts_inf E members × particles/E; mean E members × 1; average 1 (all members averaged)
        ens = int(self.model.ensemble_size)
        e = 1 if self.propagation == "average" else ens
        pe = self.particles // ens if self.propagation == "ts_inf" else 1
        noisy = self.propagation == "ts_inf"
        fixed = self.fixed_parts(ctx, head, obs.shape[0])

        def objective(actions: torch.Tensor) -> torch.Tensor:  # [B, P, T, A] -> [B, P]
            b, p, t, a = actions.shape
            r = p * pe  # row j·pe + k = particle k (of this member) of candidate j
            acts = actions.permute(2, 0, 1, 3).unsqueeze(3).expand(t, b, p, pe, a).reshape(t, b, r, a)
            s = obs[None, :, None, :].expand(e, b, r, obs.shape[-1]).contiguous()  # [E, B, R, o]; one compiled graph
            ret = torch.zeros(e, b, r, device=obs.device)
            alive = torch.ones(e, b, r, dtype=torch.bool, device=obs.device)
            zero = torch.zeros((), device=obs.device)
            for k in range(t):
                eps = torch.randn(s.shape, generator=self.generator, device=obs.device) if noisy else None
                s_next, rew, done = self._step(s, acts[k].unsqueeze(0).expand(e, b, r, a), fixed, eps)
                if done is None:
                    ret = ret + rew
                else:
                    ret = ret + torch.where(alive, rew, zero)
                    alive = alive & ~done
                s = s_next
                if states is not None:
                    states.append(s.view(e, b, p, pe, -1).mean(dim=(0, 3)))
            return ret.view(e, b, p, pe).mean(dim=(0, 3))  # [B, P]

        return objective
