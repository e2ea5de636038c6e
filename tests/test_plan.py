"""Via-point plans and their evaluation against the float64 NumPy reference, in JAX and
in NumPy (``plan_numpy``, ``evaluate_numpy``: the same source run on NumPy arrays)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from hypothesis import given
from strategies import plan_inputs

import lspb_jax

# (planner, evaluator): JAX, and the same code on NumPy arrays.
PATHS = pytest.mark.parametrize(
    "plan, evaluate",
    [(lspb_jax.plan, lspb_jax.evaluate), (lspb_jax.plan_numpy, lspb_jax.evaluate_numpy)],
    ids=["jax", "numpy"],
)


def sample_times(duration, count, seed):
    """Random times covering the plan, a little before and after it."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.uniform(-0.1, float(np.max(duration)) + 0.2, count))


@PATHS
@given(plan_inputs())
def test_plan_matches_reference(x64, plan, evaluate, inputs):
    points, durations, accels = inputs
    planned = plan(points, durations, accels)
    ref, _ = reference.plan(points, durations, accels)
    assert np.all(planned.feasible)
    np.testing.assert_allclose(planned.blend_times, reference.field(ref, "blend_times"), atol=1e-10)
    np.testing.assert_allclose(
        planned.linear_times, reference.field(ref, "linear_times"), atol=1e-10
    )
    np.testing.assert_allclose(
        planned.linear_velocities, reference.field(ref, "velocities"), rtol=1e-10, atol=1e-10
    )
    np.testing.assert_allclose(planned.blend_accels, reference.field(ref, "accels"), rtol=1e-12)
    np.testing.assert_allclose(planned.duration, np.sum(durations, axis=-1), rtol=1e-14)
    # The reference integrates forward from rest at q_0: it must land on q_{n-1} at rest.
    ends = np.array([joint["end"] for joint in ref.reshape(-1)]).reshape(*ref.shape, 2)
    np.testing.assert_allclose(ends[..., 0], points[..., -1, :], atol=1e-10)
    np.testing.assert_allclose(ends[..., 1], 0.0, atol=1e-9)


@PATHS
@given(plan_inputs(feasible=False))
def test_feasibility_matches_reference(x64, plan, evaluate, inputs):
    """Flags, not errors: under jit, and always from plan_numpy."""
    points, durations, accels = inputs
    planned = (jax.jit(plan) if plan is lspb_jax.plan else plan)(points, durations, accels)
    ref, _ = reference.plan(points, durations, accels)
    want = np.vectorize(lambda joint: joint["feasible"])(ref)
    # Compare away from the boundary only: within 1e-9 either answer is right. The margin is
    # the shortest linear time; for two points (whose infeasible joints the reference clamps
    # to a zero linear time) the discriminant td^2 - 4c|dq| over td^2, c = 1/2a0 + 1/2a1.
    if np.shape(points)[-2] == 2:
        td = np.asarray(durations)[..., :1, None]
        a = np.broadcast_to(accels, np.shape(points))
        c = 0.5 / a[..., 0, :] + 0.5 / a[..., 1, :]
        dq = np.abs(points[..., 1, :] - points[..., 0, :])
        margin = 1.0 - 4.0 * c * dq / np.square(td[..., 0, :])
    else:
        margin = np.min(reference.field(ref, "linear_times"), axis=-2)
    clear = np.abs(margin) > 1e-9
    np.testing.assert_array_equal(np.asarray(planned.feasible)[clear], want[clear])
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(planned))


@PATHS
@given(plan_inputs())
def test_evaluate_matches_reference(x64, plan, evaluate, inputs):
    points, durations, accels = inputs
    planned = plan(points, durations, accels)
    ref, pts = reference.plan(points, durations, accels)
    t = sample_times(planned.duration, 40, seed=points.size)
    got = evaluate(planned, t)
    want = reference.evaluate(ref, pts, t)
    np.testing.assert_allclose(got.q, want[0], atol=1e-10)
    np.testing.assert_allclose(got.qd, want[1], atol=1e-8)
    # qdd jumps at switches: compare away from them.
    starts = np.asarray(planned.segment_start_times)
    gap = np.min(
        np.abs(t[:, None] - starts[..., None, :, :].reshape(*starts.shape[:-2], 1, -1)), axis=-1
    )
    far = (gap > 1e-9)[..., None] & np.ones(want[2].shape, bool)
    np.testing.assert_allclose(np.asarray(got.qdd)[far], want[2][far], atol=1e-9)


