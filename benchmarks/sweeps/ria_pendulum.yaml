# The RIA issue's loop result: RIA on Pendulum-m-l, preset `learn`, 3 seeds, into the same root as the
# contexts sweep so that `domino report runs/contexts` shows it beside DOMINO, T-MCL and the oracle/random rows.
#   domino sweep --config benchmarks/sweeps/contexts_loop.yaml && domino sweep --config benchmarks/sweeps/ria_pendulum.yaml
description: RIA loop result, Pendulum-m-l, preset learn, 3 seeds
envs: [pendulum-m-l]
methods: [ria]
seeds: 0-2
preset: learn
set: {}
out: runs/contexts
max_failures: 2
