# The PPO experiment of docs/ppo.md (Algorithm 2) as a sweep: Pendulum-m-l, PPO preset `fast` (200k env steps), 3 PPO
# seeds, plain PPO and PPO on the frozen encoders of T-MCL, DOMINO and the privileged oracle-context, with the
# oracle and random rows (model-based preset `fast`: the same evaluation protocol, 4 test corners x 200-step
# episodes) that `domino report` normalises the PPO rows by.
#
# Method `ppo+M` reads the encoder of the run directory <encoder_root>/<env>/M-<encoder_preset>-s<encoder_seed>
# (defaults: `out`, `preset`, the PPO trial's seed). Here every PPO seed uses the seed-0 encoders, one `fast`
# run per method cut to 4 iterations, as in docs/ppo.md; train them first (or list tmcl, domino, oracle-context
# in `methods`, with `--set iterations=4`: the sweep then trains them for every seed and runs the ppo+M trials
# after them):
#   domino sweep --envs pendulum-m-l --methods tmcl,domino,oracle-context --seeds 0 --preset fast \
#     --set iterations=4 --out runs/ppo
#   domino sweep --config benchmarks/sweeps/ppo_pendulum.yaml --report   # runs/ppo/pendulum-m-l/ppo[+M]-fast-s<seed>/
# `set` / `--set` apply to the model-based and reference trials, `ppo_set` / `--ppo-set` to the PPO trials.
description: Pendulum-m-l PPO (preset fast, 3 seeds) plain and on frozen tmcl/domino/oracle-context encoders, with oracle and random rows
envs: [pendulum-m-l]
methods: [ppo, ppo+tmcl, ppo+domino, ppo+oracle-context, oracle, random]
seeds: 0-2
preset: fast             # the oracle / random rows and the encoder runs' preset
ppo_preset: fast         # paper, fast or smoke (src/domino/presets/ppo/)
ppo_set: {}              # e.g. {total_steps: 100000} or ["objective=adaptive_kl"]
encoder_seed: 0          # every PPO seed reads the seed-0 encoders
set: {}
out: runs/ppo
max_failures: 2
