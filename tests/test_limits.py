"""Limits-aware timing: closed forms, peers (ruckig, Robotics Toolbox), tightness, limits."""

import re

import jax
import numpy as np
import pytest
import roboticstoolbox as rtb
import ruckig
from conftest import x64_enabled
from hypothesis import given
from hypothesis import strategies as st

import lspb_jax


def closed_form(distance, v, a):
    return np.where(distance >= v * v / a, distance / v + v / a, 2 * np.sqrt(distance / a))


@given(st.integers(0, 2**31), st.sampled_from([(), (3,), (2, 2)]))
def test_single_segment_closed_form_and_limits(seed, batch):
    rng = np.random.default_rng(seed)
    joints = 12
    q0 = rng.uniform(-1.5, 1.5, (*batch, joints))
    qf = q0 + rng.uniform(-2, 2, (*batch, joints)) * (rng.random((*batch, joints)) < 0.9)
    vmax = rng.uniform(0.3, 3.0, joints)
    amax = rng.uniform(1.0, 20.0, joints)
    points = np.stack([q0, qf], axis=-2).astype(np.float32)
    timing = lspb_jax.time_optimal(points, vmax.astype(np.float32), amax.astype(np.float32))
    want = np.max(closed_form(np.abs(qf - q0), vmax, amax), axis=-1)
    np.testing.assert_allclose(timing.durations[..., 0], np.maximum(want, 1e-3), rtol=1e-5)
    planned = lspb_jax.plan(points, timing.durations, timing.accels)
    assert np.all(
        lspb_jax.within_limits(
            planned, max_velocity=vmax.astype(np.float32), max_acceleration=amax.astype(np.float32)
        )
    )
    t = np.linspace(0, float(np.max(timing.durations)), 2000, dtype=np.float32)
    s = lspb_jax.evaluate(planned, t)
    assert np.all(np.abs(s.qd) <= vmax * (1 + 1e-5))
    assert np.all(np.abs(s.qdd) <= amax * (1 + 1e-6))


def via_problem(seed, batch=(4,), n=5, joints=12):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (*batch, n, joints))
    points[..., 2, :3] = points[..., 1, :3]  # some joints rest for a segment
    vmax = rng.uniform(0.5, 2.0, joints)
    amax = rng.uniform(2.0, 10.0, joints)
    return points.astype(np.float32), vmax.astype(np.float32), amax.astype(np.float32)


@pytest.mark.parametrize("seed,n", [(0, 3), (1, 5), (2, 8)])
def test_via_points_respect_limits_and_are_tight(seed, n):
    points, vmax, amax = via_problem(seed, n=n)
    timing = lspb_jax.time_optimal(points, vmax, amax)
    assert np.all(timing.feasible)
    planned = lspb_jax.plan(points, timing.durations, timing.accels)
    assert np.all(planned.feasible)
    assert np.all(lspb_jax.within_limits(planned, max_velocity=vmax, max_acceleration=amax))
    t = np.linspace(0, float(np.max(planned.duration)), 4000, dtype=np.float32)
    s = lspb_jax.evaluate(planned, t)
    assert np.all(np.abs(s.qd) <= vmax * (1 + 1e-5))
    assert np.all(np.abs(s.qdd) <= amax * (1 + 1e-6))
    # No segment can be shortened on its own (by 0.5%) without breaking a limit.
    run = jax.jit(lspb_jax.plan)
    for k in range(n - 1):
        shorter = np.array(timing.durations)
        shorter[..., k] *= 0.995
        p = run(points, shorter, timing.accels)
        ok = np.asarray(p.feasible) & (np.asarray(p.peak_velocity) <= vmax * (1 + 1e-6))
        assert not np.any(np.all(ok, axis=-1)), f"segment {k} could be shorter"


