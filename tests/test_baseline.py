"""`domino baseline`: oracle/random reference rows as run directories with a learned run's metrics keys."""

import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from domino import config as C
from domino.cli import app
from domino.envs.classic import PENDULUM_MAX_TORQUE
from domino.experiments.baseline import run_baseline
from domino.runs import read_metrics
from domino.training.evaluation import evaluate_run
from domino.training.loop import train

runner = CliRunner()
LEARNED_KEYS = {"iteration", "env_steps", "wall_s", "train_return", "train_return_by_setting", "test_return",
                "test_return_by_setting", "pred_error_test", "collect_s", "train_s", "eval_s", "plan_ms_per_step",
                "plan_s", "eval_plan_ms_per_step"}
SHORT = ["collect.episode_length=10", "eval.episode_length=12"]


def test_baseline_config_has_no_model_and_one_iteration():
    cfg = C.build_config("pendulum-m-l", "oracle", "fast", 3, C.parse_overrides(["model.lr=1e-3", "iterations=7"]))
    assert cfg.model is None and cfg.iterations == 1 and cfg.method == "oracle"  # config.yaml: model: {}
    opt = cfg.planner.optimizer
    assert (opt.population, opt.horizon, opt.iterations, opt.elites) == (64, 15, 3, 8)
    with pytest.raises(C.ConfigError, match="reference agent"):
        train(cfg, "unused", progress=False)


def test_random_baseline_run_dir_matches_a_learned_run(tmp_path):
    cfg = C.build_config("pendulum-m-l", "random", "smoke", 0, C.parse_overrides(SHORT))
    rec = run_baseline(cfg, tmp_path / "random", log=lambda m: None)
    lines = read_metrics(tmp_path / "random")
    assert lines == json.loads(json.dumps(rec)) and len(lines) == 1
    assert LEARNED_KEYS <= set(lines[0]) and lines[0]["iteration"] == 0 and lines[0]["env_steps"] == 0
    assert lines[0]["pred_error_test"] is None
    assert len(lines[0]["test_return_by_setting"]) == 4  # the corners of (mass, length)
    # pendulum rewards lie in [-(π² + 0.1·8² + 0.001·2²), 0] per step
    floor = -(np.pi**2 + 0.1 * 64 + 0.001 * PENDULUM_MAX_TORQUE**2) * 12
    assert all(floor <= v <= 0 for v in lines[0]["test_return_by_setting"].values())
    learned = train(C.build_config("pendulum-m-l", "vanilla", "smoke", 0, C.parse_overrides(SHORT + ["iterations=1"])),
                    tmp_path / "vanilla", progress=False, log=lambda m: None)
    assert LEARNED_KEYS <= set(learned[0])
    # same protocol: the same test settings and the same train-split settings as the learned run
    assert set(learned[0]["test_return_by_setting"]) == set(lines[0]["test_return_by_setting"])
    assert set(learned[0]["train_return_by_setting"]) == set(lines[0]["train_return_by_setting"])
    # rerun: nothing recomputed
    before = (tmp_path / "random" / "metrics.jsonl").read_bytes()
    assert run_baseline(cfg, tmp_path / "random", log=lambda m: None) == rec
    assert (tmp_path / "random" / "metrics.jsonl").read_bytes() == before
    ev = evaluate_run(tmp_path / "random", "test", episodes=1)
    assert ev["method"] == "random" and ev["pred_error"] is None and len(ev["return_by_setting"]) == 4


