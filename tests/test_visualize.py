"""`domino visualize` (appendix F) on a smoke run, the disentanglement score on synthetic contexts, the F.1/F.2
settings; and the two pieces of issue 12 that live elsewhere: sweep ``variants`` (the N-sensitivity config, E.3)
and the report's prediction-error figure (E.1)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from domino import config as C
from domino.cli import app
from domino.experiments import visualize as vis
from domino.experiments.modelbench import r2_matrix
from domino.training.loop import train

ROOT = Path(__file__).parents[1]
TINY = ["collect.episode_length=30", "eval.episode_length=10", "model.epochs=2"]
SMALL = dict(episode_length=20, episodes=2, sweep_episodes=2, max_values=3, points_per_setting=40)
runner = CliRunner()


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("vis") / "domino-smoke-s0"
    cfg = C.build_config("pendulum-m-l", "domino", "smoke", 0, C.parse_overrides(TINY))
    train(cfg, run, progress=False, log=lambda m: None)
    return run


# ----------------------------------------------------------------------------------------------
# on a smoke run
# ----------------------------------------------------------------------------------------------
def test_visualize_smoke_run_writes_every_figure_and_the_probe(smoke_run, tmp_path):
    out = tmp_path / "vis"
    payload = vis.run_visualize(smoke_run, out, policy="agent", **SMALL)  # the run's MPC agent
    assert set(payload["figures"]) == {"tsne.png", "pca.png", "vary.png", "probe.png"}
    for name in (*payload["figures"], "visualize.json", "visualize.md"):
        assert (out / name).stat().st_size > 500, name
    n = C.build_config("pendulum-m-l", "domino", "smoke").model.num_contexts
    assert payload["contexts"] == [f"c{i + 1}" for i in range(n)] + ["whole"] and payload["confounders"] == ["length", "mass"]
    r2 = np.array(payload["probe"]["r2"], dtype=float)
    assert r2.shape == (n + 1, 2)  # N contexts (+ the whole context) x confounders
    assert not np.isnan(r2).any() and (r2 <= 1.0).all()  # R² in [-inf, 1]
    d = payload["score"]["disentanglement"]
    assert np.isnan(d) or 0.0 <= d <= 1.0
    eta = np.array(payload["eta_squared"]["values"], dtype=float)
    assert eta.shape == (n + 1, 2) and ((eta >= 0) & (eta <= 1 + 1e-9)).all()
    saved = json.loads((out / "visualize.json").read_text())
    assert saved["policy"] == "agent" and np.allclose(saved["probe"]["r2"], payload["probe"]["r2"])
    md = (out / "visualize.md").read_text()
    assert "DCI D" in md and "![tsne.png](tsne.png)" in md and "| c1 |" in md
    # 5 settings x 2 episodes + 2 sweeps x 3 values x 2 episodes, windows with a full 10-step history
    assert payload["windows"] == (5 * 2 + 2 * 3 * 2) * (20 - 10)


def test_cli_random_policy_and_bad_input(smoke_run, tmp_path):
    result = runner.invoke(app, ["visualize", str(smoke_run), "--out", str(tmp_path / "v"), "--policy", "random",
                                 "--no-tsne", "--episode-length", "15", "--episodes", "2", "--max-values", "2"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "v" / "pca.png").exists() and not (tmp_path / "v" / "tsne.png").exists()
    assert "Disentanglement (DCI D)" in result.output
    vanilla = tmp_path / "vanilla"
    train(C.build_config("pendulum-m-l", "vanilla", "smoke", 0, C.parse_overrides([*TINY, "iterations=1"])), vanilla,
          progress=False, log=lambda m: None)
    for args, needle in (([str(tmp_path / "nope")], "does not exist"),
                         ([str(vanilla)], "no context"),
                         ([str(smoke_run), "--policy", "bogus"], "unknown policy"),
                         ([str(smoke_run), "--episode-length", "5"], "history")):
        bad = runner.invoke(app, ["visualize", *args, "--out", str(tmp_path / "bad")])
        assert bad.exit_code == 2 and needle in bad.stderr, (args, bad.output)


# ----------------------------------------------------------------------------------------------
# the score on synthetic contexts
# ----------------------------------------------------------------------------------------------
def _synthetic(seed: int = 0, episodes_per_env: int = 4, windows: int = 20):
    """Confounders u0, u1 on a 4 x 4 grid of envs; per window contexts built from them (3 dims each) + noise."""
    rng = np.random.default_rng(seed)
    rows, fit, episode = [], [], []
    e = 0
    for a in np.linspace(0.5, 1.5, 4):
        for b in np.linspace(0.5, 1.5, 4):
            for k in range(episodes_per_env):
                rows += [(a, b)] * windows
                fit += [k < episodes_per_env // 2] * windows
                episode += [e] * windows
                e += 1
    y = np.array(rows)
    f = lambda v: np.stack([v, v**2, np.sin(3 * v)], 1)  # noqa: E731  a nonlinear code of one confounder
    noise = lambda: 0.05 * rng.normal(size=(len(y), 3))  # noqa: E731
    code0, code1 = f(y[:, 0]) + noise(), f(y[:, 1]) + noise()
    return y, np.array(fit), np.array(episode), code0, code1, noise


def _score(x, y, fit, episode):
    r2 = r2_matrix(x, y, [slice(0, 3), slice(3, 6)], fit, episode)
    return r2, vis.dci_scores(r2)


def test_score_ranks_disentangled_above_shuffled():
    y, fit, episode, code0, code1, noise = _synthetic()
    r2_dis, dis = _score(np.concatenate([code0, code1], 1), y, fit, episode)  # c_0 <- u0, c_1 <- u1
    assert r2_dis.shape == (2, 2) and r2_dis[0, 0] > 0.9 and r2_dis[1, 1] > 0.9 and abs(r2_dis[0, 1]) < 0.1
    _, swapped = _score(np.concatenate([code1, code0], 1), y, fit, episode)  # c_0 <- u1, c_1 <- u0: as disentangled
    mixed = np.concatenate([code0[:, :2], code1[:, :1], code1[:, 1:], code0[:, 2:]], 1)  # each c_i holds both
    _, shuffled = _score(mixed, y, fit, episode)
    assert dis["disentanglement"] > 0.9 and dis["completeness"] > 0.9
    assert swapped["disentanglement"] == pytest.approx(dis["disentanglement"], abs=0.02)  # a relabelling
    assert dis["disentanglement"] > shuffled["disentanglement"] + 0.3
    # an entangled c_0 (both confounders) with a dead c_1: the R² gap calls it perfect, DCI's D does not
    r2_ent, ent = _score(np.concatenate([np.concatenate([code0[:, :2], code1[:, :1]], 1), noise()], 1), y, fit, episode)
    assert vis.r2_gap(r2_ent) > 0.5 and ent["disentanglement"] < 0.3
    assert np.isnan(vis.dci_scores(np.full((2, 2), -0.5))["disentanglement"])  # nothing informative


def test_eta_squared():
    v = np.repeat([0.0, 1.0], 50)
    assert vis.eta_squared(np.stack([v, -v], 1), v) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    assert vis.eta_squared(rng.normal(size=(100, 3)), v) < 0.1


def test_settings_span_train_and_test():
    f2 = vis.f2_settings("pendulum-m-l")
    assert [s["split"] for s in f2] == ["train"] * 3 + ["test"] * 2
    assert [s["values"] for s in f2] == [{"mass": 0.75, "length": 0.75}, {"mass": 1.0, "length": 1.0},
                                         {"mass": 1.25, "length": 1.25}, {"mass": 0.5, "length": 1.5},
                                         {"mass": 1.5, "length": 0.5}]
    f1 = vis.f1_sweeps("pendulum-m-l", max_values=7)
    assert f1["mass"]["fixed"] == {"length": 1.0} and f1["length"]["fixed"] == {"mass": 1.0}
    assert len(f1["mass"]["values"]) == 7 and f1["mass"]["values"][0] == 0.5 and f1["mass"]["values"][-1] == 1.5
    leg = vis.f1_sweeps("crippledant-m-d")["leg"]
    assert leg["values"] == [0.0, 1.0, 2.0, 3.0] and leg["fixed"] == {"mass": 1.0, "damping": 1.0}


# ----------------------------------------------------------------------------------------------
# E.3: sweep variants and the N-sensitivity config; E.1: the report's prediction-error figure
# ----------------------------------------------------------------------------------------------
def test_n_sensitivity_config_plans_one_run_directory_per_variant(tmp_path):
    from domino.experiments.sweep import load_sweep_file, plan_trials

    spec = load_sweep_file(ROOT / "benchmarks" / "sweeps" / "n_sensitivity.yaml")
    trials = plan_trials(spec["envs"], spec["methods"], spec["seeds"], spec["preset"],
                         {**spec["set"], "model.num_contexts": 7}, tmp_path)  # a variant's own set wins
    by = {t.run_dir.relative_to(tmp_path).as_posix(): t for t in trials}
    names = {f"crippledant-m-d/{m}-fast-s{s}" for m in ("tmcl", "oracle", "random", "domino-N1", "domino-N2",
                                                        "domino-N3", "domino-N4") for s in range(3)}
    assert set(by) == names
    for n in range(1, 5):
        t = by[f"crippledant-m-d/domino-N{n}-fast-s0"]
        assert t.cfg.method == "domino" and t.cfg.model.num_contexts == n and t.variant.name == f"domino-N{n}"
    assert by["crippledant-m-d/tmcl-fast-s1"].variant is None


def test_bad_variants_are_config_errors(tmp_path):
    from domino.experiments.sweep import load_sweep_file

    for variants, needle in (("[{name: domino, method: domino}]", "a method's name"),
                             ("[{name: a, method: domino}, {name: a, method: tmcl}]", "used twice"),
                             ("[{name: 'a b', method: domino}]", "must be letters"),
                             ("[{name: a}]", "must be a mapping with keys"),
                             ("[{name: a, method: nope}]", "unknown method"),
                             ("{name: a}", "must be a list")):
        path = tmp_path / "s.yaml"
        path.write_text(f"envs: [pendulum-m-l]\nmethods: [tmcl]\nvariants: {variants}\n")
        with pytest.raises(C.ConfigError, match=needle):
            load_sweep_file(path)


def _fake_run(root: Path, name: str, method: str, seed: int, errors: list[float], variant: str | None = None) -> None:
    run = root / "pendulum-m-l" / name
    run.mkdir(parents=True)
    cfg = C.to_dict(C.build_config("pendulum-m-l", method, "smoke", seed))
    (run / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    if variant:
        (run / "variant.yaml").write_text(yaml.safe_dump({"name": variant, "method": method, "set": {}}))
    recs = [{"iteration": i, "env_steps": 50 * (i + 1), "train_return": -1.0, "test_return": -1.0,
             "test_return_by_setting": {"mass=0.5,length=0.5": -1.0}, "pred_error_test": e} for i, e in enumerate(errors)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_report_rows_per_variant_and_the_prediction_error_figure(tmp_path):
    from domino.experiments.report import report

    for s in (0, 1):
        _fake_run(tmp_path, f"domino-N1-smoke-s{s}", "domino", s, [0.5, 0.2, 0.1 + s / 100], variant="domino-N1")
        _fake_run(tmp_path, f"domino-N2-smoke-s{s}", "domino", s, [0.4, 0.1, 0.05], variant="domino-N2")
        _fake_run(tmp_path, f"tmcl-smoke-s{s}", "tmcl", s, [0.6, 0.3, 0.2])
    text = report(tmp_path, tmp_path / "out", reps=100)
    for label in ("domino-N1", "domino-N2", "tmcl"):
        assert f"| {label} | 2 | 2 |" in text  # one row each, 2 seeds, iteration 2
    png = tmp_path / "out" / "domino_Pendulum-m-l-v0_pred_error.png"
    assert png.stat().st_size > 10_000 and f"![prediction error]({png.name})" in text
