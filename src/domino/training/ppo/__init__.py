"""PPO with a frozen, pretrained context encoder (Algorithm 2, appendix D.2); resumable run directories.

π(a | s, c_1..c_N) and V(s, c_1..c_N) are separate 2×64 tanh MLPs (orthogonal init, state-independent
log-std) on ``normalised obs ‖ context``. The context comes from each env's last ``history`` real (Δs, a)
pairs before the current step (zero-filled at reset, newest last: ``domino.data.windows.ContextWindow``, as
:class:`~domino.planning.MPCAgent` keeps them), through the encoder of a model-based run directory
(``--encoder RUN_DIR``), frozen and outside the autograd graph; it is not normalised (release). Without an
encoder: plain PPO.

Objectives (``objective``): ``clip`` (the released PPO+CaDM code: clipped surrogate, value clipping, lr and
clip range annealed linearly to 0, no KL term) and ``adaptive_kl`` (Algorithm 2: surrogate − λ·KL[π_old‖π],
λ ← αλ when KL > β_high·KL_target, λ ← λ/α when KL < β_low·KL_target, once per update; the appendix gives
no α, β or KL_target, so these are the PPO paper's: α = 1.5, β_high = 1.5, β_low = 1/1.5, KL_target 0.01).

Actions: an unbounded Gaussian sample; the env gets it clipped to the action box; the log-probability is
that of the unclipped sample (release).

Run directory (same contract as ``domino train``): ``config.yaml`` (``kind: ppo``, every value needed to
rebuild the run, including the encoder's full model-based config), ``metrics.jsonl`` (one line per
*iteration* = the updates between two evaluations, ``eval.every_steps`` env steps), ``checkpoint.pt``
(policy, value, optimiser, observation/reward normalisers, λ, counters, the frozen encoder's weights).
Every iteration starts from freshly reset envs seeded from (seed, iteration) and reseeds every RNG it uses,
so a run killed and resumed at an iteration boundary equals an uninterrupted one. An episode still running
at an iteration's end is cut there (bootstrapped with V, like a time-limit truncation); the presets make an
iteration's steps per env a multiple of the episode length, so nothing is cut.

Modules, each importing only those above it:

- ``config``: ``PPOConfig``, presets (``src/domino/presets/ppo/*.yaml``), ``--set`` overrides, validation;
- ``rundir``: a PPO run directory's kind, ``config.yaml``, checkpoint, and whether a config may resume it;
- ``encoder``: the frozen encoder, loaded from a model-based run directory or a PPO checkpoint's copy;
- ``networks``: the actor-critic, its Gaussian log-probability / KL / entropy, running mean and variance;
- ``update``: GAE, the adaptive-KL rule, the minibatch loss and the epochs of one update;
- ``runner``: lockstep envs with auto-reset, the encoder's context windows, evaluation episodes;
- ``learner``: ``PPOLearner`` (networks, optimiser, normalisers; acting, collection, update, checkpoint state);
- ``evaluation``: the per-iteration evaluation protocol and ``domino evaluate`` of a PPO run;
- ``progress``: the progress bar / lines;
- ``loop``: ``build_ppo_config`` and ``train_ppo`` (resume, extend, refuse; one iteration's record).
"""

from domino.presets import list_ppo_presets
from domino.runs import derive_seed as _seed  # noqa: F401  (the one seed derivation; tests check it is shared)
from domino.training.ppo.config import PPOConfig, ppo_from_dict, ppo_to_dict, validate_ppo
from domino.training.ppo.encoder import load_encoder
from domino.training.ppo.evaluation import evaluate_ppo_run
from domino.training.ppo.learner import PPOLearner
from domino.training.ppo.loop import TIMING_KEYS, build_ppo_config, train_ppo
from domino.training.ppo.networks import ActorCritic, RunningMeanStd, gaussian_kl, gaussian_log_prob
from domino.training.ppo.rundir import is_ppo_run, load_ppo_config
from domino.training.ppo.runner import VecRunner, evaluate_policy
from domino.training.ppo.update import adapt_kl_coef, gae

__all__ = [
    "TIMING_KEYS", "ActorCritic", "PPOConfig", "PPOLearner", "RunningMeanStd", "VecRunner", "adapt_kl_coef",
    "build_ppo_config", "evaluate_policy", "evaluate_ppo_run", "gae", "gaussian_kl", "gaussian_log_prob", "is_ppo_run",
    "list_ppo_presets", "load_encoder", "load_ppo_config", "ppo_from_dict", "ppo_to_dict", "train_ppo", "validate_ppo",
]