def test_float32_matches_reference():
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, (4, 6, 12))
    durations = rng.uniform(0.3, 1.5, (4, 5))
    accels = reference.feasible_accels(points, durations, 2.0)
    planned = lspb_jax.plan(
        points.astype(np.float32), durations.astype(np.float32), accels.astype(np.float32)
    )
    assert planned.anchor_positions.dtype == jnp.float32
    t = sample_times(planned.duration, 200, seed=0)
    got = lspb_jax.evaluate(planned, t.astype(np.float32))
    ref, pts = reference.plan(points, durations, accels)
    want = reference.evaluate(ref, pts, t)
    np.testing.assert_allclose(got.q, want[0], atol=2e-5)
    np.testing.assert_allclose(got.qd, want[1], atol=2e-4)


def test_large_batch_matches_reference(x64):
    """B = 4096 plans in one call (the size the benchmarks use); 24 of them, drawn at
    random, against the float64 reference at 50 shared times."""
    rng = np.random.default_rng(11)
    B, n, J = 4096, 5, 12
    points = rng.uniform(-1, 1, (B, n, J))
    durations = rng.uniform(0.3, 1.5, (B, n - 1))
    accels = reference.feasible_accels(points, durations, rng.uniform(1.1, 3.0, (B, n, J)))
    planned = jax.jit(lspb_jax.plan)(points, durations, accels)
    assert planned.feasible.shape == (B, J) and bool(np.all(planned.feasible))
    t = np.linspace(-0.1, float(np.max(planned.duration)) + 0.1, 50)
    got = jax.jit(lspb_jax.evaluate)(planned, t)
    assert got.q.shape == (B, 50, J)
    chosen = rng.choice(B, 24, replace=False)
    ref, pts = reference.plan(points[chosen], durations[chosen], accels[chosen])
    want = reference.evaluate(ref, pts, t)
    for k, name in enumerate(("q", "qd", "qdd")):
        value = np.asarray(getattr(got, name))[chosen]
        np.testing.assert_allclose(value, want[k], atol=1e-10, err_msg=name)


@given(plan_inputs())
def test_continuity_and_exact_ends(x64, inputs):
    points, durations, accels = inputs
    planned = lspb_jax.plan(points, durations, accels)
    starts = np.asarray(planned.segment_start_times)  # (..., S, J)
    delta = 1e-9
    left = lspb_jax.evaluate(planned, np.zeros(planned.duration.shape + (1,)))  # t = 0
    np.testing.assert_array_equal(left.q[..., 0, :], points[..., 0, :])
    np.testing.assert_array_equal(left.qd[..., 0, :], 0.0)
    end = lspb_jax.evaluate(planned, np.asarray(planned.duration)[..., None])
    np.testing.assert_array_equal(end.q[..., 0, :], points[..., -1, :])
    np.testing.assert_array_equal(end.qd[..., 0, :], 0.0)
    # Across every switch (per joint), q and qd change by at most their slopes times 2 delta.
    vmax = np.max(np.abs(planned.linear_velocities)) + 1.0
    amax = np.max(accels)
    for j in range(points.shape[-1]):
        switch = starts[..., :, j]
        before = lspb_jax.evaluate(planned, switch - delta)
        after = lspb_jax.evaluate(planned, switch + delta)
        dq = np.abs(np.asarray(after.q - before.q)[..., j])
        dqd = np.abs(np.asarray(after.qd - before.qd)[..., j])
        assert np.max(dq) <= 2 * delta * vmax + 1e-12
        assert np.max(dqd) <= 2 * delta * amax * 1.001 + 1e-12


@given(plan_inputs())
def test_acceleration_bounded_by_given_magnitudes(inputs):
    points, durations, accels = inputs
    planned = lspb_jax.plan(*(x.astype(np.float32) for x in inputs))
    t = sample_times(planned.duration, 300, seed=1).astype(np.float32)
    qdd = np.abs(np.asarray(lspb_jax.evaluate(planned, t).qdd))
    allowed = np.max(accels, axis=-2)[..., None, :]  # per joint
    assert np.all(qdd <= allowed * (1 + 1e-6))
    # Each value is 0 or one of the joint's magnitudes.
    for index in np.ndindex(*qdd.shape[:-2]):
        for j in range(qdd.shape[-1]):
            values = np.unique(qdd[index][:, j])
            choices = np.concatenate([[0.0], accels[index][:, j]]).astype(np.float32)
            assert np.all(
                np.min(np.abs(values[:, None] - choices[None]), axis=1) <= 1e-6 * choices.max()
            )


