#!/usr/bin/env bash
# Issue 12's comparison at full size on one GPU (the device machine), in two parts that
# each fit one call: `sampling` (random search and CEM) and `gradient` (multi-start Adam),
# both in the full (55-D) regime, on the same task, objects, seeds, budget and reference
# (the same Sobol + CEM run, seeded, on the same device). Batches: random search and CEM
# evaluate 16 seeds x 32 settings x 8 objects = 4096 rollouts at a time; the gradient takes
# 16 seeds x 8 starts x 8 objects = 1024 rollouts per step. Results in $OUT/<part>/.
#   OUT=... bash benchmarks/gpu_compare.sh sampling|gradient
set -u
OUT=${OUT:-gpu-out}
PART=${1:?sampling or gradient}
mkdir -p "$OUT"
DEMO=0 bash "$(dirname "$0")/gpu_install_check.sh"
PY=$(cat /tmp/lspb-python)
case $PART in
  sampling) METHODS=random,cem ;;
  gradient) METHODS=gradient ;;
  *) echo "unknown part $PART" >&2; exit 2 ;;
esac
nvidia-smi --query-gpu=name,memory.total --format=csv > "$OUT/gpu.txt" 2>&1
start=$SECONDS
$PY -u experiments/compare_methods.py --regimes full --methods "$METHODS" --seeds 16 \
  --population 32 --starts 8 --objects 8 --held-out 64 --budget 512 --reference 512 \
  --out "$OUT" --name "$PART" > "$OUT/$PART.txt" 2>&1
echo "compare_methods rc=$? in $((SECONDS - start)) s" >> "$OUT/$PART.txt"
