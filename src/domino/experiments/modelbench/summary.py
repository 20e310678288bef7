"""The outputs of ``domino modelbench``: the per-method summary over seeds, the markdown report, the figure
and ``modelbench.{json,md,png}``."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from domino.utils import atomic_write_bytes, atomic_write_text, figure_png, jsonable

ORACLE_METHOD = "oracle-context"
_GRAD_TERMS = ["pred", "backward", "nce", "nce_traj", "nce_cross", "ria_dist", "ria_relation"]  # column order


def _ms(values: Sequence[float | None]) -> tuple[float, float, int]:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if len(v) == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)


def summarise(results: list[dict], methods: Sequence[str], ks: Sequence[int]) -> dict[str, Any]:
    """Per method: mean / std over seeds of the headline numbers, per-setting one-step, probe matrices."""
    out: dict[str, Any] = {}
    for m in methods:
        rs = [r for r in results if r["method"] == m]
        if not rs:
            continue
        row: dict[str, Any] = {"seeds": [r["seed"] for r in rs]}
        row["one_step_test"] = _ms([r["test_mean"]["one_step"] for r in rs])
        row["x_zero_change_test"] = _ms([r["test_mean"]["x_zero_change"] for r in rs])
        row["nll_test"] = _ms([r["test_mean"]["nll"] for r in rs])
        for k in ks:
            row[f"kstep_{k}_test"] = _ms([r["test_mean"]["kstep"][str(k)] for r in rs])
        if rs[0]["train_settings"] is not None:
            row["one_step_train"] = _ms([r["train_settings"]["one_step"] for r in rs])
            row["x_zero_change_train"] = _ms([r["train_settings"]["x_zero_change"] for r in rs])
            for k in ks:
                row[f"kstep_{k}_train"] = _ms([r["train_settings"]["kstep"][str(k)] for r in rs])
        row["one_step_by_setting"] = {s: _ms([r["settings"][s]["one_step"] for r in rs]) for s in rs[0]["settings"]}
        probes = [r["probe"] for r in rs if r["probe"] is not None]
        if probes:
            row["probe_best_ci"] = _ms([p["r2_best_ci"] for p in probes]) if probes[0]["r2_best_ci"] is not None else None
            row["probe_whole"] = _ms([p["r2_whole"] for p in probes])
            row["centroid_acc"] = _ms([p["centroid_acc"] for p in probes])
            row["centroid_chance"] = probes[0]["centroid_chance"]
            row["probe_rows"], row["probe_confounders"] = probes[0]["rows"], probes[0]["confounders"]
            for t in ("raw", "log"):
                if all(f"r2_{t}" in p for p in probes):
                    row[f"probe_r2_{t}_mean"] = np.nanmean(np.array([p[f"r2_{t}"] for p in probes]), 0).tolist()
        grads = [r["grad_norms"] for r in rs if r["grad_norms"] is not None]
        if grads:
            row["grad_norms"] = {k: _ms([g.get(k) for g in grads]) for k in grads[0]}
        row["train_seconds"] = _ms([r["train"]["seconds"] for r in rs])
        out[m] = row
    first = results[0]
    out["_zero_change"] = {
        "test": first["test_mean"]["zero_change"],
        "kstep_test": first["test_mean"]["kstep_zero_change"],
        "train": first["train_settings"]["zero_change"] if first["train_settings"] is not None else None,
        "by_setting": {s: v["zero_change"] for s, v in first["settings"].items()},
    }
    return out


def _fmt(v: float, digits: int = 3) -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"


def _pm(cell: tuple[float, float, int] | None, digits: int = 3) -> str:
    if cell is None or cell[2] == 0:
        return "–"
    m, s, n = cell
    return _fmt(m, digits) if n < 2 else f"{_fmt(m, digits)} ± {_fmt(s, 2)}"


def markdown(payload: dict[str, Any]) -> str:
    """The report: headline table, per-setting one-step, probe matrices (seed-mean)."""
    S = payload["summary"]
    methods = [m for m in payload["methods"] if m in S]
    oracle = S.get(ORACLE_METHOD, {}).get("one_step_test")
    lines = _intro(payload)
    lines += [_method_row(m, S[m], payload["ks"], oracle) for m in methods]
    lines += _setting_table(S, methods)
    lines += _grad_table(S, methods)
    lines += _probe_table(S, methods)
    lines += _effect_line(payload.get("confounder_effect"), S, methods)
    lines += _history_probe_table(payload.get("history_probe"))
    return "\n".join(lines) + "\n"


def _intro(payload: dict[str, Any]) -> list[str]:
    """The title, what was run on which data, the zero-change predictor's errors and the headline table's head."""
    S, ks = payload["summary"], payload["ks"]
    zc = S["_zero_change"]
    d = payload["data"]
    per = d.get("episodes_per_setting", 1)
    repeat = "" if per == 1 else f"; {per} episodes per train setting"
    lines = [
        f"# modelbench: {payload['alias']}",
        "",
        f"{len(payload['seeds'])} seed(s) {payload['seeds']}, preset `{payload['preset']}`, overrides "
        f"`{json.dumps(payload['overrides'])}`; every method: {next(iter(payload['model'].values()))['epochs']} epochs "
        f"in {payload['calls']} `train()` call(s) (the first call is the multiple-choice warm-up). Train data: "
        f"{d['train_episodes']} episodes ({d['train_source']}{repeat}); test: {len(zc['by_setting'])} test settings "
        f"({d['settings']}) x {d['test_episodes']} episodes; train settings: {d['heldout_episodes']} held-out "
        f"train-split episodes; {d['episode_length']} steps each. Behaviour policy: {d['behaviour_policy']}. "
        f"Wall time {payload['wall_s']:.0f} s with {payload['jobs']} process(es)"
        + (f" ({payload['reused']} (method, seed) results reused from earlier runs into this folder)." if payload.get("reused") else "."),
        "",
        f"Zero-change predictor (s' = s), one-step MSE: test {_fmt(zc['test'], 4)}, train settings "
        f"{_fmt(zc['train'], 4) if zc['train'] is not None else '–'}; k-step test "
        + ", ".join(f"{k}: {_fmt(zc['kstep_test'][str(k)], 4)}" for k in ks) + ". Errors are MSE in raw observation space "
        "(mean over dims); test numbers are the mean over the test settings (× zero-change: the mean of the "
        "per-setting ratios); ± = std over seeds. k-step: open loop from every 10th step t ≥ H_past, each member "
        "propagating its own mean with the real actions, context and head fixed from the history before t; "
        "the members' average is scored.",
        "",
        "| method | one-step test | × zero-change | × oracle-context | " + " | ".join(f"{k}-step test" for k in ks)
        + " | NLL test | one-step train settings (× zero-change) | probe R² best c_i / whole (mean over confounders) | centroid acc | ‖∇nce‖/‖∇pred‖ |",
        "|---|" + "---:|" * (6 + len(ks) + 2),
    ]
    return lines


def _method_row(m: str, r: dict[str, Any], ks: Sequence[int], oracle: tuple | None) -> str:
    """One method's row of the headline table."""
    x_or = "–"
    if oracle is not None and np.isfinite(oracle[0]) and oracle[0] > 0:
        x_or = _fmt(r["one_step_test"][0] / oracle[0], 3)
    train = "–"
    if "one_step_train" in r:
        train = f"{_pm(r['one_step_train'])} ({_fmt(r['x_zero_change_train'][0], 2)})"
    probe = "–"
    if "probe_whole" in r:
        best = _fmt(r["probe_best_ci"][0], 2) if r["probe_best_ci"] is not None else "–"
        probe = f"{best} / {_fmt(r['probe_whole'][0], 2)}"
    cent = f"{_fmt(r['centroid_acc'][0], 2)} (chance {_fmt(r['centroid_chance'], 2)})" if "centroid_acc" in r else "–"
    g = r.get("grad_norms", {}).get("ratio_nce_pred")
    return (
        f"| {m} | {_pm(r['one_step_test'])} | {_pm(r['x_zero_change_test'], 2)} | {x_or} | "
        + " | ".join(_pm(r[f"kstep_{k}_test"]) for k in ks)
        + f" | {_pm(r['nll_test'])} | {train} | {probe} | {cent} | {_pm(g, 2) if g else '–'} |"
    )