@pytest.mark.parametrize("batch", [(), (1,), (3, 1, 2)])
def test_batch_equals_elementwise(batch):
    rng = np.random.default_rng(7)
    n, joints = 4, 3
    points = rng.uniform(-1, 1, (*batch, n, joints)).astype(np.float32)
    durations = rng.uniform(0.5, 1.0, (*batch, n - 1)).astype(np.float32)
    accels = reference.feasible_accels(points, durations, 3.0).astype(np.float32)
    planned = lspb_jax.plan(points, durations, accels)
    t = np.linspace(-0.1, 3.5, 64, dtype=np.float32)
    batched = lspb_jax.evaluate(planned, t)
    assert batched.q.shape == (*batch, 64, joints)
    for index in np.ndindex(*batch):
        single = lspb_jax.evaluate(lspb_jax.plan(points[index], durations[index], accels[index]), t)
        for a, b in zip(batched, single, strict=True):
            np.testing.assert_allclose(np.asarray(a)[index], b, atol=1e-6)
    # vmap over the batch gives the same.
    flat = jax.tree.map(
        lambda x: x.reshape(-1, *x.shape[len(batch) :]), (points, durations, accels)
    )
    vmapped = jax.vmap(lambda p, d, a: lspb_jax.evaluate(lspb_jax.plan(p, d, a), t))(*flat)
    np.testing.assert_allclose(vmapped.q.reshape(batched.q.shape), batched.q, atol=1e-6)


def test_accels_broadcast_forms():
    rng = np.random.default_rng(2)
    points = rng.uniform(-0.5, 0.5, (2, 5, 3)).astype(np.float32)
    durations = np.full((2, 4), 1.0, np.float32)
    per_point = np.array([[20.0], [30.0], [25.0], [30.0], [20.0]], np.float32)
    a = lspb_jax.plan(points, durations, per_point)
    b = lspb_jax.plan(points, durations, np.broadcast_to(per_point, (2, 5, 3)))
    np.testing.assert_array_equal(a.blend_times, b.blend_times)
    c = lspb_jax.plan(points, durations, 30.0)
    d = lspb_jax.plan(points, durations, np.full((5, 3), 30.0, np.float32))
    np.testing.assert_array_equal(c.blend_times, d.blend_times)
    # Batch dimensions of accels alone broadcast the plan (a sweep over accelerations).
    sweep = lspb_jax.plan(
        points[0], durations[0], np.linspace(20, 40, 7, dtype=np.float32)[:, None, None]
    )
    assert sweep.blend_times.shape == (7, 5, 3)


def test_time_grid_per_batch_element():
    rng = np.random.default_rng(4)
    points = rng.uniform(-0.5, 0.5, (3, 4, 2)).astype(np.float32)
    durations = rng.uniform(0.5, 1.0, (3, 3)).astype(np.float32)
    planned = lspb_jax.plan(points, durations, 40.0)
    t = rng.uniform(0, 3, (3, 10)).astype(np.float32)
    got = lspb_jax.evaluate(planned, t)
    for b in range(3):
        single = lspb_jax.evaluate(lspb_jax.plan(points[b], durations[b], 40.0), t[b])
        np.testing.assert_allclose(got.q[b], single.q, atol=1e-6)
    scalar = lspb_jax.evaluate(planned, 0.5)
    assert scalar.q.shape == (3, 2)


def test_two_points_asymmetric_blends(x64):
    # dq = 1, td = 2, |a0| = 1, |a1| = 2: c = 3/4, v = (2 - sqrt(4 - 3)) / 1.5 = 2/3.
    planned = lspb_jax.plan([[0.0], [1.0]], [2.0], [[1.0], [2.0]])
    np.testing.assert_allclose(planned.linear_velocities[0, 0], 2 / 3, rtol=1e-14)
    np.testing.assert_allclose(planned.blend_times[:, 0], [2 / 3, 1 / 3], rtol=1e-14)
    np.testing.assert_allclose(planned.linear_times[0, 0], 1.0, rtol=1e-14)
    s = lspb_jax.evaluate(planned, np.array([1 / 3, 2.0 - 1 / 6, 2.0]))
    np.testing.assert_allclose(s.q[:, 0], [1 / 18, 1 - 2 * (1 / 6) ** 2 / 2, 1.0], rtol=1e-13)
    np.testing.assert_allclose(s.qdd[:, 0], [1.0, -2.0, 0.0])


