"""`domino sweep`: every (env, method, seed) as a Ray Tune trial that trains (or evaluates) one run directory.

Each trial is an ordinary run directory ``<out>/<env alias>/<method>-<preset>-s<seed>``, exactly what
``domino train`` / ``domino baseline`` would write; Ray only schedules them. Run directories resume
themselves from ``checkpoint.pt``, so a trial Ray retries after a failure, or one restarted by running the
same sweep again after an interrupt, continues from its last completed iteration; finished trials are
skipped before Ray starts. Ray's own bookkeeping goes to ``<out>/_ray`` (experiment state, per-trial
``result.json``) and each trial's log to ``<out>/_ray/logs/``.

PPO trials (``domino train-ppo``, Algorithm 2) are methods too: ``ppo`` (plain PPO) and ``ppo+<method>``
(PPO on the frozen encoder of a model-based run), run directories ``<out>/<alias>/ppo[+<method>]-<ppo
preset>-s<seed>`` with the PPO preset ``ppo_preset`` and the PPO overrides ``ppo_set`` (``set`` is the
model-based one). The encoder of ``ppo+domino`` at seed s is the run directory
``<encoder_root>/<alias>/domino-<encoder_preset>-s<encoder_seed>`` (defaults: the sweep's ``out``, its
``preset`` and s): when that is a trial of the same sweep the PPO trial runs after it, in a second round of
trials; otherwise it must be a finished run directory already, else the sweep stops before Ray starts.

By default an embedded local Ray sized to this machine runs the trials (trials x ``torch_threads`` <=
cores); ``address`` connects to an existing cluster instead (its nodes must have ``domino`` installed and
see ``out`` at the same path, e.g. a shared filesystem).
"""

from __future__ import annotations

from domino.experiments.sweep.cluster import RayConnectionError, _check_reachable, start_ray
from domino.experiments.sweep.config import (
    PPO,
    VARIANT_FILE,
    Variant,
    load_sweep_file,
    parse_seeds,
    ppo_method,
)
from domino.experiments.sweep.runner import SweepError, SweepInterrupted, run_sweep
from domino.experiments.sweep.trials import (
    Trial,
    default_ppo_preset,
    is_complete,
    plan_trials,
    resolve_ppo,
    schedule,
)

__all__ = [
    "PPO", "VARIANT_FILE", "RayConnectionError", "SweepError", "SweepInterrupted", "Trial", "Variant",
    "default_ppo_preset", "is_complete", "load_sweep_file", "parse_seeds", "plan_trials", "ppo_method",
    "resolve_ppo", "run_sweep", "schedule", "start_ray", "_check_reachable",
]