def _setting_table(S: dict[str, Any], methods: list[str]) -> list[str]:
    """One-step MSE per test setting, the zero-change predictor's row first."""
    zc = S["_zero_change"]
    lines: list[str] = []
    settings = list(zc["by_setting"])
    lines += ["", "One-step MSE per test setting (mean ± std over seeds):", "",
              "| method | " + " | ".join(settings) + " |", "|---|" + "---:|" * len(settings),
              "| zero-change | " + " | ".join(_fmt(zc["by_setting"][s], 4) for s in settings) + " |"]
    for m in methods:
        lines.append(f"| {m} | " + " | ".join(_pm(S[m]["one_step_by_setting"][s]) for s in settings) + " |")
    return lines


def _grad_table(S: dict[str, Any], methods: list[str]) -> list[str]:
    """The encoder's gradient norm per loss term (methods with an encoder)."""
    lines: list[str] = []
    grad_rows = [m for m in methods if "grad_norms" in S[m]]
    if grad_rows:
        terms = sorted({t for m in grad_rows for t in S[m]["grad_norms"] if t != "ratio_nce_pred"},
                       key=lambda t: (_GRAD_TERMS.index(t) if t in _GRAD_TERMS else 99, t))
        lines += ["", "Encoder gradient norm per loss term (trained model, 4 fixed batches of the train data; "
                  "terms weighted as in the trainer's total):", "",
                  "| method | " + " | ".join(terms) + " |", "|---|" + "---:|" * len(terms)]
        for m in grad_rows:
            lines.append(f"| {m} | " + " | ".join(_pm(S[m]["grad_norms"].get(t), 3) for t in terms) + " |")
    return lines


