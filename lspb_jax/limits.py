"""Joint limits: time-optimal synchronized durations, and checking a plan against limits.

Limits are per joint, broadcastable to ``(..., J)``: ``max_velocity`` [rad/s]
and ``max_acceleration`` [rad/s^2], positive; ``position_range`` is a pair
``(lower, upper)`` of ``(..., J)`` bounds [rad].

Single segment (rest to rest), the acceleration-limited time-optimal profile::

    T = |dq| / v + v / a          if |dq| >= v^2 / a   (trapezoidal)
      = 2 sqrt(|dq| / a)          otherwise            (triangular)

All joints share the slowest joint's ``T``; with the blend acceleration at
``a``, a joint given more time than it needs cruises slower than ``v`` and
never exceeds its limits.

Via points. Every blend uses the joint's ``max_acceleration`` (the shortest
blends). Each segment must be long enough that every joint's linear velocity
stays within ``max_velocity`` (interior: ``td >= |dq| / v``; first and last
segment: ``td >= |dq| / v + v / (2a)`` when ``|dq| >= v^2 / (2a)``, else the
square root's ``sqrt(2 |dq| / a)``) and that every joint's blends fit (all
linear times ``t_jk >= 0``). The durations start at those closed-form lower
bounds and are refined by Newton steps on the binding joint's linear time of
each segment, ``td_k <- max(lower_k, td_k - t_jk / (d t_jk / d td_k))``,
followed by additive repairs ``td_k += max(0, -min_j t_jk)`` that only
lengthen. The result: in each segment either some joint's blends touch (its
linear time is 0) or a velocity bound is tight, i.e. no segment can be
shortened on its own without breaking a limit.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lspb_jax import _numerics, _validate
from lspb_jax._diagnose import InfeasiblePlanError
from lspb_jax.types import Plan
from lspb_jax.via import _plan, plan_arrays


class Timing(NamedTuple):
    """Durations and accelerations that respect the limits."""

    durations: jax.Array
    """(..., n-1) segment durations [s], shared by all joints."""
    accels: jax.Array
    """(..., n, J) blend acceleration magnitudes to plan with [rad/s^2]."""
    feasible: jax.Array
    """(..., J) bool: valid limits, and the refinement converged."""


def time_optimal(
    points: ArrayLike,
    max_velocity: ArrayLike,
    max_acceleration: ArrayLike,
    *,
    min_duration: float = 1e-3,
    newton_steps: int = 12,
    repair_steps: int = 24,
) -> Timing:
    """The fastest synchronized durations that keep every joint within its limits.

    Args:
      points: (..., n, J) via points [rad].
      max_velocity: (..., J) per-joint velocity limit [rad/s], positive.
      max_acceleration: (..., J) per-joint acceleration limit [rad/s^2], positive.
      min_duration: floor for a segment in which no joint moves [s].
      newton_steps, repair_steps: refinement iterations (static).

    Returns:
      :class:`Timing`; plan with ``lspb_jax.plan(points, timing.durations,
      timing.accels)``.

    Raises:
      ValueError: (eager) non-finite points or limits, non-positive limits,
        wrong shapes. Under jit, invalid joints are ``False`` in
        ``timing.feasible``.
    """
    points, vmax, amax = _prepare(points, max_velocity, max_acceleration)
    return _time_optimal(points, vmax, amax, min_duration, newton_steps, repair_steps)


def _time_optimal_impl(
    points, vmax, amax, min_duration, newton_steps, repair_steps, polish_passes=6, polish_steps=20
):
    ok = jnp.isfinite(vmax) & (vmax > 0) & jnp.isfinite(amax) & (amax > 0)
    ok = ok & jnp.all(jnp.isfinite(points), axis=-2)
    vmax = jnp.where(ok, vmax, 1.0)
    amax = jnp.where(ok, amax, 1.0)
    points = jnp.where(jnp.isfinite(points), points, 0.0)
    n = points.shape[-2]
    v = vmax[..., None, :]
    a = amax[..., None, :]
    distance = jnp.abs(points[..., 1:, :] - points[..., :-1, :])  # (..., n-1, J)
    accels = jnp.broadcast_to(a, points.shape)
    if n == 2:
        trapezoid = distance >= jnp.square(v) / a
        need = jnp.where(trapezoid, distance / v + v / a, 2.0 * _numerics.safe_sqrt(distance / a))
        durations = jnp.maximum(jnp.max(need, axis=-1), min_duration)
        durations = _velocity_repair(points, durations, accels, vmax)
        return Timing(durations, accels, ok)

    # Closed-form lower bounds per joint and segment, then the slowest joint.
    interior = distance / v
    end = jnp.where(
        distance >= 0.5 * jnp.square(v) / a,
        distance / v + 0.5 * v / a,
        _numerics.safe_sqrt(2.0 * distance / a),
    )
    is_end = jnp.zeros(n - 1, bool).at[0].set(True).at[-1].set(True)
    lower = jnp.where(is_end[:, None], end, interior)
    lower = jnp.maximum(jnp.max(lower, axis=-1), min_duration)  # (..., n-1)

    def linear_times(durations):
        return plan_arrays(points, durations, accels, None).linear_times  # (..., n-1, J)

    def newton(durations, _):
        times = linear_times(durations)
        binding = jnp.argmin(times, axis=-1)  # (..., n-1): the tightest joint per segment
        slack = jnp.take_along_axis(times, binding[..., None], axis=-1)[..., 0]
        slopes = []
        for k in range(n - 1):
            tangent = jnp.zeros_like(durations).at[..., k].set(1.0)
            _, d_times = jax.jvp(linear_times, (durations,), (tangent,))
            slopes.append(
                jnp.take_along_axis(d_times[..., k, :], binding[..., k : k + 1], axis=-1)[..., 0]
            )
        slope = jnp.stack(slopes, axis=-1)
        # The slope is >= 1 where blends shrink as the segment lengthens; guard anyway.
        slope = jnp.where(slope > 0.1, slope, 1.0)
        return jnp.maximum(lower, durations - slack / slope), None

    def repair(durations, _):
        # Lengthen by twice the overlap (the polish below takes the excess back): by exactly
        # the overlap it crept up on feasibility and could stop a hair short (1 of 2000
        # random problems at n = 8 flagged infeasible; none at twice, nor at n = 3-6).
        overlap = jnp.max(-linear_times(durations), axis=-1)
        step = 2.0 * overlap + 16 * _numerics.eps(durations.dtype) * durations
        return durations + jnp.where(overlap > 0, step, 0.0), None

    durations, _ = jax.lax.scan(newton, lower, None, length=newton_steps)
    durations, _ = jax.lax.scan(repair, durations, None, length=repair_steps)
    durations = _velocity_repair(points, durations, accels, vmax)
    # Newton and the repair can stop short (they cycle, or lengthen both segments around a
    # shared blend by its whole overlap); shorten each segment in turn to the least
    # duration that keeps every joint feasible, by bisection between its bound and now, in
    # passes until none shortens (shortening one can let a neighbour shorten again).
    tolerance = (1 + _numerics.TOLERANCE_ULPS * _numerics.eps(durations.dtype)) * vmax[..., None, :]

    def within(durations):
        planned = plan_arrays(points, durations, accels, None)
        fast = jnp.abs(planned.linear_velocities) > tolerance
        return jnp.all(planned.feasible | ~ok, axis=-1) & ~jnp.any(
            fast & ok[..., None, :], axis=(-2, -1)
        )

    def shorten(durations, k):
        def bisect(bounds, _):
            low, high = bounds
            middle = 0.5 * (low + high)
            fits = within(durations.at[..., k].set(middle))
            return (jnp.where(fits, low, middle), jnp.where(fits, middle, high)), None

        (_, high), _ = jax.lax.scan(
            bisect, (lower[..., k], durations[..., k]), None, length=polish_steps
        )
        return durations.at[..., k].set(high), None

    def polish_pass(state):
        # Each element takes passes while one of its segments shortened by 0.01% (at most
        # polish_passes), on its own: the rest of the batch does not change its result.
        durations, active, count = state
        shorter, _ = jax.lax.scan(shorten, durations, jnp.arange(n - 1))
        shorter = jnp.where(active[..., None], shorter, durations)
        moved = jnp.any(shorter < durations * (1 - 1e-4), axis=-1)
        return shorter, active & moved & (count + 1 < polish_passes), count + 1

    durations, _, _ = jax.lax.while_loop(
        lambda state: jnp.any(state[1]),
        polish_pass,
        (durations, jnp.ones(durations.shape[:-1], bool), jnp.zeros((), jnp.int32)),
    )
    final = plan_arrays(points, durations, accels, None)
    return Timing(durations, accels, ok & final.feasible)


_time_optimal = jax.jit(_time_optimal_impl, static_argnames=("newton_steps", "repair_steps"))


def _velocity_repair(points, durations, accels, vmax, steps: int = 4):
    """Lengthen segments whose rounded cruise velocity lands a few ulps over the limit.

    Near the triangular case the cruise velocity's sensitivity to the duration
    is unbounded (a square root at zero), so rounding alone can push it past
    ``max_velocity``; scaling the segment by the overshoot ratio (the velocity
    falls at least as fast as 1/td) brings it back under.
    """
    slack = 1.0 + 4 * _numerics.eps(durations.dtype)

    def step(durations, _):
        velocities = plan_arrays(points, durations, accels, None).linear_velocities  # (..., n-1, J)
        ratio = jnp.max(jnp.abs(velocities) / vmax[..., None, :], axis=-1)
        return jnp.where(ratio > 1.0, durations * ratio * slack, durations), None

    durations, _ = jax.lax.scan(step, durations, None, length=steps)
    return durations


def within_limits(
    plan: Plan,
    *,
    max_velocity: ArrayLike | None = None,
    max_acceleration: ArrayLike | None = None,
    position_range: tuple[ArrayLike, ArrayLike] | None = None,
) -> jax.Array:
    """(..., J) bool: the plan is feasible and respects the given limits.

    Velocity and acceleration are compared with a relative tolerance of a few
    ulps; ``position_range`` bounds the whole trajectory, each segment's
    extremes (from rest the via points bound it, since blends cut corners
    inward; from a moving start it can overshoot them). The eager error names
    a via point outside the range if there is one, else the time and value of
    the trajectory's excursion.

    Raises:
      ValueError: (eager) invalid limits, and any joint outside its limits,
        naming the joint, the segment, the value and the bound.
    """
    dtype = plan.points.dtype
    tolerance = _numerics.TOLERANCE_ULPS * _numerics.eps(dtype)
    joints = plan.num_joints
    ok = plan.feasible
    checks = []
    if max_velocity is not None:
        vmax = _limit(max_velocity, "max_velocity", dtype, joints)
        used, vmax = jnp.broadcast_arrays(plan.peak_velocity, vmax)
        ok = jnp.logical_and(*jnp.broadcast_arrays(ok, used <= vmax * (1 + tolerance)))
        checks.append(("velocity", used, vmax, "max_velocity", "rad/s", plan.linear_velocities))
    if max_acceleration is not None:
        amax = _limit(max_acceleration, "max_acceleration", dtype, joints)
        used, amax = jnp.broadcast_arrays(plan.peak_accel, amax)
        ok = jnp.logical_and(*jnp.broadcast_arrays(ok, used <= amax * (1 + tolerance)))
        checks.append(
            ("acceleration", used, amax, "max_acceleration", "rad/s^2", plan.segment_accels)
        )
    if position_range is not None:
        lower, upper = (
            _limit(x, "position_range", dtype, joints, positive=False) for x in position_range
        )
        bounds_shape = jnp.broadcast_shapes(lower.shape, upper.shape, plan.feasible.shape)
        lower, upper = (jnp.broadcast_to(x, bounds_shape)[..., None, :] for x in (lower, upper))
        points, lower, upper = jnp.broadcast_arrays(plan.points, lower, upper)
        inside = (points >= lower) & (points <= upper)
        # The whole trajectory: from a moving start it can overshoot its via points.
        low, high = lower[..., 0, :], upper[..., 0, :]  # each bound with its own margin
        low_q, high_q, low_t, high_t = jnp.broadcast_arrays(*_position_extremes(plan), low)[:4]
        between = (low_q >= low - tolerance * jnp.maximum(jnp.abs(low), 1.0)) & (
            high_q <= high + tolerance * jnp.maximum(jnp.abs(high), 1.0)
        )
        ok = jnp.logical_and(*jnp.broadcast_arrays(ok, between))
    if _validate.is_concrete(plan, max_velocity, max_acceleration, position_range):
        given = {"max_velocity": max_velocity, "max_acceleration": max_acceleration}
        for what, used, bound, name, unit, per_segment in checks:
            used, bound = np.broadcast_arrays(np.asarray(used), np.asarray(bound))
            bad = used > bound * (1 + tolerance)
            index = _validate.first_index(bad)
            if index is not None:
                limit = _validate.element(name, _validate.unbroadcast(index, np.shape(given[name])))
                # The plan's own element (limits may have more batch axes than the plan).
                own = (*_validate.unbroadcast(index[:-1], plan.batch_shape), index[-1])
                row = np.abs(np.asarray(per_segment)[(*own[:-1], slice(None), own[-1])])
                start = abs(float(np.asarray(plan.initial_velocity)[own]))
                if what == "velocity" and start > row.max():  # the start is the fastest
                    raise ValueError(
                        f"joint {index[-1]} of plan[{_validate.format_index(own[:-1])}] starts at "
                        f"initial_velocity {start:.6g} rad/s, above {limit} = {bound[index]:.6g}"
                        f"{_validate.more(bad)}: no duration brings the start under the limit"
                    )
                segment = int(np.argmax(row))
                if what == "velocity":  # per linear segment
                    kind, where = "linear segment", f"{segment}->{segment + 1}"
                else:  # per segment of the table: even ones are blends
                    kind = "blend" if segment % 2 == 0 else "linear segment"
                    where = (
                        segment // 2 if segment % 2 == 0 else f"{segment // 2}->{segment // 2 + 1}"
                    )
                raise ValueError(
                    f"joint {index[-1]} of plan[{_validate.format_index(own[:-1])}] needs {what} "
                    f"{used[index]:.6g} {unit} ({kind} {where}), above "
                    f"{limit} = {bound[index]:.6g}{_validate.more(bad)}; "
                    "lengthen the durations (lspb_jax.time_optimal gives the shortest that fit)"
                )
        if position_range is not None and not np.all(np.asarray(between)):
            inside = np.asarray(inside)
            index = _validate.first_index(~inside)  # a via point outside: usually the cause
            if index is not None:
                lo, hi = np.asarray(lower)[..., 0, :], np.asarray(upper)[..., 0, :]
                b, j = index[:-2], index[-1]
                own = (*_validate.unbroadcast(b, plan.batch_shape), *index[-2:])
                raise ValueError(
                    f"{_validate.element('points', own)} = {np.asarray(points)[index]:.6g} is outside "
                    f"position_range [{lo[(*b, j)]:.6g}, {hi[(*b, j)]:.6g}] of joint {j}"
                    f"{_validate.more(~inside)}"
                )
            between = np.asarray(between)
            index = _validate.first_index(~between)
            if index is not None:
                lo, hi = np.asarray(lower)[..., 0, :], np.asarray(upper)[..., 0, :]
                own = (*_validate.unbroadcast(index[:-1], plan.batch_shape), index[-1])
                under = np.asarray(low_q)[index] < lo[index]
                q, t = (
                    np.asarray(x)[index] for x in ((low_q, low_t) if under else (high_q, high_t))
                )
                raise ValueError(
                    f"joint {index[-1]} of plan[{_validate.format_index(own[:-1])}] reaches "
                    f"{q:.6g} at t = {t:.6g} s, outside position_range [{lo[index]:.6g}, "
                    f"{hi[index]:.6g}] (between via points: the start's initial_velocity carries "
                    f"it past them){_validate.more(~between)}"
                )
    return ok


def _position_extremes(plan: Plan):
    """(lowest, highest, time of the lowest, time of the highest), each (..., J): the extremes
    of every joint's position over the whole trajectory, segment by segment (each segment's
    ends and its stationary point, where it has one)."""
    start, end = plan.segment_start_times, plan.segment_end_times
    anchor, a = plan.anchor_times, plan.segment_accels
    p, v = plan.anchor_positions, plan.anchor_velocities
    turn = anchor + _numerics.safe_divide(-v, a)  # where the velocity is zero (a != 0)
    times = jnp.stack([start, end, jnp.clip(turn, start, end)], axis=-2)  # (..., S, 3, J)
    u = times - anchor[..., None, :]
    q = p[..., None, :] + v[..., None, :] * u + 0.5 * a[..., None, :] * jnp.square(u)
    q, times = (x.reshape(*x.shape[:-3], -1, x.shape[-1]) for x in (q, times))
    low, high = jnp.argmin(q, axis=-2), jnp.argmax(q, axis=-2)

    def pick(x, index):
        return jnp.take_along_axis(x, index[..., None, :], axis=-2)[..., 0, :]

    return pick(q, low), pick(q, high), pick(times, low), pick(times, high)


def plan_with_limits(
    points: ArrayLike,
    durations: ArrayLike,
    max_velocity: ArrayLike,
    max_acceleration: ArrayLike,
    *,
    position_range: tuple[ArrayLike, ArrayLike] | None = None,
    **options,
) -> Plan:
    """Plan fixed durations with blends at ``max_acceleration``, checked against the limits.

    The returned plan's ``feasible`` includes the limits. Eagerly, a
    ``ValueError`` says which joint needs more than its limit (the durations
    are too short for it; :class:`lspb_jax.InfeasiblePlanError` where the
    blends at ``max_acceleration`` do not fit), and invalid inputs are refused
    by name as in :func:`lspb_jax.plan`; under jit the joint is flagged.
    """
    points_array = jnp.asarray(points)
    amax = _limit(
        max_acceleration,
        "max_acceleration",
        _validate.float_dtype(points_array),
        points_array.shape[-1],
    )
    shape = np.shape(max_acceleration)

    def accel_element(where) -> str:
        # accels[(..., point, j)] is max_acceleration at (..., j), before broadcasting.
        *batch, _, joint = where
        return _validate.element("max_acceleration", _validate.unbroadcast((*batch, joint), shape))

    def joint_minimum(where) -> float:
        # The least max_acceleration of this joint (the others as given) at which its blends
        # fit: bisection on the feasibility of the jitted plan (feasible for large enough).
        *batch, _, joint = where
        flags = jax.jit(lambda a: _plan(points, durations, a[..., None, :], **options).feasible)
        full = np.array(np.broadcast_to(np.asarray(amax), np.shape(flags(amax))))
        element = (*batch, joint)

        def fits(value):
            trial = full.copy()
            trial[element] = value
            return bool(np.asarray(flags(jnp.asarray(trial, amax.dtype)))[element])

        low = high = float(full[element])
        for _ in range(64):
            high *= 2.0
            if fits(high):
                break
        for _ in range(48):
            middle = 0.5 * (low + high)
            low, high = (low, middle) if fits(middle) else (middle, high)
        return high

    try:  # blends at the limit
        planned = _plan(
            points, durations, amax[..., None, :], accel_element=accel_element,
            joint_minimum=joint_minimum, **options,
        )  # fmt: skip
    except InfeasiblePlanError as error:
        raise InfeasiblePlanError(
            f"max_acceleration is too small for these durations (blends at the limit do not fit): {error}"
        ) from None
    try:
        ok = within_limits(
            planned,
            max_velocity=max_velocity,
            max_acceleration=max_acceleration,
            position_range=position_range,
        )
    except ValueError as error:
        if options.get("exact") in (None, False):
            raise
        raise ValueError(
            f"{error}; indices count the pseudo via points that exact= inserted"
        ) from None
    return planned._replace(feasible=ok)


def _limit(value, name: str, dtype, joints: int, positive: bool = True) -> jax.Array:
    """A per-joint limit as a (..., J) array, validated when concrete."""
    value = _validate.as_float_array(value, name, dtype)
    try:
        shape = np.broadcast_shapes(value.shape, (joints,))
    except ValueError:
        raise ValueError(
            f"{name} has shape {value.shape}; expected (..., J) with J = {joints}"
        ) from None
    if _validate.is_concrete(value):
        _validate.check_finite(name, value)
        if positive:
            _validate.check_positive(name, value, "a limit")
    return jnp.broadcast_to(value, shape)


def _prepare(points, max_velocity, max_acceleration):
    points = _validate.floats(points, "points")  # types first, by name
    max_velocity = _validate.floats(max_velocity, "max_velocity")
    max_acceleration = _validate.floats(max_acceleration, "max_acceleration")
    dtype = _validate.float_dtype(points, max_velocity, max_acceleration)
    points = _validate.as_float_array(points, "points", dtype)
    if points.ndim < 2 or points.shape[-2] < 2:
        raise ValueError(
            f"points must have shape (..., n, J) with n >= 2; got shape {points.shape}"
        )
    joints = points.shape[-1]
    vmax = _limit(max_velocity, "max_velocity", dtype, joints)
    amax = _limit(max_acceleration, "max_acceleration", dtype, joints)
    if _validate.is_concrete(points):
        _validate.check_finite("points", points)
    try:
        batch = np.broadcast_shapes(points.shape[:-2], vmax.shape[:-1], amax.shape[:-1])
    except ValueError:
        raise ValueError(
            f"points {points.shape}, max_velocity {vmax.shape} and max_acceleration {amax.shape} "
            "have batch shapes that do not broadcast together"
        ) from None
    return (
        jnp.broadcast_to(points, (*batch, *points.shape[-2:])),
        jnp.broadcast_to(vmax, (*batch, joints)),
        jnp.broadcast_to(amax, (*batch, joints)),
    )
