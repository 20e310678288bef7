"""Tables, normalised scores and learning-curve plots read from run directories.

Runs are grouped by env and **planner budget** (the ``planner`` section minus the fields that do not apply
to an oracle, and the evaluation protocol). Within a group, the ``oracle`` rows (CEM on the true dynamics
with the same planner settings: a ceiling at that budget) and the ``random`` rows (uniform actions: a floor)
normalise every learned method's return per test setting,
``score_s = (R_s - R_random,s) / (R_oracle,s - R_random,s)``. ``oracle-context`` (the true confounders as
the context) is a ceiling of learned contexts, not a competitor: every table marks it "(privileged)".

PPO runs (``domino train-ppo``, ``kind: ppo``: rows ``ppo``, ``ppo+domino``, ...) have no planner, so no
planner budget to match: they join every table of their env whose oracle and random rows were evaluated
with the same protocol (``eval.settings`` and the episode length) and are normalised by that table's
oracle/random rows, with a note saying so; where no such table exists they get a table of their own (raw
returns, and the ``domino baseline`` commands that would write the missing rows).
"""

from __future__ import annotations


from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from domino.runs import read_metrics

CURVES = (("test_return", "test return (unseen confounders)"), ("train_return", "train-split return"),
          ("pred_error_test", "one-step prediction error (test split)"))

BASELINE_METHODS = ("oracle", "random")  # reference rows, not competitors
PRIVILEGED_METHODS = ("oracle-context",)  # sees the true confounders: a ceiling, never a competitor
# planner fields that do not change what an oracle/random agent does (model particles, head choice, numerics)
NOT_BUDGET = ("particles", "propagation", "head_selection", "adapt_window", "precision", "compile")  # the agent's, not the planner's
_PLANNER_ORDER = ("population", "horizon", "iterations", "elites", "alpha", "init_var")
BOOTSTRAP_REPS = 2000


def method_label(method: str) -> str:
    """The method's name as every table shows it (``oracle-context (privileged)``)."""
    privileged = method in PRIVILEGED_METHODS or method.removeprefix("ppo+") in PRIVILEGED_METHODS
    return f"{method} (privileged)" if privileged else method


# ----------------------------------------------------------------------------------------------
# Run directories
# ----------------------------------------------------------------------------------------------
@dataclass
class Run:
    path: Path
    env: str
    method: str
    preset: str
    seed: int
    budget: tuple
    records: list[dict] = field(repr=False)
    config: dict = field(repr=False)

    @property
    def is_ppo(self) -> bool:
        """A ``domino train-ppo`` run (model-free: no planner budget)."""
        return self.config.get("kind") == "ppo"

    @property
    def is_peer(self) -> bool:
        """A peer library's run (``benchmarks/peer_pets.py``: mbrl-lib's PETS, its own model and planner)."""
        return self.config.get("kind") == "peer"

    @property
    def by_protocol(self) -> bool:
        """A row normalised by any oracle/random rows of its evaluation protocol, not of its planner budget."""
        return self.is_ppo or self.is_peer


ICEM_ONLY = ("noise_beta", "population_decay", "keep_elites")  # planner values that only iCEM reads


def planner_budget(cfg: Mapping[str, Any]) -> tuple:
    """Hashable planner budget of a run config dict: the planner section minus ``NOT_BUDGET`` fields, plus the
    evaluation protocol (``eval.settings``, ``eval.episode_length`` resolved to steps)."""
    from domino import config as C

    planner = {k: tuple(v) if isinstance(v, list) else v for k, v in (cfg.get("planner") or {}).items() if k not in NOT_BUDGET}
    if planner.get("kind", "cem") == "cem":  # iCEM's values do not act on CEM (and older configs lack them)
        for key in ("kind", *ICEM_ONLY):
            planner.pop(key, None)
        if planner.get("execute", "auto") in ("auto", "mean"):  # CEM executes the mean either way
            planner.pop("execute", None)
    ev = cfg.get("eval") or {}
    length = ev.get("episode_length", 200)
    try:
        length = C.episode_length(length, cfg["env"])
    except Exception:  # an env this install does not know: compare the raw value
        pass
    return tuple(sorted(planner.items())) + (("eval.settings", ev.get("settings")), ("eval.episode_length", length))


def eval_protocol(budget: tuple) -> tuple:
    """The evaluation-protocol part of a planner budget (``eval.settings``, ``eval.episode_length``): all that
    a PPO run (no planner) shares with the oracle/random rows that normalise it."""
    return tuple(kv for kv in budget if kv[0].startswith("eval."))


def budget_text(budget: tuple) -> str:
    d = dict(budget)
    names = [k for k in _PLANNER_ORDER if k in d] + sorted(k for k in d if k not in _PLANNER_ORDER and not k.startswith("eval."))
    planner = ", ".join(f"{k} {_fmt_value(d[k])}" for k in names) or "none (model-free PPO rows)"
    return f"{planner}; eval: {d.get('eval.settings')} settings, {d.get('eval.episode_length')}-step episodes"


