"""Encoder, momentum copy, batched multi-head ensemble, WorldModel encode/predict, method presets."""

from __future__ import annotations

import dataclasses

import pytest
import torch
import torch.nn.functional as F
import yaml

from domino.data import History, next_obs_from_target
from domino.data.processing import delta_mask, input_selection, model_input_obs, raw_model_input
from domino.envs.registry import ModelSpec
from domino.methods import METHOD_TABLE, METHODS, ModelConfig, model_config
from domino.models import ContextEncoder, MomentumEncoder, MultiHeadEnsemble, WorldModel, soft_bound_logvar

OBS, ACT, HP = 7, 3, 4
SPEC = ModelSpec(absolute_target_dims=(0,), angle_dims=(2,), dropped_input_dims=(1,))
SMALL = dict(hidden_size=16, num_layers=2, weight_decay=(1e-5, 2e-5, 3e-5), encoder_hidden=(32, 16, 8), history=HP)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _history(B: int, seed: int = 0, pad: int = 1) -> History:
    g = _gen(seed)
    mask = torch.ones(B, HP)
    mask[:, :pad] = 0
    delta = torch.randn(B, HP, OBS, generator=g) * mask[..., None]
    act = torch.rand(B, HP, ACT, generator=g) * 2 - 1
    return History(delta, act * mask[..., None], mask)


def _world_model(method: str, **kw) -> WorldModel:
    cfg = model_config(method, **{**SMALL, **kw})
    wm = WorldModel(cfg, OBS, ACT, SPEC, generator=_gen(1))
    # non-trivial normalisers so raw/normalised conversions are exercised
    g = _gen(2)
    with torch.no_grad():
        for norm in (wm.obs_norm, wm.act_norm, wm.target_norm, wm.delta_norm):
            norm.mean.copy_(torch.randn(norm.dim, generator=g))
            norm.std.copy_(torch.rand(norm.dim, generator=g) + 0.5)
    return wm


def _member_loop_reference(ens: MultiHeadEnsemble, x: torch.Tensor, ctx: torch.Tensor | None):
    """Per-member, per-env loop on the plain concatenated input: (mean, logvar) [E, B, R, H, o]."""
    E, B, R, _ = x.shape
    means, logvars = [], []
    for e in range(E):
        per_env_m, per_env_v = [], []
        for b in range(B):
            h = x[e, b]
            if ctx is not None:
                h = torch.cat([h, ctx[b].expand(R, -1)], dim=-1)  # plain concatenation
            for w, bias in zip(ens.weights, ens.biases):
                h = F.silu(h @ w[e] + bias[e])
            heads_m, heads_v = [], []
            for k in range(ens.num_heads):
                out = h @ ens.out_weight[e, k] + ens.out_bias[e, k]
                m, lv = out.split(ens.out_dim, dim=-1)
                heads_m.append(m)
                heads_v.append(soft_bound_logvar(lv, ens.min_logvar, ens.max_logvar))
            per_env_m.append(torch.stack(heads_m, -2))
            per_env_v.append(torch.stack(heads_v, -2))
        means.append(torch.stack(per_env_m))
        logvars.append(torch.stack(per_env_v))
    return torch.stack(means), torch.stack(logvars)


# ---- encoder -----------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("E,H", [(1, 1), (5, 3), (1, 3), (5, 1)])
def test_world_model_shapes(n: int, E: int, H: int) -> None:
    wm = _world_model("domino", num_contexts=n, ensemble_size=E, num_heads=H, context_dim=5)
    B, R = 3, 6
    hist = _history(B)
    assert wm.encode_heads(hist).shape == (B, n, 5)
    ctx = wm.encode(hist)
    assert ctx.shape == (B, n * 5) == (B, wm.context_size)
    obs, act = torch.randn(E, B, R, OBS), torch.rand(E, B, R, ACT)
    for head in (None, torch.arange(B) % H):
        mean, std = wm.predict(obs, act, ctx, head)
        assert mean.shape == std.shape == (E, B, R, OBS)
        assert bool((std > 0).all()) and bool(torch.isfinite(mean).all())
    m_all, lv_all = wm.forward_normalised(obs, act, ctx, None)
    assert m_all.shape == lv_all.shape == (E, B, R, H, OBS)
    # negatives-shaped input: any leading dims
    neg = History(torch.randn(B, 4, HP, OBS), torch.randn(B, 4, HP, ACT), torch.ones(B, 4, HP))
    assert wm.encode_heads(neg, key=True).shape == (B, 4, n, 5)


