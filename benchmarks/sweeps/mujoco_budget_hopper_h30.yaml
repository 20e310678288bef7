# The horizon-30 cell on Hopper-m-d: iCEM 64 x 30 x 3 (the planner lever `domino evaluate --set
# planner.horizon=30` showed on the weak seed's trained model) with the plain ensemble at preset `paper-model`
# + full epochs, beside its own oracle and random rows (another planner budget: their own directory tree).
#   domino sweep --config benchmarks/sweeps/mujoco_budget_hopper_h30.yaml   # results/mujoco/h30/hopper-m-d/...
description: Hopper-m-d at iCEM horizon 30, preset paper-model + full epochs, seed 0, with oracle and random rows
envs: [hopper-m-d]
methods: [oracle, random]
variants:
  - {name: vanilla-h30, method: vanilla, set: {model.max_batches_per_epoch: 0}}
seeds: 0
preset: paper-model
set: {planner.horizon: 30}
out: results/mujoco/h30
max_concurrent: 1
max_failures: 1
