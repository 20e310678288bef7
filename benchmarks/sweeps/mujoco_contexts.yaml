# The contexts ranked where the paper tests them: every method at preset `mujoco` (paper-model with full
# epochs, the MuJoCo preset chosen by the learning-vs-budget table, docs/results/learning-mujoco.md) on
# HalfCheetah-m-d and Hopper-m-d, 3 seeds. A trial whose run was made under another name with the same config
# is that run (domino.config.same_run): the budget table's Hopper-m-d `vanilla-full` runs (paper-model + full
# epochs = `mujoco`) and the oracle and random rows made at `paper-model` (3 seeds; no model: the same agent)
# count as finished here; the report shows those variant runs as `vanilla` at `mujoco`.
# A learned run (10k env steps) is 45-67 min on Hopper-m-d, 40-55 min on HalfCheetah-m-d (eval.every 5), on one
# shared core of this 2-core CPU; an oracle row 5-18 min: 54 trials do not fit one session; rerunning the sweep
# skips the finished ones (their config.yaml + metrics.jsonl committed under results/mujoco) and resumes
# unfinished ones from their checkpoints when the machine still has them.
# eval.every 5: only the last of the 5 iterations is evaluated (the tables score the last; evaluating every
# iteration is about a third of a run's wall here); the training is the same, so runs finished with every
# iteration evaluated count as finished (domino.config.run_identity). The learning curves are the budget table's.
#   domino sweep --config benchmarks/sweeps/mujoco_contexts.yaml
#   domino report results --out docs/results/mujoco   (results/, not results/mujoco: the peer rows are in results/peer)
description: Contexts on MuJoCo, preset mujoco, 3 seeds, HalfCheetah-m-d and Hopper-m-d (every method)
envs: [halfcheetah-m-d, hopper-m-d]
methods: [oracle, random, vanilla, tmcl, domino, cadm, mino, ria, oracle-context]
seeds: 0-2
preset: mujoco
set: {eval.every: 5}
out: results/mujoco
max_concurrent: 2
max_failures: 1
