"""The loop's instruments (domino.training.instruments): imagined vs real return and k-step errors of executed plans."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import domino.envs  # noqa: F401  (registers domino/*-v0)
from domino.data import History
from domino.envs import env_info, get_reward_fn, get_termination_fn
from domino.envs.classic import cartpole_swingup_obs_dynamics, pendulum_obs_dynamics
from domino.planning import CEMConfig, MPCAgent
from domino.training.instruments import plan_check
from domino.training.rollout import make_envs, rollout

PENDULUM, CARTPOLE = "domino/Pendulum-m-l-v0", "domino/CartPoleSwingUp-f-l-v0"


class TrueModel:
    """An env's true observation dynamics as a 1-member, 1-head, context-free planning model with std 0."""

    ensemble_size, num_heads, history, context_size = 1, 1, 0, 0

    def __init__(self, step) -> None:
        self.step = step  # (obs [..., o] float64, act [..., a] float64) -> next obs

    def encode(self, history: History) -> torch.Tensor:
        return torch.zeros(history.delta.shape[0], 0)

    def predict(self, obs, act, context, head):
        mean = torch.as_tensor(self.step(obs.double().numpy(), act.double().numpy()), dtype=obs.dtype)
        return mean, torch.zeros_like(mean)


def _pendulum(mass: float = 1.0, length: float = 1.0) -> TrueModel:
    return TrueModel(lambda o, a: pendulum_obs_dynamics(o, a, mass, length))


def _agent(model, env: str, num_envs: int, horizon: int = 8, seed: int = 0) -> MPCAgent:
    cfg = CEMConfig(population=32, horizon=horizon, iterations=2, elites=4)
    return MPCAgent(model, get_reward_fn(env), get_termination_fn(env), cfg, num_envs=num_envs, act_dim=1,
                    particles=1, seed=seed)


def _episodes(model, env: str, setting: dict, count: int = 3, steps: int = 40):
    envs = make_envs(env, "train", count, steps, [setting] * count)
    return rollout(envs, _agent(model, env, count), steps, list(range(count)))


def test_true_dynamics_imagine_exactly_what_happened():
    """Pendulum at m = l = 1 planned and replayed on its own dynamics: the imagined H-step return of the executed
    actions equals the real one and the k-step error is 0 (float32 observations: to 1e-5 relative, 1e-9 MSE)."""
    model = _pendulum()
    eps = _episodes(model, PENDULUM, {"mass": 1.0, "length": 1.0})
    out = plan_check(_agent(model, PENDULUM, 3, seed=7), eps, time_limit=40, reward_dims=env_info(PENDULUM).reward_dims)
    assert out["plan_starts"] == 3 * 4  # starts 0, 10, 20, 30 with t + 8 <= 40
    real = out["plan_real_return"]
    assert real < -5.0  # a real cost, not a vacuous 0 = 0
    assert out["plan_imagined_return"] == pytest.approx(real, rel=1e-5)
    assert set(out["kstep_mse"]) == {"1", "5", "8"}
    for k, v in out["kstep_mse"].items():
        assert 0.0 <= v < 1e-9, (k, v)
    assert len(out["kstep_mse_by_dim"]["8"]) == 3


def test_wrong_model_errors_grow_with_k_and_returns_differ():
    """The same episodes replayed through a model with twice the mass: errors > 0, growing with k."""
    eps = _episodes(_pendulum(), PENDULUM, {"mass": 1.0, "length": 1.0})
    out = plan_check(_agent(_pendulum(mass=2.0), PENDULUM, 3), eps, 40, env_info(PENDULUM).reward_dims)
    k = out["kstep_mse"]
    assert 1e-6 < k["1"] < k["5"] < k["8"]
    assert out["kstep_mse_reward_dims"]["8"] == pytest.approx(k["8"])  # every Pendulum dim enters the reward
    assert abs(out["plan_imagined_return"] - out["plan_real_return"]) > 1e-3


