"""Batched CEM, the MPC agent (oracle swing-up, head selection, particles) and the random agent."""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

import domino.envs  # noqa: F401  (registers domino/*-v0)
from domino.envs import get_reward_fn, get_termination_fn
from domino.envs.classic import pendulum_obs_dynamics
from domino.planning import (
    CEMConfig, History, MPCAgent, PlanningModel, RandomAgent, cem_plan, sample_candidates, shift_plan,
    truncated_standard_normal,
)

PENDULUM = "domino/Pendulum-m-l-v0"


# -- CEM -----------------------------------------------------------------------------------------
def test_truncated_normal_moments():
    z = truncated_standard_normal((200_000,), torch.Generator().manual_seed(0))
    assert float(z.min()) >= -2.0 and float(z.max()) <= 2.0
    # N(0,1) truncated to [-2, 2]: variance = 1 − 2·2·φ(2)/(Φ(2) − Φ(−2))
    phi2 = math.exp(-2.0) / math.sqrt(2 * math.pi)
    mass = math.erf(2 / math.sqrt(2))
    assert abs(float(z.mean())) < 0.01
    assert abs(float(z.var()) - (1 - 4 * phi2 / mass)) < 0.01


def test_cem_finds_quadratic_optimum_per_env():
    b, t, a = 4, 6, 3
    g = torch.Generator().manual_seed(0)
    target = torch.rand(b, t, a, generator=g) * 1.6 - 0.8  # inside the box, one a* per env  [B, T, A]
    calls = []

    def objective(x):  # [B, P, T, A] -> [B, P]
        calls.append(x.shape)
        assert float(x.min()) >= -1.0 and float(x.max()) <= 1.0  # the box is respected
        return -((x - target[:, None]) ** 2).sum(dim=(2, 3))

    cfg = CEMConfig(population=300, horizon=t, iterations=25, elites=30, alpha=0.1, init_var=0.25)
    mean = cem_plan(objective, torch.zeros(b, t, a), cfg, torch.Generator().manual_seed(1))
    assert mean.shape == (b, t, a)
    assert len(calls) == 25 and all(s == (b, 300, t, a) for s in calls)  # all envs in one batch
    assert float((mean - target).abs().max()) < 0.03


def test_cem_optimum_on_the_bound_stays_in_box():
    cfg = CEMConfig(population=100, horizon=2, iterations=10, elites=10)
    mean = cem_plan(lambda x: x.sum(dim=(2, 3)), torch.zeros(2, 2, 1), cfg, torch.Generator().manual_seed(0))
    assert float(mean.max()) <= 1.0 and float(mean.min()) > 0.9


def test_cem_seeded_is_reproducible():
    cfg = CEMConfig(population=50, horizon=4, iterations=3, elites=5)
    f = lambda x: -(x**2).sum(dim=(2, 3))  # noqa: E731
    m1 = cem_plan(f, torch.zeros(2, 4, 2), cfg, torch.Generator().manual_seed(7))
    m2 = cem_plan(f, torch.zeros(2, 4, 2), cfg, torch.Generator().manual_seed(7))
    assert torch.equal(m1, m2)


def test_sample_variance_cap_keeps_samples_in_box():
    mean = torch.tensor([[[0.95], [-0.99], [0.0]]])  # [1, 3, 1]
    x = sample_candidates(mean, torch.full_like(mean, 4.0), 5000, -1.0, 1.0, torch.Generator().manual_seed(0))
    assert float(x.min()) >= -1.0 and float(x.max()) <= 1.0
    # std capped at distance/2: the spread near the bound is within ±0.05 of 0.95
    assert float((x[:, :, 0] - 0.95).abs().max()) <= 0.05 + 1e-6


def test_shift_plan():
    plan = torch.arange(12.0).view(2, 3, 2)
    out = shift_plan(plan)
    assert torch.equal(out[:, :2], plan[:, 1:]) and torch.equal(out[:, 2], torch.zeros(2, 2))


def test_cem_config_validation():
    with pytest.raises(ValueError, match="elites"):
        CEMConfig(population=10, elites=20)


