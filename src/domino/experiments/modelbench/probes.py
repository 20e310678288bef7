"""Context probes of ``domino modelbench``: linear-probe (ridge) R² of each confounder from each context group
and the whole context, fitted on half the episodes and scored on the other half, and a nearest-centroid
environment accuracy."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from domino.data.store import TrajectoryStore, confounder_vector
from domino.experiments.modelbench.metrics import _window_index

RIDGE_ALPHAS = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)  # relative to the number of fit rows


def context_groups(trainer) -> list[tuple[str, slice]]:
    """Named column groups of the context: c_1..c_N (domino), one column per confounder (oracle-context),
    or none (one entangled context: tmcl, cadm, mino). The whole context is added by the probe."""
    cfg, width = trainer.config, int(trainer.world_model.context_size)
    if cfg.method == "domino" and cfg.num_contexts > 1:
        d = cfg.context_dim
        return [(f"c{i + 1}", slice(i * d, (i + 1) * d)) for i in range(cfg.num_contexts)]
    if getattr(cfg, "uses_true_confounders", False) and width > 1:
        return [(f"c{i + 1}", slice(i, i + 1)) for i in range(width)]
    return []


def probe_split(store: TrajectoryStore) -> np.ndarray:
    """[num_episodes] bool, True = the probe's fit half. An env with several episodes: its first half (in store
    order) fits, the rest is scored; envs with one episode (random train-split draws) alternate in pairs
    (fit, fit, score, score, ...). Consecutive episodes alternate random / correlated actions, so both halves
    hold both behaviour policies."""
    fit = np.zeros(len(store), dtype=bool)
    singles = []
    for key in store.env_keys():
        idx = store.episodes_of(key)
        if len(idx) == 1:
            singles.append(idx[0])
        else:
            fit[idx[: len(idx) // 2]] = True
    for k, i in enumerate(singles):
        fit[i] = (k // 2) % 2 == 0
    return fit


def _r2(y: np.ndarray, pred: np.ndarray) -> float:
    ss_tot = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / ss_tot if ss_tot > 0 else float("nan")


def _ridge_fit(x: np.ndarray, y: np.ndarray, alpha: float):
    """Ridge y ~ x on features standardised on ``x`` (bias unpenalised); returns predict(x_new)."""
    mu, sd = x.mean(0), x.std(0)
    sd = np.where(sd > 1e-8, sd, 1.0)
    design = lambda z: np.concatenate([(z - mu) / sd, np.ones((len(z), 1))], 1)  # noqa: E731
    xf = design(x)
    reg = alpha * len(xf) * np.eye(xf.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(xf.T @ xf + reg, xf.T @ y)
    return lambda z: design(z) @ w


def ridge_r2(x_fit: np.ndarray, y_fit: np.ndarray, x_score: np.ndarray, y_score: np.ndarray,
             groups_fit: np.ndarray | None = None, alphas: Sequence[float] = RIDGE_ALPHAS) -> np.ndarray:
    """R² [k] on (x_score, y_score) of ridge regressions y ~ x fitted on (x_fit, y_fit), one per target column.

    The ridge strength is chosen per target from ``alphas`` by 2-fold cross-validation on the fit half, the folds
    split by ``groups_fit`` (episode ids: alternate episodes), so a probe cannot win by memorising episodes.
    """
    y_fit, y_score = np.asarray(y_fit, np.float64), np.asarray(y_score, np.float64)
    best = np.full(y_fit.shape[1], alphas[0])
    if groups_fit is not None and len(alphas) > 1:
        uniq = np.unique(groups_fit)
        fold = np.isin(groups_fit, uniq[::2])
        if fold.any() and (~fold).any():
            cv = np.zeros((len(alphas), y_fit.shape[1]))
            for a_i, alpha in enumerate(alphas):
                for hold in (fold, ~fold):
                    pred = _ridge_fit(x_fit[~hold], y_fit[~hold], alpha)(x_fit[hold])
                    cv[a_i] += ((pred - y_fit[hold]) ** 2).sum(0)
            best = np.asarray(alphas)[cv.argmin(0)]
    out = []
    for j in range(y_fit.shape[1]):
        pred = _ridge_fit(x_fit, y_fit[:, j : j + 1], float(best[j]))(x_score)[:, 0]
        out.append(_r2(y_score[:, j], pred))
    return np.array(out)


@torch.no_grad()
def probe_data(trainer, stores: Sequence[TrajectoryStore], min_t: int | None = None) -> dict[str, np.ndarray]:
    """Contexts [W, C] of every window with t ≥ ``min_t`` (default ``model.history``: a full history) of the
    stores, with their episode id (unique over the stores) [W], env id [W] and confounders [W, k] (sorted names)."""
    min_t = trainer.config.history if min_t is None else min_t
    ctx, env, epi, conf, fit = [], [], [], [], []
    n_ep, env_ids = 0, {}
    names = None
    for store in stores:
        c, _ = trainer.contexts(store)
        ep, t = _window_index(store)
        keep = t >= min_t
        ctx.append(c.double().cpu().numpy()[keep])
        epi.append(ep[keep] + n_ep)
        fit.append(probe_split(store)[ep[keep]])
        keys = [store.episodes[e].env_key for e in ep[keep]]
        env.append(np.array([env_ids.setdefault(k, len(env_ids)) for k in keys], dtype=np.int64))
        table = np.stack([confounder_vector(e.confounders) for e in store.episodes]) if store.episodes else None
        conf.append(table[ep[keep]].astype(np.float64))
        names = names or sorted(store.episodes[0].confounders)
        n_ep += len(store)
    return {"context": np.concatenate(ctx), "episode": np.concatenate(epi), "env": np.concatenate(env),
            "confounders": np.concatenate(conf), "fit": np.concatenate(fit), "names": np.array(names or [])}


def probe_scores(trainer, stores: Sequence[TrajectoryStore], centroid_store: TrajectoryStore | None = None
                 ) -> dict[str, Any] | None:
    """Linear-probe R² matrices and nearest-centroid env accuracy; None for a method without context.

    Probe: ridge regression (strength by grouped CV on the fit half) of each confounder (raw and log) on each
    context group and on the whole context,
    fitted on the windows of one half of the episodes and scored on the other (``probe_split``: by episode, so
    the probe cannot memorise an episode).
    Centroids: per env of ``centroid_store`` (default the first store) the mean context of the first half of
    its windows; the second half is classified by the nearest centroid (Euclidean).
    """
    if int(trainer.world_model.context_size) == 0:
        return None
    d = probe_data(trainer, stores)
    x, y, names = d["context"], d["confounders"], [str(n) for n in d["names"]]
    fit = d["fit"]
    groups = context_groups(trainer) + [("whole", slice(0, x.shape[1]))]
    out: dict[str, Any] = {"rows": [g for g, _ in groups], "confounders": names, "windows": int(len(x))}
    targets = {"raw": y}
    if (y > 0).all():
        targets["log"] = np.log(y)
    for tname, yy in targets.items():
        out[f"r2_{tname}"] = r2_matrix(x, yy, [sl for _, sl in groups], fit, d["episode"]).tolist()
    raw = np.array(out["r2_raw"])
    out["r2_whole"] = float(np.nanmean(raw[-1]))
    # per confounder the best single context c_i (None for a method with one entangled context)
    out["r2_best_ci"] = float(np.nanmean(np.nanmax(raw[:-1], 0))) if len(groups) > 1 else None
    cd = probe_data(trainer, [centroid_store if centroid_store is not None else stores[0]])
    out["centroid_acc"], out["centroid_chance"] = centroid_accuracy(cd["context"], cd["env"])
    return out


def r2_matrix(x: np.ndarray, y: np.ndarray, groups: Sequence[slice], fit: np.ndarray, episode: np.ndarray
              ) -> np.ndarray:
    """The probe's R² matrix [len(groups), k]: per column group of ``x`` [W, C] (a context c_i, or the whole
    context) and per target column of ``y`` [W, k] (a confounder), ``ridge_r2`` fitted on the rows ``fit``
    (grouped CV by ``episode``) and scored on the others. R² ≤ 1; below 0 = worse than the score half's mean."""
    fit = np.asarray(fit, dtype=bool)
    return np.array([ridge_r2(x[fit][:, sl], y[fit], x[~fit][:, sl], y[~fit], np.asarray(episode)[fit])
                     for sl in groups]).reshape(len(groups), y.shape[1])


def centroid_accuracy(x: np.ndarray, env: np.ndarray) -> tuple[float, float]:
    """(accuracy, chance) of nearest-centroid env classification: per env the mean of the first half of its
    rows (in order) is the centroid; the second halves are classified by the nearest one (Euclidean)."""
    first = np.zeros(len(env), dtype=bool)
    for v in np.unique(env):
        idx = np.flatnonzero(env == v)
        first[idx[: len(idx) // 2]] = True
    envs = np.unique(env)
    cent = np.stack([x[first & (env == v)].mean(0) for v in envs])
    dist = ((x[~first][:, None, :] - cent[None]) ** 2).sum(-1)
    return float((envs[dist.argmin(1)] == env[~first]).mean()), 1.0 / len(envs)
