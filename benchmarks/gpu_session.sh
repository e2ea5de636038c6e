#!/usr/bin/env bash
# The GPU runs behind BENCHMARKS.md, in the device tool's two 10-minute calls:
#   bash benchmarks/gpu_session.sh 1   # evaluate variants, 4096-setting sweep, methods compared
#   bash benchmarks/gpu_session.sh 2   # rollout throughput vs raw MJX and CPU MuJoCo, gradient cost
#   bash benchmarks/gpu_session.sh 3   # the parts of 1 and 2 that fit one call
# Each part has its own time limit so that one slow part cannot take the others' time.
# Writes to $OUT (the device tool's output folder; default ./gpu-out).
set -u
OUT=${OUT:-gpu-out}
mkdir -p "$OUT"
export JAX_COMPILATION_CACHE_DIR=/tmp/jax-cache
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv > "$OUT/gpu.csv" 2>&1
python3 -c "import jax; print(jax.__version__, jax.devices())" > "$OUT/jax.txt" 2>&1
part() {  # name seconds command...
  local name=$1 seconds=$2
  shift 2
  local start=$SECONDS
  timeout "$seconds" "$@" > "$OUT/$name.md" 2> "$OUT/$name.err"
  echo "$name: status $? in $((SECONDS - start)) s" >> "$OUT/parts.txt"
}
case "${1:-1}" in
  1)
    part variants 90 python3 -u benchmarks/gpu_evaluate_variants.py --sizes 16384,65536
    part compare 420 python3 -u experiments/compare_methods.py --budget 4096 --population 512 \
      --gradient-budget 60 --out "$OUT/results" --name compare4096
    ;;
  2)
    part rollout 300 python3 -u benchmarks/bench_rollout.py --batches 256,1024,4096,16384 --steps 200
    part gradient 270 python3 -u benchmarks/bench_gradient.py --batch 4096 --horizons 200,1000 \
      --no-remat 200
    ;;
  3)  # all that fits one call
    part variants 70 python3 -u benchmarks/gpu_evaluate_variants.py --sizes 16384,65536
    part gradient 250 python3 -u benchmarks/bench_gradient.py --batch 4096 --horizons 200,1000 \
      --no-remat 200
    part rollout 170 python3 -u benchmarks/bench_rollout.py --batches 256,16384 --steps 200
    ;;
  4)  # the least: evaluate variants, the 1000-step gradient at B=4096
    part variants 60 python3 -u benchmarks/gpu_evaluate_variants.py --sizes 16384,65536
    part gradient 240 python3 -u benchmarks/bench_gradient.py --batch 4096 --horizons 1000 \
      --no-remat none
    ;;
esac
ls -la "$OUT" >> "$OUT/parts.txt"
