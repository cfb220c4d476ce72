#!/usr/bin/env bash
# The walker comparison of docs/results.md (issues 2 and 3): every pretraining method, frozen, plus the
# policy-transfer, scratch and oracle baselines, transferred to `run`, 3 seeds each.
#   bash scripts/walker_comparison.sh [ENV_STEPS] [PRETRAIN_STEPS] [PRED_STEPS]
# scripts/comparison.sh does the work; its environment variables (METHODS, BASELINES, LANES, ...) apply.
SUITE=dmc TARGETS=run SEEDS=${SEEDS:-"0 1 2"} COLLECT_TASKS=stand,walk,walk_back \
  exec bash "$(dirname "$0")/comparison.sh" "$@"
