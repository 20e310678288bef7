description: >
  A complete run of every phase in seconds, for tests and quick checks: 2 iterations of 2 short episodes,
  a tiny model (ensemble 2 of 4x32, encoder 3x32), a tiny planner and 2 epochs. Not for results.
iterations: 2
collect:
  episodes: 2
  episode_length: 25
  num_envs: 2
planner:
  population: 16
  horizon: 5
  iterations: 2
  elites: 4
  particles: 2
  adapt_window: 5
model:
  ensemble_size: 2
  hidden_size: 32
  encoder_hidden: [32, 32, 32]
  epochs: 2
  batch_size: 32
eval:
  episodes_per_setting: 1
  episode_length: 20
  train_episodes: 1
  settings: corners
