env: domino/Pendulum-m-l-v0
method: random
preset: smoke
seed: 5
iterations: 1
torch_threads: 1
device: cpu
collect:
  episodes: 2
  episode_length: 25
  num_envs: 2
  random_first_iteration: true
planner:
  population: 16
  horizon: 5
  iterations: 2
  elites: 4
  alpha: 0.1
  init_var: 0.25
  kind: cem
  noise_beta: 2.0
  population_decay: 1.25
  keep_elites: 0.3
  execute: auto
  particles: 2
  propagation: ts_inf
  head_selection: adaptive
  adapt_window: 5
  precision: fp32
  compile: false
eval:
  episodes_per_setting: 1
  episode_length: 20
  train_episodes: 1
  settings: corners
model: {}
