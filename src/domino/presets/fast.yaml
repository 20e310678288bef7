description: >
  For quick CPU iteration. Cuts against paper: 5 episodes per iteration, CEM population 100, horizon 15,
  3 CEM iterations, 20 elites, 5 particles (1 per member), 20 epochs, evaluation on the corner settings
  only with 1 episode each and 2 train-split episodes. Model sizes and losses as in paper.
collect:
  episodes: 5
  num_envs: 5
planner:
  population: 100
  horizon: 15
  iterations: 3
  elites: 20
  particles: 5
model:
  epochs: 20
eval:
  settings: corners
  train_episodes: 2
