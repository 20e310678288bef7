"""Suite-wide env contract, parametrised over every registered id (classic and MuJoCo)."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import domino.envs as E
from domino.envs import ConfounderError, UnknownEnvError

IDS = list(E.ENV_IDS)

# Appendix Table 3 + reference notes §2 (Hopper: the release's sets; crippled joint: the release's).
_MD_75 = (0.75, 0.85, 1.0, 1.15, 1.25)
_MD_40 = (0.40, 0.50, 1.50, 1.60)
EXPECTED_SPLITS: dict[str, dict[str, dict[str, tuple[float, ...]]]] = {
    "CartPoleSwingUp": {
        "train": {"force": (5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0),
                  "length": (0.40, 0.45, 0.50, 0.55, 0.60)},
        "test": {"force": (3.0, 3.5, 16.5, 17.0), "length": (0.25, 0.30, 0.70, 0.75)},
    },
    "Pendulum": {
        "train": {"mass": (0.75, 0.80, 0.85, 0.90, 0.95, 1.0, 1.05, 1.10, 1.15, 1.20, 1.25),
                  "length": (0.75, 0.80, 0.85, 0.90, 0.95, 1.0, 1.05, 1.10, 1.15, 1.20, 1.25)},
        "test": {"mass": (0.50, 0.70, 1.30, 1.50), "length": (0.50, 0.70, 1.30, 1.50)},
    },
    "HalfCheetah": {
        "train": {"mass": (0.75, 0.85, 1.0, 1.15, 1.25), "damping": (0.75, 0.85, 1.0, 1.15, 1.25)},
        "test": {"mass": (0.40, 0.50, 1.50, 1.60), "damping": (0.40, 0.50, 1.50, 1.60)},
    },
    "Ant": {
        "train": {"mass": (0.75, 0.85, 1.0, 1.15, 1.25), "damping": (0.75, 0.85, 1.0, 1.15, 1.25)},
        "test": {"mass": (0.40, 0.50, 1.50, 1.60), "damping": (0.40, 0.50, 1.50, 1.60)},
    },
    "Hopper": {
        "train": {"mass": (0.5, 0.75, 1.0, 1.25, 1.5), "damping": (0.5, 0.75, 1.0, 1.25, 1.5)},
        "test": {"mass": (0.25, 0.375, 1.75, 2.0), "damping": (0.25, 0.375, 1.75, 2.0)},
    },
    "SlimHumanoid": {
        "train": {"mass": (0.80, 0.90, 1.0, 1.15, 1.25), "damping": (0.80, 0.90, 1.0, 1.15, 1.25)},
        "test": {"mass": (0.60, 0.70, 1.50, 1.60), "damping": (0.60, 0.70, 1.50, 1.60)},
    },
    "CrippledAnt": {
        "train": {"mass": _MD_75, "damping": _MD_75, "leg": (0.0, 1.0, 2.0)},
        "test": {"mass": _MD_40, "damping": _MD_40, "leg": (3.0,)},
    },
    "CrippledHalfCheetah": {
        "train": {"mass": _MD_75, "damping": _MD_75, "joint": (0.0, 1.0, 2.0, 3.0)},
        "test": {"mass": _MD_40, "damping": _MD_40, "joint": (4.0, 5.0)},
    },
}


def _family(env_id: str) -> str:
    """``domino/CrippledAnt-m-d-v0`` → ``CrippledAnt``."""
    return env_id.removeprefix("domino/").split("-")[0]


def _space(env_id: str):
    return E.registry.env_class(env_id).space


def _rollout(env_id: str, n: int, seed: int, split: str = "train", episode_len: int = 100):
    """≥ n random transitions over several short episodes: obs, act, next_obs, reward, terminated."""
    env = gym.make(env_id, split=split)
    env.action_space.seed(seed)
    rows = {k: [] for k in ("obs", "act", "next_obs", "reward", "terminated")}
    obs, _ = env.reset(seed=seed)
    t = 0
    while len(rows["obs"]) < n:
        act = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(act)
        for k, v in zip(rows, (obs, act, next_obs, reward, terminated)):
            rows[k].append(v)
        obs, t = next_obs, t + 1
        if terminated or truncated or t >= episode_len:
            obs, _ = env.reset()
            t = 0
    env.close()
    return {k: np.asarray(v) for k, v in rows.items()}


@pytest.fixture(scope="module", params=IDS)
def transitions(request):
    return request.param, _rollout(request.param, 1000, seed=0)


# ---------------------------------------------------------------------------------------------


def test_classic_envs_registered():
    assert {"domino/CartPoleSwingUp-f-l-v0", "domino/Pendulum-m-l-v0"} <= set(IDS)
    assert all(i in gym.registry for i in IDS)


@pytest.mark.parametrize("split", ["train", "test"])
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env(env_id, split):
    env = gym.make(env_id, split=split)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # gymnasium's checker warnings; unbounded Box obs (as gymnasium's own MuJoCo envs have) are fine,
    # and bitwise step determinism ("although similar") has its own test below
    benign = ("infinity", "although similar")
    msgs = [str(w.message) for w in caught if "WARN:" in str(w.message) and not any(b in str(w.message) for b in benign)]
    assert msgs == []
    env.close()


def test_reward_fn_equals_env_reward(transitions):
    env_id, d = transitions
    n = len(d["reward"])
    assert n >= 1000
    as_t = lambda k: torch.as_tensor(d[k], dtype=torch.float64)  # noqa: E731
    pred = E.get_reward_fn(env_id)(as_t("obs"), as_t("act"), as_t("next_obs"))
    assert pred.shape == (n,)
    assert (pred.numpy() - d["reward"]).__abs__().max() < 1e-5
    # batched over extra leading dims, and float32 (what a planner feeds) within float32 rounding
    m = n // 2 * 2
    pred2 = E.get_reward_fn(env_id)(*(as_t(k)[:m].reshape(2, m // 2, -1).float() for k in ("obs", "act", "next_obs")))
    assert pred2.shape == (2, m // 2)
    np.testing.assert_allclose(pred2.reshape(-1).double().numpy(), d["reward"][:m], rtol=1e-5, atol=1e-4)


def test_termination_fn_equals_env_flag(transitions):
    env_id, d = transitions
    fn = E.get_termination_fn(env_id)
    if fn is None:
        assert not d["terminated"].any()
        return
    as_t = lambda k: torch.as_tensor(d[k], dtype=torch.float64)  # noqa: E731
    flags = fn(as_t("obs"), as_t("act"), as_t("next_obs"))
    assert flags.dtype == torch.bool and flags.shape == d["terminated"].shape
    np.testing.assert_array_equal(flags.numpy(), d["terminated"])


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_rollout_is_bitwise_reproducible(env_id):
    """reset(seed) + the same actions gives the same observations exactly, even after earlier episodes."""
    env = gym.make(env_id)
    acts = np.random.default_rng(0).uniform(-1, 1, (6, *env.action_space.shape)).astype(np.float32)
    runs = []
    for _ in range(2):
        first, _ = env.reset(seed=7)
        runs.append(np.stack([first] + [env.step(a)[0] for a in acts]))  # [7, o]
    env.close()
    fresh = gym.make(env_id)
    first, _ = fresh.reset(seed=7)
    runs.append(np.stack([first] + [fresh.step(a)[0] for a in acts]))
    fresh.close()
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


def _confounder_sequence(env_id: str, seed: int, resets: int = 8) -> list[dict[str, float]]:
    env = gym.make(env_id)
    seq = [env.reset(seed=seed)[1]["confounders"]]
    seq += [env.reset()[1]["confounders"] for _ in range(resets - 1)]
    env.close()
    return seq


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_confounder_sequence(env_id):
    a, b, c = (_confounder_sequence(env_id, s) for s in (11, 11, 12))
    assert a == b
    assert a != c
    assert len({json.dumps(x, sort_keys=True) for x in a}) > 1  # redrawn at every reset


@pytest.mark.parametrize("env_id", IDS)
def test_train_test_disjoint_and_values_come_from_split(env_id):
    space = _space(env_id)
    assert {"train", "test"} <= set(space.splits)
    for name in space.names:
        train, test = set(space.splits["train"][name]), set(space.splits["test"][name])
        assert train and test and not (train & test), name
    for split in ("train", "test"):
        env = gym.make(env_id, split=split)
        env.reset(seed=0)
        for _ in range(10):
            conf = env.reset()[1]["confounders"]
            assert all(conf[n] in space.splits[split][n] for n in space.names)
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_info_has_confounders_and_key_at_reset_and_every_step(env_id):
    env = gym.make(env_id)
    env.action_space.seed(0)
    seen: dict[str, tuple] = {}
    _, info = env.reset(seed=0)
    for episode in range(20):
        if episode:
            _, info = env.reset()
        conf, key = info["confounders"], info["env_key"]
        assert set(conf) == set(_space(env_id).names)
        assert key == E.environment_key(conf)
        for _ in range(3 if episode < 2 else 0):
            *_, info = env.step(env.action_space.sample())
            assert info["confounders"] == conf and info["env_key"] == key
        seen[key] = tuple(sorted(conf.items()))
    values = list(seen.values())
    assert len(values) == len(set(values))  # distinct keys ↔ distinct values
    assert len(seen) > 1
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_confounders_and_fixed_kwargs(env_id):
    space = _space(env_id)
    first, *rest = space.names
    test_vals = space.splits["test"][first]
    pick = tuple(test_vals[:2]) if len(test_vals) > 1 else (test_vals[0], space.splits["train"][first][0])
    env = gym.make(env_id, confounders={first: list(pick)})
    env.reset(seed=0)
    drawn = {env.reset()[1]["confounders"][first] for _ in range(30)}
    assert drawn == set(pick)
    env.close()
    pinned = {n: float(space.splits["test"][n][-1]) for n in space.names}
    env = gym.make(env_id, split="train", fixed=pinned)
    env.reset(seed=1)
    for _ in range(5):
        assert env.reset()[1]["confounders"] == pinned
    env.close()


def _one_line(exc: BaseException, *must_contain: str) -> None:
    msg = str(exc)
    assert "\n" not in msg
    for s in must_contain:
        assert s in msg, (s, msg)


def test_unknown_env_ids():
    with pytest.raises(UnknownEnvError) as e:
        E.env_info("domino/Nope-v0")
    _one_line(e.value, *IDS)
    with pytest.raises(UnknownEnvError) as e:
        E.make("nope")
    _one_line(e.value, *IDS, E.env_info(IDS[0]).alias)
    # gymnasium's own error: one line, and it suggests the valid name when one is close
    with pytest.raises(gym.error.Error) as e:
        gym.make("domino/Pendulum-v0")
    _one_line(e.value, "Pendulum-m-l")
    assert E.make("pendulum-m-l").spec.id == "domino/Pendulum-m-l-v0"  # aliases work


@pytest.mark.parametrize("env_id", IDS)
def test_bad_confounder_input(env_id):
    space = _space(env_id)
    with pytest.raises(ConfounderError) as e:
        gym.make(env_id, split="validation")
    _one_line(e.value, *space.splits)
    with pytest.raises(ConfounderError) as e:
        gym.make(env_id, fixed={"bogus": 1.0})
    _one_line(e.value, *space.names)
    with pytest.raises(ConfounderError) as e:
        gym.make(env_id, confounders={"bogus": [1.0]})
    _one_line(e.value, *space.names)
    with pytest.raises(ConfounderError) as e:
        gym.make(env_id, confounders={space.names[0]: []})
    _one_line(e.value, space.names[0])


@pytest.mark.parametrize("family", list(EXPECTED_SPLITS))
def test_split_tables_match_reference(family):
    ids = [i for i in IDS if _family(i) == family]
    assert len(ids) == 1, f"{family}: registered ids {ids}"  # every family of the suite, exactly once
    (env_id,) = ids
    space = _space(env_id)
    expected = EXPECTED_SPLITS[family]
    assert set(space.names) == set(expected["train"])
    for split, sets in expected.items():
        for name, values in sets.items():
            got = sorted(float(v) for v in space.splits[split][name])
            assert got == pytest.approx(sorted(values), abs=1e-12), (split, name)


def test_describe_matches_envs():
    rows = E.describe_all()
    assert [r["id"] for r in rows] == IDS
    json.dumps(rows)  # JSON-ready
    for row in rows:
        env = gym.make(row["id"])
        assert row["obs_dim"] == env.observation_space.shape[0]
        assert row["act_dim"] == env.action_space.shape[0]
        assert row["max_episode_steps"] == env.spec.max_episode_steps
        space = _space(row["id"])
        assert row["confounders"] == list(space.names)
        assert row["splits"] == {s: {n: list(map(float, v)) for n, v in sets.items()} for s, sets in space.splits.items()}
        assert E.describe(row["alias"]) == row
        env.close()
    cart = E.describe("cartpoleswingup-f-l")
    assert (cart["obs_dim"], cart["act_dim"], cart["max_episode_steps"]) == (5, 1, 500)
    assert cart["splits"]["test"]["force"] == [3.0, 3.5, 16.5, 17.0]
    pend = E.describe("domino/Pendulum-m-l-v0")
    assert (pend["obs_dim"], pend["act_dim"], pend["max_episode_steps"], pend["confounders"]) == (3, 1, 200, ["mass", "length"])


@pytest.mark.parametrize("env_id", IDS)
def test_registered_dims_are_the_envs(env_id):
    """``env_dims`` (what make_trainer reads, no env built) is what gym.make's env has."""
    env = gym.make(env_id)
    try:
        assert E.env_dims(env_id) == (env.observation_space.shape[0], env.action_space.shape[0])
        assert E.env_dims(E.env_info(env_id).alias) == E.env_dims(env_id)
    finally:
        env.close()
