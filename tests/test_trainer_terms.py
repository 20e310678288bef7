"""The loss terms of a real training step (the first ``_step`` of ``Trainer.train``) against independent
recomputations: CaDM's backward NLL (direction, weight 0.5, normaliser), MINO's single InfoNCE and DOMINO's
decomposed NCE (clamped, ``cross_mi=paper`` and ``hsic``) through ``domino.objectives``; the momentum keys get no gradient."""

from __future__ import annotations

import copy
import functools
import math

import numpy as np
import pytest
import torch

from domino.data import TrajectoryStore
from domino.methods import model_config
from domino.objectives import context_cka
from nce_reference import decomposed_nce_loss
from domino.training.trainer import Trainer

from toy_data import ACT, OBS, SPEC
from toy_data import toy_store as _toy_store

toy_store = functools.partial(_toy_store, T=20)
TINY = dict(
    hidden_size=16, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), encoder_hidden=(16, 16, 8), history=4, future=3,
    ensemble_size=2, batch_size=32, lr=1e-3, num_negatives=3, segment_length=5, context_dim=3,
)


def first_step(monkeypatch, trainer: Trainer, store: TrajectoryStore, expect):
    """Run ``trainer.train(store, epochs=1)``; before its first ``_step`` call ``expect(trainer, batch, boot,
    a copy of the contrastive sampler)`` (same weights, same upcoming draws); returns (expected, terms, before, after)
    with ``before``/``after`` the world model's state_dict around that step."""
    real, seen = Trainer._step, {}

    def spy(self, batch, boot, heads, contrastive, *args, **kwargs):
        if "terms" in seen:
            return real(self, batch, boot, heads, contrastive, *args, **kwargs)
        seen["expected"] = expect(self, batch, boot, copy.deepcopy(contrastive))
        seen["before"] = copy.deepcopy(self.world_model.state_dict())
        seen["terms"] = real(self, batch, boot, heads, contrastive, *args, **kwargs)
        seen["after"] = copy.deepcopy(self.world_model.state_dict())
        seen["key_grads"] = [p.grad for p in self.world_model.momentum.key.parameters()] if self.world_model.momentum else []
        return seen["terms"]

    monkeypatch.setattr(Trainer, "_step", spy)
    trainer.train(store, epochs=1)
    return seen


