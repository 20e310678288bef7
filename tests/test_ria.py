"""RIA (relational intervention, no environment labels): the intervention distance against a brute-force loop,
the soft targets, the pair sampler, the two optimisers, independence from environment ids and confounders,
checkpoints, modelbench's gradient norms, a frozen encoder, and the relational head on Pendulum data."""

from __future__ import annotations

import copy
import dataclasses
import functools
import math

import numpy as np
import pytest
import torch

from domino.data import TrajectoryStore, WindowSampler
from domino.methods import model_config
from domino.objectives.ria import (
    RelationHead,
    intervention_distance,
    pair_auc,
    ria_terms,
    sample_pair_windows,
    soft_targets,
)
from domino.training.trainer import Trainer

from toy_data import ACT, OBS, SPEC
from toy_data import toy_store as _toy_store

toy_store = functools.partial(_toy_store, episodes=3)  # 3 episodes per env: same-episode pairs to draw
TINY = dict(
    hidden_size=16, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), encoder_hidden=(16, 16, 8), history=4, future=3,
    ensemble_size=2, batch_size=32, lr=1e-3, segment_length=5, context_dim=3, ria_pairs=12,
)


def _trainer(seed: int = 0, **kw) -> Trainer:
    return Trainer(model_config("ria", **{**TINY, **kw}), OBS, ACT, SPEC, seed=seed)


def _pairs(trainer: Trainer, store: TrajectoryStore, seed: int = 0):
    lengths, _ = trainer.window_offsets(store)
    cfg = trainer.config
    ep, t = sample_pair_windows(lengths, cfg.ria_pairs, cfg.ria_group, cfg.history, np.random.default_rng(seed))
    return WindowSampler(store, cfg.history, cfg.future, np.random.default_rng(0)).gather(ep, t)


# ---- pieces ------------------------------------------------------------------------------------------------
def test_relation_head_mlp_and_the_releases_linear_head() -> None:
    g = torch.Generator().manual_seed(0)
    z = torch.randn(5, 3, generator=g)
    for kind in ("mlp", "linear"):
        head = RelationHead(3, kind, generator=torch.Generator().manual_seed(1))
        logits = head.pair_logits(z)
        assert logits.shape == (5, 5)
        assert torch.allclose(logits[1, 3], head(z[1], z[3]))
    # the release's linear head is additive, logit(a, b) = f(z_a) + g(z_b): it ranks pairs by each context
    # alone and cannot score agreement (logit(a,b) + logit(c,d) == logit(a,d) + logit(c,b) for every a,b,c,d)
    lin = RelationHead(3, "linear").pair_logits(z)
    assert torch.allclose(lin[0, 1] + lin[2, 3], lin[0, 3] + lin[2, 1], atol=1e-6)
    mlp = RelationHead(3, "mlp").pair_logits(z)
    assert not torch.allclose(mlp[0, 1] + mlp[2, 3], mlp[0, 3] + mlp[2, 1], atol=1e-4)
    assert sum(p.numel() for p in RelationHead(10, "linear").parameters()) == 21  # 20 -> 1, as released
    with pytest.raises(ValueError, match="mlp, linear"):
        RelationHead(3, "bilinear")


def test_ria_is_cadm_plus_a_relational_head() -> None:
    """Same encoder, forward and backward models (and their init at the same seed) as cadm; one more module."""
    ria, cadm = _trainer(seed=3), Trainer(model_config("cadm", **TINY), OBS, ACT, SPEC, seed=3)
    a, b = ria.world_model.state_dict(), cadm.world_model.state_dict()
    assert set(a) - set(b) == {k for k in a if k.startswith("relation.")} != set() and set(b) <= set(a)
    assert all(torch.equal(a[k], b[k]) for k in b)
    assert ria.world_model.encode(_pairs(ria, toy_store()).history).shape == (TINY["ria_pairs"], 3)
    n_head = sum(p.numel() for p in ria.world_model.relation.parameters())
    n_enc = sum(p.numel() for p in ria.world_model.encoder.parameters())
    assert sum(p.numel() for p in ria.relation_params) == n_head + n_enc  # Adam 2: encoder + head
    assert not any(p is q for p in ria.world_model.relation.parameters()
                   for g in ria.optimizer.param_groups for q in g["params"])


