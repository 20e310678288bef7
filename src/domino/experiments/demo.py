"""`domino demo`: train DOMINO and a baseline side by side (one process and one thread each), run the oracle
(several seeds) and random reference agents at the same planner budget, then print and write the normalised-score
table: a headline that leads with the test IQM and the train-split score, and says why wherever a score is above 1.

The oracle row is a ceiling: per test setting the best of the oracle's seeds (``normalised_scores(ceiling="best")``),
because one oracle seed can fail a setting (the `demo` preset's CEM oracle scored -1340 on mass 0.5 / length 1.5,
below both learned agents, so that setting scored 3.99 and carried the mean to 1.18)."""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Any, Mapping

from domino import config as C
from domino.envs import env_info
from domino.experiments.baseline import run_baseline
from domino.experiments.report import baseline_lines, normalised_scores, plot_learning_curves, scores_markdown
from domino.runs import read_metrics, run_name
from domino.training.loop import train

REFERENCE_AGENTS = ("oracle", "random")
DEMO_PRESET = "demo-learn"  # the best measured small-budget configuration (preset `learn`, 4 iterations)
ORACLE_SEEDS = 3  # oracle seeds of the ceiling (the best of them per setting)
CEILING = "best"


def _run_one(args: tuple[dict, str]) -> str:
    cfg_dict, run_dir = args
    cfg = C.from_dict(cfg_dict)
    if cfg.method in REFERENCE_AGENTS:
        run_baseline(cfg, run_dir, progress=False, log=lambda m: None)
    else:
        train(cfg, run_dir, progress=False, log=lambda m: None)
    return run_dir



def _above_one_notes(group: Mapping[str, Any]) -> list[str]:
    """Why a score is above 1: every (method, test setting) whose normalised score exceeds 1, with the return
    against the oracle ceiling; a normalised mean above 1 is named with the settings that carry it. Three decimals:
    a score of 1.004 is above 1 although the table prints 1.00."""
    oracle = group["baselines"]["oracle"]
    notes = []
    if oracle is None:
        return notes
    n_o = len(oracle["seeds"])
    ceiling = (f"the best of the oracle's {n_o} seed{'s' if n_o > 1 else ''} there" if oracle.get("ceiling") == "best"
               else "the oracle's seed mean there")
    for e in group["methods"].values():
        over = [(s, sc[0]) for s, sc in e["test_score_by_setting"].items() if sc[0] > 1]
        parts = [f"{s} {sc:.3f} (return {e['test_by_setting'][s][0]:.1f} vs {oracle['test_by_setting'][s]:.1f}, "
                 f"{e['test_by_setting'][s][0] - oracle['test_by_setting'][s]:+.1f})" for s, sc in over]
        mean = e["test_norm_mean"]
        if mean is not None and mean[0] > 1:
            notes.append(f"{e['label']}'s test normalised mean {mean[0]:.3f} is above 1 because it beat {ceiling} on: "
                         + "; ".join(parts) + ".")
        elif parts:
            notes.append(f"{e['label']} scores above 1 where it beat {ceiling}: " + "; ".join(parts) + ".")
        train = e["train_norm_mean"]
        if train is not None and train[0] > 1:
            notes.append(f"{e['label']}'s train-split normalised mean {train[0]:.3f} is above 1: it beat the oracle on "
                         f"the run's train settings (drawn per seed, so only the oracle seed {e['seeds'][0]} has them).")
    return notes


