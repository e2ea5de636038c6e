"""evaluate throughput on this machine, as ratios against baselines in the same run.

Joint-samples per second (q, qd, qdd written, float32) for J = 12, n = 5,
T = 1000: the jitted JAX evaluate, the vectorized NumPy evaluator of the same
table (benchmarks/numpy_lspb.py), the loop NumPy reference (benchmarks/reference.py, the one tests/ check against; timed on
a small batch only: it is slow by design), and the memory floor (NumPy
writing three output arrays). Compile time is reported separately.

    python -m benchmarks.bench_evaluate [--batch 4096] [--repeats 5] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform

import jax
import jax.numpy as jnp
import numpy as np

import lspb_jax
from benchmarks import numpy_lspb, reference
from benchmarks.timing import best_time, compiled


def make_plan(batch, n, joints, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (batch, n, joints))
    durations = rng.uniform(0.5, 1.5, (batch, n - 1))
    accels = reference.feasible_accels(points, durations, rng.uniform(1.2, 3.0, (batch, n, joints)))
    return points.astype(np.float32), durations.astype(np.float32), accels.astype(np.float32)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--points", type=int, default=5)
    parser.add_argument("--joints", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.batch, args.samples, args.repeats = 8, 50, 1
    B, T, n, J = args.batch, args.samples, args.points, args.joints
    points, durations, accels = make_plan(B, n, J)
    planned = lspb_jax.plan(points, durations, accels)
    t = np.linspace(0.0, float(np.max(planned.duration)), T, dtype=np.float32)
    joint_samples = B * T * J

    t_dev = jnp.asarray(t)
    executable, lower_s, compile_s = compiled(lspb_jax.evaluate, planned, t_dev)
    compile_s += lower_s
    jax_s = best_time(lambda: executable(planned, t_dev), args.repeats)

    tab = numpy_lspb.table(planned)
    numpy_out = numpy_lspb.evaluate(tab, t)
    numpy_s = best_time(lambda: numpy_lspb.evaluate(tab, t), max(1, args.repeats // 2), warmup=0)
    jax_out = executable(planned, t_dev)
    agree = max(
        float(np.max(np.abs(np.asarray(a) - b)))
        for a, b in zip(jax_out[:2], numpy_out[:2], strict=True)
    )

    def fill():
        for _ in range(3):
            np.empty((B, T, J), np.float32).fill(1.0)

    fill_s = best_time(fill, args.repeats, warmup=0)

    small_b, small_t = 2, 100
    ref, pts = reference.plan(points[:small_b], durations[:small_b], accels[:small_b])
    t_small = np.linspace(0.0, float(np.max(planned.duration)), small_t)
    loop_s = best_time(lambda: reference.evaluate(ref, pts, t_small), 1, warmup=0)
    loop_rate = small_b * small_t * J / loop_s

    rate = joint_samples / jax_s
    print(
        f"# evaluate throughput, {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"jax {jax.__version__} on {jax.devices()[0].platform}, numpy {np.__version__}"
    )
    print(f"# B={B} J={J} n={n} T={T}, float32, best of {args.repeats}")
    print("| implementation | time [ms] | joint-samples/s | vs JAX |")
    print("|---|---|---|---|")
    print(
        f"| lspb_jax.evaluate (jit; compile {compile_s:.2f} s) | {jax_s * 1e3:.1f} | {rate / 1e6:.1f} M | 1 |"
    )
    print(
        f"| vectorized NumPy, same table | {numpy_s * 1e3:.1f} | {joint_samples / numpy_s / 1e6:.1f} M | "
        f"{numpy_s / jax_s:.1f}x slower |"
    )
    print(
        f"| loop NumPy reference (benchmarks/reference.py, B={small_b}, T={small_t}) | - | {loop_rate / 1e6:.3f} M | "
        f"{rate / loop_rate:.0f}x slower |"
    )
    print(
        f"| NumPy fill of the 3 outputs (memory floor) | {fill_s * 1e3:.1f} | "
        f"{joint_samples / fill_s / 1e6:.1f} M | {jax_s / fill_s:.2f}x of JAX time |"
    )
    print(f"# max |JAX - NumPy| over q, qd: {agree:.2e}")


if __name__ == "__main__":
    main()
