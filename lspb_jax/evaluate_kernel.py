"""A Pallas (Triton) GPU kernel for :func:`lspb_jax.evaluate` on one shared time grid.

Dimensions: ``B`` trajectories (the plan's batch, flattened), ``T`` samples,
``J`` joints, ``S = 2n - 1`` segments per joint; ``L`` lanes, ``J`` rounded up
to a power of two (Triton's tensors have power-of-two sizes).

Each program owns one trajectory and one block of ``block_samples``
consecutive samples of the shared grid ``t`` (T,), as a tile
(block_samples, L). It reads the block's smallest and largest time, finds for
every joint the first and last segment that can be active in the block (the
last segment starting at or before the smallest time, and at or before the
largest), and runs the select chain of :func:`lspb_jax.evaluate` only over
that range of segments, with each segment's coefficients loaded once per
program as an (L,) row. When ``t`` is sorted a block of a few hundred samples
meets one to three of the ``S`` segments, so the per-sample work no longer
grows with ``n``. The result equals the pure-JAX path's to the bit: a segment
skipped at the low end is overridden, for every sample of the block, by the
one that starts the range (it is active from the block's smallest time on),
and a segment skipped at the high end starts after the block's largest time;
neither argument needs ``t`` sorted or the start times monotone. q, qd and
qdd are then computed by the same expressions, in the same order, as the
pure-JAX path and written in one pass (masked to the J real lanes and the T
real samples).

The kernel is the forward pass only; :func:`evaluate` wraps it in a
``jax.custom_jvp`` whose tangents are the pure-JAX path's, so ``jax.grad``
runs the pure-JAX backward and ``jax.jvp``/``jacfwd`` still work.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from lspb_jax.sample import Sample
from lspb_jax.types import Plan

BLOCK_SAMPLES = 128
"""Samples per program (a power of two). 128 with 4 warps was the fastest of the five
configurations measured on an H200 (2026-12-17, J=12, n=5, T=1000, float32): 77% of a fill's
write rate at B=65536 and 64% at 16384, against 58% and 55% with 256 (BENCHMARKS.md
section 9)."""
NUM_WARPS = 4
"""Warps per program."""
MAX_JOINTS = 128
"""Largest J the kernel takes (the tile is (block_samples, next power of two of J))."""


def supported(plan: Plan, t: jax.Array) -> bool:
    """Whether the kernel takes these shapes: one time grid for the batch, J <= MAX_JOINTS.

    ``t`` is the reshaped grid of :func:`lspb_jax.evaluate`, ``(1, ..., 1, T)``.
    """
    shared = all(d == 1 for d in t.shape[:-1])
    floating = t.dtype in (jnp.float32, jnp.float64)
    return shared and floating and plan.num_joints <= MAX_JOINTS and t.shape[-1] > 0


def _kernel(
    t_ref,
    start_ref,
    anchor_time_ref,
    anchor_position_ref,
    anchor_velocity_ref,
    accel_ref,
    points_ref,
    duration_ref,
    q_ref,
    qd_ref,
    qdd_ref,
    *,
    num_samples: int,
    num_joints: int,
    num_segments: int,
    block_samples: int,
    lanes: int,
):
    # int32 indices throughout (with x64 on, a Python int would become int64,
    # which the interpreter cannot mix with the int32 program id).
    row0 = pl.program_id(1).astype(jnp.int32) * block_samples
    lane0 = jnp.int32(0)
    rows = row0 + lax.broadcasted_iota(jnp.int32, (block_samples,), 0)
    row_ok = rows < num_samples
    cols = lax.broadcasted_iota(jnp.int32, (lanes,), 0)
    col_ok = cols < num_joints
    t = plgpu.load(t_ref.at[pl.ds(row0, block_samples)], mask=row_ok, other=0.0)
    t_low = jnp.min(jnp.where(row_ok, t, jnp.inf))
    t_high = jnp.max(jnp.where(row_ok, t, -jnp.inf))

    def row(ref, s):  # (L,) coefficients of segment s (or point s); padding lanes 0
        s = jnp.asarray(s, jnp.int32)  # a Python int index fails in interpret mode
        return plgpu.load(ref.at[s, pl.ds(lane0, lanes)], mask=col_ok, other=0.0)

    # The range of segments that can be active in this block, per joint, then
    # over the real joints.
    first = jnp.zeros((lanes,), jnp.int32)
    last = jnp.full((lanes,), -1, jnp.int32)
    for s in range(num_segments):
        start = row(start_ref, s)
        first = jnp.where(start <= t_low, s, first)
        last = jnp.where(start <= t_high, s, last)
    first = jnp.min(jnp.where(col_ok, first, num_segments))
    last = jnp.max(jnp.where(col_ok, last, -1))

    t = t[:, None]  # (block_samples, 1)
    shape = (block_samples, lanes)
    zero = jnp.zeros(shape, t.dtype)
    position = jnp.broadcast_to(row(points_ref, 0)[None, :], shape)

    def segment(s, carry):
        anchor, position, velocity, accel = carry
        active = t >= row(start_ref, s)[None, :]
        anchor = jnp.where(active, row(anchor_time_ref, s)[None, :], anchor)
        position = jnp.where(active, row(anchor_position_ref, s)[None, :], position)
        velocity = jnp.where(active, row(anchor_velocity_ref, s)[None, :], velocity)
        accel = jnp.where(active, row(accel_ref, s)[None, :], accel)
        return anchor, position, velocity, accel

    anchor, position, velocity, accel = lax.fori_loop(
        first, last + 1, segment, (zero, position, zero, zero)
    )
    # The same expressions, in the same order, as lspb_jax.evaluate.select_chain.
    done = t >= duration_ref[...]
    position = jnp.where(done, row(points_ref, points_ref.shape[0] - 1)[None, :], position)
    velocity = jnp.where(done, 0.0, velocity)
    accel = jnp.where(done, 0.0, accel)
    u = jnp.where(done, 0.0, t - anchor)
    q = position + u * (velocity + 0.5 * accel * u)
    qd = velocity + accel * u
    qdd = accel
    mask = row_ok[:, None] & col_ok[None, :]
    for ref, value in ((q_ref, q), (qd_ref, qd), (qdd_ref, qdd)):
        plgpu.store(ref.at[pl.ds(row0, block_samples), pl.ds(lane0, lanes)], value, mask=mask)


@functools.partial(jax.jit, static_argnames=("block_samples", "num_warps", "interpret"))
def evaluate_kernel(
    plan: Plan,
    t: jax.Array,
    *,
    block_samples: int = BLOCK_SAMPLES,
    num_warps: int = NUM_WARPS,
    interpret: bool = False,
) -> Sample:
    """The kernel's ``Sample`` of arrays ``(..., T, J)`` for a plan and one shared grid.

    Args:
      plan: a :class:`~lspb_jax.Plan` with batch shape ``(...)``.
      t: (T,) or (1, ..., 1, T) times [s], of the plan's dtype.
      block_samples: samples per program, a power of two.
      num_warps: Triton warps per program.
      interpret: run in Pallas's interpreter (any backend; what the CPU tests use).
    """
    if block_samples & (block_samples - 1):
        raise ValueError(f"block_samples must be a power of two; got {block_samples}")
    if not supported(plan, t):
        raise ValueError(
            f"evaluate_kernel needs one time grid (T,) for the batch and J <= {MAX_JOINTS}; "
            f"got t of shape {t.shape} and J = {plan.num_joints}"
        )
    batch, n, J, S = plan.batch_shape, plan.num_points, plan.num_joints, plan.num_segments
    T = t.shape[-1]
    B = math.prod(batch)
    lanes = pl.next_power_of_2(J)
    t = t.reshape(T).astype(plan.points.dtype)

    def flat(x, rows):
        return x.reshape(B, rows, J)

    tables = [
        flat(plan.segment_start_times, S),
        flat(plan.anchor_times, S),
        flat(plan.anchor_positions, S),
        flat(plan.anchor_velocities, S),
        flat(plan.segment_accels, S),
        flat(plan.points, n),
    ]
    duration = plan.duration.reshape(B)

    def per_trajectory(rows):
        return pl.BlockSpec((None, rows, J), lambda b, k: (b, 0, 0))

    out = jax.ShapeDtypeStruct((B, T, J), plan.points.dtype)
    kernel = functools.partial(
        _kernel,
        num_samples=T,
        num_joints=J,
        num_segments=S,
        block_samples=block_samples,
        lanes=lanes,
    )
    q, qd, qdd = pl.pallas_call(
        kernel,
        out_shape=(out, out, out),
        grid=(B, pl.cdiv(T, block_samples)),
        in_specs=[
            pl.BlockSpec((T,), lambda b, k: (0,)),
            *[per_trajectory(S)] * 5,
            per_trajectory(n),
            pl.BlockSpec((None,), lambda b, k: (b,)),
        ],
        out_specs=[pl.BlockSpec((None, T, J), lambda b, k: (b, 0, 0))] * 3,
        compiler_params=plgpu.CompilerParams(num_warps=num_warps, num_stages=1),
        interpret=interpret,
        name="lspb_evaluate",
    )(t, *tables, duration)
    return Sample(*(x.reshape(*batch, T, J) for x in (q, qd, qdd)))