# ---- CaDM ------------------------------------------------------------------------------------------------------
def _backward_target_by_hand(obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """s_t from s_{t+1}: the difference s_t − s_{t+1}, except the absolute dim 3, which is s_t itself."""
    target = obs - next_obs
    target[..., 3] = obs[..., 3]
    return target


def test_cadm_backward_loss_direction_weight_and_normaliser(monkeypatch):
    assert model_config("cadm").backward_weight == 0.5  # the preset's weight (README: 0.5 · NLL backward)
    store = toy_store()
    tr = Trainer(model_config("cadm", **TINY), OBS, ACT, SPEC, seed=0)
    obs = torch.from_numpy(np.concatenate([ep.obs[:-1] for ep in store.episodes])).double()
    nxt = torch.from_numpy(np.concatenate([ep.obs[1:] for ep in store.episodes])).double()
    hand = _backward_target_by_hand(obs, nxt)
    mu, sd = hand.mean(0), hand.std(0, unbiased=False)

    def expect(self, batch, boot, _):
        wm = self.world_model
        # the normaliser was fitted (in train()) on the backward target, s_t given s_{t+1}
        torch.testing.assert_close(wm.back_target_norm.mean.double(), mu, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(wm.back_target_norm.std.double(), sd, rtol=1e-5, atol=1e-5)
        with torch.no_grad():
            E, (B, Hf) = wm.ensemble_size, batch.obs.shape[:2]
            ctx = wm.encode(batch.history)
            x = wm.model_input(batch.next_obs, batch.act).unsqueeze(0).expand(E, -1, -1, -1)
            mean, logvar = wm.backward_model(x, ctx, torch.zeros(B, dtype=torch.long))  # [E, B, Hf, o]
            target = (_backward_target_by_hand(batch.obs, batch.next_obs) - mu.float()) / sd.float()
            # round trip: the un-normalised target and s_{t+1} give s_t back
            from domino.data.processing import next_obs_from_target

            back = next_obs_from_target(batch.next_obs, wm.back_target_norm.inverse(target), SPEC)
            torch.testing.assert_close(back, batch.obs, rtol=1e-5, atol=1e-5)
            nll = 0.5 * (logvar + (target - mean) ** 2 * torch.exp(-logvar) + math.log(2 * math.pi)).mean(-1)  # [E, B, Hf]
            w = boot[:, :, None] * batch.future_mask[None]
            return float(((nll * w).sum((1, 2)) / w.sum((1, 2))).mean())

    seen = first_step(monkeypatch, tr, store, expect)
    terms = {k: float(v) for k, v in seen["terms"].items()}
    assert terms["loss_backward"] == pytest.approx(seen["expected"], rel=1e-5)
    forward_only = 2 * terms["loss_pred"] + terms["loss_weight_decay"] + 0.01 * terms["loss_logvar_bound"]
    assert terms["loss_total"] - forward_only == pytest.approx(0.5 * 2 * terms["loss_backward"], rel=1e-4)  # 0.5 · E · NLL_back
    # the backward model was trained by that step, the forward target normaliser is the forward one (s_{t+1} from s_t)
    assert not torch.equal(seen["before"]["backward_model.out_weight"], seen["after"]["backward_model.out_weight"])
    fwd = nxt - obs
    fwd[:, 3] = nxt[:, 3]
    torch.testing.assert_close(tr.world_model.target_norm.mean.double(), fwd.mean(0), rtol=1e-5, atol=1e-5)


# ---- MINO / DOMINO ---------------------------------------------------------------------------------------------
def _nce_expected(cross_mi: str | None):
    def expect(self, batch, boot, contrastive):
        wm, cfg = self.world_model, self.config
        with torch.no_grad():
            q = wm.encode_heads(batch.history)  # [B, N, D]
            cb = contrastive.sample_for(batch.episode.numpy(), batch.t.numpy())  # the very draw the step makes
            pos, neg = wm.encode_heads(cb.positive, key=True), wm.encode_heads(cb.negatives, key=True)
            floor = 0.0 if cross_mi == "clamp" else None  # MINO (N = 1): no cross terms
            loss, terms = decomposed_nce_loss(q.transpose(0, 1), pos.transpose(0, 1), neg.permute(2, 0, 1, 3),
                                              cfg.tau_traj, cfg.tau_cross, cross_floor=floor)
            K = neg.shape[1] + 1
            dependence = None
            if cross_mi == "hsic":  # −Σ traj + log K · Σ_{i≠j} CKA(c_i, c_j) of the anchors
                cka = context_cka(q.transpose(0, 1))
                dependence = float(cka.sum() - torch.diagonal(cka).sum())
                loss = -terms["mi_traj_sum"] + math.log(K) * dependence
        return {"loss_nce": float(loss), "nce_bound_traj": float(terms["mi_traj_sum"]), "dependence": dependence,
                "nce_cross": float(terms["mi_cross_sum"]), "N": q.shape[1], "D": q.shape[2], "K": K}
    return expect


@pytest.mark.parametrize("method,cross_mi", [("mino", None), ("domino", "clamp"), ("domino", "paper"), ("domino", "hsic")])
def test_nce_terms_of_a_real_step_equal_domino_objectives(monkeypatch, method, cross_mi):
    store = toy_store()
    extra = {} if cross_mi is None else {"cross_mi": cross_mi}
    tr = Trainer(model_config(method, **TINY, **extra), OBS, ACT, SPEC, seed=1)
    seen = first_step(monkeypatch, tr, store, _nce_expected(cross_mi))
    exp, terms = seen["expected"], {k: float(v) for k, v in seen["terms"].items()}
    # MINO: one entangled context of N·context_dim = 6; DOMINO: N = 2 contexts of 3
    assert (exp["N"], exp["D"], exp["K"]) == ((1, 6, 4) if method == "mino" else (2, 3, 4))
    assert terms["loss_nce"] == pytest.approx(exp["loss_nce"], abs=1e-4)
    assert terms["nce_bound_traj"] == pytest.approx(exp["nce_bound_traj"], abs=1e-4)
    assert terms["nce_bound_traj"] <= exp["N"] * math.log(exp["K"]) + 1e-6  # each I_NCE bound is at most log K
    if method == "domino":
        assert terms["nce_cross"] == pytest.approx(exp["nce_cross"], abs=1e-4)
        if cross_mi == "paper":  # unclamped: loss = −(Σ traj − Σ cross)
            assert terms["loss_nce"] == pytest.approx(-(terms["nce_bound_traj"] - terms["nce_cross"]), abs=1e-4)
        if cross_mi == "hsic":  # the NCE cross estimate is still reported; the dependence is what is minimised
            assert 0 < terms["cross_dependence"] == pytest.approx(exp["dependence"], abs=1e-5)
            assert terms["cross_dependence"] <= 2.0 + 1e-6  # 2 ordered pairs, each CKA in [0, 1]
        else:
            assert "cross_dependence" not in terms
    else:
        assert "nce_cross" not in terms
    others = terms["loss_total"] - terms["loss_nce"]  # nce_weight 1
    assert others == pytest.approx(2 * terms["loss_pred"] + terms["loss_weight_decay"] + 0.01 * terms["loss_logvar_bound"],
                                   rel=1e-4, abs=1e-4)


def test_momentum_keys_get_no_gradient_and_follow_the_ema(monkeypatch):
    store = toy_store()
    tr = Trainer(model_config("domino", **TINY, momentum=0.9), OBS, ACT, SPEC, seed=2)
    wm = tr.world_model
    key_ids = {id(p) for p in wm.momentum.key.parameters()}
    assert key_ids and not key_ids & {id(p) for g in tr.optimizer.param_groups for p in g["params"]}
    seen = first_step(monkeypatch, tr, store, _nce_expected("clamp"))
    assert seen["key_grads"] and all(g is None for g in seen["key_grads"])  # L_NCE reached no key parameter
    before, after = seen["before"], seen["after"]
    keys = [k for k in after if k.startswith("momentum.key.")]
    assert keys
    for k in keys:  # key <- 0.9 · key + 0.1 · query (the query after its Adam step): no other change
        query = after["encoder." + k.removeprefix("momentum.key.")]
        torch.testing.assert_close(after[k], 0.9 * before[k] + 0.1 * query, rtol=1e-6, atol=1e-7)
    assert any(not torch.equal(before[k], after[k]) for k in keys)
    assert any(not torch.equal(before["encoder." + k.removeprefix("momentum.key.")],
                               after["encoder." + k.removeprefix("momentum.key.")]) for k in keys)
