# DOMINO with the dependence-aware cross term (model.cross_mi: hsic, log K * sum CKA(c_i, c_j)) in the loop, beside
# the contexts table's DOMINO (cross_mi: clamp) runs of the same seeds, root and preset (contexts_loop.yaml).
#   domino sweep --config benchmarks/sweeps/contexts_hsic.yaml     # runs/contexts/pendulum-m-l/domino-hsic-learn-s<seed>/
#   domino report runs/contexts/pendulum-m-l --out docs/learning_contexts/hsic
description: DOMINO cross_mi=hsic vs clamp, Pendulum-m-l, preset learn, 3 seeds
envs: [pendulum-m-l]
methods: []
variants:
  - {name: domino-hsic, method: domino, set: {model.cross_mi: hsic}}
seeds: 0-2
preset: learn
set: {}
out: runs/contexts
max_failures: 2
