# The early-stopping cell (vanilla-holdout of mujoco_budget.yaml) to 10k env steps, seed 0: mbrl-lib's rule (10 %
# of the episodes held out, stop when the held-out NLL has not improved for `model.patience` epochs, keep the best
# weights; at most the 50 epochs of the full-epoch cell). Does training to convergence learn HalfCheetah-m-d as well
# as 50 fixed epochs, and at what cost in gradient steps? Only the last iteration is evaluated (`eval.every: 5`:
# the same training); every iteration records its epochs run, best epoch and gradient steps.
#   domino sweep --config benchmarks/sweeps/mujoco_budget_halfcheetah_holdout.yaml   # results/mujoco/halfcheetah-m-d/...
description: HalfCheetah-m-d, early stopping on held-out episodes, preset paper-model + full epochs, seed 0
envs: [halfcheetah-m-d]
methods: []
variants:
  - {name: vanilla-holdout, method: vanilla, set: {model.max_batches_per_epoch: 0, model.holdout_fraction: 0.1}}
seeds: 0
preset: paper-model
set: {eval.every: 5}
out: results/mujoco
max_concurrent: 1
max_failures: 1
