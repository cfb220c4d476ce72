#!/usr/bin/env bash
# The small-scale walker comparison of docs/results.md (issue 2): tarp-bc, atc, scratch and oracle
# transferred to `run`, 3 seeds each. Run it in an empty folder; it uses that folder's runs.db.
# Two lanes of work run side by side, one per core.
#   bash scripts/walker_comparison.sh [ENV_STEPS] [PRETRAIN_STEPS]
set -euo pipefail
STEPS=${1:-50000}
PRETRAIN=${2:-4000}
export MUJOCO_GL=egl
TARP=${TARP:-tarp}
SEEDS=0,1,2
COMMON=(--env dmc --task run --steps "$STEPS" --seeds "$SEEDS" --threads 1)  # a later --seeds wins

$TARP collect --env dmc --tasks stand,walk,walk_back --episodes 20 --workers 2 --resume
$TARP pretrain --method tarp-bc --steps "$PRETRAIN" --set threads=1 --json > pretrain-tarp-bc.json &
$TARP pretrain --method atc --steps "$PRETRAIN" --set threads=1 --json > pretrain-atc.json &
wait
BC=$(python3 -c "import json; print(json.load(open('pretrain-tarp-bc.json'))['run_id'])")
ATC=$(python3 -c "import json; print(json.load(open('pretrain-atc.json'))['run_id'])")

# Scratch trains the encoder by RL (about 3x the cost of a frozen-encoder run): split it across lanes.
( $TARP transfer "${COMMON[@]}" --encoder scratch --seeds 0,1 --json > transfer-scratch-01.json
  $TARP transfer "${COMMON[@]}" --encoder oracle --json > transfer-oracle.json ) &
( $TARP transfer "${COMMON[@]}" --encoder "$BC" --json > transfer-tarp-bc.json
  $TARP transfer "${COMMON[@]}" --encoder "$ATC" --json > transfer-atc.json
  $TARP transfer "${COMMON[@]}" --encoder scratch --seeds 2 --json > transfer-scratch-2.json ) &
wait
$TARP report --plot transfer --suite dmc --task run --format markdown
