"""modelbench: probe R² of the privileged context, zero-change line, k-step vs one-step consistency, CLI errors."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from domino.cli import app
from domino.data import Episode, TrajectoryStore
from domino.envs.registry import ModelSpec
from domino.experiments import modelbench as mb
from domino.methods import METHODS, ModelConfig, model_config
from domino.training.trainer import Trainer

OBS, ACT = 2, 1
SPEC = ModelSpec()
TINY = dict(
    hidden_size=16, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), encoder_hidden=(16, 16, 8), history=4, future=3,
    ensemble_size=2, batch_size=64, lr=3e-3, num_negatives=3, segment_length=5, context_dim=3, num_contexts=1,
    epochs=4,
)
TRAIN_C = (0.5, 1.0, 1.5, 2.0)
TEST_C = (0.25, 2.5)


def synthetic_store(values, episodes: int, T: int = 30, seed: int = 0) -> TrajectoryStore:
    """s'_0 = s_0 + 0.3·c·a + noise, s'_1 = 0.9·s_1 + noise: the action gain is the confounder c."""
    rng = np.random.default_rng(seed)
    store = TrajectoryStore()
    for c in values:
        for _ in range(episodes):
            s = rng.normal(size=OBS)
            obs, act = [s], []
            for _ in range(T):
                a = rng.uniform(-1, 1, ACT)
                s = np.array([s[0] + 0.3 * c * a[0], 0.9 * s[1]]) + 0.01 * rng.normal(size=OBS)
                obs.append(s)
                act.append(a)
            store.add(Episode(np.array(obs, np.float32), np.array(act, np.float32), np.zeros(T, np.float32),
                              f"c={c}", {"c": c}))
    return store


@pytest.fixture(scope="module")
def data():
    return (synthetic_store(TRAIN_C, 3, seed=0), synthetic_store(TEST_C, 4, seed=1),
            synthetic_store(TRAIN_C, 1, seed=2))


def _trainer(method: str, seed: int = 0) -> Trainer:
    return Trainer(model_config(method, **TINY), OBS, ACT, SPEC, seed=seed, num_confounders=1)


@pytest.fixture(scope="module")
def oracle_result(data):
    assert "oracle-context" in METHODS
    train, test, heldout = data
    tr = _trainer("oracle-context")
    return tr, mb.bench_trainer(tr, train, test, heldout, calls=2, ks=(1, 5, 15))


def test_oracle_context_probe_r2_and_centroids(oracle_result):
    _, res = oracle_result
    probe = res["probe"]
    assert probe["confounders"] == ["c"] and probe["rows"] == ["whole"]
    assert probe["r2_raw"][-1][0] > 0.9 and probe["r2_whole"] > 0.9  # its context is the normalised c
    assert probe["centroid_acc"] == 1.0 and probe["centroid_chance"] == 0.5
    assert res["grad_norms"] is None  # no learned encoder
    assert res["train"]["calls"] == 2 and res["train"]["epochs"] == TINY["epochs"]


def test_zero_change_line_equals_hand_computation(oracle_result, data):
    _, res = oracle_result
    _, test, heldout = data
    for c in TEST_C:
        eps = [ep for ep in test.episodes if ep.confounders["c"] == c]
        hand = np.mean(np.concatenate([(ep.obs[1:].astype(np.float64) - ep.obs[:-1]) ** 2 for ep in eps]))
        got = res["settings"][f"c={c}"]["zero_change"]
        assert got == pytest.approx(hand, rel=1e-12)
        assert res["settings"][f"c={c}"]["x_zero_change"] == pytest.approx(res["settings"][f"c={c}"]["one_step"] / hand)
        eps_k = [ep.obs[t + 5].astype(np.float64) - ep.obs[t] for ep in eps for t in range(TINY["history"], 30 - 5 + 1, 10)]
        assert res["settings"][f"c={c}"]["kstep_zero_change"]["5"] == pytest.approx(np.mean(np.square(eps_k)), rel=1e-12)
    hand_train = np.mean(np.concatenate([np.diff(ep.obs.astype(np.float64), axis=0) ** 2 for ep in heldout.episodes]))
    assert res["train_settings"]["zero_change"] == pytest.approx(hand_train, rel=1e-12)
    assert res["test_mean"]["zero_change"] == pytest.approx(np.mean([res["settings"][f"c={c}"]["zero_change"] for c in TEST_C]))


@pytest.mark.parametrize("method", ["tmcl", "oracle-context"])
def test_one_step_open_loop_equals_one_step_error(method, data, oracle_result):
    train, test, _ = data
    if method == "oracle-context":
        tr = oracle_result[0]
    else:
        tr = _trainer(method)
        for n in mb.split_epochs(2, 2):  # the second call assigns heads, so the adaptive choice matters
            tr.train(train, epochs=n)
    for store in (test, train):
        one_step = tr.one_step_error(store)
        k1 = mb.open_loop_errors(tr, store, ks=(1,), stride=1, start_min=0)[1]
        assert k1 == pytest.approx(one_step, rel=1e-5)
        mse, _ = mb.window_scores(tr, store)  # the per-head errors behind the adaptive choice
        heads = mb.adaptive_heads(mse, store)
        assert float(mse.double().gather(1, heads[:, None]).mean()) == pytest.approx(one_step, rel=1e-6)
    ks = mb.open_loop_errors(tr, test, ks=(1, 5, 15), stride=3)
    assert set(ks) == {1, 5, 15} and all(np.isfinite(v) for v in ks.values())
    assert ks[1] < ks[15]  # s' = s + 0.3·c·a compounds: 15 open-loop steps err more than one


def test_domino_groups_and_gradient_norms(data):
    train, test, heldout = data
    tr = Trainer(model_config("domino", **{**TINY, "num_contexts": 2, "epochs": 2}), OBS, ACT, SPEC, seed=0)
    res = mb.bench_trainer(tr, train, test, heldout, calls=2, ks=(1, 5))
    assert res["probe"]["rows"] == ["c1", "c2", "whole"] and len(res["probe"]["r2_raw"]) == 3
    g = res["grad_norms"]
    assert {"pred", "nce", "nce_traj", "nce_cross", "ratio_nce_pred"} <= set(g) and g["pred"] > 0
    options = {"head_assignment": "batch_per_member", "anchor_padding": "full", "positive": "other_episode"}
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    assert set(options) <= fields
    # the trainer's variants: the diagnostic follows them
    tr = Trainer(model_config("domino", **{**TINY, "num_contexts": 2, "epochs": 2, **options}), OBS, ACT, SPEC)
    for n in mb.split_epochs(2, 2):
        tr.train(train, epochs=n)
    g = mb.encoder_grad_norms(tr, train)
    assert g["pred"] > 0 and g["nce"] > 0


def test_correlated_agent_is_ar1_in_the_box():
    agent = mb.CorrelatedAgent(act_dim=2, num_envs=3, seed=0, rho=0.9)
    a = np.stack([agent.act(np.zeros((3, 1))) for _ in range(4000)])  # [T, B, A]
    assert a.min() >= -1 and a.max() <= 1
    x = a[:, 0, 0]
    assert np.corrcoef(x[:-1], x[1:])[0, 1] == pytest.approx(0.9, abs=0.05)


def test_generated_data_is_deterministic_and_behaviour_mixed():
    spec = mb.DataSpec("domino/Pendulum-m-l-v0", episodes=4, episode_length=60, test_episodes=2, heldout_episodes=2)
    a, b = mb.generate_datasets(spec), mb.generate_datasets(spec)
    for name in ("train", "test", "heldout"):
        assert all(np.array_equal(x.obs, y.obs) and np.array_equal(x.act, y.act) for x, y in zip(a[name].episodes, b[name].episodes))
    assert len(a["test"].env_keys()) == 4 and len(a["test"]) == 8  # the 4 corners x 2 episodes, setting by setting
    assert a["test"].episodes_of(a["test"].env_keys()[0]) == [0, 1]
    lag1 = [np.corrcoef(ep.act[:-1, 0], ep.act[1:, 0])[0, 1] for ep in a["train"].episodes]
    assert max(lag1[0::2]) < 0.5 < min(lag1[1::2])  # even: uniform random, odd: AR(1)
    assert spec.key() != dataclasses.replace(spec, seed=1).key()


def test_split_helpers():
    assert mb.parse_seeds("0-2") == [0, 1, 2] and mb.parse_seeds("3,1-2") == [1, 2, 3]
    assert mb.split_epochs(5, 2) == [3, 2] and sum(mb.split_epochs(20, 3)) == 20
    rng = np.random.default_rng(0)
    y = rng.normal(size=(400, 2))
    x = np.concatenate([y @ rng.normal(size=(2, 3)), rng.normal(size=(400, 5))], 1) + 0.01 * rng.normal(size=(400, 8))
    r2 = mb.ridge_r2(x[:200], y[:200], x[200:], y[200:], groups_fit=np.arange(200) // 20)
    assert r2.shape == (2,) and (r2 > 0.99).all()
    assert (mb.ridge_r2(x[:200, 3:], y[:200], x[200:, 3:], y[200:], np.arange(200) // 20) < 0.1).all()  # noise only
    store = synthetic_store((1.0, 2.0), 4, T=5)
    fit = mb.probe_split(store)
    assert fit.tolist() == [True, True, False, False] * 2


runner = CliRunner()


def test_cli_bad_data_dir_is_one_error_line(tmp_path):
    res = runner.invoke(app, ["modelbench", "--data", str(tmp_path)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "not a run directory" in lines[0], res.stderr
    res = runner.invoke(app, ["modelbench", "--env", "pendulum-m-l", "--methods", "nope"])
    assert res.exit_code == 2 and res.stderr.strip().startswith("error: ") and "valid" in res.stderr


def test_cli_end_to_end_on_pendulum(tmp_path):
    out = tmp_path / "out"
    methods = "vanilla,tmcl" + (",oracle-context" if "oracle-context" in METHODS else "")
    res = runner.invoke(app, [
        "modelbench", "--env", "pendulum-m-l", "--methods", methods, "--seeds", "0", "--preset", "smoke",
        "--episodes", "4", "--episode-length", "40", "--test-episodes", "2", "--heldout-episodes", "2",
        "--jobs", "1", "--out", str(out), "--cache", str(tmp_path / "cache"), "--set", "model.epochs=2",
    ])
    assert res.exit_code == 0, res.output
    payload = json.loads((out / "modelbench.json").read_text())
    assert [r["method"] for r in payload["runs"]] == methods.split(",")
    assert (out / "modelbench.png").stat().st_size > 1000
    md = (out / "modelbench.md").read_text()
    assert "| tmcl |" in md and "30-step test" in md and md.strip() in res.stdout
    window = payload["history_probe"]  # fit on the 4 train episodes, scored on the 2 held-out ones
    assert window["confounders"] == ["length", "mass"] and window["history"] == 10
    assert window["delta_action"]["windows"] == [4 * 30, 2 * 30] and window["state_delta_action"]["features"] == 70
    assert all(r2 <= 1.0 for k in ("delta_action", "state_delta_action") for r2 in window[k]["ridge"] + window[k]["mlp"])
    assert "| (Δs, a): the encoder's input | 40 |" in md
    effect = payload["confounder_effect"]
    assert effect["range"] == {"mass": [0.75, 1.25], "length": [0.75, 1.25]} and min(effect["effect"].values()) > 0
    assert "How much each confounder changes one step" in md and "× the step)" in md
    assert len(list((tmp_path / "cache").glob("pendulum-m-l-*/train/episode_*.npz"))) == 4


def test_episodes_per_setting_pins_each_drawn_setting_for_k_episodes():
    spec = mb.DataSpec("domino/Pendulum-m-l-v0", episodes=6, episode_length=20, test_episodes=2, heldout_episodes=2,
                       episodes_per_setting=2)
    train = mb.generate_datasets(spec)["train"]
    keys = [ep.env_key for ep in train.episodes]
    assert len(set(keys)) == 3 and keys[0::2] == keys[1::2]  # 3 distinct settings, 2 consecutive episodes each
    for k in set(keys):  # each env: one uniform-random and one AR(1) episode
        assert train.episodes_of(k) in ([0, 1], [2, 3], [4, 5])
    assert not np.array_equal(train.episodes[0].obs, train.episodes[1].obs)
    plain = dataclasses.replace(spec, episodes_per_setting=1)
    assert spec.key() != plain.key()
    # the default keeps the cache name it had before the field existed
    blob = {**dataclasses.asdict(plain), "version": mb.DATA_VERSION}
    del blob["episodes_per_setting"]
    assert plain.key() == mb.hashlib.sha1(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:10]
    with pytest.raises(ValueError, match="episodes-per-setting"):
        dataclasses.replace(spec, episodes_per_setting=0).validate()


def test_finished_jobs_are_reused_by_a_rerun_with_more_seeds_and_retrained_on_any_change(tmp_path):
    """Each (method, seed) result lands in OUT/jobs/ as it finishes: a rerun into the same folder with one more
    seed trains only that seed (its reused result byte-equal to a retrain: same seeds, same numbers), a changed
    budget or --fresh retrains."""
    kw = dict(env="pendulum-m-l", methods=["vanilla"], preset="smoke", episodes=4, episode_length=40, test_episodes=2,
              heldout_episodes=2, jobs=1, out=tmp_path / "out", cache_dir=tmp_path / "cache")
    logs: list[str] = []
    first = mb.run_modelbench(seeds=[0], overrides={"model.epochs": 2}, log=logs.append, **kw)
    assert len(list((tmp_path / "out" / "jobs").glob("vanilla-s0-*.json"))) == 1 and first["reused"] == 0
    logs.clear()
    second = mb.run_modelbench(seeds=[0, 1], overrides={"model.epochs": 2}, log=logs.append, **kw)
    assert second["reused"] == 1 and any("reusing 1 finished" in m for m in logs), logs
    assert sum("(reused)" in m for m in logs) == 1 and any("vanilla seed 1:" in m for m in logs)
    assert json.dumps(second["runs"][0]) == json.dumps(first["runs"][0])
    assert "(1 (method, seed) results reused" in (tmp_path / "out" / "modelbench.md").read_text()
    fresh = mb.run_modelbench(seeds=[0, 1], overrides={"model.epochs": 2}, log=logs.append, reuse=False, **kw)
    assert fresh["reused"] == 0
    for a, b in zip(fresh["runs"], second["runs"]):  # retrained from the same seeds: the same numbers
        assert a["test_mean"] == b["test_mean"] and a["seed"] == b["seed"]
    changed = mb.run_modelbench(seeds=[0], overrides={"model.epochs": 3}, log=logs.append, **kw)
    assert changed["reused"] == 0 and len(list((tmp_path / "out" / "jobs").glob("vanilla-s0-*.json"))) == 2
