"""lspb_jax against what a user would pick instead, on this machine, in one run.

1. evaluate throughput (joint-samples/s; q, qd, qdd; float32; J=12, n=5,
   T=1000) for several batch sizes: lspb_jax.evaluate (jit), the vectorized
   NumPy evaluator of the same table, a per-trajectory loop over the Robotics
   Toolbox's ``mstraj`` (5 via points, as a user would call it), and ruckig's
   per-trajectory ``at_time`` sampling (rest-to-rest, 12 DoF).
2. planning throughput (trajectories/s): lspb_jax.plan and
   lspb_jax.time_optimal (jit, batched) against ruckig's ``calculate``.

The per-trajectory peers are timed on a few trajectories (they are loops;
their rate does not depend on the batch).

    python -m benchmarks.bench_peers [--sizes 1,64,1024,16384] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import platform
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import lspb_jax
from benchmarks import bench_evaluate, numpy_lspb
from benchmarks.timing import best_time, timed


def best(fn, repeats=6):
    """Best of ``repeats`` calls; the first call (compile) counts as one of them, as before."""
    return best_time(fn, repeats, warmup=0)


def rtb_rate(points, durations, samples, count):
    """Joint-samples/s of roboticstoolbox mstraj, one call per trajectory."""
    import roboticstoolbox as rtb

    J = points.shape[-1]

    def run():
        for b in range(count):
            dt = float(durations[b].sum()) / samples
            rtb.mstraj(points[b, 1:], dt=dt, tacc=0.1, tsegment=list(durations[b]), q0=points[b, 0])

    return count * samples * J / timed(run)[1]


def ruckig_rates(points, vmax, amax, samples, count):
    """(joint-samples/s of at_time sampling, trajectories/s of calculate) for rest-to-rest 12-DoF."""
    import ruckig

    J = points.shape[-1]
    otg = ruckig.Ruckig(J)

    def calculate_all():
        trajectories = []
        for b in range(count):
            inp = ruckig.InputParameter(J)
            inp.current_position = list(map(float, points[b, 0]))
            inp.target_position = list(map(float, points[b, -1]))
            inp.max_velocity = list(map(float, vmax))
            inp.max_acceleration = list(map(float, amax))
            inp.max_jerk = [1e4] * J
            trajectory = ruckig.Trajectory(J)
            otg.calculate(inp, trajectory)
            trajectories.append(trajectory)
        return trajectories

    def sample_all(trajectories):
        for trajectory in trajectories:
            for t in np.linspace(0.0, trajectory.duration, samples):
                trajectory.at_time(t)

    trajectories, calculate_s = timed(calculate_all)
    calculate = count / calculate_s
    sampling = count * samples * J / timed(lambda: sample_all(trajectories))[1]
    return sampling, calculate


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="1,64,1024,16384")
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    sizes = [1, 8] if args.smoke else [int(s) for s in args.sizes.split(",")]
    T, n, J = (50 if args.smoke else 1000), 5, 12
    peers = 2 if args.smoke else 20
    points, durations, accels = bench_evaluate.make_plan(max(sizes + [peers]), n, J)
    vmax, amax = np.full(J, 1.5), np.full(J, 8.0)
    rtb = rtb_rate(points, durations, T, peers)
    ruckig_sampling, ruckig_calculate = ruckig_rates(points, vmax, amax, T, peers)
    print(
        f"# {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__} ({jax.devices()[0].platform}), "
        f"numpy {np.__version__}; J={J}, n={n}, T={T}, float32"
    )
    print("## evaluate: joint-samples/s")
    print(
        "| B | lspb_jax.evaluate | vectorized NumPy | Robotics Toolbox mstraj loop | ruckig at_time loop | "
        "vs NumPy | vs mstraj | vs ruckig |"
    )
    print("|---|---|---|---|---|---|---|---|")
    evaluate = jax.jit(lspb_jax.evaluate)
    for B in sizes:
        planned = lspb_jax.plan(points[:B], durations[:B], accels[:B])
        t = np.linspace(0.0, 6.0, T, dtype=np.float32)
        t_dev = jnp.asarray(t)
        jax_rate = B * T * J / best(lambda p=planned, t_dev=t_dev: evaluate(p, t_dev))
        table = numpy_lspb.table(planned)
        numpy_rate = (
            B
            * T
            * J
            / best(lambda tab=table, t=t: numpy_lspb.evaluate(tab, t), 2 if B < 4096 else 1)
        )
        print(
            f"| {B} | {jax_rate / 1e6:.1f} M | {numpy_rate / 1e6:.1f} M | {rtb / 1e6:.3f} M | "
            f"{ruckig_sampling / 1e6:.2f} M | {jax_rate / numpy_rate:.1f}x | {jax_rate / rtb:.0f}x | "
            f"{jax_rate / ruckig_sampling:.0f}x |"
        )
    print("## planning: trajectories/s (12 joints)")
    B = sizes[-1]
    plan = jax.jit(lspb_jax.plan)
    timing = jax.jit(lspb_jax.time_optimal)
    p, d, a = (jnp.asarray(x[:B]) for x in (points, durations, accels))
    plan_rate = B / best(lambda: plan(p, d, a))
    optimal_rate = B / best(
        lambda: timing(p, jnp.asarray(vmax, jnp.float32), jnp.asarray(amax, jnp.float32))
    )
    print("| planner | trajectories/s | vs ruckig calculate |")
    print("|---|---|---|")
    print(
        f"| lspb_jax.plan (n={n}, B={B}) | {plan_rate:.3g} | {plan_rate / ruckig_calculate:.0f}x |"
    )
    print(
        f"| lspb_jax.time_optimal (n={n}, B={B}) | {optimal_rate:.3g} | {optimal_rate / ruckig_calculate:.1f}x |"
    )
    print(
        f"| ruckig calculate (rest to rest, one call per trajectory) | {ruckig_calculate:.3g} | 1 |"
    )


if __name__ == "__main__":
    main()
