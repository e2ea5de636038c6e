#!/usr/bin/env bash
# Issue 12's comparison at full size on one GPU (the device machine), in the full (55-D)
# regime: the methods named (default cem,gradient; e.g. random,cem or gradient for a call
# each), on the same task, objects, seeds, budget and reference (the same seeded Sobol +
# CEM run, on the same device, in every call). Batches: random search and CEM evaluate
# 16 seeds x 32 settings x 8 objects = 4096 rollouts at a time; the gradient takes
# 16 seeds x 8 starts x 8 objects = 1024 rollouts per step. metrics.json is written as
# each method ends, so a call cut short keeps what it finished. Results in $OUT/<methods>/.
# BEST_KNOWN=<an earlier call's metrics.json> reuses its reference instead of running it again.
# ARGS: more compare_methods flags (e.g. "--perturbations 4 --sigma 0.3"); NAME: the results'
# folder name (default the methods, joined by '-').
#   OUT=... [BUDGET=512] [REFERENCE=256] [BEST_KNOWN=...] [ARGS=...] [NAME=...] \
#     bash benchmarks/gpu_compare.sh [METHODS]
set -u
OUT=${OUT:-gpu-out}
METHODS=${1:-cem,gradient}
NAME=${NAME:-${METHODS//,/-}}
mkdir -p "$OUT"
DEMO=0 bash "$(dirname "$0")/gpu_install_check.sh"
PY=$(cat /tmp/lspb-python)
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/gpu.txt" 2>&1
start=$SECONDS
$PY -u experiments/compare_methods.py --regimes full --methods "$METHODS" --seeds 16 \
  --population 32 --starts 8 --objects 8 --held-out 64 --budget "${BUDGET:-512}" \
  --reference "${REFERENCE:-256}" ${BEST_KNOWN:+--best-known-from "$BEST_KNOWN"} ${ARGS:-} \
  --out "$OUT" --name "$NAME" > "$OUT/$NAME.txt" 2>&1
echo "compare_methods rc=$? in $((SECONDS - start)) s" >> "$OUT/$NAME.txt"
