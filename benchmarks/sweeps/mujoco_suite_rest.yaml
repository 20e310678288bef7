# The contexts issue's item 2: the other four MuJoCo envs of the suite (the ones the paper's main table has
# beside HalfCheetah and Hopper) at preset `mujoco`: vanilla, T-MCL, DOMINO, with their oracle (iCEM on the true
# dynamics at the same planner budget) and random rows, seed 0 first (--seeds 0-2 when the machine allows).
# Costs: the wall time of each finished run is in the generated report's cost table (docs/results/mujoco);
# measured on one core of the 2-core CPU here beside two other runs (10k env steps): CrippledHalfCheetah-m-d
# vanilla / T-MCL / DOMINO 36 / 46 / 42 min, its oracle 9 min; Ant-m-d 42 / 51 / 57 min, its oracle 25 min;
# CrippledAnt-m-d vanilla / T-MCL 40 / 83 min (T-MCL beside three runs), its oracle 27 min; SlimHumanoid-m-d vanilla
# / T-MCL / DOMINO 67 / 57 / 95 min (beside three runs), its oracle 34 min; `domino visualize` of a context run 10-20 min on top.
# eval.every 5: only the last of the 5 iterations is evaluated (the tables score the last; evaluating every
# iteration is about a third of a run's wall here); the training is the same, so runs finished with every
# iteration evaluated count as finished (domino.config.run_identity). The learning curves are the budget table's.
#   domino sweep --config benchmarks/sweeps/mujoco_suite_rest.yaml
# Seeds beyond this file's 0 (a trial already made is skipped: on the committed tree these find all 24 and all 9
# trials finished): the reference rows, and CrippledHalfCheetah-m-d's learned rows,
#   domino sweep --envs ant-m-d,slimhumanoid-m-d,crippledant-m-d,crippledhalfcheetah-m-d --methods oracle,random \
#     --seeds 0-2 --preset mujoco --set eval.every=5 --out results/mujoco
#   domino sweep --envs crippledhalfcheetah-m-d --methods vanilla,tmcl,domino --seeds 0-2 --preset mujoco \
#     --set eval.every=5 --out results/mujoco
#   domino report results/mujoco --out docs/results/mujoco
description: Contexts on the rest of the MuJoCo suite, preset mujoco, seed 0 (vanilla, tmcl, domino + oracle, random)
envs: [ant-m-d, slimhumanoid-m-d, crippledant-m-d, crippledhalfcheetah-m-d]
methods: [oracle, random, vanilla, tmcl, domino]
seeds: 0
preset: mujoco
set: {eval.every: 5}
out: results/mujoco
max_concurrent: 2
max_failures: 1
