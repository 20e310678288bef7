name: vanilla-ep1000
method: vanilla
set:
  collect.episode_length: 1000
  collect.episodes: 2
  collect.num_envs: 2
  model.max_batches_per_epoch: 0
