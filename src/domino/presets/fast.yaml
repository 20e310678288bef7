description: >
  For quick CPU iteration (and the README's learning experiment). Cuts against paper: 5 episodes per
  iteration (paper 10), a 4 x 64 SiLU world model (paper 4 x 200), CEM population 64 (200), horizon 15
  (30), 3 CEM iterations (5), 8 elites (50), 5 particles = 1 per member (20), 20 epochs per iteration
  (50); evaluation on the 2^n low/high corner settings of the test split with 1 episode each, plus 2
  train-split episodes. Everything else (losses, encoder, heads, lr, batch, windows) as in paper.
collect:
  episodes: 5
  num_envs: 5
planner:
  population: 64
  horizon: 15
  iterations: 3
  elites: 8
  particles: 5
model:
  hidden_size: 64
  epochs: 20
eval:
  settings: corners
  train_episodes: 2
