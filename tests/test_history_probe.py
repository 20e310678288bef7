"""modelbench's history probe: the windows as the encoder reads them (checked against a brute-force build), and
supervised probes that find a confounder the dynamics depend on and not one they ignore."""

from __future__ import annotations

import numpy as np
import pytest

from domino.experiments.modelbench.probes import HISTORY_INPUTS, history_probe, history_windows
from tests.toy_data import ACT, OBS, _toy_envs, toy_store


def test_history_windows_equal_a_brute_force_build() -> None:
    store = toy_store(num_envs=2, episodes=2, T=12)
    H = 4
    for inputs, width in zip(HISTORY_INPUTS, (OBS + ACT, 2 * OBS + ACT)):
        d = history_windows([store], H, inputs)
        assert d["x"].shape == (4 * (12 - H), H * width)
        rows = []
        for ep in store.episodes:
            for t in range(H, 12):
                pairs = [np.concatenate(([ep.obs[k]] if inputs == "state_delta_action" else [])
                                        + [ep.obs[k + 1] - ep.obs[k], ep.act[k]]) for k in range(t - H, t)]
                rows.append(np.concatenate(pairs))
        np.testing.assert_allclose(d["x"], np.array(rows), rtol=0, atol=1e-6)
        assert d["episode"].tolist() == [e for e in range(4) for _ in range(12 - H)]
        assert d["confounders"][:, 0].tolist() == [k for k in (0.5, 0.5, 1.5, 1.5) for _ in range(12 - H)]
    with pytest.raises(ValueError, match="inputs must be one of"):
        history_windows([store], H, "states")
    with pytest.raises(ValueError, match="longer than the history"):
        history_windows([store], 12)


def test_history_probe_finds_the_gain_and_not_a_confounder_the_dynamics_ignore() -> None:
    """The action gain k (0.5 … 2, one per env) scales Δs by k a: a supervised MLP reads k from the windows of
    unseen episodes; z (drawn per env, unused by the dynamics) is not there to read."""
    rng = np.random.default_rng(0)
    envs = [(f"e{i}", {"k": float(k), "z": float(z)}, k * np.eye(ACT))
            for i, (k, z) in enumerate(zip(np.linspace(0.5, 2.0, 32), rng.uniform(0.5, 2.0, 32)))]
    fit, score = _toy_envs(envs, 1, 40, seed=0), _toy_envs(envs[1::2], 1, 40, seed=1)
    res = history_probe([fit], 5, score=[score])
    assert res["confounders"] == ["k", "z"] and res["target"] == "log"
    for inputs in HISTORY_INPUTS:
        r2_k, r2_z = res[inputs]["mlp"]
        assert r2_k > 0.6 and r2_z < 0.1, (inputs, res[inputs])  # measured: k 0.9 / 0.71, z -0.06 (untrained net)
        assert res[inputs]["ridge"][1] < 0.2 and res[inputs]["windows"] == [32 * 35, 16 * 35]
    halves = history_probe([fit], 5)  # no score stores: the episodes halved by probe_split
    assert halves["delta_action"]["windows"] == [16 * 35, 16 * 35] and halves["delta_action"]["mlp"][0] > 0.4  # 0.49 from 16 episodes
