description: >
  The README's demo (Pendulum-m-l, about five minutes per method on one CPU core): 6 iterations of
  4 episodes, a smaller planner (population 64, horizon 15, 3 CEM iterations, 8 elites, 5 particles)
  and 15 epochs per iteration; evaluation on every test setting (16 for Pendulum) with 1 episode each.
iterations: 6
collect:
  episodes: 4
  num_envs: 4
planner:
  population: 64
  horizon: 15
  iterations: 3
  elites: 8
  particles: 5
model:
  epochs: 15
eval:
  train_episodes: 2
