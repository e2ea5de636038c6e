"""Trajectories through via points: Craig's method with parabolic blends.

Dimensions used in shapes throughout the package:

- ``...``: any batch shape (broadcast across the arguments);
- ``n``: via points (``n >= 2``), point 0 the start and point ``n-1`` the end;
- ``J``: joints;
- ``S = 2n - 1``: segments per joint, in time order ``blend 0, linear 0->1,
  blend 1, ..., linear n-2->n-1, blend n-1``;
- ``T``: sample times.

Indices in this package, its docstrings and its error messages are 0-based:
"segment 1->2" joins ``points[..., 1, :]`` and ``points[..., 2, :]``.

The method (Craig, *Introduction to Robotics*, ch. 7, eqs. 7.24-7.32, with the
seed document's table corrected as in docs/ERRATA.md). Given via points ``q_k``,
durations ``td_k`` between neighbours (shared by all joints, so every joint
reaches each via region together) and blend acceleration magnitudes ``|a_k|``:

- interior linear velocity ``v_jk = (q_k - q_j) / td_jk``;
- first segment: ``t_0 = td_0 - sqrt(td_0^2 - 2|q_1 - q_0| / |a_0|)`` and
  ``v_01 = (q_1 - q_0) / (td_0 - t_0 / 2)``;
- last segment: ``t_{n-1} = td - sqrt(td^2 - 2|q_{n-1} - q_{n-2}| / |a_{n-1}|)``
  and ``v = (q_{n-1} - q_{n-2}) / (td - t_{n-1} / 2)``;
- interior blend ``t_k = |v_kl - v_jk| / |a_k|``, its acceleration
  ``SGN(v_kl - v_jk) |a_k|`` (``t_k = 0`` when the velocities are equal);
- linear durations ``t_jk = td_jk - t_j/2 - t_k/2``, with ``t_0`` (not
  ``t_0/2``) for the first blend and ``t_{n-1}`` for the last.

Interior blends are centred on the via time ``T_k = td_0 + ... + td_{k-1}``;
the trajectory passes near, not through, interior points. With ``n = 2`` the
first/last formulas contradict each other, so the single-segment solution is
used, asymmetric when the two accelerations differ: the plateau speed ``v``
solves ``|dq| = v td - v^2 / (2|a_0|) - v^2 / (2|a_1|)``.

A joint is feasible when every square-root argument is non-negative and every
linear duration ``t_jk >= 0`` (neighbouring blends do not overlap), both up to
a tolerance of a few ulps of the segment's duration scale.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify
from jax.typing import ArrayLike

from lspb_jax import _diagnose, _numerics, _validate
from lspb_jax.types import Plan


def plan(
    points: ArrayLike,
    durations: ArrayLike,
    accels: ArrayLike,
    *,
    initial_velocity: ArrayLike | None = None,
    exact: bool | tuple[bool, ...] | None = None,
    pass_fraction: float = 0.25,
) -> Plan:
    """Plan LSPB trajectories through via points (Craig's method).

    Args:
      points: (..., n, J) via points [rad], ``n >= 2``.
      durations: (..., n-1) duration of each segment between neighbouring via
        points [s], shared by all joints; positive.
      accels: blend acceleration magnitudes [rad/s^2], positive, broadcastable
        to (..., n, J): for example a scalar, (n, 1) per point, or (..., n, J).
        The sign of each blend's acceleration follows the motion.
      initial_velocity: (..., J) velocity at t = 0 [rad/s], for re-planning
        from a moving state (the ``qd`` of the running plan at the switch);
        the first blend takes the joint from it to the first linear velocity.
        Default: at rest.
      exact: make the trajectory pass exactly through interior via points at
        their nominal times: ``True`` for all interior points, or a static
        tuple of ``n`` bools. Each such point gets two pseudo via points
        around it (see :func:`lspb_jax.exact_via_points`), so the plan has
        more points than given.
      pass_fraction: for ``exact``: how far the pseudo points sit from the
        via point, as a fraction of the shorter neighbouring duration, in
        ``(0, 0.5)``.

    The batch shapes ``...`` of the arguments broadcast together.

    Returns:
      A :class:`Plan`. Evaluate it with :func:`lspb_jax.evaluate` or the
      real-time generator :mod:`lspb_jax.realtime`.

    Raises:
      ValueError: on shapes that do not fit (always), and in eager calls on
        non-finite values, non-positive durations or accelerations, and
        infeasible joints (an acceleration below its bound, overlapping
        blends: :class:`lspb_jax.InfeasiblePlanError`, a ``ValueError``); the
        message names the argument, the index and the bound.
        Under a JAX transformation nothing is raised: an infeasible joint is
        marked ``False`` in ``plan.feasible``, its outputs are finite (and
        meaningless), and other batch elements are unaffected. For errors from
        traced code use :func:`plan_checked`.
    """
    return _plan(
        points,
        durations,
        accels,
        initial_velocity=initial_velocity,
        exact=exact,
        pass_fraction=pass_fraction,
    )


def _plan(
    points,
    durations,
    accels,
    *,
    initial_velocity=None,
    exact=None,
    pass_fraction=0.25,
    accel_element=None,
    joint_minimum=None,
) -> Plan:
    """:func:`plan`; ``accel_element`` names the argument behind an infeasible
    ``accels[(..., point, joint)]`` in eager errors (``_diagnose.raise_if_infeasible``)."""
    points, durations, accels, initial_velocity, originals = _prepare(
        points, durations, accels, initial_velocity
    )
    context = ""
    if exact is not None and exact is not False:
        from lspb_jax.exact import exact_via_points

        points, durations, accels = exact_via_points(
            points, durations, accels, exact, pass_fraction=pass_fraction
        )
        context = "; indices count the pseudo via points that exact= inserted"
    result = plan_arrays(points, durations, accels, initial_velocity)
    if _validate.is_concrete(points, durations, accels, initial_velocity):
        _diagnose.raise_if_infeasible(
            result, accels, originals, context, accel_element, joint_minimum
        )
    return result


def _plan_with_check(points, durations, accels, **options) -> Plan:
    result = plan(points, durations, accels, **options)
    infeasible = ~result.feasible
    checkify.check(
        ~jnp.any(infeasible),
        "lspb_jax.plan: {count} infeasible joint(s); the first is flat index {index} of "
        "plan.feasible (shape " + str(result.feasible.shape) + ")",
        count=jnp.sum(infeasible),
        index=jnp.argmax(infeasible.reshape(-1)),
    )
    return result


plan_checked = checkify.checkify(_plan_with_check)
plan_checked.__doc__ = """:func:`plan` under ``jax.experimental.checkify``: returns ``(error, plan)``.

Works inside ``jax.jit`` (``jax.jit(lspb_jax.plan_checked)(points, durations,
accels)``); call ``error.throw()`` to raise when some joint is infeasible.
"""


def _plan_arrays(points, durations, accels, initial_velocity) -> Plan:
    """The planner on broadcast inputs: points/accels (..., n, J), durations (..., n-1),
    initial_velocity (..., J) or None (at rest); in JAX or NumPy, as the inputs are."""
    xp = _numerics.namespace(points, durations, accels, initial_velocity)
    tolerance = _numerics.TOLERANCE_ULPS * _numerics.eps(points.dtype)
    moving = initial_velocity is not None
    if not moving:
        initial_velocity = xp.zeros_like(points[..., 0, :])
    # Invalid values arrive here only under jit or from plan_numpy; flag them, compute on
    # stand-ins.
    points_ok = xp.isfinite(points)
    durations_ok = xp.isfinite(durations) & (durations > 0)
    accels_ok = xp.isfinite(accels) & (accels > 0)
    velocity_ok = xp.isfinite(initial_velocity)
    inputs_ok = (
        xp.all(points_ok, axis=-2)
        & xp.all(accels_ok, axis=-2)
        & xp.all(durations_ok, axis=-1)[..., None]
        & velocity_ok
    )
    points = xp.where(points_ok, points, 0.0)
    durations = xp.where(durations_ok, durations, 1.0)
    accels = xp.where(accels_ok, accels, 1.0)
    initial_velocity = xp.where(velocity_ok, initial_velocity, 0.0)
    v0 = initial_velocity[..., None, :]  # (..., 1, J)

    segment_durations = durations[..., :, None]  # (..., n-1, 1)
    displacement = points[..., 1:, :] - points[..., :-1, :]  # (..., n-1, J)
    if points.shape[-2] == 2 and moving:
        solved = _single_segment_moving(displacement, segment_durations, accels, v0, tolerance)
    elif points.shape[-2] == 2:
        solved = _single_segment(displacement, segment_durations, accels, tolerance)
    else:
        solved = _via_segments(displacement, segment_durations, accels, v0, tolerance)
    velocities, blend_times, roots_ok, start_sign, end_sign = solved
    blend_accels = xp.concatenate(
        [
            start_sign * accels[..., :1, :],
            xp.sign(velocities[..., 1:, :] - velocities[..., :-1, :]) * accels[..., 1:-1, :],
            end_sign * accels[..., -1:, :],
        ],
        axis=-2,
    )

    # How far each blend reaches before and after its via time.
    zero = xp.zeros_like(blend_times[..., :1, :])
    half_interior = 0.5 * blend_times[..., 1:-1, :]
    reach_after = xp.concatenate([blend_times[..., :1, :], half_interior, zero], axis=-2)
    reach_before = xp.concatenate([zero, half_interior, blend_times[..., -1:, :]], axis=-2)
    linear_times = segment_durations - reach_after[..., :-1, :] - reach_before[..., 1:, :]
    linear_ok = linear_times >= -tolerance * segment_durations
    # Round a within-tolerance negative to 0 (a select: full gradient at the tie).
    linear_times = xp.where(linear_ok & (linear_times < 0), 0.0, linear_times)

    via_times = xp.concatenate(
        [xp.zeros_like(durations[..., :1]), xp.cumsum(durations, axis=-1)], axis=-1
    )[..., :, None]  # (..., n, 1)
    blend_starts = xp.broadcast_to(via_times - reach_before, blend_times.shape)
    linear_starts = (via_times + reach_after)[..., :-1, :]
    # Interior blends are anchored at their start, on the incoming line (which
    # passes through the via point at its time); blend 0 at (0, q_0, v_0); the
    # last blend at the end point, where it is exact.
    incoming = xp.concatenate([v0, velocities], axis=-2)
    end_time = xp.broadcast_to(via_times[..., -1:, :], zero.shape)
    blend_anchor_times = xp.concatenate([blend_starts[..., :-1, :], end_time], axis=-2)
    blend_anchor_positions = xp.concatenate(
        [
            points[..., :1, :],
            (points - 0.5 * incoming * blend_times)[..., 1:-1, :],
            points[..., -1:, :],
        ],
        axis=-2,
    )
    # A blend closes (zero length) where the velocities on its two sides are equal, as for
    # a joint at rest on both sides of a via point. Any change of the inputs opens it on
    # both sides of its time, where the velocity is their mean: anchored there with that
    # mean (equal to both, bit for bit), and the next line starting one ulp later, a
    # sample exactly at a closed blend takes it, with the derivative of an open one (the
    # line's is one side's). At the start the blend's velocity is the initial one.
    # (A blend whose time underflowed to 0 with a nonzero acceleration is not closed; a
    # line with no room before the next blend keeps its start.)
    closed = (
        (blend_times[..., :-1, :] == 0)
        & (blend_accels[..., :-1, :] == 0)
        & (incoming[..., :-1, :] == velocities)
    )
    mean = incoming[..., :-1, :] + 0.5 * (velocities - incoming[..., :-1, :])  # no overflow
    interior = xp.where(closed[..., 1:, :], mean[..., 1:, :], incoming[..., 1:-1, :])
    blend_anchor_velocities = xp.concatenate([incoming[..., :1, :], interior, zero], axis=-2)
    later = _numerics.next_up(linear_starts)
    room = later <= blend_starts[..., 1:, :]
    line_starts_after = xp.where(closed & room, later, linear_starts)
    # Linear segments are anchored at their start, the end of the previous blend
    # (the first one also carries the distance covered at the initial velocity).
    start_drift = xp.concatenate(
        [v0 * blend_times[..., :1, :], xp.zeros_like(velocities[..., 1:, :])], axis=-2
    )
    linear_anchor_positions = points[..., :-1, :] + 0.5 * (
        velocities * blend_times[..., :-1, :] + start_drift
    )

    return Plan(
        points=points,
        durations=durations,
        blend_accels=blend_accels,
        blend_times=blend_times,
        linear_times=linear_times,
        linear_velocities=velocities,
        duration=via_times[..., -1, 0],
        feasible=inputs_ok & roots_ok & xp.all(linear_ok, axis=-2),
        segment_start_times=_interleave(blend_starts, line_starts_after),
        segment_accels=_interleave(blend_accels, xp.zeros_like(velocities)),
        anchor_times=_interleave(blend_anchor_times, linear_starts),
        anchor_positions=_interleave(blend_anchor_positions, linear_anchor_positions),
        anchor_velocities=_interleave(blend_anchor_velocities, velocities),
        initial_velocity=initial_velocity,
    )


def _single_segment(displacement, duration, accels, tolerance):
    """n = 2 from rest: the (possibly asymmetric) single-segment solution.

    The plateau speed v solves c v^2 - td v + |dq| = 0 with
    c = 1/(2|a_0|) + 1/(2|a_1|); the smaller root, rationalized as
    v = 2|dq| / (td + sqrt(td^2 - 4 c |dq|)), is exact for dq = 0 and has no
    cancellation for long linear segments. Symmetric accelerations reduce it
    to t_b = td/2 - sqrt(td^2/4 - |dq|/|a|).
    """
    xp = _numerics.namespace(displacement, duration, accels)
    distance = xp.abs(displacement)  # (..., 1, J)
    start, end = accels[..., :1, :], accels[..., 1:, :]
    # A joint that does not move: the curvature only meets its zero distance (a stand-in
    # for a tiny acceleration, see _numerics.idle_standin; the same bits).
    still = _numerics.idle_standin(accels, distance == 0)
    curvature = 0.5 / still[..., :1, :] + 0.5 / still[..., 1:, :]
    discriminant = xp.square(duration) - 4.0 * curvature * distance
    root = duration + _numerics.safe_sqrt(discriminant)
    speed = 2.0 * distance / root
    # v = 2 dq / (...), not sign(dq) |v|: the same bits, and smooth through dq = 0, where
    # sign(dq) would give the derivative 0 instead of 1 / td.
    velocity = 2.0 * displacement / root
    divide = _numerics.divide
    blend_times = xp.concatenate([divide(speed, start), divide(speed, end)], axis=-2)
    roots_ok = discriminant[..., 0, :] >= -tolerance * xp.square(duration[..., 0, :])
    direction = xp.sign(displacement)
    return velocity, blend_times, roots_ok, direction, -direction


def _single_segment_moving(displacement, duration, accels, v0, tolerance):
    """n = 2 from initial velocity v0: blend v0 -> v, cruise at v, blend v -> 0.

    The cruise velocity solves f(v) = dq with
    f(v) = v td - (v - v0)|v - v0| / (2|a_0|) - v|v| / (2|a_1|),
    whose slope f'(v) is the linear time, so on the feasible set f increases
    and the root is unique. For each sign pattern (s1, s2) of (v - v0, v) f
    is a quadratic A v^2 + B v + C = 0 with A = -(s1/(2|a_0|) + s2/(2|a_1|)),
    B = td + s1 v0/|a_0|, C = -s1 v0^2/(2|a_0|) - dq; its root with
    f' = +sqrt(B^2 - 4AC) >= 0 is v = -2C / (B + sqrt(B^2 - 4AC)) =
    (sqrt(B^2 - 4AC) - B) / (2A), the first form used where B >= 0 and the
    second where B < 0 (no cancellation either way). The candidate whose
    signs are consistent is the solution.
    """
    xp = _numerics.namespace(displacement, duration, accels, v0)
    # At rest throughout (v0 = 0, dq = 0) the quadratic's terms in the accelerations only
    # meet zeros, and its root's first derivatives do not depend on them: a stand-in for a
    # tiny acceleration (see _numerics.idle_standin; the same bits).
    still = _numerics.idle_standin(accels, (v0 == 0) & (displacement == 0))
    start, end = still[..., :1, :], still[..., 1:, :]
    scale = xp.abs(v0) + xp.abs(displacement) / duration + _numerics.eps(duration.dtype)
    velocity = xp.zeros_like(displacement)
    found = xp.zeros(displacement.shape, bool)
    for s1, s2 in ((1.0, 1.0), (-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0)):
        a = -(s1 * 0.5 / start + s2 * 0.5 / end)
        b = duration + s1 * v0 / start
        c = -s1 * 0.5 * xp.square(v0) / start - displacement
        discriminant = xp.square(b) - 4.0 * a * c
        root = _numerics.safe_sqrt(discriminant)
        # The root with f' = +sqrt(discriminant), in the form without cancellation:
        # -2C / (B + sqrt) where B >= 0, (sqrt - B) / (2A) where B < 0 (then a joint
        # that cannot stop within td still has a solution when A > 0).
        candidate = xp.where(
            b >= 0,
            _numerics.safe_divide(-2.0 * c, b + root),
            _numerics.safe_divide(root - b, 2.0 * a),
        )
        solvable = xp.where(b >= 0, b + root > 0, a != 0)
        consistent = (
            (discriminant >= -tolerance * xp.square(b))
            & solvable
            & (s1 * (candidate - v0) >= -tolerance * scale)
            & (s2 * candidate >= -tolerance * scale)
        )
        take = consistent & ~found
        velocity = xp.where(take, candidate, velocity)
        found = found | consistent
    change = velocity - v0
    start, end = accels[..., :1, :], accels[..., 1:, :]
    divide = _numerics.divide
    blend_times = xp.concatenate(
        [divide(xp.abs(change), start), divide(xp.abs(velocity), end)], axis=-2
    )
    return velocity, blend_times, found[..., 0, :], xp.sign(change), -xp.sign(velocity)


def _via_segments(displacement, durations, accels, v0, tolerance):
    """n >= 3: Craig's first, interior and last segments (docs/ERRATA.md).

    From an initial velocity v0 the first blend takes v0 to v_01; coasting at
    v0 covers v0 td_0, so the first-segment formulas apply to the remaining
    displacement dq - v0 td_0, and v_01 = v0 + (dq - v0 td_0) / (td_0 - t_0/2).
    """
    xp = _numerics.namespace(displacement, durations, accels, v0)
    first_displacement = displacement[..., :1, :] - v0 * durations[..., :1, :]
    first, first_ok = end_blend(
        first_displacement, durations[..., :1, :], accels[..., :1, :], tolerance
    )
    last, last_ok = end_blend(
        displacement[..., -1:, :], durations[..., -1:, :], accels[..., -1:, :], tolerance
    )
    (first_time, first_velocity), (last_time, last_velocity) = first, last
    velocities = xp.concatenate(
        [v0 + first_velocity, (displacement / durations)[..., 1:-1, :], last_velocity], axis=-2
    )
    change = xp.abs(velocities[..., 1:, :] - velocities[..., :-1, :])
    interior_times = _numerics.divide(change, accels[..., 1:-1, :])
    blend_times = xp.concatenate([first_time, interior_times, last_time], axis=-2)
    start_sign = xp.sign(first_displacement)
    end_sign = -xp.sign(displacement[..., -1:, :])
    return velocities, blend_times, first_ok & last_ok, start_sign, end_sign


def end_blend(displacement, duration, accel, tolerance):
    """Blend time and line velocity of the first (or, mirrored, the last) segment.

    t = td - sqrt(td^2 - 2|dq|/|a|), rationalized as (2|dq|/|a|) / (td + sqrt(...));
    v = dq / (td - t/2). An infeasible t is clamped to td (always), so v stays finite.
    """
    xp = _numerics.namespace(displacement, duration, accel)
    ratio = _numerics.divide(2.0 * xp.abs(displacement), accel)
    argument = xp.square(duration) - ratio
    blend = ratio / (duration + _numerics.safe_sqrt(argument))
    blend = xp.where(blend <= duration, blend, duration)
    velocity = displacement / (duration - 0.5 * blend)
    ok = argument[..., 0, :] >= -tolerance * xp.square(duration[..., 0, :])
    return (blend, velocity), ok


def _interleave(blends, lines):
    """(..., n, J) blends and (..., n-1, J) lines -> (..., 2n-1, J) in time order."""
    xp = _numerics.namespace(blends, lines)
    pairs = xp.stack([blends[..., :-1, :], lines], axis=-2)  # (..., n-1, 2, J)
    pairs = pairs.reshape(*pairs.shape[:-3], -1, pairs.shape[-1])
    return xp.concatenate([pairs, blends[..., -1:, :]], axis=-2)


plan_arrays = jax.jit(_plan_arrays)
"""The planner on broadcast JAX inputs (one compiled program per shape)."""


def plan_numpy(
    points: ArrayLike,
    durations: ArrayLike,
    accels: ArrayLike,
    *,
    initial_velocity: ArrayLike | None = None,
) -> Plan:
    """:func:`plan` on the host in NumPy: the same arithmetic, no compile, no gradient.

    For forward work where JAX's compile would cost more than the plans (64 settings
    of 12 joints plan in about half a millisecond on a 2-core CPU). Not under
    ``jax.jit``: it takes concrete arrays. Arguments
    as :func:`plan` (no ``exact``), with the same shape and type checks (a
    ``ValueError`` naming the argument). Values are flagged as under ``jax.jit``,
    never raised: an infeasible joint or a non-finite or non-positive input is
    ``False`` in ``plan.feasible`` and its outputs are finite and meaningless.
    The dtype is NumPy's promotion of the inputs (a Python number does not widen
    a float32 array; Python numbers alone give float64); in float32 the results
    match :func:`plan` to rounding (NumPy and XLA may round an operation
    differently).

    Returns:
      A :class:`Plan` of NumPy arrays; :func:`lspb_jax.evaluate_numpy` samples it.
    """
    points, durations, accels, initial_velocity, _ = _prepare(
        points, durations, accels, initial_velocity, xp=np
    )
    with np.errstate(all="ignore"):  # flagged inputs compute on stand-ins
        return _plan_arrays(points, durations, accels, initial_velocity)


def _prepare(points, durations, accels, initial_velocity=None, *, xp=jnp):
    """Check structure (always) and, for JAX (``xp``), values when concrete; broadcast to
    full shapes, in JAX's dtype (float32 unless x64) or NumPy's promotion. With NumPy,
    values are left to the planner's flags."""
    points, durations, accels = (
        _validate.floats(x, name)
        for x, name in ((points, "points"), (durations, "durations"), (accels, "accels"))
    )
    if initial_velocity is not None:
        initial_velocity = _validate.floats(initial_velocity, "initial_velocity")
    given = [x for x in (points, durations, accels, initial_velocity) if x is not None]
    dtype = (_validate.float_dtype if xp is jnp else _validate.numpy_float_dtype)(*given)
    points = _validate.as_float_array(points, "points", dtype, xp)
    durations = _validate.as_float_array(durations, "durations", dtype, xp)
    accels = _validate.as_float_array(accels, "accels", dtype, xp)
    if initial_velocity is not None:
        initial_velocity = _validate.as_float_array(initial_velocity, "initial_velocity", dtype, xp)
    if points.ndim < 2 or points.shape[-2] < 2:
        raise ValueError(
            f"points must have shape (..., n, J) with n >= 2 via points; got shape {points.shape}"
        )
    n, joints = points.shape[-2:]
    if durations.ndim < 1 or durations.shape[-1] != n - 1:
        raise ValueError(
            f"durations must have shape (..., n-1) = (..., {n - 1}) for n = {n} points; "
            f"got shape {durations.shape}"
        )
    try:
        np.broadcast_shapes(accels.shape[-2:], (n, joints))
        batch = np.broadcast_shapes(points.shape[:-2], durations.shape[:-1], accels.shape[:-2])
        if initial_velocity is not None:
            np.broadcast_shapes(initial_velocity.shape[-1:], (joints,))
            batch = np.broadcast_shapes(batch, initial_velocity.shape[:-1])
    except ValueError:
        velocity = (
            ""
            if initial_velocity is None
            else f", initial_velocity {initial_velocity.shape} = (..., J)"
        )
        raise ValueError(
            f"points {points.shape} = (..., n, J), durations {durations.shape} = (..., n-1), "
            f"accels {accels.shape} (broadcastable to (..., n, J)){velocity}: batch shapes that do not "
            "broadcast together"
        ) from None
    originals = {"points": points.shape, "durations": durations.shape, "accels": accels.shape}
    if xp is jnp:  # with NumPy the planner flags values instead
        for name, value in (("points", points), ("durations", durations), ("accels", accels)):
            if _validate.is_concrete(value):  # each argument alone: any of them may be traced
                _validate.check_finite(name, value)
        if _validate.is_concrete(durations):
            _validate.check_positive("durations", durations, "a segment duration")
        if _validate.is_concrete(accels):
            _validate.check_positive("accels", accels, "an acceleration magnitude")
        if initial_velocity is not None and _validate.is_concrete(initial_velocity):
            _validate.check_finite("initial_velocity", initial_velocity)
    full = (*batch, n, joints)
    if initial_velocity is not None:
        initial_velocity = xp.broadcast_to(initial_velocity, (*batch, joints))
    return (
        xp.broadcast_to(points, full),
        xp.broadcast_to(durations, (*batch, n - 1)),
        xp.broadcast_to(accels, full),
        initial_velocity,
        originals,
    )
