"""Compile times of the main jitted functions, one run.

For each function: trace + lower seconds (``jax.jit(f).lower(*args)``) and
XLA compile seconds (``.compile()``), and one run of the compiled executable
for scale. Functions: ``lspb_jax.plan`` (B=1024, n=5, J=12),
``lspb_jax.evaluate`` (same plans, T=1000), the real-time step
(``lspb_jax.realtime_step``'s jitted core, one hand), ``lspb_jax.time_optimal``
(B=1024), and on the default hand ``mjx_hand.rollout`` (forward; forward with
the differentiable solver) and ``jax.value_and_grad`` of the grasp cost of a
differentiable rollout with respect to the blend accelerations (remat on).

The persistent compilation cache is switched off unless ``--allow-cache``
(``--smoke`` allows it): a cache hit is not a compile.

    python -m benchmarks.bench_compile [--rollout-batch 4] [--steps 200] [--smoke]
"""

from __future__ import annotations

import argparse
import datetime
import os
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import lspb_jax
import mjx_hand
from benchmarks import bench_evaluate
from benchmarks.timing import best_time, compiled
from lspb_jax.realtime import advance


def compile_times(fn, *args):
    """(lower [s], compile [s], run [s]) of jax.jit(fn) at args: one run, no warm-up."""
    jitted = jax.jit(fn)
    executable, lower_s, compile_s = compiled(jitted, *args)
    try:
        run_s = best_time(lambda: executable(*args), 1, warmup=0)
    except TypeError:  # jax 0.9.2 AOT with hoisted constants: the jit reuses the compilation
        run_s = best_time(lambda: jitted(*args), 1, warmup=0)
    return lower_s, compile_s, run_s


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=1024, help="plans for lspb_jax functions")
    parser.add_argument("--rollout-batch", type=int, default=4)
    parser.add_argument("--steps", type=int, default=200, help="rollout physics steps")
    parser.add_argument("--allow-cache", action="store_true")
    parser.add_argument("--no-mjx", action="store_true", help="skip the rollout functions")
    parser.add_argument(
        "--no-differentiable-forward",
        action="store_true",
        help="skip the forward rollout with the differentiable solver",
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    args = parser.parse_args(argv)
    B, n, J, T = args.batch, 5, 12, 1000
    rollout_batch, steps = args.rollout_batch, args.steps
    if args.smoke:
        B, T, rollout_batch, steps = 8, 50, 2, 50
        args.allow_cache = True
        args.no_differentiable_forward = True
    if not args.allow_cache:
        jax.config.update("jax_enable_compilation_cache", False)
    warnings.simplefilter("ignore")

    points, durations, accels = (jnp.asarray(x) for x in bench_evaluate.make_plan(B, n, J))
    planned = lspb_jax.plan(points, durations, accels)
    t = jnp.linspace(0.0, 6.0, T, dtype=jnp.float32)
    one = jax.tree.map(lambda x: x[0], planned)
    state = lspb_jax.realtime_init(one)
    vmax, amax = jnp.full(J, 1.5, jnp.float32), jnp.full(J, 8.0, jnp.float32)
    rows = [
        (
            f"lspb_jax.plan (B={B}, n={n}, J={J})",
            compile_times(lspb_jax.plan, points, durations, accels),
        ),
        (f"lspb_jax.evaluate (B={B}, T={T})", compile_times(lspb_jax.evaluate, planned, t)),
        (
            "lspb_jax.realtime_step core (one hand)",
            compile_times(advance, one, state, jnp.float32(0.1)),
        ),
        (
            f"lspb_jax.time_optimal (B={B}, n={n})",
            compile_times(lspb_jax.time_optimal, points, vmax, amax),
        ),
    ]
    if not args.no_mjx:
        hand = mjx_hand.Hand.load()
        task = mjx_hand.default_task(hand)
        b = rollout_batch
        p = jnp.asarray(np.broadcast_to(task.points, (b, *task.points.shape)))
        d = jnp.asarray(np.broadcast_to(task.durations, (b, *task.durations.shape)))
        a = jnp.asarray(np.broadcast_to(task.accels, (b, *task.accels.shape)))
        tips = jnp.asarray(np.broadcast_to(task.targets, (b, *task.targets.shape)), jnp.float32)
        options = dict(ctrl_dt=5 * hand.timestep, horizon=steps * hand.timestep, stride=10)
        plan_b = lspb_jax.plan(p, d, a)

        def forward(plan, differentiable=False):
            return mjx_hand.rollout(hand, plan, differentiable=differentiable, **options).q

        def objective(accels):
            plan = lspb_jax.plan(p, d, accels)
            result = mjx_hand.rollout(hand, plan, differentiable=True, remat=True, **options)
            return jnp.sum(mjx_hand.grasp_cost(plan, result, tips).total)

        label = f"B={b}, {steps} steps"
        rows.append((f"mjx_hand.rollout forward ({label})", compile_times(forward, plan_b)))
        if not args.no_differentiable_forward:
            rows.append(
                (
                    f"mjx_hand.rollout forward, differentiable solver ({label})",
                    compile_times(lambda plan: forward(plan, True), plan_b),
                )
            )
        rows.append(
            (
                f"value_and_grad(grasp_cost(rollout)) w.r.t. accels, remat ({label})",
                compile_times(jax.value_and_grad(objective), a),
            )
        )

    device = jax.devices()[0]
    cache = "on" if args.allow_cache else "off"
    print(
        f"# compile times, {device.device_kind} ({device.platform}), jax {jax.__version__}, "
        f"{os.cpu_count()} host cores; {datetime.date.today().isoformat()}; "
        f"persistent compilation cache {cache}"
    )
    print("| function | trace + lower [s] | compile [s] | total [s] | one run [s] |")
    print("|---|---|---|---|---|")
    for name, (lower_s, compile_s, run_s) in rows:
        print(
            f"| {name} | {lower_s:.2f} | {compile_s:.2f} | {lower_s + compile_s:.2f} | {run_s:.4f} |"
        )


if __name__ == "__main__":
    main()