# -- models for the agent tests ------------------------------------------------------------------
class PendulumOracle:
    """True Pendulum dynamics as a 1-member, 1-head, context-free model with std 0."""

    ensemble_size, num_heads, history, context_size = 1, 1, 0, 0

    def __init__(self, mass: float = 1.0, length: float = 1.0) -> None:
        self.mass, self.length = mass, length

    def encode(self, history: History) -> torch.Tensor:
        return torch.zeros(history.delta.shape[0], 0)

    def predict(self, obs, act, context, head):
        nxt = pendulum_obs_dynamics(obs.double().numpy(), act.double().numpy(), self.mass, self.length)
        mean = torch.as_tensor(nxt, dtype=obs.dtype)
        return mean, torch.zeros_like(mean)


def run_pendulum(agent, seed: int = 0) -> tuple[float, float]:
    """(return over 200 steps, return over the last 50 steps) at nominal m = l = 1, starting hanging."""
    env = gym.make(PENDULUM, fixed={"mass": 1.0, "length": 1.0})
    obs, _ = env.reset(seed=seed)
    agent.reset()
    rewards = []
    for _ in range(200):
        a = agent.act(obs[None])
        nxt, r, term, trunc, _ = env.step(a[0])
        agent.observe(obs[None], a, nxt[None])
        rewards.append(r)
        obs = nxt
        if term or trunc:
            break
    return float(sum(rewards)), float(sum(rewards[-50:]))


def test_oracle_mpc_swings_pendulum_up():
    """From hanging (θ = π) the swing-up costs ≈ −360 over 200 steps (measured: −359..−367 at seeds 0-3,
    upright after ≈ 60 steps); gym's "solved" −150..−200 is for random starts. Random actions: ≈ −1750."""
    assert isinstance(PendulumOracle(), PlanningModel)
    cfg = CEMConfig(population=100, horizon=30, iterations=5, elites=10)
    agent = MPCAgent(PendulumOracle(), get_reward_fn(PENDULUM), get_termination_fn(PENDULUM), cfg,
                     num_envs=1, act_dim=1, particles=1, seed=0)
    ret, last50 = run_pendulum(agent)
    assert ret > -450.0, ret
    assert last50 > -5.0, last50  # balanced upright at the end: |θ| ≲ 0.3 on average
    assert agent.last_heads.tolist() == [0]
    t0 = time.perf_counter()
    agent.act(np.zeros((1, 3), np.float32))
    wall_ms = 1e3 * (time.perf_counter() - t0)
    assert 0.5 * wall_ms <= agent.plan_ms <= wall_ms  # plan_ms: the last act()'s wall time, in milliseconds
    rand, _ = run_pendulum(RandomAgent(act_dim=1, num_envs=1, seed=0))
    assert rand < -1000.0, rand


class LinearHeads:
    """next = obs + act·k_h + w_e (heads differ in gain k_h, members in a known offset w_e), std σ."""

    def __init__(self, gains, offsets, history: int = 3, context_size: int = 2, sigma: float = 0.0):
        self.gains = torch.tensor(gains, dtype=torch.float32)  # [H]
        self.offsets = torch.tensor(offsets, dtype=torch.float32)  # [E]
        self.ensemble_size, self.num_heads = len(offsets), len(gains)
        self.history, self.context_size, self.sigma = history, context_size, sigma
        self.encoded, self.predicted = [], []

    def encode(self, history: History) -> torch.Tensor:
        self.encoded.append(history)
        return history.mask.sum(-1, keepdim=True).expand(-1, self.context_size).clone()  # [B, C]

    def predict(self, obs, act, context, head):
        self.predicted.append((obs.shape, context.shape, None if head is None else head.clone()))
        k = self.gains.mean() if head is None else self.gains[head][None, :, None, None]  # [1, B, 1, 1]
        mean = obs + act[..., :1] * k + self.offsets[:, None, None, None]
        return mean, torch.full_like(mean, self.sigma)


