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


HISTORY_INPUTS = ("delta_action", "state_delta_action")  # what a window holds: the encoder's (Δs, a), or with s


def history_windows(stores: Sequence[TrajectoryStore], history: int, inputs: str = "delta_action"
                    ) -> dict[str, np.ndarray]:
    """Every full history window (t ≥ ``history``) of the stores, flattened as the encoder reads it: the
    ``history`` pairs (Δs_k, a_k) before t (``inputs="state_delta_action"``: (s_k, Δs_k, a_k)), [W, F]; with the
    episode id [W] (unique over the stores), the probe's fit half [W] (``probe_split``) and the confounders
    [W, k] (sorted names)."""
    if inputs not in HISTORY_INPUTS:
        raise ValueError(f"inputs must be one of {', '.join(HISTORY_INPUTS)}, got {inputs!r}")
    x, epi, fit, conf = [], [], [], []
    n_ep = 0
    for store in stores:
        half = probe_split(store)
        for e, ep in enumerate(store.episodes):
            steps = [ep.obs[1:] - ep.obs[:-1], ep.act]
            if inputs == "state_delta_action":
                steps.insert(0, ep.obs[:-1])
            pairs = np.concatenate(steps, 1)  # [T, F / history]
            T = len(pairs)
            if T <= history:
                continue
            idx = np.arange(history, T)[:, None] - history + np.arange(history)  # [W_e, history]
            x.append(pairs[idx].reshape(len(idx), -1))
            epi.append(np.full(len(idx), n_ep + e))
            fit.append(np.full(len(idx), half[e]))
            conf.append(np.repeat(confounder_vector(ep.confounders)[None], len(idx), 0))
        n_ep += len(store)
    if not x:
        raise ValueError(f"no episode is longer than the history ({history} steps)")
    return {"x": np.concatenate(x).astype(np.float64), "episode": np.concatenate(epi), "fit": np.concatenate(fit),
            "confounders": np.concatenate(conf).astype(np.float64)}


def mlp_r2(x_fit: np.ndarray, y_fit: np.ndarray, x_score: np.ndarray, y_score: np.ndarray, groups_fit: np.ndarray,
           hidden: tuple[int, ...] = (256, 128, 64), max_epochs: int = 40, seed: int = 0) -> tuple[np.ndarray, list[int]]:
    """(R² [k] on (x_score, y_score), epochs kept [k]) of MLPs (ReLU, the encoder's trunk), one per target column
    of y, regressing it on x: Adam (lr 1e-3, batch 256, weight decay 1e-4) on the standardised fit rows of 3 in
    4 of the ``groups_fit`` episodes, the weights of the epoch (0 … ``max_epochs``) with the lowest error on the
    4th kept (early stopping on held-out episodes, so memorising episodes does not pay): what a supervised
    encoder of this width can read from x about each target."""
    mu, sd = x_fit.mean(0), np.where(x_fit.std(0) > 1e-8, x_fit.std(0), 1.0)
    X = torch.as_tensor((x_fit - mu) / sd, dtype=torch.float32)
    XS = torch.as_tensor((x_score - mu) / sd, dtype=torch.float32)
    val = torch.as_tensor(np.isin(groups_fit, np.unique(groups_fit)[3::4]))
    if not val.any() or val.all():
        raise ValueError("the MLP probe needs at least 4 fit episodes (3 to train on, 1 to stop on)")
    r2, kept = [], []
    for j in range(y_fit.shape[1]):
        g = torch.Generator().manual_seed(seed + j)
        ym, ys = y_fit[:, j].mean(), max(float(y_fit[:, j].std()), 1e-12)
        Y = torch.as_tensor((y_fit[:, j : j + 1] - ym) / ys, dtype=torch.float32)
        net = _mlp(X.shape[1], hidden, g)
        opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
        xt, yt, xv, yv = X[~val], Y[~val], X[val], Y[val]
        with torch.no_grad():
            best, best_epoch = float(torch.nn.functional.mse_loss(net(xv), yv)), 0
            state = {k: v.clone() for k, v in net.state_dict().items()}
        for epoch in range(1, max_epochs + 1):
            for rows in torch.randperm(len(xt), generator=g).split(256):
                opt.zero_grad()
                torch.nn.functional.mse_loss(net(xt[rows]), yt[rows]).backward()
                opt.step()
            with torch.no_grad():
                if (err := float(torch.nn.functional.mse_loss(net(xv), yv))) < best:
                    best, best_epoch, state = err, epoch, {k: v.clone() for k, v in net.state_dict().items()}
        net.load_state_dict(state)
        with torch.no_grad():
            pred = net(XS)[:, 0].double().numpy() * ys + ym
        r2.append(_r2(y_score[:, j], pred))
        kept.append(best_epoch)
    return np.array(r2), kept


