"""Trainer: reproducibility, save/load, NaN errors, multiple choice, bootstrap, one-step error vs brute force."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

from domino.data import Episode, TrajectoryStore, history_from_arrays
from domino.methods import model_config
from domino.training.trainer import Trainer

from toy_data import ACT, OBS, SPEC, rotation_store
from toy_data import toy_store as synthetic_store
TINY = dict(
    hidden_size=16, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), encoder_hidden=(16, 16, 8), history=4, future=3,
    ensemble_size=2, batch_size=32, lr=1e-3, num_negatives=3, segment_length=5, context_dim=3,
)


def _trainer(method: str, seed: int = 0, **kw) -> Trainer:
    # synthetic_store has one confounder (k); only oracle-context reads num_confounders
    return Trainer(model_config(method, **{**TINY, **kw}), OBS, ACT, SPEC, seed=seed, num_confounders=1)


@pytest.mark.parametrize("method", ["vanilla", "cadm", "tmcl", "mino", "domino", "oracle-context", "ria"])
def test_losses_reported_and_reproducible(method: str) -> None:
    store = synthetic_store()
    runs = []
    for _ in range(2):
        tr = _trainer(method, seed=3)
        hist = tr.train(store, epochs=2) + tr.train(store, epochs=1)
        runs.append((hist, tr.world_model.state_dict()))
    (h1, s1), (h2, s2) = runs
    assert h1 == h2  # same seed -> identical per-epoch losses
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    keys = set(h1[0])
    assert {"loss_pred", "loss_weight_decay", "loss_logvar_bound", "loss_total"} <= keys
    assert ("loss_backward" in keys) == (method in ("cadm", "ria"))
    assert ("loss_ria_relation" in keys and "loss_ria_dist" in keys) == (method == "ria")
    assert ("loss_nce" in keys and "nce_bound_traj" in keys) == (method in ("mino", "domino"))
    assert ("nce_cross" in keys) == (method == "domino")
    assert len(h1) == 3 and all(math.isfinite(v) for h in h1 for v in h.values())
    # (the NCE terms' values: test_trainer_terms.py recomputes them for a real step through domino.objectives)
    other = _trainer(method, seed=4).train(store, epochs=2)
    assert other[0]["loss_pred"] != h1[0]["loss_pred"]


def test_training_reduces_prediction_loss() -> None:
    store = synthetic_store()
    tr = _trainer("tmcl")
    hist = tr.train(store, epochs=30)
    assert hist[-1]["loss_pred"] < hist[0]["loss_pred"] - 0.5


def test_save_load_round_trip(tmp_path) -> None:
    store = synthetic_store()
    tr = _trainer("domino", seed=1)
    tr.train(store, epochs=1)
    path = tmp_path / "trainer.pt"
    tr.save(path)
    back = Trainer.load(path)
    assert back.train_calls == 1 and back.steps_done == tr.steps_done
    hist = history_from_arrays(store.episodes[0].obs, store.episodes[0].act, 6, TINY["history"])
    hist = type(hist)(hist.delta[None], hist.act[None], hist.mask[None])
    obs, act = torch.randn(2, 1, 5, OBS), torch.rand(2, 1, 5, ACT)
    for head in (None, torch.tensor([2])):
        m1, s1 = tr.world_model.predict(obs, act, tr.world_model.encode(hist), head)
        m2, s2 = back.world_model.predict(obs, act, back.world_model.encode(hist), head)
        assert torch.equal(m1, m2) and torch.equal(s1, s2)
    k1 = list(tr.world_model.momentum.key.parameters())
    k2 = list(back.world_model.momentum.key.parameters())
    assert all(torch.equal(a, b) for a, b in zip(k1, k2))
    # continued training is identical (optimiser moments, RNG, warm-up counter all restored)
    assert tr.train(store, epochs=2) == back.train(store, epochs=2)
    assert not list(tmp_path.glob("*.tmp"))
    with pytest.raises(ValueError, match="config differs"):
        _trainer("domino", seed=1, lr=5e-4).load_state_dict(tr.state_dict())


def test_nan_raises_floating_point_error() -> None:
    store = synthetic_store()
    store.episodes[1].obs[5, 0] = np.nan
    tr = _trainer("tmcl")
    with pytest.raises(FloatingPointError, match=r"loss_pred is nan at epoch 1"):
        tr.train(store, epochs=2)


def test_multiple_choice_trains_only_assigned_head() -> None:
    store = synthetic_store()
    tr = _trainer("tmcl", weight_decay=(0.0, 0.0, 0.0), logvar_bound_coef=0.0)
    from domino.data import WindowSampler

    batch = WindowSampler(store, 4, 3, np.random.default_rng(0)).sample(16)
    boot = torch.ones(2, 16)
    out_w = tr.world_model.forward_model.out_weight
    before = out_w.detach().clone()
    tr._step(batch, boot, torch.ones(16, 3, dtype=torch.long), None)  # everything assigned to head 1
    g = out_w.grad  # [E, H, K, 2o]
    assert float(g[:, 1].abs().sum()) > 0
    assert float(g[:, 0].abs().sum()) == 0 and float(g[:, 2].abs().sum()) == 0
    tr.optimizer.zero_grad()
    tr._step(batch, boot, None, None)  # warm-up: every head
    assert all(float(out_w.grad[:, h].abs().sum()) > 0 for h in range(3))
    assert not torch.equal(before, out_w.detach())
    # the epoch's assignment: one head per 5-step segment
    head = tr.head_of_window(store)
    assert head.shape == (store.num_steps,)
    seg = head.view(len(store), -1, 5)  # T = 25 -> 5 segments per episode
    assert bool((seg == seg[..., :1]).all()) and int(head.max()) < 3


def test_bootstrap_counts() -> None:
    tr = _trainer("vanilla", ensemble_size=4)
    counts = tr._bootstrap(500)
    assert counts.shape == (4, 500)
    assert torch.equal(counts.sum(1), torch.full((4,), 500.0))
    assert 0.55 < float((counts > 0).float().mean()) < 0.70  # 1 - 1/e ≈ 0.632 of windows drawn
    assert not torch.equal(counts[0], counts[1])
    assert torch.equal(_trainer("vanilla", ensemble_size=4, bootstrap=False)._bootstrap(7), torch.ones(4, 7))


def test_momentum_encoder_follows_query_during_training() -> None:
    tr = _trainer("domino", momentum=0.5)
    wm = tr.world_model
    key0 = [p.clone() for p in wm.momentum.key.parameters()]
    tr.train(synthetic_store(), epochs=1)
    moved = [float((p - q).abs().max()) for p, q in zip(wm.momentum.key.parameters(), key0)]
    assert max(moved) > 0
    assert any(not torch.equal(k, q) for k, q in zip(wm.momentum.key.parameters(), wm.encoder.parameters()))


def _brute_force_error(tr: Trainer, store: TrajectoryStore, window: int = 10) -> float:
    """Per-episode, per-step loop: predict every head, pick the head causally, average squared errors."""
    wm, errs = tr.world_model, []
    for ep in store.episodes:
        per_head = []
        for t in range(ep.act.shape[0]):
            h = history_from_arrays(ep.obs, ep.act, t, wm.history)
            ctx = wm.encode(type(h)(h.delta[None], h.act[None], h.mask[None]))
            obs = torch.from_numpy(ep.obs[t]).expand(wm.ensemble_size, 1, 1, OBS)
            act = torch.from_numpy(ep.act[t]).expand(wm.ensemble_size, 1, 1, ACT)
            row = []
            for k in range(wm.num_heads):
                mean, _ = wm.predict(obs, act, ctx, torch.tensor([k]))
                row.append(float(((mean.mean(0)[0, 0] - torch.from_numpy(ep.obs[t + 1])) ** 2).mean()))
            per_head.append(row)
        e = np.array(per_head, dtype=np.float64)  # [T, H]
        for t in range(len(e)):
            past = e[max(0, t - window) : t].sum(0) if t else np.zeros(e.shape[1])
            errs.append(e[t, int(np.argmin(past))])
    return float(np.mean(errs))


@pytest.mark.parametrize("method", ["vanilla", "tmcl"])
def test_one_step_error_equals_brute_force(method: str) -> None:
    store = synthetic_store(num_envs=2, episodes=1, T=15)
    tr = _trainer(method)
    tr.train(store, epochs=2)
    with torch.no_grad():
        ref = _brute_force_error(tr, store, window=4)
    assert tr.one_step_error(store, head_window=4) == pytest.approx(ref, rel=1e-4)


def test_contexts_of_store() -> None:
    store = synthetic_store()
    ctx, env = _trainer("domino").contexts(store)
    assert ctx.shape == (store.num_steps, 2 * 3) and env.shape == (store.num_steps,)
    assert torch.equal(torch.unique(env), torch.arange(3))


def _centroid_accuracy(tr: Trainer, train: TrajectoryStore, test: TrajectoryStore) -> float:
    """Nearest-centroid env classifier: centroids of the train contexts, accuracy on the held-out contexts."""
    ctr, etr = tr.contexts(train)
    cte, ete = tr.contexts(test)
    keys_tr, keys_te = train.env_keys(), test.env_keys()
    ete = torch.tensor([keys_tr.index(keys_te[int(e)]) for e in ete])  # same env ids in both stores
    cent = torch.stack([ctr[etr == v].mean(0) for v in range(len(keys_tr))])
    return float((torch.cdist(cte, cent).argmin(1) == ete).float().mean())


def test_learning_check_synthetic() -> None:
    """Fast variant of the learning check on toy dynamics with an env-dependent action gain (4 envs).

    Measured (1 core, seed 0): held-out one-step error vanilla 0.0177, tmcl 0.0047, domino 0.0044;
    nearest-centroid accuracy of DOMINO's contexts 0.61 (chance 0.25).
    """
    train = synthetic_store(num_envs=4, episodes=6, T=40, seed=0)
    test = synthetic_store(num_envs=4, episodes=2, T=40, seed=1)
    err, acc = {}, 0.0
    for method in ("vanilla", "tmcl", "domino"):
        tr = _trainer(method, hidden_size=32, batch_size=64)
        tr.train(train, epochs=3)  # multiple-choice warm-up
        tr.train(train, epochs=20)
        err[method] = tr.one_step_error(test)
        if method == "domino":
            acc = _centroid_accuracy(tr, train, test)
    assert err["tmcl"] < 0.5 * err["vanilla"] and err["domino"] < 0.5 * err["vanilla"], err
    assert acc > 0.45, acc  # chance 0.25


HALFCHEETAH = "domino/HalfCheetah-m-d-v0"
CHEETAH_SETTINGS = [(0.75, 0.75), (0.75, 1.25), (1.25, 0.75), (1.25, 1.25), (1.0, 1.0)]  # train-split values


def collect_random(env_id: str, settings, episodes: int, T: int, seed: int) -> TrajectoryStore:
    """Uniform random actions, ``episodes`` episodes of T steps per fixed confounder setting."""
    import gymnasium as gym

    import domino.envs  # noqa: F401  (registers the env ids)

    store, rng = TrajectoryStore(), np.random.default_rng(seed)
    for k, (mass, damping) in enumerate(settings):
        env = gym.make(env_id, fixed={"mass": mass, "damping": damping}, max_episode_steps=T)
        for e in range(episodes):
            o, info = env.reset(seed=seed * 1000 + k * 10 + e)
            obs, act = [o], []
            for _ in range(T):
                a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
                o, _, _, _, info = env.step(a)
                obs.append(o)
                act.append(a)
            store.add(Episode(np.array(obs, np.float32), np.array(act), np.zeros(T, np.float32),
                              info["env_key"], info["confounders"]))
        env.close()
    return store


@pytest.mark.slow
def test_learning_check_halfcheetah() -> None:
    """HalfCheetah-m-d, 5 train-split settings × 24 random-action episodes of 200 steps; same budget for all.

    Budget: warm-up 5 epochs, then 120 epochs of 25 batches of 256 (E = 2, 4 × 128, lr 1e-3), ~6 min on one core.
    Measured (seed 0, 1 core): held-out one-step MSE vanilla 0.667, tmcl 0.643, domino 0.632;
    DOMINO context nearest-centroid accuracy 0.64 (chance 0.20). A perfect (oracle) context reached 0.75 vs
    vanilla 0.90 at a ~3x smaller budget: the confounders explain only part of the one-step error.
    """
    from domino.envs import get_model_spec

    train = collect_random(HALFCHEETAH, CHEETAH_SETTINGS, 24, 200, seed=0)
    test = collect_random(HALFCHEETAH, CHEETAH_SETTINGS, 1, 200, seed=1)
    assert len(train.env_keys()) == 5
    spec = get_model_spec(HALFCHEETAH)
    err, acc = {}, 0.0
    for method in ("vanilla", "tmcl", "domino"):
        cfg = model_config(method, ensemble_size=2, hidden_size=128, lr=1e-3, batch_size=256, max_batches_per_epoch=25)
        tr = Trainer(cfg, 18, 6, spec, seed=0)
        tr.train(train, epochs=5)
        tr.train(train, epochs=120)
        err[method] = tr.one_step_error(test)
        if method == "domino":
            acc = _centroid_accuracy(tr, train, test)
    assert err["domino"] < err["vanilla"] and err["tmcl"] < err["vanilla"], err
    assert acc > 0.4, acc  # chance 0.2


def test_domino_contexts_identify_halfcheetah_envs() -> None:
    """Fast HalfCheetah check: after a small budget DOMINO's contexts already separate the 5 settings.

    5 settings × 8 random-action episodes of 200 steps; warm-up 3 epochs + 12 epochs of 20 batches of 128.
    Measured (seed 0, 1 core, ~8 s): I_NCE(c; T) bound sum -9.43 -> 0.17; centroid accuracy 0.41 (chance 0.20).
    """
    from domino.envs import get_model_spec

    train = collect_random(HALFCHEETAH, CHEETAH_SETTINGS, 8, 200, seed=0)
    test = collect_random(HALFCHEETAH, CHEETAH_SETTINGS, 1, 200, seed=1)
    cfg = model_config("domino", ensemble_size=1, hidden_size=64, lr=1e-3, batch_size=128, max_batches_per_epoch=20)
    tr = Trainer(cfg, 18, 6, get_model_spec(HALFCHEETAH), seed=0)
    hist = tr.train(train, epochs=3) + tr.train(train, epochs=12)
    assert hist[-1]["nce_bound_traj"] > hist[0]["nce_bound_traj"] + 0.5
    acc = _centroid_accuracy(tr, train, test)
    assert acc > 0.3, acc  # chance 0.2


def test_gradient_routing_and_progress() -> None:
    """Algorithm 1: L_NCE reaches the encoder only; the prediction network's gradient is L_pred's alone."""
    from domino.data import ContrastiveSampler, WindowSampler

    store = synthetic_store()
    batch = WindowSampler(store, 4, 3, np.random.default_rng(0)).sample(16)
    grads = []
    for with_nce in (True, False):
        tr = _trainer("domino", seed=2)
        cs = ContrastiveSampler(store, 4, 3, np.random.default_rng(1)) if with_nce else None
        terms = tr._step(batch, torch.ones(2, 16), None, cs)
        assert ("loss_nce" in terms) == with_nce
        wm = tr.world_model
        grads.append(([p.grad.clone() for p in wm.forward_model.parameters()],
                      [p.grad.clone() for p in wm.encoder.parameters()]))
    (model_a, enc_a), (model_b, enc_b) = grads
    assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(model_a, model_b))
    assert max(float((a - b).abs().max()) for a, b in zip(enc_a, enc_b)) > 1e-4
    seen = []
    tr = _trainer("tmcl")
    hist = tr.train(store, epochs=3, progress=lambda epoch, losses: seen.append((epoch, losses)))
    assert [e for e, _ in seen] == [0, 1, 2] and [l for _, l in seen] == hist
    assert tr.epochs_done == 3 and tr.train_calls == 1


# ---- oracle-context (privileged: the true confounders are the context) ------------------------------
PENDULUM = "pendulum-m-l"
PEND_TINY = dict(hidden_size=32, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), ensemble_size=2, batch_size=32,
                 lr=1e-3, segment_length=5, history=4, future=3)


def pendulum_random_store(settings: list[dict], steps: int, seed: int, split: str = "train") -> TrajectoryStore:
    """One random-action Pendulum episode per (pinned) setting, collected by ``rollout`` + ``RandomAgent``."""
    from domino.planning import RandomAgent
    from domino.training.rollout import make_envs, rollout

    envs = make_envs(PENDULUM, split, len(settings), steps, settings)
    agent = RandomAgent(act_dim=1, num_envs=len(envs), seed=seed)
    return TrajectoryStore(rollout(envs, agent, steps, [seed * 100 + i for i in range(len(envs))]))


def _pendulum_trainer(method: str, seed: int = 0) -> Trainer:
    from domino.envs import get_model_spec

    return Trainer(model_config(method, **PEND_TINY), 3, 1, get_model_spec(PENDULUM), seed=seed, num_confounders=2)


def test_oracle_context_trains_and_beats_vanilla_on_pendulum(tmp_path) -> None:
    """Train on the 3 × 3 (mass, length) grid {0.75, 1, 1.25}², score held-out episodes at {0.8, 1.2}².

    Measured (20 epochs, seeds 0-4, ~0.5 s per model): test one-step MSE oracle / vanilla = 0.08-0.17
    (vanilla ≈ 3.1e-3, oracle ≈ 2.6e-4-5.6e-4); on the out-of-range test corners {0.5, 1.5}² 0.72-0.88.
    """
    train = pendulum_random_store([dict(mass=m, length=l) for m in (0.75, 1.0, 1.25) for l in (0.75, 1.0, 1.25)], 60, 1)
    test = pendulum_random_store([dict(mass=m, length=l) for m in (0.8, 1.2) for l in (0.8, 1.2)], 60, 2)
    err, hist = {}, {}
    for method in ("vanilla", "oracle-context"):
        tr = _pendulum_trainer(method)
        hist[method] = tr.train(train, epochs=20)
        err[method] = tr.one_step_error(test)
    oracle = tr
    assert hist["oracle-context"][-1]["loss_pred"] < hist["oracle-context"][0]["loss_pred"] - 1.0
    assert err["oracle-context"] < 0.5 * err["vanilla"], err
    # the context of every window IS its episode's (confounders - mean) / std over the training transitions
    assert oracle.world_model.context_size == 2 and oracle.world_model.encoder is None
    ctx, env = oracle.contexts(train)
    raw = np.repeat(np.stack([[ep.confounders["length"], ep.confounders["mass"]] for ep in train.episodes]),
                    [ep.length for ep in train.episodes], axis=0)  # sorted names: length, mass
    want = (raw - raw.mean(0)) / raw.std(0)
    np.testing.assert_allclose(ctx.numpy(), want, atol=1e-5)
    assert len(set(map(tuple, ctx.numpy().round(5)))) == 9 == len(train.env_keys())
    # checkpoints round-trip the method and its width
    oracle.save(tmp_path / "t.pt")
    back = Trainer.load(tmp_path / "t.pt")
    assert back.num_confounders == 2 and back.one_step_error(test) == err["oracle-context"]
    with pytest.raises(ValueError, match="num_confounders"):
        Trainer(oracle.config, 3, 1, oracle.model_spec, num_confounders=3).load_state_dict(oracle.state_dict())


def test_oracle_context_needs_confounders() -> None:
    with pytest.raises(ValueError, match="num_confounders"):
        Trainer(model_config("oracle-context", **TINY), OBS, ACT, SPEC)
    store = synthetic_store()  # one confounder, k
    with pytest.raises(ValueError, match="same 2 confounders"):
        Trainer(model_config("oracle-context", **TINY), OBS, ACT, SPEC, num_confounders=2).train(store, epochs=1)
    # learned methods ignore num_confounders: same weights, same checkpoint width (0)
    a, b = _trainer("tmcl"), Trainer(model_config("tmcl", **TINY), OBS, ACT, SPEC, num_confounders=2)
    assert b.num_confounders == 0 and all(torch.equal(x, y) for x, y in
                                          zip(a.world_model.state_dict().values(), b.world_model.state_dict().values()))


# ---- issue 8 options: head assignment per member in the batch, NCE anchors, positives, early stopping ------------
def _biased_heads(tr: Trainer, best: dict[int, int], offset: float = 30.0) -> None:
    """Shift every head's mean output by ``offset`` except head best[e] of member e: that head fits best."""
    with torch.no_grad():
        b = tr.world_model.forward_model.out_bias  # [E, H, 1, 2o]
        b[..., :OBS] = offset
        for e, h in best.items():
            b[e, h, :, :OBS] = 0.0