@pytest.mark.parametrize("n", [3, 4, 6])
def test_no_segment_of_a_random_problem_can_be_shortened(x64, n):
    """Over random problems (limits over decades, some joints at rest), no single segment of
    time_optimal's timing can be shortened by 0.5% within the limits (before the bisection
    polish about one problem in five could, by up to 22% of its total time)."""
    rng = np.random.default_rng(13 + n)
    B, J = 300, 6
    points = rng.uniform(-1.5, 1.5, (B, n, J)) * 10.0 ** rng.uniform(-3, 0, (B, 1, J))
    points = np.where(rng.uniform(size=(B, n, J)) < 0.2, np.roll(points, 1, axis=1), points)
    vmax, amax = 10 ** rng.uniform(-1, 1, (B, J)), 10 ** rng.uniform(-1, 2, (B, J))
    timing = jax.jit(lspb_jax.time_optimal)(points, vmax, amax)
    assert np.all(timing.feasible)
    run = jax.jit(lspb_jax.plan)
    limits = jax.jit(lspb_jax.within_limits)
    ok = limits(
        run(points, timing.durations, timing.accels), max_velocity=vmax, max_acceleration=amax
    )
    assert np.all(ok)
    for k in range(n - 1):
        shorter = np.array(timing.durations)
        shorter[:, k] *= 0.995
        planned = run(points, shorter, timing.accels)
        fits = np.all(limits(planned, max_velocity=vmax, max_acceleration=amax), axis=-1)
        assert not np.any(fits), f"segment {k} of problems {np.flatnonzero(fits)} could be shorter"


def test_position_range_covers_the_trajectory_from_a_moving_start(x64):
    """From a moving start the trajectory overshoots its via points; position_range bounds
    all of it (only the via points were checked: feasible with q down to -0.05 in [-0.01, 1]).
    The extremes are checked against dense samples of the trajectory."""
    with pytest.raises(ValueError, match=r"joint 0 of plan\[\] reaches -0.05 at t = 0.05 s"):
        lspb_jax.plan_with_limits(
            [[0.0], [0.5], [1.0]], [0.5, 0.5], 5.0, 40.0, position_range=([-0.01], [1.0]),
            initial_velocity=[-2.0],
        )  # fmt: skip
    rng = np.random.default_rng(5)
    points = rng.uniform(-1, 1, (50, 4, 3))
    durations = rng.uniform(0.5, 1.0, (50, 3))
    planned = lspb_jax.plan(points, durations, 30.0, initial_velocity=rng.uniform(-3, 3, (50, 3)))
    assert np.all(planned.feasible)
    t = np.linspace(0.0, float(np.max(planned.duration)), 40001)
    q = np.asarray(jax.vmap(lspb_jax.evaluate, (0, None))(planned, t).q)  # (50, T, 3)
    low, high = q.min(axis=1), q.max(axis=1)
    check = jax.jit(lspb_jax.within_limits)
    assert np.all(check(planned, position_range=(low - 1e-6, high + 1e-6)))
    span = high - low
    overshoot = (low < points.min(axis=1) - 1e-3) | (high > points.max(axis=1) + 1e-3)
    assert np.any(overshoot)  # past the via points somewhere
    np.testing.assert_array_equal(
        np.asarray(check(planned, position_range=(low + 1e-3 * span, high + 1e-6))), False
    )
    np.testing.assert_array_equal(
        np.asarray(check(planned, position_range=(low - 1e-6, high - 1e-3 * span))), False
    )


