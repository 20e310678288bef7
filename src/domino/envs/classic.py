"""Classic-control envs with their own numpy dynamics: CartPole swing-up (f, l) and Pendulum (m, l).

CartPole swing-up follows the equations of motion of 0xangelo's ``gym-cartpole-swingup``
(``CartPoleSwingUpEnv._transition_fn``: cart 0.5 kg, pole 0.5 kg, g 9.82, friction 0.1 on ẋ,
dt 0.01, explicit Euler), with the force magnitude ``force`` (nominal 10: force = f·a) and the
pole length ``length`` (nominal 0.6) as confounders. Its reward is that package's
``CartPoleSwingUp-v0`` reward (``CartPoleSwingUpV0``): cos θ of the next state.

Pendulum follows Gymnasium's ``Pendulum-v1`` (g 10, dt 0.05, max speed 8, torque = 2·a) with
the bob mass ``mass`` and the rod length ``length`` as confounders; its reward is computed from
the state *before* the step and the applied torque, as Gymnasium does.
"""

from __future__ import annotations

from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from domino.envs import registry
from domino.envs.base import ConfoundedEnv
from domino.envs.confounders import ConfounderSpace

ArrayLike = np.ndarray | float

# ---------------------------------------------------------------------------------------------
# CartPole swing-up
# ---------------------------------------------------------------------------------------------
CARTPOLE_ID = "domino/CartPoleSwingUp-f-l-v0"
CART_MASS = 0.5
POLE_MASS = 0.5
CARTPOLE_GRAVITY = 9.82
CARTPOLE_FRICTION = 0.1
CARTPOLE_DT = 0.01
X_THRESHOLD = 2.4
CARTPOLE_INIT_STD = 0.2  # N(0, 0.2) on (x, ẋ, θ − π, θ̇) at reset, as the package


def cartpole_swingup_dynamics(
    state: np.ndarray, action: np.ndarray, force: ArrayLike = 10.0, length: ArrayLike = 0.6
) -> np.ndarray:
    """One explicit-Euler step of the swing-up cartpole: state [..., 4] = (x, ẋ, θ, θ̇), action [...] in [-1, 1]."""
    state = np.asarray(state, dtype=np.float64)
    x, x_dot, theta, theta_dot = np.moveaxis(state, -1, 0)  # each [...]
    u = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * force  # [...] newtons
    sin, cos = np.sin(theta), np.cos(theta)
    m_total = CART_MASS + POLE_MASS
    mp_l = POLE_MASS * length
    g, mu = CARTPOLE_GRAVITY, CARTPOLE_FRICTION
    x_acc = (
        -2.0 * mp_l * theta_dot**2 * sin + 3.0 * POLE_MASS * g * sin * cos + 4.0 * u - 4.0 * mu * x_dot
    ) / (4.0 * m_total - 3.0 * POLE_MASS * cos**2)
    theta_acc = (
        -3.0 * mp_l * theta_dot**2 * sin * cos + 6.0 * m_total * g * sin + 6.0 * (u - mu * x_dot) * cos
    ) / (4.0 * length * m_total - 3.0 * mp_l * cos**2)
    dt = CARTPOLE_DT
    return np.stack(
        [x + x_dot * dt, x_dot + x_acc * dt, theta + theta_dot * dt, theta_dot + theta_acc * dt], axis=-1
    )


def cartpole_swingup_obs(state: np.ndarray) -> np.ndarray:
    """Observation (x, ẋ, cos θ, sin θ, θ̇) [..., 5] of states [..., 4]."""
    state = np.asarray(state, dtype=np.float64)
    x, x_dot, theta, theta_dot = np.moveaxis(state, -1, 0)
    return np.stack([x, x_dot, np.cos(theta), np.sin(theta), theta_dot], axis=-1)


def cartpole_swingup_obs_dynamics(
    obs: np.ndarray, action: np.ndarray, force: ArrayLike = 10.0, length: ArrayLike = 0.6
) -> np.ndarray:
    """Exact next observation [..., 5] from observations [..., 5] and actions [..., 1] (a planner oracle)."""
    obs = np.asarray(obs, dtype=np.float64)
    theta = np.arctan2(obs[..., 3], obs[..., 2])  # the dynamics depend on θ only through sin, cos
    state = np.stack([obs[..., 0], obs[..., 1], theta, obs[..., 4]], axis=-1)
    return cartpole_swingup_obs(cartpole_swingup_dynamics(state, np.asarray(action)[..., 0], force, length))


