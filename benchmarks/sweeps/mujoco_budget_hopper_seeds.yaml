# Seeds 1-2 of the Hopper-m-d cell of mujoco_budget_hopper.yaml (the plain ensemble at preset `paper-model` with
# full epochs = preset `mujoco`, 10k env steps), normalised by that config's seed-0 oracle and random rows.
#   domino sweep --config benchmarks/sweeps/mujoco_budget_hopper_seeds.yaml   # results/mujoco/hopper-m-d/...
description: MuJoCo learning vs budget, vanilla, Hopper-m-d, preset paper-model with full epochs, seeds 1-2
envs: [hopper-m-d]
methods: []
variants:
  - {name: vanilla-full, method: vanilla, set: {model.max_batches_per_epoch: 0}}
seeds: 1-2
preset: paper-model
set: {}
out: results/mujoco
max_concurrent: 1
max_failures: 1
