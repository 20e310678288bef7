"""`domino demo`: train DOMINO and a baseline side by side (one process and one thread each), run the oracle and
random reference agents at the same planner budget, then print and write the normalised-score table."""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path

from domino import config as C
from domino.envs import env_info

REFERENCE_AGENTS = ("oracle", "random")


def _run_one(args: tuple[dict, str]) -> str:
    cfg_dict, run_dir = args
    cfg = C.from_dict(cfg_dict)
    if cfg.method in REFERENCE_AGENTS:
        from domino.experiments.baseline import run_baseline

        run_baseline(cfg, run_dir, progress=False, log=lambda m: None)
    else:
        from domino.training.loop import train

        train(cfg, run_dir, progress=False, log=lambda m: None)
    return run_dir



def demo_markdown(runs: dict[str, Path], title: str, plot: str | None = None) -> str:
    """Markdown of the demo's runs: the summary table with oracle and random rows (normalised scores) and the
    test return per setting, from exactly these run directories."""
    from domino.experiments.report import normalised_scores, scores_markdown

    groups = normalised_scores(list(runs.values()))
    md = [f"# {title}\n"]
    for env, env_groups in groups.items():
        for group in env_groups:
            md.append(scores_markdown(group))
    if plot:
        md.append(f"![learning curves]({plot})\n")
    return "\n".join(md)


def run_demo(out: Path, env: str, methods: list[str], preset: str = "demo", seed: int = 0) -> dict[str, Path]:
    """Train ``methods`` on ``env`` in parallel processes, then the oracle and random agents; print the table with
    the oracle/random rows and normalised scores, write it to ``<out>/<alias>/results.md`` and the PNG curves."""
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    from domino.experiments.report import baseline_lines, normalised_scores, plot_learning_curves
    from domino.runs import read_metrics

    console = Console()
    agents = list(methods) + [a for a in REFERENCE_AGENTS if a not in methods]
    configs = {m: C.build_config(env, m, preset, seed) for m in agents}  # validate everything before starting
    alias = env_info(env).alias
    runs = {m: Path(out) / alias / f"{m}-{preset}-s{seed}" for m in agents}
    iterations = {m: (1 if m in REFERENCE_AGENTS else cfg.iterations) for m, cfg in configs.items()}
    console.print(f"demo: {', '.join(methods)} on {env_info(env).id}, preset {preset!r}, seed {seed}, then the "
                  f"{' and '.join(REFERENCE_AGENTS)} agents at the same planner budget; {len(methods)} processes x 1 "
                  f"thread; run directories under {out}/{alias}/", soft_wrap=True)

    def fmt(r: dict | None, key: str, spec: str) -> str:
        return "-" if r is None or r.get(key) is None else format(r[key], spec)

    def status() -> Table:
        table = Table("method", "iterations done", "test return", "train return", "pred error (test)", "wall s")
        for m, d in runs.items():
            rec = read_metrics(d)
            r = rec[-1] if rec else None
            table.add_row(m, f"{len(rec)}/{iterations[m]}", fmt(r, "test_return", ".2f"), fmt(r, "train_return", ".2f"),
                          fmt(r, "pred_error_test", ".4g"), fmt(r, "wall_s", ".0f"))
        return table

    ctx = mp.get_context("spawn")
    tasks = [(C.to_dict(configs[m]), str(runs[m])) for m in agents]  # learned methods first: they start first
    seen = {m: 0 for m in runs}

    def log_new_lines() -> None:
        """Without a terminal: one plain line per newly completed iteration (a log file can hold it)."""
        for m, d in runs.items():
            rec = read_metrics(d)
            for r in rec[seen[m]:]:
                error = "n/a" if r.get("pred_error_test") is None else f"{r['pred_error_test']:.4g}"
                print(f"demo: {m} iteration {r['iteration']} (of 0-{iterations[m] - 1}) done: test_return "
                      f"{r['test_return']:.2f}, train_return {r['train_return']:.2f}, pred_error_test {error}, "
                      f"{r['wall_s']:.0f} s", flush=True)
            seen[m] = len(rec)

    with ctx.Pool(len(methods)) as pool, Live(status(), console=console, refresh_per_second=1,
                                              transient=not console.is_terminal) as live:
        pending = pool.map_async(_run_one, tasks, chunksize=1)
        while not pending.ready():
            time.sleep(2.0)
            live.update(status())
            if not console.is_terminal:
                log_new_lines()
        pending.get()  # re-raise a worker's error
        live.update(status())
        if not console.is_terminal:
            log_new_lines()
    learned = {m: runs[m] for m in methods}
    for m in methods:
        plot_learning_curves({m: runs[m]}, runs[m] / "learning_curves.png", title=f"{m} on {alias}")
    groups = normalised_scores(list(runs.values()))
    baselines = {k: v for g in groups.get(configs[methods[0]].env, []) if g["methods"] for k, v in baseline_lines(g).items()}
    comparison = plot_learning_curves(learned, Path(out) / alias / "learning_curves.png",
                                      title=f"{alias}: {', '.join(methods)}", baselines=baselines)
    text = demo_markdown(runs, f"{alias}: {', '.join(methods)} with oracle and random rows (preset {preset}, seed {seed})",
                         plot=comparison.name)
    results = Path(out) / alias / "results.md"
    results.write_text(text)
    console.print(f"\nAfter the last iteration ({alias}, seed {seed}; oracle = CEM on the true dynamics at the same "
                  f"planner budget, random = uniform actions):\n")
    console.print(text, markup=False, highlight=False, soft_wrap=True)  # markdown lines stay whole
    console.print(f"table: {results}; learning curves: {comparison} (and learning_curves.png in each run directory)",
                  soft_wrap=True)
    return runs
