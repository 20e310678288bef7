"""The markdown tables of ``domino report``: the normalised-score summary and per-setting table of a group,
returns per iteration, paired differences, learning vs budget, the loop's instruments, what the contexts encode
(``domino visualize``) and the cost per step."""

from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

from domino.experiments.report.runs import BASELINE_METHODS, Run, _curves, _last_values
from domino.experiments.report.stats import BOOTSTRAP_REPS, _mean_std, claim_verdict, paired_interval
from domino.methods import METHODS
from domino.runs import VISUALIZE_JSON


def _pm(ms: tuple[float, float] | None) -> str:
    return "–" if ms is None or not np.isfinite(ms[0]) else f"{ms[0]:.1f} ± {ms[1]:.1f}"


def _ci(est: tuple[float, float, float] | None, runs: int = 2) -> str:
    """``0.42 [0.17, 0.67]``; with one run the bootstrap interval is degenerate: ``0.42 (1 seed)``."""
    if est is None:
        return "–"
    return f"{est[0]:.2f} (1 seed)" if runs < 2 else f"{est[0]:.2f} [{est[1]:.2f}, {est[2]:.2f}]"


def _best_ceiling(b: Mapping[str, Any] | None) -> bool:
    """True for an oracle row whose ceiling is the best seed per setting (``normalised_scores(ceiling="best")``)."""
    return b is not None and b.get("ceiling") == "best"