def test_adaptive_head_selection_picks_lowest_error_head():
    model = LinearHeads(gains=[0.0, 1.0, 2.0], offsets=[0.0])
    agent = MPCAgent(model, lambda s, a, s2: -(s2**2).sum(-1), None,
                     CEMConfig(population=8, horizon=3, iterations=1, elites=2),
                     num_envs=3, act_dim=1, particles=1, adapt_window=4)
    obs = np.zeros((3, 2), np.float32)
    agent.act(obs)
    assert agent.last_heads.tolist() == [0, 0, 0]  # no transitions yet: head 0
    true_gain = np.array([2.0, 0.0, 1.0], np.float32)  # env b follows head (2, 0, 1)
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        agent.act(obs)
        agent.observe(obs, a, obs + a * true_gain[:, None])
    err = agent.head_errors().numpy()  # [B, H]: MSE of head h on env b = (k_h − k_b)²·mean(a²) / o
    assert err.shape == (3, 3)
    agent.act(obs)
    assert agent.last_heads.tolist() == [2, 0, 1]
    assert np.allclose(err[np.arange(3), [2, 0, 1]], 0.0, atol=1e-10)
    # planning used each env's own head for all its rows
    assert model.predicted[-1][2].tolist() == [2, 0, 1]
    agent.reset([1])
    agent.act(obs)
    assert agent.last_heads.tolist() == [2, 0, 1]  # env 1 back to head 0 (= its old one here)
    agent.reset([0])
    agent.act(obs)
    assert agent.last_heads.tolist() == [0, 0, 1]


def test_average_heads_passes_none():
    model = LinearHeads(gains=[0.0, 2.0], offsets=[0.0])
    agent = MPCAgent(model, lambda s, a, s2: s2[..., 0], None, CEMConfig(population=4, horizon=2, iterations=1, elites=1),
                     num_envs=2, act_dim=1, particles=1, head_selection="average")
    agent.act(np.zeros((2, 1), np.float32))
    assert model.predicted[-1][2] is None and agent.last_heads.tolist() == [-1, -1]


def test_particles_fixed_to_members_and_rows():
    # next = s + a_j + w_e: a particle of candidate j fixed to member e has s_t = s0 + t·(a_j + w_e);
    # with the nonlinear reward s_t² a particle that switched members would score differently
    offsets = [0.0, 1.0, 3.0, -2.0]
    model = LinearHeads(gains=[1.0], offsets=offsets, context_size=0)
    cfg = CEMConfig(population=5, horizon=4, iterations=1, elites=1)
    agent = MPCAgent(model, lambda s, a, s2: s2[..., 0] ** 2, None, cfg, num_envs=2, act_dim=1, particles=8)
    obs = np.array([[0.0], [1.0]], np.float32)
    a_j = torch.linspace(-1, 1, 5)  # one constant action per candidate
    scores = agent.imagined_returns(obs, a_j.view(1, 5, 1, 1).expand(2, 5, 4, 1))
    shape, ctx_shape, _ = model.predicted[-1]
    assert shape == (4, 2, 5 * 2, 1) and ctx_shape == (2, 0)  # [E, B, pop·P/E, o]
    t = torch.arange(1, 5, dtype=torch.float64)
    w = torch.tensor(offsets, dtype=torch.float64)
    expected = torch.stack([
        ((s0 + t[None, None] * (a_j.double()[:, None, None] + w[None, :, None])) ** 2).sum(-1).mean(-1)
        for s0 in (0.0, 1.0)
    ])  # [B, P]
    assert torch.allclose(scores.double(), expected, atol=1e-4)


def test_particles_sample_with_std_and_are_seeded():
    model = LinearHeads(gains=[0.0], offsets=[0.0, 0.0], context_size=0, sigma=1.0)
    cfg = CEMConfig(population=3, horizon=5, iterations=1, elites=1)
    mk = lambda p: MPCAgent(model, lambda s, a, s2: s2[..., 0], None, cfg, num_envs=1, act_dim=1,  # noqa: E731
                            particles=p, seed=3)
    acts = torch.zeros(1, 3, 5, 1)
    s1 = mk(2000).imagined_returns(np.zeros((1, 1), np.float32), acts)
    s2 = mk(2000).imagined_returns(np.zeros((1, 1), np.float32), acts)
    assert torch.equal(s1, s2)
    # random walk: Σ_{t=1..5} s_t has variance Σ t² = 55; mean over 2000 particles → std √(55/2000) ≈ 0.17
    assert float(s1.abs().max()) < 0.8
    one = mk(2).imagined_returns(np.zeros((1, 1), np.float32), torch.zeros(1, 2000, 5, 1))
    assert abs(float(one.var()) - 55 / 2) < 5.0  # 2 particles per candidate: variance 55/2


