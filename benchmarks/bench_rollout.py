"""Rollout throughput on the embedded hand: mjx_hand.rollout vs raw vmap(mjx.step), one run.

Physics steps per second (batch x steps / wall time) for
``mjx_hand.rollout`` (LSPB reference through the real-time generator every
control tick, 5 substeps per tick, outputs every 10 ticks) and for the raw
``jit(lax.scan(vmap(mjx.step)))`` on the same model, batch and number of
steps, with the control held. Compile time is reported separately (first
call minus a later one).

    python benchmarks/bench_rollout.py [--batch 64] [--steps 200]
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import lspb_jax
import mjx_hand
from mjx_hand.model import mjx

CLOSED = np.array([0, 0, 0.51, 0.37, 0.28, 0.47, 0.34, 0.26, 0, 0.51, 0.37, 0.28], np.float32)


def twice(fn):
    start = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - start
    start = time.perf_counter()
    jax.block_until_ready(fn())
    return first, time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=200)
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    hand = mjx_hand.Hand.load()
    B, steps = args.batch, args.steps
    ctrl_dt = 5 * hand.timestep
    rng = np.random.default_rng(0)
    points = np.stack([np.zeros(12, np.float32), CLOSED])[None].repeat(B, 0)
    durations = np.full((B, 1), 0.3, np.float32)
    bounds = np.asarray(lspb_jax.accel_bounds(points, durations)) + 1.0
    accels = (bounds * rng.uniform(1.2, 3.0, (B, 2, 12))).astype(np.float32)
    plan = lspb_jax.plan(points, durations, accels)
    horizon = steps * hand.timestep

    def ours():
        return mjx_hand.rollout(hand, plan, ctrl_dt=ctrl_dt, horizon=horizon, stride=10).q

    with jax.numpy_rank_promotion("allow"):
        data = mjx.make_data(hand.model)
        data = data.replace(qpos=jnp.asarray(hand.qpos0))
        batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (B, *x.shape)), data)
        ctrl = jnp.zeros((B, hand.mj_model.nu)).at[:, hand.actuator_ids].set(jnp.asarray(CLOSED))
        batch = batch.replace(ctrl=ctrl)

        @jax.jit
        def raw(model, d):
            def body(d, _):
                return jax.vmap(mjx.step, in_axes=(None, 0))(model, d), None

            return jax.lax.scan(body, d, None, length=steps)[0].qpos

        ours_first, ours_s = twice(ours)
        raw_first, raw_s = twice(lambda: raw(hand.model, batch))
    device = jax.devices()[0]
    print(
        f"# rollout throughput, default hand (12 joints, sphere), B={B}, {steps} physics steps "
        f"(dt {hand.timestep}, 5 substeps/tick), {device.device_kind}, jax {jax.__version__}"
    )
    print("| path | compile [s] | run [s] | M physics steps/s | vs raw |")
    print("|---|---|---|---|---|")
    rate = B * steps / ours_s
    raw_rate = B * steps / raw_s
    print(
        f"| mjx_hand.rollout (plan + generator + outputs) | {ours_first - ours_s:.1f} | {ours_s:.3f} | "
        f"{rate / 1e6:.3f} | {rate / raw_rate:.2f} |"
    )
    print(
        f"| raw jit(scan(vmap(mjx.step))) | {raw_first - raw_s:.1f} | {raw_s:.3f} | {raw_rate / 1e6:.3f} | 1 |"
    )


if __name__ == "__main__":
    main()