def scores_markdown(group: Mapping[str, Any], iqm_first: bool = False) -> str:
    """The summary table (oracle and random on top) and the per-setting table of one (env, budget) group.
    ``iqm_first``: the test IQM column before the test normalised mean (the demo leads with the robust statistic).
    An oracle row with the best-of-seeds ceiling is labelled so, with its seed mean beside the ceiling."""
    base, methods = group["baselines"], group["methods"]
    stats = ["test normalised mean [95% CI]", "test IQM [95% CI]"]
    order = (lambda a, b: (b, a)) if iqm_first else (lambda a, b: (a, b))  # noqa: E731
    lines = [f"Planner budget: {group['budget_text']}.\n",
             "| method | seeds | iteration | test return | " + " | ".join(order(*stats)) + " "
             "| train return | train normalised mean [95% CI] |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for agent, value in (("oracle", "1 (def.)"), ("random", "0 (def.)")):
        b = base[agent]
        if b is not None and _best_ceiling(b):
            n_o = len(b["seeds"])
            lines.append(f"| oracle ceiling: best of {n_o} seed{'s' if n_o > 1 else ''} per setting | {n_o} | – "
                         f"| {b['test_ceiling']:.1f} (seed mean {_pm(b['test_return'])}) | {value} | {value} "
                         f"| {_pm(b['train_return'])} | {value} |")
        elif b is not None:
            lines.append(f"| {agent} | {len(b['seeds'])} | – | {_pm(b['test_return'])} | {value} | {value} "
                         f"| {_pm(b['train_return'])} | {value} |")
    for e in methods.values():
        n = len(e["seeds"])
        lines.append(f"| {e['label']} | {n} | {e['iteration']} | {_pm(e['test_return'])} "
                     f"| " + " | ".join(order(_ci(e['test_norm_mean'], n), _ci(e['test_iqm'], n)))
                     + f" | {_pm(e['train_return'])} | {_ci(e['train_norm_mean'], n)} |")
    lines.append("")
    if group["normalised"] and methods:
        n_by = sum(e["train_mode"] == "by setting" for e in methods.values())
        n_mixed = sum(e["train_mode"] == "by setting + means" for e in methods.values())
        train_how = ("per train setting (`train_return_by_setting`) where the oracle and random rows have every "
                     "setting of the run, else with the split means" if n_by or n_mixed else
                     "with the oracle/random split means (train settings are random draws)")
        ref = ("with the best oracle seed per setting (the ceiling) and the random seed mean at this budget"
               if _best_ceiling(base["oracle"]) else "with the oracle/random seed means at this budget")
        lines.append("Returns: mean ± std over seeds. Normalised score per test setting s: (R_s − R_random,s) / "
                     f"(R_oracle,s − R_random,s) {ref}; per run the mean over "
                     "settings. IQM: 25 % trimmed mean over all (run, setting) scores. [95% CI]: stratified bootstrap "
                     f"(seeds resampled within each setting, {BOOTSTRAP_REPS} resamples, percentile; Agarwal et al. 2021, "
                     f"rliable); with one seed there is nothing to resample and no interval is given. Train: the train-split return normalised {train_how}.\n")
    lines += [f"Note: {n}\n" for n in group["notes"]]
    # per-setting table
    settings = sorted({s for b in base.values() if b for s in b["test_by_setting"]}
                      | {s for e in methods.values() for s in e["test_by_setting"]})
    cols = [a for a in BASELINE_METHODS if base[a] is not None]
    if settings and (cols or methods):
        lines.append("Test return per setting (mean ± std over seeds" + ("; normalised score in brackets" if group["normalised"] else "") + "):\n")
        heads = [f"oracle best of {len(base[a]['seeds'])} (seed mean ± std)" if _best_ceiling(base[a]) else a for a in cols]
        lines.append("| setting | " + " | ".join(heads + [e["label"] for e in methods.values()]) + " |")
        lines.append("|---|" + "---:|" * (len(cols) + len(methods)))
        for s in settings:
            cells = [("–" if s not in base[a]["test_by_setting"] else
                      f"{base[a]['test_by_setting'][s]:.1f} ({base[a]['test_by_setting_mean'][s]:.1f} ± "
                      f"{base[a]['test_by_setting_std'][s]:.1f})" if _best_ceiling(base[a]) else
                      f"{base[a]['test_by_setting'][s]:.1f} ± {base[a]['test_by_setting_std'][s]:.1f}") for a in cols]
            for e in methods.values():
                cell = _pm(e["test_by_setting"].get(s))
                if s in e["test_score_by_setting"]:
                    cell += f" ({e['test_score_by_setting'][s][0]:.2f})"
                cells.append(cell)
            lines.append(f"| {s} | " + " | ".join(cells) + " |")
        mean_cells = [f"{base[a]['test_ceiling']:.1f} ({_pm(base[a]['test_return'])})" if _best_ceiling(base[a])
                      else _pm(base[a]["test_return"]) for a in cols]
        mean_cells += [_pm(e["test_return"]) + (f" ({e['test_norm_mean'][0]:.2f})" if e["test_norm_mean"] else "")
                       for e in methods.values()]
        lines.append("| **mean** | " + " | ".join(mean_cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _iteration_table(group: Mapping[str, Any]) -> list[str]:
    """Per-iteration test return of the learned methods (baselines have one iteration: they are the lines), each row
    over the iterations all its seeds have (a row with fewer ends early); the PPO rows in a table of their own
    (their iterations are evaluations, every ``eval.every_steps`` env steps)."""
    md: list[str] = []
    for ppo in (False, True):
        methods = {e["label"]: e["members"] for e in group["methods"].values() if e.get("ppo") == ppo}
        if not methods:
            continue
        curves = {label: _curves(runs, "test_return") for label, runs in methods.items()}
        n_it = max(y.shape[1] for y in curves.values())
        head = ("PPO test-split return (mean ± std over seeds) per evaluation (every `eval.every_steps` env steps):\n"
                if ppo else "Test-split return (mean ± std over seeds) per iteration:\n")
        md += [("\n" if md else "") + head,
               "| method | seeds | " + " | ".join(str(i) for i in range(n_it)) + " |",
               "|---|---:|" + "---:|" * n_it]
        for label, y in curves.items():
            cells = [f"{a:.1f} ± {s:.1f}" if np.isfinite(a) else "–"  # –: an iteration not evaluated (eval.every)
                     for a, s in zip(y.mean(0), y.std(0))] + [""] * (n_it - y.shape[1])
            md.append(f"| {label} | {len(methods[label])} | " + " | ".join(cells) + " |")
        if ppo:
            continue
        errs = []
        for label, runs in methods.items():
            v = _curves(runs, "pred_error_test")[:, -1]
            errs.append(f"{label} {np.nanmean(v):.4g}" if np.isfinite(v).any() else f"{label} n/a")
        md.append("\nOne-step prediction error on test-split episodes (mean over seeds), each row's last iteration: "
                  + ", ".join(errs))
    return md

CONTEXT_BASE = "vanilla"  # the context-free row the paired differences are taken against


def _paired(ea: Mapping[str, Any], eb: Mapping[str, Any]) -> tuple[list[float], list[float] | None] | None:
    """Same-seed differences a − b of the last-iteration test return and normalised test score (None where
    unnormalised), over the seeds both rows have; None with fewer than 2 such seeds or different iterations."""
    common = sorted(set(ea["seeds"]) & set(eb["seeds"]))
    if len(common) < 2 or ea["iteration"] != eb["iteration"]:  # e.g. unfinished runs: not comparable
        return None
    ia, ib = ([e["seeds"].index(s) for s in common] for e in (ea, eb))
    d_ret = [ea["test_returns"][i] - eb["test_returns"][j] for i, j in zip(ia, ib)]
    d_norm = ([float(np.mean(ea["test_scores"][i]) - np.mean(eb["test_scores"][j])) for i, j in zip(ia, ib)]
              if ea["test_scores"] is not None and eb["test_scores"] is not None else None)
    return d_ret, d_norm


def _paired_table(group: Mapping[str, Any]) -> list[str]:
    """Same-seed differences of the last-iteration test return (and normalised test score) between model-based
    rows: every other method minus vanilla, and DOMINO minus every other context method; mean ± std over the
    seeds both rows have."""
    rows = {e["label"]: e for e in group["methods"].values() if not e["ppo"]}
    pairs = [(a, CONTEXT_BASE) for a in rows if a != CONTEXT_BASE and CONTEXT_BASE in rows]
    pairs += [("domino", b) for b in rows if "domino" in rows and b not in ("domino", CONTEXT_BASE)]
    lines = []
    for a, b in pairs:
        if (diffs := _paired(rows[a], rows[b])) is None:
            continue
        d_ret, d_norm = diffs
        norm = "–" if d_norm is None else "{:.2f} ± {:.2f}".format(*_mean_std(d_norm))
        interval = "–" if d_norm is None else _interval_text(paired_interval(d_norm))
        ahead = f"{sum(d > 0 for d in d_ret)}/{len(d_ret)}"  # by return; by normalised score where there is one
        ahead = ahead if d_norm is None else f"{sum(d > 0 for d in d_norm)}/{len(d_norm)} / {ahead}"
        lines.append(f"| {a} − {b} | {len(d_ret)} | {_pm(_mean_std(d_ret))} | {norm} | {interval} | {ahead} |")
    if not lines:
        return []
    return ["\nPaired differences at the last iteration (same seed; mean ± std over the seeds both rows have; the "
            "interval: the mean normalised difference's 95 % Student-t interval):\n",
            "| pair | seeds | test return | test normalised mean | normalised: mean [95 % t interval] "
            "| seeds with a > b: normalised / return |",
            "|---|---:|---:|---:|---:|---:|", *lines]


def _cost_table(group: Mapping[str, Any]) -> list[str]:
    """Per model-based row: mean over seeds of ``run_cost`` (the entry's ``costs``)."""
    keys = ("planning", "env_and_rest", "model_update", "evaluation", "wall")
    lines = []
    for e in group["methods"].values():
        costs = e["costs"]
        if not costs:
            continue
        mean = {k: float(np.mean([c[k] for c in costs])) for k in (*keys, "wall_min")}
        per_step = [c["model_update_ms_per_grad_step"] for c in costs if c["model_update_ms_per_grad_step"] is not None]
        lines.append(f"| {e['label']} | {len(costs)} | " + " | ".join(f"{mean[k]:.1f}" for k in keys)
                     + f" | {mean['wall_min']:.1f} | " + (f"{np.mean(per_step):.0f}" if per_step else "–") + " |")
    if not lines:
        return []
    return ["\nCost per collected env step (ms, mean over seeds; planning = `plan_s` (older runs: ≈ `plan_ms_per_step` × "
            "episode length per batch of envs); the rest of collecting = env stepping, encoder, bookkeeping; timings depend on the CPU "
            "and on what else runs):\n",
            "| method | seeds | planning (collect) | env + rest | model update | evaluation | wall | wall per run (min) "
            "| model update per gradient step (ms) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|", *lines]


def _normalised_curve_table(group: Mapping[str, Any]) -> list[str]:
    """Learning vs budget: per model-based row, the train-split normalised mean and the test-split normalised IQM
    (mean over seeds, point estimates) after each iteration, columns labelled by the env steps collected."""
    if not group["normalised"]:
        return []
    lines, steps = [], None
    fmt = lambda v: "–" if v is None else f"{v:.2f}"  # noqa: E731
    for e in group["methods"].values():
        if e["ppo"]:
            continue
        n = len(e["seeds"])
        cells = [f"{fmt(c['train_norm_mean'])} / {fmt(c['test_iqm'])}" + (f" ({c['seeds']})" if c["seeds"] < n else "")
                 if c["seeds"] else "–" for c in e["curve"]]  # over the seeds that evaluated it (unfinished runs: fewer)
        row_steps = [c["env_steps"] for c in e["curve"]]
        steps = row_steps if steps is None or len(row_steps) > len(steps) else steps
        lines.append((e["label"], n, cells))
    if not lines:
        return []
    width = max(len(c) for _, _, c in lines)
    head = ["\nLearning vs budget: train-split normalised mean / test-split normalised IQM (point estimates over "
            "seeds) after each iteration, by env steps collected; (n): only n of the row's seeds have reached that "
            "iteration; –: not evaluated there (`eval.every`):\n",
            "| method | seeds | " + " | ".join(f"{s:,}" for s in steps[:width]) + " |",
            "|---|---:|" + "---:|" * width]
    return head + [f"| {label} | {n} | " + " | ".join(c + [""] * (width - len(c))) + " |" for label, n, c in lines]


def _instrument_table(group: Mapping[str, Any]) -> list[str]:
    """Per model-based row, the loop's instruments at the last iteration (mean over the seeds that have them):
    the planning model's imagined H-step return of the executed actions beside the real one on the data it
    collected and on the test episodes, the k-step error on the reward's dims, the fresh-data NLL before
    training, gradient steps and epochs of the last model update (``domino.training.instruments``)."""
    lines = []
    for e in group["methods"].values():
        if e["ppo"]:
            continue
        h = group["budget"].get("horizon")
        last = [r.records[-1] for r in e["members"]]  # the iteration scored
        cells = [_last_values(last, "plan_imagined_return"), _last_values(last, "plan_real_return"),
                 _last_values(last, "test_plan_imagined_return"), _last_values(last, "test_plan_real_return"),
                 _last_values(last, "kstep_mse_reward_dims", "1"), _last_values(last, "kstep_mse_reward_dims", str(h)),
                 _last_values(last, "fresh_nll"), _last_values(last, "grad_steps"), _last_values(last, "epochs_run"),
                 _last_values(last, "test_context_within_share"), _last_values(last, "test_head_switch_rate")]
        if not any(cells[:7]):
            continue
        fmt = lambda v, d: f"{np.mean(v):.{d}f}" if v else "–"  # noqa: E731
        lines.append(f"| {e['label']} | {len(e['members'])} | {h} | " + " | ".join(
            [fmt(c, 2) for c in cells[:4]] + [f"{np.mean(c):.3g}" if c else "–" for c in cells[4:7]]
            + [fmt(c, 0) for c in cells[7:9]] + [fmt(c, 2) for c in cells[9:]]) + " |")
    if not lines:
        return []
    return ["\nInstruments at the last iteration (mean over seeds): the planning model's imagined return of the executed "
            "actions over the planning horizon H beside the real return of the same steps (collected data: the model "
            "that planned it; test: after training), the k-step MSE on the reward's observation dims along the "
            "collected trajectories, the one-step NLL of the new data before training on it, the last model "
            "update's gradient steps and epochs, and on the test episodes the context's within-episode share of its "
            "variance (0: constant per episode, as the confounders are; 1: it tells settings apart no better than "
            "the time in an episode) and how often the adaptive head changes between plans 10 steps apart:\n",
            "| method | seeds | H | imagined (collect) | real (collect) | imagined (test) | real (test) | MSE k=1 "
            "(reward dims) | MSE k=H (reward dims) | fresh NLL | grad steps | epochs | context within | head switch |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|", *lines]


def _visualized(run: Run) -> dict[str, Any] | None:
    """``domino visualize``'s numbers for a run (its default ``--out``) if they are of the run's iteration as
    scored (a run cut to fewer iterations was visualised at another), else None."""
    try:
        found = json.loads((run.path / VISUALIZE_JSON).read_text())
    except (OSError, ValueError):
        return None
    return found if found.get("iteration") == run.records[-1].get("iteration", len(run.records) - 1) else None


def _context_table(group: Mapping[str, Any]) -> list[str]:
    """Per row with ``domino visualize`` output in its runs: what the contexts encode (mean over those runs): the
    DCI disentanglement and completeness of the contexts c_i, and the whole context's probe R² per confounder."""
    lines, confounders = [], None
    for e in group["methods"].values():
        found = [v for v in map(_visualized, e["members"]) if v is not None]
        if not found:
            continue
        confounders = confounders or found[0]["probe"]["confounders"]
        whole = [dict(zip(v["probe"]["confounders"], v["probe"]["r2"][-1])) for v in found]
        r2 = [np.mean([w[c] for w in whole if w.get(c) is not None] or [np.nan]) for c in confounders]
        score = lambda key: np.mean([v["score"][key] for v in found])  # noqa: E731
        iterations = sorted({v["iteration"] for v in found})
        lines.append(f"| {e['label']} | {len(found)} | {', '.join(map(str, iterations))} | {found[0]['policy']} | "
                     f"{score('disentanglement'):.2f} | {score('completeness'):.2f} | "
                     + " | ".join(f"{x:.2f}" for x in r2) + " |")
    if not lines:
        return []
    return ["\nWhat the contexts encode (`domino visualize RUN`, mean over the runs that have it): DCI "
            "disentanglement and completeness of the contexts c_i from their probe R² (Eastwood & Williams 2018), "
            "and the whole context's probe R² per confounder (ridge on held-out episodes; 1 = decoded exactly):\n",
            "| method | runs | iteration | policy | disentanglement | completeness | "
            + " | ".join(f"R² {c}" for c in confounders) + " |",
            "|---|---:|---|---|---:|---:|" + "---:|" * len(confounders), *lines]


def group_tables(group: Mapping[str, Any]) -> list[str]:
    """The tables of a group with methods after its summary: test return per iteration, paired differences,
    learning vs budget, instruments, what the contexts encode and cost per env step."""
    return [*_iteration_table(group), *_paired_table(group), *_normalised_curve_table(group),
            *_instrument_table(group), *_context_table(group), *_cost_table(group)]


SUITE_ORDER = (CONTEXT_BASE, "cadm", "tmcl", "ria", "mino", "domino")  # the paper's table: baselines, then DOMINO
CLAIM = ("domino", "tmcl")  # the paper's claim on each env: DOMINO >= T-MCL on unseen confounders


def _interval_text(interval: tuple[float, float, float]) -> str:
    """``-0.40 [-1.39, +0.59]``: a mean paired difference and its 95 % Student-t interval (``paired_interval``)."""
    m, lo, hi = interval
    return f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]"


def _claim_text(rows: Mapping[str, Mapping[str, Any]], a: str, b: str) -> str:
    """``a ≥ b`` in paired seeds (the mean same-seed difference of the normalised test score and its 95 % t
    interval, ``claim_verdict``): reproduced, not reproduced or not established, with the difference; "not
    measured" without both rows on 2+ common seeds at the same iteration."""
    diffs = _paired(rows[a], rows[b]) if a in rows and b in rows else None
    if diffs is None or diffs[1] is None:
        return "not measured"
    d = diffs[1]
    interval = paired_interval(d)
    return f"{claim_verdict(*interval[1:])} ({_interval_text(interval)}, {sum(x > 0 for x in d)}/{len(d)} seeds ahead)"


def _contexts_text(rows: Mapping[str, Mapping[str, Any]]) -> str:
    """Every learned context method ≥ vanilla in paired seeds (normalised test score; ``claim_verdict`` of each
    method's 95 % t interval): "yes" when every one is measured and reproduced, else the methods below vanilla
    ("no: ..."), those the seeds cannot tell ("not established: ...") and those not measured."""
    others = [m for m, e in rows.items() if m != CONTEXT_BASE and not e["privileged"] and not e["peer"]]
    measured = {m: d[1] for m in others if CONTEXT_BASE in rows
                and (d := _paired(rows[m], rows[CONTEXT_BASE])) is not None and d[1] is not None}
    if not measured:
        return "not measured"
    intervals = {m: paired_interval(d) for m, d in measured.items()}
    verdicts = {m: claim_verdict(*iv[1:]) for m, iv in intervals.items()}
    below = [f"{m} {_interval_text(intervals[m])}" for m, v in verdicts.items() if v == "not reproduced"]
    open_ = [f"{m} {_interval_text(intervals[m])}" for m, v in verdicts.items() if v == "not established"]
    unmeasured = sorted(set(others) - set(measured))
    if not below and not open_:
        return f"yes ({len(measured)} of {len(others)} methods measured" + (
            f"; not measured: {', '.join(unmeasured)})" if unmeasured else ")")
    parts = ([f"no: {', '.join(below)}"] if below else []) + ([f"not established: {', '.join(open_)}"] if open_ else [])
    return "; ".join(parts + ([f"not measured: {', '.join(unmeasured)}"] if unmeasured else []))


def _suite_cell(e: Mapping[str, Any]) -> str:
    """``402.6 ± 36.1 / 0.62 [0.45, 0.85] (2, 10k)``; one seed: ``182.5 / 0.14 (1, 20k)``: seeds and the env steps
    of the iteration scored (the last one every seed reached)."""
    n, est = len(e["seeds"]), e["test_iqm"]
    iqm_text = "–" if est is None else f"{est[0]:.2f}" + (f" [{est[1]:.2f}, {est[2]:.2f}]" if n > 1 else "")
    ret = _pm(e["test_return"]) if n > 1 else f"{e['test_return'][0]:.1f}"
    steps = e["curve"][min(e["iteration"], len(e["curve"]) - 1)]["env_steps"]
    return f"{ret} / {iqm_text} ({n}, {f'{steps / 1000:g}k' if steps >= 1000 else steps})"


def _suite_column(method: str, entry: Mapping[str, Any]) -> bool:
    """Whether a row is a column of the suite table: a model-based method of ``METHODS`` or the peer, not PPO and
    not a sweep variant (those rows are named after the variant)."""
    return not entry["ppo"] and (method in METHODS or entry["peer"])


def suite_markdown(scores: Mapping[str, list[Mapping[str, Any]]]) -> str:
    """The suite table, shaped like the paper's model-based table: one row per (env, planner budget) with oracle
    and random rows, one column per model-based method (test return ± std over seeds / test-split normalised IQM
    [95% CI] (seeds)), and the plain statements: DOMINO ≥ T-MCL and contexts ≥ vanilla in paired seeds."""
    rows = [(env, g) for env, groups in scores.items() for g in groups
            if g["normalised"] and any(_suite_column(m, e) for m, e in g["methods"].items())]
    if not rows:
        return ""
    entry_of = {m: e for _, g in rows for m, e in g["methods"].items() if _suite_column(m, e)}
    methods = sorted(entry_of, key=lambda m: (entry_of[m]["privileged"], entry_of[m]["peer"],
                                              SUITE_ORDER.index(m) if m in SUITE_ORDER else len(SUITE_ORDER), m))
    labels = {m: e["label"] for m, e in entry_of.items()}
    lines = ["## The suite: every env's test split at its planner budget\n",
             "Per cell: test return (mean ± std over seeds) / test-split normalised IQM [95% CI] (seeds, env steps of the "
             "iteration scored: the last every seed reached); 0 = random, "
             "1 = the oracle at the same planner budget. Statements from paired seeds (same-seed differences of the "
             "normalised test score, last iteration): reproduced when the 95 % Student-t interval of the mean "
             "difference lies at or above 0, not reproduced when it lies below, not established when it holds 0. "
             "Sweep variants (a method with changed settings, e.g. a budget lever) are not columns: they are in "
             "each env's section.\n",
             "| env | presets | " + " | ".join(labels[m] for m in methods) + " | DOMINO ≥ T-MCL | contexts ≥ vanilla |",
             "|---|---|" + "---:|" * len(methods) + "---|---|"]
    for env, g in rows:
        entries = {m: e for m, e in g["methods"].items() if _suite_column(m, e)}
        presets = sorted({p for e in entries.values() for p in e["presets"] if p})
        cells = ["–" if m not in entries else _suite_cell(entries[m]) for m in methods]
        lines.append(f"| {g['alias']} | {', '.join(presets)} | " + " | ".join(cells)
                     + f" | {_claim_text(entries, *CLAIM)} | {_contexts_text(entries)} |")
    return "\n".join(lines) + "\n"

