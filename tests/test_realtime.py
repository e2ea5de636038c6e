"""The real-time generator against evaluate, and its jit behaviour."""

import jax
import jax.numpy as jnp
import numpy as np
import reference
from hypothesis import given
from hypothesis import strategies as st
from strategies import plan_inputs

import lspb_jax


@given(plan_inputs(max_joints=12), st.floats(1e-3, 0.3))
def test_stream_matches_evaluate(inputs, control_dt):
    planned = lspb_jax.plan(*(x.astype(np.float32) for x in inputs))
    ticks = int(np.ceil(float(np.max(planned.duration)) / control_dt)) + 3
    streamed = lspb_jax.realtime_stream(planned, control_dt, ticks)
    times = np.float32(0.0) + np.arange(ticks, dtype=np.float32) * np.float32(control_dt)
    evaluated = lspb_jax.evaluate(planned, times)
    scale = 1.0 + np.max(np.abs(inputs[0]))
    np.testing.assert_allclose(streamed.q, evaluated.q, atol=4e-7 * scale, rtol=0)
    np.testing.assert_allclose(streamed.qd, evaluated.qd, atol=1e-6 * (1 + np.max(inputs[2])))
    np.testing.assert_array_equal(streamed.qdd, evaluated.qdd)
    # After the end: the last point, at rest.
    np.testing.assert_array_equal(streamed.q[..., -1, :], inputs[0][..., -1, :].astype(np.float32))
    np.testing.assert_array_equal(streamed.qd[..., -1, :], 0.0)


def test_one_period_skips_several_segments():
    # Short blends (high accelerations) and a coarse control period: one tick jumps
    # from blend 0 past linear 0->1 and blend 1 into linear 1->2.
    points = np.array([[0.0], [0.1], [0.3], [0.6]], np.float32)
    durations = np.array([0.1, 0.1, 0.1], np.float32)
    planned = lspb_jax.plan(points, durations, 400.0)
    state = lspb_jax.realtime_init(planned)
    sample, state = lspb_jax.realtime_step(planned, state, 0.0)
    assert int(state.segment[0]) == 0
    sample, state = lspb_jax.realtime_step(planned, state, 0.15)
    assert int(state.segment[0]) == 3  # blend 0, linear 0->1, blend 1 all passed
    np.testing.assert_allclose(state.segment_start, planned.segment_start_times[3], rtol=0)
    np.testing.assert_allclose(sample.q, lspb_jax.evaluate(planned, 0.15).q, atol=1e-7)
    sample, state = lspb_jax.realtime_step(planned, state, 5.0)
    assert int(state.segment[0]) == planned.num_segments
    np.testing.assert_array_equal(sample.q, points[-1])
    np.testing.assert_array_equal(sample.qd, 0.0)


def test_step_does_not_recompile():
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (5, 12)).astype(np.float32)
    durations = np.full(4, 0.5, np.float32)
    accels = reference.feasible_accels(points, durations, 2.0).astype(np.float32)
    planned = lspb_jax.plan(points, durations, accels)
    state = lspb_jax.realtime_init(planned)
    # The dispatch cache keys on where an argument lives (NumPy or a device
    # array), so it holds one entry per kind of time; warm each kind once.
    for time in (0.001, np.float32(0.001), jnp.float32(0.001)):
        state = lspb_jax.realtime_step(planned, state, time)[1]
    compiled = lspb_jax.realtime.advance._cache_size()
    for k in range(2, 30):  # Python floats, NumPy and JAX scalars alike
        time = [k * 0.001, np.float32(k * 0.001), jnp.float32(k * 0.001)][k % 3]
        _, state = lspb_jax.realtime_step(planned, state, time)
    other = lspb_jax.plan(points + 0.1, durations, accels)  # same shapes, new values
    lspb_jax.realtime_step(other, lspb_jax.realtime_init(other), 0.3)
    assert lspb_jax.realtime.advance._cache_size() == compiled
    # A new shape does compile (the count can move at all).
    shorter = lspb_jax.plan(
        points[:3],
        durations[:2],
        reference.feasible_accels(points[:3], durations[:2], 2.0).astype(np.float32),
    )
    lspb_jax.realtime_step(shorter, lspb_jax.realtime_init(shorter), 0.3)
    assert lspb_jax.realtime.advance._cache_size() == compiled + 1


def test_before_start_holds_first_point():
    planned = lspb_jax.plan(np.array([[1.0], [2.0]], np.float32), np.array([1.0], np.float32), 10.0)
    sample, _ = lspb_jax.realtime_step(planned, lspb_jax.realtime_init(planned), -0.5)
    np.testing.assert_array_equal(sample.q, [1.0])
    np.testing.assert_array_equal(sample.qd, [0.0])
    np.testing.assert_array_equal(sample.qdd, [0.0])


def test_batched_step_under_vmap():
    rng = np.random.default_rng(5)
    points = rng.uniform(-1, 1, (6, 3, 4)).astype(np.float32)
    durations = rng.uniform(0.3, 0.6, (6, 2)).astype(np.float32)
    planned = lspb_jax.plan(
        points, durations, reference.feasible_accels(points, durations, 3.0).astype(np.float32)
    )
    times = rng.uniform(0, 1.5, 6).astype(np.float32)
    batched, _ = lspb_jax.realtime_step(planned, lspb_jax.realtime_init(planned), times)
    vmapped, _ = jax.vmap(lambda p, t: lspb_jax.realtime_step(p, lspb_jax.realtime_init(p), t))(
        planned, times
    )
    np.testing.assert_array_equal(batched.q, vmapped.q)
    want = jax.vmap(lspb_jax.evaluate)(planned, times)
    np.testing.assert_allclose(batched.q, want.q, atol=1e-6)