def demo_headline(group: Mapping[str, Any]) -> str:
    """The lines above the demo's table: the test IQM first (robust to one setting's outlier), then the train-split
    score, then the test normalised mean; any score above 1 with a note saying where and by how much."""
    methods = list(group["methods"].values())
    if not group["normalised"] or not methods:
        return ""
    oracle = group["baselines"]["oracle"]

    def cells(key: str) -> str:
        return ", ".join(f"{e['label']} " + ("–" if e[key] is None else f"{e[key][0]:.2f}") for e in methods)

    n_set = max(len(e["settings"]) for e in methods)
    n_o = len(oracle["seeds"])
    ref = (f"the oracle's ceiling = the best of its {n_o} seed{'s' if n_o > 1 else ''} per setting"
           if oracle.get("ceiling") == "best" else "the oracle's seed mean")
    lines = [f"Headline (normalised: 0 = random, 1 = {ref}; iteration {methods[0]['iteration']}, "
             f"{len(methods[0]['seeds'])} seed{'s' if len(methods[0]['seeds']) > 1 else ''} per method):\n",
             f"- test IQM over the {n_set} test settings (the robust statistic): {cells('test_iqm')}",
             f"- train-split normalised mean: {cells('train_norm_mean')}",
             f"- test normalised mean: {cells('test_norm_mean')}"]
    notes = _above_one_notes(group)
    lines += ([""] + [f"Note: {n}" for n in notes]) if notes else []
    return "\n".join(lines) + "\n"


def demo_markdown(runs: dict[str, Path], title: str, plot: str | None = None, ceiling: str = CEILING) -> str:
    """Markdown of the demo's runs: per group the headline (``demo_headline``), then the summary table with the
    oracle ceiling and random rows (normalised scores, the IQM column first) and the test return per setting, from
    exactly these run directories. ``ceiling``: as for ``normalised_scores`` (the demo: the best oracle seed)."""
    groups = normalised_scores(list(runs.values()), ceiling=ceiling)
    md = [f"# {title}\n"]
    for env, env_groups in groups.items():
        for group in env_groups:
            headline = demo_headline(group)
            if headline:
                md.append(headline)
            md.append(scores_markdown(group, iqm_first=True))
    if plot:
        md.append(f"![learning curves]({plot})\n")
    return "\n".join(md)


def run_demo(out: Path, env: str, methods: list[str], preset: str = DEMO_PRESET, seed: int = 0,
             oracle_seeds: int = ORACLE_SEEDS) -> dict[str, Path]:
    """Train ``methods`` on ``env`` in parallel processes, then the oracle (seeds ``seed`` .. ``seed +
    oracle_seeds - 1``) and random agents; print the headline and the table with the oracle ceiling (best seed per
    setting) and random rows and normalised scores, write it to ``<out>/<alias>/results.md`` and the PNG curves.
    Returns the run directories by name: the methods, ``oracle`` (seed ``seed``), ``oracle-s<k>``, ``random``."""
    from rich.console import Console

    console = Console()
    if oracle_seeds < 1:
        raise C.ConfigError(f"oracle_seeds must be >= 1, got {oracle_seeds}")
    extra = [s for s in range(seed + 1, seed + oracle_seeds)]
    for s in extra:
        C.check_seed(s, "the oracle's seeds")
    agents = {m: (m, seed) for m in methods}  # name -> (method, seed); learned methods first: they start first
    agents.update({"oracle": ("oracle", seed), **{f"oracle-s{s}": ("oracle", s) for s in extra}, "random": ("random", seed)})
    configs = {k: C.build_config(env, m, preset, s) for k, (m, s) in agents.items()}  # validate everything first
    alias = env_info(env).alias
    runs = {k: Path(out) / run_name(alias, m, preset, s) for k, (m, s) in agents.items()}
    iterations = {k: (1 if m in REFERENCE_AGENTS else configs[k].iterations) for k, (m, _) in agents.items()}
    console.print(f"demo: {', '.join(methods)} on {env_info(env).id}, preset {preset!r}, seed {seed}, then the "
                  f"oracle ({oracle_seeds} seed{'s' if oracle_seeds > 1 else ''}: the ceiling is the best of them per "
                  f"setting) and random agents at the same planner budget; {len(methods)} processes x 1 "
                  f"thread; run directories under {out}/{alias}/", soft_wrap=True)
    _run_all(console, [(C.to_dict(configs[m]), str(runs[m])) for m in agents], runs, iterations, len(methods))
    _write_results(console, out, alias, methods, runs, configs, preset, seed, oracle_seeds)
    return runs


