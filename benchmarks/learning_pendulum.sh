#!/usr/bin/env bash
# The README's learning experiment: Pendulum-m-l, DOMINO vs T-MCL vs vanilla, 3 seeds, preset `fast`,
# two runs at a time (one torch thread each). Resumable: re-running continues unfinished runs.
set -euo pipefail
OUT=${OUT:-runs/learning}
DOMINO=${DOMINO:-.venv/bin/domino}
for seed in 0 1 2; do for method in domino tmcl vanilla; do
  echo "$method $seed"
done; done | xargs -P "${JOBS:-2}" -n 2 sh -c \
  'OMP_NUM_THREADS=1 '"$DOMINO"' train --env pendulum-m-l --method "$0" --preset fast --seed "$1" --no-progress --out '"$OUT"'/pendulum-m-l/"$0"-fast-s"$1" > '"$OUT"'/log-"$0"-s"$1".txt 2>&1'
echo "done: $OUT"