def test_context_sizes_per_method() -> None:
    sizes = {m: _world_model(m, num_contexts=3, context_dim=4).context_size for m in METHODS if m != "oracle-context"}
    assert sizes == {"vanilla": 0, "cadm": 4, "tmcl": 4, "mino": 12, "domino": 12, "ria": 4}
    wm = _world_model("vanilla")
    ctx = wm.encode(_history(2))
    assert ctx.shape == (2, 0)
    mean, std = wm.predict(torch.randn(5, 2, 3, OBS), torch.rand(5, 2, 3, ACT), ctx, None)
    assert mean.shape == (5, 2, 3, OBS)
    assert wm.num_heads == 1 and wm.momentum is None and wm.encoder is None
    assert _world_model("mino").encode_heads(_history(2)).shape == (2, 1, 20)
    assert _world_model("tmcl").momentum is None and _world_model("mino").momentum is not None


def test_encoder_ignores_padding_content() -> None:
    wm = _world_model("domino")
    hist = _history(4, pad=2)
    junk = History(hist.delta + 100 * (1 - hist.mask)[..., None], hist.act - 50 * (1 - hist.mask)[..., None], hist.mask)
    assert torch.equal(wm.encode(hist), wm.encode(junk))
    x = wm.encoder_input(hist)
    assert x.shape == (4, HP * (OBS + ACT))
    assert torch.equal(x.view(4, HP, -1)[:, :2], torch.zeros(4, 2, OBS + ACT))


def test_momentum_update_is_exact_ema() -> None:
    q = ContextEncoder(10, 2, 3, (8, 8, 8), generator=_gen(0))
    me = MomentumEncoder(q)
    assert all(torch.equal(a, b) for a, b in zip(me.key.parameters(), q.parameters()))
    assert not any(p.requires_grad for p in me.key.parameters())
    with torch.no_grad():
        for p in q.parameters():
            p.add_(torch.randn(p.shape, generator=_gen(5)))
    key0 = [p.clone() for p in me.key.parameters()]
    m = 0.9
    me.update(m)
    for k, k_old, qp in zip(me.key.parameters(), key0, q.parameters()):
        ref = m * k_old + (1 - m) * qp
        assert torch.allclose(k, ref, rtol=0, atol=1e-7)
        assert not torch.equal(k, k_old)
    assert (k - ref).abs().max() < 1e-7


