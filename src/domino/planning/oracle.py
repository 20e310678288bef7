"""An oracle MPC agent: the learned agent's batched CEM, scored on the envs' TRUE dynamics.

``OracleAgent`` plans for B envs stepped together (the same list ``rollout`` steps). At every
control step it reads each env's exact current state from ``env.unwrapped`` and scores each CEM
candidate by simulating it with the env's own dynamics at the env's current confounders — all
B × P candidates in one batch, no Python loop per candidate:

* Pendulum / CartPole swing-up: the env's numpy dynamics (``pendulum_dynamics``,
  ``cartpole_swingup_dynamics``) in float64, vectorised over [B, P], looped over the horizon.
  Pendulum's reward is the env's own (pre-step state, ``angle_normalize``, torque 2·a); CartPole's
  is cos θ' and a candidate's rewards after its terminating step (|x'| > 2.4) do not count (the
  terminating step's own reward does), as in the env.
* MuJoCo envs: ``mujoco.rollout`` (a persistent multithreaded ``Rollout`` pool, one ``MjData`` per
  thread) on the env's own ``MjModel`` (which carries the current mass, damping and crippling), from
  the env's full physics state plus its solver warm start (``qacc_warmstart``), each action held for
  ``frame_skip`` substeps as ``ctrl = mid + (a · cripple_mask) · half``. This reproduces ``mj_step``
  bit for bit. The observations are rebuilt from qpos/qvel at each env-step boundary by a
  vectorised copy of each class's ``_get_obs`` (finite-difference v_x, torso rotation, applied ctrl
  cost, clipped qvel), and the rewards come from the env's own batched reward fn
  (``domino.envs.get_reward_fn``) in float64.

The score is the undiscounted sum of rewards over the horizon (deterministic dynamics: one
evaluation per candidate, no particles). The planner is the config's (``kind`` ``cem`` or ``icem``,
through the same ``search`` call as the MPC agent): the executed action is the first action of its
``PlanResult.action`` (CEM: the final mean; iCEM: the best sequence found); the final mean is kept,
shifted by one step (filled with 0, the box midpoint), as the next warm start, and iCEM's kept elites
are carried per env (forgotten on ``reset``) — exactly as :class:`~domino.planning.agent.MPCAgent`.
"""

from __future__ import annotations

import os
import time
from typing import Callable, Sequence

import gymnasium as gym
import mujoco
import mujoco.rollout
import numpy as np
import torch

from domino.envs import classic, locomotion
from domino.envs.registry import ENVS, env_class, env_info, get_reward_fn
from domino.planning.cem import CEMConfig
from domino.planning.optimizer import PlanResult, shift_plan
from domino.planning.search import index_mask, reset_state, search, shift_state

__all__ = ["NoTrueDynamicsError", "OracleAgent", "has_true_dynamics", "oracle_env_ids"]

_FULLPHYSICS = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
_CTRL = int(mujoco.mjtState.mjSTATE_CTRL)


class NoTrueDynamicsError(ValueError):
    """The oracle cannot simulate this env (its class is not one of the suite's)."""


# -- vectorised observations of the MuJoCo families: (env, qpos [N, S, nq], qvel [N, S, nv],
# applied [N, S-1, nu]) -> obs [N, S, o] for S = T + 1 env-step boundaries (index 0 = now) --------
def _vx(env, qpos: np.ndarray) -> np.ndarray:
    """Finite-difference root v_x [N, S]: the env's current ``_vx`` at 0, then (x_k − x_{k−1}) / dt."""
    vx = np.empty(qpos.shape[:2])
    vx[:, 0] = env._vx
    vx[:, 1:] = (qpos[:, 1:, 0] - qpos[:, :-1, 0]) / env.dt
    return vx


def _forward_velocity_obs(env, qpos, qvel, applied):
    return np.concatenate([_vx(env, qpos)[..., None], qpos[..., env.qpos_start:], qvel], axis=-1)


def _crippled_half_cheetah_obs(env, qpos, qvel, applied):
    cost = np.empty(qpos.shape[:2])
    cost[:, 0] = env._applied_cost
    cost[:, 1:] = env.ctrl_cost_weight * np.einsum("nta,nta->nt", applied, applied)
    return np.concatenate([_forward_velocity_obs(env, qpos, qvel, applied), cost[..., None]], axis=-1)


def _hopper_obs(env, qpos, qvel, applied):
    return np.concatenate([qpos[..., 1:], np.clip(qvel, -10.0, 10.0)], axis=-1)


