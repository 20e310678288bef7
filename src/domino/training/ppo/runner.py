"""Envs stepped in lockstep with auto-reset, the per-env (Δs, a) windows the frozen encoder reads
(``domino.data.windows.ContextWindow``, as the MPC agent keeps them), and evaluation episodes."""

from __future__ import annotations

from typing import Mapping, Protocol, Sequence

import numpy as np
import torch

from domino.data.store import confounder_vector
from domino.data.windows import ContextWindow
from domino.training.ppo.encoder import FrozenEncoder


class ContextTracker:
    """Per-env history windows of (Δs, a) [B, Hp, .] (``window``: newest last, zero-filled at reset), the true
    confounders of each env's episode (oracle-context only) and the encoder's contexts of them."""

    def __init__(self, encoder: FrozenEncoder, num_envs: int, obs_dim: int, act_dim: int, device: torch.device) -> None:
        self.encoder, self.device, self.num_envs = encoder, device, num_envs
        self.window = ContextWindow(num_envs, encoder.history, obs_dim, act_dim, device)
        self.conf: torch.Tensor | None = None  # [B, k] true confounders (oracle-context only)

    def reset(self, index: int, confounders: Mapping[str, float] | None) -> None:
        """Forget env ``index``'s history; record its new episode's confounders (from the reset info)."""
        self.window.reset(index)
        if self.encoder.needs_confounders:
            if not confounders:
                raise ValueError("an oracle-context encoder needs the env's confounders in its reset info")
            vec = torch.as_tensor(confounder_vector(dict(confounders)), device=self.device)
            if self.conf is None:
                self.conf = torch.zeros(self.num_envs, vec.shape[0], device=self.device)
            self.conf[index] = vec

    def push(self, obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> None:
        """Append one real transition per env: raw obs [B, o], the applied action [B, a], raw next obs [B, o]."""
        self.window.push(obs, act, next_obs)

    def context(self) -> torch.Tensor:
        """[B, C]: the encoder on the current windows (no gradient)."""
        return self.encoder(self.window.history(self.conf))


class VecRunner:
    """A list of envs stepped in lockstep with auto-reset, their history windows and running episode returns."""

    def __init__(self, envs: Sequence, encoder: FrozenEncoder | None, device: torch.device) -> None:
        self.envs = list(envs)
        self.num_envs = len(self.envs)
        self.obs_dim = self.envs[0].observation_space.shape[0]
        self.act_dim = self.envs[0].action_space.shape[0]
        self.device = device
        self.tracker = None if encoder is None else ContextTracker(encoder, self.num_envs, self.obs_dim, self.act_dim, device)
        self.obs = np.zeros((self.num_envs, self.obs_dim), np.float32)
        self.ep_return = np.zeros(self.num_envs, np.float64)
        self.discounted = np.zeros(self.num_envs, np.float64)  # reward normalisation's running discounted return
        self.episode_returns_done: list[float] = []
        self.final_context: torch.Tensor | None = None
        self.confounders: list[dict] = [{} for _ in self.envs]

    def reset(self, seeds: Sequence[int]) -> None:
        """Reset every env with its seed (the start of an iteration or an evaluation)."""
        for i, (env, s) in enumerate(zip(self.envs, seeds)):
            self._reset_one(i, env.reset(seed=int(s)))
        self.ep_return[:] = 0.0
        self.discounted[:] = 0.0

    def _reset_one(self, i: int, out) -> None:
        obs, info = out
        self.obs[i] = obs
        self.confounders[i] = dict((info or {}).get("confounders") or {})
        if self.tracker is not None:
            self.tracker.reset(i, self.confounders[i])

    def context(self) -> torch.Tensor | None:
        return None if self.tracker is None else self.tracker.context()

    def step(self, actions: np.ndarray, autoreset: bool = True, active: np.ndarray | None = None):
        """Step every env (those of ``active`` only; the others get reward 0 and keep their obs);
        (reward [B], terminated [B], truncated [B], final obs [B, o]); with ``autoreset`` ended envs are reset.

        ``final_context`` is the context after each env's last transition (for the truncation bootstrap).
        """
        B = self.num_envs
        nxt = self.obs.copy()
        rew, term, trunc = np.zeros(B), np.zeros(B, bool), np.zeros(B, bool)
        for i in (range(B) if active is None else np.flatnonzero(active)):
            o, r, te, tr, _ = self.envs[i].step(actions[i])
            nxt[i], rew[i], term[i], trunc[i] = o, r, te, tr
        if self.tracker is not None:
            dev = self.device
            self.tracker.push(torch.as_tensor(self.obs, device=dev), torch.as_tensor(actions, dtype=torch.float32, device=dev),
                              torch.as_tensor(nxt, device=dev))
            self.final_context = self.tracker.context() if (trunc & ~term).any() else None
        self.ep_return += rew
        done = term | trunc
        self.episode_returns_done = [float(self.ep_return[i]) for i in np.flatnonzero(done)]
        final = nxt.copy()  # before the resets overwrite rows of self.obs
        self.obs = nxt
        if autoreset:
            for i in np.flatnonzero(done):
                self._reset_one(i, self.envs[i].reset())
                self.ep_return[i] = 0.0
        return rew, term, trunc, final


class Policy(Protocol):
    """What evaluation needs of a learner (``PPOLearner``)."""

    encoder: FrozenEncoder | None
    device: torch.device

    def act(self, obs: np.ndarray, ctx: torch.Tensor | None = None, deterministic: bool = True,
            generator: torch.Generator | None = None) -> np.ndarray: ...


def evaluate_policy(learner: Policy, envs: Sequence, seeds: Sequence[int], steps: int,
                    deterministic: bool = True, generator: torch.Generator | None = None) -> list[float]:
    """One episode per env (lockstep, at most ``steps`` long); their undiscounted returns."""
    runner = VecRunner(envs, learner.encoder, learner.device)
    runner.reset(seeds)
    returns = np.zeros(len(envs))
    active = np.ones(len(envs), bool)
    for _ in range(steps):
        a = learner.act(runner.obs, runner.context(), deterministic=deterministic, generator=generator)
        rew, term, trunc, _ = runner.step(a, autoreset=False, active=active)
        returns += rew
        active &= ~(term | trunc)
        if not active.any():
            break
    return [float(r) for r in returns]
