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
seed document's table corrected as in ERRATA.md). Given via points ``q_k``,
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

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import checkify
from jax.typing import ArrayLike

from lspb_jax import _numerics, _validate


class Plan(NamedTuple):
    """A batch of planned LSPB trajectories (a pytree: jit, vmap, grad, scan).

    The per-segment polynomials are stored about an *anchor*: on segment ``s``
    ``q(t) = anchor_positions + anchor_velocities u + segment_accels u^2 / 2``
    with ``u = t - anchor_times``. Anchors sit where the trajectory is known
    exactly (the start point, the end point, the start of each linear segment
    or interior blend), which keeps the ends exact and the gradients exact at
    the minimum acceleration. :attr:`segment_start_positions` and
    :attr:`segment_start_velocities` give the classic start-of-segment table.
    """

    points: jax.Array
    """(..., n, J) via points [rad]."""
    durations: jax.Array
    """(..., n-1) durations between neighbouring via points [s]."""
    blend_accels: jax.Array
    """(..., n, J) signed blend accelerations [rad/s^2]."""
    blend_times: jax.Array
    """(..., n, J) blend durations [s]."""
    linear_times: jax.Array
    """(..., n-1, J) linear-segment durations [s] (negative: overlapping blends)."""
    linear_velocities: jax.Array
    """(..., n-1, J) linear-segment velocities [rad/s]."""
    duration: jax.Array
    """(...) total duration, the sum of ``durations`` [s]."""
    feasible: jax.Array
    """(..., J) bool: the joint's inputs are valid and its blends fit."""
    segment_start_times: jax.Array
    """(..., S, J) start time of each segment [s]."""
    segment_accels: jax.Array
    """(..., S, J) acceleration on each segment [rad/s^2]."""
    anchor_times: jax.Array
    """(..., S, J) anchor time of each segment's polynomial [s]."""
    anchor_positions: jax.Array
    """(..., S, J) position at the anchor time [rad]."""
    anchor_velocities: jax.Array
    """(..., S, J) velocity at the anchor time [rad/s]."""

    @property
    def num_points(self) -> int:
        return self.points.shape[-2]

    @property
    def num_joints(self) -> int:
        return self.points.shape[-1]

    @property
    def num_segments(self) -> int:
        return 2 * self.num_points - 1

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.duration.shape

    @property
    def via_times(self) -> jax.Array:
        """(..., n) nominal time of each via point [s]."""
        zero = jnp.zeros_like(self.durations[..., :1])
        return jnp.concatenate([zero, jnp.cumsum(self.durations, axis=-1)], axis=-1)

    @property
    def segment_end_times(self) -> jax.Array:
        """(..., S, J) end time of each segment [s] (the last ends at ``duration``)."""
        end = jnp.broadcast_to(
            self.duration[..., None, None], self.segment_start_times[..., :1, :].shape
        )
        return jnp.concatenate([self.segment_start_times[..., 1:, :], end], axis=-2)

    @property
    def segment_durations(self) -> jax.Array:
        """(..., S, J) duration of each segment [s]."""
        return self.segment_end_times - self.segment_start_times

    @property
    def segment_start_velocities(self) -> jax.Array:
        """(..., S, J) velocity at the start of each segment [rad/s]."""
        u = self.segment_start_times - self.anchor_times
        return self.anchor_velocities + self.segment_accels * u

    @property
    def segment_start_positions(self) -> jax.Array:
        """(..., S, J) position at the start of each segment [rad]."""
        u = self.segment_start_times - self.anchor_times
        return self.anchor_positions + u * (self.anchor_velocities + 0.5 * self.segment_accels * u)


def plan(points: ArrayLike, durations: ArrayLike, accels: ArrayLike) -> Plan:
    """Plan LSPB trajectories through via points (Craig's method).

    Args:
      points: (..., n, J) via points [rad], ``n >= 2``.
      durations: (..., n-1) duration of each segment between neighbouring via
        points [s], shared by all joints; positive.
      accels: blend acceleration magnitudes [rad/s^2], positive, broadcastable
        to (..., n, J): for example a scalar, (n, 1) per point, or (..., n, J).
        The sign of each blend's acceleration follows the motion.

    The batch shapes ``...`` of the three arguments broadcast together.

    Returns:
      A :class:`Plan`. Evaluate it with :func:`lspb_jax.evaluate` or the
      real-time generator :mod:`lspb_jax.realtime`.

    Raises:
      ValueError: on shapes that do not fit (always), and in eager calls on
        non-finite values, non-positive durations or accelerations, and
        infeasible joints (an acceleration below its bound, overlapping
        blends); the message names the argument, the index and the bound.
        Under a JAX transformation nothing is raised: an infeasible joint is
        marked ``False`` in ``plan.feasible``, its outputs are finite (and
        meaningless), and other batch elements are unaffected. For errors from
        traced code use :func:`plan_checked`.
    """
    points, durations, accels, originals = _prepare(points, durations, accels)
    result = _plan(points, durations, accels)
    if _validate.is_concrete(points, durations, accels):
        _raise_if_infeasible(result, accels, originals)
    return result


