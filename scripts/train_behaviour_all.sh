#!/usr/bin/env bash
# Behaviour-policy training for the built-in datasets (issue 4), one env at a time on one core.
# Resumable: rerunning continues every env from its checkpoint (~/.cache/ocean-bench/behaviour/<env>/);
# an env already at its budget returns at once. Budgets (HOPPER_STEPS, WALKER2D_STEPS, HALFCHEETAH_STEPS):
# the steps where the shipped runs were ended: hopper 220k and walker2d 600k, once their best snapshots
# scored ~100 normalized; halfcheetah 570k (83 normalized, gaining ~1 point per 20k steps by then).
# Usage (from the repository root, with the project's venv active):
#   nohup scripts/train_behaviour_all.sh > behaviour_logs/run_all.log 2>&1 &
set -u
LOGS=${LOGS:-behaviour_logs}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
cd "$(dirname "$0")/.."
mkdir -p "$LOGS"
HOPPER_STEPS=${HOPPER_STEPS:-220000}
WALKER2D_STEPS=${WALKER2D_STEPS:-600000}
HALFCHEETAH_STEPS=${HALFCHEETAH_STEPS:-570000}
for env in hopper walker2d halfcheetah; do
  case $env in
    hopper) steps=$HOPPER_STEPS ;;
    walker2d) steps=$WALKER2D_STEPS ;;
    halfcheetah) steps=$HALFCHEETAH_STEPS ;;
  esac
  echo "$(date -Is) start $env (steps $steps)"
  ocean-bench data train-behaviour "$env" --steps "$steps" --threads 1 --export >> "$LOGS/$env.log" 2>&1
  echo "$(date -Is) end $env rc=$?"
done