def test_pair_windows_are_episode_groups_with_stratified_full_windows() -> None:
    lengths = np.array([200] * 30 + [7, 3])
    ep, t = sample_pair_windows(lengths, 64, 4, 10, np.random.default_rng(0))
    assert ep.shape == t.shape == (64,)
    groups = ep.reshape(16, 4)
    assert (groups == groups[:, :1]).all() and len(set(groups[:, 0])) == 16  # 16 distinct episodes x 4 windows
    for e, ts in zip(groups[:, 0], t.reshape(16, 4)):
        T = lengths[e]
        lo = min(10, T - 1)
        assert ((ts >= lo) & (ts <= T - 1)).all()  # full history windows where the episode allows
        if T - lo >= 4:
            assert len(set(ts)) == 4 and (np.diff(ts) > 0).all()  # one per stratum: distinct and ordered
    again = sample_pair_windows(lengths, 64, 4, 10, np.random.default_rng(0))
    assert all(np.array_equal(a, b) for a, b in zip((ep, t), again))
    ep, t = sample_pair_windows(np.array([5]), 6, 4, 10, np.random.default_rng(1))  # 1 episode, 2 groups: with replacement
    assert (ep == 0).all() and ((t >= 4) & (t <= 4)).all()
    ep, _ = sample_pair_windows(lengths, 10, 4, 10, np.random.default_rng(2))  # ceil(10 / 4) = 3 groups, first 10 rows
    assert len(ep) == 10 and len(set(ep[:8])) == 2


def test_intervention_distance_and_soft_targets_equal_brute_force() -> None:
    store = toy_store()
    tr = _trainer(seed=1)
    tr._fit_normalizers(store)
    wm, cfg = tr.world_model, tr.config
    pairs = _pairs(tr, store)
    P, E = cfg.ria_pairs, cfg.ensemble_size
    rt = ria_terms(wm, pairs, pairs.episode, cfg)
    z = wm.encode(pairs.history)
    with torch.no_grad():  # loop: sample a's context for every state k (one call per context), then |Δ| per pair
        fwd, bwd = [], []
        for a in range(P):
            ex = lambda x: x[:, 0][None, None].expand(E, 1, P, x.shape[-1])  # noqa: E731
            fwd.append(wm.forward_normalised(ex(pairs.obs), ex(pairs.act), z[a : a + 1], None)[0][:, 0, :, 0])
            bwd.append(wm.backward_normalised(ex(pairs.next_obs), ex(pairs.act), z[a : a + 1])[0][:, 0])
        d = torch.zeros(P, P)
        for a in range(P):
            for b in range(P):
                d[a, b] = (fwd[a] - fwd[b]).abs().mean() + 0.5 * (bwd[a] - bwd[b]).abs().mean()
    assert cfg.backward_weight == 0.5
    assert torch.allclose(rt["d"], d, atol=1e-6) and float(d.diagonal().abs().max()) == 0.0
    same = np.equal.outer(pairs.episode.numpy(), pairs.episode.numpy()) & ~np.eye(P, dtype=bool)
    assert np.array_equal(rt["same"].numpy(), same)
    w = torch.exp(-(d / (d.std(correction=0) + 1e-6)) / 0.6)
    assert torch.allclose(rt["w"], w, atol=1e-5) and not rt["w"].requires_grad
    assert math.isclose(float(rt["dist"].detach()), float(d[torch.from_numpy(same)].mean()), rel_tol=1e-5)
    target, _ = soft_targets(d, torch.from_numpy(same), 0.6)
    assert torch.equal(target[torch.from_numpy(same)], torch.ones(int(same.sum())))
    off = ~np.eye(P, dtype=bool) & ~same
    assert torch.allclose(target[torch.from_numpy(off)], w[torch.from_numpy(off)])
    logits = wm.relation.pair_logits(z)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    assert math.isclose(float(rt["relation"].detach()), float(bce[~torch.eye(P, dtype=torch.bool)].mean().detach()),
                        rel_tol=1e-5)
    x = torch.randn(2, 3, 4, 2, dtype=torch.double, requires_grad=True)  # cdist's p=1 gradient is the |·|'s
    assert torch.autograd.gradcheck(intervention_distance, (x,))


# ---- training ------------------------------------------------------------------------------------------------
def _first_step(monkeypatch, trainer: Trainer, store: TrajectoryStore) -> dict:
    """Train one epoch; record the weights before/after the first ``_step`` and its pair batch."""
    real, seen = Trainer._step, {}

    def spy(self, batch, boot, heads, contrastive, *args, **kwargs):
        if "after" in seen:
            return real(self, batch, boot, heads, contrastive, *args, **kwargs)
        seen["before"] = copy.deepcopy(self.world_model.state_dict())
        seen["pairs"] = kwargs["pairs"]
        out = real(self, batch, boot, heads, contrastive, *args, **kwargs)
        seen["after"] = copy.deepcopy(self.world_model.state_dict())
        return out

    monkeypatch.setattr(Trainer, "_step", spy)
    trainer.train(store, epochs=1)
    monkeypatch.setattr(Trainer, "_step", real)
    return seen