def _plan_with_check(points, durations, accels) -> Plan:
    result = plan(points, durations, accels)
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


@jax.jit
def _plan(points: jax.Array, durations: jax.Array, accels: jax.Array) -> Plan:
    """The planner on broadcast inputs: points/accels (..., n, J), durations (..., n-1)."""
    tolerance = _numerics.TOLERANCE_ULPS * _numerics.eps(points.dtype)
    # Invalid values can only arrive here under jit; flag them, compute on stand-ins.
    points_ok = jnp.isfinite(points)
    durations_ok = jnp.isfinite(durations) & (durations > 0)
    accels_ok = jnp.isfinite(accels) & (accels > 0)
    inputs_ok = (
        jnp.all(points_ok, axis=-2)
        & jnp.all(accels_ok, axis=-2)
        & jnp.all(durations_ok, axis=-1)[..., None]
    )
    points = jnp.where(points_ok, points, 0.0)
    durations = jnp.where(durations_ok, durations, 1.0)
    accels = jnp.where(accels_ok, accels, 1.0)

    segment_durations = durations[..., :, None]  # (..., n-1, 1)
    displacement = points[..., 1:, :] - points[..., :-1, :]  # (..., n-1, J)
    if points.shape[-2] == 2:
        velocities, blend_times, roots_ok = _single_segment(
            displacement, segment_durations, accels, tolerance
        )
        interior_accels = accels[..., 1:-1, :]
    else:
        velocities, blend_times, roots_ok = _via_segments(
            displacement, segment_durations, accels, tolerance
        )
        interior_accels = (
            jnp.sign(velocities[..., 1:, :] - velocities[..., :-1, :]) * accels[..., 1:-1, :]
        )
    blend_accels = jnp.concatenate(
        [
            jnp.sign(displacement[..., :1, :]) * accels[..., :1, :],
            interior_accels,
            -jnp.sign(displacement[..., -1:, :]) * accels[..., -1:, :],
        ],
        axis=-2,
    )

    # How far each blend reaches before and after its via time.
    zero = jnp.zeros_like(blend_times[..., :1, :])
    half_interior = 0.5 * blend_times[..., 1:-1, :]
    reach_after = jnp.concatenate([blend_times[..., :1, :], half_interior, zero], axis=-2)
    reach_before = jnp.concatenate([zero, half_interior, blend_times[..., -1:, :]], axis=-2)
    linear_times = segment_durations - reach_after[..., :-1, :] - reach_before[..., 1:, :]
    linear_ok = linear_times >= -tolerance * segment_durations
    # Round a within-tolerance negative to 0 (a select: full gradient at the tie).
    linear_times = jnp.where(linear_ok & (linear_times < 0), 0.0, linear_times)

    via_times = jnp.concatenate(
        [jnp.zeros_like(durations[..., :1]), jnp.cumsum(durations, axis=-1)], axis=-1
    )[..., :, None]  # (..., n, 1)
    blend_starts = jnp.broadcast_to(via_times - reach_before, blend_times.shape)
    linear_starts = (via_times + reach_after)[..., :-1, :]
    # Blends are anchored at their start, on the incoming line; the last blend at
    # the end point, where it is exact.
    incoming = jnp.concatenate([jnp.zeros_like(velocities[..., :1, :]), velocities], axis=-2)
    end_time = jnp.broadcast_to(via_times[..., -1:, :], zero.shape)
    blend_anchor_times = jnp.concatenate([blend_starts[..., :-1, :], end_time], axis=-2)
    blend_anchor_positions = jnp.concatenate(
        [(points - 0.5 * incoming * blend_times)[..., :-1, :], points[..., -1:, :]], axis=-2
    )
    blend_anchor_velocities = jnp.concatenate([incoming[..., :-1, :], zero], axis=-2)
    # Linear segments are anchored at their start, the end of the previous blend.
    linear_anchor_positions = points[..., :-1, :] + 0.5 * velocities * blend_times[..., :-1, :]

    return Plan(
        points=points,
        durations=durations,
        blend_accels=blend_accels,
        blend_times=blend_times,
        linear_times=linear_times,
        linear_velocities=velocities,
        duration=via_times[..., -1, 0],
        feasible=inputs_ok & roots_ok & jnp.all(linear_ok, axis=-2),
        segment_start_times=_interleave(blend_starts, linear_starts),
        segment_accels=_interleave(blend_accels, jnp.zeros_like(velocities)),
        anchor_times=_interleave(blend_anchor_times, linear_starts),
        anchor_positions=_interleave(blend_anchor_positions, linear_anchor_positions),
        anchor_velocities=_interleave(blend_anchor_velocities, velocities),
    )


