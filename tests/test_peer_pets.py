"""benchmarks/peer_pets.py (the mbrl-lib PETS peer row): our-side helpers without mbrl; the mbrl side where it imports.

mbrl lives in its own venv (benchmarks/peer_pets.py's docstring): in the project's venv the mbrl tests skip.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from domino.runs import PEER_STATE, read_metrics

ROOT = Path(__file__).resolve().parents[1]
CHEETAH = "domino/HalfCheetah-m-d-v0"


def _load():
    spec = importlib.util.spec_from_file_location("peer_pets", ROOT / "benchmarks" / "peer_pets.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


peer = _load()


# ---------------------------------------------------------------------------------------------------
# pure: seeds, settings and keys pair with our loop's; the run-directory format
# ---------------------------------------------------------------------------------------------------
def test_seeds_and_train_settings_are_our_loops():
    from domino import config as C
    from domino.training import evaluation, loop

    for parts in [(0, 4), (0, 1, 3), (7, 2, 5), (0, 1, 2, 9), (123, 0, 1, 0)]:
        assert peer.loop_seed(*parts) == loop._seed(*parts)
    cfg = C.build_config("halfcheetah-m-d", "vanilla", "paper-model", 0)
    for seed in (0, 1, 2):
        assert peer.random_train_settings(CHEETAH, 4, peer.loop_seed(seed, 4)) == evaluation.random_train_settings(
            cfg, 4, loop._seed(seed, 4))


def test_eval_plan_is_the_protocol_of_evaluate_protocol():
    from domino.training import loop
    from domino.training.rollout import evaluation_settings, setting_key

    plan = peer.eval_plan(CHEETAH, 0, 2)
    assert [setting_key(CHEETAH, s) for s, _ in plan["test"]] == [
        "mass=0.4,damping=0.4", "mass=0.4,damping=1.6", "mass=1.6,damping=0.4", "mass=1.6,damping=1.6"]
    assert [s for s, _ in plan["test"]] == evaluation_settings(CHEETAH, "test", "corners")
    assert [seed for _, seed in plan["test"]] == [loop._seed(loop._seed(0, 2, 3), i) for i in range(4)]
    assert [seed for _, seed in plan["train"]] == [loop._seed(loop._seed(0, 2, 5), i) for i in range(4)]
    assert len(plan["train"]) == 4 and all(set(s) == {"mass", "damping"} for s, _ in plan["train"])
    # the train-split settings are the same at every iteration; the reset seeds change
    later = peer.eval_plan(CHEETAH, 0, 3)
    assert [s for s, _ in later["train"]] == [s for s, _ in plan["train"]]
    assert [x for _, x in later["test"]] != [x for _, x in plan["test"]]


def test_collect_seeds_are_our_loops_batches():
    from domino.training import loop

    seeds = peer.collect_seeds(0, 1, 10)
    assert [r for r, _ in seeds] == [loop._seed(0, 1, 2, i) for i in range(10)]
    assert {a for _, a in seeds} == {loop._seed(0, 1, 1, 0)}  # one batch of 10 envs, one agent seed
    twenty = peer.collect_seeds(0, 1, 20)
    assert [a for _, a in twenty] == [loop._seed(0, 1, 1, 0)] * 10 + [loop._seed(0, 1, 1, 10)] * 10


def test_episode_keys_are_setting_keys():
    import domino.envs  # noqa: F401
    from domino.training.rollout import make_envs, setting_key

    setting = {"mass": 0.4, "damping": 1.6}
    env = make_envs(CHEETAH, "test", 1, 5, [setting])[0]
    _, info = env.reset(seed=3)
    assert info["env_key"] == setting_key(CHEETAH, setting) == "mass=0.4,damping=1.6"
    assert peer.mean_by_key(["a", "b", "a"], [1.0, 5.0, 3.0]) == {"a": 2.0, "b": 5.0}


def test_budget_arithmetic():
    assert peer.elites_of(400, 0.16) == 64  # mbrl's CEMOptimizer: ceil(400 * 0.16)
    assert peer.elites_of(100, 0.16) == 16
    assert peer.iterations_for(2000, 10, 200) == 1
    assert peer.iterations_for(10000, 10, 200) == 5
    assert peer.iterations_for(2999, 10, 200) == 1
    with pytest.raises(peer.PeerError, match="less than one iteration"):
        peer.iterations_for(1999, 10, 200)


def test_defaults_are_mbrl_pets_halfcheetah():
    a = peer.parser().parse_args([])
    assert (a.population, a.horizon, a.cem_iterations, a.elite_ratio, a.alpha, a.particles) == (400, 30, 5, 0.16, 0.12, 20)
    assert (a.ensemble_size, a.num_elites, a.num_layers, a.hid_size) == (7, 5, 4, 200)
    assert (a.lr, a.weight_decay, a.batch_size, a.epochs, a.patience, a.validation_ratio) == (
        0.00028, 0.0001, 32, 12, 12, 0.0)
    assert (a.episode_length, a.episodes_per_iteration) == (200, 10)


def test_config_format():
    args = peer.parser().parse_args(["--env", "halfcheetah-m-d", "--seed", "3", "--steps", "4000",
                                     "--population", "100", "--horizon", "15", "--particles", "5"])
    cfg = peer.peer_config(args, "0.2.0")
    assert {k: cfg[k] for k in ("kind", "library", "version", "env", "method", "seed", "iterations")} == {
        "kind": "peer", "library": "mbrl", "version": "0.2.0", "env": CHEETAH, "method": "pets-mbrl", "seed": 3,
        "iterations": 2}
    assert cfg["collect"] == {"episodes": 10, "episode_length": 200, "random_first_iteration": True}
    assert cfg["eval"] == {"settings": "corners", "train_episodes": 4, "episode_length": 200}
    p = cfg["planner"]
    assert (p["population"], p["horizon"], p["iterations"], p["elites"], p["alpha"], p["particles"]) == (
        100, 15, 5, 16, 0.12, 5)
    m = cfg["model"]
    assert (m["ensemble_size"], m["num_elites"], m["num_layers"], m["hid_size"], m["no_delta_list"]) == (7, 5, 4, 200, [0])
    assert m["obs_process_fn"] == "mbrl.env.pets_halfcheetah.HalfCheetahEnv.preprocess_fn"
    assert yaml.safe_load(yaml.safe_dump(cfg, sort_keys=False)) == cfg
    hopper = peer.peer_config(peer.parser().parse_args(["--env", "hopper-m-d"]), "0.2.0")
    assert hopper["env"] == "domino/Hopper-m-d-v0" and hopper["model"]["obs_process_fn"] is None
    assert hopper["model"]["no_delta_list"] == [] and hopper["iterations"] == 5


def test_spec_obs_process_is_pets_halfcheetah_preprocess():
    """Our HalfCheetah ModelSpec as an obs_process_fn = [obs1, sin obs2, cos obs2, obs3:] (mbrl's preprocess_fn)."""
    process = peer.spec_obs_process(CHEETAH)
    obs = np.arange(36, dtype=np.float64).reshape(2, 18) / 10
    want = np.concatenate([obs[:, 1:2], np.sin(obs[:, 2:3]), np.cos(obs[:, 2:3]), obs[:, 3:]], axis=1)
    np.testing.assert_allclose(process(obs), want)
    assert process(obs).shape == (2, 18)
    np.testing.assert_allclose(process(torch.as_tensor(obs)).numpy(), want)
    assert peer.spec_obs_process("domino/Hopper-m-d-v0") is None


def test_a_run_dir_it_cannot_resume_is_refused_with_one_line(tmp_path, capsys):
    (tmp_path / "config.yaml").write_text("kind: peer\n")
    (tmp_path / "metrics.jsonl").write_text('{"iteration": 0}\n')  # an older version's run: no peer-state.pt
    assert peer.main(["--env", "halfcheetah-m-d", "--steps", "2000", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1 metrics lines and no peer-state.pt" in err[0] and "not resumable" in err[0]
    assert peer.main(["--env", "halfcheetah-m-d", "--eval-every", "0", "--out", str(tmp_path / "new")]) == 2
    assert "--eval-every must be >= 1" in capsys.readouterr().err
    assert peer.main(["--env", "halfcheetah-m-x", "--out", str(tmp_path / "new")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown env" in err[0]
    assert peer.main(["--steps", "100", "--out", str(tmp_path / "new")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "less than one iteration" in err[0]
    assert not (tmp_path / "new").exists()


def test_a_run_dir_another_process_writes_is_refused(tmp_path, capsys):
    """One writer per run directory, as for our commands: the peer takes the run directory's lock."""
    import subprocess
    import sys

    holder = subprocess.Popen([sys.executable, "-c", "import sys, time\nfrom domino.runs import locked\n"
                               "with locked(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(60)",
                               str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        assert peer.main(["--env", "halfcheetah-m-d", "--steps", "2000", "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"is in use by process {holder.pid}" in err[0]
    finally:
        holder.kill()
        holder.wait()


# ---------------------------------------------------------------------------------------------------
# mbrl side (skipped unless mbrl's models and planning import)
# ---------------------------------------------------------------------------------------------------
def _mbrl():
    pytest.importorskip("mbrl")
    return pytest.importorskip("mbrl.planning")


def test_mbrl_preprocess_equals_our_spec():
    _mbrl()
    from mbrl.env.pets_halfcheetah import HalfCheetahEnv

    obs = np.random.default_rng(0).normal(size=(5, 18))
    np.testing.assert_allclose(HalfCheetahEnv.preprocess_fn(obs), peer.spec_obs_process(CHEETAH)(obs))
    t = torch.as_tensor(obs)
    torch.testing.assert_close(HalfCheetahEnv.preprocess_fn(t), peer.spec_obs_process(CHEETAH)(t))


def test_model_env_plans_with_our_reward():
    """mbrl's ModelEnv.step returns our env's reward of (obs, act, next_obs) and our (absent) termination."""
    _mbrl()
    from domino.envs import get_reward_fn
    from domino.training.rollout import make_envs

    env = make_envs(CHEETAH, "train", 1, 10)[0]
    model = peer.build_mbrl_model(CHEETAH, 18, 6, 2, 2, 2, 16)  # batch 4 = 2 x 2 members
    model_env = peer.build_model_env(env, model, CHEETAH, torch.Generator().manual_seed(0))
    obs = np.random.default_rng(0).normal(size=(4, 18)).astype(np.float32)
    act = torch.rand(4, 6) * 2 - 1
    state = model_env.reset(obs, return_as_np=False)
    next_obs, rew, done, _ = model_env.step(act, state, sample=False)
    want = get_reward_fn(CHEETAH)(torch.as_tensor(obs), act, next_obs)
    torch.testing.assert_close(rew.reshape(-1), want)
    assert rew.shape == (4, 1) and done.shape == (4, 1) and not done.any()


def test_run_end_to_end_tiny(tmp_path):
    """One random iteration + mbrl's trainer + our protocol with a tiny mbrl planner: the files and keys."""
    _mbrl()
    out = tmp_path / "run"
    argv = ["--env", "halfcheetah-m-d", "--seed", "0", "--steps", "40", "--episode-length", "20",
            "--episodes-per-iteration", "2", "--population", "12", "--horizon", "2", "--cem-iterations", "1",
            "--particles", "1", "--ensemble-size", "2", "--num-elites", "2", "--hid-size", "8", "--epochs", "2",
            "--out", str(out)]
    assert peer.main(argv) == 0
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["kind"] == "peer" and cfg["iterations"] == 1 and cfg["planner"]["elites"] == 2
    (rec,) = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    for key in ("iteration", "env_steps", "episodes", "wall_s", "collect_return", "train_return",
                "train_return_by_setting", "test_return", "test_return_by_setting", "collect_s", "train_s", "eval_s",
                "plan_ms_per_step", "train_epochs", "grad_steps"):
        assert key in rec
    assert (rec["iteration"], rec["env_steps"], rec["episodes"], rec["train_epochs"]) == (0, 40, 2, 2)
    assert rec["grad_steps"] == 2 * 2  # ceil(40 / 32) batches x 2 epochs
    assert sorted(rec["test_return_by_setting"]) == [
        "mass=0.4,damping=0.4", "mass=0.4,damping=1.6", "mass=1.6,damping=0.4", "mass=1.6,damping=1.6"]
    assert len(rec["train_return_by_setting"]) == 4
    assert rec["test_return"] == pytest.approx(np.mean(list(rec["test_return_by_setting"].values())))
    before = (out / "metrics.jsonl").read_bytes()
    assert peer.main(argv) == 0 and (out / "metrics.jsonl").read_bytes() == before  # complete: nothing rerun
    assert peer.main([*argv[:2], "--seed", "1", *argv[4:]]) == 2  # another config in RUN_DIR: refused


TINY_TWO = ["--env", "halfcheetah-m-d", "--seed", "0", "--steps", "80", "--episode-length", "20",
            "--episodes-per-iteration", "2", "--population", "12", "--horizon", "2", "--cem-iterations", "1",
            "--particles", "2", "--ensemble-size", "2", "--num-elites", "1", "--hid-size", "8", "--epochs", "2"]
TIMINGS = ("wall_s", "collect_s", "train_s", "eval_s", "plan_ms_per_step", "plan_s", "eval_plan_ms_per_step")


def _untimed(records):
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in records]


def _fingerprint(model, trainer, buffer, generator) -> list:
    """What the next iteration's planning and training depend on: the model's outputs (weights and normaliser) on
    fixed inputs, its elites, the Adam state, the buffer's data and RNG, the planner's generator."""
    rng = np.random.default_rng(7)
    x = model._get_model_input(rng.normal(size=(5, 18)), rng.uniform(-1, 1, size=(5, 6)))
    mean, logvar = model.model._default_forward(x.expand(len(model), *x.shape), only_elite=False)  # no sampling
    opt = trainer.optimizer.state_dict()["state"]
    return [mean.detach().numpy(), logvar.detach().numpy(), model.model.elite_models,
            [opt[k]["exp_avg"].numpy().copy() for k in sorted(opt)], buffer.get_all().obs.copy(), buffer.rng.bit_generator.state,
            generator.get_state().numpy()]


def test_a_killed_peer_run_resumes_with_the_records_of_an_uninterrupted_one(tmp_path, monkeypatch, capsys):
    """Killed at iteration 1's model update, rerun: iteration 0 is not redone, the state iteration 1 starts from
    equals the killed process's (model outputs, elites, Adam, buffer, RNGs) and the records equal a run never
    killed; a kill between the state file and its metrics line too."""
    _mbrl()
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert peer.main([*TINY_TWO, "--out", str(whole)]) == 0
    want = read_metrics(whole)
    assert peer.main([*TINY_TWO, "--eval-every", "2", "--out", str(tmp_path / "every2")]) == 0
    every2 = read_metrics(tmp_path / "every2")
    assert [("test_return" in r) for r in every2] == [False, True]  # the last only
    # evaluating iteration 0 changed nothing iteration 1 collected or trained (its own planning generator)
    assert _untimed(every2)[1] == _untimed(want)[1] and every2[0]["collect_return"] == want[0]["collect_return"]
    train_model, build_model_env = peer._train_model, peer.build_model_env
    generators, seen, kill = [], [], [True]

    def with_generator(env, model, env_id, generator):
        generators.append(generator)
        return build_model_env(env, model, env_id, generator)

    def killed_at_the_second(model, trainer, buffer, args):
        seen.append(_fingerprint(model, trainer, buffer, generators[-1]))
        if len(seen) == 2 and kill and kill.pop():
            raise KeyboardInterrupt
        return train_model(model, trainer, buffer, args)

    monkeypatch.setattr(peer, "build_model_env", with_generator)
    monkeypatch.setattr(peer, "_train_model", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        peer.main([*TINY_TWO, "--out", str(cut)])
    assert len(read_metrics(cut)) == 1 and peer._load_state(cut)["iteration"] == 0
    killed = seen.pop()
    assert peer.main([*TINY_TWO, "--out", str(cut)]) == 0
    assert len(seen) == 2 and not kill and "resuming after iteration 0" in capsys.readouterr().out  # only iteration 1 ran
    for a, b in zip(seen[1], killed, strict=True):  # the resumed process starts iteration 1's update where the kill was
        if isinstance(a, list) and a and isinstance(a[0], np.ndarray):
            [np.testing.assert_array_equal(u, v) for u, v in zip(a, b, strict=True)]
        elif isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b
    assert _untimed(read_metrics(cut)) == _untimed(want)
    # the kill between peer-state.pt and the metrics line (here mid-append: a torn line): the line is appended
    lines = (cut / "metrics.jsonl").read_text().splitlines(keepends=True)
    (cut / "metrics.jsonl").write_text(lines[0] + lines[1][:20])
    assert peer.main([*TINY_TWO, "--out", str(cut)]) == 0 and len(seen) == 2  # nothing trained
    assert (cut / "metrics.jsonl").read_text() == "".join(lines)
    # a peer run without a state file (an older version's) is refused, not restarted
    (cut / PEER_STATE).unlink()
    assert peer.main([*TINY_TWO, "--out", str(cut)]) == 2
    assert "not resumable" in capsys.readouterr().err


def test_speed_tiny(tmp_path):
    _mbrl()
    out = tmp_path / "speed.json"
    assert peer.main(["--speed", "--population", "8", "--horizon", "2", "--cem-iterations", "1", "--particles", "5",
                      "--repeats", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert [(r["planner"], r["impl"]) for r in result["rows"]] == [
        ("mbrl-cem", "mbrl-lib"), ("mbrl-cem", "matmul floor"), ("mbrl-cem", "ours B=1"), ("mbrl-cem", "ours B=10"),
        ("paper-model", "ours B=1"), ("paper-model", "ours B=10")]
    assert result["budget"] == {"population": 8, "horizon": 2, "iterations": 1, "elites": 2, "alpha": 0.12, "particles": 5}
    assert all(r["ms_per_env_step"] > 0 for r in result["rows"])
    assert [r.get("cpu_x_floor") is not None for r in result["rows"]] == [True] * 4 + [False] * 2
    assert result["rows"][1]["cpu_x_floor"] == 1.0