class Push:
    """Full force to the right, whatever the state (drives the cart off the track)."""

    def reset(self, indices=None) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.ones((obs.shape[0], 1), np.float32)

    def observe(self, obs, act, next_obs) -> None: ...


def test_terminated_episodes_are_scored_to_their_end():
    """CartPole swing-up (terminates off the track) pushed right at full force: the episodes end
    early, their last starts run past the end with padded actions, and imagined still equals real."""
    model = TrueModel(lambda o, a: cartpole_swingup_obs_dynamics(o, a, 10.0, 0.6))
    setting = {"force": 10.0, "length": 0.6}
    envs = make_envs(CARTPOLE, "train", 2, 200, [setting] * 2)
    cfg = CEMConfig(population=32, horizon=10, iterations=2, elites=4)
    eps = rollout(envs, Push(), 200, [0, 1])
    assert all(ep.length < 200 for ep in eps)  # both terminated
    replay = MPCAgent(model, get_reward_fn(CARTPOLE), get_termination_fn(CARTPOLE), cfg, num_envs=2, act_dim=1,
                      particles=1)
    out = plan_check(replay, eps, time_limit=200)
    assert out["plan_starts"] == sum((ep.length + 9) // 10 for ep in eps)  # every start t < T is scored
    assert out["plan_imagined_return"] == pytest.approx(out["plan_real_return"], rel=1e-5, abs=1e-5)
    assert all(v < 1e-9 for v in out["kstep_mse"].values())
    assert np.isnan(out["kstep_mse_reward_dims"]["1"])  # no reward dims given


def test_starts_cut_by_the_time_limit_are_skipped():
    model = _pendulum()
    eps = _episodes(model, PENDULUM, {"mass": 1.0, "length": 1.0}, count=2, steps=25)
    out = plan_check(_agent(model, PENDULUM, 2), eps, time_limit=25)
    assert out["plan_starts"] == 2 * 2  # t = 0, 10 (t = 20 would need steps 20 ... 27)
    with pytest.raises(ValueError, match="plans for 3 envs"):
        plan_check(_agent(model, PENDULUM, 3), eps, time_limit=25)


def test_head_use_and_context_drift_by_hand():
    """head_share / head_switch_rate and context_within_share against hand counts and a brute-force variance."""
    from domino.training.instruments import context_within_share, head_use

    use = head_use([(0, 1), (1, 0), (0, 1), (1, 2), (0, 0), (1, 2)], num_heads=3, adaptive=True)
    assert use["head_share"] == pytest.approx([2 / 6, 2 / 6, 2 / 6], abs=1e-4)  # 4 significant digits
    assert use["head_switch_rate"] == pytest.approx(2 / 4)  # env 0: 1 1 0 (one switch); env 1: 0 2 2 (one)
    assert head_use([(0, 0)], 1, True)["head_share"] is None and head_use([(0, 0)], 3, False)["head_switch_rate"] is None
    rng = np.random.default_rng(0)
    constant = [(b, np.array([b, -b], float)) for b in range(3) for _ in range(4)]
    assert context_within_share(constant) == 0.0  # each episode's context fixed, episodes apart
    noisy = [(b, np.array([b, -b], float) + rng.normal(size=2)) for b in range(3) for _ in range(4)]
    x = np.stack([c for _, c in noisy]).reshape(3, 4, 2)
    want = ((x - x.mean(1, keepdims=True)) ** 2).sum() / ((x - x.reshape(-1, 2).mean(0)) ** 2).sum()
    assert context_within_share(noisy) == pytest.approx(want) and 0 < want < 1
    assert context_within_share([(0, np.zeros(0)), (0, np.zeros(0))]) is None  # no context


def test_plan_check_without_heads_or_context_reports_none():
    model = _pendulum()
    eps = _episodes(model, PENDULUM, {"mass": 1.0, "length": 1.0}, count=2, steps=25)
    out = plan_check(_agent(model, PENDULUM, 2), eps, time_limit=25)
    assert out["head_share"] is None and out["head_switch_rate"] is None and out["context_within_share"] is None
