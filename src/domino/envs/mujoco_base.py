"""The MuJoCo base of the locomotion envs: raw ``mujoco`` bindings, mass/damping scaling, crippling."""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from domino.envs.base import ConfoundedEnv

ASSETS = Path(__file__).resolve().parent / "assets"
GYM_ASSETS = Path(os.path.dirname(gymnasium.__file__)) / "envs" / "mujoco" / "assets"


_KNOWN_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


def load_model(path: str | os.PathLike) -> mujoco.MjModel:
    """Compile an XML, silencing MuJoCo's deprecation warning for ``settotalmass``.

    Gymnasium's half-cheetah (and so the PETS one) uses ``settotalmass``; MuJoCo warns on every
    compile and appends to ``MUJOCO_LOG.TXT`` in the working directory. Rewriting the XML without
    it changes masses by 1 ulp (and breaks bit-for-bit parity with Gymnasium), so the warning is
    filtered here instead; any other warning is passed on (to a user handler, else ``warnings``).
    """
    previous = mujoco.get_mju_user_warning()

    def handler(msg: str) -> None:
        if any(msg.startswith(w) for w in _KNOWN_WARNINGS):
            return
        if previous is not None:
            previous(msg)
        else:
            warnings.warn(f"MuJoCo: {msg}", RuntimeWarning, stacklevel=3)

    mujoco.set_mju_user_warning(handler)
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    finally:
        mujoco.set_mju_user_warning(previous)


def asset_path(name: str) -> Path:
    """Our own asset if we ship one (``src/domino/envs/assets``), else Gymnasium's installed one."""
    own = ASSETS / name
    return own if own.exists() else GYM_ASSETS / name


