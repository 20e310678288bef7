kind: peer
library: mbrl
version: 0.2.0
env: domino/HalfCheetah-m-d-v0
method: pets-mbrl
seed: 2
iterations: 5
torch_threads: 1
collect:
  episodes: 10
  episode_length: 200
  random_first_iteration: true
planner:
  optimizer: mbrl.planning.CEMOptimizer
  population: 100
  horizon: 15
  iterations: 5
  elite_ratio: 0.16
  elites: 16
  alpha: 0.12
  particles: 5
  clipped_normal: false
  return_mean_elites: true
  replan_freq: 1
model:
  class: mbrl.models.GaussianMLP
  ensemble_size: 7
  num_elites: 5
  num_layers: 4
  hid_size: 200
  activation: torch.nn.SiLU
  propagation_method: random_model
  obs_process_fn: mbrl.env.pets_halfcheetah.HalfCheetahEnv.preprocess_fn
  no_delta_list:
  - 0
  lr: 0.00028
  weight_decay: 0.0001
  batch_size: 32
  epochs: 12
  patience: 12
  validation_ratio: 0.0
eval:
  settings: corners
  train_episodes: 4
  episode_length: 200
  every: 5