def test_two_optimisers_step_together_from_the_same_weights(monkeypatch) -> None:
    """Adam 1 (dynamics loss) moves models + encoder, Adam 2 (relational loss) encoder + head, both from the
    gradients at the same weights: Adam's first step is lr · g / (|g| + eps) per parameter, so the encoder moves
    by the sum of the two optimisers' steps and relation weight 0 leaves the models' step unchanged."""
    store = toy_store()
    lr = TINY["lr"]
    full = _first_step(monkeypatch, _trainer(seed=2), store)
    nodist = _first_step(monkeypatch, _trainer(seed=2, ria_relation_weight=0.0), store)
    before, after, after0 = full["before"], full["after"], nodist["after"]
    assert all(torch.equal(before[k], nodist["before"][k]) for k in before)
    model_keys = [k for k in before if k.startswith(("forward_model.", "backward_model."))]
    assert all(torch.equal(after[k], after0[k]) for k in model_keys)  # the relational loss never reaches the models
    head_keys = [k for k in before if k.startswith("relation.")]
    assert all(torch.equal(before[k], after0[k]) for k in head_keys)  # zero gradient: Adam does not move
    # the relational gradient at the weights before the step, recomputed independently
    tr = _trainer(seed=2)
    tr.world_model.load_state_dict(before)
    rt = ria_terms(tr.world_model, full["pairs"], full["pairs"].episode, tr.config)
    names = [n for n, _ in tr.world_model.named_parameters() if n.startswith(("encoder.", "relation."))]
    params = [p for n, p in tr.world_model.named_parameters() if n in names]
    grads = torch.autograd.grad(rt["relation"], params)
    for name, g in zip(names, grads):
        adam2 = -lr * g / (g.abs() + 1e-8)  # Adam 2's first step
        delta = after[name] - after0[name] if name.startswith("encoder.") else after[name] - before[name]
        assert torch.allclose(delta, adam2, atol=1e-6), name
    assert any(float(g.abs().max()) > 0 for g in grads[: len([n for n in names if n.startswith("encoder.")])])


def test_ria_never_reads_environment_ids_or_confounders() -> None:
    """Same losses and weights on a store whose env_keys and confounders are replaced (one key for all, a
    permutation of the keys, or unrelated confounder names): RIA's only label is the episode index."""
    store = toy_store()
    variants = [
        TrajectoryStore([dataclasses.replace(ep, env_key="same", confounders={"junk": 0.0}) for ep in store.episodes]),
        TrajectoryStore([dataclasses.replace(ep, env_key=f"env{(7 * i) % 5}", confounders={"k": float(i)})
                         for i, ep in enumerate(store.episodes)]),
    ]
    for group in (4, 0):
        runs = []
        for s in [store, *variants]:
            tr = _trainer(seed=5, ria_group=group)
            hist = tr.train(s, epochs=2) + tr.train(s, epochs=1)
            runs.append((hist, tr.world_model.state_dict()))
        (h0, w0) = runs[0]
        assert {"loss_ria_relation", "loss_ria_dist", "ria_weight_mean", "ria_same_fraction"} <= set(h0[0])
        for h, w in runs[1:]:
            assert h == h0
            assert all(torch.equal(w0[k], w[k]) for k in w0)


def test_ria_checkpoint_round_trip_restores_both_optimisers(tmp_path) -> None:
    store = toy_store()
    tr = _trainer(seed=1)
    tr.train(store, epochs=1)
    tr.save(tmp_path / "t.pt")
    back = Trainer.load(tmp_path / "t.pt")
    assert back.relation_optimizer is not None and back.relation_optimizer.state_dict()["state"]
    assert tr.train(store, epochs=2) == back.train(store, epochs=2)
    assert all(torch.equal(a, b) for a, b in zip(tr.world_model.state_dict().values(), back.world_model.state_dict().values()))


def test_modelbench_gradient_norms_have_the_ria_terms() -> None:
    from domino.experiments.modelbench import encoder_grad_norms

    store = toy_store()
    for group in (4, 0):
        tr = _trainer(seed=0, ria_group=group)
        tr.train(store, epochs=1)
        g = encoder_grad_norms(tr, store, num_batches=2)
        assert set(g) == {"pred", "backward", "ria_dist", "ria_relation"}
        assert all(np.isfinite(v) and v > 0 for v in g.values())


def test_ria_run_gives_a_frozen_encoder(tmp_path) -> None:
    from domino import config as C
    from domino.training.loop import train

    cfg = C.build_config("pendulum-m-l", "ria", "smoke", 0, C.parse_overrides(
        ["iterations=1", "collect.episode_length=15", "eval.episode_length=5", "model.ria_pairs=8"]))
    train(cfg, tmp_path / "run", progress=False, log=lambda m: None)
    from domino.training.ppo import load_encoder

    enc = load_encoder(tmp_path / "run", "pendulum-m-l")
    assert enc.method == "ria" and enc.context_size == 10 and not enc.needs_confounders
    hist = WindowSampler(TrajectoryStore.load(tmp_path / "run" / "buffer"), enc.history, 1).sample(3).history
    assert enc(hist).shape == (3, 10)


