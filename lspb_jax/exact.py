"""Passing exactly through interior via points: pseudo via points (Craig, ch. 7).

Craig's blends cut the corner at each interior via point. To pass exactly
through point ``k`` at its nominal time ``T_k``, two pseudo via points are put
on either side of it, on the line through ``(T_k, q_k)`` with the pass
velocity ``v = (v_in + v_out) / 2`` (the mean of the chord velocities of the
neighbouring segments)::

    (T_k - d, q_k - v d),   (T_k, q_k),   (T_k + d, q_k + v d),
    d = pass_fraction * min(td_{k-1}, td_k)

The three points are collinear and equally spaced in time, so the two lines
meeting at ``q_k`` have the same velocity and the blend there has zero length:
the trajectory is on a straight line through ``(T_k, q_k)``. Craig's ordinary
feasibility check on the expanded points (every linear time ``>= 0``) is then
exactly the condition that the pseudo blends end before ``T_k``: a feasible
expanded plan passes through ``q_k`` at ``T_k`` up to rounding. The total
duration and the other via times are unchanged, and everything stays smooth
in the inputs, so the core's continuity, limit and gradient guarantees carry
over.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike


def exact_via_points(
    points: ArrayLike,
    durations: ArrayLike,
    accels: ArrayLike,
    exact: bool | tuple[bool, ...] = True,
    *,
    pass_fraction: float = 0.25,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Insert pseudo via points so the plan passes exactly through chosen points.

    Args:
      points: (..., n, J) via points [rad].
      durations: (..., n-1) segment durations [s].
      accels: (..., n, J) blend acceleration magnitudes [rad/s^2] (broadcast);
        each pseudo point uses its via point's magnitude.
      exact: ``True`` for every interior point, or a static tuple of ``n``
        bools (the first and last points are always exact; their flags are
        ignored).
      pass_fraction: pseudo-point offset as a fraction of the shorter
        neighbouring duration, in ``(0, 0.5)``.

    Returns:
      ``(points, durations, accels)`` with ``n + 2m`` points for ``m`` exact
      interior points: each becomes ``(pseudo, point, pseudo)``.
    """
    points, durations, accels = (jnp.asarray(x) for x in (points, durations, accels))
    if points.ndim < 2 or durations.ndim < 1 or durations.shape[-1] != points.shape[-2] - 1:
        raise ValueError(
            f"points {points.shape} = (..., n, J) and durations {durations.shape} = (..., n-1) "
            "do not fit"
        )
    try:  # the batch shapes broadcast together, as in lspb_jax.plan
        batch = np.broadcast_shapes(points.shape[:-2], durations.shape[:-1], accels.shape[:-2])
        full = (*batch, *points.shape[-2:])
        points, accels = jnp.broadcast_to(points, full), jnp.broadcast_to(accels, full)
        durations = jnp.broadcast_to(durations, (*batch, durations.shape[-1]))
    except ValueError:
        raise ValueError(
            f"points {points.shape}, durations {durations.shape}, accels {accels.shape}: batch "
            "shapes that do not broadcast together"
        ) from None
    n = points.shape[-2]
    if exact is True:
        exact = (False,) + (True,) * (n - 2) + (False,)
    exact = tuple(bool(x) for x in exact)
    if len(exact) != n:
        raise ValueError(f"exact has {len(exact)} flags; expected one per via point, n = {n}")
    if not 0.0 < pass_fraction < 0.5:
        raise ValueError(f"pass_fraction = {pass_fraction} must be in (0, 0.5)")
    exact = (False,) + exact[1:-1] + (False,)
    return _insert(points, durations, accels, exact, float(pass_fraction))


# Jitted: an eager call runs one compiled program per shape, not dozens of dispatches.
@functools.partial(jax.jit, static_argnames=("exact", "pass_fraction"))
def _insert(points, durations, accels, exact: tuple[bool, ...], pass_fraction: float):
    """:func:`exact_via_points` on checked arguments (``exact``: n flags, ends False)."""
    n = points.shape[-2]
    chords = (points[..., 1:, :] - points[..., :-1, :]) / durations[..., :, None]  # (..., n-1, J)
    offsets = {}
    for k in range(1, n - 1):
        if exact[k]:
            offsets[k] = pass_fraction * jnp.minimum(durations[..., k - 1], durations[..., k])

    new_points, new_accels, new_durations = [], [], []
    for k in range(n):
        q, a = points[..., k : k + 1, :], accels[..., k : k + 1, :]
        if k > 0:  # the (shortened) segment from the previous point
            length = durations[..., k - 1]
            length = length - offsets.get(k - 1, 0.0) - offsets.get(k, 0.0)
            new_durations.append(length[..., None])
        if k in offsets:
            d = offsets[k]
            velocity = 0.5 * (chords[..., k - 1 : k, :] + chords[..., k : k + 1, :])
            step = velocity * d[..., None, None]
            new_points += [q - step, q, q + step]
            new_accels += [a, a, a]
            new_durations += [d[..., None], d[..., None]]  # pseudo -> point -> pseudo
        else:
            new_points.append(q)
            new_accels.append(a)
    return (
        jnp.concatenate(new_points, axis=-2),
        jnp.concatenate(new_durations, axis=-1),
        jnp.concatenate(new_accels, axis=-2),
    )
