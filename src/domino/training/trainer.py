"""Model training of Algorithm 1: encoder by ∇(L_NCE + L_pred), prediction network by ∇L_pred."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Callable, Iterator

import numpy as np
import torch

from domino.data.processing import model_target, next_obs_from_target
from domino.data.store import TrajectoryStore, confounder_vector
from domino.data.windows import ContrastiveSampler, WindowBatch, WindowSampler
from domino.envs.registry import ModelSpec
from domino.methods import ModelConfig
from domino.models.world_model import WorldModel
from domino.objectives import gaussian_nll, segment_head_assignment, segment_mean
from domino.objectives.ria import sample_pair_windows
from domino.training import terms
from domino.training.epochs import EarlyStopping, EpochSetup
from domino.utils import atomic_torch_save

_EVAL_CHUNK = 4096  # windows per forward pass when scoring the whole store


class Trainer:
    """Owns a WorldModel, its Adam optimiser and its sampling RNG; ``train`` runs one iteration's epochs."""

    def __init__(
        self,
        config: ModelConfig,
        obs_dim: int,
        act_dim: int,
        model_spec: ModelSpec,
        seed: int = 0,
        device: str = "cpu",
        num_confounders: int = 0,
    ) -> None:
        """``num_confounders``: the env's number of confounders k (oracle-context's context width). ``config`` is
        validated by its construction and again by the WorldModel (a config changed after construction)."""
        self.config = config
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.model_spec = model_spec
        self.seed = seed
        self.device = torch.device(device)
        gen = torch.Generator().manual_seed(seed)  # init never touches the global RNG
        self.world_model = WorldModel(
            config, obs_dim, act_dim, model_spec, generator=gen, num_confounders=num_confounders
        ).to(self.device)
        self.num_confounders = self.world_model.num_confounders  # k for oracle-context, else 0
        self.relation_optimizer: torch.optim.Adam | None = None
        if config.uses_relation:
            # RIA (the release): two Adams stepped together from the same weights: the dynamics loss moves the
            # models and the encoder, the relational loss the encoder and the relational head
            rel = {id(p) for p in self.world_model.relation.parameters()}
            params = [p for p in self.world_model.parameters() if p.requires_grad and id(p) not in rel]
            self.relation_params = [p for p in (*self.world_model.encoder.parameters(),
                                                *self.world_model.relation.parameters()) if p.requires_grad]
            self.relation_optimizer = torch.optim.Adam(self.relation_params, lr=config.lr)
        else:
            params = [p for p in self.world_model.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(params, lr=config.lr)
        self.rng = np.random.default_rng(seed)  # every sampling draw of training comes from here
        self.train_calls = 0  # the first call is the multiple-choice warm-up
        self.epochs_done = 0
        self.steps_done = 0

    # ---- data helpers ------------------------------------------------------------------------
    @staticmethod
    def window_offsets(store: TrajectoryStore) -> tuple[np.ndarray, np.ndarray]:
        """(lengths [n_ep], window offsets [n_ep + 1]) of the store's flattened (episode, t) windows."""
        lengths = np.array([ep.act.shape[0] for ep in store.episodes], dtype=np.int64)
        return lengths, np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)

    def _all_windows(self, store: TrajectoryStore, future: int = 1) -> Iterator[WindowBatch]:
        """Every (episode, t) window of the store in order, in chunks (deterministic)."""
        sampler = WindowSampler(store, self.config.history, future, np.random.default_rng(0), self.device)
        lengths, _ = self.window_offsets(store)
        episode = np.repeat(np.arange(len(lengths)), lengths)
        t = np.concatenate([np.arange(n) for n in lengths]) if len(lengths) else np.zeros(0, np.int64)
        for i in range(0, len(t), _EVAL_CHUNK):
            yield sampler.gather(episode[i : i + _EVAL_CHUNK], t[i : i + _EVAL_CHUNK])

    @torch.no_grad()
    def _fit_normalizers(self, store: TrajectoryStore) -> None:
        obs = torch.from_numpy(np.concatenate([ep.obs[:-1] for ep in store.episodes])).to(self.device)
        nxt = torch.from_numpy(np.concatenate([ep.obs[1:] for ep in store.episodes])).to(self.device)
        act = torch.from_numpy(np.concatenate([ep.act for ep in store.episodes])).to(self.device)
        conf = None
        if self.config.uses_true_confounders:  # one row per transition: [N, k]
            names = {tuple(sorted(ep.confounders)) for ep in store.episodes}
            if len(names) != 1 or len(next(iter(names))) != self.num_confounders:
                raise ValueError(
                    f"method {self.config.method!r} needs every episode to carry the same {self.num_confounders} "
                    f"confounders; the store has confounder names {sorted(names)}"
                )
            table = np.stack([confounder_vector(ep.confounders) for ep in store.episodes])  # [n_ep, k]
            lengths, _ = self.window_offsets(store)
            conf = torch.from_numpy(np.repeat(table, lengths, axis=0)).to(self.device)
        self.world_model.fit_normalizers(obs, act, nxt, nxt - obs, conf)

    def _bootstrap(self, num_windows: int) -> torch.Tensor:
        """[E, W] bootstrap counts: member e's multiset of windows is a resample with replacement (PETS)."""
        E = self.config.ensemble_size
        if not self.config.bootstrap:
            return torch.ones(E, num_windows, device=self.device)
        draws = self.rng.integers(0, num_windows, size=(E, num_windows))
        flat = (draws + np.arange(E)[:, None] * num_windows).ravel()
        counts = np.bincount(flat, minlength=E * num_windows).reshape(E, num_windows)
        return torch.from_numpy(counts.astype(np.float32)).to(self.device)

    # ---- per-head scoring ---------------------------------------------------------------------
    @torch.no_grad()
    def _per_head_scores(self, store: TrajectoryStore, kind: str) -> torch.Tensor:
        """[W, H] per window (in store order): ``nll`` (normalised Gaussian NLL, mean over members) or
        ``mse`` (raw squared error of the members' mean prediction, mean over dims)."""
        wm, spec = self.world_model, self.model_spec
        out = []
        for b in self._all_windows(store):
            ctx = wm.encode(b.history)  # [B, C]
            obs, act, nxt = (x[:, :1].unsqueeze(0).expand(wm.ensemble_size, -1, -1, -1) for x in (b.obs, b.act, b.next_obs))
            mean_n, logvar = wm.forward_normalised(obs, act, ctx, None)  # [E, B, 1, H, o]
            if kind == "nll":
                target = wm.target_norm(model_target(b.obs[:, :1], b.next_obs[:, :1], spec))  # [B, 1, o]
                score = gaussian_nll(mean_n, logvar, target[None, :, :, None].expand_as(mean_n)).mean(0)[:, 0]
            else:
                target = wm.target_norm.inverse(mean_n.mean(0))  # [B, 1, H, o]
                pred = next_obs_from_target(b.obs[:, :1, None].expand_as(target), target, spec)
                score = (pred - b.next_obs[:, :1, None]).square().mean(-1)[:, 0]  # [B, H]
            out.append(score)
        return torch.cat(out)

    @torch.no_grad()
    def head_of_window(self, store: TrajectoryStore) -> torch.Tensor:
        """[W] long: the head assigned to each window's 10-step segment (T-MCL multiple choice)."""
        lengths, offsets = self.window_offsets(store)
        scores = self._per_head_scores(store, "nll")  # [W, H]
        L = self.config.segment_length
        seg_per_ep = (lengths + L - 1) // L
        seg_offset = np.concatenate([[0], np.cumsum(seg_per_ep)]).astype(np.int64)
        episode = np.repeat(np.arange(len(lengths)), lengths)
        t = np.arange(offsets[-1]) - offsets[episode]
        seg = torch.from_numpy(seg_offset[episode] + t // L).to(self.device)
        assignment = segment_head_assignment(segment_mean(scores, seg, int(seg_offset[-1])))  # [S]
        return assignment[seg]

    # ---- training -----------------------------------------------------------------------------
    def train(
        self,
        store: TrajectoryStore,
        epochs: int | None = None,
        progress: Callable[[int, dict], None] | None = None,
    ) -> list[dict[str, float]]:
        """Fit normalisers on ``store`` and train encoder + model; returns the per-epoch mean of every loss term.

        ``model.holdout_fraction > 0``: early stopping on held-out episodes (``_holdout_split``); ``epochs`` is
        then the maximum, every epoch's entry has ``holdout_nll`` (``heldout_nll`` after that epoch) and every
        entry gets ``epochs_run``, ``best_epoch`` (0 = the weights before this call) and ``holdout_nll_best``;
        the best weights are restored. ``model.positive`` other than "any" adds ``positive_same_episode`` and
        ``positive_fallback`` (fractions of the epoch's positives) to each entry.
        """
        cfg, wm = self.config, self.world_model
        if len(store) == 0:
            raise ValueError("cannot train on an empty trajectory store")
        epochs = cfg.epochs if epochs is None else epochs
        holdout = None
        if cfg.holdout_fraction > 0:
            store, holdout = self._holdout_split(store)
        self._fit_normalizers(store)
        run = self._epoch_setup(store)
        history: list[dict[str, float]] = []
        stopping = None if holdout is None else EarlyStopping(self, holdout, run.warmup)
        wm.train()
        for _ in range(epochs):
            means = self._epoch(store, run, len(history) + 1)
            stop = stopping is not None and stopping.after_epoch(means, len(history) + 1)
            history.append(means)
            if progress is not None:
                progress(len(history) - 1, means)
            if stop:
                break
        if stopping is not None:
            stopping.finish(history)
        self.train_calls += 1
        wm.eval()
        return history

    def _epoch_setup(self, store: TrajectoryStore) -> EpochSetup:
        """What every epoch of one ``train`` call shares: samplers, bootstrap counts, window offsets, head mode."""
        cfg = self.config
        lengths, offsets = self.window_offsets(store)
        sampler = WindowSampler(store, cfg.history, cfg.future, self.rng, self.device)
        contrastive = None
        if cfg.nce != "none" and len(store.env_keys()) >= 2:
            contrastive = ContrastiveSampler(store, cfg.history, cfg.num_negatives, self.rng, self.device,
                                             positive=cfg.positive)
        warmup = self.train_calls == 0
        return EpochSetup(
            sampler=sampler, contrastive=contrastive, boot=self._bootstrap(int(offsets[-1])),  # [E, W]
            lengths=lengths, lengths_t=torch.from_numpy(lengths).to(self.device),
            offsets_t=torch.from_numpy(offsets).to(self.device), warmup=warmup,
            per_member=cfg.head_assignment == "batch_per_member" and cfg.num_heads > 1 and not warmup)

    def _epoch(self, store: TrajectoryStore, run: EpochSetup, epoch: int) -> dict[str, float]:
        """One pass (at most ``max_batches_per_epoch`` batches) over the store's windows; the mean of every term."""
        cfg = self.config
        head_of_window = None
        if cfg.num_heads > 1 and not run.warmup and not run.per_member:
            head_of_window = self.head_of_window(store)  # [W]
        contrastive = run.contrastive
        stats_before = dict(contrastive.stats) if contrastive is not None else {}
        sums: dict[str, torch.Tensor] = {}
        n_batches = 0
        for batch in run.sampler.epoch(cfg.batch_size):
            if cfg.max_batches_per_epoch and n_batches >= cfg.max_batches_per_epoch:
                break
            step_index, window_index = self.window_index(batch, run.lengths_t, run.offsets_t)
            heads = None if head_of_window is None else head_of_window[step_index]
            pairs = self.pair_batch(run.sampler, run.lengths, batch) if cfg.uses_relation else None
            terms = self._step(batch, run.boot[:, window_index], heads, contrastive, batch_heads=run.per_member,
                               pairs=pairs)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v
            n_batches += 1
        self.epochs_done += 1
        means = {k: float(v) / max(n_batches, 1) for k, v in sums.items()}
        for k, v in means.items():
            if not math.isfinite(v):
                raise FloatingPointError(
                    f"{k} is {v} at epoch {epoch} of training call {self.train_calls + 1} "
                    f"(method {cfg.method}, lr {cfg.lr}); lower model.lr or check the data for inf/nan"
                )
        if contrastive is not None and cfg.positive != "any":
            st = contrastive.stats
            n = max(st["positives"] - stats_before["positives"], 1)
            means["positive_same_episode"] = (st["same_episode"] - stats_before["same_episode"]) / n
            means["positive_fallback"] = (st["fallback"] - stats_before["fallback"]) / n
        return means

    # ---- early stopping ---------------------------------------------------------------------------
    def _holdout_split(self, store: TrajectoryStore) -> tuple[TrajectoryStore, TrajectoryStore]:
        """(train, held-out) stores: whole EPISODES are held out (history windows would leak otherwise).

        Episode i is held out iff u_i < ``holdout_fraction``, u = a uniform stream seeded by the trainer's seed
        (episode i always gets the same u_i, so the split is stable as the store grows and no draw of the
        sampling RNG is used); at least one episode is held out (the smallest u) and one is kept (the largest).
        """
        n = len(store)
        if n < 2:
            raise ValueError(
                f"model.holdout_fraction={self.config.holdout_fraction} holds out whole episodes and needs a store "
                f"of >= 2 episodes, got {n}; collect more episodes or set model.holdout_fraction=0"
            )
        u = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0x401D])).random(n)
        held = u < self.config.holdout_fraction
        if not held.any():
            held[np.argmin(u)] = True
        if held.all():
            held[np.argmax(u)] = False
        eps = store.episodes
        return (TrajectoryStore([eps[i] for i in np.flatnonzero(~held)]),
                TrajectoryStore([eps[i] for i in np.flatnonzero(held)]))

    @torch.no_grad()
    def heldout_nll(self, store: TrajectoryStore, warmup: bool = False) -> float:
        """Mean one-step normalised Gaussian NLL on ``store`` (mean over members; heads: the mean over heads in
        the warm-up call, else each 10-step segment's lowest-NLL head, the T-MCL choice). Model in eval mode."""
        wm = self.world_model
        was_training = wm.training
        wm.eval()
        scores = self._per_head_scores(store, "nll").double()  # [W, H]
        wm.train(was_training)
        if scores.shape[1] == 1 or warmup:
            return float(scores.mean())
        lengths, offsets = self.window_offsets(store)
        L = self.config.segment_length
        seg_offset = np.concatenate([[0], np.cumsum((lengths + L - 1) // L)]).astype(np.int64)
        episode = np.repeat(np.arange(len(lengths)), lengths)
        seg = torch.from_numpy(seg_offset[episode] + (np.arange(offsets[-1]) - offsets[episode]) // L).to(scores.device)
        head = segment_head_assignment(segment_mean(scores, seg, int(seg_offset[-1])))[seg]  # [W]
        return float(scores.gather(1, head[:, None]).mean())

    def weights_copy(self) -> dict[str, torch.Tensor]:
        """A copy of the world model's state_dict (weights, momentum encoder, normalisers)."""
        return {k: v.detach().clone() for k, v in self.world_model.state_dict().items()}

    def window_index(self, batch: WindowBatch, lengths: torch.Tensor, offsets: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """(store window index of every future step t + j, clipped at the episode end [B, Hf], of each row's t [B])
        from the store's episode ``lengths`` and window ``offsets`` (``window_offsets``, as tensors)."""
        j = batch.t[:, None] + torch.arange(self.config.future, device=self.device)
        j = torch.minimum(j, lengths[batch.episode][:, None] - 1)
        return offsets[batch.episode][:, None] + j, offsets[batch.episode] + batch.t

    def pair_batch(self, sampler: WindowSampler, lengths: np.ndarray, batch: WindowBatch,
                   rng: np.random.Generator | None = None) -> WindowBatch:
        """RIA's pair batch (``sample_pair_windows``: ``ria_pairs`` windows, ``ria_group`` per episode, drawn from
        ``rng`` (default: the trainer's) and the episodes' lengths only), or with ``ria_group: 0`` the first
        ``ria_pairs`` rows of the prediction batch (the release: uniform windows, same-episode pairs only by chance)."""
        cfg = self.config
        if cfg.ria_group == 0:
            return batch.rows(slice(0, cfg.ria_pairs))
        episode, t = sample_pair_windows(lengths, cfg.ria_pairs, cfg.ria_group, cfg.history,
                                         self.rng if rng is None else rng)
        return sampler.gather(episode, t)

    def _step(
        self,
        batch: WindowBatch,
        boot: torch.Tensor,
        heads: torch.Tensor | None,
        contrastive: ContrastiveSampler | None,
        batch_heads: bool = False,
        pairs: WindowBatch | None = None,
    ) -> dict[str, torch.Tensor]:
        """One gradient step on ``terms.loss_terms``: Adam 1 on the sum of the dynamics terms (models + encoder); for ria
        Adam 2 on the relational term (encoder + relational head) from the same weights, after Adam 1 (both
        gradients are taken first). Returns the logged values and ``loss_total``."""
        cfg, wm = self.config, self.world_model
        step_terms = terms.loss_terms(cfg, wm, self.model_spec, batch, boot, heads, contrastive, batch_heads, pairs)
        total = None
        for value in step_terms.dynamics.values():  # summed in order: the same float result as one expression
            total = value if total is None else total + value
        log = dict(step_terms.log)
        rel_grads = None
        if step_terms.relation is not None:
            rel_grads = torch.autograd.grad(step_terms.relation, self.relation_params, retain_graph=True, allow_unused=True)
            log["loss_total"] = (total + step_terms.relation).detach()
        else:
            log["loss_total"] = total.detach()
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(
                [p for g in self.optimizer.param_groups for p in g["params"]], cfg.grad_clip
            )
        self.optimizer.step()
        if rel_grads is not None:
            for p, g in zip(self.relation_params, rel_grads):
                p.grad = torch.zeros_like(p) if g is None else g
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(self.relation_params, cfg.grad_clip)
            self.relation_optimizer.step()
            self.relation_optimizer.zero_grad(set_to_none=True)
        wm.momentum_update()
        self.steps_done += 1
        return log

    # ---- evaluation ----------------------------------------------------------------------------
    @torch.no_grad()
    def one_step_error(self, store: TrajectoryStore, head_window: int = 10) -> float:
        """Mean squared one-step error of the members' mean prediction, raw obs space, mean over dims and steps.

        Context: the encoder on the real history before t. Head: adaptive (appendix D.4), causal: at step t
        of an episode the head with the lowest summed squared error over that episode's previous
        ``head_window`` transitions (head 0 at t = 0), exactly as the planner picks it.
        """
        if len(store) == 0:
            raise ValueError("cannot score an empty trajectory store")
        wm = self.world_model
        was_training = wm.training
        wm.eval()
        err = self._per_head_scores(store, "mse").double()  # [W, H]
        wm.train(was_training)
        if err.shape[1] == 1:
            return float(err.mean())
        lengths, offsets = self.window_offsets(store)
        csum = torch.cat([err.new_zeros(1, err.shape[1]), err.cumsum(0)])  # [W + 1, H]
        idx = np.arange(offsets[-1])
        start = offsets[np.repeat(np.arange(len(lengths)), lengths)]
        lo = torch.from_numpy(np.maximum(start, idx - head_window)).to(err.device)
        idx_t = torch.from_numpy(idx).to(err.device)
        past = csum[idx_t] - csum[lo]  # [W, H] summed error of the previous window of this episode
        head = past.argmin(1)  # ties (t = 0: all zero) -> head 0
        return float(err.gather(1, head[:, None]).mean())

    @torch.no_grad()
    def contexts(self, store: TrajectoryStore) -> tuple[torch.Tensor, torch.Tensor]:
        """(context [W, C], env_index [W]) of every window of the store, in store order."""
        ctx, env = [], []
        for b in self._all_windows(store):
            ctx.append(self.world_model.encode(b.history))
            env.append(b.env_index)
        return torch.cat(ctx), torch.cat(env)

    # ---- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Weights (incl. momentum encoder and normalisers), optimiser, counters, sampling RNG and config."""
        return {
            "config": dataclasses.asdict(self.config),
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "model_spec": dataclasses.asdict(self.model_spec),
            "seed": self.seed,
            "num_confounders": self.num_confounders,
            "world_model": self.world_model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            **({"relation_optimizer": self.relation_optimizer.state_dict()} if self.relation_optimizer else {}),
            "rng": self.rng.bit_generator.state,
            "counters": {"train_calls": self.train_calls, "epochs_done": self.epochs_done, "steps_done": self.steps_done},
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what ``state_dict`` returned (config and dims must match this trainer's)."""
        saved = dataclasses.asdict(ModelConfig(**state["config"]))  # fields added since the save: their defaults
        if saved != dataclasses.asdict(self.config):
            raise ValueError("checkpoint config differs from this trainer's config; build the trainer with Trainer.load")
        if (state["obs_dim"], state["act_dim"]) != (self.obs_dim, self.act_dim):
            raise ValueError(
                f"checkpoint dims (obs {state['obs_dim']}, act {state['act_dim']}) differ from ({self.obs_dim}, {self.act_dim})"
            )
        if state.get("num_confounders", 0) != self.num_confounders:
            raise ValueError(
                f"checkpoint num_confounders {state.get('num_confounders', 0)} differs from this trainer's {self.num_confounders}"
            )
        self.world_model.load_state_dict(state["world_model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.relation_optimizer is not None:
            self.relation_optimizer.load_state_dict(state["relation_optimizer"])
        self.rng.bit_generator.state = state["rng"]
        c = state["counters"]
        self.train_calls, self.epochs_done, self.steps_done = c["train_calls"], c["epochs_done"], c["steps_done"]

    def save(self, path: str | os.PathLike) -> None:
        """Write ``state_dict`` atomically (never a half-written file)."""
        atomic_torch_save(self.state_dict(), path)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str = "cpu") -> "Trainer":
        """A Trainer rebuilt from a ``save`` file (config, dims and spec come from the file)."""
        state = torch.load(path, map_location=device, weights_only=True)
        config = ModelConfig(**state["config"])  # validated by its construction
        spec = ModelSpec(**{k: tuple(v) for k, v in state["model_spec"].items()})
        trainer = cls(config, state["obs_dim"], state["act_dim"], spec, seed=state["seed"], device=device,
                      num_confounders=state.get("num_confounders", 0))
        trainer.load_state_dict(state)
        return trainer
