"""MuJoCo locomotion envs: HalfCheetah, Ant, Hopper, SlimHumanoid and the crippled variants (m, d).

Every reward is a function of (obs, act, next_obs) only, and the batched torch reward fns below
equal the env's reward on real transitions (reference-notes §3 bug 4). No env terminates early.
Reset noise is Gymnasium v5's for the same robot (cheetah/ant: qpos U(±0.1), qvel 0.1·N(0, 1);
hopper: U(±5e-3) both; humanoid: U(±1e-2) both).
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, Sequence

import mujoco
import numpy as np
import torch

from domino.envs.confounders import ConfounderError, ConfounderSpace
from domino.envs.mujoco_base import MujocoConfoundedEnv
from domino.envs.registry import EnvInfo, ModelSpec, add

# -- confounder sets (appendix Table 3; Hopper from the release) -----------------------------------
_MD_TRAIN = (0.75, 0.85, 1.0, 1.15, 1.25)
_MD_TEST = (0.40, 0.50, 1.50, 1.60)
_HOP_TRAIN = (0.5, 0.75, 1.0, 1.25, 1.5)
_HOP_TEST = (0.25, 0.375, 1.75, 2.0)
_HUM_TRAIN = (0.80, 0.90, 1.0, 1.15, 1.25)
_HUM_TEST = (0.60, 0.70, 1.50, 1.60)


def _md_space(train: tuple[float, ...], test: tuple[float, ...]) -> ConfounderSpace:
    return ConfounderSpace(
        names=("mass", "damping"),
        splits={"train": {"mass": train, "damping": train}, "test": {"mass": test, "damping": test}},
    )


# -- families --------------------------------------------------------------------------------------
class _ForwardVelocityEnv(MujocoConfoundedEnv):
    """obs = [finite-difference root v_x, qpos[qpos_start:], qvel]; r = v_x − ctrl_cost_weight·‖a‖² + alive_bonus.

    ``v_x = (x_after − x_before) / dt`` over the env step; it is 0 right after reset/``set_state`` (PETS).
    """

    qpos_start: ClassVar[int]
    ctrl_cost_weight: ClassVar[float]
    alive_bonus: ClassVar[float] = 0.0

    def _on_set_state(self) -> None:
        self._vx = 0.0

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([[self._vx], self.data.qpos[self.qpos_start:], self.data.qvel])

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        x_before = self.data.qpos[0]
        applied = self._simulate(action)
        self._vx = (self.data.qpos[0] - x_before) / self.dt
        ctrl_cost = self.ctrl_cost_weight * float(applied @ applied)
        reward = self._vx - ctrl_cost + self.alive_bonus
        return self._get_obs(), reward, False, {"x_velocity": self._vx, "reward_ctrl": -ctrl_cost}


class HalfCheetahEnv(_ForwardVelocityEnv):
    """PETS half-cheetah (m, d): obs = [finite-difference v_x, qpos[1:], qvel] (18); r = v_x − 0.1‖a‖².

    ``v_x = (x_after − x_before) / dt`` over the env step; it is 0 right after reset/``set_state``
    (as PETS). The ctrl cost is on the applied [-1, 1] action (equal to the commanded one here).
    """

    xml_file = "half_cheetah.xml"
    frame_skip = 5
    obs_dim = 18
    reset_noise_scale = 0.1
    qvel_noise = "normal"
    space = _md_space(_MD_TRAIN, _MD_TEST)
    qpos_start = 1
    ctrl_cost_weight = 0.1


class AntEnv(_ForwardVelocityEnv):
    """Ant (m, d): obs = [finite-difference torso v_x, qpos[2:], qvel] (28); r = v_x − 0.005‖a‖² + 0.05.

    Damping scales every entry of ``dof_damping`` (dof-indexed; the release sliced it by body
    indices, bug 5). Torso x = ``qpos[0]`` (the free joint sits at the torso origin).
    """

    xml_file = "ant.xml"
    frame_skip = 5
    obs_dim = 28
    reset_noise_scale = 0.1
    qvel_noise = "normal"
    space = _md_space(_MD_TRAIN, _MD_TEST)
    qpos_start = 2
    ctrl_cost_weight = 0.005
    alive_bonus = 0.05


class HopperEnv(MujocoConfoundedEnv):
    """Hopper (m, d): obs = [qpos[1:], clip(qvel, ±10)] (11); r = v_x + 1 − 1e-3‖a‖², no termination.

    ``v_x`` is the post-step root x-velocity as observed, ``clip(qvel[0], ±10)`` = ``next_obs[5]``
    (Gymnasium uses a finite difference of the excluded x position, not computable from obs).
    """

    xml_file = "hopper.xml"
    frame_skip = 4
    obs_dim = 11
    reset_noise_scale = 5e-3
    space = ConfounderSpace(
        names=("mass", "damping"),
        splits={
            "train": {"mass": _HOP_TRAIN, "damping": _HOP_TRAIN},
            "test": {"mass": _HOP_TEST, "damping": _HOP_TEST},
        },
    )

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos[1:], np.clip(self.data.qvel, -10.0, 10.0)])

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        applied = self._simulate(action)
        obs = self._get_obs()
        reward = obs[5] + 1.0 - 1e-3 * float(applied @ applied)
        return obs, reward, False, {"x_velocity": obs[5]}


class SlimHumanoidEnv(MujocoConfoundedEnv):
    """Slim humanoid (m, d): obs = [qpos[2:], qvel] (45); r = (0.25/0.015)·v_x − 0.1‖ctrl‖² + 5·[1 < z < 2].

    ``v_x = qvel[0]`` after the step (``next_obs[22]``), ``z = qpos[2]`` after the step
    (``next_obs[0]``), ``ctrl`` the actuator-space control (0.4·a for the ±0.4 ctrlrange).
    No termination (the alive bonus is simply not paid outside 1 < z < 2).
    """

    xml_file = "humanoid.xml"
    frame_skip = 5
    obs_dim = 45
    reset_noise_scale = 1e-2
    space = _md_space(_HUM_TRAIN, _HUM_TEST)

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([self.data.qpos[2:], self.data.qvel])

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        self._simulate(action)
        obs = self._get_obs()
        ctrl_cost = 0.1 * float(self.data.ctrl @ self.data.ctrl)
        alive = 5.0 * float(1.0 < obs[0] < 2.0)
        return obs, (0.25 / 0.015) * obs[22] - ctrl_cost + alive, False, {"x_velocity": obs[22]}


class CrippledAntEnv(AntEnv):
    """Crippled ant (m, d, leg): obs = [qpos, qvel, torso rotation (9), torso position (3)] (41); r = Δx_torso/dt + 0.05.

    Leg k zeroes the actuators of joints ``hip_{k+1}`` and ``ankle_{k+1}`` in the applied action
    (the release's mapping: 0 = front left → actuators 2, 3; 1 = front right → 4, 5; 2 = back
    left → 6, 7; 3 = back right → 0, 1). ``leg = -1`` cripples nothing. ``shrink_crippled_leg=True``
    also applies learning_to_adapt's geometry change: the crippled leg's thigh and ankle capsules
    get half their radius and half-length, the ankle capsule moves to the thigh capsule's local
    position, and both turn red (geometry only: inertias stay as compiled). Torso pose comes from
    the free joint's qpos (exact, unlike ``data.xpos``, which lags one substep after ``mj_step``).
    """

    obs_dim = 41
    space = ConfounderSpace(
        names=("mass", "damping", "leg"),
        splits={
            "train": {"mass": _MD_TRAIN, "damping": _MD_TRAIN, "leg": (0.0, 1.0, 2.0)},
            "test": {"mass": _MD_TEST, "damping": _MD_TEST, "leg": (3.0,)},
        },
    )

    def __init__(
        self,
        split: str = "train",
        confounders: Mapping[str, Sequence[float]] | None = None,
        fixed: Mapping[str, float] | None = None,
        recompute_constants: bool = True,
        shrink_crippled_leg: bool = False,
    ) -> None:
        super().__init__(split, confounders, fixed, recompute_constants)
        for v in self.confounder_sets["leg"]:
            if v not in (-1.0, 0.0, 1.0, 2.0, 3.0):
                raise ConfounderError(f"leg must be one of -1 (none), 0, 1, 2, 3; got {v!r}")
        self.shrink_crippled_leg = bool(shrink_crippled_leg)
        self._geom_size0 = self.model.geom_size.copy()
        self._geom_pos0 = self.model.geom_pos.copy()
        self._geom_rgba0 = self.model.geom_rgba.copy()
        m = self.model
        joint_of_actuator = list(m.actuator_trnid[:, 0])
        self._leg_actuators: list[list[int]] = []
        self._leg_geoms: list[tuple[int, int]] = []  # (thigh capsule, ankle capsule)
        self._rot = np.empty(9)  # torso rotation matrix buffer
        for k in range(4):
            joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{j}_{k + 1}") for j in ("hip", "ankle")]
            self._leg_actuators.append([joint_of_actuator.index(j) for j in joints])
            bodies = [m.jnt_bodyid[j] for j in joints]
            self._leg_geoms.append(tuple(int(np.flatnonzero(m.geom_bodyid == b)[0]) for b in bodies))

    def _apply_confounders(self, values: dict[str, float]) -> None:
        super()._apply_confounders(values)
        leg = int(values["leg"])
        self.cripple_mask = np.ones(self.model.nu)
        self.model.geom_size[:] = self._geom_size0
        self.model.geom_pos[:] = self._geom_pos0
        self.model.geom_rgba[:] = self._geom_rgba0
        if leg >= 0:
            self.cripple_mask[self._leg_actuators[leg]] = 0.0
            if self.shrink_crippled_leg:
                thigh, ankle = self._leg_geoms[leg]
                self.model.geom_size[[thigh, ankle], :2] *= 0.5
                self.model.geom_pos[ankle] = self._geom_pos0[thigh]
                self.model.geom_rgba[[thigh, ankle], :3] = (1.0, 0.0, 0.0)
        self.crippled_actuators = tuple(np.flatnonzero(self.cripple_mask == 0.0).tolist())

    def _get_obs(self) -> np.ndarray:
        mujoco.mju_quat2Mat(self._rot, self.data.qpos[3:7] / np.linalg.norm(self.data.qpos[3:7]))
        return np.concatenate([self.data.qpos, self.data.qvel, self._rot, self.data.qpos[:3]])

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        x_before = self.data.qpos[0]
        self._simulate(action)
        vx = (self.data.qpos[0] - x_before) / self.dt
        return self._get_obs(), vx + 0.05, False, {"x_velocity": vx, "crippled_actuators": self.crippled_actuators}


class CrippledHalfCheetahEnv(HalfCheetahEnv):
    """Crippled half-cheetah (m, d, joint): obs = HalfCheetah's 18 + last applied ctrl cost (19).

    ``joint = k`` zeroes actuator k (bthigh, bshin, bfoot, fthigh, fshin, ffoot = 0..5) in the
    applied action; ``-1`` cripples nothing. r = v_x − 0.1‖a_applied‖². The applied action is not
    a function of the commanded one without the hidden joint, so ``obs[18] = 0.1‖a_applied‖²``
    of the step that led here (0 at reset) makes the reward computable: ``r = next_obs[0] − next_obs[18]``.

    Splits: ``train``/``test`` are the release's joint sets {0,1,2,3} → {4,5}. ``train-appendix``/
    ``test-appendix`` read the appendix's "{0} → {1}" as an extreme *level*: value ℓ cripples ℓ + 1
    distinct joints drawn uniformly from all six at each reset (0 = one joint, 1 = two). The level
    reading is used when the split name ends in ``-appendix`` (or ``cripple_mode="level"``); the
    crippled actuators are in ``info["crippled_actuators"]`` (the env key holds the level only).
    """

    obs_dim = 19
    space = ConfounderSpace(
        names=("mass", "damping", "joint"),
        splits={
            "train": {"mass": _MD_TRAIN, "damping": _MD_TRAIN, "joint": (0.0, 1.0, 2.0, 3.0)},
            "test": {"mass": _MD_TEST, "damping": _MD_TEST, "joint": (4.0, 5.0)},
            "train-appendix": {"mass": _MD_TRAIN, "damping": _MD_TRAIN, "joint": (0.0,)},
            "test-appendix": {"mass": _MD_TEST, "damping": _MD_TEST, "joint": (1.0,)},
        },
    )

    def __init__(
        self,
        split: str = "train",
        confounders: Mapping[str, Sequence[float]] | None = None,
        fixed: Mapping[str, float] | None = None,
        recompute_constants: bool = True,
        cripple_mode: str | None = None,
    ) -> None:
        super().__init__(split, confounders, fixed, recompute_constants)
        if cripple_mode is None:
            cripple_mode = "level" if split.endswith("-appendix") else "joint"
        if cripple_mode not in ("joint", "level"):
            raise ValueError(f"cripple_mode must be 'joint' or 'level' (or None), got {cripple_mode!r}")
        self.cripple_mode = cripple_mode
        valid = (-1.0, 0.0, 1.0) if cripple_mode == "level" else (-1.0, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
        for v in self.confounder_sets["joint"]:
            if v not in valid:
                raise ConfounderError(f"joint ({cripple_mode} mode) must be one of {valid}; got {v!r}")
        self._applied_cost = 0.0

    def _apply_confounders(self, values: dict[str, float]) -> None:
        super()._apply_confounders(values)
        k = int(values["joint"])
        self.cripple_mask = np.ones(self.model.nu)
        if k >= 0:
            joints = [k] if self.cripple_mode == "joint" else self.np_random.choice(6, k + 1, replace=False)
            self.cripple_mask[np.asarray(joints)] = 0.0
        self.crippled_actuators = tuple(np.flatnonzero(self.cripple_mask == 0.0).tolist())

    def _on_set_state(self) -> None:
        super()._on_set_state()
        self._applied_cost = 0.0

    def _get_obs(self) -> np.ndarray:
        return np.concatenate([super()._get_obs(), [self._applied_cost]])

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        x_before = self.data.qpos[0]
        applied = self._simulate(action)
        self._vx = (self.data.qpos[0] - x_before) / self.dt
        self._applied_cost = self.ctrl_cost_weight * float(applied @ applied)
        info = {"x_velocity": self._vx, "reward_ctrl": -self._applied_cost, "crippled_actuators": self.crippled_actuators}
        return self._get_obs(), self._vx - self._applied_cost, False, info


# -- batched torch planning rewards: (obs [..., o], act [..., a], next_obs [..., o]) -> [...] --------
def _sq(act: torch.Tensor) -> torch.Tensor:
    return act.clamp(-1.0, 1.0).square().sum(-1)


def half_cheetah_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """v_x − 0.1‖a‖² with v_x = next_obs[0]."""
    return next_obs[..., 0] - 0.1 * _sq(act)


def ant_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """v_x − 0.005‖a‖² + 0.05 with v_x = next_obs[0]."""
    return next_obs[..., 0] - 0.005 * _sq(act) + 0.05


def hopper_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """v_x + 1 − 1e-3‖a‖² with v_x = next_obs[5] (clipped root x-velocity)."""
    return next_obs[..., 5] + 1.0 - 1e-3 * _sq(act)


SLIM_HUMANOID_CTRL_SCALE = 0.4  # humanoid.xml: every motor has ctrlrange ±0.4, so ctrl = 0.4·a


def slim_humanoid_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """(0.25/0.015)·next_obs[22] − 0.1‖0.4·a‖² + 5·[1 < next_obs[0] < 2]."""
    z = next_obs[..., 0]
    alive = ((z > 1.0) & (z < 2.0)).to(next_obs.dtype)
    ctrl_cost = 0.1 * SLIM_HUMANOID_CTRL_SCALE**2 * _sq(act)
    return (0.25 / 0.015) * next_obs[..., 22] - ctrl_cost + 5.0 * alive


ANT_DT = 0.05  # 0.01 s timestep × frame_skip 5


def crippled_ant_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """(x'_torso − x_torso)/dt + 0.05 from the torso-position block (obs[38])."""
    return (next_obs[..., 38] - obs[..., 38]) / ANT_DT + 0.05


def crippled_half_cheetah_reward(obs: torch.Tensor, act: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """v_x − 0.1‖a_applied‖² = next_obs[0] − next_obs[18]."""
    return next_obs[..., 0] - next_obs[..., 18]


# -- registry rows ---------------------------------------------------------------------------------
_M = "domino.envs.locomotion:"
_CHEETAH_SPEC = ModelSpec(absolute_target_dims=(0,), angle_dims=(2,), dropped_input_dims=(0,))
for _info in (
    EnvInfo("domino/HalfCheetah-m-d-v0", _M + "HalfCheetahEnv", 1000, half_cheetah_reward, None, _CHEETAH_SPEC, reward_dims=(0,), obs_dim=18, act_dim=6),
    EnvInfo("domino/Ant-m-d-v0", _M + "AntEnv", 1000, ant_reward, None, ModelSpec(absolute_target_dims=(0,)), reward_dims=(0,), obs_dim=28, act_dim=8),
    EnvInfo("domino/Hopper-m-d-v0", _M + "HopperEnv", 500, hopper_reward, None, ModelSpec(), reward_dims=(5,), obs_dim=11, act_dim=3),
    EnvInfo("domino/SlimHumanoid-m-d-v0", _M + "SlimHumanoidEnv", 1000, slim_humanoid_reward, None, ModelSpec(), reward_dims=(0, 22), obs_dim=45, act_dim=17),
    EnvInfo("domino/CrippledAnt-m-d-v0", _M + "CrippledAntEnv", 1000, crippled_ant_reward, None, ModelSpec(), reward_dims=(38,), obs_dim=41, act_dim=8),
    EnvInfo(
        "domino/CrippledHalfCheetah-m-d-v0",
        _M + "CrippledHalfCheetahEnv",
        1000,
        crippled_half_cheetah_reward,
        None,
        ModelSpec(absolute_target_dims=(0, 18), angle_dims=(2,), dropped_input_dims=(0, 18)),
        reward_dims=(0, 18),
        obs_dim=19,
        act_dim=6,
    ),
):
    add(_info)