# ---- ensemble ------------------------------------------------------------------------------------
@pytest.mark.parametrize("E,H,C", [(1, 1, 0), (5, 3, 6), (3, 2, 2)])
def test_batched_ensemble_equals_member_loop(E: int, H: int, C: int) -> None:
    ens = MultiHeadEnsemble(E, 5, C, 4, hidden_size=12, num_layers=3, num_heads=H, generator=_gen(3))
    B, R = 3, 4
    x = torch.randn(E, B, R, 5, generator=_gen(4))
    ctx = torch.randn(B, C, generator=_gen(6)) if C else None
    mean, logvar = ens(x, ctx, None)
    ref_m, ref_v = _member_loop_reference(ens, x, ctx)
    assert mean.shape == (E, B, R, H, 4)
    torch.testing.assert_close(mean, ref_m, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(logvar, ref_v, rtol=1e-5, atol=1e-5)
    if E > 1:  # members are really different functions
        same_x = x[:1].expand(E, -1, -1, -1)
        m2, _ = ens(same_x, ctx, None)
        assert (m2[0] - m2[1]).abs().max() > 1e-3


def test_head_selection_equals_all_heads() -> None:
    ens = MultiHeadEnsemble(4, 5, 3, 6, hidden_size=10, num_layers=2, num_heads=3, generator=_gen(7))
    B, R = 5, 7
    x, ctx = torch.randn(4, B, R, 5), torch.randn(B, 3)
    head = torch.tensor([2, 0, 1, 1, 2])
    m_all, v_all = ens(x, ctx, None)  # [E, B, R, H, o]
    m_sel, v_sel = ens(x, ctx, head)
    idx = head.view(1, B, 1, 1, 1).expand(4, B, R, 1, 6)
    torch.testing.assert_close(m_sel, m_all.gather(3, idx).squeeze(3), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(v_sel, v_all.gather(3, idx).squeeze(3), rtol=1e-5, atol=1e-6)
    with torch.no_grad():  # the in-place inference path gives the same numbers
        m_ng, _ = ens(x, ctx, head)
    torch.testing.assert_close(m_ng, m_sel)


def test_context_split_equals_concatenation() -> None:
    ens = MultiHeadEnsemble(3, 4, 5, 2, hidden_size=8, num_layers=1, generator=_gen(8))
    B, R = 2, 3
    x, ctx = torch.randn(3, B, R, 4), torch.randn(B, 5)
    split = ens.context_part(ctx, B) + torch.einsum("ebri,eih->ebrh", x, ens.weights[0][:, :4])
    full = torch.cat([x, ctx[None, :, None].expand(3, B, R, 5)], -1)
    plain = torch.einsum("ebri,eih->ebrh", full, ens.weights[0]) + ens.biases[0].unsqueeze(1)
    torch.testing.assert_close(split, plain, rtol=1e-5, atol=1e-6)
    assert ens.context_part(ctx, B).shape == (3, B, 1, 8)  # once per env, broadcast over R


def test_soft_bounded_logvar_and_regularisers() -> None:
    ens = MultiHeadEnsemble(2, 3, 0, 4, hidden_size=8, num_layers=2, num_heads=2)
    lv = soft_bound_logvar(torch.linspace(-100, 100, 101), ens.min_logvar[:1], ens.max_logvar[:1]).detach()
    assert float(lv.max()) <= 0.5 + 1e-4 and float(lv.min()) >= -10 - 1e-6  # soft: PETS tail e^-10.5
    assert float(ens.logvar_bound_loss().detach()) == pytest.approx(4 * 0.5 - 4 * -10.0)
    decays = (1.0, 2.0, 3.0)
    ref = sum(d * 0.5 * float((w.detach() ** 2).sum()) for d, w in zip(decays, [*ens.weights, ens.out_weight]))
    assert float(ens.weight_decay_loss(decays).detach()) == pytest.approx(ref, rel=1e-5)
    with pytest.raises(ValueError, match="weight-decay"):
        ens.weight_decay_loss((1.0,))


# ---- world model ---------------------------------------------------------------------------------
def test_predict_raw_space_and_mixture() -> None:
    wm = _world_model("tmcl", ensemble_size=2)
    B, R = 2, 3
    obs, act = torch.randn(2, B, R, OBS), torch.rand(2, B, R, ACT)
    ctx = wm.encode(_history(B))
    head = torch.tensor([1, 2])
    mean, std = wm.predict(obs, act, ctx, head)
    m_all, lv_all = wm.forward_normalised(obs, act, ctx, None)
    mn = m_all[:, torch.arange(B), :, head].permute(1, 0, 2, 3)  # [E, B, R, o]
    lvn = lv_all[:, torch.arange(B), :, head].permute(1, 0, 2, 3)
    ref_mean = next_obs_from_target(obs, mn * wm.target_norm.std + wm.target_norm.mean, SPEC)
    torch.testing.assert_close(mean, ref_mean, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(std, (0.5 * lvn).exp() * wm.target_norm.std, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(mean[..., 0], (mn * wm.target_norm.std + wm.target_norm.mean)[..., 0], rtol=1e-6,
                               atol=1e-6)  # absolute dim: the target itself, obs not added
    # head None: equal-weight mixture of the 3 heads
    mix_mean, mix_std = wm.predict(obs, act, ctx, None)
    var = lv_all.exp()
    mu = m_all.mean(-2)
    ref_var = (var + m_all**2).mean(-2) - mu**2
    ref = next_obs_from_target(obs, mu * wm.target_norm.std + wm.target_norm.mean, SPEC)
    torch.testing.assert_close(mix_mean, ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(mix_std, ref_var.sqrt() * wm.target_norm.std, rtol=1e-4, atol=1e-5)


def test_soft_bounded_variance_has_a_closed_form() -> None:
    """e^soft_bound(lv) = e^min + e^max · sigmoid(lv − max) (what FixedParts' std uses), over 80 nats of lv."""
    lv = torch.linspace(-40, 40, 2001, dtype=torch.float64)[:, None]
    lo, hi = torch.tensor([-10.0, -3.0, 0.2], dtype=torch.float64), torch.tensor([0.5, 2.0, 0.7], dtype=torch.float64)
    ref = soft_bound_logvar(lv, lo, hi).exp()
    torch.testing.assert_close(lo.exp() + hi.exp() * torch.sigmoid(lv - hi), ref, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("spec", [SPEC, ModelSpec(), ModelSpec(angle_dims=(0, 5), dropped_input_dims=(5, 6))])
def test_raw_model_input_and_delta_mask_reproduce_the_model_layout(spec: ModelSpec) -> None:
    """cat(model_input_obs(obs), act) = raw_model_input(obs, act) @ input_selection, next = target + obs·mask: exact."""
    obs, act, target = torch.randn(4, 5, OBS) * 3, torch.rand(4, 5, ACT), torch.randn(4, 5, OBS)
    ref = torch.cat([model_input_obs(obs, spec), act], dim=-1)
    sel = input_selection(OBS, ACT, spec)
    assert sel.shape == (OBS + 2 * len(set(spec.angle_dims) - set(spec.dropped_input_dims)) + ACT, ref.shape[-1])
    assert torch.equal(raw_model_input(obs, act, spec) @ sel, ref)
    assert torch.equal(torch.addcmul(target, obs, delta_mask(OBS, spec)), next_obs_from_target(obs, target, spec))


@pytest.mark.parametrize("method, head", [("tmcl", [2, 0, 1]), ("vanilla", None), ("domino", [1, 1, 0])])
def test_fixed_parts_fold_the_normalisers_into_the_weights(method: str, head: list[int] | None) -> None:
    """predict (normalisers folded into the first layer and the head, fixed parts once per plan) equals the unfolded
    model: normalise, forward, soft bound, un-normalise, even with inputs far from 0 and small scales."""
    wm = _world_model(method, ensemble_size=3)
    g = _gen(5)
    B, R = 3, 4
    obs = torch.randn(OBS, generator=g) * 30 + 0.2 * torch.randn(3, B, R, OBS, generator=g)  # |mean| / std ~ 150
    with torch.no_grad():
        wm.obs_norm.fit(model_input_obs(obs, SPEC).reshape(-1, wm.obs_norm.dim))
        wm.forward_model.max_logvar.copy_(torch.rand(OBS, generator=g))
    act = torch.rand(3, B, R, ACT, generator=g) * 2 - 1
    ctx = wm.encode(_history(B)) if wm.context_size else None
    heads = None if head is None else torch.tensor(head)
    with torch.no_grad():
        mean, std = wm.predict(obs, act, ctx, heads)
        fixed = wm.fixed_parts(ctx, heads, B)
        again = wm.predict_fixed(obs, act, fixed)
        m_n, lv = wm.forward_normalised(obs, act, ctx, heads if heads is not None else torch.zeros(B, dtype=torch.long))
    assert fixed.first_bias.shape == (3, B, 1, 16) and fixed.head_weight.shape[-1] == 2 * OBS
    ref_mean = next_obs_from_target(obs, wm.target_norm.inverse(m_n), SPEC)
    torch.testing.assert_close(mean, ref_mean, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(std, (0.5 * lv).exp() * wm.target_norm.std, rtol=1e-5, atol=1e-7)
    assert torch.equal(again[0], mean) and torch.equal(again[1], std)
    # bfloat16 autocast (planner.precision bf16): the means are subtracted in fp32 before the matmul, so the folded
    # model is no less accurate than the unfolded one (folding them into the bias would cancel |mean|/std ~ 300 in bf16)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        bf_mean = wm.predict(obs, act, ctx, heads)[0].float()
        bf_m_n = wm.forward_normalised(obs, act, ctx, heads if heads is not None else torch.zeros(B, dtype=torch.long))[0]
    bf_ref = next_obs_from_target(obs, wm.target_norm.inverse(bf_m_n.float()), SPEC)
    assert (bf_mean - ref_mean).abs().max() <= 2 * (bf_ref - ref_mean).abs().max() + 1e-3


def test_cadm_backward_model_shapes() -> None:
    wm = _world_model("cadm", ensemble_size=3)
    assert wm.backward_model is not None and wm.backward_model.num_heads == 1
    ctx = wm.encode(_history(4))
    m, lv = wm.backward_normalised(torch.randn(3, 4, 2, OBS), torch.rand(3, 4, 2, ACT), ctx)
    assert m.shape == lv.shape == (3, 4, 2, OBS)
    with pytest.raises(ValueError, match="backward"):
        _world_model("tmcl").backward_normalised(torch.randn(3, 4, 2, OBS), torch.rand(3, 4, 2, ACT), ctx)


def test_bad_context_width_rejected() -> None:
    wm = _world_model("domino")
    with pytest.raises(ValueError, match="context must be"):
        wm.predict(torch.randn(5, 2, 1, OBS), torch.rand(5, 2, 1, ACT), torch.zeros(2, 3), None)


# ---- methods ---------------------------------------------------------------------------------------
def test_presets() -> None:
    assert METHODS == ("vanilla", "cadm", "tmcl", "mino", "domino", "oracle-context", "ria")
    cfg = {m: model_config(m) for m in METHODS}
    assert [cfg[m].num_heads for m in METHODS] == [1, 1, 3, 3, 3, 3, 1]
    assert [cfg[m].nce for m in METHODS] == ["none", "none", "none", "infonce", "decomposed", "none", "none"]
    assert [cfg[m].backward_weight for m in METHODS] == [0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.5]
    assert [cfg[m].uses_encoder for m in METHODS] == [False, True, True, True, True, False, True]
    assert [cfg[m].uses_relation for m in METHODS] == [False] * 6 + [True]
    r = cfg["ria"]  # the release's CaDM-like base; only the relational parts differ from cadm
    assert dataclasses.replace(r, method="cadm") == cfg["cadm"] and not r.uses_momentum_encoder
    assert (r.ria_head, r.ria_pairs, r.ria_group, r.ria_temperature) == ("mlp", 64, 4, 0.6)
    o = cfg["oracle-context"]  # T-MCL but the context is the true confounders
    assert dataclasses.replace(o, method="tmcl") == cfg["tmcl"] and o.encoder_heads == 0
    assert not o.uses_momentum_encoder and o.context_width(3) == 3
    assert "privileged" in METHOD_TABLE.split("`oracle-context`")[1].splitlines()[0]
    d = cfg["domino"]
    assert (d.lr, d.batch_size, d.epochs, d.history, d.future, d.ensemble_size) == (1e-4, 256, 50, 10, 5, 5)
    assert (d.tau_traj, d.tau_cross, d.context_dim, d.num_contexts) == (0.004, 0.1, 10, 2)
    assert d.weight_decay == (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    assert model_config("domino", lr=1e-3, num_contexts=4).context_size == 40
    for m in METHODS:
        assert f"`{m}`" in METHOD_TABLE


def test_config_yaml_round_trip() -> None:
    cfg = model_config("mino", encoder_hidden=(64, 32, 16), lr=3e-4)
    text = yaml.safe_dump(dataclasses.asdict(cfg))
    back = ModelConfig(**yaml.safe_load(text))
    assert back == cfg and isinstance(back.weight_decay, tuple)
    assert model_config("mino", **{k: v for k, v in yaml.safe_load(text).items()}) == cfg


@pytest.mark.parametrize(
    "method,kw,match",
    [
        ("dreamer", {}, "valid methods: vanilla, cadm, tmcl, mino, domino"),
        ("domino", {"num_contexts": 0}, "num_contexts"),
        ("domino", {"context_dim": 0}, "context_dim"),
        ("domino", {"num_heads": 0}, "num_heads"),
        ("domino", {"ensemble_size": 0}, "ensemble_size"),
        ("domino", {"weight_decay": (1e-5,)}, "weight_decay"),
        ("domino", {"momentum": 1.5}, "momentum"),
        ("domino", {"lr": 0.0}, "lr"),
        ("domino", {"tau_traj": -1.0}, "tau_traj"),
        ("domino", {"learning_rate": 1e-3}, "unknown model field"),
        ("domino", {"method": "tmcl"}, "method"),
        ("ria", {"ria_head": "bilinear"}, "ria_head must be one of mlp, linear"),
        ("ria", {"ria_pairs": 1}, "ria_pairs"),
        ("ria", {"ria_group": -1}, "ria_group"),
        ("ria", {"ria_temperature": 0.0}, "ria_temperature"),
        ("ria", {"ria_dist_weight": -1.0}, "ria_dist_weight"),
    ],
)
def test_bad_configs(method: str, kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        model_config(method, **kw)


# ---- oracle-context -----------------------------------------------------------------------------
def test_oracle_context_is_the_normalised_true_confounders() -> None:
    with pytest.raises(ValueError, match="num_confounders"):
        WorldModel(model_config("oracle-context", **SMALL), OBS, ACT, SPEC)
    with pytest.raises(ValueError, match="num_confounders"):
        model_config("oracle-context").context_size
    wm = WorldModel(model_config("oracle-context", **SMALL), OBS, ACT, SPEC, generator=_gen(1), num_confounders=2)
    assert wm.encoder is None and wm.momentum is None and wm.context_size == 2 == wm.num_confounders
    conf = torch.tensor([[0.5, 1.0], [1.5, 1.0], [1.0, 1.0]])  # 2nd confounder constant: std 0
    x = torch.randn(3, OBS)
    wm.fit_normalizers(x, torch.rand(3, ACT), x + 1, torch.ones(3, OBS), conf)
    assert torch.allclose(wm.conf_norm.std, torch.tensor([conf[:, 0].std(unbiased=False).item(), 1.0]))
    hist = _history(3)
    with pytest.raises(ValueError, match="confounders"):
        wm.encode(hist)  # no confounders in the history
    hist = History(hist.delta, hist.act, hist.mask, conf)
    want = (conf - conf.mean(0)) / torch.tensor([conf[:, 0].std(unbiased=False).item(), 1.0])
    assert torch.allclose(wm.encode(hist), want, atol=1e-6) and wm.encode_heads(hist).shape == (3, 1, 2)
    # any leading dims (negatives-shaped), and the history content is ignored
    neg = History(torch.randn(3, 4, HP, OBS), torch.randn(3, 4, HP, ACT), torch.ones(3, 4, HP), conf[:, None].expand(3, 4, 2))
    assert torch.allclose(wm.encode_heads(neg)[:, :, 0], want[:, None].expand(3, 4, 2), atol=1e-6)
    with pytest.raises(ValueError, match="momentum"):
        wm.encode_heads(hist, key=True)
    mean, std = wm.predict(torch.randn(5, 3, 2, OBS), torch.rand(5, 3, 2, ACT), wm.encode(hist), None)
    assert mean.shape == std.shape == (5, 3, 2, OBS)
    assert "conf_norm.mean" in wm.state_dict() and "conf_norm.mean" not in _world_model("tmcl").state_dict()


def test_history_confounders_follow_index_reshape_and_to() -> None:
    hist = _history(6)
    assert hist.confounders is None and hist[1:3].confounders is None and hist.reshape(2, 3).to("cpu").confounders is None
    conf = torch.arange(12.0).view(6, 2)
    h = History(hist.delta, hist.act, hist.mask, conf)
    assert torch.equal(h[1:3].confounders, conf[1:3]) and torch.equal(h.reshape(2, 3).confounders, conf.view(2, 3, 2))
    assert torch.equal(h.to("cpu").confounders, conf)
    wm = _world_model("domino")  # learned encoders never read the field
    assert torch.equal(wm.encode(h), wm.encode(hist))
