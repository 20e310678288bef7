# The contexts issue's HalfCheetah-m-d loop table, as far as this 2-core machine allows: all five methods
# + the oracle and random rows, 3 seeds, preset `learn` (the Pendulum / CartPole tables' preset,
# benchmarks/sweeps/contexts_loop.yaml), one trial at a time (a learned run 6-8 min on one core).
#   domino sweep --config benchmarks/sweeps/contexts_halfcheetah.yaml   # runs/contexts/halfcheetah-m-d/...
#   domino report runs/contexts/halfcheetah-m-d --out docs/learning_contexts/halfcheetah
description: Contexts loop table, preset learn, 3 seeds, HalfCheetah-m-d (all five methods)
envs: [halfcheetah-m-d]
methods: [oracle, random, vanilla, domino, tmcl, mino, cadm]
seeds: 0-2
preset: learn
set: {}
out: runs/contexts
max_failures: 2
