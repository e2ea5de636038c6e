"""Feasibility-preserving parametrization for gradient-based tuning.

An optimizer working directly on accelerations and durations can step out of
the feasible set (an acceleration below its bound, blends that overlap). These
maps take unconstrained parameters to accelerations and durations that are
feasible *by construction*, for any parameter values:

- ``durations = min_duration + softplus(phi)``;
- ``accels = bound * (1 + margin + softplus(theta)) + accel_floor``, with a
  ``bound`` per via point and joint that is sufficient for feasibility.

The bounds. With ``n = 2``: ``4|dq| / td^2`` at both ends (if both magnitudes
are at least that, ``1/(2|a_0|) + 1/(2|a_1|) <= td^2 / (4|dq|)`` and the
asymmetric root is real). With ``n >= 3``, for a blend fraction
``rho = blend_fraction`` in ``(0, 2/3]``:

- first and last point: ``2|dq| / (td^2 rho (2 - rho))``, which makes the end
  blend at most ``rho td`` long;
- interior point ``k``: ``|v_kl - v_jk| / (rho min(td_jk, td_kl))`` (the line
  velocities computed from the end accelerations already chosen), which makes
  the blend at most ``rho`` times its shorter neighbouring segment.

Then every linear duration is at least ``td (1 - 3 rho / 2) >= 0``. The factor
``1 + margin`` keeps iterates strictly inside, away from the square roots'
infinite slopes. Accelerations below these sufficient bounds can still be
feasible; this parametrization does not reach them.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lspb_jax.via import end_blend


# Jitted: an eager call runs one compiled program per shape, not dozens of dispatches.
@jax.jit
def durations_from_params(params: ArrayLike, *, min_duration: float = 1e-3) -> jax.Array:
    """``(..., n-1)`` durations [s] ``min_duration + softplus(params)``, always positive."""
    return min_duration + jax.nn.softplus(jnp.asarray(params))


@jax.jit
def durations_to_params(durations: ArrayLike, *, min_duration: float = 1e-3) -> jax.Array:
    """Inverse of :func:`durations_from_params` (durations must exceed ``min_duration``)."""
    return _inverse_softplus(jnp.asarray(durations) - min_duration)


@functools.partial(jax.jit, static_argnames="blend_fraction")
def accel_bounds(
    points: ArrayLike,
    durations: ArrayLike,
    end_accels: ArrayLike | None = None,
    *,
    blend_fraction: float = 0.5,
) -> jax.Array:
    """``(..., n, J)`` sufficient lower bounds on the blend accelerations [rad/s^2].

    Args:
      points: (..., n, J) via points [rad].
      durations: (..., n-1) segment durations [s].
      end_accels: (..., 2, J) the start and end accelerations already chosen
        (needed for the interior bounds when ``n >= 3``: they fix the first and
        last line velocities). Defaults to their own bounds.
      blend_fraction: ``rho`` above, in ``(0, 2/3]``.
    """
    return _accel_bounds(points, durations, end_accels, blend_fraction, jnp)


def accel_bounds_numpy(
    points: ArrayLike,
    durations: ArrayLike,
    end_accels: ArrayLike | None = None,
    *,
    blend_fraction: float = 0.5,
) -> np.ndarray:
    """:func:`accel_bounds` in NumPy (no compile, no gradient; NumPy's rounding, so it may
    differ from the jitted one by an ulp), for forward work as :func:`lspb_jax.plan_numpy`."""
    points, durations = np.asarray(points), np.asarray(durations)
    if end_accels is not None:
        end_accels = np.asarray(end_accels)
    return _accel_bounds(points, durations, end_accels, blend_fraction, np)


def _accel_bounds(points, durations, end_accels, blend_fraction, xp):
    """:func:`accel_bounds`' arithmetic in ``xp`` (``jax.numpy`` or NumPy)."""
    if not 0.0 < blend_fraction <= 2.0 / 3.0:
        raise ValueError(f"blend_fraction = {blend_fraction} must be in (0, 2/3]")
    points, durations = xp.asarray(points), xp.asarray(durations)
    td = durations[..., :, None]
    displacement = points[..., 1:, :] - points[..., :-1, :]
    distance = xp.abs(displacement)
    if points.shape[-2] == 2:
        bound = 4.0 * distance / xp.square(td)
        return xp.concatenate([bound, bound], axis=-2)
    rho = blend_fraction
    end_bounds = 2.0 * distance / (xp.square(td) * rho * (2.0 - rho))
    ends = xp.concatenate([end_bounds[..., :1, :], end_bounds[..., -1:, :]], axis=-2)
    own_bounds = end_accels is None
    if own_bounds:
        end_accels = ends
    end_accels = xp.broadcast_to(end_accels, ends.shape)
    # A zero end acceleration (its own bound, for a joint at rest over the end segment)
    # would make 0/0 in the blend; with any positive stand-in the rest gives velocity 0,
    # and the gradient stays finite (no 0 * inf in reverse mode).
    end_accels = xp.where(end_accels > 0, end_accels, 1.0)
    tolerance = 0.0
    (_, first_velocity), _ = end_blend(
        displacement[..., :1, :], td[..., :1, :], end_accels[..., :1, :], tolerance
    )
    (_, last_velocity), _ = end_blend(
        displacement[..., -1:, :], td[..., -1:, :], end_accels[..., 1:, :], tolerance
    )
    if own_bounds:
        # At its own bound an end blend is rho td long, so its line velocity is
        # dq / (td (1 - rho/2)), smooth through dq = 0, where the blend's |dq| / bound is
        # 0/0 (its stand-in above cuts dq's link to the bound): the values as computed,
        # the derivative from the closed form. closed + (v - closed) is v, bit for bit,
        # v and closed being this close, except where v - closed is subnormal (|v| below
        # about 1e-31 in float32, 1e-292 in float64), which XLA flushes to 0: one ulp.
        # (A select on dq == 0 instead changed XLA's fusion and the bits elsewhere.)
        def smooth(velocity, dq, duration):
            closed = dq / (duration * (1.0 - 0.5 * rho))
            held = velocity - closed
            return closed + (jax.lax.stop_gradient(held) if xp is jnp else held)

        first_velocity = smooth(first_velocity, displacement[..., :1, :], td[..., :1, :])
        last_velocity = smooth(last_velocity, displacement[..., -1:, :], td[..., -1:, :])
    velocities = xp.concatenate(
        [first_velocity, (displacement / td)[..., 1:-1, :], last_velocity], axis=-2
    )
    shorter = xp.minimum(td[..., 1:, :], td[..., :-1, :])
    interior = xp.abs(velocities[..., 1:, :] - velocities[..., :-1, :]) / (rho * shorter)
    return xp.concatenate([ends[..., :1, :], interior, ends[..., 1:, :]], axis=-2)


