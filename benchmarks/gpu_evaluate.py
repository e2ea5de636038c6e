"""evaluate on an accelerator: achieved write bandwidth vs the card's copy bandwidth, one run.

For B in {1, 64, 1024, 16384, 65536}, J = 12, n = 5, T = 1000, float32: time
``jit(evaluate)`` (compile separately), count the bytes it must write (q, qd,
qdd: 3 B T J 4), and compare with a device-to-device copy (``x * 1.0001``
over 2 GiB, read + write) measured in the same process on the same card.

    python benchmarks/gpu_evaluate.py [--sizes 1,64,1024,16384,65536] [--smoke]
"""

from __future__ import annotations

import argparse
import datetime
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import bench_evaluate  # noqa: E402

import lspb_jax  # noqa: E402


def timed(fn, *args, repeats=10):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1,64,1024,16384,65536")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (CI; runs on CPU too)")
    args = parser.parse_args(argv)
    copy_size = 2**29  # float32: 2 GiB
    if args.smoke:
        args.sizes, args.samples, copy_size = "1,64", 100, 2**22
    device = jax.devices()[0]
    print(
        f"# {device.device_kind} ({device.platform}), jax {jax.__version__}; "
        f"{datetime.date.today().isoformat()}; J=12, n=5, T={args.samples}, float32"
    )
    x = jnp.ones((copy_size,), jnp.float32)
    copy = jax.jit(lambda x: x * 1.0001)
    copy_s = timed(copy, x)
    copy_bw = 2 * x.nbytes / copy_s
    del x
    print(
        f"# device copy x*1.0001 over {copy_size * 4 / 2**30:.3g} GiB: {copy_bw / 1e9:.0f} GB/s "
        "(read + write)"
    )
    print(
        "| B | compile [s] | run [ms] | G joint-samples/s | write GB/s | fraction of copy bandwidth |"
    )
    print("|---|---|---|---|---|---|")
    T, n, J = args.samples, 5, 12
    evaluate = jax.jit(lspb_jax.evaluate)
    for B in (int(s) for s in args.sizes.split(",")):
        planned = jax.device_put(lspb_jax.plan(*bench_evaluate.make_plan(B, n, J)))
        t = jnp.linspace(0.0, 6.0, T, dtype=jnp.float32)
        start = time.perf_counter()
        compiled = evaluate.lower(planned, t).compile()
        compile_s = time.perf_counter() - start
        run_s = timed(compiled, planned, t)
        written = 3 * B * T * J * 4
        print(
            f"| {B} | {compile_s:.2f} | {run_s * 1e3:.3f} | {B * T * J / run_s / 1e9:.2f} | "
            f"{written / run_s / 1e9:.0f} | {written / run_s / copy_bw:.2f} |"
        )


if __name__ == "__main__":
    main()
