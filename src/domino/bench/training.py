"""Model-update speed: the trainer's gradient step at a preset's sizes vs a matmul floor.

A step is what the loop pays per Adam step: one ``Trainer.train`` call of a few epochs (its per-epoch work,
e.g. T-MCL's head assignment over every window, included) divided by the gradient steps it took, after a
first (multiple-choice warm-up) call that fits the normalisers. The data are synthetic Gaussian random walks
with the env's dims over a few settings: the cost does not depend on the values.

The FLOOR is the prediction MLP alone (with CaDM's and RIA's backward model: both MLPs) over the same rows (per
member ``batch_size · future``, the same weights and shapes, every head's output layer as the NLL needs) as a
bare batched-matmul chain, forward and backward
under autograd with a sum as the loss: no sampling, normalisation, NLL, bootstrap weights, encoder, contrast
or optimiser. Its FLOPs (``step_flops``) are 3× the forward's (the backward takes one matmul for the inputs'
gradient and one for the weights') less the first layer's input gradient (the data need none). The ratio step / floor in the same run is the number to read (the machine is shared);
what a context method adds over vanilla's ratio is its encoder, contrast and head bookkeeping (RIA: its
intervention, both models over every one of the ``ria_pairs``² context pairs).
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from domino import config as C
from domino.bench.planning import ensemble_flops_per_row
from domino.data.store import Episode, TrajectoryStore
from domino.envs.registry import env_class
from domino.training.build import make_trainer

ENV_ID = "domino/HalfCheetah-m-d-v0"


def synthetic_store(obs_dim: int, act_dim: int, names: Sequence[str], episodes: int, length: int, settings: int,
                    seed: int) -> TrajectoryStore:
    """``episodes`` Gaussian random-walk episodes of ``length`` steps spread over ``settings`` env keys."""
    rng = np.random.default_rng(seed)
    store = TrajectoryStore()
    for i in range(episodes):
        obs = np.cumsum(rng.normal(scale=0.1, size=(length + 1, obs_dim)), axis=0)
        act = rng.uniform(-1.0, 1.0, size=(length, act_dim))
        store.add(Episode(obs, act, rng.normal(size=length), f"s{i % settings}",
                          {n: 1.0 + 0.1 * (i % settings) for n in names}))
    return store


def step_flops(ensemble: Any, rows: int) -> int:
    """Matmul FLOPs of one training step's forward + backward of the prediction MLP over ``rows`` per member."""
    first_input_grad = 2 * ensemble.in_dim * ensemble.hidden_size
    return ensemble.ensemble_size * rows * (3 * ensemble_flops_per_row(ensemble, ensemble.num_heads) - first_input_grad)


def floor_ms(ensemble: Any, rows: int, steps: int, repeats: int) -> float:
    """Best-of-``repeats`` wall ms per step of the bare chain's forward + backward over [E, rows, in]."""
    E, K = ensemble.ensemble_size, ensemble.hidden_size
    w_in = ensemble.weights[0][:, : ensemble.in_dim].detach().clone().requires_grad_()
    layers = [(ensemble.biases[0].detach().clone().requires_grad_(), w_in)]
    layers += [(b.detach().clone().requires_grad_(), w.detach().clone().requires_grad_())
               for w, b in zip(ensemble.weights[1:], ensemble.biases[1:])]
    w_out = ensemble.out_weight.detach().permute(0, 2, 1, 3).reshape(E, K, -1).clone().requires_grad_()  # [E, K, H·2o]
    x = torch.randn(E, rows, ensemble.in_dim)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            h = x
            for b, w in layers:
                h = F.silu(torch.baddbmm(b, h, w))
            torch.bmm(h, w_out).sum().backward()
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best / steps


def step_row(env_id: str, method: str, preset: str, epochs: int, repeats: int, episodes: int, seed: int) -> dict:
    """One method's row: ms per gradient step (best of ``repeats`` train calls of ``epochs`` epochs), its floor."""
    cfg = C.build_config(env_id, method, preset, seed)
    trainer = make_trainer(cfg)
    ens, m = trainer.world_model.forward_model, cfg.model
    store = synthetic_store(trainer.world_model.obs_dim, trainer.world_model.act_dim,
                            env_class(cfg.env).space.names, episodes,
                            C.episode_length(cfg.collect.episode_length, cfg.env), 5, seed)
    trainer.train(store, epochs=1)  # the warm-up call: normalisers, the multiple-choice warm-up
    best, steps = float("inf"), 0
    for _ in range(repeats):
        before, t0 = trainer.steps_done, time.perf_counter()
        trainer.train(store, epochs=epochs)
        steps = trainer.steps_done - before
        best = min(best, (time.perf_counter() - t0) / steps)
    rows = m.batch_size * m.future
    nets = [ens] + ([] if trainer.world_model.backward_model is None else [trainer.world_model.backward_model])
    flops = sum(step_flops(net, rows) for net in nets)
    floor = sum(floor_ms(net, rows, steps=min(steps, 10), repeats=repeats) for net in nets)
    return {"method": method, "ms_per_step": 1e3 * best, "floor_ms": floor, "ratio_to_floor": 1e3 * best / floor,
            "steps_per_epoch": steps // epochs, "rows_per_member": rows, "ensemble_size": ens.ensemble_size,
            "num_heads": ens.num_heads, "hidden_size": ens.hidden_size, "networks": len(nets), "floor_gflop": flops / 1e9,
            "gflops_achieved": flops / (1e6 * floor)}


def run(
    quick: bool = False,
    env: str = ENV_ID,
    preset: str = "mujoco",
    methods: Sequence[str] = ("vanilla", "tmcl", "domino"),
    epochs: int = 2,
    repeats: int = 3,
    episodes: int = 10,
    threads: int = 1,
    seed: int = 0,
) -> dict:
    """A row per method (see the module doc); ``quick``: one repeat of one epoch."""
    if quick:
        epochs, repeats = 1, 1
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        rows = [step_row(env, method, preset, epochs, repeats, episodes, seed) for method in methods]
    finally:
        torch.set_num_threads(old)
    return {"env": C.env_info(env).id, "preset": preset, "episodes": episodes, "epochs": epochs,
            "repeats": repeats, "threads": threads, "torch": torch.__version__, "rows": rows}


def format_table(result: dict) -> str:
    """A plain-text table of :func:`run`'s result."""
    lines = [f"model update, {result['env']} at preset {result['preset']} ({result['episodes']} episodes, best of "
             f"{result['repeats']} calls of {result['epochs']} epochs, {result['threads']} thread(s))",
             f"{'method':>14} {'ms/step':>8} {'floor ms':>9} {'ratio':>6} {'GFLOP':>6} {'floor GFLOP/s':>13} "
             f"{'steps/epoch':>11} {'rows/member':>11}"]
    for r in result["rows"]:
        lines.append(f"{r['method']:>14} {r['ms_per_step']:>8.1f} {r['floor_ms']:>9.1f} {r['ratio_to_floor']:>6.2f} "
                     f"{r['floor_gflop']:>6.2f} {r['gflops_achieved']:>13.1f} {r['steps_per_epoch']:>11} "
                     f"{r['rows_per_member']:>11}")
    return "\n".join(lines)
