"""Cost of the gradient through MJX rollouts: value_and_grad vs forward, with and without remat.

The objective is the batch sum of ``mjx_hand.grasp_cost(...).total`` of
``mjx_hand.rollout(..., differentiable=True)`` of the default grasp plan
(``mjx_hand.default_task``; the batch perturbs its blend accelerations,
all feasible), with a static horizon of H physics steps and ``ctrl_dt`` =
5 timesteps. For each horizon: the forward objective (jit), and
``jax.value_and_grad`` of it with respect to the blend accelerations, with the
rollout's rematerialization (``remat=``) on and off. The forward is compiled
once per horizon (remat changes only the backward pass).

Memory: ``memory_analysis()`` of the compiled executable (argument + output +
temp bytes), known before running, on any backend; on a GPU also the
device's ``peak_bytes_in_use`` after the run (the process peak so far: it
cannot be reset, so remat runs go first). A configuration whose predicted
memory exceeds ``--skip-run-above-bytes`` (default: the device's memory
limit) is compiled but not run; one that failed with too little memory at a
shorter horizon is not compiled again. Errors from too little memory show as
"out of memory".

    python benchmarks/bench_gradient.py [--horizons 200,1000,2000] [--batch 64] [--smoke]
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.95")  # before jax starts a GPU

import argparse  # noqa: E402
import datetime  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import lspb_jax  # noqa: E402
import mjx_hand  # noqa: E402


def is_out_of_memory(error: BaseException) -> bool:
    text = str(error)
    return "RESOURCE_EXHAUSTED" in text or "out of memory" in text.lower()


def predicted_bytes(compiled) -> int | None:
    stats = compiled.memory_analysis()
    if stats is None:
        return None
    return int(stats.temp_size_in_bytes + stats.argument_size_in_bytes + stats.output_size_in_bytes)


def device_limit_bytes(device) -> int | None:
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"])
    if device.platform == "cpu":
        return int(0.8 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    return None


def process_peak_bytes(device) -> int | None:
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    return int(stats["peak_bytes_in_use"]) if stats and "peak_bytes_in_use" in stats else None


def gb(x) -> str:
    return "-" if x is None else f"{x / 1e9:.2f}"


def make_inputs(hand, batch, seed=0):
    task = mjx_hand.default_task(hand)
    rng = np.random.default_rng(seed)
    points = np.broadcast_to(task.points, (batch, *task.points.shape)).astype(np.float32)
    durations = np.broadcast_to(task.durations, (batch, *task.durations.shape)).astype(np.float32)
    # Larger blend accelerations than the task's stay feasible (shorter blends).
    accels = (task.accels * rng.uniform(1.0, 1.5, (batch, *task.accels.shape))).astype(np.float32)
    targets = np.broadcast_to(task.targets, (batch, *task.targets.shape)).astype(np.float32)
    return jnp.asarray(points), jnp.asarray(durations), jnp.asarray(accels), jnp.asarray(targets)


def objective_fn(hand, steps, remat, stride):
    horizon = steps * hand.timestep
    ctrl_dt = 5 * hand.timestep

    def objective(accels, points, durations, targets):
        plan = lspb_jax.plan(points, durations, accels)
        result = mjx_hand.rollout(
            hand,
            plan,
            ctrl_dt=ctrl_dt,
            horizon=horizon,
            stride=stride,
            differentiable=True,
            remat=remat,
        )
        return jnp.sum(mjx_hand.grasp_cost(plan, result, targets).total)

    return objective


def measure(fn, args, limit, repeats, device):
    """dict: compile_s, predicted, run_s, peak, status; never raises for memory errors."""
    out = {"compile_s": None, "predicted": None, "run_s": None, "peak": None, "status": "ok"}
    jitted = jax.jit(fn)
    start = time.perf_counter()
    try:
        compiled = jitted.lower(*args).compile()
    except Exception as error:  # noqa: BLE001 - report memory errors, re-raise others
        if not is_out_of_memory(error):
            raise
        out["status"] = "out of memory (compile)"
        return out
    out["compile_s"] = time.perf_counter() - start
    out["predicted"] = predicted_bytes(compiled)
    if limit is not None and out["predicted"] is not None and out["predicted"] > limit:
        out["status"] = f"not run: predicted > {gb(limit)} GB"
        return out
    try:
        call = compiled
        try:
            value = jax.block_until_ready(compiled(*args))
        except TypeError:
            # jax 0.9.2: an AOT executable whose jaxpr hoisted constants (the MJX
            # model) may refuse its own arguments; the jitted function reuses the
            # in-process lowering and compilation caches instead.
            call = jitted
            value = jax.block_until_ready(jitted(*args))
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            value = jax.block_until_ready(call(*args))
            best = min(best, time.perf_counter() - start)
        out["run_s"] = best
        leaves = jax.tree.leaves(value)
        if not all(bool(jnp.all(jnp.isfinite(x))) for x in leaves):
            out["status"] = "non-finite"
    except Exception as error:  # noqa: BLE001
        if not is_out_of_memory(error):
            raise
        out["status"] = "out of memory"
    out["peak"] = process_peak_bytes(device)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--horizons", default="200,1000,2000", help="physics steps, comma-separated"
    )
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--stride", type=int, default=10, help="ticks per recorded frame")
    parser.add_argument("--repeats", type=int, default=1, help="timed calls after a warm-up call")
    parser.add_argument(
        "--skip-run-above-bytes",
        type=float,
        default=None,
        help="do not run configurations predicted above this (default: the device's memory)",
    )
    parser.add_argument(
        "--no-remat", default="all", help="horizons to run without remat: all|none|list"
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    args = parser.parse_args(argv)
    horizons = [int(h) for h in args.horizons.split(",")]
    batch = args.batch
    if args.smoke:
        horizons, batch = [50], 2
        args.no_remat = "none"
    if args.no_remat == "all":
        no_remat = horizons
    elif args.no_remat == "none":
        no_remat = []
    else:
        no_remat = [int(h) for h in args.no_remat.split(",")]
    bad = [h for h in horizons if h % (5 * args.stride)]
    if bad:
        parser.error(f"horizons must be multiples of 5 substeps x stride {args.stride}: {bad}")
    warnings.simplefilter("ignore")
    device = jax.devices()[0]
    limit = args.skip_run_above_bytes
    limit = device_limit_bytes(device) if limit is None else int(limit)
    hand = mjx_hand.Hand.load()
    points, durations, accels, targets = make_inputs(hand, batch)
    rest = (points, durations, targets)

    results = {}
    # Remat first: the process peak (GPU) can only grow.
    for steps in horizons:
        inputs = (accels, *rest)
        results[steps, "forward"] = measure(
            objective_fn(hand, steps, True, args.stride), inputs, limit, args.repeats, device
        )
        results[steps, "remat"] = measure(
            jax.value_and_grad(objective_fn(hand, steps, True, args.stride)),
            inputs,
            limit,
            args.repeats,
            device,
        )
    failed_at = None
    for steps in horizons:
        if steps not in no_remat:
            continue
        if failed_at is not None:
            results[steps, "no remat"] = {
                "status": f"not compiled: over the limit already at {failed_at} steps"
            }
            continue
        result = measure(
            jax.value_and_grad(objective_fn(hand, steps, False, args.stride)),
            (accels, *rest),
            limit,
            args.repeats,
            device,
        )
        results[steps, "no remat"] = result
        if result["status"] != "ok" and result["status"] != "non-finite":
            failed_at = steps

    today = datetime.date.today().isoformat()
    print(
        f"# gradient through rollouts: default grasp, B={batch}, ctrl_dt {5 * hand.timestep} s "
        f"(5 substeps), stride {args.stride} ticks, differentiable solver (iterations "
        f"{hand.mj_model.opt.iterations}), float32"
    )
    print(
        f"# {device.device_kind} ({device.platform}), jax {jax.__version__}; {today}; "
        f"best of {args.repeats} call(s) after a warm-up call; run limit {gb(limit)} GB"
    )
    print(
        "# predicted = memory_analysis() argument + output + temp; process peak = "
        "peak_bytes_in_use so far (GPU only)"
    )
    print(
        "| steps | path | compile [s] | run [s] | M physics steps/s | vs forward | "
        "predicted [GB] | process peak [GB] | status |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for steps in horizons:
        forward = results[steps, "forward"]
        for path in ("forward", "remat", "no remat"):
            if (steps, path) not in results:
                continue
            r = results[steps, path]
            name = {
                "forward": "forward (rollout + grasp_cost)",
                "remat": "value_and_grad, remat on",
                "no remat": "value_and_grad, remat off",
            }[path]
            run_s = r.get("run_s")
            ratio = (
                f"{run_s / forward['run_s']:.2f}"
                if run_s is not None and forward.get("run_s")
                else "-"
            )
            compile_s = "-" if r.get("compile_s") is None else f"{r['compile_s']:.1f}"
            run = "-" if run_s is None else f"{run_s:.3f}"
            rate = "-" if run_s is None else f"{batch * steps / run_s / 1e6:.4f}"
            print(
                f"| {steps} | {name} | {compile_s} | {run} | {rate} | {ratio} | "
                f"{gb(r.get('predicted'))} | {gb(r.get('peak'))} | {r['status']} |"
            )


if __name__ == "__main__":
    main()