@functools.partial(jax.jit, static_argnames="blend_fraction")
def accels_from_params(
    points: ArrayLike,
    durations: ArrayLike,
    params: ArrayLike,
    *,
    margin: float = 0.05,
    blend_fraction: float = 0.5,
    accel_floor: float = 1e-3,
) -> jax.Array:
    """``(..., n, J)`` accelerations [rad/s^2] that are feasible for any ``params``.

    Args:
      points: (..., n, J) via points [rad].
      durations: (..., n-1) segment durations [s].
      params: (..., n, J) unconstrained parameters (broadcastable).
      margin: relative distance kept from the bound (``>= 0``).
      blend_fraction: see :func:`accel_bounds`.
      accel_floor: added to every acceleration [rad/s^2] so that a zero
        bound (no motion, equal velocities) still gives a positive magnitude.

    Returns ``bound * (1 + margin + softplus(params)) + accel_floor``.
    """
    points, durations, params = jnp.asarray(points), jnp.asarray(durations), jnp.asarray(params)
    params = jnp.broadcast_to(params, jnp.broadcast_shapes(params.shape, points.shape))
    factor = 1.0 + margin + jax.nn.softplus(params)
    if points.shape[-2] == 2:
        return accel_bounds(points, durations) * factor + accel_floor
    ends = accel_bounds(points, durations, blend_fraction=blend_fraction)
    end_accels = jnp.concatenate([ends[..., :1, :], ends[..., -1:, :]], axis=-2)
    end_factor = jnp.concatenate([factor[..., :1, :], factor[..., -1:, :]], axis=-2)
    end_accels = end_accels * end_factor + accel_floor
    bounds = accel_bounds(points, durations, end_accels, blend_fraction=blend_fraction)
    interior = bounds[..., 1:-1, :] * factor[..., 1:-1, :] + accel_floor
    return jnp.concatenate([end_accels[..., :1, :], interior, end_accels[..., 1:, :]], axis=-2)


@functools.partial(jax.jit, static_argnames="blend_fraction")
def accels_to_params(
    points: ArrayLike,
    durations: ArrayLike,
    accels: ArrayLike,
    *,
    margin: float = 0.05,
    blend_fraction: float = 0.5,
    accel_floor: float = 1e-3,
) -> jax.Array:
    """Parameters whose :func:`accels_from_params` image is closest to ``accels``.

    Accelerations the parametrization cannot reach (at or below
    ``bound * (1 + margin) + accel_floor``) map to a large negative parameter.
    Where a bound is zero (the blend changes no velocity, e.g. a joint at
    rest), every parameter maps to ``accel_floor`` and the result is 0.
    """
    points, durations = jnp.asarray(points), jnp.asarray(durations)
    accels = jnp.broadcast_to(
        jnp.asarray(accels), jnp.broadcast_shapes(jnp.shape(accels), points.shape)
    )
    if points.shape[-2] == 2:
        bounds = accel_bounds(points, durations)
    else:
        ends = jnp.concatenate([accels[..., :1, :], accels[..., -1:, :]], axis=-2)
        bounds = accel_bounds(points, durations, ends, blend_fraction=blend_fraction)
    moving = bounds > 0
    safe_bounds = jnp.where(moving, bounds, 1.0)
    factor = jnp.where(moving, (accels - accel_floor) / safe_bounds, 1.0 + margin)
    # A zero bound (no velocity change) gives accel_floor for every parameter: 0 stands for all.
    return jnp.where(moving, _inverse_softplus(factor - 1.0 - margin), 0.0)


def _inverse_softplus(y: jax.Array) -> jax.Array:
    """log(expm1(y)), clamped: y <= 0 maps to -30 (softplus(-30) ~ 1e-13)."""
    tiny = jnp.asarray(jnp.exp(-30.0), jnp.result_type(y, 0.0))
    y = jnp.maximum(y, tiny)
    # For large y, log(expm1(y)) = y + log1p(-exp(-y)).
    return jnp.where(y > 20.0, y, jnp.log(jnp.expm1(jnp.minimum(y, 20.0))))