def test_termination_stops_rewards():
    model = LinearHeads(gains=[1.0], offsets=[0.0], context_size=0)
    cfg = CEMConfig(population=2, horizon=6, iterations=1, elites=1)
    term = lambda s, a, s2: s2[..., 0] >= 2.5  # noqa: E731
    agent = MPCAgent(model, lambda s, a, s2: torch.ones_like(s2[..., 0]), term, cfg, num_envs=1, act_dim=1, particles=1)
    acts = torch.tensor([1.0, 0.0]).view(1, 2, 1, 1).expand(1, 2, 6, 1)  # +1 per step vs. standing still
    scores = agent.imagined_returns(np.zeros((1, 1), np.float32), acts)
    assert scores.tolist() == [[3.0, 6.0]]  # terminates on step 3 (its reward counts), the other never


def test_history_window_and_contexts():
    model = LinearHeads(gains=[0.0, 1.0], offsets=[0.0], history=3, context_size=2)
    agent = MPCAgent(model, lambda s, a, s2: s2[..., 0], None, CEMConfig(population=4, horizon=2, iterations=1, elites=1),
                     num_envs=2, act_dim=1, particles=1)
    obs = np.zeros((2, 1), np.float32)
    for k in range(4):
        agent.act(obs + k)
        agent.observe(obs + k, np.full((2, 1), k, np.float32), obs + 2 * k + 1)
    h = agent.history()
    assert h.mask.tolist() == [[1, 1, 1]] * 2
    assert h.delta[0, :, 0].tolist() == [2.0, 3.0, 4.0] and h.act[0, :, 0].tolist() == [1.0, 2.0, 3.0]
    agent.reset([0])
    h = agent.history()
    assert h.mask.tolist() == [[0, 0, 0], [1, 1, 1]]
    n_enc = len(model.encoded)
    agent.act(obs)
    assert len(model.encoded) == n_enc + 1  # contexts once per control step
    assert agent.last_context[:, 0].tolist() == [0.0, 3.0]


def test_bad_inputs():
    model = LinearHeads(gains=[0.0], offsets=[0.0, 1.0])
    cfg = CEMConfig(population=4, horizon=2, iterations=1, elites=1)
    with pytest.raises(ValueError, match="multiple of ensemble_size"):
        MPCAgent(model, None, None, cfg, num_envs=1, act_dim=1, particles=3)
    with pytest.raises(ValueError, match="adaptive, average"):
        MPCAgent(model, None, None, cfg, num_envs=1, act_dim=1, particles=2, head_selection="best")
    with pytest.raises(ValueError, match="fp32"):
        MPCAgent(model, None, None, cfg, num_envs=1, act_dim=1, particles=2, precision="fp8")
    with pytest.raises(ValueError, match="lacks"):
        MPCAgent(object(), None, None, cfg, num_envs=1, act_dim=1)
    agent = MPCAgent(model, lambda s, a, s2: s2[..., 0], None, cfg, num_envs=2, act_dim=1, particles=2)
    with pytest.raises(ValueError, match=r"\[2, o\]"):
        agent.act(np.zeros((3, 1)))


def test_random_agent():
    ag = RandomAgent(act_dim=2, num_envs=3, seed=0)
    a = ag.act(np.zeros((3, 4)))
    assert a.shape == (3, 2) and a.dtype == np.float32 and np.abs(a).max() <= 1.0
    ag.observe(np.zeros((3, 4)), a, np.zeros((3, 4)))
    ag.reset([0])
    b = RandomAgent(act_dim=2, num_envs=3, seed=0).act(np.zeros((3, 4)))
    assert np.array_equal(a, b)


def test_matmul_precision_restored():
    from domino.planning import matmul_precision

    before = torch.get_float32_matmul_precision()
    with matmul_precision("medium"):
        assert torch.get_float32_matmul_precision() == "medium"
    assert torch.get_float32_matmul_precision() == before
    with matmul_precision("bf16"):  # bf16 = autocast in the imagined step; matmuls stay fp32
        assert torch.get_float32_matmul_precision() == "highest"
    with pytest.raises(ValueError, match="fp32, high, medium, bf16"):
        with matmul_precision("fp8"):
            pass


