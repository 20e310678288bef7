#!/usr/bin/env bash
# The contexts issue's offline table (target 1), one command: every model method trained by `domino modelbench`
# on the same fixed random-action train-split data with the same budget (preset fast's sizes, lr 1e-3,
# 50 epochs), scored on the test corners and held-out train settings; plus DOMINO with the HSIC cross term.
#   bash benchmarks/offline_contexts.sh                        # both envs, seeds 0-4
#   SEEDS=0-2 ENVS=pendulum-m-l bash benchmarks/offline_contexts.sh
#   METHODS=vanilla,cadm,tmcl,mino,domino,oracle-context ...   # every model method (default: the four below)
# Writes runs/modelbench/<env>-s<SEEDS>/ and .../<env>-hsic-s<SEEDS>/ (modelbench.{md,json,png} + jobs/, so a
# killed or extended run trains only what is missing) and copies modelbench.md and .png into docs/modelbench/.
# Time on the 2-core CPU, one process: Pendulum 1-3 min per (method, seed) (22 min for the 20 of the default),
# HalfCheetah 1-2 min on a free core (53 min for the 20, 16 min for the hsic row, other jobs on the other core;
# 7.3 min each in an earlier session with two sweeps beside it). Results already in runs/modelbench/<name>/jobs/ are reused (code changes: pass --fresh
# through MODELBENCH_ARGS=--fresh).
set -euo pipefail
cd "$(dirname "$0")/.."
DOMINO=${DOMINO:-.venv/bin/domino}
SEEDS=${SEEDS:-0-4}
ENVS=${ENVS:-pendulum-m-l halfcheetah-m-d}
METHODS=${METHODS:-vanilla,tmcl,domino,oracle-context}
BUDGET=(--set model.lr=1e-3 --set model.epochs=50)
bench() {  # NAME, modelbench arguments...
  local name=$1; shift
  # shellcheck disable=SC2086  # MODELBENCH_ARGS: extra flags, word-split on purpose
  "$DOMINO" modelbench "$@" --seeds "$SEEDS" "${BUDGET[@]}" --out "runs/modelbench/$name" ${JOBS:+--jobs "$JOBS"} \
    ${MODELBENCH_ARGS:-}
  mkdir -p "docs/modelbench/$name"
  cp "runs/modelbench/$name/modelbench.md" "runs/modelbench/$name/modelbench.png" "docs/modelbench/$name/"
}
for env in $ENVS; do
  bench "$env-s$SEEDS" --env "$env" --methods "$METHODS"
  bench "$env-hsic-s$SEEDS" --env "$env" --methods domino --set model.cross_mi=hsic
done