def test_via_known_answer(x64):
    # Three points 0 -> 1 -> 0, td = 1 each, |a| = 8 everywhere (worked by hand):
    # t_0 = 1 - sqrt(1 - 2/8) = 1 - sqrt(3)/2, v_01 = 1 / (1 - t_0/2), v_12 = -v_01 by symmetry,
    # t_1 = 2 v_01 / 8, linear time 0->1 = 1 - t_0 - t_1/2.
    planned = lspb_jax.plan([[0.0], [1.0], [0.0]], [1.0, 1.0], 8.0)
    t0 = 1 - np.sqrt(3) / 2
    v = 1 / (1 - t0 / 2)
    t1 = 2 * v / 8
    np.testing.assert_allclose(planned.blend_times[:, 0], [t0, t1, t0], rtol=1e-13)
    np.testing.assert_allclose(planned.linear_velocities[:, 0], [v, -v], rtol=1e-13)
    np.testing.assert_allclose(planned.linear_times[:, 0], [1 - t0 - t1 / 2] * 2, rtol=1e-13)
    # The peak passes below the via point by v t_1 / 4 (the blend cuts the corner).
    peak = lspb_jax.evaluate(planned, np.array([1.0])).q[0, 0]
    np.testing.assert_allclose(peak, 1 - v * t1 / 4, rtol=1e-13)


def test_plan_is_a_pytree_through_scan_and_vmap():
    planned = lspb_jax.plan(
        np.zeros((2, 3, 2), np.float32) + np.arange(3, dtype=np.float32)[:, None],
        np.ones((2, 2), np.float32),
        10.0,
    )

    def body(carry, p):
        return carry + p.duration, p.feasible

    total, feasible = jax.lax.scan(body, 0.0, planned)
    assert float(total) == 4.0 and feasible.shape == (2, 2)
    durations = jax.vmap(lambda p: p.duration)(planned)
    np.testing.assert_array_equal(durations, [2.0, 2.0])


def test_closed_blends_keep_the_segment_table_ordered_and_the_paths_agreeing():
    """A closed blend (equal velocities on its sides) moves the next line's start one ulp
    later, only where the next blend leaves room: segment durations stay >= 0 and the
    real-time generator (which walks segment ends in order) agrees with evaluate. Cases
    from a review: a closed blend before a line of zero length (the next blend at its
    minimum acceleration), an underflowed blend time with a nonzero acceleration, and
    velocities near the float32 limit, whose mean must not overflow."""
    f32 = np.float32
    moving = lspb_jax.plan(
        np.array([[0.0], [0.5]], f32), np.array([1.0], f32), f32(1.0),
        initial_velocity=np.array([1.0], f32),
    )  # fmt: skip
    via = lspb_jax.plan(
        np.array([[0.0], [1.0], [2.0], [2.5]], f32), np.array([1.0, 1.0, 1.0], f32),
        np.array([[100.0], [100.0], [1e3], [1.0]], f32),
    )  # fmt: skip
    for planned in (moving, via):
        assert np.all(np.asarray(planned.segment_durations) >= 0)
        t = np.concatenate([np.asarray(planned.anchor_times).reshape(-1), [0.0]]).astype(f32)
        t = np.unique(t[t < float(planned.duration)])
        direct = lspb_jax.evaluate(planned, t)
        state = lspb_jax.realtime_init(planned)
        for k, time in enumerate(t):  # the generator ticked at each time in turn
            ticked, state = lspb_jax.realtime_step(planned, state, time)
            np.testing.assert_array_equal(ticked.qdd, direct.qdd[k], err_msg=str(time))
            np.testing.assert_array_equal(ticked.qd, direct.qd[k], err_msg=str(time))
    tiny_motion = lspb_jax.plan(np.array([[0.0], [1e-30]], f32), np.array([1e10], f32), f32(1.0))
    assert float(tiny_motion.peak_accel[0]) == 0.0
    assert float(lspb_jax.evaluate(tiny_motion, f32(0.0)).qdd[0]) == 0.0
    huge = jax.jit(lspb_jax.plan)(
        np.array([[-3.2e38], [-1.6e38], [0.0], [1.6e38], [3.2e38]], f32),
        np.array([10.0, 0.5, 0.5, 10.0], f32),
        np.array([[1e37], [3.3e38], [1.0], [3.3e38], [1e37]], f32),
    )
    assert np.all(huge.feasible) and np.all(np.isfinite(np.asarray(huge.anchor_velocities)))
    at_via = lspb_jax.evaluate(huge, huge.anchor_times[4, 0])
    np.testing.assert_array_equal(at_via.q, [0.0])
    np.testing.assert_array_equal(at_via.qd, [f32(3.2e38)])
