# Seeds 1-2 of the horizon-30 cell (mujoco_budget_hopper_h30.yaml): does iCEM 64 x 30 x 3 rescue the weak seed
# (seed 1: train-split 0.29 at horizon 15; its final model re-planned at horizon 30 scored 350 vs 201), and does
# the 3-seed train-split mean reach the issue's 0.8? Normalised by the h30 tree's seed-0 oracle and random rows.
# Answered by seed 1 (train-split return 139 at 10k, below random): seeds 0-1 are at 0.30 and no seed 2 can
# lift the mean to 0.8, so seed 2 was not run (`--seeds 1` ran seed 1 alone).
#   domino sweep --config benchmarks/sweeps/mujoco_budget_hopper_h30_seeds.yaml   # results/mujoco/h30/hopper-m-d/...
description: Hopper-m-d at iCEM horizon 30, preset paper-model + full epochs, seeds 1-2
envs: [hopper-m-d]
methods: []
variants:
  - {name: vanilla-h30, method: vanilla, set: {model.max_batches_per_epoch: 0}}
seeds: 1-2
preset: paper-model
set: {planner.horizon: 30}
out: results/mujoco/h30
max_concurrent: 1
max_failures: 1
