"""Tests for domino.objectives: InfoNCE, the decomposed MI objective, Gaussian NLL, multiple-choice heads."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from hypothesis import given, settings
from hypothesis import strategies as st

from domino.objectives import (
    context_cka,
    decomposed_nce_parts,
    gaussian_nll,
    info_nce,
    info_nce_bound,
    masked_mean,
    multiple_choice_loss,
    segment_head_assignment,
    segment_mean,
)
from domino.objectives.dependence import gaussian_gram, hsic
from nce_reference import decomposed_nce_loss


def _brute_info_nce(q, k, neg, temperature, normalize):
    """Loop-form InfoNCE in numpy (float64): mean_b -log softmax(logits_b)[0]."""
    q, k, neg = (np.asarray(x, dtype=np.float64) for x in (q, k, neg))
    unit = lambda v: v / max(np.linalg.norm(v), 1e-12)  # noqa: E731
    losses = []
    for b in range(q.shape[0]):
        negs = neg[b] if neg.ndim == 3 else neg
        qb = unit(q[b]) if normalize else q[b]
        cands = [k[b]] + list(negs)
        logits = []
        for c in cands:
            c = unit(c) if normalize else c
            logits.append(sum(qb[d] * c[d] for d in range(len(c))) / temperature)
        m = max(logits)
        lse = m + math.log(sum(math.exp(z - m) for z in logits))
        losses.append(lse - logits[0])
    return float(np.mean(losses))


@pytest.mark.parametrize("normalize", [True, False])
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("temperature", [0.004, 0.1, 1.0])
def test_info_nce_matches_brute_force(normalize, shared, temperature):
    g = torch.Generator().manual_seed(3)
    B, K, D = 6, 9, 5
    scale = 0.3 if not normalize and temperature < 0.01 else 1.0
    q = torch.randn(B, D, generator=g, dtype=torch.float64) * scale
    k = torch.randn(B, D, generator=g, dtype=torch.float64) * scale
    neg = torch.randn(*(() if shared else (B,)), K - 1, D, generator=g, dtype=torch.float64) * scale
    got = info_nce(q, k, neg, temperature, normalize=normalize).item()
    want = _brute_info_nce(q.numpy(), k.numpy(), neg.numpy(), temperature, normalize)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-9)
    per = info_nce(q, k, neg, temperature, normalize=normalize, reduction="none")
    assert per.shape == (B,) and per.mean().item() == pytest.approx(got, rel=1e-12)


def test_shared_negatives_equal_expanded():
    q, k, neg = torch.randn(4, 3), torch.randn(4, 3), torch.randn(7, 3)
    a = info_nce(q, k, neg, 0.1)
    b = info_nce(q, k, neg.expand(4, 7, 3), 0.1)
    assert torch.allclose(a, b)


@settings(max_examples=60, deadline=None)
@given(
    B=st.integers(1, 8),
    K=st.integers(2, 40),
    D=st.integers(1, 12),
    temperature=st.floats(0.001, 10.0),
    normalize=st.booleans(),
    scale=st.floats(0.01, 30.0),
    seed=st.integers(0, 2**16),
)
def test_info_nce_bound_never_exceeds_log_k(B, K, D, temperature, normalize, scale, seed):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(B, D, generator=g) * scale
    k = torch.randn(B, D, generator=g) * scale
    neg = torch.randn(B, K - 1, D, generator=g) * scale
    loss = info_nce(q, k, neg, temperature, normalize=normalize)
    bound = info_nce_bound(loss, K)
    assert torch.isfinite(loss)
    assert bound.item() <= math.log(K) + 1e-5
    # the positive equal to the query itself (and distinct negatives) gives a bound that is still <= log K
    best = info_nce_bound(info_nce(q, q, neg, temperature, normalize=normalize), K)
    assert best.item() <= math.log(K) + 1e-5


def _train_gaussian_critic(d: int, rho: float, K: int, steps: int, seed: int) -> float:
    """Fit the critic f(x, y) = xᵀWy + bᵀ(y⊙y) by InfoNCE on correlated Gaussians; return the bound on fresh data."""
    torch.manual_seed(seed)
    W = torch.zeros(d, d, requires_grad=True)
    bvec = torch.zeros(d, requires_grad=True)
    opt = torch.optim.Adam([W, bvec], lr=0.05)
    s = math.sqrt(1 - rho**2)

    def draw(n):
        x = torch.randn(n, d)
        y = rho * x + s * torch.randn(n, d)
        return x, y

    def feats(x, y, negs):
        q = torch.cat([x @ W, bvec.expand(x.shape[0], d)], dim=-1)  # [B, 2d]
        key = lambda v: torch.cat([v, v * v], dim=-1)  # noqa: E731
        return q, key(y), key(negs)

    for _ in range(steps):
        x, y = draw(128)
        negs = torch.randn(K - 1, d)  # fresh draws from the marginal p(y) = N(0, I)
        q, kp, kn = feats(x, y, negs)
        loss = info_nce(q, kp, kn, temperature=1.0, normalize=False)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        bounds = []
        for _ in range(8):
            x, y = draw(1024)
            q, kp, kn = feats(x, y, torch.randn(K - 1, d))
            bounds.append(info_nce_bound(info_nce(q, kp, kn, 1.0, normalize=False), K).item())
    return float(np.mean(bounds))


def test_info_nce_bound_approaches_true_mi_when_log_k_is_large():
    d, K = 2, 512
    rho = math.sqrt(1 - math.exp(-1.5))  # true MI = -½ d log(1-ρ²) = 1.5 nats, log K = 6.24
    true_mi = -0.5 * d * math.log(1 - rho**2)
    assert true_mi == pytest.approx(1.5)
    bound = _train_gaussian_critic(d, rho, K, steps=300, seed=0)
    assert bound <= true_mi + 0.05  # a lower bound (up to sampling noise)
    assert abs(bound - true_mi) / true_mi < 0.15


def test_info_nce_bound_saturates_at_log_k():
    d, K = 10, 8
    rho = math.sqrt(1 - math.exp(-2.0))  # true MI = 10 nats >> log 8 = 2.08 (appendix Lemma 1)
    assert -0.5 * d * math.log(1 - rho**2) == pytest.approx(10.0)
    bound = _train_gaussian_critic(d, rho, K, steps=300, seed=1)
    assert bound <= math.log(K) + 1e-6
    assert bound >= 0.9 * math.log(K)


def test_info_nce_validates_input():
    q = torch.randn(3, 4)
    with pytest.raises(ValueError, match="temperature"):
        info_nce(q, q, torch.randn(3, 2, 4), 0.0)
    with pytest.raises(ValueError, match="negatives"):
        info_nce(q, q, torch.randn(3, 2, 5), 0.1)
    with pytest.raises(ValueError, match="reduction"):
        info_nce(q, q, torch.randn(3, 2, 4), 0.1, reduction="sum")
    with pytest.raises(ValueError, match="K >= 2"):
        info_nce_bound(torch.tensor(0.0), 1)


# ---------------------------------------------------------------- decomposed objective


def _brute_decomposed(q, p, neg, tau_traj, tau_cross, normalize=True, cross_positive=None):
    """-L_NCE from separate info_nce calls (independent of the batched implementation)."""
    n = q.shape[0]
    K = neg.shape[2] + 1
    cp = p if cross_positive is None else cross_positive
    traj = sum(math.log(K) - info_nce(q[i], p[i], neg[i], tau_traj, normalize) for i in range(n))
    cross = sum(
        math.log(K) - info_nce(q[i], cp[j], neg[j], tau_cross, normalize) for i in range(n) for j in range(n) if i != j
    )
    return -(traj - cross)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("normalize", [True, False])
def test_decomposed_equals_sum_of_info_nce_terms(n, normalize):
    g = torch.Generator().manual_seed(n)
    B, K, D = 5, 7, 4
    q, p = torch.randn(n, B, D, generator=g), torch.randn(n, B, D, generator=g)
    neg = torch.randn(n, B, K - 1, D, generator=g)
    tau_traj, tau_cross = (0.004, 0.1) if normalize else (1.0, 2.0)
    loss, terms = decomposed_nce_loss(q, p, neg, tau_traj, tau_cross, normalize=normalize)
    want = _brute_decomposed(q, p, neg, tau_traj, tau_cross, normalize)
    assert loss.item() == pytest.approx(float(want), rel=1e-5, abs=1e-4)
    assert terms["mi_traj"].shape == (n,) and terms["mi_cross"].shape == (n, n)
    assert torch.all(torch.diagonal(terms["mi_cross"]) == 0)
    assert terms["l_nce"].item() == pytest.approx(-loss.item(), rel=1e-6)
    assert terms["mi_traj_sum"].item() - terms["mi_cross_sum"].item() == pytest.approx(-loss.item(), rel=1e-5, abs=1e-4)
    # cross_positive variant
    cp = torch.randn(n, B, D, generator=g)
    loss2, _ = decomposed_nce_loss(q, p, neg, tau_traj, tau_cross, normalize=normalize, cross_positive=cp)
    want2 = _brute_decomposed(q, p, neg, tau_traj, tau_cross, normalize, cross_positive=cp)
    assert loss2.item() == pytest.approx(float(want2), rel=1e-5, abs=1e-4)
    # shared negatives [N, K-1, D] equal the expanded per-sample form
    shared = neg[:, 0]
    a, _ = decomposed_nce_loss(q, p, shared, tau_traj, tau_cross, normalize=normalize)
    b, _ = decomposed_nce_loss(q, p, shared[:, None].expand(n, B, K - 1, D), tau_traj, tau_cross, normalize=normalize)
    assert torch.allclose(a, b)


def test_decomposed_with_one_context_is_mino():
    g = torch.Generator().manual_seed(0)
    q, p, neg = torch.randn(1, 8, 10, generator=g), torch.randn(1, 8, 10, generator=g), torch.randn(1, 8, 15, 10, generator=g)
    loss, terms = decomposed_nce_loss(q, p, neg, tau_traj=0.004)
    mino = info_nce(q[0], p[0], neg[0], 0.004)
    assert loss.item() == pytest.approx(mino.item() - math.log(16), rel=1e-6)
    assert terms["mi_cross_sum"].item() == 0.0
    assert terms["mi_traj"][0].item() == pytest.approx(info_nce_bound(mino, 16).item(), rel=1e-6)


def test_one_gradient_step_raises_traj_terms_and_lowers_cross_terms():
    # heads' keys live in orthogonal subspaces, so each query's traj and cross gradients are orthogonal
    # (normalize=False); then one small step on the loss must move every term in its own direction.
    torch.manual_seed(0)
    n, B, K, sub = 2, 16, 8, 3
    D = n * sub

    def embed(x, head):  # [..., sub] -> [..., D] in head's own coordinates
        out = torch.zeros(*x.shape[:-1], D)
        out[..., head * sub : (head + 1) * sub] = x
        return out

    env_code = torch.randn(B, sub)
    p = torch.stack([embed(env_code + 0.3 * torch.randn(B, sub), h) for h in range(n)])  # [N, B, D]
    neg = torch.stack([embed(torch.randn(B, K - 1, sub), h) for h in range(n)])  # [N, B, K-1, D]
    q = (0.3 * torch.randn(n, B, D)).requires_grad_(True)
    loss, before = decomposed_nce_loss(q, p, neg, tau_traj=1.0, tau_cross=1.0, normalize=False)
    loss.backward()
    with torch.no_grad():
        q2 = q - 0.05 * q.grad
    loss2, after = decomposed_nce_loss(q2, p, neg, tau_traj=1.0, tau_cross=1.0, normalize=False)
    assert torch.all(after["mi_traj"] > before["mi_traj"])
    off = ~torch.eye(n, dtype=torch.bool)
    assert torch.all(after["mi_cross"][off] < before["mi_cross"][off])
    assert loss2 < loss

    # and with the default (normalised, τ = 0.004 / 0.1) objective a small step still lowers the loss
    qn = torch.randn(3, B, 10, requires_grad=True)
    pn, nn_ = torch.randn(3, B, 10), torch.randn(3, B, K - 1, 10)
    l0, t0 = decomposed_nce_loss(qn, pn, nn_)
    l0.backward()
    with torch.no_grad():
        l1, t1 = decomposed_nce_loss(qn - 1e-3 * qn.grad, pn, nn_)
    assert l1 < l0 and t1["l_nce"] > t0["l_nce"]


def test_decomposed_keys_get_no_gradient_when_detached_and_shapes_checked():
    q = torch.randn(2, 4, 3, requires_grad=True)
    p = torch.randn(2, 4, 3, requires_grad=True)
    neg = torch.randn(2, 4, 5, 3, requires_grad=True)
    loss, _ = decomposed_nce_loss(q, p.detach(), neg.detach())
    loss.backward()
    assert q.grad is not None and q.grad.abs().sum() > 0 and p.grad is None and neg.grad is None
    with pytest.raises(ValueError, match="negatives"):
        decomposed_nce_loss(q, p, torch.randn(2, 3, 5, 3))
    with pytest.raises(ValueError, match="tau_cross"):
        decomposed_nce_loss(q, p, neg, tau_cross=-1.0)


# ---------------------------------------------------------------- likelihood


def test_gaussian_nll_matches_torch_normal_and_respects_mask():
    g = torch.Generator().manual_seed(0)
    mean, logvar, target = (torch.randn(4, 5, 3, generator=g, dtype=torch.float64) for _ in range(3))
    got = gaussian_nll(mean, logvar, target)
    want = -torch.distributions.Normal(mean, torch.exp(0.5 * logvar)).log_prob(target).mean(-1)
    assert got.shape == (4, 5)
    assert torch.allclose(got, want, atol=1e-12)
    mask = (torch.rand(4, 5, generator=g) > 0.4).double()
    target_bad = target.clone()
    target_bad[mask == 0] = float("nan")  # padded steps may hold garbage
    masked = gaussian_nll(mean, logvar, target_bad, mask)
    assert torch.all(torch.isfinite(masked))
    assert torch.allclose(masked, want * mask, atol=1e-12)
    assert masked_mean(masked, mask).item() == pytest.approx((want * mask).sum().item() / mask.sum().item())
    with pytest.raises(ValueError, match="shapes"):
        gaussian_nll(mean, logvar[..., :2], target)


def test_masked_mean_along_dim():
    v = torch.tensor([[1.0, 2.0, 100.0], [3.0, 5.0, 7.0]])
    m = torch.tensor([[1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    assert torch.allclose(masked_mean(v, m, dim=1), torch.tensor([1.5, 5.0]))
    assert masked_mean(v, torch.zeros_like(m)).item() == 0.0


# ---------------------------------------------------------------- multiple-choice heads


def test_segment_head_assignment_is_argmin():
    losses = torch.rand(50, 3, generator=torch.Generator().manual_seed(0))
    got = segment_head_assignment(losses)
    want = [min(range(3), key=lambda h: losses[s, h].item()) for s in range(50)]
    assert got.dtype == torch.long and got.tolist() == want


def test_segment_mean_matches_loop():
    g = torch.Generator().manual_seed(1)
    losses = torch.rand(40, 3, generator=g)
    seg = torch.randint(0, 6, (40,), generator=g)
    got = segment_mean(losses, seg, 7)
    for s in range(7):
        rows = losses[seg == s]
        want = rows.mean(0) if len(rows) else torch.zeros(3)
        assert torch.allclose(got[s], want)


def _heads_model(H=3, D=4):
    torch.manual_seed(0)
    w = torch.randn(H, D, requires_grad=True)  # one weight row per head
    x = torch.randn(6, D)
    y = torch.randn(6)
    per_head = ((x @ w.T) - y[:, None]) ** 2  # [B, H]
    return w, per_head


def test_multiple_choice_warmup_trains_every_head():
    w, per_head = _heads_model()
    loss = multiple_choice_loss(per_head, None)
    assert loss.item() == pytest.approx(per_head.mean().item())
    loss.backward()
    assert torch.all(w.grad.abs().sum(1) > 0)


def test_multiple_choice_only_assigned_head_gets_gradient():
    w, per_head = _heads_model()
    assignment = torch.tensor([2, 0, 2, 2, 0, 2])
    loss = multiple_choice_loss(per_head, assignment)
    assert loss.item() == pytest.approx(per_head[torch.arange(6), assignment].mean().item())
    loss.backward()
    assert torch.all(w.grad[1] == 0)  # head 1 is assigned to no sample
    assert w.grad[0].abs().sum() > 0 and w.grad[2].abs().sum() > 0
    # per sample: only that sample's head
    w2, per_head2 = _heads_model()
    multiple_choice_loss(per_head2[:1], torch.tensor([1])).backward()
    assert torch.all(w2.grad[[0, 2]] == 0) and w2.grad[1].abs().sum() > 0
    # weights (e.g. a validity mask) drop samples
    weighted = multiple_choice_loss(per_head.detach(), assignment, weight=torch.tensor([1.0, 0, 0, 0, 0, 1.0]))
    assert weighted.item() == pytest.approx((per_head[0, 2] + per_head[5, 2]).item() / 2)
    with pytest.raises(ValueError, match="assignment heads"):
        multiple_choice_loss(per_head.detach(), torch.tensor([3, 0, 0, 0, 0, 0]))


def test_cross_floor_stops_pushing_below_the_floor():
    g = torch.Generator().manual_seed(5)
    n, B, K, D = 2, 6, 5, 4
    q = torch.randn(n, B, D, generator=g, requires_grad=True)
    p, neg = torch.randn(n, B, D, generator=g), torch.randn(n, B, K - 1, D, generator=g)
    plain, terms = decomposed_nce_loss(q, p, neg)
    very_high = decomposed_nce_loss(q, p, neg, cross_floor=1e6)[0]  # every cross term clamped to the floor
    off = ~torch.eye(n, dtype=torch.bool)
    assert very_high.item() == pytest.approx((-terms["mi_traj_sum"] + 1e6 * n * (n - 1)).item(), rel=1e-6)
    very_low = decomposed_nce_loss(q, p, neg, cross_floor=-1e6)[0]  # never active
    assert very_low.item() == pytest.approx(plain.item(), rel=1e-6)
    # floor 0: only the positive cross estimates contribute
    floor0, t0 = decomposed_nce_loss(q, p, neg, cross_floor=0.0)
    want = -(t0["mi_traj_sum"] - t0["mi_cross"][off].clamp_min(0).sum())
    assert floor0.item() == pytest.approx(want.item(), rel=1e-5, abs=1e-5)
    assert t0["l_nce"].item() == pytest.approx(-plain.item(), rel=1e-6)  # reported terms are unclamped


def test_member_segment_assignment_is_per_member_and_matches_a_loop():
    from domino.objectives.heads import member_segment_assignment

    # one segment (id 7) of 4 rows: member 0 fits best with head 1, member 1 with head 2
    losses = torch.tensor([[[3.0, 1.0, 2.0]] * 4, [[3.0, 2.0, 1.0]] * 4])  # [E=2, M=4, H=3]
    seg = torch.full((4,), 7)
    assert member_segment_assignment(losses, seg).tolist() == [[1] * 4, [2] * 4]
    # the choice is the weighted segment mean: a zero-weight row does not count
    losses[0, 0] = torch.tensor([-100.0, 5.0, 5.0])
    assert member_segment_assignment(losses, seg, torch.tensor([0.0, 1, 1, 1])).tolist() == [[1] * 4, [2] * 4]
    assert member_segment_assignment(losses, seg)[0].tolist() == [0] * 4
    # random losses, segment ids and per-member weights against a loop over members and segments
    g = torch.Generator().manual_seed(3)
    E, M, H = 3, 60, 4
    losses = torch.rand(E, M, H, generator=g, requires_grad=True)
    seg = torch.randint(100, 110, (M,), generator=g)
    w = torch.randint(0, 3, (E, M), generator=g).float()
    got = member_segment_assignment(losses, seg, w)
    assert got.shape == (E, M) and got.dtype == torch.long
    for e in range(E):
        for s in seg.unique():
            rows = seg == s
            if w[e, rows].sum() == 0:
                continue
            mean = (losses[e, rows] * w[e, rows, None]).sum(0) / w[e, rows].sum()
            assert torch.all(got[e, rows] == int(mean.argmin()))
    with pytest.raises(ValueError, match=r"\[E, M, H\]"):
        member_segment_assignment(losses[0], seg)


def test_cross_term_is_blind_to_a_rotated_copy_of_the_same_context():
    """The paper's I_NCE(c_i; c_j) scores c_i against c_j with the same dot-product critic as I(c_i; T),
    so it cannot see a dependence that is not an alignment: c_2 = Q c_1 with Q a 90-degree rotation of
    each coordinate pair (c·Qc = 0 for every c) is an invertible copy of c_1 (I(c_1; c_2) = H(c_1), maximal),
    yet the positive's cross logit is exactly 0 while the negatives' are not, so the estimate is below 0
    ("no information"): the clamped cross term has no gradient at all, and the unclamped one rewards it. Decomposed MI alone
    therefore does not force the contexts to carry different factors (the modelbench probe: DOMINO's c_1
    and c_2 both carry length, R² 0.73 each)."""
    g = torch.Generator().manual_seed(0)
    B, K, D = 32, 16, 10
    rot = torch.zeros(D, D)
    for a in range(0, D, 2):
        rot[a, a + 1], rot[a + 1, a] = -1.0, 1.0  # c·(rot c) = 0 for every c
    env = torch.randn(K, D, generator=g)  # one c_1 per env; env 0 is the anchor's
    c1 = env[:, None].expand(K, B, D) + 0.01 * torch.randn(K, B, D, generator=g)
    c2 = c1 @ rot.T
    query = torch.stack([c1[0], c2[0]])  # [N=2, B, D]
    positive = torch.stack([c1[0], c2[0]]) + 0.01 * torch.randn(2, B, D, generator=g)
    negatives = torch.stack([c1[1:], c2[1:]]).permute(0, 2, 1, 3)  # [2, B, K-1, D]
    _, terms = decomposed_nce_loss(query, positive, negatives)
    # each c_i identifies the env on its own (near log K) ...
    assert terms["mi_traj"].min().item() > math.log(K) - 0.01
    # ... but the cross estimate of a perfect copy is below 0 in both directions
    off = ~torch.eye(2, dtype=torch.bool)
    assert (terms["mi_cross"][off] < 0).all(), terms["mi_cross"]
    pos_logit = (F.normalize(query[0], dim=-1) * F.normalize(positive[1], dim=-1)).sum(-1)
    assert pos_logit.abs().max().item() < 0.01  # c_1 · (Q c_1') ≈ 0: the copy is invisible to the critic


def _brute_cka(x: np.ndarray, y: np.ndarray) -> float:
    """Loop-form CKA in float64: explicit Gaussian kernels (median heuristic), H = I − 11ᵀ/B, tr(KHLH) ratios."""
    def gram(v):
        v = v / np.linalg.norm(v, axis=1, keepdims=True)
        b = len(v)
        d2 = np.array([[np.sum((v[a] - v[c]) ** 2) for c in range(b)] for a in range(b)])
        med = np.median(d2[~np.eye(b, dtype=bool)])
        return np.exp(-d2 / med)
    k, l = gram(x), gram(y)
    h = np.eye(len(x)) - 1.0 / len(x)
    hs = lambda a, c: np.trace(a @ h @ c @ h) / (len(x) - 1) ** 2  # noqa: E731
    return hs(k, l) / math.sqrt(hs(k, k) * hs(l, l))


def test_context_cka_equals_the_loop_form_and_hsic_its_trace_formula():
    g = torch.Generator().manual_seed(3)
    B, D = 24, 4
    c = torch.randn(3, B, D, generator=g, dtype=torch.float64)
    c[2] = c[0] + 0.3 * c[2]  # c_3 depends on c_1
    got = context_cka(c)
    for i in range(3):
        for j in range(3):
            assert float(got[i, j]) == pytest.approx(_brute_cka(c[i].numpy(), c[j].numpy()), abs=1e-10)
    k, l = gaussian_gram(c[0]), gaussian_gram(c[1])
    h = torch.eye(B, dtype=torch.float64) - 1.0 / B
    assert float(hsic(k, l)) == pytest.approx(float(torch.trace(k @ h @ l @ h)) / (B - 1) ** 2, rel=1e-10)
    assert torch.allclose(torch.diagonal(got), torch.ones(3, dtype=torch.float64))
    assert float(got[0, 2]) > float(got[0, 1])  # the dependent pair scores higher
    dup = c.detach().clone()
    dup[:, 3] = dup[:, 2]  # two identical windows (e.g. zero-padded anchors): zero distances, finite gradient
    dup.requires_grad_(True)
    context_cka(dup)[0, 1].backward()
    assert torch.isfinite(dup.grad).all() and dup.grad.abs().sum() > 0
    with pytest.raises(ValueError, match=r"\[N, B, D\]"):
        context_cka(c[0])
    with pytest.raises(ValueError, match="B >= 2"):
        gaussian_gram(c[:, :1])


def test_cka_sees_the_rotated_copy_the_cross_critic_is_blind_to():
    """Same rotated copy as the test above: CKA(c_1, Q c_1) = 1 (Q preserves every distance), while two
    independent contexts over the same 256 windows score < 0.05."""
    g = torch.Generator().manual_seed(0)
    B, D = 256, 10
    rot = torch.zeros(D, D)
    for a in range(0, D, 2):
        rot[a, a + 1], rot[a + 1, a] = -1.0, 1.0
    c1 = torch.randn(16, D, generator=g)[torch.randint(16, (B,), generator=g)] + 0.01 * torch.randn(B, D, generator=g)
    other = torch.randn(16, D, generator=g)[torch.randint(16, (B,), generator=g)]
    cka = context_cka(torch.stack([c1, c1 @ rot.T, other]))
    assert float(cka[0, 1]) == pytest.approx(1.0, abs=1e-5)
    assert float(cka[0, 2]) < 0.05 and float(cka[1, 2]) < 0.05


@pytest.mark.parametrize("cross_mi", ["paper", "clamp", "hsic"])
def test_decomposed_nce_parts_match_the_reference_loss_and_the_cka_penalty(cross_mi):
    g = torch.Generator().manual_seed(1)
    B, N, K, D = 12, 3, 6, 4
    q = torch.randn(B, N, D, generator=g, dtype=torch.float64, requires_grad=True)
    p = torch.randn(B, N, D, generator=g, dtype=torch.float64)
    n = torch.randn(B, K - 1, N, D, generator=g, dtype=torch.float64)
    parts = decomposed_nce_parts(q, p, n, 0.5, 0.2, cross_mi)
    value = lambda key: parts[key].detach().item()  # noqa: E731
    ref, terms = decomposed_nce_loss(q.transpose(0, 1), p.transpose(0, 1), n.permute(2, 0, 1, 3), 0.5, 0.2,
                                     cross_floor=0.0 if cross_mi == "clamp" else None)
    assert value("traj") == pytest.approx(float(terms["mi_traj_sum"]), rel=1e-10)
    assert value("mi_cross") == pytest.approx(float(terms["mi_cross_sum"]), rel=1e-10)
    if cross_mi == "hsic":
        cka = context_cka(q.detach().transpose(0, 1))
        expected = math.log(K) * float(cka.sum() - torch.diagonal(cka).sum())
        assert value("penalty") == pytest.approx(expected, rel=1e-10)
        assert value("dependence") == pytest.approx(expected / math.log(K), rel=1e-10)
        (grad,) = torch.autograd.grad(parts["penalty"], q)
        assert grad.abs().sum() > 0  # the penalty shapes the anchors' contexts
    else:
        assert value("penalty") - value("traj") == pytest.approx(ref.item(), rel=1e-10)
        assert "dependence" not in parts
    with pytest.raises(ValueError, match="cross_mi must be"):
        decomposed_nce_parts(q, p, n, cross_mi="hisc")
    one = decomposed_nce_parts(q[:, :1], p[:, :1], n[:, :, :1], cross_mi=cross_mi)  # N = 1: MINO, no cross term
    assert float(one["penalty"]) == 0.0
