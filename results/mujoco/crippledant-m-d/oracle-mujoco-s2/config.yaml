env: domino/CrippledAnt-m-d-v0
method: oracle
preset: mujoco
seed: 2
iterations: 1
torch_threads: 1
device: cpu
collect:
  episodes: 10
  episode_length: 200
  num_envs: 10
  random_first_iteration: true
planner:
  population: 64
  horizon: 15
  iterations: 3
  elites: 8
  alpha: 0.1
  init_var: 0.25
  kind: icem
  noise_beta: 0.25
  population_decay: 1.25
  keep_elites: 0.3
  execute: auto
  particles: 5
  propagation: ts_inf
  head_selection: adaptive
  adapt_window: 10
  precision: fp32
  compile: false
eval:
  episodes_per_setting: 1
  episode_length: 200
  train_episodes: 4
  settings: corners
model: {}
