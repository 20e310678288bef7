"""`domino modelbench`: an offline world-model benchmark on fixed datasets.

Modules: ``data`` (behaviour policy, datasets, cache), ``metrics`` (one-step, NLL, k-step open-loop errors),
``probes`` (linear probes, centroid accuracy), ``gradients`` (encoder gradient norm per loss term), ``run``
(one (method, seed) and the whole benchmark), ``summary`` (summary over seeds, markdown, figure, outputs).

Every method trains on the SAME fixed dataset with the SAME budget and is scored on fixed evaluation
data, so differences are the models', not the data collection's (the model-based loop's data depend
on each method's own planner).

Data (generated deterministically from a seed and cached, or the buffer of an existing run):

* behaviour policy: half the episodes uniform random actions in [-1, 1] (``RandomAgent``), half
  temporally correlated actions (``CorrelatedAgent``: a_t = ρ a_{t-1} + sqrt(1-ρ²) σ ε_t, ε ~ N(0, 1),
  ρ = 0.9, σ = 0.6, clipped to [-1, 1]); even episode indices are random, odd ones correlated;
* ``train``: train-split episodes (confounders drawn per episode from the train split's sets);
* ``test``: every test setting (``evaluation_settings(env, "test", mode)``, corners by default), a few
  episodes each; ``heldout``: train-split episodes from other seeds than ``train`` (the
  "train settings" row).

Metrics per evaluation setting (see ``evaluate_model``): one-step MSE (``Trainer.one_step_error``:
members' mean, adaptive head, raw obs space) beside the zero-change predictor's (s' = s); NLL of the
adaptive head (normalised target, mean over members); k-step open-loop MSE (k = 5, 15, 30): from
every start t (t ≥ ``model.history``, stride 10) each ensemble member propagates its own mean
prediction with the real actions (no sampling), context fixed to the encoder's output on the real
history before t and the head chosen adaptively from the transitions before t (as the planner does);
the error at step k is that of the members' average. Context methods also get a linear-probe R²
matrix (each context c_i and the whole context → each confounder, fit on half the episodes, scored
on the other half), a nearest-centroid environment accuracy, and the norm of the encoder's gradient
from each loss term.
"""

from __future__ import annotations

import hashlib  # noqa: F401  (tests/test_modelbench.py recomputes DataSpec.key with mb.hashlib)

from domino.experiments.modelbench.data import (
    DATA_VERSION,
    CorrelatedAgent,
    DataSpec,
    dataset_dir,
    generate_datasets,
    load_or_generate,
    repeated_train_settings,
    run_buffer,
    split_by_setting,
)
from domino.experiments.modelbench.gradients import encoder_grad_norms
from domino.experiments.modelbench.metrics import (
    KS,
    adaptive_heads,
    evaluate_model,
    mean_metrics,
    open_loop_errors,
    window_scores,
    zero_change_error,
    zero_change_kstep,
)
from domino.experiments.modelbench.probes import (
    RIDGE_ALPHAS,
    centroid_accuracy,
    context_groups,
    probe_data,
    probe_scores,
    probe_split,
    r2_matrix,
    ridge_r2,
)
from domino.experiments.modelbench.run import (
    DEFAULT_METHODS,
    bench_trainer,
    default_methods,
    job_file,
    parse_methods,
    parse_seeds,
    run_modelbench,
    split_epochs,
)
from domino.experiments.modelbench.summary import ORACLE_METHOD, markdown, plot, summarise, write_outputs

__all__ = [
    "DATA_VERSION", "DEFAULT_METHODS", "KS", "ORACLE_METHOD", "RIDGE_ALPHAS", "CorrelatedAgent", "DataSpec",
    "adaptive_heads", "bench_trainer", "centroid_accuracy", "context_groups", "dataset_dir", "default_methods",
    "encoder_grad_norms", "evaluate_model", "generate_datasets", "job_file", "load_or_generate", "markdown",
    "mean_metrics", "open_loop_errors", "parse_methods", "parse_seeds", "plot", "probe_data", "probe_scores",
    "probe_split", "r2_matrix", "repeated_train_settings", "ridge_r2", "run_buffer", "run_modelbench",
    "split_by_setting", "split_epochs", "summarise", "window_scores", "write_outputs", "zero_change_error",
    "zero_change_kstep",
]
