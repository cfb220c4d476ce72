#!/usr/bin/env bash
# The walker comparison of docs/results.md (issues 2 and 3): every pretraining method, frozen, plus the
# policy-transfer, scratch and oracle baselines, transferred to `run`, 3 seeds each.
# Run it in an empty folder; it uses that folder's datasets/, checkpoints/ and runs.db.
#   bash scripts/walker_comparison.sh [ENV_STEPS] [PRETRAIN_STEPS] [PRED_STEPS]
# PRED_STEPS (default PRETRAIN_STEPS / 4) is the budget of pred-o and pred-r+o: one of their steps
# encodes 7 and decodes 6 frames per sample, about 30x the cost of a tarp-bc step.
# METHODS and BASELINES (environment variables, space-separated) choose a subset.
# Jobs run two at a time, one torch thread each (one per core); a job whose output file exists is
# skipped, so an interrupted comparison continues where it stopped when run again.
set -euo pipefail
STEPS=${1:-50000}
PRETRAIN=${2:-4000}
PRED=${3:-$((PRETRAIN / 4))}
METHODS=${METHODS:-"tarp-bc atc tarp-v tarp-v+bc tarp-cql tarp-bisim vae pred-o pred-r+o"}
BASELINES=${BASELINES:-"policy-transfer scratch oracle"}
export MUJOCO_GL=egl TARP=${TARP:-tarp}
LANES=${LANES:-2}
mkdir -p logs

run_job() {  # run_job OUTPUT COMMAND...: run COMMAND with stdout to OUTPUT unless OUTPUT exists
  local out=$1; shift
  [ -s "$out" ] && return 0
  echo "$(date +%T) start $out"
  if "$@" > "$out.partial" 2> "logs/$(basename "$out").log"; then
    mv "$out.partial" "$out"; echo "$(date +%T) done  $out"
  else
    echo "$(date +%T) FAILED $out (see logs/$(basename "$out").log)"; return 1
  fi
}
export -f run_job
lanes() { xargs -P "$LANES" -I{} bash -c '{}'; }  # one job per input line

$TARP collect --env dmc --tasks stand,walk,walk_back --episodes 20 --workers 2 --resume

# 1. Pretraining (policy-bc is the policy-transfer baseline's pretrained policy).
pretrain_steps() { case $1 in pred-o|pred-r+o) echo "$PRED" ;; *) echo "$PRETRAIN" ;; esac; }
{
  for m in $METHODS; do
    echo "run_job pretrain-$m.json $TARP pretrain --method $m --steps $(pretrain_steps "$m") --set threads=1 --json"
  done
  if [[ " $BASELINES " == *" policy-transfer "* ]]; then
    echo "run_job pretrain-policy-bc.json $TARP pretrain --method policy-bc --steps $PRETRAIN --set threads=1 --json"
  fi
} | lanes || echo "some pretraining failed; their transfers will fail too"

run_id() { python3 -c "import json, sys; print(json.load(open(sys.argv[1]))['run_id'])" "$1"; }

# 2. Transfer, one job per (representation, seed); the slow ones (encoder trained by RL) first.
transfer() {  # transfer NAME ENCODER SEED
  echo "run_job transfer-$1-$3.json $TARP transfer --env dmc --task run --steps $STEPS --threads 1 --encoder $2 --seeds $3 --json"
}
{
  for seed in 0 1 2; do
    for b in $BASELINES; do
      case $b in
        policy-transfer) transfer policy-transfer "policy-transfer:$(run_id pretrain-policy-bc.json)" $seed ;;
        scratch) transfer scratch scratch $seed ;;
      esac
    done
  done
  for seed in 0 1 2; do
    for m in $METHODS; do transfer "$m" "$(run_id "pretrain-$m.json")" $seed; done
    if [[ " $BASELINES " == *" oracle "* ]]; then transfer oracle oracle $seed; fi
  done
} | lanes || echo "some transfers failed (see logs/)"

$TARP report --plot transfer --suite dmc --task run --format markdown
