# Appendix E.3, the sensitivity to N: DOMINO with N = 1, 2, 3, 4 disentangled contexts on CrippledAnt-m-d
# (3 confounders: mass, damping, crippled leg; N = 3 is the default) beside T-MCL, with the oracle (CEM on the
# true dynamics at the same planner budget) and random rows that normalise the scores.
#   domino sweep --config benchmarks/sweeps/n_sensitivity.yaml --report   # runs/n_sensitivity/crippledant-m-d/...
# Each variant is a method with extra overrides: its own run directories (<variant>-<preset>-s<seed>) and its
# own row in `domino report` (the name is stored in RUN_DIR/variant.yaml). `--methods` on the command line
# replaces `methods` and `variants` alike; `set` and `--set` apply to every trial, and a variant's own `set`
# wins over both (N stays what the variant says).
#
# preset fast on CrippledAnt is ~hours per trial on a 2-core CPU. The tiny budget docs/instruments.md mentions
# (2-core CPU, ~10 min for the whole sweep; a smoke test of the pipeline, not a result):
#   domino sweep --config benchmarks/sweeps/n_sensitivity.yaml --seeds 0-2 --out runs/n_sensitivity_tiny \
#     --set iterations=3 --set collect.episodes=2 --set collect.num_envs=2 --set collect.episode_length=50 \
#     --set eval.episode_length=50 --set eval.train_episodes=1 --set planner.population=32 \
#     --set planner.horizon=10 --set planner.iterations=2 --set planner.elites=4 --set model.epochs=5 --report
description: CrippledAnt-m-d, DOMINO N = 1..4 vs T-MCL (appendix E.3), preset fast, 3 seeds, oracle and random rows
envs: [crippledant-m-d]
methods: [tmcl, oracle, random]
variants:
  - {name: domino-N1, method: domino, set: {model.num_contexts: 1}}
  - {name: domino-N2, method: domino, set: {model.num_contexts: 2}}
  - {name: domino-N3, method: domino, set: {model.num_contexts: 3}}
  - {name: domino-N4, method: domino, set: {model.num_contexts: 4}}
seeds: 0-2
preset: fast
set: {}
out: runs/n_sensitivity
max_failures: 2
