"""`domino theory`: the appendix-A experiment. The closed-form optimal-critic InfoNCE agrees with the Monte-Carlo
estimate through ``info_nce`` (and with ``decomposed_nce_loss``), never exceeds log K per context, and approaches the
true MI where that is below log K; the whole default experiment runs in well under 2 minutes."""

from __future__ import annotations

import math
import time

import pytest
import torch
from typer.testing import CliRunner

from domino.cli import app
from domino.experiments import theory as th
from domino.objectives import info_nce, info_nce_bound
from nce_reference import decomposed_nce_loss

runner = CliRunner()


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("theory")
    t0 = time.perf_counter()
    payload = th.run_theory(out)
    return payload, time.perf_counter() - t0, out


def test_closed_form_small_cases():
    # K = 2, one negative matching with probability 1/M: log 2 - (1/M) log 2
    for M in (2, 5, 16):
        assert th.nce_optimal(2, M) == pytest.approx(math.log(2) * (1 - 1 / M), abs=1e-12)
    assert th.nce_optimal(8, 1) == 0.0  # a constant confounder carries nothing
    # large K: -> log M from below
    assert th.nce_optimal(1 << 16, 4) == pytest.approx(math.log(4), abs=1e-3)
    assert th.nce_optimal(1 << 16, 4) < math.log(4)
    with pytest.raises(ValueError):
        th.nce_optimal(1, 4)


def test_default_experiment_bounds_and_tightness(default_run):
    payload, seconds, out = default_run
    assert seconds < 120, seconds  # "runs in under 2 minutes" (about 2 s here)
    n, sizes = payload["N"], payload["confounder_values"]
    assert n == 3 and sizes == [16, 16, 16]
    assert payload["true_mi"] == pytest.approx(3 * math.log(16))
    assert [r["K"] for r in payload["rows"]] == [2**j for j in range(1, 11)]
    for r in payload["rows"]:
        log_k = math.log(r["K"])
        # never above log K per context (closed form and Monte Carlo; the MC one holds per sample: CE >= 0)
        assert r["entangled"] <= log_k + 1e-9 and r["entangled_mc"] <= log_k + 1e-9
        for v in (*r["per_context"], *r["per_context_mc"]):
            assert v <= log_k + 1e-9
        assert r["decomposed"] <= n * log_k + 1e-9
        # a lower bound on the true MI (Monte Carlo within 4 standard errors + 0.01 nats)
        assert r["entangled"] <= payload["true_mi"] and r["decomposed"] <= payload["true_mi"]
        for key in ("entangled", "decomposed"):
            assert abs(r[f"{key}_mc"] - r[key]) <= 4 * r[f"{key}_mc_se"] + 0.01, (r["K"], key)
        # tight where the true MI is far below log K: within 0.05 nats once K >= 32 M
        for v, M in zip(r["per_context"], sizes):
            if r["K"] >= 32 * M:
                assert v >= math.log(M) - 0.05
    last = payload["rows"][-1]  # K = 1024: the decomposed sum within 0.05 nats of I(u; T); the entangled one capped
    assert last["decomposed"] >= payload["true_mi"] - 0.05
    assert last["entangled"] <= math.log(1024) < payload["true_mi"] - 1.0
    # Theorem 1's data requirements
    assert payload["K_needed_entangled"] == pytest.approx(16**3) and payload["K_needed_decomposed"] == pytest.approx(16)
    for name in ("theory.json", "theory.md", "theory.png"):
        assert (out / name).stat().st_size > 500
    md = (out / "theory.md").read_text()
    assert "| 1024 | 6.931 | 20.794 |" in md and "optimal" in md


def test_monte_carlo_equals_the_decomposed_objective():
    """The per-context estimates are exactly DOMINO's Σ_i I_NCE(c_i; T) terms (``decomposed_nce_loss``)."""
    gen = torch.Generator().manual_seed(3)
    sizes, K, B = (4, 6), 16, 64
    hi = torch.tensor(sizes)
    u = (torch.rand(B, 2, generator=gen) * hi).long()
    neg = (torch.rand(B, K - 1, 2, generator=gen) * hi).long()
    q, ng = th._codes(u, sizes), th._codes(neg, sizes)
    _, terms = decomposed_nce_loss(q.transpose(0, 1), q.transpose(0, 1), ng.permute(2, 0, 1, 3), tau_traj=th.TAU)
    for i in range(2):
        mine = info_nce_bound(info_nce(q[:, i], q[:, i], ng[:, :, i], th.TAU), K)
        assert float(terms["mi_traj"][i]) == pytest.approx(float(mine), abs=1e-5)


def test_cli(tmp_path):
    result = runner.invoke(app, ["theory", "--out", str(tmp_path), "--values", "8,8", "--max-k", "64", "--batch", "128"])
    assert result.exit_code == 0, result.output
    assert "| 64 | 4.159 | 8.318 |" in result.output and (tmp_path / "theory.png").exists()
    for args, needle in ((["--values", "1,4"], ">= 2 values"), (["--values", "a"], "malformed --values"),
                         (["--max-k", "1"], "--max-k")):
        bad = runner.invoke(app, ["theory", "--out", str(tmp_path / "bad"), *args])
        assert bad.exit_code == 2 and needle in bad.stderr, bad.output
