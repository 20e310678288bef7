# The contexts ranked where the paper tests them: every method at preset `mujoco` (paper-model with full
# epochs, the MuJoCo preset chosen by the learning-vs-budget table, docs/results/learning-mujoco.md) on
# HalfCheetah-m-d and Hopper-m-d, 3 seeds. The oracle and random rows at this planner budget and evaluation
# protocol are the budget table's (results/mujoco/<env>/{oracle,random}-paper-model-s0: `domino report` groups
# rows by planner budget, and `mujoco` plans exactly as `paper-model`), so they are not rerun here.
# A learned run is 35-60 min on one core of this 2-core CPU (HalfCheetah, 10k env steps): 42 trials do not fit
# one session; rerunning the sweep skips the finished ones (their config.yaml + metrics.jsonl committed
# under results/mujoco) and resumes unfinished ones from their checkpoints when the machine still has them.
#   domino sweep --config benchmarks/sweeps/mujoco_contexts.yaml
#   domino report results/mujoco --out docs/results/mujoco
description: Contexts on MuJoCo, preset mujoco, 3 seeds, HalfCheetah-m-d and Hopper-m-d (every method)
envs: [halfcheetah-m-d, hopper-m-d]
methods: [vanilla, tmcl, domino, cadm, mino, ria, oracle-context]
seeds: 0-2
preset: mujoco
set: {}
out: results/mujoco
max_concurrent: 2
max_failures: 1
