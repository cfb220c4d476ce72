#!/usr/bin/env bash
# The walker comparison of docs/results.md (issues 2 and 3): every pretraining method, frozen, plus the
# policy-transfer, scratch and oracle baselines, transferred to `run`, 3 seeds each.
# Run it in an empty folder; it uses that folder's datasets/, checkpoints/ and runs.db.
#   bash scripts/walker_comparison.sh [ENV_STEPS] [PRETRAIN_STEPS] [PRED_STEPS]
# PRED_STEPS (default PRETRAIN_STEPS / 4) is the budget of pred-o and pred-r+o: one of their steps
# encodes 7 and decodes 6 frames per sample, about 30x the cost of a tarp-bc step.
# METHODS and BASELINES (environment variables, space-separated) choose a subset.
# Jobs run LANES (default 2) at a time, one torch thread each (one per core). Each job writes one
# JSON file; a job whose file exists, or that another copy of this script has claimed (a
# <file>.claim folder), is skipped, so an interrupted comparison continues where it stopped when
# run again (delete the .claim folders of jobs that were killed), and two copies can share the work.
# A transfer job waits for the pretraining run it needs.
set -euo pipefail
STEPS=${1:-50000}
PRETRAIN=${2:-4000}
PRED=${3:-$((PRETRAIN / 4))}
METHODS=${METHODS:-"tarp-bc atc tarp-v tarp-v+bc tarp-cql tarp-bisim vae pred-r+o pred-o"}
BASELINES=${BASELINES:-"policy-transfer scratch oracle"}
export MUJOCO_GL=egl TARP=${TARP:-tarp} STEPS
LANES=${LANES:-2}
mkdir -p logs

run_job() {  # run_job OUTPUT COMMAND...: run COMMAND with stdout to OUTPUT unless done or claimed
  local out=$1; shift
  [ -s "$out" ] && return 0
  mkdir "$out.claim" 2> /dev/null || return 0
  echo "$(date +%T) start $out"
  if "$@" > "$out.partial" 2> "logs/$(basename "$out").log"; then
    mv "$out.partial" "$out"; echo "$(date +%T) done  $out"
  else
    echo "$(date +%T) FAILED $out (see logs/$(basename "$out").log)"; rmdir "$out.claim"; return 1
  fi
}
run_id() {  # run_id PRETRAIN_JSON: wait until the pretraining job has written it, then print its run id
  until [ -s "$1" ]; do
    [ -d "$1.claim" ] || { echo "$1 is neither written nor being written" >&2; return 1; }
    sleep 20
  done
  python3 -c "import json, sys; print(json.load(open(sys.argv[1]))['run_id'])" "$1"
}
transfer_from() {  # transfer_from ENCODER SEED, ENCODER may name a pretrain JSON as @file
  local encoder=$1
  case $encoder in
    @*) encoder=$(run_id "${encoder#@}") ;;
    policy-transfer@*) encoder="policy-transfer:$(run_id "${encoder#policy-transfer@}")" ;;
  esac
  $TARP transfer --env dmc --task run --steps "$STEPS" --threads 1 --encoder "$encoder" --seeds "$2" --json
}
export -f run_job run_id transfer_from
lanes() { xargs -P "$LANES" -I{} bash -c '{}'; }  # one job per input line

$TARP collect --env dmc --tasks stand,walk,walk_back --episodes 20 --workers 2 --resume

# 1. Pretraining (policy-bc is the policy-transfer baseline's pretrained policy).
pretrain_steps() { case $1 in pred-o|pred-r+o) echo "$PRED" ;; *) echo "$PRETRAIN" ;; esac; }
{
  if [[ " $BASELINES " == *" policy-transfer "* ]]; then
    echo "run_job pretrain-policy-bc.json $TARP pretrain --method policy-bc --steps $PRETRAIN --set threads=1 --json"
  fi
  for m in $METHODS; do
    echo "run_job pretrain-$m.json $TARP pretrain --method $m --steps $(pretrain_steps "$m") --set threads=1 --json"
  done
} | lanes || echo "some pretraining failed (see logs/)"

# 2. Transfer, one job per (representation, seed): the slow ones (encoder trained by RL) first.
{
  for b in $BASELINES; do
    for seed in 0 1 2; do
      case $b in
        policy-transfer) echo "run_job transfer-policy-transfer-$seed.json transfer_from policy-transfer@pretrain-policy-bc.json $seed" ;;
        scratch) echo "run_job transfer-scratch-$seed.json transfer_from scratch $seed" ;;
      esac
    done
  done
  for m in $METHODS; do
    for seed in 0 1 2; do echo "run_job transfer-$m-$seed.json transfer_from @pretrain-$m.json $seed"; done
  done
  if [[ " $BASELINES " == *" oracle "* ]]; then
    for seed in 0 1 2; do echo "run_job transfer-oracle-$seed.json transfer_from oracle $seed"; done
  fi
} | lanes || echo "some transfers failed (see logs/)"

$TARP report --plot transfer --suite dmc --task run --format markdown
