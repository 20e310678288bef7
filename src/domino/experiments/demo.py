"""`domino demo`: train DOMINO and a baseline side by side (one process and one thread each), then report."""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path

from domino import config as C
from domino.envs import env_info


def _train_one(args: tuple[dict, str]) -> str:
    from domino.training.loop import train

    cfg_dict, run_dir = args
    train(C.from_dict(cfg_dict), run_dir, progress=False, log=lambda m: None)
    return run_dir


def run_demo(out: Path, env: str, methods: list[str], preset: str = "demo", seed: int = 0) -> dict[str, Path]:
    """Train ``methods`` on ``env`` in parallel processes, print the test-return table, write PNG curves."""
    from rich.console import Console
    from rich.live import Live
    from rich.table import Table

    from domino.experiments.report import plot_learning_curves, returns_table
    from domino.training.loop import read_metrics

    console = Console()
    configs = {m: C.build_config(env, m, preset, seed) for m in methods}  # validate everything before starting
    alias = env_info(env).alias
    runs = {m: Path(out) / alias / f"{m}-{preset}-s{seed}" for m in methods}
    iterations = next(iter(configs.values())).iterations
    console.print(f"demo: {', '.join(methods)} on {env_info(env).id}, preset {preset!r}, seed {seed}; "
                  f"{len(methods)} processes x 1 thread; run directories under {out}/{alias}/")

    def status() -> Table:
        table = Table("method", "iteration", "test return", "train return", "pred error (test)", "wall s")
        for m, d in runs.items():
            rec = read_metrics(d)
            r = rec[-1] if rec else None
            table.add_row(m, f"{len(rec)}/{iterations}", *(f"{r[k]:.2f}" if r else "-" for k in ("test_return", "train_return")),
                          f"{r['pred_error_test']:.4g}" if r else "-", f"{r['wall_s']:.0f}" if r else "-")
        return table

    ctx = mp.get_context("spawn")
    with ctx.Pool(len(methods)) as pool, Live(status(), console=console, refresh_per_second=1) as live:
        pending = pool.map_async(_train_one, [(C.to_dict(configs[m]), str(runs[m])) for m in methods])
        while not pending.ready():
            time.sleep(2.0)
            live.update(status())
        pending.get()  # re-raise a worker's error
        live.update(status())
    for m, d in runs.items():
        plot_learning_curves({m: d}, d / "learning_curves.png", title=f"{m} on {alias}")
    comparison = plot_learning_curves(runs, Path(out) / alias / "learning_curves.png", title=f"{alias}: {', '.join(methods)}")
    console.print(f"\nTest-split return per confounder setting after the last iteration ({alias}, seed {seed}):\n")
    console.print(returns_table(runs))
    console.print(f"learning curves: {comparison} (and learning_curves.png in each run directory)")
    return runs
