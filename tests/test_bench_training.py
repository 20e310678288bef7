"""The model-update benchmark: its FLOP count against torch's own counter, and its rows at smoke sizes."""

import pytest
import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

from domino import config as C
from domino.bench.planning import ensemble_flops_per_row
from domino.bench.training import format_table, run, step_flops
from domino.training.build import make_trainer

HALF_CHEETAH = "domino/HalfCheetah-m-d-v0"


@pytest.mark.parametrize("method", ["vanilla", "domino"])
def test_step_flops_equal_torch_flop_counter_of_the_chain(method):
    """step_flops = the matmul FLOPs torch counts for the chain's forward + backward (input without grad)."""
    ens = make_trainer(C.build_config(HALF_CHEETAH, method, "mujoco", 0)).world_model.forward_model
    rows = 7
    E, K = ens.ensemble_size, ens.hidden_size
    ws = [w.detach().clone().requires_grad_() for w in ens.weights]
    ws[0] = ws[0][:, : ens.in_dim].detach().clone().requires_grad_()
    w_out = ens.out_weight.detach().permute(0, 2, 1, 3).reshape(E, K, -1).clone().requires_grad_()
    x = torch.randn(E, rows, ens.in_dim)
    with FlopCounterMode(display=False) as counter:
        h = x
        for w in ws:
            h = F.silu(torch.bmm(h, w))
        torch.bmm(h, w_out).sum().backward()
    assert step_flops(ens, rows) == counter.get_total_flops()
    assert w_out.shape[-1] == ens.num_heads * 2 * ens.out_dim
    forward = 2 * rows * E * (ens.in_dim * K + (len(ens.weights) - 1) * K * K + K * w_out.shape[-1])
    assert ensemble_flops_per_row(ens, ens.num_heads) * rows * E == forward


def test_training_bench_rows_at_smoke_sizes():
    res = run(env="pendulum-m-l", preset="smoke", methods=("vanilla", "domino", "cadm"), epochs=1, repeats=1, episodes=4)
    assert [r["method"] for r in res["rows"]] == ["vanilla", "domino", "cadm"]
    vanilla, _, cadm = res["rows"]
    assert (vanilla["networks"], cadm["networks"]) == (1, 2)  # CaDM's backward model is in its floor
    assert cadm["floor_gflop"] == pytest.approx(2 * vanilla["floor_gflop"])
    cfg = C.build_config("pendulum-m-l", "vanilla", "smoke", 0)
    for r in res["rows"]:
        assert r["ms_per_step"] > 0 and r["floor_ms"] > 0
        assert r["ratio_to_floor"] == pytest.approx(r["ms_per_step"] / r["floor_ms"])
        assert r["rows_per_member"] == cfg.model.batch_size * cfg.model.future
        windows = 4 * cfg.collect.episode_length
        assert r["steps_per_epoch"] == -(-windows // cfg.model.batch_size)
    assert "vanilla" in format_table(res) and "domino" in format_table(res)