def test_time_optimal_elements_do_not_depend_on_their_batch(x64):
    """The first half of a batch gets the same timing, bit for bit, beside two different
    second halves: each element's polish passes stop on its own (12 random batches of the
    batch-wide count showed no difference either; the extra passes move converged elements
    by less than its 0.01% threshold, if at all)."""
    rng = np.random.default_rng(19)
    B, n, J = 200, 6, 6

    def problems(count):
        points = rng.uniform(-1.5, 1.5, (count, n, J)) * 10.0 ** rng.uniform(-3, 0, (count, 1, J))
        return points, 10 ** rng.uniform(-1, 1, (count, J)), 10 ** rng.uniform(-1, 2, (count, J))

    first, second, third = problems(B // 2), problems(B // 2), problems(B // 2)
    run = jax.jit(lspb_jax.time_optimal)
    one = run(*(np.concatenate([a, b]) for a, b in zip(first, second, strict=True)))
    two = run(*(np.concatenate([a, b]) for a, b in zip(first, third, strict=True)))
    np.testing.assert_array_equal(one.durations[: B // 2], two.durations[: B // 2])


def test_synchronized_arrival():
    points, vmax, amax = via_problem(3, n=4)
    timing = lspb_jax.time_optimal(points, vmax, amax)
    # One duration per segment for all joints: at the plan's end every joint, whatever its
    # own distance, is at rest at the last point (that no segment could be shorter is
    # test_via_points_respect_limits_and_are_tight's).
    planned = lspb_jax.plan(points, timing.durations, timing.accels)
    end = np.asarray(planned.duration)
    at_end = lspb_jax.evaluate(planned, end[:, None])
    np.testing.assert_allclose(at_end.q[:, 0], points[:, -1], atol=1e-5)
    np.testing.assert_allclose(at_end.qd[:, 0], 0.0, atol=1e-4)


def ruckig_duration(distance, vmax, amax):
    dofs = len(distance)
    otg = ruckig.Ruckig(dofs)
    inp = ruckig.InputParameter(dofs)
    inp.current_position = [0.0] * dofs
    inp.target_position = list(map(float, distance))
    inp.max_velocity = list(map(float, vmax))
    inp.max_acceleration = list(map(float, amax))
    inp.max_jerk = [1e7] * dofs  # very large: tends to the acceleration-limited profile
    trajectory = ruckig.Trajectory(dofs)
    assert otg.calculate(inp, trajectory) == ruckig.Result.Working
    return trajectory.duration


def test_matches_ruckig_minimum_duration():
    rng = np.random.default_rng(5)
    for _ in range(20):
        joints = int(rng.integers(1, 13))
        distance = rng.uniform(-2, 2, joints)
        vmax, amax = rng.uniform(0.3, 3.0, joints), rng.uniform(1.0, 20.0, joints)
        points = np.stack([np.zeros(joints), distance]).astype(np.float32)
        ours = float(
            lspb_jax.time_optimal(
                points, vmax.astype(np.float32), amax.astype(np.float32)
            ).durations[0]
        )
        theirs = ruckig_duration(distance, vmax, amax)  # Synchronization.Time: the slowest joint
        assert abs(ours - theirs) <= 1e-4 * theirs, (ours, theirs)


def test_matches_robotics_toolbox_trapezoidal():
    # trapezoidal(q0, qf, t, V): cruise velocity V over tf = t[-1]; its blend time
    # tb = (q0 - qf + V tf) / V gives our acceleration V / tb.
    for q0, qf, tf, cruise in [(0.0, 1.0, 2.0, 0.75), (0.3, -1.2, 1.5, 1.4), (1.0, 1.8, 3.0, 0.4)]:
        t = np.linspace(0.0, tf, 301)
        theirs = rtb.trapezoidal(q0, qf, t, V=cruise)
        blend = (q0 - qf + np.sign(qf - q0) * cruise * tf) / (np.sign(qf - q0) * cruise)
        with x64_enabled():
            ours = lspb_jax.lspb(q0, qf, tf, cruise / blend, t)
        np.testing.assert_allclose(ours.q, theirs.q, atol=1e-12)
        np.testing.assert_allclose(ours.qd, theirs.qd, atol=1e-12)


def test_bad_limits():
    points = np.zeros((2, 3), np.float32)
    points[1] = 1.0
    with pytest.raises(ValueError, match=r"max_velocity\[1\] = 0.0 must be positive"):
        lspb_jax.time_optimal(points, [1.0, 0.0, 1.0], 1.0)
    with pytest.raises(ValueError, match=r"max_acceleration\[2\] = -1.0 must be positive"):
        lspb_jax.time_optimal(points, 1.0, [1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match=r"max_velocity\[0\] = nan is not finite"):
        lspb_jax.time_optimal(points, [np.nan, 1.0, 1.0], 1.0)
    with pytest.raises(ValueError, match=r"expected \(\.\.\., J\) with J = 3"):
        lspb_jax.time_optimal(points, [1.0, 1.0], 1.0)
    # Under jit: flagged, finite.
    timing = jax.jit(lspb_jax.time_optimal)(
        points, np.array([1.0, 0.0, 1.0], np.float32), np.float32(1.0)
    )
    np.testing.assert_array_equal(timing.feasible, [True, False, True])
    assert np.all(np.isfinite(timing.durations))


def test_fixed_durations_too_short_for_the_limits():
    points = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 0.4]], np.float32)
    vmax, amax = np.array([1.0, 1.0], np.float32), np.array([20.0, 20.0], np.float32)
    with pytest.raises(
        ValueError,
        match=r"joint 0 of plan\[\] needs velocity 1.\d+ rad/s \(linear segment 0->1\), above max_velocity\[0\] = 1",
    ):
        lspb_jax.plan_with_limits(points, [0.8, 0.8], vmax, amax)
    too_small = (
        r"max_acceleration is too small for these durations \(blends at the limit do not fit\): "
        r"max_acceleration\[0\] = 0.5 is below the minimum 3.125 for segment 0->1 of joint 0 "
    )  # the first blend's bound 2|dq|/td^2 = 2 / 0.64
    with pytest.raises(ValueError, match=too_small):
        lspb_jax.plan_with_limits(points, [0.8, 0.8], vmax, [0.5, 20.0])
    with pytest.raises(ValueError, match=r"max_acceleration\[1, 0\] = 0.5 is below"):
        batched = np.stack([points, points])  # a batch of limits: max_acceleration (2, J)
        lspb_jax.plan_with_limits(batched, [0.8, 0.8], vmax, [[20.0, 20.0], [0.5, 20.0]])
    with pytest.raises(lspb_jax.InfeasiblePlanError, match=r"with max_acceleration\[1\] = 0.5 and"):
        # From a moving start, one segment: both blends are max_acceleration's joint 1.
        lspb_jax.plan_with_limits(points[:2], [0.8], vmax, [20.0, 0.5], initial_velocity=[0.0, 0.9])
    ok = lspb_jax.plan_with_limits(points, [1.5, 1.5], vmax, amax)
    assert np.all(ok.feasible)
    flagged = jax.jit(lspb_jax.plan_with_limits)(
        points, np.array([0.8, 0.8], np.float32), vmax, amax
    )
    np.testing.assert_array_equal(flagged.feasible, [False, True])


def test_bad_durations_are_not_blamed_on_max_acceleration():
    # Invalid inputs are ValueErrors naming the argument; only an infeasible plan
    # (InfeasiblePlanError) says that max_acceleration is too small.
    points = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 0.4]], np.float32)
    vmax, amax = np.array([1.0, 1.0], np.float32), np.array([20.0, 20.0], np.float32)
    for durations, message in (
        ([-0.5, 1.0], r"^durations\[0\] = -0.5 must be positive"),
        ([1.0, np.nan], r"^durations\[1\] = nan is not finite"),
    ):
        with pytest.raises(ValueError, match=message) as caught:
            lspb_jax.plan_with_limits(points, durations, vmax, amax)
        assert not isinstance(caught.value, lspb_jax.InfeasiblePlanError)
    with pytest.raises(lspb_jax.InfeasiblePlanError, match="max_acceleration is too small"):
        lspb_jax.plan_with_limits(points, [0.8, 0.8], vmax, [0.5, 20.0])


