"""Tables and learning-curve plots read from run directories."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

from domino.training.loop import read_metrics

CURVES = (("test_return", "test return (unseen confounders)"), ("train_return", "train-split return"),
          ("pred_error_test", "one-step prediction error (test split)"))


def plot_learning_curves(runs: Mapping[str, Path], out_png: Path, title: str = "") -> Path:
    """One panel per curve (test return, train return, test prediction error) vs iteration, a line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CURVES), figsize=(5 * len(CURVES), 3.6))
    for label, run_dir in runs.items():
        records = read_metrics(Path(run_dir))
        its = [r["iteration"] for r in records]
        for ax, (key, name) in zip(axes, CURVES):
            ax.plot(its, [r[key] for r in records], marker="o", label=label)
            ax.set_title(name, fontsize=10)
            ax.set_xlabel("iteration")
            if key == "pred_error_test":
                ax.set_yscale("log")
    axes[0].legend()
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
