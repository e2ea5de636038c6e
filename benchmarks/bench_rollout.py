"""Rollout throughput on the embedded hand: mjx_hand.rollout vs raw MJX vs CPU MuJoCo, one run.

Physics steps per second (batch x steps / wall time), for each batch size, of:

- ``mjx_hand.rollout`` (LSPB reference through the real-time generator every
  control tick, 5 substeps per tick, outputs every 10 ticks);
- the same plus the LSPB plan before it and ``mjx_hand.grasp_cost`` after it
  (fingertip targets of ``mjx_hand.default_task``): the whole forward
  objective;
- the raw ``jit(lax.scan(vmap(mjx.step)))`` on the same model, batch and
  number of steps, with the control held (the baseline: "vs raw");
- CPU MuJoCo's multithreaded ``mujoco.rollout`` (a persistent
  ``mujoco.rollout.Rollout`` pool of ``--nthread`` threads, default all
  cores) from the same initial state with the same held control, batches
  above ``--cpu-max-batch`` not run.

Compile time is reported separately (first call minus the best later one).

    python -m benchmarks.bench_rollout [--batch 64 | --batches 256,1024,4096,16384]
        [--steps 200] [--cpu-max-batch 4096] [--paths ours,objective,raw,cpu] [--smoke]

Each batch size's rows are printed as soon as they are measured.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

import lspb_jax
import mjx_hand
from benchmarks.timing import first_and_best as timed
from mjx_hand.model import mjx

CLOSED = np.array([0, 0, 0.51, 0.37, 0.28, 0.47, 0.34, 0.26, 0, 0.51, 0.37, 0.28], np.float32)


def make_plan_inputs(batch, seed=0):
    """(points, durations, accels): open to CLOSED in 0.3 s, random feasible blend accelerations."""
    rng = np.random.default_rng(seed)
    points = np.stack([np.zeros(12, np.float32), CLOSED])[None].repeat(batch, 0)
    durations = np.full((batch, 1), 0.3, np.float32)
    bounds = np.asarray(lspb_jax.accel_bounds(points, durations)) + 1.0
    accels = (bounds * rng.uniform(1.2, 3.0, (batch, 2, 12))).astype(np.float32)
    return points, durations, accels


def cpu_rollout_runner(hand, batch, steps, pool):
    """A function running ``batch`` CPU MuJoCo rollouts of ``steps`` steps with ``pool``."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = hand.qpos0
    d.ctrl[hand.actuator_ids] = CLOSED
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state0, spec)
    initial = np.tile(state0, (batch, 1))
    control = np.tile(d.ctrl.copy(), (batch, 1, 1))  # (B, 1, nu): held over all steps
    datas = [mujoco.MjData(m) for _ in range(pool.nthread)]
    out = np.empty((batch, steps, state0.size))  # allocated once, outside the timing

    def run():
        pool.rollout(m, datas, initial, control, nstep=steps, state=out)
        return out

    return run