def test_limit_messages_name_the_arguments_elements():
    """Indices into the limits as given (a scalar limit has none; they were broadcast
    indices), and an initial velocity over the limit named as such (it was blamed on a
    segment, with the advice to lengthen the durations)."""
    planned = lspb_jax.plan(np.array([[[0.0, 0.0], [1.0, 2.0]]] * 2), [[1.0], [1.0]], 20.0)
    for limit, named in (
        (1.5, "above max_velocity = 1.5"),
        ([3.0, 1.5], r"above max_velocity\[1\] = 1.5"),
        ([[3.0, 3.0], [3.0, 1.5]], r"joint 1 of plan\[1\] .* above max_velocity\[1, 1\] = 1.5"),
    ):
        with pytest.raises(ValueError, match=named):
            lspb_jax.within_limits(planned, max_velocity=limit)
    moving = lspb_jax.plan([[0.0, 0.0], [1.0, 0.5], [0.0, 1.0]], [1.0, 1.0], 20.0,
                           initial_velocity=[2.5, 0.0])  # fmt: skip
    with pytest.raises(
        ValueError, match=r"starts at initial_velocity 2.5 rad/s, above max_velocity = 2.2"
    ):
        lspb_jax.within_limits(moving, max_velocity=2.2)


def test_plan_with_limits_names_the_true_minimum_acceleration():
    """Overlapping blends under plan_with_limits: every blend of the joint is at
    max_acceleration, so the minimum named is the joint's threshold (the one-blend bound,
    3.78, assumed the other blends stay; 3.3 already fits)."""
    points = np.array([[0.0, 0.0], [1.0, 0.2], [-1.0, 0.4], [0.0, 0.0]])
    durations = np.ones(3)
    with pytest.raises(lspb_jax.InfeasiblePlanError) as caught:
        lspb_jax.plan_with_limits(points, durations, 10.0, [2.5, 10.0])
    found = re.search(
        r"max_acceleration\[0\] = 2.5 is below the minimum ([0-9.]+) for these", str(caught.value)
    )
    assert found, caught.value
    minimum = float(found.group(1))
    for factor, fits in ((1.001, True), (0.999, False)):
        planned = jax.jit(lspb_jax.plan_with_limits)(
            points, durations, 10.0, np.array([minimum * factor, 10.0])
        )
        assert bool(planned.feasible[0]) == fits, factor
    with pytest.raises(
        ValueError, match=r"indices count the pseudo via points that exact= inserted"
    ):
        lspb_jax.plan_with_limits(
            [[0.0], [1.0], [0.9]], [1.0, 1.0], 5.0, 40.0, position_range=([-1.0], [1.0]),
            exact=True,
        )  # fmt: skip
    accels = np.full((4, 2), 10.0)
    accels[1, 0] = 0.5  # durations (3,) against a batch of two plans: its own index named
    with pytest.raises(lspb_jax.InfeasiblePlanError, match=r"but durations\[0\] = 1 s"):
        lspb_jax.plan(np.stack([points, points]), durations, accels)


