#!/usr/bin/env bash
# Behaviour-policy training for the built-in datasets (issue 4), one env at a time on one core.
# Resumable: rerunning continues every env from its checkpoint (~/.cache/ocean-bench/behaviour/<env>/);
# an env already at its budget returns at once. Budgets: hopper HOPPER_STEPS (default 220000, where
# its run was ended once its best snapshots scored ~100), the others STEPS (default 1000000).
# Usage (from the repository root, with the project's venv active):
#   nohup scripts/train_behaviour_all.sh > behaviour_logs/run_all.log 2>&1 &
set -u
STEPS=${STEPS:-1000000}
LOGS=${LOGS:-behaviour_logs}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
cd "$(dirname "$0")/.."
mkdir -p "$LOGS"
HOPPER_STEPS=${HOPPER_STEPS:-220000}
for env in hopper walker2d halfcheetah; do
  steps=$STEPS
  [ "$env" = hopper ] && steps=$HOPPER_STEPS
  echo "$(date -Is) start $env (steps $steps)"
  ocean-bench data train-behaviour "$env" --steps "$steps" --threads 1 --export >> "$LOGS/$env.log" 2>&1
  echo "$(date -Is) end $env rc=$?"
done
