"""Normalised scores: per (env, planner budget) group the oracle/random reference rows and every learned
method's scores ``(R_s - R_random,s) / (R_oracle,s - R_random,s)``, with the notes and the ``domino baseline``
commands a table needs; and the cost per collected env step of a run."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import yaml

from domino import config as C
from domino.envs import env_info
from domino.experiments.report.runs import (
    BASELINE_METHODS,
    PRIVILEGED_METHODS,
    Run,
    _fmt_value,
    budget_text,
    eval_protocol,
    load_runs,
    method_label,
    planner_budget,
    scored_records,
)
from domino.experiments.report.stats import (
    BOOTSTRAP_REPS,
    _mean_std,
    _num,
    _seed_means,
    aggregate_iqm,
    aggregate_mean,
    stratified_bootstrap_ci,
)
from domino.runs import RunDirError, evaluated


CEILINGS = ("mean", "best")  # how the oracle row's seeds make the normaliser's ceiling (``normalised_scores``)


def _baseline_entry(runs: list[Run], ceiling: str = "mean") -> dict | None:
    """A reference row: per test setting (and train setting) the seed mean of the last records; ``ceiling="best"``
    (the oracle row of ``domino demo``): per setting the best of the seeds instead (``test_by_setting``,
    ``train_by_setting``, ``train_ceiling``: the best seed's split mean), the seed means kept beside it
    (``test_by_setting_mean``, ``train_by_setting_mean``) and ``test_ceiling``: the mean of the per-setting bests."""
    if not runs:
        return None
    last = [r.records[-1] for r in runs]
    by_setting = defaultdict(list)
    for rec in last:
        for s, v in rec["test_return_by_setting"].items():
            by_setting[s].append(_num(v))
    entry = {
        "seeds": [r.seed for r in runs],
        "runs": [str(r.path) for r in runs],
        "presets": sorted({r.preset for r in runs}),
        "test_return": _mean_std(_num(rec["test_return"]) for rec in last),
        "train_return": _mean_std(_num(rec.get("train_return")) for rec in last),
        "test_by_setting": {s: float(np.mean(v)) for s, v in sorted(by_setting.items())},
        "test_by_setting_std": {s: float(np.std(v)) for s, v in sorted(by_setting.items())},
        "train_by_setting": _seed_means([rec.get("train_return_by_setting") or {} for rec in last]),
        "ceiling": ceiling,
    }
    if ceiling == "best":
        train = defaultdict(list)
        for rec in last:
            for k, v in (rec.get("train_return_by_setting") or {}).items():
                train[k].append(_num(v))
        entry["test_by_setting_mean"], entry["train_by_setting_mean"] = entry["test_by_setting"], entry["train_by_setting"]
        entry["test_by_setting"] = {s: float(np.max(v)) for s, v in sorted(by_setting.items())}
        entry["train_by_setting"] = {k: float(np.max(v)) for k, v in sorted(train.items())}
        entry["test_ceiling"] = float(np.mean(list(entry["test_by_setting"].values())))
        entry["train_ceiling"] = float(np.max([_num(rec.get("train_return")) for rec in last]))
    return entry


def _baseline_command(agent: str, env: str, preset: str, budget: tuple, out_root: Path | None) -> str:
    """The ``domino baseline`` command that writes the missing rows at this budget (a PPO-only group: at this
    evaluation protocol, with ``preset``'s planner); its ``--out`` is a directory that does not exist yet or
    holds that very config."""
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
    it, index = scored_records(runs)
    recs = [r.records[i] for r, i in zip(runs, index)]
    by_setting = defaultdict(list)
    for rec in recs:
        for s, v in rec["test_return_by_setting"].items():
            by_setting[s].append(_num(v))
    method = runs[0].method
    entry: dict[str, Any] = {
        "label": method_label(method),
        "ppo": runs[0].is_ppo,
        "peer": runs[0].is_peer,
        "privileged": method_label(method).endswith("(privileged)"),
        "seeds": [r.seed for r in runs],
        "runs": [str(r.path) for r in runs],
        "members": [replace(r, records=r.records[: i + 1]) for r, i in zip(runs, index)],  # as scored
        "presets": sorted({r.preset for r in runs}),
        "iteration": it,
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
            o_m, z_m = oracle.get("train_ceiling", oracle["train_return"][0]), random["train_return"][0]
            train_scores.append((_num(rec.get("train_return")) - z_m) / (o_m - z_m) if o_m != z_m else float("nan"))
            modes.add("means")
    if train_scores and np.all(np.isfinite(train_scores)):
        entry["train_scores"] = train_scores
        entry["train_norm_mean"] = stratified_bootstrap_ci(np.asarray(train_scores)[:, None], aggregate_mean, reps, seed=seed)
        entry["train_mode"] = " + ".join(sorted(modes))
    return entry


def normalised_scores(source: Path | str | Iterable[Path | str], reps: int = BOOTSTRAP_REPS, seed: int = 0,
                      out_root: Path | str | None | bool = True, ceiling: str = "mean",
                      max_env_steps: int | None = None) -> dict[str, list[dict]]:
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

    ``ceiling``: ``"mean"`` (default, every report): R_oracle,s is the mean of the oracle's seeds; ``"best"``
    (``domino demo``): the best of the oracle's seeds per setting (and per train setting), so that one seed's
    failed setting does not lower the ceiling below the learned agents (the oracle entry then has ``ceiling``
    "best", ``test_ceiling`` and the seed means beside the bests; see ``_baseline_entry``). The random floor
    is the seed mean either way.

    ``max_env_steps``: score every run at the last iteration within that many env steps (``load_runs``), e.g. the
    20k-step rows beside the 10k-step ones at 10k; entries' ``members`` are the runs as scored.
    """
    if ceiling not in CEILINGS:
        raise ValueError(f"ceiling must be one of {', '.join(CEILINGS)}, got {ceiling!r}")
    if out_root is True:
        out_root = Path(source) if isinstance(source, (str, Path)) else None
    runs = load_runs(source, max_env_steps)
    if not runs:
        within = "" if max_env_steps is None else f" within {max_env_steps} env steps"
        raise FileNotFoundError(f"no run directories with metrics{within} under {str(source)!r}")
    if max_env_steps is not None and all(r.method in BASELINE_METHODS for r in runs):
        learned = [r for r in load_runs(source) if r.method not in BASELINE_METHODS]
        if learned:  # every learned run cut away: a table of reference rows would answer nothing asked
            first = min(int(r.records[0].get("env_steps") or 0) for r in learned)
            raise FileNotFoundError(f"no learned run has an evaluated iteration within {max_env_steps} env steps "
                                    f"under {str(source)!r} (the earliest first iteration ends at {first})")
    groups, ppo_runs, normalising = _partition(runs)
    out: dict[str, list[dict]] = defaultdict(list)
    for (env, budget), members in sorted(groups.items(), key=lambda kv: (kv[0][0], budget_text(kv[0][1]))):
        out[env].append(_group(env, budget, members, runs, ppo_runs, normalising, reps, seed, out_root, ceiling))
    return dict(out)


def _partition(runs: list[Run]) -> tuple[dict, dict, dict]:
    """(groups {(env, budget): model-based runs}, PPO and peer runs {(env, evaluation protocol): runs}, the number
    of groups with both reference rows per (env, protocol)); a protocol no such group has gets a group of its own
    (no members: PPO rows only)."""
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
    for (env, budget), members in [*groups.items(), *ppo_runs.items()]:
        _check_one_run_per_seed(env, members)
    return groups, ppo_runs, normalising


def _check_one_run_per_seed(env: str, members: list[Run]) -> None:
    """RunDirError naming both directories when two runs of one row share a seed (they would count as two seeds)."""
    seen: dict[tuple[str, Any], Run] = {}
    for r in members:
        other = seen.setdefault((r.method, r.seed), r)
        if other is not r:
            raise RunDirError(f"{str(other.path)!r} and {str(r.path)!r} are both seed {r.seed} of {r.method} on {env} "
                              f"at one budget: a row takes one run per seed; move one of them out of the tree")


def _group(env: str, budget: tuple, members: list[Run], runs: list[Run], ppo_runs: Mapping[tuple, list[Run]],
           normalising: Mapping[tuple, int], reps: int, seed: int, out_root: Path | str | None | bool,
           ceiling: str = "mean") -> dict:
    """One (env, budget) group of ``normalised_scores``: its reference rows, method entries and notes."""
    try:
        alias = env_info(env).alias
    except Exception:
        alias = env.replace("/", "_")
    by_method: dict[str, list[Run]] = defaultdict(list)
    for r in members:
        by_method[r.method].append(r)
    oracle = _baseline_entry(by_method.get("oracle", []), ceiling)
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
        group["notes"].append(_missing_rows_note(group, env, budget, members, runs, learned, out_root))
    elif ppo_here:
        group["notes"] += _ppo_notes(ppo_here, protocol, normalising[(env, protocol)])
    for m, e in group["methods"].items():
        if group["normalised"] and not e["ppo"]:
            e["curve"] = normalised_curve(learned[m], oracle, random)
        if e["dropped_settings"]:
            group["notes"].append(f"{e['label']}: settings not normalised (missing from a baseline, or oracle = "
                                  f"random): {', '.join(e['dropped_settings'])}.")
    return group


def normalised_curve(runs: list[Run], oracle: dict, random: dict) -> list[dict[str, Any]]:
    """Learning vs budget: after each iteration of the longest run, its env steps, the number of seeds that
    evaluated it (reached it, at ``eval.every`` 1) and, over those seeds, the train-split normalised mean and the
    test-split normalised IQM (point estimates; None where no seed evaluated it)."""
    longest = max(runs, key=lambda r: len(r.records))
    curve = []
    for i, record in enumerate(longest.records):
        cut = [replace(r, records=r.records[: i + 1]) for r in runs if len(r.records) > i and evaluated(r.records[i])]
        if not cut:
            curve.append({"env_steps": int(_num(record.get("env_steps"))), "seeds": 0, "train_norm_mean": None,
                          "test_iqm": None})
            continue
        e = _method_entry(cut, oracle, random, reps=1, seed=0)
        curve.append({"env_steps": int(_num(record.get("env_steps"))), "seeds": len(cut),
                      "train_norm_mean": None if e["train_norm_mean"] is None else e["train_norm_mean"][0],
                      "test_iqm": None if e["test_iqm"] is None else e["test_iqm"][0]})
    return curve


def _missing_rows_note(group: Mapping[str, Any], env: str, budget: tuple, members: list[Run], runs: list[Run],
                       learned: Mapping[str, list[Run]], out_root: Path | str | None | bool) -> str:
    """The note of a group without both reference rows: the ``domino baseline`` commands that write them."""
    missing = [a for a in BASELINE_METHODS if group["baselines"][a] is None]
    if members:
        presets = [r.preset for rs in learned.values() for r in rs]
    else:  # PPO rows only: a model-based preset (that of this env's model-based runs, if any)
        presets = [r.preset for r in runs if r.env == env and not r.by_protocol]
        presets = presets or [p if p in C.list_presets() else "fast" for rs in learned.values() for p in [rs[0].preset]]
    preset = max(sorted(set(presets)), key=presets.count)
    cmds = " and ".join(f"`{_baseline_command(a, env, preset, budget, out_root or None)}`" for a in missing)
    if members:
        return f"no oracle/random rows at this budget: run {cmds}; raw returns only."
    return (f"no oracle/random rows with this evaluation protocol for the PPO rows (any "
            f"planner budget's rows with the same protocol normalise them): run {cmds}; raw "
            f"returns only.")


def _ppo_notes(ppo_here: Mapping[str, list[Run]], protocol: tuple, n: int) -> list[str]:
    """The notes on the PPO and peer rows a normalised group holds (``n``: the tables of this env with that
    evaluation protocol)."""
    notes = []
    d = dict(protocol)
    peers = {m: rs for m, rs in ppo_here.items() if rs[0].is_peer}
    for m, rs in peers.items():
        notes.append(
            f"{method_label(m)}: the peer library's agent ({rs[0].config.get('library')} "
            f"{rs[0].config.get('version')}: its own model, trainer and planner, {budget_text(rs[0].budget)}), "
            f"normalised by this table's oracle/random rows (same env and evaluation protocol).")
    ppo_only = [m for m in ppo_here if m not in peers]
    if ppo_only:
        notes.append(
            f"{', '.join(method_label(m) for m in ppo_only)}: model-free PPO (no planner), normalised by this table's "
            f"oracle/random rows (same env and evaluation protocol: {d.get('eval.settings')} settings, "
            f"{d.get('eval.episode_length')}-step episodes)"
            + (f"; they appear in each of the {n} tables of this env with that protocol, normalised by its own rows"
               if n > 1 else "")
            + ". Their iteration is an evaluation (every `eval.every_steps` env steps), not a model-based iteration.")
    return notes


def run_cost(records: list[dict], cfg: Mapping[str, Any]) -> dict[str, float] | None:
    """Milliseconds per collected env step of a model-based run, split into planning while collecting (``plan_s``;
    runs older than that key: ``plan_ms_per_step`` × the episode length per batch of ``collect.num_envs`` envs,
    an overestimate where episodes terminate early), the rest of collecting (env stepping, the encoder,
    bookkeeping), model update, evaluation, and the wall clock, from a run's metrics records and config dict;
    also the model update's milliseconds per gradient step (None for runs without ``grad_steps``: what a longer
    run's update costs, as its gradient steps grow with the data). None without data or for a PPO run."""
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
    timed = [r for r in records if r.get("grad_steps")]  # runs with the loop's instruments
    grad_steps = sum(_num(r["grad_steps"]) for r in timed)
    per_grad_step = 1000 * sum(_num(r.get("train_s")) for r in timed) / grad_steps if grad_steps else None
    return {"planning": planning * ms, "env_and_rest": (collect - planning) * ms,
            "model_update_ms_per_grad_step": per_grad_step,
            "model_update": sum(_num(r.get("train_s")) for r in records) * ms,
            "evaluation": sum(_num(r.get("eval_s")) for r in records) * ms,
            "wall": _num(records[-1].get("wall_s")) * ms, "wall_min": _num(records[-1].get("wall_s")) / 60}
