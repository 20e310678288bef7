"""The base class of every multi-confounded env: draws confounders at reset and reports them."""

from __future__ import annotations

from typing import Any, ClassVar, Mapping, Sequence

import gymnasium as gym
import numpy as np

from domino.envs.confounders import ConfounderSpace, ConfounderSets, draw, environment_key


class ConfoundedEnv(gym.Env):
    """A Gymnasium env whose hidden dynamics parameters are redrawn from a split at every reset.

    Subclasses set ``space`` (names and splits), ``observation_space``/``action_space`` (actions
    in [-1, 1]), and implement ``_apply_confounders`` (change the physics), ``_reset_state``
    (return the first observation) and ``_step`` (return obs, reward, terminated, extra info).
    The current values are on ``self.confounders``; ``info`` carries them (``"confounders"``)
    and the environment id (``"env_key"``) at reset and at every step.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}
    space: ClassVar[ConfounderSpace]

    def __init__(
        self,
        split: str = "train",
        confounders: Mapping[str, Sequence[float]] | None = None,
        fixed: Mapping[str, float] | None = None,
    ) -> None:
        self.split = split
        self.confounder_sets: ConfounderSets = self.space.resolve(split, confounders, fixed)
        self.confounders: dict[str, float] = {n: vals[0] for n, vals in self.confounder_sets.items()}

    # -- subclass hooks ---------------------------------------------------------------------
    def _apply_confounders(self, values: dict[str, float]) -> None:
        raise NotImplementedError

    def _reset_state(self) -> np.ndarray:
        raise NotImplementedError

    def _step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict[str, Any]]:
        raise NotImplementedError

    # -- gymnasium API ----------------------------------------------------------------------
    @property
    def env_key(self) -> str:
        """The environment id of the current confounder values (cached per draw: it is in every step's info)."""
        if getattr(self, "_key_of", None) != self.confounders:
            self._key_of, self._key = dict(self.confounders), environment_key(self.confounders)
        return self._key

    def _info(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        info = {"confounders": dict(self.confounders), "env_key": self.env_key}
        if extra:
            info.update(extra)
        return info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.confounders = draw(self.confounder_sets, self.np_random)
        self._apply_confounders(self.confounders)
        obs = self._reset_state()
        return obs, self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        obs, reward, terminated, extra = self._step(action)
        return obs, float(reward), bool(terminated), False, self._info(extra)
