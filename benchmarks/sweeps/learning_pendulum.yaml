# The earlier learning experiment (docs/results/earlier-runs.md): Pendulum-m-l, DOMINO vs T-MCL vs vanilla, 3 seeds, preset `fast`,
# with the oracle (CEM on the true dynamics at the same planner budget) and random reference rows.
#   domino sweep --config benchmarks/sweeps/learning_pendulum.yaml          # runs/learning/pendulum-m-l/<method>-fast-s<seed>/
#   domino report runs/learning                                             # results.md + curves
# As many runs at a time as the cores allow (one torch thread each); rerunning skips finished runs and
# resumes unfinished ones from their checkpoints. Command-line options override these values.
description: Pendulum-m-l learning curves, preset fast, 3 seeds, with oracle and random rows
envs: [pendulum-m-l]
methods: [domino, tmcl, vanilla, oracle, random]
seeds: 0-2
preset: fast
set: {}            # e.g. {planner.horizon: 20} or ["planner.horizon=20"]
out: runs/learning
max_failures: 2
