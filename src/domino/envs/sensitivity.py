"""How much each confounder changes one env step: from the same physical state and action, the next observation
at the low and at the high end of the confounder's train range (the others at their train-range middle).

Compared with the size of a step (the mean squared Δs) and with a learned model's one-step error, it says
whether a confounder can be seen one step ahead at all: a context inferred from a few transitions, or a model
trained on their prediction, cannot pick up an effect far below the model's own error.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from domino.envs.registry import env_class, env_info


def _middle(values: tuple[float, ...]) -> float:
    """The middle of a sorted set of values (the lower middle of an even count)."""
    ordered = sorted(values)
    return float(ordered[(len(ordered) - 1) // 2])


def _physics(env) -> Any:
    """The env's physical state: (qpos, qvel) of a MuJoCo env, the classic envs' ``state`` array."""
    return (env.data.qpos.copy(), env.data.qvel.copy()) if hasattr(env, "data") else np.array(env.state, copy=True)


def _restore(env, state: Any) -> None:
    """Put ``_physics``'s state back (MuJoCo: ``set_state``, which runs ``mj_forward``)."""
    if isinstance(state, tuple):
        env.set_state(*state)
    else:
        env.state = state.copy()


def confounder_effect(env_id: str, steps: int = 400, episode_length: int = 100, seed: int = 0,
                      split: str = "train") -> dict[str, Any]:
    """Per confounder, the mean squared difference (mean over steps and dims, raw observation units) of the next
    observation between the low and the high end of its values in ``split`` (``test``: the out-of-range values),
    from the same state and action. ``steps`` uniform-random actions from resets every ``episode_length`` steps
    (and after a terminating step) in the env with every confounder at its train-range middle; each (state,
    action) replayed in copies of the env with one confounder moved to either end. Also the mean squared step
    Δs at the middle (the scale of what a model predicts). Deterministic for a seed."""
    info = env_info(env_id)
    splits = env_class(info.id).space.splits
    if split not in splits:
        raise ValueError(f"unknown split {split!r} of {info.id}; valid splits: {', '.join(splits)}")
    train, ends = splits["train"], splits[split]
    middle = {name: _middle(values) for name, values in train.items()}
    env = env_class(info.id)(split="train", fixed=middle)
    rng = np.random.default_rng(seed)
    variants = {}
    for name, values in ends.items():
        for end, value in (("low", min(values)), ("high", max(values))):
            twin = copy.deepcopy(env)
            twin._apply_confounders({**middle, name: float(value)})  # before any state is set: mj_setConst may use data
            variants[(name, end)] = twin
    obs, _ = env.reset(seed=seed)
    sq_delta, diffs = [], {name: [] for name in train}
    for t in range(steps):
        if t and t % episode_length == 0:
            obs, _ = env.reset(seed=seed + t)
        action = rng.uniform(-1.0, 1.0, env.action_space.shape)
        state = _physics(env)
        nxt = {}
        for key, twin in variants.items():
            _restore(twin, state)
            nxt[key] = twin.step(action)[0]
        new_obs, _, terminated, _, _ = env.step(action)
        sq_delta.append(np.mean((np.asarray(new_obs, np.float64) - obs) ** 2))
        for name in train:
            diffs[name].append(np.mean((np.asarray(nxt[(name, "high")], np.float64) - nxt[(name, "low")]) ** 2))
        obs = env.reset(seed=seed + t)[0] if terminated else new_obs
    return {"env": info.id, "steps": steps, "split": split, "middle": middle,
            "range": {name: [float(min(v)), float(max(v))] for name, v in ends.items()},
            "mean_sq_delta": float(np.mean(sq_delta)),
            "effect": {name: float(np.mean(d)) for name, d in diffs.items()}}
