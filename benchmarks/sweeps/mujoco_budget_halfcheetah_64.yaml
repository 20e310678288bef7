# The capacity cell (vanilla-64 of mujoco_budget.yaml) to 10k env steps, seed 0: `learn`'s 4 x 64 model at preset
# `paper-model`'s planner with full epochs (everything else as preset `mujoco`). Is the 4 x 200 model's learning
# on HalfCheetah-m-d capacity or the training it gets? Every iteration evaluated (the learning curve).
#   domino sweep --config benchmarks/sweeps/mujoco_budget_halfcheetah_64.yaml   # results/mujoco/halfcheetah-m-d/...
description: HalfCheetah-m-d, the 4 x 64 model, preset paper-model + full epochs, seed 0
envs: [halfcheetah-m-d]
methods: []
variants:
  - {name: vanilla-64, method: vanilla, set: {model.max_batches_per_epoch: 0, model.hidden_size: 64}}
seeds: 0
preset: paper-model
set: {}
out: results/mujoco
max_concurrent: 1
max_failures: 1
