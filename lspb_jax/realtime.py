"""The real-time reference generator: an ``init``/``step`` pair (the seed's algorithm).

A controller calls :func:`step` once per control cycle with the global time
since the start of the motion. The state holds, per joint, the current
segment index and its start time. A step advances across as many segments as
the elapsed time has passed (one control period may skip several short
segments), evaluates the current segment's quadratic, and after the last
segment holds the end point with zero velocity. For a feasible plan and
non-decreasing times, the output equals :func:`lspb_jax.evaluate` at the same
times up to float rounding (both use the same segment polynomials).

Segment start times are read from the plan, not accumulated, so no rounding
builds up over a long motion. ``step`` is jit-compiled once per plan shape.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lspb_jax.sample import Sample
from lspb_jax.types import Plan


class RealtimeState(NamedTuple):
    """Generator state for a batch of plans."""

    segment: jax.Array
    """(..., J) int32 index of the current segment; ``S`` once the motion is over."""
    segment_start: jax.Array
    """(..., J) start time of the current segment [s] (``duration`` once over)."""


def init(plan: Plan) -> RealtimeState:
    """The state at the start of the motion: segment 0, starting at t = 0."""
    shape = plan.feasible.shape
    return RealtimeState(jnp.zeros(shape, jnp.int32), jnp.zeros(shape, plan.points.dtype))


def step(plan: Plan, state: RealtimeState, time: ArrayLike) -> tuple[Sample, RealtimeState]:
    """Reference position, velocity and acceleration at global ``time``.

    Args:
      plan: a :class:`~lspb_jax.Plan` with batch shape ``(...)``.
      state: the previous :class:`RealtimeState` (from :func:`init` or ``step``).
      time: scalar or ``(...)`` time since the start of the motion [s],
        normally non-decreasing from call to call (a backward step is
        answered for its own time).

    Returns:
      ``(Sample of (..., J) arrays, new state)``.
    """
    # A strongly typed time, so a Python float and a float32 array share one
    # compilation; NumPy converts a Python scalar far faster than jnp.asarray.
    if isinstance(time, jax.Array):
        time = time.astype(plan.points.dtype)
    else:
        time = np.asarray(time, plan.points.dtype)
    return advance(plan, state, time)


@jax.jit
def advance(plan: Plan, state: RealtimeState, time: jax.Array) -> tuple[Sample, RealtimeState]:
    num_segments = plan.num_segments
    time = jnp.broadcast_to(time[..., None], state.segment_start.shape)  # (..., J)
    ends = plan.segment_end_times

    def pick(table: jax.Array, index: jax.Array) -> jax.Array:
        index = jnp.minimum(index, num_segments - 1)[..., None, :]
        return jnp.take_along_axis(table, index, axis=-2)[..., 0, :]

    # The segment holding `time` is the count of segment ends <= time (ends are
    # non-decreasing; one period may skip several). It is found afresh each tick,
    # so a time that steps backwards gets its own segment, exactly as evaluate().
    segment = jnp.sum(time[..., None, :] >= ends, axis=-2, dtype=state.segment.dtype)
    u = time - pick(plan.anchor_times, segment)
    velocity = pick(plan.anchor_velocities, segment)
    accel = pick(plan.segment_accels, segment)
    q = pick(plan.anchor_positions, segment) + u * (velocity + 0.5 * accel * u)
    qd = velocity + accel * u
    done = segment >= num_segments
    before = time < 0.0
    q = jnp.where(done, plan.points[..., -1, :], jnp.where(before, plan.points[..., 0, :], q))
    hold = done | before
    sample = Sample(q, jnp.where(hold, 0.0, qd), jnp.where(hold, 0.0, accel))
    start = jnp.where(done, ends[..., -1, :], pick(plan.segment_start_times, segment))
    return sample, RealtimeState(segment, start)


def stream(
    plan: Plan, control_dt: ArrayLike, num_ticks: int, *, start_time: ArrayLike = 0.0
) -> Sample:
    """The generator's output at ``start_time + k * control_dt``, ``k < num_ticks``.

    Runs :func:`step` in a ``lax.scan``, as a controller would tick it.

    Args:
      plan: a :class:`~lspb_jax.Plan` with batch shape ``(...)``.
      control_dt: control period [s].
      num_ticks: number of ticks (static).
      start_time: time of the first tick [s] (>= 0).

    Returns:
      ``Sample`` of arrays ``(..., num_ticks, J)``, laid out like
      :func:`lspb_jax.evaluate`.
    """
    return _stream(plan, control_dt, start_time, num_ticks)


@functools.partial(jax.jit, static_argnames="num_ticks")
def _stream(plan: Plan, control_dt, start_time, num_ticks: int) -> Sample:
    dtype = plan.points.dtype
    # Tick times as k * dt (not accumulated), so no rounding builds up.
    times = jnp.asarray(start_time, dtype) + jnp.arange(num_ticks, dtype=dtype) * jnp.asarray(
        control_dt, dtype
    )

    def tick(state, time):
        sample, state = advance(plan, state, time)
        return state, sample

    _, samples = jax.lax.scan(tick, init(plan), times)
    return jax.tree.map(lambda x: jnp.moveaxis(x, 0, -2), samples)