def test_batch_per_member_assignment_differs_per_member_and_routes_gradients() -> None:
    from domino.data import WindowSampler

    store = synthetic_store()
    tr = _trainer("tmcl", weight_decay=(0.0, 0.0, 0.0), logvar_bound_coef=0.0, head_assignment="batch_per_member")
    batch = WindowSampler(store, 4, 3, np.random.default_rng(0)).sample(16)
    _biased_heads(tr, {0: 1, 1: 2})  # member 0 is best with head 1, member 1 with head 2, on every segment
    tr._step(batch, torch.ones(2, 16), None, None, batch_heads=True)
    g = tr.world_model.forward_model.out_weight.grad  # [E, H, K, 2o]
    for e, h in ((0, 1), (1, 2)):
        assert float(g[e, h].abs().sum()) > 0
        assert all(float(g[e, k].abs().sum()) == 0 for k in range(3) if k != h)
    # an explicit per-member assignment [E, B, Hf] routes the same way (the heads argument's 3-d form)
    tr.optimizer.zero_grad()
    per_member = torch.stack([torch.zeros(16, 3, dtype=torch.long), torch.full((16, 3), 2)])
    tr._step(batch, torch.ones(2, 16), per_member, None)
    g = tr.world_model.forward_model.out_weight.grad
    assert float(g[0, 0].abs().sum()) > 0 and float(g[0, 1:].abs().sum()) == 0
    assert float(g[1, 2].abs().sum()) > 0 and float(g[1, :2].abs().sum()) == 0


