"""`domino theory`: the synthetic experiment behind appendix A (Lemma 1 and Theorem 1).

Construction. N independent confounders u_1 … u_N, u_i uniform over M_i values. A trajectory T carries every
u_i exactly (u = g(T) for a known g; e.g. T = f(u) + noise whose support never confuses two values of u), so
I(u_i; T) = H(u_i) = log M_i and, the u_i being independent, I(u; T) = Σ_i log M_i. The InfoNCE estimate of
a context c is computed the way the trainer computes it: query c(T), positive c(T') of another trajectory of
the same environment (same u), K − 1 negatives c(T_k) of trajectories whose confounders are drawn from the
marginal (Lemma 1's proposal π = p), ``info_nce`` then ``info_nce_bound`` = log K − CE.

* **entangled** (MINO): one context c = (e(u_1), …, e(u_N)), one InfoNCE over the whole vector;
* **decomposed** (DOMINO): the N contexts c_i = e(u_i), one InfoNCE per c_i, summed: Σ_i I_NCE(c_i; T).

Critic: the **optimal critic** ψ*(x, y) = log p(y | x) / p(y) + const, in closed form: here
p(y | x) / p(y) = M · [u(x) = u(y)], i.e. ψ* = log M on a match and −∞ otherwise. No critic scores a higher
InfoNCE (Poole et al. 2019), so these are the *best* estimates any trained encoder could reach; a trained
one is below them. With ψ*, a negative scores like the positive exactly when it shares the confounder
value (probability 1/M each), so with B ~ Binomial(K − 1, 1/M)

    I_NCE(K) = log K − E[log(1 + B)]          (exact; → log M as K → ∞, ≤ min(log K, log M))

for a context of M equally likely values (M = Π_i M_i for the entangled one). The Monte-Carlo column checks
it through the library code: e(u_i) is the one-hot code of u_i (the entangled context their concatenation),
``info_nce`` with cosine similarity and the paper's τ = 0.004 (a match scores 1/τ = 250 nats above a
mismatch: ψ* up to e^−83 for a partial match of the entangled code).

Theorem 1 in numbers: the entangled estimate is capped at log K and needs K ≥ e^{I(u; T)} to reach the
true MI; the decomposed sum is capped at N log K and needs only K ≥ max_i M_i = e^{I(u_i; T)}.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from domino.objectives import info_nce, info_nce_bound
from domino.utils import atomic_write_bytes, atomic_write_text, figure_png

DEFAULT_CARDINALITIES: tuple[int, ...] = (16, 16, 16)  # N = 3 confounders, I(u_i; T) = log 16 = 2.77 nats each
DEFAULT_KS: tuple[int, ...] = tuple(2**j for j in range(1, 11))  # 2 … 1024
TAU = 0.004  # the paper's τ for I(c_i; T)


def nce_optimal(K: int, M: float) -> float:
    """E over data of the InfoNCE bound with the optimal critic: log K − E[log(1 + Binomial(K − 1, 1/M))] (nats)."""
    if K < 2:
        raise ValueError(f"K must be >= 2, got {K}")
    if M < 1:
        raise ValueError(f"M must be >= 1, got {M}")
    n, p = K - 1, 1.0 / M
    if p >= 1.0:
        return math.log(K) - math.log(K)  # every negative matches: 0
    b = np.arange(n + 1)
    log_pmf = (math.lgamma(n + 1) - np.array([math.lgamma(k + 1) + math.lgamma(n - k + 1) for k in b])
               + b * math.log(p) + (n - b) * math.log1p(-p))
    return float(math.log(K) - np.sum(np.exp(log_pmf) * np.log1p(b)))


def _codes(u: torch.Tensor, sizes: Sequence[int]) -> torch.Tensor:
    """[..., N] integer confounders -> [..., N, max M] one-hot codes (zero-padded)."""
    width = max(sizes)
    return torch.nn.functional.one_hot(u, width).to(torch.float32)


@torch.no_grad()
def nce_monte_carlo(K: int, sizes: Sequence[int], batch: int, gen: torch.Generator, tau: float = TAU
                    ) -> dict[str, Any]:
    """InfoNCE estimates from ``batch`` sampled (query, positive, K − 1 negatives) sets through ``info_nce``:
    ``entangled`` (one NCE on the concatenated codes), ``per_context`` [N] (one NCE per c_i) and their ``sum``;
    each with its Monte-Carlo standard error (``*_se``)."""
    n = len(sizes)
    hi = torch.tensor(sizes)
    rand = lambda *shape: (torch.rand(*shape, n, generator=gen) * hi).long().clamp_max(hi - 1)  # noqa: E731
    u = rand(batch)  # the anchor env's confounders [B, N]; the positive shares them
    neg = rand(batch, K - 1)  # [B, K-1, N] negatives from the marginal
    q, ng = _codes(u, sizes), _codes(neg, sizes)  # [B, N, W], [B, K-1, N, W]
    per, per_se = [], []
    for i in range(n):  # decomposed: c_i = e(u_i), the same head on both sides
        ce = info_nce(q[:, i], q[:, i], ng[:, :, i], tau, reduction="none")
        mi = info_nce_bound(ce, K)
        per.append(float(mi.mean())), per_se.append(float(mi.std() / math.sqrt(batch)))
    ce = info_nce(q.flatten(1), q.flatten(1), ng.flatten(2), tau, reduction="none")  # entangled: the whole vector
    ent = info_nce_bound(ce, K)
    return {"entangled": float(ent.mean()), "entangled_se": float(ent.std() / math.sqrt(batch)),
            "per_context": per, "per_context_se": per_se, "sum": float(sum(per)),
            "sum_se": float(math.sqrt(sum(s * s for s in per_se)))}


def run_theory(out: str | os.PathLike | None = "runs/theory", sizes: Sequence[int] = DEFAULT_CARDINALITIES,
               ks: Sequence[int] = DEFAULT_KS, batch: int = 512, seed: int = 0, tau: float = TAU,
               log: Callable[[str], None] = lambda m: None) -> dict[str, Any]:
    """The table (one row per K) and, with ``out``, theory.{json,md,png}; returns the JSON payload."""
    t0 = time.perf_counter()
    sizes = [int(m) for m in sizes]
    ks = sorted({int(k) for k in ks})
    if not sizes or min(sizes) < 2:
        raise ValueError(f"every confounder needs >= 2 values, got {sizes}")
    if not ks or ks[0] < 2:
        raise ValueError(f"K must be >= 2, got {ks}")
    if batch < 2:
        raise ValueError(f"batch must be >= 2, got {batch}")
    n = len(sizes)
    true_i = [math.log(m) for m in sizes]
    true_total = float(sum(true_i))
    m_joint = float(np.prod(np.array(sizes, dtype=np.float64)))
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for K in ks:
        mc = nce_monte_carlo(K, sizes, batch, gen, tau)
        per_cf = [nce_optimal(K, m) for m in sizes]
        rows.append({
            "K": K, "log_K": math.log(K), "N_log_K": n * math.log(K),
            "entangled": nce_optimal(K, m_joint), "entangled_mc": mc["entangled"], "entangled_mc_se": mc["entangled_se"],
            "decomposed": float(sum(per_cf)), "decomposed_mc": mc["sum"], "decomposed_mc_se": mc["sum_se"],
            "per_context": per_cf, "per_context_mc": mc["per_context"],
        })
        log(f"theory: K={K:5d}  entangled {rows[-1]['entangled']:.3f}  decomposed {rows[-1]['decomposed']:.3f}  "
            f"(true {true_total:.3f})")
    payload = {
        "confounder_values": sizes, "N": n, "true_mi_per_confounder": true_i, "true_mi": true_total,
        "K_needed_entangled": math.exp(true_total), "K_needed_decomposed": math.exp(max(true_i)),
        "critic": "optimal (closed form: log K - E log(1 + Binomial(K-1, 1/M))); Monte Carlo through "
                  f"domino.objectives.info_nce with one-hot codes, cosine critic, tau={tau}",
        "batch": batch, "seed": seed, "tau": tau, "rows": rows, "wall_s": time.perf_counter() - t0,
    }
    if out is not None:
        write_outputs(payload, out)
        payload["out"] = str(out)
    return payload


def markdown(payload: dict[str, Any]) -> str:
    n, true, sizes = payload["N"], payload["true_mi"], payload["confounder_values"]
    lines = [
        "# InfoNCE of an entangled context vs N decomposed contexts (appendix A)",
        "",
        f"N = {n} independent confounders, u_i uniform over {', '.join(map(str, sizes))} values; the trajectory "
        f"carries each exactly: I(u_i; T) = log M_i = {', '.join(f'{v:.3f}' for v in payload['true_mi_per_confounder'])} "
        f"nats, I(u; T) = {true:.3f} nats. Critic: {payload['critic']}; Monte Carlo: {payload['batch']} query sets "
        f"per K (± = standard error), seed {payload['seed']}. Negatives are drawn from the marginal (Lemma 1).",
        "",
        f"The entangled estimate reaches I(u; T) only for K ≥ e^I(u;T) = {payload['K_needed_entangled']:.0f}; the "
        f"decomposed sum for K ≥ e^max I(u_i;T) = {payload['K_needed_decomposed']:.0f} (Theorem 1). All values in nats.",
        "",
        "| K | log K | N log K | entangled I_NCE(c; T) | (Monte Carlo) | decomposed Σ_i I_NCE(c_i; T) | (Monte Carlo) | true I(u; T) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in payload["rows"]:
        lines.append(f"| {r['K']} | {r['log_K']:.3f} | {r['N_log_K']:.3f} | {r['entangled']:.3f} | "
                     f"{r['entangled_mc']:.3f} ± {r['entangled_mc_se']:.3f} | {r['decomposed']:.3f} | "
                     f"{r['decomposed_mc']:.3f} ± {r['decomposed_mc_se']:.3f} | {true:.3f} |")
    lines += ["", f"Wall time {payload['wall_s']:.1f} s.", "", "![InfoNCE vs K](theory.png)"]
    return "\n".join(lines) + "\n"


def plot(payload: dict[str, Any]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = payload["rows"]
    K = np.array([r["K"] for r in rows], dtype=float)
    n, true = payload["N"], payload["true_mi"]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    kk = np.geomspace(K.min(), K.max(), 200)
    ax.plot(kk, np.log(kk), color="grey", ls="--", lw=1, label="log K (one context's ceiling)")
    ax.plot(kk, n * np.log(kk), color="grey", ls=":", lw=1.2, label=f"N log K (N = {n})")
    ax.axhline(true, color="black", lw=1.2, label=f"true I(u; T) = {true:.2f}")
    for j, v in enumerate(payload["true_mi_per_confounder"]):
        if j == 0:
            ax.axhline(v, color="black", lw=0.7, ls="-.", label=f"true I(u_i; T) = {v:.2f}")
    for key, colour, name in (("entangled", "C3", "entangled I_NCE(c; T)"),
                              ("decomposed", "C0", "decomposed Σ_i I_NCE(c_i; T)")):
        ax.plot(K, [r[key] for r in rows], color=colour, lw=1.6, label=f"{name}, optimal critic")
        ax.errorbar(K, [r[f"{key}_mc"] for r in rows], yerr=[2 * r[f"{key}_mc_se"] for r in rows], fmt="o",
                    ms=3.5, color=colour, capsize=2, label="Monte Carlo (info_nce, ±2 se)")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("K (1 positive + K − 1 negatives)")
    ax.set_ylabel("nats")
    ax.set_ylim(0, min(max(true * 1.5, math.log(K.max()) * 1.1), n * math.log(K.max()) * 1.05))
    ax.set_title(f"InfoNCE vs K: N = {n} confounders of {', '.join(map(str, payload['confounder_values']))} values",
                 fontsize=10)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return figure_png(fig)


def write_outputs(payload: dict[str, Any], out: str | os.PathLike) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "theory.json", json.dumps(payload, indent=1) + "\n")
    atomic_write_text(out / "theory.md", markdown(payload))
    atomic_write_bytes(out / "theory.png", plot(payload))
