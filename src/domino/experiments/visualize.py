"""`domino visualize RUN_DIR`: what the learned contexts encode (appendix F.1 / F.2) and a disentanglement score.

Data. The run's last checkpoint encodes the windows of fresh episodes (every window with a full history,
t ≥ ``model.history``), collected by the run's agent (CEM-MPC on the trained model, ``build.make_agent``; the
default) or by uniform random actions (``policy="random"``, faster), ``episode_length`` steps each (default
100, not the run's 200: the context needs only ``model.history`` = 10 transitions, and MPC is the cost):

* **F.2 settings** (``f2_settings``): 5 settings spanning the train and the test split, every confounder
  pinned: all at their train minimum, all at the train middle (the nominal value), all at the train maximum,
  and two test settings with the confounders alternating between the test minimum and maximum (lo, hi, lo, …)
  and (hi, lo, hi, …), so that the five are not all on the diagonal. ``episodes`` episodes each.
* **F.1 sweeps** (``f1_sweeps``): per confounder, its values over the union of the train and test sets (at
  most ``max_values``, evenly spaced, the extremes kept), the other confounders at their nominal value;
  ``sweep_episodes`` episodes per value.

Outputs in ``out`` (default ``RUN_DIR/visualize``):

* ``tsne.png``, ``pca.png`` (F.2): the F.2 windows embedded by t-SNE and by PCA (scikit-learn), the whole
  context and each c_i (``modelbench.context_groups``: domino's N heads, oracle-context's columns; the
  one-context methods tmcl / cadm / mino have the whole context only), coloured by setting;
* ``vary.png`` (F.1): one row per varied confounder, one column per c_i (and the whole context): the first
  principal component of c_i (PCA fitted on all sweep windows, so one axis per column) against the varied
  value, mean ± std over windows, with η² (below) in the title;
* ``probe.png``: the probe R² matrix c_i × confounder as a heat map;
* ``visualize.json`` (every number) and ``visualize.md`` (tables).

Numbers.

* **Probe R²** (``modelbench.r2_matrix``, the modelbench probe): ridge regression of each confounder's raw
  value on each c_i and on the whole context, over all collected windows (F.2 and F.1), fitted on half the
  episodes of every setting and scored on the other half (``modelbench.probe_split``). R² ≤ 1 (< 0: worse
  than predicting the mean).
* **Disentanglement score** (``dci_scores``): DCI disentanglement (Eastwood & Williams, ICLR 2018) on the
  probe matrix: importance R_ij = max(R²_ij, 0) of c_i for confounder j; per context D_i = 1 − H_k(P_i),
  P_ij = R_ij / Σ_j R_ij, H_k the entropy in base k (k = number of confounders); D = Σ_i ρ_i D_i with
  ρ_i = Σ_j R_ij / Σ_ij R_ij. D = 1: every context that carries information carries it about one confounder
  only; D = 0: each carries all confounders equally. Why DCI and not the R² gap (best minus second-best
  context per confounder, MIG-style): the gap is maximal when ONE context carries every confounder and the
  others nothing (an entangled encoder with dead heads), DCI's D is 0 there. Completeness C (per
  confounder, 1 − H_N over the contexts, weighted by the confounder's share) and the informativeness (the
  whole context's R², mean over confounders) are reported beside it; with one context (tmcl, cadm, mino) D
  only says whether that context is about one confounder, and C = 1 trivially.
* **η²** (F.1, ``eta_squared``): per varied confounder j and context c_i, the share of c_i's variance over
  the sweep of j that the value of j explains (between-value sum of squares over the total, summed over
  c_i's dims): "which c_i moves with which confounder".
* **Nearest-centroid accuracy** (``modelbench.centroid_accuracy``) of the 5 F.2 settings from each c_i.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from domino import config as C
from domino.data import TrajectoryStore
from domino.envs.registry import env_class
from domino.experiments.modelbench import centroid_accuracy, context_groups, probe_data, r2_matrix
from domino.runs import CHECKPOINT, VISUALIZE, RunDirError, derive_seed, load_checkpoint, load_run_config
from domino.training.build import load_trainer_state, make_agent, make_trainer
from domino.training.rollout import make_envs, rollout
from domino.utils import atomic_write_bytes, atomic_write_text, figure_png, jsonable

POLICIES = ("agent", "random")


# ----------------------------------------------------------------------------------------------
# settings
# ----------------------------------------------------------------------------------------------
def _nominal(values: Sequence[float]) -> float:
    """The train middle: the train value nearest the midpoint of the train range (1.0 for mass/length/damping)."""
    v = sorted(values)
    mid = 0.5 * (v[0] + v[-1])
    return float(min(v, key=lambda x: (abs(x - mid), x)))


def f2_settings(env_id: str) -> list[dict[str, Any]]:
    """The 5 F.2 settings: [{"label", "split", "values": {name: value}}] (see the module docstring)."""
    space = env_class(env_id).space
    train, test = space.resolve("train"), space.resolve("test")
    names = list(space.names)
    out = [
        {"label": "train min", "split": "train", "values": {n: float(min(train[n])) for n in names}},
        {"label": "train nominal", "split": "train", "values": {n: _nominal(train[n]) for n in names}},
        {"label": "train max", "split": "train", "values": {n: float(max(train[n])) for n in names}},
        {"label": "test lo/hi", "split": "test",
         "values": {n: float(min(test[n]) if i % 2 == 0 else max(test[n])) for i, n in enumerate(names)}},
        {"label": "test hi/lo", "split": "test",
         "values": {n: float(max(test[n]) if i % 2 == 0 else min(test[n])) for i, n in enumerate(names)}},
    ]
    return out


def f1_sweeps(env_id: str, max_values: int = 7) -> dict[str, dict[str, Any]]:
    """Per confounder: {"values": its values over train ∪ test (at most ``max_values``, evenly spaced, extremes
    kept), "fixed": the others at their nominal value, "train_range": (min, max) of its train set}."""
    space = env_class(env_id).space
    train, test = space.resolve("train"), space.resolve("test")
    nominal = {n: _nominal(train[n]) for n in space.names}
    out = {}
    for n in space.names:
        values = sorted(set(train[n]) | set(test[n]))
        if len(values) > max_values:
            idx = np.unique(np.round(np.linspace(0, len(values) - 1, max_values)).astype(int))
            values = [values[i] for i in idx]
        out[n] = {"values": [float(v) for v in values], "fixed": {m: nominal[m] for m in space.names if m != n},
                  "train_range": (float(min(train[n])), float(max(train[n])))}
    return out


def _label(values: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in values.items())


# ----------------------------------------------------------------------------------------------
# scores (array level: testable without a run)
# ----------------------------------------------------------------------------------------------
def _entropy(p: np.ndarray, base: int) -> float:
    p = p[p > 0]
    return float(-(p * np.log(p)).sum() / math.log(base)) if base > 1 else 0.0


def dci_scores(r2: np.ndarray) -> dict[str, Any]:
    """DCI disentanglement / completeness from a probe matrix ``r2`` [contexts, confounders] (see module doc).

    Returns {"disentanglement": D, "completeness": C, "per_context": [D_i], "context_weight": [ρ_i],
    "per_confounder": [C_j]}; D and C are NaN where no context carries any information (all R² ≤ 0)."""
    imp = np.clip(np.nan_to_num(np.asarray(r2, dtype=np.float64), nan=0.0), 0.0, 1.0)
    n, k = imp.shape
    total = imp.sum()
    nan = float("nan")
    if total <= 0:
        return {"disentanglement": nan, "completeness": nan, "per_context": [nan] * n,
                "context_weight": [0.0] * n, "per_confounder": [nan] * k}
    row, col = imp.sum(1), imp.sum(0)
    d_i = [1.0 - _entropy(imp[i] / row[i], k) if row[i] > 0 else 0.0 for i in range(n)]
    c_j = [1.0 - _entropy(imp[:, j] / col[j], n) if col[j] > 0 else 0.0 for j in range(k)]
    rho, w = row / total, col / total
    d = float(np.dot(rho, d_i)) if k > 1 else nan
    c = float(np.dot(w, c_j)) if n > 1 else 1.0
    return {"disentanglement": d, "completeness": c, "per_context": d_i, "context_weight": rho.tolist(),
            "per_confounder": c_j}


def r2_gap(r2: np.ndarray) -> float:
    """MIG-style: per confounder, best minus second-best R² (clipped to [0, 1]) over the contexts, averaged
    (NaN with one context). Reported beside DCI, not the headline (see the module docstring)."""
    imp = np.clip(np.nan_to_num(np.asarray(r2, dtype=np.float64), nan=0.0), 0.0, 1.0)
    if imp.shape[0] < 2:
        return float("nan")
    s = np.sort(imp, axis=0)
    return float((s[-1] - s[-2]).mean())


def eta_squared(x: np.ndarray, value: np.ndarray) -> float:
    """Correlation ratio: between-value sum of squares of the rows of ``x`` [W, d] grouped by ``value`` [W],
    over the total sum of squares (summed over dims); NaN when ``x`` is constant."""
    x = np.asarray(x, dtype=np.float64)
    mu = x.mean(0)
    total = float(((x - mu) ** 2).sum())
    if total <= 1e-12 * max(1, x.size):
        return float("nan")
    between = sum(float((value == v).sum()) * float(((x[value == v].mean(0) - mu) ** 2).sum()) for v in np.unique(value))
    return between / total


# ----------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------
def load_run(run_dir: str | os.PathLike):
    """(cfg, trainer, iteration) of a run directory's last checkpoint; RunDirError / ValueError otherwise."""
    cfg = load_run_config(Path(run_dir))
    if C.is_baseline(cfg.method):
        raise ValueError(f"{str(run_dir)!r} is a {cfg.method!r} reference run: no context to visualise")
    ckpt = load_checkpoint(Path(run_dir))
    if ckpt is None:
        raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
    torch.set_num_threads(cfg.torch_threads)
    trainer = make_trainer(cfg)
    load_trainer_state(trainer, ckpt, Path(run_dir) / CHECKPOINT)  # RunDirError for a checkpoint of another run
    if int(trainer.world_model.context_size) == 0:
        raise ValueError(f"method {cfg.method!r} has no context to visualise (runs of domino, mino, tmcl, cadm "
                         "or oracle-context have one)")
    return cfg, trainer, int(ckpt["iteration"])


