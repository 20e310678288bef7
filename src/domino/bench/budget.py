"""The planning budget curve: return vs model evaluations per env step, CEM vs iCEM, on the TRUE dynamics.

For each env and each planner in ``planners`` the :class:`~domino.planning.oracle.OracleAgent` (the
planner on the env's own dynamics: the ceiling a learned model could reach at that budget) plays one
episode per setting, all settings in one batch (the same reset seeds for every planner). The
settings are the test split's low/high corners plus the train split's all-low and all-high corners
(``settings="corners+train"``, every env's default: 6 episodes), or only the test split's all-low and
all-high corners (``"diagonal"``, the ``quick`` HalfCheetah). HalfCheetah's episodes are 60 steps
(Pendulum's and CartPole's 200): its MuJoCo rollouts cost ~14 µs per candidate step on an idle core
here (5 to 7 times that on a loaded machine), so the paper's 30,000 evaluations per step are ~0.4 s
per env step. The uniform random agent plays ``random_episodes`` episodes per setting for the floor.

* **Evaluations per env step** (per env) = candidate sequences scored per control step × horizon:
  CEM population × iterations; iCEM Σ_i N_i plus the M shifted elites re-scored at iteration 0
  (``domino.planning.search.evaluations_per_step``). A learned model multiplies this by its
  rollouts per candidate (``particles`` for TS-∞, E for ``mean`` / ``average`` propagation).
* **Normalised score** = (R − R_rand) / (R_paper − R_rand) on the env's mean return over its
  settings, R_paper the paper's CEM (200 × 30 × 5, 50 elites: 30,000 evaluations per step) in the
  same run (or, where that row is absent, the CEM row with the most evaluations; the JSON says which).

With ``run_dir`` the same planners also drive the :class:`~domino.planning.agent.MPCAgent` on that
run's trained world model (last checkpoint; the run's particles, head selection and propagation), on
the run's env and the same settings, normalised by the same oracle reference and random floor.
Several run directories (e.g. the seeds of one method) give one row each, labelled with the run's
seed, and ``model_summary``: per (method, planner) the mean ± std of the normalised score over them.
One episode per setting: rows within a few percent of each other are not distinguishable.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch

from domino import config as C
from domino.envs.registry import env_class  # importing domino.envs registers the envs for gym.make
from domino.planning import OracleAgent, RandomAgent
from domino.planning.agent import PlannerConfig
from domino.planning.cem import CEMConfig
from domino.planning.search import evaluations_per_step
from domino.runs import RunDirError, load_checkpoint, load_run_config
from domino.training.build import make_agent, make_trainer
from domino.training.rollout import RolloutStats, evaluation_settings, rollout
from domino.utils import atomic_write_bytes, atomic_write_text, figure_png

OUT = "runs/bench/budget"  # the default output folder (``quick``: runs/bench/budget-quick)
PAPER = {"kind": "cem", "population": 200, "horizon": 30, "iterations": 5, "elites": 50}

# (steps per episode, settings) per env
ENVS: dict[str, tuple[int, str]] = {
    "domino/Pendulum-m-l-v0": (200, "corners+train"),
    "domino/CartPoleSwingUp-f-l-v0": (200, "corners+train"),
    "domino/HalfCheetah-m-d-v0": (60, "corners+train"),
}

PLANNERS: list[dict[str, Any]] = [
    {"kind": "cem", "population": 64, "horizon": 15, "iterations": 3, "elites": 8},  # the fast preset
    {"kind": "cem", "population": 64, "horizon": 30, "iterations": 3, "elites": 8},
    {"kind": "cem", "population": 128, "horizon": 30, "iterations": 3, "elites": 16},
    dict(PAPER),
    {"kind": "icem", "population": 20, "horizon": 30, "iterations": 3, "elites": 5, "noise_beta": 1.0},
    {"kind": "icem", "population": 64, "horizon": 15, "iterations": 3, "elites": 8, "noise_beta": 0.25},  # recommended
    {"kind": "icem", "population": 64, "horizon": 15, "iterations": 3, "elites": 8, "noise_beta": 1.0},
    {"kind": "icem", "population": 40, "horizon": 30, "iterations": 3, "elites": 10, "noise_beta": 1.0},
    {"kind": "icem", "population": 40, "horizon": 30, "iterations": 3, "elites": 10},  # the paper's sizes, default β 2
]

QUICK_ENVS: dict[str, tuple[int, str]] = {
    "domino/Pendulum-m-l-v0": (50, "corners+train"),
    "domino/CartPoleSwingUp-f-l-v0": (50, "corners+train"),
    "domino/HalfCheetah-m-d-v0": (10, "diagonal"),
}
QUICK_PLANNERS = [PLANNERS[0], PLANNERS[5], dict(PAPER)]


def env_budget(env_id: str, quick: bool = False) -> tuple[int, str]:
    """(episode steps, settings mode) of ``env_id`` in the curve; (200, corners+train) for an env not in it."""
    return (QUICK_ENVS if quick else ENVS).get(env_id, (200, "corners+train"))


def planner_config(spec: dict[str, Any], base: Any = None) -> Any:
    """A planner config from ``spec`` (CEMConfig fields) over ``base`` (a CEMConfig, or a PlannerConfig whose
    optimiser it replaces; default CEMConfig())."""
    base = base if base is not None else CEMConfig()
    if isinstance(base, PlannerConfig):
        return dataclasses.replace(base, optimizer=dataclasses.replace(base.optimizer, **spec))
    return dataclasses.replace(base, **spec)


def label(cfg: Any) -> str:
    """E.g. ``cem 200×30×5 K50`` or ``icem 40×30×3 K10 β2``."""
    text = f"{cfg.kind} {cfg.population}×{cfg.horizon}×{cfg.iterations} K{cfg.elites}"
    if cfg.kind == "icem":
        text += f" β{cfg.noise_beta:g}"
        if cfg.population_decay != 1.25 or cfg.keep_elites != 0.3:
            text += f" γ{cfg.population_decay:g} ξ{cfg.keep_elites:g}"
    if cfg.execute != "auto":
        text += f" exec-{cfg.execute}"
    return text


def settings_of(env_id: str, mode: str) -> list[tuple[str, dict[str, float]]]:
    """(split, pinned confounders) per episode: ``corners+train``, ``corners`` or ``diagonal``."""
    space = env_class(env_id).space
    if mode in ("corners", "corners+train"):
        out = [("test", s) for s in evaluation_settings(env_id, "test", "corners")]
    elif mode == "diagonal":
        test = space.resolve("test")
        out = [("test", {n: min(v) for n, v in test.items()}), ("test", {n: max(v) for n, v in test.items()})]
    else:
        raise ValueError(f"unknown settings mode {mode!r}; valid: corners+train, corners, diagonal")
    if mode == "corners+train":
        train = space.resolve("train")
        out += [("train", {n: min(v) for n, v in train.items()}), ("train", {n: max(v) for n, v in train.items()})]
    return out


def _key(split: str, setting: dict[str, float]) -> str:
    return f"{split}:" + ",".join(f"{k}={v:g}" for k, v in setting.items())


def _make_envs(env_id: str, settings: list[tuple[str, dict]], steps: int) -> list:
    return [gym.make(env_id, split=split, max_episode_steps=steps, fixed=s) for split, s in settings]


def _play(envs: list, agent: Any, steps: int, seeds: Sequence[int]) -> tuple[list[float], float, float]:
    """(returns per env, wall s, planning ms per control step of the batch)."""
    stats = RolloutStats()
    t0 = time.perf_counter()
    eps = rollout(envs, agent, steps, list(seeds), stats)
    return [float(ep.rew.sum()) for ep in eps], time.perf_counter() - t0, stats.plan_ms_per_step


def _seeds(n: int, offset: int = 0) -> list[int]:
    return [10_000 + 97 * offset + i for i in range(n)]


def _normalise(rows: list[dict], rand_mean: float) -> tuple[float | None, str | None]:
    ref = next((r for r in rows if r["agent"] == "oracle" and r["is_paper"]), None)
    if ref is None:
        cems = [r for r in rows if r["agent"] == "oracle" and r["kind"] == "cem"]
        ref = max(cems, key=lambda r: r["evaluations_per_step"], default=None)
    if ref is None or ref["mean_return"] == rand_mean:
        return None, None
    return ref["mean_return"], ref["label"]


def run(
    quick: bool = False,
    envs: dict[str, tuple[int, str]] | None = None,
    planners: Sequence[dict[str, Any]] | None = None,
    run_dir: str | Path | Sequence[str | Path] | None = None,
    model_planners: Sequence[dict[str, Any]] | None = None,
    random_episodes: int = 3,
    threads: int = 2,
    seed: int = 0,
    out: str | Path | None = OUT,
    log: Callable[[str], None] | None = print,
) -> dict:
    """The budget curve (see the module doc); writes budget.json / budget.md / budget.png into ``out``
    (None: nothing written). ``run_dir`` (one run directory or several) adds the learned models' rows on each
    run's env, at ``model_planners`` (default: ``planners``; the paper's budget with 20 particles is slow on a CPU)."""
    if quick and out is not None and str(out) == OUT:
        out = OUT + "-quick"  # a smoke check never overwrites the full curve
    envs = dict(envs if envs is not None else (QUICK_ENVS if quick else ENVS))
    planners = list(planners if planners is not None else (QUICK_PLANNERS if quick else PLANNERS))
    say = log or (lambda m: None)
    old_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    t_all = time.perf_counter()
    run_dirs = [] if run_dir is None else [run_dir] if isinstance(run_dir, (str, Path)) else list(run_dir)
    models = [_load_run(d) for d in run_dirs]
    for model in models:
        envs.setdefault(model["cfg"].env, env_budget(model["cfg"].env, quick))
    result: dict[str, Any] = {"envs": {}, "threads": threads, "seed": seed, "random_episodes": random_episodes,
                              "paper": PAPER, "run_dir": [str(d) for d in run_dirs] if len(run_dirs) > 1
                              else (str(run_dirs[0]) if run_dirs else None)}
    try:
        for env_id, (steps, mode) in envs.items():
            settings = settings_of(env_id, mode)
            keys = [_key(sp, s) for sp, s in settings]
            env_list = _make_envs(env_id, settings, steps)
            entry = _random_floor(env_list, keys, steps, random_episodes, seed)
            say(f"{env_id}: {len(keys)} settings x {steps} steps, random {entry['random_mean']:.1f}")
            entry["rows"] += _oracle_rows(env_list, keys, steps, planners, seed, threads, say)
            for model, model_dir in zip(models, run_dirs):
                if model["cfg"].env == env_id:
                    entry["rows"] += _model_rows(model, model_dir, len(models) > 1, env_list, keys, steps,
                                                 model_planners if model_planners is not None else planners, seed, say)
            for env in env_list:
                env.close()
            _normalise_entry(entry)
            result["envs"][env_id] = entry
    finally:
        torch.set_num_threads(old_threads)
    result["wall_s"] = time.perf_counter() - t_all
    result["out"] = None if out is None else str(out)
    if out is not None:
        write(result, out)
    return result


def _random_floor(env_list: list, keys: list[str], steps: int, random_episodes: int, seed: int) -> dict:
    """An env's entry with the uniform random agent's floor: ``random_episodes`` episodes per setting."""
    act_dim = int(env_list[0].action_space.shape[0])
    rand = []
    for r in range(random_episodes):
        ret, _, _ = _play(env_list, RandomAgent(act_dim, len(env_list), seed=seed + r), steps,
                          _seeds(len(env_list), r + 1))
        rand.append(ret)
    rand_by = dict(zip(keys, np.mean(rand, axis=0).tolist()))
    return {"steps": steps, "settings": keys, "random_by_setting": rand_by,
            "random_mean": float(np.mean(list(rand_by.values()))), "rows": []}


def _oracle_rows(env_list: list, keys: list[str], steps: int, planners: Sequence[dict[str, Any]], seed: int,
                 threads: int, say: Callable[[str], None]) -> list[dict]:
    """One row per planner: the planner on the env's own dynamics (``OracleAgent``)."""
    rows = []
    for spec in planners:
        cfg = planner_config(spec)
        agent = OracleAgent(env_list, cfg, seed=seed, threads=threads)
        try:
            ret, wall, plan_ms = _play(env_list, agent, steps, _seeds(len(env_list)))
        finally:
            agent.close()
        rows.append(_row("oracle", cfg, 1, ret, keys, wall, plan_ms, steps, spec == PAPER))
        say(f"  oracle {label(cfg):28s} {rows[-1]['evaluations_per_step']:>7} evals/step "
            f"return {np.mean(ret):9.1f}  ({wall:.0f} s)")
    return rows