def _slim_humanoid_obs(env, qpos, qvel, applied):
    return np.concatenate([qpos[..., 2:], qvel], axis=-1)


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 9] (row-major) of unit quaternions [..., 4] (w, x, y, z), as ``mju_quat2Mat``."""
    w, x, y, z = np.moveaxis(quat, -1, 0)
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    wx, wy, wz, xy, xz, yz = w * x, w * y, w * z, x * y, x * z, y * z
    return np.stack(
        [ww + xx - yy - zz, 2 * (xy - wz), 2 * (xz + wy),
         2 * (xy + wz), ww - xx + yy - zz, 2 * (yz - wx),
         2 * (xz - wy), 2 * (yz + wx), ww - xx - yy + zz],
        axis=-1,
    )


def _crippled_ant_obs(env, qpos, qvel, applied):
    quat = qpos[..., 3:7]
    rot = quat_to_mat(quat / np.linalg.norm(quat, axis=-1, keepdims=True))
    return np.concatenate([qpos, qvel, rot, qpos[..., :3]], axis=-1)


_MUJOCO_OBS: dict[type, Callable[..., np.ndarray]] = {
    locomotion.HalfCheetahEnv: _forward_velocity_obs,
    locomotion.AntEnv: _forward_velocity_obs,
    locomotion.HopperEnv: _hopper_obs,
    locomotion.SlimHumanoidEnv: _slim_humanoid_obs,
    locomotion.CrippledAntEnv: _crippled_ant_obs,
    locomotion.CrippledHalfCheetahEnv: _crippled_half_cheetah_obs,
}
_CLASSIC = (classic.PendulumEnv, classic.CartPoleSwingUpEnv)


def _supported_ids() -> dict[type, str]:
    """Env class -> registered id, for the classes the oracle can simulate."""
    out = {}
    for env_id in ENVS:
        cls = env_class(env_id)
        if cls in _MUJOCO_OBS or cls in _CLASSIC:
            out[cls] = env_id
    return out


def oracle_env_ids() -> tuple[str, ...]:
    """The registered ids whose true dynamics the oracle can simulate."""
    return tuple(_supported_ids().values())


def has_true_dynamics(env_id_or_env: str | gym.Env) -> bool:
    """Whether the oracle can simulate this env (an id, alias or env; the class must match exactly)."""
    if isinstance(env_id_or_env, str):
        try:
            return env_class(env_info(env_id_or_env).id) in _supported_ids()
        except KeyError:
            return False
    return type(getattr(env_id_or_env, "unwrapped", env_id_or_env)) in _supported_ids()


def _env_id(env: gym.Env) -> str:
    cls = type(env.unwrapped)
    ids = _supported_ids()
    if cls not in ids:
        raise NoTrueDynamicsError(
            f"OracleAgent has no true dynamics for {cls.__module__}.{cls.__qualname__} "
            f"(env {getattr(getattr(env, 'spec', None), 'id', None) or env!r}); supported: {', '.join(ids.values())} "
            "(the exact env classes; a subclass may change the dynamics or observations)"
        )
    return ids[cls]


class OracleAgent:
    """CEM-MPC on the true dynamics of ``envs`` (the list ``rollout`` steps), with the MPCAgent API."""

    def __init__(self, envs: Sequence[gym.Env], cem: CEMConfig, seed: int = 0, threads: int | None = None) -> None:
        envs = list(envs)
        if not envs:
            raise ValueError("OracleAgent needs at least one env")
        ids = [_env_id(env) for env in envs]
        if len(set(ids)) != 1:
            raise ValueError(f"OracleAgent plans for envs of one id at a time, got {sorted(set(ids))}")
        self.envs, self.env_id, self.cem = envs, ids[0], cem
        self.num_envs = len(envs)
        self.act_dim = int(envs[0].action_space.shape[0])
        self.low, self.high = -1.0, 1.0
        self.reward_fn = get_reward_fn(self.env_id)
        self.generator = torch.Generator().manual_seed(seed)
        self.plan_ms = 0.0  # wall time of the last act()
        self.last_heads = np.full(self.num_envs, -1, dtype=np.int64)  # no heads: always −1
        self._plan = torch.zeros(self.num_envs, cem.horizon, self.act_dim)  # [B, T, A] warm start
        self._planner_state = None  # iCEM: the kept elites, per env
        self.last_plan: PlanResult | None = None
        cls = type(envs[0].unwrapped)
        self._mujoco = cls in _MUJOCO_OBS
        self.threads = int(threads) if threads is not None else (os.cpu_count() or 1)
        if self.threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self._pool: mujoco.rollout.Rollout | None = None
        if self._mujoco:
            self._obs_fn = _MUJOCO_OBS[cls]
            model = envs[0].unwrapped.model
            # nthread 0 = run on the calling thread (no pool) when one thread is asked for
            self._pool = mujoco.rollout.Rollout(nthread=self.threads if self.threads > 1 else 0)
            self._datas = [mujoco.MjData(model) for _ in range(self.threads)]
            self._nq, self._nv = model.nq, model.nv
            self._nstate = mujoco.mj_stateSize(model, _FULLPHYSICS)
            self._state_buf: np.ndarray | None = None

    # -- API ---------------------------------------------------------------------------------
    def reset(self, indices: Sequence[int] | np.ndarray | None = None) -> None:
        """Forget the warm-start plans (and iCEM's kept elites) of these envs (None = all)."""
        m = torch.as_tensor(index_mask(indices, self.num_envs))
        with torch.inference_mode():
            self._plan[m] = 0.5 * (self.low + self.high)
            self._planner_state = reset_state(self._planner_state, m)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Plan from every env's true current state; returns the first planned actions [B, a]."""
        t0 = time.perf_counter()
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[0] != self.num_envs:
            raise ValueError(f"obs must have shape [{self.num_envs}, o], got {obs.shape}")
        with torch.inference_mode():
            objective = self._objective()
            res = search(objective, self._plan, self.cem, self.generator, self.low, self.high, self._planner_state)
            self._plan = shift_plan(res.mean, fill=0.5 * (self.low + self.high))
            self._planner_state = shift_state(res.state)
            self.last_plan = res
            action = res.action[:, 0].clamp(self.low, self.high).numpy()
        self.plan_ms = 1e3 * (time.perf_counter() - t0)
        return action

    def observe(self, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray) -> None:
        """Nothing to remember: the next act() reads the true state."""

    def imagined_returns(self, actions: torch.Tensor) -> torch.Tensor:
        """True returns [B, P] (float64) of action sequences [B, P, T, A] from the envs' current states."""
        with torch.inference_mode():
            return self._objective()(torch.as_tensor(actions))

    def imagined_observations(self, actions: torch.Tensor) -> torch.Tensor:
        """Observations [B, P, T + 1, o] (float64; index 0 = now) along action sequences [B, P, T, A].

        What the oracle simulates, for checks against the real env (for CartPole, the steps after a
        candidate's termination are simulated on as if the track went on).
        """
        with torch.inference_mode():
            acts = self._check(torch.as_tensor(actions))
            u = [env.unwrapped for env in self.envs]
            if self._mujoco:
                return torch.from_numpy(self._mujoco_obs(u, acts)[0]).view(*acts.shape[:2], acts.shape[2] + 1, -1)
            b, p, t, _ = acts.shape
            state = np.stack([np.asarray(e.state, dtype=np.float64) for e in u])  # [B, d]
            s = np.broadcast_to(state[:, None], (b, p, state.shape[-1])).copy()
            if isinstance(u[0], classic.PendulumEnv):
                mass = np.array([e.mass for e in u], dtype=np.float64)[:, None]
                length = np.array([e.length for e in u], dtype=np.float64)[:, None]
                step = lambda s, a: classic.pendulum_dynamics(s, classic.PENDULUM_MAX_TORQUE * a, mass, length)  # noqa: E731
                obs_fn = classic.pendulum_obs
            else:
                force = np.array([e.force for e in u], dtype=np.float64)[:, None]
                length = np.array([e.length for e in u], dtype=np.float64)[:, None]
                step = lambda s, a: classic.cartpole_swingup_dynamics(s, a, force, length)  # noqa: E731
                obs_fn = classic.cartpole_swingup_obs
            out = [obs_fn(s)]
            for k in range(t):
                s = step(s, acts[:, :, k, 0])
                out.append(obs_fn(s))
            return torch.from_numpy(np.stack(out, axis=2))

    def close(self) -> None:
        """Shut the rollout thread pool down (also done when the agent is garbage collected)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    # -- objectives --------------------------------------------------------------------------
    def _objective(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """The scorer of candidates [B, P, T, A] -> [B, P] from the envs' states right now."""
        u = [env.unwrapped for env in self.envs]
        if self._mujoco:
            return lambda actions: self._mujoco_returns(u, self._check(actions))
        if isinstance(u[0], classic.PendulumEnv):
            state = np.stack([np.asarray(e.state, dtype=np.float64) for e in u])  # [B, 2]
            mass = np.array([e.mass for e in u], dtype=np.float64)[:, None]  # [B, 1]
            length = np.array([e.length for e in u], dtype=np.float64)[:, None]
            return lambda actions: self._pendulum_returns(state, mass, length, self._check(actions))
        state = np.stack([np.asarray(e.state, dtype=np.float64) for e in u])  # [B, 4]
        force = np.array([e.force for e in u], dtype=np.float64)[:, None]
        length = np.array([e.length for e in u], dtype=np.float64)[:, None]
        return lambda actions: self._cartpole_returns(state, force, length, self._check(actions))

    def _check(self, actions: torch.Tensor) -> np.ndarray:
        """Candidates as float64 numpy [B, P, T, A], clipped to the box as env.step does."""
        if actions.ndim != 4 or actions.shape[0] != self.num_envs or actions.shape[3] != self.act_dim:
            raise ValueError(f"actions must be [{self.num_envs}, P, T, {self.act_dim}], got {tuple(actions.shape)}")
        return np.clip(actions.detach().cpu().numpy().astype(np.float64), self.low, self.high)

    @staticmethod
    def _pendulum_returns(state, mass, length, acts) -> torch.Tensor:
        b, p, t, _ = acts.shape
        s = np.broadcast_to(state[:, None], (b, p, 2)).copy()  # [B, P, 2]
        ret = np.zeros((b, p))
        for k in range(t):
            u = classic.PENDULUM_MAX_TORQUE * acts[:, :, k, 0]  # [B, P]
            theta, theta_dot = s[..., 0], s[..., 1]
            ret -= classic.angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * u**2
            s = classic.pendulum_dynamics(s, u, mass, length)
        return torch.from_numpy(ret)

    @staticmethod
    def _cartpole_returns(state, force, length, acts) -> torch.Tensor:
        b, p, t, _ = acts.shape
        s = np.broadcast_to(state[:, None], (b, p, 4)).copy()  # [B, P, 4]
        ret = np.zeros((b, p))
        alive = np.ones((b, p), dtype=bool)
        for k in range(t):
            s = classic.cartpole_swingup_dynamics(s, acts[:, :, k, 0], force, length)
            ret += np.where(alive, np.cos(s[..., 2]), 0.0)
            alive &= ~(np.abs(s[..., 0]) > classic.X_THRESHOLD)
        return torch.from_numpy(ret)

    def _mujoco_returns(self, envs: list, acts: np.ndarray) -> torch.Tensor:
        b, p, t, a = acts.shape
        obs, n = self._mujoco_obs(envs, acts)
        obs_t = torch.from_numpy(obs)
        act_t = torch.from_numpy(acts.reshape(n, t, a))
        rew = self.reward_fn(obs_t[:, :-1], act_t, obs_t[:, 1:])  # [N, T]
        return rew.sum(-1).view(b, p)

    def _mujoco_obs(self, envs: list, acts: np.ndarray) -> tuple[np.ndarray, int]:
        """Observations [N = B·P, T + 1, o] of the true MuJoCo rollouts of candidates [B, P, T, A]."""
        b, p, t, a = acts.shape
        n, fs = b * p, int(envs[0].frame_skip)
        state0 = np.empty((b, self._nstate))
        warm0 = np.empty((b, self._nv))
        mask = np.empty((b, a))
        mid, half = np.empty((b, a)), np.empty((b, a))
        models = []
        for i, e in enumerate(envs):
            mujoco.mj_getState(e.model, e.data, state0[i], _FULLPHYSICS)  # time, qpos, qvel, act, history, plugin
            warm0[i] = e.data.qacc_warmstart  # the solver warm start: needed for bit-exact mj_step
            mask[i], mid[i], half[i] = e.cripple_mask, e._ctrl_mid, e._ctrl_half
            models.extend([e.model] * p)  # the env's own model: current mass, damping, crippling
        applied = acts * mask[:, None, None, :]  # [B, P, T, A] crippled actuators zeroed
        ctrl = mid[:, None, None, :] + applied * half[:, None, None, :]
        control = np.repeat(ctrl.reshape(n, t, a), fs, axis=1)  # [N, T·fs, nu]: held for frame_skip substeps
        if self._state_buf is None or self._state_buf.shape != (n, t * fs, self._nstate):
            self._state_buf = np.empty((n, t * fs, self._nstate))
        states, _ = self._pool.rollout(
            models, self._datas, np.repeat(state0, p, axis=0), control, control_spec=_CTRL,
            initial_warmstart=np.repeat(warm0, p, axis=0), state=self._state_buf,
        )
        nq, nv = self._nq, self._nv
        now = np.repeat(state0[:, None], p, axis=0)  # [N, 1, nstate]
        bounds = np.concatenate([now, states[:, fs - 1::fs]], axis=1)  # [N, T+1, nstate] at env-step boundaries
        qpos, qvel = bounds[..., 1:1 + nq], bounds[..., 1 + nq:1 + nq + nv]
        # the obs fns read per-env attributes (dt, _vx, ...): env by env, each over its P candidates
        obs = np.concatenate(
            [self._obs_fn(e, qpos[i * p:(i + 1) * p], qvel[i * p:(i + 1) * p], applied[i]) for i, e in enumerate(envs)]
        )
        return obs, n
