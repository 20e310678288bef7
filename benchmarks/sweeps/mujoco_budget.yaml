# The MuJoCo issue's learning-vs-budget table, plain ensemble (vanilla) on HalfCheetah-m-d, seed 0 first:
# preset `paper-model` (4 x 200 model, iCEM 64 x 15 x 3, 5 particles) with every epoch a full pass
# (`model.max_batches_per_epoch: 0`) at 10 iterations = 20k env steps (its first 5 iterations are the
# 10k-step cell: same seeds), the same with one-step windows (`model.future: 1`: 5x less compute per
# gradient step, the same gradient steps), and mbrl-lib-style early stopping on held-out episodes, plus the
# oracle and random rows at the same planner budget; then the cells not run yet: iCEM at horizon 30,
# 1,000-step episodes (2 per iteration: the same 2,000 env steps), the `learn` preset's 4 x 64 model with full
# epochs. Small outputs are committed under results/ (docs/results/learning-mujoco.md).
#   domino sweep --config benchmarks/sweeps/mujoco_budget.yaml      # results/mujoco/halfcheetah-m-d/...
#   domino report results/mujoco/halfcheetah-m-d
description: MuJoCo learning vs budget, vanilla, HalfCheetah-m-d, preset paper-model variants, seed 0
envs: [halfcheetah-m-d]
methods: [oracle, random]
variants:
  - {name: vanilla-full, method: vanilla, set: {model.max_batches_per_epoch: 0, iterations: 10}}
  - {name: vanilla-full-f1, method: vanilla, set: {model.max_batches_per_epoch: 0, model.future: 1, iterations: 10}}
  - {name: vanilla-holdout, method: vanilla, set: {model.max_batches_per_epoch: 0, model.holdout_fraction: 0.1}}
  - {name: vanilla-h30, method: vanilla, set: {model.max_batches_per_epoch: 0, planner.horizon: 30}}
  - {name: vanilla-ep1000, method: vanilla, set: {model.max_batches_per_epoch: 0, collect.episode_length: 1000,
                                                  collect.episodes: 2, collect.num_envs: 2}}
  - {name: vanilla-64, method: vanilla, set: {model.max_batches_per_epoch: 0, model.hidden_size: 64}}
seeds: 0
preset: paper-model
set: {}
out: results/mujoco
max_concurrent: 2
max_failures: 1
