"""Sampling a plan at arbitrary times, without gathers or branches.

Each segment ``s`` is a quadratic about its anchor,
``q_s(t) = p_s + v_s u + a_s u^2 / 2`` with ``u = t - anchor_s``. A sample
takes the last segment whose start time is ``<= t`` (so ``qdd`` is
right-continuous at a switch and zero-length segments are skipped; a line after a
closed blend starts one ulp late, so a sample there takes the blend); before
0 it holds the first point, from ``duration`` on the last point with zero
velocity and acceleration. Written as a chain of selects over the ``S``
segments (a static Python loop), it fuses into one elementwise kernel: O(S)
arithmetic per sample, which for hand-sized ``n`` is cheaper than locating the
segment and gathering its coefficients.

On a CUDA GPU, when the whole batch shares one time grid ``t`` (T,), the
same computation runs as one Pallas kernel (:mod:`lspb_jax.evaluate_kernel`)
that visits only the segments each block of samples can meet; its values are
the pure-JAX path's, and its derivatives are the pure-JAX path's by
construction (a ``jax.custom_jvp`` whose tangents come from that path, so
``grad`` runs the pure-JAX backward). The pure-JAX path below stays the
reference and the path on every other backend.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lspb_jax import _numerics, _validate, evaluate_kernel
from lspb_jax.sample import Sample
from lspb_jax.types import Plan


def evaluate(plan: Plan, t: ArrayLike) -> Sample:
    """Position, velocity and acceleration of every trajectory at times ``t``.

    Args:
      plan: a :class:`~lspb_jax.Plan` with batch shape ``(...)``.
      t: times [s]: ``(T,)`` (one grid for the whole batch), ``(..., T)`` (a
        grid per batch element; leading dimensions broadcast against the
        plan's), or a scalar.

    Returns:
      ``Sample`` of arrays ``(..., T, J)`` (``(..., J)`` for scalar ``t``).
      Position and velocity are continuous across every switch; at
      ``t >= plan.duration`` the trajectory is exactly at the last point with
      zero velocity. Infeasible joints (``~plan.feasible``) give finite,
      meaningless values.
    """
    t = _times(plan, t, jnp)
    if t.ndim == 0:  # a scalar time: as one sample
        return jax.tree.map(lambda x: x[..., 0, :], evaluate(plan, t[None]))
    if evaluate_kernel.supported(plan, t):
        return _evaluate_on_grid(plan, t)
    return select_chain(plan, t)


def _times(plan: Plan, t, xp):
    """``t`` as a float array of ``xp`` in the plan's dtype: 0-d for a scalar, else
    ``(..., T)`` with as many leading dimensions as the plan's batch; ValueErrors for
    integer times, non-finite concrete ones and batch shapes that do not fit."""
    t = _validate.as_float_array(t, "t", plan.points.dtype, xp)
    batch = plan.batch_shape
    if _validate.is_concrete(t):
        _validate.check_finite("t", t)
    if t.ndim == 0:
        return t
    if t.ndim - 1 > len(batch):
        raise ValueError(
            f"t has shape {t.shape}; expected (T,) or (..., T) with batch dimensions "
            f"broadcastable to the plan's {batch}"
        )
    t = t.reshape((1,) * (len(batch) + 1 - t.ndim) + t.shape)
    try:
        np.broadcast_shapes(t.shape[:-1], batch)
    except ValueError:
        raise ValueError(
            f"t has batch dimensions {t.shape[:-1]} that do not broadcast with the plan's {batch}"
        ) from None
    return t


@jax.custom_jvp
def _evaluate_on_grid(plan: Plan, t: jax.Array) -> Sample:
    """One shared grid: the Pallas kernel when lowered for CUDA, else the pure-JAX path."""
    return jax.lax.platform_dependent(
        plan, t, cuda=evaluate_kernel.evaluate_kernel, default=select_chain
    )


@_evaluate_on_grid.defjvp
def _evaluate_on_grid_jvp(primals, tangents):
    # Values from the kernel, derivatives from the pure-JAX path (whose
    # transpose is then the backward pass of jax.grad).
    _, tangents_out = jax.jvp(select_chain, primals, tangents)
    return _evaluate_on_grid(*primals), tangents_out


def _select_chain(plan: Plan, t) -> Sample:
    """The pure-JAX path (the reference, and the path off CUDA): ``t`` as :func:`evaluate`
    reshapes it, ``(..., T)`` with as many leading dimensions as the plan's batch. In NumPy
    when the plan and ``t`` are NumPy arrays (:func:`evaluate_numpy`)."""
    xp = _numerics.namespace(t, *plan)
    t = t[..., :, None]  # (..., T, 1)

    def segment(x: jax.Array, s: int) -> jax.Array:
        return x[..., s : s + 1, :]  # (..., 1, J)

    # Select the active segment's coefficients (a chain of selects: the later
    # segment wins), then evaluate one quadratic per sample.
    shape = np.broadcast_shapes(t.shape, plan.points[..., :1, :].shape)
    anchor = xp.zeros(shape, plan.points.dtype)
    position = xp.broadcast_to(plan.points[..., :1, :], shape)
    velocity = accel = anchor
    for s in range(plan.num_segments):
        active = t >= segment(plan.segment_start_times, s)
        anchor = xp.where(active, segment(plan.anchor_times, s), anchor)
        position = xp.where(active, segment(plan.anchor_positions, s), position)
        velocity = xp.where(active, segment(plan.anchor_velocities, s), velocity)
        accel = xp.where(active, segment(plan.segment_accels, s), accel)
    done = t >= plan.duration[..., None, None]
    position = xp.where(done, plan.points[..., -1:, :], position)
    velocity = xp.where(done, 0.0, velocity)
    accel = xp.where(done, 0.0, accel)
    # Before 0 (no segment active) and after the end, u multiplies zeros.
    u = xp.where(done, 0.0, t - anchor)
    q = position + u * (velocity + 0.5 * accel * u)
    qd = velocity + accel * u
    qdd = accel
    return Sample(q, qd, qdd)


select_chain = jax.jit(_select_chain)


def evaluate_numpy(plan: Plan, t: ArrayLike) -> Sample:
    """:func:`evaluate` on the host in NumPy, for a plan of NumPy arrays
    (:func:`lspb_jax.plan_numpy`): the same arithmetic and checks, no compile.

    ``t``: ``(T,)``, ``(..., T)`` or a scalar, as for :func:`evaluate`, taken in the
    plan's dtype. Returns ``Sample`` of NumPy arrays.
    """
    if any(isinstance(x, jax.Array) for x in plan):
        raise ValueError("evaluate_numpy takes a plan of NumPy arrays (lspb_jax.plan_numpy)")
    times = _times(plan, t, np)
    if times.ndim == 0:
        return Sample(*(x[..., 0, :] for x in evaluate_numpy(plan, times[None])))
    grid = times.reshape(-1)
    if grid.size == times.shape[-1] and np.all(grid[1:] >= grid[:-1]):
        return _on_ascending_grid(plan, grid)
    return _select_chain(plan, times)


def _on_ascending_grid(plan: Plan, t: np.ndarray, chunk: int = 1024) -> Sample:
    """:func:`_select_chain` in NumPy for one ascending grid ``t (T,)``, bit for bit, in
    fewer passes: each sample's segment by counting, then one gather per coefficient
    (the chain's 4 selects per segment cost 10x XLA's time at B=4096).

    The chain takes the last segment whose start is ``<= t``. With the suffix minima
    ``m_s = min(starts[s:])``, nondecreasing in ``s``, that is the number of ``m_s <= t``
    minus one, for starts in any order. Row 0 of each coefficient table is the chain's
    value before every segment (the first point, at rest, anchored at 0); row ``S + 1``
    is its value from ``duration`` on (the last point, at rest), where the chain's
    ``u = 0`` and this path's ``u = t`` give the same bits (both multiply zeros, and
    ``t > 0`` there).
    """
    batch, T = plan.batch_shape, t.shape[0]
    flat = Plan(*(x.reshape(-1, *x.shape[len(batch) :]) for x in plan))
    B, S, J = flat.segment_start_times.shape
    out = [np.empty((B, T, J), flat.points.dtype) for _ in range(3)]
    times = t[None, :, None]
    for begin in range(0, B, chunk):  # bounded temporaries
        rows = slice(begin, min(begin + chunk, B))
        starts = flat.segment_start_times[rows]
        b = starts.shape[0]
        suffix_min = np.minimum.accumulate(starts[:, ::-1], axis=1)[:, ::-1]
        count = np.zeros((b, T, J), np.min_scalar_type(S + 1))  # 0 ... S + 1
        for s in range(S):
            count += times >= suffix_min[:, s : s + 1, :]
        count[np.broadcast_to(times >= flat.duration[rows, None, None], count.shape)] = S + 1
        index = count.astype(np.intp) * J  # (the count's small type would overflow)
        index += np.arange(b)[:, None, None] * ((S + 2) * J) + np.arange(J)

        def gather(first, segments, last, index=index):
            table = np.concatenate([first, segments, last], axis=1)  # (b, S + 2, J)
            return np.take(table.reshape(-1), index)

        zero = np.zeros((b, 1, J), flat.points.dtype)
        points = flat.points[rows]
        anchor = gather(zero, flat.anchor_times[rows], zero)
        position = gather(points[:, :1], flat.anchor_positions[rows], points[:, -1:])
        velocity = gather(zero, flat.anchor_velocities[rows], zero)
        accel = gather(zero, flat.segment_accels[rows], zero)
        u = times - anchor
        out[0][rows] = position + u * (velocity + 0.5 * accel * u)
        out[1][rows] = velocity + accel * u
        out[2][rows] = accel
    return Sample(*(x.reshape(*batch, T, J) for x in out))
