"""Forward evaluation on the two backends, in one run: C MuJoCo threads against MJX.

On the embedded hand's default task (the demo's objective: close, lift 6 cm,
hold), for each batch size ``B``:

- **raw** ``mujoco.rollout``: the hand's model, ``B`` elements of the
  objective's number of physics steps from its initial state (warm start
  zero, as the backend's), controls built beforehand, a persistent pool of
  every thread (the baseline);
- ``Objective(backend="mujoco")``: plan, reference at every tick, controls,
  ``mujoco.rollout`` with the recording sensors, grasp cost. Raw and backend
  calls alternate, ``--repeats`` rounds of one each after a warm-up; the
  throughput ratio is the median over rounds of raw's time over the
  backend's (this 2-core machine's speed drifts by more than the effect
  within minutes), with its 95% bootstrap interval over rounds, the times
  the best of each;
- ``Objective(backend="mjx")``: the first call (compile included) and the
  best later one.

Then a 64-setting sweep (an 8 x 8 grid of the demo's two acceleration
factors), end to end from a cold start on each backend (MJX's compile
included), with its costs compared.

Prints a table and writes ``--out`` (JSON). Ratios are within this run.

    python -m benchmarks.bench_backends [--batches 64,1024] [--mjx-max-batch 1024] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import jax
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

import lspb_jax
import mjx_hand
from benchmarks.timing import alternating, first_and_best, timed
from mjx_hand import control
from mjx_hand.cpu_rollout import open_loop_inputs, threads
from mjx_hand.objective import Objective
from mjx_hand.search import bootstrap_median
from mjx_hand.sweep import Axis, sweep


def settings(task, batch, seed=0):
    """(durations, accels): the task's, blend accelerations scaled by factors in [1, 4]."""
    rng = np.random.default_rng(seed)
    factor = np.exp(rng.uniform(0.0, np.log(4.0), (batch, task.accels.shape[0], 1)))
    durations = np.broadcast_to(task.durations, (batch, len(task.durations))).astype(np.float32)
    return durations, (task.accels * factor).astype(np.float32)