def test_compile_failure_falls_back_with_warning(monkeypatch):
    def broken(fn, **kw):
        def call(*args):
            raise RuntimeError("no compiler here")
        return call

    monkeypatch.setattr(torch, "compile", broken)
    model = LinearHeads(gains=[1.0], offsets=[0.0], context_size=0)
    cfg = CEMConfig(population=4, horizon=3, iterations=1, elites=1)
    agent = MPCAgent(model, lambda s, a, s2: s2[..., 0], None, cfg, num_envs=1, act_dim=1, particles=1, compile=True)
    with pytest.warns(UserWarning, match="falling back to eager"):
        scores = agent.imagined_returns(np.zeros((1, 1), np.float32), torch.ones(1, 4, 3, 1))
    assert not agent.compiled and scores.tolist() == [[6.0] * 4]  # 1 + 2 + 3


def _tiny_world_model(method: str = "domino"):
    from domino.envs import get_model_spec
    from domino.methods import model_config
    from domino.models.world_model import WorldModel

    cfg = model_config(method, ensemble_size=2, num_heads=3, hidden_size=16, num_layers=2,
                       weight_decay=(0.0, 0.0, 0.0), encoder_hidden=(16,), history=4)
    return WorldModel(cfg, 3, 1, get_model_spec(PENDULUM), generator=torch.Generator().manual_seed(0),
                      num_confounders=2)  # Pendulum's (mass, length); read by oracle-context only


def test_real_world_model_heads_match_brute_force():
    wm = _tiny_world_model()
    assert isinstance(wm, PlanningModel) and wm.context_size == 20
    cfg = CEMConfig(population=6, horizon=4, iterations=2, elites=2)
    agent = MPCAgent(wm, get_reward_fn(PENDULUM), None, cfg, num_envs=3, act_dim=1, particles=4, adapt_window=3, seed=0)
    env_obs = np.random.default_rng(0).normal(size=(6, 3, 3)).astype(np.float32)  # [T, B, o]
    ctxs, trans = [], []
    for k in range(5):
        a = agent.act(env_obs[k])
        assert a.shape == (3, 1) and np.abs(a).max() <= 1.0
        ctxs.append(agent.last_context.clone())
        agent.observe(env_obs[k], a, env_obs[k + 1])
        trans.append((env_obs[k], a, env_obs[k + 1]))
    # brute force: per env, per head, per member, the last 3 transitions with the context of their step
    err = np.zeros((3, 3))
    with torch.no_grad():
        for b in range(3):
            for h in range(3):
                for k in range(2, 5):
                    s, a, s2 = (torch.as_tensor(x[b]).view(1, 1, 1, -1).expand(2, 1, 1, -1) for x in trans[k])
                    mean, _ = wm.predict(s, a, ctxs[k][b : b + 1], torch.tensor([h]))
                    err[b, h] += ((mean[:, 0, 0] - s2[:, 0, 0]) ** 2).mean().item() / 3
    assert np.allclose(agent.head_errors().numpy(), err, rtol=1e-4, atol=1e-6)
    agent.act(env_obs[5])
    assert agent.last_heads.tolist() == err.argmin(1).tolist()


def test_vanilla_world_model_plans():
    wm = _tiny_world_model("vanilla")
    assert wm.context_size == 0
    cfg = CEMConfig(population=6, horizon=4, iterations=2, elites=2)
    agent = MPCAgent(wm, get_reward_fn(PENDULUM), None, cfg, num_envs=2, act_dim=1, particles=2)
    a = agent.act(np.zeros((2, 3), np.float32))
    assert a.shape == (2, 1) and agent.last_context.shape == (2, 0)


