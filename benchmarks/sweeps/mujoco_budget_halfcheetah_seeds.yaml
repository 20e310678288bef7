# Seeds 1-2 of the HalfCheetah-m-d full-epoch cell of mujoco_budget.yaml (preset `paper-model` with full epochs =
# preset `mujoco`, 10 iterations = 20k env steps), normalised by that config's seed-0 oracle and random rows.
# About 3 h per run on one core of the 2-core CPU here: a run spans sessions, resumed from its checkpoint.
#   domino sweep --config benchmarks/sweeps/mujoco_budget_halfcheetah_seeds.yaml   # results/mujoco/halfcheetah-m-d/...
description: MuJoCo learning vs budget, vanilla, HalfCheetah-m-d, preset paper-model with full epochs, seeds 1-2
envs: [halfcheetah-m-d]
methods: []
variants:
  - {name: vanilla-full, method: vanilla, set: {model.max_batches_per_epoch: 0, iterations: 10}}
seeds: 1-2
preset: paper-model
set: {}
out: results/mujoco
max_concurrent: 1
max_failures: 1