def _fmt_value(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def load_runs(source: Path | str | Iterable[Path | str]) -> list[Run]:
    """Run directories (with at least one metrics line) under a folder (any depth), or the given run directories."""
    import yaml

    if isinstance(source, (str, Path)):
        dirs = [p.parent for p in sorted(Path(source).rglob("config.yaml"))]
    else:
        dirs = [Path(d) for d in source]
    runs = []
    for run in dirs:
        records = read_metrics(run)
        if not records or not (run / "config.yaml").exists():
            continue
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        method = cfg["method"]
        if (run / "variant.yaml").exists():  # a sweep config's variant (sweep.Variant): a row of its own
            method = str((yaml.safe_load((run / "variant.yaml").read_text()) or {}).get("name") or method)
        runs.append(Run(run, cfg["env"], method, str(cfg.get("preset", "")), int(cfg.get("seed", 0)),
                        planner_budget(cfg), records, cfg))
    return sorted(runs, key=lambda r: (r.env, r.method, r.seed, str(r.path)))


def find_runs(root: Path) -> dict[tuple[str, str], list[Path]]:
    """Run directories under ``root`` (any depth) grouped by (env, method), each list sorted by seed."""
    groups: dict[tuple[str, str], list[Path]] = defaultdict(list)
    for r in load_runs(root):
        groups[(r.env, r.method)].append(r.path)
    return dict(sorted(groups.items()))


def _curves(runs: list[Path], key: str) -> np.ndarray:
    """[seeds, iterations] of ``key`` (``None`` -> NaN), cut to the iterations every run has."""
    series = [[r.get(key) for r in read_metrics(d)] for d in runs]
    n = min(len(s) for s in series)
    return np.asarray([[np.nan if v is None else v for v in s[:n]] for s in series], dtype=float)


# ----------------------------------------------------------------------------------------------
# Aggregates with stratified-bootstrap intervals (rliable's protocol, in numpy)
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# Normalised scores
# ----------------------------------------------------------------------------------------------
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


def _baseline_entry(runs: list[Run]) -> dict | None:
    if not runs:
        return None
    last = [r.records[-1] for r in runs]
    by_setting = defaultdict(list)
    for rec in last:
        for s, v in rec["test_return_by_setting"].items():
            by_setting[s].append(_num(v))
    return {
        "seeds": [r.seed for r in runs],
        "runs": [str(r.path) for r in runs],
        "presets": sorted({r.preset for r in runs}),
        "test_return": _mean_std(_num(rec["test_return"]) for rec in last),
        "train_return": _mean_std(_num(rec.get("train_return")) for rec in last),
        "test_by_setting": {s: float(np.mean(v)) for s, v in sorted(by_setting.items())},
        "test_by_setting_std": {s: float(np.std(v)) for s, v in sorted(by_setting.items())},
        "train_by_setting": _seed_means([rec.get("train_return_by_setting") or {} for rec in last]),
    }


def _baseline_command(agent: str, env: str, preset: str, budget: tuple, out_root: Path | None) -> str:
    """The ``domino baseline`` command that writes the missing rows at this budget (a PPO-only group: at this
    evaluation protocol, with ``preset``'s planner); its ``--out`` is a directory that does not exist yet or
    holds that very config."""
    import yaml

    from domino import config as C
    from domino.envs import env_info

    alias = env_info(env).alias
    cmd = f"domino baseline --agent {agent} --env {alias} --preset {preset} --seed 0"
    sets: list[str] = []
    try:  # --set the budget fields where the runs differ from their preset
        ref = dict(planner_budget({**C.to_dict(C.build_config(env, "vanilla", preset)), "env": env}))
        for key, value in budget:
            if ref.get(key) != value:
                sets.append(f"{key if key.startswith('eval.') else 'planner.' + key}={_fmt_value(value)}")
    except Exception:
        pass
    cmd += "".join(f" --set {kv}" for kv in sets)
    if out_root is not None:
        try:
            wanted = C.to_dict(C.build_config(env, agent, preset, 0, C.parse_overrides(sets)))
        except Exception:
            wanted = None
        for n in range(1, 100):
            run = Path(out_root) / alias / (f"{agent}-{preset}-s0" if n == 1 else f"{agent}-{preset}-b{n}-s0")
            try:
                if not (run / "config.yaml").exists() or yaml.safe_load((run / "config.yaml").read_text()) == wanted:
                    break
            except Exception:  # noqa: BLE001 - an unreadable config: another name
                pass
        cmd += f" --out {run}"
    return cmd


def _method_entry(runs: list[Run], oracle: dict | None, random: dict | None, reps: int, seed: int) -> dict:
    n_it = min(len(r.records) for r in runs)
    recs = [r.records[n_it - 1] for r in runs]
    by_setting = defaultdict(list)
    for rec in recs:
        for s, v in rec["test_return_by_setting"].items():
            by_setting[s].append(_num(v))
    method = runs[0].method
    entry: dict[str, Any] = {
        "label": method_label(method),
        "ppo": runs[0].is_ppo,
        "privileged": method_label(method).endswith("(privileged)"),
        "seeds": [r.seed for r in runs],
        "runs": [str(r.path) for r in runs],
        "presets": sorted({r.preset for r in runs}),
        "iteration": int(recs[0].get("iteration", n_it - 1)),
        "test_return": _mean_std(_num(rec["test_return"]) for rec in recs),
        "test_returns": [_num(rec["test_return"]) for rec in recs],
        "costs": [c for c in (run_cost(r.records, r.config) for r in runs) if c is not None],
        "train_return": _mean_std(_num(rec.get("train_return")) for rec in recs),
        "test_by_setting": {s: _mean_std(v) for s, v in sorted(by_setting.items())},
        "pred_error_test": float(np.nanmean([_num(rec.get("pred_error_test")) for rec in recs]))
        if any(rec.get("pred_error_test") is not None for rec in recs) else None,
        "settings": [], "dropped_settings": [], "test_scores": None, "test_score_by_setting": {},
        "test_norm_mean": None, "test_iqm": None, "train_scores": None, "train_norm_mean": None, "train_mode": None,
    }
    if oracle is None or random is None:
        return entry
    # -- test split: one task per setting that every run and both baselines have, with oracle != random
    common = set.intersection(*(set(rec["test_return_by_setting"]) for rec in recs))
    settings, dropped = [], []
    for s in sorted(common | set(oracle["test_by_setting"]) | set(random["test_by_setting"])):
        ok = s in common and s in oracle["test_by_setting"] and s in random["test_by_setting"]
        if ok and oracle["test_by_setting"][s] != random["test_by_setting"][s]:
            settings.append(s)
        elif s in common:
            dropped.append(s)
    entry["settings"], entry["dropped_settings"] = settings, dropped
    if settings:
        o = np.array([oracle["test_by_setting"][s] for s in settings])
        z = np.array([random["test_by_setting"][s] for s in settings])
        raw = np.array([[_num(rec["test_return_by_setting"][s]) for s in settings] for rec in recs])
        scores = (raw - z) / (o - z)
        entry["test_scores"] = scores.tolist()
        entry["test_score_by_setting"] = {s: _mean_std(scores[:, j]) for j, s in enumerate(settings)}
        entry["test_norm_mean"] = stratified_bootstrap_ci(scores, aggregate_mean, reps, seed=seed)
        entry["test_iqm"] = stratified_bootstrap_ci(scores, aggregate_iqm, reps, seed=seed)
    # -- train split: per train setting where every key has oracle and random values, else the split means
    o_tr, z_tr = oracle["train_by_setting"], random["train_by_setting"]
    train_scores, modes = [], set()
    for rec in recs:
        by = rec.get("train_return_by_setting") or {}
        keys = [k for k in by if k in o_tr and k in z_tr and o_tr[k] != z_tr[k]]
        if by and len(keys) == len(by):
            train_scores.append(float(np.mean([(_num(by[k]) - z_tr[k]) / (o_tr[k] - z_tr[k]) for k in keys])))
            modes.add("by setting")
        else:
            o_m, z_m = oracle["train_return"][0], random["train_return"][0]
            train_scores.append((_num(rec.get("train_return")) - z_m) / (o_m - z_m) if o_m != z_m else float("nan"))
            modes.add("means")
    if train_scores and np.all(np.isfinite(train_scores)):
        entry["train_scores"] = train_scores
        entry["train_norm_mean"] = stratified_bootstrap_ci(np.asarray(train_scores)[:, None], aggregate_mean, reps, seed=seed)
        entry["train_mode"] = " + ".join(sorted(modes))
    return entry


def normalised_scores(source: Path | str | Iterable[Path | str], reps: int = BOOTSTRAP_REPS, seed: int = 0,
                      out_root: Path | str | None | bool = True) -> dict[str, list[dict]]:
    """Every run under ``source`` (a folder, any depth, or a list of run directories), grouped by env and planner
    budget, with oracle/random reference rows and each method's normalised scores.

    Returns ``{env_id: [group, ...]}``, one group per planner budget; a group is a dict::

        budget (dict), budget_text, alias, normalised (bool: both oracle and random rows exist),
        baselines: {"oracle": entry | None, "random": entry | None}   (seed means; see ``_baseline_entry``)
        methods: {method: entry}                                       (learned methods, privileged included)
        notes: [markdown lines]

    A method entry holds raw ``test_return`` / ``train_return`` (mean, std over seeds, at the last iteration
    every seed has: ``iteration``), ``test_by_setting`` {setting: (mean, std)}, and when the group is normalised
    ``test_scores`` [runs][settings], ``test_score_by_setting`` {setting: (mean, std)}, ``test_norm_mean`` and
    ``test_iqm`` (point, lo, hi: stratified-bootstrap 95 % intervals), ``train_scores`` [runs] and
    ``train_norm_mean`` (point, lo, hi), ``train_mode`` ("by setting" or "means").

    PPO runs (no planner) are entries of every group of their env whose oracle and random rows have the PPO
    run's evaluation protocol (``eval_protocol``), normalised by that group's rows (entry ``ppo``: True); PPO runs
    without such a group form a group of their own (``budget``: the protocol only, not normalised).

    ``out_root``: where the suggested ``domino baseline ... --out`` commands put missing rows (default: the
    ``source`` folder, so that the next report finds them; ``None``/``False``: no ``--out``). ``reps`` bootstrap
    resamples from a ``numpy`` generator seeded with ``seed``: the same runs give the same report.
    """
    if out_root is True:
        out_root = Path(source) if isinstance(source, (str, Path)) else None
    runs = load_runs(source)
    if not runs:
        raise FileNotFoundError(f"no run directories with metrics under {str(source)!r}")
    from domino.envs import env_info

    from domino import config as C

    groups: dict[tuple[str, tuple], list[Run]] = defaultdict(list)
    ppo_runs: dict[tuple[str, tuple], list[Run]] = defaultdict(list)  # (env, evaluation protocol): PPO runs
    for r in runs:
        if r.by_protocol:
            ppo_runs[(r.env, eval_protocol(r.budget))].append(r)
        else:
            groups[(r.env, r.budget)].append(r)
    # the groups with both reference rows, per (env, protocol): each normalises the PPO runs of that protocol
    normalising: dict[tuple[str, tuple], int] = defaultdict(int)
    for (env, budget), members in groups.items():
        if {"oracle", "random"} <= {r.method for r in members}:
            normalising[(env, eval_protocol(budget))] += 1
    for key in ppo_runs:
        if key not in normalising:  # a group of PPO rows only
            groups[key] = []
    out: dict[str, list[dict]] = defaultdict(list)
    for (env, budget), members in sorted(groups.items(), key=lambda kv: (kv[0][0], budget_text(kv[0][1]))):
        try:
            alias = env_info(env).alias
        except Exception:
            alias = env.replace("/", "_")
        by_method: dict[str, list[Run]] = defaultdict(list)
        for r in members:
            by_method[r.method].append(r)
        oracle = _baseline_entry(by_method.get("oracle", []))
        random = _baseline_entry(by_method.get("random", []))
        learned = {m: rs for m, rs in sorted(by_method.items(), key=lambda kv: (kv[0] in PRIVILEGED_METHODS, kv[0]))
                   if m not in BASELINE_METHODS}
        protocol = eval_protocol(budget)
        ppo_here: dict[str, list[Run]] = defaultdict(list)
        if not members or (oracle is not None and random is not None):
            for r in ppo_runs.get((env, protocol), []):
                ppo_here[r.method].append(r)
        learned.update(sorted(ppo_here.items(), key=lambda kv: (method_label(kv[0]).endswith("(privileged)"), kv[0])))
        group: dict[str, Any] = {
            "env": env, "alias": alias, "budget": dict(budget), "budget_text": budget_text(budget),
            "normalised": oracle is not None and random is not None,
            "baselines": {"oracle": oracle, "random": random},
            "methods": {m: _method_entry(rs, oracle, random, reps, seed) for m, rs in learned.items()},
            "notes": [],
        }
        if learned and not group["normalised"]:
            missing = [a for a in BASELINE_METHODS if group["baselines"][a] is None]
            if members:
                presets = [r.preset for rs in learned.values() for r in rs]
            else:  # PPO rows only: a model-based preset (that of this env's model-based runs, if any)
                presets = [r.preset for r in runs if r.env == env and not r.by_protocol]
                presets = presets or [p if p in C.list_presets() else "fast" for rs in learned.values() for p in [rs[0].preset]]
            preset = max(sorted(set(presets)), key=presets.count)
            cmds = " and ".join(f"`{_baseline_command(a, env, preset, budget, out_root or None)}`" for a in missing)
            if members:
                group["notes"].append(f"no oracle/random rows at this budget: run {cmds}; raw returns only.")
            else:
                group["notes"].append(f"no oracle/random rows with this evaluation protocol for the PPO rows (any "
                                      f"planner budget's rows with the same protocol normalise them): run {cmds}; raw "
                                      f"returns only.")
        elif ppo_here:
            d = dict(protocol)
            n = normalising[(env, protocol)]
            peers = {m: rs for m, rs in ppo_here.items() if rs[0].is_peer}
            for m, rs in peers.items():
                group["notes"].append(
                    f"{method_label(m)}: the peer library's agent ({rs[0].config.get('library')} "
                    f"{rs[0].config.get('version')}: its own model, trainer and planner, {budget_text(rs[0].budget)}), "
                    f"normalised by this table's oracle/random rows (same env and evaluation protocol).")
            ppo_only = [m for m in ppo_here if m not in peers]
            if ppo_only:
                group["notes"].append(
                    f"{', '.join(method_label(m) for m in ppo_only)}: model-free PPO (no planner), normalised by this table's "
                    f"oracle/random rows (same env and evaluation protocol: {d.get('eval.settings')} settings, "
                    f"{d.get('eval.episode_length')}-step episodes)"
                    + (f"; they appear in each of the {n} tables of this env with that protocol, normalised by its own rows"
                       if n > 1 else "")
                    + ". Their iteration is an evaluation (every `eval.every_steps` env steps), not a model-based iteration.")
        for m, e in group["methods"].items():
            if e["dropped_settings"]:
                group["notes"].append(f"{e['label']}: settings not normalised (missing from a baseline, or oracle = "
                                      f"random): {', '.join(e['dropped_settings'])}.")
        out[env].append(group)
    return dict(out)


# ----------------------------------------------------------------------------------------------
# Markdown
# ----------------------------------------------------------------------------------------------
def _pm(ms: tuple[float, float] | None) -> str:
    return "–" if ms is None or not np.isfinite(ms[0]) else f"{ms[0]:.1f} ± {ms[1]:.1f}"


def _ci(est: tuple[float, float, float] | None, runs: int = 2) -> str:
    """``0.42 [0.17, 0.67]``; with one run the bootstrap interval is degenerate: ``0.42 (1 seed)``."""
    if est is None:
        return "–"
    return f"{est[0]:.2f} (1 seed)" if runs < 2 else f"{est[0]:.2f} [{est[1]:.2f}, {est[2]:.2f}]"


def scores_markdown(group: Mapping[str, Any]) -> str:
    """The summary table (oracle and random on top) and the per-setting table of one (env, budget) group."""
    base, methods = group["baselines"], group["methods"]
    lines = [f"Planner budget: {group['budget_text']}.\n",
             "| method | seeds | iteration | test return | test normalised mean [95% CI] | test IQM [95% CI] "
             "| train return | train normalised mean [95% CI] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for agent, value in (("oracle", "1 (def.)"), ("random", "0 (def.)")):
        b = base[agent]
        if b is not None:
            lines.append(f"| {agent} | {len(b['seeds'])} | – | {_pm(b['test_return'])} | {value} | {value} "
                         f"| {_pm(b['train_return'])} | {value} |")
    for e in methods.values():
        n = len(e["seeds"])
        lines.append(f"| {e['label']} | {n} | {e['iteration']} | {_pm(e['test_return'])} "
                     f"| {_ci(e['test_norm_mean'], n)} | {_ci(e['test_iqm'], n)} | {_pm(e['train_return'])} "
                     f"| {_ci(e['train_norm_mean'], n)} |")
    lines.append("")
    if group["normalised"] and methods:
        n_by = sum(e["train_mode"] == "by setting" for e in methods.values())
        n_mixed = sum(e["train_mode"] == "by setting + means" for e in methods.values())
        train_how = ("per train setting (`train_return_by_setting`) where the oracle and random rows have every "
                     "setting of the run, else with the split means" if n_by or n_mixed else
                     "with the oracle/random split means (train settings are random draws)")
        lines.append("Returns: mean ± std over seeds. Normalised score per test setting s: (R_s − R_random,s) / "
                     "(R_oracle,s − R_random,s) with the oracle/random seed means at this budget; per run the mean over "
                     "settings. IQM: 25 % trimmed mean over all (run, setting) scores. [95% CI]: stratified bootstrap "
                     f"(seeds resampled within each setting, {BOOTSTRAP_REPS} resamples, percentile; Agarwal et al. 2021, "
                     f"rliable); with one seed there is nothing to resample and no interval is given. Train: the train-split return normalised {train_how}.\n")
    lines += [f"Note: {n}\n" for n in group["notes"]]
    # per-setting table
    settings = sorted({s for b in base.values() if b for s in b["test_by_setting"]}
                      | {s for e in methods.values() for s in e["test_by_setting"]})
    cols = [a for a in BASELINE_METHODS if base[a] is not None]
    if settings and (cols or methods):
        lines.append("Test return per setting (mean ± std over seeds" + ("; normalised score in brackets" if group["normalised"] else "") + "):\n")
        lines.append("| setting | " + " | ".join(cols + [e["label"] for e in methods.values()]) + " |")
        lines.append("|---|" + "---:|" * (len(cols) + len(methods)))
        for s in settings:
            cells = [f"{base[a]['test_by_setting'][s]:.1f} ± {base[a]['test_by_setting_std'][s]:.1f}"
                     if s in base[a]["test_by_setting"] else "–" for a in cols]
            for e in methods.values():
                cell = _pm(e["test_by_setting"].get(s))
                if s in e["test_score_by_setting"]:
                    cell += f" ({e['test_score_by_setting'][s][0]:.2f})"
                cells.append(cell)
            lines.append(f"| {s} | " + " | ".join(cells) + " |")
        mean_cells = [_pm(base[a]["test_return"]) for a in cols]
        mean_cells += [_pm(e["test_return"]) + (f" ({e['test_norm_mean'][0]:.2f})" if e["test_norm_mean"] else "")
                       for e in methods.values()]
        lines.append("| **mean** | " + " | ".join(mean_cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def baseline_lines(group: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Dashed reference lines for ``plot_learning_curves``: {"oracle (n=2)": {"test_return": seed mean, ...}}."""
    return {a + (f" (n={len(b['seeds'])})" if len(b["seeds"]) > 1 else ""):
            {"test_return": b["test_return"][0], "train_return": b["train_return"][0]}
            for a, b in group["baselines"].items() if b is not None}


def plot_learning_curves(runs: Mapping[str, Path | list[Path]], out_png: Path, title: str = "",
                         baselines: Mapping[str, Mapping[str, float]] | None = None,
                         curves: tuple = CURVES) -> Path:
    """One panel per curve (test return, train return, test prediction error) vs iteration; mean ± std over seeds.
    ``baselines`` ({label: {"test_return": v, "train_return": v}}) are drawn as dashed horizontal lines;
    ``curves``: a subset of ``CURVES`` (PPO runs: the returns only)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from matplotlib.ticker import LogLocator, StrMethodFormatter

    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.8))
    first = [next(iter([d] if isinstance(d, Path) else d)) for d in runs.values()][:1]
    length = _eval_length(first[0]) if first else None
    ylabels = {"test_return": f"return per {length}-step episode" if length else "return per episode",
               "train_return": f"return per {length}-step episode" if length else "return per episode",
               "pred_error_test": "MSE of s_t+1, raw observation units²"}
    steps_of_it = None
    for label, dirs in runs.items():
        dirs = [dirs] if isinstance(dirs, Path) else list(dirs)
        steps = _curves(dirs, "env_steps").mean(0)  # env steps collected after each iteration
        steps_of_it = steps if steps_of_it is None or len(steps) > len(steps_of_it) else steps_of_it
        for ax, (key, name) in zip(axes, curves):
            y = _curves(dirs, key)
            mean = y.mean(0)
            line, = ax.plot(steps, mean, marker="o", label=f"{label} (n={len(dirs)})" if len(dirs) > 1 else label)
            if len(dirs) > 1:
                ax.fill_between(steps, mean - y.std(0), mean + y.std(0), color=line.get_color(), alpha=0.2)
            ax.set_title(name, fontsize=10)
            ax.set_xlabel("env steps collected")
            ax.set_ylabel(ylabels[key], fontsize=9)
            if key == "pred_error_test" and np.isfinite(y).any():
                ax.set_yscale("log")
                ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
                ax.yaxis.set_major_formatter(StrMethodFormatter("{x:.3g}"))
                ax.yaxis.set_minor_formatter(StrMethodFormatter(""))
    if steps_of_it is not None and len(steps_of_it) > 1:  # iterations (0-based, as metrics.jsonl) on top
        its = np.arange(len(steps_of_it))
        for ax in axes:
            top = ax.secondary_xaxis("top", functions=(lambda x: np.interp(x, steps_of_it, its),
                                                       lambda i: np.interp(i, its, steps_of_it)))
            top.set_xlabel("iteration", fontsize=8)
            top.xaxis.set_major_locator(MaxNLocator(integer=True))
    styles = {"oracle": "black", "random": "grey"}
    for label, values in (baselines or {}).items():
        for ax, (key, _) in zip(axes, curves):
            if key in values and values[key] is not None and np.isfinite(values[key]):
                ax.axhline(values[key], linestyle="--", linewidth=1.2, color=styles.get(label.split(" ")[0]), label=label)
    axes[0].legend(fontsize=8)
    dirs_all = [d for v in runs.values() for d in ([v] if isinstance(v, Path) else v)]
    presets = sorted({_config_value(d, "preset") for d in dirs_all} - {None})
    seeds = max((len([v] if isinstance(v, Path) else list(v)) for v in runs.values()), default=0)
    context = f"preset {', '.join(presets)}, {seeds} seed{'s' if seeds != 1 else ''}" if presets else ""
    if title or context:
        fig.suptitle(" — ".join(x for x in (title, context) if x), fontsize=11)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def plot_pred_error(runs: Mapping[str, Path | list[Path]], out_png: Path, title: str = "") -> Path | None:
    """Appendix E.1's figure: the one-step prediction error on the test-split evaluation episodes
    (``pred_error_test``, raw observation units²) per iteration, one line per method, mean ± std over seeds
    (shaded), log y. None (nothing written) when no run has the metric (reference agents only)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator, StrMethodFormatter

    curves = {}
    for label, dirs in runs.items():
        dirs = [dirs] if isinstance(dirs, Path) else list(dirs)
        y = _curves(dirs, "pred_error_test")
        if np.isfinite(y).any():
            curves[label] = (len(dirs), y)
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6.2, 4.0))
    for label, (n, y) in curves.items():
        its = np.arange(y.shape[1])
        mean, std = np.nanmean(y, 0), np.nanstd(y, 0)
        line, = ax.plot(its, mean, marker="o", label=f"{label} (n={n})" if n > 1 else label)
        if n > 1:
            lo = np.maximum(mean - std, np.nanmin(y[y > 0]) * 0.5 if (y > 0).any() else 1e-12)
            ax.fill_between(its, lo, mean + std, color=line.get_color(), alpha=0.2)
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(StrMethodFormatter("{x:.3g}"))
    lo_y, hi_y = ax.get_ylim()  # under one decade there are minor ticks only: label them; above, majors only
    ax.yaxis.set_minor_formatter(StrMethodFormatter("{x:.3g}" if hi_y / max(lo_y, 1e-300) < 10 else ""))
    ax.tick_params(axis="y", which="both", labelsize=8)
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("one-step MSE of s_t+1 (raw obs. units²)", fontsize=9)
    ax.set_title((f"{title}\n" if title else "") + "prediction error on test-split episodes (mean ± std over seeds)",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def _config_value(run_dir: Path, key: str):
    """A top-level value of a run directory's config.yaml, or None if unreadable."""
    import yaml

    try:
        return yaml.safe_load((Path(run_dir) / "config.yaml").read_text()).get(key)
    except Exception:  # noqa: BLE001 - a label only
        return None


def _eval_length(run_dir: Path) -> int | None:
    """Evaluation episode length (steps) of a run directory's config, or None if unreadable."""
    import yaml

    from domino.config import episode_length

    try:
        cfg = yaml.safe_load((Path(run_dir) / "config.yaml").read_text())
        return episode_length(cfg["eval"]["episode_length"], cfg["env"])
    except Exception:  # noqa: BLE001 - a label only
        return None


def returns_table(runs: Mapping[str, Path]) -> str:
    """Markdown: test return per confounder setting (rows) and run (columns), at each run's last iteration."""
    last = {label: read_metrics(Path(d))[-1] for label, d in runs.items()}
    settings = sorted({s for r in last.values() for s in r["test_return_by_setting"]})
    head = "| setting | " + " | ".join(last) + " |\n|---|" + "---:|" * len(last) + "\n"
    rows = "".join(
        f"| {s} | " + " | ".join(f"{r['test_return_by_setting'].get(s, float('nan')):.1f}" for r in last.values()) + " |\n"
        for s in settings
    )
    mean = "| **mean** | " + " | ".join(f"**{r['test_return']:.1f}**" for r in last.values()) + " |\n"
    return head + rows + mean


def _iteration_table(group: Mapping[str, Any]) -> list[str]:
    """Per-iteration test return of the learned methods (baselines have one iteration: they are the lines); the
    PPO rows in a table of their own (their iterations are evaluations, every ``eval.every_steps`` env steps)."""
    md: list[str] = []
    for ppo in (False, True):
        methods = {e["label"]: [Path(p) for p in e["runs"]] for e in group["methods"].values() if e.get("ppo") == ppo}
        if not methods:
            continue
        n_it = min(_curves(d, "test_return").shape[1] for d in methods.values())
        head = ("PPO test-split return (mean ± std over seeds) per evaluation (every `eval.every_steps` env steps):\n"
                if ppo else "Test-split return (mean ± std over seeds) per iteration:\n")
        md += [("\n" if md else "") + head,
               "| method | seeds | " + " | ".join(str(i) for i in range(n_it)) + " |",
               "|---|---:|" + "---:|" * n_it]
        for label, dirs in methods.items():
            y = _curves(dirs, "test_return")[:, :n_it]
            md.append(f"| {label} | {len(dirs)} | " + " | ".join(f"{a:.1f} ± {s:.1f}" for a, s in zip(y.mean(0), y.std(0))) + " |")
        if ppo:
            continue
        errs = []
        for label, dirs in methods.items():
            v = _curves(dirs, "pred_error_test")[:, n_it - 1]
            errs.append(f"{label} {np.nanmean(v):.4g}" if np.isfinite(v).any() else f"{label} n/a")
        md.append("\nOne-step prediction error on test-split episodes (mean over seeds), last iteration: " + ", ".join(errs))
    return md


CONTEXT_BASE = "vanilla"  # the context-free row the paired differences are taken against


def _paired_table(group: Mapping[str, Any]) -> list[str]:
    """Same-seed differences of the last-iteration test return (and normalised test score) between model-based
    rows: every other method minus vanilla, and DOMINO minus every other context method; mean ± std over the
    seeds both rows have."""
    rows = {e["label"]: e for e in group["methods"].values() if not e["ppo"]}
    pairs = [(a, CONTEXT_BASE) for a in rows if a != CONTEXT_BASE and CONTEXT_BASE in rows]
    pairs += [("domino", b) for b in rows if "domino" in rows and b not in ("domino", CONTEXT_BASE)]
    lines = []
    for a, b in pairs:
        ea, eb = rows[a], rows[b]
        common = sorted(set(ea["seeds"]) & set(eb["seeds"]))
        if len(common) < 2 or ea["iteration"] != eb["iteration"]:  # e.g. unfinished runs: not comparable
            continue
        ia, ib = ([e["seeds"].index(s) for s in common] for e in (ea, eb))
        d_ret = [ea["test_returns"][i] - eb["test_returns"][j] for i, j in zip(ia, ib)]
        d_norm = ([float(np.mean(ea["test_scores"][i]) - np.mean(eb["test_scores"][j])) for i, j in zip(ia, ib)]
                  if ea["test_scores"] is not None and eb["test_scores"] is not None else None)
        norm = "–" if d_norm is None else "{:.2f} ± {:.2f}".format(*_mean_std(d_norm))
        lines.append(f"| {a} − {b} | {len(common)} | {_pm(_mean_std(d_ret))} | {norm} "
                     f"| {sum(d > 0 for d in d_ret)}/{len(common)} |")
    if not lines:
        return []
    return ["\nPaired differences at the last iteration (same seed; mean ± std over the seeds both rows have):\n",
            "| pair | seeds | test return | test normalised mean | seeds with a > b |", "|---|---:|---:|---:|---:|", *lines]


def run_cost(records: list[dict], cfg: Mapping[str, Any]) -> dict[str, float] | None:
    """Milliseconds per collected env step of a model-based run, split into planning while collecting (``plan_s``;
    runs older than that key: ``plan_ms_per_step`` × the episode length per batch of ``collect.num_envs`` envs,
    an overestimate where episodes terminate early), the rest of collecting (env stepping, the encoder,
    bookkeeping), model update, evaluation, and the wall clock, from a run's metrics records and config dict;
    None without data or for a PPO run."""
    if not records or cfg.get("kind") == "ppo" or "collect" not in cfg or not records[-1].get("env_steps"):
        return None
    steps = float(records[-1]["env_steps"])
    collect_cfg = cfg["collect"]
    length = collect_cfg["episode_length"]
    if not isinstance(length, (int, float)):  # "reference": the env's release length, as collected
        length = records[0]["env_steps"] / max(collect_cfg["episodes"], 1)
    batches = collect_cfg["episodes"] / collect_cfg.get("num_envs", 1)  # rollout batches per iteration (peer: 1 env)
    collect = sum(_num(r.get("collect_s")) for r in records)
    planning = sum(_num(r["plan_s"]) if "plan_s" in r else
                   _num(r["plan_ms_per_step"]) / 1000 * length * batches if r.get("plan_ms_per_step") else 0.0
                   for r in records)
    ms = 1000.0 / steps
    return {"planning": planning * ms, "env_and_rest": (collect - planning) * ms,
            "model_update": sum(_num(r.get("train_s")) for r in records) * ms,
            "evaluation": sum(_num(r.get("eval_s")) for r in records) * ms,
            "wall": _num(records[-1].get("wall_s")) * ms, "wall_min": _num(records[-1].get("wall_s")) / 60}


def _cost_table(group: Mapping[str, Any]) -> list[str]:
    """Per model-based row: mean over seeds of ``run_cost`` (the entry's ``costs``)."""
    keys = ("planning", "env_and_rest", "model_update", "evaluation", "wall")
    lines = []
    for e in group["methods"].values():
        costs = e["costs"]
        if not costs:
            continue
        mean = {k: float(np.mean([c[k] for c in costs])) for k in (*keys, "wall_min")}
        lines.append(f"| {e['label']} | {len(costs)} | " + " | ".join(f"{mean[k]:.1f}" for k in keys)
                     + f" | {mean['wall_min']:.1f} |")
    if not lines:
        return []
    return ["\nCost per collected env step (ms, mean over seeds; planning = `plan_s` (older runs: ≈ `plan_ms_per_step` × "
            "episode length per batch of envs); the rest of collecting = env stepping, encoder, bookkeeping; timings depend on the CPU "
            "and on what else runs):\n",
            "| method | seeds | planning (collect) | env + rest | model update | evaluation | wall | wall per run (min) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|", *lines]


def _last_values(dirs: list[Path], key: str, sub: str | None = None) -> list[float]:
    """``key`` (``record[key][sub]`` for a mapping) of every run's last metrics line that has it."""
    out = []
    for d in dirs:
        records = read_metrics(d)
        v = records[-1].get(key) if records else None
        if isinstance(v, Mapping):
            v = v.get(sub) if sub is not None else None
        if isinstance(v, (int, float)) and np.isfinite(v):
            out.append(float(v))
    return out


def _normalised_curve_table(group: Mapping[str, Any]) -> list[str]:
    """Learning vs budget: per model-based row, the train-split normalised mean and the test-split normalised IQM
    (mean over seeds, point estimates) after each iteration, columns labelled by the env steps collected."""
    if not group["normalised"]:
        return []
    oracle, random = group["baselines"]["oracle"], group["baselines"]["random"]
    lines, steps = [], None
    for e in group["methods"].values():
        if e["ppo"]:
            continue
        runs = load_runs(e["runs"])
        n_it = min(len(r.records) for r in runs)
        cells = []
        for i in range(n_it):
            cut = [replace(r, records=r.records[: i + 1]) for r in runs]
            entry = _method_entry(cut, oracle, random, reps=1, seed=0)
            train = "–" if entry["train_norm_mean"] is None else f"{entry['train_norm_mean'][0]:.2f}"
            test = "–" if entry["test_iqm"] is None else f"{entry['test_iqm'][0]:.2f}"
            cells.append(f"{train} / {test}")
        row_steps = [int(_num(r.get("env_steps"))) for r in runs[0].records[:n_it]]
        steps = row_steps if steps is None or len(row_steps) > len(steps) else steps
        lines.append((e["label"], len(runs), cells))
    if not lines:
        return []
    width = max(len(c) for _, _, c in lines)
    head = ["\nLearning vs budget: train-split normalised mean / test-split normalised IQM (point estimates over "
            "seeds) after each iteration, by env steps collected:\n",
            "| method | seeds | " + " | ".join(f"{s:,}" for s in steps[:width]) + " |",
            "|---|---:|" + "---:|" * width]
    return head + [f"| {label} | {n} | " + " | ".join(c + [""] * (width - len(c))) + " |" for label, n, c in lines]


def _instrument_table(group: Mapping[str, Any]) -> list[str]:
    """Per model-based row, the loop's instruments at the last iteration (mean over the seeds that have them):
    the planning model's imagined H-step return of the executed actions beside the real one on the data it
    collected and on the test episodes, the k-step error on the reward's dims, the fresh-data NLL before
    training, gradient steps and epochs of the last model update (``domino.training.instruments``)."""
    lines = []
    for e in group["methods"].values():
        if e["ppo"]:
            continue
        dirs = [Path(p) for p in e["runs"]]
        h = (_config_value(dirs[0], "planner") or {}).get("horizon")
        cells = [_last_values(dirs, "plan_imagined_return"), _last_values(dirs, "plan_real_return"),
                 _last_values(dirs, "test_plan_imagined_return"), _last_values(dirs, "test_plan_real_return"),
                 _last_values(dirs, "kstep_mse_reward_dims", "1"), _last_values(dirs, "kstep_mse_reward_dims", str(h)),
                 _last_values(dirs, "fresh_nll"), _last_values(dirs, "grad_steps"), _last_values(dirs, "epochs_run")]
        if not any(cells[:7]):
            continue
        fmt = lambda v, d: f"{np.mean(v):.{d}f}" if v else "–"  # noqa: E731
        lines.append(f"| {e['label']} | {len(dirs)} | {h} | " + " | ".join(
            [fmt(c, 2) for c in cells[:4]] + [f"{np.mean(c):.3g}" if c else "–" for c in cells[4:7]]
            + [fmt(c, 0) for c in cells[7:]]) + " |")
    if not lines:
        return []
    return ["\nInstruments at the last iteration (mean over seeds): the planning model's imagined return of the executed "
            "actions over the planning horizon H beside the real return of the same steps (collected data: the model "
            "that planned it; test: after training), the k-step MSE on the reward's observation dims along the "
            "collected trajectories, the one-step NLL of the new data before training on it, and the last model "
            "update's gradient steps and epochs:\n",
            "| method | seeds | H | imagined (collect) | real (collect) | imagined (test) | real (test) | MSE k=1 "
            "(reward dims) | MSE k=H (reward dims) | fresh NLL | grad steps | epochs |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *lines]


def report(root: Path, out: Path | None = None, reps: int = BOOTSTRAP_REPS) -> str:
    """``results.md`` and one learning-curve PNG per env (and planner budget), written to ``out`` (default:
    ``root``); returns the markdown. Per env and budget: the normalised-score summary (oracle and random rows on
    top), test return per setting, test return per iteration (learned methods) and the curves (oracle and
    random as dashed lines)."""
    root = Path(root)
    out = Path(out or root)
    scores = normalised_scores(root, reps=reps)
    md = [f"# Results under `{root}`\n"]
    for env, groups in scores.items():
        md.append(f"## {env}\n")
        plotted = [g for g in groups if g["methods"]]
        for i, group in enumerate(groups):
            if len(groups) > 1:
                md.append(f"### Budget {i + 1}\n")
            md.append(scores_markdown(group))
            if not group["methods"]:
                continue
            md += _iteration_table(group)
            md += _paired_table(group)
            md += _normalised_curve_table(group)
            md += _instrument_table(group)
            md += _cost_table(group)
            suffix = "" if len(plotted) <= 1 else f"_budget{i + 1}"
            methods = {e["label"]: [Path(p) for p in e["runs"]] for e in group["methods"].values() if not e["ppo"]}
            ppo_methods = {e["label"]: [Path(p) for p in e["runs"]] for e in group["methods"].values() if e["ppo"]}
            if methods:
                png = plot_learning_curves(methods, out / f"{env.replace('/', '_')}{suffix}_learning_curves.png",
                                           title=env, baselines=baseline_lines(group))
                md.append(f"\n![learning curves]({png.name})\n")
            if ppo_methods:  # env steps of PPO (~1e5) and of the model-based loop (~1e3-1e4) apart: a figure of their own
                png = plot_learning_curves(ppo_methods, out / f"{env.replace('/', '_')}{suffix}_ppo_learning_curves.png",
                                           title=f"{env}, PPO", baselines=baseline_lines(group), curves=CURVES[:2])
                md.append(f"\n![PPO learning curves]({png.name})\n")
            if not methods:
                continue
            err_png = plot_pred_error(methods, out / f"{env.replace('/', '_')}{suffix}_pred_error.png", title=env)
            if err_png is not None:
                md.append("One-step prediction error on the test-split evaluation episodes per iteration (appendix E.1; "
                          "`pred_error_test`, mean ± std over seeds, log scale):\n")
                md.append(f"![prediction error]({err_png.name})\n")
    text = "\n".join(md) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    return text
