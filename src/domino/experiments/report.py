"""Tables and learning-curve plots read from run directories."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Mapping

import numpy as np

from domino.training.loop import read_metrics

CURVES = (("test_return", "test return (unseen confounders)"), ("train_return", "train-split return"),
          ("pred_error_test", "one-step prediction error (test split)"))


def find_runs(root: Path) -> dict[tuple[str, str], list[Path]]:
    """Run directories under ``root`` (any depth) grouped by (env, method), each list sorted by seed."""
    import yaml

    groups: dict[tuple[str, str], list[tuple[int, Path]]] = defaultdict(list)
    for cfg_path in sorted(Path(root).rglob("config.yaml")):
        run = cfg_path.parent
        if not read_metrics(run):
            continue
        cfg = yaml.safe_load(cfg_path.read_text())
        groups[(cfg["env"], cfg["method"])].append((cfg["seed"], run))
    return {k: [p for _, p in sorted(v)] for k, v in sorted(groups.items())}


def _curves(runs: list[Path], key: str) -> np.ndarray:
    """[seeds, iterations] of ``key``, cut to the iterations every run has."""
    series = [[r[key] for r in read_metrics(d)] for d in runs]
    n = min(len(s) for s in series)
    return np.asarray([s[:n] for s in series], dtype=float)


def plot_learning_curves(runs: Mapping[str, Path | list[Path]], out_png: Path, title: str = "") -> Path:
    """One panel per curve (test return, train return, test prediction error) vs iteration; mean ± std over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, len(CURVES), figsize=(5 * len(CURVES), 3.6))
    for label, dirs in runs.items():
        dirs = [dirs] if isinstance(dirs, Path) else list(dirs)
        for ax, (key, name) in zip(axes, CURVES):
            y = _curves(dirs, key)
            its = np.arange(y.shape[1])
            mean = y.mean(0)
            line, = ax.plot(its, mean, marker="o", label=f"{label} (n={len(dirs)})" if len(dirs) > 1 else label)
            if len(dirs) > 1:
                ax.fill_between(its, mean - y.std(0), mean + y.std(0), color=line.get_color(), alpha=0.2)
            ax.set_title(name, fontsize=10)
            ax.set_xlabel("iteration")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            if key == "pred_error_test":
                ax.set_yscale("log")
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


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


def report(root: Path, out: Path | None = None) -> str:
    """``results.md`` (per-iteration test return, mean ± std over seeds; last-iteration returns per setting)
    and one learning-curve PNG per env, written to ``out`` (default: ``root``); returns the markdown."""
    groups = find_runs(root)
    if not groups:
        raise FileNotFoundError(f"no run directories with metrics under {str(root)!r}")
    out = Path(out or root)
    md = [f"# Results under `{root}`\n"]
    for env in sorted({e for e, _ in groups}):
        methods = {m: groups[(e, m)] for e, m in groups if e == env}
        n_it = min(_curves(d, "test_return").shape[1] for d in methods.values())
        md.append(f"## {env}\n\nTest-split return (mean ± std over seeds) per iteration:\n")
        md.append("| method | seeds | " + " | ".join(str(i) for i in range(n_it)) + " |")
        md.append("|---|---:|" + "---:|" * n_it)
        for m, dirs in methods.items():
            y = _curves(dirs, "test_return")[:, :n_it]
            md.append(f"| {m} | {len(dirs)} | " + " | ".join(f"{a:.1f} ± {s:.1f}" for a, s in zip(y.mean(0), y.std(0))) + " |")
        md.append("\nOne-step prediction error on test-split episodes (mean over seeds), last iteration: "
                  + ", ".join(f"{m} {_curves(d, 'pred_error_test')[:, n_it - 1].mean():.4g}" for m, d in methods.items()))
        settings = sorted({s for d in methods.values() for s in read_metrics(d[0])[n_it - 1]["test_return_by_setting"]})
        md.append(f"\nTest return per setting at iteration {n_it - 1} (mean ± std over seeds):\n")
        md.append("| setting | " + " | ".join(methods) + " |")
        md.append("|---|" + "---:|" * len(methods))
        for s in settings:
            cells = []
            for dirs in methods.values():
                v = np.asarray([read_metrics(d)[n_it - 1]["test_return_by_setting"].get(s, np.nan) for d in dirs])
                cells.append(f"{v.mean():.1f} ± {v.std():.1f}")
            md.append(f"| {s} | " + " | ".join(cells) + " |")
        png = plot_learning_curves(methods, out / f"{env.replace('/', '_')}_learning_curves.png", title=env)
        md.append(f"\n![learning curves]({png.name})\n")
    text = "\n".join(md) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    return text
