"""Gradient-safe primitives and the feasibility tolerance shared by the planner.

Each shim is a "double where": the unsafe operation is evaluated only on a safe
stand-in value, so neither its value nor its derivative can be inf or NaN on
the branch that is thrown away (a plain ``jnp.where`` still differentiates the
discarded branch and multiplies its NaN by zero, which gives NaN).

The planner's array code is written once for two array modules: ``jax.numpy``
(under ``jax.jit``, with gradients) and NumPy (:func:`lspb_jax.plan_numpy`,
no compile). :func:`namespace` picks the module from the arguments.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

# Feasibility is decided with this many units of float rounding, relative to the
# natural scale of the quantity (a segment duration, a duration squared). An
# acceleration computed as exactly 4|dq|/tf**2 may round one ulp below the bound;
# it must still count as feasible (the no-linear-segment case).
TOLERANCE_ULPS = 16


def eps(dtype) -> float:
    """Machine epsilon of a floating dtype."""
    return float(jnp.finfo(dtype).eps)


def namespace(*arrays):
    """``jax.numpy`` if any argument is a JAX array or tracer, else NumPy."""
    return jnp if any(isinstance(x, jax.Array) for x in arrays) else np


def safe_sqrt(x: Array) -> Array:
    """sqrt(max(x, 0)) with a zero (not infinite) derivative at x <= 0.

    At x == 0 the true derivative is infinite. The planner only takes square
    roots of quantities whose infinite sensitivity cancels in every evaluated
    trajectory sample (a blend length at the minimum acceleration), so a zero
    derivative there keeps gradients finite without changing them elsewhere.
    """
    xp = namespace(x)
    positive = x > 0
    # Safe stand-in 1.0: sqrt and its derivative are finite there.
    return xp.where(positive, xp.sqrt(xp.where(positive, x, 1.0)), 0.0)


def safe_divide(num: Array, den: Array) -> Array:
    """num / den, and 0 where den == 0 (with a finite derivative there)."""
    xp = namespace(num, den)
    nonzero = den != 0
    # Safe stand-in 1.0 for the denominator: no inf/NaN in value or derivative.
    return xp.where(nonzero, num / xp.where(nonzero, den, 1.0), 0.0)


def idle_standin(accel: Array, idle: Array) -> Array:
    """``accel``, and 1.0 where ``idle`` and so small that ``1/accel**2`` overflows: for a
    term whose every use is multiplied by a zero displacement there (a joint at rest), so
    the value is the same, and such an acceleration's infinite ``d(1/a)`` cannot meet that
    zero as ``0 * inf = NaN``. Larger accelerations are kept (their second derivatives
    at rest depend on them)."""
    xp = namespace(accel, idle)
    small = 4.0 / np.sqrt(xp.finfo(accel.dtype).max)  # below: (1/a)/a overflows
    return xp.where(idle & (accel < small), 1.0, accel)


@jax.custom_jvp
def _divide(num: Array, den: Array) -> Array:
    return num / den


@_divide.defjvp
def _divide_jvp(primals, tangents):
    num, den = primals
    d_num, d_den = tangents
    out = num / den
    # (d_num - out d_den) / den: at num = 0 the second term is 0, where JAX's own rule,
    # d_den num / den**2, is 0 * inf = NaN once den**2 underflows (a tiny acceleration).
    return out, (d_num - out * d_den) / den


def divide(num: Array, den: Array) -> Array:
    """``num / den`` (the same bits), with the derivative written as
    ``(d_num - (num/den) d_den) / den``: finite for a zero numerator over a tiny
    denominator, and no ``1/den**2`` to overflow."""
    return _divide(num, den) if namespace(num, den) is jnp else num / den


def next_up(x: Array) -> Array:
    """The next normal float above ``x >= 0``, with the derivative of ``x`` (nextafter
    has none). Not a subnormal: XLA on CPUs flushes those to zero."""
    xp = namespace(x)
    held = jax.lax.stop_gradient(x) if xp is jnp else x
    up = xp.maximum(xp.nextafter(held, xp.inf), xp.finfo(held.dtype).tiny)
    return x + (up - held)  # exact: one ulp, or tiny - 0