def _model_rows(model: dict, model_dir: str | Path, several: bool, env_list: list, keys: list[str], steps: int,
                planners: Sequence[dict[str, Any]], seed: int, say: Callable[[str], None]) -> list[dict]:
    """One row per planner: the planner driving the MPC agent on a run's trained world model (``several``: the
    row's name carries the run's seed)."""
    rows = []
    name = f"model:{model['cfg'].method}" + (f" s{model['cfg'].seed}" if several else "")
    for spec in planners:
        cfg = dataclasses.replace(model["cfg"], planner=planner_config(spec, model["cfg"].planner))
        agent = model["make_agent"](cfg, len(env_list), seed, env_list)
        ret, wall, plan_ms = _play(env_list, agent, steps, _seeds(len(env_list)))
        row = _row(name, cfg.planner.optimizer, agent.evaluations_per_candidate_step,
                   ret, keys, wall, plan_ms, steps, spec == PAPER)
        row.update(method=model["cfg"].method, run_dir=str(model_dir), run_seed=model["cfg"].seed)
        rows.append(row)
        say(f"  {row['agent']} {label(cfg.planner.optimizer):28s} {row['evaluations_per_step']:>7} evals/step "
            f"return {np.mean(ret):9.1f}  ({wall:.0f} s)")
    return rows


