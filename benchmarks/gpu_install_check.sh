#!/usr/bin/env bash
# On a GPU machine with a CUDA JAX already installed (the device machine: jax 0.11.2):
# install this package as the README's GPU line does (no constraints file), offline
# from local wheels (WHEELS, default .whl/), check that pip kept the machine's JAX,
# then run the demo (DEMO=0: skip it). The Python it installed into goes to
# /tmp/lspb-python for the commands that follow. Where the system Python refuses pip (PEP 668, "externally
# managed"), it installs into a venv that sees the system's packages
# (--system-site-packages), which keeps that JAX too. Each part writes to $OUT as
# soon as it ends.
set -u
OUT=${OUT:-gpu-out}
WHEELS=${WHEELS:-.whl}
mkdir -p "$OUT"
PY=python3
$PY -c "import jax; print('before:', jax.__version__, jax.devices())" > "$OUT/jax.txt" 2>&1
start=$SECONDS
$PY -m pip install --no-index --find-links "$WHEELS" -e ".[plot]" > "$OUT/install.txt" 2>&1
rc=$?
echo "system pip rc=$rc in $((SECONDS - start)) s" >> "$OUT/install.txt"
if [ $rc -ne 0 ] && grep -q "externally-managed" "$OUT/install.txt"; then
  start=$SECONDS
  python3 -m venv --system-site-packages /tmp/lspb-gpu-venv >> "$OUT/install.txt" 2>&1
  PY=/tmp/lspb-gpu-venv/bin/python
  $PY -m pip install --no-index --find-links "$WHEELS" -e ".[plot]" >> "$OUT/install.txt" 2>&1
  rc=$?
  echo "venv (--system-site-packages) pip rc=$rc in $((SECONDS - start)) s" >> "$OUT/install.txt"
fi
$PY -c "import jax, mujoco, mujoco.mjx, mjx_hand; print('after:', jax.__version__, jax.devices(), 'mujoco', mujoco.__version__, 'backend', mjx_hand.default_backend())" >> "$OUT/jax.txt" 2>&1
echo "$PY" > /tmp/lspb-python
$PY -m pip list 2>/dev/null | grep -i -E "^(jax|jaxlib|jax-cuda|mujoco|optax|numpy|scipy) " >> "$OUT/jax.txt"
[ "${DEMO:-1}" = 0 ] && exit 0
start=$SECONDS
timeout "${DEMO_SECONDS:-200}" $PY -u experiments/demo.py --out /tmp/results --name demo > "$OUT/demo.txt" 2>&1
echo "demo rc=$? in $((SECONDS - start)) s" >> "$OUT/demo.txt"
cp /tmp/results/demo/metrics.json "$OUT/demo_metrics.json" 2>/dev/null
cp /tmp/results/demo/env.json "$OUT/demo_env.json" 2>/dev/null
exit 0
