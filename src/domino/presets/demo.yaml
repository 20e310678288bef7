description: >
  The README's demo (Pendulum-m-l, about six minutes for both methods on 2 CPU cores): 10 iterations of
  4 episodes, a smaller world model (4 x 64 SiLU instead of 4 x 200) and planner (population 64,
  horizon 15, 3 CEM iterations, 8 elites, 5 particles), 15 epochs per iteration; evaluation on the
  4 low/high corner settings of the test split with 1 episode each and 2 train-split episodes.
iterations: 10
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
  hidden_size: 64
  epochs: 15
eval:
  settings: corners
  train_episodes: 2
