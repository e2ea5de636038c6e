"""Per-tick latency of the real-time generator for one 12-joint hand (n = 5).

Three figures: a jitted ``lspb_jax.realtime_step`` called once per tick from
Python, as a controller loop would (dispatch included); the amortized cost
per tick inside ``lspb_jax.realtime_stream`` (one ``lax.scan``); and the
dependency-free ``lspb_runtime.Generator`` stepping at 1 kHz.

    python -m benchmarks.bench_realtime [--ticks 5000] [--smoke]
"""

from __future__ import annotations

import argparse
import os

import jax
import numpy as np

import lspb_jax
from benchmarks import bench_evaluate
from benchmarks.timing import timed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args(argv)
    ticks = 50 if args.smoke else args.ticks
    points, durations, accels = bench_evaluate.make_plan(1, 5, 12)
    planned = lspb_jax.plan(points[0], durations[0], accels[0])
    dt = float(planned.duration) / ticks
    state = lspb_jax.realtime_init(planned)
    sample, state = lspb_jax.realtime_step(planned, state, 0.0)  # compile
    latencies = np.empty(ticks)
    state = lspb_jax.realtime_init(planned)
    for k in range(ticks):
        (sample, state), latencies[k] = timed(
            lambda k=k, state=state: lspb_jax.realtime_step(planned, state, k * dt)
        )
    # The dependency-free generator (lspb_runtime), ticking at 1 kHz over the same plan.
    import tempfile

    import lspb_runtime

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "plan.json")
        lspb_jax.save_plan(planned, path)
        generator = lspb_runtime.Generator(lspb_runtime.load(path))
    runtime = np.empty(ticks)
    for k in range(ticks):
        runtime[k] = timed(lambda k=k: generator.step(k * 1e-3))[1]
    jax.block_until_ready(lspb_jax.realtime_stream(planned, dt, ticks))
    scan_s = timed(lambda: lspb_jax.realtime_stream(planned, dt, ticks))[1]
    print(
        f"# real-time step, one 12-joint hand, n=5, {ticks} ticks, jax {jax.__version__} on "
        f"{jax.devices()[0].platform}, {os.cpu_count()} cores"
    )
    print("| path | median [us] | p99 [us] | max [us] |")
    print("|---|---|---|---|")
    p50, p99, pmax = np.percentile(latencies, [50, 99, 100]) * 1e6
    print(
        f"| jitted realtime_step, called per tick from Python | {p50:.1f} | {p99:.1f} | {pmax:.1f} |"
    )
    print(
        f"| realtime_stream (lax.scan), amortized per tick | {scan_s / ticks * 1e6:.2f} | - | - |"
    )
    r50, r99, rmax = np.percentile(runtime, [50, 99, 100]) * 1e6
    print(
        f"| lspb_runtime.Generator.step (plain Python, no JAX), 1 kHz ticks | {r50:.1f} | "
        f"{r99:.1f} | {rmax:.1f} |"
    )


if __name__ == "__main__":
    main()
