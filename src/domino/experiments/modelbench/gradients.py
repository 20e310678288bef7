"""The encoder's gradient norm per loss term (``domino modelbench``'s diagnostic), from the terms of the trainer's
own step (``domino.training.terms.loss_terms``)."""

from __future__ import annotations

import math

import numpy as np
import torch

from domino.data.store import TrajectoryStore
from domino.data.windows import ContrastiveSampler, WindowSampler
from domino.training.terms import loss_terms


def encoder_grad_norms(trainer, store: TrajectoryStore, num_batches: int = 4, seed: int = 0) -> dict[str, float] | None:
    """L2 norm of ∂(term)/∂(encoder parameters) per loss term, mean over ``num_batches`` fixed batches.

    The terms are the trainer's step's own (``domino.training.terms.loss_terms``), weighted as its step adds them: ``pred`` = E·L_pred
    (multiple-choice NLL with the head assignment the next training call would use, per ``model.head_assignment``;
    uniform member weights instead of bootstrap counts; positives per ``model.positive``, anchors per
    ``model.anchor_padding``), ``backward`` = w_b·E·L_back (cadm), ``nce`` = w_nce·L_NCE, and for domino its parts
    ``nce_traj`` (−w·Σ_i I(c_i; T)) and ``nce_cross`` (+w·the cross penalty of ``model.cross_mi``); for ria
    ``ria_dist`` = w_d·E·(mean same-episode intervention distance, in the dynamics loss) and ``ria_relation`` =
    w_r·(relational BCE, its own optimiser), on a pair batch drawn as the trainer draws it (``Trainer.pair_batch``)
    from this function's RNG. ``ratio_nce_pred`` = |∇nce| / |∇pred|. No optimiser step. None without a learned
    encoder.
    """
    cfg, wm = trainer.config, trainer.world_model
    if wm.encoder is None:
        return None
    params = [p for p in wm.encoder.parameters() if p.requires_grad]
    if not params:
        return None
    rng = np.random.default_rng(seed)
    sampler = WindowSampler(store, cfg.history, cfg.future, rng, trainer.device)
    contrastive = None
    if cfg.nce != "none" and len(store.env_keys()) >= 2:
        contrastive = ContrastiveSampler(store, cfg.history, cfg.num_negatives, rng, trainer.device,
                                         positive=cfg.positive)
    assigned = cfg.num_heads > 1 and trainer.train_calls > 0  # the next train() call is not the warm-up
    per_member = assigned and cfg.head_assignment == "batch_per_member"
    was = wm.training
    wm.train()
    head_of_window = trainer.head_of_window(store) if assigned and not per_member else None
    lengths, offsets = trainer.window_offsets(store)
    lengths_t, offsets_t = torch.from_numpy(lengths).to(trainer.device), torch.from_numpy(offsets).to(trainer.device)
    sums: dict[str, float] = {}
    for _ in range(num_batches):
        batch = sampler.sample(cfg.batch_size)
        step_index, _ = trainer.window_index(batch, lengths_t, offsets_t)
        heads = None if head_of_window is None else head_of_window[step_index]
        pairs = trainer.pair_batch(sampler, lengths, batch, rng) if cfg.uses_relation else None
        boot = torch.ones(cfg.ensemble_size, len(batch), device=trainer.device)
        lt = loss_terms(trainer.config, trainer.world_model, trainer.model_spec, batch, boot, heads, contrastive,
                        batch_heads=per_member, pairs=pairs)
        terms = {"pred": lt.dynamics["pred"], **{k: lt.dynamics[k] for k in ("backward", "nce", "ria_dist")
                                                  if k in lt.dynamics}, **lt.parts}
        if cfg.backward_weight == 0:
            terms.pop("backward", None)
        if lt.relation is not None:
            terms["ria_relation"] = lt.relation
        for name, term in terms.items():
            grads = torch.autograd.grad(term, params, retain_graph=True, allow_unused=True)
            norm = math.sqrt(sum(float(g.double().square().sum()) for g in grads if g is not None))
            sums[name] = sums.get(name, 0.0) + norm
    wm.train(was)
    trainer.optimizer.zero_grad(set_to_none=True)
    out = {k: v / num_batches for k, v in sums.items()}
    if "nce" in out and out.get("pred", 0) > 0:
        out["ratio_nce_pred"] = out["nce"] / out["pred"]
    return out
