"""Aggregates of normalised scores with stratified-bootstrap intervals (rliable's protocol, in numpy)."""

from __future__ import annotations

from collections import defaultdict
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from scipy import stats as _scipy_stats

BOOTSTRAP_REPS = 2000
PAIRED_CONFIDENCE = 0.95  # the Student-t interval of a mean same-seed difference (``paired_interval``)


def aggregate_mean(scores: np.ndarray) -> np.ndarray:
    """Mean over all (run, task) scores; ``scores`` is ``[..., runs, tasks]``."""
    return np.asarray(scores, dtype=float).mean(axis=(-2, -1))


def aggregate_iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean over all (run, task) scores of ``[..., runs, tasks]``: the mean of the middle 50 % after
    sorting, cutting ``int(0.25 n)`` values at each end (``scipy.stats.trim_mean(x, 0.25)``, rliable's IQM)."""
    x = np.asarray(scores, dtype=float)
    flat = np.sort(x.reshape(*x.shape[:-2], -1), axis=-1)
    n = flat.shape[-1]
    cut = int(0.25 * n)
    return flat[..., cut:n - cut].mean(axis=-1)


def iqm(values: Iterable[float]) -> float:
    """Interquartile mean of a flat list of scores."""
    return float(aggregate_iqm(np.asarray(list(values), dtype=float)[:, None]))


def stratified_bootstrap_ci(
    scores: np.ndarray,
    func: Callable[[np.ndarray], np.ndarray] = aggregate_mean,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Point estimate and percentile stratified-bootstrap interval of an aggregate of ``scores`` [runs, tasks].

    The protocol of rliable's ``get_interval_estimates`` (Agarwal, Schwarzer, Castro, Courville & Bellemare,
    "Deep Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS 2021): each bootstrap
    replicate resamples the runs *with replacement within each task, independently per task* (tasks are kept,
    not resampled: ``task_bootstrap=False``), ``func`` maps the ``[reps, runs, tasks]`` replicates to
    ``[reps]``, and the interval is the (1 - confidence) / 2 and (1 + confidence) / 2 percentiles of the
    replicates. A seeded ``numpy`` generator makes it deterministic. With one run per task (or identical runs)
    every replicate equals the data and the interval has zero width: it says nothing about seed variation.
    """
    x = np.asarray(scores, dtype=float)
    if x.ndim != 2 or x.size == 0:
        raise ValueError(f"scores must be a non-empty [runs, tasks] matrix, got shape {x.shape}")
    runs, tasks = x.shape
    point = float(func(x))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, runs, size=(reps, runs, tasks))
    replicates = func(x[idx, np.arange(tasks)])
    alpha = 100.0 * (1.0 - confidence) / 2.0
    lo, hi = np.percentile(replicates, [alpha, 100.0 - alpha])
    return point, float(lo), float(hi)


def paired_interval(diffs: Iterable[float], confidence: float = PAIRED_CONFIDENCE) -> tuple[float, float, float]:
    """(mean, low, high): the mean of same-seed differences and its Student-t interval (n − 1 degrees of
    freedom, the sample std with ddof 1). Needs 2+ differences; equal differences give a zero-width interval."""
    d = np.asarray(list(diffs), dtype=float)
    if d.size < 2:
        raise ValueError(f"a paired interval needs 2 or more differences, got {d.size}")
    half = float(_scipy_stats.t.ppf((1 + confidence) / 2, d.size - 1)) * float(d.std(ddof=1)) / np.sqrt(d.size)
    m = float(d.mean())
    return m, m - half, m + half


def claim_verdict(low: float, high: float) -> str:
    """``a ≥ b`` from the interval of the mean paired difference a − b: "reproduced" when it lies at or above 0,
    "not reproduced" when it lies below 0, "not established" when it holds 0 (the seeds cannot tell)."""
    if low >= 0:
        return "reproduced"
    return "not reproduced" if high < 0 else "not established"


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _mean_std(values: Iterable[float]) -> tuple[float, float]:
    v = np.asarray(list(values), dtype=float)
    return (float(v.mean()), float(v.std())) if v.size else (float("nan"), float("nan"))


def _seed_means(dicts: list[Mapping[str, float]]) -> dict[str, float]:
    """Per key, the mean over the dicts that have it."""
    acc: dict[str, list[float]] = defaultdict(list)
    for d in dicts:
        for k, v in (d or {}).items():
            acc[k].append(_num(v))
    return {k: float(np.mean(v)) for k, v in sorted(acc.items())}
