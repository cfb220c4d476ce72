#!/usr/bin/env bash
# One suite's comparison for docs/results.md: pretraining methods (frozen encoders) and baselines
# transferred to the suite's target tasks, several seeds each.
# Run it in an empty folder; it uses that folder's datasets/, checkpoints/ and runs.db.
#   SUITE=driving bash scripts/comparison.sh [ENV_STEPS] [PRETRAIN_STEPS] [PRED_STEPS]
# Environment variables (space-separated lists):
#   SUITE (dmc), TARGETS (the suite's first target task), SEEDS ("0 1"), EPISODES per pretraining task
#   (20), COLLECT_TASKS (pretrain), METHODS, BASELINES, TRANSFER_SET (extra --set key=value for transfers),
#   LANES (2: jobs at a time, one torch thread each, one per core).
# PRED_STEPS (default PRETRAIN_STEPS / 4) is the budget of pred-o and pred-r+o: one of their steps
# encodes 7 and decodes 6 frames per sample, about 30x the cost of a tarp-bc step.
# Each job writes one JSON file; a job whose file exists, or that another copy of this script has
# claimed (a <file>.claim folder), is skipped, so an interrupted comparison continues where it stopped
# when run again (delete the .claim folders of jobs that were killed), and two copies can share the work.
# A transfer job waits for the pretraining run it needs.
set -euo pipefail
STEPS=${1:-50000}
PRETRAIN=${2:-4000}
PRED=${3:-$((PRETRAIN / 4))}
export SUITE=${SUITE:-dmc} TRANSFER_SET=${TRANSFER_SET:-} MUJOCO_GL=egl TARP=${TARP:-tarp} STEPS
METHODS=${METHODS:-"tarp-bc atc tarp-v tarp-v+bc tarp-cql tarp-bisim vae pred-r+o pred-o"}
BASELINES=${BASELINES:-"policy-transfer scratch oracle"}
SEEDS=${SEEDS:-"0 1"}
LANES=${LANES:-2}
TARGETS=${TARGETS:-$(python3 -c "from tarp_core.envs import get_suite; print(get_suite('$SUITE').target_tasks[0])")}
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
transfer_from() {  # transfer_from ENCODER TASK SEED, ENCODER may name a pretrain JSON as @file
  local encoder=$1 overrides=()
  case $encoder in
    @*) encoder=$(run_id "${encoder#@}") ;;
    policy-transfer@*) encoder="policy-transfer:$(run_id "${encoder#policy-transfer@}")" ;;
  esac
  for kv in $TRANSFER_SET; do overrides+=(--set "$kv"); done
  $TARP transfer --env "$SUITE" --task "$2" --steps "$STEPS" --threads 1 --encoder "$encoder" --seeds "$3" \
    "${overrides[@]}" --json
}
export -f run_job run_id transfer_from
lanes() { xargs -P "$LANES" -I{} bash -c '{}'; }  # one job per input line

$TARP collect --env "$SUITE" --tasks "${COLLECT_TASKS:-pretrain}" --episodes "${EPISODES:-20}" --workers 2 --resume

# 1. Pretraining (policy-bc is the policy-transfer baseline's pretrained policy).
pretrain_steps() { case $1 in pred-o|pred-r+o) echo "$PRED" ;; *) echo "$PRETRAIN" ;; esac; }
{
  if [[ " $BASELINES " == *" policy-transfer "* ]]; then
    echo "run_job pretrain-policy-bc.json $TARP pretrain --env $SUITE --method policy-bc --steps $PRETRAIN --set threads=1 --json"
  fi
  for m in $METHODS; do
    echo "run_job pretrain-$m.json $TARP pretrain --env $SUITE --method $m --steps $(pretrain_steps "$m") --set threads=1 --json"
  done
} | lanes || echo "some pretraining failed (see logs/)"

# 2. Transfer, one job per (representation, task, seed): the slow ones (encoder trained by RL) first.
{
  for task in $TARGETS; do
    for seed in $SEEDS; do
      for b in $BASELINES; do
        case $b in
          policy-transfer) echo "run_job transfer-policy-transfer-$task-$seed.json transfer_from policy-transfer@pretrain-policy-bc.json $task $seed" ;;
          scratch) echo "run_job transfer-scratch-$task-$seed.json transfer_from scratch $task $seed" ;;
        esac
      done
    done
  done
  for task in $TARGETS; do
    for seed in $SEEDS; do
      for m in $METHODS; do echo "run_job transfer-$m-$task-$seed.json transfer_from @pretrain-$m.json $task $seed"; done
      if [[ " $BASELINES " == *" oracle "* ]]; then
        echo "run_job transfer-oracle-$task-$seed.json transfer_from oracle $task $seed"
      fi
    done
  done
} | lanes || echo "some transfers failed (see logs/)"

for task in $TARGETS; do $TARP report --plot transfer --suite "$SUITE" --task "$task" --format markdown; done
if [ "$(wc -w <<< "$TARGETS")" -gt 1 ]; then $TARP report --suite "$SUITE" --format markdown; fi
