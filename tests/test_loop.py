"""The model-based loop end to end on tiny runs: run directory, evaluate, determinism, resume (kills: test_crash_points)."""

import json

import numpy as np
import pytest
import yaml

from domino import config as C
from domino.data import TrajectoryStore
from domino.runs import RunDirError, load_checkpoint, read_metrics
from domino.training.evaluation import evaluate_run
from domino.training.loop import TIMING_KEYS, train

TIMING = TIMING_KEYS
REQUIRED = {"iteration", "env_steps", "wall_s", "train_return", "test_return", "test_return_by_setting",
            "pred_error_test", "loss_pred", "collect_s", "train_s", "plan_ms_per_step"}


def smoke(method="domino", env="pendulum-m-l", **over):
    items = [f"{k}={v}" for k, v in {"iterations": 2, "collect.episode_length": 15, "eval.episode_length": 10, **over}.items()]
    return C.build_config(env, method, "smoke", 0, C.parse_overrides(items))


def strip(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


@pytest.mark.parametrize("method", ["vanilla", "cadm", "tmcl", "mino", "domino", "oracle-context", "ria"])
def test_tiny_run_of_every_method_makes_a_valid_run_dir(tmp_path, method):
    cfg = smoke(method)
    records = train(cfg, tmp_path / "run", progress=False, log=lambda m: None)
    run = tmp_path / "run"
    assert {p.name for p in run.iterdir()} >= {"config.yaml", "metrics.jsonl", "checkpoint.pt", "buffer", "tb"}
    assert C.to_dict(C.from_dict(yaml.safe_load((run / "config.yaml").read_text()))) == C.to_dict(cfg)
    lines = read_metrics(run)
    assert [r["iteration"] for r in lines] == [0, 1] and lines == json.loads(json.dumps(records))
    for r in lines:
        assert REQUIRED <= set(r)
        assert len(r["test_return_by_setting"]) == 4  # corners of (mass, length)
        assert np.isfinite(r["test_return"]) and -16.3 * 10 <= r["test_return"] <= 0  # pendulum reward in [-16.3, 0]
    assert lines[-1]["env_steps"] == 2 * 2 * 15 and len(TrajectoryStore.load(run / "buffer")) == 4
    # the last line's evaluation, replayed from the checkpoint: the same test returns and the one-step error of
    # the trained model on exactly those test-split episodes
    from domino.training.build import make_trainer
    from domino.training.evaluation import evaluate_protocol
    from domino.training.rollout import evaluation_settings

    trainer = make_trainer(cfg)
    trainer.load_state_dict(load_checkpoint(run)["trainer"])
    replay = evaluate_protocol(cfg, trainer, 1, evaluation_settings(cfg.env, "test", cfg.eval.settings))
    assert replay.test.by_setting == lines[-1]["test_return_by_setting"]
    assert replay.pred_error_test == lines[-1]["pred_error_test"] == trainer.one_step_error(TrajectoryStore(replay.test.episodes))
    assert any(run.joinpath("tb").iterdir())
    result = evaluate_run(run, "test", episodes=1)
    assert result["iteration"] == 1 and set(result["return_by_setting"]) == set(lines[-1]["test_return_by_setting"])
    # its instruments on longer episodes (full histories): the heads planned with, how much the context moves
    ins = evaluate_run(run, "test", episodes=2, overrides={"eval.episode_length": 45})["instruments"]
    assert ins["plan_starts"] == 8 * 5  # 4 settings x 2 episodes, starts 0, 10, ..., 40 (t + H <= 45, H = 5)
    assert ins["head_share"] is None or sum(ins["head_share"]) == pytest.approx(1.0, abs=1e-3)
    within = ins["context_within_share"]
    if method == "vanilla":
        assert within is None
    elif method == "oracle-context":  # the true confounders: fixed within an episode, different across settings
        assert within == pytest.approx(0.0, abs=1e-9)
    else:
        assert 0.0 < within <= 1.0 + 1e-9


def test_same_seed_same_metrics(tmp_path):
    a = train(smoke("domino"), tmp_path / "a", progress=False, log=lambda m: None)
    b = train(smoke("domino"), tmp_path / "b", progress=False, log=lambda m: None)
    assert strip(a) == strip(b)
    c = train(C.build_config("pendulum-m-l", "domino", "smoke", 1, C.parse_overrides(
        ["iterations=2", "collect.episode_length=15", "eval.episode_length=10"])), tmp_path / "c", progress=False,
        log=lambda m: None)
    assert strip(a) != strip(c)


@pytest.mark.parametrize("method", ["tmcl", "oracle-context"])  # oracle: confounders of the reloaded buffer
def test_extending_a_finished_run_equals_a_longer_run(tmp_path, method):
    long = train(smoke(method, iterations=3), tmp_path / "long", progress=False, log=lambda m: None)
    train(smoke(method, iterations=2), tmp_path / "short", progress=False, log=lambda m: None)
    extended = train(smoke(method, iterations=3), tmp_path / "short", progress=False, log=lambda m: None)
    assert strip(extended) == strip(long)


EVAL_KEYS = {"train_return", "train_return_by_setting", "test_return", "test_return_by_setting", "pred_error_test",
             "eval_plan_ms_per_step"}


def test_eval_every_skips_evaluations_and_changes_nothing_else(tmp_path):
    """eval.every 2 over 4 iterations evaluates iterations 1 and 3 (and the last); the iterations it skips have no
    evaluation keys and no test-episode instruments, and every other number, the evaluated ones included, equals
    the every-iteration run's (the evaluation draws nothing from the training's RNG streams). A run directory
    accepts another eval.every on extension (C.run_identity), and config.yaml holds the key only where set."""
    every = train(smoke("tmcl", iterations=4), tmp_path / "every", progress=False, log=lambda m: None)
    sparse = train(smoke("tmcl", iterations=4, **{"eval.every": 2}), tmp_path / "sparse", progress=False,
                   log=lambda m: None)
    assert [EVAL_KEYS <= set(r) for r in sparse] == [False, True, False, True]
    assert not any(set(r) & EVAL_KEYS or any(k.startswith("test_") for k in r) for r in (sparse[0], sparse[2]))
    assert sparse[0]["eval_s"] == 0.0 and every[0]["eval_s"] > 0
    for a, b in zip(strip(every), strip(sparse)):
        assert {k: v for k, v in a.items() if k in b} == b  # the skipped keys aside, the same record
    assert "every" not in yaml.safe_load((tmp_path / "every" / "config.yaml").read_text())["eval"]
    assert yaml.safe_load((tmp_path / "sparse" / "config.yaml").read_text())["eval"]["every"] == 2
    three = train(smoke("tmcl", iterations=3, **{"eval.every": 5}), tmp_path / "ext", progress=False, log=lambda m: None)
    assert [EVAL_KEYS <= set(r) for r in three] == [False, False, True]  # the last one always
    extended = train(smoke("tmcl", iterations=4), tmp_path / "ext", progress=False, log=lambda m: None)
    assert [EVAL_KEYS <= set(r) for r in extended] == [False, False, True, True]
    assert strip(extended)[-1] == strip(every)[-1]


def test_bad_run_dirs(tmp_path):
    train(smoke("vanilla"), tmp_path / "run", progress=False, log=lambda m: None)
    with pytest.raises(RunDirError, match="another config.*lr"):
        train(smoke("vanilla", **{"model.lr": 0.5}), tmp_path / "run", progress=False, log=lambda m: None)
    with pytest.raises(RunDirError, match="does not exist"):
        evaluate_run(tmp_path / "missing")
    (tmp_path / "run" / "checkpoint.pt").write_bytes(b"garbage")
    with pytest.raises(RunDirError, match="corrupt checkpoint"):
        evaluate_run(tmp_path / "run")
    (tmp_path / "run" / "config.yaml").write_text("{{{ not yaml")
    with pytest.raises(RunDirError, match="corrupt"):
        evaluate_run(tmp_path / "run")


def test_oracle_context_run_gets_the_envs_confounders(tmp_path, monkeypatch):
    import domino.training.evaluation as evaluation
    import domino.training.loop as loop
    from domino.planning import MPCAgent

    seen = []

    def spy(envs, agent, steps, seeds, *args, **kwargs):
        eps = real_rollout(envs, agent, steps, seeds, *args, **kwargs)
        if isinstance(agent, MPCAgent):  # the planner's history carries each env's true values (sorted names)
            names = sorted(envs[0].unwrapped.confounders)
            want = np.array([[e.unwrapped.confounders[n] for n in names] for e in envs], np.float32)
            seen.append((agent.history().confounders.numpy().copy(), want))
            assert [sorted(ep.confounders.items()) for ep in eps] == [sorted(e.unwrapped.confounders.items()) for e in envs]
        return eps

    real_rollout = loop.rollout
    monkeypatch.setattr(loop, "rollout", spy)  # collection
    monkeypatch.setattr(evaluation, "rollout", spy)  # evaluation
    run = tmp_path / "run"
    records = train(smoke("oracle-context"), run, progress=False, log=lambda m: None)
    assert [r["iteration"] for r in records] == [0, 1]
    assert all(np.isfinite(r["test_return"]) and np.isfinite(r["pred_error_test"]) for r in records)
    assert {p.name for p in run.iterdir()} >= {"config.yaml", "metrics.jsonl", "checkpoint.pt", "buffer", "tb"}
    result = evaluate_run(run, "test", episodes=1)
    assert result["method"] == "oracle-context" and np.isfinite(result["pred_error"])
    assert len(seen) >= 3  # collection with the planner, train/test evaluations, evaluate_run
    for got, want in seen:
        np.testing.assert_array_equal(got, want)
    assert any(len({tuple(r) for r in want}) > 1 for _, want in seen)  # different envs, different values


def test_oracle_context_width_is_the_envs_number_of_confounders():
    from domino.training.build import make_trainer

    for env, k in (("pendulum-m-l", 2), ("crippledant-m-d", 3)):
        tr = make_trainer(smoke("oracle-context", env=env))
        assert tr.world_model.context_size == k == tr.num_confounders
    assert make_trainer(smoke("domino")).num_confounders == 0  # learned methods: unchanged checkpoints


def test_evaluation_settings_grid_corners_and_the_release_groups():
    from domino.training.evaluation import evaluate_agent
    from domino.training.rollout import evaluation_settings, setting_key

    grid = evaluation_settings("pendulum-m-l", "test", "grid")
    assert len(grid) == 16 and {s["mass"] for s in grid} == {0.5, 0.7, 1.3, 1.5}
    corners = evaluation_settings("pendulum-m-l", "test", "corners")
    assert corners == [{"mass": m, "length": l} for m in (0.5, 1.5) for l in (0.5, 1.5)]
    low, high = (0.5, 0.7), (1.3, 1.5)
    groups = evaluation_settings("pendulum-m-l", "test", "groups")
    assert groups == [{"mass": m, "length": l} for m in (low, high) for l in (low, high)]
    assert [setting_key("pendulum-m-l", s) for s in groups] == [
        "mass=low,length=low", "mass=low,length=high", "mass=high,length=low", "mass=high,length=high"]
    assert setting_key("pendulum-m-l", corners[1]) == "mass=0.5,length=1.5"  # pinned: the env_key, as before
    ant = evaluation_settings("crippledant-m-d", "test", "groups")  # leg's single test value {3}: one group
    assert len(ant) == 4 and all(s["leg"] == (3.0,) for s in ant)
    with pytest.raises(ValueError, match="grid, corners, groups"):
        evaluation_settings("pendulum-m-l", "test", "edges")
    # each episode of a groups setting draws its confounders from that setting's groups at reset
    cfg = C.build_config("pendulum-m-l", "random", "smoke", 0, C.parse_overrides(
        ["eval.settings=groups", "eval.episode_length=3", "eval.episodes_per_setting=6"]))
    res = evaluate_agent(cfg, None, "test", 6, seed=1)
    assert sorted(res.by_setting) == sorted(setting_key("pendulum-m-l", s) for s in groups)
    seen = set()
    for i, ep in enumerate(res.episodes):
        setting = groups[i // 6]
        assert ep.confounders["mass"] in setting["mass"] and ep.confounders["length"] in setting["length"]
        seen.add((ep.confounders["mass"], ep.confounders["length"]))
    assert len(seen) > 4  # values vary within a group (not pinned)
    want = float(np.mean([ep.rew.sum() for ep in res.episodes[6:12]]))  # setting (low, high)
    assert res.by_setting["mass=low,length=high"] == pytest.approx(want)
    assert all(ep.confounders["mass"] in low and ep.confounders["length"] in high for ep in res.episodes[6:12])
    # corners keep today's keys (each episode's env_key)
    res = evaluate_agent(C.build_config("pendulum-m-l", "random", "smoke", 0, C.parse_overrides(["eval.episode_length=3"])),
                         None, "test", 1, seed=1)
    assert sorted(res.by_setting) == sorted(ep.env_key for ep in res.episodes) and len(res.by_setting) == 4


def test_grid_evaluates_all_16_pendulum_settings_and_corners_the_readme_4(tmp_path):
    """README: ``eval.settings`` grid = every test setting (all 16 for Pendulum), corners = the 4 corners
    (m, l) ∈ {0.5, 1.5}²; the metrics line has one test return per setting, keyed like the env key."""
    values = ("0.5", "0.7", "1.3", "1.5")
    for mode, want in (("grid", {f"mass={m},length={l}" for m in values for l in values}),
                       ("corners", {f"mass={m},length={l}" for m in ("0.5", "1.5") for l in ("0.5", "1.5")})):
        cfg = smoke("vanilla", iterations=1, **{"eval.settings": mode, "eval.episode_length": 3, "collect.episode_length": 8})
        (record,) = train(cfg, tmp_path / mode, progress=False, log=lambda m: None)
        assert set(record["test_return_by_setting"]) == want and len(want) == (16 if mode == "grid" else 4)
        assert record["test_return"] == pytest.approx(np.mean(list(record["test_return_by_setting"].values())))
    from domino.training.rollout import evaluation_settings

    counts = {"cartpoleswingup-f-l": (16, 4), "halfcheetah-m-d": (16, 4), "crippledant-m-d": (16, 4),
              "crippledhalfcheetah-m-d": (32, 8)}  # test joint {4, 5}: both are corners
    for env, (n_grid, n_corners) in counts.items():
        assert (len(evaluation_settings(env, "test", "grid")), len(evaluation_settings(env, "test", "corners"))) == (n_grid, n_corners)
    assert evaluation_settings("halfcheetah-m-d", "test", "corners") == [
        {"mass": m, "damping": d} for m in (0.4, 1.6) for d in (0.4, 1.6)]


def test_early_termination_episode_lengths_and_env_steps(tmp_path, monkeypatch):
    """CartPole swing-up terminates at |x| > 2.4: started near the edge and moving out, episodes end early;
    each episode stops at the first step past 2.4, and env_steps is the sum of the collected episodes' lengths."""
    from domino.envs import classic

    real = classic.CartPoleSwingUpEnv._reset_state

    def near_the_edge(self):
        real(self)
        self.state = self.state + np.array([2.1, 1.5, 0.0, 0.0])  # x ≈ 2.1 ± 0.2 moving right at ≈ 1.5 ± 0.2
        return self._obs()

    monkeypatch.setattr(classic.CartPoleSwingUpEnv, "_reset_state", near_the_edge)
    cfg = smoke("tmcl", env="cartpoleswingup-f-l", **{"collect.episode_length": 40, "eval.episode_length": 10})
    records = train(cfg, tmp_path / "run", progress=False, log=lambda m: None)
    store = TrajectoryStore.load(tmp_path / "run" / "buffer")
    lengths = [ep.length for ep in store.episodes]
    assert len(lengths) == 4 and all(n < 40 for n in lengths[:2]), lengths  # random actions cannot stop the cart
    for ep in store.episodes:
        x = ep.obs[:, 0]
        if ep.length < 40:  # terminated: the last obs is the first one off the track
            assert abs(x[-1]) > 2.4 and np.all(np.abs(x[:-1]) <= 2.4)
        else:
            assert np.all(np.abs(x) <= 2.4)
        assert ep.rew.shape == (ep.length,)
    assert [r["env_steps"] for r in records] == [sum(lengths[:2]), sum(lengths)]
    assert [r["episodes"] for r in records] == [2, 4]
    assert records[0]["collect_return"] == pytest.approx(np.mean([ep.rew.sum() for ep in store.episodes[:2]]))


def test_evaluate_with_another_planner_budget(tmp_path):
    """evaluate_run's overrides re-plan the checkpoint's model: the saved values reproduce the plain evaluation
    exactly, another horizon changes the returns, and what the checkpoint fixes (model, method) is refused."""
    run = tmp_path / "run"
    cfg = smoke("vanilla", iterations=1)
    train(cfg, run, progress=False, log=lambda m: None)
    horizon = C.to_dict(cfg)["planner"]["horizon"]
    plain = evaluate_run(run, "test", episodes=1)
    same = evaluate_run(run, "test", episodes=1, overrides={"planner.horizon": horizon})
    assert same["return_by_setting"] == plain["return_by_setting"] and plain["overrides"] == {}
    longer = evaluate_run(run, "test", episodes=1, overrides={"planner.horizon": horizon + 5, "eval.episode_length": 12})
    assert longer["overrides"] == {"planner.horizon": horizon + 5, "eval.episode_length": 12}
    assert set(longer["return_by_setting"]) == set(plain["return_by_setting"])
    assert longer["return_by_setting"] != plain["return_by_setting"]
    with pytest.raises(C.ConfigError, match="cannot override model.lr"):
        evaluate_run(run, overrides={"model.lr": 0.1})
    with pytest.raises(C.ConfigError, match="planner.horizon"):
        evaluate_run(run, overrides={"planner.horizon": "long"})