def raw_rollout(hand, objective, durations, accels, pool):
    """A call of the bare ``mujoco.rollout`` of the same plans' open-loop inputs (built
    here, not timed), on the hand's own model (no recording sensors)."""
    planned = jax.jit(lspb_jax.plan)(
        objective.points[None].repeat(len(durations), 0), durations, accels
    )
    config = control.make_config(
        hand, float(np.max(planned.duration)), ctrl_dt=objective.ctrl_dt, horizon=objective.horizon,
        stride=objective.stride, velocity_feedforward=False, lift_height=objective.lift_height,
        lift_start=objective.lift_start, lift_duration=objective.lift_duration, remat=False,
        differentiable=False, max_speed=100.0,
    )  # fmt: skip
    inputs = open_loop_inputs(hand, planned, config)
    controls = np.repeat(inputs.controls, config.substeps, axis=1)
    m = hand.mj_model
    datas = [mujoco.MjData(m) for _ in range(threads())]
    warmstart = np.zeros((len(durations), m.nv))  # as the backend starts

    def call():
        pool.rollout([m] * len(durations), datas, inputs.initial, controls,
                     control_spec=inputs.control_spec, initial_warmstart=warmstart)  # fmt: skip

    return call


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batches", default="64,1024")
    p.add_argument("--mjx-max-batch", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=3,
                   help="alternating rounds of raw and backend calls per batch size")  # fmt: skip
    p.add_argument("--sweep", type=int, default=64, help="settings in the end-to-end sweep (k^2)")
    p.add_argument("--out", default=None)
    p.add_argument("--smoke", action="store_true",
                   help="tiny sizes: B=2, one round, no MJX row, a 4-setting sweep")  # fmt: skip
    args = p.parse_args(argv)
    if args.smoke:
        args.batches, args.mjx_max_batch, args.repeats, args.sweep = "2", 0, 1, 4

    hand = mjx_hand.Hand.load()
    task = mjx_hand.default_task(hand)
    base = Objective.create(hand, task, lift_height=0.06, differentiable=False)
    on = {name: base.with_backend(name) for name in ("mujoco", "mjx")}
    steps = base.num_steps
    info = {
        "machine": platform.processor() or platform.machine(),
        "cpu_threads": threads(),
        "jax_device": str(jax.devices()[0].device_kind),
        "physics_steps_per_rollout": steps,
        "rows": [],
    }
    print(f"{steps} physics steps per rollout; C MuJoCo on {threads()} threads; "
          f"MJX on {info['jax_device']}")  # fmt: skip
    print("| B | raw mujoco.rollout [s] | backend mujoco [s] | mujoco / raw throughput, median over rounds [95% CI] "
          "| backend mjx first call [s] | mjx later call [s] | mjx / mujoco time |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    with mj_rollout.Rollout(nthread=threads()) as pool:
        for batch in [int(b) for b in args.batches.split(",")]:
            durations, accels = settings(task, batch)
            raw_call = raw_rollout(hand, base, durations, accels, pool)

            def backend_call(d=durations, a=accels):
                return on["mujoco"](d, a).cost.total

            cpu_first = timed(backend_call)[
                1
            ]  # the first call: builds the recording model (nothing compiles)
            raw_call()  # the pool's threads and pages warm
            raws, cpus = alternating(raw_call, backend_call, args.repeats)
            raw, cpu = float(np.min(raws)), float(np.min(cpus))
            ratio, low, high = (float(x) for x in bootstrap_median(raws / cpus))  # per round
            row = {"batch": batch, "raw_mujoco_s": raw, "mujoco_first_s": cpu_first, "mujoco_s": cpu,
                   "mujoco_over_raw_throughput": ratio,
                   "mujoco_over_raw_per_round": (raws / cpus).tolist(),
                   "mujoco_over_raw_ci95": [low, high],
                   "raw_msteps_per_s": batch * steps / raw / 1e6}  # fmt: skip
            if batch <= args.mjx_max_batch:
                first, best = first_and_best(
                    lambda d=durations, a=accels: on["mjx"](d, a).cost.total,
                    max(1, args.repeats - 1),
                )
                row.update(mjx_first_s=first, mjx_s=best, mjx_over_mujoco_time=best / cpu)
            info["rows"].append(row)
            mjx_cells = (
                f"{row['mjx_first_s']:.2f} | {row['mjx_s']:.3f} | {row['mjx_over_mujoco_time']:.2f}"
                if "mjx_s" in row
                else "not run | - | -"
            )
            print(f"| {batch} | {raw:.3f} | {cpu:.3f} | {ratio:.3f} [{low:.3f}, {high:.3f}] "
                  f"| {mjx_cells} |", flush=True)  # fmt: skip

    # The 64-setting sweep, cold on each backend (fresh objectives: nothing compiled for them).
    side = int(round(np.sqrt(args.sweep)))
    n = task.points.shape[0]
    axes = (
        Axis("start_blend", 1.0, 4.0, points=(0,)),
        Axis("later_blends", 1.0, 4.0, points=tuple(range(1, n))),
    )
    results, seconds = {}, {}
    for name in ("mujoco", "mjx"):
        jax.clear_caches()
        fresh = Objective.create(hand, task, lift_height=0.06, differentiable=False, backend=name)
        results[name], seconds[name] = timed(
            lambda fresh=fresh: sweep(fresh, axes, num=side**2, method="grid", durations=task.durations,
                                      accels=task.accels, chunk_size=side**2, progress=False)
        )  # fmt: skip
    relative = np.abs(results["mujoco"].total - results["mjx"].total) / np.abs(results["mjx"].total)
    info["sweep"] = {
        "settings": side**2,
        "mujoco_s": seconds["mujoco"],
        "mjx_s_including_compile": seconds["mjx"],
        "mjx_over_mujoco_time": seconds["mjx"] / seconds["mujoco"],
        "cost_relative_difference_median": float(np.median(relative)),
        "cost_relative_difference_max": float(np.max(relative)),
        "same_best_setting": bool(results["mujoco"].best == results["mjx"].best),
    }
    s = info["sweep"]
    print(f"\n{side**2}-setting sweep, cold: mujoco {s['mujoco_s']:.2f} s, mjx {s['mjx_s_including_compile']:.1f} s "
          f"(compile included): {s['mjx_over_mujoco_time']:.0f}x; costs differ by median "
          f"{s['cost_relative_difference_median']:.2g}, max {s['cost_relative_difference_max']:.2g} (relative); "
          f"same best setting: {s['same_best_setting']}")  # fmt: skip
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(info, f, indent=1)
    return info


if __name__ == "__main__":
    main()
