"""CartPole swing-up and Pendulum: dynamics vs independent references, confounder effects, resets."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import domino.envs  # noqa: F401  (registers the ids)
from domino.envs import classic

# ---------------------------------------------------------------------------------------------
# CartPole swing-up: two independent references
# ---------------------------------------------------------------------------------------------


def _package_step(x, x_dot, theta, theta_dot, action):
    """Scalar transcription of gym-cartpole-swingup's ``_transition_fn`` (f = 10, l = 0.6)."""
    gravity, forcemag, deltat, friction = 9.82, 10.0, 0.01, 0.1
    cart_mass, pole_mass, pole_length = 0.5, 0.5, 0.6
    masstotal, mpl = cart_mass + pole_mass, pole_mass * pole_length
    a = min(max(action, -1.0), 1.0) * forcemag
    s, c = math.sin(theta), math.cos(theta)
    xdot_update = (
        -2 * mpl * (theta_dot**2) * s + 3 * pole_mass * gravity * s * c + 4 * a - 4 * friction * x_dot
    ) / (4 * masstotal - 3 * pole_mass * c**2)
    thetadot_update = (
        -3 * mpl * (theta_dot**2) * s * c + 6 * masstotal * gravity * s + 6 * (a - friction * x_dot) * c
    ) / (4 * pole_length * masstotal - 3 * mpl * c**2)
    return (
        x + x_dot * deltat,
        x_dot + xdot_update * deltat,
        theta + theta_dot * deltat,
        theta_dot + thetadot_update * deltat,
    )


def _lagrangian_step(state, action, force, length):
    """Euler step from the cart + uniform-rod Lagrangian, solving the 2x2 mass-matrix system."""
    M, m, g, mu, dt = 0.5, 0.5, 9.82, 0.1, 0.01
    x, xd, th, thd = state.T  # each [N]
    half = length / 2.0  # pivot → centre of mass; the rod's CoM sits at (x − half·sin θ, half·cos θ)
    F = np.clip(action, -1, 1) * force
    A = np.empty((len(x), 2, 2))
    A[:, 0, 0] = M + m
    A[:, 0, 1] = -m * half * np.cos(th)
    A[:, 1, 0] = -m * half * np.cos(th)
    A[:, 1, 1] = m * length**2 / 3.0  # rod inertia about its end
    b = np.stack([F - mu * xd - m * half * np.sin(th) * thd**2, m * g * half * np.sin(th)], axis=-1)
    acc = np.linalg.solve(A, b[..., None])[..., 0]  # [N, 2]
    return np.stack([x + xd * dt, xd + acc[:, 0] * dt, th + thd * dt, thd + acc[:, 1] * dt], axis=-1)


