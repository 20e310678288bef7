"""iCEM (Pinneri et al., CoRL 2020, "Sample-efficient Cross-Entropy Method for Real-time Planning"), batched.

The same search as ``cem.py`` (over the shared core ``optimizer.py``) (B envs at once, candidates [B, P, T, A], the same
``objective(actions [B, P, T, A]) -> [B, P]``, the same smoothed refit of a diagonal Gaussian on the
top ``elites``), with the paper's additions:

* **coloured noise**: each candidate's deviation from the mean is Gaussian noise whose power
  spectrum along the time axis is ∝ f^(−β) (``noise_beta``; 0 = white), drawn independently per
  action dim by :func:`coloured_noise` and scaled by the per-step std. Candidates are CLIPPED to the
  box (iCEM clips; our CEM instead caps the variance and truncates at ±2σ, which never needs
  clipping). Temporally correlated noise explores low-frequency action sequences, which a
  random walk of white noise reaches only by averaging out.
* **population decay**: iteration i samples N_i = max(⌊N·γ^(−i)⌋, min(N, 2K)) new candidates
  (``population`` N, ``population_decay`` γ, ``elites`` K; the paper's floor is 2K, capped at N here
  so that a population never grows).
* **kept elites**: the best M = max(1, ⌊ξ·K⌋) elites (``keep_elites`` ξ; M = 0 for ξ = 0) of
  iteration i − 1 join iteration i's pool with their scores (not re-scored), so the best sequence
  found is never lost within a control step: the best score per iteration is non-decreasing.
* **shifted elites**: the M best elites of the last iteration are carried to the next control step
  (``PlanResult.state``), shifted by one step by :func:`shift_elites`, their new last action drawn
  from the next call's initial distribution at that step (mean + std·N(0, 1), clipped), and re-scored
  at iteration 0 beside the N_0 new samples (the state changed, so their old scores are stale).
* **the mean among the candidates**: on the LAST iteration (as the paper's code), candidate 0 is the
  current mean itself, so a good mean can be the executed sequence.
* **execute the best**: the executed sequence is the best one scored in this call (``execute``
  ``best``, iCEM's default; ``mean`` executes the final mean as CEM does).

The warm start is CEM's: the final mean shifted by one step, the last step at the box midpoint
(``shift_plan``), and the variance restarts at ``init_var``. Cost per env per control step:
Σ_i N_i + M candidates (M from the second step of an episode on), each a horizon-long rollout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from domino.planning.optimizer import Objective, PlanResult, execute_mode, refit, scores, select_elites


# -- coloured noise --------------------------------------------------------------------------------
def _spectrum_scale(horizon: int, beta: float, device=None, dtype=torch.float32) -> tuple[torch.Tensor, float]:
    """Amplitude s_k = f_k^(−β/2) of the one-sided frequencies f_k = k/T (k = 0..⌊T/2⌋; f_0 := 1/T, the
    lowest nonzero frequency, so the DC term is finite) and the std of the time signal they make."""
    f = torch.arange(horizon // 2 + 1, device=device, dtype=torch.float64) / horizon
    if horizon > 1:
        f[0] = 1.0 / horizon
    else:
        f[0] = 1.0
    s = f.pow(-beta / 2.0)
    # a real signal of length T from one-sided bins: the DC (and, for even T, the Nyquist) bin is one
    # real coefficient, every other bin k stands for k and T − k. With every bin's power E|X_k|² = 2 s_k²
    # (complex N(0, s²) + i N(0, s²) or one real N(0, 2 s²)), Var x_t = 2/T² · Σ_two-sided s_k², the same
    # for every t; for β = 0 this is exactly white noise.
    mult = torch.full_like(s, 2.0)
    mult[0] = 1.0
    if horizon % 2 == 0 and horizon > 1:
        mult[-1] = 1.0
    std = math.sqrt(2.0 * float((mult * s * s).sum())) / horizon
    return s.to(dtype), std


def coloured_noise(
    shape: tuple[int, ...], beta: float, generator: torch.Generator | None = None, device=None,
    dtype=torch.float32,
) -> torch.Tensor:
    """Gaussian noise of ``shape`` [..., T, A], unit variance per entry, power spectrum ∝ f^(−β) along T.

    Generated in the frequency domain: complex white Gaussian coefficients scaled by f^(−β/2), then an
    inverse real FFT along the time axis, independently per action dim and per leading index; normalised
    by the exact std of that construction (not an estimate). ``beta`` 0 is plain ``torch.randn``.
    """
    if beta < 0:
        raise ValueError(f"noise_beta must be >= 0 (0 = white noise), got {beta}")
    if len(shape) < 2:
        raise ValueError(f"shape must be [..., T, A], got {shape}")
    if beta == 0:
        return torch.randn(shape, generator=generator, device=device, dtype=dtype)
    *lead, t, a = shape
    s, std = _spectrum_scale(t, beta, device, dtype)
    nf = s.shape[0]
    z = torch.randn((*lead, a, nf, 2), generator=generator, device=device, dtype=dtype)
    z[..., 0, 1] = 0.0  # DC: real
    z[..., 0, 0] *= math.sqrt(2.0)
    if t % 2 == 0 and t > 1:
        z[..., -1, 1] = 0.0  # Nyquist: real
        z[..., -1, 0] *= math.sqrt(2.0)
    spec = torch.view_as_complex(z) * s  # [..., A, F]
    x = torch.fft.irfft(spec, n=t, dim=-1) / std  # [..., A, T]
    return x.transpose(-1, -2).contiguous()  # [..., T, A]


# -- carried state ---------------------------------------------------------------------------------
@dataclass
class EliteState:
    """The M best elites of a call, carried to the next control step (per env)."""

    elites: torch.Tensor  # [B, M, T, A], best first
    valid: torch.Tensor  # [B] bool: False = nothing carried for this env (after a reset)
    shifted: bool = False  # advanced by one step: the last step is drawn at the next call


def shift_elites(state: EliteState) -> EliteState:
    """Advance the elites one control step (their last step is filled at the next call)."""
    e = torch.empty_like(state.elites)
    e[:, :, :-1] = state.elites[:, :, 1:]
    e[:, :, -1] = 0.0
    return EliteState(e, state.valid.clone(), True)


def forget_elites(state: EliteState, mask: torch.Tensor) -> EliteState:
    """Mark the envs of the bool ``mask`` [B] as carrying nothing."""
    valid = state.valid.clone()
    valid[mask.to(valid.device)] = False
    return EliteState(state.elites, valid, state.shifted)


# -- budget ----------------------------------------------------------------------------------------
def icem_populations(config: Any) -> list[int]:
    """N_i = max(⌊N·γ^(−i)⌋, min(N, 2K)) new candidates per iteration."""
    n, k, g = int(config.population), int(config.elites), float(config.population_decay)
    floor = min(n, 2 * k)
    return [max(int(n * g ** (-i) + 1e-9), floor) for i in range(int(config.iterations))]


def kept_count(config: Any) -> int:
    """M = max(1, ⌊ξ·K⌋) elites kept (0 for ξ = 0)."""
    xi = float(config.keep_elites)
    return 0 if xi <= 0.0 else max(1, int(xi * int(config.elites) + 1e-9))


# -- search ----------------------------------------------------------------------------------------
def icem_search(
    objective: Objective,
    init_mean: torch.Tensor,
    config: Any,
    generator: torch.Generator | None = None,
    lower: float = -1.0,
    upper: float = 1.0,
    state: EliteState | None = None,
) -> PlanResult:
    """iCEM over [B, T, A] sequences (see the module doc); ``state`` from the previous call, shifted."""
    mean = init_mean.clamp(lower, upper)  # [B, T, A]
    var = torch.full_like(mean, config.init_var)
    b, t, a = mean.shape
    k, m = int(config.elites), kept_count(config)
    beta = float(config.noise_beta)
    dev, dt = mean.device, mean.dtype
    if state is not None and (state.elites.shape[0] != b or state.elites.shape[2:] != (t, a)):
        raise ValueError(f"carried elites have shape {tuple(state.elites.shape)}, plan is {(b, t, a)}")
    best = mean.clone()
    best_ret = torch.full((b,), -math.inf, dtype=dt, device=dev)
    history: list[torch.Tensor] = []
    kept_c = kept_r = None  # [B, M, T, A], [B, M]
    scored = 0
    for i, n in enumerate(icem_populations(config)):
        noise = coloured_noise((b, n, t, a), beta, generator, dev, dt)
        cand = (mean.unsqueeze(1) + var.sqrt().unsqueeze(1) * noise).clamp_(lower, upper)  # [B, N_i, T, A]
        if i == config.iterations - 1:
            cand[:, 0] = mean  # the mean itself is a candidate on the last iteration
        if i == 0 and state is not None and m > 0 and state.elites.shape[1] > 0:
            carried = state.elites[:, :m].to(dev, dt).clone()
            if state.shifted:  # the new last step from this call's initial distribution
                z = torch.randn((b, carried.shape[1], a), generator=generator, device=dev, dtype=dt)
                carried[:, :, -1] = (mean[:, None, -1] + var[:, None, -1].sqrt() * z).clamp(lower, upper)
            fresh = coloured_noise(carried.shape, beta, generator, dev, dt)  # envs with nothing carried
            fresh = (mean.unsqueeze(1) + var.sqrt().unsqueeze(1) * fresh).clamp(lower, upper)
            carried = torch.where(state.valid.to(dev)[:, None, None, None], carried, fresh)
            cand = torch.cat([cand, carried], dim=1)
        returns = scores(objective, cand, dt)  # [B, n (+ M)]
        scored += cand.shape[1]
        if kept_c is not None:  # last iteration's best elites, with their scores
            cand, returns = torch.cat([cand, kept_c], dim=1), torch.cat([returns, kept_r], dim=1)
        top_ret, elite, best, best_ret = select_elites(cand, returns, k, best, best_ret, history)  # best first
        if m > 0:
            kept_c, kept_r = elite[:, :m], top_ret[:, :m]
        mean, var = refit(mean, var, elite, config.alpha)
    new_state = None
    if m > 0:
        new_state = EliteState(kept_c.clone(), torch.ones(b, dtype=torch.bool, device=dev), False)
    action = best if execute_mode(config) == "best" else mean
    return PlanResult(mean, best, best_ret, action, new_state, history, scored)
