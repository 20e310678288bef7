"""Run directories for ``domino report``: the ``Run`` record, loading and grouping them, and the planner budget
(the ``planner`` section minus the fields that do not apply to an oracle, plus the evaluation protocol) that
groups them into tables."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np
import yaml

from domino import config as C
from domino.runs import evaluated, read_metrics, run_dirs

BASELINE_METHODS = ("oracle", "random")  # reference rows, not competitors
PRIVILEGED_METHODS = ("oracle-context",)  # sees the true confounders: a ceiling, never a competitor
# planner fields that do not change what an oracle/random agent does (model particles, head choice, numerics)
NOT_BUDGET = ("particles", "propagation", "head_selection", "adapt_window", "precision", "compile")  # the agent's, not the planner's
_PLANNER_ORDER = ("population", "horizon", "iterations", "elites", "alpha", "init_var")
ICEM_ONLY = ("noise_beta", "population_decay", "keep_elites")  # planner values that only iCEM reads


def method_label(method: str) -> str:
    """The method's name as every table shows it (``oracle-context (privileged)``)."""
    privileged = method in PRIVILEGED_METHODS or method.removeprefix("ppo+") in PRIVILEGED_METHODS
    return f"{method} (privileged)" if privileged else method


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


def planner_budget(cfg: Mapping[str, Any]) -> tuple:
    """Hashable planner budget of a run config dict: the planner section minus ``NOT_BUDGET`` fields, plus the
    evaluation protocol (``eval.settings``, ``eval.episode_length`` resolved to steps)."""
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


def load_runs(source: Path | str | Iterable[Path | str], max_env_steps: int | None = None) -> list[Run]:
    """Run directories (with at least one metrics line) under a folder (any depth), or the given run directories.
    A sweep variant's run is a row named after the variant (``domino-N2`` of an N sweep, even where N = 2 is its
    preset's default), unless its config is another preset's plain run of its method (``C.preset_of``: a preset
    that names the variant came later): then it is that method's row at that preset.

    ``max_env_steps``: every run cut to the iterations that end at or before that many env steps collected (the
    reference rows collect none), so rows of different lengths are scored at one budget. A cut run is the run
    with that many iterations (the loop's number of iterations changes nothing else it does): its ``config``
    says so, and a longer sweep variant cut to a preset's length is that preset's plain run (with ``eval.every``
    > 1, scored at its last evaluated iteration within the budget, where the shorter run would have evaluated its
    last). A run with no evaluated iteration (within the budget) is left out."""
    dirs = run_dirs(source) if isinstance(source, (str, Path)) else [Path(d) for d in source]
    runs = []
    for run in dirs:
        records = read_metrics(run)
        if max_env_steps is not None:
            records = [r for r in records if (r.get("env_steps") or 0) <= max_env_steps]
        if not any(evaluated(r) for r in records) or not (run / "config.yaml").exists():
            continue
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        if max_env_steps is not None and cfg.get("kind") != "ppo" and len(records) < int(cfg.get("iterations", 0)):
            cfg = {**cfg, "iterations": len(records)}
        method, preset = cfg["method"], str(cfg.get("preset", ""))
        if (run / "variant.yaml").exists():  # a sweep config's variant (sweep.Variant): a row of its own ...
            same = _plain_preset(cfg)
            if same is None or same == preset:
                method = str((yaml.safe_load((run / "variant.yaml").read_text()) or {}).get("name") or method)
            else:  # ... unless it is another preset's plain run of its method (a preset that names it came later)
                preset = same
        runs.append(Run(run, cfg["env"], method, preset, int(cfg.get("seed", 0)), planner_budget(cfg), records, cfg))
    return sorted(runs, key=lambda r: (r.env, r.method, r.seed, str(r.path)))


def scored_records(runs: list[Run]) -> tuple[int, list[int]]:
    """(the iteration a row's seeds are scored at, each run's index of the record scored there). The iteration:
    the last one every run evaluated (``eval.every`` 1: the last iteration every seed reached); where they share
    none (other schedules or lengths), the earliest of their last evaluations, each run then scored at its last
    evaluation at or before it (else its first)."""
    done = [[i for i, r in enumerate(run.records) if evaluated(r)] for run in runs]
    common = set.intersection(*map(set, done))
    it = max(common) if common else min(d[-1] for d in done)
    return it, [max((i for i in d if i <= it), default=d[0]) for d in done]


def as_runs(runs: Path | Run | Iterable[Path | Run]) -> list[Run]:
    """Run records for run directories (read from disk) or the records themselves (as loaded, cuts kept)."""
    items = [runs] if isinstance(runs, (Path, Run)) else list(runs)
    out = []
    for r in items:
        loaded = [r] if isinstance(r, Run) else load_runs([r])
        if not loaded:
            raise FileNotFoundError(f"{str(r)!r} is not a run directory with metrics")
        out += loaded
    return out


def _plain_preset(cfg: Mapping[str, Any]) -> str | None:
    """``C.preset_of`` for a config.yaml mapping (None where this install cannot read it)."""
    try:
        return C.preset_of(C.from_dict(cfg))
    except Exception:  # noqa: BLE001 - an unknown env or an older key: keep the variant's own row
        return None


def _curves(runs: list[Run], key: str) -> np.ndarray:
    """[seeds, iterations] of ``key`` (``None`` or missing, e.g. an iteration not evaluated -> NaN), cut to the
    iterations every run has."""
    series = [[r.get(key) for r in run.records] for run in runs]
    n = min(len(s) for s in series)
    return np.asarray([[np.nan if v is None else v for v in s[:n]] for s in series], dtype=float)


def _last_values(last: list[dict], key: str, sub: str | None = None) -> list[float]:
    """``key`` (``record[key][sub]`` for a mapping) of every run's last metrics line (``last``) that has it."""
    out = []
    for record in last:
        v = record.get(key)
        if isinstance(v, Mapping):
            v = v.get(sub) if sub is not None else None
        if isinstance(v, (int, float)) and np.isfinite(v):
            out.append(float(v))
    return out