def _single_segment(displacement, duration, accels, tolerance):
    """n = 2: the (possibly asymmetric) single-segment solution.

    The plateau speed v solves c v^2 - td v + |dq| = 0 with
    c = 1/(2|a_0|) + 1/(2|a_1|); the smaller root, rationalized as
    v = 2|dq| / (td + sqrt(td^2 - 4 c |dq|)), is exact for dq = 0 and has no
    cancellation for long linear segments. Symmetric accelerations reduce it
    to t_b = td/2 - sqrt(td^2/4 - |dq|/|a|).
    """
    distance = jnp.abs(displacement)  # (..., 1, J)
    start, end = accels[..., :1, :], accels[..., 1:, :]
    curvature = 0.5 / start + 0.5 / end
    discriminant = jnp.square(duration) - 4.0 * curvature * distance
    speed = 2.0 * distance / (duration + _numerics.safe_sqrt(discriminant))
    blend_times = jnp.concatenate([speed / start, speed / end], axis=-2)
    roots_ok = discriminant[..., 0, :] >= -tolerance * jnp.square(duration[..., 0, :])
    return jnp.sign(displacement) * speed, blend_times, roots_ok


def _via_segments(displacement, durations, accels, tolerance):
    """n >= 3: Craig's first, interior and last segments (ERRATA.md)."""
    first, first_ok = _end_blend(
        displacement[..., :1, :], durations[..., :1, :], accels[..., :1, :], tolerance
    )
    last, last_ok = _end_blend(
        displacement[..., -1:, :], durations[..., -1:, :], accels[..., -1:, :], tolerance
    )
    (first_time, first_velocity), (last_time, last_velocity) = first, last
    velocities = jnp.concatenate(
        [first_velocity, (displacement / durations)[..., 1:-1, :], last_velocity], axis=-2
    )
    interior_times = (
        jnp.abs(velocities[..., 1:, :] - velocities[..., :-1, :]) / accels[..., 1:-1, :]
    )
    blend_times = jnp.concatenate([first_time, interior_times, last_time], axis=-2)
    return velocities, blend_times, first_ok & last_ok


def _end_blend(displacement, duration, accel, tolerance):
    """Blend time and line velocity of the first (or, mirrored, the last) segment.

    t = td - sqrt(td^2 - 2|dq|/|a|), rationalized as (2|dq|/|a|) / (td + sqrt(...));
    v = dq / (td - t/2). Under jit an infeasible t is clamped to td so v stays finite.
    """
    ratio = 2.0 * jnp.abs(displacement) / accel
    argument = jnp.square(duration) - ratio
    blend = ratio / (duration + _numerics.safe_sqrt(argument))
    blend = jnp.where(blend <= duration, blend, duration)
    velocity = displacement / (duration - 0.5 * blend)
    ok = argument[..., 0, :] >= -tolerance * jnp.square(duration[..., 0, :])
    return (blend, velocity), ok


def _interleave(blends: jax.Array, lines: jax.Array) -> jax.Array:
    """(..., n, J) blends and (..., n-1, J) lines -> (..., 2n-1, J) in time order."""
    pairs = jnp.stack([blends[..., :-1, :], lines], axis=-2)  # (..., n-1, 2, J)
    pairs = pairs.reshape(*pairs.shape[:-3], -1, pairs.shape[-1])
    return jnp.concatenate([pairs, blends[..., -1:, :]], axis=-2)


def _prepare(points, durations, accels):
    """Check structure (always) and values (when concrete); broadcast to full shapes."""
    dtype = _validate.float_dtype(points, durations, accels)
    points = _validate.as_float_array(points, "points", dtype)
    durations = _validate.as_float_array(durations, "durations", dtype)
    accels = _validate.as_float_array(accels, "accels", dtype)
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
    except ValueError:
        raise ValueError(
            f"points {points.shape} = (..., n, J), durations {durations.shape} = (..., n-1) and "
            f"accels {accels.shape} (broadcastable to (..., n, J)) have batch shapes that do not "
            "broadcast together"
        ) from None
    originals = {"points": points.shape, "durations": durations.shape, "accels": accels.shape}
    if _validate.is_concrete(points, durations, accels):
        for name, value in (("points", points), ("durations", durations), ("accels", accels)):
            _validate.check_finite(name, value)
        _validate.check_positive("durations", durations, "a segment duration")
        _validate.check_positive("accels", accels, "an acceleration magnitude")
    full = (*batch, n, joints)
    return (
        jnp.broadcast_to(points, full),
        jnp.broadcast_to(durations, (*batch, n - 1)),
        jnp.broadcast_to(accels, full),
        originals,
    )