# ---- the relational head on Pendulum-m-l ---------------------------------------------------------------------
PENDULUM = "pendulum-m-l"
GRID = [{"mass": m, "length": l} for m in (0.75, 1.0, 1.25) for l in (0.75, 1.0, 1.25)]


def _pendulum_store(steps: int, seed: int, copies: int) -> TrajectoryStore:
    from domino.planning import RandomAgent
    from domino.training.rollout import make_envs, rollout

    settings = [s for s in GRID for _ in range(copies)]
    envs = make_envs(PENDULUM, "train", len(settings), steps, settings)
    agent = RandomAgent(act_dim=1, num_envs=len(envs), seed=seed)
    eps = rollout(envs, agent, steps, [seed * 1000 + i for i in range(len(envs))])
    for env in envs:
        env.close()
    return TrajectoryStore(eps)


@torch.no_grad()
def held_out_pair_auc(trainer: Trainer, store: TrajectoryStore, pairs: int = 4000, seed: int = 0) -> float:
    """AUC of the relational head's logit: same-episode pairs (positives) vs pairs of windows from episodes of
    DIFFERENT (mass, length) settings (negatives), full history windows of held-out episodes."""
    wm = trainer.world_model
    wm.eval()
    rng = np.random.default_rng(seed)
    sampler = WindowSampler(store, trainer.config.history, 1, np.random.default_rng(0))
    n, T = len(store), store.episodes[0].length
    keys = np.array([store.episodes[i].env_key for i in range(n)])

    def ctx(ep, t):
        return wm.encode(sampler.gather(ep, t).history)

    ea = rng.integers(0, n, pairs)
    ta, tb = rng.integers(10, T, pairs), rng.integers(10, T, pairs)
    pos = wm.relation(ctx(ea, ta), ctx(ea, tb))
    eb = rng.integers(0, n, 3 * pairs)
    ea2 = rng.integers(0, n, 3 * pairs)
    keep = keys[ea2] != keys[eb]
    ea2, eb = ea2[keep][:pairs], eb[keep][:pairs]
    neg = wm.relation(ctx(ea2, rng.integers(10, T, len(ea2))), ctx(eb, rng.integers(10, T, len(eb))))
    return pair_auc(pos, neg)


def _pendulum_auc(head: str, steps: int, seed: int = 0) -> tuple[float, float]:
    """(AUC of the untrained head, AUC after ``steps`` steps) on held-out Pendulum-m-l pairs."""
    from domino.envs import get_model_spec

    train = _pendulum_store(100, seed=1, copies=2)
    test = _pendulum_store(100, seed=2, copies=1)
    cfg = model_config("ria", hidden_size=32, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), ensemble_size=2,
                       batch_size=64, lr=1e-3, max_batches_per_epoch=15, ria_head=head)
    tr = Trainer(cfg, 3, 1, get_model_spec(PENDULUM), seed=seed)
    tr._fit_normalizers(train)
    auc0 = held_out_pair_auc(tr, test)
    tr.train(train, epochs=steps // 15)
    assert tr.steps_done == steps
    return auc0, held_out_pair_auc(tr, test)


def test_relational_head_separates_same_episode_from_other_environment_pairs_on_pendulum() -> None:
    """Pendulum-m-l, random actions: train 3 x 3 (mass, length) settings {0.75, 1, 1.25}² x 2 episodes x 100
    steps; held out: one new episode per setting. After 300 steps (batch 64, ria_pairs 64 = 16 episodes x 4
    windows) the MLP head's AUC on 4000 held-out same-episode vs 4000 different-setting pairs is well above chance.
    Measured (seed 0): untrained 0.513, after 300 steps 0.739 (600 steps: 0.838)."""
    auc0, auc = _pendulum_auc("mlp", 300)
    print(f"held-out pair AUC (mlp head): untrained {auc0:.3f}, after 300 steps {auc:.3f}")
    assert auc0 < 0.6 and auc > 0.7, (auc0, auc)


@pytest.mark.slow
def test_the_releases_linear_head_cannot_score_agreement_on_pendulum() -> None:
    """The same budget with the release's linear 20 -> 1 head: it scores each context alone, never the pair's
    agreement. Measured (seed 0): 0.543 after 600 steps vs the MLP head's 0.838."""
    _, lin = _pendulum_auc("linear", 600)
    _, mlp = _pendulum_auc("mlp", 600)
    print(f"held-out pair AUC after 600 steps: linear {lin:.3f}, mlp {mlp:.3f}")
    assert lin < 0.62 and mlp > lin + 0.15, (lin, mlp)