def _normalise_entry(entry: dict) -> None:
    """The entry's reference (the paper's CEM row, else the CEM row with the most evaluations), every row's
    normalised score and the per-(method, planner) summary over run seeds."""
    ref, ref_label = _normalise(entry["rows"], entry["random_mean"])
    entry["reference"], entry["reference_label"] = ref, ref_label
    for row in entry["rows"]:
        row["normalised"] = (None if ref is None else
                             (row["mean_return"] - entry["random_mean"]) / (ref - entry["random_mean"]))
    entry["model_summary"] = model_summary(entry["rows"])


def _row(agent: str, cfg: Any, per_candidate: int, ret: list[float], keys: list[str], wall: float, plan_ms: float,
         steps: int, is_paper: bool) -> dict:
    sequences = evaluations_per_step(cfg)
    return {
        "agent": agent, "label": label(cfg), "kind": cfg.kind, "population": cfg.population, "horizon": cfg.horizon,
        "iterations": cfg.iterations, "elites": cfg.elites, "noise_beta": cfg.noise_beta,
        "population_decay": cfg.population_decay, "keep_elites": cfg.keep_elites, "execute": cfg.execute,
        "sequences_per_step": sequences, "rollouts_per_candidate": per_candidate,
        "evaluations_per_step": sequences * cfg.horizon * per_candidate,
        "return_by_setting": dict(zip(keys, ret)), "mean_return": float(np.mean(ret)),
        "wall_s": wall, "ms_per_env_step": 1e3 * wall / (steps * len(ret)), "plan_ms_per_step": plan_ms,
        "is_paper": bool(is_paper),
    }


