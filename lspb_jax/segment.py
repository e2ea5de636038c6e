"""One segment from rest to rest: a linear segment with two parabolic blends.

The joint accelerates from ``q0`` at rest with constant acceleration for the
blend time ``t_b``, cruises at constant velocity, and decelerates with the same
magnitude for ``t_b`` to arrive at ``qf`` at rest at ``tf`` (Craig,
*Introduction to Robotics*, ch. 7; the seed document's first part)::

    q(t) = q0 + a t^2 / 2                      0 <= t < t_b
         = (q0 + qf) / 2 + v (t - tf / 2)      t_b <= t < tf - t_b,   v = a t_b
         = qf - a (tf - t)^2 / 2               tf - t_b <= t < tf

with ``a = sign(qf - q0) |accel|`` and the blend time from velocity continuity,
``a t_b^2 - a tf t_b + (qf - q0) = 0``::

    t_b = tf / 2 - sqrt(tf^2 / 4 - |qf - q0| / |accel|)

which is real only for ``|accel| >= 4 |qf - q0| / tf^2`` (equality: no linear
segment, two back-to-back parabolas).

Every function broadcasts over its arguments (any shapes that NumPy rules
combine); positions in [rad], times in [s], accelerations in [rad/s^2].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lspb_jax import _numerics, _validate
from lspb_jax.sample import Sample


def min_accel(q0: ArrayLike, qf: ArrayLike, tf: ArrayLike) -> jax.Array:
    """The smallest blend acceleration magnitude that reaches ``qf`` in ``tf``.

    Args:
      q0: start position [rad].
      qf: end position [rad].
      tf: duration [s], positive.

    Returns:
      ``4 |qf - q0| / tf^2`` [rad/s^2], broadcast over the arguments.
    """
    q0, qf, tf = _prepare(q0=q0, qf=qf, tf=tf)
    return 4.0 * jnp.abs(qf - q0) / jnp.square(tf)


def blend_time(q0: ArrayLike, qf: ArrayLike, tf: ArrayLike, accel: ArrayLike) -> jax.Array:
    """The duration of each parabolic blend, ``t_b`` [s].

    Args:
      q0: start position [rad].
      qf: end position [rad].
      tf: duration [s], positive.
      accel: blend acceleration magnitude [rad/s^2], at least
        :func:`min_accel`; its sign follows the motion.

    Returns:
      ``t_b = tf/2 - sqrt(tf^2/4 - |qf - q0| / accel)``, in ``[0, tf/2]``.

    Raises:
      ValueError: (eager calls) on non-finite input, ``tf <= 0``,
        ``accel <= 0`` or ``accel`` below the minimum. Under ``jax.jit`` the
        acceleration is raised to the minimum instead (use
        :func:`lspb_jax.plan` for a ``feasible`` flag).
    """
    q0, qf, tf, accel = _prepare(q0=q0, qf=qf, tf=tf, accel=accel)
    return _blend_time(jnp.abs(qf - q0), _safe_duration(tf), jnp.abs(accel))


def lspb(q0: ArrayLike, qf: ArrayLike, tf: ArrayLike, accel: ArrayLike, t: ArrayLike) -> Sample:
    """Position, velocity and acceleration of a single LSPB segment at ``t``.

    Before 0 the trajectory holds ``q0``; from ``tf`` on it holds ``qf`` with
    zero velocity. Each piece is written about the point it must hit exactly
    (the start, the midpoint, the end), so ``q(0) = q0`` and ``q(tf) = qf``
    exactly, and gradients stay exact at the minimum acceleration. At a
    switch time the later piece is used (``qdd`` is right-continuous).

    Args:
      q0: start position [rad].
      qf: end position [rad].
      tf: duration [s], positive.
      accel: blend acceleration magnitude [rad/s^2], at least :func:`min_accel`.
      t: time [s].

    Returns:
      ``Sample(q, qd, qdd)`` broadcast over all arguments.

    Raises:
      ValueError: (eager calls) as :func:`blend_time`, and for non-finite
        ``t``. Under ``jax.jit``, a non-positive ``tf`` gives a step from
        ``q0`` to ``qf`` at ``t = 0``.
    """
    q0, qf, tf, accel, t = _prepare(q0=q0, qf=qf, tf=tf, accel=accel, t=t)
    dq = qf - q0
    direction = jnp.sign(dq)
    tf_safe = _safe_duration(tf)
    t_b, denominator = _blend(jnp.abs(dq), tf_safe, jnp.abs(accel))
    a = direction * _at_least_min(jnp.abs(accel), jnp.abs(dq), tf_safe)
    # v = a t_b = dq / (tf/2 + sqrt(...)): smooth through dq = 0, where sign(dq) |dq|
    # would give the derivative 0 instead of 1 / tf.
    cruise = dq / denominator
    zero = jnp.zeros_like(t)

    to_go = tf_safe - t
    mid = t - 0.5 * tf_safe
    # At rest the first blend is closed (t_b = 0): at t = 0 it still wins over the cruise,
    # the same values, but the derivatives of a start at rest (any change opens it there).
    cruising = (t > t_b) | ((t == t_b) & (t_b > 0))
    pieces = [
        # (active, q, qd, qdd): the later piece wins at a switch.
        (t >= 0.0, q0 + 0.5 * a * jnp.square(t), a * t, a + zero),
        (cruising, 0.5 * (q0 + qf) + cruise * mid, cruise + zero, zero),
        (t >= tf_safe - t_b, qf - 0.5 * a * jnp.square(to_go), a * to_go, -a + zero),
        (t >= tf_safe, qf + zero, zero, zero),
    ]
    q, qd, qdd = q0 + zero, zero, zero
    for active, q_piece, qd_piece, qdd_piece in pieces:
        q = jnp.where(active, q_piece, q)
        qd = jnp.where(active, qd_piece, qd)
        qdd = jnp.where(active, qdd_piece, qdd)
    # Non-positive tf (only reachable under jit): a step at t = 0.
    step = Sample(jnp.where(t >= 0, qf, q0) + zero, zero, zero)
    valid = tf > 0
    return Sample(*(jnp.where(valid, x, s) for x, s in zip((q, qd, qdd), step, strict=True)))


def _blend_time(distance: jax.Array, tf: jax.Array, accel: jax.Array) -> jax.Array:
    """t_b from |dq|, tf > 0 and |a|; the accel is raised to the minimum if below."""
    return _blend(distance, tf, accel)[0]


def _blend(distance: jax.Array, tf: jax.Array, accel: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(t_b, tf/2 + sqrt(tf^2/4 - |dq|/a)) from |dq|, tf > 0 and |a| (raised to the
    minimum if below). t_b is written as (|dq|/a) / (tf/2 + sqrt(tf^2/4 - |dq|/a)), the
    rationalized form of tf/2 - sqrt(...): no cancellation for long linear segments,
    and exactly 0 for zero displacement.
    """
    accel = _at_least_min(accel, distance, tf)
    accel_safe = jnp.where(accel > 0, accel, 1.0)  # a = 0 only when |dq| = 0
    ratio = _numerics.divide(distance, accel_safe)  # finite d/da for a tiny a at rest
    denominator = 0.5 * tf + _numerics.safe_sqrt(0.25 * jnp.square(tf) - ratio)
    return ratio / denominator, denominator


