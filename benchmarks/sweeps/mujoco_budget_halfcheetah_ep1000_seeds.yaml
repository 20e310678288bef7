# Seeds 1-2 of the 1,000-step-episode cell (vanilla-ep1000 of mujoco_budget.yaml): seed 0 reached train-split 0.39
# at 10k env steps against 0.24 with 200-step episodes (0.26 on seed 1). Does the lead hold over seeds? The same
# 2 x 1,000 steps per iteration, model updates and 200-step evaluation (only the last iteration evaluated).
#   domino sweep --config benchmarks/sweeps/mujoco_budget_halfcheetah_ep1000_seeds.yaml   # results/mujoco/halfcheetah-m-d/...
description: HalfCheetah-m-d with 1,000-step episodes, preset paper-model + full epochs, seeds 1-2
envs: [halfcheetah-m-d]
methods: []
variants:
  - {name: vanilla-ep1000, method: vanilla, set: {model.max_batches_per_epoch: 0, collect.episode_length: 1000,
                                                  collect.episodes: 2, collect.num_envs: 2}}
seeds: 1-2
preset: paper-model
set: {eval.every: 5}
out: results/mujoco
max_concurrent: 1
max_failures: 1
