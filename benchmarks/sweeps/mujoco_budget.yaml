# The MuJoCo issue's learning-vs-budget table, plain ensemble (vanilla) on HalfCheetah-m-d, seed 0 first:
# preset `paper-model` (4 x 200 model, iCEM 64 x 15 x 3, 5 particles) with every epoch a full pass
# (`model.max_batches_per_epoch: 0`) at 10 iterations = 20k env steps (its first 5 iterations are the
# 10k-step cell: same seeds), the same with one-step windows (`model.future: 1`: 5x less compute per
# gradient step, the same gradient steps), and mbrl-lib-style early stopping on held-out episodes, plus the
# oracle and random rows at the same planner budget. Small outputs are committed under results/.
#   domino sweep --config benchmarks/sweeps/mujoco_budget.yaml      # results/mujoco/halfcheetah-m-d/...
#   domino report results/mujoco/halfcheetah-m-d
description: MuJoCo learning vs budget, vanilla, HalfCheetah-m-d, preset paper-model variants, seed 0
envs: [halfcheetah-m-d]
methods: [oracle, random]
variants:
  - {name: vanilla-full, method: vanilla, set: {model.max_batches_per_epoch: 0, iterations: 10}}
  - {name: vanilla-full-f1, method: vanilla, set: {model.max_batches_per_epoch: 0, model.future: 1, iterations: 10}}
  - {name: vanilla-holdout, method: vanilla, set: {model.max_batches_per_epoch: 0, model.holdout_fraction: 0.1}}
seeds: 0
preset: paper-model
set: {}
out: results/mujoco
max_concurrent: 2
max_failures: 1
