"""`domino report` / the demo's table: normalised scores against oracle/random rows at the same planner budget,
IQM and stratified-bootstrap intervals. Fixture run directories are written by hand (no training)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import trim_mean

from domino import config as C
from domino.experiments.report import (
    aggregate_iqm,
    aggregate_mean,
    claim_verdict,
    iqm,
    load_runs,
    normalised_scores,
    paired_interval,
    planner_budget,
    report,
    scores_markdown,
    stratified_bootstrap_ci,
)

ENV = "domino/Pendulum-m-l-v0"
S1, S2 = "mass=0.5,length=0.5", "mass=1.5,length=1.5"
T1, T2 = "mass=0.8,length=1.0", "mass=1.2,length=0.9"


def write_run(root: Path, method: str, seed: int, by_setting: list[dict], train: list[float],
              train_by_setting: list[dict | None] | None = None, overrides: dict | None = None,
              preset: str = "demo", name: str | None = None) -> Path:
    """A run directory: config.yaml from build_config, one metrics line per entry of ``by_setting``."""
    run = root / "pendulum-m-l" / (name or f"{method}-{preset}-s{seed}")
    run.mkdir(parents=True)
    cfg = C.to_dict(C.build_config(ENV, method, preset, seed, overrides))
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    baseline = method in ("oracle", "random")
    lines = []
    for it, (bs, tr) in enumerate(zip(by_setting, train)):
        rec = {"iteration": it, "env_steps": 0 if baseline else 100 * (it + 1), "episodes": 0, "wall_s": 1.0,
               "collect_return": None if baseline else -1500.0, "train_return": tr,
               "test_return": float(np.mean(list(bs.values()))), "test_return_by_setting": bs,
               "pred_error_test": None if baseline else 0.1 / (it + 1), "collect_s": 0.0, "train_s": 0.0,
               "eval_s": 1.0, "plan_ms_per_step": None, "eval_plan_ms_per_step": 1.0}
        if train_by_setting is not None and train_by_setting[it] is not None:
            rec["train_return_by_setting"] = train_by_setting[it]
        lines.append(json.dumps(rec, sort_keys=True))
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return run


@pytest.fixture()
def root(tmp_path: Path) -> Path:
    """oracle x2 seeds, random x1, domino x3, tmcl x2, oracle-context x1 at the demo budget; vanilla at horizon 30."""
    first = {S1: -1700.0, S2: -1700.0}  # iteration 0 of every learned run (not the one scored)
    # oracle seed means: S1 -110, S2 -300; random: S1 -1110, S2 -1300 -> both denominators 1000
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0], [{T1: -200.0, T2: -300.0}])
    write_run(tmp_path, "oracle", 1, [{S1: -120.0, S2: -300.0}], [-220.0], [{T1: -220.0, T2: -300.0}])
    write_run(tmp_path, "random", 0, [{S1: -1110.0, S2: -1300.0}], [-1210.0], [{T1: -1210.0, T2: -1300.0}])
    # domino scores (S1, S2): (0.5, 0.5), (0.7, 0.8), (0, 0); train (means): 0.5, 0.75, 0
    for seed, (a, b), tr in ((0, (-610.0, -800.0), -710.0), (1, (-410.0, -500.0), -460.0), (2, (-1110.0, -1300.0), -1210.0)):
        write_run(tmp_path, "domino", seed, [first, {S1: a, S2: b}], [-1500.0, tr])
    # tmcl scores (1, 1), (0, 0); train: seed 0 by setting (0.5, 1.0) -> 0.75; seed 1 has a key the baselines lack
    # -> the means: (-710 + 1210) / 1000 = 0.5. Its planner differs only in fields no oracle uses.
    write_run(tmp_path, "tmcl", 0, [first, {S1: -110.0, S2: -300.0}], [-1500.0, -1000.0],
              [None, {T1: -710.0, T2: -300.0}], overrides={"planner.particles": 10, "planner.head_selection": "average"})
    write_run(tmp_path, "tmcl", 1, [first, {S1: -1110.0, S2: -1300.0}], [-1500.0, -710.0],
              [None, {"mass=1.0,length=1.0": -1.0}])
    write_run(tmp_path, "oracle-context", 0, [first, {S1: -210.0, S2: -400.0}], [-1500.0, -310.0])
    # another budget, no oracle/random rows there
    write_run(tmp_path, "vanilla", 0, [first, {S1: -900.0, S2: -900.0}], [-1500.0, -800.0],
              overrides={"planner.horizon": 30})
    return tmp_path


def _groups(root: Path) -> tuple[dict, dict]:
    groups = normalised_scores(root)[ENV]
    assert len(groups) == 2
    (main,) = [g for g in groups if g["normalised"]]
    (other,) = [g for g in groups if not g["normalised"]]
    return main, other


def test_normalised_scores_equal_hand_computed_values(root: Path) -> None:
    main, other = _groups(root)
    assert main["baselines"]["oracle"]["test_by_setting"] == {S1: -110.0, S2: -300.0}
    assert main["baselines"]["oracle"]["seeds"] == [0, 1] and main["baselines"]["random"]["seeds"] == [0]
    assert list(main["methods"]) == ["domino", "tmcl", "oracle-context"]  # privileged last
    dom = main["methods"]["domino"]
    assert dom["iteration"] == 1 and dom["seeds"] == [0, 1, 2] and dom["settings"] == [S1, S2]
    np.testing.assert_allclose(dom["test_scores"], [[0.5, 0.5], [0.7, 0.8], [0.0, 0.0]], atol=1e-12)
    assert dom["test_norm_mean"][0] == pytest.approx(1.25 / 3)
    assert dom["test_iqm"][0] == pytest.approx(np.mean([0.0, 0.5, 0.5, 0.7]))  # 6 scores, cut 1 at each end
    assert dom["test_score_by_setting"][S1][0] == pytest.approx(0.4)
    assert dom["test_return"][0] == pytest.approx(np.mean([-705.0, -455.0, -1205.0]))
    assert dom["test_return"][1] == pytest.approx(np.std([-705.0, -455.0, -1205.0]))
    np.testing.assert_allclose(dom["train_scores"], [0.5, 0.75, 0.0], atol=1e-12)
    assert dom["train_mode"] == "means" and dom["train_norm_mean"][0] == pytest.approx(1.25 / 3)
    tm = main["methods"]["tmcl"]
    np.testing.assert_allclose(tm["test_scores"], [[1.0, 1.0], [0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(tm["train_scores"], [0.75, 0.5], atol=1e-12)
    assert tm["train_mode"] == "by setting + means"
    oc = main["methods"]["oracle-context"]
    assert oc["privileged"] and oc["label"] == "oracle-context (privileged)"
    assert oc["test_norm_mean"] == pytest.approx((0.9, 0.9, 0.9))  # one seed: a zero-width interval
    # the other budget: raw returns only, and the exact command that writes the missing rows
    assert list(other["methods"]) == ["vanilla"] and other["methods"]["vanilla"]["test_norm_mean"] is None
    assert other["methods"]["vanilla"]["test_return"] == (-900.0, 0.0)
    (note,) = other["notes"]
    for agent in ("oracle", "random"):  # {agent}-demo-s0 holds the horizon-15 rows: `--out` it would be refused
        cmd = (f"`domino baseline --agent {agent} --env pendulum-m-l --preset demo --seed 0 --set planner.horizon=30 "
               f"--out {root / 'pendulum-m-l' / f'{agent}-demo-b2-s0'}`")
        assert cmd in note
    assert note.startswith("no oracle/random rows at this budget: run `domino baseline")


def test_budget_ignores_fields_an_oracle_does_not_use() -> None:
    base = C.to_dict(C.build_config(ENV, "domino", "demo"))
    oracle = C.to_dict(C.build_config(ENV, "oracle", "demo"))
    other = C.to_dict(C.build_config(ENV, "domino", "demo", overrides={"planner.particles": 1, "planner.precision": "bf16",
                                                                       "planner.compile": True, "planner.adapt_window": 3}))
    assert planner_budget(base) == planner_budget(oracle) == planner_budget(other)
    assert planner_budget(base) == planner_budget(C.to_dict(C.build_config(ENV, "domino", "fast")))  # same budget
    for key, value in (("planner.horizon", 30), ("planner.population", 65), ("eval.settings", "grid"),
                       ("eval.episode_length", 100), ("planner.alpha", 0.2)):
        assert planner_budget(C.to_dict(C.build_config(ENV, "domino", "demo", overrides={key: value}))) != planner_budget(base)


def test_report_markdown_layout(root: Path) -> None:
    text = report(root, reps=500)
    assert (root / "results.md").read_text() == text
    main = text.split("### Budget")[1 if "horizon 15" in text.split("### Budget")[1] else 2]
    rows = [line for line in main.splitlines() if line.startswith("| ")]
    assert rows[0].startswith("| method | seeds | iteration | test return | test normalised mean [95% CI] | test IQM")
    assert rows[1] == "| oracle | 2 | – | -205.0 ± 5.0 | 1 (def.) | 1 (def.) | -210.0 ± 10.0 | 1 (def.) |"
    assert rows[2] == "| random | 1 | – | -1205.0 ± 0.0 | 0 (def.) | 0 (def.) | -1210.0 ± 0.0 | 0 (def.) |"
    assert rows[3].startswith("| domino | 3 | 1 | -788.3 ± ") and "| 0.42 [" in rows[3]
    assert rows[5].startswith("| oracle-context (privileged) | 1 | 1 | -305.0 ± 0.0 | 0.90 (1 seed) | 0.90 (1 seed) |")
    # per-setting table: oracle and random columns, normalised score in brackets
    assert "| setting | oracle | random | domino | tmcl | oracle-context (privileged) |" in main
    assert f"| {S1} | -110.0 ± 10.0 | -1110.0 ± 0.0 | -710.0 ± 294.4 (0.40) |" in main
    # per-iteration table: learned methods only (privileged labelled), baselines are the plot's lines
    assert "| oracle-context (privileged) | 1 | -1700.0 ± 0.0 | -305.0 ± 0.0 |" in main
    assert "| oracle | 2 | -205.0" not in main.split("per iteration")[1]
    # "(privileged)" everywhere the method appears
    for line in text.splitlines():
        if "oracle-context" in line and "|" in line:
            assert "oracle-context (privileged)" in line
    # the other budget: raw returns and the note
    assert "no oracle/random rows at this budget: run `domino baseline --agent oracle --env pendulum-m-l" in text
    assert "| vanilla | 1 | 1 | -900.0 ± 0.0 | – | – | -800.0 ± 0.0 | – |" in text
    for suffix in ("_budget1", "_budget2"):
        assert (root / f"domino_Pendulum-m-l-v0{suffix}_learning_curves.png").stat().st_size > 10_000
    assert report(root, reps=500) == text  # deterministic


def test_report_single_budget_keeps_plot_name_and_handles_null_pred_error(tmp_path: Path) -> None:
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    write_run(tmp_path, "vanilla", 0, [{S1: -600.0, S2: -800.0}], [-700.0])
    text = report(tmp_path, out=tmp_path / "out", reps=200)
    assert "### Budget" not in text and "| vanilla | 1 | 0 | -700.0 ± 0.0 | 0.50 (1 seed) |" in text
    assert (tmp_path / "out" / "domino_Pendulum-m-l-v0_learning_curves.png").stat().st_size > 10_000
    # only baselines: their rows, no curves, no error
    for p in (tmp_path / "pendulum-m-l" / "vanilla-demo-s0").iterdir():
        p.unlink()
    text = report(tmp_path, out=tmp_path / "out2")
    assert "| oracle | 1 | – | -200.0 ± 0.0 |" in text and "per iteration" not in text


def test_missing_setting_and_degenerate_setting_are_dropped_with_a_note(tmp_path: Path) -> None:
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -300.0}], [-1200.0])  # S2: oracle = random
    write_run(tmp_path, "domino", 0, [{S1: -600.0, S2: -300.0}], [-700.0])
    (group,) = normalised_scores(tmp_path)[ENV]
    e = group["methods"]["domino"]
    assert e["settings"] == [S1] and e["dropped_settings"] == [S2] and e["test_norm_mean"][0] == pytest.approx(0.5)
    assert any(S2 in n for n in group["notes"]) and "Note: domino: settings not normalised" in scores_markdown(group)


def test_only_one_baseline_is_not_enough(tmp_path: Path) -> None:
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    write_run(tmp_path, "tmcl", 3, [{S1: -600.0, S2: -800.0}], [-700.0], preset="fast")
    (group,) = normalised_scores(tmp_path, out_root=False)[ENV]  # fast and demo share the planner budget
    (note,) = group["notes"]
    assert "`domino baseline --agent oracle --env pendulum-m-l --preset fast --seed 0`" in note and "--agent random" not in note


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 8, 11, 12, 13, 40])
def test_iqm_equals_scipy_trim_mean(n: int) -> None:
    x = np.random.default_rng(n).normal(size=n) * 10
    assert iqm(x) == pytest.approx(trim_mean(x, 0.25))
    m = x.reshape(1, n)  # [runs, tasks] flattened: same statistic
    assert float(aggregate_iqm(m)) == pytest.approx(trim_mean(x, 0.25))
    batch = np.random.default_rng(0).normal(size=(5, 3, 4))
    np.testing.assert_allclose(aggregate_iqm(batch), [trim_mean(b.ravel(), 0.25) for b in batch])


def test_bootstrap_ci_hand_checkable_cases() -> None:
    # identical scores: every replicate equals the data
    assert stratified_bootstrap_ci(np.full((3, 4), 0.7)) == pytest.approx((0.7, 0.7, 0.7))
    # one run per task: resampling within a task always returns that run (tasks are not resampled)
    one = np.array([[0.1, 0.5, 0.9]])
    assert stratified_bootstrap_ci(one) == pytest.approx((0.5, 0.5, 0.5))
    assert stratified_bootstrap_ci(one, aggregate_iqm) == pytest.approx((0.5, 0.5, 0.5))
    # stratified: runs agree within each task, tasks differ -> zero width (an unstratified bootstrap would mix tasks)
    cols = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0]])
    assert stratified_bootstrap_ci(cols) == pytest.approx((5.0, 5.0, 5.0))
    # one task, runs {0, 1}: replicate means 0 / 0.5 / 1 with probability 1/4, 1/2, 1/4 -> [0, 1]
    assert stratified_bootstrap_ci(np.array([[0.0], [1.0]])) == pytest.approx((0.5, 0.0, 1.0))
    # one task, runs {0, 0, 1}: P(mean = 1) = 1/27 > 2.5 %, P(mean = 0) = 8/27 -> [0, 1]
    assert stratified_bootstrap_ci(np.array([[0.0], [0.0], [1.0]])) == pytest.approx((1 / 3, 0.0, 1.0))


def test_bootstrap_ci_deterministic_contains_point_and_matches_the_normal_approximation() -> None:
    x = np.random.default_rng(1).normal(size=(10, 3))
    for func in (aggregate_mean, aggregate_iqm):
        a, b = stratified_bootstrap_ci(x, func), stratified_bootstrap_ci(x, func)
        assert a == b and a[1] <= a[0] <= a[2] and a[1] < a[2]
        assert stratified_bootstrap_ci(x, func, seed=1) != a
    # many runs, one task: the percentile interval of the mean ~ mean ± 1.96 sd / sqrt(n)
    y = np.random.default_rng(2).normal(size=(400, 1))
    point, lo, hi = stratified_bootstrap_ci(y, reps=4000)
    half = 1.96 * y.std() / np.sqrt(len(y))
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.1) and (lo + hi) / 2 == pytest.approx(point, abs=0.2 * half)
    with pytest.raises(ValueError):
        stratified_bootstrap_ci(np.zeros(3))


T_975 = {1: 12.706204736174698, 2: 4.302652729749464}  # Student t quantiles at 0.975 (1, 2 degrees of freedom)


def test_paired_interval_is_the_student_t_interval_and_the_verdict_reads_it() -> None:
    """[1, 2, 3]: mean 2, sample std 1 -> 2 ± t(0.975, 2) / sqrt(3); equal differences: zero width."""
    half = T_975[2] / np.sqrt(3)
    assert paired_interval([1.0, 2.0, 3.0]) == pytest.approx((2.0, 2.0 - half, 2.0 + half))
    assert paired_interval([0.3, 0.3]) == pytest.approx((0.3, 0.3, 0.3))
    assert paired_interval([-1.0, 1.0]) == pytest.approx((0.0, -T_975[1], T_975[1]))  # std sqrt(2), se 1
    assert [claim_verdict(*b) for b in ((0.0, 1.0), (0.1, 1.0), (-2.0, -0.1), (-0.1, 0.1))] == [
        "reproduced", "reproduced", "not reproduced", "not established"]
    with pytest.raises(ValueError):
        paired_interval([1.0])


def test_load_runs_skips_dirs_without_metrics(root: Path) -> None:
    (root / "empty").mkdir()
    (root / "empty" / "config.yaml").write_text((root / "pendulum-m-l" / "domino-demo-s0" / "config.yaml").read_text())
    runs = load_runs(root)
    assert len(runs) == 10 and all(r.records for r in runs)
    assert [r.seed for r in runs if r.method == "domino"] == [0, 1, 2]


def test_demo_markdown_has_reference_rows(root: Path) -> None:
    from domino.experiments.demo import demo_markdown

    d = root / "pendulum-m-l"
    runs = {m: d / f"{m}-demo-s0" for m in ("domino", "tmcl", "oracle", "random")}
    text = demo_markdown(runs, "pendulum-m-l demo", plot="learning_curves.png")
    assert text.startswith("# pendulum-m-l demo")
    # the demo's oracle row is the ceiling (best seed per setting; here one seed) and its IQM column comes first
    assert "| oracle ceiling: best of 1 seed per setting | 1 | – | -200.0 (seed mean -200.0 ± 0.0) | 1 (def.) |" in text
    assert "| random | 1 | – |" in text
    assert "| domino | 1 | 1 | -705.0 ± 0.0 | 0.50 (1 seed) |" in text  # only seed 0: the demo's runs
    assert "| tmcl | 1 | 1 | -205.0 ± 0.0 | 1.00 (1 seed) |" in text
    assert "![learning curves](learning_curves.png)" in text


def test_cli_report_prints_normalised_table(root: Path) -> None:
    from typer.testing import CliRunner

    from domino.cli import app

    res = CliRunner().invoke(app, ["report", str(root)])
    assert res.exit_code == 0, res.output
    assert "| oracle | 2 | – |" in res.stdout and "oracle-context (privileged)" in res.stdout
    cut = CliRunner().invoke(app, ["report", str(root), "--at-steps", "150", "--out", str(root / "cut")])
    assert cut.exit_code == 0, cut.output
    assert "| domino | 3 | 0 |" in cut.stdout and (root / "cut" / "results.md").read_text() == cut.stdout[:-1]
    missing = CliRunner().invoke(app, ["report", str(root), str(root / "nowhere")])
    assert missing.exit_code == 2 and "does not exist" in missing.output
    early = CliRunner().invoke(app, ["report", str(root), "--at-steps", "99", "--out", str(root / "early")])
    assert early.exit_code == 2 and "no learned run has an evaluated iteration within 99 env steps" in early.output
    assert "the earliest first iteration ends at 100" in early.output and not (root / "early" / "results.md").exists()


@pytest.mark.slow
def test_demo_smoke_runs_reference_agents(tmp_path: Path) -> None:
    """The whole demo at the smoke preset: two methods, then oracle (3 seeds) and random, and results.md."""
    from domino.experiments.demo import run_demo

    runs = run_demo(tmp_path, "pendulum-m-l", ["vanilla", "tmcl"], preset="smoke", seed=0)
    assert set(runs) == {"vanilla", "tmcl", "oracle", "oracle-s1", "oracle-s2", "random"}
    text = (tmp_path / "pendulum-m-l" / "results.md").read_text()
    assert "| oracle ceiling: best of 3 seeds per setting | 3 | – |" in text
    assert "| random | 1 | – |" in text and "| vanilla | 1 | 1 |" in text
    assert (tmp_path / "pendulum-m-l" / "learning_curves.png").exists()


def test_cem_budget_ignores_icem_only_values_and_older_configs_without_them():
    from domino import config as C
    from domino.experiments.report import budget_text, planner_budget

    new = C.to_dict(C.build_config("pendulum-m-l", "tmcl", "fast", 0))
    old = {**new, "planner": {k: v for k, v in new["planner"].items()
                              if k not in ("kind", "noise_beta", "population_decay", "keep_elites", "execute", "propagation")}}
    assert planner_budget(new) == planner_budget(old)
    assert "noise_beta" not in budget_text(planner_budget(new)) and "kind" not in budget_text(planner_budget(new))
    mean_prop = {**new, "planner": {**new["planner"], "propagation": "mean"}}
    assert planner_budget(mean_prop) == planner_budget(new)  # how the agent propagates is not the planner's budget
    icem = {**new, "planner": {**new["planner"], "kind": "icem"}}
    assert planner_budget(icem) != planner_budget(new) and "noise_beta 2" in budget_text(planner_budget(icem))


# ----------------------------------------------------------------------------------------------
# PPO rows (`domino train-ppo` run directories: no planner) in the same tables
# ----------------------------------------------------------------------------------------------
def write_ppo_run(root: Path, method: str, seed: int, by_setting: list[dict], train: list[float],
                  preset: str = "fast", overrides: dict | None = None) -> Path:
    """A PPO run directory: config.yaml from build_ppo_config (kind: ppo), one metrics line per evaluation, with
    the keys `domino train-ppo` writes."""
    from domino.training import ppo

    cfg = ppo.build_ppo_config(ENV, preset, seed, overrides)
    run = root / "pendulum-m-l" / f"{method}-{preset}-s{seed}"
    run.mkdir(parents=True)
    data = ppo.ppo_to_dict(cfg)
    if method != "ppo":
        data.update(method=method, encoder=str(root / "enc"), encoder_method=method.removeprefix("ppo+"))
    (run / "config.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    lines = []
    for it, (bs, tr) in enumerate(zip(by_setting, train)):
        rec = {"iteration": it, "updates": 5 * (it + 1), "env_steps": cfg.eval.every_steps * (it + 1), "wall_s": 1.0,
               "collect_return": -1400.0, "collect_episodes": 50, "test_return": float(np.mean(list(bs.values()))),
               "test_return_by_setting": bs, "train_return": tr, "train_return_by_setting": {"mass=0.9,length=1.1": tr},
               "pred_error_test": None, "kl": 0.01, "kl_coef": 1.0, "collect_s": 0.5, "train_s": 0.3, "eval_s": 0.2,
               "steps_per_s": 1000.0}
        lines.append(json.dumps(rec, sort_keys=True))
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return run


def _hand_scores(root: Path, run: Path, oracle_runs: list[str], random_runs: list[str]) -> np.ndarray:
    """(R_s − R_random,s) / (R_oracle,s − R_random,s) per setting from the metrics files (seed means of the rows)."""
    def last(d: Path) -> dict:
        return json.loads((d / "metrics.jsonl").read_text().splitlines()[-1])["test_return_by_setting"]

    o = {s: np.mean([last(root / "pendulum-m-l" / n)[s] for n in oracle_runs]) for s in (S1, S2)}
    z = {s: np.mean([last(root / "pendulum-m-l" / n)[s] for n in random_runs]) for s in (S1, S2)}
    r = last(run)
    return np.array([(r[s] - z[s]) / (o[s] - z[s]) for s in (S1, S2)])


@pytest.fixture()
def ppo_root(root: Path) -> Path:
    """``root`` plus PPO rows: ppo x2 seeds, ppo+domino, ppo+oracle-context at the `fast` PPO protocol (4 corners,
    200-step episodes = the demo budget's protocol), and one ppo at the `smoke` protocol (20-step episodes)."""
    first = {S1: -1600.0, S2: -1600.0}
    # scores against oracle (-110, -300) / random (-1110, -1300): s0 (0.5, 0.5), s1 (0.8, 0.0); train (means) 0.5, 0.2
    write_ppo_run(root, "ppo", 0, [first, {S1: -610.0, S2: -800.0}], [-1500.0, -710.0])
    write_ppo_run(root, "ppo", 1, [first, {S1: -310.0, S2: -1300.0}], [-1500.0, -1010.0])
    write_ppo_run(root, "ppo+domino", 0, [first, {S1: -210.0, S2: -400.0}], [-1500.0, -310.0])  # (0.9, 0.9)
    write_ppo_run(root, "ppo+oracle-context", 0, [first, {S1: -1110.0, S2: -1300.0}], [-1500.0, -1210.0])  # (0, 0)
    write_ppo_run(root, "ppo", 0, [{S1: -150.0, S2: -160.0}], [-150.0], preset="smoke")
    return root


def test_ppo_rows_are_normalised_by_the_oracle_and_random_rows_of_their_protocol(ppo_root: Path) -> None:
    groups = normalised_scores(ppo_root)[ENV]
    assert len(groups) == 3
    (main,) = [g for g in groups if g["normalised"]]
    (ppo_only,) = [g for g in groups if not g["normalised"] and "ppo" in g["methods"]]
    (other,) = [g for g in groups if g not in (main, ppo_only)]
    # the same table as the model-based rows, after them (privileged last), against the same oracle/random rows
    assert list(main["methods"]) == ["domino", "tmcl", "oracle-context", "ppo", "ppo+domino", "ppo+oracle-context"]
    assert list(other["methods"]) == ["vanilla"]  # the horizon-30 budget has no reference rows: no PPO rows there
    d = ppo_root / "pendulum-m-l"
    refs = (["oracle-demo-s0", "oracle-demo-s1"], ["random-demo-s0"])
    for method, seeds in (("ppo", (0, 1)), ("ppo+domino", (0,)), ("ppo+oracle-context", (0,))):
        e = main["methods"][method]
        assert e["ppo"] and e["seeds"] == list(seeds) and e["iteration"] == 1 and e["settings"] == [S1, S2]
        hand = np.array([_hand_scores(ppo_root, d / f"{method}-fast-s{s}", *refs) for s in seeds])
        np.testing.assert_allclose(e["test_scores"], hand, atol=1e-12)
        assert e["test_norm_mean"][0] == pytest.approx(hand.mean())
    np.testing.assert_allclose(main["methods"]["ppo"]["test_scores"], [[0.5, 0.5], [0.8, 0.0]], atol=1e-12)
    assert main["methods"]["ppo"]["test_norm_mean"][0] == pytest.approx(0.45)
    assert main["methods"]["ppo"]["test_iqm"][0] == pytest.approx(0.5)  # 4 scores, cut 1 at each end
    np.testing.assert_allclose(main["methods"]["ppo"]["train_scores"], [0.5, 0.2], atol=1e-12)  # (R + 1210) / 1000
    assert main["methods"]["ppo+domino"]["test_norm_mean"] == pytest.approx((0.9, 0.9, 0.9))
    assert main["methods"]["ppo+oracle-context"]["label"] == "ppo+oracle-context (privileged)"
    assert not main["methods"]["domino"]["ppo"]
    np.testing.assert_allclose(main["methods"]["domino"]["test_scores"], [[0.5, 0.5], [0.7, 0.8], [0.0, 0.0]])  # unchanged
    (note,) = [n for n in main["notes"] if "model-free" in n]
    assert note.startswith("ppo, ppo+domino, ppo+oracle-context (privileged): model-free PPO (no planner), normalised "
                           "by this table's oracle/random rows (same env and evaluation protocol: corners settings, "
                           "200-step episodes)")
    # the smoke PPO run (20-step episodes) has no reference rows with its protocol: raw returns, valid commands
    assert ppo_only["budget"] == {"eval.settings": "corners", "eval.episode_length": 20}
    assert ppo_only["methods"]["ppo"]["test_norm_mean"] is None
    assert ppo_only["methods"]["ppo"]["test_return"] == (-155.0, 0.0)
    assert ppo_only["budget_text"] == "none (model-free PPO rows); eval: corners settings, 20-step episodes"
    (note,) = ppo_only["notes"]
    for agent in ("oracle", "random"):  # the env's model-based preset (demo), the PPO run's protocol, a free --out
        assert (f"`domino baseline --agent {agent} --env pendulum-m-l --preset demo --seed 0 --set eval.episode_length=20 "
                f"--out {d / f'{agent}-demo-b2-s0'}`") in note


def test_suggested_baseline_commands_for_ppo_rows_run_and_then_normalise_them(ppo_root: Path) -> None:
    """Run the two commands the note gives for the smoke PPO row; the next report normalises that row by them."""
    import shlex

    from typer.testing import CliRunner

    from domino.cli import app

    groups = normalised_scores(ppo_root)[ENV]
    (note,) = [g for g in groups if "none (model-free" in g["budget_text"]][0]["notes"]
    cmds = [c for c in note.split("`")[1::2]]
    assert len(cmds) == 2
    for cmd in cmds:
        args = shlex.split(cmd)
        assert args[0] == "domino"
        res = CliRunner().invoke(app, args[1:])
        assert res.exit_code == 0, res.output
    groups = normalised_scores(ppo_root)[ENV]
    (new,) = [g for g in groups if g["normalised"] and g["budget"]["eval.episode_length"] == 20]
    assert list(new["methods"]) == ["ppo"] and new["methods"]["ppo"]["presets"] == ["smoke"]
    d = ppo_root / "pendulum-m-l"
    hand = _hand_scores(ppo_root, d / "ppo-smoke-s0", ["oracle-demo-b2-s0"], ["random-demo-b2-s0"])
    np.testing.assert_allclose(new["methods"]["ppo"]["test_scores"], [hand], atol=1e-12)
    assert not any("none (model-free" in g["budget_text"] for g in groups)


def test_ppo_rows_join_every_budget_of_their_protocol_and_the_report_shows_them(ppo_root: Path) -> None:
    # reference rows at the horizon-30 budget too (oracle S1 -10, S2 -100; random S1 -1010, S2 -1100)
    for agent, bs in (("oracle", {S1: -10.0, S2: -100.0}), ("random", {S1: -1010.0, S2: -1100.0})):
        write_run(ppo_root, agent, 0, [bs], [-50.0], overrides={"planner.horizon": 30}, name=f"{agent}-demo-h30-s0")
    groups = [g for g in normalised_scores(ppo_root)[ENV] if g["normalised"]]
    assert len(groups) == 2
    h15, h30 = sorted(groups, key=lambda g: g["budget"]["horizon"])
    d = ppo_root / "pendulum-m-l"
    for g, refs in ((h15, (["oracle-demo-s0", "oracle-demo-s1"], ["random-demo-s0"])),
                    (h30, (["oracle-demo-h30-s0"], ["random-demo-h30-s0"]))):
        assert [m for m in g["methods"] if g["methods"][m]["ppo"]] == ["ppo", "ppo+domino", "ppo+oracle-context"]
        hand = np.array([_hand_scores(ppo_root, d / f"ppo-fast-s{s}", *refs) for s in (0, 1)])
        np.testing.assert_allclose(g["methods"]["ppo"]["test_scores"], hand, atol=1e-12)
        assert any("they appear in each of the 2 tables of this env with that protocol" in n for n in g["notes"])
    np.testing.assert_allclose(h30["methods"]["ppo"]["test_scores"], [[0.4, 0.3], [0.7, -0.2]], atol=1e-12)

    text = report(ppo_root, reps=200)
    assert "| ppo | 2 | 1 | -755.0 ± 50.0 | 0.45 [0.25, 0.65] | 0.50 [0.25, 0.65] | -860.0 ± 150.0 | 0.35 [" in text
    assert "| ppo | 2 | 1 | -755.0 ± 50.0 | 0.30 [0.10, 0.50] | 0.35 [0.10, 0.50] | -860.0 ± 150.0 | – |" in text
    assert "| ppo+oracle-context (privileged) | 1 | 1 | -1205.0 ± 0.0 | 0.00 (1 seed) |" in text
    assert "PPO test-split return (mean ± std over seeds) per evaluation" in text
    assert "| ppo+domino | 1 | -1600.0 ± 0.0 | -305.0 ± 0.0 |" in text
    assert "| setting | oracle | random | domino | tmcl | oracle-context (privileged) | ppo | ppo+domino |" in text
    assert "| ppo | 1 | 0 | -155.0 ± 0.0 | – | – | -150.0 ± 0.0 | – |" in text.split("### Budget 2")[0]  # smoke: own table
    for suffix in ("_budget1", "_budget2", "_budget3"):  # PPO curves per table; model-based ones where there are any
        assert (ppo_root / f"domino_Pendulum-m-l-v0{suffix}_ppo_learning_curves.png").stat().st_size > 10_000
        assert (ppo_root / f"domino_Pendulum-m-l-v0{suffix}_learning_curves.png").exists() == (suffix != "_budget1")


def test_paired_differences_are_same_seed_differences_by_hand(root: Path) -> None:
    text = report(root, reps=50)
    # domino (seeds 0-2) vs tmcl (seeds 0, 1): seed 0 -705 - (-205) = -500, seed 1 -455 - (-1205) = 750;
    # normalised run means 0.5 - 1 = -0.5 and 0.75 - 0 = 0.75
    d = np.array([-500.0, 750.0])
    n = np.array([-0.5, 0.75])
    row = next(line for line in text.splitlines() if line.startswith("| domino − tmcl |"))
    half = T_975[1] * n.std(ddof=1) / np.sqrt(2)
    interval = f"{n.mean():+.2f} [{n.mean() - half:+.2f}, {n.mean() + half:+.2f}]"
    assert row == f"| domino − tmcl | 2 | {d.mean():.1f} ± {d.std():.1f} | {n.mean():.2f} ± {n.std():.2f} | {interval} | 1/2 / 1/2 |"
    # vanilla is at another budget (its own group, one seed): no "− vanilla" pairs in this one
    assert "− vanilla |" not in text


def test_run_cost_splits_the_wall_clock_by_phase(tmp_path: Path) -> None:
    from domino.experiments.report import run_cost
    from domino.runs import read_metrics

    run = write_run(tmp_path, "domino", 0, [{S1: -1.0}] * 2, [-1.0] * 2)
    cfg = yaml.safe_load((run / "config.yaml").read_text())  # demo: 4 episodes of 200 steps, 4 envs per batch
    assert (cfg["collect"]["episodes"], cfg["collect"]["num_envs"], cfg["collect"]["episode_length"]) == (4, 4, 200)
    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for rec, (collect, plan, train, ev) in zip(recs, ((2.0, None, 4.0, 1.0), (10.0, 40.0, 6.0, 3.0))):
        rec.update(collect_s=collect, plan_ms_per_step=plan, train_s=train, eval_s=ev, env_steps=800 * (rec["iteration"] + 1),
                   wall_s=30.0)
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    cost = run_cost(read_metrics(run), cfg)
    steps = 1600.0  # 2 iterations x 4 episodes x 200 steps
    planning = 40.0e-3 * 200  # the second iteration: 200 control steps of one batch at 40 ms
    assert cost["planning"] == pytest.approx(1000 * planning / steps)
    assert cost["env_and_rest"] == pytest.approx(1000 * (12.0 - planning) / steps)
    assert cost["model_update"] == pytest.approx(1000 * 10.0 / steps)
    assert cost["evaluation"] == pytest.approx(1000 * 4.0 / steps)
    assert cost["wall"] == pytest.approx(1000 * 30.0 / steps) and cost["wall_min"] == pytest.approx(0.5)
    # runs that record plan_s (the agent's time while collecting) use it instead of the estimate
    for rec, plan_s in zip(recs, (0.5, 7.0)):
        rec["plan_s"] = plan_s
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    cost = run_cost(read_metrics(run), cfg)
    assert cost["planning"] == pytest.approx(1000 * 7.5 / steps)
    assert cost["env_and_rest"] == pytest.approx(1000 * (12.0 - 7.5) / steps)
    assert cost["model_update_ms_per_grad_step"] is None  # no grad_steps recorded
    recs[1]["grad_steps"] = 300  # only the second iteration has the instrument: 6 s / 300 steps
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    assert run_cost(read_metrics(run), cfg)["model_update_ms_per_grad_step"] == pytest.approx(20.0)


# ----------------------------------------------------------------------------------------------
# the peer row (benchmarks/peer_pets.py: kind peer) and the instruments table
# ----------------------------------------------------------------------------------------------
def write_peer_run(root: Path, seed: int, by_setting: list[dict], train: list[float]) -> Path:
    """A peer run directory as benchmarks/peer_pets.py writes it: kind peer, its own planner, our eval protocol."""
    run = root / "pendulum-m-l" / f"pets-mbrl-s{seed}"
    run.mkdir(parents=True)
    demo = C.to_dict(C.build_config(ENV, "vanilla", "demo", seed))
    cfg = {"kind": "peer", "library": "mbrl", "version": "0.2.0", "env": ENV, "method": "pets-mbrl", "seed": seed,
           "iterations": len(by_setting), "collect": {"episodes": 4, "episode_length": 200},
           "planner": {"kind": "cem", "population": 350, "horizon": 30, "iterations": 5, "elites": 35, "particles": 20},
           "model": {"ensemble_size": 7, "hidden_size": 200}, "eval": demo["eval"]}
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    lines = [json.dumps({"iteration": it, "env_steps": 800 * (it + 1), "episodes": 4 * (it + 1), "wall_s": 10.0 * (it + 1),
                         "collect_return": -1000.0, "train_return": tr, "test_return": float(np.mean(list(bs.values()))),
                         "test_return_by_setting": bs, "collect_s": 4.0, "train_s": 1.0, "eval_s": 5.0,
                         "plan_ms_per_step": 5.0}) for it, (bs, tr) in enumerate(zip(by_setting, train))]
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return run


def test_peer_rows_are_normalised_by_the_oracle_and_random_rows_of_their_protocol(root: Path) -> None:
    """The peer's planner budget differs from every group's, yet it joins the demo group (same eval protocol) and
    is normalised by its rows: S1 (-610 + 1110) / 1000 = 0.5, S2 (-300 + 1300) / 1000 = 1.0 -> mean 0.75."""
    write_peer_run(root, 0, [{S1: -1700.0, S2: -1700.0}, {S1: -610.0, S2: -300.0}], [-1500.0, -710.0])
    groups = normalised_scores(root, reps=200)[ENV]
    (group,) = [g for g in groups if "pets-mbrl" in g["methods"]]
    assert group["normalised"]
    entry = group["methods"]["pets-mbrl"]
    assert entry["test_norm_mean"][0] == pytest.approx(0.75)
    assert any("peer library" in n and "mbrl 0.2.0" in n for n in group["notes"])
    text = report(root, root / "out", reps=200)
    assert "| pets-mbrl |" in text
    assert "pets-mbrl − vanilla" not in text  # vanilla is at another budget: no pair


def test_instrument_table_shows_the_last_iteration_means(tmp_path: Path) -> None:
    run_a = write_run(tmp_path, "vanilla", 0, [{S1: -900.0, S2: -900.0}], [-800.0])
    run_b = write_run(tmp_path, "vanilla", 1, [{S1: -900.0, S2: -900.0}], [-800.0])
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1110.0, S2: -1300.0}], [-1210.0])
    for run, (imagined, real, k1) in ((run_a, (10.0, 4.0, 0.1)), (run_b, (20.0, 6.0, 0.3))):
        rec = json.loads((run / "metrics.jsonl").read_text())
        rec.update(plan_imagined_return=imagined, plan_real_return=real, test_plan_imagined_return=imagined / 2,
                   test_plan_real_return=real / 2, kstep_mse_reward_dims={"1": k1, "15": 10 * k1}, fresh_nll=-1.5,
                   grad_steps=400, epochs_run=50)
        if run is run_a:  # a newer run: the context's drift and the head switches on the test episodes
            rec.update(test_context_within_share=0.25, test_head_switch_rate=0.5)
        (run / "metrics.jsonl").write_text(json.dumps(rec) + "\n")
    text = report(tmp_path, tmp_path / "out", reps=200)
    (row,) = [line for line in text.splitlines() if line.startswith("| vanilla | 2 | 15 |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3:] == ["15.00", "5.00", "7.50", "2.50", "0.2", "2", "-1.5", "400", "50", "0.25", "0.50"]


def test_learning_vs_budget_table_normalises_every_iteration(root: Path) -> None:
    """domino's seeds at iteration 0 all score (-1700 + 1110) / 1000 = -0.59 on S1 and (-1700 + 1300) / 1000 = -0.4 on
    S2 (IQM: scipy's 25 % trim of the 6 scores keeps -0.59, -0.59, -0.4, -0.4: -0.495) and (-1500 + 1210) / 1000 =
    -0.29 on the train split (means); at iteration 1 the hand-checked fixture's train mean (0.5 + 0.75 + 0) / 3."""
    text = report(root, root / "out", reps=200)
    (row,) = [line for line in text.splitlines() if line.startswith("| domino | 3 |") and " / " in line]
    cells = [c.strip() for c in row.strip("|").split("|")][2:]
    assert cells[1].startswith("0.42 / ")
    train0, test0 = (float(v) for v in cells[0].split(" / "))
    assert train0 == pytest.approx(-0.29) and test0 == pytest.approx(-0.495, abs=0.006)
    assert float(trim_mean([-0.59] * 3 + [-0.4] * 3, 0.25)) == pytest.approx(-0.495)
    assert "| method | seeds | 100 | 200 |" in text


def test_learning_vs_budget_cells_use_the_seeds_that_reached_them(tmp_path: Path) -> None:
    """An unfinished seed ends its row's full cells: vanilla seed 0 has 3 iterations, seed 1 two. Oracle/random
    denominators are 1000; seed 0 scores 0, 0.5, 1 (train and both test settings), seed 1 scores 0, 1. Iteration 1:
    train mean 0.75, test IQM of (0.5, 0.5, 1, 1) = 0.75; iteration 2 is seed 0's alone, marked (1)."""
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    tests = [{S1: -1100.0 + 1000 * f, S2: -1300.0 + 1000 * f} for f in (0.0, 0.5, 1.0)]
    write_run(tmp_path, "vanilla", 0, tests, [-1200.0, -700.0, -200.0])
    write_run(tmp_path, "vanilla", 1, [tests[0], tests[2]], [-1200.0, -200.0])
    text = report(tmp_path, tmp_path / "out", reps=50)
    (row,) = [line for line in text.splitlines() if line.startswith("| vanilla | 2 |") and " / " in line]
    assert [c.strip() for c in row.strip("|").split("|")][2:] == ["0.00 / 0.00", "0.75 / 0.75", "1.00 / 1.00 (1)"]
    assert "| method | seeds | 100 | 200 | 300 |" in text


def drop_evaluations(run: Path, iterations: set[int]) -> None:
    """Rewrite a run's metrics as ``eval.every`` > 1 writes them: no evaluation keys at ``iterations``."""
    eval_keys = ("train_return", "train_return_by_setting", "test_return", "test_return_by_setting",
                 "pred_error_test", "eval_plan_ms_per_step")
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    records = [{k: v for k, v in r.items() if not (r["iteration"] in iterations and k in eval_keys)} for r in records]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def test_rows_with_iterations_not_evaluated_are_scored_at_the_last_evaluated_one(tmp_path: Path) -> None:
    """vanilla seeds 0, 1 evaluated at iterations 1 and 2 of 3 (eval.every 2), tmcl seeds 0, 1 at every one; scores
    0, 0.5, 1 by iteration. Both rows are scored at iteration 2 and pair there (differences 0); the vanilla row's
    iteration 0 is '–' in the per-iteration tables; a run with no evaluation at all (seed 2) is left out."""
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    tests = [{S1: -1100.0 + 1000 * f, S2: -1300.0 + 1000 * f} for f in (0.0, 0.5, 1.0)]
    for method in ("vanilla", "tmcl"):
        for seed in (0, 1):
            run = write_run(tmp_path, method, seed, tests, [-1200.0, -700.0, -200.0])
            if method == "vanilla":
                drop_evaluations(run, {0})
    drop_evaluations(write_run(tmp_path, "vanilla", 2, tests[:1], [-1200.0]), {0})
    assert len([r for r in load_runs(tmp_path) if r.method == "vanilla"]) == 2
    (group,) = normalised_scores(tmp_path, reps=50)[ENV]
    vanilla, tmcl = group["methods"]["vanilla"], group["methods"]["tmcl"]
    assert vanilla["iteration"] == tmcl["iteration"] == 2 and vanilla["seeds"] == [0, 1]
    assert vanilla["test_iqm"][0] == pytest.approx(1.0) and [c["seeds"] for c in vanilla["curve"]] == [0, 2, 2]
    assert [c["test_iqm"] for c in vanilla["curve"]] == [None, pytest.approx(0.5), pytest.approx(1.0)]
    text = report(tmp_path, tmp_path / "out", reps=50)
    assert "| vanilla | 2 | – | 0.50 / 0.50 | 1.00 / 1.00 |" in text  # learning vs budget
    assert "| vanilla | 2 | – | -700.0 ± 0.0 | -200.0 ± 0.0 |" in text  # test return per iteration
    assert "| tmcl − vanilla | 2 | 0.0 ± 0.0 | 0.00 ± 0.00 | +0.00 [+0.00, +0.00] | 0/2 / 0/2 |" in text


def test_scored_iteration_is_the_last_every_seed_evaluated() -> None:
    """Evaluated iterations {1, 3, 4} and {1, 3} (unfinished): scored at 3; {4} and {1, 3} share none: at the
    earliest last evaluation (3), each run at its evaluation nearest before it, else its first."""
    from domino.experiments.report.runs import Run, scored_records

    def run(n: int, done: set[int]) -> Run:
        records = [{"iteration": i, **({"test_return": 0.0} if i in done else {})} for i in range(n)]
        return Run(Path("r"), ENV, "vanilla", "demo", 0, (), records, {})

    a, b, c = run(5, {1, 3, 4}), run(4, {1, 3}), run(5, {4})
    assert scored_records([a, b]) == (3, [3, 3])
    assert scored_records([a]) == (4, [4]) and scored_records([run(5, {1, 3})]) == (3, [3])
    assert scored_records([c, b]) == (3, [4, 3])


def test_suite_table_states_the_claims_from_paired_seeds(tmp_path: Path) -> None:
    """Normalised test scores (both settings alike), seeds 0-2: vanilla 0.5, 0.5, 0.5; tmcl 0.7, 0.7, 0.8; domino
    0.4, 0.5, 0.45. DOMINO − T-MCL = −0.3, −0.2, −0.35: its 95 % t interval lies below 0 (not reproduced); tmcl −
    vanilla = +0.2, +0.2, +0.3 lies above 0; domino − vanilla = −0.1, 0, −0.05 holds 0 (not established)."""
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    scores = {"vanilla": (0.5, 0.5, 0.5), "tmcl": (0.7, 0.7, 0.8), "domino": (0.4, 0.5, 0.45)}
    for method, fs in scores.items():
        for seed, f in enumerate(fs):
            write_run(tmp_path, method, seed, [{S1: -1100.0 + 1000 * f, S2: -1300.0 + 1000 * f}], [-1200.0 + 1000 * f])
    text = report(tmp_path, tmp_path / "out", reps=50)
    assert text.index("## The suite") < text.index(f"## {ENV}")
    (row,) = [line for line in text.splitlines() if line.startswith("| pendulum-m-l | demo |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert "| env | presets | vanilla | tmcl | domino | DOMINO ≥ T-MCL | contexts ≥ vanilla |" in text
    assert cells[2] == f"{-700.0:.1f} ± 0.0 / 0.50 [0.50, 0.50] (3, 100)"  # iteration 0: 100 steps

    def interval(a: str, b: str) -> str:  # the t interval by hand: mean ± t(0.975, 2) · sample std / sqrt(3)
        d = np.subtract(scores[a], scores[b])
        m, half = d.mean(), T_975[2] * d.std(ddof=1) / np.sqrt(3)
        return f"{m:+.2f} [{m - half:+.2f}, {m + half:+.2f}]"

    assert cells[5] == f"not reproduced ({interval('domino', 'tmcl')}, 0/3 seeds ahead)"
    assert cells[6] == f"not established: domino {interval('domino', 'vanilla')}"
    table = text[text.index("Paired differences"):]
    assert f"| tmcl − vanilla | 3 | {1000 * 0.7 / 3:.1f} ± 47.1 | 0.23 ± 0.05 | {interval('tmcl', 'vanilla')} | 3/3 / 3/3 |" in table


def test_suite_table_has_methods_not_sweep_variants(tmp_path: Path) -> None:
    """vanilla and tmcl (seeds 0, 1) beside a sweep variant of vanilla (``vanilla-lr``, variant.yaml): the suite table
    has the two methods as columns and not the variant, which keeps its row in the env's own tables; an env row
    that would hold variants only is not in the suite table."""
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    for method in ("vanilla", "tmcl"):
        for seed in (0, 1):
            write_run(tmp_path, method, seed, [{S1: -600.0, S2: -800.0}], [-700.0])
    variant = write_run(tmp_path, "vanilla", 0, [{S1: -600.0, S2: -800.0}], [-700.0], overrides={"model.lr": 0.5},
                        name="vanilla-lr-demo-s0")
    (variant / "variant.yaml").write_text(yaml.safe_dump({"name": "vanilla-lr", "method": "vanilla", "set": {}}))
    text = report(tmp_path, tmp_path / "out", reps=50)
    suite = text[text.index("## The suite"):text.index(f"## {ENV}")]
    assert "| env | presets | vanilla | tmcl | DOMINO ≥ T-MCL | contexts ≥ vanilla |" in suite
    assert "vanilla-lr" not in suite and "| vanilla-lr | 1 |" in text[text.index(f"## {ENV}"):]
    only_variants = tmp_path / "variants"
    for name in ("oracle-demo-s0", "random-demo-s0", "vanilla-lr-demo-s0"):
        shutil.copytree(tmp_path / "pendulum-m-l" / name, only_variants / "pendulum-m-l" / name)
    assert "## The suite" not in report(only_variants, only_variants / "out", reps=50)


def test_suite_table_without_common_seeds_says_not_measured(root: Path) -> None:
    """The fixture: domino (seeds 0-2) and tmcl (0, 1) at the demo budget, no vanilla there; one seed of
    oracle-context (privileged, last column). DOMINO − T-MCL on seeds 0, 1: 0.5 − 1.0 and 0.75 − 0.0."""
    text = report(root, root / "out", reps=50)
    (row,) = [line for line in text.splitlines() if line.startswith("| pendulum-m-l | demo |")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert "| env | presets | tmcl | domino | oracle-context (privileged) | DOMINO ≥ T-MCL |" in text
    half = T_975[1] * np.std([-0.5, 0.75], ddof=1) / np.sqrt(2)
    assert cells[5] == f"not established ({0.125:+.2f} [{0.125 - half:+.2f}, {0.125 + half:+.2f}], 1/2 seeds ahead)"
    assert cells[6] == "not measured"
    assert cells[4] == "-305.0 / 0.90 (1, 200)"  # test returns -210, -400; iteration 1: 200 env steps


def test_a_variant_equal_to_a_presets_plain_run_is_that_methods_row(tmp_path: Path) -> None:
    """A sweep variant (variant.yaml) whose config is another preset's plain run field for field reports under its
    method and that preset (it pairs with the other methods there); a variant that changes something, or equals
    its own preset's plain run (N = 2 of an N sweep), keeps its own row."""
    run = {S1: -600.0, S2: -800.0}
    same = write_run(tmp_path, "vanilla", 0, [run], [-700.0], overrides={"model.max_batches_per_epoch": 0},
                     preset="paper-model", name="vanilla-full-paper-model-s0")
    other = write_run(tmp_path, "vanilla", 0, [run], [-700.0], overrides={"model.lr": 0.5}, preset="paper-model",
                      name="vanilla-lr-paper-model-s0")
    own = write_run(tmp_path, "vanilla", 0, [run], [-700.0], preset="paper-model", name="vanilla-plain-paper-model-s0")
    for run_dir, name in ((same, "vanilla-full"), (other, "vanilla-lr"), (own, "vanilla-plain")):
        (run_dir / "variant.yaml").write_text(yaml.safe_dump({"name": name, "method": "vanilla", "set": {}}))
    rows = {r.path.name: (r.method, r.preset) for r in load_runs(tmp_path)}
    assert rows == {same.name: ("vanilla", "mujoco"), other.name: ("vanilla-lr", "paper-model"),
                    own.name: ("vanilla-plain", "paper-model")}  # its own preset's plain run: a named sweep point


def test_context_table_reads_what_domino_visualize_wrote(root: Path) -> None:
    """Runs with visualize/visualize.json get a row: the mean DCI scores and whole-context probe R² over them."""
    def write(run: str, d: float, c: float, r2: list[float]) -> None:
        out = root / "pendulum-m-l" / run / "visualize"
        out.mkdir()
        (out / "visualize.json").write_text(json.dumps({
            "iteration": 1, "policy": "random", "score": {"disentanglement": d, "completeness": c},
            "probe": {"confounders": ["mass", "length"], "r2": [[0.9, 0.0], [0.1, 0.8], r2]}}))
    write("domino-demo-s0", 0.5, 0.7, [0.9, 0.6])
    write("domino-demo-s1", 0.3, 0.5, [0.7, 0.2])
    text = report(root, root / "out")
    assert "| domino | 2 | 1 | random | 0.40 | 0.60 | 0.80 | 0.40 |" in text
    assert "| method | runs | iteration | policy | disentanglement | completeness | R² mass | R² length |" in text
    assert "| tmcl | " not in text.split("What the contexts encode")[1].split("\n\n")[1]


def test_a_cut_scores_every_run_at_the_last_iteration_within_the_budget(tmp_path: Path) -> None:
    """``max_env_steps``: a 3-iteration run (100, 200, 300 env steps) cut at 250 is scored at iteration 1 and is the
    run of 2 iterations (its config says so); a 6-iteration sweep variant of ``paper-model`` + full epochs cut at
    5 iterations is ``mujoco``'s plain run; the reference rows (0 env steps) stay; a run with no iteration within
    the budget is left out; the report says how it cut, and reads several roots as one."""
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    tests = [{S1: -1100.0 + 1000 * f, S2: -1300.0 + 1000 * f} for f in (0.0, 0.5, 1.0)]
    write_run(tmp_path, "vanilla", 0, tests, [-1200.0, -700.0, -200.0])
    runs = {r.path.name: r for r in load_runs(tmp_path, max_env_steps=250)}
    assert [len(runs[n].records) for n in ("oracle-demo-s0", "random-demo-s0", "vanilla-demo-s0")] == [1, 1, 2]
    assert runs["vanilla-demo-s0"].config["iterations"] == 2
    assert load_runs(tmp_path)[-1].config["iterations"] == C.build_config(ENV, "vanilla", "demo").iterations
    assert {r.path.name for r in load_runs(tmp_path, max_env_steps=50)} == {"oracle-demo-s0", "random-demo-s0"}
    (group,) = normalised_scores(tmp_path, reps=50, max_env_steps=250)[ENV]
    assert group["methods"]["vanilla"]["iteration"] == 1 and group["methods"]["vanilla"]["test_iqm"][0] == pytest.approx(0.5)
    # a 6-iteration variant of paper-model with full epochs: cut at 5 iterations it is `mujoco`'s plain run
    long = [tests[0]] * 6
    other = tmp_path / "more"
    variant = write_run(other, "vanilla", 1, long, [-1200.0] * 6, preset="paper-model", name="vanilla-full-paper-model-s1",
                        overrides={"model.max_batches_per_epoch": 0, "iterations": 6})
    (variant / "variant.yaml").write_text(yaml.safe_dump({"name": "vanilla-full", "method": "vanilla", "set": {}}))
    assert C.build_config(ENV, "vanilla", "mujoco").iterations == 5
    ((r_full,), (r_cut,)) = load_runs(other), load_runs(other, max_env_steps=500)
    assert (r_full.method, r_full.preset, len(r_full.records)) == ("vanilla-full", "paper-model", 6)
    assert (r_cut.method, r_cut.preset, len(r_cut.records)) == ("vanilla", "mujoco", 5)
    text = report([tmp_path, other], tmp_path / "out", reps=50, max_env_steps=250)
    assert text.startswith(f"# Results under `{tmp_path}`, `{other}`\n")
    assert "within 250 env steps collected (`domino report --at-steps 250`)" in text
    assert "| vanilla | 1 | 1 |" in text  # the demo-budget row, scored at iteration 1


def test_a_cut_run_ignores_what_domino_visualize_wrote_at_another_iteration(root: Path) -> None:
    """visualize.json of the final model (iteration 1) is not the cut run's (iteration 0): no context row."""
    out = root / "pendulum-m-l" / "domino-demo-s0" / "visualize"
    out.mkdir()
    (out / "visualize.json").write_text(json.dumps({
        "iteration": 1, "policy": "random", "score": {"disentanglement": 0.5, "completeness": 0.5},
        "probe": {"confounders": ["mass", "length"], "r2": [[0.9, 0.0], [0.1, 0.8], [0.9, 0.6]]}}))
    assert "What the contexts encode" in report(root, root / "out", reps=20)
    assert "What the contexts encode" not in report(root, root / "out2", reps=20, max_env_steps=150)


def test_a_row_with_fewer_iterations_ends_early_in_the_iteration_table(tmp_path: Path) -> None:
    """An unfinished row (1 iteration) beside a finished one (2) does not cut the finished row's columns."""
    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    write_run(tmp_path, "vanilla", 0, [{S1: -900.0, S2: -900.0}, {S1: -500.0, S2: -700.0}], [-800.0, -600.0])
    write_run(tmp_path, "tmcl", 0, [{S1: -800.0, S2: -800.0}], [-700.0])
    lines = report(tmp_path, tmp_path / "out", reps=20).splitlines()
    assert "| vanilla | 1 | -900.0 ± 0.0 | -600.0 ± 0.0 |" in lines and "| tmcl | 1 | -800.0 ± 0.0 |  |" in lines
    assert any(line.endswith("each row's last iteration: tmcl 0.1, vanilla 0.05") for line in lines)


def test_two_runs_of_one_seed_in_a_row_are_refused_and_one_directory_under_two_roots_counts_once(tmp_path: Path) -> None:
    """Two runs of seed 0 of one method at one budget (here `demo` and a 2-iteration `demo`: the same planner) would
    count as two seeds: refused, naming both; a run read through two roots (one inside the other) is one run."""
    from domino.runs import RunDirError

    write_run(tmp_path, "oracle", 0, [{S1: -100.0, S2: -300.0}], [-200.0])
    write_run(tmp_path, "random", 0, [{S1: -1100.0, S2: -1300.0}], [-1200.0])
    write_run(tmp_path, "vanilla", 0, [{S1: -600.0, S2: -800.0}] * 2, [-700.0] * 2)
    (group,) = normalised_scores(report_root := tmp_path, reps=20)[ENV]
    assert group["methods"]["vanilla"]["seeds"] == [0]
    assert "| vanilla | 1 |" in report([report_root, report_root / "pendulum-m-l"], tmp_path / "out", reps=20)
    write_run(tmp_path, "vanilla", 0, [{S1: -600.0, S2: -800.0}], [-700.0], overrides={"iterations": 1},
              name="vanilla-short-s0")
    with pytest.raises(RunDirError, match=r"vanilla-demo-s0' and .*vanilla-short-s0' are both seed 0 of vanilla"):
        normalised_scores(tmp_path, reps=20)