def _probe_table(S: dict[str, Any], methods: list[str]) -> list[str]:
    """The linear-probe R² matrices (methods with a context)."""
    lines: list[str] = []
    probe_rows = [m for m in methods if "probe_r2_raw_mean" in S[m]]
    if probe_rows:
        conf = S[probe_rows[0]]["probe_confounders"]
        has_log = all("probe_r2_log_mean" in S[m] for m in probe_rows)
        cols = list(conf) + ([f"log {c}" for c in conf] if has_log else [])
        lines += ["", "Linear-probe R² of each confounder (columns) from each context c_i and the whole context (rows), "
                  "seed mean: ridge on the windows (t ≥ H_past) of the test-setting and held-out train-split episodes, "
                  "fit on half the episodes, scored on the other half:", "",
                  "| method | context | " + " | ".join(cols) + " |", "|---|---|" + "---:|" * len(cols)]
        for m in probe_rows:
            r = S[m]
            for i, name in enumerate(r["probe_rows"]):
                vals = list(r["probe_r2_raw_mean"][i]) + (list(r["probe_r2_log_mean"][i]) if has_log else [])
                lines.append(f"| {m if i == 0 else ''} | {name} | " + " | ".join(_fmt(v, 3) for v in vals) + " |")
    return lines


def _effect_line(effect: dict[str, Any] | None, S: dict[str, Any], methods: list[str]) -> list[str]:
    """How much each confounder changes one env step (``domino.envs.sensitivity``), beside the models' errors."""
    if not effect:
        return []
    errors = {m: S[m]["one_step_train"][0] for m in methods if "one_step_train" in S[m] and m != ORACLE_METHOD}
    ref = ("; the learned models' one-step error on the train settings: "
           + ", ".join(f"{m} {_fmt(v, 3)}" for m, v in errors.items())) if errors else ""
    parts = ", ".join(f"{name} {lo:g} → {hi:g}: {_fmt(effect['effect'][name], 3)} "
                      f"({_fmt(effect['effect'][name] / effect['mean_sq_delta'], 2)} × the step)"
                      for name, (lo, hi) in effect["range"].items())
    return ["", f"How much each confounder changes one step (`domino.envs.sensitivity`, {effect['steps']} random-action "
            f"steps, the others at their train-range middle): the mean squared difference of s' between the two ends "
            f"of its train range from the same state and action, {parts}; the mean squared step Δs is "
            f"{_fmt(effect['mean_sq_delta'], 3)}{ref}. An effect far below a model's error cannot be seen one step ahead."]