def test_batch_per_member_keeps_the_warm_up_and_skips_the_epoch_assignment(monkeypatch) -> None:
    store = synthetic_store()
    shared, batch = _trainer("tmcl", seed=5), _trainer("tmcl", seed=5, head_assignment="batch_per_member")
    assert shared.train(store, epochs=2) == batch.train(store, epochs=2)  # warm-up: every head, either way
    monkeypatch.setattr(batch, "head_of_window", lambda store: (_ for _ in ()).throw(AssertionError("epoch pass")))
    assert batch.train(store, epochs=1) != shared.train(store, epochs=1)


def test_anchor_padding_full_computes_nce_over_full_windows_only() -> None:
    from domino.data import ContrastiveSampler, WindowSampler

    store = synthetic_store()
    ws = WindowSampler(store, 4, 3, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    t = rng.integers(0, 25, size=32)
    t[:8] = np.arange(8) % 4  # padded windows (t < history = 4) are in the batch
    batch = ws.gather(rng.integers(0, len(store), size=32), t)
    keep = batch.t >= 4

    class Recording(ContrastiveSampler):
        def sample_for(self, episode, t):
            self.seen = np.asarray(t)
            return super().sample_for(episode, t)

    terms = {}
    for mode in ("pad", "full"):
        tr = _trainer("domino", seed=2, anchor_padding=mode)
        cs = Recording(store, 4, 3, np.random.default_rng(7))
        terms[mode] = tr._step(batch, torch.ones(2, 32), None, cs)
        assert len(cs.seen) == (32 if mode == "pad" else int(keep.sum()))
        assert (mode == "pad") or bool(np.all(cs.seen >= 4))
    # "full" = the NCE term of a batch holding only the full-window rows (same draws of the sampler)
    sub = ws.gather(batch.episode[keep], batch.t[keep])
    tr = _trainer("domino", seed=2)
    ref = tr._step(sub, torch.ones(2, int(keep.sum())), None, Recording(store, 4, 3, np.random.default_rng(7)))
    for k in ("loss_nce", "nce_bound_traj", "nce_cross"):
        assert torch.allclose(terms["full"][k], ref[k], atol=1e-6), k
    assert not torch.allclose(terms["pad"]["loss_nce"], ref["loss_nce"])
    assert torch.equal(terms["full"]["loss_pred"], terms["pad"]["loss_pred"])  # the prediction loss sees every row
    # a batch of padded windows only: no NCE term, the same keys
    padded = ws.gather(batch.episode[:8], batch.t[:8])
    out = _trainer("domino", anchor_padding="full")._step(padded, torch.ones(2, 8), None, Recording(store, 4, 3))
    assert float(out["loss_nce"]) == 0.0 and {"nce_bound_traj", "nce_cross"} <= set(out)


def test_positive_option_reaches_the_sampler_and_reports_its_stats() -> None:
    store = synthetic_store(num_envs=3, episodes=1, T=25)  # one episode per env, like Pendulum's 121 settings
    hist = _trainer("domino", positive="other_window").train(store, epochs=1)
    assert 0.0 < hist[0]["positive_same_episode"] <= 1.0 and hist[0]["positive_fallback"] == 0.0
    assert "positive_fallback" not in _trainer("domino").train(store, epochs=1)[0]  # default: today's keys


def test_holdout_split_is_by_episode_stable_and_never_empty() -> None:
    store = synthetic_store(num_envs=3, episodes=4)  # 12 episodes
    tr = _trainer("vanilla", holdout_fraction=0.25)
    train, held = tr._holdout_split(store)
    assert len(train) + len(held) == 12 and len(held) >= 1 and len(train) >= 1
    ids = {id(ep) for ep in held.episodes}
    assert ids.isdisjoint(id(ep) for ep in train.episodes)
    assert {id(ep) for ep in _trainer("vanilla", holdout_fraction=0.25)._holdout_split(store)[1].episodes} == ids
    grown = TrajectoryStore(store.episodes + synthetic_store(num_envs=3, episodes=2, seed=9).episodes)
    assert ids <= {id(ep) for ep in tr._holdout_split(grown)[1].episodes}  # held out stays held out
    tiny = _trainer("vanilla", holdout_fraction=0.01)._holdout_split(store)[1]
    assert len(tiny) == 1  # at least one episode held out
    with pytest.raises(ValueError, match=">= 2 episodes"):
        tr._holdout_split(TrajectoryStore(store.episodes[:1]))


def test_early_stopping_stops_and_restores_the_best_weights() -> None:
    store = synthetic_store()
    epochs = 40
    # lr 0.1 on 6 short episodes: the held-out NLL stops improving within a few epochs
    tr = _trainer("tmcl", lr=0.1, holdout_fraction=0.3, patience=3, improvement_threshold=0.0)
    _, held = tr._holdout_split(store)
    for call in range(2):
        warmup = call == 0
        snaps = []
        before = tr.weights_copy()
        hist = tr.train(store, epochs=epochs, progress=lambda e, m: snaps.append(tr.weights_copy()))
        n, best = hist[-1]["epochs_run"], hist[-1]["best_epoch"]
        assert n == len(hist) < epochs and all(h["epochs_run"] == n and h["best_epoch"] == best for h in hist)
        scores = [h["holdout_nll"] for h in hist]
        assert n - best == 3  # stopped after `patience` epochs without improvement
        after = tr.heldout_nll(held, warmup)
        assert after == hist[-1]["holdout_nll_best"]
        want = [before, *snaps][best]  # best_epoch 0 = the weights this call started from
        assert all(torch.equal(v, want[k]) for k, v in tr.world_model.state_dict().items())
        if best > 0:
            assert after == scores[best - 1] == min(scores)
        assert min(scores[best:]) >= after  # nothing after the best epoch beat it
    assert "holdout_nll" not in _trainer("tmcl").train(store, epochs=1)[0]  # off by default: today's keys


# ---- issue 8: contexts must beat the same 3-head model without one ---------------------------------------------
# Data: toy_data.rotation_store, 12 envs whose action is rotated by φ = 0°, 30°, ..., 330° (3 random-action
# episodes of 40 steps each to train, data seed 0; 1 held-out episode per env, data seed 1: in-range settings,
# new episodes). The context-free reference is the SAME model without a context: model_config("vanilla",
# num_heads=3) = T-MCL's 3-head multiple-choice ensemble, its training and its causal head choice, no encoder.
# Budget for every model: TINY with 2 x 64 SiLU layers, encoder 32-32, batch 64, lr 3e-3; warm-up 3 epochs + 100 epochs
# (23 batches each); ~6 s (no context), ~8 s (tmcl), ~12 s (domino) on one core.
ROTATION = dict(TINY, hidden_size=64, batch_size=64, lr=3e-3, encoder_hidden=(32, 32))
NO_CONTEXT = ("vanilla", dict(num_heads=3))  # the context method's model and heads, no context


@functools.lru_cache(maxsize=None)
def _rotation_stores() -> tuple[TrajectoryStore, TrajectoryStore]:
    return rotation_store(seed=0), rotation_store(episodes=1, seed=1)


@functools.lru_cache(maxsize=None)
def _rotation_trainer(method: str, seed: int = 0, **kw) -> Trainer:
    """A trainer fitted on the rotation store (cached: the tests share the context-free reference; don't train it)."""
    train, _ = _rotation_stores()
    tr = Trainer(model_config(method, **{**ROTATION, **kw}), OBS, ACT, SPEC, seed=seed)
    tr.train(train, epochs=3)  # multiple-choice warm-up
    tr.train(train, epochs=100)
    return tr


def _error_with_context(tr: Trainer, store: TrajectoryStore, context: torch.Tensor) -> float:
    """``one_step_error`` with every window's context replaced by ``context`` [C] (the encoder bypassed)."""
    wm = tr.world_model
    wm.encode = lambda history: context.expand(history.mask.shape[0], -1)
    try:
        return tr.one_step_error(store)
    finally:
        del wm.encode


def _probe_r2(tr: Trainer, train: TrajectoryStore, test: TrajectoryStore) -> float:
    """Linear probe (ridge 1e-3 on standardised contexts) of (cos φ, sin φ): fit on the train contexts,
    R² on the held-out ones (mean of the two), full history windows only (t >= history); 0 without a context."""
    h = tr.config.history

    def rows(store: TrajectoryStore) -> tuple[np.ndarray, np.ndarray]:
        ctx = tr.contexts(store)[0].numpy().astype(np.float64)
        full = np.concatenate([np.arange(ep.length) >= h for ep in store.episodes])
        phi = np.concatenate([np.full(ep.length, ep.confounders["angle"]) for ep in store.episodes])
        return ctx[full], np.stack([np.cos(phi), np.sin(phi)], 1)[full]

    (x, y), (xt, yt) = rows(train), rows(test)
    if x.shape[1] == 0:
        return 0.0
    mu, sd = x.mean(0), x.std(0) + 1e-8
    a, at = (np.c_[(v - mu) / sd, np.ones(len(v))] for v in (x, xt))
    w = np.linalg.solve(a.T @ a + 1e-3 * np.eye(a.shape[1]), a.T @ y)
    return float(np.mean(1 - ((at @ w - yt) ** 2).sum(0) / ((yt - yt.mean(0)) ** 2).sum(0)))


def _check_context_helps(tr: Trainer, ratio_bar: float, r2_floor: float, ablation_bar: float) -> dict[str, float]:
    """The three checks of a context method against the context-free 3-head reference (AssertionError)."""
    train, test = _rotation_stores()
    base = _rotation_trainer(NO_CONTEXT[0], **NO_CONTEXT[1])
    assert base.world_model.context_size == 0 and base.world_model.num_heads == tr.world_model.num_heads == 3
    got = dict(err=tr.one_step_error(test), base=base.one_step_error(test), r2=_probe_r2(tr, train, test))
    ctx = tr.contexts(train)[0]
    got["zeros"] = _error_with_context(tr, test, torch.zeros(ctx.shape[1]))
    got["mean_ctx"] = _error_with_context(tr, test, ctx.mean(0))  # one context for every window: no information
    assert got["err"] < ratio_bar * got["base"], got  # beats the same model without a context (heads alone)
    assert got["r2"] > r2_floor, got  # the context encodes the confounder
    assert got["err"] < ablation_bar * min(got["zeros"], got["mean_ctx"]), got  # and the model uses it
    return got


def test_tmcl_context_beats_the_same_model_without_one() -> None:
    """T-MCL's learned context vs the same 3-head model without a context (see ROTATION for data and budget).

    Measured, model seeds 0-4 (data seed 0 = this test's data; in brackets a second draw, data seeds 10/11):
      context-free 3-head error 0.00642 0.00680 0.00552 0.00696 0.00639 [0.0060 0.0091 0.0088 0.0063 0.0105]
      tmcl / context-free       0.25 0.20 0.29 0.22 0.26  (max 0.29)  [0.44 0.32 0.31 0.39 0.32]   bar 0.6
      probe R² of (cos φ, sin φ) 0.58 0.71 0.52 0.64 0.59 (min 0.52)  [0.56 0.47 0.58 0.48 0.49]   floor 0.3
      (an untrained encoder: R² 0.002-0.021)
      tmcl / tmcl with its context zeroed or replaced by the mean train context: max 0.26 [0.49]  bar 0.6
    A context-free model fails all three checks (verified: the 3-head model at seeds 1-4 scores 0.86-1.08× the
    reference, R² 0, no change when its "context" is replaced; tmcl / domino trained and scored with their
    contexts multiplied by 0 inside WorldModel.encode_heads: 0.89× / 0.99×, R² 0).
    """
    _check_context_helps(_rotation_trainer("tmcl"), ratio_bar=0.6, r2_floor=0.3, ablation_bar=0.6)


def test_domino_context_beats_the_same_model_without_one() -> None:
    """DOMINO (N = 2 contexts of 3, NCE on) vs the same 3-head model without a context (ROTATION: data, budget).

    Measured, model seeds 0-4 (data seed 0 = this test's data; in brackets data seeds 10/11):
      domino / context-free      0.24 0.23 0.28 0.20 0.22  (max 0.28)  [0.64 0.36 0.41 0.43 0.33]  bar 0.6
      probe R² of (cos φ, sin φ) 0.89 0.89 0.90 0.89 0.91  (min 0.89)  [0.84 0.77 0.88 0.90 0.85]  floor 0.6
      (an untrained encoder: R² 0.01-0.07)
      domino / domino with its context zeroed or the mean train context: max 0.30 [0.55]  bar 0.7
    At 60 epochs instead of 100 DOMINO is not reliable (0.30-0.48 on data seed 0, 0.46-1.20 on data seed 10).
    The MI term does not lower the error (issue 8): DOMINO / DOMINO with nce_weight=0 = 0.99 1.03 1.25 1.01
    1.38 [1.25 1.01 1.30 1.11 1.33], so no such assertion; it raises the probe R² (nce_weight=0: 0.50-0.71
    [0.46-0.60]), see test_mi_term_makes_domino_contexts_decodable.
    """
    _check_context_helps(_rotation_trainer("domino"), ratio_bar=0.6, r2_floor=0.6, ablation_bar=0.7)


@pytest.mark.slow
def test_mi_term_makes_domino_contexts_decodable() -> None:
    """DOMINO's MI term makes its contexts linearly decodable; it does not (yet) lower the one-step error.

    Measured (ROTATION, seeds 0-4, data seed 0 [10/11]): probe R² DOMINO 0.89-0.91 [0.77-0.90] vs nce_weight=0
    0.50-0.71 [0.46-0.60], gap >= 0.19 [0.25]; error DOMINO / nce_weight=0 0.99-1.38 [1.01-1.33]. Once the MI
    term lowers the error, add ``err(domino) < err(nce_weight=0)`` here (issue 8). ~12 s on one core
    after test_domino_context_beats_the_same_model_without_one (its DOMINO trainer is cached), ~25 s alone.
    """
    train, test = _rotation_stores()
    r2 = {name: _probe_r2(tr, train, test) for name, tr in (
        ("domino", _rotation_trainer("domino")), ("nce_weight=0", _rotation_trainer("domino", nce_weight=0.0)))}
    assert r2["domino"] > r2["nce_weight=0"] + 0.1, r2