def model_summary(rows: Sequence[dict]) -> list[dict]:
    """Per (method, planner label) of the learned-model rows: mean ± std (ddof 1) of the normalised score over runs."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if "method" in r and r["normalised"] is not None:
            groups.setdefault((r["method"], r["label"]), []).append(r)
    out = []
    for (method, lab), rs in groups.items():
        v = np.array([r["normalised"] for r in rs], dtype=np.float64)
        out.append({"method": method, "label": lab, "kind": rs[0]["kind"], "horizon": rs[0]["horizon"],
                    "population": rs[0]["population"], "iterations": rs[0]["iterations"],
                    "noise_beta": rs[0]["noise_beta"], "is_paper": rs[0]["is_paper"],
                    "evaluations_per_step": rs[0]["evaluations_per_step"], "runs": len(rs),
                    "normalised_mean": float(v.mean()), "normalised_std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
                    "seeds": [r["run_seed"] for r in rs]})
    return sorted(out, key=lambda m: (m["method"], m["evaluations_per_step"]))


def _load_run(run_dir: str | Path) -> dict:
    cfg = load_run_config(Path(run_dir))
    if C.is_baseline(cfg.method):
        raise RunDirError(f"{str(run_dir)!r} is a {cfg.method} baseline: it has no learned model")
    ckpt = load_checkpoint(Path(run_dir))
    if ckpt is None:
        raise RunDirError(f"{str(run_dir)!r} has no checkpoint yet (no completed iteration)")
    trainer = make_trainer(cfg)
    trainer.load_state_dict(ckpt["trainer"])
    return {"cfg": cfg, "iteration": ckpt["iteration"],
            "make_agent": lambda c, n, s, envs: make_agent(c, trainer, n, s, envs=envs)}


def format_table(result: dict) -> str:
    """Markdown: one row per (env, agent, planner), sorted by evaluations per step."""
    lines = ["| env | agent | planner | evals / env step | mean return | normalised | ms / env step |",
             "|---|---|---|---:|---:|---:|---:|"]
    for env_id, e in result["envs"].items():
        name = env_id.removeprefix("domino/").removesuffix("-v0")
        lines.append(f"| {name} | random | – | 0 | {e['random_mean']:.1f} | 0 | – |")
        for r in sorted(e["rows"], key=lambda r: (r["agent"], r["evaluations_per_step"])):
            norm = "–" if r["normalised"] is None else f"{r['normalised']:.2f}"
            mark = " (paper)" if r["is_paper"] else ""
            lines.append(f"| {name} | {r['agent']} | {r['label']}{mark} | {r['evaluations_per_step']:,} | "
                         f"{r['mean_return']:.1f} | {norm} | {r['ms_per_env_step']:.1f} |")
        for m in e.get("model_summary", []):
            if m["runs"] > 1:
                mark = " (paper)" if m["is_paper"] else ""
                lines.append(f"| {name} | model:{m['method']}, mean over {m['runs']} runs (seeds "
                             f"{','.join(map(str, m['seeds']))}) | {m['label']}{mark} | {m['evaluations_per_step']:,} | – | "
                             f"{m['normalised_mean']:.2f} ± {m['normalised_std']:.2f} | – |")
    notes = [f"{env_id.removeprefix('domino/')}: {e['steps']} steps × {len(e['settings'])} settings, normalised by "
             f"{e['reference_label']} (R {e['reference']:.1f}) and random (R {e['random_mean']:.1f})"
             if e["reference"] is not None else f"{env_id}: no CEM reference row" for env_id, e in result["envs"].items()]
    return "\n".join(lines + [""] + notes + [f"wall time {result['wall_s']:.0f} s, {result['threads']} threads"])


def plot(result: dict, path: str | Path) -> None:
    """Normalised score vs evaluations per env step (log x), one panel per env, one line per (agent, kind,
    horizon); each point is labelled population×iterations (and β for iCEM)."""
    import matplotlib  # heavy, and only the figure needs it: imported here

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullLocator

    n = len(result["envs"])
    fig, axes = plt.subplots(1, n, figsize=(5.0 * n, 3.9), squeeze=False)
    for ax, (env_id, e) in zip(axes[0], result["envs"].items()):
        groups: dict[tuple[str, str, int], list[dict]] = {}
        summary = [m for m in e.get("model_summary", []) if m["runs"] > 1]
        for r in e["rows"]:
            if not (summary and "method" in r):  # several runs: their mean ± std below, not one line per run
                groups.setdefault((r["agent"], r["kind"], r["horizon"]), []).append(r)
        mean_groups: dict[tuple[str, str, int], list[dict]] = {}
        for m in summary:  # model_summary is sorted by evaluations per step within each method
            mean_groups.setdefault((m["method"], m["kind"], m["horizon"]), []).append(m)
        for (method, kind, horizon), ms in sorted(mean_groups.items()):
            ax.errorbar([x["evaluations_per_step"] for x in ms], [x["normalised_mean"] for x in ms],
                        yerr=[x["normalised_std"] for x in ms], fmt="o-" if kind == "icem" else "s--", capsize=2,
                        alpha=0.8, label=f"model:{method} {kind} H{horizon} (mean ± std, {ms[0]['runs']} runs)")
        for (agent, kind, horizon), rows in sorted(groups.items()):
            rows = sorted(rows, key=lambda r: r["evaluations_per_step"])
            y = [r["normalised"] if r["normalised"] is not None else np.nan for r in rows]
            x = [r["evaluations_per_step"] for r in rows]
            ax.plot(x, y, ("o-" if kind == "icem" else "s--") if horizon >= 30 else ("o:" if kind == "icem" else "s:"),
                    label=f"{agent} {kind} H{horizon}")
            for r, xi, yi in zip(rows, x, y):
                text = f"{r['population']}×{r['iterations']}" + (f" β{r['noise_beta']:g}" if kind == "icem" else "")
                ax.annotate(text + (" paper" if r["is_paper"] else ""), (xi, yi), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
        ax.axvline(PAPER["population"] * PAPER["iterations"] * PAPER["horizon"] / 10, color="grey", lw=0.8, ls=":")
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.set_xscale("log")
        ticks = [t for t in (300, 1000, 3000, 10_000, 30_000, 100_000, 300_000, 1_000_000)]
        ax.xaxis.set_major_locator(FixedLocator(ticks))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xticklabels([f"{t:,}" for t in ticks], fontsize=7)
        xs = [r["evaluations_per_step"] for r in e["rows"]] or [1000]
        ax.set_xlim(min(xs) / 1.5, max(xs) * 1.5)
        ax.set_title(f"{env_id.removeprefix('domino/').removesuffix('-v0')} ({e['steps']} steps × "
                     f"{len(e['settings'])} settings)", fontsize=9)
        ax.set_xlabel("model evaluations per env step (dotted: 1/10 of the paper's CEM)", fontsize=8)
        ax.set_ylabel("(R − R_rand) / (R_paper − R_rand)", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_write_bytes(path, figure_png(fig))


def write(result: dict, out: str | Path) -> None:
    """budget.json, budget.md and budget.png into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "budget.json", json.dumps(result, indent=2))
    atomic_write_text(out / "budget.md", format_table(result) + "\n")
    plot(result, out / "budget.png")