def collect(cfg, trainer, fixed: list[dict[str, float]], steps: int, policy: str, seed: int,
            chunk: int = 32, log: Callable[[str], None] = lambda m: None) -> list:
    """One episode per entry of ``fixed`` (pinned settings), ``steps`` long, by the run's agent or random actions."""
    episodes = []
    for start in range(0, len(fixed), chunk):
        part = fixed[start:start + chunk]
        t0 = time.perf_counter()
        envs = make_envs(cfg.env, "test", len(part), steps, part)
        agent = make_agent(cfg, trainer, len(envs), derive_seed(seed, 7, start), random=policy == "random", envs=envs)
        episodes += rollout(envs, agent, steps, [derive_seed(seed, 8, start + i) for i in range(len(envs))])
        for env in envs:
            env.close()
        log(f"visualize: {start + len(part)}/{len(fixed)} episodes ({policy} policy, {steps} steps, "
            f"{time.perf_counter() - t0:.0f} s)")
    return episodes


# ----------------------------------------------------------------------------------------------
# the whole thing
# ----------------------------------------------------------------------------------------------
def run_visualize(run_dir: str | os.PathLike, out: str | os.PathLike | None = None, policy: str = "agent",
                  episode_length: int = 100, episodes: int = 4, sweep_episodes: int = 2, max_values: int = 7,
                  points_per_setting: int = 150, tsne: bool = True, seed: int = 0,
                  log: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """Collect, encode, embed, probe; write the figures, visualize.json and visualize.md; return the JSON."""
    t_start = time.perf_counter()
    _check_args(policy, episode_length=episode_length, episodes=episodes, sweep_episodes=sweep_episodes,
                max_values=max_values, points_per_setting=points_per_setting)
    cfg, trainer, iteration = load_run(run_dir)
    history = int(trainer.config.history)
    if episode_length <= history:
        raise ValueError(f"episode-length must exceed the context's history ({history} steps), got {episode_length}")
    out = Path(out) if out is not None else Path(run_dir) / VISUALIZE
    f2, f1 = f2_settings(cfg.env), f1_sweeps(cfg.env, max_values)
    plan = _episode_plan(f2, f1, episodes, sweep_episodes)
    log(f"visualize: {cfg.method} on {cfg.env} (iteration {iteration}); {len(plan)} episodes: "
        f"{len(f2)} settings x {episodes} + sweeps of "
        + ", ".join(f"{n} ({len(s['values'])} values)" for n, s in f1.items()) + f" "
        f"x {sweep_episodes}")
    eps = collect(cfg, trainer, [p[2] for p in plan], episode_length, policy, seed, log=log)
    d = probe_data(trainer, [TrajectoryStore(eps)])  # windows with t >= history: context, episode, env, ...
    x, y, ep_of = d["context"], d["confounders"], d["episode"]
    names = [str(n) for n in d["names"]]
    groups = context_groups(trainer) + [("whole", slice(0, x.shape[1]))]
    gnames = [g for g, _ in groups]
    # -- probe + scores
    r2 = r2_matrix(x, y, [sl for _, sl in groups], d["fit"], ep_of)
    ctx_r2 = r2[:-1] if len(groups) > 1 else r2  # the contexts c_i (the whole context when there is only one)
    f2_view = _f2_view(x, ep_of, plan, len(f2), groups, points_per_setting, tsne, seed)
    eta, pc1 = _f1_view(x, y, ep_of, plan, groups, names)
    payload: dict[str, Any] = {
        "run_dir": str(run_dir), "env": cfg.env, "method": cfg.method, "iteration": iteration,
        "policy": policy, "episode_length": episode_length, "episodes_per_setting": episodes,
        "sweep_episodes": sweep_episodes, "seed": seed, "windows": int(len(x)), "history": history,
        "contexts": gnames, "confounders": names,
        "f2_settings": f2, "f1_sweeps": {n: {**s, "train_range": list(s["train_range"])} for n, s in f1.items()},
        "probe": {"rows": gnames, "confounders": names, "r2": r2.tolist(),
                  "definition": "modelbench.r2_matrix: ridge of each confounder's raw value on each context, fit on "
                                "half the episodes of every setting, R² on the other half"},
        "score": _dci_payload(r2, ctx_r2, gnames, len(groups)),
        "eta_squared": {"rows": gnames, "confounders": names, "values": eta.tolist()},
        "centroid_accuracy": {"per_context": f2_view["centroid"], "chance": 1.0 / len(f2)},
        "pca_explained_variance": f2_view["explained"],
        "pc1_vs_value": pc1,
    }
    payload["figures"] = write_outputs(payload, f2_view["embeddings"], [plan[e][1] for e in ep_of[f2_view["sel"]]],
                                       out)
    payload["wall_s"] = time.perf_counter() - t_start
    _write_text(payload, out)
    payload["out"] = str(out)
    return payload


def _check_args(policy: str, **counts: int) -> None:
    """ValueError naming the flag for an unknown policy or a count below its minimum."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}; valid: {', '.join(POLICIES)}")
    lows = {"episode_length": 1, "episodes": 2, "sweep_episodes": 2, "max_values": 2, "points_per_setting": 5}
    for name, v in counts.items():
        if not isinstance(v, int) or isinstance(v, bool) or v < lows[name]:
            raise ValueError(f"{name.replace('_', '-')} must be an integer >= {lows[name]}, got {v!r}")


def _episode_plan(f2: list[dict], f1: dict[str, dict], episodes: int, sweep_episodes: int
                  ) -> list[tuple[str, Any, dict[str, float]]]:
    """Every episode to collect: (purpose "f2" | "f1", setting index | (confounder, value), pinned setting)."""
    plan: list[tuple[str, Any, dict[str, float]]] = []
    for s_i, s in enumerate(f2):
        plan += [("f2", s_i, dict(s["values"]))] * episodes
    for name, sw in f1.items():
        for v in sw["values"]:
            plan += [("f1", (name, v), {**sw["fixed"], name: v})] * sweep_episodes
    return plan


def _dci_payload(r2: np.ndarray, ctx_r2: np.ndarray, gnames: list[str], num_groups: int) -> dict[str, Any]:
    """The DCI disentanglement score of the contexts' probe R² (and the whole context's informativeness)."""
    dci = dci_scores(ctx_r2)
    return {"name": "DCI disentanglement", "disentanglement": dci["disentanglement"],
            "completeness": dci["completeness"], "informativeness": float(np.nanmean(r2[-1])),
            "per_context": dci["per_context"], "context_weight": dci["context_weight"],
            "per_confounder_completeness": dci["per_confounder"], "r2_gap": r2_gap(ctx_r2),
            "contexts_scored": gnames[:-1] if num_groups > 1 else gnames,
            "definition": "importance R_ij = max(R²_ij, 0) (c_i -> confounder j); D = sum_i rho_i (1 - H_k(P_i)), "
                          "P_ij = R_ij / sum_j R_ij, rho_i = sum_j R_ij / sum R, H_k entropy in base k = number "
                          "of confounders (Eastwood & Williams 2018)"}


def _f2_view(x: np.ndarray, ep_of: np.ndarray, plan: list, num_settings: int, groups: list[tuple[str, slice]],
             points_per_setting: int, tsne: bool, seed: int) -> dict[str, Any]:
    """Appendix F.2: up to ``points_per_setting`` windows of each setting (``sel``), each group's PCA (and t-SNE)
    embedding, explained variance and nearest-centroid accuracy."""
    purpose = np.array([plan[e][0] for e in ep_of])
    f2_idx = np.array([plan[e][1] if plan[e][0] == "f2" else -1 for e in ep_of])
    rng = np.random.default_rng(seed)
    keep = []
    for s_i in range(num_settings):
        idx = np.flatnonzero(f2_idx == s_i)
        keep.append(np.sort(rng.choice(idx, min(points_per_setting, len(idx)), replace=False)))
    sel = np.concatenate(keep)
    centroid = {}
    f2_rows = np.flatnonzero(purpose == "f2")
    for g, sl in groups:
        acc, chance = centroid_accuracy(x[f2_rows][:, sl], f2_idx[f2_rows])
        centroid[g] = acc
    embeddings: dict[str, dict] = {"pca": {}, "tsne": {}}
    explained = {}
    for g, sl in groups:
        z = x[sel][:, sl]
        embeddings["pca"][g], explained[g] = _pca(z, 2)
        if tsne:
            embeddings["tsne"][g] = _tsne(z, seed)
    return {"sel": sel, "centroid": centroid, "embeddings": embeddings, "explained": explained}


def _f1_view(x: np.ndarray, y: np.ndarray, ep_of: np.ndarray, plan: list, groups: list[tuple[str, slice]],
             names: list[str]) -> tuple[np.ndarray, dict[str, dict[str, Any]]]:
    """Appendix F.1: per varied confounder, η² of each group and its PC1 (mean, std) per value."""
    purpose = np.array([plan[e][0] for e in ep_of])
    f1_rows = np.flatnonzero(purpose == "f1")
    varied = np.array([plan[e][1][0] if plan[e][0] == "f1" else "" for e in ep_of])
    eta = np.full((len(groups), len(names)), np.nan)
    pc1: dict[str, dict[str, Any]] = {}
    for gi, (g, sl) in enumerate(groups):
        proj, _ = _pca(x[f1_rows][:, sl], 1)
        pc = np.full(len(x), np.nan)
        pc[f1_rows] = proj[:, 0]
        for j, n in enumerate(names):
            rows = np.flatnonzero(varied == n)
            if not len(rows):
                continue
            val = y[rows, j]
            eta[gi, j] = eta_squared(x[rows][:, sl], val)
            stats = []
            for v in np.unique(val):
                r = pc[rows][val == v]
                stats.append((float(v), float(r.mean()), float(r.std())))
            pc1.setdefault(n, {})[g] = stats
    return eta, pc1


def _pca(z: np.ndarray, k: int) -> tuple[np.ndarray, list[float]]:
    from sklearn.decomposition import PCA

    z = np.asarray(z, dtype=np.float64)
    k = max(1, min(k, z.shape[1], len(z)))
    if z.shape[1] == 1:
        return np.concatenate([z - z.mean(0)] + [np.zeros_like(z)] * (k - 1), 1), [1.0]
    pca = PCA(n_components=k, random_state=0)
    proj = pca.fit_transform(z)
    return proj, [float(v) for v in pca.explained_variance_ratio_]


def _tsne(z: np.ndarray, seed: int) -> np.ndarray:
    from sklearn.manifold import TSNE

    z = np.asarray(z, dtype=np.float64)
    perplexity = float(min(30.0, max(2.0, (len(z) - 1) / 3.0)))
    init = "pca" if z.shape[1] >= 2 else "random"  # PCA init needs 2 input dims (oracle-context's columns have 1)
    return TSNE(n_components=2, perplexity=perplexity, init=init, random_state=seed).fit_transform(z)


# ----------------------------------------------------------------------------------------------
# outputs
# ----------------------------------------------------------------------------------------------
def _fmt(v: Any, digits: int = 2) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def markdown(payload: dict[str, Any]) -> str:
    sc, names, rows = payload["score"], payload["confounders"], payload["probe"]["rows"]
    lines = [
        f"# Contexts of {payload['method']} on {payload['env']} (iteration {payload['iteration']})",
        "",
        f"Run `{payload['run_dir']}`. Episodes: {payload['policy']} policy "
        f"({'the run’s CEM-MPC agent on its trained model' if payload['policy'] == 'agent' else 'uniform random actions'}), "
        f"{payload['episode_length']} steps each; {payload['windows']} windows with a full {payload['history']}-step "
        f"history. F.2: {len(payload['f2_settings'])} settings × {payload['episodes_per_setting']} episodes; F.1: each "
        f"confounder over its train ∪ test values, the others at the train middle, {payload['sweep_episodes']} "
        f"episodes per value. Wall time {payload.get('wall_s', float('nan')):.0f} s.",
        "",
        f"**Disentanglement (DCI D) {_fmt(sc['disentanglement'])}**, completeness C {_fmt(sc['completeness'])}, "
        f"informativeness (whole-context R², mean over confounders) {_fmt(sc['informativeness'])}, R² gap "
        f"(MIG-style) {_fmt(sc['r2_gap'])}. D: {sc['definition']}; 1 = each context is about one confounder, "
        f"0 = every context is about all of them equally. Scored contexts: {', '.join(sc['contexts_scored'])}. "
        "Read D with C and the informativeness: D does not see a confounder no context carries, and D of "
        "near-zero R² values is noise.",
        "",
        *_caveats(payload),
        "Probe R² (rows: contexts, columns: confounders; " + payload["probe"]["definition"] + "):",
        "",
        "| context | " + " | ".join(names) + " | D_i | weight ρ_i |",
        "|---|" + "---:|" * (len(names) + 2),
    ]
    scored = sc["contexts_scored"]
    for i, g in enumerate(rows):
        extra = " | – | –"
        if g in scored:
            k = scored.index(g)
            extra = f" | {_fmt(sc['per_context'][k])} | {_fmt(sc['context_weight'][k])}"
        lines.append(f"| {g} | " + " | ".join(_fmt(v, 3) for v in payload["probe"]["r2"][i]) + extra + " |")
    eta = payload["eta_squared"]
    lines += ["", "F.1, η² (share of the context's variance over the sweep of one confounder that its value explains; "
              "rows: contexts, columns: the varied confounder):", "",
              "| context | " + " | ".join(f"vary {n}" for n in names) + " |", "|---|" + "---:|" * len(names)]
    for i, g in enumerate(eta["rows"]):
        lines.append(f"| {g} | " + " | ".join(_fmt(v, 3) for v in eta["values"][i]) + " |")
    cen = payload["centroid_accuracy"]
    lines += ["", "F.2 settings: " + "; ".join(f"{s['label']} ({_label(s['values'])})" for s in payload["f2_settings"])
              + f". Nearest-centroid accuracy of the setting (chance {cen['chance']:.2f}): "
              + ", ".join(f"{g} {_fmt(v)}" for g, v in cen["per_context"].items()) + ".", ""]
    for f in payload["figures"]:
        lines.append(f"![{f}]({f})")
    return "\n".join(lines) + "\n"


def _caveats(payload: dict[str, Any]) -> list[str]:
    """Plain-words warnings where D alone would mislead (little information; confounders shared or carried by none)."""
    sc, names = payload["score"], payload["confounders"]
    scored = sc["contexts_scored"]
    r2 = np.array(payload["probe"]["r2"], dtype=float)[[payload["probe"]["rows"].index(g) for g in scored]]
    r2 = np.clip(np.nan_to_num(r2, nan=0.0), 0.0, 1.0)
    notes = []
    if not np.isfinite(sc["informativeness"]) or sc["informativeness"] < 0.1:
        notes.append("the whole context's R² is below 0.1: the contexts carry little linear information about the "
                     "confounders, and D says little")
    best = r2.max(0)
    none = [n for n, b in zip(names, best) if b < 0.1]
    if none:
        notes.append(f"no context carries {', '.join(none)} (best R² < 0.1)")
    if len(scored) > 1:
        second = np.sort(r2, 0)[-2]
        shared = [n for n, b, s2 in zip(names, best, second) if b >= 0.1 and s2 >= 0.5 * b]
        if shared:
            notes.append(f"{', '.join(shared)} {'is' if len(shared) == 1 else 'are'} carried by several contexts at once "
                         "(redundant: low completeness)")
    return ([f"Caveat: {'; '.join(notes)}.", ""] if notes else [])


def _write_text(payload: dict[str, Any], out: Path) -> None:
    atomic_write_text(out / "visualize.json", json.dumps(jsonable(payload), indent=1) + "\n")
    atomic_write_text(out / "visualize.md", markdown(payload))


def write_outputs(payload: dict[str, Any], embeddings: dict[str, dict[str, np.ndarray]], colour_of: list,
                  out: str | os.PathLike) -> list[str]:
    """The PNGs (tsne, pca, vary, probe) in ``out``; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    title = f"{payload['method']} on {payload['env']} (iteration {payload['iteration']}, {payload['policy']} policy)"
    groups = payload["contexts"]
    order = [g for g in groups if g == "whole"] + [g for g in groups if g != "whole"]
    written = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        atomic_write_bytes(out / name, figure_png(fig, dpi=90))
        written.append(name)

    colour_of = np.asarray(colour_of)
    f2 = payload["f2_settings"]
    for kind, emb in embeddings.items():
        if not emb:
            continue
        fig, axes = plt.subplots(1, len(order), figsize=(3.3 * len(order), 3.4), squeeze=False)
        for ax, g in zip(axes[0], order):
            z = emb[g]
            for s_i, s in enumerate(f2):
                m = colour_of == s_i
                ax.scatter(z[m, 0], z[m, 1] if z.shape[1] > 1 else np.zeros(m.sum()), s=5, alpha=0.6,
                           color=f"C{s_i}", label=f"{s['split']}: {_label(s['values'])}")
            ev = payload["pca_explained_variance"].get(g) if kind == "pca" else None
            sub = f" (PC1+2: {100 * sum(ev[:2]):.0f}% var.)" if ev else ""
            ax.set_title(("whole context" if g == "whole" else g) + sub, fontsize=9)
            ax.set_xticks([]), ax.set_yticks([])
        axes[0][0].legend(fontsize=6, markerscale=2, loc="best")
        fig.suptitle(f"{'t-SNE' if kind == 'tsne' else 'PCA'} of the contexts, 5 settings — {title}", fontsize=9)
        save(fig, f"{kind}.png")

    names = payload["confounders"]
    sweeps = payload["f1_sweeps"]
    eta = np.array(payload["eta_squared"]["values"], dtype=float)
    fig, axes = plt.subplots(len(names), len(order), figsize=(3.0 * len(order), 2.4 * len(names)), squeeze=False)
    for j, n in enumerate(names):
        for c, g in enumerate(order):
            ax = axes[j][c]
            stats = payload["pc1_vs_value"].get(n, {}).get(g, [])
            if stats:
                v, mu, sd = (np.array(t) for t in zip(*stats))
                ax.errorbar(v, mu, yerr=sd, fmt="o-", ms=3, capsize=2, color="C0")
                lo, hi = sweeps[n]["train_range"]
                ax.axvspan(lo, hi, color="grey", alpha=0.15, lw=0)
            e = eta[groups.index(g), j]
            ax.set_title(f"{'whole' if g == 'whole' else g}: η² = {_fmt(e)}", fontsize=8)
            ax.set_xlabel(f"{n} (others at train middle)", fontsize=7)
            if c == 0:
                ax.set_ylabel("PC1 of the context", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.suptitle(f"F.1: vary one confounder (grey: train range) — {title}", fontsize=9)
    save(fig, "vary.png")

    r2 = np.array(payload["probe"]["r2"], dtype=float)
    fig, ax = plt.subplots(figsize=(1.3 + 1.1 * len(names), 0.9 + 0.5 * len(groups)))
    ax.imshow(np.clip(np.nan_to_num(r2, nan=0.0), 0, 1), vmin=0, vmax=1, cmap="viridis", aspect="auto")
    for i in range(r2.shape[0]):
        for j in range(r2.shape[1]):
            ax.text(j, i, _fmt(r2[i, j]), ha="center", va="center", fontsize=8,
                    color="white" if not np.isfinite(r2[i, j]) or r2[i, j] < 0.6 else "black")
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_yticks(range(len(groups)), groups, fontsize=8)
    ax.set_title(f"probe R², DCI D = {_fmt(payload['score']['disentanglement'])}", fontsize=9)
    save(fig, "probe.png")
    return written