def _random_cartpole_states(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack(
        [rng.uniform(-2.4, 2.4, n), rng.uniform(-5, 5, n), rng.uniform(-np.pi, 3 * np.pi, n), rng.uniform(-10, 10, n)],
        axis=-1,
    )


def test_cartpole_equals_package_transcription_at_nominal():
    rng = np.random.default_rng(0)
    states = _random_cartpole_states(rng, 500)
    actions = rng.uniform(-1.5, 1.5, 500)  # includes out-of-box actions: both clip to [-1, 1]
    ours = classic.cartpole_swingup_dynamics(states, actions, 10.0, 0.6)  # [500, 4]
    ref = np.array([_package_step(*s, a) for s, a in zip(states, actions)])
    np.testing.assert_allclose(ours, ref, rtol=1e-13, atol=1e-13)


def test_cartpole_equals_lagrangian_for_any_confounders():
    rng = np.random.default_rng(1)
    states = _random_cartpole_states(rng, 400)
    actions = rng.uniform(-1, 1, 400)
    force = rng.uniform(3, 17, 400)
    length = rng.uniform(0.25, 0.75, 400)
    ours = classic.cartpole_swingup_dynamics(states, actions, force, length)
    np.testing.assert_allclose(ours, _lagrangian_step(states, actions, force, length), rtol=1e-10, atol=1e-10)


def test_cartpole_env_trajectory_equals_package():
    env = gym.make(classic.CARTPOLE_ID, fixed={"force": 10.0, "length": 0.6})
    obs, _ = env.reset(seed=3)
    state = tuple(env.unwrapped.state)
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = rng.uniform(-1, 1)
        obs, reward, terminated, truncated, _ = env.step(np.array([a], dtype=np.float32))
        state = _package_step(*state, float(np.float32(a)))
        np.testing.assert_allclose(env.unwrapped.state, state, rtol=1e-12, atol=1e-12)
        assert reward == pytest.approx(math.cos(state[2]), abs=1e-12)  # CartPoleSwingUp-v0: cos θ'
        expected_obs = [state[0], state[1], math.cos(state[2]), math.sin(state[2]), state[3]]
        np.testing.assert_allclose(obs, np.float32(expected_obs), rtol=0, atol=0)
        assert terminated == (abs(state[0]) > 2.4)
        if terminated:
            break


def test_cartpole_terminates_off_track_and_termination_fn_agrees():
    env = gym.make(classic.CARTPOLE_ID, fixed={"force": 10.0, "length": 0.6})
    obs, _ = env.reset(seed=0)
    env.unwrapped.state = np.array([2.39, 2.0, np.pi, 0.0])
    next_obs, _, terminated, _, _ = env.step(np.zeros(1, dtype=np.float32))
    assert terminated and next_obs[0] == pytest.approx(2.41, abs=1e-6)
    flags = classic.cartpole_swingup_termination(None, None, torch.tensor([[2.41, 0, -1, 0, 0], [2.39, 0, -1, 0, 0]]))
    assert flags.tolist() == [True, False]


def test_cartpole_reset_distribution():
    env = classic.CartPoleSwingUpEnv()
    env.reset(seed=0)
    starts = np.array([(env.reset(), env.state.copy())[1] for _ in range(2000)])  # [2000, 4]
    np.testing.assert_allclose(starts.mean(0), [0, 0, np.pi, 0], atol=0.03)
    np.testing.assert_allclose(starts.std(0), [0.2] * 4, atol=0.015)


def test_cartpole_force_scale_and_length_change_next_state():
    state = np.array([0.0, 0.0, np.pi, 0.0])  # hanging, at rest: only the force accelerates the cart
    x_dot = [classic.cartpole_swingup_dynamics(state, 1.0, f, 0.6)[1] for f in (5.0, 10.0, 15.0)]
    assert x_dot[0] > 0 and x_dot[0] < x_dot[1] < x_dot[2]  # a larger force scale accelerates the cart more
    np.testing.assert_allclose(x_dot[2] / x_dot[0], 3.0, rtol=1e-12)  # linear in f here
    tilted = np.array([0.0, 0.0, 0.3, 0.0])  # gravity swings a longer pole more slowly (θ̈ ∝ 1/l at rest)
    th_dot = [classic.cartpole_swingup_dynamics(tilted, 0.0, 10.0, l)[3] for l in (0.4, 0.6)]
    assert th_dot[0] > th_dot[1] > 0


def test_cartpole_obs_dynamics_oracle_matches_env():
    env = gym.make(classic.CARTPOLE_ID)
    obs, info = env.reset(seed=5)
    conf = info["confounders"]
    rng = np.random.default_rng(5)
    for _ in range(100):
        a = rng.uniform(-1, 1, size=1).astype(np.float32)
        pred = classic.cartpole_swingup_obs_dynamics(obs[None], a[None], **conf)[0]
        obs, _, terminated, _, _ = env.step(a)
        np.testing.assert_allclose(pred, obs, atol=2e-5)
        if terminated:
            break


# ---------------------------------------------------------------------------------------------
# Pendulum
# ---------------------------------------------------------------------------------------------


def test_pendulum_equals_gymnasium_step_by_step():
    ours = gym.make(classic.PENDULUM_ID, fixed={"mass": 1.0, "length": 1.0})
    ref = gym.make("Pendulum-v1").unwrapped
    ours.reset(seed=0)
    ref.reset(seed=0)
    ref.state = ours.unwrapped.state.copy()
    rng = np.random.default_rng(0)
    steps = 0
    for _ in range(200):
        a = rng.uniform(-1.2, 1.2, size=1)  # beyond the box too: both clip (ours the action, gym the torque)
        obs, reward, terminated, truncated, _ = ours.step(a.astype(np.float32))
        torque = 2.0 * np.clip(a.astype(np.float32).astype(np.float64), -1, 1)
        ref_obs, ref_reward, *_ = ref.step(torque)
        np.testing.assert_array_equal(obs, ref_obs)
        np.testing.assert_array_equal(ours.unwrapped.state, ref.state)
        assert reward == ref_reward
        assert not terminated
        steps += 1
        if truncated:
            break
    assert steps == 200 and truncated  # step limit 200


def test_pendulum_dynamics_closed_form_for_any_confounders():
    rng = np.random.default_rng(2)
    n = 1000
    state = np.stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-8, 8, n)], -1)
    torque = rng.uniform(-3, 3, n)
    m, l = rng.uniform(0.5, 1.5, n), rng.uniform(0.5, 1.5, n)
    nxt = classic.pendulum_dynamics(state, torque, m, l)
    u = np.clip(torque, -2, 2)
    # θ̈ = (m g (l/2) sin θ + u) / (m l² / 3) for a uniform rod pivoting at its end
    th_dot = np.clip(state[:, 1] + 0.05 * (m * 10 * (l / 2) * np.sin(state[:, 0]) + u) / (m * l**2 / 3), -8, 8)
    np.testing.assert_allclose(nxt[:, 1], th_dot, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(nxt[:, 0], state[:, 0] + 0.05 * th_dot, rtol=1e-12, atol=1e-12)


def test_pendulum_heavier_or_longer_accelerates_less():
    state = np.array([0.0, 0.0])  # upright, at rest: only the torque acts
    acc = lambda m, l: classic.pendulum_dynamics(state, 2.0, m, l)[1]  # noqa: E731
    assert acc(1.0, 1.0) == pytest.approx(0.05 * 3 * 2.0)
    assert acc(0.75, 1.0) > acc(1.0, 1.0) > acc(1.25, 1.0) > 0
    assert acc(1.0, 0.75) > acc(1.0, 1.0) > acc(1.0, 1.25) > 0


def test_pendulum_reset_hangs_with_documented_noise():
    env = classic.PendulumEnv()
    env.reset(seed=1)
    starts = np.array([(env.reset(), env.state.copy())[1] for _ in range(500)])  # [500, 2]
    assert np.all(np.abs(starts[:, 0] - np.pi) <= classic.PENDULUM_INIT_NOISE)
    assert np.all(np.abs(starts[:, 1]) <= classic.PENDULUM_INIT_NOISE)
    assert starts[:, 0].min() < np.pi - 0.08 and starts[:, 0].max() > np.pi + 0.08  # uniform over the range


def test_pendulum_reward_fn_pre_step_and_torque():
    obs = torch.tensor([[1.0, 0.0, 2.0], [-1.0, 0.0, 0.0]], dtype=torch.float64)  # θ = 0, θ = π
    act = torch.tensor([[0.5], [-3.0]], dtype=torch.float64)  # torques 1 and (clipped) −2
    r = classic.pendulum_reward(obs, act, torch.zeros_like(obs))
    torch.testing.assert_close(r, torch.tensor([-(0.1 * 4 + 0.001), -(math.pi**2 + 0.004)], dtype=torch.float64))


def test_pendulum_obs_dynamics_oracle_matches_env():
    env = gym.make(classic.PENDULUM_ID, split="test")
    obs, info = env.reset(seed=7)
    rng = np.random.default_rng(7)
    for _ in range(100):
        a = rng.uniform(-1, 1, size=1).astype(np.float32)
        pred = classic.pendulum_obs_dynamics(obs[None], a[None], **info["confounders"])[0]
        obs, *_ = env.step(a)
        np.testing.assert_allclose(pred, obs, atol=2e-5)


def test_dynamics_broadcast_over_batch_dims():
    rng = np.random.default_rng(4)
    states = _random_cartpole_states(rng, 24).reshape(2, 3, 4, 4)
    acts = rng.uniform(-1, 1, (2, 3, 4))
    out = classic.cartpole_swingup_dynamics(states, acts, 12.0, 0.5)
    assert out.shape == (2, 3, 4, 4)
    np.testing.assert_array_equal(out[1, 2], classic.cartpole_swingup_dynamics(states[1, 2], acts[1, 2], 12.0, 0.5))
    p = classic.pendulum_obs_dynamics(np.ones((5, 7, 3)) * [1, 0, 0], np.zeros((5, 7, 1)))
    assert p.shape == (5, 7, 3)


@pytest.mark.parametrize(
    "env_id, state, low, high, dim, sign",
    [
        # same hanging state, full push: the larger force scale gives the larger cart velocity (obs dim 1)
        (classic.CARTPOLE_ID, [0.0, 0.0, np.pi, 0.0], {"force": 5.0}, {"force": 15.0}, 1, +1),
        # the longer pole swings back more slowly from a tilt (θ̇, obs dim 4)
        (classic.CARTPOLE_ID, [0.0, 0.0, 0.3, 0.0], {"length": 0.4}, {"length": 0.6}, 4, -1),
        # upright at rest, full torque: heavier / longer → smaller θ̇ (obs dim 2)
        (classic.PENDULUM_ID, [0.0, 0.0], {"mass": 0.75}, {"mass": 1.25}, 2, -1),
        (classic.PENDULUM_ID, [0.0, 0.0], {"length": 0.75}, {"length": 1.25}, 2, -1),
    ],
)
def test_env_confounder_changes_next_state(env_id, state, low, high, dim, sign):
    nxt = []
    for fixed in (low, high):
        env = gym.make(env_id, fixed=fixed)
        env.reset(seed=0)
        env.unwrapped.state = np.array(state)
        nxt.append(env.step(np.ones(1, dtype=np.float32))[0])
    assert not np.array_equal(nxt[0], nxt[1])
    assert sign * (abs(nxt[1][dim]) - abs(nxt[0][dim])) > 1e-4
