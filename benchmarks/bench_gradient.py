"""Cost of the gradient through MJX rollouts: value_and_grad vs forward, with and without remat.

The objective is ``mjx_hand.Objective`` on the default grasp
(``mjx_hand.default_task``): the batch sum of its total cost, through
``Objective.evaluate`` (plan, differentiable MJX rollout, ``grasp_cost``),
with respect to the blend accelerations. For a horizon of H physics steps
the objective's timing is scaled to fit: plans end by 0.6 H dt
(``max_duration``), the hand settles for 0.2 H dt and holds for the rest
(``Objective.num_steps`` == H is checked); the task's durations are scaled to
0.95 ``max_duration`` and its blend accelerations by the inverse square of
that factor (which keeps every joint feasible) times U(1, 1.5) per element.
For each horizon: the forward objective (jit), and ``jax.value_and_grad`` of
it with ``Objective(remat=True)`` and ``remat=False``. The forward is the
same for both (remat changes only the backward pass).

Memory: ``memory_analysis()`` of the compiled executable (argument + output +
temp bytes), known before running, on any backend; on a GPU also the
device's ``peak_bytes_in_use`` after the run (the process peak so far: it
cannot be reset, so remat runs go first). A configuration whose predicted
memory exceeds ``--skip-run-above-bytes`` (default: the device's memory
limit) is compiled but not run; one that failed with too little memory at a
shorter horizon is not compiled again. Errors from too little memory show as
"out of memory".

Rows are printed as they end (a run cut short keeps the finished ones).

    python -m benchmarks.bench_gradient [--horizons 200,1000] [--batch 64]
        [--paths remat,no-remat] [--smoke]
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.95")  # before jax starts a GPU

import argparse  # noqa: E402
import datetime  # noqa: E402
import warnings  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import lspb_jax  # noqa: E402
import mjx_hand  # noqa: E402
from benchmarks.timing import best_time, compiled  # noqa: E402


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


def make_objective(hand, steps, remat):
    """``mjx_hand.Objective`` on the default task, timed to roll out exactly ``steps`` physics steps."""
    horizon = steps * hand.timestep
    max_duration, settle = 0.6 * horizon, 0.2 * horizon
    # A hair under the horizon, so that rounding cannot add a control tick.
    hold = horizon - max_duration - settle - 1e-9
    objective = mjx_hand.Objective.create(
        hand, max_duration=max_duration, settle=settle, hold=hold, remat=remat, backend="mjx"
    )
    if objective.num_steps != steps:
        raise ValueError(
            f"{steps} steps cannot be rolled out at ctrl_dt {objective.ctrl_dt} s and stride "
            f"{objective.stride} (the objective gives {objective.num_steps}); use a multiple of "
            f"{int(round(objective.ctrl_dt / hand.timestep)) * objective.stride}"
        )
    return objective


def make_inputs(hand, objective, batch, seed=0):
    """(durations (B, n-1), accels (B, n, J), points (B, n, J)) that fit ``objective``."""
    task = mjx_hand.default_task(hand)
    scale = 0.95 * objective.max_duration / float(np.sum(task.durations))
    rng = np.random.default_rng(seed)
    durations = np.broadcast_to(scale * task.durations, (batch, *task.durations.shape))
    # Time scaled by s and accelerations by 1 / s^2 is the same trajectory in
    # rescaled time: just as feasible. Larger accelerations stay feasible.
    factors = rng.uniform(1.0, 1.5, (batch, *task.accels.shape))
    accels = task.accels / scale**2 * factors
    points = np.broadcast_to(objective.points, (batch, *objective.points.shape))
    return tuple(jnp.asarray(x, jnp.float32) for x in (durations, accels, points))


def total_cost(objective):
    def total(accels, durations, points):
        return jnp.sum(objective.evaluate(durations, accels, points).cost.total)

    return total


def measure(fn, args, limit, repeats, device):
    """dict: compile_s, predicted, run_s, peak, status; never raises for memory errors."""
    out = {"compile_s": None, "predicted": None, "run_s": None, "peak": None, "status": "ok"}
    try:
        executable, lower_s, compile_s = compiled(fn, *args)
    except Exception as error:  # noqa: BLE001 - report memory errors, re-raise others
        if not is_out_of_memory(error):
            raise
        out["status"] = "out of memory (compile)"
        return out
    out["compile_s"] = lower_s + compile_s
    out["predicted"] = predicted_bytes(executable)
    if limit is not None and out["predicted"] is not None and out["predicted"] > limit:
        out["status"] = f"not run: predicted > {gb(limit)} GB"
        return out
    try:
        out["run_s"] = best_time(lambda: executable(*args), repeats, warmup=1)
        leaves = jax.tree.leaves(executable(*args))
        if not all(bool(jnp.all(jnp.isfinite(x))) for x in leaves):
            out["status"] = "non-finite"
        else:
            grads = [x for x in leaves if x.ndim > 0]
            if grads:
                out["status"] = f"ok, max abs gradient {float(jnp.max(jnp.abs(grads[0]))):.2e}"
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
    parser.add_argument(
        "--paths",
        default="remat,no-remat",
        help="the gradients to measure beside the forward: remat, no-remat or both",
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    args = parser.parse_args(argv)
    paths = {p.strip().replace("-", " ") for p in args.paths.split(",") if p.strip()}
    if not paths <= {"remat", "no remat"}:
        parser.error(f"--paths {args.paths!r}: the paths are remat and no-remat")
    horizons = [int(h) for h in args.horizons.split(",")]
    batch = args.batch
    if args.smoke:
        horizons, batch = [50], 2
        args.no_remat = "none"
    if "no remat" not in paths:
        no_remat = []
    elif args.no_remat == "all":
        no_remat = horizons
    elif args.no_remat == "none":
        no_remat = []
    else:
        no_remat = [int(h) for h in args.no_remat.split(",")]
    warnings.simplefilter("ignore")
    device = jax.devices()[0]
    limit = args.skip_run_above_bytes
    limit = device_limit_bytes(device) if limit is None else int(limit)
    hand = mjx_hand.Hand.load()
    objectives = {
        (steps, remat): make_objective(hand, steps, remat)
        for steps in horizons
        for remat in (True, False)
    }
    inputs = {steps: make_inputs(hand, objectives[steps, True], batch) for steps in horizons}
    feasible = {}
    for steps in horizons:
        durations, accels, points = inputs[steps]
        planned = jax.jit(lspb_jax.plan)(points, durations, accels)
        ok = jnp.all(planned.feasible, axis=-1) & (
            planned.duration <= objectives[steps, True].max_duration
        )
        feasible[steps] = int(jnp.sum(ok))

    today = datetime.date.today().isoformat()
    # The header first and each row as it ends, so a run cut short keeps its finished rows.
    print(
        f"# gradient through rollouts: mjx_hand.Objective on the default grasp, B={batch}, "
        f"ctrl_dt {objectives[horizons[0], True].ctrl_dt} s, stride "
        f"{objectives[horizons[0], True].stride} ticks, differentiable solver (iterations "
        f"{hand.mj_model.opt.iterations}), float32; feasible elements: "
        + ", ".join(f"{feasible[h]}/{batch} at {h} steps" for h in horizons)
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
    print("|---|---|---|---|---|---|---|---|---|", flush=True)
    names = {
        "forward": "forward (rollout + grasp_cost)",
        "remat": "value_and_grad, remat on",
        "no remat": "value_and_grad, remat off",
    }
    forward_s = {}

    def row(steps, path, r):
        run_s = r.get("run_s")
        if path == "forward":
            forward_s[steps] = run_s
        base = forward_s.get(steps)
        ratio = f"{run_s / base:.2f}" if run_s is not None and base else "-"
        compile_s = "-" if r.get("compile_s") is None else f"{r['compile_s']:.1f}"
        run = "-" if run_s is None else f"{run_s:.3f}"
        rate = "-" if run_s is None else f"{batch * steps / run_s / 1e6:.4f}"
        print(
            f"| {steps} | {names[path]} | {compile_s} | {run} | {rate} | {ratio} | "
            f"{gb(r.get('predicted'))} | {gb(r.get('peak'))} | {r['status']} |",
            flush=True,
        )

    # Remat first: the process peak (GPU) can only grow.
    for steps in horizons:
        args_ = (inputs[steps][1], inputs[steps][0], inputs[steps][2])  # accels, durations, points
        total = total_cost(objectives[steps, True])
        row(steps, "forward", measure(total, args_, limit, args.repeats, device))
        if "remat" in paths:
            r = measure(jax.value_and_grad(total), args_, limit, args.repeats, device)
            row(steps, "remat", r)
    failed_at = None
    for steps in horizons:
        if steps not in no_remat:
            continue
        if failed_at is not None:
            row(
                steps,
                "no remat",
                {"status": f"not compiled: over the limit already at {failed_at} steps"},
            )
            continue
        args_ = (inputs[steps][1], inputs[steps][0], inputs[steps][2])
        result = measure(
            jax.value_and_grad(total_cost(objectives[steps, False])),
            args_,
            limit,
            args.repeats,
            device,
        )
        row(steps, "no remat", result)
        if not result["status"].startswith("ok") and result["status"] != "non-finite":
            failed_at = steps


if __name__ == "__main__":
    main()
