description: >
  The README's demo since issue 23 (`domino demo`'s default): the best measured small-budget configuration,
  preset `learn` (the release's lr 1e-3, 4 x 64 SiLU world model, 50 epochs capped at 6 batches, iCEM 64 x 15 x 3,
  8 elites, beta 0.25, 5 particles; test corners + 4 train-split episodes), cut from 5 to 4 iterations of 10
  episodes (40 episodes) to shorten the demo (measured: each of its 2 processes used 4.3-4.5 min of CPU; wall
  33 min 42 s on this 2-core machine while 3-8 other CPU-bound processes ran, about 5 min expected on 2 free cores). In the
  3-seed `learn` measurement (docs/results/learning-pendulum-cartpole.md) the 4th iteration's Pendulum test return
  was DOMINO -812 +- 14, T-MCL -764 +- 91 against -748 / -754 after the 5th. The old `demo` preset (CEM, 10 x 4
  episodes, 15 epochs) stays for its numbers: `domino demo --preset demo`.
extends: learn
iterations: 4  # learn: 5; every other value is learn's