def test_planning_bench_small():
    from domino.bench.planning import _agent, _world_model, flops_per_row, format_table, run

    over = dict(hidden_size=8, num_layers=2, weight_decay=(0.0, 0.0, 0.0), ensemble_size=2)
    res = run(population=6, horizon=3, iterations=2, particles=4, num_envs=(1, 2), compile_modes=(False,),
              model_overrides=over, threads=1)
    wm = _world_model(0, **over).model
    # HalfCheetah model input: 18 obs − dropped x-velocity − root angle + (sin, cos) = 18, + 6 actions → 8 → 8 → 2·18
    assert flops_per_row(wm) == 2 * (24 * 8 + 8 * 8 + 8 * 36) == res["flops_per_row"]
    assert [(r["num_envs"], r["precision"]) for r in res["rows"]] == [
        (b, p) for b in (1, 2) for p in ("fp32", "medium", "bf16")]
    for r in res["rows"]:
        assert r["gflop_per_env"] == pytest.approx(res["flops_per_row"] * 6 * 4 * 3 * 2 / 1e9)
        # the floor is the same forward passes as bare matmuls: at these toy sizes planning costs well above it
        assert r["ratio_to_floor"] > 1.0, r
    assert [(a["precision"], a["objective"]) for a in res["elite_agreement"]] == [
        (p, o) for p in ("medium", "bf16") for o in ("reward", "model_only")]
    # (6 candidates, 6 elites here: the shared fraction is 1 by construction; test_bf16_elites_at_paper_sizes checks it)
    for a in res["elite_agreement"]:
        assert a["max_rel_return_diff"] < 1e-3, a  # close to fp32 (measured <= 4e-4 at these toy sizes)
        if a["precision"] == "bf16":
            assert a["max_rel_return_diff"] > 0.0, a  # bf16 really ran
    assert "ratio" in format_table(res)
    # the same candidates and noise at the same precision give identical elites
    from domino.planning import CEMConfig

    # (elite_agreement(..., "fp32") would compare one score tensor with itself: check the replay directly)
    setup = _world_model(0, **over)
    cem = CEMConfig(population=6, horizon=3, iterations=1, elites=2)
    agent = _agent(setup, cem, 2, 4, "fp32", False, 0)
    cand = torch.rand(2, 6, 3, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    obs = np.zeros((2, 18), np.float32)
    scores = []
    for seed in (0, 0, 1):
        agent.generator.manual_seed(seed)
        scores.append(agent.imagined_returns(obs, cand))
    assert torch.equal(scores[0], scores[1]) and not torch.equal(scores[0], scores[2])  # same noise: same returns


def test_bf16_elites_at_paper_sizes():
    """README (Planning speed): for the same candidates and noise bf16 selects the same elite sets as fp32 (100 %
    shared, max relative return difference 7e-5, untrained model): the paper's planner and model, B = 1, 1 CEM
    iteration (measured here: 3.1e-5 with the reward, 5.8e-5 for the model-only objective)."""
    from domino.bench.planning import _agent, _world_model, elite_agreement
    from domino.planning import CEMConfig

    setup = _world_model(0)  # E 5 × 4×200 SiLU, 3 heads, 2 × 10 contexts, HalfCheetah obs 18 / act 6
    cem = CEMConfig(population=200, horizon=30, iterations=1, elites=50)
    obs = np.random.default_rng(1).normal(size=(1, setup.obs_dim)).astype(np.float32)
    row = elite_agreement(_agent(setup, cem, 1, 20, "fp32", False, 0), obs, cem, 0, "bf16")
    assert row["shared_elite_fraction"] == row["min_shared_elite_fraction"] == 1.0, row
    assert 0.0 < row["max_rel_return_diff"] < 7e-5, row


def test_bf16_autocast_scores_close_to_fp32():
    wm = _tiny_world_model()
    cfg = CEMConfig(population=16, horizon=5, iterations=1, elites=4)
    acts = torch.rand(2, 16, 5, 1, generator=torch.Generator().manual_seed(0)) * 2 - 1
    obs = np.random.default_rng(0).normal(size=(2, 3)).astype(np.float32)
    out = {}
    for prec in ("fp32", "bf16"):
        agent = MPCAgent(wm, lambda s, a, s2: s2[..., 2], None, cfg, num_envs=2, act_dim=1, particles=2,
                         seed=0, precision=prec)
        out[prec] = agent.imagined_returns(obs, acts)
    diff = (out["bf16"] - out["fp32"]).abs().max().item()
    assert 0.0 < diff < 2e-4 * out["fp32"].abs().max().item()  # bf16 really ran, and stayed close (measured 5.5e-5)
    elites = {p: out[p].topk(4, dim=1).indices.sort(dim=1).values for p in out}
    assert torch.equal(elites["fp32"], elites["bf16"])  # the same elite sets (README: 100 % shared)


def test_agent_warm_starts_from_shifted_plan(monkeypatch):
    import domino.planning.search as search_mod

    seen, real = [], search_mod.cem_plan

    def spy(objective, init_mean, config, generator=None, lower=-1.0, upper=1.0):
        seen.append(init_mean.clone())
        out = real(objective, init_mean, config, generator, lower, upper)
        seen.append(out.clone())
        return out

    monkeypatch.setattr(search_mod, "cem_plan", spy)  # the CEM search every agent's planning call runs
    model = LinearHeads(gains=[1.0], offsets=[0.0], context_size=0)
    cfg = CEMConfig(population=20, horizon=4, iterations=2, elites=4)
    agent = MPCAgent(model, lambda s, a, s2: s2[..., 0], None, cfg, num_envs=2, act_dim=1, particles=1)
    obs = np.zeros((2, 1), np.float32)
    a0 = agent.act(obs)
    assert torch.equal(seen[0], torch.zeros(2, 4, 1))
    assert np.allclose(a0, seen[1][:, 0].numpy())
    agent.act(obs)
    assert torch.equal(seen[2], shift_plan(seen[1]))  # previous final mean shifted, tail 0
    agent.reset([1])
    agent.act(obs)
    assert torch.equal(seen[4][0], shift_plan(seen[3])[0]) and torch.equal(seen[4][1], torch.zeros(4, 1))


def test_oracle_context_agent_plans_with_the_set_confounders():
    wm = _tiny_world_model("oracle-context")
    with torch.no_grad():
        wm.conf_norm.mean.copy_(torch.tensor([1.0, 1.0]))
        wm.conf_norm.std.copy_(torch.tensor([0.5, 0.25]))
    cfg = CEMConfig(population=6, horizon=3, iterations=1, elites=2)
    agent = MPCAgent(wm, get_reward_fn(PENDULUM), None, cfg, num_envs=3, act_dim=1, particles=2, adapt_window=2)
    obs = np.zeros((3, 3), np.float32)
    with pytest.raises(ValueError, match="confounders"):
        agent.act(obs)  # the oracle cannot plan without them
    assert agent.history().confounders is None
    conf = np.array([[0.5, 1.0], [1.0, 1.5], [1.5, 0.5]], np.float32)
    agent.set_confounders(conf)
    a = agent.act(obs)
    assert a.shape == (3, 1)
    np.testing.assert_allclose(agent.last_context.numpy(), (conf - 1.0) / [0.5, 0.25])
    agent.observe(obs, a, obs + 0.1)
    agent.act(obs)  # adaptive heads scored with the stored contexts
    agent.set_confounders(np.array([[2.0, 2.0], [0.0, 0.0]]), indices=[2, 0])  # rows follow the given order
    np.testing.assert_array_equal(agent.history().confounders.numpy(), [[0.0, 0.0], [1.0, 1.5], [2.0, 2.0]])
    with pytest.raises(ValueError, match=r"\[1, k\]"):
        agent.set_confounders(conf, indices=[1])
    agent.set_confounders(None)
    assert agent.history().confounders is None
    with pytest.raises(ValueError, match="before setting some"):
        agent.set_confounders(conf[:1], indices=[0])
    # learned encoders ignore the field: the same contexts with or without it
    dom = MPCAgent(_tiny_world_model(), get_reward_fn(PENDULUM), None, cfg, num_envs=3, act_dim=1, particles=2)
    dom.act(obs)
    dom.observe(obs, a, obs + 0.1)
    before = dom.model.encode(dom.history())
    dom.set_confounders(conf)
    assert torch.equal(dom.model.encode(dom.history()), before)


def test_rollout_hands_the_envs_confounders_to_the_agent():
    from domino.training.rollout import make_envs, rollout

    class Recorder(RandomAgent):
        def set_confounders(self, values, indices=None):
            self.conf = None if values is None else np.asarray(values)

    settings = [dict(mass=0.5, length=1.5), dict(mass=1.3, length=0.7)]
    envs = make_envs(PENDULUM, "test", 2, 5, settings)
    agent = Recorder(act_dim=1, num_envs=2)
    eps = rollout(envs, agent, 5, [0, 1])
    np.testing.assert_array_equal(agent.conf, np.float32([[1.5, 0.5], [0.7, 1.3]]))  # sorted names: length, mass
    assert [e.confounders for e in eps] == [{"mass": 0.5, "length": 1.5}, {"mass": 1.3, "length": 0.7}]
