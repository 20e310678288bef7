description: >
  The contexts issue's loop tables on this 2-core CPU (a run of 5 iterations, 50 episodes, about 10
  minutes). Cuts against paper: 5 iterations (paper 10) of the appendix's 10 episodes (50 episodes, as
  `fast`), a 4 x 64 SiLU world model (4 x 200), the release's lr 1e-3 (appendix 1e-4; at 1e-4 no method
  learned its train dynamics in the loop), 50 epochs capped at 6 batches each (at most 300 Adam steps per
  iteration), and the budget curve's planner: iCEM 64 x 15 x 3, 8 elites, noise beta 0.25, 5 particles
  (2,355 model evaluations per env step against the paper CEM's 30,000; oracle normalised 1.12 / 0.93 /
  0.95 on Pendulum / CartPole / HalfCheetah, fast CEM 0.70 / 0.94 / 0.91). Evaluation on the 2^n
  low/high corners of the test split, 1 episode each, plus 4 train-split episodes.
iterations: 5
collect:
  episodes: 10
  num_envs: 10
planner:
  kind: icem
  population: 64
  horizon: 15
  iterations: 3
  elites: 8
  noise_beta: 0.25
  particles: 5
model:
  hidden_size: 64
  lr: 0.001
  epochs: 50
  max_batches_per_epoch: 6
eval:
  settings: corners
  train_episodes: 4