class _Pool:
    def __init__(self, nthread):
        self.nthread = nthread
        self.rollout_object = mj_rollout.Rollout(nthread=nthread)

    def rollout(self, *args, **kwargs):
        return self.rollout_object.rollout(*args, **kwargs)

    def close(self):
        self.rollout_object.close()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=64, help="one batch size")
    parser.add_argument("--batches", default=None, help="comma-separated batch sizes (one run)")
    parser.add_argument("--steps", type=int, default=200, help="physics steps")
    parser.add_argument("--repeats", type=int, default=2, help="timed calls after the first")
    parser.add_argument(
        "--cpu-max-batch", type=int, default=4096, help="largest batch run on CPU MuJoCo"
    )
    parser.add_argument("--nthread", type=int, default=os.cpu_count(), help="CPU MuJoCo threads")
    parser.add_argument(
        "--paths", default="ours,objective,raw,cpu", help="which of ours,objective,raw,cpu to run"
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (CI)")
    args = parser.parse_args(argv)
    paths = [p.strip() for p in args.paths.split(",")]
    unknown = sorted(set(paths) - {"ours", "objective", "raw", "cpu"})
    if unknown or "raw" not in paths:
        parser.error(f"--paths: unknown {unknown}, or 'raw' (the baseline) missing: {args.paths}")
    batches = [int(b) for b in args.batches.split(",")] if args.batches else [args.batch]
    steps, repeats = args.steps, args.repeats
    if args.smoke:
        batches, steps, repeats = [2], 50, 1
    if steps % 50:
        parser.error(f"--steps must be a multiple of 50 (5 substeps x stride 10), got {steps}")
    warnings.simplefilter("ignore")
    hand = mjx_hand.Hand.load()
    ctrl_dt = 5 * hand.timestep
    horizon = steps * hand.timestep
    targets = np.asarray(mjx_hand.default_task(hand).targets, np.float32)
    plan_fn = jax.jit(lspb_jax.plan)
    cost_fn = jax.jit(
        lambda plan, result, targets: mjx_hand.grasp_cost(plan, result, targets).total
    )
    device = jax.devices()[0]
    today = datetime.date.today().isoformat()
    print(
        f"# rollout throughput, default hand (12 joints, sphere, solver iterations "
        f"{hand.mj_model.opt.iterations}), {steps} physics steps (dt {hand.timestep}, 5 substeps/tick)"
    )
    print(
        f"# MJX on {device.device_kind} ({device.platform}), jax {jax.__version__}, mujoco "
        f"{mujoco.__version__}; CPU MuJoCo mujoco.rollout on {platform.machine()}, "
        f"{args.nthread} threads ({os.cpu_count()} cores); {today}; best of {repeats} after the first call"
    )
    skipped = [B for B in batches if B > args.cpu_max_batch]
    if skipped and "cpu" in paths:
        print(
            f"# CPU MuJoCo not run at B={','.join(map(str, skipped))} "
            f"(above --cpu-max-batch {args.cpu_max_batch})"
        )
    print("| B | path | compile [s] | run [s] | M physics steps/s | vs raw MJX |")
    print("|---|---|---|---|---|---|", flush=True)
    names = {
        "ours": "mjx_hand.rollout (generator + outputs)",
        "objective": "plan + mjx_hand.rollout + grasp_cost",
        "raw": "raw jit(scan(vmap(mjx.step)))",
        "cpu": f"CPU MuJoCo mujoco.rollout, {args.nthread} threads",
    }
    pool = _Pool(args.nthread) if "cpu" in paths else None
    for B in batches:
        points, durations, accels = make_plan_inputs(B)
        plan = plan_fn(points, durations, accels)
        tips = jnp.broadcast_to(jnp.asarray(targets), (B, *targets.shape))

        def ours(plan=plan):
            return mjx_hand.rollout(hand, plan, ctrl_dt=ctrl_dt, horizon=horizon, stride=10).q

        def objective(points=points, durations=durations, accels=accels, tips=tips):
            plan = plan_fn(points, durations, accels)
            result = mjx_hand.rollout(hand, plan, ctrl_dt=ctrl_dt, horizon=horizon, stride=10)
            return cost_fn(plan, result, tips)

        results = {}
        with jax.numpy_rank_promotion("allow"):
            data = mjx.make_data(hand.model)
            data = data.replace(qpos=jnp.asarray(hand.qpos0))
            batch = jax.tree.map(lambda x, B=B: jnp.broadcast_to(x, (B, *x.shape)), data)
            ctrl = (
                jnp.zeros((B, hand.mj_model.nu)).at[:, hand.actuator_ids].set(jnp.asarray(CLOSED))
            )
            batch = batch.replace(ctrl=ctrl)

            @jax.jit
            def raw(model, d):
                def body(d, _):
                    return jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None

                return jax.lax.scan(body, d, None, length=steps)[0].qpos

            results["raw"] = timed(lambda batch=batch: raw(hand.model, batch), repeats)
            if "ours" in paths:
                results["ours"] = timed(ours, repeats)
            if "objective" in paths:
                results["objective"] = timed(objective, repeats)
        if "cpu" in paths and B <= args.cpu_max_batch:
            run = cpu_rollout_runner(hand, B, steps, pool)
            results["cpu"] = timed(run, repeats)
        raw_rate = B * steps / results["raw"][1]
        for key in ("ours", "objective", "raw", "cpu"):
            if key not in results:
                continue
            first, best = results[key]
            rate = B * steps / best
            compile_s = "-" if key == "cpu" else f"{first - best:.1f}"
            print(
                f"| {B} | {names[key]} | {compile_s} | {best:.4f} | {rate / 1e6:.4f} | "
                f"{rate / raw_rate:.2f} |",
                flush=True,
            )
        del batch, plan
    if pool is not None:
        pool.close()


if __name__ == "__main__":
    main()