def _history_probe_table(probe: dict[str, Any] | None) -> list[str]:
    """What the history windows hold about the confounders before any model (``probes.history_probe``)."""
    if not probe:
        return []
    conf, target = probe["confounders"], probe["target"]
    lines = ["", f"What a history window holds (`history_probe`, before any model): R² of each {target} confounder from "
             f"the flattened window of the {probe['history']} steps before t, ridge / a supervised MLP (the encoder's "
             f"256-128-64 trunk, early stopping on held-out episodes), fit on {probe['fit']}. A context inferred from "
             "the encoder's window cannot carry more than its row; R² ≤ 0: not identifiable from these windows:", "",
             "| window | features | " + " | ".join(f"{c}: ridge / MLP" for c in conf) + " |",
             "|---|---:|" + "---:|" * len(conf)]
    for inputs, name in (("delta_action", "(Δs, a): the encoder's input"), ("state_delta_action", "(s, Δs, a)")):
        r = probe[inputs]
        lines.append(f"| {name} | {r['features']} | "
                     + " | ".join(f"{_fmt(a, 2)} / {_fmt(b, 2)}" for a, b in zip(r["ridge"], r["mlp"])) + " |")
    return lines


def plot(payload: dict[str, Any]) -> bytes:
    """PNG bytes: one-step and k-step test MSE per method (log scale) with zero-change and oracle-context lines."""
    import matplotlib  # heavy, and only the figure needs it: imported here

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S, ks = payload["summary"], payload["ks"]
    methods = [m for m in payload["methods"] if m in S]
    cols = ["one_step_test"] + [f"kstep_{k}_test" for k in ks]
    labels = ["1-step"] + [f"{k}-step" for k in ks]
    fig, axes = plt.subplots(1, len(cols), figsize=(3.2 * len(cols), 3.6))
    for ax, col, lab in zip(np.atleast_1d(axes), cols, labels):
        means = [S[m][col][0] for m in methods]
        stds = [S[m][col][1] for m in methods]
        ax.bar(range(len(methods)), means, yerr=stds, color=["C%d" % i for i in range(len(methods))], capsize=3)
        zero = S["_zero_change"]["test"] if col == "one_step_test" else S["_zero_change"]["kstep_test"][col.split("_")[1]]
        ax.axhline(zero, color="k", ls="--", lw=1, label="zero-change")
        if col == "one_step_test":
            ax.legend(fontsize=7)
        if ORACLE_METHOD in S:
            ax.axhline(S[ORACLE_METHOD][col][0], color="grey", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xticks(range(len(methods)), methods, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"{lab} MSE (test)", fontsize=9)
    fig.suptitle(f"modelbench {payload['alias']}: mean ± std over {len(payload['seeds'])} seed(s)", fontsize=10)
    fig.tight_layout()
    return figure_png(fig)


def write_outputs(payload: dict[str, Any], out: str | os.PathLike) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "modelbench.json", json.dumps(jsonable(payload), indent=1) + "\n")
    atomic_write_text(out / "modelbench.md", markdown(payload))
    atomic_write_bytes(out / "modelbench.png", plot(payload))