class MujocoConfoundedEnv(ConfoundedEnv):
    """A confounded MuJoCo env: ``mass`` scales every ``body_mass``, ``damping`` every ``dof_damping``.

    Both scale copies of the compiled model's originals, so nothing drifts across resets. Actions
    in [-1, 1] are rescaled to the actuators' ``ctrlrange``; one env step is
    ``mujoco.mj_step(model, data, nstep=frame_skip)``. Subclasses may zero crippled actuators via
    ``self.cripple_mask`` (applied to the [-1, 1] action before rescaling).

    ``recompute_constants=True`` (default) calls ``mujoco.mj_setConst`` after the masses change, as
    MuJoCo's documentation requires: it recomputes ``body_subtreemass``, ``body_invweight0``,
    ``dof_invweight0``, ``dof_M0`` and ``actuator_acc0`` (``model.stat`` stays as compiled). The
    inverse weights scale the constraint (contact, joint-limit) impedance, so with recomputation a
    heavier robot also gets contacts of matching softness; ``False`` is the reference code's
    behaviour: masses overwritten only, constants left at their nominal values (constraints then
    behave as for the nominal masses). At mass = 1 both are identical (``mj_setConst`` on the
    compiled model reproduces its constants bit for bit). At mass 1.5 the two differ by
    ~1e-4 (Ant) to ~5e-2 (humanoid) in the state after one env step from rest, and the
    trajectories diverge to O(1) within 20 steps (contacts are chaotic).
    """

    xml_file: ClassVar[str]
    frame_skip: ClassVar[int]
    obs_dim: ClassVar[int]
    reset_noise_scale: ClassVar[float]
    qvel_noise: ClassVar[str] = "uniform"  # Gymnasium v5: "uniform" ±scale, or "normal" scale·N(0, 1)

    def __init__(
        self,
        split: str = "train",
        confounders: Mapping[str, Sequence[float]] | None = None,
        fixed: Mapping[str, float] | None = None,
        recompute_constants: bool = True,
    ) -> None:
        super().__init__(split=split, confounders=confounders, fixed=fixed)
        self.recompute_constants = bool(recompute_constants)
        self.model = load_model(asset_path(self.xml_file))
        self.data = mujoco.MjData(self.model)
        self.init_qpos = self.data.qpos.copy()  # [nq]
        self.init_qvel = self.data.qvel.copy()  # [nv]
        self.original_mass = self.model.body_mass.copy()  # [nbody]
        self.original_damping = self.model.dof_damping.copy()  # [nv]
        self.dt = float(self.model.opt.timestep * self.frame_skip)
        lo, hi = self.model.actuator_ctrlrange.T.copy()  # [nu] each
        limited = self.model.actuator_ctrllimited.astype(bool)
        self._ctrl_low = np.where(limited, lo, -1.0)
        self._ctrl_high = np.where(limited, hi, 1.0)
        self._ctrl_mid = 0.5 * (self._ctrl_high + self._ctrl_low)  # ctrl = mid + half · a
        self._ctrl_half = 0.5 * (self._ctrl_high - self._ctrl_low)
        self.cripple_mask = np.ones(self.model.nu)  # [nu], 0 = actuator disabled
        self.action_space = spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.obs_dim,), dtype=np.float64)

    # -- physics helpers ----------------------------------------------------------------------
    def _apply_confounders(self, values: dict[str, float]) -> None:
        self.model.body_mass[:] = self.original_mass * values["mass"]
        self.model.dof_damping[:] = self.original_damping * values["damping"]
        if self.recompute_constants:
            mujoco.mj_setConst(self.model, self.data)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Set joint positions/velocities and run ``mj_forward`` (as Gymnasium, plus a cleared solver warm start)."""
        qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
        if qpos.shape != (self.model.nq,) or qvel.shape != (self.model.nv,):
            raise ValueError(
                f"set_state needs qpos of shape ({self.model.nq},) and qvel of shape ({self.model.nv},), "
                f"got {qpos.shape} and {qvel.shape}"
            )
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        self.data.act[:] = 0.0
        self.data.qacc_warmstart[:] = 0.0  # so the next state is a function of (qpos, qvel, action) alone
        mujoco.mj_forward(self.model, self.data)
        self._on_set_state()

    def _on_set_state(self) -> None:
        """Hook: refresh whatever the observation keeps from the previous state."""

    def state_vector(self) -> np.ndarray:
        return np.concatenate([self.data.qpos, self.data.qvel])

    def applied_action(self, action: np.ndarray) -> np.ndarray:
        """The [-1, 1] action after crippling (crippled actuators zeroed)."""
        return np.asarray(action, dtype=np.float64) * self.cripple_mask

    def to_ctrl(self, action: np.ndarray) -> np.ndarray:
        """Rescale a [-1, 1] action to the actuators' ctrlrange."""
        return self._ctrl_mid + np.asarray(action) * self._ctrl_half

    def _simulate(self, action: np.ndarray) -> np.ndarray:
        """Apply the (crippled) action for ``frame_skip`` substeps; return the applied [-1, 1] action."""
        applied = action * self.cripple_mask  # action is float64 [nu] (base.step)
        self.data.ctrl[:] = self._ctrl_mid + applied * self._ctrl_half
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        return applied

    def _reset_state(self) -> np.ndarray:
        mujoco.mj_resetData(self.model, self.data)  # as Gymnasium: clears warm starts, time, ctrl
        c = self.reset_noise_scale
        qpos = self.init_qpos + self.np_random.uniform(-c, c, size=self.model.nq)
        if self.qvel_noise == "normal":
            qvel = self.init_qvel + c * self.np_random.standard_normal(self.model.nv)
        else:
            qvel = self.init_qvel + self.np_random.uniform(-c, c, size=self.model.nv)
        self.set_state(qpos, qvel)
        self.episode_start_state = (qpos, qvel)  # (qpos, qvel) the episode started from (bench replays)
        return self._get_obs()

    def _get_obs(self) -> np.ndarray:
        raise NotImplementedError

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        raise NotImplementedError