def test_limits_with_one_loose_side_and_more_batch_axes_than_the_plan():
    """A far bound on one side gives the other no slack (their shared margin, 16 ulps of the
    larger, let a 1.89 peak pass an upper bound of 1 beside a lower bound of -1e6), and
    limits with more batch axes than the plan are reported per plan (an IndexError)."""
    planned = lspb_jax.plan([[0.0], [2.0], [0.0]], [1.0, 1.0], 20.0)
    assert not np.any(
        jax.jit(lspb_jax.within_limits)(planned, position_range=(np.float32(-1e6), np.float32(1.0)))
    )
    with pytest.raises(ValueError, match=r"points\[1, 0\] = 2 is outside position_range"):
        lspb_jax.within_limits(planned, position_range=(-1e6, 1.0))
    with pytest.raises(
        ValueError, match=r"joint 0 of plan\[\] needs velocity .* above max_velocity\[1, 0\] = 0.5"
    ):
        lspb_jax.within_limits(planned, max_velocity=np.array([[5.0], [0.5]]))


def test_position_range():
    points = np.array([[0.0, 0.0], [1.0, 0.2], [0.0, 0.4]], np.float32)
    planned = lspb_jax.plan(points, [1.5, 1.5], 20.0)
    lower, upper = np.array([-0.5, -0.5], np.float32), np.array([0.9, 1.0], np.float32)
    with pytest.raises(
        ValueError, match=r"points\[1, 0\] = 1 is outside position_range \[-0.5, 0.9\] of joint 0"
    ):
        lspb_jax.within_limits(planned, position_range=(lower, upper))
    ok = jax.jit(lambda p, lo, hi: lspb_jax.within_limits(p, position_range=(lo, hi)))(
        planned, lower, upper
    )
    np.testing.assert_array_equal(ok, [False, True])


def test_peaks_report_what_the_plan_uses():
    planned = lspb_jax.plan(np.array([[0.0], [1.0]], np.float32), [2.0], 2.0)
    # t_b = 1 - sqrt(1/2): peak velocity a t_b.
    np.testing.assert_allclose(planned.peak_velocity, [2 * (1 - np.sqrt(0.5))], rtol=1e-6)
    np.testing.assert_allclose(planned.peak_accel, [2.0])
    still = lspb_jax.plan(np.array([[0.5], [0.5]], np.float32), [2.0], 2.0)
    np.testing.assert_array_equal(still.peak_accel, [0.0])  # zero-length blends apply nothing
