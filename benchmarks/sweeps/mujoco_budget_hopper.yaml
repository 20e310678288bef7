# The MuJoCo issue's learning-vs-budget table on Hopper-m-d (after the HalfCheetah-m-d cells,
# mujoco_budget.yaml): the plain ensemble at preset `paper-model` with full epochs, 5 iterations = 10k env
# steps, beside the oracle and random rows at the same planner budget.
#   domino sweep --config benchmarks/sweeps/mujoco_budget_hopper.yaml   # results/mujoco/hopper-m-d/...
description: MuJoCo learning vs budget, vanilla, Hopper-m-d, preset paper-model with full epochs, seed 0
envs: [hopper-m-d]
methods: [oracle, random]
variants:
  - {name: vanilla-full, method: vanilla, set: {model.max_batches_per_epoch: 0}}
seeds: 0
preset: paper-model
set: {}
out: results/mujoco
max_concurrent: 2
max_failures: 1
