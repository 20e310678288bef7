description: >
  The MuJoCo half of the suite on this CPU: `paper-model` (the appendix's 4 x 200 SiLU world model, encoder
  256-128-64, 5 members, 3 heads; iCEM 64 x 15 x 3, 8 elites, beta 0.25, 5 particles; the release's lr 1e-3)
  with every one of the 50 epochs a full pass over the data (`model.max_batches_per_epoch: 0`, the appendix's and
  the releases' training; `paper-model` caps each epoch at 6 batches = 300 Adam steps per iteration, 2,000 at
  10k steps here). Why: with the cap the model is far from converged when it plans (its training loss still
  falls at epoch 50 with full passes) and no method learns HalfCheetah-m-d (0.03-0.08 of the oracle); with full
  passes the plain ensemble's train-split return rises over iterations on HalfCheetah-m-d and Hopper-m-d (see
  docs/results/learning-mujoco.md). 5 iterations of 10 x 200-step episodes = 10k env steps (paper 10
  iterations); evaluation on the test corners + 4 train-split episodes. Its training time grows with the data.
extends: paper-model
model:
  max_batches_per_epoch: 0
