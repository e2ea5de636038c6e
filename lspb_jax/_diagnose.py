"""Eager explanations of infeasible plans: which argument, which index, which bound."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lspb_jax import _numerics, _validate


class InfeasiblePlanError(ValueError):
    """Valid inputs whose plan is infeasible: an acceleration below its bound, or
    blends that overlap. The message names the element and the bound."""


def raise_if_infeasible(
    result,
    accels,
    originals,
    context: str = "",
    accel_element: Callable[[tuple], str] | None = None,
    joint_minimum: Callable[[tuple], float] | None = None,
) -> None:
    """Eager path: explain the first infeasible joint, with its index and bound.

    ``accel_element`` names the argument behind ``accels[(..., point, joint)]`` (an
    index of the broadcast accelerations); by default ``accels[...]`` at that index,
    marked as a broadcast index where the accelerations were broadcast. ``joint_minimum``,
    where every blend of a joint takes one acceleration (``plan_with_limits``), gives the
    least such acceleration at which the joint of ``accels[(..., point, joint)]`` fits, for
    the overlapping-blends message (whose one-blend bounds assume the others stay).
    """
    feasible = np.asarray(result.feasible)
    if feasible.all():
        return
    if accel_element is None:
        note = "" if originals["accels"] == accels.shape else " (index after broadcasting)"

        def accel_element(where):
            return _validate.element("accels", where)
    else:
        note = ""
    points = np.asarray(result.points, dtype=np.float64)
    durations = np.asarray(result.durations, dtype=np.float64)
    accels = np.asarray(accels, dtype=np.float64)
    blend_times = np.asarray(result.blend_times, dtype=np.float64)
    linear_times = np.asarray(result.linear_times, dtype=np.float64)
    tolerance = _numerics.TOLERANCE_ULPS * _numerics.eps(result.points.dtype)
    n = points.shape[-2]
    td = durations[..., :, None]
    displacement = np.diff(points, axis=-2)  # (..., n-1, J)
    # From a moving start, the first segment's formulas see dq - v0 td.
    v0 = np.asarray(result.initial_velocity, dtype=np.float64)
    displacement[..., 0, :] -= v0 * td[..., 0, :]
    distance = np.abs(displacement)
    moving = bool(np.any(v0 != 0))
    count = f" ({int((~feasible).sum())} infeasible joint(s) in all){context}"

    def below(point: int, minimum: np.ndarray, segment: int, mask: np.ndarray, how: str):
        index = _validate.first_index(mask)
        b, j = index[:-1], index[-1]
        where = (*b, point, j)
        return (
            f"{accel_element(where)} = {accels[where]:.6g} is below the minimum "
            f"{minimum[(*b, j)]:.6g} for segment {segment}->{segment + 1} of joint {j}{how}{note}"
            f"{count}"
        )

    if n == 2 and moving:
        index = _validate.first_index(~feasible)
        *b, j = index
        start, end = (*b, 0, j), (*b, 1, j)
        raise InfeasiblePlanError(
            f"no single segment from initial_velocity[{_validate.format_index(index)}] = "
            f"{v0[index]:.6g} reaches points[{_validate.format_index(end)}] "
            f"in {_validate.element('durations', _validate.unbroadcast((*b, 0), originals['durations']))}"
            f" = {td[(*b, 0, 0)]:.6g} s "
            f"with {accel_element(start)} = {accels[start]:.6g} and {accel_element(end)} = "
            f"{accels[end]:.6g}: raise the accelerations or the duration{note}{count}"
        )
    if n == 2:
        a0, a1 = accels[..., 0, :], accels[..., 1, :]
        d2 = td[..., 0, :] ** 2
        bad = d2 - 2.0 * distance[..., 0, :] * (1 / a0 + 1 / a1) < -tolerance * d2
        d2 = np.broadcast_to(d2, bad.shape)
        index = _validate.first_index(bad)
        # Feasible iff 1/a0 + 1/a1 <= td^2 / (2|dq|): one acceleration's bound given the
        # other's. Blame the one whose bound, given the other, exists; with equal
        # magnitudes, or where neither alone can be enough, the symmetric bound 4|dq|/td^2.
        room = float(d2[index] / (2.0 * distance[..., 0, :][index]))
        start, end = float(a0[index]), float(a1[index])
        symmetric = 4.0 * distance[..., 0, :] / d2
        if start != end and room - 1.0 / end > 0:
            point, minimum, how = 0, 1.0 / (room - 1.0 / end), " given the end acceleration"
        elif start != end and room - 1.0 / start > 0:
            point, minimum, how = 1, 1.0 / (room - 1.0 / start), " given the start acceleration"
        else:
            point, minimum = 0, float(symmetric[index])
            how = "" if start == end else " (the minimum for equal magnitudes)"
        fill = np.full(bad.shape, minimum)
        raise InfeasiblePlanError(below(point, fill, 0, bad, how))
    for point, segment in ((0, 0), (n - 1, n - 2)):
        d2 = td[..., segment, :] ** 2
        minimum = 2.0 * distance[..., segment, :] / d2
        bad = (
            d2 - 2.0 * distance[..., segment, :] / accels[..., point, :] < -tolerance * d2
        ) & ~feasible
        if bad.any():
            raise InfeasiblePlanError(below(point, minimum, segment, bad, " (2|dq|/td**2)"))
    bad = (linear_times < -tolerance * td) & ~feasible[..., None, :]
    index = _validate.first_index(bad)
    if index is None:  # invalid inputs are refused before planning; keep a safe message
        raise InfeasiblePlanError(
            f"lspb_jax.plan: infeasible joint at {_validate.first_index(~feasible)}"
        )
    *b, segment, j = index
    b = tuple(b)
    needed = td[(*b, segment, 0)] - linear_times[index]
    message = (
        f"the blends at points {segment} and {segment + 1} overlap on segment {segment}->"
        f"{segment + 1} of joint {j}: they need {needed:.6g} s but "
        f"{_validate.element('durations', _validate.unbroadcast((*b, segment), originals['durations']))}"
        f" = {td[(*b, segment, 0)]:.6g} s "
        f"(linear time {linear_times[index]:.6g} s < 0)"
    )
    # Where one end of the segment is an interior blend, its minimum acceleration
    # given the other end's blend is |dv| / (2 (td - reach of the other blend)).
    hints = []
    if joint_minimum is not None:  # every blend of the joint at one acceleration
        where = (*b, segment, j)
        hints.append(
            f"{accel_element(where)} = {accels[where]:.6g} is below the minimum "
            f"{joint_minimum(where):.6g} for these durations"
        )
    for point, other, other_weight in (
        ()
        if joint_minimum is not None
        else (
            (segment + 1, segment, 1.0 if segment == 0 else 0.5),
            (segment, segment + 1, 1.0 if segment + 1 == n - 1 else 0.5),
        )
    ):
        if 0 < point < n - 1:
            room = td[(*b, segment, 0)] - other_weight * blend_times[(*b, other, j)]
            dv = blend_times[(*b, point, j)] * accels[(*b, point, j)]
            if room > 0:
                where = (*b, point, j)
                hints.append(
                    f"{accel_element(where)} = {accels[where]:.6g} is below the minimum "
                    f"{dv / (2.0 * room):.6g} for segment {segment}->{segment + 1} of joint {j}"
                )
    hint = (
        "; " + " or ".join(hints) if hints else "; lengthen the duration or raise the accelerations"
    )
    raise InfeasiblePlanError(message + hint + note + count)
