description: >
  The paper's model sizes on this CPU: `learn` with the appendix's 4 x 200 SiLU world model (encoder 256-128-64,
  5 members, 3 heads: all paper defaults). Cuts against paper: 5 iterations (paper 10) of the appendix's 10
  episodes, the release's lr 1e-3, 50 epochs capped at 6 batches each (at most 300 Adam steps per iteration),
  iCEM 64 x 15 x 3, 8 elites, beta 0.25 with 5 particles = 1 per member (paper CEM 200 x 30 x 5, 20 particles);
  evaluation on the test corners + 4 train-split episodes. Its run time on this machine is in the README.
extends: learn
model:
  hidden_size: 200  # the appendix's 4 x 200 (learn: 4 x 64); every other value is learn's
