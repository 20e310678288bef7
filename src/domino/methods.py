"""DOMINO and its baselines as presets of the same parts (encoder, multi-head ensemble, objectives)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from domino.data.windows import POSITIVE_MODES  # the contrastive sampler's: where an NCE positive comes from
from domino.objectives.ria import RIA_HEADS  # the relational head kinds

METHODS: tuple[str, ...] = ("vanilla", "cadm", "tmcl", "mino", "domino", "oracle-context", "ria")
ORACLE = "oracle-context"  # privileged: the context is the env's true (normalised) confounders
RIA = "ria"  # relational intervention (Guo et al., ICLR 2022): no environment labels, episode ids only

NCE_KINDS = ("none", "infonce", "decomposed")
CROSS_MODES = ("clamp", "paper", "hsic")
# named departures from the appendix (issue 8); the first value of each is the appendix's / today's behaviour
# (POSITIVE_MODES and RIA_HEADS, imported above, are their users' lists)
ANCHOR_PADDINGS = ("pad", "full")
HEAD_ASSIGNMENTS = ("epoch_shared", "batch_per_member")

METHOD_TABLE = """\
| method | context encoder | contexts fed to the model | prediction heads | losses |
|---|---|---|---|---|
| `vanilla` | none | none | 1 | Gaussian NLL (bootstrapped ensemble) |
| `cadm` | MLP, trained by prediction loss only | 1 × `context_dim` | 1 | NLL forward + 0.5 · NLL backward (predict s_t from s_{t+1}, a_t, c) |
| `tmcl` | MLP, trained by prediction loss only | 1 × `context_dim` | H = 3 | multiple-choice NLL (10-step segments → argmin head; warm-up: all heads) |
| `mino` | MLP + momentum key copy | 1 entangled × (N · `context_dim`) | H = 3 | T-MCL loss + InfoNCE(c; T) (τ = 0.004) |
| `domino` | MLP + momentum key copy, N linear heads | N × `context_dim` (disentangled) | H = 3 | T-MCL loss + decomposed NCE: Σ_i I(c_i; T) (τ = 0.004) − Σ_{i≠j} max(I(c_i; c_j), 0) (τ = 0.1; `cross_mi=paper`: unclamped; `cross_mi=hsic`: log K · Σ_{i≠j} CKA(c_i, c_j) instead) |
| `oracle-context` | none — **privileged**: the episode's true confounders, normalised by the training data's mean/std | 1 × k (k = the env's number of confounders) | H = 3 | T-MCL loss (the ceiling of any learned context; `vanilla` is the floor) |
| `ria` | MLP, trained by prediction + relational loss, **no environment labels** (episode ids only); a relational head scores context pairs (`ria_head`: `mlp` on (z_a, z_b, abs(z_a − z_b)), or the release's `linear` 2C → 1) | 1 × `context_dim` | 1 | CaDM loss + mean d_ab over same-episode pairs (Adam 1: models + encoder); relational BCE with target 1 for same-episode pairs, w_ab = sg(exp(−(d_ab / std d) / 0.6)) for the others (Adam 2: encoder + head); d_ab = mean abs change of the normalised predicted mean (forward + 0.5 · backward) when every sample's context is swapped from z_a to z_b, over the P × P pairs of a `ria_pairs` = 64 batch (`ria_group` = 4 windows per episode) |

All methods share the probabilistic ensemble (E = 5 members, 4 × 200 SiLU, soft-bounded
log-variance, per-layer L2), the normalisers, the (Δs, a) history window (H_past = 10) and the
H_future = 5 prediction window. Positives/negatives of the NCE terms are drawn **by environment**.
"""


@dataclass
class ModelConfig:
    """Every hyper-parameter of encoder, world model, objectives and model training (appendix defaults)."""

    method: str = "domino"
    # context encoder (appendix D.1; reference 256-128-64 ReLU)
    num_contexts: int = 2  # N disentangled contexts (domino); mino uses one of size N * context_dim
    context_dim: int = 10
    encoder_hidden: tuple[int, ...] = (256, 128, 64)
    momentum: float = 0.99  # EMA of the key encoder (Algorithm 3); the release never updated it (bug 2)
    # prediction network (appendix D.1, D.4)
    ensemble_size: int = 5
    num_heads: int = 3
    hidden_size: int = 200
    num_layers: int = 4
    weight_decay: tuple[float, ...] = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)  # per layer, num_layers + 1 values
    logvar_max_init: float = 0.5
    logvar_min_init: float = -10.0
    logvar_bound_coef: float = 0.01  # penalty coef * (sum max_logvar - sum min_logvar)
    bootstrap: bool = True  # per-member bootstrap weights of the training windows
    # objectives
    backward_weight: float = 0.0  # CaDM backward model weight (cadm preset: 0.5)
    nce_weight: float = 1.0
    tau_traj: float = 0.004  # I(c_i; T) (appendix D.3)
    tau_cross: float = 0.1  # I(c_i; c_j) (appendix D.3)
    num_negatives: int = 15  # K - 1
    # where the NCE positive comes from (same env_key always): "any" = any episode of the env, any full
    # window (Algorithm 1; with one episode per env it is the anchor's own episode, ~10 % overlapping the
    # anchor's window); "other_window" = never a window overlapping the anchor's (|t_pos - t_anchor| >= history
    # in the same episode, else another episode of the env); "other_episode" = another episode of the env
    # when it has one, else a non-overlapping window of the anchor's episode. Where no such window exists
    # the farthest window is taken (counted: ``ContrastiveSampler.stats["fallback"]``).
    positive: str = "any"
    # NCE anchors = the prediction batch's windows. "pad": every row (t < history is zero-padded, while
    # positives/negatives are full windows); "full": the NCE term only over the batch rows with t >= history.
    anchor_padding: str = "pad"
    # "paper": minimise Σ_{i≠j} I_NCE(c_i; c_j) as written (Algorithm 1); it is unbounded below (the bound
    # goes negative by anti-aligning c_i with the same-env c_j, which re-entangles them and swamps the
    # I(c_i; T) terms). "clamp": minimise Σ max(I_NCE(c_i; c_j), 0), i.e. push each estimate down to "no MI".
    # "hsic": minimise log K · Σ_{i≠j} CKA(c_i, c_j), a Gaussian-kernel dependence of the anchors' contexts
    # over the batch (objectives.dependence), which sees dependence the dot-product critic is blind to.
    cross_mi: str = "clamp"
    segment_length: int = 10  # T-MCL segments
    # "epoch_shared": once per epoch every 10-step segment of the store gets the head with the lowest NLL
    # (mean over members), shared by all members (today's); "batch_per_member": T-MCL's assignment, in every
    # gradient step, for each member separately, from the member's (detached) NLL on the segment's rows in
    # the batch (segment = (episode, (t + j) // segment_length)). The warm-up call trains all heads either way.
    head_assignment: str = "epoch_shared"
    # optimisation (appendix D.1)
    lr: float = 1e-4
    batch_size: int = 256
    epochs: int = 50
    max_batches_per_epoch: int = 0  # 0 = one full pass over every (episode, t) per epoch
    grad_clip: float = 0.0  # 0 = off
    # early stopping (PETS / mbrl-lib practice; 0 = off: exactly ``epochs`` epochs, today's behaviour).
    # > 0: that fraction of the store's EPISODES is held out (at least 1, at least 1 left to train; a fixed
    # per-episode draw from the trainer's seed, so an episode stays held out as the store grows), ``epochs``
    # becomes the maximum, the held-out one-step NLL is scored after every epoch and training stops after
    # ``patience`` epochs without a relative improvement > ``improvement_threshold`` (mbrl-lib: 0.01);
    # the best weights (the world model's state_dict, the weights before training included) are restored.
    holdout_fraction: float = 0.0
    patience: int = 5
    improvement_threshold: float = 0.01
    history: int = 10  # H_past
    future: int = 5  # H_future
    # RIA (method "ria" only; domino.objectives.ria). Relational head on context pairs: "mlp" = ReLU 64-64 on
    # (z_a, z_b, |z_a - z_b|), "linear" = the release's single layer on (z_a, z_b), which cannot express z_a ≈ z_b.
    ria_head: str = "mlp"
    ria_pairs: int = 64  # P windows per step whose P x P pairs are scored (the intervention: one [P, P] model call)
    # windows per episode in the pair batch (ceil(P / group) episodes, t stratified over each); 0 = the first P
    # rows of the (uniform) prediction batch, as the release, where same-episode pairs occur only by chance
    ria_group: int = 4
    ria_temperature: float = 0.6  # w_ab = exp(-(d_ab / std d) / temperature) (release tem_dist)
    ria_dist_weight: float = 1.0  # weight of the same-episode intervention distance in the dynamics loss
    ria_relation_weight: float = 1.0  # weight of the relational BCE (its own Adam: encoder + relational head)

    def __post_init__(self) -> None:
        # YAML turns tuples into lists; accept them back
        for name in ("encoder_hidden", "weight_decay"):
            value = getattr(self, name)
            if isinstance(value, list):
                setattr(self, name, tuple(value))
        self.validate()  # once, here; WorldModel checks again (a config changed after construction)

    # ---- derived parts -------------------------------------------------------------------
    @property
    def uses_context(self) -> bool:
        return self.method != "vanilla"

    @property
    def uses_true_confounders(self) -> bool:
        """oracle-context: the context is the episode's true confounders (no learned encoder)."""
        return self.method == ORACLE

    @property
    def uses_encoder(self) -> bool:
        """Whether the context comes from a learned encoder g(τ; φ)."""
        return self.uses_context and not self.uses_true_confounders

    @property
    def nce(self) -> str:
        """Which contrastive objective: "none", "infonce" (mino) or "decomposed" (domino)."""
        return {"mino": "infonce", "domino": "decomposed"}.get(self.method, "none")

    @property
    def encoder_heads(self) -> int:
        """Number of linear output heads of the encoder (0 = no encoder)."""
        if not self.uses_encoder:
            return 0
        return self.num_contexts if self.method == "domino" else 1

    @property
    def encoder_head_dim(self) -> int:
        if self.method == "mino":
            return self.num_contexts * self.context_dim
        return self.context_dim

    @property
    def context_size(self) -> int:
        """Width of the concatenated context fed to the prediction network (oracle-context: ``context_width``)."""
        return self.context_width()

    def context_width(self, num_confounders: int = 0) -> int:
        """Context width for an env with ``num_confounders`` confounders (only oracle-context depends on it)."""
        if self.uses_true_confounders:
            if not isinstance(num_confounders, int) or num_confounders < 1:
                raise ValueError(
                    f"method {ORACLE!r} feeds the env's true confounders as its context and needs their number "
                    f"(num_confounders >= 1, passed to WorldModel / Trainer), got {num_confounders!r}"
                )
            return num_confounders
        return self.encoder_heads * self.encoder_head_dim

    @property
    def uses_momentum_encoder(self) -> bool:
        return self.nce != "none"

    @property
    def uses_relation(self) -> bool:
        """ria: a relational head on context pairs, trained by its own optimiser, and the intervention terms."""
        return self.method == RIA

    def validate(self) -> "ModelConfig":
        """Raise ValueError naming the valid choices for a bad value; return self."""
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; valid methods: {', '.join(METHODS)}")
        positive_ints = (
            "num_contexts", "context_dim", "ensemble_size", "num_heads", "hidden_size", "num_layers",
            "batch_size", "history", "future", "segment_length", "num_negatives", "patience",
        )
        if not isinstance(self.ria_pairs, int) or isinstance(self.ria_pairs, bool) or self.ria_pairs < 2:
            raise ValueError(f"model.ria_pairs must be an integer >= 2 (pairs of windows), got {self.ria_pairs!r}")
        if self.ria_head not in RIA_HEADS:
            raise ValueError(f"model.ria_head must be one of {', '.join(RIA_HEADS)}, got {self.ria_head!r}")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"model.{name} must be an integer >= 1, got {value!r}")
        for name in ("epochs", "max_batches_per_epoch", "ria_group"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"model.{name} must be an integer >= 0, got {value!r}")
        if not self.encoder_hidden or any(not isinstance(h, int) or h < 1 for h in self.encoder_hidden):
            raise ValueError(f"model.encoder_hidden must be a non-empty tuple of ints >= 1, got {self.encoder_hidden!r}")
        if len(self.weight_decay) != self.num_layers + 1:
            raise ValueError(
                f"model.weight_decay needs num_layers + 1 = {self.num_layers + 1} values, got {len(self.weight_decay)}"
            )
        if any(w < 0 for w in self.weight_decay):
            raise ValueError("model.weight_decay values must be >= 0")
        if self.cross_mi not in CROSS_MODES:
            raise ValueError(f"model.cross_mi must be one of {', '.join(CROSS_MODES)}, got {self.cross_mi!r}")
        for name, valid in (("positive", POSITIVE_MODES), ("anchor_padding", ANCHOR_PADDINGS),
                            ("head_assignment", HEAD_ASSIGNMENTS)):
            if getattr(self, name) not in valid:
                raise ValueError(f"model.{name} must be one of {', '.join(valid)}, got {getattr(self, name)!r}")
        for name in ("holdout_fraction", "improvement_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"model.{name} must be a number, got {value!r}")
        if not 0.0 <= self.holdout_fraction < 1.0:
            raise ValueError(f"model.holdout_fraction must be in [0, 1) (0 = no early stopping), got {self.holdout_fraction!r}")
        if self.improvement_threshold < 0:
            raise ValueError(f"model.improvement_threshold must be >= 0, got {self.improvement_threshold!r}")
        if not 0.0 <= self.momentum <= 1.0:
            raise ValueError(f"model.momentum must be in [0, 1], got {self.momentum}")
        for name in ("lr", "tau_traj", "tau_cross", "ria_temperature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"model.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("backward_weight", "nce_weight", "logvar_bound_coef", "grad_clip", "ria_dist_weight",
                     "ria_relation_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"model.{name} must be >= 0, got {getattr(self, name)!r}")
        if self.logvar_min_init >= self.logvar_max_init:
            raise ValueError("model.logvar_min_init must be < model.logvar_max_init")
        return self


_PRESETS: dict[str, dict[str, Any]] = {
    "vanilla": dict(num_heads=1, backward_weight=0.0),
    "cadm": dict(num_heads=1, backward_weight=0.5),
    "tmcl": dict(num_heads=3, backward_weight=0.0),
    "mino": dict(num_heads=3, backward_weight=0.0),
    "domino": dict(num_heads=3, backward_weight=0.0),
    ORACLE: dict(num_heads=3, backward_weight=0.0),  # T-MCL with the true confounders as context
    RIA: dict(num_heads=1, backward_weight=0.5),  # the release: CaDM-like base (forward + 0.5 backward, 1 head)
}


def model_config(method: str, /, **overrides: Any) -> ModelConfig:
    """The method's preset plus ``overrides`` (field name -> value), validated (ValueError naming the field)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid methods: {', '.join(METHODS)}")
    names = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown model field(s) {', '.join(unknown)}; valid fields: {', '.join(sorted(names))}")
    overrides = dict(overrides)
    if overrides.pop("method", method) != method:
        raise ValueError("model.method must equal the run's method")
    values = {**_PRESETS[method], **overrides}
    return ModelConfig(method=method, **values)  # validated by its construction
