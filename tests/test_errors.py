"""Bad input: eager ValueErrors with argument, index and bound; flags under jit."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lspb_jax

POINTS = np.array([[0.0, 0.0], [1.0, -1.0], [0.5, 2.0], [2.0, 0.0]], np.float32)
DURATIONS = np.array([1.0, 1.5, 1.0], np.float32)


def raises(match, fn, *args):
    with pytest.raises(ValueError, match=match):
        fn(*args)


def test_non_finite_values_are_named():
    bad = POINTS.copy()
    bad[2, 1] = np.nan
    raises(re.escape("points[2, 1] = nan is not finite"), lspb_jax.plan, bad, DURATIONS, 20.0)
    raises(
        re.escape("durations[1] = inf is not finite"),
        lspb_jax.plan,
        POINTS,
        [1.0, np.inf, 1.0],
        20.0,
    )
    accels = np.full((1, 4, 2), 20.0, np.float32)
    accels[0, 3, 1] = -np.inf
    raises(
        re.escape("accels[0, 3, 1] = -inf is not finite"), lspb_jax.plan, POINTS, DURATIONS, accels
    )
    raises(
        re.escape("t[1] = nan is not finite"),
        lspb_jax.evaluate,
        lspb_jax.plan(POINTS, DURATIONS, 20.0),
        [0.0, np.nan],
    )


def test_non_positive_durations_and_accels():
    raises(
        re.escape("durations[1] = 0.0 must be positive (a segment duration)"),
        lspb_jax.plan,
        POINTS,
        [1.0, 0.0, 1.0],
        20.0,
    )
    raises(
        re.escape("durations[0] = -1.0 must be positive"),
        lspb_jax.plan,
        POINTS,
        [-1.0, 1.0, 1.0],
        20.0,
    )
    raises(
        re.escape("accels[2, 0] = 0.0 must be positive"),
        lspb_jax.plan,
        POINTS,
        DURATIONS,
        [[20.0], [20.0], [0.0], [20.0]],
    )
    raises(re.escape("tf = 0.0 must be positive"), lspb_jax.lspb, 0.0, 1.0, 0.0, 1.0, 0.5)
    raises(re.escape("accel = -1.0 must be positive"), lspb_jax.blend_time, 0.0, 1.0, 1.0, -1.0)


def test_structure_errors():
    raises(
        r"n >= 2 via points; got shape \(1, 2\)",
        lspb_jax.plan,
        POINTS[:1],
        np.zeros(0, np.float32),
        1.0,
    )
    raises(r"points must have shape \(\.\.\., n, J\)", lspb_jax.plan, POINTS[0], DURATIONS, 1.0)
    raises(
        r"durations must have shape \(\.\.\., n-1\) = \(\.\.\., 3\) for n = 4 points; got shape \(2,\)",
        lspb_jax.plan,
        POINTS,
        DURATIONS[:2],
        20.0,
    )
    raises(
        r"do not broadcast together",
        lspb_jax.plan,
        np.stack([POINTS] * 2),
        np.stack([DURATIONS] * 3),
        20.0,
    )
    raises(
        r"do not broadcast together", lspb_jax.plan, POINTS, DURATIONS, np.ones((3, 2), np.float32)
    )
    raises(
        r"do not broadcast",
        lspb_jax.evaluate,
        lspb_jax.plan(np.stack([POINTS] * 2), DURATIONS, 20.0),
        np.zeros((3, 5), np.float32),
    )
    raises(r"do not broadcast together", lspb_jax.lspb, np.zeros(2), np.ones(3), 1.0, 10.0, 0.5)


def test_integer_dtypes_are_refused():
    raises(
        r"points has dtype int64; pass floating-point values",
        lspb_jax.plan,
        POINTS.astype(np.int64),
        DURATIONS,
        20.0,
    )
    raises(r"durations has dtype int32", lspb_jax.plan, POINTS, DURATIONS.astype(np.int32), 20.0)
    raises(r"accel has dtype bool", lspb_jax.lspb, 0.0, 1.0, 1.0, np.array(True), 0.5)
    raises(
        r"t has dtype int32",
        lspb_jax.evaluate,
        lspb_jax.plan(POINTS, DURATIONS, 20.0),
        jnp.arange(3),
    )
    # Python scalars and lists of ints are fine: accels=20 means 20.0.
    assert bool(np.all(lspb_jax.plan(POINTS, [1, 2, 1], 20).feasible))


def test_acceleration_below_single_segment_minimum():
    # dq = 1, td = 2: minimum 4 * 1 / 4 = 1.
    raises(
        re.escape("accels[0, 1] = 0.8 is below the minimum 1 for segment 0->1 of joint 1"),
        lspb_jax.plan,
        [[0.0, 0.0], [0.0, 1.0]],
        [2.0],
        [[1.0, 0.8], [1.0, 0.8]],
    )
    # Unequal magnitudes: the start's bound given the end's.
    # dq = 1, td = 2, |a1| = 3: 1/(2 a0) + 1/6 <= 1 needs a0 >= 0.6.
    raises(
        r"accels\[0, 0\] = 0.5 is below the minimum 0.6 for segment 0->1 of joint 0 given the end acceleration",
        lspb_jax.plan,
        [[0.0], [1.0]],
        [2.0],
        [[0.5], [3.0]],
    )
    assert bool(lspb_jax.plan([[0.0], [1.0]], [2.0], [[0.6], [3.0]]).feasible[0])
    # The end acceleration too small for any start (|a1| = 1 < 2|dq|/td^2 = 2 at td = 1): it
    # is the one named, with its bound given the start (1/a1 <= 1/2 - 1/10: a1 >= 2.5).
    raises(
        r"accels\[1, 0\] = 1 is below the minimum 2.5 for segment 0->1 of joint 0 given the start",
        lspb_jax.plan,
        [[0.0], [1.0]],
        [1.0],
        [[10.0], [1.0]],
    )
    assert bool(lspb_jax.plan([[0.0], [1.0]], [1.0], [[10.0], [2.5]]).feasible[0])
    raises(
        re.escape("accel[2] = 0.5 is below the minimum 4 = 4|qf - q0|/tf**2"),
        lspb_jax.lspb,
        0.0,
        1.0,
        1.0,
        [8.0, 4.0, 0.5],
        0.3,
    )


def test_batch_index_in_messages():
    accels = np.full((3, 4, 2), 20.0, np.float32)
    accels[2, 3, 0] = 0.5  # last blend: needs 2|dq|/td^2 = 2 * 1.5 / 1 = 3
    raises(
        re.escape(
            "accels[2, 3, 0] = 0.5 is below the minimum 3 for segment 2->3 of joint 0 (2|dq|/td**2)"
        ),
        lspb_jax.plan,
        POINTS,
        DURATIONS,
        accels,
    )
    # A scalar acceleration: the index is the broadcast one, and says so.
    with pytest.raises(
        ValueError, match=r"accels\[0, 0\] = 1 is below the minimum 2 .*index after broadcasting"
    ):
        lspb_jax.plan(POINTS, DURATIONS, 1.0)


def test_overlapping_blends():
    # Interior blends too slow for the 0.2 s middle segment.
    points = np.array([[0.0], [1.0], [0.0], [1.0]], np.float32)
    durations = np.array([1.0, 0.2, 1.0], np.float32)
    with pytest.raises(ValueError) as info:
        lspb_jax.plan(points, durations, [[50.0], [20.0], [20.0], [50.0]])
    message = str(info.value)
    assert "overlap on segment 1->2 of joint 0" in message
    assert "durations[1] = 0.2 s" in message
    # The interior point's minimum acceleration given the other blend, and it is right:
    match = re.search(r"accels\[1, 0\] = 20 is below the minimum ([0-9.]+)", message)
    assert match, message
    minimum = float(match.group(1))
    assert bool(
        lspb_jax.plan(points, durations, [[50.0], [minimum * 1.001], [20.0], [50.0]]).feasible[0]
    )
    raises(
        "overlap on segment 1->2",
        lspb_jax.plan,
        points,
        durations,
        [[50.0], [minimum * 0.999], [20.0], [50.0]],
    )


def test_tolerance_accepts_the_rounded_minimum():
    rng = np.random.default_rng(0)
    for _ in range(200):
        q0, qf = rng.uniform(-2, 2, 2).astype(np.float32)
        tf = np.float32(rng.uniform(0.1, 5))
        a = np.float32(4) * np.abs(qf - q0) / (tf * tf)  # may be an ulp low
        a = np.nextafter(a, np.float32(0))  # make it one ulp low for sure
        lspb_jax.lspb(q0, qf, tf, a, np.float32(0.5))
        planned = lspb_jax.plan(np.array([[q0], [qf]]), np.array([tf]), np.array(a))
        assert bool(planned.feasible[0])


def test_under_jit_nothing_raises_and_nothing_leaks():
    rng = np.random.default_rng(1)
    points = rng.uniform(-1, 1, (5, 4, 3)).astype(np.float32)
    durations = rng.uniform(0.5, 1.0, (5, 3)).astype(np.float32)
    accels = np.full((5, 4, 3), 60.0, np.float32)
    t = np.linspace(0, 3.5, 50, dtype=np.float32)
    run = jax.jit(
        lambda p, d, a: (lambda plan: (plan, lspb_jax.evaluate(plan, t)))(lspb_jax.plan(p, d, a))
    )
    clean_plan, clean = run(points, durations, accels)
    assert np.all(clean_plan.feasible)
    bad_points, bad_durations, bad_accels = points.copy(), durations.copy(), accels.copy()
    bad_points[1, 2, 0] = np.nan
    bad_durations[2, 1] = -1.0
    bad_accels[3, 0, 2] = 0.01  # below the first segment's bound
    bad_accels[4, 1, 1] = np.inf
    planned, sampled = run(bad_points, bad_durations, bad_accels)
    feasible = np.asarray(planned.feasible)
    expected = np.ones((5, 3), bool)
    expected[1, 0] = expected[2, :] = expected[3, 2] = expected[4, 1] = False
    np.testing.assert_array_equal(feasible, expected)
    for leaf in jax.tree.leaves((planned, sampled)):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=np.float64)))
    # Batch element 0 is untouched: bit-identical to the clean run.
    for a, b in zip(sampled, clean, strict=True):
        np.testing.assert_array_equal(a[0], b[0])
    # Other joints of element 1 (the NaN was in joint 0) are untouched too.
    np.testing.assert_array_equal(sampled.q[1][:, 1:], clean.q[1][:, 1:])


def test_checkify_path():
    checked = jax.jit(lspb_jax.plan_checked)
    error, planned = checked(POINTS, DURATIONS, jnp.float32(20.0))
    error.throw()  # feasible: nothing
    error, planned = checked(POINTS, DURATIONS, jnp.float32(1.0))
    with pytest.raises(Exception, match=r"2 infeasible joint\(s\); the first is flat index 0"):
        error.throw()