def _status_table(runs: dict[str, Path], iterations: dict[str, int]):
    """The live table: per run, the iterations done and its last metrics line."""
    from rich.table import Table

    def fmt(r: dict | None, key: str, spec: str) -> str:
        return "-" if r is None or r.get(key) is None else format(r[key], spec)

    table = Table("method", "iterations done", "test return", "train return", "pred error (test)", "wall s")
    for m, d in runs.items():
        rec = read_metrics(d)
        r = rec[-1] if rec else None
        table.add_row(m, f"{len(rec)}/{iterations[m]}", fmt(r, "test_return", ".2f"), fmt(r, "train_return", ".2f"),
                      fmt(r, "pred_error_test", ".4g"), fmt(r, "wall_s", ".0f"))
    return table


def _log_new_lines(runs: dict[str, Path], iterations: dict[str, int], seen: dict[str, int]) -> None:
    """Without a terminal: one plain line per newly completed iteration (a log file can hold it)."""
    for m, d in runs.items():
        rec = read_metrics(d)
        for r in rec[seen[m]:]:
            error = "n/a" if r.get("pred_error_test") is None else f"{r['pred_error_test']:.4g}"
            print(f"demo: {m} iteration {r['iteration']} (of 0-{iterations[m] - 1}) done: test_return "
                  f"{r['test_return']:.2f}, train_return {r['train_return']:.2f}, pred_error_test {error}, "
                  f"{r['wall_s']:.0f} s", flush=True)
        seen[m] = len(rec)


def _run_all(console, tasks: list[tuple[dict, str]], runs: dict[str, Path], iterations: dict[str, int],
             processes: int) -> None:
    """Every run in a pool of ``processes`` (learned methods first), with a live status table."""
    from rich.live import Live

    seen = {m: 0 for m in runs}
    with mp.get_context("spawn").Pool(processes) as pool, Live(_status_table(runs, iterations), console=console,
                                                               refresh_per_second=1,
                                                               transient=not console.is_terminal) as live:
        pending = pool.map_async(_run_one, tasks, chunksize=1)
        while not pending.ready():
            time.sleep(2.0)
            live.update(_status_table(runs, iterations))
            if not console.is_terminal:
                _log_new_lines(runs, iterations, seen)
        pending.get()  # re-raise a worker's error
        live.update(_status_table(runs, iterations))
        if not console.is_terminal:
            _log_new_lines(runs, iterations, seen)


def _write_results(console, out: Path, alias: str, methods: list[str], runs: dict[str, Path], configs: dict,
                   preset: str, seed: int, oracle_seeds: int) -> None:
    """The curves, ``results.md`` and the printed headline and table."""
    learned = {m: runs[m] for m in methods}
    for m in methods:
        plot_learning_curves({m: runs[m]}, runs[m] / "learning_curves.png", title=f"{m} on {alias}")
    groups = normalised_scores(list(runs.values()), ceiling=CEILING)
    baselines = {k: v for g in groups.get(configs[methods[0]].env, []) if g["methods"] for k, v in baseline_lines(g).items()}
    comparison = plot_learning_curves(learned, Path(out) / alias / "learning_curves.png",
                                      title=f"{alias}: {', '.join(methods)}", baselines=baselines)
    text = demo_markdown(runs, f"{alias}: {', '.join(methods)} with oracle and random rows (preset {preset}, seed {seed})",
                         plot=comparison.name)
    results = Path(out) / alias / "results.md"
    results.write_text(text)
    planner = {"cem": "CEM", "icem": "iCEM"}.get(str(C.to_dict(configs["oracle"])["planner"].get("kind", "cem")), "CEM")
    seed_text = f"seed {seed}" if oracle_seeds == 1 else f"seeds {seed}-{seed + oracle_seeds - 1}"
    console.print(f"\nAfter the last iteration ({alias}, seed {seed}; oracle = {planner} on the true dynamics at the "
                  f"same planner budget, {seed_text}; random = uniform actions):\n")
    console.print(text, markup=False, highlight=False, soft_wrap=True)  # markdown lines stay whole
    console.print(f"table: {results}; learning curves: {comparison} (and learning_curves.png in each run directory)",
                  soft_wrap=True)
