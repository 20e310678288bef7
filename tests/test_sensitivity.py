"""The one-step confounder effect (domino.envs.sensitivity) against independent references: Pendulum's closed-form
dynamics, and fresh MuJoCo envs built at each value and set to each state."""

from __future__ import annotations

import numpy as np
import pytest

from domino.envs.classic import PENDULUM_MAX_TORQUE, PendulumEnv, pendulum_dynamics, pendulum_obs
from domino.envs.registry import env_class, env_info
from domino.envs.sensitivity import confounder_effect


def _replay(env, steps: int, length: int, seed: int):
    """(physical states, actions, Δs²) of the rollout ``confounder_effect`` makes: its actions, resets and seeds."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    states, actions, sq = [], [], []
    for t in range(steps):
        if t and t % length == 0:
            obs, _ = env.reset(seed=seed + t)
        a = rng.uniform(-1.0, 1.0, env.action_space.shape)
        states.append((env.data.qpos.copy(), env.data.qvel.copy()) if hasattr(env, "data") else env.state.copy())
        actions.append(a)
        new, _, term, _, _ = env.step(a)
        sq.append(np.mean((np.asarray(new, np.float64) - obs) ** 2))
        obs = env.reset(seed=seed + t)[0] if term else new
    return states, actions, float(np.mean(sq))


def test_pendulum_effect_equals_the_closed_form() -> None:
    res = confounder_effect("pendulum-m-l", steps=60, episode_length=30, seed=3)
    assert res["middle"] == {"mass": 1.0, "length": 1.0} and res["range"]["mass"] == [0.75, 1.25]
    states, actions, sq = _replay(PendulumEnv(fixed={"mass": 1.0, "length": 1.0}), 60, 30, 3)
    for name in ("mass", "length"):
        diffs = []
        for s, a in zip(states, actions):
            ends = []
            for v in (0.75, 1.25):
                kw = {"mass": 1.0, "length": 1.0, name: v}
                ends.append(pendulum_obs(pendulum_dynamics(s, PENDULUM_MAX_TORQUE * float(a[0]), kw["mass"], kw["length"])))
            diffs.append(np.mean((ends[1] - ends[0]) ** 2))
        assert res["effect"][name] == pytest.approx(float(np.mean(diffs)), rel=1e-5)
        assert res["effect"][name] > 0
    assert res["mean_sq_delta"] == pytest.approx(sq, rel=1e-6)


def test_hopper_effect_equals_fresh_envs_at_each_value() -> None:
    cls = env_class(env_info("hopper-m-d").id)
    res = confounder_effect("hopper-m-d", steps=20, episode_length=10, seed=1)
    middle = res["middle"]
    states, actions, sq = _replay(cls(fixed=middle), 20, 10, 1)
    for name, (lo, hi) in res["range"].items():
        ends = [cls(fixed={**middle, name: v}) for v in (lo, hi)]
        for e in ends:
            e.reset(seed=0)
        diffs = []
        for (qpos, qvel), a in zip(states, actions):
            nxt = []
            for e in ends:
                e.set_state(qpos, qvel)
                nxt.append(np.asarray(e.step(a)[0], np.float64))
            diffs.append(np.mean((nxt[1] - nxt[0]) ** 2))
        np.testing.assert_allclose(res["effect"][name], np.mean(diffs), rtol=1e-9)
        assert res["effect"][name] > 0
    np.testing.assert_allclose(res["mean_sq_delta"], sq, rtol=1e-9)


def test_cli_envs_effect_lists_every_confounder_of_every_env() -> None:
    import json

    from typer.testing import CliRunner

    from domino.cli import app

    res = CliRunner().invoke(app, ["envs", "--effect", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert len(rows) == 8 and all(set(r["effect"]["effect"]) == set(r["confounders"]) for r in rows)
    assert all(v > 0 for r in rows for v in r["effect"]["effect"].values())
    table = CliRunner().invoke(app, ["envs", "--effect"])
    assert table.exit_code == 0 and "one-step effect" in table.stdout


def test_the_test_split_moves_each_confounder_across_its_out_of_range_values() -> None:
    """Pendulum's test values 0.5 … 1.5 from the train middle 1.0: against the closed form as above, and larger
    than the train range's effect (0.75 … 1.25)."""
    res = confounder_effect("pendulum-m-l", steps=60, episode_length=30, seed=3, split="test")
    assert res["range"] == {"mass": [0.5, 1.5], "length": [0.5, 1.5]} and res["middle"] == {"mass": 1.0, "length": 1.0}
    states, actions, _ = _replay(PendulumEnv(fixed={"mass": 1.0, "length": 1.0}), 60, 30, 3)
    ends = [pendulum_obs(pendulum_dynamics(s, PENDULUM_MAX_TORQUE * float(a[0]), 1.0, v))
            for s, a in zip(states, actions) for v in (0.5, 1.5)]
    expected = np.mean([np.mean((hi - lo) ** 2) for lo, hi in zip(ends[0::2], ends[1::2])])
    assert res["effect"]["length"] == pytest.approx(float(expected), rel=1e-5)
    train = confounder_effect("pendulum-m-l", steps=60, episode_length=30, seed=3)
    assert all(res["effect"][k] > train["effect"][k] for k in ("mass", "length"))
    with pytest.raises(ValueError, match="unknown split 'nope'"):
        confounder_effect("pendulum-m-l", split="nope")