def _mlp(in_dim: int, hidden: tuple[int, ...], generator: torch.Generator) -> torch.nn.Sequential:
    """ReLU MLP in_dim -> hidden -> 1 with PyTorch's default init bounds drawn from ``generator`` (the global RNG
    is not touched)."""
    layers: list[torch.nn.Module] = []
    width = in_dim
    for h in hidden:
        layers += [torch.nn.Linear(width, h), torch.nn.ReLU()]
        width = h
    net = torch.nn.Sequential(*layers, torch.nn.Linear(width, 1))
    with torch.no_grad():
        for layer in net:
            if isinstance(layer, torch.nn.Linear):
                bound = 1.0 / np.sqrt(layer.in_features)
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.uniform_(-bound, bound, generator=generator)
    return net


def history_probe(stores: Sequence[TrajectoryStore], history: int, score: Sequence[TrajectoryStore] | None = None,
                  seed: int = 0) -> dict[str, Any]:
    """How much of the confounders a history window holds, before any model is trained: per window input
    (``HISTORY_INPUTS``: the encoder's (Δs, a), or with the states) the R² of regressions of the confounders (log
    where every value is > 0) on the flattened window, ridge (linear; strength by grouped CV) and a supervised
    MLP (``mlp_r2``), fitted on ``stores`` and scored on ``score`` (None: the stores' episodes halved by
    ``probe_split``). A context inferred from such a window cannot carry more: R² ≤ 0 here means the
    confounders are not identifiable from these windows (with this much data). With fewer than 4 fit episodes
    the MLP's R² are NaN."""
    names = sorted(stores[0].episodes[0].confounders)
    values = np.array([confounder_vector(e.confounders) for s in (*stores, *(score or ())) for e in s.episodes])
    log = bool((values > 0).all())
    out: dict[str, Any] = {"history": history, "confounders": names, "target": "log" if log else "raw"}
    for inputs in HISTORY_INPUTS:
        if score is None:
            d = history_windows(stores, history, inputs)
            fit = d["fit"].astype(bool)
            fit_d = {k: v[fit] for k, v in d.items()}
            score_d = {k: v[~fit] for k, v in d.items()}
        else:
            fit_d, score_d = history_windows(stores, history, inputs), history_windows(score, history, inputs)
        y_fit, y_score = ((np.log(v["confounders"]) if log else v["confounders"]) for v in (fit_d, score_d))
        if len(np.unique(fit_d["episode"])) >= 4:
            mlp, epochs = mlp_r2(fit_d["x"], y_fit, score_d["x"], y_score, fit_d["episode"], seed=seed)
        else:  # too few episodes to train on some and stop on another
            mlp, epochs = np.full(y_fit.shape[1], np.nan), None
        out[inputs] = {"ridge": ridge_r2(fit_d["x"], y_fit, score_d["x"], y_score, fit_d["episode"]).tolist(),
                       "mlp": mlp.tolist(), "mlp_epochs": epochs, "features": int(fit_d["x"].shape[1]),
                       "windows": [int(len(y_fit)), int(len(y_score))]}
    return out