def cartpole_swingup_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """Swing-up reward cos θ' of the next state (``CartPoleSwingUp-v0``): [..., 5] → [...]."""
    return next_obs[..., 2]


def cartpole_swingup_termination(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """Done when the cart leaves the track, |x'| > 2.4: [..., 5] → bool [...]."""
    return next_obs[..., 0].abs() > X_THRESHOLD


class CartPoleSwingUpEnv(ConfoundedEnv):
    """Cart-pole swing-up with force scale ``force`` (f) and pole length ``length`` (l) as confounders."""

    space = ConfounderSpace(
        names=("force", "length"),
        splits={
            "train": {
                "force": tuple(float(f) for f in range(5, 16)),
                "length": (0.40, 0.45, 0.50, 0.55, 0.60),
            },
            "test": {"force": (3.0, 3.5, 16.5, 17.0), "length": (0.25, 0.30, 0.70, 0.75)},
        },
    )

    def __init__(self, split: str = "train", confounders=None, fixed=None) -> None:
        super().__init__(split, confounders, fixed)
        big = np.finfo(np.float32).max
        high = np.array([big, big, 1.0, 1.0, big], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.state = np.zeros(4)
        self._apply_confounders(self.confounders)

    def _apply_confounders(self, values: dict[str, float]) -> None:
        self.force, self.length = values["force"], values["length"]

    def _obs(self) -> np.ndarray:
        return cartpole_swingup_obs(self.state).astype(np.float32)

    def _reset_state(self) -> np.ndarray:
        self.state = self.np_random.normal(loc=[0.0, 0.0, np.pi, 0.0], scale=CARTPOLE_INIT_STD)
        return self._obs()

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        self.state = cartpole_swingup_dynamics(self.state, action[0], self.force, self.length)
        reward = float(np.cos(self.state[2]))
        terminated = bool(abs(self.state[0]) > X_THRESHOLD)
        return self._obs(), reward, terminated, {}


# ---------------------------------------------------------------------------------------------
# Pendulum
# ---------------------------------------------------------------------------------------------
PENDULUM_ID = "domino/Pendulum-m-l-v0"
PENDULUM_GRAVITY = 10.0
PENDULUM_DT = 0.05
PENDULUM_MAX_SPEED = 8.0
PENDULUM_MAX_TORQUE = 2.0
PENDULUM_INIT_NOISE = 0.1  # θ ~ π + U(−0.1, 0.1), θ̇ ~ U(−0.1, 0.1) at reset (hanging down)


def angle_normalize(theta: np.ndarray) -> np.ndarray:
    """Wrap angles to [−π, π)."""
    return (theta + np.pi) % (2.0 * np.pi) - np.pi


def pendulum_dynamics(
    state: np.ndarray, torque: np.ndarray, mass: ArrayLike = 1.0, length: ArrayLike = 1.0
) -> np.ndarray:
    """One step of Gymnasium's Pendulum-v1: state [..., 2] = (θ, θ̇), torque [...] (clipped to ±2)."""
    state = np.asarray(state, dtype=np.float64)
    theta, theta_dot = state[..., 0], state[..., 1]
    u = np.clip(np.asarray(torque, dtype=np.float64), -PENDULUM_MAX_TORQUE, PENDULUM_MAX_TORQUE)
    g, dt = PENDULUM_GRAVITY, PENDULUM_DT
    new_theta_dot = theta_dot + (3.0 * g / (2.0 * length) * np.sin(theta) + 3.0 / (mass * length**2) * u) * dt
    new_theta_dot = np.clip(new_theta_dot, -PENDULUM_MAX_SPEED, PENDULUM_MAX_SPEED)
    return np.stack([theta + new_theta_dot * dt, new_theta_dot], axis=-1)


def pendulum_obs(state: np.ndarray) -> np.ndarray:
    """Observation (cos θ, sin θ, θ̇) [..., 3] of states [..., 2]."""
    state = np.asarray(state, dtype=np.float64)
    return np.stack([np.cos(state[..., 0]), np.sin(state[..., 0]), state[..., 1]], axis=-1)


def pendulum_obs_dynamics(
    obs: np.ndarray, action: np.ndarray, mass: ArrayLike = 1.0, length: ArrayLike = 1.0
) -> np.ndarray:
    """Exact next observation [..., 3] from observations [..., 3] and actions [..., 1] in [-1, 1]."""
    obs = np.asarray(obs, dtype=np.float64)
    state = np.stack([np.arctan2(obs[..., 1], obs[..., 0]), obs[..., 2]], axis=-1)
    torque = PENDULUM_MAX_TORQUE * np.clip(np.asarray(action, dtype=np.float64)[..., 0], -1.0, 1.0)
    return pendulum_obs(pendulum_dynamics(state, torque, mass, length))


def pendulum_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """−(θ² + 0.1 θ̇² + 0.001 u²) of the pre-step obs [..., 3] and torque u = 2·a, a [..., 1] → [...]."""
    theta = torch.atan2(obs[..., 1], obs[..., 0])  # already in (−π, π]
    u = PENDULUM_MAX_TORQUE * act[..., 0].clamp(-1.0, 1.0)
    return -(theta**2 + 0.1 * obs[..., 2] ** 2 + 0.001 * u**2)


class PendulumEnv(ConfoundedEnv):
    """Gymnasium's Pendulum-v1 physics with bob mass ``mass`` (m) and rod length ``length`` (l) as confounders."""

    space = ConfounderSpace(
        names=("mass", "length"),
        splits={
            "train": {
                "mass": tuple(round(0.75 + 0.05 * i, 2) for i in range(11)),
                "length": tuple(round(0.75 + 0.05 * i, 2) for i in range(11)),
            },
            "test": {"mass": (0.50, 0.70, 1.30, 1.50), "length": (0.50, 0.70, 1.30, 1.50)},
        },
    )

    def __init__(self, split: str = "train", confounders=None, fixed=None) -> None:
        super().__init__(split, confounders, fixed)
        high = np.array([1.0, 1.0, PENDULUM_MAX_SPEED], dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.state = np.array([np.pi, 0.0])
        self._apply_confounders(self.confounders)

    def _apply_confounders(self, values: dict[str, float]) -> None:
        self.mass, self.length = values["mass"], values["length"]

    def _obs(self) -> np.ndarray:
        return pendulum_obs(self.state).astype(np.float32)

    def _reset_state(self) -> np.ndarray:
        noise = self.np_random.uniform(-PENDULUM_INIT_NOISE, PENDULUM_INIT_NOISE, size=2)
        self.state = np.array([np.pi, 0.0]) + noise
        return self._obs()

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        theta, theta_dot = self.state
        u = PENDULUM_MAX_TORQUE * float(action[0])
        reward = -(angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * u**2)
        self.state = pendulum_dynamics(self.state, u, self.mass, self.length)
        return self._obs(), float(reward), False, {}


# Exact obs-space dynamics (obs [..., o], action [..., a], **confounders) -> next obs, for oracle models.
OBS_DYNAMICS: dict[str, Callable[..., np.ndarray]] = {
    CARTPOLE_ID: cartpole_swingup_obs_dynamics,
    PENDULUM_ID: pendulum_obs_dynamics,
}

registry.add(
    registry.EnvInfo(
        id=CARTPOLE_ID,
        entry_point="domino.envs.classic:CartPoleSwingUpEnv",
        max_episode_steps=500,
        reward_fn=cartpole_swingup_reward,
        termination_fn=cartpole_swingup_termination,
        reward_dims=(2,),
        obs_dim=5,
        act_dim=1,
    )
)
registry.add(
    registry.EnvInfo(
        id=PENDULUM_ID,
        entry_point="domino.envs.classic:PendulumEnv",
        max_episode_steps=200,
        reward_fn=pendulum_reward,
        reward_dims=(0, 1, 2),
        obs_dim=3,
        act_dim=1,
    )
)
