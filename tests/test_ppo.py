"""PPO with a frozen context encoder (Algorithm 2): the update rule, learning, frozen encoder, errors, resume."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml
from typer.testing import CliRunner

from domino import config as C
from domino.cli import app
from domino.data.windows import ContextWindow, history_from_arrays
from domino.training import ppo
from domino.runs import RunDirError, load_checkpoint
from domino.training.loop import train

cli = CliRunner()

# a tiny model-based run: 1 iteration of the smoke preset, 1 epoch (seconds)
TINY = ["iterations=1", "model.epochs=1"]


@pytest.fixture(scope="module")
def encoder_runs(tmp_path_factory):
    """Model-based run directories: domino, vanilla and oracle-context on Pendulum, domino on CartPole."""
    root = tmp_path_factory.mktemp("encoders")
    runs = {}
    for env, method in (("pendulum-m-l", "domino"), ("pendulum-m-l", "vanilla"), ("pendulum-m-l", "oracle-context"),
                        ("cartpoleswingup-f-l", "domino")):
        cfg = C.build_config(env, method, "smoke", 0, C.parse_overrides(TINY))
        train(cfg, root / f"{env}-{method}", progress=False)
        runs[(env, method)] = root / f"{env}-{method}"
    return runs


# ---------------------------------------------------------------------------------------------
# the pieces
# ---------------------------------------------------------------------------------------------
def test_adaptive_kl_rule_moves_lambda_the_right_way():
    target = 0.01
    assert ppo.adapt_kl_coef(1.0, 0.02, target) == pytest.approx(1.5)  # KL > 1.5 * target: λ ← αλ
    assert ppo.adapt_kl_coef(1.0, 0.005, target) == pytest.approx(1 / 1.5)  # KL < target / 1.5: λ ← λ/α
    assert ppo.adapt_kl_coef(1.0, 0.01, target) == 1.0  # inside the band: unchanged
    assert ppo.adapt_kl_coef(2.0, 0.0151, target, alpha=2.0) == 4.0
    assert ppo.adapt_kl_coef(2.0, 0.0066, target, alpha=2.0) == 1.0


def test_gaussian_log_prob_and_kl_match_torch_distributions():
    g = torch.Generator().manual_seed(0)
    m0, m1, x = (torch.randn(7, 3, generator=g) for _ in range(3))
    s0, s1 = torch.randn(3, generator=g) * 0.3, torch.randn(3, generator=g) * 0.3
    d0 = torch.distributions.Normal(m0, s0.exp())
    d1 = torch.distributions.Normal(m1, s1.exp())
    assert torch.allclose(ppo.gaussian_log_prob(x, m0, s0), d0.log_prob(x).sum(-1), atol=1e-5)
    assert torch.allclose(ppo.gaussian_kl(m0, s0, m1, s1), torch.distributions.kl_divergence(d0, d1).sum(-1), atol=1e-5)


def test_running_mean_std_equals_batch_statistics():
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(1000, 4))
    rms = ppo.RunningMeanStd((4,))
    for chunk in np.array_split(data, 17):
        rms.update(chunk)
    assert np.allclose(rms.mean, data.mean(0), atol=1e-6) and np.allclose(rms.var, data.var(0), rtol=1e-3)


class Target(gym.Env):
    """A bandit-like task: random obs, reward −(a − 0.5)²; the box [−1, 2] is symmetric about 0.5, so the
    optimal mean is 0.5 whatever the std (clipping at an asymmetric box would move it)."""

    observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 2, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        reward = -float((np.clip(action[0], -1, 2) - 0.5) ** 2)
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), reward, False, self.t >= 20, {}


@pytest.mark.parametrize("objective", ["clip", "adaptive_kl"])
def test_ppo_improves_a_simple_task(objective):
    """20-step episodes: the deterministic return starts at about −5 (mean action ≈ 0); after 25 updates of 200 steps
    it must be above −1.0 (the mean action within ~0.22 of 0.5 on average)."""
    cfg = ppo.PPOConfig(num_envs=4, rollout_steps=50, epochs=4, minibatches=2, lr=1e-3, gamma=0.9, anneal_lr=False,
                        anneal_clip=False, total_steps=10**6, objective=objective)
    torch.manual_seed(0)
    learner = ppo.PPOLearner(cfg, 2, 1, None, -1.0, 2.0)
    runner = ppo.VecRunner([Target() for _ in range(4)], None, learner.device)
    runner.reset([1, 2, 3, 4])
    gen = torch.Generator().manual_seed(0)

    def deterministic_return() -> float:
        return float(np.mean(ppo.evaluate_policy(learner, [Target() for _ in range(8)], range(100, 108), 20)))

    before = deterministic_return()
    coefs = []
    for _ in range(25):
        batch, _ = learner.collect(runner, cfg.rollout_steps, gen)
        coefs.append(learner.update(batch, gen)["kl_coef"])
    after = deterministic_return()
    assert before < -4.5 and after > -1.0, (before, after)
    if objective == "adaptive_kl":
        assert len(set(coefs)) > 1  # λ adapts
    else:
        assert set(coefs) == {1.0}


def test_history_windows_equal_the_training_windows(encoder_runs):
    """The online window before step t equals domino.data.windows.history_from_arrays (newest last, zero-filled)."""
    enc = ppo.load_encoder(encoder_runs[("pendulum-m-l", "domino")], "pendulum-m-l")
    env = gym.make("domino/Pendulum-m-l-v0")
    runner = ppo.VecRunner([env], enc, torch.device("cpu"))
    runner.reset([3])
    assert isinstance(runner.tracker.window, ContextWindow)  # the one (Δs, a) window type (the MPC agent's too)
    rng = np.random.default_rng(0)
    obs, acts = [runner.obs[0].copy()], []
    for t in range(14):
        h = history_from_arrays(np.array(obs), np.array(acts).reshape(t, 1), t, enc.history)
        tr = runner.tracker.window
        assert torch.equal(tr.delta[0], h.delta) and torch.equal(tr.act[0], h.act) and torch.equal(tr.mask[0], h.mask)
        a = rng.uniform(-1, 1, (1, 1)).astype(np.float32)
        runner.step(a)
        obs.append(runner.obs[0].copy())
        acts.append(a[0])
    ctx = runner.context()
    assert ctx.shape == (1, enc.context_size) and enc.context_size == 20  # N = 2 contexts of 10
    runner.reset([3])
    assert float(runner.tracker.window.mask.sum()) == 0.0 and not torch.allclose(runner.context(), ctx)


def test_encoder_weights_do_not_change_during_ppo(encoder_runs, tmp_path):
    run = encoder_runs[("pendulum-m-l", "domino")]
    enc = ppo.load_encoder(run, "pendulum-m-l")
    before = {k: v.clone() for k, v in enc.world_model.state_dict().items()}
    assert not any(p.requires_grad for p in enc.world_model.parameters())
    cfg = ppo.build_ppo_config("pendulum-m-l", "smoke", 0, encoder=run)
    assert cfg.method == "ppo+domino" and cfg.encoder_method == "domino"
    learner = ppo.PPOLearner(cfg, 3, 1, enc)
    assert learner.net.weights[0].shape == (2, 3 + 20, 64)
    opt_params = {id(p) for g in learner.opt.param_groups for p in g["params"]}
    assert not opt_params & {id(p) for p in enc.world_model.parameters()}
    runner = ppo.VecRunner([gym.make("domino/Pendulum-m-l-v0", split="train") for _ in range(2)], enc, learner.device)
    runner.reset([0, 1])
    gen = torch.Generator().manual_seed(0)
    w0 = learner.net.weights[0].detach().clone()
    for _ in range(3):
        batch, _ = learner.collect(runner, 50, gen)
        learner.update(batch, gen)
    assert not torch.equal(w0, learner.net.weights[0])  # the policy did train
    after = enc.world_model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)
    # and through the run directory: the PPO checkpoint's encoder copy equals the model-based run's weights
    train_dir = tmp_path / "ppo"
    ppo.train_ppo(cfg, train_dir, progress=False)
    saved = load_checkpoint(train_dir)["encoder"]
    original = load_checkpoint(run)["trainer"]["world_model"]
    assert saved.keys() == original.keys() and all(torch.equal(saved[k], original[k]) for k in saved)


def test_oracle_context_reads_the_true_confounders(encoder_runs):
    enc = ppo.load_encoder(encoder_runs[("pendulum-m-l", "oracle-context")], "pendulum-m-l")
    assert enc.needs_confounders and enc.context_size == 2
    envs = [gym.make("domino/Pendulum-m-l-v0", split="test", fixed={"mass": m, "length": 1.5}) for m in (0.5, 1.5)]
    runner = ppo.VecRunner(envs, enc, torch.device("cpu"))
    runner.reset([0, 1])
    wm = enc.world_model
    want = wm.conf_norm(torch.tensor([[1.5, 0.5], [1.5, 1.5]]))  # sorted names: length, mass
    assert torch.allclose(runner.context(), want)


# ---------------------------------------------------------------------------------------------
# refusals: vanilla encoders, other envs, bad config values (one `error:` line, exit 2)
# ---------------------------------------------------------------------------------------------
def test_encoder_of_another_env_or_without_context_is_refused(encoder_runs, tmp_path):
    with pytest.raises(RunDirError, match="was trained on domino/CartPoleSwingUp-f-l-v0 \\(obs 5, act 1\\), not on domino/Pendulum"):
        ppo.load_encoder(encoder_runs[("cartpoleswingup-f-l", "domino")], "pendulum-m-l")
    with pytest.raises(RunDirError, match="'vanilla', which has no context"):
        ppo.load_encoder(encoder_runs[("pendulum-m-l", "vanilla")], "pendulum-m-l")
    out = tmp_path / "x"
    res = cli.invoke(app, ["train-ppo", "--env", "pendulum-m-l", "--encoder", str(encoder_runs[("cartpoleswingup-f-l", "domino")]),
                           "--preset", "smoke", "--out", str(out)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: encoder run") and "obs 5, act 1" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("args, needle", [
    (["--set", "objective=trpo"], "objective must be one of clip, adaptive_kl"),
    (["--set", "nope=1"], "unknown PPO config key 'nope'"),
    (["--set", "lr=fast"], "lr: expected a float"),
    (["--preset", "nope"], "valid PPO presets: fast, paper, smoke"),
    (["--encoder", "/nonexistent/run"], "does not exist"),
])
def test_bad_input_gives_one_error_line(args, needle, tmp_path):
    res = cli.invoke(app, ["train-ppo", "--env", "pendulum-m-l", "--out", str(tmp_path / "r"), *args])
    assert res.exit_code == 2 and res.output.count("\n") == 1 and needle in res.output, res.output


def test_presets_resolve_steps_per_env():
    assert ppo.build_ppo_config("pendulum-m-l").total_steps == 500_000
    assert ppo.build_ppo_config("halfcheetah-m-d").total_steps == 5_000_000
    paper = ppo.build_ppo_config("halfcheetah-m-d")
    assert (paper.num_envs, paper.rollout_steps, paper.epochs, paper.minibatches, paper.lr, paper.clip) == (10, 200, 8, 4, 5e-4, 0.2)
    assert (paper.gamma, paper.gae_lambda, paper.ent_coef, paper.objective, paper.updates_per_iteration) == (0.99, 0.95, 0.01, "clip", 5)
    assert ppo.build_ppo_config("pendulum-m-l", "fast", steps=30_000).iterations == 3
    kl = ppo.build_ppo_config("pendulum-m-l", overrides={"objective": "adaptive_kl"})
    assert (kl.kl_alpha, kl.kl_beta_high, kl.kl_beta_low, kl.kl_target) == (1.5, 1.5, pytest.approx(1 / 1.5), 0.01)


# ---------------------------------------------------------------------------------------------
# the run directory: contract, resume, evaluate, report
# ---------------------------------------------------------------------------------------------
NOT_COMPARED = ppo.TIMING_KEYS


def _strip(records):
    return [{k: v for k, v in r.items() if k not in NOT_COMPARED} for r in records]


def test_resumed_run_equals_an_uninterrupted_one(encoder_runs, tmp_path):
    cfg = ppo.build_ppo_config("pendulum-m-l", "smoke", 0, {"total_steps": 600}, encoder=encoder_runs[("pendulum-m-l", "domino")])
    assert cfg.iterations == 3
    full = ppo.train_ppo(cfg, tmp_path / "full", progress=False)
    part = ppo.train_ppo(cfg, tmp_path / "part", progress=False, stop_after=1)  # "killed" after iteration 0
    assert [r["iteration"] for r in part] == [0]
    resumed = ppo.train_ppo(cfg, tmp_path / "part", progress=False)
    assert _strip(resumed) == _strip(full) and len(full) == 3
    on_disk = [json.loads(line) for line in (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()]
    assert _strip(on_disk) == _strip(full)
    a, b = load_checkpoint(tmp_path / "full")["learner"]["net"], load_checkpoint(tmp_path / "part")["learner"]["net"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # metrics contract
    last = full[-1]
    for key in ("iteration", "env_steps", "train_return", "test_return", "test_return_by_setting", "train_return_by_setting",
                "loss_policy", "loss_value", "entropy", "kl", "kl_coef", "collect_return", "wall_s"):
        assert key in last
    assert last["env_steps"] == 600 and len(last["test_return_by_setting"]) == 4
    assert math.isclose(last["test_return"], np.mean(list(last["test_return_by_setting"].values())))
    saved = yaml.safe_load((tmp_path / "full" / "config.yaml").read_text())
    assert saved["kind"] == "ppo" and saved["method"] == "ppo+domino" and saved["encoder_config"]["method"] == "domino"
    assert {"env", "seed", "preset", "eval"} <= set(saved)
    # a different config on the same directory is refused; the same one is "already complete"
    with pytest.raises(RunDirError, match="another PPO config"):
        ppo.train_ppo(ppo.build_ppo_config("pendulum-m-l", "smoke", 0, {"total_steps": 600, "lr": 1e-3},
                                           encoder=encoder_runs[("pendulum-m-l", "domino")]), tmp_path / "full", progress=False)
    assert _strip(ppo.train_ppo(cfg, tmp_path / "full", progress=False)) == _strip(full)


def test_cli_train_ppo_evaluate_and_report(tmp_path):
    out = tmp_path / "pendulum-m-l" / "ppo-smoke-s0"
    res = cli.invoke(app, ["train-ppo", "--env", "pendulum-m-l", "--preset", "smoke", "--out", str(out), "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "iteration 1, 400 env steps" in res.output
    res = cli.invoke(app, ["train-ppo", "--out", str(out), "--steps", "600", "--no-progress"])  # extend
    assert res.exit_code == 0 and "iteration 2, 600 env steps" in res.output, res.output
    res = cli.invoke(app, ["evaluate", str(out), "--episodes", "1", "--json"])
    assert res.exit_code == 0, res.output
    result = json.loads(res.stdout)
    assert result["method"] == "ppo" and result["iteration"] == 2 and len(result["return_by_setting"]) == 4
    assert result["pred_error"] is None and -2000 < result["mean_return"] < 0
    from domino.experiments.report import normalised_scores

    groups = normalised_scores(tmp_path)["domino/Pendulum-m-l-v0"]
    assert "ppo" in groups[0]["methods"]


def test_gae_equals_the_brute_force_sum():
    """Â_t = Σ_k (γλ)^k δ_{t+k} within the episode, δ_t = r_t + γ V(s_{t+1}) [not ended] − V(s_t)."""
    rng = np.random.default_rng(0)
    T, B, gamma, lam = 9, 3, 0.9, 0.8
    r, v, last = rng.normal(size=(T, B)), rng.normal(size=(T, B)), rng.normal(size=B)
    ended = np.zeros((T, B))
    ended[3, 0] = ended[8, 1] = ended[0, 2] = ended[5, 2] = 1.0
    got = ppo.gae(r, v, ended, last, gamma, lam)
    nxt = np.concatenate([v[1:], last[None]])
    delta = r + gamma * nxt * (1 - ended) - v
    for b in range(B):
        for t in range(T):
            want, k = 0.0, t
            while k < T:
                want += (gamma * lam) ** (k - t) * delta[k, b]
                if ended[k, b]:
                    break
                k += 1
            assert got[t, b] == pytest.approx(want, abs=1e-5)


class Stops(Target):
    """Reward 1 per step, terminates after 5 steps."""

    def step(self, action):
        self.t += 1
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), 1.0, self.t >= 5, False, {}


def test_evaluation_stops_counting_at_termination():
    learner = ppo.PPOLearner(ppo.PPOConfig(total_steps=10**6), 2, 1, None, -1.0, 2.0)
    assert ppo.evaluate_policy(learner, [Stops(), Target()], [0, 1], 30) == [5.0, pytest.approx(-0.25 * 20, abs=2.0)]


def test_encoder_checkpoint_from_before_new_model_fields_still_loads(encoder_runs, tmp_path):
    """A checkpoint whose ModelConfig lacks fields added since (at their defaults now) loads; a changed value does not."""
    import shutil

    from domino.utils import atomic_torch_save

    src = encoder_runs[("pendulum-m-l", "domino")]
    for name, edit, ok in (("older", lambda c: c.pop("momentum"), True), ("other", lambda c: c.update(momentum=0.5), False)):
        run = tmp_path / name
        shutil.copytree(src, run)
        ckpt = load_checkpoint(run)
        edit(ckpt["trainer"]["config"])
        atomic_torch_save(ckpt, run / "checkpoint.pt")
        if ok:
            assert ppo.load_encoder(run, "pendulum-m-l").context_size == 20
        else:
            with pytest.raises(RunDirError, match="cannot load the encoder"):
                ppo.load_encoder(run, "pendulum-m-l")


def test_policy_and_value_networks_are_separate():
    """The batched ActorCritic is two MLPs: the value's gradient never reaches the policy's weights and vice versa,
    and each equals a plain tanh MLP with its slice of the weights; orthogonal init with gains √2 / 0.01 / 1."""
    torch.manual_seed(0)
    net = ppo.ActorCritic(5, 3, [64, 64])
    x = torch.randn(7, 5)
    mean, value = net(x)
    assert mean.shape == (7, 3) and value.shape == (7,)
    for k, out in ((1, value.sum()), (0, mean.sum())):
        net.zero_grad()
        out.backward(retain_graph=True)
        assert all(float(w.grad[1 - k].abs().max()) == 0.0 for w in net.weights)  # the other network: no gradient
    for k in (0, 1):
        h = x
        for i, (w, b) in enumerate(zip(net.weights, net.biases)):
            h = h @ w[k] + b[k]
            h = torch.tanh(h) if i < len(net.weights) - 1 else h
        assert torch.allclose(h[:, :3] if k == 0 else h[:, 0], mean if k == 0 else value, atol=1e-6)
    w0 = net.weights[0][0].detach()  # [5, 64]: rows orthonormal up to the gain √2
    assert torch.allclose(w0 @ w0.t(), 2.0 * torch.eye(5), atol=1e-5)
    assert torch.allclose(net.weights[2][0, :, :3].t() @ net.weights[2][0, :, :3], 1e-4 * torch.eye(3), atol=1e-7)


def test_train_and_train_ppo_name_the_other_kind_of_run_directory(encoder_runs, tmp_path):
    """`domino train --out PPO_DIR` says it is a PPO run directory (not "corrupt config.yaml") and names
    `domino train-ppo --out`; `domino train-ppo --out MODEL_DIR` says it is a model-based one. One line, exit 2."""
    ppo_dir = tmp_path / "ppo"
    res = cli.invoke(app, ["train-ppo", "--env", "pendulum-m-l", "--preset", "smoke", "--steps", "200", "--out", str(ppo_dir),
                           "--no-progress"])
    assert res.exit_code == 0 and "iteration 0, 200 env steps" in res.output, res.output
    before = (ppo_dir / "metrics.jsonl").read_bytes()
    for args in (["train", "--out", str(ppo_dir)],
                 ["train", "--env", "pendulum-m-l", "--method", "domino", "--preset", "smoke", "--out", str(ppo_dir)]):
        res = cli.invoke(app, [*args, "--no-progress"])
        assert res.exit_code == 2 and res.output.count("\n") == 1, res.output
        assert res.output == (f"error: {str(ppo_dir)!r} is a PPO run directory (made by `domino train-ppo`), not a "
                              f"model-based one: resume or extend it with `domino train-ppo --out {ppo_dir}`; "
                              f"`domino evaluate {ppo_dir}` evaluates it\n")
    assert (ppo_dir / "metrics.jsonl").read_bytes() == before
    model_dir = encoder_runs[("pendulum-m-l", "domino")]
    for args in (["train-ppo", "--out", str(model_dir)], ["train-ppo", "--env", "pendulum-m-l", "--out", str(model_dir)]):
        res = cli.invoke(app, [*args, "--no-progress"])
        assert res.exit_code == 2 and res.output.count("\n") == 1, res.output
        assert res.output.startswith(f"error: {str(model_dir)!r} is a model-based run directory (made by `domino train` "
                                     f"or `domino baseline`), not a PPO one: resume it with `domino train --out {model_dir}`")
        assert f"--encoder {model_dir}" in res.output
    assert C.from_dict(yaml.safe_load((model_dir / "config.yaml").read_text())).method == "domino"  # untouched
