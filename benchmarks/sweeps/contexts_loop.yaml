# The contexts issue's loop tables: Pendulum-m-l and CartPoleSwingUp-f-l, the five methods + oracle and
# random rows, 3 seeds, preset `learn` (see its description: `domino train --help` / docs/presets.md).
#   domino sweep --config benchmarks/sweeps/contexts_loop.yaml     # runs/contexts/<env>/<method>-learn-s<seed>/
#   domino report runs/contexts                                    # results.md + curves
description: Contexts loop tables, preset learn, 3 seeds, Pendulum-m-l and CartPoleSwingUp-f-l
envs: [pendulum-m-l, cartpoleswingup-f-l]
methods: [oracle, random, domino, tmcl, vanilla, mino, cadm]
seeds: 0-2
preset: learn
set: {}
out: runs/contexts
max_failures: 2