def _at_least_min(accel: jax.Array, distance: jax.Array, tf: jax.Array) -> jax.Array:
    """The acceleration, raised to 4|dq|/tf^2 where below (reachable only under jit).

    A select, not ``jnp.maximum``: at a tie ``maximum`` splits the gradient
    half-and-half, which would halve d/d(accel) exactly at the minimum.
    """
    minimum = 4.0 * distance / jnp.square(tf)
    return jnp.where(accel >= minimum, accel, minimum)


def _safe_duration(tf: jax.Array) -> jax.Array:
    # Stand-in 1.0 where tf <= 0 (only under jit): keeps every division finite.
    return jnp.where(tf > 0, tf, 1.0)


def _prepare(**arrays):
    """Convert, broadcast and (when concrete) validate the single-segment inputs."""
    arrays = {k: _validate.floats(v, k) for k, v in arrays.items()}  # types first, by name
    dtype = _validate.float_dtype(*arrays.values())
    converted = {k: _validate.as_float_array(v, k, dtype) for k, v in arrays.items()}
    try:
        shape = np.broadcast_shapes(*(v.shape for v in converted.values()))
    except ValueError:
        shapes = ", ".join(f"{k} {v.shape}" for k, v in converted.items())
        raise ValueError(f"the arguments do not broadcast together: {shapes}") from None
    if _validate.is_concrete(*converted.values()):
        for name, value in converted.items():
            _validate.check_finite(name, value)
        if "tf" in converted:
            _validate.check_positive("tf", converted["tf"], "a duration")
        if "accel" in converted:
            _validate.check_positive("accel", converted["accel"], "an acceleration magnitude")
            _check_min_accel(converted)
    return tuple(jnp.broadcast_to(v, shape) for v in converted.values())


def _check_min_accel(arrays) -> None:
    shape = np.broadcast_shapes(*(np.shape(v) for v in arrays.values()))
    q0, qf, tf, accel = (
        np.broadcast_to(np.asarray(arrays[k], dtype=np.float64), shape)
        for k in ("q0", "qf", "tf", "accel")
    )
    minimum = 4.0 * np.abs(qf - q0) / tf**2
    tolerance = _numerics.TOLERANCE_ULPS * _numerics.eps(arrays["accel"].dtype)
    bad = np.abs(accel) < minimum * (1.0 - tolerance)
    index = _validate.first_index(bad)
    if index is not None:
        raise ValueError(
            f"{_validate.element('accel', index)} = {accel[index]:.6g} is below the minimum "
            f"{minimum[index]:.6g} = 4|qf - q0|/tf**2 for this segment"
            f"{_validate.more(bad)} (index into the broadcast arguments)"
        )
