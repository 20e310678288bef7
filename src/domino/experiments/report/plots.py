"""The figures of ``domino report``: learning curves (oracle and random as dashed lines) and the one-step
prediction error per iteration. matplotlib is imported where a figure is drawn (a heavy import the tables do
not need)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from domino.experiments.report.runs import Run, _curves, as_runs
from domino.utils import atomic_write_bytes, figure_png

CURVES = (("test_return", "test return (unseen confounders)"), ("train_return", "train-split return"),
          ("pred_error_test", "one-step prediction error (test split)"))


def baseline_lines(group: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Dashed reference lines for ``plot_learning_curves``: {"oracle (n=2)": {"test_return": seed mean, ...}}."""
    return {a + (f" (n={len(b['seeds'])})" if len(b["seeds"]) > 1 else ""):
            {"test_return": b["test_return"][0], "train_return": b["train_return"][0]}
            for a, b in group["baselines"].items() if b is not None}


def plot_learning_curves(runs: Mapping[str, Path | Run | list[Path | Run]], out_png: Path, title: str = "",
                         baselines: Mapping[str, Mapping[str, float]] | None = None,
                         curves: tuple = CURVES) -> Path:
    """One panel per curve (test return, train return, test prediction error) vs iteration; mean ± std over seeds.
    ``runs``: per label, run directories or the loaded runs (``report.Run``, as scored: cuts kept).
    ``baselines`` ({label: {"test_return": v, "train_return": v}}) are drawn as dashed horizontal lines;
    ``curves``: a subset of ``CURVES`` (PPO runs: the returns only)."""
    import matplotlib  # heavy, and only the figures need it: imported here

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import LogLocator, MaxNLocator, StrMethodFormatter

    runs = {label: as_runs(v) for label, v in runs.items()}
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.8))
    first = next(iter(runs.values()), [])
    length = dict(first[0].budget).get("eval.episode_length") if first else None
    ylabels = {"test_return": f"return per {length}-step episode" if length else "return per episode",
               "train_return": f"return per {length}-step episode" if length else "return per episode",
               "pred_error_test": "MSE of s_t+1, raw observation units²"}
    steps_of_it = None
    for label, dirs in runs.items():
        steps = _curves(dirs, "env_steps").mean(0)  # env steps collected after each iteration
        steps_of_it = steps if steps_of_it is None or len(steps) > len(steps_of_it) else steps_of_it
        for ax, (key, name) in zip(axes, curves):
            y = _curves(dirs, key)
            done = np.isfinite(y).all(0)  # the iterations evaluated (eval.every > 1 leaves gaps): joined
            mean, std = y.mean(0)[done], y.std(0)[done]
            line, = ax.plot(steps[done], mean, marker="o", label=f"{label} (n={len(dirs)})" if len(dirs) > 1 else label)
            if len(dirs) > 1:
                ax.fill_between(steps[done], mean - std, mean + std, color=line.get_color(), alpha=0.2)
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
    presets = sorted({r.preset for v in runs.values() for r in v} - {""})
    seeds = max((len(v) for v in runs.values()), default=0)
    context = f"preset {', '.join(presets)}, {seeds} seed{'s' if seeds != 1 else ''}" if presets else ""
    if title or context:
        fig.suptitle(" — ".join(x for x in (title, context) if x), fontsize=11)
    fig.tight_layout()
    atomic_write_bytes(out_png, figure_png(fig))
    return out_png


def plot_pred_error(runs: Mapping[str, Path | Run | list[Path | Run]], out_png: Path, title: str = "") -> Path | None:
    """Appendix E.1's figure: the one-step prediction error on the test-split evaluation episodes
    (``pred_error_test``, raw observation units²) per iteration, one line per method, mean ± std over seeds
    (shaded), log y. None (nothing written) when no run has the metric (reference agents only)."""
    import matplotlib  # heavy, and only the figures need it: imported here

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator, StrMethodFormatter

    curves = {}
    for label, dirs in runs.items():
        dirs = as_runs(dirs)
        y = _curves(dirs, "pred_error_test")
        if np.isfinite(y).any():
            curves[label] = (len(dirs), y)
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6.2, 4.0))
    for label, (n, y) in curves.items():
        done = np.isfinite(y).any(0)  # the iterations evaluated (eval.every > 1 leaves gaps)
        its, y = np.arange(y.shape[1])[done], y[:, done]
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
    atomic_write_bytes(out_png, figure_png(fig))
    return out_png


def group_figures(group: Mapping[str, Any], stem: Path, env: str) -> list[str]:
    """The figures of a group with methods (``<stem>_learning_curves.png``, ``<stem>_ppo_learning_curves.png``,
    ``<stem>_pred_error.png``) and the markdown lines that show them."""
    md: list[str] = []
    methods = {e["label"]: e["members"] for e in group["methods"].values() if not e["ppo"]}
    ppo_methods = {e["label"]: e["members"] for e in group["methods"].values() if e["ppo"]}
    if methods:
        png = plot_learning_curves(methods, Path(f"{stem}_learning_curves.png"), title=env,
                                   baselines=baseline_lines(group))
        md.append(f"\n![learning curves]({png.name})\n")
    if ppo_methods:  # env steps of PPO (~1e5) and of the model-based loop (~1e3-1e4) apart: a figure of their own
        png = plot_learning_curves(ppo_methods, Path(f"{stem}_ppo_learning_curves.png"), title=f"{env}, PPO",
                                   baselines=baseline_lines(group), curves=CURVES[:2])
        md.append(f"\n![PPO learning curves]({png.name})\n")
    if not methods:
        return md
    err_png = plot_pred_error(methods, Path(f"{stem}_pred_error.png"), title=env)
    if err_png is not None:
        md.append("One-step prediction error on the test-split evaluation episodes per iteration (appendix E.1; "
                  "`pred_error_test`, mean ± std over seeds, log scale):\n")
        md.append(f"![prediction error]({err_png.name})\n")
    return md
