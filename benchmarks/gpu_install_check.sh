#!/usr/bin/env bash
# On a GPU machine with a CUDA JAX already installed (the device machine: jax 0.11.2):
# install this package from local wheels (.whl/, no index) as the README's GPU line
# does, check that pip kept the machine's JAX, then run the demo and the gradient row.
# Each part writes to $OUT as soon as it ends.
set -u
OUT=${OUT:-gpu-out}
mkdir -p "$OUT"
python3 -c "import jax; print('before:', jax.__version__, jax.devices())" > "$OUT/jax.txt" 2>&1
python3 -m pip install --no-index --find-links .whl -e . > "$OUT/install.txt" 2>&1
echo "pip rc=$?" >> "$OUT/install.txt"
python3 -c "import jax, mujoco, mjx_hand; print('after:', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__)" >> "$OUT/jax.txt" 2>&1
start=$SECONDS
timeout "${DEMO_SECONDS:-240}" python3 -u experiments/demo.py --out /tmp/results --name demo > "$OUT/demo.txt" 2>&1
echo "demo rc=$? in $((SECONDS - start)) s" >> "$OUT/demo.txt"
cp /tmp/results/demo/metrics.json "$OUT/demo_metrics.json" 2>/dev/null
cp /tmp/results/demo/env.json "$OUT/demo_env.json" 2>/dev/null
