"""Exact via points (pseudo via points) and re-planning from a moving state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from hypothesis import given
from hypothesis import strategies as st
from strategies import plan_inputs

import lspb_jax


@given(plan_inputs(max_points=6, max_joints=6))
def test_exact_points_are_hit_at_their_times(x64, inputs):
    points, durations, _ = inputs
    n = points.shape[-2]
    expanded_points, expanded_durations, _ = lspb_jax.exact_via_points(points, durations, 1.0, True)
    assert expanded_points.shape[-2] == n + 2 * (n - 2)
    # Accelerations sufficient for the expanded points (the pseudo blends then end
    # before the via times); each pseudo triple shares its via point's magnitude.
    accels = reference.feasible_accels(
        np.asarray(expanded_points), np.asarray(expanded_durations), 2.0
    )
    planned = lspb_jax.plan(expanded_points, expanded_durations, accels)
    assert np.all(planned.feasible)
    np.testing.assert_allclose(planned.duration, durations.sum(-1), rtol=1e-13)
    via_times = np.concatenate([np.zeros((*durations.shape[:-1], 1)), np.cumsum(durations, -1)], -1)
    s = lspb_jax.evaluate(planned, via_times)
    np.testing.assert_allclose(s.q, points, atol=1e-12)
    # Continuity still holds across every switch.
    starts = np.asarray(planned.segment_start_times)
    for j in range(points.shape[-1]):
        before = lspb_jax.evaluate(planned, starts[..., :, j] - 1e-9)
        after = lspb_jax.evaluate(planned, starts[..., :, j] + 1e-9)
        assert np.max(np.abs(np.asarray(after.q - before.q))) < 1e-6
        assert np.max(np.abs(np.asarray(after.qd - before.qd))) < 2e-9 * accels.max() * 1.01 + 1e-9


def test_exact_selected_points_and_gradients(x64):
    points = np.array([[0.0, 0.0], [1.0, -1.0], [0.5, 2.0], [2.0, 0.0], [1.0, 1.0]])
    durations = np.array([1.0, 1.5, 1.0, 1.2])
    exact = (False, False, True, False, False)
    planned = lspb_jax.plan(points, durations, 60.0, exact=exact)
    assert planned.num_points == 7
    s = lspb_jax.evaluate(planned, np.array([2.5]))
    np.testing.assert_allclose(s.q[0], points[2], atol=1e-13)
    # The other interior points are still cut (passed near, not through).
    near = lspb_jax.evaluate(planned, np.array([1.0]))
    assert np.max(np.abs(near.q[0] - points[1])) > 1e-3
    # Gradients: finite, and equal to central differences.
    t = np.linspace(0.1, 5.5, 17)

    def f(p, d):
        return jnp.sum(lspb_jax.evaluate(lspb_jax.plan(p, d, 60.0, exact=exact), t).q ** 2)

    g_points, g_durations = jax.grad(f, argnums=(0, 1))(points, durations)
    h = 1e-6
    for k in range(4):
        up, down = durations.copy(), durations.copy()
        up[k] += h
        down[k] -= h
        np.testing.assert_allclose(
            g_durations[k], (f(points, up) - f(points, down)) / (2 * h), rtol=1e-5, atol=1e-7
        )
    for index in np.ndindex(*points.shape):
        up, down = points.copy(), points.copy()
        up[index] += h
        down[index] -= h
        np.testing.assert_allclose(
            g_points[index], (f(up, durations) - f(down, durations)) / (2 * h), rtol=1e-5, atol=1e-7
        )


def test_exact_reports_when_pseudo_blends_cannot_fit():
    points = np.array([[0.0], [1.0], [0.0]])
    with pytest.raises(ValueError, match=r"indices count the pseudo via points"):
        lspb_jax.plan(points, [1.0, 1.0], 3.0, exact=True)
    with pytest.raises(ValueError, match=r"exact has 2 flags; expected one per via point, n = 3"):
        lspb_jax.plan(points, [1.0, 1.0], 30.0, exact=(True, False))


@given(plan_inputs(max_points=6, max_joints=6), st.floats(0.1, 0.9))
def test_replan_from_moving_state_is_continuous(x64, inputs, fraction):
    points, durations, accels = inputs
    old = lspb_jax.plan(points, durations, accels)
    switch = fraction * np.asarray(old.duration)  # (...)
    state = lspb_jax.evaluate(old, switch[..., None])
    q, qd = np.asarray(state.q[..., 0, :]), np.asarray(state.qd[..., 0, :])
    # A new target from the current state: start at q with velocity qd.
    rng = np.random.default_rng(points.size)
    target = rng.uniform(-1.5, 1.5, points[..., -1:, :].shape)
    new_points = np.concatenate([q[..., None, :], points[..., -1:, :] * 0.5, target], axis=-2)
    new_durations = np.stack([np.full(switch.shape, 1.5), np.full(switch.shape, 1.0)], axis=-1)
    accels_new = reference.feasible_accels(new_points - new_points, new_durations, 1.0) + 60.0
    new = lspb_jax.plan(new_points, new_durations, accels_new, initial_velocity=qd)
    start = lspb_jax.evaluate(new, np.zeros(switch.shape + (1,)))
    np.testing.assert_array_equal(start.q[..., 0, :], q)  # exact
    np.testing.assert_array_equal(start.qd[..., 0, :], qd)  # exact
    end = lspb_jax.evaluate(new, np.asarray(new.duration)[..., None])
    np.testing.assert_array_equal(end.q[..., 0, :], target[..., 0, :])
    np.testing.assert_array_equal(end.qd[..., 0, :], 0.0)
    # Continuous inside the new plan too (t = 0 is the switch checked above;
    # before it the new plan alone holds q_0 at rest).
    starts = np.asarray(new.segment_start_times)[..., 1:, :]
    for j in range(points.shape[-1]):
        before = lspb_jax.evaluate(new, starts[..., :, j] - 1e-9)
        after = lspb_jax.evaluate(new, starts[..., :, j] + 1e-9)
        assert np.max(np.abs(np.asarray(after.q - before.q))) < 1e-6
        assert (
            np.max(np.abs(np.asarray(after.qd - before.qd)))
            < 2e-9 * np.max(accels_new) * 1.01 + 1e-9
        )


@pytest.mark.parametrize("n", [2, 3, 5])
def test_replan_matches_reference_integration(x64, n):
    rng = np.random.default_rng(n)
    points = rng.uniform(-1, 1, (n, 4))
    durations = rng.uniform(0.8, 1.5, n - 1)
    v0 = rng.uniform(-1.5, 1.5, 4)
    planned = lspb_jax.plan(points, durations, 40.0, initial_velocity=v0)
    assert np.all(planned.feasible)
    # Integrate the segment table forward from (q_0, v_0): it must land on the last point at rest.
    durs = np.asarray(planned.segment_durations)
    acc = np.asarray(planned.segment_accels)
    q, v = points[0].copy(), v0.copy()
    for s in range(planned.num_segments):
        q = q + v * durs[s] + 0.5 * acc[s] * durs[s] ** 2
        v = v + acc[s] * durs[s]
    np.testing.assert_allclose(q, points[-1], atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-11)
    # With v0 = 0 it is the ordinary plan.
    still = lspb_jax.plan(points, durations, 40.0, initial_velocity=np.zeros(4))
    ordinary = lspb_jax.plan(points, durations, 40.0)
    np.testing.assert_allclose(still.blend_times, ordinary.blend_times, atol=1e-14)
    np.testing.assert_allclose(still.linear_velocities, ordinary.linear_velocities, atol=1e-14)


@pytest.mark.parametrize("n", [2, 4])
def test_replan_gradients_match_finite_differences(x64, n):
    rng = np.random.default_rng(10 + n)
    points = rng.uniform(-1, 1, (n, 3))
    durations = rng.uniform(0.8, 1.5, n - 1)
    v0 = rng.uniform(-1.0, 1.0, 3)
    t = np.sort(rng.uniform(0, durations.sum(), 20))

    def f(v0, d):
        s = lspb_jax.evaluate(lspb_jax.plan(points, d, 30.0, initial_velocity=v0), t)
        return jnp.sum(s.q * np.arange(1.0, 4.0)[None, :]) + 0.1 * jnp.sum(s.qd)

    g_v0, g_d = jax.grad(f, argnums=(0, 1))(v0, durations)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        np.testing.assert_allclose(
            g_v0[j], (f(v0 + e, durations) - f(v0 - e, durations)) / (2 * h), rtol=1e-5, atol=1e-7
        )
    e = np.zeros(n - 1)
    e[0] = h
    np.testing.assert_allclose(
        g_d[0], (f(v0, durations + e) - f(v0, durations - e)) / (2 * h), rtol=1e-5, atol=1e-7
    )


def _moving_single_segment_solutions(dq, td, v0, a0, a1):
    """Every cruise velocity of a two-point plan from v0, by brute force: each sign pattern's
    quadratic solved by numpy.roots, kept where its signs and linear time are consistent."""
    solutions = []
    for s1 in (1.0, -1.0):
        for s2 in (1.0, -1.0):
            A = -(s1 / (2 * a0) + s2 / (2 * a1))
            B, C = td + s1 * v0 / a0, -s1 * v0**2 / (2 * a0) - dq
            roots = np.roots([A, B, C]) if A != 0 else np.array([-C / B])
            for r in roots[np.abs(np.imag(roots)) < 1e-12].real:
                linear = td - abs(r - v0) / a0 - abs(r) / a1
                if s1 * (r - v0) >= -1e-12 and s2 * r >= -1e-12 and linear >= -1e-9:
                    solutions.append(r)
    return solutions


def test_two_point_replans_solved_wherever_a_solution_exists(x64):
    """n = 2 from a moving start against a brute-force solve: feasible exactly where a cruise
    velocity exists, and that velocity. Among them joints that cannot stop from v0 within td
    (td < v0 / a0), which were flagged infeasible."""
    # Known answer: decelerate from 1.4 to 1.189189 at 1.2, cruise, stop at 16.
    planned = lspb_jax.plan([[0.0], [0.45]], [0.4], [[1.2], [16.0]], initial_velocity=[1.4])
    expected = _moving_single_segment_solutions(0.45, 0.4, 1.4, 1.2, 16.0)
    assert len(expected) == 1 and expected[0] == pytest.approx(1.1891891891891893)
    assert float(planned.linear_velocities[0, 0]) == pytest.approx(expected[0], rel=1e-12)
    rng = np.random.default_rng(2)
    B = 1000
    dq, td, v0 = rng.uniform(-1, 1, B), rng.uniform(0.3, 1.5, B), rng.uniform(-3, 3, B)
    a0, a1 = rng.uniform(1, 20, B), rng.uniform(1, 20, B)
    planned = jax.jit(lspb_jax.plan)(
        np.stack([np.zeros(B), dq], -1)[..., None],
        td[:, None],
        np.stack([a0, a1], -1)[..., None],
        initial_velocity=v0[:, None],
    )
    feasible = np.asarray(planned.feasible)[:, 0]
    velocity = np.asarray(planned.linear_velocities)[:, 0, 0]
    cannot_stop = 0
    for i in range(B):
        solutions = _moving_single_segment_solutions(dq[i], td[i], v0[i], a0[i], a1[i])
        assert feasible[i] == bool(solutions), i
        if solutions:
            assert min(abs(s - velocity[i]) for s in solutions) < 1e-9, i
            cannot_stop += td[i] < abs(v0[i]) / a0[i]
    assert cannot_stop > 0  # the case that was missed is among them


def test_only_the_initial_velocity_traced(x64):
    """grad and vmap over initial_velocity alone, the other arguments concrete (the eager
    value checks used to run on the traced velocity and fail)."""
    points = np.array([[0.0, 0.0], [1.0, 0.5], [0.5, 0.5]])
    durations = np.array([1.0, 1.0])
    t = np.linspace(0.0, 2.0, 9)

    def f(v0):
        s = lspb_jax.evaluate(lspb_jax.plan(points, durations, 20.0, initial_velocity=v0), t)
        return jnp.sum(s.q) + 0.3 * jnp.sum(s.qd)

    v0 = np.array([0.3, -0.2])
    grad = jax.grad(f)(v0)
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        np.testing.assert_allclose(grad[j], (f(v0 + e) - f(v0 - e)) / (2 * h), rtol=1e-6)
    batch = np.array([v0, -v0, 0.5 * v0])
    np.testing.assert_allclose(jax.vmap(f)(batch), [f(v) for v in batch], rtol=1e-13)


def test_replan_bad_input():
    points = np.array([[0.0, 0.0], [1.0, -1.0]])
    with pytest.raises(ValueError, match=r"initial_velocity\[1\] = nan is not finite"):
        lspb_jax.plan(points, [1.0], 10.0, initial_velocity=[0.0, np.nan])
    with pytest.raises(ValueError, match=r"no single segment from initial_velocity\[0\] = 0.5"):
        lspb_jax.plan(points, [1.0], [[3.0], [2.0]], initial_velocity=[0.5, 0.0])
    planned = jax.jit(lambda v: lspb_jax.plan(points, jnp.ones(1), 10.0, initial_velocity=v))(
        jnp.array([0.0, jnp.nan])
    )
    np.testing.assert_array_equal(planned.feasible, [True, False])


def test_exact_via_points_broadcasts_batches_as_plan_does():
    """Called directly, batch shapes broadcast (a batch of durations against one set of
    points raised a concatenate TypeError)."""
    rng = np.random.default_rng(4)
    points = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
    durations = rng.uniform(0.8, 1.2, (3, 3)).astype(np.float32)
    batched = lspb_jax.exact_via_points(points, durations, 10.0)
    assert [x.shape for x in batched] == [(3, 8, 2), (3, 7), (3, 8, 2)]
    for b in range(3):
        one = lspb_jax.exact_via_points(points, durations[b], 10.0)
        for got, expected in zip(batched, one, strict=True):
            np.testing.assert_array_equal(got[b], expected)


def test_exact_flags_as_a_list_or_a_tuple():
    """``exact`` given as a list (not hashable) works and matches the tuple; a wrong count
    of flags is refused."""
    points = np.array([[0.0], [1.0], [0.5], [2.0]])
    durations = np.array([1.0, 1.0, 1.0])
    as_list = lspb_jax.exact_via_points(points, durations, 50.0, [False, True, False, False])
    as_tuple = lspb_jax.exact_via_points(points, durations, 50.0, (False, True, False, False))
    assert as_list[0].shape == (6, 1)
    for a, b in zip(as_list, as_tuple, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="exact has 3 flags; expected one per via point, n = 4"):
        lspb_jax.exact_via_points(points, durations, 50.0, [False, True, False])
