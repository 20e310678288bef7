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

from pathlib import Path

from domino.experiments.report.plots import CURVES, baseline_lines, group_figures, plot_learning_curves, plot_pred_error
from domino.experiments.report.runs import (
    BASELINE_METHODS,
    ICEM_ONLY,
    NOT_BUDGET,
    PRIVILEGED_METHODS,
    Run,
    budget_text,
    eval_protocol,
    as_runs,
    load_runs,
    method_label,
    planner_budget,
)
from domino.experiments.report.scores import normalised_scores, run_cost
from domino.experiments.report.stats import (
    BOOTSTRAP_REPS,
    aggregate_iqm,
    aggregate_mean,
    claim_verdict,
    iqm,
    paired_interval,
    stratified_bootstrap_ci,
)
from domino.experiments.report.tables import CONTEXT_BASE, group_tables, scores_markdown, suite_markdown
from domino.runs import run_dirs

__all__ = [
    "BASELINE_METHODS", "BOOTSTRAP_REPS", "CONTEXT_BASE", "CURVES", "ICEM_ONLY", "NOT_BUDGET", "PRIVILEGED_METHODS",
    "Run", "aggregate_iqm", "aggregate_mean", "as_runs", "baseline_lines", "budget_text", "claim_verdict",
    "eval_protocol", "iqm", "load_runs", "method_label", "normalised_scores", "paired_interval", "planner_budget",
    "plot_learning_curves", "plot_pred_error", "report", "run_cost", "scores_markdown", "stratified_bootstrap_ci",
    "suite_markdown",
]


def report(root: Path | str | list[Path | str], out: Path | None = None, reps: int = BOOTSTRAP_REPS,
           max_env_steps: int | None = None) -> str:
    """``results.md`` and one learning-curve PNG per env (and planner budget), written to ``out`` (default: the
    first ``root``); returns the markdown. ``root``: a folder of run directories (any depth) or several, read as
    one (e.g. the results tree and its unfinished runs). Per env and budget: the normalised-score summary (oracle
    and random rows on top), test return per setting, test return per iteration (learned methods) and the curves
    (oracle and random as dashed lines). ``max_env_steps``: every run scored at its last iteration within that
    many env steps (``load_runs``)."""
    roots = [Path(r) for r in ([root] if isinstance(root, (str, Path)) else root)]
    out = Path(out or roots[0])
    # several roots: each run directory once, also where one root holds another
    source = roots[0] if len(roots) == 1 else list({d.resolve(): d for r in roots for d in run_dirs(r)}.values())
    scores = normalised_scores(source, reps=reps, max_env_steps=max_env_steps)
    md = [f"# Results under {', '.join(f'`{r}`' for r in roots)}\n"]
    if max_env_steps is not None:
        md.append(f"Every run scored at its last iteration within {max_env_steps:,} env steps collected (`domino report "
                  f"--at-steps {max_env_steps}`): a longer run cut there is the run of that many iterations.\n")
    if suite := suite_markdown(scores):
        md.append(suite)
    for env, groups in scores.items():
        md.append(f"## {env}\n")
        plotted = [g for g in groups if g["methods"]]
        for i, group in enumerate(groups):
            if len(groups) > 1:
                md.append(f"### Budget {i + 1}\n")
            md.append(scores_markdown(group))
            if not group["methods"]:
                continue
            md += group_tables(group)
            suffix = "" if len(plotted) <= 1 else f"_budget{i + 1}"
            md += group_figures(group, out / f"{env.replace('/', '_')}{suffix}", env)
    text = "\n".join(md) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text)
    return text