def test_baseline_cli_writes_config_and_refuses_bad_input(tmp_path):
    out = tmp_path / "r"
    res = runner.invoke(app, ["baseline", "--agent", "random", "--env", "pendulum-m-l", "--preset", "smoke",
                              "--out", str(out), *sum((["--set", s] for s in SHORT), [])])
    assert res.exit_code == 0, res.output
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["method"] == "random" and saved["model"] == {}
    res = runner.invoke(app, ["evaluate", str(out), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["pred_error"] is None
    for args, needle in [
        (["baseline", "--agent", "nope", "--env", "pendulum-m-l"], "unknown agent 'nope'; valid agents: oracle, random"),
        (["baseline", "--agent", "random", "--env", "nope"], "unknown env"),
        (["train", "--env", "pendulum-m-l", "--method", "oracle"], "use `domino baseline --agent oracle`"),
    ]:
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and res.stderr.count("error:") == 1 and needle in res.stderr, res.stderr



def test_oracle_baseline_beats_random_and_refuses_unknown_dynamics(tmp_path, monkeypatch):
    over = C.parse_overrides(["eval.episode_length=60", "planner.population=64", "planner.horizon=15"])
    oracle = run_baseline(C.build_config("pendulum-m-l", "oracle", "smoke", 0, over), tmp_path / "o", log=lambda m: None)[0]
    rand = run_baseline(C.build_config("pendulum-m-l", "random", "smoke", 0, over), tmp_path / "r", log=lambda m: None)[0]
    assert set(oracle["test_return_by_setting"]) == set(rand["test_return_by_setting"])
    # on every test corner the true-dynamics planner beats uniform actions (60 steps from hanging)
    for key, value in oracle["test_return_by_setting"].items():
        assert value > rand["test_return_by_setting"][key] + 20, key
    # 60 test-batch control steps, each planned in eval_plan_ms_per_step ms, fit inside the evaluation's eval_s seconds
    assert 0 < 60 * oracle["eval_plan_ms_per_step"] <= 1e3 * oracle["eval_s"] and oracle["pred_error_test"] is None
    # an env family without a true-dynamics model: one error line, exit 2
    from domino.envs import registry

    from domino.envs.classic import PendulumEnv

    class CustomPendulum(PendulumEnv):
        pass

    info = registry.EnvInfo("domino/CustomPendulum-m-l-v0", f"{__name__}:CustomPendulumEnv", 200,
                            registry.get_reward_fn("pendulum-m-l"))
    monkeypatch.setitem(registry.ENVS, info.id, info)
    monkeypatch.setitem(globals(), "CustomPendulumEnv", CustomPendulum)
    res = runner.invoke(app, ["baseline", "--agent", "oracle", "--env", "custompendulum-m-l", "--preset", "smoke",
                              "--out", str(tmp_path / "c")])
    assert res.exit_code == 2 and res.stderr.count("error:") == 1
    assert "has no true-dynamics model for the oracle agent" in res.stderr


TIMINGS = ("wall_s", "eval_s", "eval_plan_ms_per_step")


def test_a_killed_baseline_resumes_after_its_test_split_with_the_same_record(tmp_path, monkeypatch):
    import domino.experiments.baseline as B

    cfg = C.build_config("pendulum-m-l", "oracle", "smoke", 0, C.parse_overrides(SHORT))
    whole = run_baseline(cfg, tmp_path / "whole", log=lambda m: None)[0]

    def killed(*args, **kwargs):
        raise KeyboardInterrupt  # the process dies while the train split runs

    monkeypatch.setattr(B, "evaluate_train_split", killed)
    with pytest.raises(KeyboardInterrupt):
        run_baseline(cfg, tmp_path / "cut", log=lambda m: None)
    assert read_metrics(tmp_path / "cut") == [] and (tmp_path / "cut" / B.TEST_PART).is_file()
    monkeypatch.undo()
    test_calls = []
    monkeypatch.setattr(B, "evaluate_test_split", lambda *a, **k: test_calls.append(a))
    logs = []
    resumed = run_baseline(cfg, tmp_path / "cut", log=logs.append)[0]
    assert test_calls == [] and any("the test split is done" in m for m in logs)  # the test split is not rerun
    assert {k: v for k, v in resumed.items() if k not in TIMINGS} == {k: v for k, v in whole.items() if k not in TIMINGS}
    assert not (tmp_path / "cut" / B.TEST_PART).exists() and read_metrics(tmp_path / "cut") == [resumed]


def test_a_corrupt_test_split_file_is_refused_by_name(tmp_path):
    from domino.experiments.baseline import TEST_PART
    from domino.runs import RunDirError

    cfg = C.build_config("pendulum-m-l", "random", "smoke", 0, C.parse_overrides(SHORT))
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / TEST_PART).write_text('{"mean_return": 1.0}\n')
    with pytest.raises(RunDirError, match=f"{TEST_PART}.* is not a baseline's test split"):
        run_baseline(cfg, tmp_path / "r", log=lambda m: None)
