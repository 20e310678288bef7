description: >
  The appendix's values (D.1, D.3, D.4): 10 iterations, 10 episodes of 200 steps, 50 epochs, Adam lr 1e-4,
  batch 256, 3 heads, CEM 200 candidates x horizon 30; where the appendix is silent, the release's values
  (ensemble 5, 5 CEM iterations, 50 elites, alpha 0.1, 20 particles). These are the code defaults.