def _raise_if_infeasible(result: Plan, accels: jax.Array, originals) -> None:
    """Eager path: explain the first infeasible joint, with its index and bound."""
    feasible = np.asarray(result.feasible)
    if feasible.all():
        return
    note = "" if originals["accels"] == accels.shape else " (index after broadcasting)"
    points = np.asarray(result.points, dtype=np.float64)
    durations = np.asarray(result.durations, dtype=np.float64)
    accels = np.asarray(accels, dtype=np.float64)
    blend_times = np.asarray(result.blend_times, dtype=np.float64)
    linear_times = np.asarray(result.linear_times, dtype=np.float64)
    tolerance = _numerics.TOLERANCE_ULPS * _numerics.eps(result.points.dtype)
    n = points.shape[-2]
    distance = np.abs(np.diff(points, axis=-2))  # (..., n-1, J)
    td = durations[..., :, None]
    count = f" ({int((~feasible).sum())} infeasible joint(s) in all)"

    def below(point: int, minimum: np.ndarray, segment: int, mask: np.ndarray, how: str):
        index = _validate.first_index(mask)
        b, j = index[:-1], index[-1]
        where = (*b, point, j)
        return (
            f"{_validate.element('accels', where)} = {accels[where]:.6g} is below the minimum "
            f"{minimum[(*b, j)]:.6g} for segment {segment}->{segment + 1} of joint {j}{how}{note}"
            f"{count}"
        )

    if n == 2:
        a0, a1 = accels[..., 0, :], accels[..., 1, :]
        d2 = td[..., 0, :] ** 2
        bad = d2 - 2.0 * distance[..., 0, :] * (1 / a0 + 1 / a1) < -tolerance * d2
        # With equal accelerations the bound is 4|dq|/td^2; otherwise the start
        # acceleration's bound given the end one.
        symmetric = 4.0 * distance[..., 0, :] / d2
        with np.errstate(divide="ignore"):
            slack = d2 / (2.0 * distance[..., 0, :]) - 1.0 / a1
            given = np.where(slack > 0, 1.0 / np.where(slack > 0, slack, 1.0), np.inf)
        minimum = np.where(a0 == a1, symmetric, given)
        how = np.where(a0 == a1, "", " given the end acceleration")
        index = _validate.first_index(bad)
        raise ValueError(below(0, minimum, 0, bad, str(how[index])))
    for point, segment in ((0, 0), (n - 1, n - 2)):
        d2 = td[..., segment, :] ** 2
        minimum = 2.0 * distance[..., segment, :] / d2
        bad = (
            d2 - 2.0 * distance[..., segment, :] / accels[..., point, :] < -tolerance * d2
        ) & ~feasible
        if bad.any():
            raise ValueError(below(point, minimum, segment, bad, " (2|dq|/td**2)"))
    bad = (linear_times < -tolerance * td) & ~feasible[..., None, :]
    index = _validate.first_index(bad)
    if index is None:  # invalid inputs are refused before planning; keep a safe message
        raise ValueError(f"lspb_jax.plan: infeasible joint at {_validate.first_index(~feasible)}")
    *b, segment, j = index
    b = tuple(b)
    needed = td[(*b, segment, 0)] - linear_times[index]
    message = (
        f"the blends at points {segment} and {segment + 1} overlap on segment {segment}->"
        f"{segment + 1} of joint {j}: they need {needed:.6g} s but "
        f"{_validate.element('durations', (*b, segment))} = {td[(*b, segment, 0)]:.6g} s "
        f"(linear time {linear_times[index]:.6g} s < 0)"
    )
    # Where one end of the segment is an interior blend, its minimum acceleration
    # given the other end's blend is |dv| / (2 (td - reach of the other blend)).
    hints = []
    for point, other, other_weight in (
        (segment + 1, segment, 1.0 if segment == 0 else 0.5),
        (segment, segment + 1, 1.0 if segment + 1 == n - 1 else 0.5),
    ):
        if 0 < point < n - 1:
            room = td[(*b, segment, 0)] - other_weight * blend_times[(*b, other, j)]
            dv = blend_times[(*b, point, j)] * accels[(*b, point, j)]
            if room > 0:
                where = (*b, point, j)
                hints.append(
                    f"{_validate.element('accels', where)} = {accels[where]:.6g} is below the minimum "
                    f"{dv / (2.0 * room):.6g} for segment {segment}->{segment + 1} of joint {j}"
                )
    hint = (
        "; " + " or ".join(hints) if hints else "; lengthen the duration or raise the accelerations"
    )
    raise ValueError(message + hint + note + count)
